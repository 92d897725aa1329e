"""The emulated experiment behind ``dea-ic simulate``: ideal and rig modes, and their metrics.

``ideal`` is the paper's simulation: the nonlinear plant (3)-(7) with its viscoelastic state, the
reference force applied exactly to the DEA, and the controller (11), (12), (18) at the control
rate with zero-order hold, fed with the true y and dy/dt.

``rig`` emulates the experiment of Sec. IV-A: the controller sees only the self-sensed displacement
(Sec. III-F) and the load-cell force; the force on the DEA is the load-cell spring force produced
by Linear Actuator 2 under a 2 kHz PID force loop.  The schedule, the integration scheme and the
electrical model are described in :mod:`dea_ic_cli.sim.kernel`.

Randomness: one ``np.random.default_rng(sim.seed)`` per run draws, in this order, the voltage
noise, the current noise (both one per acquisition sample) and the load-cell noise (one per
force-loop sample) before the kernel starts; the same seed gives identical traces.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np
from scipy import linalg, optimize

from ..errors import SpecError
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..sensing.selfsensing import RE_SCALE_KV_PER_UA_PER_KOHM, calibration_inverse, design_bandpass
from ..spec import ForceSpec, RigSpec, SensingSpec, SimulationSpec
from . import kernel as kn
from .forces import force_reference
from .tables import Y_TABLE_MAX_MM, Y_TABLE_MIN_MM, tabulate
from .trace import SIGNALS, Metrics, RunStatus, Trace

logger = logging.getLogger(__name__)

DOMAIN_TOLERANCE_FRACTION = 0.10
"""A run stops with status 'left_domain' when y leaves the design domain by more than this
fraction of the domain width (0.4 mm for [0.5, 4.5] mm): beyond it the design guarantees nothing,
and the table of plant functions and the calibration inverse end shortly after."""

LOAD_CELL_DAMPING_RATIO = 0.1
"""Damping ratio of the contact mode (load cell between the actuator and the DEA masses): a
structural loss of the cell and its mounting, assumed.  Without any, the ~500 Hz contact mode is
undamped, rings at every force change, and the 2 kHz force loop cannot damp it."""

MODES = ("ideal", "rig")

OBSERVER_DAMPING = 0.7
"""Damping ratio of the observer's error dynamics (before the plant's own local stiffness)."""

STATUS_NAMES = {kn.STATUS_COMPLETED: RunStatus.COMPLETED, kn.STATUS_DIVERGED: RunStatus.DIVERGED,
                kn.STATUS_LEFT_DOMAIN: RunStatus.LEFT_DOMAIN}


def _scalar(fun, y: float) -> float:
    return float(np.asarray(fun(np.array([y])), dtype=float)[0])


def _initial_y(profile: Profile, f0_N: float, lo_mm: float, hi_mm: float) -> float:
    """Displacement on the desired static curve at force f0: k*(y)(y0* - y) = f0 (bracketed root)."""
    y_lin = profile.y0_star_mm - f0_N / profile.k_star_N_per_mm  # (2); exact for linear and msd
    if profile.kind in ("linear", "msd"):
        return y_lin

    def g(y):
        return float(profile.static_force(np.array(y))) - f0_N

    grid = np.linspace(lo_mm, hi_mm, 400)
    vals = np.array([g(y) for y in grid])
    idx = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
    if idx.size == 0:
        logger.warning("no displacement on the desired curve carries f(0) = %.4g N inside [%.3g, %.3g] mm; "
                       "starting from the linearised value %.3g mm", f0_N, lo_mm, hi_mm, y_lin)
        return y_lin
    roots = [optimize.brentq(g, grid[i], grid[i + 1]) for i in idx]
    return float(min(roots, key=lambda r: abs(r - y_lin)))


def _profile_zoh(profile: Profile, Tc_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the msd profile (10) at the control period."""
    if profile.n_i == 0:
        return np.zeros((2, 2)), np.zeros(2), np.zeros(2)
    m = profile.matrices(np.array([profile.y0_star_mm]))
    M = np.zeros((4, 4))
    M[:2, :2] = m["A_i"][0]
    M[:2, 2] = m["B_fi"][0]
    M[:2, 3] = m["B_y0i"][0]
    E = linalg.expm(M * Tc_s)
    return np.ascontiguousarray(E[:2, :2]), np.ascontiguousarray(E[:2, 2]), np.ascontiguousarray(E[:2, 3])


