"""The emulated experiment's scheduling loop: one chunk of 20 kHz acquisition samples per call.

The loop only schedules the stages of :mod:`dea_ic_cli.sim.stages` at their rates and records the
signals; the physics, the controller and the estimator are in the stages.  All periods are
integer multiples of the acquisition period T:

    every sample k, t_k = k T (acquisition, self-sensing)
      rig: sensing_tick on v_amp + noise and the period-mean current + noise (band-pass, RLS (34),
      Ce -> y_raw, observer or filtered derivative) -> y_hat, x2_hat; load-cell force of the state
    k % force_divider == 0 (force loop, 2 kHz)
      rig: load-cell sample f_meas = f_dea + noise; force_loop_step -> motor force (held)
    k % control_divider == 0 (interaction control, 5 kHz)
      controller_step(y_hat, x2_hat, f_meas) -> applied u (after the delay line), v = sqrt(u), held;
      the msd profile states driven by the force on the DEA advance too (for e_i_true)
    every sample
      amplifier input v_in = clamp(v + probe, 0, v_max) at t_k; record sample k;
      then over [t_k, t_k+1): electrical_tick (rig: probe, amplifier, RC circuit (33) on substeps,
      Ce(y), Re(y) frozen; the mean current of the period is the next current sample) and
      mechanics_rk4 with u = mean of v^2 over the period and the motor force held.

In ideal mode the sensing, force loop, amplifier, RC circuit, actuator and load cell are skipped:
the reference force acts on the DEA, f_meas = f_ref, and the controller reads the true y, dy/dt.

A chunk processes samples k0 .. k_end - 1 (k0 = ``state.k``) and returns the state at k_end, so
that a run is the same sequence of operations whatever the chunk size.  After the state becomes
non-finite or y leaves the stop interval, the next sample is still processed and recorded (its
stages run as usual), then the run ends.
"""

from __future__ import annotations

import math

from numba.extending import intrinsic

from ..compiled import jit
from .records import (
    STATUS_COMPLETED,
    STATUS_DIVERGED,
    STATUS_LEFT_DOMAIN,
    ControllerParams,
    ElectricalParams,
    KernelParams,
    KernelState,
    SensingParams,
    TableParams,
)
from .stages import (
    C_CE,
    C_RE,
    amplifier_input,
    cell_force,
    controller_step,
    desired_displacement,
    electrical_tick,
    force_loop_step,
    mechanics_rk4,
    reference_profile_step,
    sensing_tick,
    table_at,
    table_row,
)
from .trace import SIGNALS

# -- recorded signals: row of the chunk buffer = position in trace.SIGNALS -------------------------------
_ROW = {name: j for j, name in enumerate(SIGNALS)}
R_F_REF, R_F_MEAS, R_F_DEA, R_Y, R_Y_HAT = _ROW["f_ref"], _ROW["f_meas"], _ROW["f_dea"], _ROW["y"], _ROW["y_hat"]
R_Y_STAR, R_E_I, R_E_I_TRUE, R_X2, R_X2_HAT = _ROW["y_star"], _ROW["e_i"], _ROW["e_i_true"], _ROW["x2"], _ROW["x2_hat"]
R_X3, R_X_S, R_X_I1, R_X_I2, R_U = _ROW["x3"], _ROW["x_s"], _ROW["x_i1"], _ROW["x_i2"], _ROW["u"]
R_U_RAW, R_V_CMD, R_V_DEA, R_I_DEA, R_CE_HAT = _ROW["u_raw"], _ROW["v_cmd"], _ROW["v_dea"], _ROW["i_dea"], _ROW["Ce_hat"]
R_RE_HAT, R_SAT, R_V_IN, R_X_ACT, R_F_MOTOR = (_ROW["Re_hat"], _ROW["saturated"], _ROW["v_in"], _ROW["x_act"],
                                               _ROW["F_motor"])
N_REC = len(SIGNALS)
if len({R_F_REF, R_F_MEAS, R_F_DEA, R_Y, R_Y_HAT, R_Y_STAR, R_E_I, R_E_I_TRUE, R_X2, R_X2_HAT, R_X3, R_X_S, R_X_I1,
        R_X_I2, R_U, R_U_RAW, R_V_CMD, R_V_DEA, R_I_DEA, R_CE_HAT, R_RE_HAT, R_SAT, R_V_IN, R_X_ACT,
        R_F_MOTOR}) != N_REC:  # pragma: no cover - a signal added to SIGNALS must be recorded here too
    raise ImportError("kernel.py records a different set of signals than trace.SIGNALS")


