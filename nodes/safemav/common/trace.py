"""Latency tracing of the flight chain (pure; no ROS): where each sample is, when.

With ``SAFEMAV_TRACE_DIR`` set, every process records ``(stage, stamp_ns, t_mono_ns)`` for the stages
of the IMU → motor-command chain: the emulator when it sends an IMU sample and when a setpoint
computed from that sample's stamp comes back on the wire, the nodes when they publish /imu,
/odometry, /control/wrench and /motor_commands (stamped with the IMU sample they come from).
CLOCK_MONOTONIC is one clock for all processes of the machine, so ``safemav bench graph`` joins the
files on the stamp and reports each stage's latency from the sample. Off (the default) it costs one
``if`` per publish.
"""
from __future__ import annotations

import atexit
import os
import threading
import time

import numpy as np

TRACED_TOPICS = ("/imu", "/odometry", "/control/wrench", "/motor_commands", "/attitude_setpoint")
_DIR = os.environ.get("SAFEMAV_TRACE_DIR") or None
_rows: list[tuple[str, int, int]] = []
_lock = threading.Lock()


def enabled() -> bool:
    return _DIR is not None


def record(stage: str, stamp_ns: int, t_mono_ns: int | None = None) -> None:
    if _DIR is None:
        return
    _rows.append((stage, int(stamp_ns), time.monotonic_ns() if t_mono_ns is None else int(t_mono_ns)))


def dump(name: str | None = None) -> str | None:
    """Write what was recorded to ``$SAFEMAV_TRACE_DIR/<name>-<pid>.npz`` (also at exit)."""
    if _DIR is None or not _rows:
        return None
    with _lock:
        rows, _rows[:] = list(_rows), []
    path = os.path.join(_DIR, f"{name or 'trace'}-{os.getpid()}.npz")
    stages = sorted({r[0] for r in rows})
    idx = {s: i for i, s in enumerate(stages)}
    np.savez(path, stages=np.array(stages), stage=np.array([idx[r[0]] for r in rows], dtype=np.int16),
             stamp_ns=np.array([r[1] for r in rows], dtype=np.int64),
             t_mono_ns=np.array([r[2] for r in rows], dtype=np.int64))
    return path


def load(directory: str) -> dict[str, dict[int, int]]:
    """Every trace file of a run → {stage: {stamp_ns: first t_mono_ns}}."""
    out: dict[str, dict[int, int]] = {}
    for f in sorted(os.listdir(directory)):
        if not f.endswith(".npz"):
            continue
        z = np.load(os.path.join(directory, f))
        stages = [str(s) for s in z["stages"]]
        for si, st, tm in zip(z["stage"], z["stamp_ns"], z["t_mono_ns"]):
            d = out.setdefault(stages[si], {})
            if st not in d:
                d[int(st)] = int(tm)
    return out


def quantize_us(stamp_ns: int) -> int:
    """Stamps cross MAVLink as µs: join on µs."""
    return int(round(stamp_ns / 1000.0))


if _DIR is not None:
    os.makedirs(_DIR, exist_ok=True)
    atexit.register(dump)
