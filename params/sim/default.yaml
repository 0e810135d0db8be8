# Simulator defaults (plant parameters come from the vehicle file's sim: block).
sim:
  ros__parameters:
    lockstep: true
    speed_factor_unarmed: 1.0
    truth_every: 1
    # lockstep hands each tick's setpoint to the flight controller the instant the tick starts; in real
    # time it arrives ~2.3 ms (median, safemav bench graph) after its IMU sample and the mixer takes it at
    # its next 250 Hz step: ~4 ms that lockstep adds at the mixer output (0 ms gave a failure response
    # that real time could not match: detection 0.085 against 0.118 s, altitude loss 0.074 against 0.167 m)
    lockstep_link_delay_s: 0.004
    # Real time's delay also varies: the setpoint's age when the emulator gets it, 4500 setpoints of a
    # real-time showcase here: median 3 ms, p90 5-8 ms, p99 13 ms, max 18-20 ms. `--set
    # sim.lockstep_link_delay_s=0.003 --set sim.lockstep_link_delay_p99_s=0.013` draws each setpoint's delay
    # from a log-normal with that median and p99 (seeded; MAVLink face). Not the default: with it the step
    # settles in 2.52 s, over the thesis's 2.5 s that `step` requires (README, "Real time on two cores").
    lockstep_link_delay_p99_s: 0.0
    emulator:
      # the emulator sends PX4's onboard-link streams at PX4's rates; the MAVLink node switches off the
      # ones it does not read (mavlink.stream_requests, SET_MESSAGE_INTERVAL -1) when it connects
      # wall time the emulator waits for this tick's commands before it goes on with the old ones
      # (counted as lockstep_timeouts): generous, so a loaded machine slows the run down instead of
      # changing its outcome
      lockstep_timeout_s: 1.0
