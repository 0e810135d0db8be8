# Zenoh bridge (node "bridge", safemav_bridge.node:BridgeNode). None of these values come from the
# thesis: they are operating choices (marked ASSUMED where a physical/operational judgement).
# Load with: safemav.common.params.load(safemav_bridge.params.BridgeParams, [this file], "bridge")
bridge:
  ros__parameters:
    vehicle_id: mav1                 # Zenoh key prefix: mav1/odometry, mav1/cmd/<name>, ...
    zenoh:
      config: ""                     # "" = shipped bridge/config/bridge.json5 (mTLS + usrpwd + ACL)
      keys_dir: ""                   # "" = $SAFEMAV_BRIDGE_KEYS or ./.cache/safemav/bridge (`safemav gcs keys`)
      listen: tls/127.0.0.1:7447     # use the vehicle's radio/Wi-Fi address on the robot (and --san IP:... for keys)
    rates:                           # per-topic forwarding limits to the ground [Hz]; 0 = not forwarded
      odometry_hz: 20.0
      mission_state_hz: 10.0
      motor_health_hz: 10.0
      nmpc_stats_hz: 10.0
      mpc_stats_hz: 5.0
      allocation_stats_hz: 5.0
      fcu_state_hz: 5.0
      battery_hz: 2.0
      target_hz: 5.0
      diagnostics_hz: 5.0            # per reporting node; events always pass
      camera_image_hz: 2.0
    camera_decimation: 2             # every 2nd row/column: 640x480 -> 320x240
    status_hz: 1.0
    link:
      timeout_s: 3.0                 # ASSUMED: 6 missed heartbeats at 2 Hz
      policy: hold                   # continue | hold | land
      retry_s: 1.0
      check_hz: 10.0
    commands:
      geofence_min: [-10.0, -10.0, 0.0]   # ASSUMED flight arena [m], world ENU
      geofence_max: [10.0, 10.0, 5.0]
      max_goto_distance_m: 10.0
      max_setpoint_speed_mps: 3.0    # ASSUMED: successive goto goals may not move faster than this
      rate_per_s: 2.0                # token bucket per sender (abort exempt)
      burst: 4
      window_s: 10.0                 # envelope timestamp window (ground and vehicle clocks must agree)
      max_payload_bytes: 4096
      service_timeout_s: 3.0
      state_timeout_s: 2.0
