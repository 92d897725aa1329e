# Paper Fig. 9(a): nonlinear softening profile (9), k*(y) = 0.1 exp(-0.5 (y0* - y)) N/mm, sine force.
# Achievable window of this profile on the reference plant: 0.0064-0.055 N (0.0538 N at
# the 2.45 kV left beside the probe); the sine spans 0.011-0.045 N (dea_ic_cli.model.statics).
description: "Fig. 9(a): softening k*(y), 0.1 Hz sine"
profile: {kind: softening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 1.8, y_max_mm: 3.2, grid_points: 50}
force: {kind: sine, frequency_hz: 0.1, mean_N: 0.028, amplitude_N: 0.017, phase_deg: -90}
simulation: {duration_s: 20, seed: 5}
