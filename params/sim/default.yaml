# Simulator defaults (plant parameters come from the vehicle file's sim: block).
sim:
  ros__parameters:
    lockstep: true
    speed_factor_unarmed: 1.0
    truth_every: 1
    emulator:
      # wall time the emulator waits for this tick's commands before it goes on with the old ones
      # (counted as lockstep_timeouts): generous, so a loaded machine slows the run down instead of
      # changing its outcome
      lockstep_timeout_s: 1.0
