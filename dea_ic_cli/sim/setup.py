"""Everything one emulated run needs, built in one place from the spec sections, the plant, the
profile and the gain K: :class:`RunSetup` and :func:`build_setup`.

This is the only module that turns spec quantities into the kernel's parameter records
(:mod:`dea_ic_cli.sim.records`): unit conversions, derived gains and the initial state live here.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import linalg, optimize

from ..errors import SpecError
from ..model.build import probe_headroom
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..sensing.selfsensing import (
    RE_SCALE_KV_PER_UA_PER_KOHM,
    EstimatorState,
    calibration_inverse,
    design_bandpass,
    estimator_initial,
    estimator_params,
    interp_uniform,
)
from ..spec import ForceSpec, RigSpec, SensingSpec, SimulationSpec
from .forces import ForceReference
from .metrics import STEP_DETECT_FRACTION, MetricsSetup
from .records import (
    MAX_CONTROL_DELAY,
    STATUS_COMPLETED,
    ControllerOutput,
    ControllerParams,
    ControllerState,
    ElectricalParams,
    ElectricalState,
    ForceLoopParams,
    ForceLoopState,
    KernelParams,
    KernelState,
    MechanicsParams,
    MechanicsState,
    ProfileState,
    SensingParams,
    SensingState,
    TableParams,
)
from .tables import COLUMNS, Y_TABLE_MAX_MM, Y_TABLE_MIN_MM, tabulate

logger = logging.getLogger(__name__)

MODES = ("ideal", "rig")

DOMAIN_TOLERANCE_FRACTION = 0.10
"""A run stops with status 'left_domain' when y leaves the design domain by more than this
fraction of the domain width (0.4 mm for [0.5, 4.5] mm): beyond it the design guarantees nothing,
and the table of plant functions and the calibration inverse end shortly after."""

LOAD_CELL_DAMPING_RATIO = 0.1
"""Damping ratio of the contact mode (load cell between the actuator and the DEA masses): a
structural loss of the cell and its mounting, assumed.  Without any, the ~500 Hz contact mode is
undamped, rings at every force change, and the 2 kHz force loop cannot damp it."""

OBSERVER_DAMPING = 0.7
"""Damping ratio of the observer's error dynamics (before the plant's own local stiffness)."""

SPAN_PASS_SAMPLES = 1 << 16
"""Samples per piece when the reference force is scanned once before the run (range and finiteness)."""


@dataclass(frozen=True)
class NoiseSetup:
    """Measurement noise of a rig run (all zero in ideal mode, where nothing is drawn).

    Randomness: ``np.random.SeedSequence(seed).spawn(3)`` gives three independent streams, drawn in
    sample order: the voltage noise and the current noise (one value per acquisition sample) and
    the load-cell noise (one per force-loop sample).  Each stream is a fixed sequence indexed by its
    sample number, so the noise of a sample depends neither on the chunk size nor on the run's
    duration (a longer run extends a shorter one with the same seed).
    """

    seed: int
    sigma_v_kV: float
    sigma_i_uA: float
    sigma_f_N: float


@dataclass(frozen=True)
class RunSetup:
    """One emulated run, ready to start (see :func:`build_setup`).

    Attributes
    ----------
    mode : {'ideal', 'rig'}
    params : KernelParams
        The stage parameter records the kernel reads.
    initial : KernelState
        State at sample 0.
    force : ForceReference
        f_ref(t), evaluated chunk by chunk.
    noise : NoiseSetup
    decimate : int
        Every ``decimate``-th acquisition sample is handed to the sink (plus the stop sample).
    metrics : MetricsSetup
        The settings of the full-rate metrics.
    y_domain_mm : (y_min, y_max)
        Design domain.
    domain_tolerance_mm : float
        The run stops when y leaves the domain by more than this (``params.y_stop_*_mm``).
    rates_hz : dict
        'acquisition', 'control', 'force_loop', 'plant' (integration), 'electrical' (0 in ideal mode).
    scheme : str
        One-line statement of the discretisation.
    """

    mode: str
    params: KernelParams
    initial: KernelState
    force: ForceReference
    noise: NoiseSetup
    decimate: int
    metrics: MetricsSetup
    y_domain_mm: tuple[float, float]
    domain_tolerance_mm: float
    rates_hz: dict
    scheme: str

    @property
    def n_steps(self) -> int:
        """Acquisition periods; the run has samples k = 0 .. n_steps."""
        return self.params.n_steps

    @property
    def sample_period_s(self) -> float:
        return self.params.acquisition_period_s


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


def profile_zoh(profile: Profile, Tc_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation (A_i,d, B_fi,d, B_y0i,d) of the msd profile (10) at the period Tc_s:
    expm of [[A_i, B_fi, B_y0i], [0, 0, 0]] Tc_s.  Zeros for static profiles."""
    if profile.n_i == 0:
        return np.zeros((2, 2)), np.zeros(2), np.zeros(2)
    m = profile.matrices(np.array([profile.y0_star_mm]))
    M = np.zeros((4, 4))
    M[:2, :2] = m["A_i"][0]
    M[:2, 2] = m["B_fi"][0]
    M[:2, 3] = m["B_y0i"][0]
    E = linalg.expm(M * Tc_s)
    return np.ascontiguousarray(E[:2, :2]), np.ascontiguousarray(E[:2, 2]), np.ascontiguousarray(E[:2, 3])


