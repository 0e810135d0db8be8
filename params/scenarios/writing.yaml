description: aerial writing on a wall (thesis 5.9, Fig 5.5-5.11) — take off, approach, write writing.text, retreat, land
graph: sim_writing
duration_s: 200
end_state: Landed
end_hold_s: 1.0
evaluate: writing
