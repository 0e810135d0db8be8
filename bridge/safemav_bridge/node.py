"""Bridge node: onboard ROS 2 graph ↔ ground station over Zenoh (mutual TLS + user/password + ACL).

Onboard → ground: allow-listed topics (``core.TELEMETRY``) are subscribed raw and their CDR bytes
put on ``<vehicle_id>/<topic without leading slash>`` (zenoh-bridge-ros2dds convention), each
throttled to its ``rates.*_hz``; ``<id>/latest/**`` answers with the last sample of every topic
(resynchronisation after a reconnect); ``<id>/bridge/status`` is a JSON status; a liveliness
token ``<id>/alive`` tells ground stations the bridge is (back) up.

Ground → onboard: a query on ``<id>/cmd/<name>`` carrying a signed envelope (``core``) is checked
by :class:`core.CommandGate` and only then forwarded to ``SRV_MISSION`` / ``SRV_ARM``; the reply
(signed) says accepted or rejected with the reason. ``<id>/gcs/heartbeat`` puts feed the link
monitor; on loss the ``link.policy`` is sent to the mission. Onboard control never waits for the
link: nothing here is in a control path.
"""
from __future__ import annotations

import collections
import json

import zenoh
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from safemav.common import topics
from safemav.common.params import ParamError
from safemav.common.rosnode import ERROR, OK, QOS_LATCHED, WARN, SafemavNode, run_node

from . import core, msgs, security
from .params import BridgeParams

QOS_BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
QOS_IMAGE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
# Topics the bridge always listens to (for the command rules and the link policy).
VIEW_TOPICS = (topics.MISSION_STATE, topics.FCU_STATE, topics.ODOMETRY)


class _Topic:
    __slots__ = ("name", "type_name", "key", "pub", "throttle", "throttles", "latest", "latest_t", "encoding",
                 "forwarded", "decoded", "decoded_of")

    def __init__(self, name, type_name, key, pub, rate_hz):
        self.name, self.type_name, self.key, self.pub = name, type_name, key, pub
        self.throttle = core.Throttle(rate_hz)
        self.throttles: dict[str, core.Throttle] = {}
        self.latest: bytes | None = None
        self.latest_t = -1e18
        self.encoding = zenoh.Encoding.APPLICATION_CDR.with_schema(type_name)
        self.forwarded = 0
        self.decoded = None
        self.decoded_of = None


