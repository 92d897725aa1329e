"""From a parsed spec to a verified interaction-control gain: domain (explicit, or chosen by
:mod:`.domain`), grid, augmented plant (13), LMI problem (24), (27) -- for the nominal plant or, robust,
for every plant of the design sample, and with its sampled-data counterpart when the formulation asks
for it --, K = Y P1^-1 (32), independent verification, and optionally a refinement of the BMI
(19)-(20) from that verified start (``design.refine``).

Outcomes (:class:`DesignStatus`): 'designed' (solved and every verification check passed),
'infeasible' (lambda below the shaping filter's own feedthrough, decided before solving, or the
solver's infeasibility certificate checked in NumPy; ``advice`` says what binds),
'numerically_unsolved' (no solver on the ladder reached an answer), and
'verification_failed' (an answer that did not pass the NumPy checks; never reported as a success).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from ..declare import declared
from ..errors import SpecError
from ..model.augmented import AugmentedPlant, build_augmented
from ..model.build import (  # noqa: F401  (nominal_force_range re-exported)
    check_plant_on_domain,
    check_profile_on_domain,
    force_range,
    nominal_force_range,
    plant_from_spec,
    probe_headroom_kV,
    profile_from_spec,
    shaping_from_spec,
    static_scan_mm,
    statics_from_spec,
    weight_matrix,
)
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..model.statics import Statics, static_analysis
from ..model.uncertainty import box_from_spec, plant_at, sample_box
from ..spec import LoadedSpec
from .checks import Check, Kind, Scope, of_kind
from .conditions import Normalisation, NormalisedPlant, SampledPlant, norm_KW, normalisation_for
from .domain import DomainChoice, DomainProblem, choose_domain, desired_core, search_limits, start_domain
from .frequency import FrequencyResponse, frozen_frequency_response
from .lmi import INFEASIBLE, SOLVED, Attempt, LmiSolution, solve_lmi
from .loop import LoopSettings, SampledLoop, sampled_loop
from .operating import box_equilibria
from .refine import Refinement, refine_bmi
from .verify import Certificate, Verification, VerificationSetup, verify_design
from .weights import WEIGHT_STATE, WeightSearch, WeightStep, rig_shortfall, scaled_weight, search_weight, triggers_search

log = logging.getLogger(__name__)


class DesignStatus(StrEnum):
    """Outcome of a synthesis (the strings are what files and JSON hold)."""

    DESIGNED = "designed"
    INFEASIBLE = "infeasible"
    NUMERICALLY_UNSOLVED = "numerically_unsolved"
    VERIFICATION_FAILED = "verification_failed"


DESIGNED, VERIFICATION_FAILED = DesignStatus.DESIGNED, DesignStatus.VERIFICATION_FAILED
DIAGNOSIS_POINTS = 7
"""Grid points solved one at a time when the whole problem is infeasible."""


@dataclass(frozen=True)
class Design:
    """A synthesis result with everything needed to re-check and to use it.

    Every field declares its units, description and equation (``field(metadata=...)``); entries
    a design did not produce (K, P1, ... of an infeasible design) are None.
    """

    status: DesignStatus = field(metadata=declared(
        "-", "outcome: designed, infeasible, numerically_unsolved or verification_failed"))
    K: np.ndarray | None = field(metadata=declared(
        "kV^2 per unit of each x_m entry (K_element_units)", "physical gain of u = -K x_m (only when designed)",
        "(18), (32)", shape="(n_m,)"))
    K_tilde: np.ndarray | None = field(metadata=declared(
        "-", "gain in normalised coordinates (the one W weighs), of K or of K_candidate", "(27), (28)",
        shape="(n_m,)"))
    gamma: float | None = field(metadata=declared(
        "-", "certified bound on ||K~ W||: by (27)-(28) for the LMI design, by (20) for a refined one", "(27), (28)"))
    norm_KW: float | None = field(metadata=declared("-", "actual ||K~ W||", "(28)"))
    lam: float = field(metadata=declared("- (N/N)", "L2-gain bound lambda of f -> z", "(24)"))
    W: np.ndarray = field(metadata=declared(
        "-", "weight of the gain in normalised coordinates that the certificate was solved with: the spec's "
             "design.W, or W(s) when the weight search chose a scale", "(27)", shape="(n_m, n_m)"))
    P1: np.ndarray | None = field(metadata=declared(
        "- (solver coordinates)", "decision variable P1", "(22)", shape="(n_m, n_m)"))
    P2: np.ndarray | None = field(metadata=declared(
        "- (solver coordinates)", "decision variable P2", "(22)", shape="(1, 1)"))
    Y: np.ndarray | None = field(metadata=declared(
        "- (solver coordinates)", "decision variable Y", "(23)", shape="(n_m,)"))
    normalisation: Normalisation = field(metadata=declared(
        "-", "the normalised and solver coordinates of P1, P2, Y and K~"))
    y_grid_mm: np.ndarray = field(metadata=declared(
        "mm", "design grid of the scheduling parameter p = y", shape="(N,)"))
    aug: AugmentedPlant = field(metadata=declared("-", "augmented plant on the design grid", "(13)-(17)"))
    verification: Verification | None = field(metadata=declared(
        "-", "the independent NumPy certificate (absent unless solved)"))
    attempts: tuple[Attempt, ...] = field(metadata=declared("-", "every solver call, in order"))
    timings_s: dict[str, float] = field(metadata=declared(
        "s", "'model' (plant, grids, statics, augmented plants), 'build' (construction of the conic problems: "
        "NumPy bases and sparse data), 'compile' (solver setup), 'solver' (time the solvers report for their "
        "iterations), 'solve' (wall time of the solver calls, includes 'compile' and 'solver'), 'verify', "
        "'refine' (the whole BMI refinement with its solves and per-iterate verifications; 0 when off), 'total'; "
        "'build' to 'verify' count the LMI synthesis only", volatile=True))
    statics: Statics = field(metadata=declared(
        "-", "static analysis of the actuator and the profile (Fig. 2(d), 3, 5)"))
    warnings: tuple[str, ...] = field(default=(), metadata=declared("-", "what the user should know about this design"))
    advice: str = field(default="", metadata=declared("-", "what to change when not designed ('' otherwise)"))
    state_names: tuple[str, ...] = field(default=(), metadata=declared(
        "-", "names of x_m, the states K acts on", "(14)"))
    state_units: tuple[str, ...] = field(default=(), metadata=declared("-", "unit of each x_m entry", "(14)"))
    min_lambda: float | None = field(default=None, metadata=declared(
        "-", "smallest lambda achievable on the domain (infeasibility diagnosis)", "(24)"))
    infeasible_points_mm: tuple[float, ...] = field(default=(), metadata=declared(
        "mm", "grid points infeasible on their own (infeasibility diagnosis)", shape="(k,)"))
    K_candidate: np.ndarray | None = field(default=None, metadata=declared(
        "kV^2 per unit of each x_m entry (K_element_units)", "status verification_failed only: the solver's gain "
        "that FAILED verification, kept for diagnosis; never a result", "(32)", shape="(n_m,)"))
    worst_statics: Statics | None = field(default=None, metadata=declared(
        "-", "static analysis of the worst-case plant sample of the uncertainty section (absent without one)"))
    worst_plant_label: str = field(default="", metadata=declared(
        "-", "which plant sample is the worst case, with its parameter values ('' without uncertainty)"))
    P12: np.ndarray | None = field(default=None, metadata=declared(
        "- (solver coordinates)", "off-diagonal block of the full Lyapunov matrix P = [[P1, P12], [P12^T, P2]] "
        "of a refined design (Y = K P1 still holds); absent for the block-diagonal certificate (22)", "(19)",
        shape="(n_m, 1)"))
    refinement: Refinement | None = field(default=None, metadata=declared(
        "-", "record of the BMI refinement when design.refine is on (also when it changed nothing)",
        "(19), (20)"))
    profile: Profile | None = field(default=None, metadata=declared(
        "-", "the desired behaviour designed for, every parameter (m*, b* resolved from tau, delta)", "(8)-(10)"))
    shaping: ShapingFilter | None = field(default=None, metadata=declared(
        "-", "the error shaping filter designed with", "(12), Table I"))
    frequency: FrequencyResponse | None = field(default=None, metadata=declared(
        "-", "frozen closed-loop frequency responses of the gain (K, or the candidate): |T_fz|, achieved and "
        "desired stiffness at a few y (absent without a gain)", "(15), (18)"))
    formulation: str = field(default="continuous", metadata=declared(
        "-", "what the certificate imposes: 'continuous' ((24) on the frozen continuous loop) or 'sampled' ((24) "
             "and its sampled-data counterpart at the control rate with the delay and the amplifier)"))
    formulation_note: str = field(default="", metadata=declared(
        "-", "why design.formulation: auto chose the formulation ('' when not auto or not needed)"))
    Pt: np.ndarray | None = field(default=None, metadata=declared(
        "- (solver coordinates)", "Lyapunov matrix of the sampled-data condition (formulation 'sampled'), states "
        "[x_m, x3, a, u_h, q_1..q_d]", shape="(n, n)"))
    G21: np.ndarray | None = field(default=None, metadata=declared(
        "- (solver coordinates)", "lower-left block of the slack G = [[P1, 0], [G21, G2]] of the sampled-data "
        "condition", shape="(n - n_m, n_m)"))
    G2: np.ndarray | None = field(default=None, metadata=declared(
        "- (solver coordinates)", "lower-right block of the slack of the sampled-data condition",
        shape="(n - n_m, n - n_m)"))
    design_samples: np.ndarray | None = field(default=None, metadata=declared(
        "parameter units", "robust design: the plant parameters (axis 1, the uncertainty box's order) of every plant "
        "(axis 0) the LMIs were imposed for besides the nominal one; absent for a nominal design", shape="(S_d, P)"))
    domain: DomainChoice | None = field(default=None, metadata=declared(
        "-", "how an auto design domain was chosen, with the growth log (absent for an explicit domain)"))
    weight_search: WeightSearch | None = field(default=None, metadata=declared(
        "-", "the search on the x1 weight of W after a failed self-sensed rig-loop check: every candidate and the "
             "chosen scale (absent when not triggered); W above is then the chosen W(s)", "(27)"))

    @property
    def designed(self) -> bool:
        return self.status == DESIGNED

    @property
    def gain(self) -> np.ndarray | None:
        """The gain the certificate is about: K when designed, else the failed candidate."""
        return self.K if self.K is not None else self.K_candidate

    def certificate(self) -> Certificate | None:
        """The certificate to re-verify (None without decision variables)."""
        if self.P1 is None or self.P2 is None or self.Y is None or self.gain is None or self.gamma is None:
            return None
        yd = self.verification.y_dense_mm if self.verification is not None else self.y_grid_mm
        return Certificate(self.P1, self.P2, self.Y, self.gain, float(self.gamma), self.lam, self.W,
                           self.normalisation, self.y_grid_mm, yd, P12=self.P12, Pt=self.Pt, G21=self.G21,
                           G2=self.G2, design_samples=self.design_samples)

    @property
    def y_domain_mm(self) -> tuple[float, float]:
        """Design domain [y_min, y_max] (mm): the ends of the design grid."""
        return float(self.y_grid_mm[0]), float(self.y_grid_mm[-1])

    @property
    def K_element_units(self) -> tuple[str, ...]:
        """Unit of each entry of K: kV^2 per unit of the x_m entry ('kV^2/(mm s)', 'kV^2/mm', ...)."""
        return tuple(f"kV^2/({u})" if " " in u or "/" in u else f"kV^2/{u}" for u in self.state_units)


def grids(spec, domain_mm: tuple[float, float] | None = None,
          grid_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Design grid and verification grid (dense_factor times denser) over the domain: the spec's
    explicit one, or ``domain_mm`` (an auto domain, or a trial of its search)."""
    d = spec.design
    if domain_mm is None:
        if d.y_min_mm is None or d.y_max_mm is None:
            raise ValueError("grids: an auto design domain has no grid before it is chosen; pass domain_mm")
        domain_mm = (float(d.y_min_mm), float(d.y_max_mm))
    n = d.grid_points if grid_points is None else int(grid_points)
    y = np.linspace(domain_mm[0], domain_mm[1], n)
    yd = np.linspace(domain_mm[0], domain_mm[1], n * d.dense_factor)
    return y, yd


