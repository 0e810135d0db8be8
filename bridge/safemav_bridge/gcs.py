"""Ground station: ``safemav gcs`` (terminal UI), ``safemav gcs --json`` (JSON lines),
``safemav gcs keys`` (make certificates and credentials), ``safemav gcs cmd NAME [ARGS]`` (one command).

The ground station is a Zenoh *client* of the onboard bridge (mutual TLS + user/password). It
subscribes to ``<id>/**`` telemetry, decodes the CDR payloads with ``deserialize_message``,
sends a signed heartbeat at ``--heartbeat-hz`` and signed commands as queries on
``<id>/cmd/<name>``. Whenever the bridge's liveliness token ``<id>/alive`` appears (first
connect, bridge restart, link back) it resynchronises with ``get <id>/latest/**``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time

import zenoh

from . import core, msgs, security

DEFAULT_CONNECT = "tls/127.0.0.1:7447"


class GroundLink:
    """One ground-station session. Thread-safe: Zenoh callbacks update :attr:`latest`."""

    def __init__(self, vehicle_id: str = "mav1", keys_dir=None, connect: str = DEFAULT_CONNECT,
                 role: str = "gcs", on_sample=None, heartbeat_hz: float = 2.0, config: str | None = None,
                 timeout_ms: int = 3000):
        self.prefix = vehicle_id
        self.role = role
        sec = security.load_secrets(keys_dir, role)
        self._secret = sec["command_key"] if role == "gcs" else None
        self.on_sample = on_sample
        self.lock = threading.Lock()
        self.latest: dict[str, dict] = {}          # topic → {"msg", "t_rx", "count"}
        self.status: dict | None = None
        self.status_t = -math.inf
        self.rx_count: dict[str, int] = {}
        self.rx_times: dict[str, list] = {}
        self.resyncs = 0
        self.bridge_alive = False
        self.decode_errors = 0
        self._seq = 0
        self._closed = False
        text = security.client_config_text(sec["dir"], connect, role, config, timeout_ms)
        self.z = zenoh.open(zenoh.Config.from_json5(text))   # raises zenoh.ZError if refused/unreachable
        self._sub = self.z.declare_subscriber(core.key(self.prefix, "**"), self._on_sample)
        self._alive = self.z.liveliness().declare_subscriber(core.key(self.prefix, "alive"), self._on_alive,
                                                              history=True)
        self._hb_stop = threading.Event()
        self._hb_thread = None
        if role == "gcs" and heartbeat_hz > 0:
            self._hb_pub = self.z.declare_publisher(core.key(self.prefix, "gcs/heartbeat"),
                                                    congestion_control=zenoh.CongestionControl.DROP, express=True,
                                                    allowed_destination=zenoh.Locality.REMOTE)
            self._hb_thread = threading.Thread(target=self._heartbeat_loop, args=(1.0 / heartbeat_hz,),
                                               name="gcs-heartbeat", daemon=True)
            self._hb_thread.start()

    # ------------------------------------------------------------ rx
    def _ingest(self, topic: str, raw: bytes, resync: bool = False) -> None:
        type_name = core.TELEMETRY[topic][0]
        try:
            m = msgs.decode(raw, type_name)
        except Exception:
            with self.lock:
                self.decode_errors += 1
            return
        now = time.time()
        with self.lock:
            n = self.rx_count.get(topic, 0) + (0 if resync else 1)
            self.rx_count[topic] = n
            if not resync:
                ts = self.rx_times.setdefault(topic, [])
                ts.append(time.monotonic())
                if len(ts) > 50:
                    del ts[:-50]
            self.latest[topic] = {"msg": m, "t_rx": now, "resync": resync}
        if self.on_sample is not None:
            self.on_sample(topic, m, now, resync)

    def _on_sample(self, sample) -> None:
        if self._closed:
            return
        k = str(sample.key_expr)
        try:
            raw = sample.payload.to_bytes()
        except Exception:
            return
        if k == core.key(self.prefix, "bridge/status"):
            self._set_status(raw)
            return
        topic = core.topic_of_key(self.prefix, k)
        if topic is not None:
            self._ingest(topic, raw)

    def _set_status(self, raw: bytes) -> None:
        try:
            st = json.loads(raw)
        except ValueError:
            return
        with self.lock:
            self.status, self.status_t = st, time.monotonic()
        if self.on_sample is not None:
            self.on_sample("bridge/status", st, time.time(), False)

    def _on_alive(self, sample) -> None:
        if self._closed:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        self.bridge_alive = alive
        if alive:   # resync outside the callback thread (a get from a callback would block it)
            threading.Thread(target=self.resync, name="gcs-resync", daemon=True).start()

    def resync(self, timeout: float = 2.0) -> int:
        """Fetch the last sample of every topic from the bridge; returns how many arrived."""
        n = 0
        head = core.key(self.prefix, "latest/")
        try:
            for rep in self.z.get(core.key(self.prefix, "latest/**"), timeout=timeout):
                if rep.ok is None:
                    continue
                k = str(rep.ok.key_expr)
                if not k.startswith(head):
                    continue
                rest = k[len(head):]
                raw = rep.ok.payload.to_bytes()
                if rest == "bridge/status":
                    self._set_status(raw)
                elif "/" + rest in core.TELEMETRY:
                    self._ingest("/" + rest, raw, resync=True)
                    n += 1
        except zenoh.ZError:
            return n
        self.resyncs += 1
        return n

    def rate_hz(self, topic: str) -> float:
        with self.lock:
            ts = list(self.rx_times.get(topic, ()))
        if len(ts) < 2 or time.monotonic() - ts[-1] > 2.0:
            return 0.0
        return (len(ts) - 1) / max(ts[-1] - ts[0], 1e-6)

    # ------------------------------------------------------------ tx
    def _next_seq(self) -> int:
        with self.lock:
            self._seq = max(self._seq + 1, time.time_ns() // 1000)
            return self._seq

    def envelope(self, cmd: str, args: dict | None = None, channel: str = "cmd", seq: int | None = None,
                 t: float | None = None) -> bytes:
        if self._secret is None:
            raise PermissionError(f"role {self.role!r} has no command key")
        body = {"vehicle": self.prefix, "sender": self.role, "channel": channel, "cmd": cmd,
                "args": args or {}, "seq": self._next_seq() if seq is None else seq,
                "t": time.time() if t is None else t}
        return core.seal(self._secret, body)

    def _heartbeat_loop(self, period: float) -> None:
        while not self._hb_stop.wait(period):
            try:
                self._hb_pub.put(self.envelope("heartbeat", channel="hb"))
            except Exception:
                pass

    def send_raw(self, cmd: str, payload: bytes, timeout: float = 5.0) -> dict:
        """Send an already built payload as the query on ``<id>/cmd/<cmd>``; returns the reply dict
        (``accepted``, ``reason``, ``stage``, ``state``) or {"accepted": False, "reason": "no reply"}."""
        replies = list(self.z.get(core.key(self.prefix, f"cmd/{cmd}"), payload=payload, timeout=timeout))
        for rep in replies:
            if rep.ok is None:
                continue
            raw = rep.ok.payload.to_bytes()
            if self._secret is not None:
                try:
                    body = core.open_envelope(self._secret, raw, 1 << 16)
                except core.EnvelopeError as e:
                    return {"accepted": False, "reason": f"unauthenticated reply ({e.reason})", "stage": "ground"}
            else:
                body = json.loads(raw)
            return {k: body.get(k) for k in ("accepted", "reason", "stage", "state", "seq", "cmd")}
        return {"accepted": False, "reason": "no reply (not connected, not allowed, or bridge down)",
                "stage": "ground"}

    def command(self, cmd: str, timeout: float = 5.0, **args) -> dict:
        return self.send_raw(cmd, self.envelope(cmd, args), timeout)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=2)
        try:
            self.z.close()
        except Exception:
            pass


# ---------------------------------------------------------------- views (pure, testable)

def _bar(x: float, width: int = 20) -> str:
    if x is None or not math.isfinite(x):
        return "?" * width
    n = int(round(max(0.0, min(1.0, x)) * width))
    return "#" * n + "." * (width - n)


def yaw_of(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def render_lines(latest: dict, status: dict | None, rates: dict, now: float, last_reply: str = "",
                 bridge_alive: bool = True) -> list[str]:
    """The TUI's text (a list of lines) from the latest messages; no curses here."""
    L = []

    def age(topic):
        e = latest.get(topic)
        return None if e is None else now - e["t_rx"]

    od = latest.get("/odometry", {}).get("msg")
    L.append("== vehicle" + ("" if bridge_alive else "   [BRIDGE NOT REACHABLE]"))
    if od is not None:
        p, v, q = od.pose.pose.position, od.twist.twist.linear, od.pose.pose.orientation
        L.append(f"  r_WB  x {p.x:+8.3f}  y {p.y:+8.3f}  z {p.z:+8.3f} m   yaw {math.degrees(yaw_of(q)):+7.1f} deg")
        L.append(f"  v_WB  x {v.x:+8.3f}  y {v.y:+8.3f}  z {v.z:+8.3f} m/s  age {age('/odometry'):.2f} s")
    else:
        L.append("  no odometry yet")
    ms = latest.get("/mission/state", {}).get("msg")
    fs = latest.get("/fcu/state", {}).get("msg")
    L.append("== mode")
    if ms is not None:
        L.append(f"  mission {ms.mission or '-'}  state {ms.state}  (from {ms.previous_state or '-'}: "
                 f"{ms.reason or '-'})  {ms.time_in_state_s:.1f} s  wp {ms.waypoint_index}/{ms.waypoint_count}")
    else:
        L.append("  no mission state yet")
    if fs is not None:
        L.append(f"  fcu {'connected' if fs.connected else 'DISCONNECTED'}  {'ARMED' if fs.armed else 'disarmed'}"
                 f"  mode {fs.mode}  out {fs.output_mode}  imu {fs.imu_rate_hz:.0f} Hz")
    elif ms is not None:
        L.append(f"  {'ARMED' if ms.armed else 'disarmed'} (from mission state)")
    bt = latest.get("/battery", {}).get("msg")
    if bt is not None:
        L.append(f"  battery {bt.voltage:.2f} V  {bt.percentage * 100 if bt.percentage == bt.percentage else float('nan'):.0f} %")
    mh = latest.get("/motor_health", {}).get("msg")
    L.append("== motors (health L(h); lower bound < 0.5 = failed)")
    if mh is not None:
        for i in range(6):
            h, lo = float(mh.health[i]), float(mh.health_lower[i])
            L.append(f"  M{i + 1} {_bar(h / 1.05)} {h:5.2f}  lo {lo:5.2f}  f {float(mh.thrust_est_n[i]):5.2f} N"
                     + ("  FAILED" if mh.failed[i] else ""))
    else:
        L.append("  no motor health yet")
    L.append("== solvers")
    any_solver = False
    for topic in ("/nmpc/stats", "/mpc/stats", "/allocation/stats"):
        s = latest.get(topic, {}).get("msg")
        if s is None:
            continue
        any_solver = True
        load = s.solve_time_ms / s.deadline_ms if s.deadline_ms > 0 else float("nan")
        L.append(f"  {topic[1:-6]:<10} {s.solver:<18} {s.solve_time_ms:6.2f} / {s.deadline_ms:5.1f} ms "
                 f"{_bar(load, 10)}  it {s.iterations:3d}  {s.status}  misses {s.deadline_misses}  fb {s.fallbacks}")
    if not any_solver:
        L.append("  no solver stats yet")
    L.append("== link")
    od_rate = rates.get("/odometry", 0.0)
    L.append(f"  odometry {od_rate:5.1f} Hz   mission {rates.get('/mission/state', 0.0):4.1f} Hz   "
             f"health {rates.get('/motor_health', 0.0):4.1f} Hz")
    if status is not None:
        hb = status.get("heartbeat_age_s")
        rej = sum((status.get("commands_rejected") or {}).values())
        L.append(f"  onboard sees ground: {status.get('link')}  hb age {'-' if hb is None else f'{hb:.2f} s'}  "
                 f"policy {status.get('policy')}  losses {status.get('link_losses')}  "
                 f"cmds ok {status.get('commands_accepted')} rejected {rej}")
    else:
        L.append("  no bridge status yet")
    L.append("== commands: [s]tart [h]old [c]ontinue [l]and [g]oto [a]bort [r] arm [d]isarm [q]uit")
    if last_reply:
        L.append("  " + last_reply)
    return L


