"""The tree is lint-clean under pyproject.toml's ruff rules (pyflakes and syntax errors; issue 20).

Unused imports and variables are how dead code and half-done refactors show; an undefined name is a
crash waiting on a rare path. ruff runs here, so the README's test command (and CI) enforces it.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_finds_nothing(tmp_path):
    ruff = Path(sys.executable).with_name("ruff")
    assert ruff.exists(), f"{ruff} missing: tools/setup.sh installs it from tools/requirements.txt"
    r = subprocess.run([str(ruff), "check", "--no-cache", "nodes", "tools", "bridge", "tests"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    # the rules bite: a file with an unused import and an undefined name is refused
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    return undefined_name\n")
    r = subprocess.run([str(ruff), "check", "--no-cache", "--config", str(ROOT / "pyproject.toml"), str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "F401" in r.stdout and "F821" in r.stdout, r.stdout


def test_mypy_finds_nothing_in_common_and_the_cores(tmp_path):
    mypy = Path(sys.executable).with_name("mypy")
    assert mypy.exists(), f"{mypy} missing: tools/setup.sh installs it from tools/requirements.txt"
    r = subprocess.run([str(mypy)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "Success: no issues found" in r.stdout, r.stdout
    bad = tmp_path / "bad.py"                       # and it bites: an Optional used as a number is refused
    bad.write_text("def f(x: float | None) -> float:\n    return x + 1.0\n")
    r = subprocess.run([str(mypy), "--no-incremental", "--ignore-missing-imports", str(bad)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "Unsupported operand" in r.stdout, r.stdout
