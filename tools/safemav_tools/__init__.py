"""Command-line tools of safemav: the ``safemav`` launcher and its subcommands."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PARAMS = ROOT / "params"
