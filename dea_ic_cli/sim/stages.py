"""The stages of the emulated experiment, each a small numba function of (parameters, state, inputs).

The scheduling loop (:mod:`dea_ic_cli.sim.kernel`) calls them at their rates; each stage is pure
(returns a new state record, modifies nothing) and callable from Python, so that it can be tested
alone.  Records and their units: :mod:`dea_ic_cli.sim.records`.

=======================  ==================  =====================================================
stage                    rate                paper
=======================  ==================  =====================================================
:func:`controller_step`  control, 5 kHz      (9)/(10) -> y*, e_i (11), u = -K x_m (18), clamp,
                                             shaping state (12) with back-calculation anti-windup,
                                             msd profile (10) by exact ZOH, computation delay
:func:`force_loop_step`  force loop, 2 kHz   PID on the load-cell force + reference feed-forward
:func:`sensing_tick`     acquisition, 20 kHz band-pass + RLS on (34), Ce_hat -> y (Fig. 5), observer
                                             on (3) or low-pass + filtered derivative
:func:`electrical_tick`  acquisition, 20 kHz probe, amplifier lag with current limit, RC circuit
                                             (33) on substeps
:func:`mechanics_rk4`    acquisition, 20 kHz DEA (3)-(6), actuator tip, load cell: one RK4 step
=======================  ==================  =====================================================
"""

from __future__ import annotations

import math

from ..compiled import jit
from ..sensing.selfsensing import estimator_step, interp_uniform
from .records import (
    ControllerOutput,
    ControllerState,
    ElectricalState,
    ForceLoopState,
    MechanicsState,
    ProfileState,
    SensingState,
)

# column indices of the plant table (tables.COLUMNS)
C_G, C_A22, C_A23, C_H, C_A33, C_B21, C_CE, C_RE, C_INVK = 0, 1, 2, 3, 4, 5, 6, 7, 8

RE_KV_PER_UA_PER_KOHM = 1e-6
"""1 kOhm = 1e-6 kV/uA: Re of the table (kOhm) in the units of the electrical stage."""

MM_PER_S2_PER_N_PER_KG = 1000.0
"""1 N / 1 kg = 1 m/s^2 = 1000 mm/s^2 (actuator tip acceleration)."""


# -- plant table -----------------------------------------------------------------------------------------
@jit(inline="always")
def table_row(table, y_mm):
    """Grid cell (k, w) of ``y_mm`` in a :class:`TableParams`: value = (1 - w) v[k] + w v[k + 1],
    clamped to the ends (NaN maps to the first point, so that a diverging state never indexes out
    of range)."""
    r = (y_mm - table.y0_mm) / table.dy_mm
    n = table.values.shape[0]
    if not r > 0.0:
        return 0, 0.0
    if r >= n - 1:
        return n - 2, 1.0
    k = int(r)
    return k, r - k


@jit(inline="always")
def table_at(table, k, w, col):
    """Column ``col`` of a :class:`TableParams` in the cell (k, w) of :func:`table_row`."""
    v = table.values
    return v[k, col] * (1.0 - w) + v[k + 1, col] * w


@jit(inline="always")
def _dea_acceleration(table, k, w, yd, x3, u_kV2, f_N, acc):
    """dx2/dt of (3): g(y) + a22 x2 + a23 x3 + b21 u - acc f  (4)-(6)."""
    return (table_at(table, k, w, C_G) + table_at(table, k, w, C_A22) * yd + table_at(table, k, w, C_A23) * x3
            + table_at(table, k, w, C_B21) * u_kV2 - acc * f_N)


# -- interaction controller ---------------------------------------------------------------------------
@jit(inline="always")
def profile_zoh_step(p, x1_mm, x2_mm_per_s, f_N):
    """One control period of the msd profile (10) by its exact ZOH discretisation (f held).

    Returns the new (x_i1 [mm], x_i2 [mm/s]).
    """
    A, Bf, By = p.A_i_d, p.B_fi_d, p.B_y0i_d
    n1 = A[0, 0] * x1_mm + A[0, 1] * x2_mm_per_s + Bf[0] * f_N + By[0] * p.y0_star_mm  # (10)
    n2 = A[1, 0] * x1_mm + A[1, 1] * x2_mm_per_s + Bf[1] * f_N + By[1] * p.y0_star_mm
    return n1, n2


