# Paper Fig. 10(c): mass-spring-damper profile (10), k* = 0.1 N/mm, tau = 2 s, delta = 0.4
# (m* = k* tau^2, b* = 2 delta sqrt(k* m*)), Table I row 3 with omega_k = 1.5 rad/s, step forces
# inside the k* = 0.1 window 0.0065-0.0645 N.
description: "Fig. 10(c): mass-spring-damper, tau = 2 s, delta = 0.4, steps"
profile: {kind: msd, k_star_N_per_mm: 0.1, y0_star_mm: 2.9, tau_s: 2.0, delta: 0.4}
shaping: {omega_k_rad_per_s: 1.5, M_s: 2}
# Domain 1.0-4.0 mm: it holds the rest positions (2.45-2.75 mm) and the spikes after each step
# (about 0.5 mm) with margin, and its gain passes the loop certificate with the default computation
# delay of one control period.  The former 0.7-4.5 mm domain needed gains about 5x larger (fastest
# closed-loop pole 1.2e3 rad/s) that destabilise the self-sensed rig loop with that delay (the
# load-cell contact mode near 370 Hz grows at about 130 1/s; emulated: sensing RMS 25 um, the steps
# never settle); narrower domains (1.5-4.0 mm and less) give gains so small that the force step
# pushes y out of the domain.
design: {lambda: 1.0, W: identity, y_min_mm: 1.0, y_max_mm: 4.0, grid_points: 50}
force: {kind: steps, points: [[0, 0.015], [5, 0.045], [20, 0.015]]}
simulation: {duration_s: 35, seed: 11}
