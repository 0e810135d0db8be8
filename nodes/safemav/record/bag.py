"""MCAP bag writing (ROS 2 profile) and crash recovery — a pure core (no rclpy, no clock, no thread).

:class:`BagWriter` takes raw CDR payloads with their times (given by the caller), writes chunked,
compressed MCAP files and splits them by size or duration: a path ending in ``.mcap`` gives
``X.mcap``, ``X_1.mcap``, ``X_2.mcap`` …; any other path is a rosbag2-style directory
(``<dir>/<dirname>_<i>.mcap``).  Every chunk goes to the operating system as soon as it is complete (the file is
unbuffered; optional fsync), and :meth:`BagWriter.tick` closes a chunk once its first message is
``chunk_max_age_s`` old, so a killed recorder loses at most the last unfinished chunk.

:func:`recover` rebuilds a readable file (summary, indexes, footer) from a truncated one.
"""
from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.writer import CompressionType, Writer

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
LIBRARY = "safemav-recorder"

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class _UnbufferedFile:
    """A write-only file whose ``write`` goes straight to the OS (no user-space buffer to lose)."""

    def __init__(self, path: Path, fsync: bool):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.pos = 0
        self.do_fsync = fsync

    def write(self, data) -> int:
        mv = memoryview(data)
        n = 0
        while n < len(mv):
            n += os.write(self.fd, mv[n:])
        self.pos += n
        return n

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        if self.do_fsync:
            os.fsync(self.fd)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


@dataclass
class TopicInfo:
    topic: str
    type_name: str        # pkg/msg/Type
    schema_text: str      # ros2msg text with nested definitions
    qos_yaml: str = ""    # offered_qos_profiles
    count: int = 0


@dataclass
class WriterConfig:
    compression: str = "zstd"
    chunk_size_bytes: int = 262144
    chunk_max_age_s: float = 0.5
    split_bytes: int = 0
    split_duration_s: float = 0.0
    fsync: bool = False

    @classmethod
    def from_params(cls, p) -> "WriterConfig":
        return cls(compression=p.compression, chunk_size_bytes=p.chunk_size_bytes,
                   chunk_max_age_s=p.chunk_max_age_s, split_bytes=p.split_bytes,
                   split_duration_s=p.split_duration_s, fsync=p.fsync)


