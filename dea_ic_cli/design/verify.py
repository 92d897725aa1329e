"""Solver-independent verification of a design: the certificate of (24), (27), (32) and the
loop that runs (NumPy/SciPy only).

Given a :class:`Certificate` (P1, P2, Y, K, gamma, lambda, W, the normalisation and the grids),
:func:`verify_design` re-evaluates, without any solver:

Certificate of the continuous design (nominal plant)
    (24) on the design grid and on the dense grid (largest eigenvalue < 0), P1 > 0, P2 > 0,
    (27) (smallest eigenvalue > 0), ||K~ W|| < gamma (28), and **K = Y P1^-1 (32)**: the stored
    gain must be the one the decision variables certify (to ``K_CERTIFIED_REL_TOL``).
Continuous frozen closed loop (15) + (18) on the dense grid
    spectral abscissa < 0 and the H-infinity norm from f to z <= lambda (Hamiltonian iteration).
Sampled-data loop (:mod:`.loop`, ``sampled``)
    the loop at the control rate with the ZOH, the computation delay and the amplifier, true
    feedback, f held over each control period: its slowest mode must decay at least
    ``DECAY_MARGIN_FRACTION`` as fast as the continuous design's slowest mode, and its l2 gain
    from the (held) force to z must stay <= lambda.
Self-sensed rig loop (:mod:`.loop`, ``rig``)
    the loop of the emulation's rig mode (self-sensing chain and observer, actuator and load cell,
    force loop): the same decay margin; the RMS of u driven by the measured self-sensing and
    load-cell noise must stay below ``NOISE_U_RMS_MAX_FRACTION`` of the actuation range.
Operating point (:mod:`.operating`, when the experiment's force range is known)
    where the loop settles for each constant force of the experiment's range: the controller puts
    its estimate on the desired curve, the true actuator sits wherever that estimate is produced
    (calibration bias of the model's Ce(y) on the truth's, the observer's static offset).  That true
    equilibrium must lie in the design domain, the u holding it must keep ``U_NOISE_SIGMAS``
    noise RMS of headroom inside the actuation range, and its interaction error at rest (11) must
    stay within ``STATIC_ERROR_MAX_MM`` (or ``design.static_error_max_mm``), or the emulation's
    steps never settle.  Static: a necessary condition, not a proof that the
    transients stay inside.
Plant uncertainty (when the spec has an ``uncertainty`` section)
    the continuous, sampled-data, rig and operating-point checks with the same K for every plant of a sample of the
    parameter box (the nominal model in the calibration and the observer, the sampled plant as the
    truth); the worst case, where it occurs and which parameters drive it are reported.  Verified
    on samples, not proven for the box.

A design is reported as designed only if every check passes.

A design refined on the BMI (design/refine.py) carries a full Lyapunov matrix
P = [[P1, P12], [P12^T, P2]] instead of (22), with Y = K P1 still (23): its certificate is (19)
itself, checked in place of (24), (22) and (27), and gamma bounds ||K~ W|| directly (20).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from ..model.augmented import AugmentedPlant, build_augmented
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..model.uncertainty import PlantSample, box_from_spec, plant_at, sample_box, spearman
from ..spec import Spec
from .checks import Check, Kind, Relation, Scope
from .conditions import Normalisation, NormalisedPlant, bmi19, lmi24, lmi27, lmi_sampled
from .loop import RIG, SAMPLED, LoopSettings, build_loop, decay_rates, hinf_force_to_z, loop_noise, sampled_loop
from .norms import HINF_REL_TOL, hinf_norm, hinf_norm_batch  # noqa: F401  (hinf_norm re-exported)
from .operating import (
    OP_DOMAIN_TOL_MM,
    OP_METRICS,
    U_NOISE_SIGMAS,
    OperatingPoints,
    believed_displacement,
    domain_excess,
    force_points,
    operating_points,
    static_error,
    static_error_limit,
    u_headroom,
)

log = logging.getLogger(__name__)

K_CERTIFIED_REL_TOL = 1e-6
"""Relative 2-norm difference allowed between the stored K and K = Y P1^-1 (32) recomputed from
the stored P1 and Y.  Both are float64; recomputing costs rounding of order cond(P1) x 1e-16
(P1 is balanced close to the identity, cond(P1) < 1e4 on the shipped designs), so 1e-6 leaves six
orders of magnitude for rounding while any tampering above one part per million fails."""

DECAY_MARGIN_FRACTION = 0.5
"""The loop that runs must decay at least this fraction as fast as the continuous design's
slowest mode (limit = DECAY_MARGIN_FRACTION x its spectral abscissa): sampling, delay, sensing
and plant error may slow the slowest transient down to twice the designed time constant, no more.
Stated as a continuous-equivalent rate ln|z| / T because slow modes sit at |z| ~ 1 (-2 1/s at
5 kHz is |z| = 0.9996)."""

NOISE_U_RMS_MAX_FRACTION = 0.10
"""Largest RMS of u driven by the measurement noise, as a fraction of the rig's actuation range
of u: three standard deviations then span +-30 % of the range, so that the noise alone saturates u
less than 0.3 % of the time and the rest of the range is left to the commanded motion."""

SENSING_NOISE_POINTS = 9
"""Displacements at which the self-sensing noise is measured (spread over the dense grid and
interpolated linearly between them)."""

DESIGN_SEED_OFFSET = 1
"""The robust design's space-filling plant samples are drawn with ``uncertainty.seed`` + 1, so
that they differ from the verification's (the vertices are common to both)."""

UNCERTAIN_METRICS = ("spectral_abscissa", "hinf", "sampled_decay", "sampled_hinf", "rig_decay", "u_noise_fraction")
"""Per-plant-sample quantities of the uncertainty checks on the dense grid (order of the uncertain_* arrays);
the operating-point quantities follow them in :data:`~.operating.OP_METRICS` (order of the uncertain_op_* arrays)."""

UNCERTAIN_KINDS = {"spectral_abscissa": Kind.SPECTRAL_ABSCISSA, "hinf": Kind.HINF, "sampled_decay": Kind.SAMPLED_DECAY,
                   "sampled_hinf": Kind.SAMPLED_L2, "rig_decay": Kind.RIG_DECAY, "u_noise_fraction": Kind.RIG_NOISE}
"""The check kind of each of UNCERTAIN_METRICS."""

PLANT_METRICS = UNCERTAIN_METRICS + OP_METRICS
"""The values of :func:`plant_checks`, in the order of its checks."""


