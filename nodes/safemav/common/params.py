"""Typed, validated parameters loaded from ROS 2 parameter YAML files.

A parameter schema is a frozen dataclass whose fields carry a :func:`spec` (range, choices,
length, unit, doc, whether the value is an assumption).  Nested dataclasses are sections, so
``Vehicle.propulsion.k_T_pos`` is the ROS parameter ``vehicle.propulsion.k_T_pos``.

Files are standard ROS 2 parameter files::

    /**:                      # applies to every node
      ros__parameters:
        vehicle: {mass_kg: 1.871}
    nmpc:                     # applies to the node named nmpc
      ros__parameters:
        horizon_steps: 200

Every value is checked when the object is built; the first problem raises :class:`ParamError`
whose message is one line: ``FILE: KEY = VALUE: what is allowed``.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Any, Sequence

import yaml


class ParamError(ValueError):
    """One bad parameter: the message names the source file, the key, the value and the rule."""

    def __init__(self, source: str, key: str, value: Any, allowed: str):
        self.source, self.key, self.value, self.allowed = source, key, value, allowed
        super().__init__(f"{source}: {key} = {value!r}: {allowed}")


def spec(*, lo=None, hi=None, gt=None, lt=None, choices=None, length=None, unit: str = "",
         doc: str = "", assumed: bool = False) -> dict:
    """Field metadata: bounds (inclusive lo/hi, exclusive gt/lt), choices, list length."""
    return {"lo": lo, "hi": hi, "gt": gt, "lt": lt, "choices": choices, "length": length,
            "unit": unit, "doc": doc, "assumed": assumed}


def param(default, **kw):
    """A dataclass field with a default and a :func:`spec`."""
    if isinstance(default, (list, dict)):
        d = default
        return dataclasses.field(default_factory=lambda: type(d)(d), metadata=spec(**kw))
    return dataclasses.field(default=default, metadata=spec(**kw))


def section(cls):
    """A nested section field (its own defaults)."""
    return dataclasses.field(default_factory=cls)


# ---------------------------------------------------------------- values and their sources

Flat = dict  # key -> (value, source)


def flatten(tree: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def read_file(path: str | Path, node_name: str | None = None) -> Flat:
    """Parameters that ``node_name`` gets from one ROS 2 parameter file (``/**`` then its own)."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ParamError(src, "<file>", None, f"cannot be read ({e.strerror})") from None
    try:
        doc = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "?"
        raise ParamError(src, "<file>", where, f"is not valid YAML ({getattr(e, 'problem', e)})") from None
    if not isinstance(doc, dict):
        raise ParamError(src, "<file>", type(doc).__name__, "must be a mapping of node names")
    out: Flat = {}
    for node_key in ("/**", node_name):
        if node_key is None or node_key not in doc:
            continue
        ksrc = f"{src} [/**]" if node_key == "/**" else src
        block = doc[node_key]
        if not isinstance(block, dict) or "ros__parameters" not in block:
            raise ParamError(src, str(node_key), block, "must contain a 'ros__parameters' mapping")
        params = block["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ParamError(src, f"{node_key}.ros__parameters", params, "must be a mapping")
        for k, v in flatten(params).items():
            out[k] = (v, ksrc)
    return out


def nodes_in_file(path: str | Path) -> list[str]:
    doc = yaml.safe_load(Path(path).read_text()) or {}
    return [k for k in doc if k != "/**"]


def parse_set(expr: str) -> tuple[str, str, Any]:
    """``node.key.sub=value`` → (node, "key.sub", value parsed as YAML)."""
    if "=" not in expr or "." not in expr.split("=", 1)[0]:
        raise ParamError("--set", expr, None, "must look like node.key=value")
    lhs, rhs = expr.split("=", 1)
    node, key = lhs.split(".", 1)
    try:
        value = yaml.safe_load(rhs) if rhs != "" else ""
    except yaml.YAMLError:
        value = rhs
    return node.strip(), key.strip(), value


def collect(files: list[str | Path], node_name: str, sets: Sequence[str] = ()) -> Flat:
    """Merge files in order, then ``--set`` overrides addressed to this node (or ``*``)."""
    flat: Flat = {}
    for f in files:
        flat.update(read_file(f, node_name))
    for expr in sets:
        node, key, value = parse_set(expr)
        if node in (node_name, "*"):
            flat[key] = (value, f"--set {expr}")
    return flat


# ---------------------------------------------------------------- building a schema object

def _check_scalar(typ, value, key, src, meta):
    if typ is bool:
        if not isinstance(value, bool):
            raise ParamError(src, key, value, "must be true or false")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(src, key, value, "must be an integer" + _range_text(meta))
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(src, key, value, "must be a number" + _range_text(meta))
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(src, key, value, "must be finite" + _range_text(meta))
    elif typ is str:
        if not isinstance(value, str):
            raise ParamError(src, key, value, "must be a string")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ParamError(src, key, value, f"must be one of {', '.join(map(str, choices))}")
    if typ in (int, float):
        lo, hi, gt, lt = meta.get("lo"), meta.get("hi"), meta.get("gt"), meta.get("lt")
        if (lo is not None and value < lo) or (hi is not None and value > hi) or \
           (gt is not None and value <= gt) or (lt is not None and value >= lt):
            raise ParamError(src, key, value, "must be" + _range_text(meta))
    return value


def _range_text(meta, lead=" ") -> str:
    parts = []
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']}")
    if meta.get("lo") is not None:
        parts.append(f">= {meta['lo']}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']}")
    if meta.get("hi") is not None:
        parts.append(f"<= {meta['hi']}")
    if not parts:
        return ""
    return lead + " and ".join(parts) + (f" {meta['unit']}" if meta.get("unit") else "")


def _check(typ, value, key, src, meta):
    origin = typing.get_origin(typ)
    if origin in (list, tuple):
        args = typing.get_args(typ)
        elem = args[0] if args else float
        if not isinstance(value, (list, tuple)):
            raise ParamError(src, key, value, f"must be a list of {elem.__name__}")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ParamError(src, key, value, f"must have exactly {n} elements")
        return tuple(_check_scalar(elem, v, f"{key}[{i}]", src, meta) for i, v in enumerate(value))
    return _check_scalar(typ, value, key, src, meta)


def build(cls, flat: Flat, prefix: str = "", strict: bool = True, default_source: str = "defaults"):
    """Build and validate ``cls`` from flat (value, source) pairs; unknown keys are errors."""
    obj = _build(cls, flat, prefix, default_source)
    if strict:
        known = set(keys(cls, prefix))
        for k, (v, src) in flat.items():
            # keys every node gets (the /** block) need not all be parameters of this node
            if k.startswith(prefix) and k not in known and not src.endswith("[/**]"):
                close = [x for x in known if x.rsplit(".", 1)[-1] == k.rsplit(".", 1)[-1]]
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise ParamError(src, k, v, f"is not a parameter of this node{hint}")
    return obj


def _build(cls, flat, prefix, default_source):
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            kwargs[f.name] = _build(typ, flat, key + ".", default_source)
            continue
        if key in flat:
            value, src = flat[key]
        elif f.default is not dataclasses.MISSING:
            value, src = f.default, default_source
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            value, src = f.default_factory(), default_source  # type: ignore[misc]
        else:
            raise ParamError(default_source, key, None, "is required but missing")
        kwargs[f.name] = _check(typ, value, key, src, f.metadata or {})
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ParamError:
            raise
        except ValueError as e:
            srcs = sorted({s for k, (_, s) in flat.items() if k.startswith(prefix)}) or [default_source]
            raise ParamError(",".join(srcs), prefix.rstrip(".") or cls.__name__, "(section)", str(e)) from None
    return obj


def keys(cls, prefix: str = "") -> list[str]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            out.extend(keys(typ, prefix + f.name + "."))
        else:
            out.append(prefix + f.name)
    return out


def to_flat(obj, prefix: str = "") -> dict:
    """Dotted key → plain value (lists for tuples), e.g. for declaring ROS parameters."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out.update(to_flat(v, prefix + f.name + "."))
        else:
            out[prefix + f.name] = list(v) if isinstance(v, tuple) else v
    return out


def load(cls, files: list[str | Path], node_name: str, sets: Sequence[str] = ()):
    """The usual path: files + overrides for one node → validated ``cls``."""
    return build(cls, collect(files, node_name, sets))
