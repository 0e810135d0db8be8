"""One scenario run for the campaigns: a normal ``safemav sim`` run in its own folder, its metrics back."""
from __future__ import annotations

import json
from pathlib import Path

import yaml


def run_once(scenario: str, seed: int, out: Path, sets=(), record: bool = True) -> dict:
    """``safemav sim SCENARIO --seed S --out OUT --quiet [--set ...] [--no-record]``; the run's
    metrics.json (or ``completed: False`` if it wrote none) with ``exit_code`` added."""
    from .cli import build_parser
    from .scenario import run_scenario
    argv = ["sim", scenario, "--seed", str(seed), "--out", str(out), "--quiet"]
    argv += sum((["--set", s] for s in sets), []) + ([] if record else ["--no-record"])
    code = run_scenario(build_parser().parse_args(argv))
    try:
        doc = json.loads((Path(out) / "metrics.json").read_text())
    except (OSError, ValueError):
        doc = {"completed": False, "metrics": {}}
    doc["exit_code"] = code
    return doc


def run_doc(doc: dict, seed: int, out: Path) -> dict:
    """Write a generated scenario next to its run (``OUT/OUT.yaml``) and run it without recording."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = out / f"{out.name}.yaml"
    sc.write_text(yaml.safe_dump(doc, sort_keys=False))
    return run_once(str(sc), seed, out, record=False)