@dataclass(frozen=True)
class Certificate:
    """What a design claims, in the form a verifier needs (a stage object of the pipeline).

    Attributes
    ----------
    P1 : (n_m, n_m), P2 : (1, 1), Y : (n_m,)
        Decision variables of (22), (23) in solver coordinates (see ``normalisation``).
    K : (n_m,)
        The physical gain of u = -K x_m (18) that will run; the check (32) tests it is Y P1^-1.
    gamma : float
        Bound of (27)-(28) on ||K~ W||.
    lam : float
        lambda of (24).
    W : (n_m, n_m)
        Weight of (27), normalised coordinates.
    normalisation : Normalisation
        Coordinates of the decision variables (design.conditions).
    y_grid_mm : (N,)
        Design grid; ``y_dense_mm`` (M,) the verification grid.
    P12 : (n_m, 1) or None
        Off-diagonal block of the full P of (19) of a refined design (:func:`full_lyapunov`);
        None for the block-diagonal certificate (22).  With it, gamma bounds ||K~ W|| by (20).
    Pt, G21, G2 : arrays or None
        The sampled-data certificate (:func:`~.conditions.lmi_sampled`) of an implementation-aware
        design (formulation 'sampled'), with the same P1 and Y; None otherwise.
    design_samples : (S_d, P) or None
        Parameter values of the plants a robust design imposed (24) (and the sampled condition)
        for besides the nominal one, in the order of the spec's uncertainty box; None for a
        nominal design.
    """

    P1: np.ndarray
    P2: np.ndarray
    Y: np.ndarray
    K: np.ndarray
    gamma: float
    lam: float
    W: np.ndarray
    normalisation: Normalisation
    y_grid_mm: np.ndarray
    y_dense_mm: np.ndarray
    P12: np.ndarray | None = None
    Pt: np.ndarray | None = None
    G21: np.ndarray | None = None
    G2: np.ndarray | None = None
    design_samples: np.ndarray | None = None

    @property
    def sampled(self) -> bool:
        """The certificate includes the sampled-data condition."""
        return self.Pt is not None and self.G21 is not None and self.G2 is not None

    @property
    def refined(self) -> bool:
        """The certificate is (19) with a full P rather than (24) with (22)."""
        return self.P12 is not None

    def K_from_decision_variables(self) -> np.ndarray:
        """K = Y P1^-1 (32) mapped to physical units."""
        n = self.normalisation
        return n.gain_to_physical(n.gain_from_solver(np.linalg.solve(self.P1, self.Y)))


