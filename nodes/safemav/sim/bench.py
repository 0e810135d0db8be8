"""Simulator benchmarks (``safemav bench sim|sim_batch|emulator|sim_hover --json``).

- ``sim``: plant alone at 1 kHz through the public ``Plant.step`` (a new command every step, IMU
  read at 400 Hz, mocap at 100 Hz, as a closed loop would): per-step median/p99 in µs and the
  real-time factor (goal >= 20x).
- ``sim_batch``: ``Plant.step_n`` with 10-step constant-command chunks (the emulator's tick shape).
- ``emulator``: one 10 ms emulator tick (flight stack at 250 Hz, MAVLink encoding of all
  telemetry, no socket): median/p99 ms and real-time factor.
- ``sim_hover``: :func:`safemav.sim.emulator.run_hover` metrics (20 s hover in gusts).
"""
from __future__ import annotations

import time

import numpy as np

GOAL_RTF = 20.0


def _stats(samples_s: np.ndarray, unit_scale: float) -> tuple[float, float]:
    return float(np.median(samples_s) * unit_scale), float(np.percentile(samples_s, 99) * unit_scale)


def _bench_plant(quick: bool) -> dict:
    from .core import Plant
    p = Plant()
    p.set_state(r_WB=[0, 0, 5.0], on_ground=False)
    n = 3000 if quick else 20000
    rng = np.random.default_rng(0)
    cmds = 0.58 + 0.02 * rng.standard_normal((n, 6))
    for k in range(200):                      # warm-up (numba is cached after the first run)
        p.step(0.001, cmds[k])
    dts = np.empty(n)
    pc = time.perf_counter
    t_all = pc()
    for k in range(n):
        t0 = pc()
        p.step(0.001, cmds[k])
        if k % 5 in (0, 2):                   # ~400 Hz IMU reads
            p.imu()
        if k % 10 == 0:
            p.mocap()
        dts[k] = pc() - t0
    wall = pc() - t_all
    med, p99 = _stats(dts, 1e6)
    rtf = n * 0.001 / wall
    return {"name": "sim", "median_ms": med / 1e3, "p99_ms": p99 / 1e3, "median_us": med, "p99_us": p99,
            "n": n, "dt_s": 0.001, "real_time_factor": rtf, "goal_real_time_factor": GOAL_RTF,
            "ratio_to_goal": rtf / GOAL_RTF}


def _bench_batch(quick: bool) -> dict:
    from .core import Plant
    p = Plant()
    p.set_state(r_WB=[0, 0, 5.0], on_ground=False)
    n = 300 if quick else 2000
    c = np.full(6, 0.58)
    p.step_n(0.001, c, 20)
    dts = np.empty(n)
    pc = time.perf_counter
    t_all = pc()
    for k in range(n):
        t0 = pc()
        p.step_n(0.001, c, 10)
        dts[k] = pc() - t0
    wall = pc() - t_all
    med, p99 = _stats(dts, 1e3)
    rtf = n * 0.01 / wall
    return {"name": "sim_batch", "median_ms": med, "p99_ms": p99, "n": n, "chunk_steps": 10,
            "real_time_factor": rtf, "goal_real_time_factor": GOAL_RTF, "ratio_to_goal": rtf / GOAL_RTF}


def _bench_emulator(quick: bool) -> dict:
    from .core import Plant
    from .emulator import EmulatorParams, Px4Emulator
    plant = Plant()
    emu = Px4Emulator(plant, EmulatorParams(), udp=None, bind=None)
    emu.fcu.takeoff(plant.t, plant.state, 1.5)
    for _ in range(50):
        emu.tick()
    n = 300 if quick else 2000
    dts = np.empty(n)
    pc = time.perf_counter
    t_all = pc()
    for k in range(n):
        t0 = pc()
        emu.tick()
        dts[k] = pc() - t0
    wall = pc() - t_all
    med, p99 = _stats(dts, 1e3)
    return {"name": "emulator", "median_ms": med, "p99_ms": p99, "n": n, "tick_s": emu.p.tick_s,
            "real_time_factor": n * emu.p.tick_s / wall, "tx_msgs_per_tick": emu.stats["tx_msgs"] / emu.stats["ticks"]}


def bench(name: str = "sim", quick: bool = False) -> dict:
    if name == "sim":
        return _bench_plant(quick)
    if name == "sim_batch":
        return _bench_batch(quick)
    if name == "emulator":
        return _bench_emulator(quick)
    if name == "sim_hover":
        from .emulator import run_hover
        m = run_hover(5.0 if quick else 20.0, seed=0)
        m.update({"median_ms": None, "p99_ms": None, "n": 1})
        return m
    raise ValueError(f"unknown benchmark {name!r} (sim, sim_batch, emulator, sim_hover)")
