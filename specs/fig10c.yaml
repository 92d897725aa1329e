# Paper Fig. 10(c): mass-spring-damper profile (10), k* = 0.1 N/mm, tau = 2 s, delta = 0.4
# (m* = k* tau^2, b* = 2 delta sqrt(k* m*)), Table I row 3 with omega_k = 1.5 rad/s, step forces
# inside the k* = 0.1 window 0.0065-0.0645 N.
description: "Fig. 10(c): mass-spring-damper, tau = 2 s, delta = 0.4, steps"
profile: {kind: msd, k_star_N_per_mm: 0.1, y0_star_mm: 2.9, tau_s: 2.0, delta: 0.4}
shaping: {omega_k_rad_per_s: 1.5, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 0.7, y_max_mm: 4.5, grid_points: 50}
force: {kind: steps, points: [[0, 0.015], [5, 0.045], [20, 0.015]]}
# control_delay_samples: 0 -- with the default one control period of computation delay this design's
# rig loop degrades (fastest pole ~1.2e3 rad/s on [0.7, 4.5] mm; sensing RMS 7.5 -> 25 um, the force steps
# never settle); kept at 0 until design accounts for the sampled loop.
simulation: {control_delay_samples: 0, duration_s: 35, seed: 11}