@jit(inline="always")
def desired_displacement(p, x_i1_mm, y_mm, f_N):
    """y* of the profile (8): x_i1 for the msd profile (10) (y* = C_i x_i), else (9)
    y0* - f / k*(y) with 1/k* interpolated in its table."""
    if p.n_i > 0:
        return x_i1_mm  # (10)
    return p.y0_star_mm - f_N * interp_uniform(p.inv_k_star_y0_mm, p.inv_k_star_dy_mm, p.inv_k_star_mm_per_N,
                                               y_mm)  # (9)


@jit(inline="always")
def controller_step(p, s, y_mm, v_mm_per_s, f_N):
    """One sample of the interaction controller, in double precision.

    Parameters
    ----------
    p : ControllerParams
    s : ControllerState
    y_mm, v_mm_per_s : float
        Measured displacement and velocity (self-sensed in rig mode, true in ideal mode).
    f_N : float
        Measured force (compressive positive).

    Returns
    -------
    out : ControllerOutput
        ``out.u_kV2`` is the u to apply (and ``out.v_kV`` = sqrt of it) until the next control
        sample; the rest are this sample's diagnostics.
    state : ControllerState
        The state for the next control sample.

    Notes
    -----
    In this order:

    1. y* from the profile, (9) or (10) (y* = x_i1, the state before this sample's update);
       e_i = y - y*  (11).
    2. u_raw = -K x_m with x_m = [x_s, x_i1, x_i2, y, v] (msd) or [x_s, y, v]  (18).
    3. u_c = clamp(u_raw, u_min, u_max); saturated = (u_c != u_raw).
    4. Shaping state (12) with A_s = 0, B_s = 1 (every filter of Table I), forward Euler over T_c,
       with back-calculation anti-windup: x_s+ = x_s + T_c (e_i - (k_aw / K_s)(u_c - u_raw)), K_s = K[0]
       (no correction if K_s = 0).  For u = -K x_m this makes u_raw relax towards u_c at the rate k_aw.
    5. Delay line: the applied u is u_c of ``delay_samples`` control samples ago (slot
       ``delay_samples - 1`` of ``u_delay_kV2``), then u_c enters the line; with 0 the applied u is u_c.
    6. msd profile: x_i+ = A_i,d x_i + B_fi,d f + B_y0i,d y0*  (10), exact ZOH at T_c.
    """
    K = p.K
    n_m = K.shape[0]
    y_star = desired_displacement(p, s.x_i1_mm, y_mm, f_N)
    e_i = y_mm - y_star  # (11)
    u_raw = -K[0] * s.x_s_mm_s - K[n_m - 2] * y_mm - K[n_m - 1] * v_mm_per_s  # (18)
    if p.n_i > 0:
        u_raw -= K[1] * s.x_i1_mm + K[2] * s.x_i2_mm_per_s
    u_c = min(max(u_raw, p.u_min_kV2), p.u_max_kV2)
    sat = 1.0 if u_c != u_raw else 0.0
    aw = (p.anti_windup_per_s / K[0]) * (u_c - u_raw) if K[0] != 0.0 else 0.0
    x_s = s.x_s_mm_s + p.control_period_s * (e_i - aw)  # (12), back-calculation
    line = s.u_delay_kV2
    if p.delay_samples > 0:
        u = line[p.delay_samples - 1]
    else:
        u = u_c
    line = (u_c,) + line[:-1]
    if p.n_i > 0:
        x1, x2 = profile_zoh_step(p, s.x_i1_mm, s.x_i2_mm_per_s, f_N)
    else:
        x1, x2 = s.x_i1_mm, s.x_i2_mm_per_s
    out = ControllerOutput(u, math.sqrt(u), u_raw, sat, e_i, y_star)
    return out, ControllerState(x_s, x1, x2, line)


@jit(inline="always")
def reference_profile_step(p, r, f_N):
    """The msd profile states driven by the force actually on the DEA (for e_i_true); static
    profiles have none."""
    if p.n_i == 0:
        return r
    x1, x2 = profile_zoh_step(p, r.x_i1_mm, r.x_i2_mm_per_s, f_N)
    return ProfileState(x1, x2)


