# Robust interaction control: the profile and AM square wave of Fig. 9(d), designed and verified
# over C10 and E_v +-10 % (the membrane's hyperelastic modulus and the Maxwell branch's modulus).
# Forces: the window every sampled plant of the box can hold between the usable voltages
# (dea-ic statics) is 0.0221-0.0573 N, set by C10 = 0.153 MPa (low end) and C10 = 0.187 MPa (high
# end); fig9d's 0.013-0.050 N leaves it, so the pulses here span 0.027-0.052 N, about 5 mN (five
# times the load-cell noise) inside each end.
# Estimator: low-pass and filtered derivative.  The default observer runs the nominal mechanics,
# so on a softer membrane its estimate sits off the calibrated reading and the true actuator rests
# about 0.1 mm off the desired curve (rig RMS e_i 98 um on the worst-case plant, steps never
# settle; docs/design.md); the derivative estimator has unit static gain and no such bias.
# Try: dea-ic design specs/fig9d-robust.yaml && dea-ic simulate --truth worst-case
description: "Fig. 9(d) robust: stiffening k*(y), AM square wave, C10 and E_v +-10 %"
profile: {kind: stiffening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5, y0_star_mm: 2.9}
shaping: {omega_k_rad_per_s: 15, M_s: 2}
design: {lambda: 1.0, W: identity, y_min_mm: 2.0, y_max_mm: 3.2, grid_points: 50}
force: {kind: am_square, low_N: 0.027, high_N: 0.052, carrier_period_s: 2.0, envelope_period_s: 10.0}
simulation: {duration_s: 20, seed: 8}
sensing: {velocity_estimator: derivative}
uncertainty: {parameters: {C10_MPa: 10%, E_v_MPa: 10%}}