@dataclass(frozen=True)
class Verification:
    """All checks and the per-point curves behind them (axis 0 = dense grid point).

    The ``uncertain_*`` fields are None without an uncertainty section.
    """

    passed: bool = field(metadata=declared("-", "every check passed"))
    checks: tuple[Check, ...] = field(metadata=declared(
        "-", "one entry per check, in the order they were run", "(22), (24), (27), (28), (32)"))
    y_dense_mm: np.ndarray = field(metadata=declared(
        "mm", "dense verification grid (at least 10x the design grid)", shape="(M,)"))
    lmi24_max_eig_dense: np.ndarray = field(metadata=declared(
        "- (solver units)", "largest eigenvalue of (24) -- of (19) for a refined design -- on the dense grid "
        "(< 0 required), axis 0 = dense grid point", "(24), (19)", shape="(M,)"))
    lmi24_max_eig_grid: np.ndarray = field(metadata=declared(
        "- (solver units)", "largest eigenvalue of (24) -- of (19) for a refined design -- on the design grid, "
        "axis 0 = design grid point", "(24), (19)", shape="(N,)"))
    spectral_abscissa_dense: np.ndarray = field(metadata=declared(
        "1/s", "max Re eig of the frozen closed loop, axis 0 = dense grid point", "(15), (18)", shape="(M,)"))
    hinf_dense: np.ndarray = field(metadata=declared(
        "N/N", "frozen-point H-infinity norm f -> z (<= lambda), axis 0 = dense grid point", "(24)", shape="(M,)"))
    poles_dense: np.ndarray = field(repr=False, metadata=declared(
        "1/s (real part), rad/s (imaginary part)", "frozen closed-loop poles (complex), axis 0 = dense grid point",
        "(15), (18)", shape="(M, n_a)"))
    K_certified: np.ndarray | None = field(default=None, metadata=declared(
        "kV^2 per unit of each x_m entry", "K = Y P1^-1 recomputed from the stored decision variables", "(32)", shape="(n_m,)"))
    decay_limit_per_s: float = field(default=float("nan"), metadata=declared(
        "1/s", "decay-rate limit of the sampled-data and rig loops: DECAY_MARGIN_FRACTION x the slowest continuous decay"))
    sampled_decay_dense: np.ndarray | None = field(default=None, metadata=declared(
        "1/s", "sampled-data loop: slowest decay rate ln|z|/T, axis 0 = dense grid point", shape="(M,)"))
    sampled_hinf_dense: np.ndarray | None = field(default=None, metadata=declared(
        "N/N", "sampled-data loop: l2 gain from the held force to z, axis 0 = dense grid point", shape="(M,)"))
    rig_decay_dense: np.ndarray | None = field(default=None, metadata=declared(
        "1/s", "self-sensed rig loop: slowest decay rate ln|z|/T, axis 0 = dense grid point", shape="(M,)"))
    rig_true_feedback_decay_dense: np.ndarray | None = field(default=None, metadata=declared(
        "1/s", "the rig loop fed the true y (diagnosis of the sensing's share), axis 0 = dense grid point", shape="(M,)"))
    u_noise_rms_dense: np.ndarray | None = field(default=None, metadata=declared(
        "kV^2", "rig loop: RMS of u driven by self-sensing and load-cell noise, axis 0 = dense grid point", shape="(M,)"))
    sensing_error_rms_dense: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "rig loop: predicted RMS of y_hat - y from the noise, axis 0 = dense grid point", shape="(M,)"))
    sensing_noise_rms_dense: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "measured RMS of y_raw for a static actuator (compiled sensing chain), axis 0 = dense grid point", shape="(M,)"))
    u_range_kV2: float = field(default=float("nan"), metadata=declared("kV^2", "width of the rig's actuation range of u"))
    uncertain_parameter_names: tuple[str, ...] | None = field(default=None, metadata=declared(
        "-", "names of the uncertain plant parameters (axis 1 of uncertain_samples)"))
    uncertain_samples: np.ndarray | None = field(default=None, metadata=declared(
        "parameter units", "plant samples, axis 0 = sample, axis 1 = parameter", shape="(S, P)"))
    uncertain_sample_kinds: tuple[str, ...] | None = field(default=None, metadata=declared(
        "-", "how each sample was drawn: vertex or space-filling"))
    uncertain_metric_names: tuple[str, ...] | None = field(default=None, metadata=declared(
        "-", "the per-sample metrics (axis 1 of uncertain_worst_by_sample, axis 0 of uncertain_worst_dense)"))
    uncertain_worst_by_sample: np.ndarray | None = field(default=None, metadata=declared(
        "per metric (UNCERTAIN_METRICS)", "worst value over the dense grid, axis 0 = sample, axis 1 = metric",
        shape="(S, n_metric)"))
    uncertain_worst_y_by_sample: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "where the worst value occurs, axis 0 = sample, axis 1 = metric", shape="(S, n_metric)"))
    uncertain_worst_dense: np.ndarray | None = field(default=None, metadata=declared(
        "per metric (UNCERTAIN_METRICS)", "worst value over the samples, axis 0 = metric, axis 1 = dense grid point",
        shape="(n_metric, M)"))
    uncertain_drivers: np.ndarray | None = field(default=None, metadata=declared(
        "-", "rank correlation of each parameter with each metric's worst value, axis 0 = metric, axis 1 = parameter",
        shape="(n_metric, P)"))
    uncertain_calibration_bias_mm: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "largest |y_raw - y| over the domain from the nominal calibration of the sampled plant, axis 0 = sample",
        shape="(S,)"))
    uncertain_rig_true_feedback_decay: float | None = field(default=None, metadata=declared(
        "1/s", "slowest decay of the rig loop fed the true y, for the plant sample worst in the rig-loop decay "
               "(diagnosis of the sensing's share)"))
    op_f_N: np.ndarray | None = field(default=None, metadata=declared(
        "N", "operating point: constant forces over the experiment's range, axis 0 = force", shape="(n_f,)"))
    op_y_star_mm: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "operating point: desired displacement y*(f) where the controller puts its estimate, axis 0 = force",
        "(2), (9)", shape="(n_f,)"))
    op_y_rig_mm: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "operating point: true displacement the self-sensed rig loop settles to (nominal plant; NaN: none "
        "found), axis 0 = force", shape="(n_f,)"))
    op_u_rig_kV2: np.ndarray | None = field(default=None, metadata=declared(
        "kV^2", "operating point: u holding the rig's equilibrium, axis 0 = force", "(1)", shape="(n_f,)"))
    op_u_margin_kV2: np.ndarray | None = field(default=None, metadata=declared(
        "kV^2", "operating point: headroom the holding u must keep from each limit (U_NOISE_SIGMAS x the RMS of its "
        "noise there), axis 0 = force", shape="(n_f,)"))
    op_domain_excess_mm: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "operating point: how far the true equilibria (rig and ideal mode) lie beyond the design domain "
        "(<= OP_DOMAIN_TOL_MM required; inf: none found), axis 0 = force", shape="(n_f,)"))
    op_u_headroom: np.ndarray | None = field(default=None, metadata=declared(
        "-", "operating point: headroom of the holding u from the range limits beyond its noise margin, as a "
        "fraction of the actuation range (>= 0 required), axis 0 = force", shape="(n_f,)"))
    op_static_error_mm: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "operating point: interaction error |e_i| = |y - y0* + f / k*(y)| the self-sensed rig loop keeps at its "
        "rest point y_rig (|y_rig - y*(f)| for the linear and msd profiles; nominal plant; the ideal mode's is 0 by "
        "construction; inf: none found), axis 0 = force", "(9), (11)", shape="(n_f,)"))
    u_min_kV2: float = field(default=float("nan"), metadata=declared("kV^2", "lower end of the rig's actuation range of u"))
    u_max_kV2: float = field(default=float("nan"), metadata=declared("kV^2", "upper end of the rig's actuation range of u"))
    uncertain_op_worst_by_sample: np.ndarray | None = field(default=None, metadata=declared(
        "mm; fraction of the actuation range; mm", "operating-point quantities (OP_METRICS: domain excess, u headroom, "
        "static error), worst over the forces, axis 0 = sample, axis 1 = quantity", shape="(S, 3)"))
    uncertain_op_y_by_sample: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "desired displacement y*(f) at the force of each worst operating-point value, axis 0 = sample, "
        "axis 1 = quantity", shape="(S, 3)"))
    uncertain_op_worst: np.ndarray | None = field(default=None, metadata=declared(
        "mm; fraction of the actuation range; mm", "operating-point quantities, worst over the samples, axis 0 = "
        "quantity (OP_METRICS), axis 1 = force (op_f_N)", shape="(3, n_f)"))
    uncertain_op_drivers: np.ndarray | None = field(default=None, metadata=declared(
        "-", "rank correlation of each parameter with each operating-point quantity's worst value, axis 0 = "
        "quantity, axis 1 = parameter", shape="(3, P)"))
    worst_sample: int | None = field(default=None, metadata=declared(
        "-", "index of the worst-case plant sample (the worst of the least-margin uncertain check)"))
    timings_s: dict[str, float] = field(default_factory=dict, metadata=declared(
        "s", "seconds per verification stage: certificate, loops, uncertainty, total", volatile=True))

    @property
    def worst_lmi_margin(self) -> float:
        """-max eigenvalue of (24) over the dense grid (> 0 means satisfied)."""
        return float(-self.lmi24_max_eig_dense.max())

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]


# ---------------------------------------------------------------------------------------------
# The problem a certificate is checked against
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VerificationSetup:
    """The plant, profile, filter, grids, loop settings and plant sample a certificate is checked on.

    Built from a spec by :meth:`from_spec`, so that the design and a later ``dea-ic verify`` check
    the same things.  ``f_range_N`` is the experiment's force range (the operating-point checks
    run only when it is known).
    """

    plant: Plant
    profile: Profile
    shaping: ShapingFilter
    aug_grid: AugmentedPlant
    aug_dense: AugmentedPlant
    settings: LoopSettings
    spec: Spec
    samples: PlantSample | None = None
    f_range_N: tuple[float, float] | None = None
    design_samples: PlantSample | None = None

    @property
    def y_domain_mm(self) -> tuple[float, float]:
        """Design domain [y_min, y_max] (the ends of the design grid)."""
        return float(self.aug_grid.y_mm[0]), float(self.aug_grid.y_mm[-1])

    @classmethod
    def from_spec(cls, spec, plant: Plant, profile: Profile, shaping: ShapingFilter, y_grid_mm: np.ndarray,
                  y_dense_mm: np.ndarray, f_range_N: tuple[float, float] | None = None) -> VerificationSetup:
        """``samples`` is the verification sample of the spec's box (vertices and ``samples``
        space-filling points, seed ``seed``); ``design_samples`` the robust design's (vertices and
        ``design_samples`` points, seed ``seed + 1``), None for a nominal design."""
        box = box_from_spec(spec)
        samples = design = None
        if box is not None:
            u = spec.uncertainty
            samples = sample_box(box, u.samples, u.max_vertices, u.seed)
            if u.design == "robust":
                design = sample_box(box, u.design_samples, u.max_vertices, u.seed + DESIGN_SEED_OFFSET)
        return cls(plant, profile, shaping, build_augmented(plant, profile, shaping, y_grid_mm),
                   build_augmented(plant, profile, shaping, y_dense_mm), LoopSettings.from_spec(spec), spec, samples,
                   None if f_range_N is None else (float(min(f_range_N)), float(max(f_range_N))), design)

    def design_plants(self, values: np.ndarray | None = None) -> list[Plant]:
        """The nominal plant and, for a robust design, the plant at every design sample (or at the
        rows of ``values``)."""
        out = [self.plant]
        box = None if self.design_samples is None else self.design_samples.box
        if values is None and self.design_samples is not None:
            values = self.design_samples.values
        if values is not None and len(values):
            if box is None:
                box = box_from_spec(self.spec)
            if box is None:
                raise ValueError("design samples given for a spec without an uncertainty box")
            out += [plant_at(self.plant, box, v) for v in np.atleast_2d(values)]
        return out


