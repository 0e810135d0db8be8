"""safemav: flight software of a hexacopter research platform (ROS 2 Jazzy, Python).

Each capability is a sub-package with a pure ``core`` (numpy/casadi, no ROS) and a thin ``node``.
"""
import os as _os

# The onboard graph lives on one computer; the ground link is Zenoh.  Keep DDS discovery on the
# loopback interface unless the user chose otherwise (must be set before rclpy.init()).
_os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

__version__ = "0.1.0"
