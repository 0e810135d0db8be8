"""``safemav_tools``: the ``safemav`` command (launcher, scenarios, benchmarks, tools)."""
from setuptools import find_packages, setup

setup(
    name="safemav_tools",
    version="0.1.0",
    packages=find_packages(include=["safemav_tools", "safemav_tools.*"]),
    entry_points={"console_scripts": ["safemav = safemav_tools.cli:main"]},
)