def parse_goto(text: str) -> list[float]:
    """``"x y z [yaw_deg]"`` → goal [x, y, z, yaw_rad]; ValueError if malformed."""
    parts = text.replace(",", " ").split()
    if len(parts) not in (3, 4):
        raise ValueError("need x y z [yaw_deg]")
    vals = [float(v) for v in parts]
    yaw = math.radians(vals[3]) if len(vals) == 4 else 0.0
    return [vals[0], vals[1], vals[2], yaw]


# ---------------------------------------------------------------- front ends

def _json_stream(link: GroundLink, out, stop: threading.Event, duration: float | None) -> int:
    lock = threading.Lock()

    def emit(topic, m, t_rx, resync):
        rec = {"t_rx": round(t_rx, 6), "topic": topic, "key": core.key(link.prefix, topic),
               "resync": resync}
        if topic == "bridge/status":
            rec["type"], rec["msg"] = "json", m
        else:
            rec["type"], rec["msg"] = core.TELEMETRY[topic][0], msgs.to_dict(m)
        line = json.dumps(rec, allow_nan=False, default=str)
        with lock:
            try:
                out.write(line + "\n")
                out.flush()
            except (BrokenPipeError, ValueError):
                stop.set()

    link.on_sample = emit
    link.resync()
    end = time.monotonic() + duration if duration else math.inf
    while not stop.is_set() and time.monotonic() < end:
        stop.wait(0.1)
    return 0


