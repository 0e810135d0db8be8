"""``safemav mcap …``: MCAP file utilities.

    safemav mcap recover FILE [--out OUT] [--json]   rebuild summary/index of a truncated file
    safemav mcap info FILE [--json]                  topics, types, counts, duration, chunks
"""
from __future__ import annotations

import json
import sys


def info(path: str) -> dict:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        try:
            s = make_reader(f).get_summary()
        except McapError as e:
            raise ValueError(f"{path}: unreadable summary ({e}) — try `safemav mcap recover {path}`") from None
    if s is None or s.statistics is None:
        raise ValueError(f"{path}: no summary (truncated?) — try `safemav mcap recover {path}`")
    st = s.statistics
    topics = {}
    for cid, ch in sorted(s.channels.items()):
        sch = s.schemas.get(ch.schema_id)
        topics[ch.topic] = {"type": sch.name if sch else "", "messages": int(st.channel_message_counts.get(cid, 0))}
    comp = sorted({c.compression or "none" for c in s.chunk_indexes})
    return {"file": path, "messages": int(st.message_count), "chunks": int(st.chunk_count),
            "compression": comp, "start_ns": int(st.message_start_time), "end_ns": int(st.message_end_time),
            "duration_s": (st.message_end_time - st.message_start_time) / 1e9, "topics": topics}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "recover":
        from .bag import main as recover_main
        return recover_main(rest)
    if cmd == "info":
        import argparse
        ap = argparse.ArgumentParser(prog="safemav mcap info")
        ap.add_argument("file")
        ap.add_argument("--json", action="store_true")
        a = ap.parse_args(rest)
        try:
            d = info(a.file)
        except (OSError, ValueError) as e:
            print(f"safemav mcap info: {e}", file=sys.stderr)
            return 2
        if a.json:
            print(json.dumps(d, indent=2))
        else:
            print(f"{d['file']}: {d['messages']} messages, {d['chunks']} chunks ({','.join(d['compression'])}), "
                  f"{d['duration_s']:.2f} s")
            for t, v in d["topics"].items():
                print(f"  {t:<32} {v['messages']:>8}  {v['type']}")
        return 0
    print(f"safemav mcap: unknown command {cmd!r} (recover, info)", file=sys.stderr)
    return 2