class BagWriter:
    """Writes messages of registered topics into ``X.mcap, X_1.mcap, …`` or ``dir/dir_<i>.mcap``."""

    def __init__(self, path: str | Path, config: WriterConfig | None = None):
        path = Path(path)
        self.cfg = config or WriterConfig()
        if self.cfg.compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}")
        self.single = path.suffix == ".mcap"
        self.dir = path.parent if self.single else path
        self.name = path.stem if self.single else (path.name or "bag")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.files: list[Path] = []
        self.file_stats: list[dict] = []   # per file: messages, start_ns, end_ns
        self.topics: dict[str, TopicInfo] = {}
        self.messages = 0
        self.chunks = 0
        self._w: Writer | None = None
        self._f: _UnbufferedFile | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._chunk_first_ns: int | None = None
        self._file_first_ns: int | None = None
        self._open_next()

    # ------------------------------------------------------------------ files
    @property
    def path(self) -> Path:
        return self.files[-1]

    def _open_next(self) -> None:
        i = len(self.files)
        if self.single:
            path = self.dir / (f"{self.name}.mcap" if i == 0 else f"{self.name}_{i}.mcap")
        else:
            path = self.dir / f"{self.name}_{i}.mcap"
        self._f = _UnbufferedFile(path, self.cfg.fsync)
        self._w = Writer(self._f, chunk_size=self.cfg.chunk_size_bytes,
                         compression=_COMPRESSION[self.cfg.compression])
        self._w.start(profile=PROFILE, library=LIBRARY)
        self.files.append(path)
        self.file_stats.append({"messages": 0, "start_ns": None, "end_ns": None})
        self._schema_ids.clear()
        self._channel_ids.clear()
        self._chunk_first_ns = None
        self._file_first_ns = None
        for info in self.topics.values():
            self._register(info)

    def _finish_file(self) -> None:
        if self._w is not None:
            self._w.finish()
            self._f.flush()
            self._f.close()
            self._w = None

    def _register(self, info: TopicInfo) -> None:
        sid = self._schema_ids.get(info.type_name)
        if sid is None:
            sid = self._w.register_schema(info.type_name, "ros2msg", info.schema_text.encode())
            self._schema_ids[info.type_name] = sid
        meta = {"offered_qos_profiles": info.qos_yaml} if info.qos_yaml else {}
        self._channel_ids[info.topic] = self._w.register_channel(info.topic, "cdr", sid, meta)

    # ------------------------------------------------------------------ API
    def add_topic(self, topic: str, type_name: str, schema_text: str, qos_yaml: str = "") -> None:
        """Register a topic (idempotent for the same type; a new type for a known topic is refused)."""
        old = self.topics.get(topic)
        if old is not None:
            if old.type_name != type_name:
                raise ValueError(f"{topic}: already recorded as {old.type_name}, not {type_name}")
            return
        info = TopicInfo(topic, type_name, schema_text, qos_yaml)
        self.topics[topic] = info
        self._seq[topic] = 0
        self._register(info)

    def write(self, topic: str, data: bytes, log_ns: int, publish_ns: int | None = None,
              now_ns: int | None = None) -> None:
        """Append one serialized message (``log_ns`` = receive time; ``publish_ns`` defaults to it).

        ``now_ns`` is the time on the clock :meth:`tick` is called with (chunk ageing); it defaults
        to ``log_ns`` (a recorder on simulated time passes a steady clock here instead)."""
        cid = self._channel_ids[topic]  # KeyError for an unregistered topic
        if self._split_due(log_ns):
            self._finish_file()
            self._open_next()
            cid = self._channel_ids[topic]
        if self._file_first_ns is None:
            self._file_first_ns = log_ns
        if self._chunk_first_ns is None:
            self._chunk_first_ns = log_ns if now_ns is None else now_ns
        seq = self._seq[topic] = (self._seq[topic] + 1) & 0xFFFFFFFF
        before = self._f.pos
        self._w.add_message(cid, log_time=int(log_ns), data=data,
                            publish_time=int(log_ns if publish_ns is None else publish_ns), sequence=seq)
        self.messages += 1
        fs = self.file_stats[-1]
        fs["messages"] += 1
        fs["start_ns"] = log_ns if fs["start_ns"] is None else min(fs["start_ns"], log_ns)
        fs["end_ns"] = log_ns if fs["end_ns"] is None else max(fs["end_ns"], log_ns)
        self.topics[topic].count += 1
        if self._f.pos != before:  # the writer closed a full chunk
            self._chunk_done()

    def _chunk_done(self) -> None:
        self.chunks += 1
        self._chunk_first_ns = None
        self._f.flush()

    def _split_due(self, log_ns: int) -> bool:
        if self._file_first_ns is None:
            return False
        if self.cfg.split_bytes and self._f.pos >= self.cfg.split_bytes:
            return True
        return bool(self.cfg.split_duration_s) and \
            (log_ns - self._file_first_ns) >= self.cfg.split_duration_s * 1e9

    def tick(self, now_ns: int) -> bool:
        """Close the open chunk if its first message is older than ``chunk_max_age_s``; True if it did."""
        if self._chunk_first_ns is None or self._w is None:
            return False
        if now_ns - self._chunk_first_ns < self.cfg.chunk_max_age_s * 1e9:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Write the open chunk now."""
        if self._w is None or self._chunk_first_ns is None:
            return
        self._w.flush()
        self._chunk_done()

    def close(self) -> list[Path]:
        """Write the last chunk, the summary and the footer; returns the files written."""
        if self._chunk_first_ns is not None:
            self.chunks += 1
        self._finish_file()
        if not self.single:
            import yaml
            (self.dir / "metadata.yaml").write_text(yaml.safe_dump(self.rosbag2_metadata(), sort_keys=False))
        return list(self.files)

    def rosbag2_metadata(self) -> dict:
        """rosbag2's ``metadata.yaml`` content (version 9) describing the files written so far."""
        from .schema import parse_qos_profiles
        starts = [f["start_ns"] for f in self.file_stats if f["start_ns"] is not None]
        ends = [f["end_ns"] for f in self.file_stats if f["end_ns"] is not None]
        t0 = min(starts) if starts else 0
        t1 = max(ends) if ends else 0

        def qos(text):
            out = []
            for q in parse_qos_profiles(text):
                inf = {"sec": 2147483647, "nsec": 4294967295}
                out.append({"history": q.get("history", 1), "depth": q.get("depth", 0),
                            "reliability": q.get("reliability", 1), "durability": q.get("durability", 2),
                            "deadline": dict(inf), "lifespan": dict(inf), "liveliness": q.get("liveliness", 1),
                            "liveliness_lease_duration": dict(inf), "avoid_ros_namespace_conventions": False})
            return out
        return {"rosbag2_bagfile_information": {
            "version": 9, "storage_identifier": "mcap",
            "duration": {"nanoseconds": t1 - t0},
            "starting_time": {"nanoseconds_since_epoch": t0},
            "message_count": self.messages,
            "topics_with_message_count": [
                {"topic_metadata": {"name": i.topic, "type": i.type_name, "serialization_format": "cdr",
                                    "offered_qos_profiles": qos(i.qos_yaml), "type_description_hash": ""},
                 "message_count": i.count} for i in self.topics.values()],
            "compression_format": "", "compression_mode": "",
            "relative_file_paths": [f.name for f in self.files],
            "files": [{"path": f.name,
                       "starting_time": {"nanoseconds_since_epoch": st["start_ns"] or 0},
                       "duration": {"nanoseconds": (st["end_ns"] or 0) - (st["start_ns"] or 0)},
                       "message_count": st["messages"]} for f, st in zip(self.files, self.file_stats)],
            "custom_data": {}, "ros_distro": "jazzy"}}