def simulate(plant: Plant, profile: Profile, shaping: ShapingFilter, K, v_max_kV: float, force: ForceSpec,
             sim: SimulationSpec, sensing: SensingSpec, rig: RigSpec, mode: str,
             y_domain_mm: tuple[float, float], base_dir: Path | None = None) -> Trace:
    """Run one emulated experiment.

    Parameters
    ----------
    plant : Plant
        Truth model; the mechanics use its methods only (tabulated, see :mod:`.tables`).
    profile : Profile
        Desired behaviour (8).
    shaping : ShapingFilter
        Error shaping filter (12); only its structure (A_s = 0, B_s = 1) enters the controller.
    K : (n_m,) array
        Gain of (18) on x_m = [x_s, x_i..., y, dy/dt], in kV^2 per unit of each state.
    v_max_kV : float
        Voltage limit; neither the commanded voltage nor the amplifier input ever exceeds it.
    force, sim, sensing, rig : spec sections
    mode : {'ideal', 'rig'}
    y_domain_mm : (y_min, y_max)
        Design domain; leaving it by more than ``DOMAIN_TOLERANCE_FRACTION`` of its width stops the run.
    base_dir : Path, optional
        Folder against which a relative CSV force path is resolved.

    Returns
    -------
    Trace
        Signals of :data:`~dea_ic_cli.sim.trace.SIGNALS` at every ``sim.decimate``-th acquisition
        sample; ``status`` is 'completed', 'diverged' or 'left_domain' (traces kept up to the stop).

    Notes
    -----
    Controller, Eqs. (11), (12), (18): e_i = y_hat - y*, x_s' = e_i - (k_aw/K_s)(u - u_raw),
    u_raw = -K x_m, u = clamp(u_raw, u_min, u_max), v = sqrt(u).  In ideal mode [u_min, u_max] =
    [0, v_max^2].  In rig mode the actuation voltage keeps a headroom of the probe amplitude V_p
    from both limits, [u_min, u_max] = [V_p^2, (v_max - V_p)^2], so that the probe (needed by the
    self-sensing) is never clipped; the amplifier input v + probe is clamped to [0, v_max] in any case.
    """
    return _simulate(plant, profile, shaping, K, v_max_kV, force, sim, sensing, rig, mode, y_domain_mm, base_dir)


