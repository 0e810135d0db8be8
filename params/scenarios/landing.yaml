description: "thesis 3.6 / MBZIRC 2017 — take off, wait at the figure-eight cross point, detect the landing pattern on the moving ground vehicle with the downward camera, follow it and land on it (Fig 3.10); --set target.speed=V (Table 3.1, 1.3-5.7 m/s)"
graph: sim_landing
params: [missions/landing.yaml]
duration_s: 70
end_state: Landed
end_hold_s: 1.5
evaluate: landing
plots: [landing]
# success: at rest on the deck after a touchdown inside the speed/tilt limits; goal e_xy <= 15 cm
require: {landing_success: true, landing_e_xy_m: 0.15}
