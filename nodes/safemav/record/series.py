"""Read a recording into numpy arrays per topic — a pure core (no rclpy; mcap + mcap_ros2 decoder).

``load_series(path, topics)`` → ``{topic: {field: np.ndarray}}``.  Every topic has ``t`` (header
stamp in s, or the log time when the type has no header or the stamp is zero), ``t_log`` (receive
time, s) and the fields of its type:

| type | fields |
|---|---|
| nav_msgs/Odometry | position (N,3), orientation (N,4 xyzw), velocity (N,3), angular_velocity (N,3) |
| geometry_msgs/PoseStamped | position, orientation |
| trajectory_msgs/MultiDOFJointTrajectory | position, orientation, velocity (first point = current reference), n_points |
| nav_msgs/Path | paths (object array of (M,3)), path_t (object array of (M,) stamps, s), orientations (object, (M,4)) |
| safemav_interfaces/MotorHealth | health, health_lower, health_upper, thrust_est_n (N,6), failed (N,6 bool) |
| safemav_interfaces/MotorCommands | thrust_n (N,6), reversed, failed (bool), wrench_cmd, wrench_achieved (N,4), saturated |
| safemav_interfaces/SolverStats | solve_time_ms, deadline_ms, iterations, cost, fallback, deadline_missed, status |
| geometry_msgs/WrenchStamped | force (N,3), torque (N,3) |
| sensor_msgs/Imu | angular_velocity, linear_acceleration (N,3), orientation (N,4) |
| safemav_interfaces/AttitudeThrust | orientation (N,4), thrust_n |
| safemav_interfaces/MissionState | state, mission (object arrays of str) |
| sensor_msgs/BatteryState | voltage, current |
| other | t, t_log only |
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _v3(v):
    return (v.x, v.y, v.z)


def _q(q):
    return (q.x, q.y, q.z, q.w)


def _stamp_s(m) -> float:
    st = m.header.stamp
    return st.sec + 1e-9 * st.nanosec


def _odometry(m):
    p = m.pose.pose
    return {"position": _v3(p.position), "orientation": _q(p.orientation),
            "velocity": _v3(m.twist.twist.linear), "angular_velocity": _v3(m.twist.twist.angular)}


def _pose(m):
    return {"position": _v3(m.pose.position), "orientation": _q(m.pose.orientation)}


def _trajectory(m):
    nan3, nan4 = (np.nan,) * 3, (np.nan,) * 4
    if not m.points or not m.points[0].transforms:
        return {"position": nan3, "orientation": nan4, "velocity": nan3, "n_points": len(m.points)}
    pt = m.points[0]
    tr = pt.transforms[0]
    vel = _v3(pt.velocities[0].linear) if pt.velocities else nan3
    return {"position": _v3(tr.translation), "orientation": _q(tr.rotation), "velocity": vel,
            "n_points": len(m.points)}


def _path(m):
    pos = np.array([_v3(ps.pose.position) for ps in m.poses], dtype=float).reshape(-1, 3)
    ori = np.array([_q(ps.pose.orientation) for ps in m.poses], dtype=float).reshape(-1, 4)
    ts = np.array([_stamp_s(ps) for ps in m.poses], dtype=float)
    return {"paths": pos, "path_t": ts, "orientations": ori}


def _health(m):
    return {"health": tuple(m.health), "health_lower": tuple(m.health_lower),
            "health_upper": tuple(m.health_upper), "thrust_est_n": tuple(m.thrust_est_n),
            "failed": tuple(bool(x) for x in m.failed)}


def _commands(m):
    return {"thrust_n": tuple(m.thrust_n), "reversed": tuple(bool(x) for x in m.reversed),
            "failed": tuple(bool(x) for x in m.failed), "wrench_cmd": tuple(m.wrench_cmd),
            "wrench_achieved": tuple(m.wrench_achieved), "saturated": bool(m.saturated)}


def _stats(m):
    return {"solve_time_ms": m.solve_time_ms, "deadline_ms": m.deadline_ms, "iterations": m.iterations,
            "cost": m.cost, "fallback": bool(m.fallback), "deadline_missed": bool(m.deadline_missed),
            "status": m.status}


def _wrench(m):
    return {"force": _v3(m.wrench.force), "torque": _v3(m.wrench.torque)}


def _imu(m):
    return {"angular_velocity": _v3(m.angular_velocity), "linear_acceleration": _v3(m.linear_acceleration),
            "orientation": _q(m.orientation)}


def _attitude(m):
    return {"orientation": _q(m.q_wb), "thrust_n": m.thrust_n}


def _mission(m):
    return {"state": m.state, "mission": m.mission}


def _battery(m):
    return {"voltage": m.voltage, "current": m.current}


EXTRACTORS = {
    "nav_msgs/msg/Odometry": _odometry,
    "geometry_msgs/msg/PoseStamped": _pose,
    "trajectory_msgs/msg/MultiDOFJointTrajectory": _trajectory,
    "nav_msgs/msg/Path": _path,
    "safemav_interfaces/msg/MotorHealth": _health,
    "safemav_interfaces/msg/MotorCommands": _commands,
    "safemav_interfaces/msg/SolverStats": _stats,
    "geometry_msgs/msg/WrenchStamped": _wrench,
    "sensor_msgs/msg/Imu": _imu,
    "safemav_interfaces/msg/AttitudeThrust": _attitude,
    "safemav_interfaces/msg/MissionState": _mission,
    "sensor_msgs/msg/BatteryState": _battery,
}
_OBJECT_FIELDS = {"paths", "path_t", "orientations", "status", "state", "mission"}


def _norm_type(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) in (2, 3) else name


def topic_types(path: str | Path) -> dict[str, str]:
    """``{topic: pkg/msg/Type}`` of a recording (from its summary)."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    if s is None:
        return {}
    return {c.topic: _norm_type(s.schemas[c.schema_id].name) if c.schema_id in s.schemas else ""
            for c in s.channels.values()}


