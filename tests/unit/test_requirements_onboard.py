"""The onboard install list (README, real onboard computer) pins the same versions as the
development set-up, and leaves out nothing the nodes import at run time."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _pins(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, ver = line.split("==", 1)
            out[name.split("[", 1)[0].strip().lower()] = ver.strip()
    return out


def test_onboard_pins_equal_the_development_pins_and_cover_the_runtime_imports():
    dev = _pins(ROOT / "tools" / "requirements.txt")
    onboard = _pins(ROOT / "tools" / "requirements-onboard.txt")
    assert onboard, "empty onboard list"
    for name, ver in onboard.items():
        assert dev.get(name) == ver, f"{name}: onboard {ver}, tools/requirements.txt {dev.get(name)}"
    # what the node packages import (the distribution names)
    runtime = {"scipy", "casadi", "daqp", "numba", "pymavlink", "pyserial", "eclipse-zenoh", "mcap",
               "mcap-ros2-support", "rosbags", "pyyaml", "matplotlib", "opencv-python"}
    assert runtime <= set(onboard), sorted(runtime - set(onboard))
    assert not any(n.startswith("ros-") or n in ("pytest", "colcon-common-extensions", "numpy") for n in onboard)
    assert "requirements-onboard.txt" in (ROOT / "README.md").read_text()
