"""Named, unit-carrying records of the simulation kernel: stage parameters and loop state.

Every stage of :mod:`dea_ic_cli.sim.stages` takes a parameter record and a state record and returns
a new state record.  The records are ``typing.NamedTuple`` classes: numba compiles them as immutable
value types (a struct passed by value, no allocation, fields kept in registers), and they box back
into these Python classes when a kernel call returns, so the state of a run can be carried from one
chunk of samples to the next and inspected from Python.  Field names carry their units (kV^2 is
written ``kV2``); arrays state their shape.  The only place that fills the parameter records from a
spec is :func:`dea_ic_cli.sim.setup.build_setup`.

Conventions: SI-like units of the rest of the code -- mm, s, N, kV, uA, nF, kOhm; charge in
nF kV = uC; resistance inside the electrical stage in kV/uA (1 kOhm = 1e-6 kV/uA).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..sensing.selfsensing import EstimatorParams, EstimatorState
from .trace import RunStatus

MAX_CONTROL_DELAY = 8
"""Length of the controller's delay line: the largest ``simulation.control_delay_samples`` the
spec accepts.  The line always has this many slots; only the first ``delay_samples`` are used."""

STATUS_COMPLETED, STATUS_DIVERGED, STATUS_LEFT_DOMAIN = 0, 1, 2
"""Kernel status codes (``KernelState.status``); names in :data:`STATUS_NAMES`."""

STATUS_NAMES = {STATUS_COMPLETED: RunStatus.COMPLETED, STATUS_DIVERGED: RunStatus.DIVERGED,
                STATUS_LEFT_DOMAIN: RunStatus.LEFT_DOMAIN}


# -- functions of y on a grid ------------------------------------------------------------------------
class TableParams(NamedTuple):
    """Plant and profile functions of y sampled at ``y0_mm + k dy_mm``, linearly interpolated.

    ``values`` has shape (n, 9), columns :data:`dea_ic_cli.sim.tables.COLUMNS` (axis 0 = grid point):
    g = a21 y (mm/s^2), a22 (1/s), a23 (mm/s^2), h = a31 y (1/s), a33 (1/s), b21 (mm/(s^2 kV^2)),
    Ce (nF), Re (kOhm), 1/k* (mm/N).
    """

    y0_mm: float
    dy_mm: float
    values: np.ndarray


# -- interaction controller (11), (12), (18) ---------------------------------------------------------
class ControllerParams(NamedTuple):
    """The interaction controller as it runs at the control rate (what an export reproduces).

    Attributes
    ----------
    K : (n_m,)
        Gain of (18) on x_m = [x_s, x_i..., y, dy/dt]; kV^2/(mm s), [kV^2/mm, kV^2 s/mm,] kV^2/mm,
        kV^2 s/mm.
    n_i : int
        Profile states: 0 (static profile (9)) or 2 (mass-spring-damper (10)).
    control_period_s : float
        T_c; the shaping state (12) is integrated by forward Euler over it.
    u_min_kV2, u_max_kV2 : float
        Clamp of u = v^2.
    anti_windup_per_s : float
        Back-calculation gain k_aw.
    y0_star_mm : float
        y0* of (8).
    inv_k_star_y0_mm, inv_k_star_dy_mm, inv_k_star_mm_per_N : float, float, (n,)
        1/k*(y) of the static profile (9) on the grid y0 + k dy (linear interpolation, clamped at
        the ends); unused by the msd profile.
    A_i_d, B_fi_d, B_y0i_d : (2, 2), (2,), (2,)
        Exact ZOH discretisation of (10) at ``control_period_s`` (state [mm, mm/s]; B_fi_d in mm/N
        and mm/(s N), B_y0i_d dimensionless and 1/s); zeros for static profiles.
    delay_samples : int
        Computation delay: u computed at a control sample is applied ``delay_samples`` control
        periods later (0: at once); at most :data:`MAX_CONTROL_DELAY`.
    """

    K: np.ndarray
    n_i: int
    control_period_s: float
    u_min_kV2: float
    u_max_kV2: float
    anti_windup_per_s: float
    y0_star_mm: float
    inv_k_star_y0_mm: float
    inv_k_star_dy_mm: float
    inv_k_star_mm_per_N: np.ndarray
    A_i_d: np.ndarray
    B_fi_d: np.ndarray
    B_y0i_d: np.ndarray
    delay_samples: int


class ControllerState(NamedTuple):
    """State of the interaction controller between control samples.

    Attributes
    ----------
    x_s_mm_s : float
        Shaping-filter state (12) (integral of e_i, with anti-windup).
    x_i1_mm, x_i2_mm_per_s : float
        Profile states of (10) driven by the measured force (0 for static profiles).
    u_delay_kV2 : tuple of MAX_CONTROL_DELAY floats
        Computed, clamped u of the last control samples, newest first: slot m holds the u computed
        m + 1 control samples ago.  Filled with the holding u at the start.
    """

    x_s_mm_s: float
    x_i1_mm: float
    x_i2_mm_per_s: float
    u_delay_kV2: tuple[float, ...]


class ControllerOutput(NamedTuple):
    """What one controller step produces (held until the next control sample).

    Attributes
    ----------
    u_kV2 : float
        Applied u: the clamped u computed ``delay_samples`` control samples ago.
    v_kV : float
        Commanded voltage sqrt(u_kV2).
    u_raw_kV2 : float
        -K x_m of this sample before the clamp (18).
    saturated : float
        1.0 if this sample's u was clamped, else 0.0.
    e_i_mm : float
        Interaction error (11) of this sample.
    y_star_mm : float
        Desired displacement y* of (8) used in (11).
    """

    u_kV2: float
    v_kV: float
    u_raw_kV2: float
    saturated: float
    e_i_mm: float
    y_star_mm: float


class ProfileState(NamedTuple):
    """States of the msd profile (10) driven by the force actually on the DEA (for e_i_true)."""

    x_i1_mm: float
    x_i2_mm_per_s: float


# -- force loop of Linear Actuator 2 -----------------------------------------------------------------
class ForceLoopParams(NamedTuple):
    """PID on the load-cell force plus reference feed-forward, at the force-loop rate.

    ``integral_band_N``: the integrator runs only while |error| is below it (inf: always).
    """

    kp: float
    ki_per_s: float
    kd_s: float
    period_s: float
    force_limit_N: float
    integral_band_N: float


class ForceLoopState(NamedTuple):
    """Integrator, previous error and the motor force held until the next force-loop sample."""

    integral_N: float
    e_prev_N: float
    F_motor_N: float


# -- electrical side: probe, amplifier, RC circuit (33) ----------------------------------------------
class ElectricalParams(NamedTuple):
    """Probe, amplifier and RC circuit over the substeps of one acquisition period.

    Attributes
    ----------
    v_max_kV : float
        The amplifier input and output are clamped to [0, v_max].
    probe_amplitude_kV, probe_rad_per_s : float
        Probe sinusoid V_p sin(w_p t) added to the actuation voltage.
    amplifier_decay : float
        exp(-w_a h) of the amplifier's first-order lag of bandwidth w_a over one substep.
    current_limit_uA : float
        Amplifier current limit, applied as the slew limit I_lim / Ce.
    substeps : int
        Substeps per acquisition period.
    substep_s : float
        h = T / substeps.
    acquisition_period_s : float
        T.
    probe_cos, probe_sin : (substeps,)
        cos(w_p j h), sin(w_p j h) for j = 1 .. substeps: the probe's rotation from the start of a
        period to the end of substep j.
    """

    v_max_kV: float
    probe_amplitude_kV: float
    probe_rad_per_s: float
    amplifier_decay: float
    current_limit_uA: float
    substeps: int
    substep_s: float
    acquisition_period_s: float
    probe_cos: np.ndarray
    probe_sin: np.ndarray


class ElectricalState(NamedTuple):
    """Amplifier output voltage, DEA charge and the measured (period-mean) current."""

    v_amp_kV: float
    q_uC: float
    i_mean_uA: float


# -- self-sensing (Sec. III-F) -----------------------------------------------------------------------
class SensingParams(NamedTuple):
    """Estimator (band-pass + RLS on (34)), calibration inverse and the y / velocity estimator.

    Attributes
    ----------
    estimator : dea_ic_cli.sensing.selfsensing.EstimatorParams
        Band-pass section, acquisition period and RLS forgetting factor.
    cal_Ce0_nF, cal_dCe_nF, cal_y_mm : float, float, (n,)
        Calibration inverse y(Ce) on the grid Ce0 + k dCe; Ce_hat is clamped to its ends.
    use_observer : bool
        True: model-based observer; False: low-pass y and filtered derivative.
    observer_l1_per_s, observer_l2_per_s2 : float
        Observer gains on the y innovation.
    acc_mm_per_s2_per_N : float
        Force-to-acceleration factor of the observer's model (3).
    model : TableParams
        Plant functions of the observer's model (the design model; the truth mechanics have their own).
    y_lowpass_decay : float
        exp(-w_y T) of the y low-pass (derivative estimator).
    velocity_filter_rad_per_s, velocity_filter_decay : float
        w_v and exp(-w_v T) of the filtered derivative s w_v / (s + w_v).
    """

    estimator: EstimatorParams
    cal_Ce0_nF: float
    cal_dCe_nF: float
    cal_y_mm: np.ndarray
    use_observer: bool
    observer_l1_per_s: float
    observer_l2_per_s2: float
    acc_mm_per_s2_per_N: float
    model: TableParams
    y_lowpass_decay: float
    velocity_filter_rad_per_s: float
    velocity_filter_decay: float


class SensingState(NamedTuple):
    """Self-sensing state.

    Attributes
    ----------
    estimator : dea_ic_cli.sensing.selfsensing.EstimatorState
        Band-pass states, the band-passed samples the regression pairs, RLS estimate and covariance.
    Ce_hat_nF : float
        Last accepted capacitance estimate, clamped to the calibration range.
    y_hat_mm, x2_hat_mm_per_s : float
        Displacement and velocity handed to the controller.
    y_lp_mm, vf_z_mm : float
        Derivative estimator: low-pass output and the filtered derivative's state.
    obs_y_mm, obs_x2_mm_per_s, obs_x3 : float
        Observer states.
    """

    estimator: EstimatorState
    Ce_hat_nF: float
    y_hat_mm: float
    x2_hat_mm_per_s: float
    y_lp_mm: float
    vf_z_mm: float
    obs_y_mm: float
    obs_x2_mm_per_s: float
    obs_x3: float


# -- mechanics ---------------------------------------------------------------------------------------
class MechanicsParams(NamedTuple):
    """Truth mechanics: DEA (3) through its table, Linear Actuator 2 tip and the load cell.

    ``load_cell_*``: spring-damper while in contact (y > s), pushing only.
    """

    acc_mm_per_s2_per_N: float
    actuator_mass_kg: float
    actuator_damping_N_s_per_mm: float
    load_cell_N_per_mm: float
    load_cell_damping_N_s_per_mm: float
    step_s: float


class MechanicsState(NamedTuple):
    """DEA [y, dy/dt, x3] and actuator tip [s, ds/dt]."""

    y_mm: float
    x2_mm_per_s: float
    x3: float
    s_mm: float
    s_dot_mm_per_s: float


# -- the whole loop ----------------------------------------------------------------------------------
class KernelParams(NamedTuple):
    """Everything the scheduling loop reads (built once per run by ``build_setup``).

    Attributes
    ----------
    rig : bool
        Rig mode (sensing, amplifier, RC circuit, actuator, load cell) or ideal mode.
    true_feedback : bool
        Rig mode only: the controller reads the true y, dy/dt (force-loop measurements); never by
        ``simulate``.
    n_steps : int
        Acquisition periods of the run; samples k = 0 .. n_steps.
    acquisition_period_s : float
    control_divider, force_divider : int
        Control and force-loop periods in acquisition periods.
    y_stop_min_mm, y_stop_max_mm : float
        The run stops ('left_domain') when the true y leaves this interval.
    controller, force_loop, electrical, sensing, mechanics : the stage records
    plant : TableParams
        The truth plant functions (mechanics, electrical Ce(y), Re(y)); the profile's 1/k* column is
        used for e_i_true.
    """

    rig: bool
    true_feedback: bool
    n_steps: int
    acquisition_period_s: float
    control_divider: int
    force_divider: int
    y_stop_min_mm: float
    y_stop_max_mm: float
    controller: ControllerParams
    force_loop: ForceLoopParams
    electrical: ElectricalParams
    sensing: SensingParams
    mechanics: MechanicsParams
    plant: TableParams


class KernelState(NamedTuple):
    """The loop state at the start of acquisition sample ``k`` (carried between chunks).

    Attributes
    ----------
    k : int
        Next acquisition sample to process.
    status : int
        STATUS_*; a non-completed status means the sample ``k`` is recorded and the run ends.
    f_meas_N : float
        Force the controller reads (last load-cell sample; the reference in ideal mode).
    command : ControllerOutput
        Controller output held since the last control sample.
    """

    k: int
    status: int
    f_meas_N: float
    mechanics: MechanicsState
    electrical: ElectricalState
    sensing: SensingState
    force_loop: ForceLoopState
    controller: ControllerState
    command: ControllerOutput
    reference: ProfileState
