"""ament_python package ``safemav`` (pip-installable too: ``pip install -e nodes``)."""
from setuptools import find_packages, setup

PACKAGE = "safemav"

# Every node has a ``ros2 run safemav <name>`` executable (installed to lib/safemav by colcon).
NODES = {
    "sim_node": "safemav.sim.node:main",
    "px4_emulator": "safemav.sim.emulator:main",
    "mavlink_node": "safemav.mavlink.node:main",
    "estimation_node": "safemav.estimation.node:main",
    "nmpc_node": "safemav.nmpc.node:main",
    "allocation_node": "safemav.allocation.node:main",
    "fault_node": "safemav.fault.node:main",
    "mission_node": "safemav.mission.node:main",
    "mpc_node": "safemav.mpc.node:main",
    "recorder_node": "safemav.record.node:main",
    "tracker_node": "safemav.tracking.node:main",
    "camera_sim_node": "safemav.tracking.camsim:main",
    "writing_node": "safemav.arm.node:main",
    "px4_dds_node": "safemav.px4_dds.node:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["safemav", "safemav.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    entry_points={"console_scripts": [f"{k} = {v}" for k, v in NODES.items()]},
)
