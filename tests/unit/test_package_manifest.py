"""nodes/package.xml declares what the onboard package imports (issue 20: rosdep must be able to set up a
system Jazzy): every ROS package an onboard module imports is an exec_depend, and every third-party Python
module is either a declared rosdep key or pinned in tools/requirements-onboard.txt."""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROS_PACKAGES = re.compile(r"^(rclpy|\w+_msgs|\w+_srvs|\w+_interfaces)$")
# import name -> rosdep key (declared in package.xml) or pip distribution (tools/requirements-onboard.txt)
PYTHON = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml", "cv2": "python3-opencv",
          "matplotlib": "python3-matplotlib", "serial": "python3-serial", "casadi": "casadi", "daqp": "daqp",
          "numba": "numba", "pymavlink": "pymavlink", "zenoh": "eclipse-zenoh", "mcap": "mcap",
          "mcap_ros2": "mcap-ros2-support", "rosbags": "rosbags",
          "mpl_toolkits": "python3-matplotlib",                    # ships with matplotlib
          "zstandard": "mcap", "lz4": "mcap"}                      # mcap's own dependencies (chunk compression)


def _imports(folder: Path) -> set[str]:
    out = set()
    for f in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                out.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                out.add(node.module.split(".")[0])
    return out


def test_every_import_of_the_onboard_package_is_declared():
    xml = (ROOT / "nodes" / "package.xml").read_text()
    declared = set(re.findall(r"<exec_depend>([^<]+)</exec_depend>", xml))
    pinned = {re.split(r"[=<>]", line)[0].strip().lower()
              for line in (ROOT / "tools" / "requirements-onboard.txt").read_text().splitlines()
              if line.strip() and not line.startswith("#")}
    imports = _imports(ROOT / "nodes" / "safemav")
    stdlib = set(sys.stdlib_module_names)
    ros = {m for m in imports if ROS_PACKAGES.match(m)}
    assert ros - declared == set(), f"imported, not an exec_depend of nodes/package.xml: {sorted(ros - declared)}"
    third = {m for m in imports - stdlib - ros if m not in ("safemav", "safemav_tools", "safemav_bridge")}
    unknown = third - set(PYTHON)
    assert not unknown, f"third-party imports with no rosdep key or pin here: {sorted(unknown)}"
    for m in third:
        key = PYTHON[m]
        assert key in declared or key in pinned, f"{m}: {key} neither in package.xml nor tools/requirements-onboard.txt"