def _simulate(plant, profile, shaping, K, v_max_kV, force, sim, sensing, rig, mode, y_domain_mm, base_dir=None,
              true_feedback: bool = False) -> Trace:
    """:func:`simulate`, plus ``true_feedback`` (rig mode: the controller reads the true y, dy/dt;
    for measuring the force loop in isolation)."""
    if mode not in MODES:
        raise SpecError(f"simulation.modes: {mode!r} is not one of {', '.join(MODES)}")
    K = np.ascontiguousarray(np.asarray(K, dtype=float).ravel())
    n_m = 3 + profile.n_i
    if K.shape != (n_m,):
        raise ValueError(f"K has {K.size} entries; this profile needs n_m = {n_m} (x_s, x_i..., y, dy/dt)")
    if not np.all(np.isfinite(K)):
        raise ValueError("K is not finite")
    rig_mode = mode == "rig"
    y_min, y_max = float(y_domain_mm[0]), float(y_domain_mm[1])
    tol = DOMAIN_TOLERANCE_FRACTION * (y_max - y_min)

    fs = sim.acquisition_rate_hz
    T = 1.0 / fs
    ctrl_div = int(round(fs / sim.control_rate_hz))
    force_div = int(round(fs / sim.force_loop_rate_hz))
    n_steps = int(round(sim.duration_s * fs))
    n_sub = int(sim.plant_substeps)
    dec = int(sim.decimate)

    table = tabulate(plant, profile, Y_TABLE_MIN_MM, max(Y_TABLE_MAX_MM, y_max + 2.0 * tol + 0.5))
    ylo = max(y_min - tol, table.y0_mm + table.dy_mm)
    yhi = y_max + tol
    y_tab = table.y_mm
    in_cal = (y_tab >= ylo - 0.2) & (y_tab <= yhi + 0.2)
    try:
        cal = calibration_inverse(y_tab[in_cal], table.values[in_cal, 6])
    except ValueError as exc:
        raise SpecError(f"plant: {exc} (checked on {ylo - 0.2:.3g} .. {yhi + 0.2:.3g} mm)") from None

    t_s = np.arange(n_steps + 1) * T
    f_ref = np.ascontiguousarray(force_reference(force, t_s, base_dir), dtype=float)
    if not np.all(np.isfinite(f_ref)):
        raise SpecError("force: the reference force is not finite")
    f0 = float(f_ref[0])

    # -- noise, drawn up front from the spec seed ------------------------------------------------
    rng = np.random.default_rng(sim.seed)
    n_force = n_steps // force_div + 2
    if rig_mode:
        noise_v = rng.standard_normal(n_steps + 1) * (sensing.noise_v_V * 1e-3)  # V -> kV
        noise_i = rng.standard_normal(n_steps + 1) * sensing.noise_i_uA
        noise_f = rng.standard_normal(n_force) * (rig.load_cell_noise_mN * 1e-3)  # mN -> N
    else:
        noise_v = np.zeros(1)
        noise_i = np.zeros(1)
        noise_f = np.zeros(1)

    # -- limits ------------------------------------------------------------------------------------
    V_h = min(sensing.probe_amplitude_V * 1e-3, 0.5 * v_max_kV) if rig_mode else 0.0
    u_lo, u_hi = V_h**2, (v_max_kV - V_h) ** 2

    # -- initial state: on the desired profile at f(0), relaxed, at the holding voltage -------------
    y0 = float(sim.y_init_mm) if sim.y_init_mm is not None else _initial_y(profile, f0, ylo, yhi)
    x3_0 = -_scalar(plant.a31, y0) * y0 / _scalar(plant.a33, y0)
    acc = plant.acc_mm_per_s2_per_N
    u0 = (acc * f0 - _scalar(plant.a21, y0) * y0 - _scalar(plant.a23, y0) * x3_0) / _scalar(plant.b21, y0)
    u0 = min(max(u0, u_lo), u_hi)
    if profile.n_i:
        xi0 = np.array([profile.y0_star_mm - f0 / profile.k_star_N_per_mm, 0.0])  # rest of (10)
        rest = float(K[1:3] @ xi0)
    else:
        xi0 = np.zeros(2)
        rest = 0.0
    rest += K[-2] * y0
    xs0 = -(u0 + rest) / K[0] if K[0] != 0.0 else 0.0  # so that -K x_m = u0
    Ce0 = _scalar(plant.Ce_nF, y0)
    Re0 = _scalar(plant.Re_kohm, y0)
    v0 = math.sqrt(u0)
    k_cell = rig.load_cell_stiffness_N_per_mm
    s0 = y0 - max(f0, 0.0) / k_cell
    x_init = np.array([y0, 0.0, x3_0, s0, 0.0, v0, Ce0 * v0, xs0, f0])
    ctl_init = np.array([xi0[0], xi0[1], f0, u0])

    # -- self-sensing -----------------------------------------------------------------------------
    bp = design_bandpass(sensing.bandpass_low_hz, sensing.bandpass_high_hz, fs)
    w_p = 2.0 * math.pi * sensing.probe_frequency_hz
    theta0 = np.array([Re0, 1.0 / Ce0])
    # RLS started at its stationary covariance for the probe alone, P ~ (1 - lambda) E[phi phi^T]^-1
    I_p = Ce0 * w_p * sensing.probe_amplitude_V * 1e-3  # probe current amplitude, uA
    phi_rms = np.array([RE_SCALE_KV_PER_UA_PER_KOHM * I_p * w_p, I_p]) / math.sqrt(2.0)
    n_mem = 1.0 / (1.0 - sensing.forgetting) if sensing.forgetting < 1.0 else 1000.0
    P0 = np.diag(1.0 / (phi_rms**2 * n_mem))
    zi_v = np.ascontiguousarray(bp.zi_unit * v0)
    zi_i = np.zeros_like(bp.zi_unit)

    Ad, Bd_f, Bd_y0 = _profile_zoh(profile, T * ctrl_div)

    par = np.zeros(kn.N_PAR)
    par[kn.P_ACC] = acc
    par[kn.P_VMAX] = v_max_kV
    par[kn.P_ULO] = u_lo
    par[kn.P_UHI] = u_hi
    par[kn.P_KAW] = rig.anti_windup_per_s
    par[kn.P_PROBE_A] = sensing.probe_amplitude_V * 1e-3
    par[kn.P_PROBE_W] = w_p
    par[kn.P_AMP_W] = 2.0 * math.pi * rig.amplifier_bandwidth_hz
    par[kn.P_AMP_ILIM] = rig.amplifier_current_limit_mA * 1e3  # mA -> uA
    par[kn.P_MA] = rig.actuator_mass_g * 1e-3
    par[kn.P_CA] = rig.actuator_damping_N_s_per_m * 1e-3  # N s/m -> N s/mm
    par[kn.P_FLIM] = rig.motor_force_limit_N
    par[kn.P_KCELL] = k_cell
    m_r_kg = rig.actuator_mass_g * plant.m_kg * 1e-3 / (rig.actuator_mass_g * 1e-3 + plant.m_kg)
    par[kn.P_CCELL] = 2.0 * LOAD_CELL_DAMPING_RATIO * math.sqrt(k_cell * 1e3 * m_r_kg) * 1e-3  # N s/mm
    par[kn.P_KP] = rig.force_kp
    par[kn.P_KI] = rig.force_ki_per_s
    par[kn.P_KD] = rig.force_kd_s
    par[kn.P_IBAND] = rig.force_integral_band_N if rig.force_integral_band_N is not None else math.inf
    par[kn.P_FORGET] = sensing.forgetting
    par[kn.P_YLP_A] = math.exp(-2.0 * math.pi * sensing.y_filter_hz * T)
    par[kn.P_VF_W] = 2.0 * math.pi * sensing.velocity_filter_hz
    par[kn.P_VF_A] = math.exp(-2.0 * math.pi * sensing.velocity_filter_hz * T)
    par[kn.P_YLO] = ylo
    par[kn.P_YHI] = yhi
    par[kn.P_Y0STAR] = profile.y0_star_mm
    w_o = 2.0 * math.pi * sensing.observer_hz
    par[kn.P_OBS] = 1.0 if sensing.velocity_estimator == "observer" else 0.0
    par[kn.P_OBS_L1] = 2.0 * OBSERVER_DAMPING * w_o  # error poles s^2 + 2 zeta w_o s + w_o^2
    par[kn.P_OBS_L2] = w_o**2

    t_wall = time.perf_counter()
    rec, n_rec, status, k_stop = kn.run_kernel(
        rig_mode, n_steps, T, n_sub, ctrl_div, force_div, dec,
        table.y0_mm, table.dy_mm, table.values, cal.Ce0_nF, cal.dCe_nF, cal.y_of_Ce_mm,
        K, profile.n_i, Ad, Bd_f, Bd_y0, par, f_ref, noise_v, noise_i, noise_f,
        bp.sos, zi_v, zi_i, x_init, theta0, P0, ctl_init, bool(true_feedback), int(sim.control_delay_samples))
    wall = time.perf_counter() - t_wall

    time_s = np.arange(n_rec) * (dec * T)
    if status != kn.STATUS_COMPLETED:
        time_s[-1] = k_stop * T
    signals = {name: np.ascontiguousarray(rec[:n_rec, j]) for j, name in enumerate(kn.KERNEL_COLUMNS)}
    signals = {name: signals[name] for name in SIGNALS}
    status_name = STATUS_NAMES[status]
    message = ""
    if status == kn.STATUS_DIVERGED:
        message = f"the state became non-finite at t = {k_stop * T:.4f} s"
    elif status == kn.STATUS_LEFT_DOMAIN:
        message = (f"y = {signals['y'][-1]:.3f} mm left the design domain [{y_min:g}, {y_max:g}] mm by more than "
                   f"{tol:.3g} mm at t = {k_stop * T:.4f} s")
    if message:
        logger.warning("%s run stopped: %s", mode, message)
    logger.info("%s run: %.3g s simulated in %.3g s wall (%.0fx real time), status %s", mode, k_stop * T, wall,
                k_stop * T / wall if wall > 0 else float("inf"), status_name)
    scheme = (f"acquisition/self-sensing {fs:g} Hz, control {fs / ctrl_div:g} Hz (ZOH, computation delay "
              f"{sim.control_delay_samples} control period(s)), force loop "
              f"{fs / force_div:g} Hz; mechanics by one classical RK4 step per acquisition sample "
              f"(h = {T * 1e6:.3g} us); probe, amplifier (exact first-order lag with current (slew) limit) and "
              f"RC circuit (33) (exact exponential solution) on {n_sub} substeps of {T / n_sub * 1e6:.3g} us; "
              f"plant functions tabulated on {table.values.shape[0]} points, linear interpolation")
    if not rig_mode:
        scheme = (f"control {fs / ctrl_div:g} Hz (ZOH, computation delay {sim.control_delay_samples} control "
                  f"period(s)), reference force ZOH at {fs:g} Hz; mechanics by "
                  f"one classical RK4 step per {fs:g} Hz sample (h = {T * 1e6:.3g} us); plant "
                  f"functions tabulated on {table.values.shape[0]} points, linear interpolation")
    return Trace(mode=mode, time_s=time_s, signals=signals, status=status_name, message=message,
                 rates_hz=dict(acquisition=fs, control=fs / ctrl_div, force_loop=fs / force_div, plant=fs,
                               electrical=fs * n_sub if rig_mode else 0.0),
                 decimate=dec, scheme=scheme, wall_s=wall)


