"""The loop that runs: a linear, sampled-data model of the controller as the emulation executes it.

The continuous-time certificate (24) speaks of u = -K x_m acting instantly on the plant (15).
The emulated experiment (``dea_ic_cli/sim/kernel.py``) instead runs the controller at the control
rate with a zero-order hold and a computation delay, drives the DEA through an amplifier with a
finite bandwidth and, in the rig, feeds it the self-sensed displacement while Linear Actuator 2
presses on the DEA through the load cell under its own force loop.  This module writes those
loops, frozen at a displacement y like the continuous checks, as linear discrete-time systems,
from the same spec keys and in the same order of operations as the kernel.

Two loops are built (``build_loop``):

``sampled`` (check "sampled-data loop")
    the controller reads the true y and dy/dt, the force f on the DEA is an exogenous input that
    the controller also measures exactly (the emulation's ideal mode), plus the amplifier.
``rig`` (check "self-sensed rig loop")
    the loop of the emulation's rig mode: self-sensing chain and observer (or derivative filter)
    in the feedback, the actuator tip [s, ds/dt] pushing through the load-cell spring-damper, the
    force PID with reference feed-forward at the force-loop rate, the load cell sampled there and
    held; the exogenous input is the reference force f_ref.

Schedule of one acquisition tick k (T = 1 / simulation.acquisition_rate_hz), in the kernel's order:

1. self-sensing (rig): the RLS estimate tracks Ce(y) as the first-order low-pass of
   :mod:`dea_ic_cli.sensing.linear` (pole = sensing.forgetting, latency n_lat ticks), mapped to y_raw
   by the calibration inverse (gain Ce'_true(y) / Ce'_cal(y_raw)); then the model-based observer
   (forward Euler at T of the *model* plant frozen at the believed y, driven by the applied u and
   the held load-cell force, corrected by y_raw with the emulation's gains) or the low-pass and
   filtered derivative (``sensing.velocity_estimator: derivative``);
2. force loop (rig, every force_div ticks): load cell sampled (+ noise) and held; PID
   F_m = f_ref + kp e + I + kd de/Tf, I += ki Tf e (the integration band is taken as always
   active: small deviations);
3. interaction controller (every ctrl_div ticks): e_i (11) from the measured y, the profile and
   the measured force; u = -K x_m (18); x_s += Tc e_i (12) (forward Euler, as the kernel; the
   back-calculation anti-windup is inactive in a linear model); the msd profile states (10) by
   their exact ZOH discretisation at Tc; the computed u enters a delay line of
   simulation.control_delay_samples control periods and the value leaving it is applied and held;
4. plant over [t_k, t_k+1): the amplifier as the rig models it, a first-order lag at
   rig.amplifier_bandwidth_hz on the voltage over simulation.plant_substeps substeps whose mean
   over the tick drives the mechanics (the kernel feeds the mean of v^2 to its RK4 step); the
   frozen plant A(y), B_f, B_u(y) of (3)-(7) (with the actuator and load cell in the rig) by the
   exact ZOH discretisation at T.

Linearisation of u = v^2: the lag acts on v, and for small deviations d(v^2) = 2 v dv, so the
lagged u obeys the same first-order lag whatever the operating voltage (not valid near v = 0,
where the square root is singular).  Exogenous forces are held constant over each control period
(ZOH at the control rate).  Not modelled: the probe (an offset of u and a 1 kHz ripple that the
mechanics filter), saturation, the amplifier's current limit and the motor force limit.

The loop is periodic with the period L = lcm(ctrl_div, force_div) ticks (1 ms with the defaults);
it is lifted over L: one state transition A per period, one force input and one output row per
control sample inside it.  The lifted system has the stability and the l2 gain of the periodic
loop.  State at the start of a period:

    [x1 x2 x3 | s s' | a | u_h | q_1..q_d | x_s | x_i | f_m F_m I e_prev | L_1..L_nlat | r | o]

(s s' and f_m.. only in the rig; o = [y_o, v_o, x3_o] for the observer, [y_lp, v_f] for the
derivative filter).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..compiled import jit
from ..model.augmented import build_augmented
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..sensing.linear import rls_latency_samples
from ..sensing.selfsensing import design_bandpass

SAMPLED, RIG = "sampled", "rig"


@dataclass(frozen=True)
class LoopSettings:
    """The implementation numbers of the loop, each read from the spec key the emulation uses.

    Attributes
    ----------
    acquisition_rate_hz, control_rate_hz, force_loop_rate_hz : float
        simulation.*
    control_delay_samples : int
        simulation.control_delay_samples (control periods).
    plant_substeps : int
        simulation.plant_substeps (amplifier substeps per acquisition tick).
    amplifier_bandwidth_hz : float
        rig.amplifier_bandwidth_hz.
    forgetting : float
        sensing.forgetting (pole of the RLS tracking model).
    rls_latency_samples : int
        From the band-pass (sensing.bandpass_*) and sensing.probe_frequency_hz.
    velocity_estimator : {'observer', 'derivative'}
    observer_hz, observer_damping : float
        sensing.observer_hz and the emulation's observer damping ratio.
    y_filter_hz, velocity_filter_hz : float
        sensing.* (derivative estimator).
    actuator_mass_kg, actuator_damping_N_s_per_mm, load_cell_stiffness_N_per_mm : float
        rig.* in the kernel's units.
    load_cell_damping_ratio : float
        The emulation's contact damping ratio.
    force_kp, force_ki_per_s, force_kd_s : float
        rig.* (force PID).
    load_cell_noise_N : float
        rig.load_cell_noise_mN in N.
    u_range_kV2 : float
        Width of the rig's actuation range [V_p^2, (v_max - V_p)^2] of u.
    u_min_kV2, u_max_kV2 : float
        That range's ends (:func:`~dea_ic_cli.sim.setup.actuation_limits`, as the controller clamps).
    v_max_kV : float
        The spec's voltage limit (the ideal mode's range is [0, v_max^2]).
    """

    acquisition_rate_hz: float
    control_rate_hz: float
    force_loop_rate_hz: float
    control_delay_samples: int
    plant_substeps: int
    amplifier_bandwidth_hz: float
    forgetting: float
    rls_latency_samples: int
    velocity_estimator: str
    observer_hz: float
    observer_damping: float
    y_filter_hz: float
    velocity_filter_hz: float
    actuator_mass_kg: float
    actuator_damping_N_s_per_mm: float
    load_cell_stiffness_N_per_mm: float
    load_cell_damping_ratio: float
    force_kp: float
    force_ki_per_s: float
    force_kd_s: float
    load_cell_noise_N: float
    u_range_kV2: float
    u_min_kV2: float = 0.0
    u_max_kV2: float = float("nan")
    v_max_kV: float = float("nan")

    @classmethod
    def from_spec(cls, spec) -> LoopSettings:
        # the constants the emulation's observer and contact use (one home, in the runner)
        from ..sim.setup import LOAD_CELL_DAMPING_RATIO, OBSERVER_DAMPING, actuation_limits

        sim, sn, rig = spec.simulation, spec.sensing, spec.rig
        bp = design_bandpass(sn.bandpass_low_hz, sn.bandpass_high_hz, sim.acquisition_rate_hz)
        u_lo, u_hi = actuation_limits(spec.v_max_kV, sn.probe_amplitude_V, rig_mode=True)
        return cls(
            acquisition_rate_hz=float(sim.acquisition_rate_hz), control_rate_hz=float(sim.control_rate_hz),
            force_loop_rate_hz=float(sim.force_loop_rate_hz), control_delay_samples=int(sim.control_delay_samples),
            plant_substeps=int(sim.plant_substeps), amplifier_bandwidth_hz=float(rig.amplifier_bandwidth_hz),
            forgetting=float(sn.forgetting),
            rls_latency_samples=rls_latency_samples(bp, sn.probe_frequency_hz, sim.acquisition_rate_hz),
            velocity_estimator=sn.velocity_estimator, observer_hz=float(sn.observer_hz),
            observer_damping=float(OBSERVER_DAMPING), y_filter_hz=float(sn.y_filter_hz),
            velocity_filter_hz=float(sn.velocity_filter_hz),
            actuator_mass_kg=float(rig.actuator_mass_g) * 1e-3,
            actuator_damping_N_s_per_mm=float(rig.actuator_damping_N_s_per_m) * 1e-3,
            load_cell_stiffness_N_per_mm=float(rig.load_cell_stiffness_N_per_mm),
            load_cell_damping_ratio=float(LOAD_CELL_DAMPING_RATIO),
            force_kp=float(rig.force_kp), force_ki_per_s=float(rig.force_ki_per_s), force_kd_s=float(rig.force_kd_s),
            load_cell_noise_N=float(rig.load_cell_noise_mN) * 1e-3,
            u_range_kV2=float(u_hi - u_lo), u_min_kV2=float(u_lo), u_max_kV2=float(u_hi),
            v_max_kV=float(spec.v_max_kV),
        )

    @property
    def T_s(self) -> float:
        """Acquisition period."""
        return 1.0 / self.acquisition_rate_hz

    @property
    def ctrl_div(self) -> int:
        return int(round(self.acquisition_rate_hz / self.control_rate_hz))

    @property
    def force_div(self) -> int:
        return int(round(self.acquisition_rate_hz / self.force_loop_rate_hz))

    @property
    def Tc_s(self) -> float:
        """Control period."""
        return self.T_s * self.ctrl_div

    @property
    def observer_gains(self) -> tuple[float, float]:
        """(l1 (1/s), l2 (1/s^2)) of the observer: error poles s^2 + 2 zeta w_o s + w_o^2."""
        w_o = 2.0 * math.pi * self.observer_hz
        return 2.0 * self.observer_damping * w_o, w_o**2

    def period_ticks(self, loop: str) -> int:
        """Ticks of the lifted period: ctrl_div for the sampled loop, lcm(ctrl_div, force_div) in the rig."""
        return self.ctrl_div if loop == SAMPLED else math.lcm(self.ctrl_div, self.force_div)


@dataclass(frozen=True)
class LoopModel:
    """A loop lifted over its period, axis 0 = frozen point.

    Attributes
    ----------
    loop : {'sampled', 'rig'}
    A : (M, n, n)
        State transition over one period.
    B : (M, n, n_in)
        Inputs over the period, columns ``f`` (one force per control period, N), ``w_rls`` (one
        noise sample per acquisition tick entering the RLS estimate, mm) and ``w_cell`` (one
        load-cell noise sample per force-loop tick, N); see ``inputs``.
    C_z, D_z : (M, n_c, n), (M, n_c, n_in)
        Performance output z (N) of the shaping filter (12) at each control sample of the period,
        from the true displacement and the force on the DEA.
    C_u, D_u : (M, n_c, n), (M, n_c, n_in)
        Applied u (kV^2) after each control sample.
    C_e, D_e : (M, n_c, n), (M, n_c, n_in)
        Self-sensing error y_hat - y (mm) seen by each control sample (zero in the sampled loop).
    period_s : float
        Lifted period (control period times n_c).
    inputs : dict name -> slice
        Column groups of B.
    names : tuple of str
        State names.
    """

    loop: str
    A: np.ndarray
    B: np.ndarray
    C_z: np.ndarray
    D_z: np.ndarray
    C_u: np.ndarray
    D_u: np.ndarray
    C_e: np.ndarray
    D_e: np.ndarray
    period_s: float
    inputs: dict
    names: tuple[str, ...]

    @property
    def n(self) -> int:
        return self.A.shape[1]

    def force_channel(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B_f, C_z, D_zf): the lifted system from the forces to z (for the l2 gain)."""
        f = self.inputs["f"]
        return self.A, self.B[:, :, f], self.C_z, self.D_z[:, :, f]


