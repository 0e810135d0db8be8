# Hexacopter of Chapter 4 (NMPC, motor failure): propulsion system #2 (bidirectional DYS Aria
# ESCs, DJI 2312E 960Kv, Aero-naut CAMcarbon 9545).  Controller model = Table 4.2.
# Load with: safemav.common.params.load(safemav.sim.schema.SimConfig, [this file], "sim")
/**:
  ros__parameters:
    vehicle:
      name: hex_bidir
      mass_kg: 1.871                       # Table 4.2
      inertia_kgm2: [0.032, 0.034, 0.070]  # Table 4.2 (violates the triangle inequality; controllers keep it)
      arm_length_m: 0.275                  # ASSUMED: 0.55 m wide frame (Fig 2.1) = motor-to-motor diameter
      propulsion:
        k_T_pos: 9.7408e-6                 # Table 2.1 / 4.2
        k_M_pos: 1.4873e-2
        k_T_neg: 6.3309e-6
        k_M_neg: 2.7928e-2
        f_min_pos: 0.0                     # Table 4.2
        f_max_pos: 7.5
        f_min_neg: -5.0
        f_max_neg: 0.0
        bidirectional: true
        t_hyst_s: 0.1                      # Table 4.2
        # A reversal from speed takes 0.25-0.4 s on the simulated ESCs (braking to stall, 50 ms restart, spin-up).
        # t_reverse_s > 0 makes the allocation count a reversing motor out for that long. Off: with 0.3 s the
        # showcase was the same (lockstep, 6 seeds with the real-time link delay: RMSE 0.048-0.060 against
        # 0.039-0.058 m, altitude loss 0.12-0.21 against 0.11-0.21 m; real time 3 of 4 recovered either way)
        t_reverse_s: 0.0                   # ASSUMED (off)
        # ASSUMED: eq 2.9 curves; Fig 2.8 shows them without numbers. 4S range, omega(c=1) ~ 60 rad/s per V
        pwm_voltages_v: [13.2, 14.0, 14.8, 15.6, 16.4, 16.8]
        pwm_a2: [-198.0, -210.0, -222.0, -234.0, -246.0, -252.0]
        pwm_a1: [990.0, 1050.0, 1110.0, 1170.0, 1230.0, 1260.0]
        pwm_a0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
sim:
  ros__parameters:
    plant:
      # The plant is NOT the controllers' model (issue 19): what a real build of this vehicle differs by
      # from Table 4.2, ASSUMED magnitudes of a careful lab build. The controllers keep the nominal model.
      mass_scale: 1.04                     # +4 %: cables, markers, a heavier battery than weighed
      inertia_kgm2: [0.033, 0.035, 0.067]  # ASSUMED: physical tensor within 5 % of Table 4.2 (Jz < Jx + Jy)
      inertia_products_kgm2: [0.0006, -0.0004, 0.0003]   # an asymmetric payload (NUC, battery strap)
      com_offset_m: [0.012, -0.008, 0.004] # ~1.5 cm: battery and NUC placement
      rotor_height_m: 0.03                 # ASSUMED: rotor plane 3 cm above the CoM
      k_T_scale: [1.04, 0.95, 1.02, 0.97, 1.05, 0.96]    # +-5 %: propeller and motor spread
      k_M_scale: 1.08                      # +8 %: drag torque from a test stand is optimistic
      seed: 0
      motors:
        tau_up_s: 0.030                    # ASSUMED: ~30 ms first-order spin-up
        tau_down_s: 0.045                  # ASSUMED: no active braking
        tau_reverse_s: 0.120               # ASSUMED: "significantly slower" direction change (4.5.3)
        omega_stall_radps: 60.0            # ASSUMED
        restart_delay_s: 0.05              # ASSUMED: sensorless ESC restart after a reversal
        rotor_inertia_kgm2: 6.0e-5         # ASSUMED: 9.5 in carbon prop + motor bell
      drag:
        rotor_drag_coeff: 8.0e-5           # ASSUMED: ~0.27 N/(m/s) total at hover speed
        body_cda_m2: [0.04, 0.04, 0.08]    # ASSUMED
        air_density_kgm3: 1.225
      battery:
        cells: 4                           # ASSUMED: 4S (eq 2.9 table spans 13.2-16.8 V)
        capacity_mah: 5000.0               # ASSUMED
        soc_init: 1.0
        r0_ohm: 0.025                      # ASSUMED
        r1_ohm: 0.012                      # ASSUMED
        c1_farad: 1500.0                   # ASSUMED
        drive_efficiency: 0.72             # ASSUMED
        avionics_power_w: 45.0             # ASSUMED: NUC < 40 W (2.2.1) + PixRacer + sensors
      wind:
        steady_mps: [0.0, 0.0, 0.0]        # indoor (Vicon) flights
        gust_sigma_mps: [0.0, 0.0, 0.0]
        gust_length_m: [30.0, 30.0, 10.0]  # ASSUMED
      imu:
        enabled: true
        rate_hz: 400.0                     # thesis: IMU at 400 Hz
        acc_noise_density: 2.0e-2          # ASSUMED (incl. vibration)
        gyro_noise_density: 1.0e-3         # ASSUMED
        acc_bias_rw: 1.0e-3                # ASSUMED
        gyro_bias_rw: 2.0e-5               # ASSUMED
        acc_bias_tau_s: 3600.0             # ASSUMED
        acc_bias_init_sigma: 0.05          # ASSUMED
        gyro_bias_init_sigma: 0.005        # ASSUMED
        acc_range_mps2: 156.9              # +-16 g (ICM-20608 on the PixRacer)
        gyro_range_radps: 34.9             # +-2000 deg/s
        r_BS_m: [0.0, 0.0, 0.0]            # IMU (PixRacer) at the CoM
        q_BS: [0.0, 0.0, 0.0, 1.0]
      mocap:
        enabled: true
        rate_hz: 100.0                     # thesis: mocap 100 Hz
        latency_s: 0.008                   # ASSUMED: Vicon + network
        latency_jitter_s: 0.004            # ASSUMED: Wi-Fi to the onboard computer, 0-4 ms more
        stamp_error_s: 0.001               # ASSUMED: mocap PC and NUC clocks agree to ~1 ms (chrony)
        pos_noise_m: 5.0e-4                # ASSUMED
        att_noise_rad: 2.0e-3              # ASSUMED
        r_BV_m: [0.0, 0.0, 0.0]
        q_BV: [0.0, 0.0, 0.0, 1.0]
      ground:
        enabled: true
        z_m: 0.0
        gear_height_m: 0.10                # ASSUMED: CoM 10 cm above the ground when landed
        crash_speed_mps: 2.5               # ASSUMED
        init_xy_m: [0.0, 0.0]
        init_yaw_rad: 0.0