# -- force loop -----------------------------------------------------------------------------------------
@jit(inline="always")
def force_loop_step(p, s, f_ref_N, f_meas_N, first):
    """One force-loop sample: PID on the load-cell force plus the reference as feed-forward.

    Parameters
    ----------
    p : ForceLoopParams
    s : ForceLoopState
    f_ref_N, f_meas_N : float
        Reference and measured (load-cell) force.
    first : bool
        First sample of the run: no derivative term (there is no previous error).

    Returns
    -------
    ForceLoopState
        ``F_motor_N`` is the motor force to hold until the next force-loop sample.

    Notes
    -----
    e = f_ref - f_meas; F = f_ref + kp e + I + kd (e - e_prev) / T_f, clamped to +-F_lim.
    Conditional integration: I += ki T_f e only while |e| < ``integral_band_N`` and the motor is
    not saturated, or the error unloads the saturation.
    """
    e_f = f_ref_N - f_meas_N
    d_term = p.kd_s * (e_f - s.e_prev_N) / p.period_s if not first else 0.0
    F_un = f_ref_N + p.kp * e_f + s.integral_N + d_term
    flim = p.force_limit_N
    F_m = min(max(F_un, -flim), flim)
    integral = s.integral_N
    if abs(e_f) < p.integral_band_N and (F_un == F_m or (F_un > flim and e_f < 0.0)
                                         or (F_un < -flim and e_f > 0.0)):
        integral += p.ki_per_s * p.period_s * e_f
    return ForceLoopState(integral, e_f, F_m)


# -- electrical side -----------------------------------------------------------------------------------
@jit(inline="always")
def amplifier_input(p, v_cmd_kV, t_s, rig):
    """Amplifier input at t: actuation plus probe (rig mode), clamped to [0, v_max]; in ideal
    mode the commanded voltage, never above v_max."""
    if rig:
        v = v_cmd_kV + p.probe_amplitude_kV * math.sin(p.probe_rad_per_s * t_s)
        return min(max(v, 0.0), p.v_max_kV)
    return min(v_cmd_kV, p.v_max_kV)


@jit(inline="always")
def electrical_tick(p, s, v_cmd_kV, t_s, Ce_nF, Re_kohm):
    """Probe, amplifier and RC circuit (33) over one acquisition period [t, t + T).

    Parameters
    ----------
    p : ElectricalParams
    s : ElectricalState
    v_cmd_kV : float
        Actuation voltage, held over the period.
    t_s : float
        Start of the period.
    Ce_nF, Re_kohm : float
        The DEA's Ce(y), Re(y) at the start of the period, frozen over it.

    Returns
    -------
    state : ElectricalState
        Amplifier voltage and charge at t + T, and the mean current over the period (the sample of
        the integrate-and-dump current channel).
    u_mean_kV2 : float
        Mean of v^2 over the period: the actuation the mechanics see.

    Notes
    -----
    ``substeps`` substeps h = T / substeps; in each:

    - target v_tgt = clamp(v_cmd + V_p sin(w_p t_j), 0, v_max) at the substep's end t_j = t + j h
      (the probe is synthesised at the substep rate, a smooth sinusoid into the amplifier);
      sin(w_p t_j) = sin(w_p t) cos(w_p j h) + cos(w_p t) sin(w_p j h) with the substep rotations
      ``probe_cos``, ``probe_sin`` precomputed;
    - amplifier: exact first-order lag over h towards v_tgt, v1 = v_tgt + (v0 - v_tgt) exp(-w_a h);
      the change is limited to I_lim h / Ce (current limit as a slew limit), v1 clamped to [0, v_max];
    - RC circuit (33), q' = (v - q / Ce) / Re with v linear from v0 to v1 over the substep:
      exact, q1 = q_p(v1) + (q0 - q_p(v0)) exp(-h / (Re Ce)), q_p(v) = Ce (v - v' Re Ce);
    - mean of v^2 over the substep for a linear v: (v0^2 + v0 v1 + v1^2) / 3.
    """
    n_sub = p.substeps
    T = p.acquisition_period_s
    h = p.substep_s
    e_amp = p.amplifier_decay
    Re = Re_kohm * RE_KV_PER_UA_PER_KOHM
    tau = Re * Ce_nF
    e_rc = math.exp(-h / tau)
    dv_max = p.current_limit_uA * h / Ce_nF
    vmax = p.v_max_kV
    v_amp = s.v_amp_kV
    q0_tick = s.q_uC
    q = q0_tick
    u_m = 0.0
    phase = p.probe_rad_per_s * t_s
    sin0 = math.sin(phase)
    cos0 = math.cos(phase)
    for j_sub in range(n_sub):
        # sin(w (t + (j + 1) h)) by angle addition from the phase at t (one sin and cos per period)
        probe = sin0 * p.probe_cos[j_sub] + cos0 * p.probe_sin[j_sub]
        v_tgt = min(max(v_cmd_kV + p.probe_amplitude_kV * probe, 0.0), vmax)
        v0 = v_amp
        v1 = v_tgt + (v0 - v_tgt) * e_amp  # first-order lag, exact over h
        if v1 - v0 > dv_max:
            v1 = v0 + dv_max
        elif v0 - v1 > dv_max:
            v1 = v0 - dv_max
        v1 = min(max(v1, 0.0), vmax)
        v_amp = v1
        sv = (v1 - v0) / h  # (33), exact for v linear over h
        qp0 = Ce_nF * (v0 - sv * tau)
        qp1 = Ce_nF * (v1 - sv * tau)
        q = qp1 + (q - qp0) * e_rc
        u_m += (v0 * v0 + v0 * v1 + v1 * v1) / 3.0
    u_m /= n_sub
    return ElectricalState(v_amp, q, (q - q0_tick) / T), u_m