class BridgeNode(SafemavNode):
    schema = BridgeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("bridge", overrides=overrides, **kwargs)
        p: BridgeParams = self.p
        self.prefix = p.vehicle_id
        self._closed = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall = Clock(clock_type=ClockType.SYSTEM_TIME)
        sec = security.load_secrets(p.zenoh.keys_dir, "bridge")     # KeysMissing (a ParamError) if absent
        cfg_text = security.bridge_config_text(sec["dir"], self.prefix, p.zenoh.listen, p.zenoh.config or None)
        try:
            self.z = zenoh.open(zenoh.Config.from_json5(cfg_text))
        except zenoh.ZError as e:
            raise ParamError(p.zenoh.config or "bridge.json5", "zenoh.listen", p.zenoh.listen,
                             f"cannot open the Zenoh session: {str(e).splitlines()[0]}") from None
        self.gate = core.CommandGate(sec["command_key"], self.prefix, p.commands)
        self._secret = sec["command_key"]
        self.link = core.LinkMonitor(p.link.timeout_s, p.link.policy, p.link.retry_s)
        self._inbox: collections.deque = collections.deque(maxlen=256)
        self._pending: list = []           # (future, query, decision, deadline)
        self._policy_future = None

        # telemetry
        self.topics: dict[str, _Topic] = {}
        for name, (type_name, rate_field, kind) in core.TELEMETRY.items():
            rate = float(getattr(p.rates, rate_field))
            if rate <= 0 and name not in VIEW_TOPICS:
                continue
            k = core.key(self.prefix, name)
            pub = None
            if rate > 0:
                pub = self.z.declare_publisher(
                    k, encoding=zenoh.Encoding.APPLICATION_CDR.with_schema(type_name),
                    congestion_control=zenoh.CongestionControl.DROP,   # a slow link never blocks the graph
                    priority=zenoh.Priority.DATA_LOW if kind == "image" else zenoh.Priority.DATA,
                    express=kind != "image")
            t = _Topic(name, type_name, k, pub, rate)
            self.topics[name] = t
            qos = {"latched": QOS_LATCHED, "image": QOS_IMAGE}.get(kind, QOS_BEST_EFFORT)
            self.create_serialized_subscription(msgs.msg_type(type_name), name,
                                                lambda raw, t=t: self._on_topic(t, raw), qos)
        self._status_pub = self.z.declare_publisher(core.key(self.prefix, "bridge/status"),
                                                    encoding=zenoh.Encoding.APPLICATION_JSON,
                                                    congestion_control=zenoh.CongestionControl.DROP)
        self._latest_q = self.z.declare_queryable(core.key(self.prefix, "latest/**"), self._on_latest_query)

        # commands, heartbeat
        from safemav_interfaces.srv import Arm, SetMissionMode
        self._Arm, self._SetMissionMode = Arm, SetMissionMode
        self.mission_cli = self.create_client(SetMissionMode, topics.SRV_MISSION)
        self.arm_cli = self.create_client(Arm, topics.SRV_ARM)
        self._cmd_q = self.z.declare_queryable(core.key(self.prefix, "cmd/*"), self._on_cmd_query)
        self._hb_sub = self.z.declare_subscriber(core.key(self.prefix, "gcs/heartbeat"), self._on_heartbeat)
        self._token = self.z.liveliness().declare_token(core.key(self.prefix, "alive"))

        self.create_timer(1.0 / p.link.check_hz, self._tick)
        self.create_timer(1.0 / p.status_hz, self._publish_status)
        self.diag.set("listen", p.zenoh.listen)
        self.diag.set("link_policy", p.link.policy)
        self.diag.status(OK, "waiting for a ground station")
        self.get_logger().info(f"bridge {self.prefix!r} listening on {p.zenoh.listen} "
                               f"({len([t for t in self.topics.values() if t.pub])} topics forwarded)")

    # ------------------------------------------------------------ clocks
    def steady_s(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    def wall_s(self) -> float:
        return self._wall.now().nanoseconds * 1e-9

    # ------------------------------------------------------------ onboard → ground
    def _on_topic(self, t: _Topic, raw: bytes) -> None:
        if self._closed:
            return
        now = self.steady_s()
        t.latest_t = self.now_s()
        if t.pub is None:                    # view-only topic
            t.latest = raw
            return
        throttle = t.throttle
        if t.name == topics.DIAGNOSTICS:     # one throttle per reporting node; events always pass
            try:
                arr = msgs.decode(raw, t.type_name)
                name = arr.status[0].name if arr.status else ""
            except Exception:
                self.diag.count("rejected_inputs.diagnostics")
                return
            if name.endswith("/event"):
                throttle = None
            else:
                throttle = t.throttles.setdefault(name, core.Throttle(self.p.rates.diagnostics_hz))
        if throttle is not None and not throttle.allow(now):
            if t.name != topics.CAMERA_IMAGE:
                t.latest = raw
            return
        if t.name == topics.CAMERA_IMAGE and self.p.camera_decimation > 1:
            try:
                raw = msgs.decimate_image(raw, self.p.camera_decimation)
            except Exception:
                self.diag.count("rejected_inputs.camera_image")
                return
        t.latest = raw
        try:
            t.pub.put(raw)
        except zenoh.ZError:
            self.diag.count("zenoh_put_errors")
            return
        t.forwarded += 1

    def _on_latest_query(self, q) -> None:
        """Resync: reply the last sample of every telemetry topic (and the status) matching the query."""
        try:
            sel = zenoh.KeyExpr(str(q.key_expr))
            for t in list(self.topics.values()):
                if t.pub is None or t.latest is None:
                    continue
                k = zenoh.KeyExpr(core.key(self.prefix, "latest/" + t.name.lstrip("/")))
                if sel.intersects(k):
                    q.reply(k, t.latest, encoding=t.encoding)
            sk = zenoh.KeyExpr(core.key(self.prefix, "latest/bridge/status"))
            if sel.intersects(sk):
                q.reply(sk, self._status_bytes(), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as e:   # never let a query kill anything
            self.get_logger().warning(f"latest query failed: {e!r}")
        finally:
            q.drop()

    # ------------------------------------------------------------ vehicle view
    def _decoded(self, name):
        t = self.topics.get(name)
        if t is None or t.latest is None:
            return None, None
        if t.decoded_of is not t.latest:
            try:
                t.decoded = msgs.decode(t.latest, t.type_name)
            except Exception:
                self.diag.count(f"rejected_inputs.{name.strip('/').replace('/', '_')}")
                t.decoded = None
            t.decoded_of = t.latest
        return t.decoded, t.latest_t

    def view(self) -> core.VehicleView:
        v = core.VehicleView()
        ms, ms_t = self._decoded(topics.MISSION_STATE)
        now = self.now_s()
        if ms is not None:
            v.state, v.mission_armed, v.state_age_s = ms.state, bool(ms.armed), now - ms_t
        fs, fs_t = self._decoded(topics.FCU_STATE)
        if fs is not None and now - fs_t <= self.p.commands.state_timeout_s * 5:
            v.fcu_armed = bool(fs.armed)
        od, od_t = self._decoded(topics.ODOMETRY)
        if od is not None and now - od_t <= self.p.commands.state_timeout_s:
            pp, tw = od.pose.pose.position, od.twist.twist.linear
            v.position = (pp.x, pp.y, pp.z)
            v.speed_mps = (tw.x ** 2 + tw.y ** 2 + tw.z ** 2) ** 0.5
        return v

    # ------------------------------------------------------------ ground → onboard (Zenoh threads)
    def _post(self, item) -> None:
        if self._closed:
            return
        self._inbox.append(item)
        try:
            self.wake_later(self._drain)
        except Exception:
            pass   # node shutting down: the timer drains whatever is left

    def _on_cmd_query(self, q) -> None:
        try:
            payload = q.payload.to_bytes() if q.payload is not None else b""
        except Exception:
            payload = b""
        self._post(("cmd", q, str(q.key_expr).rsplit("/", 1)[-1], payload))

    def _on_heartbeat(self, sample) -> None:
        try:
            payload = sample.payload.to_bytes()
        except Exception:
            payload = b""
        self._post(("hb", payload))

    # ------------------------------------------------------------ executor thread
    def _drain(self) -> None:
        while self._inbox:
            item = self._inbox.popleft()
            try:
                if item[0] == "cmd":
                    self._handle_cmd(*item[1:])
                else:
                    self._handle_hb(item[1])
            except Exception as e:   # no input may kill the node
                self.diag.count("internal_errors")
                self.get_logger().error(f"bridge: {item[0]} handling failed: {e!r}")
                if item[0] == "cmd":
                    self._reply(item[1], core.Decision(False, "internal error"), "bridge")

    def _handle_hb(self, payload: bytes) -> None:
        try:
            self.gate.verify_heartbeat(payload, self.wall_s())
        except core.EnvelopeError as e:
            self.diag.count("heartbeats_rejected")
            self.diag.set("last_heartbeat_reject", e.reason)
            return
        self.diag.count("heartbeats")
        ev = self.link.heartbeat(self.now_s())
        if ev == "regained":
            self.diag.event(OK, "ground link regained")
        elif ev == "connected":
            self.diag.event(OK, "ground station connected")
        self.diag.status(OK, "ground link ok")

    def _handle_cmd(self, q, key_cmd: str, payload: bytes) -> None:
        d = self.gate.process(payload, key_cmd, self.wall_s(), self.steady_s(), self.view())
        if not d.accepted:
            self.diag.count("commands_rejected")
            self.diag.set("last_reject", f"{d.cmd}: {d.reason}")
            self.get_logger().warning(f"command {d.cmd!r} rejected: {d.reason}")
            self._reply(q, d, "validation")
            return
        cli = self.arm_cli if d.service == "arm" else self.mission_cli
        if not cli.service_is_ready():
            d.accepted, d.reason = False, f"service {cli.srv_name} unavailable"
            self.diag.count("commands_rejected")
            self._reply(q, d, "service")
            return
        if d.service == "arm":
            req = self._Arm.Request(arm=bool(d.request["arm"]), force=False)
        else:
            req = self._SetMissionMode.Request(mode=d.request["mode"], goal=[float(v) for v in d.request["goal"]])
        fut = cli.call_async(req)
        entry = [fut, q, d, self.steady_s() + self.p.commands.service_timeout_s, cli]
        self._pending.append(entry)
        fut.add_done_callback(lambda f, e=entry: self._on_service_done(e))

    def _on_service_done(self, entry) -> None:
        if entry not in self._pending:
            return
        self._pending.remove(entry)
        fut, q, d = entry[0], entry[1], entry[2]
        try:
            res = fut.result()
        except Exception as e:
            d.accepted, d.reason = False, f"service call failed: {e!r}"
            self._reply(q, d, "service")
            return
        d.accepted = bool(res.success)
        d.reason = res.message or ("ok" if res.success else "refused by the vehicle")
        state = getattr(res, "state", "")
        self.diag.count("commands_accepted" if d.accepted else "commands_refused_onboard")
        self.get_logger().info(f"command {d.cmd!r} → {d.service}: success={res.success} {res.message!r}")
        self._reply(q, d, "service", state)

    def _reply(self, q, d: core.Decision, stage: str, state: str = "") -> None:
        body = {"vehicle": self.prefix, "sender": "bridge", "channel": "reply", "cmd": d.cmd or "",
                "seq": int(d.seq), "t": self.wall_s(), "args": {},
                "accepted": bool(d.accepted), "reason": d.reason, "stage": stage, "state": state}
        try:
            q.reply(q.key_expr, core.seal(self._secret, body), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as e:
            self.diag.count("reply_errors")
            self.get_logger().warning(f"reply failed: {e!r}")
        finally:
            try:
                q.drop()
            except Exception:
                pass

    def _tick(self) -> None:
        self._drain()
        now_st = self.steady_s()
        for entry in list(self._pending):
            if now_st > entry[3]:
                self._pending.remove(entry)
                entry[4].remove_pending_request(entry[0])
                d = entry[2]
                d.accepted, d.reason = False, f"no answer from {entry[4].srv_name} within " \
                                              f"{self.p.commands.service_timeout_s:g} s"
                self._reply(entry[1], d, "service")
        view = self.view()
        event, action = self.link.tick(self.now_s(), view.flying)
        if event == "lost":
            self.diag.count("link_losses")
            self.diag.event(WARN, f"ground link lost (no heartbeat for {self.p.link.timeout_s:g} s); "
                                  f"policy {self.p.link.policy}" + ("" if view.flying else " (vehicle on the ground)"))
            self.diag.status(WARN, "ground link lost")
        if action is not None and self._policy_future is None and self.mission_cli.service_is_ready():
            req = self._SetMissionMode.Request(mode=action, goal=[0.0] * 4)
            self._policy_future = self.mission_cli.call_async(req)
            self._policy_future.add_done_callback(self._on_policy_done)
        self.diag.set("link", self.link.state)
        self.diag.set("heartbeat_age_s", f"{self.link.age(self.now_s()):.2f}")

    def _on_policy_done(self, fut) -> None:
        self._policy_future = None
        try:
            res = fut.result()
        except Exception as e:
            self.diag.event(ERROR, f"link-loss policy {self.p.link.policy}: call failed ({e!r})")
            return
        if res.success:
            self.link.delivered()
            self.diag.event(WARN, f"link-loss policy {self.p.link.policy} sent to the mission: {res.message}")
        else:
            self.diag.event(ERROR, f"link-loss policy {self.p.link.policy} refused by the mission: {res.message}")

    # ------------------------------------------------------------ status
    def _status_bytes(self) -> bytes:
        now = self.now_s()
        return json.dumps({
            "vehicle": self.prefix, "t": self.wall_s(), "link": self.link.state,
            "heartbeat_age_s": round(self.link.age(now), 3) if self.link.state != "never" else None,
            "policy": self.p.link.policy, "link_losses": self.link.losses,
            "commands_accepted": self.gate.accepted, "commands_rejected": dict(self.gate.rejected),
            "forwarded": {t.name: t.forwarded for t in self.topics.values() if t.pub is not None},
        }).encode()

    def _publish_status(self) -> None:
        if self._closed:
            return
        try:
            self._status_pub.put(self._status_bytes())
        except zenoh.ZError:
            self.diag.count("zenoh_put_errors")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for entry in self._pending:
            try:
                entry[1].drop()
            except Exception:
                pass
        self._pending.clear()
        try:
            self.z.close()
        except Exception:
            pass


def main(argv=None):
    return run_node(BridgeNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
