# Linear position MPC with soft state constraints (thesis 3.4-3.5), AABM variant (3.7.1): first-order
# attitude model (eq 3.26), 50 ms x 1.0 s horizon, bounded integral terms (eq 3.27), time-varying
# full-state references. Gains and model coefficients: the schema defaults (safemav.mpc.params,
# marked ASSUMED there) unless set here. The attitude loop it commands is the PixRacer's (emulated
# in simulation: sim.emulator.px4.*).
mpc:
  ros__parameters:
    model: aabm
    dt_s: 0.05                 # thesis
    horizon_steps: 20          # thesis AABM: 1.0 s
    rate_hz: 20.0              # thesis: 20 Hz position loop
    output_rate_hz: 100.0      # the last solve re-sent every 10 ms (PX4 offboard stream, simulator lockstep)
    state_timeout_s: 0.1
    tick_deadline_ms: 10.0
    use_rates: false
# The MAVLink node drives PX4 with SET_ATTITUDE_TARGET in this graph; the normalised thrust depends on
# the measured battery voltage. Its voltage timeout runs on the wall clock: in a lockstep run on a
# loaded machine (real-time factor 0.2) BATTERY_STATUS (2 Hz simulated) can be > 5 s of wall time
# apart, the thrust model then falls back to the nominal voltage and the vehicle sinks or climbs
# 1-5 cm (seen in `safemav sim aabm`). A slow voltage is still the best voltage: keep it.
# The MPC commands newtons; the link turns them into PX4's normalised thrust with its thrust command model
# (mavlink.thrust: the propulsion model by default; `safemav identify` writes an identified Fig 3.4 hover
# line as mavlink.thrust.mode: linear_hover, hover_a, hover_b).
mavlink:
  ros__parameters:
    output_mode: attitude
    battery_timeout_s: 120.0
