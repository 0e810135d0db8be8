"""Generate C from CasADi functions, compile once with the system gcc, cache by content hash.

The cache lives in ``$SAFEMAV_CACHE`` or ``<repo>/.cache/safemav/codegen/`` (falling back to
``~/.cache/safemav/codegen``).  A library is named by the SHA-256 of everything that goes into
it (generated C, hand-written C, flags, CasADi version), built in a private temporary directory
and moved into place with an atomic ``os.replace``: two processes building the same library at
once both succeed and one of the identical results wins.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

CFLAGS = ("-O2", "-fPIC", "-shared", "-march=native", "-fno-math-errno")

# Incremented whenever this process actually ran the compiler (for tests / diagnostics).
COMPILE_COUNT = 0


def _cpu_tag() -> str:
    """-march=native code is CPU-specific: the CPU flags go into the cache key."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return hashlib.sha256(line.encode()).hexdigest()[:12]
    except OSError:
        pass
    import platform
    return platform.machine()


def casadi_dir() -> Path:
    return Path(ca.__file__).resolve().parent


def cache_dir() -> Path:
    env = os.environ.get("SAFEMAV_CACHE")
    if env:
        d = Path(env) / "codegen"
    else:
        repo = Path(__file__).resolve().parents[3]
        d = repo / ".cache" / "safemav" / "codegen"
        if not os.access(repo, os.W_OK):
            d = Path.home() / ".cache" / "safemav" / "codegen"
    d.mkdir(parents=True, exist_ok=True)
    return d


@dataclass
class BuildInfo:
    path: Path
    digest: str
    compiled: bool          # True if this call ran gcc, False if the cache was reused
    c_bytes: int


def generate_c(name: str, functions: list[ca.Function]) -> tuple[str, str]:
    """(C source, header) of the functions, generated in memory via a temporary directory."""
    with tempfile.TemporaryDirectory(prefix="safemav_cg_") as tmp:
        cg = ca.CodeGenerator(name + ".c", {"with_header": True, "casadi_int": "int"})
        for f in functions:
            cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        src = Path(tmp, name + ".c").read_text()
        hdr = Path(tmp, name + ".h").read_text()
    return src, hdr


def build(name: str, functions: list[ca.Function], extra_source: str = "",
          libs: tuple[str, ...] = (), include_casadi: bool = False,
          lib_dir: str | Path | None = None, include_dirs: tuple = ()) -> BuildInfo:
    """Compile ``functions`` (+ ``extra_source``, which may ``#include "<name>.h"``) to a .so."""
    global COMPILE_COUNT
    src, hdr = generate_c(name, functions)
    cdir = casadi_dir()
    flags = list(CFLAGS)
    link = []
    flags += [f"-I{d}" for d in include_dirs]
    if include_casadi:
        flags += [f"-I{cdir / 'include'}"]
    if libs:
        ldir = Path(lib_dir).resolve() if lib_dir else cdir
        link = [f"-L{ldir}", f"-Wl,-rpath,{ldir}"] + [f"-l{lib}" for lib in libs]
    h = hashlib.sha256()
    for part in (src, hdr, extra_source, " ".join(flags + link), ca.__version__, name, _cpu_tag()):
        h.update(part.encode())
        h.update(b"\0")
    digest = h.hexdigest()[:24]
    out_dir = cache_dir()
    target = out_dir / f"{name}_{digest}.so"
    if target.exists():
        return BuildInfo(target, digest, False, len(src))
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise RuntimeError("no C compiler (gcc/cc) found on PATH")
    with tempfile.TemporaryDirectory(prefix=f"{name}_", dir=out_dir) as tmp:
        t = Path(tmp)
        (t / f"{name}.c").write_text(src)
        (t / f"{name}.h").write_text(hdr)
        files = [str(t / f"{name}.c")]
        if extra_source:
            (t / f"{name}_driver.c").write_text(extra_source)
            files.append(str(t / f"{name}_driver.c"))
        so_tmp = t / "lib.so"
        cmd = [gcc, *flags, f"-I{t}", *files, "-o", str(so_tmp), *link, "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"gcc failed building {name}:\n{r.stderr[-4000:]}")
        os.replace(so_tmp, target)  # atomic on the same filesystem
        COMPILE_COUNT += 1
    return BuildInfo(target, digest, True, len(src))