@intrinsic
def _unmanaged(typingctx, arr):
    """The array ``arr`` without its memory manager (meminfo NULL): the same data, shape and strides,
    but numba does not count references to it, so passing it around costs nothing.  Valid only
    while ``arr`` itself is alive."""

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        view = context.make_array(sig.return_type)(context, builder)
        context.populate_array(view, data=src.data, shape=src.shape, strides=src.strides, itemsize=src.itemsize,
                               meminfo=None)
        return view._getvalue()

    return arr(arr), codegen


@jit(inline="always")
def _unmanaged_table(t):
    return TableParams(t.y0_mm, t.dy_mm, _unmanaged(t.values))


@jit(inline="always")
def unmanaged_params(p):
    """``p`` with every array replaced by an :func:`_unmanaged` view, for the duration of one chunk.

    Why: numba counts the references to an array held in a record each time an inlined stage binds
    the record (an atomic increment and decrement, per array, per call); the pairs it cannot prove
    redundant cost more than the stages' arithmetic (the controller step: 44 ns per call with
    counted arrays, 8 ns without).  The values are the same, so the results are too.  The caller
    of :func:`run_chunk` holds ``p`` (and so its arrays) for the whole call.
    """
    c, e, s = p.controller, p.electrical, p.sensing
    controller = ControllerParams(_unmanaged(c.K), c.n_i, c.control_period_s, c.u_min_kV2, c.u_max_kV2,
                                  c.anti_windup_per_s, c.y0_star_mm, c.inv_k_star_y0_mm, c.inv_k_star_dy_mm,
                                  _unmanaged(c.inv_k_star_mm_per_N), _unmanaged(c.A_i_d), _unmanaged(c.B_fi_d),
                                  _unmanaged(c.B_y0i_d), c.delay_samples)
    electrical = ElectricalParams(e.v_max_kV, e.probe_amplitude_kV, e.probe_rad_per_s, e.amplifier_decay,
                                  e.current_limit_uA, e.substeps, e.substep_s, e.acquisition_period_s,
                                  _unmanaged(e.probe_cos), _unmanaged(e.probe_sin))
    sensing = SensingParams(s.estimator, s.cal_Ce0_nF, s.cal_dCe_nF, _unmanaged(s.cal_y_mm), s.use_observer,
                            s.observer_l1_per_s, s.observer_l2_per_s2, s.acc_mm_per_s2_per_N,
                            _unmanaged_table(s.model), s.y_lowpass_decay, s.velocity_filter_rad_per_s,
                            s.velocity_filter_decay)
    return KernelParams(p.rig, p.true_feedback, p.n_steps, p.acquisition_period_s, p.control_divider,
                        p.force_divider, p.y_stop_min_mm, p.y_stop_max_mm, controller, p.force_loop, electrical,
                        sensing, p.mechanics, _unmanaged_table(p.plant))