# -- self-sensing ---------------------------------------------------------------------------------------
@jit(inline="always")
def sensing_tick(p, s, v_meas_kV, i_meas_uA, u_kV2, f_meas_N):
    """One acquisition sample of the self-sensing chain (Sec. III-F).

    Parameters
    ----------
    p : SensingParams
    s : SensingState
    v_meas_kV, i_meas_uA : float
        Measured amplifier voltage at t_k and period-mean current (noise included).
    u_kV2, f_meas_N : float
        Applied u and measured force: the inputs of the observer's model.

    Returns
    -------
    SensingState
        ``y_hat_mm``, ``x2_hat_mm_per_s`` are what the controller reads.

    Notes
    -----
    Band-pass + RLS on (34) (:func:`~dea_ic_cli.sensing.selfsensing.estimator_step`);
    Ce_hat = 1 / theta[1] while theta[1] > 0 (else the last value), clamped to the calibration
    range; y_raw = Ce^-1(Ce_hat).  Then either the Luenberger observer on (3),
    x^' = A(y^) x^ + B_f f_meas + B_u(y^) u + L (y_raw - y^), forward Euler at T, or the low-pass
    y_hat (exact ZOH) and the filtered derivative s w_v / (s + w_v) of y_raw.
    """
    est = estimator_step(p.estimator, s.estimator, v_meas_kV, i_meas_uA)
    Ce_hat = s.Ce_hat_nF
    if est.inv_Ce_hat_per_nF > 0.0:
        Ce_hat = 1.0 / est.inv_Ce_hat_per_nF  # (34)
        ce_lo = p.cal_Ce0_nF
        ce_hi = p.cal_Ce0_nF + p.cal_dCe_nF * (p.cal_y_mm.shape[0] - 1)
        if Ce_hat < ce_lo:
            Ce_hat = ce_lo
        elif Ce_hat > ce_hi:
            Ce_hat = ce_hi
    y_raw = interp_uniform(p.cal_Ce0_nF, p.cal_dCe_nF, p.cal_y_mm, Ce_hat)  # calibration inverse y(Ce)
    T = p.estimator.sample_period_s
    y_lp, vf_z = s.y_lp_mm, s.vf_z_mm
    yo, vo, x3o = s.obs_y_mm, s.obs_x2_mm_per_s, s.obs_x3
    if p.use_observer:
        m = p.model
        ko, wo = table_row(m, yo)
        innov = y_raw - yo
        ao = _dea_acceleration(m, ko, wo, vo, x3o, u_kV2, f_meas_N, p.acc_mm_per_s2_per_N)
        x3o += T * (table_at(m, ko, wo, C_H) + table_at(m, ko, wo, C_A33) * x3o)
        yo += T * (vo + p.observer_l1_per_s * innov)
        vo += T * (ao + p.observer_l2_per_s2 * innov)
        y_hat, x2_hat = yo, vo
    else:
        a_y = p.y_lowpass_decay
        y_lp = a_y * y_lp + (1.0 - a_y) * y_raw  # first-order low-pass, exact ZOH
        x2_hat = p.velocity_filter_rad_per_s * (y_raw - vf_z)  # filtered derivative s w_v / (s + w_v)
        vf_z = vf_z + (1.0 - p.velocity_filter_decay) * (y_raw - vf_z)
        y_hat = y_lp
    return SensingState(est, Ce_hat, y_hat, x2_hat, y_lp, vf_z, yo, vo, x3o)