# ---------------------------------------------------------------------------------------------
# Check functions (each usable on its own)
# ---------------------------------------------------------------------------------------------
def full_lyapunov(P1: np.ndarray, P2: np.ndarray, P12: np.ndarray) -> np.ndarray:
    """P = [[P1, P12], [P12^T, P2]] (n_a, n_a) of a refined certificate (19)."""
    P12 = np.asarray(P12, dtype=float).reshape(P1.shape[0], -1)
    return np.block([[P1, P12], [P12.T, np.atleast_2d(P2)]])


def inequality_check(cert: Certificate, npl: NormalisedPlant, y_mm: np.ndarray, scope: Scope) -> tuple[Check, np.ndarray]:
    """The main matrix inequality of the certificate on one grid: (24), or (19) for a refined
    design; returns (its check, the largest eigenvalue at each point (N,))."""
    P1, P2, Y = (np.asarray(a, dtype=float) for a in (cert.P1, cert.P2, cert.Y))
    lam2 = float(cert.lam)**2
    if cert.P12 is None:
        e = np.linalg.eigvalsh(lmi24(npl, P1, P2, Y, lam2)).max(axis=1)
    else:
        K_hat = np.linalg.solve(P1, Y)  # (23): Y = K P1
        e = np.linalg.eigvalsh(bmi19(npl, full_lyapunov(P1, P2, cert.P12), K_hat, lam2)).max(axis=1)
    k = int(np.argmax(e))
    count = y_mm.size if scope is Scope.DENSE_GRID else 0
    return Check(main_inequality(cert), scope, float(e[k]), 0.0, count, float(y_mm[k])), e


def main_inequality(cert: Certificate) -> Kind:
    """(24), or (19) for a refined design."""
    return Kind.LMI24 if cert.P12 is None else Kind.BMI19


def lyapunov_checks(cert: Certificate, npg: NormalisedPlant) -> list[Check]:
    """P1 > 0, P2 > 0 (22) and (27) -- or P > 0 (19) for a refined design."""
    P1, P2, Y = (np.asarray(a, dtype=float) for a in (cert.P1, cert.P2, cert.Y))
    if cert.P12 is not None:
        p = float(np.linalg.eigvalsh(full_lyapunov(P1, P2, cert.P12)).min())
        return [Check(Kind.P_MIN, Scope.WHOLE, p, 0.0)]
    p1 = float(np.linalg.eigvalsh(P1).min())
    p2 = float(np.linalg.eigvalsh(np.atleast_2d(P2)).min())
    l27 = float(np.linalg.eigvalsh(lmi27(P1, Y, float(cert.gamma)**2, np.asarray(cert.W, dtype=float), npg)).min())
    return [Check(Kind.P1_MIN, Scope.WHOLE, p1, 0.0), Check(Kind.P2_MIN, Scope.WHOLE, p2, 0.0),
            Check(Kind.LMI27, Scope.WHOLE, l27, 0.0)]


def sampled_certificate_checks(setup: VerificationSetup, cert: Certificate) -> list[Check]:
    """The sampled-data condition (:func:`~.conditions.lmi_sampled`) of an implementation-aware
    certificate at the design grid and the dense grid (its Lyapunov matrix Pt and slack are one for
    the whole domain, so the dense points are checked with the same ones), for the nominal plant;
    for a robust design also at the design grid of every design plant."""
    norm = cert.normalisation
    P1, Y = np.asarray(cert.P1, dtype=float), np.asarray(cert.Y, dtype=float)
    Pt, G21, G2 = (np.asarray(a, dtype=float) for a in (cert.Pt, cert.G21, cert.G2))
    lam2 = float(cert.lam) ** 2
    s = setup

    def worst(plant, y):
        spl = norm.apply_sampled(sampled_loop(plant, s.profile, s.shaping, y, s.settings))
        e = np.linalg.eigvalsh(lmi_sampled(spl, P1, Y, G21, G2, Pt, lam2)).max(axis=1)
        k = int(np.argmax(e))
        return float(e[k]), float(y[k])

    out = []
    y_grid, y_dense = s.aug_grid.y_mm, s.aug_dense.y_mm
    for scope, y, count in ((Scope.DESIGN_GRID, y_grid, 0), (Scope.DENSE_GRID, y_dense, y_dense.size)):
        v, w = worst(s.plant, y)
        out.append(Check(Kind.SAMPLED_LMI, scope, v, 0.0, count, w))
    if cert.design_samples is not None and len(cert.design_samples):
        vals = [worst(p, y_grid) for p in s.design_plants(cert.design_samples)[1:]]
        j = int(np.argmax([v for v, _ in vals]))
        v, w = vals[j]
        out.append(Check(Kind.SAMPLED_LMI, Scope.DESIGN_SAMPLES, v, 0.0, len(vals), w))
    return out


