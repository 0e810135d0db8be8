"""safemav_bridge: the Zenoh bridge node (onboard) and the ground-station client (``safemav gcs``)."""