STEP_DETECT_FRACTION = 0.05
"""A force step is a jump of f_ref between two stored samples larger than this fraction of the
reference's range (max - min); a 0.1 Hz sine never jumps that much in one sample."""

SETTLING_BAND_FRACTION = 0.05
"""Settling band: this fraction of the step's desired displacement change |delta f| / k*(y0*) ..."""

SETTLING_BAND_FLOOR_MM = 0.02
"""... but at least this (mm), so that small steps can settle at all: about the self-sensing error
the rig leaves in y (6-20 um RMS on the shipped specs) ..."""

SETTLING_NOISE_FACTOR = 2.0
"""... and at least this many times the displacement that the force-measurement noise alone
commands through the desired spring, sigma_f / k*(y0*) (rig mode: 0.3 mN / 0.013 N/mm = 23 um),
because the controller follows the measured force by design."""

SETTLING_SMOOTH_S = 0.05
"""|e_i_true| is averaged over this trailing window (s) before the band test: settling concerns the
envelope of the transient, while the rig's e_i carries force-loop and load-cell noise (10-20 um RMS,
a few Hz to 100 Hz).  50 ms is a quarter of the 0.2-0.3 s settling the paper reports."""


def compute_metrics(trace: Trace, profile: Profile, y_domain_mm: tuple[float, float], warmup_s: float,
                    force_noise_N: float = 0.0) -> Metrics:
    """Figures of merit of a run.

    Parameters
    ----------
    trace : Trace
    profile : Profile
        Only k*(y0*) is used, to turn force steps into desired displacement changes.
    y_domain_mm : (y_min, y_max)
    warmup_s : float
        Samples before this time are ignored (except for the peak voltage, taken over the whole run).
    force_noise_N : float
        RMS noise of the force the controller measures (the load cell in rig mode, 0 in ideal mode);
        it sets a floor of the settling band (``SETTLING_NOISE_FACTOR``).

    Returns
    -------
    Metrics

    Notes
    -----
    The interaction error is ``e_i_true``: the true displacement against the desired profile (8)
    evaluated with the force actually on the DEA.  Settling after each step of f_ref (see
    ``STEP_DETECT_FRACTION``): the time from the step until |e_i_true| (trailing mean over
    ``SETTLING_SMOOTH_S``) enters the band and stays in it until the next step; nan if it never
    does.  Steps before the warm-up are ignored.  ``settling_band_mm`` reports the widest band used.
    """
    t = trace.time_s
    sig = trace.signals
    keep = t >= warmup_s
    if not np.any(keep):
        keep = np.ones_like(t, dtype=bool)
    e = sig["e_i_true"]
    y = sig["y"]
    rms = float(np.sqrt(np.mean(e[keep] ** 2)))
    peak = float(np.max(np.abs(e[keep])))
    sensing = float(np.sqrt(np.mean((sig["y_hat"][keep] - y[keep]) ** 2)))
    stroke = float(np.ptp(y[keep]))
    sat = float(np.mean(sig["saturated"][keep]))
    peak_v = float(max(np.max(sig["v_cmd"]), np.max(sig["v_in"])))
    in_domain = bool(np.all((y[keep] >= y_domain_mm[0]) & (y[keep] <= y_domain_mm[1])))

    f = sig["f_ref"]
    settle: list[float] = []
    band = SETTLING_BAND_FLOOR_MM
    if t.size > 2:
        dt = float(t[1] - t[0])
        jumps = np.abs(np.diff(f))
        span = float(np.ptp(f))
        steps = np.nonzero(jumps > STEP_DETECT_FRACTION * span)[0] + 1 if span > 0 else np.array([], int)
        steps = steps[t[steps] >= warmup_s]
        n_avg = max(1, int(round(SETTLING_SMOOTH_S / dt)))
        c = np.concatenate([[0.0], np.cumsum(np.abs(e))])
        idx = np.arange(t.size)
        lo = np.maximum(idx + 1 - n_avg, 0)
        e_s = (c[idx + 1] - c[lo]) / (idx + 1 - lo)  # trailing (causal) mean, never sees the next step
        k0 = profile.k_star(np.array([profile.y0_star_mm]))[0]
        bands = []
        for n, i0 in enumerate(steps):
            i1 = steps[n + 1] if n + 1 < steps.size else t.size
            b = max(SETTLING_BAND_FRACTION * abs(f[i0] - f[i0 - 1]) / k0, SETTLING_BAND_FLOOR_MM,
                    SETTLING_NOISE_FACTOR * force_noise_N / k0)
            bands.append(b)
            outside = np.nonzero(e_s[i0:i1] > b)[0]
            if outside.size == 0:
                settle.append(0.0)
            elif outside[-1] == i1 - i0 - 1:
                settle.append(float("nan"))
            else:
                settle.append(float(t[i0 + outside[-1] + 1] - t[i0]))
        if bands:
            band = float(max(bands))
    return Metrics(rms_e_i_mm=rms, peak_e_i_mm=peak, settling_times_s=tuple(settle), settling_band_mm=band,
                   sensing_rms_mm=sensing, stroke_mm=stroke, saturation_share=sat, peak_v_kV=peak_v,
                   in_domain=in_domain, warmup_s=float(warmup_s))