def explicit_domain(spec) -> tuple[float, float]:
    """(design.y_min_mm, design.y_max_mm) of a spec with an explicit domain."""
    d = spec.design
    if d.y_min_mm is None or d.y_max_mm is None:
        raise ValueError("explicit_domain: the spec's design domain is auto")
    return float(d.y_min_mm), float(d.y_max_mm)


def model_from_spec(loaded: LoadedSpec) -> tuple[Plant, Profile, ShapingFilter]:
    spec = loaded.spec
    return plant_from_spec(spec.plant), profile_from_spec(spec.profile), shaping_from_spec(spec.shaping)


REACH_TOLERANCE_MM = 0.01
"""A domain within this of the reachable interval holds it: the interval comes from a scan of about
1 um steps, and an auto domain's limit from another scan of the same resolution."""


@dataclass(frozen=True)
class ModelContext:
    """What every design of one spec shares, whatever its domain: the model, the force range and
    the static analysis (computed once)."""

    loaded: LoadedSpec
    plant: Plant
    profile: Profile
    shaping: ShapingFilter
    f_range: tuple[float, float] | None
    scan: tuple[float, float]
    statics: Statics
    fit_range_mm: tuple[float, float] | None


def model_context(loaded: LoadedSpec) -> ModelContext:
    """The model, the experiment's force range and the statics of ``loaded``.

    The scan is :func:`~dea_ic_cli.model.build.static_scan_mm`: the physical model holds for any
    y > 0; an identified polynomial only where it was fitted (its explicit domain, or
    ``plant.identified.fit_range_mm`` for an auto domain).
    """
    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    fit = tuple(spec.plant.identified.fit_range_mm) if spec.plant.kind == "identified" else ()
    fit_range = (float(fit[0]), float(fit[1])) if len(fit) == 2 else None
    scan = static_scan_mm(spec)
    base_dir = loaded.path.parent if loaded.path else None
    f_range = force_range(spec, base_dir)
    statics = statics_from_spec(spec, plant, profile, base_dir)
    return ModelContext(loaded, plant, profile, shaping, f_range, scan, statics, fit_range)


