# Paper Fig. 8(c): linear profile k* = 0.2 N/mm, 0.1 Hz sine force (window 0.0069-0.0779 N).
description: "Fig. 8(c): linear k* = 0.2 N/mm, 0.1 Hz sine"
profile: {kind: linear, k_star_N_per_mm: 0.2, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 0.5, y_max_mm: 5.0, grid_points: 50}
force: {kind: sine, frequency_hz: 0.1, mean_N: 0.042, amplitude_N: 0.033, phase_deg: -90}
simulation: {duration_s: 20, seed: 3}
