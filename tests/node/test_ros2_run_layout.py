"""`colcon build` in ros_ws installs a `ros2 run` executable for every node, and one starts and publishes."""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from nav_msgs.msg import Odometry
from trajectory_msgs.msg import MultiDOFJointTrajectory

ROOT = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)


@pytest.fixture(scope="module")
def ros_ws_install(tmp_path_factory):
    """Build the Python packages of ros_ws as the README says (`colcon build --symlink-install`: one
    install/<package>/ per package; the interfaces, built by the set-up, are the underlay)."""
    base = tmp_path_factory.mktemp("colcon")
    underlay = ROOT / "ros_ws" / "install"
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = f"{underlay}:{VENV}"
    env["CMAKE_PREFIX_PATH"] = f"{underlay}:{VENV}"
    env["PATH"] = f"{VENV / 'bin'}:{env['PATH']}"
    cmd = [str(VENV / "bin" / "colcon"), "--log-base", str(base / "log"), "build", "--symlink-install",
           "--build-base", str(base / "build"), "--install-base", str(base / "install"),
           "--packages-skip", "safemav_interfaces", "px4_msgs"]
    r = subprocess.run(cmd, cwd=ROOT / "ros_ws", env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return base / "install"


def node_executables() -> dict:
    """The NODES table of nodes/setup.py (name → module:function)."""
    import ast
    tree = ast.parse((ROOT / "nodes" / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "NODES":
            return ast.literal_eval(node.value)
    raise AssertionError("no NODES table in nodes/setup.py")


def test_every_node_has_an_executable(ros_ws_install):
    import importlib.util
    nodes = node_executables()
    assert len(nodes) >= 8
    for name, target in nodes.items():
        exe = ros_ws_install / "safemav" / "lib" / "safemav" / name
        assert exe.is_file() and os.access(exe, os.X_OK), f"missing ros2 run executable {exe}"
        module = target.split(":")[0]
        assert importlib.util.find_spec(module) is not None, f"{name}: module {module} does not exist"
    for name in ("bridge_node", "gcs"):                       # ros2 run safemav_bridge bridge_node
        exe = ros_ws_install / "safemav_bridge" / "lib" / "safemav_bridge" / name
        assert exe.is_file() and os.access(exe, os.X_OK), f"missing ros2 run executable {exe}"


def test_an_installed_executable_starts_and_publishes(ros_ws_install, ros):
    env = dict(os.environ)
    site = ros_ws_install / "safemav" / "lib" / "python3.11" / "site-packages"
    env["PYTHONPATH"] = f"{site}:{env.get('PYTHONPATH', '')}"
    env["ROS_DOMAIN_ID"] = str(ros.domain_id)
    exe = ros_ws_install / "safemav" / "lib" / "safemav" / "mission_node"
    proc = subprocess.Popen([str(exe), "--ros-args", "-p", "rate_hz:=20.0"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        probe = ros.node("probe")
        pub = probe.create_publisher(Odometry, "/odometry", 10)
        got = []
        probe.create_subscription(MultiDOFJointTrajectory, "/reference", got.append, 10)
        odom = Odometry()
        odom.pose.pose.orientation.w = 1.0
        deadline = time.monotonic() + 30
        while not got and time.monotonic() < deadline:
            pub.publish(odom)
            ros.spin_for(0.05)
        assert got, "the installed mission_node did not publish /reference"
        assert abs(got[-1].points[0].transforms[0].translation.z) < 1e-9
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out.decode(errors="replace")[-2000:]