def _domain_warnings(ctx: ModelContext, domain_mm: tuple[float, float]) -> list[str]:
    v_max = ctx.loaded.spec.v_max_kV
    region, reach, f_range = ctx.statics.region, ctx.statics.reachable_mm, ctx.f_range
    out = []
    if region is not None and not region.ok:
        spans = ", ".join(f"{a:.4g}-{b:.4g} N" for a, b in region.offending_ranges())
        out.append(f"the desired profile leaves the achievable region (between the 0 V and "
                   f"{v_max:g} kV static curves) for forces {spans}")
    tol = REACH_TOLERANCE_MM
    if reach is not None and f_range is not None and (reach[0] < domain_mm[0] - tol or reach[1] > domain_mm[1] + tol):
        out.append(f"static equilibria for forces {f_range[0]:.4g}-{f_range[1]:.4g} N and u in "
                   f"[0, {v_max**2:g}] kV^2 span y = {reach[0]:.2f}-{reach[1]:.2f} mm, beyond the design "
                   f"domain [{domain_mm[0]:g}, {domain_mm[1]:g}] mm: the guarantees hold "
                   f"only while y stays in the domain (simulate stops a run that leaves it)")
    return out


def _design_plants(setup: VerificationSetup) -> tuple[list[AugmentedPlant], list[Plant]]:
    """The augmented plants on the design grid the LMIs are imposed for: the nominal one, and for a
    robust design the plant at every design sample (with the plants)."""
    plants = setup.design_plants()
    y = setup.aug_grid.y_mm
    augs = [setup.aug_grid] + [build_augmented(p, setup.profile, setup.shaping, y) for p in plants[1:]]
    return augs, plants


def _problem(norm: Normalisation, augs: list[AugmentedPlant], loops: list[SampledLoop] | None
             ) -> tuple[NormalisedPlant, SampledPlant | None]:
    """The joined normalised plants of every design plant (and their sampled loops)."""
    npl = norm.apply(augs[0])
    for a in augs[1:]:
        npl = npl.joined(norm.apply(a))
    spl = None
    if loops:
        spl = norm.apply_sampled(loops[0])
        for lp in loops[1:]:
            spl = spl.joined(norm.apply_sampled(lp))
    return npl, spl


def _solve_balanced(aug, norm0: Normalisation, lam, W, margin, loops: list[SampledLoop] | None = None):
    """Solve, rescale the solver coordinates by sqrt(diag P), centre there (exact substitution).

    ``aug`` is one AugmentedPlant or a list of them (a robust design: every design plant on the
    same grid); ``loops`` their sampled loops when the sampled-data condition is imposed.

    1. Phase 1 in the normalised coordinates; its answer only sets the scaling (and gamma^2), so it
       is not required to be strictly feasible.  A certified infeasibility ends here.
    2. Phase 2 alone in the balanced coordinates, under GAMMA2_BACKOFF x that gamma^2 (phase 1 would
       only repeat the same optimum: gamma does not depend on the coordinates).
    3. If that gives no validated point: both phases in the balanced coordinates, then both in the
       unbalanced ones.  A certified infeasibility from a validated phase 1 is the result.

    Returns (solution, normalisation it lives in, all attempts, problem-construction seconds).
    """
    augs = aug if isinstance(aug, list) else [aug]
    n_a = augs[0].n_a

    def solve(norm, **kw) -> LmiSolution:
        npl, spl = _problem(norm, augs, loops)
        return solve_lmi(npl, lam, W, margin, sampled=spl, **kw)

    sol0 = solve(norm0, centre=False, validate=False)
    attempts = list(sol0.attempts)
    builds = [sol0.build_s]
    if sol0.outcome != SOLVED or sol0.P1 is None or sol0.P2 is None or sol0.gamma is None:
        return sol0, norm0, attempts, builds
    d0 = np.ones(n_a) if norm0.d is None else norm0.d
    p = np.concatenate([np.diag(sol0.P1), sol0.P2.ravel()])
    if not np.all(p > 0) or not np.all(np.isfinite(p)):
        p = np.ones(n_a)  # an unusable first answer: balance nothing
    ds = None
    if loops and sol0.Pt is not None:
        ds0 = np.ones(sol0.Pt.shape[0] - n_a) if norm0.d_sampled is None else norm0.d_sampled
        q = np.diag(sol0.Pt)[n_a:]
        ds = ds0 * np.sqrt(q) if np.all(q > 0) and np.all(np.isfinite(q)) else ds0
    norm1 = norm0.balanced(d0 * np.sqrt(p), ds)
    sol1 = solve(norm1, g_opt=sol0.gamma**2)
    attempts += sol1.attempts
    builds.append(sol1.build_s)
    if sol1.outcome == SOLVED:
        return sol1, norm1, attempts, builds
    log.info("centring under the first gamma gave no validated point; solving both phases")
    sol1 = solve(norm1)
    attempts += sol1.attempts
    builds.append(sol1.build_s)
    if sol1.outcome in (SOLVED, INFEASIBLE):
        return sol1, norm1, attempts, builds
    log.warning("balanced re-solve ended %s; solving in the unbalanced coordinates", sol1.outcome)
    sol0 = solve(norm0)
    return sol0, norm0, attempts + list(sol0.attempts), builds + [sol0.build_s]


