"""Local key material and Zenoh configuration for the bridge and the ground station.

``safemav gcs keys [--dir D]`` (:func:`generate`) makes, with the ``openssl`` CLI:

| file | what |
|---|---|
| ``ca.pem`` / ``ca.key`` | a private CA (EC P-256) that signs everything below |
| ``bridge.pem`` / ``bridge.key`` | onboard TLS server certificate (CN safemav-bridge; SAN localhost, 127.0.0.1, ``--san``) |
| ``gcs.pem`` / ``gcs.key`` | ground-station client certificate (CN safemav-gcs) — mutual TLS |
| ``observer.pem`` / ``observer.key`` | read-only client certificate (CN safemav-observer) |
| ``users.txt`` | Zenoh user/password dictionary checked onboard (``user:password`` lines) |
| ``secrets.json`` | the passwords of each user and the HMAC command key (ground and onboard) |

Private files are mode 0600, the directory 0700. Nothing here is ever committed (the default
directory ``.cache/safemav/bridge`` is gitignored). To deploy, copy ``ca.pem``, ``bridge.*``,
``users.txt`` and ``secrets.json`` to the vehicle and ``ca.pem``, ``gcs.*``, ``secrets.json`` to
the ground station (an observer needs only ``ca.pem``, ``observer.*`` and a ``secrets.json``
holding just its own password: ``{"users": {"observer": "..."}}``).
"""
from __future__ import annotations

import json
import os
import re
import secrets as _secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from safemav.common.params import ParamError

ROLES = {"bridge": "safemav-bridge", "gcs": "safemav-gcs", "observer": "safemav-observer"}
SECRET_FILES = ("ca.key", "bridge.key", "gcs.key", "observer.key", "users.txt", "secrets.json")
NEEDED = {
    "bridge": ("ca.pem", "bridge.pem", "bridge.key", "users.txt", "secrets.json"),
    "gcs": ("ca.pem", "gcs.pem", "gcs.key", "secrets.json"),
    "observer": ("ca.pem", "observer.pem", "observer.key", "secrets.json"),
}
ENV_KEYS = "SAFEMAV_BRIDGE_KEYS"


class KeysMissing(ParamError):
    """Key material absent or unreadable (a ParamError so ``run_node`` prints it as one line)."""

    def __init__(self, keys_dir: Path, missing: list[str]):
        self.missing = missing
        super().__init__(str(keys_dir), "zenoh.keys_dir", str(keys_dir),
                         f"missing {', '.join(missing)}: create them with `safemav gcs keys --dir {keys_dir}`")


def default_keys_dir() -> Path:
    env = os.environ.get(ENV_KEYS)
    return Path(env) if env else Path.cwd() / ".cache" / "safemav" / "bridge"


def resolve_keys_dir(keys_dir: str | os.PathLike | None) -> Path:
    return Path(keys_dir).expanduser().resolve() if keys_dir else default_keys_dir().resolve()


def config_dir() -> Path:
    """Shipped JSON5 templates: the source tree's bridge/config, else <prefix>/share/safemav_bridge/config."""
    here = Path(__file__).resolve().parent.parent / "config"
    if (here / "bridge.json5").is_file():
        return here
    return Path(sys.prefix) / "share" / "safemav_bridge" / "config"


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise RuntimeError("the openssl command is needed to generate certificates and was not found")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {r.stderr.strip()[-400:]}")


_SAN_RE = re.compile(r"^(DNS:[A-Za-z0-9.-]+|IP:[0-9A-Fa-f.:]+)$")


