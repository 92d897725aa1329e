# Paper Fig. 9(c): nonlinear stiffening profile (9), k*(y) = 0.1 exp(+0.5 (y0* - y)) N/mm, sine force.
# Achievable window of this profile on the reference plant: 0.0064-0.070 N (0.068 N at
# 2.45 kV); the sine spans 0.013-0.057 N.
description: "Fig. 9(c): stiffening k*(y), 0.1 Hz sine"
profile: {kind: stiffening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 2.0, y_max_mm: 3.2, grid_points: 50}
force: {kind: sine, frequency_hz: 0.1, mean_N: 0.035, amplitude_N: 0.022, phase_deg: -90}
simulation: {duration_s: 20, seed: 7}
