description: graph fault (issue 19 item 5) — in the split layout (every node group its own process) the estimation process (estimator + fault monitor) killed while hovering; the NMPC stops commanding on stale odometry, the MAVLink node stops streaming and, with land_on_stale, asks PX4 for AUTO.LAND at once; the recorder keeps recording
graph: sim_nmpc
layout: split
params: [missions/hover.yaml]
set: ["mavlink.land_on_stale=true"]    # the link asks PX4 to land when its controllers go silent (off by default)
kill: {process: estimation, at_s: 12.0, signal: SIGKILL}
duration_s: 24
evaluate: generic
evaluate_after_s: 6
# the NMPC's state_timeout_s and the link's max_command_age_s (0.25 s) come before COM_OF_LOSS_T (0.5 s)
require: {failsafe_delay_s: 1.2, disarmed_after_kill: true, landed: true, drift_m: 1.0, climb_m: 0.1}