def _diagnose(aug, norm: Normalisation, lam, W, margin) -> tuple[float | None, list[float], str]:
    """For an infeasible problem: the smallest achievable lambda and the grid points that are
    infeasible on their own, turned into advice."""
    npl = norm.apply(aug)
    diag = solve_lmi(npl, lam, W, margin, lam_free=True)
    min_lam = diag.gamma if diag.outcome == SOLVED else None
    idx = np.unique(np.linspace(0, npl.N - 1, min(DIAGNOSIS_POINTS, npl.N)).round().astype(int))
    bad = [float(npl.y_mm[k]) for k in idx if solve_lmi(npl.subset(k), lam, W, margin).outcome == INFEASIBLE]
    parts = []
    if min_lam is not None and min_lam > lam:
        parts.append(f"the smallest lambda achievable on this domain is about {min_lam:.3g} "
                     f"(design.lambda = {lam:.3g}): raise design.lambda, raise shaping.M_s or lower "
                     f"shaping.omega_k_rad_per_s")
    if bad and len(bad) == idx.size:
        parts.append(f"every checked grid point ({len(bad)}) is infeasible on its own, so no domain change helps: "
                     "relax the performance (shaping.M_s up, shaping.omega_k_rad_per_s down, design.lambda up)")
    elif bad:
        parts.append("infeasible even alone at y = " + ", ".join(f"{y:.2f}" for y in bad)
                     + " mm: narrow the domain (design.y_min_mm / y_max_mm) away from these points or relax "
                       "shaping.M_s / shaping.omega_k_rad_per_s")
    elif min_lam is not None and min_lam <= lam:
        parts.append("every checked grid point is feasible alone but no common P1, P2 exists: narrow the "
                     "domain or relax shaping.omega_k_rad_per_s / shaping.M_s")
    if not parts:
        parts.append("relax shaping.M_s, shaping.omega_k_rad_per_s, design.lambda or narrow the domain")
    return min_lam, bad, "; ".join(parts)


@dataclass
class _Synthesis:
    """One synthesis on one domain: the solve, and (when solved) its certificate and verification."""

    sampled: bool
    sol: LmiSolution
    norm: Normalisation
    attempts: list[Attempt]
    builds: list[float]
    cert: Certificate | None = None
    ver: Verification | None = None
    K: np.ndarray | None = None
    K_tilde: np.ndarray | None = None

    @property
    def solved(self) -> bool:
        return self.sol.outcome == SOLVED and self.ver is not None


def _synthesise(setup: VerificationSetup, norm0: Normalisation, W: np.ndarray, sampled: bool) -> _Synthesis:
    """Solve the LMIs for the design plants (with the sampled-data condition when ``sampled``) and
    verify the answer."""
    spec = setup.spec
    lam, margin = spec.design.lambda_, spec.design.lmi_margin
    augs, plants = _design_plants(setup)
    loops = [sampled_loop(p, setup.profile, setup.shaping, setup.aug_grid.y_mm, setup.settings) for p in plants] \
        if sampled else None
    sol, norm, attempts, builds = _solve_balanced(augs, norm0, lam, W, margin, loops)
    out = _Synthesis(sampled, sol, norm, attempts, builds)
    if sol.outcome != SOLVED or sol.P1 is None or sol.P2 is None or sol.Y is None or sol.gamma is None:
        return out
    K_tilde = norm.gain_from_solver(np.linalg.solve(sol.P1, sol.Y))  # (32), solver coordinates
    K = norm.gain_to_physical(K_tilde)
    ds = setup.design_samples
    cert = Certificate(sol.P1, sol.P2, sol.Y, K, float(sol.gamma), lam, W, norm, setup.aug_grid.y_mm,
                       setup.aug_dense.y_mm, Pt=sol.Pt, G21=sol.G21, G2=sol.G2,
                       design_samples=None if ds is None else ds.values)
    out.cert, out.K, out.K_tilde = cert, K, K_tilde
    out.ver = verify_design(setup, cert)
    return out


def _sampled_failures(ver: Verification) -> list[Check]:
    return of_kind(ver.failures(), Kind.SAMPLED_DECAY, Kind.SAMPLED_L2)


def domain_problem(ctx: ModelContext) -> DomainProblem:
    """What the auto domain's search needs from the spec (:class:`.domain.DomainProblem`)."""
    spec = ctx.loaded.spec
    d, f = spec.design, spec.force
    if ctx.f_range is None:
        raise SpecError("design.domain: auto needs the force range of the experiment, and this force input gives "
                        "none here; allowed: design.f_min_N and design.f_max_N, or an explicit domain")
    f_range = (float(min(ctx.f_range)), float(max(ctx.f_range)))
    dp = DomainProblem(ctx.plant, ctx.profile, ctx.shaping, spec.v_max_kV, f.kind, f_range,
                       float(f.frequency_hz) if f.kind == "sine" else None, float(f.amplitude_N), ctx.fit_range_mm,
                       d.search_grid_points, d.grid_points, float(d.domain_gain_limit))
    box = box_from_spec(spec)
    if box is None:
        return dp
    # the operating points the certificate checks over the box (verification's sample; independent of K)
    u = spec.uncertainty
    smp = sample_box(box, u.samples, u.max_vertices, u.seed)
    truths = [plant_at(ctx.plant, box, v) for v in smp.values]
    core = desired_core(dp)
    eq = box_equilibria(truths, ctx.plant, ctx.profile, LoopSettings.from_spec(spec), f_range, core)
    if eq.j_lo < 0:  # no sampled plant has an equilibrium in the scan: the certificate will say so
        return dp
    return dataclasses.replace(dp, box_equilibria_mm=(eq.y_lo_mm, eq.y_hi_mm),
                               box_equilibria_why=(f"sample {eq.j_lo}, {smp.describe(eq.j_lo)}",
                                                   f"sample {eq.j_hi}, {smp.describe(eq.j_hi)}"))


def auto_domain_bounds(loaded: LoadedSpec) -> tuple[tuple[float, float], tuple[float, str], tuple[float, str]]:
    """Where an auto domain's search starts and how far it may grow (rules 1-3 of :mod:`.domain`),
    without designing: (start, (lowest y_min, why), (highest y_max, why)).  Raises the SpecError
    the design would raise (no force range, y*(f) off the actuator or where the plant or the
    profile is not usable)."""
    dp = domain_problem(model_context(loaded))
    core = desired_core(dp)
    lo, lo_why, hi, hi_why = search_limits(dp, core)
    return start_domain(dp, core, lo, hi), (lo, lo_why), (hi, hi_why)


def auto_start_domain(loaded: LoadedSpec) -> tuple[float, float]:
    """The start domain of an auto domain's search (:func:`auto_domain_bounds`)."""
    return auto_domain_bounds(loaded)[0]


def design_from_spec(loaded: LoadedSpec) -> Design:
    """Run the whole synthesis of Sec. III-D/E for ``loaded`` and verify the answer.

    The result also keeps the profile and shaping filter it was made for and the frozen
    closed-loop frequency responses of its gain (:mod:`.frequency`).
    """
    d = _design(loaded)
    plant, profile, shaping = model_from_spec(loaded)
    freq = None if d.gain is None else frozen_frequency_response(plant, profile, shaping, d.gain, d.y_domain_mm)
    return dataclasses.replace(d, profile=profile, shaping=shaping, frequency=freq)


