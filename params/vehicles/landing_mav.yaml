# MAV of Chapter 3 (linear MPC, landing on a moving target at MBZIRC): propulsion system #1
# (DJI 420 ESC, DJI 2312E 960Kv, DJI 9450 props; not reversible), PX4 attitude controller.
# The thesis gives no mass or inertia for this platform: they are assumptions.
# Load with: safemav.common.params.load(safemav.sim.schema.SimConfig, [this file], "sim")
/**:
  ros__parameters:
    vehicle:
      name: landing_mav
      mass_kg: 2.1                         # ASSUMED: frame + NUC + RealSense ZR300 + FLIR Chameleon 3 + 4S pack
      inertia_kgm2: [0.036, 0.038, 0.068]  # ASSUMED: physical (Jz < Jx + Jy), scaled from Table 4.2
      arm_length_m: 0.275                  # ASSUMED: 0.55 m wide frame (Fig 2.1)
      propulsion:
        k_T_pos: 1.1090e-5                 # Table 2.1, system #1
        k_M_pos: 1.5864e-2                 # Table 2.1, system #1
        k_T_neg: 1.1090e-5                 # unused (not bidirectional); schema needs > 0
        k_M_neg: 1.5864e-2                 # unused
        f_min_pos: 0.0
        f_max_pos: 7.8                     # ASSUMED: ~800 g per rotor for this kit on 4S
        f_min_neg: 0.0                     # no reverse thrust
        f_max_neg: 0.0
        bidirectional: false
        t_hyst_s: 0.1
        # ASSUMED: eq 2.9 curves; Fig 2.8 shows them without numbers
        pwm_voltages_v: [13.2, 14.0, 14.8, 15.6, 16.4, 16.8]
        pwm_a2: [-198.0, -210.0, -222.0, -234.0, -246.0, -252.0]
        pwm_a1: [990.0, 1050.0, 1110.0, 1170.0, 1230.0, 1260.0]
        pwm_a0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
sim:
  ros__parameters:
    plant:
      mass_scale: 1.0
      inertia_kgm2: [0.036, 0.038, 0.068]  # ASSUMED: equal to the (assumed) controller model
      inertia_products_kgm2: [0.0, 0.0, 0.0]
      com_offset_m: [0.0, 0.0, 0.0]
      rotor_height_m: 0.03                 # ASSUMED: rotor plane 3 cm above the CoM
      k_T_scale: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      k_M_scale: 1.0
      seed: 0
      motors:
        tau_up_s: 0.030                    # ASSUMED: ~30 ms first-order spin-up
        tau_down_s: 0.045                  # ASSUMED: no active braking
        tau_reverse_s: 0.120               # ASSUMED: "significantly slower" direction change (4.5.3)
        omega_stall_radps: 60.0            # ASSUMED
        restart_delay_s: 0.05              # ASSUMED: sensorless ESC restart after a reversal
        rotor_inertia_kgm2: 6.0e-5         # ASSUMED: 9.4 in DJI prop + motor bell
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
        steady_mps: [0.0, 0.0, 0.0]        # outdoor (MBZIRC): set a scenario's wind here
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