def _tui(link: GroundLink) -> int:
    import curses

    def run(scr):
        curses.curs_set(0)
        scr.nodelay(True)
        scr.timeout(200)
        last = ""
        while True:
            with link.lock:
                latest = dict(link.latest)
                status = link.status
            rates = {t: link.rate_hz(t) for t in core.TELEMETRY}
            lines = render_lines(latest, status, rates, time.time(), last, link.bridge_alive)
            scr.erase()
            h, w = scr.getmaxyx()
            for i, line in enumerate(lines[: h - 1]):
                try:
                    scr.addnstr(i, 0, line, w - 1)
                except curses.error:
                    pass
            scr.refresh()
            ch = scr.getch()
            if ch < 0:
                continue
            c = chr(ch) if 0 <= ch < 256 else ""
            cmd, args = {"s": "start", "h": "hold", "c": "resume", "l": "land", "r": "arm", "d": "disarm",
                         "a": "abort"}.get(c), {}
            if c == "q":
                return
            if c == "g":
                text = _prompt(scr, h, w, "goto x y z [yaw_deg]: ")
                try:
                    cmd, args = "goto", {"goal": parse_goto(text)}
                except ValueError as e:
                    last = f"goto: {e}"
                    continue
            if cmd in ("abort", "disarm", "arm"):
                if _prompt(scr, h, w, f"{cmd}? type yes: ").strip().lower() != "yes":
                    last = f"{cmd} not sent"
                    continue
            if cmd:
                r = link.command(cmd, timeout=5.0, **args)
                last = f"{cmd}: {'ACCEPTED' if r['accepted'] else 'REJECTED'} - {r['reason']}"

    def _prompt(scr, h, w, text):
        curses.echo()
        scr.nodelay(False)
        scr.addnstr(h - 1, 0, text.ljust(w - 1), w - 1)
        try:
            s = scr.getstr(h - 1, len(text), 40).decode(errors="replace")
        finally:
            curses.noecho()
            scr.nodelay(True)
        return s

    curses.wrapper(run)
    return 0