def generate(keys_dir: str | os.PathLike | None = None, sans: list[str] = (), force: bool = False,
             days: int = 825) -> dict:
    """Create the CA, certificates, passwords and command key. Refuses to overwrite unless ``force``."""
    d = resolve_keys_dir(keys_dir)
    for s in sans:
        if not _SAN_RE.match(s):
            raise ValueError(f"--san {s!r}: must look like DNS:name or IP:address")
    if (d / "secrets.json").exists() and not force:
        return {"dir": str(d), "created": False, "files": sorted(p.name for p in d.iterdir())}
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    old_umask = os.umask(0o077)
    try:
        with tempfile.TemporaryDirectory(dir=d) as tmp_s:
            tmp = Path(tmp_s)
            ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
            _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days + 365),
                     "-subj", "/CN=safemav-ca", "-addext", "basicConstraints=critical,CA:TRUE",
                     "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=tmp)
            for role, cn in ROLES.items():
                _openssl("req", *ec, "-keyout", f"{role}.key", "-out", f"{role}.csr", "-subj", f"/CN={cn}", cwd=tmp)
                san = ["DNS:localhost", "IP:127.0.0.1", *sans] if role == "bridge" else [f"DNS:{cn}"]
                eku = "serverAuth,clientAuth" if role == "bridge" else "clientAuth"
                (tmp / f"{role}.ext").write_text(
                    f"subjectAltName={','.join(san)}\nbasicConstraints=critical,CA:FALSE\n"
                    f"keyUsage=critical,digitalSignature\nextendedKeyUsage={eku}\n")
                _openssl("x509", "-req", "-in", f"{role}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                         "-CAcreateserial", "-out", f"{role}.pem", "-days", str(days),
                         "-extfile", f"{role}.ext", cwd=tmp)
            users = {role: _secrets.token_hex(16) for role in ROLES}
            (tmp / "users.txt").write_text("".join(f"{u}:{pw}\n" for u, pw in users.items()))
            (tmp / "secrets.json").write_text(json.dumps(
                {"users": users, "command_key": _secrets.token_hex(32)}, indent=1) + "\n")
            names = ["ca.pem", "ca.key", "users.txt", "secrets.json"] + \
                [f"{r}.{e}" for r in ROLES for e in ("pem", "key")]
            for n in names:
                os.chmod(tmp / n, 0o600 if n in SECRET_FILES else 0o644)
                os.replace(tmp / n, d / n)
    finally:
        os.umask(old_umask)
    return {"dir": str(d), "created": True, "files": sorted(names)}


def check(keys_dir: str | os.PathLike | None, role: str) -> Path:
    d = resolve_keys_dir(keys_dir)
    missing = [n for n in NEEDED[role] if not (d / n).is_file()]
    if missing:
        raise KeysMissing(d, missing)
    return d


def load_secrets(keys_dir: str | os.PathLike | None, role: str) -> dict:
    """{"dir", "user", "password", "command_key": bytes} for ``role``; KeysMissing if absent."""
    d = check(keys_dir, role)
    try:
        s = json.loads((d / "secrets.json").read_text())
        pw = s["users"][role]
        # the read-only observer needs no command key (give it a secrets.json without one)
        ck = bytes.fromhex(s["command_key"]) if role != "observer" or "command_key" in s else None
        if ck is not None and len(ck) < 16:
            raise ValueError("command key too short")
    except (OSError, ValueError, KeyError, TypeError):
        raise KeysMissing(d, ["a valid secrets.json"]) from None
    return {"dir": d, "user": role, "password": pw, "command_key": ck}


def _q(s: str) -> str:
    """A JSON string literal."""
    return json.dumps(str(s))


def render_config(template: str | os.PathLike, values: dict) -> str:
    """Substitute ``"${NAME}"`` (whole JSON string, value JSON-quoted) and ``${PFX}`` (inside key
    expressions: the vehicle prefix plus '/', or '' without prefix) in a JSON5 template."""
    text = Path(template).read_text()
    pfx = values.get("PFX", "")
    text = text.replace("${PFX}", pfx)
    for name, v in values.items():
        if name == "PFX":
            continue
        text = text.replace(f'"${{{name}}}"', _q(v))
    left = re.findall(r"\$\{[A-Z_]+\}", text)
    if left:
        raise ValueError(f"{template}: unresolved placeholders {sorted(set(left))}")
    return text


def bridge_config_text(keys_dir, vehicle_id: str, listen: str, template: str | None = None) -> str:
    s = load_secrets(keys_dir, "bridge")
    d = s["dir"]
    return render_config(template or config_dir() / "bridge.json5", {
        "PFX": f"{vehicle_id}/" if vehicle_id else "",
        "LISTEN": listen, "CA": d / "ca.pem", "CERT": d / "bridge.pem", "KEY": d / "bridge.key",
        "USER": "bridge", "PASSWORD": s["password"], "USERS": d / "users.txt"})


def client_config_text(keys_dir, connect: str, role: str = "gcs", template: str | None = None,
                       timeout_ms: int = 3000) -> str:
    s = load_secrets(keys_dir, role)
    d = s["dir"]
    text = render_config(template or config_dir() / "gcs.json5", {
        "CONNECT": connect, "CA": d / "ca.pem", "CERT": d / f"{role}.pem", "KEY": d / f"{role}.key",
        "USER": role, "PASSWORD": s["password"]})
    return text.replace("__TIMEOUT_MS__", str(int(timeout_ms)))