# ============================================================================ recovery

@dataclass
class RecoverResult:
    source: Path
    output: Path
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    complete: bool = False          # the source had its footer (nothing was missing)
    bytes_read: int = 0
    bytes_total: int = 0
    topics: dict = field(default_factory=dict)   # topic -> messages recovered
    error: str = ""                  # why scanning stopped early ("" at a clean end)

    def as_dict(self) -> dict:
        return {"source": str(self.source), "output": str(self.output), "messages": self.messages,
                "chunks": self.chunks, "bad_chunks": self.bad_chunks, "complete": self.complete,
                "bytes_read": self.bytes_read, "bytes_total": self.bytes_total,
                "bytes_lost": self.bytes_total - self.bytes_read, "topics": self.topics,
                "error": self.error}


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        import zstandard
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(chunk.data)
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError("chunk size mismatch")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def _records(buf: bytes):
    """(opcode, body) of every complete record in ``buf``; stops at the first incomplete one."""
    pos, n = 0, len(buf)
    while pos + 9 <= n:
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        end = pos + 9 + length
        if end > n:
            return
        yield op, buf[pos + 9:end], end
        pos = end


def scan(data: bytes):
    """Yield ``("schema"|"channel"|"message", record)`` from an MCAP byte string, tolerating a
    truncated or corrupt tail.  The final item is ``("end", (bytes_read, complete, bad_chunks, error))``."""
    if not data.startswith(MAGIC):
        yield "end", (0, False, 0, "not an MCAP file (bad magic)")
        return
    pos = len(MAGIC)
    complete, bad, error = False, 0, ""
    good_end = pos
    for op, body, end in _records(memoryview(data)[pos:]):
        body = bytes(body)
        try:
            if op == Opcode.SCHEMA:
                yield "schema", Schema.read(ReadDataStream(io.BytesIO(body)))
            elif op == Opcode.CHANNEL:
                yield "channel", Channel.read(ReadDataStream(io.BytesIO(body)))
            elif op == Opcode.MESSAGE:
                yield "message", Message.read(ReadDataStream(io.BytesIO(body)), len(body))
            elif op == Opcode.CHUNK:
                chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                inner = _decompress(chunk)
                items = []
                for iop, ibody, _ in _records(inner):
                    ibody = bytes(ibody)
                    if iop == Opcode.SCHEMA:
                        items.append(("schema", Schema.read(ReadDataStream(io.BytesIO(ibody)))))
                    elif iop == Opcode.CHANNEL:
                        items.append(("channel", Channel.read(ReadDataStream(io.BytesIO(ibody)))))
                    elif iop == Opcode.MESSAGE:
                        items.append(("message", Message.read(ReadDataStream(io.BytesIO(ibody)), len(ibody))))
                yield "chunk", None
                yield from items
            elif op == Opcode.FOOTER:
                complete = True
                good_end = pos + end
                if data[good_end:good_end + len(MAGIC)] == MAGIC:
                    good_end += len(MAGIC)
                break
        except Exception as e:  # corrupt record: keep what came before it
            bad += op == Opcode.CHUNK
            error = f"corrupt record (opcode 0x{op:02x}) at byte {pos + end - len(body) - 9}: {e}"
            break
        good_end = pos + end
    if not complete and not error:
        if good_end < len(data):
            error = f"truncated record at byte {good_end} ({len(data) - good_end} bytes unreadable)"
        else:  # the cut fell exactly between two records: nothing unreadable, but no footer either
            error = f"no footer: the file ends after a whole record at byte {good_end} (recording was cut)"
    yield "end", (good_end, complete, bad, error)


