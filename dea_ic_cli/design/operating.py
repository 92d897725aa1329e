"""The operating point of the loop that runs: where the true actuator settles, and the u that holds it.

The frozen-point checks (continuous, sampled-data, self-sensed rig) ask whether the loop is
stable and small-gain *at* a displacement.  They do not ask *which* displacement the loop settles
to.  With a truth plant different from the design's model, the controller and the true actuator
disagree about that: the self-sensing reads the truth's capacitance through the model's
calibration curve, and the observer runs the model's mechanics.  The integral action of (12)
drives the *estimate* onto the desired static curve, y_hat = y*(f) (11), and the true actuator
settles wherever that estimate is produced -- possibly outside the design domain, or where the
holding u lies outside the range the amplifier can give.  This module computes that static
operating point from the same equations the emulation runs (:mod:`dea_ic_cli.sim.stages`), for the
force range of the experiment.

Static equilibrium at a constant force f (f_dea = f_meas = f_ref once the force loop's integral has
settled; noise averages out):

1. controller: e_i = 0 (11), so y_hat = y*(f), the desired static displacement (2), (9), (10)
   (:func:`~dea_ic_cli.model.statics.desired_displacement`);
2. truth: x2 = 0, x3 relaxed, so f_eq,truth(y, u) = f, i.e. u = (f - f_eq,truth(y, 0)) / beta_truth(y)
   (:meth:`~dea_ic_cli.model.plant.Plant.f_eq`, linear in u = v^2);
3. self-sensing: the RLS estimate settles on the truth's Ce(y); the model's calibration inverse maps
   it to y_raw = Ce_model^-1(Ce_truth(y)) (:func:`believed_displacement`);
4. estimator, the fixed point of the kernel's update (:func:`~dea_ic_cli.sim.stages.sensing_tick`):

   - observer (forward Euler at T on the *model* plant): y_o+ = y_o + T (v_o + l1 e) gives
     v_o = -l1 e with e = y_raw - y_o; x3_o+ = x3_o + T (h + a33 x3_o) relaxes x3_o; then
     v_o+ = v_o + T (g + a22 v_o + a23 x3_o + b21 u - acc f + l2 e) = v_o gives

         acc_m (f_eq,model(y_hat, u) - f) + (l2 - a22,model(y_hat) l1) (y_raw - y_hat) = 0;

     the observer's estimate y_hat sits off y_raw by however much the model's static force at
     y_hat misses f with the truth's holding u;
   - low-pass + filtered derivative: unit static gain, y_hat = y_raw.

Eliminating u with 2. leaves one scalar equation in the true y, solved on a scan of y (the root
nearest the desired y_hat; with the model as the truth it is y = y_hat exactly).  In the ideal mode
the controller reads the true y: y = y*(f) and u follows from 2.

Measured against the emulation's rig mode at constant forces (fig8a, nominal and four truths with
C10 and xi off by up to 5 %), the predicted true y agrees with the emulated mean to about 2 um while
the calibration and observer shift it by up to 0.26 mm (``tests/test_operating_point.py``).  The
static bias that :func:`~dea_ic_cli.sensing.linear.measure_sensing_noise` reports for its synthetic
record (about -20 um on fig8a) is not added: it does not appear in the emulation's steady state.

The certificate checks three things of it (:data:`OP_METRICS`): the true equilibrium lies in the
design domain, the holding u keeps its noise margin inside the actuation range, and the
interaction error the loop keeps at rest (:func:`static_error`, (11) at the true y) stays within
the emulation's narrowest settling band (:data:`STATIC_ERROR_MAX_MM`), or its steps never settle.

This is a *static* analysis: it says where the loop settles for a constant force, not that the
transient between forces stays inside the domain or the range (the frozen-point checks bound the
local dynamics, not the path).  It is a necessary condition, not a proof.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.statics import desired_displacement
from ..sim.metrics import SETTLING_BAND_FLOOR_MM
from .loop import LoopSettings

CAL_SCAN_POINTS = 4001
"""Resolution of the nominal calibration curve inverted to find the believed y_raw of a sampled plant."""

OP_FORCE_POINTS = 41
"""Forces at which the operating point is computed, evenly spread over the experiment's force range
(ends included); the operating point moves smoothly with f, so 40 intervals resolve it."""

OP_SCAN_STEP_MM = 0.002
"""Step of the scan of the true y that brackets the operating point (then refined by linear
interpolation of the residual: the error is far below a micrometre)."""

OP_SCAN_WIDEN_MM = 2.0
"""The scan of the true y covers the design domain widened by this on both sides (down to
``OP_SCAN_MIN_MM``): an operating point farther out is reported as 'none found' (infinite excess)."""

OP_SCAN_MIN_MM = 0.02
"""Smallest y scanned (the physical plant's secant forms are singular at y = 0)."""

OP_DOMAIN_TOL_MM = 1e-3
"""Limit of the domain excess: the computed equilibrium carries the error of the scan's linear
interpolation and of the calibration inverse (0.14 um measured where the nominal equilibrium is
known exactly), so an equilibrium on the domain's edge (the default profile and force put y* at
exactly 0.9 mm on fig8a's domain) counts as inside up to 1 um -- also the emulation's own agreement
with this prediction (about 2 um)."""

U_NOISE_SIGMAS = 3.0
"""Headroom the holding u must keep from each limit of the actuation range, in RMS of the u noise
the rig loop predicts at the operating point: three standard deviations, so that the noise alone
drives u into a limit less than 0.3 % of the time (the reasoning of ``NOISE_U_RMS_MAX_FRACTION``)."""

STATIC_ERROR_MAX_MM = SETTLING_BAND_FLOOR_MM
"""Default limit of the static interaction error (:func:`static_error`; ``design.static_error_max_mm``
overrides it):
the floor of the emulation's settling band.  The emulation calls a step settled when the trailing
mean of |e_i_true| enters a band that is never narrower than this floor; a loop resting farther
than that from the desired curve therefore never settles after a step whose band is the floor,
and settles after a larger step only because that step's band (5 % of its desired travel, or the
force-noise floor) happens to be wider.  Whether the operating point is accurate should not hang
on the size of the test signal's steps, so the limit is the floor every band shares."""


def static_error_limit(spec) -> float:
    """The limit of the static error for a spec (:class:`~dea_ic_cli.spec.Spec`): its
    ``design.static_error_max_mm``, else ``STATIC_ERROR_MAX_MM`` (the certificate's and the
    Monte-Carlo study's emulation verdict share it)."""
    lim = spec.design.static_error_max_mm
    return STATIC_ERROR_MAX_MM if lim is None else float(lim)


OP_METRICS = ("op_domain_mm", "op_u_headroom", "op_static_error_mm")
"""Operating-point quantities of the certificate, per plant: the largest excess of the true
equilibrium beyond the design domain (mm, <= ``OP_DOMAIN_TOL_MM`` required), the smallest headroom of the holding u
beyond its noise margin, as a fraction of the actuation range (>= 0 required), and the largest interaction error
|e_i| the rig loop keeps at rest (:func:`static_error`; mm, <= ``STATIC_ERROR_MAX_MM`` or the spec's
``design.static_error_max_mm``)."""


def believed_displacement(truth: Plant, model: Plant, y_mm: np.ndarray, span_mm: tuple[float, float]):
    """Where the nominal calibration puts a sampled plant: y_raw = Ce_model^-1(Ce_truth(y)) and the
    gain d y_raw / d y = Ce'_truth(y) / Ce'_model(y_raw) (clamped to ``span_mm``)."""
    ys = np.linspace(span_mm[0], span_mm[1], CAL_SCAN_POINTS)
    c_model = model.Ce_nF(ys)
    c_true = truth.Ce_nF(y_mm)
    y_raw = np.interp(c_true, c_model, ys)
    gain = truth.dCe_dy(y_mm) / model.dCe_dy(y_raw)
    return y_raw, gain


def _holding_u(plant: Plant, y_mm: np.ndarray, f_N: np.ndarray) -> np.ndarray:
    """u = v^2 that holds ``plant`` at y under f: f_eq(y, 0) + beta(y) u = f ((1), relaxed)."""
    return (f_N - plant.f_eq(y_mm, 0.0)) / plant.beta_N_per_kV2(y_mm)


@dataclass(frozen=True)
class OperatingPoints:
    """Static operating points over the force range (axis 0 = force).

    Attributes
    ----------
    f_N : (n_f,)
        Constant forces on the DEA.
    y_star_mm : (n_f,)
        Desired displacement y*(f), where the controller puts its estimate.
    y_rig_mm : (n_f,)
        True displacement the self-sensed rig loop settles to (NaN: none found in the scan).
    u_rig_kV2 : (n_f,)
        u that holds the truth there (NaN where y_rig is NaN).
    u_ideal_kV2 : (n_f,)
        u that holds the truth at y*(f) (ideal mode: the controller reads the true y).
    """

    f_N: np.ndarray
    y_star_mm: np.ndarray
    y_rig_mm: np.ndarray
    u_rig_kV2: np.ndarray
    u_ideal_kV2: np.ndarray


def force_points(f_range_N: tuple[float, float], n: int = OP_FORCE_POINTS) -> np.ndarray:
    """The forces at which the operating point is computed (``n`` evenly spaced, ends included)."""
    lo, hi = float(min(f_range_N)), float(max(f_range_N))
    return np.linspace(lo, hi, n) if hi > lo else np.array([lo])


def operating_points(truth: Plant, model: Plant, profile: Profile, settings: LoopSettings, f_N: np.ndarray,
                     y_domain_mm: tuple[float, float]) -> OperatingPoints:
    """The static operating points of the module notes at the forces ``f_N``.

    Parameters
    ----------
    truth : Plant
        The plant the loop acts on.
    model : Plant
        The plant of the calibration curve and the observer (the design's nominal plant).
    profile : Profile
    settings : LoopSettings
        Estimator kind and observer gains (as the emulation uses them).
    f_N : (n_f,)
    y_domain_mm : (y_min, y_max)
        Design domain (sets the scan: widened by ``OP_SCAN_WIDEN_MM``).
    """
    f = np.atleast_1d(np.asarray(f_N, dtype=float))
    lo = max(OP_SCAN_MIN_MM, y_domain_mm[0] - OP_SCAN_WIDEN_MM)
    hi = y_domain_mm[1] + OP_SCAN_WIDEN_MM
    y_star = desired_displacement(profile, f, (lo, hi))  # (2), (9), (10): e_i = 0 (11)
    y_hat = np.where(np.isfinite(y_star), y_star, y_domain_mm[0])
    u_ideal = np.where(np.isfinite(y_star), _holding_u(truth, y_hat, f), np.nan)

    ys = np.arange(lo, hi + 0.5 * OP_SCAN_STEP_MM, OP_SCAN_STEP_MM)
    y_raw, _ = believed_displacement(truth, model, ys, (lo, hi))
    u = _holding_u(truth, ys[None, :], f[:, None])  # (n_f, n_y)
    if settings.velocity_estimator == "observer":
        l1, l2 = settings.observer_gains
        acc = model.acc_mm_per_s2_per_N
        miss = model.f_eq(y_hat, 0.0)[:, None] + model.beta_N_per_kV2(y_hat)[:, None] * u - f[:, None]
        res = acc * miss + (l2 - model.a22(y_hat) * l1)[:, None] * (y_raw[None, :] - y_hat[:, None])
    else:  # low-pass and filtered derivative: unit static gain
        res = np.broadcast_to(y_raw[None, :] - y_hat[:, None], u.shape)
    y_rig = np.full(f.shape, np.nan)
    for j in range(f.size):
        if not np.isfinite(y_star[j]):
            continue
        r = res[j]
        k = np.flatnonzero((np.sign(r[:-1]) * np.sign(r[1:]) <= 0) & (r[:-1] != r[1:]))
        if k.size == 0:
            continue
        roots = ys[k] - r[k] * (ys[k + 1] - ys[k]) / (r[k + 1] - r[k])
        y_rig[j] = roots[np.argmin(np.abs(roots - y_hat[j]))]
    ok = np.isfinite(y_rig)
    u_rig = np.full(f.shape, np.nan)
    u_rig[ok] = _holding_u(truth, y_rig[ok], f[ok])
    return OperatingPoints(f, y_star, y_rig, u_rig, u_ideal)


def domain_excess(ops: OperatingPoints, y_domain_mm: tuple[float, float]) -> np.ndarray:
    """Per force, how far the true equilibria (rig and ideal) lie beyond the design domain, mm
    (negative: inside, by that much; +inf where no equilibrium was found)."""
    lo, hi = y_domain_mm

    def excess(y):
        return np.where(np.isfinite(y), np.maximum(lo - y, y - hi), np.inf)
    return np.maximum(excess(ops.y_rig_mm), excess(ops.y_star_mm))


def static_error(ops: OperatingPoints, profile: Profile) -> np.ndarray:
    """Per force, the interaction error the rig loop keeps at rest, |e_i| = |y - y0* + f / k*(y)| at
    the true equilibrium y = y_rig, mm (+inf where no equilibrium was found).

    Notes
    -----
    (9), (11): the emulation's true interaction error ``e_i_true`` is y - y*(y, f) with the desired
    displacement y* = y0* - f / k*(y) taken at the *true* y (for the mass-spring-damper (10), its
    state at rest, y0* - f / k*), and its settling band is applied to that.  For the linear and msd
    profiles this is exactly |y_rig - y*(f)|; for the softening and stiffening ones (9) it is
    |y_rig - y*(f)| times the slope 1 - f k*'(y) / k*(y)^2 of e_i in y (about 1.2 on fig9d's
    stiffening profile), so the check measures what the emulation measures.

    Only the rig mode is counted: in the ideal mode the controller reads the true y, so the
    integral action of (12) holds e_i itself at 0 (11) and the ideal mode's static error is 0 by
    construction (``y_star_mm`` is its equilibrium).  With the nominal plant as the truth the rig's
    is 0 as well, up to the scan's interpolation (below 1 nm on the shipped specs).
    """
    ok = np.isfinite(ops.y_rig_mm) & np.isfinite(ops.y_star_mm)
    y = np.where(ok, ops.y_rig_mm, profile.y0_star_mm)
    e_i = y - (profile.y0_star_mm - ops.f_N / profile.k_star(y))  # (9), (11) at the true y
    return np.where(ok, np.abs(e_i), np.inf)


def u_headroom(ops: OperatingPoints, u_noise_rms_kV2: np.ndarray, u_min_kV2: float, u_max_kV2: float,
               v_max_kV: float, u_range_kV2: float) -> np.ndarray:
    """Per force, the smallest headroom of the holding u from the limits, beyond ``U_NOISE_SIGMAS``
    RMS of its noise, as a fraction of the actuation range (negative: short of it; -inf where no
    equilibrium was found).

    The rig loop's u must stay in [u_min + 3 sigma, u_max - 3 sigma] (the rig's range keeps the
    probe's headroom); the ideal mode's in [0, v_max^2] (no measurement noise there).
    """
    m = U_NOISE_SIGMAS * np.asarray(u_noise_rms_kV2, dtype=float)
    rig = np.minimum(ops.u_rig_kV2 - u_min_kV2 - m, u_max_kV2 - m - ops.u_rig_kV2)
    ideal = np.minimum(ops.u_ideal_kV2, v_max_kV**2 - ops.u_ideal_kV2)
    h = np.minimum(np.where(np.isfinite(rig), rig, -np.inf), np.where(np.isfinite(ideal), ideal, -np.inf))
    return h / u_range_kV2


@dataclass(frozen=True)
class BoxEquilibria:
    """Where the sampled plants of a box settle over the force range (:func:`box_equilibria`).

    Attributes
    ----------
    y_lo_mm, y_hi_mm : float
        Lowest and highest true static equilibrium (rig and ideal mode) over every sampled plant
        and every force of :func:`force_points`.
    j_lo, j_hi : int
        The sample (index into the plants given) where each occurs.
    missing : int
        Plant-force pairs whose rig equilibrium the scan did not find (not counted in the span; the
        operating-point check of verification counts them as infinitely far).
    """

    y_lo_mm: float
    y_hi_mm: float
    j_lo: int
    j_hi: int
    missing: int


def box_equilibria(truths: list[Plant], model: Plant, profile: Profile, settings: LoopSettings,
                   f_range_N: tuple[float, float], y_around_mm: tuple[float, float]) -> BoxEquilibria:
    """The span of the static operating points (:func:`operating_points`) of every plant of
    ``truths`` over the force range: what an auto domain must hold besides y*(f).

    The operating point depends on the plants, the profile, the force and the estimator settings,
    not on the gain K (the integral action puts the estimate on y*(f) whatever K is), so it can be
    computed before any design.  The scan covers ``y_around_mm`` widened by ``OP_SCAN_WIDEN_MM``.
    """
    f = force_points(f_range_N)
    lo, hi, j_lo, j_hi, missing = np.inf, -np.inf, -1, -1, 0
    for j, truth in enumerate(truths):
        ops = operating_points(truth, model, profile, settings, f, y_around_mm)
        ys = np.concatenate([ops.y_rig_mm, ops.y_star_mm])
        missing += int(np.count_nonzero(~np.isfinite(ops.y_rig_mm) & np.isfinite(ops.y_star_mm)))
        ys = ys[np.isfinite(ys)]
        if ys.size and ys.min() < lo:
            lo, j_lo = float(ys.min()), j
        if ys.size and ys.max() > hi:
            hi, j_hi = float(ys.max()), j
    return BoxEquilibria(lo, hi, j_lo, j_hi, missing)
