# An identified actuator given as polynomials (paper Fig. 7 style), ascending powers of y in mm.
# The coefficients are degree-8 least-squares fits of the reference plant over 0.5-5 mm, so this
# spec exercises the identified-plant path end to end; replace them with your own identification.
description: "identified (polynomial) plant, linear k* = 0.05 N/mm, 0.1 Hz sine"
plant:
  kind: identified
  identified:
    m_g: 2.05
    fit_range_mm: [0.5, 5.0]   # where the polynomials were fitted (an auto design domain stays inside it)
    a21: [335261, -1.03193e+06, 1.36125e+06, -1.01817e+06, 468110, -134555, 23524, -2285.47, 94.5462]   # 1/s^2
    a22: [-48.7805]   # 1/s
    a23: [-8.56867, 66835.8, -129.288, -1303.58, -145.392, 124.081, -23.535, 2.06637, -0.0731835]   # mm/s^2
    a31: [-2.23217e-06, 0.0443341, -2.99946e-05, -0.000452938, -2.9126e-05, 2.46965e-05, -3.97654e-06, 2.95201e-07, -8.80749e-09]   # 1/(mm s)
    a33: [-2]   # 1/s
    b21: [0, 2414.55]   # mm/(s^2 kV^2)
    Ce_nF: [0.111681, 0, 0.00494983]   # nF
    Re_kohm: [20, 0, 0.886427]   # kOhm
profile: {kind: linear, k_star_N_per_mm: 0.05, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 1.6, y_max_mm: 3.2, grid_points: 50}
force: {kind: sine, frequency_hz: 0.1, mean_N: 0.026, amplitude_N: 0.016, phase_deg: -90}
simulation: {duration_s: 20, seed: 12}
