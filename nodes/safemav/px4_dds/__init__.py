"""uXRCE-DDS link to PX4 (issue 21): px4_msgs over DDS beside the MAVLink link."""
