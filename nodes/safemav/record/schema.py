"""ROS 2 message definitions for MCAP (`ros2msg` schema encoding) — a pure core (no rclpy).

The MCAP ROS 2 profile stores, per channel, the full text of the message definition followed by
every nested definition it depends on, each introduced by a separator line of 80 ``=`` and a
``MSG: pkg/Type`` line (the format rosbag2 writes and mcap_ros2 / rosbags parse)::

    std_msgs/Header header
    geometry_msgs/PoseWithCovariance pose
    ================================================================================
    MSG: std_msgs/Header
    builtin_interfaces/Time stamp
    string frame_id
    ...

The ``.msg`` files are found under ``<prefix>/share/<pkg>/msg/`` where the prefixes are the
ament index (``AMENT_PREFIX_PATH``), the Python environment and the prefix in which the message's
Python package is installed (``<prefix>/lib/pythonX.Y/site-packages/<pkg>``).
"""
from __future__ import annotations

import importlib.util
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

SEPARATOR = "=" * 80

PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
    "time", "duration",  # ROS 1 builtins, mapped by parsers; never nested files
})


class SchemaError(LookupError):
    """A message definition (or one of its dependencies) cannot be found or parsed."""


def normalize_type(type_name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` → ``(pkg, Type)``."""
    parts = type_name.strip().split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise SchemaError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


def search_prefixes(extra: list[str | Path] | None = None) -> list[Path]:
    """Install prefixes that may hold ``share/<pkg>/msg``: extra, ament index, this interpreter."""
    out: list[Path] = [Path(p) for p in (extra or [])]
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        out += [Path(p) for p in os.environ.get(var, "").split(os.pathsep) if p]
    out += [Path(sys.prefix)]
    seen, uniq = set(), []
    for p in out:
        if p not in seen:
            seen.add(p)
            uniq.append(p)
    return uniq


def _prefix_of_python_package(pkg: str) -> list[Path]:
    """Prefixes derived from where the message's Python package lives (…/lib/pythonX.Y/site-packages/pkg)."""
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        return []
    if spec is None or not spec.submodule_search_locations:
        return []
    out = []
    for loc in spec.submodule_search_locations:
        p = Path(loc).resolve()
        for parent in p.parents:
            if parent.name == "lib" or parent.name.startswith("python"):
                continue
            if (parent / "share" / pkg).is_dir():
                out.append(parent)
                break
    return out


def find_msg_file(pkg: str, name: str, prefixes: list[str | Path] | None = None) -> Path:
    """Path of ``<prefix>/share/<pkg>/msg/<name>.msg`` (first prefix that has it)."""
    if prefixes is None:
        cands = search_prefixes() + _prefix_of_python_package(pkg)
    else:
        cands = [Path(p) for p in prefixes]
    for prefix in cands:
        f = prefix / "share" / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f
    raise SchemaError(f"message definition {pkg}/msg/{name} not found (looked in "
                      f"{', '.join(str(Path(p) / 'share' / pkg / 'msg') for p in cands) or 'nothing'})")


_FIELD_RE = re.compile(r"^\s*([A-Za-z][\w/]*)(?:<=\d+)?(\[[^\]]*\])?\s+([A-Za-z]\w*)(.*)$")


def field_types(text: str) -> list[tuple[str, str]]:
    """``[(type, name), …]`` of the fields (constants excluded) of one ``.msg`` text, in order.

    Array suffixes and bounded-string markers are stripped: ``string<=5[3] s`` → ``("string", "s")``.
    """
    out = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _FIELD_RE.match(line)
        if not m:
            raise SchemaError(f"cannot parse message line {raw!r}")
        typ, name, rest = m.group(1), m.group(3), m.group(4).strip()
        if rest.startswith("="):  # constant: TYPE NAME=VALUE
            continue
        out.append((typ, name))
    return out


def resolve_type(typ: str, context_pkg: str) -> str | None:
    """Full ``pkg/Type`` of a field type seen in a definition of ``context_pkg``; None for primitives."""
    if typ in PRIMITIVES:
        return None
    if "/" in typ:
        pkg, name = normalize_type(typ)
        return f"{pkg}/{name}"
    if typ == "Header":
        return "std_msgs/Header"
    return f"{context_pkg}/{typ}"


def dependencies(type_name: str, prefixes: list[str | Path] | None = None) -> list[tuple[str, str]]:
    """``[(pkg/Type, text), …]``: the type itself first, then every nested type once (depth first)."""
    return list(_dependencies(_key(type_name), _prefix_key(prefixes)))


def _key(type_name: str) -> str:
    pkg, name = normalize_type(type_name)
    return f"{pkg}/{name}"


def _prefix_key(prefixes):
    return None if prefixes is None else tuple(str(p) for p in prefixes)


@lru_cache(maxsize=512)
def _dependencies(key: str, prefixes: tuple | None) -> tuple:
    order: list[tuple[str, str]] = []
    seen: set[str] = set()

    def visit(k: str, stack: tuple):
        if k in seen:
            return
        if k in stack:
            raise SchemaError(f"recursive message definition: {' -> '.join(stack + (k,))}")
        pkg, name = k.split("/")
        text = find_msg_file(pkg, name, None if prefixes is None else list(prefixes)).read_text()
        seen.add(k)
        order.append((k, text))
        for typ, _ in field_types(text):
            dep = resolve_type(typ, pkg)
            if dep is not None:
                visit(dep, stack + (k,))

    visit(key, ())
    return tuple(order)


def ros2msg_schema(type_name: str, prefixes: list[str | Path] | None = None) -> str:
    """Full ``ros2msg`` schema text of ``type_name`` (``pkg/msg/Type``) with all nested definitions."""
    deps = dependencies(type_name, prefixes)
    parts = [deps[0][1].rstrip("\n")]
    for k, text in deps[1:]:
        parts.append(f"{SEPARATOR}\nMSG: {k}\n{text.rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def schema_name(type_name: str) -> str:
    """The MCAP schema name rosbag2 uses: ``pkg/msg/Type``."""
    pkg, name = normalize_type(type_name)
    return f"{pkg}/msg/{name}"


def has_header_first(type_name: str, prefixes: list[str | Path] | None = None) -> bool:
    """True if the first field is a ``std_msgs/Header`` (its stamp is the first 8 CDR bytes)."""
    deps = dependencies(type_name, prefixes)
    pkg = deps[0][0].split("/")[0]
    fields = field_types(deps[0][1])
    return bool(fields) and resolve_type(fields[0][0], pkg) == "std_msgs/Header"


def header_stamp_ns(cdr: bytes | memoryview) -> int | None:
    """Header stamp (ns) of a CDR-serialised message whose first field is a std_msgs/Header.

    CDR: 4-byte encapsulation header (byte 1: 0 = big, 1 = little endian), then int32 sec and
    uint32 nanosec.  Returns None when the payload is too short or the encapsulation unknown.
    """
    if len(cdr) < 12:
        return None
    kind = cdr[1]
    if kind not in (0, 1):
        return None
    order = "little" if kind == 1 else "big"
    sec = int.from_bytes(cdr[4:8], order, signed=True)
    nsec = int.from_bytes(cdr[8:12], order, signed=False)
    if nsec >= 1_000_000_000:
        return None
    t = sec * 1_000_000_000 + nsec
    return t if t >= 0 else None


# ----------------------------------------------------------------------------- QoS metadata

_INF_SEC, _INF_NSEC = 2147483647, 4294967295


def qos_profiles_yaml(profiles: list[dict]) -> str:
    """rosbag2's ``offered_qos_profiles`` channel metadata (a YAML list) from plain dicts.

    Each dict: history, depth, reliability, durability, liveliness (integers as in rmw);
    deadline/lifespan/liveliness_lease_duration as (sec, nsec) or None (= infinite).
    """
    lines = []
    for p in profiles:
        lines.append(f"- history: {int(p.get('history', 1))}")
        lines.append(f"  depth: {int(p.get('depth', 0))}")
        lines.append(f"  reliability: {int(p.get('reliability', 1))}")
        lines.append(f"  durability: {int(p.get('durability', 2))}")
        for key in ("deadline", "lifespan"):
            sec, nsec = p.get(key) or (_INF_SEC, _INF_NSEC)
            lines += [f"  {key}:", f"    sec: {int(sec)}", f"    nsec: {int(nsec)}"]
        lines.append(f"  liveliness: {int(p.get('liveliness', 1))}")
        sec, nsec = p.get("liveliness_lease_duration") or (_INF_SEC, _INF_NSEC)
        lines += ["  liveliness_lease_duration:", f"    sec: {int(sec)}", f"    nsec: {int(nsec)}"]
        lines.append(f"  avoid_ros_namespace_conventions: {'true' if p.get('avoid_ros_namespace_conventions') else 'false'}")
    return "\n".join(lines) + ("\n" if lines else "")


def parse_qos_profiles(text: str) -> list[dict]:
    """Inverse of :func:`qos_profiles_yaml` (history/depth/reliability/durability/liveliness)."""
    import yaml
    try:
        items = yaml.safe_load(text) or []
    except yaml.YAMLError:
        return []
    out = []
    for it in items if isinstance(items, list) else []:
        if not isinstance(it, dict):
            continue
        d = {}
        for k in ("history", "depth", "reliability", "durability", "liveliness"):
            v = it.get(k)
            if isinstance(v, int):
                d[k] = v
            elif isinstance(v, str):
                d[k] = {"keep_last": 1, "keep_all": 2, "reliable": 1, "best_effort": 2,
                        "transient_local": 1, "volatile": 2, "automatic": 1}.get(v.lower(), 0)
        out.append(d)
    return out
