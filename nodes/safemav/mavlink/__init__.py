"""MAVLink link to the PixRacer / PX4 (issue 4): pure core, pymavlink transport, ROS node, PX4-like test peer."""