def _design(loaded: LoadedSpec) -> Design:
    """The synthesis of :func:`design_from_spec`, on an explicit or an auto domain.

    An explicit domain is designed once; an auto domain is chosen by :func:`.domain.choose_domain`
    (each trial is a design and a verification on ``design.search_grid_points``) and the final
    design uses ``design.grid_points``.
    """
    t0 = time.perf_counter()
    spec = loaded.spec
    ctx = model_context(loaded)
    d = spec.design
    if d.domain == "explicit":
        return design_on_domain(ctx, explicit_domain(spec), d.grid_points, refine=d.refine, t0=t0,
                                weight_search=d.weight_search)
    dp = domain_problem(ctx)

    def trial(domain, n, final):
        return design_on_domain(ctx, domain, n, refine=d.refine and final, weight_search=d.weight_search and final)

    choice, final = choose_domain(dp, trial)
    warnings = list(final.warnings)
    if final.designed and not choice.holds_transients:
        warnings.append(f"auto domain: the predicted transients ({choice.required_min_mm:.3g}-{choice.required_max_mm:.3g}"
                        f" mm with margin) reach beyond the chosen domain {choice.y_min_mm:.3g}-{choice.y_max_mm:.3g} mm, "
                        f"which the certificate did not let grow further: a run may leave it")
    timings = dict(final.timings_s)
    timings["domain"] = choice.search_s
    timings["total"] = time.perf_counter() - t0
    advice = final.advice
    if not final.designed:
        advice = (f"no auto domain passes: {choice.stop_min}" + (f". {advice}" if advice else "")
                  + "; or give an explicit domain (design.y_min_mm / y_max_mm)")
    return dataclasses.replace(final, domain=choice, warnings=tuple(warnings), timings_s=timings, advice=advice)


def design_on_domain(ctx: ModelContext, domain_mm: tuple[float, float], grid_points: int, refine: bool = False,
                     t0: float | None = None, weight_search: bool = False) -> Design:
    """Synthesise and verify on one domain (:func:`design_from_spec` for an explicit domain, each
    trial of an auto domain's search).

    ``design.formulation``: 'continuous' solves (24), 'sampled' (24) with the sampled-data
    condition; 'auto' solves (24) and, when that gain fails a sampled-data check, solves again with
    the sampled-data condition and keeps that design if it solves.  With ``weight_search``, a solved
    design that fails a self-sensed rig-loop check (and nothing else but the operating point) is
    designed again with W scaled on x1 (:mod:`.weights`; same formulation), and the first candidate
    that passes every check replaces it; otherwise the design stays as it was, with what was tried.
    """
    t0 = time.perf_counter() if t0 is None else t0
    spec = ctx.loaded.spec
    plant, profile, shaping = ctx.plant, ctx.profile, ctx.shaping
    y, yd = grids(spec, domain_mm, grid_points)
    check_plant_on_domain(plant, yd)
    check_profile_on_domain(profile, yd)
    lam, margin, v_max = spec.design.lambda_, spec.design.lmi_margin, spec.v_max_kV
    warnings = _domain_warnings(ctx, (float(y[0]), float(y[-1])))
    statics = ctx.statics

    setup = VerificationSetup.from_spec(spec, plant, profile, shaping, y, yd, ctx.f_range)
    aug, aug_dense = setup.aug_grid, setup.aug_dense
    W = weight_matrix(spec, aug.n_m)
    norm0 = normalisation_for(aug, plant, profile, shaping, v_max)
    structural = structural_infeasibility(aug_dense, lam)
    t_model = time.perf_counter()
    formulation = spec.design.formulation
    if structural is not None:  # decided without a solver: every grid point is infeasible on its own
        return Design(status=DesignStatus.INFEASIBLE, K=None, K_tilde=None, gamma=None, norm_KW=None, P1=None,
                      P2=None, Y=None, verification=None, lam=lam, W=W, normalisation=norm0, y_grid_mm=y, aug=aug,
                      attempts=(), warnings=tuple(warnings), statics=statics,
                      state_names=aug.state_names[:aug.n_m], state_units=aug.state_units[:aug.n_m],
                      timings_s=dict(model=t_model - t0, build=0.0, compile=0.0, solver=0.0, solve=0.0, verify=0.0,
                                     refine=0.0, total=time.perf_counter() - t0),
                      advice=structural[1], infeasible_points_mm=tuple(float(v) for v in y),
                      formulation="sampled" if formulation == "sampled" else "continuous")
    runs, note = _formulate(setup, norm0, W, formulation)
    chosen, search = _with_weight_search(setup, norm0, W, runs, weight_search)
    attempts = [a for r in runs for a in r.attempts]
    sol, norm = chosen.sol, chosen.norm
    W_used = W if chosen.cert is None else chosen.cert.W
    common: dict[str, Any] = dict(lam=lam, W=W_used, normalisation=norm, y_grid_mm=y, aug=aug, attempts=tuple(attempts),
                  warnings=tuple(warnings), statics=statics,
                  state_names=aug.state_names[:aug.n_m], state_units=aug.state_units[:aug.n_m],
                  formulation="sampled" if chosen.sampled else "continuous", formulation_note=note,
                  design_samples=None if setup.design_samples is None else setup.design_samples.values,
                  weight_search=search)
    def timings(refine_s: float = 0.0) -> dict[str, float]:
        return _timings(runs, t0, t_model, refine_s)
    if not chosen.solved or chosen.cert is None or chosen.ver is None or sol.gamma is None:
        min_lam, bad, advice = _unsolved_advice(chosen, setup, attempts, norm0, W, margin)
        return Design(status=DesignStatus(sol.outcome), K=None, K_tilde=None, gamma=None, norm_KW=None, P1=None,
                      P2=None, Y=None, verification=None, timings_s=timings(), advice=advice, min_lambda=min_lam,
                      infeasible_points_mm=tuple(bad), **common)

    ver, cert, K, K_tilde = chosen.ver, chosen.cert, chosen.K, chosen.K_tilde
    assert K is not None and K_tilde is not None  # a solved synthesis has its gain
    status = DESIGNED if ver.passed else VERIFICATION_FAILED
    advice = "" if ver.passed else _failed_advice(ver, setup, note, search)
    result: dict[str, Any] = dict(K=K if ver.passed else None, K_candidate=None if ver.passed else K, K_tilde=K_tilde,
                  gamma=sol.gamma, norm_KW=norm_KW(K_tilde, W_used), P1=sol.P1, P2=sol.P2, Y=sol.Y, verification=ver,
                  Pt=sol.Pt, G21=sol.G21, G2=sol.G2)
    t_ver = time.perf_counter()
    refinement = refine_design(setup, cert) if ver.passed and refine else None
    if refinement is not None and refinement.improved:
        result.update(refined_result(refinement, cert))
    t_ref = time.perf_counter()
    worst_statics, worst_label, worst_warnings = _worst_plant_statics(setup, result["verification"], profile,
                                                                      ctx.f_range, v_max, ctx.scan)
    common["warnings"] = tuple(warnings) + worst_warnings
    return Design(status=status, timings_s=timings(t_ref - t_ver), advice=advice,
                  worst_statics=worst_statics, worst_plant_label=worst_label, refinement=refinement,
                  **result, **common)


