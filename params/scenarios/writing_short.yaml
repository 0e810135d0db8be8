description: short aerial-writing check (scenario test) — "=" at 25 cm/s, 1 m high, starting 0.65 m from the wall
graph: sim_writing
set: ["writing.text==", "writing.speed_mps=0.25", "writing.accel_mps2=0.12", "writing.sequence.settle_s=1.0",
      "writing.sequence.dwell_s=0.5", "writing.sequence.min_transfer_s=1.5", "mission.start_delay_s=0.5",
      "sim.plant.ground.init_xy_m=[0.35,0.0]", "mission.takeoff_altitude_m=1.0", "writing.surface_r_WT_m=[1.0,0.0,1.0]"]
duration_s: 60
end_state: Landed
end_hold_s: 1.0
evaluate: writing
require: {ee_max_abs_mm: [5.0, 5.0, 5.0]}   # as writing
