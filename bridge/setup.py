"""ament_python package ``safemav_bridge`` (pip-installable too: ``pip install -e bridge``)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "safemav_bridge"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.json5")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    entry_points={"console_scripts": [
        "bridge_node = safemav_bridge.node:main",
        "gcs = safemav_bridge.gcs:main",
    ]},
)
