# Paper Fig. 8(b): linear profile k* = 0.013 N/mm, AM square-wave force.
description: "Fig. 8(b): linear k* = 0.013 N/mm, AM square wave"
profile: {kind: linear, k_star_N_per_mm: 0.013, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 0.9, y_max_mm: 2.9, grid_points: 50}
force: {kind: am_square, low_N: 0.005, high_N: 0.024, carrier_period_s: 2.0, envelope_period_s: 10.0}
simulation: {duration_s: 20, seed: 2}
