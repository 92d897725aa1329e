"""The emulated experiment as one numba kernel over the 20 kHz acquisition samples.

Multirate schedule (all periods are integer multiples of the acquisition period T):

    every tick k (acquisition, self-sensing)    t_k = k T, T = 1 / acquisition_rate_hz
      rig: sample v, i (+ noise); band-pass, RLS (34), Ce -> y_raw; then either the model-based
      observer (y_hat, x2_hat from the plant model (3) driven by the commanded u and the measured
      force, corrected by y_raw; forward Euler at T) or a low-pass and a filtered derivative
    k % force_div == 0 (force loop, 2 kHz)
      rig: sample the load cell (+ noise); PID + feedforward -> motor force (held)
    k % ctrl_div == 0 (interaction control, 5 kHz)
      e_i (11) from the profile (8), u = -K x_m (18), clamp; x_s (12) with back-calculation
      anti-windup; msd profile states (10) by their exact ZOH discretisation; the clamped u enters
      a delay line of n_delay control periods (computation delay) and the value leaving it is
      applied, v = sqrt(u), held until the next control sample
    every tick
      amplifier input v_in = clamp(v_cmd + probe, 0, v_max) held over [t_k, t_k+1)
      electrical side over [t_k, t_k+1): n_sub substeps h = T / n_sub, Ce(y) and Re(y) frozen
      over the sample, each substep
        - probe sinusoid evaluated at the substep time, added to the held actuation voltage;
        - amplifier: exact first-order lag over h towards that input, change limited to
          I_lim h / Ce(y) (current limit), output clamped to [0, v_max];
        - RC circuit (33): charge integrated exactly over h (exponential solution for the
          voltage linear in time between the substep ends);
        the current sample i_k is the mean current (q_k - q_k-1) / T over the period;
      mechanics over [t_k, t_k+1): one classical RK4 step (h = T) on the DEA [y, dy/dt, x3] by (3)
      through the tabulated plant functions, the actuator tip [s, ds/dt] and the load-cell spring
      f = k_cell max(0, y - s), with the motor force and u = mean of v^2 over the sample held.

In ideal mode the sensing, amplifier, RC circuit, actuator and load cell are skipped: the reference
force acts on the DEA and the controller reads the true y and dy/dt.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..sensing.selfsensing import interp_uniform, sensing_step

# -- recorded signals: column order of the kernel output (= trace.SIGNALS order) -----------------
R_F_REF, R_F_MEAS, R_F_DEA, R_Y, R_Y_HAT, R_Y_STAR, R_E_I, R_E_I_TRUE = 0, 1, 2, 3, 4, 5, 6, 7
R_X2, R_X2_HAT, R_X3, R_X_S, R_X_I1, R_X_I2, R_U, R_U_RAW = 8, 9, 10, 11, 12, 13, 14, 15
R_V_CMD, R_V_DEA, R_I_DEA, R_CE_HAT, R_RE_HAT, R_SAT, R_V_IN, R_X_ACT, R_F_MOTOR = 16, 17, 18, 19, 20, 21, 22, 23, 24
N_REC = 25

# -- scalar parameters: indices into ``par`` ---------------------------------------------------------
P_ACC = 0        # mm/s^2 per N on the DEA mass
P_VMAX = 1       # kV
P_ULO = 2        # kV^2, lower clamp of u
P_UHI = 3        # kV^2, upper clamp of u
P_KAW = 4        # 1/s, back-calculation gain
P_PROBE_A = 5    # kV
P_PROBE_W = 6    # rad/s
P_AMP_W = 7      # rad/s
P_AMP_ILIM = 8   # uA
P_MA = 9         # kg, actuator moving mass
P_CA = 10        # N s/mm, actuator damping
P_FLIM = 11      # N, motor force limit
P_KCELL = 12     # N/mm
P_KP = 13        # N/N
P_KI = 14        # 1/s
P_KD = 15        # s
P_FORGET = 16    # -
P_CCELL = 17     # N s/mm, structural damping of the load cell / contact
P_YLP_A = 18     # exp(-w_y T) of the y_hat low-pass
P_VF_W = 19      # rad/s, velocity filter bandwidth
P_VF_A = 20      # exp(-w_v T)
P_YLO = 21       # mm, stop if y < P_YLO
P_YHI = 22       # mm, stop if y > P_YHI
P_Y0STAR = 23    # mm
P_OBS = 24       # 1: model-based observer for y_hat, x2_hat; 0: low-pass + filtered derivative
P_OBS_L1 = 25    # 1/s, observer gain on y
P_OBS_L2 = 26    # 1/s^2, observer gain on dy/dt
P_IBAND = 27     # N, the force PID integrates only while |error| is below this (inf: always)
N_PAR = 28

# column indices of the plant table (tables.COLUMNS)
C_G, C_A22, C_A23, C_H, C_A33, C_B21, C_CE, C_RE, C_INVK = 0, 1, 2, 3, 4, 5, 6, 7, 8

STATUS_COMPLETED, STATUS_DIVERGED, STATUS_LEFT_DOMAIN = 0, 1, 2


@njit(cache=True, inline="always")
def _row(tab_y0, tab_dy, n_tab, y):
    r = (y - tab_y0) / tab_dy
    if not r > 0.0:  # also catches NaN, so that a diverging state never indexes out of range
        return 0, 0.0
    if r >= n_tab - 1:
        return n_tab - 2, 1.0
    k = int(r)
    return k, r - k


@njit(cache=True, inline="always")
def _at(tab, k, w, col):
    return tab[k, col] * (1.0 - w) + tab[k + 1, col] * w


@njit(cache=True, inline="always")
def _cell_force(y, yd, s, sd, k_cell, c_cell):
    """Load-cell force (N): spring-damper while in contact (y > s), and it can only push."""
    d = y - s
    if d <= 0.0:
        return 0.0
    f = k_cell * d + c_cell * (yd - sd)
    return f if f > 0.0 else 0.0


@njit(cache=True)
def _rhs(tab_y0, tab_dy, tab, y, yd, x3, s, sd, u, F_m, f_ext, rig, acc, m_a, c_a, k_cell, c_cell):
    """Right-hand side of the truth mechanics; returns (y', y'', x3', s', s'')."""
    k, w = _row(tab_y0, tab_dy, tab.shape[0], y)
    if rig:
        f = _cell_force(y, yd, s, sd, k_cell, c_cell)
    else:
        f = f_ext
    ydd = (_at(tab, k, w, C_G) + _at(tab, k, w, C_A22) * yd + _at(tab, k, w, C_A23) * x3
           + _at(tab, k, w, C_B21) * u - acc * f)  # (3)-(6)
    x3d = _at(tab, k, w, C_H) + _at(tab, k, w, C_A33) * x3  # (4), third row
    if rig:
        sdd = 1000.0 * (f - F_m - c_a * sd) / m_a  # N / kg = m/s^2 -> mm/s^2
    else:
        sdd = 0.0
    return yd, ydd, x3d, sd, sdd


@njit(cache=True)
def run_kernel(rig, n_steps, T, n_sub, ctrl_div, force_div, dec,
               tab_y0, tab_dy, tab, ce0, dce, y_of_ce,
               K, n_i, Ad, Bd_f, Bd_y0, par, f_ref, noise_v, noise_i, noise_f,
               sos, zi_v, zi_i, x_init, theta0, P0, ctl_init, true_feedback, n_delay):
    """Run the experiment; see the module notes for the schedule.

    Parameters
    ----------
    rig : bool
        Rig mode (True) or ideal mode.
    n_steps : int
        Number of acquisition periods; samples are t_k = k T, k = 0 .. n_steps.
    tab_y0, tab_dy, tab : float, float, (n_tab, 9)
        Plant table (tables.COLUMNS).
    ce0, dce, y_of_ce : float, float, (n_c,)
        Inverse calibration table y(Ce).
    K : (n_m,)
        Gain on x_m = [x_s, x_i..., y, dy/dt].
    n_i : int
        Profile states (0 static, 2 msd).
    Ad, Bd_f, Bd_y0 : (2, 2), (2,), (2,)
        ZOH discretisation of (10) at the control period (unused if n_i = 0).
    par : (N_PAR,)
        Scalars, indices P_*.
    f_ref : (n_steps + 1,)
        Reference force at the acquisition samples, N.
    noise_v, noise_i : (n_steps + 1,)
        Measurement noise of v (kV) and i (uA), pre-drawn.
    noise_f : (n_force,)
        Load-cell noise (N), pre-drawn, one per force-loop sample.
    sos, zi_v, zi_i : band-pass sections and initial states.
    x_init : (9,)
        [y, dy/dt, x3, s, ds/dt, v_amp, q, x_s, F_motor].
    theta0, P0 : (2,), (2, 2)
        Initial RLS state.
    ctl_init : (4,)
        [x_i1, x_i2, f_meas0, u0]; u0 (kV^2) fills the delay line at the start.
    true_feedback : bool
        Rig mode only: feed the controller the true y and dy/dt instead of the self-sensed ones
        (sensing still runs and y_hat, x2_hat are recorded).  Used to isolate the force loop when measuring its
        bandwidth; never by ``simulate``.

    Returns
    -------
    rec : (n_steps // dec + 2, N_REC)
    n_rec : int
        Rows of ``rec`` filled.
    status : int
        STATUS_*.
    k_stop : int
        Last acquisition index simulated.
    """
    acc = par[P_ACC]
    vmax = par[P_VMAX]
    ulo = par[P_ULO]
    uhi = par[P_UHI]
    kaw = par[P_KAW]
    probe_a = par[P_PROBE_A]
    probe_w = par[P_PROBE_W]
    amp_w = par[P_AMP_W]
    ilim = par[P_AMP_ILIM]
    m_a = par[P_MA]
    c_a = par[P_CA]
    flim = par[P_FLIM]
    k_cell = par[P_KCELL]
    c_cell = par[P_CCELL]
    kp = par[P_KP]
    ki = par[P_KI]
    kd = par[P_KD]
    lam = par[P_FORGET]
    a_y = par[P_YLP_A]
    w_v = par[P_VF_W]
    a_v = par[P_VF_A]
    use_obs = par[P_OBS] > 0.5
    l1 = par[P_OBS_L1]
    l2 = par[P_OBS_L2]
    ylo = par[P_YLO]
    yhi = par[P_YHI]
    y0s = par[P_Y0STAR]
    n_tab = tab.shape[0]
    n_m = K.shape[0]
    Tc = T * ctrl_div
    Tf = T * force_div
    h = T / n_sub
    e_amp = math.exp(-amp_w * h)
    ce_lo = ce0
    ce_hi = ce0 + dce * (y_of_ce.shape[0] - 1)

    n_rec_max = n_steps // dec + 2  # + the sample at which a run stops early
    rec = np.full((N_REC, n_rec_max), np.nan).T  # column-major: each signal is contiguous

    y, yd, x3, s, sd = x_init[0], x_init[1], x_init[2], x_init[3], x_init[4]
    v_amp, q = x_init[5], x_init[6]
    xs = x_init[7]
    F_m = x_init[8]
    xi1, xi2 = ctl_init[0], ctl_init[1]
    xt1, xt2 = ctl_init[0], ctl_init[1]  # profile states driven by the force on the DEA (metrics)
    f_meas = ctl_init[2]
    i_dea = 0.0
    theta = theta0.copy()
    P = P0.copy()
    prev = np.zeros(4)
    y_lp = y
    vf_z = y
    y_hat = y
    x2_hat = 0.0
    yo, vo, x3o = y, yd, x3  # observer states
    Ce_hat = interp_uniform(tab_y0, tab_dy, tab[:, C_CE], y)
    pid_I = 0.0
    pid_e_prev = 0.0
    j_force = 0
    u = ctl_init[3]
    u_pipe = np.full(max(n_delay, 1), ctl_init[3])  # delay line of computed, clamped u (kV^2)
    i_pipe = 0
    u_raw = 0.0
    v_cmd = 0.0
    sat = 0.0
    y_star = y
    e_i = 0.0
    n_rec = 0
    status = STATUS_COMPLETED
    k = 0
    while True:
        t = k * T
        fr = f_ref[k]
        # ---- acquisition and self-sensing (20 kHz), Sec. III-F -------------------------------
        if rig:
            theta, P = sensing_step(sos, zi_v, zi_i, prev, theta, P, v_amp + noise_v[k], i_dea + noise_i[k],
                                    T, lam)
            if theta[1] > 0.0:
                Ce_hat = 1.0 / theta[1]  # (34)
                if Ce_hat < ce_lo:
                    Ce_hat = ce_lo
                elif Ce_hat > ce_hi:
                    Ce_hat = ce_hi
            y_raw = interp_uniform(ce0, dce, y_of_ce, Ce_hat)  # calibration inverse y(Ce)
            if use_obs:
                # Luenberger observer on (3): x^' = A(y^) x^ + B_f f_meas + B_u(y^) u + L (y_raw - y^)
                ko, wo = _row(tab_y0, tab_dy, n_tab, yo)
                innov = y_raw - yo
                ao = (_at(tab, ko, wo, C_G) + _at(tab, ko, wo, C_A22) * vo + _at(tab, ko, wo, C_A23) * x3o
                      + _at(tab, ko, wo, C_B21) * u - acc * f_meas)
                x3o += T * (_at(tab, ko, wo, C_H) + _at(tab, ko, wo, C_A33) * x3o)
                yo += T * (vo + l1 * innov)
                vo += T * (ao + l2 * innov)
                y_hat = yo
                x2_hat = vo
            else:
                y_lp = a_y * y_lp + (1.0 - a_y) * y_raw  # first-order low-pass, exact ZOH
                x2_hat = w_v * (y_raw - vf_z)  # filtered derivative s w_v / (s + w_v)
                vf_z = vf_z + (1.0 - a_v) * (y_raw - vf_z)
                y_hat = y_lp
            f_dea = _cell_force(y, yd, s, sd, k_cell, c_cell)
        else:
            y_hat = y
            x2_hat = yd
            f_dea = fr
        # ---- force loop (2 kHz): PID on the load-cell force + reference feedforward -------------
        if rig and k % force_div == 0:
            f_meas = f_dea + noise_f[j_force]
            j_force += 1
            e_f = fr - f_meas
            d_term = kd * (e_f - pid_e_prev) / Tf if k > 0 else 0.0
            pid_e_prev = e_f
            F_un = fr + kp * e_f + pid_I + d_term
            F_m = min(max(F_un, -flim), flim)
            # anti-windup: integrate only when not saturated or when the error unloads the limit
            if abs(e_f) < par[P_IBAND] and (F_un == F_m or (F_un > flim and e_f < 0.0)
                                            or (F_un < -flim and e_f > 0.0)):
                pid_I += ki * Tf * e_f
        if not rig:
            f_meas = fr
        # ---- interaction controller (5 kHz) ------------------------------------------------
        if k % ctrl_div == 0:
            if rig and true_feedback:
                y_c, v_c = y, yd
            else:
                y_c, v_c = y_hat, x2_hat
            if n_i > 0:
                y_star = xi1  # (10): y* = C_i x_i
            else:
                y_star = y0s - f_meas * interp_uniform(tab_y0, tab_dy, tab[:, C_INVK], y_c)  # (9)
            e_i = y_c - y_star  # (11)
            u_raw = -K[0] * xs - K[n_m - 2] * y_c - K[n_m - 1] * v_c  # (18)
            if n_i > 0:
                u_raw -= K[1] * xi1 + K[2] * xi2
            u_new = min(max(u_raw, ulo), uhi)
            sat = 1.0 if u_new != u_raw else 0.0
            # (12) with A_s = 0, B_s = 1, plus back-calculation: for u = -K x_m the term
            # -(k_aw / K_s)(u_sat - u_raw) makes u_raw relax towards u_sat at the rate k_aw.
            aw = (kaw / K[0]) * (u_new - u_raw) if K[0] != 0.0 else 0.0
            xs += Tc * (e_i - aw)
            if n_delay > 0:  # computation delay: apply the value computed n_delay periods ago
                u = u_pipe[i_pipe]
                u_pipe[i_pipe] = u_new
                i_pipe = (i_pipe + 1) % n_delay
            else:
                u = u_new
            v_cmd = math.sqrt(u)
            if n_i > 0:
                n1 = Ad[0, 0] * xi1 + Ad[0, 1] * xi2 + Bd_f[0] * f_meas + Bd_y0[0] * y0s  # (10)
                n2 = Ad[1, 0] * xi1 + Ad[1, 1] * xi2 + Bd_f[1] * f_meas + Bd_y0[1] * y0s
                xi1, xi2 = n1, n2
                n1 = Ad[0, 0] * xt1 + Ad[0, 1] * xt2 + Bd_f[0] * f_dea + Bd_y0[0] * y0s
                n2 = Ad[1, 0] * xt1 + Ad[1, 1] * xt2 + Bd_f[1] * f_dea + Bd_y0[1] * y0s
                xt1, xt2 = n1, n2
        # ---- amplifier input: actuation + probe, never above v_max ------------------------
        if rig:
            v_in = v_cmd + probe_a * math.sin(probe_w * t)
            v_in = min(max(v_in, 0.0), vmax)
        else:
            v_in = min(v_cmd, vmax)
        # ---- record -------------------------------------------------------------------------
        if k % dec == 0 or status != STATUS_COMPLETED:
            if n_i > 0:
                ys_true = xt1
            else:
                ys_true = y0s - f_dea * interp_uniform(tab_y0, tab_dy, tab[:, C_INVK], y)
            r = rec[n_rec]
            r[R_F_REF] = fr
            r[R_F_MEAS] = f_meas
            r[R_F_DEA] = f_dea
            r[R_Y] = y
            r[R_Y_HAT] = y_hat
            r[R_Y_STAR] = y_star
            r[R_E_I] = e_i
            r[R_E_I_TRUE] = y - ys_true
            r[R_X2] = yd
            r[R_X2_HAT] = x2_hat
            r[R_X3] = x3
            r[R_X_S] = xs
            r[R_X_I1] = xi1 if n_i > 0 else 0.0
            r[R_X_I2] = xi2 if n_i > 0 else 0.0
            r[R_U] = u
            r[R_U_RAW] = u_raw
            r[R_V_CMD] = v_cmd
            r[R_SAT] = sat
            r[R_V_IN] = v_in
            if rig:
                r[R_V_DEA] = v_amp
                r[R_I_DEA] = i_dea
                r[R_CE_HAT] = Ce_hat
                r[R_RE_HAT] = theta[0]
                r[R_X_ACT] = s
                r[R_F_MOTOR] = F_m
            else:
                kk, ww = _row(tab_y0, tab_dy, n_tab, y)
                r[R_V_DEA] = v_in
                r[R_I_DEA] = 0.0
                r[R_CE_HAT] = _at(tab, kk, ww, C_CE)
                r[R_RE_HAT] = _at(tab, kk, ww, C_RE)
                r[R_X_ACT] = y
                r[R_F_MOTOR] = fr
            n_rec += 1
        if k >= n_steps or status != STATUS_COMPLETED:
            break
        # ---- plant over [t_k, t_k+1) ---------------------------------------------------------
        q_tick = q
        # electrical side over n_sub substeps h = T / n_sub; Ce(y), Re(y) frozen over the sample
        if rig:
            kk, ww = _row(tab_y0, tab_dy, n_tab, y)
            Ce = _at(tab, kk, ww, C_CE)
            Re = _at(tab, kk, ww, C_RE) * 1e-6  # kOhm -> kV/uA
            tau = Re * Ce
            e_rc = math.exp(-h / tau)
            dv_max = ilim * h / Ce  # current limit as a slew limit: |C dv/dt| <= I_lim
            u_m = 0.0
            for j_sub in range(n_sub):
                # the probe is synthesised at the substep rate (a smooth sinusoid into the amplifier),
                # the actuation voltage is held between control updates
                v_tgt = v_cmd + probe_a * math.sin(probe_w * (t + (j_sub + 1) * h))
                v_tgt = min(max(v_tgt, 0.0), vmax)
                v0 = v_amp
                v1 = v_tgt + (v0 - v_tgt) * e_amp  # first-order lag, exact over h
                if v1 - v0 > dv_max:
                    v1 = v0 + dv_max
                elif v0 - v1 > dv_max:
                    v1 = v0 - dv_max
                v1 = min(max(v1, 0.0), vmax)
                v_amp = v1
                # (33): q' = (v - q/Ce)/Re with v = v0 + sv t; exact over h
                sv = (v1 - v0) / h
                qp0 = Ce * (v0 - sv * tau)
                qp1 = Ce * (v1 - sv * tau)
                q = qp1 + (q - qp0) * e_rc
                u_m += (v0 * v0 + v0 * v1 + v1 * v1) / 3.0  # mean of v^2 over the substep
            u_m /= n_sub
        else:
            u_m = v_in * v_in
        # mechanics over [t_k, t_k+1): one classical RK4 step on [y, y', x3, s, s'] with u held
        k1 = _rhs(tab_y0, tab_dy, tab, y, yd, x3, s, sd, u_m, F_m, fr, rig, acc, m_a, c_a, k_cell, c_cell)
        k2 = _rhs(tab_y0, tab_dy, tab, y + 0.5 * T * k1[0], yd + 0.5 * T * k1[1], x3 + 0.5 * T * k1[2],
                  s + 0.5 * T * k1[3], sd + 0.5 * T * k1[4], u_m, F_m, fr, rig, acc, m_a, c_a, k_cell, c_cell)
        k3 = _rhs(tab_y0, tab_dy, tab, y + 0.5 * T * k2[0], yd + 0.5 * T * k2[1], x3 + 0.5 * T * k2[2],
                  s + 0.5 * T * k2[3], sd + 0.5 * T * k2[4], u_m, F_m, fr, rig, acc, m_a, c_a, k_cell, c_cell)
        k4 = _rhs(tab_y0, tab_dy, tab, y + T * k3[0], yd + T * k3[1], x3 + T * k3[2],
                  s + T * k3[3], sd + T * k3[4], u_m, F_m, fr, rig, acc, m_a, c_a, k_cell, c_cell)
        y += T / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        yd += T / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        x3 += T / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        s += T / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        sd += T / 6.0 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        if rig:
            i_dea = (q - q_tick) / T  # mean current over the period: the (anti-aliased) measured current
        k += 1
        finite = (math.isfinite(y) and math.isfinite(yd) and math.isfinite(x3) and math.isfinite(s)
                  and math.isfinite(sd) and math.isfinite(xs) and math.isfinite(q))
        if not finite:
            status = STATUS_DIVERGED  # record this sample, then stop
        elif y < ylo or y > yhi:
            status = STATUS_LEFT_DOMAIN
    return rec, n_rec, status, k


KERNEL_COLUMNS = ("f_ref", "f_meas", "f_dea", "y", "y_hat", "y_star", "e_i", "e_i_true", "x2", "x2_hat", "x3",
                  "x_s", "x_i1", "x_i2", "u", "u_raw", "v_cmd", "v_dea", "i_dea", "Ce_hat", "Re_hat",
                  "saturated", "v_in", "x_act", "F_motor")
"""Names of the columns of ``rec`` (indices R_*), the same order as ``trace.SIGNALS``."""
