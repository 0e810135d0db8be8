# Simulator defaults (plant parameters come from the vehicle file's sim: block).
sim:
  ros__parameters:
    lockstep: true
    speed_factor_unarmed: 1.0
    truth_every: 1
    # lockstep would hand each tick's setpoint to the flight controller the instant the tick starts; in real
    # time it arrives later, and by a varying amount: measured here (the setpoint's age when the emulator
    # gets it, 4500 setpoints of a real-time showcase) median 3 ms, p90 5-8 ms, p99 13 ms, max 18-20 ms.
    # Lockstep draws each setpoint's delay from a log-normal with that median and p99 (seeded; the MAVLink
    # face), then the mixer takes it at its next 250 Hz step as in real time. (A fixed 0 ms gave a failure
    # response real time could not match: detection 0.085 against 0.118 s, altitude loss 0.074 against 0.167 m;
    # lockstep_link_delay_p99_s: 0 gives the fixed delay, added at the mixer output.)
    lockstep_link_delay_s: 0.003
    lockstep_link_delay_p99_s: 0.013
    emulator:
      # the emulator sends PX4's onboard-link streams at PX4's rates; the MAVLink node switches off the
      # ones it does not read (mavlink.stream_requests, SET_MESSAGE_INTERVAL -1) when it connects
      # wall time the emulator waits for this tick's commands before it goes on with the old ones
      # (counted as lockstep_timeouts): generous, so a loaded machine slows the run down instead of
      # changing its outcome
      lockstep_timeout_s: 1.0
