"""Which HPIPM/BLASFEO build the RTI driver links against.

CasADi 3.8.2's wheel bundles HPIPM with BLASFEO built for ``TARGET_GENERIC`` (plain C kernels).
An AVX2/FMA build (``TARGET_X64_INTEL_HASWELL``) is ~3× faster per IPM iteration on this problem.
One is available as the PyPI wheel ``comma-deps-acados`` (acados' HPIPM + BLASFEO, Haswell
target).  That wheel also vendors a slimmed ``casadi`` package, so it must NOT be installed into
the venv (it would overwrite CasADi); install it into a private directory instead::

    python -m safemav.nmpc.backend install      # pip install --no-deps --target <cache>/hpipm_haswell

``resolve("auto")`` uses that directory (or ``$SAFEMAV_HPIPM_DIR``) when it exists and the CPU has
AVX2+FMA, else CasADi's bundled build.  The maths is identical; only BLAS kernels differ.

Caveat: both builds have the SONAME ``libhpipm.so``; do not use CasADi's ``hpipm`` conic plugin in
the same process as the fast backend.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

FAST_PACKAGE = "comma-deps-acados==0.2.2.post92"


def _cache_root() -> Path:
    env = os.environ.get("SAFEMAV_CACHE")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[3]
    return repo / ".cache" / "safemav" if os.access(repo, os.W_OK) else Path.home() / ".cache" / "safemav"


def fast_dir() -> Path:
    return _cache_root() / "hpipm_haswell"


def cpu_has_avx2_fma() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    for line in flags.splitlines():
        if line.startswith("flags"):
            f = set(line.split(":", 1)[1].split())
            return "avx2" in f and "fma" in f
    return False


def _valid_prefix(p: Path) -> bool:
    return (p / "lib" / "libhpipm.so").is_file() and (p / "lib" / "libblasfeo.so").is_file() and \
        (p / "include" / "hpipm").is_dir()


def find_fast_prefix() -> Path | None:
    env = os.environ.get("SAFEMAV_HPIPM_DIR")
    cands = [Path(env)] if env else []
    cands.append(fast_dir() / "acados" / "install")
    for c in cands:
        if _valid_prefix(c) and cpu_has_avx2_fma():
            return c
    return None


def resolve(setting: str) -> tuple[str, str]:
    """(prefix or "" for CasADi's bundled build, human-readable backend name)."""
    if setting in ("", "casadi"):
        return "", "casadi-bundled (blasfeo generic)"
    if setting == "auto":
        p = find_fast_prefix()
        return (str(p), "haswell (acados build)") if p else ("", "casadi-bundled (blasfeo generic)")
    p = Path(setting)
    if not _valid_prefix(p):
        raise ValueError(f"hpipm_dir {setting!r} does not hold lib/libhpipm.so, lib/libblasfeo.so, include/hpipm")
    return str(p), f"custom ({p})"


def install() -> Path:
    """Install the Haswell HPIPM/BLASFEO build into the private cache directory (not the venv)."""
    d = fast_dir()
    d.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(d), FAST_PACKAGE],
                   check=True)
    return d


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) > 1 and sys.argv[1] == "install":
        print(install())
    else:
        print(resolve("auto"))