def _timings(runs: list[_Synthesis], t0: float, t_model: float, refine_s: float) -> dict[str, float]:
    """Wall times of a design's phases, from ``t0``: model, build, compile, solver, solve, verify, refine, total."""
    attempts = [a for r in runs for a in r.attempts]
    return dict(model=t_model - t0, build=float(sum(b for r in runs for b in r.builds)),
                compile=float(np.nansum([a.compile_s for a in attempts])),
                solver=float(np.nansum([a.solver_s for a in attempts])), solve=float(sum(a.solve_s for a in attempts)),
                verify=float(sum(r.ver.timings_s.get("total", 0.0) for r in runs if r.ver is not None)),
                refine=refine_s, total=time.perf_counter() - t0)


def _formulate(setup: VerificationSetup, norm0: Normalisation, W: np.ndarray,
               formulation: str) -> tuple[list[_Synthesis], str]:
    """The syntheses of ``design.formulation`` (one, or two for 'auto' when the continuous gain
    fails a sampled-data check) and the note that says why a second was run."""
    runs = [_synthesise(setup, norm0, W, sampled=formulation == "sampled")]
    first = runs[0]
    if formulation != "auto" or not first.solved or first.ver is None or not _sampled_failures(first.ver):
        return runs, ""
    failed = _sampled_failures(first.ver)[0].describe().replace(" -> FAILED", "")
    second = _synthesise(setup, norm0, W, sampled=True)
    runs.append(second)
    st = setup.settings
    if second.solved:
        return runs, (f"the continuous design failed the sampled-data check ({failed}): designed again with the "
                      f"sampled-data condition at {st.control_rate_hz:g} Hz with {st.control_delay_samples} "
                      f"period(s) of delay")
    return runs, (f"the continuous design failed the sampled-data check ({failed}), and the sampled-data "
                  f"formulation is {second.sol.outcome.replace('_', ' ')} on this domain")


def _with_weight_search(setup: VerificationSetup, norm0: Normalisation, W: np.ndarray, runs: list[_Synthesis],
                        weight_search: bool) -> tuple[_Synthesis, WeightSearch | None]:
    """The synthesis the design keeps (the last one that solved, else the first), after the weight
    search when it is asked for and its trigger holds; the search's runs are appended to ``runs``."""
    chosen = runs[-1] if runs[-1].solved else runs[0]
    names = list(setup.aug_grid.state_names[:setup.aug_grid.n_m])
    if not (weight_search and WEIGHT_STATE in names and chosen.solved and chosen.ver is not None
            and triggers_search(chosen.ver)):
        return chosen, None
    search, found, ran = _search_weight(setup, norm0, W, names.index(WEIGHT_STATE), chosen)
    runs += ran
    return (found if found is not None else chosen), search


def _unsolved_advice(chosen: _Synthesis, setup: VerificationSetup, attempts: list[Attempt], norm0: Normalisation,
                     W: np.ndarray, margin: float) -> tuple[float | None, list[float], str]:
    """(smallest lambda, infeasible points, advice) of a synthesis that did not solve."""
    st = setup.settings
    if chosen.sol.outcome != INFEASIBLE:
        tried = "; ".join(f"{a.solver} [{a.settings}] -> {a.status}" for a in attempts)
        return None, [], (f"no solver reached an answer (tried: {tried}); try a coarser or finer grid "
                          f"(design.grid_points), a narrower domain, or a larger design.lmi_margin")
    if chosen.sampled:
        return None, [], (f"the sampled-data condition at {st.control_rate_hz:g} Hz with {st.control_delay_samples} "
                          f"period(s) of delay cannot hold together with (24) on this domain: narrow the domain, "
                          f"lower shaping.omega_k_rad_per_s, raise design.lambda, or raise simulation.control_rate_hz")
    return _diagnose(setup.aug_grid, norm0, setup.spec.design.lambda_, W, margin)


def _failed_advice(ver: Verification, setup: VerificationSetup, note: str, search: WeightSearch | None) -> str:
    """The advice of a solved design that failed its verification, with the formulation's note and
    what the weight search tried."""
    advice = advice_for(ver, setup)
    if note:
        advice += f". Formulation (auto): {note}"
    if search is not None:
        advice += f". {search.explain()}"
    return advice


def _search_weight(setup: VerificationSetup, norm0: Normalisation, W: np.ndarray, i_w: int,
                   start: _Synthesis) -> tuple[WeightSearch, _Synthesis | None, list[_Synthesis]]:
    """The weight search of :mod:`.weights` from the failed synthesis ``start``: each candidate is a
    synthesis with W(s) in the same formulation, verified in full.  Returns the record, the chosen
    synthesis (None when none passed) and every synthesis it ran (their solver attempts and
    verification times count in the design's)."""
    ran: list[_Synthesis] = []

    def evaluate(s: float) -> tuple[_Synthesis, WeightStep]:
        r = _synthesise(setup, norm0, scaled_weight(W, i_w, s), sampled=start.sampled)
        ran.append(r)
        if not r.solved or r.ver is None or r.K_tilde is None or r.sol.gamma is None:
            return r, WeightStep(s, str(r.sol.outcome), float("nan"), float("nan"), float("inf"), False,
                                 f"not solved ({r.sol.outcome})")
        v = r.ver
        fails = "; ".join(c.name for c in v.failures())
        return r, WeightStep(s, str(DESIGNED if v.passed else VERIFICATION_FAILED), float(r.sol.gamma),
                             norm_KW(r.K_tilde, W), rig_shortfall(v), bool(v.passed), fails)

    assert start.ver is not None  # the caller searches only from a verified failure
    search, found = search_weight(WEIGHT_STATE, start.ver, evaluate)
    return search, found, ran


def refine_design(setup: VerificationSetup, cert: Certificate) -> Refinement:
    """Refine a verified LMI certificate on the BMI (19)-(20) (:func:`refine.refine_bmi`); every
    iterate is checked by :func:`verify_design` with its own full-P certificate, over the robust
    design's plant samples too (``cert.design_samples``): the BMI is solved for the nominal plant
    alone, and an iterate is kept only if (19) also holds at the plants the LMIs were imposed for,
    which ``dea-ic verify`` checks again on the stored design.

    Parameters
    ----------
    setup : VerificationSetup
        What the certificate is checked on (plant, grids, loop settings, plant sample).
    cert : Certificate
        The verified LMI design (22), (32), in its solver coordinates.
    """
    aug = setup.aug_grid
    norm = cert.normalisation
    m = aug.n_m

    def check(P, K_hat, gamma):
        P1, P2, P12 = P[:m, :m], P[m:, m:], P[:m, m:]
        K = norm.gain_to_physical(norm.gain_from_solver(K_hat))
        c = Certificate(P1, P2, K_hat @ P1, K, float(gamma), cert.lam, cert.W, norm, cert.y_grid_mm, cert.y_dense_mm,
                        P12=P12, design_samples=cert.design_samples)  # (23): Y = K P1
        v = verify_design(setup, c)
        return v.passed, v

    P0 = np.zeros((aug.n_a, aug.n_a))
    P0[:m, :m], P0[m:, m:] = cert.P1, cert.P2  # (22): the LMI certificate is a feasible point of (19)
    K0 = np.linalg.solve(cert.P1, cert.Y)  # (32), solver coordinates
    margin = setup.spec.design.lmi_margin
    return refine_bmi(norm.apply(aug), P0, K0, cert.lam, cert.W, margin, check, npl_dense=norm.apply(setup.aug_dense))