def _common(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--vehicle", default=os.environ.get("SAFEMAV_VEHICLE", "mav1"), help="vehicle id (key prefix)")
    ap.add_argument("--connect", default=os.environ.get("SAFEMAV_BRIDGE", DEFAULT_CONNECT),
                    help="bridge endpoint (tls/HOST:PORT)")
    ap.add_argument("--keys-dir", default=None, help=f"key material (default ${security.ENV_KEYS} or "
                                                     ".cache/safemav/bridge)")
    ap.add_argument("--role", default="gcs", choices=("gcs", "observer"))
    ap.add_argument("--timeout-ms", type=int, default=3000, help="connection timeout")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "keys":
        ap = argparse.ArgumentParser(prog="safemav gcs keys", description="generate the bridge's CA, "
                                     "certificates, passwords and command key (never commit them)")
        ap.add_argument("--dir", default=None)
        ap.add_argument("--san", action="append", default=[], help="extra bridge SAN, e.g. IP:10.0.0.5")
        ap.add_argument("--force", action="store_true", help="replace existing keys")
        a = ap.parse_args(argv[1:])
        try:
            r = security.generate(a.dir, a.san, a.force)
        except (RuntimeError, ValueError) as e:
            print(f"safemav gcs keys: {e}", file=sys.stderr)
            return 2
        print(("created" if r["created"] else "kept existing") + f" keys in {r['dir']}"
              + ("" if r["created"] else " (use --force to replace)"))
        return 0
    if argv and argv[0] == "cmd":
        ap = argparse.ArgumentParser(prog="safemav gcs cmd", description="send one command, print the reply")
        ap.add_argument("name", choices=core.COMMANDS)
        ap.add_argument("goal", nargs="*", type=float, help="goto: x y z [yaw_deg]")
        _common(ap)
        a = ap.parse_args(argv[1:])
        args = {}
        if a.name == "goto":
            try:
                args = {"goal": parse_goto(" ".join(map(str, a.goal)))}
            except ValueError as e:
                print(f"safemav gcs cmd goto: {e}", file=sys.stderr)
                return 2
        link = _open(a, heartbeat_hz=0)
        if link is None:
            return 2
        try:
            time.sleep(0.2)
            r = link.command(a.name, **args)
        finally:
            link.close()
        print(json.dumps(r))
        return 0 if r.get("accepted") else 1
    ap = argparse.ArgumentParser(prog="safemav gcs", description="ground station: terminal UI, or --json lines")
    ap.add_argument("--json", action="store_true", help="stream telemetry as JSON lines on stdout")
    ap.add_argument("--duration", type=float, default=None, help="--json: stop after this many seconds")
    ap.add_argument("--heartbeat-hz", type=float, default=2.0)
    _common(ap)
    a = ap.parse_args(argv)
    link = _open(a, heartbeat_hz=a.heartbeat_hz)
    if link is None:
        return 2
    stop = threading.Event()
    import signal
    try:
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    except ValueError:
        pass
    try:
        if a.json:
            return _json_stream(link, sys.stdout, stop, a.duration)
        return _tui(link)
    except KeyboardInterrupt:
        return 0
    finally:
        link.close()


def _open(a, heartbeat_hz: float) -> GroundLink | None:
    try:
        return GroundLink(a.vehicle, a.keys_dir, a.connect, a.role, heartbeat_hz=heartbeat_hz,
                          timeout_ms=a.timeout_ms)
    except security.KeysMissing as e:
        print(f"safemav gcs: {e}", file=sys.stderr)
    except zenoh.ZError as e:
        print(f"safemav gcs: cannot connect to the bridge at {a.connect}: {str(e).splitlines()[0]}",
              file=sys.stderr)
    return None


if __name__ == "__main__":
    raise SystemExit(main())