def actuation_limits(v_max_kV: float, probe_amplitude_V: float, rig_mode: bool) -> tuple[float, float]:
    """[u_min, u_max] (kV^2) the controller clamps u to: [0, v_max^2] in ideal mode; in rig mode
    [V_p^2, (v_max - V_p)^2], the actuation voltage keeping the probe amplitude V_p (at most
    v_max / 2) from both limits so that the probe is never clipped."""
    V_h = probe_headroom(probe_amplitude_V, v_max_kV) if rig_mode else 0.0
    return V_h**2, (v_max_kV - V_h) ** 2


def _force_range(force: ForceReference, n_steps: int, T_s: float) -> tuple[float, float, float]:
    """(f(0), min, max) of the reference over the run's samples, scanned in pieces; raises
    SpecError if it is not finite anywhere."""
    f_min, f_max, f0 = math.inf, -math.inf, math.nan
    for k0 in range(0, n_steps + 1, SPAN_PASS_SAMPLES):
        f = force(np.arange(k0, min(k0 + SPAN_PASS_SAMPLES, n_steps + 1)) * T_s)
        if not np.all(np.isfinite(f)):
            raise SpecError("force: the reference force is not finite")
        if k0 == 0:
            f0 = float(f[0])
        f_min, f_max = min(f_min, float(f.min())), max(f_max, float(f.max()))
    return f0, f_min, f_max


