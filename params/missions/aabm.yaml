# Thesis 3.7.2 (Fig 3.18-3.20): a 10-layer wavy virtual print path at <= 5 cm/s. ASSUMED geometry
# (the thesis gives none): a 0.4 m circle with an 8-lobe 3 cm radial wave, 2 cm per layer, first
# layer at 1 m, starting right above the take-off point.
mission:
  ros__parameters:
    mission: path
    path_generator: wavy_print
    takeoff_altitude_m: 1.0
    path_center: [-0.4, 0.0, 1.0]          # start point (centre + radius, 0, 0) = above the take-off point
    path_radius_m: 0.4
    path_wave_m: 0.03
    path_lobes: 8
    path_layers: 10
    path_layer_h_m: 0.02
    path_speed_mps: 0.05
    path_ramp_s: 5.0
    path_settle_s: 8.0           # hover at the start point: the integral terms settle after take-off
    land_at_end: false
