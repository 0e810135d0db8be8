"""``safemav analyze WHAT``: offline analyses (``admissible``: the admissible input set, thesis 4.6)."""
from __future__ import annotations

import importlib
import sys

ANALYSES = {"admissible": "safemav.allocation.admissible:main"}


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ANALYSES:
        print(f"usage: safemav analyze {{{','.join(ANALYSES)}}} [options]", file=sys.stderr)
        return 2
    mod, _, fn = ANALYSES[argv[0]].partition(":")
    return int(getattr(importlib.import_module(mod), fn)(argv[1:]) or 0)