EXPM_TAYLOR_ORDER = 18
"""Terms of the Taylor series of the batched matrix exponential after scaling to norm <= 1/2:
the truncation error is below 0.5^19 / 19! ~ 2e-23, far under double precision."""


def expm_batch(X: np.ndarray) -> np.ndarray:
    """exp(X) for a batch (M, n, n) by scaling and squaring of a Taylor series (one scaling for the
    batch: the largest 1-norm is brought below 1/2)."""
    nrm = float(np.abs(X).sum(axis=1).max()) if X.size else 0.0
    s = max(0, int(math.ceil(math.log2(nrm / 0.5)))) if nrm > 0.5 else 0
    Y = X / 2.0**s
    n = X.shape[-1]
    E = np.broadcast_to(np.eye(n), X.shape).copy()
    for k in range(EXPM_TAYLOR_ORDER, 0, -1):  # Horner: I + Y/1 (I + Y/2 (I + ...))
        E = np.eye(n) + (Y @ E) / k
    for _ in range(s):
        E = E @ E
    return E


def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of x' = A x + B w over h for batches A (M, n, n), B (M, n, m)."""
    M, n, _ = A.shape
    m = B.shape[2]
    big = np.zeros((M, n + m, n + m))
    big[:, :n, :n] = A * h
    big[:, :n, n:] = B * h
    E = expm_batch(big)
    return E[:, :n, :n], E[:, :n, n:]