def robust_certificate_checks(setup: VerificationSetup, cert: Certificate) -> list[Check]:
    """(24) -- or (19) -- at the design grid of every plant of a robust design's sample."""
    if cert.design_samples is None or not len(cert.design_samples):
        return []
    norm = cert.normalisation
    P1, P2, Y = (np.asarray(a, dtype=float) for a in (cert.P1, cert.P2, cert.Y))
    lam2 = float(cert.lam) ** 2
    y = setup.aug_grid.y_mm
    worst, where = -np.inf, float("nan")
    for p in setup.design_plants(cert.design_samples)[1:]:
        npl = norm.apply(build_augmented(p, setup.profile, setup.shaping, y))
        if cert.P12 is None:
            e = np.linalg.eigvalsh(lmi24(npl, P1, P2, Y, lam2)).max(axis=1)
        else:
            e = np.linalg.eigvalsh(bmi19(npl, full_lyapunov(P1, P2, cert.P12), np.linalg.solve(P1, Y), lam2)).max(axis=1)
        k = int(np.argmax(e))
        if e[k] > worst:
            worst, where = float(e[k]), float(y[k])
    return [Check(main_inequality(cert), Scope.DESIGN_SAMPLES, worst, 0.0, len(cert.design_samples), where)]


def certificate_checks(cert: Certificate, npg: NormalisedPlant, npd: NormalisedPlant, y_grid: np.ndarray,
                       y_dense: np.ndarray) -> tuple[list[Check], np.ndarray, np.ndarray]:
    """The matrix inequalities of the certificate: (24), (22), (27) -- or (19) and P > 0 for a
    refined design.  Returns (checks, largest eigenvalue on the dense grid (M,), on the design grid (N,))."""
    c_grid, e_grid = inequality_check(cert, npg, y_grid, Scope.DESIGN_GRID)
    c_dense, e_dense = inequality_check(cert, npd, y_dense, Scope.DENSE_GRID)
    return [c_grid, c_dense] + lyapunov_checks(cert, npg), e_dense, e_grid


def check_gain_bound(cert: Certificate) -> Check:
    """||K~ W|| < gamma: (28), or (20) for a refined design."""
    kw = float(np.linalg.norm(cert.normalisation.gain_to_normalised(np.asarray(cert.K, dtype=float))
                              @ np.asarray(cert.W, dtype=float), 2))
    gamma = float(cert.gamma)
    return Check(Kind.GAIN_BOUND_REFINED if cert.refined else Kind.GAIN_BOUND, Scope.WHOLE, kw, gamma)


def check_certified_gain(cert: Certificate) -> tuple[Check, np.ndarray]:
    """The stored K against K = Y P1^-1 (32) from the stored decision variables."""
    K32 = cert.K_from_decision_variables()
    rel = float(np.linalg.norm(np.asarray(cert.K) - K32)) / max(float(np.linalg.norm(K32)), 1e-300)
    return Check(Kind.K32, Scope.WHOLE, rel, K_CERTIFIED_REL_TOL), K32


def continuous_loop(plant: Plant, profile: Profile, shaping: ShapingFilter, K: np.ndarray, y_mm: np.ndarray):
    """Frozen continuous closed loop (15) + (18): (poles (M, n_a), spectral abscissa (M,), H-inf f -> z (M,))."""
    aug = build_augmented(plant, profile, shaping, y_mm)
    A_cl, B_f, C_z, D_f = aug.closed_loop(np.asarray(K, dtype=float))
    poles = np.linalg.eigvals(A_cl)
    return poles, poles.real.max(axis=1), hinf_norm_batch(A_cl, B_f, C_z, D_f, poles=poles)


@dataclass(frozen=True)
class LoopResult:
    """Loop metrics of one plant over the dense grid (axis 0 = point)."""

    sampled_decay: np.ndarray
    sampled_hinf: np.ndarray
    rig_decay: np.ndarray
    rig_true_feedback_decay: np.ndarray | None
    u_noise_rms: np.ndarray
    sensing_error_rms: np.ndarray
    sensing_noise_rms: np.ndarray


CHUNK_POINTS = 500
"""Frozen points evaluated together by the loop checks.  Every point's loop is independent of the
others, so splitting the grid changes no value; a chunk of 500 keeps the lifted rig loop's arrays
(500 x 24 x 51 doubles, about 5 MB) near the processor's cache, where a batch of 5000 points
(50 MB) streams through memory on every row update and runs about twice slower (measured on the
5000-point dense grid of specs/fig8a.yaml at 500 design points)."""


def point_chunks(M: int, size: int | None = None) -> list[slice]:
    """Consecutive slices of at most ``size`` (default :data:`CHUNK_POINTS`) of M points (one
    empty slice when M = 0)."""
    size = CHUNK_POINTS if size is None else int(size)
    return [slice(i, min(i + size, M)) for i in range(0, M, size)] or [slice(0, 0)]


def loop_metrics(setup: VerificationSetup, K: np.ndarray, y_mm: np.ndarray, truth: Plant | None = None,
                 sensing_noise=None, diagnostics: bool = True) -> LoopResult:
    """Sampled-data and rig loop metrics of ``K`` at ``y_mm`` for ``truth`` (default: the nominal plant).

    The nominal plant stays the model of the observer and the calibration.  ``sensing_noise``
    (:class:`~dea_ic_cli.sensing.linear.SensingNoise`) is measured on the nominal plant when not
    given.  ``diagnostics`` adds the rig loop with true feedback (which tells the sensing's share).
    """
    from ..sensing.linear import measure_sensing_noise

    s = setup
    truth = s.plant if truth is None else truth
    spec = s.spec
    if sensing_noise is None:
        sensing_noise = measure_sensing_noise(s.plant, np.linspace(y_mm.min(), y_mm.max(), SENSING_NOISE_POINTS),
                                              spec.sensing, spec.rig, spec.simulation, spec.v_max_kV)
    if truth is s.plant:
        y_m, g_cal = y_mm, None
    else:
        span = (max(0.02, y_mm.min() - 2.0), y_mm.max() + 2.0)
        y_m, g_cal = believed_displacement(truth, s.plant, y_mm, span)
    noise_rms = sensing_noise.rms_at(y_m)
    per_chunk = []
    for c in point_chunks(y_mm.size):
        g_c = None if g_cal is None else g_cal[c]
        lm = build_loop(truth, s.plant, s.profile, s.shaping, K, y_mm[c], s.settings, loop=SAMPLED)
        sd, _ = decay_rates(lm)
        sh = hinf_force_to_z(lm, stable=sd < 0)
        lr = build_loop(truth, s.plant, s.profile, s.shaping, K, y_mm[c], s.settings, loop=RIG, y_model_mm=y_m[c],
                        calibration_gain=g_c)
        rd, rr = decay_rates(lr)
        ln = loop_noise(lr, noise_rms[c], s.settings, stable=rr < 1.0, parts=False)  # its split is not kept
        rt = None
        if diagnostics:
            lt = build_loop(truth, s.plant, s.profile, s.shaping, K, y_mm[c], s.settings, loop=RIG,
                            y_model_mm=y_m[c], calibration_gain=g_c, sensed=False, transition_only=True)
            rt, _ = decay_rates(lt)
        per_chunk.append((sd, sh, rd, rt, ln.u_rms_kV2, ln.sensing_error_rms_mm))
    def joined(i: int) -> np.ndarray:
        return np.concatenate([p[i] for p in per_chunk])
    return LoopResult(joined(0), joined(1), joined(2), joined(3) if diagnostics else None, joined(4), joined(5),
                      noise_rms)


