"""The kernel's stages, each alone: controller step, force loop, electrical substeps, mechanics RK4.

Parameters are written out here (not built from a spec) so that every expected value is a hand
computation on those numbers, or a closed-form solution.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import integrate, signal

from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.model.profiles import Profile
from dea_ic_cli.sensing.rls import rls_update, rls_update_2
from dea_ic_cli.sim.records import (
    MAX_CONTROL_DELAY,
    ControllerParams,
    ControllerState,
    ElectricalParams,
    ElectricalState,
    ForceLoopParams,
    ForceLoopState,
    MechanicsParams,
    MechanicsState,
    TableParams,
)
from dea_ic_cli.sim.setup import profile_zoh
from dea_ic_cli.sim.stages import controller_step, electrical_tick, force_loop_step, mechanics_rk4
from dea_ic_cli.sim.tables import tabulate

ROUNDING_RTOL = 1e-13
"""The stages and the hand computations do the same few double-precision operations, possibly in
another order: agreement to a few ulp."""

TC_S = 2e-4
K_STATIC = np.array([150.0, 7.4, 0.057])  # kV^2 per [mm s, mm, mm/s], the size of fig8a's K


def _static_params(delay=0, u_min=0.0, u_max=6.25, k_aw=200.0, K=K_STATIC):
    # 1/k*(y) linear in y on the grid 0 .. 5 mm, so that linear interpolation reproduces it exactly
    y_grid = np.linspace(0.0, 5.0, 11)
    return ControllerParams(
        K=np.asarray(K, float), n_i=0, control_period_s=TC_S, u_min_kV2=u_min, u_max_kV2=u_max,
        anti_windup_per_s=k_aw, y0_star_mm=2.9, inv_k_star_y0_mm=0.0, inv_k_star_dy_mm=0.5,
        inv_k_star_mm_per_N=50.0 + 4.0 * y_grid, A_i_d=np.zeros((2, 2)), B_fi_d=np.zeros(2), B_y0i_d=np.zeros(2),
        delay_samples=delay)


def _state(x_s=-0.12, u0=1.5, x_i=(0.0, 0.0)):
    return ControllerState(x_s, x_i[0], x_i[1], (u0,) * MAX_CONTROL_DELAY)


def test_controller_step_static_profile_by_hand():
    p, s = _static_params(), _state()
    y, v, f = 2.3, 0.7, 0.012
    out, s1 = controller_step(p, s, y, v, f)
    y_star = 2.9 - f * (50.0 + 4.0 * y)  # (9), 1/k*(y) = 50 + 4 y mm/N
    e_i = y - y_star  # (11)
    u_raw = -(150.0 * -0.12 + 7.4 * y + 0.057 * v)  # (18)
    assert 0.0 < u_raw < 6.25  # not saturated
    np.testing.assert_allclose([out.y_star_mm, out.e_i_mm, out.u_raw_kV2], [y_star, e_i, u_raw], rtol=ROUNDING_RTOL)
    assert out.saturated == 0.0
    assert out.u_kV2 == out.u_raw_kV2 and out.v_kV == math.sqrt(out.u_kV2)  # no delay
    np.testing.assert_allclose(s1.x_s_mm_s, -0.12 + TC_S * e_i, rtol=ROUNDING_RTOL)  # (12), A_s = 0, B_s = 1
    assert (s1.x_i1_mm, s1.x_i2_mm_per_s) == (0.0, 0.0)
    assert s1.u_delay_kV2[0] == out.u_raw_kV2  # the computed u enters the line


def test_controller_step_saturates_and_back_calculation_relaxes_u_raw():
    p = _static_params(u_max=0.5, k_aw=200.0)
    y, v = 2.3, 0.0
    f = (2.9 - y) / (50.0 + 4.0 * y)  # y = y*: e_i = 0, only the anti-windup moves x_s
    s = _state(x_s=-0.12)
    out, s1 = controller_step(p, s, y, v, f)
    u_raw = -(150.0 * -0.12 + 7.4 * y)
    assert u_raw > 0.5 and out.saturated == 1.0 and out.u_kV2 == 0.5
    assert abs(out.e_i_mm) < 1e-15
    aw = (200.0 / 150.0) * (0.5 - u_raw)  # (k_aw / K_s)(u_c - u_raw)
    np.testing.assert_allclose(s1.x_s_mm_s, -0.12 + TC_S * (out.e_i_mm - aw), rtol=ROUNDING_RTOL)
    # u_raw = -K x_m relaxes towards the clamp by the factor (1 - k_aw T_c) per control period
    excess = [out.u_raw_kV2 - 0.5]
    for _ in range(20):
        out, s1 = controller_step(p, s1, y, v, f)
        excess.append(out.u_raw_kV2 - 0.5)
    assert excess[-1] > 0 and out.saturated == 1.0
    np.testing.assert_allclose(np.array(excess[1:]) / np.array(excess[:-1]), 1.0 - 200.0 * TC_S, rtol=1e-9)
    assert all(u == 0.5 for u in s1.u_delay_kV2[:5])


def test_controller_step_clamps_below():
    p = _static_params(u_min=0.5)
    out, _ = controller_step(p, _state(x_s=0.0), 2.3, 0.0, 0.0)  # u_raw = -7.4 * 2.3 < 0
    assert out.u_raw_kV2 < 0.5 and out.u_kV2 == 0.5 and out.saturated == 1.0


@pytest.mark.parametrize("delay", [0, 1, 3, MAX_CONTROL_DELAY])
def test_controller_delay_line_applies_u_delay_samples_later(delay):
    p = _static_params(delay=delay)
    s = _state(u0=1.25)
    computed, applied = [], []
    for j in range(12):
        out, s = controller_step(p, s, 2.3 + 0.001 * j, 0.0, 0.01)  # a different u at every sample
        assert out.saturated == 0.0
        computed.append(out.u_raw_kV2)
        applied.append(out.u_kV2)
    expected = [1.25] * delay + computed[:12 - delay]  # the line starts filled with the holding u
    assert applied == expected


def test_controller_step_msd_profile_by_hand():
    k, m, b = 0.2, 0.2 * 0.5**2, 2 * 0.7 * math.sqrt(0.2 * 0.2 * 0.5**2)
    profile = Profile("msd", k, 2.9, m_star_N_s2_per_mm=m, b_star_N_s_per_mm=b)
    Ad, Bf, By = profile_zoh(profile, TC_S)
    # the exact ZOH of (10), against scipy's
    A = np.array([[0.0, 1.0], [-k / m, -b / m]])
    B = np.array([[0.0, 0.0], [-1.0 / m, k / m]])  # columns f, y0* (f enters with -1/m*, see profiles.py)
    Ad_ref, Bd_ref, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 2))), TC_S, method="zoh")
    np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.column_stack([Bf, By]), Bd_ref, rtol=1e-12, atol=1e-15)
    K = np.array([47.8, -8.4, 2.8, 22.0, 0.127])  # on [x_s, x_i1, x_i2, y, v], the size of fig10a's K
    p = ControllerParams(K=K, n_i=2, control_period_s=TC_S, u_min_kV2=0.0, u_max_kV2=6.25, anti_windup_per_s=200.0,
                         y0_star_mm=2.9, inv_k_star_y0_mm=0.0, inv_k_star_dy_mm=1.0, inv_k_star_mm_per_N=np.ones(3),
                         A_i_d=Ad, B_fi_d=Bf, B_y0i_d=By, delay_samples=0)
    x_i = (2.8, 0.3)
    y, v, f = 2.7, -0.2, 0.03
    out, s1 = controller_step(p, _state(x_s=-0.79, x_i=x_i), y, v, f)
    assert out.y_star_mm == 2.8  # (10): y* = C_i x_i, the state before this sample's update
    u_raw = -(47.8 * -0.79 + 22.0 * y + 0.127 * v) - (-8.4 * 2.8 + 2.8 * 0.3)  # (18)
    assert 0.0 < u_raw < 6.25 and out.saturated == 0.0
    np.testing.assert_allclose(out.u_raw_kV2, u_raw, rtol=ROUNDING_RTOL)
    np.testing.assert_allclose(s1.x_s_mm_s, -0.79 + TC_S * (y - 2.8), rtol=ROUNDING_RTOL)
    x_next = Ad @ np.array(x_i) + Bf * f + By * 2.9
    np.testing.assert_allclose([s1.x_i1_mm, s1.x_i2_mm_per_s], x_next, rtol=ROUNDING_RTOL)


# -- force loop ------------------------------------------------------------------------------------
FORCE_P = ForceLoopParams(kp=5.0, ki_per_s=50.0, kd_s=0.001, period_s=5e-4, force_limit_N=2.0, integral_band_N=0.002)


def test_force_loop_pid_with_feedforward_by_hand():
    s = ForceLoopState(integral_N=0.003, e_prev_N=0.0005, F_motor_N=0.0)
    s1 = force_loop_step(FORCE_P, s, 0.02, 0.019, False)
    e = 0.02 - 0.019
    F = 0.02 + 5.0 * e + 0.003 + 0.001 * (e - 0.0005) / 5e-4
    np.testing.assert_allclose(s1.F_motor_N, F, rtol=ROUNDING_RTOL)
    np.testing.assert_allclose(s1.integral_N, 0.003 + 50.0 * 5e-4 * e, rtol=ROUNDING_RTOL)  # |e| < band
    assert s1.e_prev_N == e
    s_first = force_loop_step(FORCE_P, s, 0.02, 0.019, True)  # first sample: no derivative term
    np.testing.assert_allclose(s_first.F_motor_N, 0.02 + 5.0 * e + 0.003, rtol=ROUNDING_RTOL)


def test_force_loop_conditional_integration():
    s = ForceLoopState(integral_N=0.0, e_prev_N=0.0, F_motor_N=0.0)
    # outside the integration band: no integration
    assert force_loop_step(FORCE_P, s, 0.02, 0.01, False).integral_N == 0.0
    # saturated, and the error would load the limit further: clamp, no integration
    p = FORCE_P._replace(integral_band_N=math.inf)
    s_sat = ForceLoopState(integral_N=1.99, e_prev_N=0.01, F_motor_N=2.0)
    s1 = force_loop_step(p, s_sat, 0.5, 0.49, False)
    assert s1.F_motor_N == 2.0 and s1.integral_N == 1.99
    # saturated, but the error unloads the limit: integrates
    s2 = force_loop_step(p, s_sat, 0.5, 0.51, False)
    assert s2.F_motor_N == 2.0 and s2.integral_N < 1.99


# -- electrical substeps ---------------------------------------------------------------------------
T_S = 5e-5
CE_NF, RE_KOHM = 0.14, 25.0
TAU_S = RE_KOHM * 1e-6 * CE_NF  # 3.5 us


def _elec(n_sub=4, probe_kV=0.0, decay=0.0, i_lim_uA=1e9, v_max=2.5, w_p=2 * math.pi * 1000.0):
    jh = np.arange(1, n_sub + 1) * (T_S / n_sub)
    return ElectricalParams(v_max_kV=v_max, probe_amplitude_kV=probe_kV, probe_rad_per_s=w_p, amplifier_decay=decay,
                            current_limit_uA=i_lim_uA, substeps=n_sub, substep_s=T_S / n_sub, acquisition_period_s=T_S,
                            probe_cos=np.cos(w_p * jh), probe_sin=np.sin(w_p * jh))


@pytest.mark.parametrize("n_sub", [1, 4])
def test_rc_circuit_charges_as_the_closed_form_exponential(n_sub):
    # (33) with a constant voltage from q = 0: q(t) = Ce v (1 - exp(-t / (Re Ce))), exactly per substep
    p = _elec(n_sub)
    s = ElectricalState(v_amp_kV=1.2, q_uC=0.0, i_mean_uA=0.0)
    q_prev = 0.0
    for n in range(1, 6):
        s, u_mean = electrical_tick(p, s, 1.2, (n - 1) * T_S, CE_NF, RE_KOHM)
        q = CE_NF * 1.2 * (1.0 - math.exp(-n * T_S / TAU_S))
        np.testing.assert_allclose(s.q_uC, q, rtol=1e-12)
        np.testing.assert_allclose(s.i_mean_uA, (q - q_prev) / T_S, rtol=1e-9)  # mean current of the period
        assert u_mean == pytest.approx(1.2**2, rel=1e-15)
        q_prev = q


def test_amplifier_lag_is_exact_over_the_substeps():
    w_a = 2 * math.pi * 1000.0
    p = _elec(4, decay=math.exp(-w_a * T_S / 4))
    s, _ = electrical_tick(p, ElectricalState(0.0, 0.0, 0.0), 2.0, 0.0, CE_NF, RE_KOHM)
    np.testing.assert_allclose(s.v_amp_kV, 2.0 * (1.0 - math.exp(-w_a * T_S)), rtol=1e-12)


def test_current_limit_ramps_the_voltage_and_the_rc_follows_the_ramp_exactly():
    # current limit: |dv/dt| <= I_lim / Ce, a ramp of slope r from equilibrium; the RC response
    # to a ramp is q(t) = Ce (v0 + r t - r tau (1 - exp(-t / tau)))
    i_lim = 20.0  # uA: r = 143 kV/s, 7 V per 50 us tick
    p = _elec(4, decay=0.0, i_lim_uA=i_lim)
    r = i_lim / CE_NF
    v0 = 0.5
    s = ElectricalState(v0, CE_NF * v0, 0.0)
    for n in range(1, 4):
        s, _ = electrical_tick(p, s, 2.0, (n - 1) * T_S, CE_NF, RE_KOHM)
        t = n * T_S
        np.testing.assert_allclose(s.v_amp_kV, v0 + r * t, rtol=1e-12)
        np.testing.assert_allclose(s.q_uC, CE_NF * (v0 + r * t - r * TAU_S * (1.0 - math.exp(-t / TAU_S))),
                                   rtol=1e-11)


def test_amplifier_never_exceeds_v_max_with_the_probe():
    p = _elec(4, probe_kV=0.3, decay=0.5)
    s = ElectricalState(2.4, CE_NF * 2.4, 0.0)
    for n in range(40):
        s, u = electrical_tick(p, s, 2.45, n * T_S, CE_NF, RE_KOHM)
        assert 0.0 <= s.v_amp_kV <= 2.5 and u <= 2.5**2


# -- mechanics -------------------------------------------------------------------------------------
RK4_ATOL_MM = 5e-7
"""RK4 at h = 50 us against an adaptive reference over 20 ms: the truncation error is ~1e-9 mm; what
remains is the plant table's linear interpolation (relative error 1e-6 of each function, see
sim/tables.py) integrated over the motion: measured 1.1e-7 mm (ideal, 0.35 mm of travel) and
1.6e-7 mm (rig)."""


@pytest.mark.parametrize("rig", [False, True])
def test_mechanics_rk4_matches_an_adaptive_solver(rig):
    plant = ReferencePlant()
    profile = Profile("linear", 0.013, 2.9)
    table = tabulate(plant, profile)
    tab = TableParams(table.y0_mm, table.dy_mm, table.values)
    m_a, c_a, k_cell, c_cell = 0.03, 0.01, 20.0, 0.05
    p = MechanicsParams(acc_mm_per_s2_per_N=plant.acc_mm_per_s2_per_N, actuator_mass_kg=m_a,
                        actuator_damping_N_s_per_mm=c_a, load_cell_N_per_mm=k_cell, load_cell_damping_N_s_per_mm=c_cell,
                        step_s=5e-5)
    u, F_m, f_ext = 1.6, 0.02, 0.015
    acc = plant.acc_mm_per_s2_per_N

    def rhs(_, x):
        y, yd, x3, s, sd = x
        if rig:
            d = y - s
            f = max(0.0, k_cell * d + c_cell * (yd - sd)) if d > 0 else 0.0
        else:
            f = f_ext
        one = np.array([y])
        ydd = (plant.a21(one)[0] * y + plant.a22(one)[0] * yd + plant.a23(one)[0] * x3 + plant.b21(one)[0] * u
               - acc * f)  # (3)-(6)
        x3d = plant.a31(one)[0] * y + plant.a33(one)[0] * x3
        sdd = 1000.0 * (f - F_m - c_a * sd) / m_a if rig else 0.0
        return [yd, ydd, x3d, sd, sdd]

    x0 = np.array([2.2, 0.0, 0.1, 2.2 - 0.001, 0.0])  # load cell compressed by 1 um
    n = 400
    ref = integrate.solve_ivp(rhs, (0.0, n * 5e-5), x0, method="DOP853", rtol=1e-11, atol=1e-13,
                              t_eval=np.arange(1, n + 1) * 5e-5)
    s = MechanicsState(*x0)
    ys = []
    for _ in range(n):
        s = mechanics_rk4(p, tab, s, u, F_m, f_ext, rig)
        ys.append([s.y_mm, s.s_mm])
    ys = np.array(ys)
    assert np.ptp(ref.y[0]) > 0.01  # the DEA really moves over the interval
    np.testing.assert_allclose(ys[:, 0], ref.y[0], rtol=0, atol=RK4_ATOL_MM)
    if rig:
        np.testing.assert_allclose(ys[:, 1], ref.y[3], rtol=0, atol=RK4_ATOL_MM)
    else:
        assert np.all(ys[:, 1] == x0[3])  # the tip is not integrated in ideal mode


# -- estimator -------------------------------------------------------------------------------------
def test_scalar_rls_is_the_general_rls_to_the_last_bit():
    rng = np.random.default_rng(7)
    theta, P = np.array([25.0, 7.0]), np.diag([1e-3, 1e2])
    t0, t1, p00, p01, p11 = 25.0, 7.0, 1e-3, 0.0, 1e2
    for _ in range(2000):
        phi = rng.standard_normal(2) * np.array([1e-3, 1e2])
        z = float(rng.standard_normal())
        theta, P = rls_update(theta, P, phi, z, 0.995)
        t0, t1, p00, p01, p11 = rls_update_2(t0, t1, p00, p01, p11, phi[0], phi[1], z, 0.995)
        assert (t0, t1, p00, p01, p11) == (theta[0], theta[1], P[0, 0], P[0, 1], P[1, 1])


PROBE_ATOL_KV = 1e-10
"""The probe by angle addition against sin(w_p t) evaluated directly: both carry the rounding of the
phase w_p t (ulp(w_p t) = 4.7e-10 rad at t = 600 s, times V_p = 50 V), nothing else."""


@pytest.mark.parametrize("t0_s", [0.0, 1.23456, 599.99995])
def test_probe_by_angle_addition_is_the_sinusoid(t0_s):
    w_p, V_p = 2 * math.pi * 1000.0, 0.05
    p = _elec(4, probe_kV=V_p, decay=0.0, w_p=w_p)  # decay 0: the amplifier output is its input
    s, u_mean = electrical_tick(p, ElectricalState(1.0, CE_NF, 0.0), 1.0, t0_s, CE_NF, RE_KOHM)
    np.testing.assert_allclose(s.v_amp_kV, 1.0 + V_p * math.sin(w_p * (t0_s + T_S)), rtol=0, atol=PROBE_ATOL_KV)
    v = [1.0] + [1.0 + V_p * math.sin(w_p * (t0_s + j * T_S / 4)) for j in range(1, 5)]
    u_ref = np.mean([(a * a + a * b + b * b) / 3.0 for a, b in itertools.pairwise(v)])  # mean v^2, v linear per substep
    np.testing.assert_allclose(u_mean, u_ref, rtol=0, atol=4 * PROBE_ATOL_KV)
