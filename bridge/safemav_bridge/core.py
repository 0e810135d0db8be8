"""Pure core of the bridge: command envelope, replay guard, rate limits, command rules, link monitor.

No rclpy, no Zenoh, no clock, no thread: every function takes the times it needs as arguments.

Command envelope (wire format, UTF-8 JSON; see bridge/README.md)::

    {"v": 1, "body": "<body JSON text>", "mac": "<hex HMAC-SHA256(key, b'safemav-cmd-v1\\n' + body)>"}
    body = {"vehicle": "mav1", "sender": "gcs", "channel": "cmd", "cmd": "goto",
            "args": {"goal": [x, y, z, yaw]}, "seq": 1734112345123456, "t": 1734112345.12}

The MAC covers the exact body text, so no canonicalisation is needed. The bridge accepts an
envelope only if the MAC verifies with the shared command key, ``vehicle`` is this vehicle,
``cmd`` equals the last chunk of the Zenoh key it arrived on, ``|t - now| <= window_s`` and
``seq`` is strictly greater than the last authenticated ``seq`` of this (sender, channel).
The sequence number advances on authentication, before the mode rules: a command rejected by a
rule cannot be replayed later when the rule would pass. Senders use
``seq = max(last + 1, unix time in µs)`` so a restarted ground station stays monotonic.
Replies use the same envelope with channel ``reply`` and echo the request's ``seq``.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import math
from dataclasses import dataclass, field

from .params import CommandParams

ENVELOPE_VERSION = 1
MAC_DOMAIN = b"safemav-cmd-v1\n"

# Onboard topic → (message type, params.rates field, QoS kind). Keys follow zenoh-bridge-ros2dds:
# the topic name without its leading slash under the vehicle prefix.
TELEMETRY = {
    "/odometry": ("nav_msgs/msg/Odometry", "odometry_hz", "stream"),
    "/mission/state": ("safemav_interfaces/msg/MissionState", "mission_state_hz", "latched"),
    "/motor_health": ("safemav_interfaces/msg/MotorHealth", "motor_health_hz", "stream"),
    "/nmpc/stats": ("safemav_interfaces/msg/SolverStats", "nmpc_stats_hz", "stream"),
    "/mpc/stats": ("safemav_interfaces/msg/SolverStats", "mpc_stats_hz", "stream"),
    "/allocation/stats": ("safemav_interfaces/msg/SolverStats", "allocation_stats_hz", "stream"),
    "/fcu/state": ("safemav_interfaces/msg/FcuState", "fcu_state_hz", "latched"),
    "/battery": ("sensor_msgs/msg/BatteryState", "battery_hz", "stream"),
    "/target": ("safemav_interfaces/msg/TargetState", "target_hz", "stream"),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "diagnostics_hz", "stream"),
    "/camera/image": ("sensor_msgs/msg/Image", "camera_image_hz", "image"),
}

# Ground → onboard commands: name → ROS service they go to.
MISSION_COMMANDS = ("start", "hold", "resume", "land", "abort", "goto")
ARM_COMMANDS = ("arm", "disarm")
COMMANDS = MISSION_COMMANDS + ARM_COMMANDS

# Mission states in which the vehicle is on the ground (anything else counts as flying); the
# mission node's machine is Idle → Arming → TakeOff → Waypoint → Land → Landed, plus Hold, Abort.
GROUND_STATES = frozenset({"Idle", "Arming", "Landed"})


def key(prefix: str, name: str) -> str:
    """Zenoh key of a topic or bridge resource: ``/mission/state`` → ``mav1/mission/state``."""
    name = name.lstrip("/")
    return f"{prefix}/{name}" if prefix else name


def topic_of_key(prefix: str, k: str) -> str | None:
    """Inverse of :func:`key` for telemetry keys (None if ``k`` is not telemetry)."""
    head = f"{prefix}/" if prefix else ""
    if not k.startswith(head):
        return None
    topic = "/" + k[len(head):]
    return topic if topic in TELEMETRY else None


# ---------------------------------------------------------------- envelope

class EnvelopeError(ValueError):
    """Envelope rejected; ``reason`` is a short machine-friendly phrase."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


def _mac(secret: bytes, body: str) -> str:
    return hmac.new(secret, MAC_DOMAIN + body.encode("utf-8"), hashlib.sha256).hexdigest()


def seal(secret: bytes, body: dict) -> bytes:
    """Body dict → signed envelope bytes."""
    text = json.dumps(body, separators=(",", ":"), sort_keys=True, allow_nan=False)
    return json.dumps({"v": ENVELOPE_VERSION, "body": text, "mac": _mac(secret, text)},
                      separators=(",", ":")).encode("utf-8")