def refined_result(r: Refinement, cert: Certificate) -> dict:
    """The Design fields of an improved refinement (gain, certificate, its verification)."""
    m = r.K_hat.size
    P1 = r.P[:m, :m]
    norm = cert.normalisation
    K_tilde = norm.gain_from_solver(r.K_hat)
    return dict(K=norm.gain_to_physical(K_tilde), K_tilde=K_tilde, gamma=r.gamma, norm_KW=norm_KW(K_tilde, cert.W),
                P1=P1, P2=r.P[m:, m:], Y=r.K_hat @ P1, P12=r.P[:m, m:], verification=r.verification,
                Pt=None, G21=None, G2=None)  # the refined certificate is (19) alone; the loops are verified


def structural_infeasibility(aug_dense: AugmentedPlant, lam: float) -> tuple[float, str] | None:
    """(|D_f,a|, advice) when lambda cannot exceed the feedthrough |D_f,a| of (15), a lower bound
    of every achievable lambda.

    The lower-right block [[-I, D_f,a^T], [D_f,a, -lambda^2 I]] of (24) is negative definite only
    if lambda > |D_f,a(y)|, and ||T_fz||_inf >= |D_f,a| for every K (the feedthrough does not
    depend on K).  For Table I rows 1-2, D_f,a = (k*/M_s)(1/k*) = 1/M_s: lambda <= 1/M_s is
    infeasible whatever the grid.  Decided before any solver runs.
    """
    d = float(np.max(np.abs(aug_dense.D_fa)))
    if lam > d:
        return None
    return d, (f"design.lambda = {lam:g} is not above the shaping filter's own feedthrough |D_f,a| = {d:.4g} "
               f"(1/M_s for this profile), so (24) cannot hold for any K, on any grid: raise design.lambda above "
               f"{d:.4g} or raise shaping.M_s above {1.0 / lam:.4g}")


def _worst_plant_statics(setup: VerificationSetup, ver: Verification, profile: Profile, f_range, v_max: float,
                         scan) -> tuple[Statics | None, str, tuple[str, ...]]:
    """(statics, label, warnings) of the worst-case plant sample: its curves, equilibria, unstable
    bands and achievable region (Fig. 2(d), 3); (None, '', ()) without an uncertainty section."""
    smp = setup.samples
    if ver.worst_sample is None or smp is None:
        return None, "", ()
    j = ver.worst_sample
    label = f"plant sample {j} ({smp.describe(j)})"
    st = static_analysis(plant_at(setup.plant, smp.box, smp.values[j]), profile, v_max, scan, f_range,
                         probe_kV=probe_headroom_kV(setup.spec))
    warnings: tuple[str, ...] = ()
    if st.region is not None and not st.region.ok:
        spans = ", ".join(f"{a:.4g}-{b:.4g} N" for a, b in st.region.offending_ranges())
        warnings = (f"for the worst-case {label} the desired profile leaves the achievable region for forces "
                    f"{spans}",)
    return st, label, warnings


def _fmt_check(c: Check) -> str:
    return c.describe().replace(" -> FAILED", "")


@dataclass
class _Advice:
    """The reasons (the first binds) and the changes of a failed verification's advice."""

    reasons: list[str] = field(default_factory=list)
    changes: list[str] = field(default_factory=list)

    def want(self, *items: str) -> None:
        self.changes.extend(i for i in items if i not in self.changes)


SMALLER_GAIN = ("narrow the design domain (design.y_min_mm / y_max_mm; the secant a21 ~ 1/y makes the gain grow "
                "as y_min falls)", "lower shaping.omega_k_rad_per_s", "raise design.lambda",
                "weight the gain more (design.W)")
"""The changes that ask for a smaller gain."""


def advice_for(ver: Verification, setup: VerificationSetup) -> str:
    """The failing checks, why they fail (the first reason binds) and what to change."""
    fails = ver.failures()
    adv = _Advice()
    _certificate_advice(fails, adv)
    _loop_advice(ver, setup, fails, adv)
    _operating_advice(ver, setup, fails, adv)
    _box_advice(ver, setup, fails, adv)
    reasons, changes = adv.reasons, adv.changes
    head = "verification failed: " + "; ".join(_fmt_check(c) for c in fails)
    why = (". Binding: " + reasons[0] + (". Also: " + "; ".join(reasons[1:]) if len(reasons) > 1 else "")) \
        if reasons else ""
    return head + why + (". Change: " + "; ".join(changes) if changes else "")


def _certificate_advice(fails: list[Check], adv: _Advice) -> None:
    """Reasons from the certificate's own checks: the stored K, the LMIs at and between the grid points."""
    def has(*kinds, scopes=None):
        return bool(of_kind(fails, *kinds, scopes=scopes))

    if has(Kind.K32):
        adv.reasons.append("the stored K is not the gain the decision variables certify (altered file or foreign writer)")
        adv.want("re-run 'dea-ic design'")
    if has(Kind.LMI24, Kind.BMI19, scopes=[Scope.DESIGN_GRID]) or has(Kind.P_MIN, Kind.P1_MIN, Kind.P2_MIN, Kind.LMI27):
        adv.reasons.append("the solver's answer violates the LMIs at the design grid itself: a numerical failure of the "
                           "solver, not a property of the spec")
        adv.want("try another design.grid_points or a larger design.lmi_margin", "relax the spec (shaping.M_s up, "
                 "shaping.omega_k_rad_per_s down, design.lambda up)")
    elif has(Kind.LMI24, Kind.BMI19, Kind.SPECTRAL_ABSCISSA, Kind.HINF, scopes=[Scope.DENSE_GRID]):
        adv.reasons.append("(24) holds on the design grid but not between its points")
        adv.want("increase design.grid_points")


