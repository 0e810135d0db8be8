# safemav campaign robustness (issue 19, item 3): how far the plant may differ from the controllers'
# model before a scenario stops meeting its figure, and before it goes unstable.
#
# Every axis is swept alone; the rest of the plant keeps the vehicle file's default mismatch
# (params/vehicles/hex_bidir.yaml, sim.plant: mass +4 %, k_T within +-5 %, k_M +8 %, CoM ~1.5 cm, inertia
# products, mocap jitter), and lockstep keeps its 4 ms link delay (params/sim/default.yaml). Each run is
# a normal `safemav sim SCENARIO --set ...` run of the whole graph, in its own folder.
#
# axis values (what the axis means: safemav_tools.campaign_robustness.AXES):
#   mass_pct     plant mass against the model's (Table 4.2) [%]              -> sim.plant.mass_scale
#   thrust_pct   every motor's thrust coefficient, on top of its spread [%]  -> sim.plant.k_T_scale
#   com_x_cm     centre of mass off the geometric centre along x_B [cm]      -> sim.plant.com_offset_m[0]
#   latency_ms   command latency on top of lockstep's link delay [ms]        -> sim.lockstep_link_delay_s
#   wind_mps     steady wind along x_W [m/s]                                  -> sim.plant.wind.steady_mps[0]
#
# Per scenario: the figure is the scenario file's own `require:` (README figures with their margins);
# `stable:` says what "still flying under control" means, in the same rule language (a number is an
# upper bound, true/false must match, a metric the run did not produce fails).
# `max_declarations`: how many motor failures the health monitor may declare for the figure to count
# (issue 19: no false alarm; motor_failure_hover has its one real failure).
scenarios:
  hover:               {metric: hover_rmse_m, stable: {position_max_err_m: 0.5}, max_declarations: 0}
  waypoints:           {metric: position_rmse_m, stable: {position_max_err_m: 0.5}, max_declarations: 0}
  step:                {metric: settle_time_s, stable: {settle_time_s: 8.0}, max_declarations: 0}
  motor_failure_hover: {metric: altitude_loss_m, stable: {recovered: true}, max_declarations: 1}
axes:
  mass_pct:   [-20, -10, 4, 10, 20]
  thrust_pct: [-15, -10, -5, 0, 5]
  com_x_cm:   [1.2, 2, 3, 4]
  latency_ms: [0, 10, 20, 30, 40, 60]
  wind_mps:   [0, 2, 4, 6, 8, 10]
seeds: [1]
# issue 19's goal: every scenario stable over these ranges, and meeting its figure over the inner ones
goal:
  stable: {mass_pct: [-20, 20], thrust_pct: [-15, 0], latency_ms: [0, 40]}
  figure: {mass_pct: [-10, 10], latency_ms: [0, 20]}
