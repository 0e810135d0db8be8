# Simulator of the aerial-writing graph: the delta arm on the MAV, the spring-mounted pen, a wall at x_W = 1 m.
sim:
  ros__parameters:
    arm:
      enabled: true
      k_s: 42.95                         # Table 5.1
      servo_tau_s: 0.03                  # ASSUMED AX-18A position-loop lag
      servo_max_speed_radps: 10.2        # AX-18A no-load 97 rpm
      friction_coeff: 0.1                # ASSUMED felt tip on a whiteboard
      wall_point_m: [1.0, 0.0, 0.0]
      wall_normal: [-1.0, 0.0, 0.0]
      force_noise_n: 0.02                # ASSUMED load cell noise