def _loop_advice(ver: Verification, setup: VerificationSetup, fails: list[Check], adv: _Advice) -> None:
    """Reasons from the sampled-data and the self-sensed rig loops."""
    st = setup.settings
    fastest = float(np.abs(ver.poles_dense).max())
    sampled = of_kind(fails, Kind.SAMPLED_LMI, Kind.SAMPLED_DECAY, Kind.SAMPLED_L2)
    rig = of_kind(fails, Kind.RIG_DECAY)
    noise = of_kind(fails, Kind.RIG_NOISE)
    if sampled:
        c = sampled[0]
        adv.reasons.append(f"the loop is too fast for control at {st.control_rate_hz:g} Hz with "
                           f"{st.control_delay_samples} period(s) of computation delay ({_fmt_check(c)}; fastest "
                           f"continuous closed-loop pole {fastest:.3g} rad/s = {fastest * st.Tc_s:.2f} rad per control "
                           f"period)")
        adv.want(*SMALLER_GAIN, "raise simulation.control_rate_hz or lower simulation.control_delay_samples")
    if rig:
        c = rig[0]
        rt_dense = ver.rig_true_feedback_decay_dense
        rt = (None if rt_dense is None else float(rt_dense.max())) if c.scope is not Scope.BOX_SAMPLES \
            else ver.uncertain_rig_true_feedback_decay
        if rt is not None and rt <= ver.decay_limit_per_s:
            adv.reasons.append(f"the self-sensing breaks the loop ({_fmt_check(c)}): fed the true displacement the "
                               f"same rig loop decays (slowest {rt:.3g} 1/s), with the self-sensing chain "
                               f"(RLS memory {st.T_s / max(1e-12, 1 - st.forgetting) * 1e3:.3g} ms, latency "
                               f"{st.rls_latency_samples} samples, observer {st.observer_hz:g} Hz) it does not; a gain "
                               f"too fast for its sensing is the usual cause, but a slow mode that the observer's "
                               f"nominal model lets grow can need more feedback on the sensed displacement instead "
                               f"(design.weight_search tries the x1 weight of W both ways)")
            adv.want(*SMALLER_GAIN, "or ask less of the sensing: lower simulation.control_delay_samples, a faster RLS "
                                    "estimate (sensing.forgetting lower)")
        else:
            adv.reasons.append(f"the rig loop (Linear Actuator 2 through the load cell, force loop, computation delay "
                               f"{st.control_delay_samples}) is unstable or too slow with this gain ({_fmt_check(c)})")
            adv.want(*SMALLER_GAIN, "lower simulation.control_delay_samples")
    if noise and not (rig and not np.isfinite(noise[0].value)):
        c = noise[0]
        adv.reasons.append(f"the gain is too large for the measurement noise: it drives u with an RMS of {c.value:.3g} "
                           f"of the actuation range (limit {c.limit:g}) at y = {c.where_y_mm:.2f} mm")
        adv.want(*SMALLER_GAIN)


def _operating_advice(ver: Verification, setup: VerificationSetup, fails: list[Check], adv: _Advice) -> None:
    """Reasons from the static operating points."""
    st = setup.settings
    op_dom = of_kind(fails, Kind.OP_DOMAIN)
    op_u = of_kind(fails, Kind.OP_HEADROOM)
    if op_dom:
        c = op_dom[0]
        adv.reasons.append(f"for a constant force the loop settles outside the design domain ({_fmt_check(c)}, y* "
                           f"the desired displacement): the integral action holds the estimate on the desired curve, "
                           f"and the true actuator sits where that estimate is read (the nominal calibration Ce(y) "
                           f"inverted on this plant's Ce, the observer's static offset)")
        adv.want("widen the design domain (design.y_min_mm / y_max_mm) around the true equilibria",
                 "narrow the force range or move the profile (profile.y0_star_mm, k_star) further inside the domain")
    if op_u:
        c = op_u[0]
        adv.reasons.append(f"the u that holds the loop's equilibrium leaves less than the noise margin to the actuation "
                           f"range ({_fmt_check(c)}): u would sit at a limit and the integral action would wind up")
        adv.want("narrow the force range or move the profile (profile.y0_star_mm, k_star) so that the desired curve keeps "
                 "away from the 0 V and v_max static curves", "raise v_max_kV", "lower the measurement noise or the gain")
    op_err = of_kind(fails, Kind.OP_STATIC_ERROR)
    if op_err:
        c = op_err[0]
        at = ""
        if ver.op_f_N is not None and ver.op_y_star_mm is not None and c.where_y_mm is not None:
            k = int(np.argmin(np.abs(np.asarray(ver.op_y_star_mm) - c.where_y_mm)))
            at = f" at f = {float(ver.op_f_N[k]):.4g} N"
        adv.reasons.append(f"for a constant force the self-sensed loop rests off the desired curve ({_fmt_check(c)}{at}, "
                           f"y* the desired displacement): "
                           f"the offset alone keeps e_i outside a settling band that narrow, so a step never settles; the "
                           f"integral action holds the estimate "
                           f"on y*(f), and the true actuator sits where that estimate is produced (the nominal "
                           f"calibration Ce(y) read on this plant's Ce, the observer's static offset)")
        if st.velocity_estimator == "observer":
            adv.want("use sensing.velocity_estimator: derivative (unit static gain: no observer offset)")
        adv.want("if the experiment tolerates the offset, raise design.static_error_max_mm")


def _box_advice(ver: Verification, setup: VerificationSetup, fails: list[Check], adv: _Advice) -> None:
    """The worst plant sample, when a check over the box fails."""
    if any(c.scope is Scope.BOX_SAMPLES for c in fails) and ver.worst_sample is not None and setup.samples is not None:
        if setup.design_samples is None:
            carrier = "the design for the nominal plant does not carry it"
            adv.want("design over the box (uncertainty.design: robust)")
        else:
            carrier = (f"the robust design (the LMIs at {setup.design_samples.values.shape[0]} design plant samples "
                       f"besides the nominal plant) does not carry it either")
        adv.reasons.append(f"worst-case plant: sample {ver.worst_sample} ({setup.samples.describe(ver.worst_sample)}); "
                           f"{carrier}")
        adv.want("narrow the uncertainty ranges or the design domain")


def reverify(loaded: LoadedSpec, certificate: Certificate, uncertainty: bool = True) -> Verification:
    """Re-run every verification check of a stored certificate, without a solver.

    The plant, the augmented matrices and the loop settings are rebuilt from the stored spec text
    on the design grid and on the dense grid; the decision variables and K come from ``certificate``.
    """
    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    c = certificate
    if spec.design.domain == "explicit":
        y, yd = grids(spec)
    else:  # an auto domain: the ends the design chose, the spec's grid
        y_c = np.asarray(c.y_grid_mm, dtype=float)
        y, yd = grids(spec, (float(y_c[0]), float(y_c[-1])), y_c.size)
    setup = VerificationSetup.from_spec(spec, plant, profile, shaping, y, yd,
                                        force_range(spec, loaded.path.parent if loaded.path else None))

    def arr(a):
        return None if a is None else np.asarray(a, dtype=float)
    cert = Certificate(np.asarray(c.P1, dtype=float), np.asarray(c.P2, dtype=float), np.asarray(c.Y, dtype=float),
                       np.asarray(c.K, dtype=float), float(c.gamma), float(c.lam), np.asarray(c.W, dtype=float),
                       c.normalisation, y, yd, P12=arr(c.P12), Pt=arr(c.Pt), G21=arr(c.G21), G2=arr(c.G2),
                       design_samples=arr(c.design_samples))
    return verify_design(setup, cert, uncertainty=uncertainty)