def _worst(values: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Largest value (NaN counts as +inf: an unstable loop has no stationary noise) and where."""
    v = np.where(np.isnan(values), np.inf, values)
    k = int(np.argmax(v))
    return float(v[k]), float(y[k])


def continuous_checks(alpha: np.ndarray, hinf: np.ndarray, y_mm: np.ndarray, lam: float, scope: Scope) -> list[Check]:
    """The frozen continuous loop's checks on the points ``y_mm``: spectral abscissa < 0, H-inf f -> z <= lambda."""
    out = []
    for kind, values, limit in ((Kind.SPECTRAL_ABSCISSA, alpha, 0.0), (Kind.HINF, hinf, lam)):
        v, w = _worst(values, y_mm)
        out.append(Check(kind, scope, v, limit, y_mm.size, w))
    return out


def loop_checks(res: LoopResult, y_mm: np.ndarray, decay_limit: float, lam: float, u_range: float,
                scope: Scope = Scope.DENSE_GRID) -> list[Check]:
    """The pass/fail checks of one plant's loop metrics on the points ``y_mm`` (of ``scope``)."""
    out = []
    for kind, values, limit in ((Kind.SAMPLED_DECAY, res.sampled_decay, decay_limit),
                                (Kind.SAMPLED_L2, res.sampled_hinf, lam),
                                (Kind.RIG_DECAY, res.rig_decay, decay_limit),
                                (Kind.RIG_NOISE, res.u_noise_rms / u_range, NOISE_U_RMS_MAX_FRACTION)):
        v, w = _worst(values, y_mm)
        out.append(Check(kind, scope, v, limit, y_mm.size, w))
    return out


@dataclass(frozen=True)
class OperatingResult:
    """Operating points of one plant and the per-force quantities checked (axis 0 = force)."""

    points: OperatingPoints
    u_margin_kV2: np.ndarray
    domain_excess_mm: np.ndarray
    u_headroom: np.ndarray
    static_error_mm: np.ndarray
    static_error_max_mm: float
    """Limit of the static error: ``design.static_error_max_mm``, else ``STATIC_ERROR_MAX_MM``."""


def operating_metrics(setup: VerificationSetup, truth: Plant, y_mm: np.ndarray,
                      u_noise_rms_kV2: np.ndarray) -> OperatingResult | None:
    """The static operating points of ``truth`` (:mod:`.operating`) over the experiment's force range,
    with the u margin from the rig loop's predicted u noise on ``y_mm`` (interpolated at the true
    equilibrium); None when the force range is not known."""
    if setup.f_range_N is None:
        return None
    st, dom = setup.settings, setup.y_domain_mm
    ops = operating_points(truth, setup.plant, setup.profile, st, force_points(setup.f_range_N), dom)
    # an unstable rig loop has no stationary noise: its own check fails; no margin here
    noise = np.nan_to_num(np.asarray(u_noise_rms_kV2, dtype=float), nan=0.0, posinf=0.0)
    y_at = np.where(np.isfinite(ops.y_rig_mm), ops.y_rig_mm, ops.y_star_mm)
    margin = np.interp(np.nan_to_num(y_at, nan=dom[0]), y_mm, noise) * U_NOISE_SIGMAS
    return OperatingResult(ops, margin, domain_excess(ops, dom),
                           u_headroom(ops, margin / U_NOISE_SIGMAS, st.u_min_kV2, st.u_max_kV2, st.v_max_kV,
                                      st.u_range_kV2),
                           static_error(ops, setup.profile), static_error_limit(setup.spec))


OP_KINDS = {"op_domain_mm": Kind.OP_DOMAIN, "op_u_headroom": Kind.OP_HEADROOM, "op_static_error_mm": Kind.OP_STATIC_ERROR}
"""The check kind of each operating-point quantity (limits: :func:`op_limits`)."""


def op_limits(op: OperatingResult) -> dict[str, float]:
    """The limit of each OP_METRICS quantity (the static error's may come from the spec)."""
    return {"op_domain_mm": OP_DOMAIN_TOL_MM, "op_u_headroom": 0.0, "op_static_error_mm": op.static_error_max_mm}


def _op_worst(op: OperatingResult) -> list[tuple[float, float]]:
    """(worst value, y* there) of each OP_METRICS quantity: the largest domain excess, the least
    headroom, the largest static error."""
    out = []
    for vals, sign in ((op.domain_excess_mm, 1.0), (op.u_headroom, -1.0), (op.static_error_mm, 1.0)):
        k = int(np.argmax(sign * vals))
        out.append((float(vals[k]), float(op.points.y_star_mm[k])))
    return out


def operating_checks(op: OperatingResult | None) -> list[Check]:
    """The operating-point checks of one plant, in the order of OP_METRICS (none without a force range)."""
    if op is None:
        return []
    limits = op_limits(op)
    return [Check(OP_KINDS[name], Scope.WHOLE, v, limits[name], 0, w if np.isfinite(w) else None)
            for name, (v, w) in zip(OP_METRICS, _op_worst(op))]


def plant_checks(setup: VerificationSetup, K: np.ndarray, truth: Plant, lam: float, decay_limit: float,
                 sensing_noise=None, y_mm: np.ndarray | None = None) -> list[Check]:
    """The loop certificate of ``K`` for one truth plant, the nominal plant ``setup.plant`` kept as
    the model of the calibration and the observer: the checks of the uncertainty section for a
    single plant (continuous spectral abscissa and H-inf norm, sampled-data decay and l2 gain,
    self-sensed rig decay and noise) on the dense grid, then the operating point over the
    experiment's force range (true equilibrium in the domain, headroom of the holding u, static
    error), one
    :class:`Check` each in the order of :data:`PLANT_METRICS` (the operating-point checks only when
    ``setup.f_range_N`` is known).  Like the uncertainty section, this verifies one sampled plant; it
    proves nothing between samples, and the operating point is static.

    Parameters
    ----------
    setup : VerificationSetup
        Of the nominal design (its ``settings`` may come from a spec with other rig hardware).
    K : (n_m,)
    truth : Plant
    lam, decay_limit : float
        lambda of (24) and the design's decay limit (``Verification.decay_limit_per_s``).
    sensing_noise : SensingNoise, optional
        Measured on the nominal plant when not given (:func:`loop_metrics`).
    y_mm : (M,), optional
        Frozen points (default: the dense verification grid; a study may take the design grid,
        ten times coarser and faster, at the price of missing narrow bad spots between its points).
    """
    K = np.asarray(K, dtype=float)
    yd = setup.aug_dense.y_mm if y_mm is None else np.asarray(y_mm, dtype=float)
    scope = Scope.DENSE_GRID if y_mm is None else Scope.POINTS
    _, alpha, hinf = continuous_loop(truth, setup.profile, setup.shaping, K, yd)
    checks = continuous_checks(alpha, hinf, yd, lam, scope)
    if sensing_noise is None:
        from ..sensing.linear import measure_sensing_noise

        spec = setup.spec
        sensing_noise = measure_sensing_noise(setup.plant, np.linspace(yd.min(), yd.max(), SENSING_NOISE_POINTS),
                                              spec.sensing, spec.rig, spec.simulation, spec.v_max_kV)
    res = loop_metrics(setup, K, yd, truth=truth, sensing_noise=sensing_noise, diagnostics=False)
    op = operating_metrics(setup, truth, yd, res.u_noise_rms)
    return checks + loop_checks(res, yd, decay_limit, lam, setup.settings.u_range_kV2, scope) + operating_checks(op)


def _worst_norm_over_samples(systems: list, gamma: float, M: int) -> tuple[np.ndarray, np.ndarray]:
    """H-infinity norms of S batches of M systems, screened: (values (S, M), exact mask (S, M)).

    Every system gets the rigorous test ||G|| < gamma (:func:`~.norms.hinf_below_batch`) and a
    lower bound; the exact norm (Hamiltonian iteration) is computed for the system with the
    largest lower bound at each point and for every system that fails the test.  Values are
    exact where ``exact``, lower bounds elsewhere (those systems passed the test at gamma).
    """
    from .norms import hinf_below_batch, hinf_lower_batch

    S = len(systems)
    lb = np.full((S, M), np.inf)
    below = np.zeros((S, M), dtype=bool)
    for j, (A, B, C, D, ok) in enumerate(systems):
        if ok.any():
            sub = (A[ok], B[ok], C[ok], D[ok])
            lb[j, ok] = hinf_lower_batch(*sub)
            below[j, ok] = hinf_below_batch(*sub, gamma)
    exact = np.zeros((S, M), dtype=bool)
    exact[np.argmax(lb, axis=0), np.arange(M)] = True
    exact |= ~below
    vals = lb.copy()
    for j, (A, B, C, D, ok) in enumerate(systems):
        idx = np.flatnonzero(exact[j] & ok)
        if idx.size:
            vals[j, idx] = hinf_norm_batch(A[idx], B[idx], C[idx], D[idx])
    return vals, exact


def _uncertain(setup: VerificationSetup, smp: PlantSample, K: np.ndarray, y: np.ndarray, lam: float,
               decay_limit: float, u_range: float, noise, nominal_abscissa: float) -> tuple[list[Check], dict]:
    """Checks over the plant sample ``smp`` and the arrays behind them."""
    from .loop import bilinear_systems

    S, M, nm = smp.size, y.size, len(UNCERTAIN_METRICS)
    per = np.full((S, nm, M), np.nan)
    bias = np.zeros(S)
    op_results: list[OperatingResult | None] = []
    cont_sys, samp_sys = [], []
    span = (max(0.02, y.min() - 2.0), y.max() + 2.0)
    for j in range(S):
        truth = plant_at(setup.plant, smp.box, smp.values[j])
        aug = build_augmented(truth, setup.profile, setup.shaping, y)
        A_cl, B_f, C_z, D_f = aug.closed_loop(K)
        alpha = np.linalg.eigvals(A_cl).real.max(axis=1)
        cont_sys.append((A_cl, B_f, C_z, D_f, alpha < 0))
        y_m, g_cal = believed_displacement(truth, setup.plant, y, span)
        u_rms = np.empty(M)
        bil = []
        for c in point_chunks(M):  # the loops point by point, a chunk at a time (CHUNK_POINTS)
            lm = build_loop(truth, setup.plant, setup.profile, setup.shaping, K, y[c], setup.settings, loop=SAMPLED)
            per[j, 2, c], sr = decay_rates(lm)
            bil.append(bilinear_systems(lm, sr < 1.0))
            lr = build_loop(truth, setup.plant, setup.profile, setup.shaping, K, y[c], setup.settings, loop=RIG,
                            y_model_mm=y_m[c], calibration_gain=g_cal[c])
            per[j, 4, c], rr = decay_rates(lr)
            u_rms[c] = loop_noise(lr, noise.rms_at(y_m[c]), setup.settings, stable=rr < 1.0, parts=False).u_rms_kV2
        samp_sys.append(tuple(np.concatenate([b[i] for b in bil]) for i in range(5)))
        per[j, 0], per[j, 5] = alpha, u_rms / u_range
        bias[j] = float(np.abs(y_m - y).max())
        op_results.append(operating_metrics(setup, truth, y, u_rms))
    per[:, 1], _ = _worst_norm_over_samples(cont_sys, lam, M)
    per[:, 3], _ = _worst_norm_over_samples(samp_sys, lam, M)
    per = np.where(np.isnan(per), np.inf, per)
    worst_by_sample = per.max(axis=2)
    worst_y = y[per.argmax(axis=2)]
    limits = {"spectral_abscissa": 0.0, "hinf": lam, "sampled_decay": decay_limit, "sampled_hinf": lam,
              "rig_decay": decay_limit, "u_noise_fraction": NOISE_U_RMS_MAX_FRACTION}
    checks, margins = [], []
    for i, name in enumerate(UNCERTAIN_METRICS):
        j = int(np.argmax(worst_by_sample[:, i]))
        v, lim = float(worst_by_sample[j, i]), limits[name]
        checks.append(Check(UNCERTAIN_KINDS[name], Scope.BOX_SAMPLES, v, lim, S, float(worst_y[j, i])))
        scale = abs(nominal_abscissa) if name == "spectral_abscissa" else abs(lim)
        margins.append((lim - v) / max(float(scale), 1e-300))
    worst_of = [int(np.argmax(worst_by_sample[:, i])) for i in range(nm)]
    op_arrays = _uncertain_operating(setup, smp, op_results, checks, margins, worst_of)
    binding = int(np.argmin(margins))
    worst = worst_of[binding]
    drivers = np.array([spearman(smp.values, worst_by_sample[:, i]) for i in range(nm)])
    j_rig = int(np.argmax(worst_by_sample[:, UNCERTAIN_METRICS.index("rig_decay")]))
    truth = plant_at(setup.plant, smp.box, smp.values[j_rig])
    y_m, g_cal = believed_displacement(truth, setup.plant, y, span)
    rig_true = max(float(decay_rates(build_loop(truth, setup.plant, setup.profile, setup.shaping, K, y[c],
                                                setup.settings, loop=RIG, y_model_mm=y_m[c],
                                                calibration_gain=g_cal[c], sensed=False,
                                                transition_only=True))[0].max()) for c in point_chunks(M))
    arrays = dict(uncertain_parameter_names=smp.box.names, uncertain_samples=smp.values,
                  uncertain_sample_kinds=smp.kinds, uncertain_metric_names=UNCERTAIN_METRICS,
                  uncertain_worst_by_sample=worst_by_sample,
                  uncertain_worst_y_by_sample=worst_y, uncertain_worst_dense=per.max(axis=0),
                  uncertain_drivers=drivers, uncertain_calibration_bias_mm=bias, worst_sample=worst,
                  uncertain_rig_true_feedback_decay=rig_true, **op_arrays)
    return checks, arrays


def _uncertain_operating(setup: VerificationSetup, smp: PlantSample, op_results: list[OperatingResult | None],
                         checks: list[Check], margins: list[float], worst_of: list[int]) -> dict:
    """The operating-point checks over the sample (appended to ``checks``, with their relative
    margins and worst samples) and the arrays behind them; nothing when a sample has no force range."""
    S = smp.size
    ops_ok = [o for o in op_results if o is not None]
    if not ops_ok or len(ops_ok) != S:
        return {}
    opw = np.array([[v for v, _ in _op_worst(o)] for o in ops_ok])  # (S, len(OP_METRICS))
    opy = np.array([[w for _, w in _op_worst(o)] for o in ops_ok])
    width = setup.y_domain_mm[1] - setup.y_domain_mm[0]
    limits = op_limits(ops_ok[0])
    for i, name in enumerate(OP_METRICS):
        kind, lim = OP_KINDS[name], limits[name]
        j = int(np.argmin(opw[:, i])) if kind.decl.relation is Relation.GE else int(np.argmax(opw[:, i]))
        v = float(opw[j, i])
        checks.append(Check(kind, Scope.BOX_SAMPLES, v, lim, S, float(opy[j, i]) if np.isfinite(opy[j, i]) else None))
        # relative margins: the domain excess against the domain's width (its limit is a tolerance),
        # the headroom is already a fraction, the static error against its limit
        margins.append((lim - v) / width if name == "op_domain_mm" else
                       v - lim if name == "op_u_headroom" else (lim - v) / lim)
        worst_of.append(j)
    return dict(uncertain_op_worst_by_sample=opw, uncertain_op_y_by_sample=opy,
                uncertain_op_worst=np.stack([np.max([o.domain_excess_mm for o in ops_ok], axis=0),
                                             np.min([o.u_headroom for o in ops_ok], axis=0),
                                             np.max([o.static_error_mm for o in ops_ok], axis=0)]),
                uncertain_op_drivers=np.array([spearman(smp.values, opw[:, i]) for i in range(len(OP_METRICS))]))


# ---------------------------------------------------------------------------------------------
def verify_design(setup: VerificationSetup, cert: Certificate, uncertainty: bool = True) -> Verification:
    """Run every check of the module docstring on ``cert``; ``uncertainty=False`` skips the plant sample."""
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    aug_grid, aug_dense = setup.aug_grid, setup.aug_dense
    norm = cert.normalisation
    npg: NormalisedPlant = norm.apply(aug_grid)
    npd: NormalisedPlant = norm.apply(aug_dense)
    K = np.asarray(cert.K, dtype=float)
    lam = float(cert.lam)
    checks, e_dense, e_grid = certificate_checks(cert, npg, npd, aug_grid.y_mm, aug_dense.y_mm)
    checks += robust_certificate_checks(setup, cert)
    if cert.sampled:
        checks += sampled_certificate_checks(setup, cert)
    c32, K32 = check_certified_gain(cert)
    checks.append(c32)

    yd = aug_dense.y_mm
    poles, alpha, hinf = continuous_loop(setup.plant, setup.profile, setup.shaping, K, yd)
    checks += continuous_checks(alpha, hinf, yd, lam, Scope.DENSE_GRID)
    checks.append(check_gain_bound(cert))
    timings["certificate"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    decay_limit = DECAY_MARGIN_FRACTION * float(alpha.max())
    u_range = setup.settings.u_range_kV2
    from ..sensing.linear import measure_sensing_noise

    spec = setup.spec
    noise = measure_sensing_noise(setup.plant, np.linspace(yd.min(), yd.max(), SENSING_NOISE_POINTS),
                                  spec.sensing, spec.rig, spec.simulation, spec.v_max_kV)
    res = loop_metrics(setup, K, yd, sensing_noise=noise)
    checks += loop_checks(res, yd, decay_limit, lam, u_range)
    op = operating_metrics(setup, setup.plant, yd, res.u_noise_rms)
    checks += operating_checks(op)
    timings["loops"] = time.perf_counter() - t1
    op_fields: dict = {}
    if op is not None:
        op_fields = dict(op_f_N=op.points.f_N, op_y_star_mm=op.points.y_star_mm, op_y_rig_mm=op.points.y_rig_mm,
                         op_u_rig_kV2=op.points.u_rig_kV2, op_u_margin_kV2=op.u_margin_kV2,
                         op_domain_excess_mm=op.domain_excess_mm, op_u_headroom=op.u_headroom,
                         op_static_error_mm=op.static_error_mm)

    arrays: dict = {}
    if uncertainty and setup.samples is not None:
        t2 = time.perf_counter()
        unc_checks, arrays = _uncertain(setup, setup.samples, K, yd, lam, decay_limit, u_range, noise,
                                        float(alpha.max()))
        checks += unc_checks
        timings["uncertainty"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    passed = all(c.passed for c in checks)
    return Verification(passed, tuple(checks), yd, e_dense, e_grid, alpha, hinf, poles, K_certified=K32,
                        decay_limit_per_s=decay_limit, sampled_decay_dense=res.sampled_decay,
                        sampled_hinf_dense=res.sampled_hinf, rig_decay_dense=res.rig_decay,
                        rig_true_feedback_decay_dense=res.rig_true_feedback_decay,
                        u_noise_rms_dense=res.u_noise_rms, sensing_error_rms_dense=res.sensing_error_rms,
                        sensing_noise_rms_dense=res.sensing_noise_rms, u_range_kV2=u_range, timings_s=timings,
                        u_min_kV2=setup.settings.u_min_kV2, u_max_kV2=setup.settings.u_max_kV2, **op_fields,
                        **arrays)