@functools.lru_cache(maxsize=64)
def _profile_zoh(Mi: tuple[float, ...], Tc_s: float) -> np.ndarray:
    """expm(Mi Tc) of the 3 x 3 block [[A_i, B_fi], [0, 0]] (row-major ``Mi``): the same for every
    frozen point and every chunk of a grid, so computed once (read-only result)."""
    E = expm(np.asarray(Mi, dtype=float).reshape(3, 3) * Tc_s)
    E.flags.writeable = False
    return E


@jit()
def _rows_times(a: np.ndarray, H: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover (compiled)
    """out[p, r, :] = sum_j a[p, r, j] H[p, j, :] for every point p, skipping the zero coefficients.

    Parameters
    ----------
    a : (M, R, n)
        Coefficients of R new rows in the n states (mostly zeros: a tick couples each state to a
        handful of others).
    H : (M, n, k)
        The composed map [F | G] of :class:`_Program`.
    out : (M, R, k)
        Written in place.

    Notes
    -----
    The same sum as the batched product ``a @ H``, over the nonzero terms only (a product of
    (R x n) by (n x k) per point costs R n k; the rows of a lifted loop's ticks have 1 to 8 nonzero
    coefficients of n = 24 to 26), in a different order, so equal to rounding."""
    M, R, n = a.shape
    k = H.shape[2]
    for p in range(M):
        for r in range(R):
            for i in range(k):
                out[p, r, i] = 0.0
            for j in range(n):
                coef = a[p, r, j]
                if coef != 0.0:
                    for i in range(k):
                        out[p, r, i] += coef * H[p, j, i]


class _Program:
    """Affine state maps s -> F s + G v composed tick by tick; updates rewrite a few rows at once.

    F (M, n, n) and G (M, n, m) are kept side by side as H = [F | G] (M, n, n + m), so that a new
    row is one sparse combination of rows of H (:func:`_rows_times`).  With ``inputs=False`` only
    F is composed (G has no columns): what the decay rate of a loop needs, at about half the cost."""

    def __init__(self, M: int, n: int, m: int, inputs: bool = True):
        self.M, self.n, self.m, self.inputs = M, n, m, inputs
        self.H = np.zeros((M, n, n + (m if inputs else 0)))
        self.H[:, :, :n] = np.eye(n)

    @property
    def F(self) -> np.ndarray:
        """State part (M, n, n) of the composed map (a view of H)."""
        return self.H[:, :, :self.n]

    @property
    def G(self) -> np.ndarray:
        """Input part (M, n, m) of the composed map (a view of H; no columns without inputs)."""
        return self.H[:, :, self.n:]

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh coefficient arrays (state (M, n), input (M, m)) for one new row."""
        return np.zeros((self.M, self.n)), np.zeros((self.M, self.m))

    def _combine(self, a: np.ndarray) -> np.ndarray:
        """(M, R, n + m') rows a . H for coefficients a (M, R, n)."""
        out = np.empty((a.shape[0], a.shape[1], self.H.shape[2]))
        _rows_times(np.ascontiguousarray(a, dtype=float), self.H, out)
        return out

    def update(self, new_rows: dict) -> None:
        """Simultaneous update: state[r] <- a . state + b . v for every r -> (a, b), evaluated on the
        state before the update."""
        idx = list(new_rows)
        h = self._combine(np.stack([new_rows[r][0] for r in idx], axis=1))  # (M, R, n + m)
        if self.inputs:
            for i, r in enumerate(idx):
                b = new_rows[r][1]
                if b.any():  # most rows take no input
                    h[:, i, self.n:] += b
        self.H[:, idx, :] = h

    def output(self, c: np.ndarray, d: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A linear function c . state (+ d . v) of the current state, in terms of (s_0, v)."""
        h = self._combine(c[:, None, :])[:, 0, :]
        return h[:, :self.n], h[:, self.n:] + (0.0 if d is None else d)


def build_loop(truth: Plant, model: Plant, profile: Profile, shaping: ShapingFilter, K: np.ndarray,
               y_mm: np.ndarray, settings: LoopSettings, loop: str = SAMPLED, amplifier: bool = True,
               y_model_mm: np.ndarray | None = None, calibration_gain: np.ndarray | None = None,
               sensed: bool = True, transition_only: bool = False) -> LoopModel:
    """The lifted loop of the module notes at the frozen points ``y_mm``.

    Parameters
    ----------
    truth : Plant
        The plant the loop acts on, frozen at ``y_mm`` (A(y), B_f, B_u(y) of (3)-(7)).
    model : Plant
        The plant the observer runs (the design's nominal plant).
    profile, shaping : the desired behaviour (8) and the filter (12) of the design.
    K : (n_m,)
        Physical gain of (18).
    y_mm : (M,)
        True displacement of each frozen point.
    settings : LoopSettings
    loop : {'sampled', 'rig'}
    amplifier : bool
        Include the amplifier lag (always in the rig; False is the emulation's ideal mode).
    y_model_mm : (M,), optional
        Where the controller and observer believe the actuator is (the calibrated y_raw; default
        ``y_mm``); their frozen matrices (observer plant, k*(y) of (9)) are taken there.
    calibration_gain : (M,), optional
        d y_raw / d y = Ce'_true(y) / Ce'_cal(y_raw) (default 1).
    sensed : bool
        Rig only: False feeds the controller the true y and dy/dt (the sensing chain still runs but
        is not read), which tells the sensing's share of a failure from the rest of the rig's.
    transition_only : bool
        Compose only the state transition A (what :func:`decay_rates` reads): B has no columns
        and the outputs no rows (C_*, D_* of shape (M, 0, n) and (M, 0, 0)).
    """
    y = np.atleast_1d(np.asarray(y_mm, dtype=float))
    M = y.size
    ym = y if y_model_mm is None else np.atleast_1d(np.asarray(y_model_mm, dtype=float))
    g_cal = np.ones(M) if calibration_gain is None else np.asarray(calibration_gain, dtype=float)
    K = np.asarray(K, dtype=float).ravel()
    st = settings
    rig = loop == RIG
    amplifier = amplifier or rig
    T, Tc, nc, nf, d = st.T_s, st.Tc_s, st.ctrl_div, st.force_div, st.control_delay_samples
    L = st.period_ticks(loop)
    n_ctrl = L // nc
    n_force = L // nf if rig else 0
    n_i = profile.n_i
    n_lat = st.rls_latency_samples
    est = st.velocity_estimator

    # -- state layout -----------------------------------------------------------------------------
    blocks = [("x", 3), ("act", 2 if rig else 0), ("a", 1 if amplifier else 0), ("u_h", 1), ("q", d),
              ("x_s", 1), ("x_i", n_i), ("fl", 4 if rig else 0), ("L", n_lat if rig else 0), ("r", 1 if rig else 0),
              ("o", (3 if est == "observer" else 2) if rig else 0)]
    ix, k0 = {}, 0
    for name, size in blocks:
        ix[name] = np.arange(k0, k0 + size)
        k0 += size
    n = k0
    inputs = {"f": slice(0, n_ctrl), "w_rls": slice(n_ctrl, n_ctrl + (L if rig else 0))}
    inputs["w_cell"] = slice(inputs["w_rls"].stop, inputs["w_rls"].stop + n_force)
    m = inputs["w_cell"].stop
    x1, x2, x3 = ix["x"]
    i_u, i_s = ix["u_h"][0], ix["x_s"][0]
    eye = np.eye(n)

    def e(i):
        return np.broadcast_to(eye[i], (M, n)).copy()

    prog = _Program(M, n, m, inputs=not transition_only)

    # -- mechanics over one tick ----------------------------------------------------------------------
    A_t = truth.A(y)
    Bu_t = truth.B_u(y)
    if rig:
        kc, ma, ca = st.load_cell_stiffness_N_per_mm, st.actuator_mass_kg, st.actuator_damping_N_s_per_mm
        m_r = ma * truth.m_kg / (ma + truth.m_kg)
        cc = 2.0 * st.load_cell_damping_ratio * math.sqrt(kc * 1e3 * m_r) * 1e-3  # N s/mm, as the emulation
        acc = truth.acc_mm_per_s2_per_N
        Am = np.zeros((M, 5, 5))
        Am[:, :3, :3] = A_t
        # f_dea = kc (y - s) + cc (y' - s'): on the DEA -acc f_dea, on the tip +1000 f_dea / m_a
        fd = np.array([kc, cc, 0.0, -kc, -cc])
        Am[:, 1, :] -= acc * fd
        Am[:, 3, 4] = 1.0
        Am[:, 4, :] += 1e3 / ma * fd
        Am[:, 4, 4] -= 1e3 / ma * ca
        Bm = np.zeros((M, 5, 2))
        Bm[:, :3, 0] = Bu_t
        Bm[:, 4, 1] = -1e3 / ma  # motor force F_m
        mech = np.concatenate([ix["x"], ix["act"]])
        f_dea_row = np.zeros(n)
        f_dea_row[mech] = fd
    else:
        Am = A_t
        Bm = np.stack([Bu_t, np.broadcast_to(truth.B_f, (M, 3))], axis=2)  # inputs u, f
        mech = ix["x"]
    Phi, Gam = _zoh(Am, Bm, T)
    if amplifier:
        i_a = ix["a"][0]
        h = T / st.plant_substeps
        e_h = math.exp(-2.0 * math.pi * st.amplifier_bandwidth_hz * h)
        e_T = e_h**st.plant_substeps
        c_m = (1.0 + e_h) * (1.0 - e_T) / (2.0 * st.plant_substeps * (1.0 - e_h))  # weight of a in the tick mean

    def plant_tick(cp: int) -> None:
        rows = {}
        for j, r in enumerate(mech):
            a, b = prog.rows()
            a[:, mech] = Phi[:, j, :]
            if amplifier:  # u_m = c_m a + (1 - c_m) u_h
                a[:, i_a] += Gam[:, j, 0] * c_m
                a[:, i_u] += Gam[:, j, 0] * (1.0 - c_m)
            else:
                a[:, i_u] += Gam[:, j, 0]
            if rig:
                a[:, ix["fl"][1]] += Gam[:, j, 1]  # F_m held
            else:
                b[:, inputs["f"].start + cp] = Gam[:, j, 1]
            rows[r] = (a, b)
        if amplifier:
            a, b = prog.rows()
            a[:, i_a] = e_T
            a[:, i_u] = 1.0 - e_T
            rows[i_a] = (a, b)
        prog.update(rows)

    # -- self-sensing and estimator (rig), one tick ---------------------------------------------------
    if rig:
        lam = st.forgetting
        iL, i_r, io = ix["L"], ix["r"][0], ix["o"]
        i_fm, i_Fm, i_I, i_ep = ix["fl"]
        if est == "observer":
            l1, l2 = st.observer_gains
            am = model.A(ym)
            b21m = model.b21(ym)
            acc_m = model.acc_mm_per_s2_per_N
            c_yhat, c_vhat = e(io[0]), e(io[1])
        else:
            a_y = math.exp(-2.0 * math.pi * st.y_filter_hz * T)
            w_v = 2.0 * math.pi * st.velocity_filter_hz
            a_v = math.exp(-w_v * T)
            c_yhat = e(io[0])
            c_vhat = (w_v / a_v) * (e(i_r) - e(io[1]))  # w_v (r - v_f,old) in the updated state
    if not (rig and sensed):
        c_yhat, c_vhat = e(x1), e(x2)

    def sensing_tick(k: int) -> None:
        rows = {}
        a, b = prog.rows()  # r+ = lam r + (1 - lam) (g_cal y(t_k - n_lat T) + w_k)
        a[:, i_r] = lam
        a[:, iL[-1] if n_lat else x1] += (1.0 - lam) * g_cal
        b[:, inputs["w_rls"].start + k] = 1.0 - lam
        rows[i_r] = (a, b)
        for j in range(n_lat):
            a, b = prog.rows()
            a[:, x1 if j == 0 else iL[j - 1]] = 1.0
            rows[iL[j]] = (a, b)
        prog.update(rows)
        rows = {}
        if est == "observer":
            yo, vo, xo = io
            a, b = prog.rows()  # y_o+ = y_o + T (v_o + l1 (r - y_o))
            a[:, yo], a[:, vo], a[:, i_r] = 1.0 - T * l1, T, T * l1
            rows[yo] = (a, b)
            a, b = prog.rows()  # v_o+ = v_o + T (a21 y_o + a22 v_o + a23 x3_o + b21 u - acc f_m + l2 (r - y_o))
            a[:, yo] = T * (am[:, 1, 0] - l2)
            a[:, vo] = 1.0 + T * am[:, 1, 1]
            a[:, xo] = T * am[:, 1, 2]
            a[:, i_u] = T * b21m
            a[:, i_fm] = -T * acc_m
            a[:, i_r] = T * l2
            rows[vo] = (a, b)
            a, b = prog.rows()  # x3_o+ = x3_o + T (a31 y_o + a33 x3_o)
            a[:, yo] = T * am[:, 2, 0]
            a[:, xo] = 1.0 + T * am[:, 2, 2]
            rows[xo] = (a, b)
        else:
            yl, vf = io
            a, b = prog.rows()
            a[:, yl], a[:, i_r] = a_y, 1.0 - a_y
            rows[yl] = (a, b)
            a, b = prog.rows()
            a[:, vf], a[:, i_r] = a_v, 1.0 - a_v
            rows[vf] = (a, b)
        prog.update(rows)

    def force_tick(cp: int, j: int) -> None:
        kp, ki, kd, Tf = st.force_kp, st.force_ki_per_s, st.force_kd_s, T * nf
        fcol, wcol = inputs["f"].start + cp, inputs["w_cell"].start + j
        # f_m = f_dea + w; e_f = f_ref - f_m; F_m = f_ref + kp e_f + I + kd (e_f - e_prev) / Tf
        fm_a, fm_b = prog.rows()
        fm_a[:] = f_dea_row
        fm_b[:, wcol] = 1.0
        ef_a, ef_b = -fm_a, -fm_b
        ef_b[:, fcol] += 1.0
        Fm_a = (kp + kd / Tf) * ef_a
        Fm_b = (kp + kd / Tf) * ef_b
        Fm_b[:, fcol] += 1.0
        Fm_a[:, i_I] += 1.0
        Fm_a[:, i_ep] -= kd / Tf
        I_a = ki * Tf * ef_a
        I_a[:, i_I] += 1.0
        prog.update({i_fm: (fm_a, fm_b), i_ep: (ef_a, ef_b), i_Fm: (Fm_a, Fm_b), i_I: (I_a, ki * Tf * ef_b)})

    # -- interaction controller ---------------------------------------------------------------------
    pm_c = profile.matrices(ym)  # (9): k*(y) at the believed displacement
    m_n = 3 + n_i
    u_a = -K[0] * e(i_s) - K[m_n - 2] * c_yhat - K[m_n - 1] * c_vhat  # (18)
    for j, idx in enumerate(ix["x_i"]):
        u_a = u_a - K[1 + j] * e(idx)
    ei_a = c_yhat.copy()  # e_i = y_c - C_i x_i - D_fi f_meas (11)
    if n_i:
        ei_a[:, ix["x_i"]] -= pm_c["C_i"]
    D_fi = pm_c["D_fi"]
    if n_i:
        pm0 = profile.matrices(np.array([profile.y0_star_mm]))
        Mi = np.zeros((3, 3))
        Mi[:2, :2] = pm0["A_i"][0]
        Mi[:2, 2] = pm0["B_fi"][0]
        Ei = _profile_zoh(tuple(Mi.ravel()), Tc)  # (10), exact ZOH at Tc as the emulation

    def control_tick(cp: int) -> None:
        rows = {}

        def with_force(a, coef):
            """Add coef x f_meas: the held load cell (rig) or the exogenous force (sampled)."""
            b = np.zeros((M, m))
            if rig:
                a[:, ix["fl"][0]] += coef
            else:
                b[:, inputs["f"].start + cp] = coef
            return a, b

        a = e(i_s) + Tc * ei_a  # x_s+ = x_s + Tc e_i (12)
        rows[i_s] = with_force(a, -Tc * D_fi)
        for j, r in enumerate(ix["x_i"]):
            a = np.zeros((M, n))
            a[:, ix["x_i"]] = Ei[j, :2]
            rows[r] = with_force(a, np.full(M, Ei[j, 2]))
        if d == 0:
            rows[i_u] = (u_a.copy(), np.zeros((M, m)))
        else:
            iq = ix["q"]
            rows[i_u] = (e(iq[-1]), np.zeros((M, m)))
            for j in range(d - 1, 0, -1):
                rows[iq[j]] = (e(iq[j - 1]), np.zeros((M, m)))
            rows[iq[0]] = (u_a.copy(), np.zeros((M, m)))
        prog.update(rows)

    # -- outputs: z from the true displacement and the force on the DEA (13) ---------------------------
    aug = build_augmented(truth, profile, shaping, y)
    cz = np.zeros((M, n))
    cz[:, i_s] = aug.C_za[:, 0]
    if n_i:
        cz[:, ix["x_i"]] = aug.C_za[:, 1:1 + n_i]
    cz[:, ix["x"]] = aug.C_za[:, 1 + n_i:]
    if rig:
        cz += aug.D_fa[:, None] * f_dea_row[None, :]  # D_fa f_dea

    C_z, D_z, C_u, D_u, C_e, D_e = ([] for _ in range(6))
    j_force = 0
    outputs = not transition_only
    for k in range(L):
        cp = k // nc
        if outputs and k % nc == 0:
            c, dd = prog.output(cz)
            if not rig:
                dd[:, inputs["f"].start + cp] += aug.D_fa
            C_z.append(c)
            D_z.append(dd)
        if rig:
            sensing_tick(k)
            if k % nf == 0:
                force_tick(cp, j_force)
                j_force += 1
        if k % nc == 0:
            if outputs:
                c, dd = prog.output(c_yhat - e(x1)) if rig else (np.zeros((M, n)), np.zeros((M, m)))
                C_e.append(c)
                D_e.append(dd)
            control_tick(cp)
            if outputs:
                c, dd = prog.output(e(i_u))
                C_u.append(c)
                D_u.append(dd)
        plant_tick(cp)
    names = []
    for name, size in blocks:
        names += [name if size == 1 else f"{name}{j + 1}" for j in range(size)]
    def st3(xs, cols):
        return np.stack(xs, axis=1) if xs else np.zeros((M, 0, cols))
    n_in = prog.G.shape[2]
    return LoopModel(loop=loop, A=prog.F.copy(), B=prog.G.copy(), C_z=st3(C_z, n), D_z=st3(D_z, n_in), C_u=st3(C_u, n),
                     D_u=st3(D_u, n_in), C_e=st3(C_e, n), D_e=st3(D_e, n_in), period_s=L * T, inputs=inputs,
                     names=tuple(names))


# ---------------------------------------------------------------------------------------------
# The sampled loop as an open loop in K (what implementation-aware synthesis designs for)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SampledLoop:
    """The sampled-data loop over one control period, written as a static feedback in K.

    With the state reordered as xi = [x_m | x3, a, u_h, q_1..q_d] (x_m of (14) first, then the
    viscoelastic strain, the amplifier, the held input and the delay line), the loop that
    :func:`build_loop` ('sampled') lifts over one control period Tc is, for every K,

        xi+ = (A0 - b K C_m) xi + B_f f,    z = C_z xi + D_z f,    C_m = [I 0],

    exactly: the controller writes u = -K x_m of the state at the start of the period into the
    first cell of the delay line (or straight into u_h without delay), and nothing else in the
    period depends on K.  A0 is the loop with K = 0 and b the column that carries the new u.
    Axis 0 = frozen point.

    Attributes
    ----------
    y_mm : (M,)
    A0 : (M, n, n)
        Transition over one control period with K = 0.
    b : (M, n)
        Where the computed u (kV^2) enters the state.
    B_f : (M, n)
        The force (N) held over the period.
    C_z : (M, n), D_z : (M,)
        z (N) at the control sample, from the true displacement and the force (13).
    n_m : int
        Leading states that K acts on.
    names : tuple of str
        State names in the order above.
    period_s : float
        Tc.
    """

    y_mm: np.ndarray
    A0: np.ndarray
    b: np.ndarray
    B_f: np.ndarray
    C_z: np.ndarray
    D_z: np.ndarray
    n_m: int
    names: tuple[str, ...]
    period_s: float

    @property
    def n(self) -> int:
        return self.A0.shape[1]

    def closed(self, K: np.ndarray) -> np.ndarray:
        """A0 - b K C_m for a physical gain K (n_m,): the transition of the loop that runs."""
        KC = np.zeros(self.n)
        KC[:self.n_m] = np.asarray(K, dtype=float)
        return self.A0 - self.b[:, :, None] * KC[None, None, :]


def sampled_loop(truth: Plant, profile: Profile, shaping: ShapingFilter, y_mm: np.ndarray,
                 settings: LoopSettings) -> SampledLoop:
    """The 'sampled' loop of :func:`build_loop` (amplifier included) as :class:`SampledLoop`.

    Built from two lifted loops, K = 0 and K = e_0 (unit gain on x_s): A(K) is affine in K with
    a rank-one dependence, so their difference is -b e_0^T C_m and gives b.  Both use the same
    schedule as the certificate, so that what the synthesis designs for is what verification checks.
    """
    y = np.atleast_1d(np.asarray(y_mm, dtype=float))
    n_m = 3 + profile.n_i
    K0 = np.zeros(n_m)
    e0 = K0.copy()
    e0[0] = 1.0
    l0 = build_loop(truth, truth, profile, shaping, K0, y, settings, loop=SAMPLED)
    l1 = build_loop(truth, truth, profile, shaping, e0, y, settings, loop=SAMPLED)
    names = l0.names
    x_m = ["x_s"] + [f"x_i{j + 1}" for j in range(profile.n_i)] + ["x1", "x2"]  # (14)
    order = x_m + [nm for nm in names if nm not in x_m]
    perm = np.array([names.index(nm) for nm in order])
    b = -(l1.A - l0.A)[:, :, names.index("x_s")]
    A, B_f, C_z, D_z = l0.force_channel()  # one control period: one force, one z sample
    return SampledLoop(y_mm=y, A0=l0.A[:, perm][:, :, perm], b=b[:, perm], B_f=B_f[:, perm, 0],
                       C_z=C_z[:, 0, perm], D_z=D_z[:, 0, 0].copy(), n_m=n_m, names=tuple(order),
                       period_s=float(l0.period_s))


# ---------------------------------------------------------------------------------------------
# What the checks read from a lifted loop
# ---------------------------------------------------------------------------------------------
def decay_rates(lm: LoopModel) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-equivalent decay rate ln|z| / period of the slowest mode, and the spectral radius.

    Returns
    -------
    decay_per_s : (M,)
        max_i ln|z_i| / period (1/s); < 0 iff the loop is stable.  A pole at -2 rad/s of a loop
        sampled at 5 kHz sits at |z| = 0.9996: this states it as -2 1/s.
    radius : (M,)
        max_i |z_i| over one lifted period.

    The eigenvalues are found block by block (:func:`~.norms.block_eigvals`): the rig loop fed
    the true displacement leaves its sensing chain as a block of its own.
    """
    from .norms import block_eigvals

    r = np.abs(block_eigvals(lm.A)).max(axis=1)
    with np.errstate(divide="ignore"):
        return np.log(r) / lm.period_s, r


def bilinear_systems(lm: LoopModel, stable: np.ndarray):
    """(A, B, C, D, stable) of the continuous systems with the l2 gain of the lifted force channel
    (see :func:`hinf_force_to_z`); unstable points keep their discrete matrices and stable=False."""
    from .norms import _as_mimo, bilinear_to_continuous

    A, B, C, D = _as_mimo(*lm.force_channel())
    A, B, C, D = A.copy(), B.copy(), C.copy(), D.copy()
    if stable.any():
        A[stable], B[stable], C[stable], D[stable] = bilinear_to_continuous(A[stable], B[stable], C[stable],
                                                                            D[stable], lm.period_s)
    return A, B, C, D, stable


def hinf_force_to_z(lm: LoopModel, stable: np.ndarray | None = None) -> np.ndarray:
    """l2 gain from the (held) forces to z of the lifted loop, per point (inf where unstable).

    The lifted system has one force input and one z output per control sample of the period, so
    its H-infinity norm is the l2 gain of the periodic loop for forces held over each control
    period and z read at the control samples (computed by the bilinear map to continuous time and
    the Hamiltonian iteration of :mod:`.norms`)."""
    from .norms import bilinear_to_continuous, hinf_norm_batch

    A, B, C, D = lm.force_channel()
    out = np.full(A.shape[0], np.inf)
    ok = np.abs(np.linalg.eigvals(A)).max(axis=1) < 1.0 if stable is None else stable
    if ok.any():
        Ac, Bc, Cc, Dc = bilinear_to_continuous(A[ok], B[ok], C[ok], D[ok], lm.period_s)
        out[ok] = hinf_norm_batch(Ac, Bc, Cc, Dc)
    return out


@dataclass(frozen=True)
class LoopNoise:
    """Stationary RMS values of the rig loop driven by the measurement noise (axis 0 = point).

    u_rms_kV2 : total RMS of the applied u; u_rms_sensing_kV2, u_rms_load_cell_kV2 its two parts;
    sensing_error_rms_mm : RMS of y_hat - y at the control samples.
    """

    u_rms_kV2: np.ndarray
    u_rms_sensing_kV2: np.ndarray
    u_rms_load_cell_kV2: np.ndarray
    sensing_error_rms_mm: np.ndarray


def loop_noise(lm: LoopModel, y_raw_noise_rms_mm: np.ndarray, settings: LoopSettings,
               stable: np.ndarray | None = None, parts: bool = True) -> LoopNoise:
    """Propagate the self-sensing and load-cell noise through the lifted rig loop.

    Parameters
    ----------
    lm : LoopModel of the rig
    y_raw_noise_rms_mm : (M,)
        Measured RMS of y_raw for a static actuator (:func:`~dea_ic_cli.sensing.linear.measure_sensing_noise`).
    settings : LoopSettings
    stable : (M,) bool, optional
        Where the loop is stable, if known (unstable points get NaN).
    parts : bool
        Also split u's RMS into its sensing and load-cell parts (one more Gramian); without it
        the parts are NaN.

    Notes
    -----
    The RLS estimate's noise is modelled as white noise w entering the first-order tracking model
    (r+ = lambda r + (1 - lambda)(y + w)); Var(w) = sigma^2 (1 + lambda) / (1 - lambda) reproduces
    the measured variance sigma^2 of y_raw (its spectrum follows the same first-order shape within
    some 30 % up to 200 Hz, measured).  The load-cell noise is white at the force-loop rate
    (rig.load_cell_noise_mN), as the emulation draws it.  The state covariance over the period
    solves X = A X A^T + B S B^T (:func:`~.norms.discrete_gramian_batch`); each output's variance
    is averaged over the control samples of the period.
    """
    from .norms import discrete_gramian_batch

    lam = settings.forgetting
    M, _, m = lm.B.shape
    if stable is None:
        stable = np.abs(np.linalg.eigvals(lm.A)).max(axis=1) < 1.0
    var_s = np.zeros((M, m))
    var_s[:, lm.inputs["w_rls"]] = np.reshape(np.asarray(y_raw_noise_rms_mm) ** 2 * (1 + lam) / (1 - lam), (M, 1))
    var_c = np.zeros((M, m))
    var_c[:, lm.inputs["w_cell"]] = settings.load_cell_noise_N**2

    def variances(vw):
        Q = (lm.B * vw[:, None, :]) @ np.swapaxes(lm.B, 1, 2)  # B diag(vw) B^T

        X = discrete_gramian_batch(lm.A, Q, stable)

        def out_var(C, D):  # diag(C X C^T + D diag(vw) D^T), averaged over the control samples
            return (np.sum((C @ X) * C, axis=2) + np.sum(D**2 * vw[:, None, :], axis=2)).mean(axis=1)
        return out_var(lm.C_u, lm.D_u), out_var(lm.C_e, lm.D_e)
    u_all, e_all = variances(var_s + var_c)
    us = uc = np.full(M, np.nan)
    if parts:
        us, _ = variances(var_s)
        uc = np.clip(u_all - us, 0.0, None)
    return LoopNoise(u_rms_kV2=np.sqrt(u_all), u_rms_sensing_kV2=np.sqrt(us), u_rms_load_cell_kV2=np.sqrt(uc),
                     sensing_error_rms_mm=np.sqrt(e_all))