def recover(path: str | Path, output: str | Path | None = None, compression: str = "zstd") -> RecoverResult:
    """Rebuild a readable MCAP (summary, chunk and message indexes, footer) from ``path``.

    Everything up to the first incomplete or corrupt record is kept.  ``output`` defaults to
    ``<stem>.recovered.mcap`` next to the source.
    """
    src = Path(path)
    out = Path(output) if output is not None else src.with_name(src.stem + ".recovered.mcap")
    if out.resolve() == src.resolve():
        raise ValueError("recover output must differ from its input")
    data = src.read_bytes()
    res = RecoverResult(source=src, output=out, bytes_total=len(data))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    new_schema: dict[int, int] = {}
    new_channel: dict[int, int] = {}
    f = _UnbufferedFile(out, fsync=False)
    w = Writer(f, compression=_COMPRESSION[compression])
    w.start(profile=PROFILE, library=LIBRARY + "/recover")
    try:
        for kind, rec in scan(data):
            if kind == "schema":
                schemas[rec.id] = rec
            elif kind == "channel":
                channels[rec.id] = rec
            elif kind == "chunk":
                res.chunks += 1
            elif kind == "message":
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                if rec.channel_id not in new_channel:
                    sid = 0
                    if ch.schema_id:
                        if ch.schema_id not in new_schema:
                            s = schemas[ch.schema_id]
                            new_schema[ch.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                        sid = new_schema[ch.schema_id]
                    new_channel[rec.channel_id] = w.register_channel(ch.topic, ch.message_encoding, sid,
                                                                     dict(ch.metadata))
                w.add_message(new_channel[rec.channel_id], log_time=rec.log_time, data=rec.data,
                              publish_time=rec.publish_time, sequence=rec.sequence)
                res.messages += 1
                res.topics[ch.topic] = res.topics.get(ch.topic, 0) + 1
            elif kind == "end":
                res.bytes_read, res.complete, res.bad_chunks, res.error = rec
        # channels that never had a message are kept too (their type is still useful)
        for cid, ch in channels.items():
            if cid not in new_channel:
                sid = 0
                if ch.schema_id and ch.schema_id in schemas:
                    if ch.schema_id not in new_schema:
                        s = schemas[ch.schema_id]
                        new_schema[ch.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                    sid = new_schema[ch.schema_id]
                new_channel[cid] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
        w.finish()
    finally:
        f.close()
    return res


def is_complete(path: str | Path) -> bool:
    """The file ends with an MCAP footer and the closing magic (a killed recorder's file does not)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, io.SEEK_END)
            n = f.tell()
            if n < 2 * len(MAGIC) + 9:
                return False
            f.seek(n - len(MAGIC))
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def readable(path: str | Path) -> Path:
    """``path`` if it is a complete MCAP file, else its recovered copy (``<stem>.recovered.mcap`` next to
    it, made once by :func:`recover` and reused while newer than the source): everything a killed
    recorder wrote up to its unfinished chunk, with the summary and indexes a reader needs."""
    src = Path(path)
    if is_complete(src):
        return src
    out = src.with_name(src.stem + ".recovered.mcap")
    if not (out.exists() and out.stat().st_mtime >= src.stat().st_mtime and is_complete(out)):
        recover(src, out)
    return out


def main(argv: list[str]) -> int:
    """``safemav mcap recover FILE [--out OUT] [--json]``: rebuild a truncated recording."""
    import argparse
    import json
    ap = argparse.ArgumentParser(prog="safemav mcap recover",
                                 description="rebuild the summary/index of a truncated MCAP file into a new file")
    ap.add_argument("file")
    ap.add_argument("--out", default=None, help="output file (default: <stem>.recovered.mcap)")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    try:
        r = recover(a.file, a.out)
    except (OSError, ValueError) as e:
        print(f"safemav mcap recover: {e}")
        return 1
    if a.json:
        print(json.dumps(r.as_dict(), indent=2))
    else:
        state = "file was complete" if r.complete else (r.error or "file was truncated")
        print(f"recovered {r.messages} messages in {r.chunks} chunks from {r.source} -> {r.output} "
              f"({state}; {r.bytes_total - r.bytes_read} bytes dropped)")
        for t, n in sorted(r.topics.items()):
            print(f"  {t}: {n}")
    return 0
