# Paper Fig. 8(c): linear profile k* = 0.2 N/mm, 0.1 Hz sine force 0.012-0.064 N
# (window 0.0069-0.0779 N at 2.5 kV, 0.0755 N at the 2.45 kV left beside the 50 V probe).
description: "Fig. 8(c): linear k* = 0.2 N/mm, 0.1 Hz sine"
profile: {kind: linear, k_star_N_per_mm: 0.2, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 2.2, y_max_mm: 3.2, grid_points: 50}
force: {kind: sine, frequency_hz: 0.1, mean_N: 0.038, amplitude_N: 0.026, phase_deg: -90}
simulation: {duration_s: 20, seed: 3}
