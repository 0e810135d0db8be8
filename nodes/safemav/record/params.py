"""Parameters of the MCAP recorder (issue 12).

Topic lists are strings (comma or whitespace separated) because ``SafemavNode`` cannot declare
string-list parameters yet; ``""`` for ``topics`` means every topic discovered.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from safemav.common.params import param


def split_list(text: str) -> list[str]:
    return [t for t in re.split(r"[,\s]+", text or "") if t]


@dataclass(frozen=True)
class RecorderParams:
    path: str = param("", doc="output: X.mcap (splits go to X_1.mcap, X_2.mcap, ...) or a rosbag2-style "
                               "directory (<dir>/<dirname>_<i>.mcap); '' = out/recordings/rec_<UTC time>.mcap")
    topics: str = param("", doc="topics to record (comma/space separated); '' = all topics")
    exclude: str = param("", doc="topics never recorded (comma/space separated); regex if it starts with ~")
    include_hidden: bool = param(False, doc="also record hidden topics (/_…) and ROS-internal ones "
                                            "(/rosout, /parameter_events)")
    discovery_period_s: float = param(0.5, gt=0, hi=60, unit="s", doc="how often new topics are looked for")
    compression: str = param("zstd", choices=("zstd", "lz4", "none"), doc="chunk compression")
    chunk_size_bytes: int = param(262144, lo=1024, hi=64 * 1024 * 1024, unit="B",
                                  doc="a chunk is written once its uncompressed size exceeds this")
    chunk_max_age_s: float = param(0.5, gt=0, hi=60, unit="s",
                                   doc="a chunk is written at the latest this long after its first message "
                                       "(bounds what a crash can lose)")
    split_bytes: int = param(0, lo=0, unit="B", doc="start a new file beyond this size (0 = never)")
    split_duration_s: float = param(0.0, lo=0, unit="s", doc="start a new file after this long (0 = never)")
    queue_depth: int = param(2000, lo=1, hi=1000000, doc="subscription queue depth (absorbs writer stalls)")
    drain_batch: int = param(256, lo=0, hi=100000, doc="after a callback, take up to this many more queued "
                                                       "messages of the same topic directly (0 = one per callback)")
    fsync: bool = param(False, doc="fsync after every chunk (survives power loss, not just a process kill)")