@jit(nogil=True)
def run_chunk(p, st, k_end, f_ref, noise_v, noise_i, noise_f, out):
    """Simulate acquisition samples ``st.k`` .. ``k_end - 1`` (see the module notes).

    Parameters
    ----------
    p : KernelParams
    st : KernelState
        State at the start of sample ``st.k``.
    k_end : int
        One past the last sample of the chunk (at most ``p.n_steps + 1``).
    f_ref : (k_end - st.k,)
        Reference force at the chunk's samples, N.
    noise_v, noise_i : (k_end - st.k,)
        Measurement noise of v (kV) and i (uA) at the chunk's samples (rig mode; unused in ideal mode).
    noise_f : (m,)
        Load-cell noise (N), one per force-loop sample in the chunk (k % force_divider == 0).
    out : (N_REC, m), m >= k_end - st.k, C-contiguous
        Receives the recorded signals, one row per entry of ``trace.SIGNALS``, one column per sample
        (columns 0 .. n - 1).

    Returns
    -------
    st : KernelState
        State at the start of the next sample to process.
    n : int
        Columns of ``out`` filled (samples st.k .. st.k + n - 1).
    done : bool
        The run's last sample (``n_steps``, or the sample after the stop) is recorded.
    """
    p = unmanaged_params(p)
    rig = p.rig
    T = p.acquisition_period_s
    cp, fp, ep, sp, mp, tab = p.controller, p.force_loop, p.electrical, p.sensing, p.mechanics, p.plant
    k0 = st.k
    k = k0
    status = st.status
    mech, elec, sense, force, ctrl = st.mechanics, st.electrical, st.sensing, st.force_loop, st.controller
    cmd, ref, f_meas = st.command, st.reference, st.f_meas_N
    j_force = 0
    # phases of the force-loop and control clocks (counters instead of a modulo per sample)
    ph_force = k0 % p.force_divider
    ph_ctrl = k0 % p.control_divider
    n = 0
    done = False
    while k < k_end:
        i = k - k0
        t = k * T
        fr = f_ref[i]
        y, yd = mech.y_mm, mech.x2_mm_per_s
        # ---- acquisition and self-sensing (20 kHz), Sec. III-F ---------------------------------
        if rig:
            sense = sensing_tick(sp, sense, elec.v_amp_kV + noise_v[i], elec.i_mean_uA + noise_i[i], cmd.u_kV2,
                                 f_meas)
            y_hat, x2_hat = sense.y_hat_mm, sense.x2_hat_mm_per_s
            f_dea = cell_force(mp, y, yd, mech.s_mm, mech.s_dot_mm_per_s)
        else:
            y_hat, x2_hat = y, yd
            f_dea = fr
        # ---- force loop (2 kHz) --------------------------------------------------------------------
        if rig:
            if ph_force == 0:
                f_meas = f_dea + noise_f[j_force]
                j_force += 1
                force = force_loop_step(fp, force, fr, f_meas, k == 0)
        else:
            f_meas = fr
        # ---- interaction controller (5 kHz) ---------------------------------------------------------
        if ph_ctrl == 0:
            if rig and p.true_feedback:
                cmd, ctrl = controller_step(cp, ctrl, y, yd, f_meas)
            else:
                cmd, ctrl = controller_step(cp, ctrl, y_hat, x2_hat, f_meas)
            ref = reference_profile_step(cp, ref, f_dea)
        v_in = amplifier_input(ep, cmd.v_kV, t, rig)
        # ---- record -------------------------------------------------------------------------------
        out[R_F_REF, n] = fr
        out[R_F_MEAS, n] = f_meas
        out[R_F_DEA, n] = f_dea
        out[R_Y, n] = y
        out[R_Y_HAT, n] = y_hat
        out[R_Y_STAR, n] = cmd.y_star_mm
        out[R_E_I, n] = cmd.e_i_mm
        out[R_E_I_TRUE, n] = y - desired_displacement(cp, ref.x_i1_mm, y, f_dea)
        out[R_X2, n] = yd
        out[R_X2_HAT, n] = x2_hat
        out[R_X3, n] = mech.x3
        out[R_X_S, n] = ctrl.x_s_mm_s
        out[R_X_I1, n] = ctrl.x_i1_mm
        out[R_X_I2, n] = ctrl.x_i2_mm_per_s
        out[R_U, n] = cmd.u_kV2
        out[R_U_RAW, n] = cmd.u_raw_kV2
        out[R_V_CMD, n] = cmd.v_kV
        out[R_SAT, n] = cmd.saturated
        out[R_V_IN, n] = v_in
        if rig:
            out[R_V_DEA, n] = elec.v_amp_kV
            out[R_I_DEA, n] = elec.i_mean_uA
            out[R_CE_HAT, n] = sense.Ce_hat_nF
            out[R_RE_HAT, n] = sense.estimator.Re_hat_kohm
            out[R_X_ACT, n] = mech.s_mm
            out[R_F_MOTOR, n] = force.F_motor_N
        else:
            kk, ww = table_row(tab, y)
            out[R_V_DEA, n] = v_in
            out[R_I_DEA, n] = 0.0
            out[R_CE_HAT, n] = table_at(tab, kk, ww, C_CE)
            out[R_RE_HAT, n] = table_at(tab, kk, ww, C_RE)
            out[R_X_ACT, n] = y
            out[R_F_MOTOR, n] = fr
        n += 1
        if k >= p.n_steps or status != STATUS_COMPLETED:
            done = True
            break
        # ---- plant over [t_k, t_k+1) ---------------------------------------------------------------
        if rig:
            kk, ww = table_row(tab, y)
            elec, u_m = electrical_tick(ep, elec, cmd.v_kV, t, table_at(tab, kk, ww, C_CE),
                                        table_at(tab, kk, ww, C_RE))
        else:
            u_m = v_in * v_in
        mech = mechanics_rk4(mp, tab, mech, u_m, force.F_motor_N, fr, rig)
        k += 1
        ph_force = ph_force + 1 if ph_force + 1 < p.force_divider else 0
        ph_ctrl = ph_ctrl + 1 if ph_ctrl + 1 < p.control_divider else 0
        if not (math.isfinite(mech.y_mm) and math.isfinite(mech.x2_mm_per_s) and math.isfinite(mech.x3)
                and math.isfinite(mech.s_mm) and math.isfinite(mech.s_dot_mm_per_s)
                and math.isfinite(ctrl.x_s_mm_s) and math.isfinite(elec.q_uC)):
            status = STATUS_DIVERGED  # record the next sample, then stop
        elif mech.y_mm < p.y_stop_min_mm or mech.y_mm > p.y_stop_max_mm:
            status = STATUS_LEFT_DOMAIN
    st = KernelState(k, status, f_meas, mech, elec, sense, force, ctrl, cmd, ref)
    return st, n, done