def build_setup(plant: Plant, profile: Profile, shaping: ShapingFilter, K, v_max_kV: float, force: ForceSpec,
                sim: SimulationSpec, sensing: SensingSpec, rig: RigSpec, mode: str,
                y_domain_mm: tuple[float, float], base_dir: Path | None = None,
                true_feedback: bool = False, model: Plant | None = None) -> RunSetup:
    """Build the :class:`RunSetup` of one run.

    Parameters
    ----------
    plant : Plant
        The truth: the plant the emulation integrates (mechanics (3)-(7), electrical Ce(y) and
        Re(y) of the RC circuit (33)), and the mass the load cell and the force loop act on.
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
    true_feedback : bool
        Rig mode: the controller reads the true y, dy/dt (to measure the force loop alone).
    model : Plant, optional
        What the controller side believes (default: ``plant``): the calibration curve Ce(y) whose
        inverse maps the estimated Ce to y_raw, and the observer's model (3).  A model other than
        the truth makes the run an honest robustness test: the self-sensing then carries the
        calibration bias Ce_model^-1(Ce_truth(y)) - y and the observer the model error.

    Notes
    -----
    Limits: in ideal mode [u_min, u_max] = [0, v_max^2]; in rig mode the actuation voltage keeps a
    headroom of the probe amplitude V_p from both limits, [V_p^2, (v_max - V_p)^2], so that the
    probe is never clipped; the amplifier input v + probe is clamped to [0, v_max] in any case.

    Initial state: y on the desired static curve at f(0) (or ``simulation.y_init_mm``), x3 relaxed,
    at rest, the holding u (clamped) in the delay line and x_s chosen so that -K x_m = u; in rig
    mode the amplifier at sqrt(u), the charge Ce v, the actuator tip where the load cell carries
    f(0), the RLS at [Re, 1/Ce] of the initial y with the stationary covariance of the probe alone;
    the sensing and observer states at the displacement the model believes, Ce_model^-1(Ce_truth(y0))
    (y0 itself when the model is the truth), with the model's relaxed x3.
    """
    if mode not in MODES:
        raise SpecError(f"simulation.modes: {mode!r} is not one of {', '.join(MODES)}")
    K = np.ascontiguousarray(np.asarray(K, dtype=float).ravel())
    n_m = 3 + profile.n_i
    if K.shape != (n_m,):
        raise ValueError(f"K has {K.size} entries; this profile needs n_m = {n_m} (x_s, x_i..., y, dy/dt)")
    if not np.all(np.isfinite(K)):
        raise ValueError("K is not finite")
    n_delay = int(sim.control_delay_samples)
    if not 0 <= n_delay <= MAX_CONTROL_DELAY:
        raise SpecError(f"simulation.control_delay_samples: {n_delay} is not in 0 .. {MAX_CONTROL_DELAY}")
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
    Tc = T * ctrl_div

    model = plant if model is None else model
    y_tab_max = max(Y_TABLE_MAX_MM, y_max + 2.0 * tol + 0.5)
    table = tabulate(plant, profile, Y_TABLE_MIN_MM, y_tab_max)  # the truth
    tab = TableParams(table.y0_mm, table.dy_mm, table.values)
    table_m = table if model is plant else tabulate(model, profile, Y_TABLE_MIN_MM, y_tab_max)
    tab_m = TableParams(table_m.y0_mm, table_m.dy_mm, table_m.values)  # the observer's model
    ylo = max(y_min - tol, table.y0_mm + table.dy_mm)
    yhi = y_max + tol
    y_tab = table_m.y_mm
    in_cal = (y_tab >= ylo - 0.2) & (y_tab <= yhi + 0.2)
    try:  # the calibration curve is the model's: the rig's calibration was measured on the nominal actuator
        cal = calibration_inverse(y_tab[in_cal], table_m.values[in_cal, COLUMNS.index("Ce_nF")])
    except ValueError as exc:
        raise SpecError(f"plant: {exc} (checked on {ylo - 0.2:.3g} .. {yhi + 0.2:.3g} mm)") from None

    f_ref = ForceReference(force, base_dir)
    f0, f_lo, f_hi = _force_range(f_ref, n_steps, T)

    # -- limits ------------------------------------------------------------------------------------
    u_lo, u_hi = actuation_limits(v_max_kV, sensing.probe_amplitude_V, rig_mode)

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
    Ce0 = _scalar(plant.Ce_nF, y0)
    Re0 = _scalar(plant.Re_kohm, y0)
    if model is plant or not rig_mode:
        y_seen0, x3_seen0 = y0, x3_0
    else:  # where the calibrated self-sensing and the observer start: the model's reading of Ce0
        y_seen0 = float(interp_uniform(cal.Ce0_nF, cal.dCe_nF, np.ascontiguousarray(cal.y_of_Ce_mm), Ce0))
        x3_seen0 = -_scalar(model.a31, y_seen0) * y_seen0 / _scalar(model.a33, y_seen0)
    rest += K[-2] * y_seen0
    xs0 = -(u0 + rest) / K[0] if K[0] != 0.0 else 0.0  # so that -K x_m = u0
    v0 = math.sqrt(u0)
    k_cell = rig.load_cell_stiffness_N_per_mm
    s0 = y0 - max(f0, 0.0) / k_cell

    # -- interaction controller ----------------------------------------------------------------------
    Ad, Bd_f, Bd_y0 = profile_zoh(profile, Tc)
    controller = ControllerParams(
        K=K, n_i=int(profile.n_i), control_period_s=Tc, u_min_kV2=float(u_lo), u_max_kV2=float(u_hi),
        anti_windup_per_s=float(rig.anti_windup_per_s), y0_star_mm=float(profile.y0_star_mm),
        inv_k_star_y0_mm=tab.y0_mm, inv_k_star_dy_mm=tab.dy_mm,
        inv_k_star_mm_per_N=np.ascontiguousarray(table.values[:, COLUMNS.index("inv_k_star")]),
        A_i_d=Ad, B_fi_d=Bd_f, B_y0i_d=Bd_y0, delay_samples=n_delay)
    ctrl0 = ControllerState(float(xs0), float(xi0[0]), float(xi0[1]), (float(u0),) * MAX_CONTROL_DELAY)

    # -- force loop, mechanics ------------------------------------------------------------------------
    force_loop = ForceLoopParams(
        kp=float(rig.force_kp), ki_per_s=float(rig.force_ki_per_s), kd_s=float(rig.force_kd_s),
        period_s=T * force_div, force_limit_N=float(rig.motor_force_limit_N),
        integral_band_N=float(rig.force_integral_band_N) if rig.force_integral_band_N is not None else math.inf)
    m_a_kg = rig.actuator_mass_g * 1e-3
    m_r_kg = rig.actuator_mass_g * plant.m_kg * 1e-3 / (m_a_kg + plant.m_kg)  # reduced mass of the contact mode
    mechanics = MechanicsParams(
        acc_mm_per_s2_per_N=float(acc), actuator_mass_kg=float(m_a_kg),
        actuator_damping_N_s_per_mm=rig.actuator_damping_N_s_per_m * 1e-3,  # N s/m -> N s/mm
        load_cell_N_per_mm=float(k_cell),
        load_cell_damping_N_s_per_mm=2.0 * LOAD_CELL_DAMPING_RATIO * math.sqrt(k_cell * 1e3 * m_r_kg) * 1e-3,
        step_s=T)

    # -- electrical side -------------------------------------------------------------------------------
    w_p = 2.0 * math.pi * sensing.probe_frequency_hz
    electrical = ElectricalParams(
        v_max_kV=float(v_max_kV), probe_amplitude_kV=sensing.probe_amplitude_V * 1e-3, probe_rad_per_s=w_p,
        amplifier_decay=math.exp(-(2.0 * math.pi * rig.amplifier_bandwidth_hz) * (T / n_sub)),
        current_limit_uA=rig.amplifier_current_limit_mA * 1e3,  # mA -> uA
        substeps=n_sub, substep_s=T / n_sub, acquisition_period_s=T,
        probe_cos=np.cos(w_p * (np.arange(1, n_sub + 1) * (T / n_sub))),
        probe_sin=np.sin(w_p * (np.arange(1, n_sub + 1) * (T / n_sub))))

    # -- self-sensing -----------------------------------------------------------------------------------
    bp = design_bandpass(sensing.bandpass_low_hz, sensing.bandpass_high_hz, fs)
    # RLS started at its stationary covariance for the probe alone, P ~ (1 - lambda) E[phi phi^T]^-1
    I_p = Ce0 * w_p * sensing.probe_amplitude_V * 1e-3  # probe current amplitude, uA
    phi_rms = np.array([RE_SCALE_KV_PER_UA_PER_KOHM * I_p * w_p, I_p]) / math.sqrt(2.0)
    n_mem = 1.0 / (1.0 - sensing.forgetting) if sensing.forgetting < 1.0 else 1000.0
    P0 = np.diag(1.0 / (phi_rms**2 * n_mem))
    est0: EstimatorState = estimator_initial(bp, v0, 0.0, (Re0, 1.0 / Ce0), P0)
    w_o = 2.0 * math.pi * sensing.observer_hz
    sensing_p = SensingParams(
        estimator=estimator_params(bp, fs, sensing.forgetting),
        cal_Ce0_nF=cal.Ce0_nF, cal_dCe_nF=cal.dCe_nF, cal_y_mm=np.ascontiguousarray(cal.y_of_Ce_mm),
        use_observer=sensing.velocity_estimator == "observer",
        observer_l1_per_s=2.0 * OBSERVER_DAMPING * w_o, observer_l2_per_s2=w_o**2,  # s^2 + 2 zeta w_o s + w_o^2
        acc_mm_per_s2_per_N=float(model.acc_mm_per_s2_per_N), model=tab_m,
        y_lowpass_decay=math.exp(-2.0 * math.pi * sensing.y_filter_hz * T),
        velocity_filter_rad_per_s=2.0 * math.pi * sensing.velocity_filter_hz,
        velocity_filter_decay=math.exp(-2.0 * math.pi * sensing.velocity_filter_hz * T))
    Ce_hat0 = float(interp_uniform(tab.y0_mm, tab.dy_mm, np.ascontiguousarray(table.values[:, COLUMNS.index("Ce_nF")]),
                                   y0))
    sense0 = SensingState(est0, Ce_hat0, y_seen0, 0.0, y_seen0, y_seen0, y_seen0, 0.0, float(x3_seen0))

    params = KernelParams(
        rig=rig_mode, true_feedback=bool(true_feedback), n_steps=n_steps, acquisition_period_s=T,
        control_divider=ctrl_div, force_divider=force_div, y_stop_min_mm=float(ylo), y_stop_max_mm=float(yhi),
        controller=controller, force_loop=force_loop, electrical=electrical, sensing=sensing_p,
        mechanics=mechanics, plant=tab)
    initial = KernelState(
        k=0, status=STATUS_COMPLETED, f_meas_N=float(f0),
        mechanics=MechanicsState(y0, 0.0, float(x3_0), float(s0), 0.0),
        electrical=ElectricalState(v0, Ce0 * v0, 0.0),
        sensing=sense0,
        force_loop=ForceLoopState(0.0, 0.0, float(f0)),
        controller=ctrl0,
        command=ControllerOutput(float(u0), 0.0, 0.0, 0.0, 0.0, y0),
        reference=ProfileState(float(xi0[0]), float(xi0[1])))

    if rig_mode:
        noise = NoiseSetup(int(sim.seed), sensing.noise_v_V * 1e-3, float(sensing.noise_i_uA),  # V -> kV
                           rig.load_cell_noise_mN * 1e-3)  # mN -> N
    else:
        noise = NoiseSetup(int(sim.seed), 0.0, 0.0, 0.0)
    k0 = float(profile.k_star(np.array([profile.y0_star_mm]))[0])
    metrics = MetricsSetup(warmup_s=float(sim.warmup_s), y_domain_mm=(y_min, y_max), k_star_N_per_mm=k0,
                           force_noise_N=noise.sigma_f_N, step_threshold_N=STEP_DETECT_FRACTION * (f_hi - f_lo),
                           sample_period_s=T)

    rates = dict(acquisition=fs, control=fs / ctrl_div, force_loop=fs / force_div, plant=fs,
                 electrical=fs * n_sub if rig_mode else 0.0)
    if rig_mode:
        scheme = (f"acquisition/self-sensing {fs:g} Hz, control {fs / ctrl_div:g} Hz (ZOH, computation delay "
                  f"{n_delay} control period(s)), force loop "
                  f"{fs / force_div:g} Hz; mechanics by one classical RK4 step per acquisition sample "
                  f"(h = {T * 1e6:.3g} us); probe, amplifier (exact first-order lag with current (slew) limit) and "
                  f"RC circuit (33) (exact exponential solution) on {n_sub} substeps of {T / n_sub * 1e6:.3g} us; "
                  f"plant functions tabulated on {table.values.shape[0]} points, linear interpolation")
    else:
        scheme = (f"control {fs / ctrl_div:g} Hz (ZOH, computation delay {n_delay} control "
                  f"period(s)), reference force ZOH at {fs:g} Hz; mechanics by "
                  f"one classical RK4 step per {fs:g} Hz sample (h = {T * 1e6:.3g} us); plant "
                  f"functions tabulated on {table.values.shape[0]} points, linear interpolation")
    return RunSetup(mode=mode, params=params, initial=initial, force=f_ref, noise=noise, decimate=dec,
                    metrics=metrics, y_domain_mm=(y_min, y_max), domain_tolerance_mm=tol, rates_hz=rates,
                    scheme=scheme)
