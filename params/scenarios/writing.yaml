description: aerial writing on a wall (thesis 5.9, Fig 5.5-5.11) — take off, approach, write writing.text, retreat, land
graph: sim_writing
duration_s: 400                 # ends at Landed (E=mc^2 at 40 cm, 7.5 cm/s writes for ~5 min)
end_state: Landed
end_hold_s: 1.0
evaluate: writing
require: {ee_max_abs_mm: [5.0, 5.0, 5.0]}   # per contact-frame axis; thesis +-10 mm (measured +-3.1 mm)