# -- mechanics --------------------------------------------------------------------------------------------
@jit(inline="always")
def cell_force(p, y_mm, yd, s_mm, sd):
    """Load-cell force (N): spring-damper while in contact (y > s), and it can only push."""
    d = y_mm - s_mm
    if d <= 0.0:
        return 0.0
    f = p.load_cell_N_per_mm * d + p.load_cell_damping_N_s_per_mm * (yd - sd)
    return f if f > 0.0 else 0.0


@jit(inline="always")
def _rhs(p, table, y, yd, x3, s, sd, u_kV2, F_m, f_ext, rig):
    """Right-hand side of the truth mechanics; returns (y', y'', x3', s', s'')."""
    k, w = table_row(table, y)
    if rig:
        f = cell_force(p, y, yd, s, sd)
    else:
        f = f_ext
    ydd = _dea_acceleration(table, k, w, yd, x3, u_kV2, f, p.acc_mm_per_s2_per_N)  # (3)-(6)
    x3d = table_at(table, k, w, C_H) + table_at(table, k, w, C_A33) * x3  # (4), third row
    if rig:
        sdd = MM_PER_S2_PER_N_PER_KG * (f - F_m - p.actuator_damping_N_s_per_mm * sd) / p.actuator_mass_kg
    else:
        sdd = 0.0
    return yd, ydd, x3d, sd, sdd


@jit(inline="always")
def mechanics_rk4(p, table, s, u_kV2, F_motor_N, f_ext_N, rig):
    """One classical RK4 step of length ``p.step_s`` on [y, dy/dt, x3, s, ds/dt].

    Parameters
    ----------
    p : MechanicsParams
    table : TableParams
        Truth plant functions.
    s : MechanicsState
    u_kV2 : float
        Actuation u = v^2, held over the step (the mean of v^2 over it in rig mode).
    F_motor_N : float
        Motor force on the actuator tip, held (rig mode).
    f_ext_N : float
        Force on the DEA in ideal mode (the reference, held); in rig mode the load cell's.
    rig : bool
        Rig mode: the DEA and the actuator tip are coupled by the load cell; ideal mode: the tip
        is not integrated.

    Notes
    -----
    DEA: y' = x2, x2' = g(y) + a22(y) x2 + a23(y) x3 + b21(y) u - acc f, x3' = h(y) + a33(y) x3
    (3)-(6) with the tabulated functions; tip: s' = s_dot, m_a s_dot' = f - F_motor - c_a s_dot;
    f = max(0, k_cell (y - s) + c_cell (y' - s')) while y > s.
    """
    T = p.step_s
    y, yd, x3, sp, sd = s.y_mm, s.x2_mm_per_s, s.x3, s.s_mm, s.s_dot_mm_per_s
    k1 = _rhs(p, table, y, yd, x3, sp, sd, u_kV2, F_motor_N, f_ext_N, rig)
    k2 = _rhs(p, table, y + 0.5 * T * k1[0], yd + 0.5 * T * k1[1], x3 + 0.5 * T * k1[2],
              sp + 0.5 * T * k1[3], sd + 0.5 * T * k1[4], u_kV2, F_motor_N, f_ext_N, rig)
    k3 = _rhs(p, table, y + 0.5 * T * k2[0], yd + 0.5 * T * k2[1], x3 + 0.5 * T * k2[2],
              sp + 0.5 * T * k2[3], sd + 0.5 * T * k2[4], u_kV2, F_motor_N, f_ext_N, rig)
    k4 = _rhs(p, table, y + T * k3[0], yd + T * k3[1], x3 + T * k3[2],
              sp + T * k3[3], sd + T * k3[4], u_kV2, F_motor_N, f_ext_N, rig)
    y += T / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    yd += T / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    x3 += T / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    sp += T / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    sd += T / 6.0 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
    return MechanicsState(y, yd, x3, sp, sd)
