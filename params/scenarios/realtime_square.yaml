description: take-off, hover, a short square (1 m) and landing with the whole onboard graph (recorder and bridge included) — fly it with --realtime (issue 18; the scenario test does)
graph: sim_showcase
params: [missions/square_short.yaml]
duration_s: 45
end_state: Landed
evaluate: mission
evaluate_after_s: 6
require: {landed: true}
