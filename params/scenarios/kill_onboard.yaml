description: graph fault (issue 19 item 5) — the onboard process (link, estimation, control, recorder) killed with SIGKILL while hovering; PX4's offboard-loss failsafe lands the vehicle
graph: sim_nmpc
params: [missions/hover.yaml]
kill: {process: onboard, at_s: 12.0, signal: SIGKILL}
duration_s: 24
evaluate: generic
evaluate_after_s: 6
# The failsafe acts COM_OF_LOSS_T (0.5 s here, the emulator's fcu.offboard_loss_s; PX4's default is 1 s) after
# the last setpoint. Until then PX4 holds the last motor commands: open loop for 0.5 s the vehicle tilts ~25
# degrees and drifts ~0.6 m before the landing controller catches it (a shorter COM_OF_LOSS_T on the vehicle
# shortens that). The recorder dies with the process and loses at most its unfinished chunk
# (recorder.chunk_max_age_s 0.5 s); the evaluation reads the recovered copy (safemav.record.bag.readable).
require: {failsafe_delay_s: 0.8, disarmed_after_kill: true, landed: true, drift_m: 1.0, climb_m: 0.1, recording_gap_s: 0.8}
