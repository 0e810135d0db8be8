"""ROS message helpers shared by the bridge node and the ground station (no node, no executor)."""
from __future__ import annotations

import array
import importlib
import math

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

_TYPES: dict[str, type] = {}


def msg_type(name: str) -> type:
    """``"nav_msgs/msg/Odometry"`` → the message class (cached)."""
    t = _TYPES.get(name)
    if t is None:
        pkg, kind, cls = name.split("/")
        t = getattr(importlib.import_module(f"{pkg}.{kind}"), cls)
        _TYPES[name] = t
    return t


def decode(raw: bytes, type_name: str):
    """CDR bytes → message (raises on malformed bytes)."""
    return deserialize_message(bytes(raw), msg_type(type_name))


def encode(msg) -> bytes:
    return serialize_message(msg)


def to_dict(msg, max_bytes: int = 64):
    """Message → JSON-able dict. Byte/uint8 arrays longer than ``max_bytes`` become {"len": n};
    non-finite floats become None (JSON has no NaN)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_dict(getattr(msg, f), max_bytes) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (bytes, bytearray, memoryview)):
        b = bytes(msg)
        return {"len": len(b)} if len(b) > max_bytes else list(b)
    if isinstance(msg, array.array):
        if msg.typecode in "bB" and len(msg) > max_bytes:
            return {"len": len(msg)}
        return [to_dict(v, max_bytes) for v in msg.tolist()]
    if isinstance(msg, np.ndarray):
        if msg.dtype == np.uint8 and msg.size > max_bytes:
            return {"len": int(msg.size)}
        return [to_dict(v, max_bytes) for v in msg.tolist()]
    if isinstance(msg, (list, tuple)):
        if len(msg) > max_bytes and all(isinstance(v, int) for v in msg[:4]):
            return {"len": len(msg)}
        return [to_dict(v, max_bytes) for v in msg]
    if isinstance(msg, float):
        return msg if math.isfinite(msg) else None
    if isinstance(msg, (np.floating,)):
        v = float(msg)
        return v if math.isfinite(v) else None
    if isinstance(msg, np.integer):
        return int(msg)
    return msg


def decimate_image(raw: bytes, k: int) -> bytes:
    """Keep every k-th row and column of a sensor_msgs/Image (raw CDR in and out).
    Raises ValueError for images whose layout is inconsistent."""
    img = decode(raw, "sensor_msgs/msg/Image")
    if k <= 1:
        return raw
    h, w, step = int(img.height), int(img.width), int(img.step)
    data = np.frombuffer(bytes(img.data), dtype=np.uint8)
    if h <= 0 or w <= 0 or step <= 0 or data.size != h * step or step < w:
        raise ValueError(f"inconsistent image {w}x{h} step {step} with {data.size} bytes")
    bpp = step // w
    if bpp <= 0 or bpp * w > step:
        raise ValueError(f"inconsistent image {w}x{h} step {step}")
    px = data.reshape(h, step)[::k, : bpp * w].reshape(-1, w, bpp)[:, ::k, :]
    img.height, img.width = int(px.shape[0]), int(px.shape[1])
    img.step = int(px.shape[1] * bpp)
    img.data = np.ascontiguousarray(px).tobytes()
    return encode(img)
