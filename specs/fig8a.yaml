# Paper Fig. 8(a): linear profile k* = 0.013 N/mm, y0* = 2.9 mm, 0.1 Hz sine force.
# Forces 0.005-0.025 N lie inside this plant's achievable window 0.0032-0.0280 N (docs/reference-plant.md; dea-ic statics specs/fig8a.yaml).
description: "Fig. 8(a): linear k* = 0.013 N/mm, 0.1 Hz sine"
profile: {kind: linear, k_star_N_per_mm: 0.013, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 0.9, y_max_mm: 2.9, grid_points: 50}
force: {kind: sine, frequency_hz: 0.1, mean_N: 0.0150, amplitude_N: 0.0100, phase_deg: -90}
simulation: {duration_s: 20, seed: 1}
