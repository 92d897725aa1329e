# Paper Fig. 9(d): nonlinear stiffening profile, AM square-wave force.
description: "Fig. 9(d): stiffening k*(y), AM square wave"
profile: {kind: stiffening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 2.0, y_max_mm: 3.2, grid_points: 50}
force: {kind: am_square, low_N: 0.013, high_N: 0.050, carrier_period_s: 2.0, envelope_period_s: 10.0}
simulation: {duration_s: 20, seed: 8}