def open_envelope(secret: bytes, wire: bytes, max_bytes: int = 4096) -> dict:
    """Signed envelope bytes → body dict, or :class:`EnvelopeError` (malformed / bad MAC)."""
    if wire is None or len(wire) == 0:
        raise EnvelopeError("empty payload")
    if len(wire) > max_bytes:
        raise EnvelopeError(f"payload too large ({len(wire)} > {max_bytes} bytes)")
    try:
        outer = json.loads(wire.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise EnvelopeError("malformed envelope (not JSON)") from None
    if not isinstance(outer, dict) or not isinstance(outer.get("body"), str) or \
            not isinstance(outer.get("mac"), str):
        raise EnvelopeError("malformed envelope (needs body and mac strings)")
    if outer.get("v") != ENVELOPE_VERSION:
        raise EnvelopeError(f"unsupported envelope version {outer.get('v')!r}")
    if not hmac.compare_digest(_mac(secret, outer["body"]), outer["mac"]):
        raise EnvelopeError("bad signature")
    try:
        body = json.loads(outer["body"])
    except ValueError:
        raise EnvelopeError("malformed body") from None
    if not isinstance(body, dict):
        raise EnvelopeError("malformed body (not an object)")
    for k, typ in (("vehicle", str), ("sender", str), ("channel", str), ("cmd", str), ("seq", int),
                   ("t", (int, float))):
        v = body.get(k)
        if not isinstance(v, typ) or isinstance(v, bool):
            raise EnvelopeError(f"malformed body ({k} missing or of the wrong type)")
    if not math.isfinite(float(body["t"])):
        raise EnvelopeError("malformed body (t not finite)")
    args = body.setdefault("args", {})
    if not isinstance(args, dict):
        raise EnvelopeError("malformed body (args not an object)")
    return body


class ReplayGuard:
    """Strictly increasing sequence numbers per (sender, channel) and a timestamp window."""

    def __init__(self, window_s: float):
        self.window_s = float(window_s)
        self.last: dict[tuple[str, str], int] = {}

    def check(self, body: dict, now_wall_s: float) -> None:
        """Raise :class:`EnvelopeError` if stale, from the future or replayed; else record ``seq``."""
        dt = float(body["t"]) - now_wall_s
        if dt < -self.window_s:
            raise EnvelopeError(f"stale timestamp ({-dt:.1f} s old > {self.window_s:g} s)")
        if dt > self.window_s:
            raise EnvelopeError(f"timestamp {dt:.1f} s in the future")
        k = (body["sender"], body["channel"])
        last = self.last.get(k)
        if last is not None and body["seq"] <= last:
            raise EnvelopeError(f"replayed or out-of-order sequence number {body['seq']} <= {last}")
        self.last[k] = int(body["seq"])


class TokenBucket:
    def __init__(self, rate_per_s: float, burst: int):
        self.rate, self.burst = float(rate_per_s), float(burst)
        self.tokens: dict[str, float] = {}
        self.t: dict[str, float] = {}

    def take(self, who: str, now_s: float) -> bool:
        tok = self.tokens.get(who, self.burst)
        t0 = self.t.get(who, now_s)
        tok = min(self.burst, tok + max(0.0, now_s - t0) * self.rate)
        self.t[who] = now_s
        if tok < 1.0:
            self.tokens[who] = tok
            return False
        self.tokens[who] = tok - 1.0
        return True


class Throttle:
    """At most ``rate_hz`` per key (first message passes; rate 0 = never)."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz if rate_hz > 0 else math.inf
        self.next_t = -math.inf

    def allow(self, now_s: float) -> bool:
        if self.period == math.inf:
            return False
        if now_s < self.next_t:
            return False
        # next slot from the nominal schedule (no drift), restarted if we fell behind
        nominal = self.next_t + self.period
        self.next_t = nominal if nominal >= now_s + 0.5 * self.period else now_s + self.period
        return True


# ---------------------------------------------------------------- vehicle view and rules

@dataclass
class VehicleView:
    """What the bridge knows about the vehicle (filled by the node from its subscriptions)."""
    state: str | None = None           # MissionState.state
    mission_armed: bool | None = None  # MissionState.armed
    fcu_armed: bool | None = None      # FcuState.armed (preferred when known)
    state_age_s: float = math.inf      # age of the last MissionState
    position: tuple | None = None      # r_WB from /odometry
    speed_mps: float | None = None

    @property
    def armed(self) -> bool | None:
        return self.fcu_armed if self.fcu_armed is not None else self.mission_armed

    @property
    def flying(self) -> bool:
        return self.state is not None and self.state not in GROUND_STATES


@dataclass
class Decision:
    accepted: bool
    reason: str
    cmd: str = ""
    seq: int = -1
    sender: str = ""
    service: str = ""                  # "mission" or "arm"
    request: dict = field(default_factory=dict)   # SetMissionMode {mode, goal} or Arm {arm, force}


def check_rules(cmd: str, args: dict, view: VehicleView, p: CommandParams,
                last_goal: tuple | None = None, dt_since_last_goal_s: float = math.inf) -> tuple[bool, str, dict]:
    """Mode rules, geofence and limits. Returns (ok, reason, service request)."""
    if cmd not in COMMANDS:
        return False, f"unknown command {cmd!r}", {}
    if cmd == "abort":                 # always allowed once authenticated: it is the way out
        return True, "ok", {"mode": "abort", "goal": [0.0] * 4}
    if view.state is None or view.state_age_s > p.state_timeout_s:
        return False, "vehicle state unknown or stale", {}
    st, armed = view.state, view.armed
    if cmd == "arm":
        if view.flying:
            return False, f"arm refused: vehicle is flying (state {st})", {}
        if armed:
            return False, "arm refused: already armed", {}
        return True, "ok", {"arm": True, "force": False}
    if cmd == "disarm":
        if view.flying:
            return False, f"disarm refused while flying (state {st}): use land or abort", {}
        if armed is False:
            return False, "disarm refused: already disarmed", {}
        return True, "ok", {"arm": False, "force": False}
    if cmd == "start":                 # the mission arms the vehicle itself (Idle → Arming)
        if st not in ("Idle", "Landed"):
            return False, f"start refused: mission already running (state {st})", {}
        return True, "ok", {"mode": "start", "goal": [0.0] * 4}
    if cmd == "resume":
        if st != "Hold":
            return False, f"resume refused: mission is not holding (state {st})", {}
        return True, "ok", {"mode": "resume", "goal": [0.0] * 4}
    if cmd in ("hold", "land"):
        if not view.flying:
            return False, f"{cmd} refused: vehicle is not flying (state {st})", {}
        return True, "ok", {"mode": cmd, "goal": [0.0] * 4}
    # goto
    if not armed:
        return False, "goto refused: vehicle is disarmed", {}
    if not view.flying:
        return False, f"goto refused: vehicle is not flying (state {st})", {}
    if st == "Abort":
        return False, "goto refused: mission aborted", {}
    goal = args.get("goal")
    if not isinstance(goal, (list, tuple)) or len(goal) != 4 or \
            not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in goal):
        return False, "goto refused: goal must be [x, y, z, yaw] numbers", {}
    goal = tuple(float(v) for v in goal)
    if not all(math.isfinite(v) for v in goal):
        return False, "goto refused: goal not finite", {}
    for i, axis in enumerate("xyz"):
        if not p.geofence_min[i] <= goal[i] <= p.geofence_max[i]:
            return False, (f"goto refused: outside geofence ({axis} = {goal[i]:g} not in "
                           f"[{p.geofence_min[i]:g}, {p.geofence_max[i]:g}] m)"), {}
    if view.position is None:
        return False, "goto refused: no position estimate", {}
    d = math.dist(goal[:3], view.position)
    if d > p.max_goto_distance_m:
        return False, f"goto refused: goal {d:.1f} m away > {p.max_goto_distance_m:g} m", {}
    if last_goal is not None and dt_since_last_goal_s < math.inf:
        step = math.dist(goal[:3], last_goal[:3])
        v = step / max(dt_since_last_goal_s, 1e-3)
        if v > p.max_setpoint_speed_mps:
            return False, (f"goto refused: setpoint would move at {v:.1f} m/s > "
                           f"{p.max_setpoint_speed_mps:g} m/s"), {}
    yaw = math.remainder(goal[3], 2 * math.pi)
    return True, "ok", {"mode": "goto", "goal": [goal[0], goal[1], goal[2], yaw]}


class CommandGate:
    """Authenticates, replay-checks, rate-limits and validates one command envelope."""

    def __init__(self, secret: bytes, vehicle_id: str, p: CommandParams):
        self.secret, self.vehicle_id, self.p = secret, vehicle_id, p
        self.replay = ReplayGuard(p.window_s)
        self.bucket = TokenBucket(p.rate_per_s, p.burst)
        self.last_goal: tuple | None = None
        self.last_goal_t = -math.inf
        self.accepted = 0
        self.rejected: dict[str, int] = {}

    def _reject(self, reason: str, kind: str, **kw) -> Decision:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        return Decision(False, reason, **kw)

    def process(self, wire: bytes, key_cmd: str, now_wall_s: float, now_s: float,
                view: VehicleView) -> Decision:
        """``key_cmd`` is the last chunk of the query key; ``now_wall_s`` a wall clock (for the
        envelope window), ``now_s`` a monotonic/node clock (rate limits, setpoint speed)."""
        try:
            body = open_envelope(self.secret, wire, self.p.max_payload_bytes)
        except EnvelopeError as e:
            return self._reject(e.reason, "envelope", cmd=key_cmd)
        cmd, seq, sender = body["cmd"], body["seq"], body["sender"]
        kw = dict(cmd=cmd, seq=seq, sender=sender)
        if body["vehicle"] != self.vehicle_id:
            return self._reject(f"addressed to vehicle {body['vehicle']!r}", "envelope", **kw)
        if body["channel"] != "cmd":
            return self._reject(f"wrong channel {body['channel']!r}", "envelope", **kw)
        if cmd != key_cmd:
            return self._reject(f"command {cmd!r} sent on key for {key_cmd!r}", "envelope", **kw)
        try:
            self.replay.check(body, now_wall_s)
        except EnvelopeError as e:
            return self._reject(e.reason, "replay", **kw)
        if cmd != "abort" and not self.bucket.take(sender, now_s):
            return self._reject(f"rate limit ({self.p.rate_per_s:g}/s, burst {self.p.burst})", "rate", **kw)
        ok, reason, req = check_rules(cmd, body["args"], view, self.p, self.last_goal,
                                      now_s - self.last_goal_t)
        if not ok:
            return self._reject(reason, "rule", **kw)
        if cmd == "goto":
            self.last_goal, self.last_goal_t = tuple(req["goal"]), now_s
        self.accepted += 1
        service = "arm" if cmd in ARM_COMMANDS else "mission"
        return Decision(True, "ok", service=service, request=req, **kw)

    def verify_heartbeat(self, wire: bytes, now_wall_s: float) -> dict:
        """A ground heartbeat (channel ``hb``, cmd ``heartbeat``) → body, or EnvelopeError."""
        body = open_envelope(self.secret, wire, self.p.max_payload_bytes)
        if body["vehicle"] != self.vehicle_id or body["channel"] != "hb" or body["cmd"] != "heartbeat":
            raise EnvelopeError("not a heartbeat for this vehicle")
        self.replay.check(body, now_wall_s)
        return body


# ---------------------------------------------------------------- link monitor

class LinkMonitor:
    """Ground heartbeat supervision. Onboard control never waits for it: it only decides when the
    configured policy (``continue``, ``hold``, ``land``) should be sent to the mission.

    States: ``never`` (no heartbeat yet: nothing to lose), ``ok``, ``lost``. On loss the action
    is pending until delivered; it is returned when the vehicle is flying (also if it starts
    flying later while the link is still lost), then again every ``retry_s`` until
    :meth:`delivered` is called.
    """

    def __init__(self, timeout_s: float, policy: str, retry_s: float = 1.0):
        self.timeout_s, self.policy, self.retry_s = float(timeout_s), policy, float(retry_s)
        self.state = "never"
        self.last_hb = -math.inf
        self.pending = False
        self.next_try = -math.inf
        self.losses = 0

    def heartbeat(self, now_s: float) -> str | None:
        """Record a valid heartbeat; returns ``"regained"`` if the link was lost."""
        was = self.state
        self.last_hb = max(self.last_hb, now_s)
        self.state, self.pending = "ok", False
        return "regained" if was == "lost" else ("connected" if was == "never" else None)

    def age(self, now_s: float) -> float:
        return now_s - self.last_hb

    def tick(self, now_s: float, flying: bool) -> tuple[str | None, str | None]:
        """Returns (event, action): event ``"lost"`` once per loss; action = mode to send or None."""
        event = None
        if self.state == "ok" and now_s - self.last_hb > self.timeout_s:
            self.state, self.losses, event = "lost", self.losses + 1, "lost"
            self.pending = self.policy != "continue"
            self.next_try = -math.inf
        if self.state == "lost" and self.pending and flying and now_s >= self.next_try:
            self.next_try = now_s + self.retry_s
            return event, self.policy
        return event, None

    def delivered(self) -> None:
        self.pending = False