def bag_files(path: str | Path) -> list[Path]:
    """The MCAP files of a recording: the file itself, or a bag directory's files in split order
    (``metadata.yaml`` order when present, else ``<name>_<i>.mcap`` by index)."""
    p = Path(path)
    if not p.is_dir():
        return [p]
    meta = p / "metadata.yaml"
    if meta.is_file():
        import yaml
        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
            files = [p / f for f in info.get("relative_file_paths", [])]
            if files and all(f.is_file() for f in files):
                return files
        except (yaml.YAMLError, AttributeError):
            pass

    def index(f: Path):
        tail = f.stem.rsplit("_", 1)[-1]
        return (0, int(tail), f.name) if tail.isdigit() else (1, 0, f.name)
    return sorted(p.glob("*.mcap"), key=index)


def load_series(path: str | Path, topics: list[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Decode ``topics`` (default: every topic) of a recording into per-field numpy arrays.

    ``path`` is an MCAP file or a bag directory (its split files are read in order).  Topics
    absent from the recording are absent from the result.  Rows are in log-time order per file.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    rows: dict[str, dict[str, list]] = {}
    files = bag_files(path)
    if not files:
        raise ValueError(f"{path}: no .mcap files")
    from .bag import readable
    for fpath in files:
        with open(readable(fpath), "rb") as f:        # a killed recorder's file: its recovered copy
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            try:
                reader.get_summary()
            except McapError as e:
                raise ValueError(f"{fpath}: unreadable summary ({e}) — run `safemav mcap recover {fpath}` first") from None
            for schema, channel, msg, dec in reader.iter_decoded_messages(topics=topics, log_time_order=True):
                typ = _norm_type(schema.name) if schema is not None else ""
                r = rows.setdefault(channel.topic, {"t": [], "t_log": []})
                t_log = msg.log_time * 1e-9
                t = t_log
                if hasattr(dec, "header"):
                    ts = _stamp_s(dec)
                    if ts > 0:
                        t = ts
                r["t"].append(t)
                r["t_log"].append(t_log)
                ex = EXTRACTORS.get(typ)
                if ex is None:
                    continue
                for k, v in ex(dec).items():
                    r.setdefault(k, []).append(v)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, r in rows.items():
        d = {}
        for k, v in r.items():
            if k in _OBJECT_FIELDS:
                arr = np.empty(len(v), dtype=object)
                arr[:] = v
                d[k] = arr
            else:
                d[k] = np.asarray(v)
        out[topic] = d
    return out
