"""From a parsed spec to a verified interaction-control gain: grid, augmented plant (13),
LMI problem (24), (27), K = Y P1^-1 (32), independent verification.

Outcomes (:class:`DesignStatus`): 'designed' (solved and every verification check passed),
'infeasible' (the solver certified infeasibility; ``advice`` says what binds),
'numerically_unsolved' (no solver on the ladder reached an answer), and
'verification_failed' (an answer that did not pass the NumPy checks; never reported as a success).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from ..declare import declared
from ..model.augmented import AugmentedPlant, build_augmented
from ..model.build import (
    check_plant_on_domain,
    check_profile_on_domain,
    plant_from_spec,
    profile_from_spec,
    shaping_from_spec,
    weight_matrix,
)
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..model.statics import Statics, static_analysis
from ..spec import ForceSpec, LoadedSpec, read_force_csv
from .conditions import Normalisation, normalisation_for
from .lmi import INFEASIBLE, SOLVED, Attempt, solve_lmi
from .verify import Verification, verify_design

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
        "kV^2 per unit of each x_m entry (K_element_units)", "physical gain of u = -K x_m", "(18), (32)",
        shape="(n_m,)"))
    K_tilde: np.ndarray | None = field(metadata=declared(
        "-", "gain in normalised coordinates (the one W weighs)", "(27), (28)", shape="(n_m,)"))
    gamma: float | None = field(metadata=declared("-", "certified bound on ||K~ W||", "(27), (28)"))
    norm_KW: float | None = field(metadata=declared("-", "actual ||K~ W||", "(28)"))
    lam: float = field(metadata=declared("- (N/N)", "L2-gain bound lambda of f -> z", "(24)"))
    W: np.ndarray = field(metadata=declared(
        "-", "weight of the gain in normalised coordinates", "(27)", shape="(n_m, n_m)"))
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
        "s", "'build' (grids, NumPy bases, cvxpy problem objects), 'compile' (cvxpy canonicalisation), 'solver' "
        "(time the solvers report), 'solve' (wall time of all solve calls, includes 'compile'), 'verify', 'total'",
        volatile=True))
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

    @property
    def designed(self) -> bool:
        return self.status == DESIGNED

    @property
    def y_domain_mm(self) -> tuple[float, float]:
        """Design domain [y_min, y_max] (mm): the ends of the design grid."""
        return float(self.y_grid_mm[0]), float(self.y_grid_mm[-1])

    @property
    def K_element_units(self) -> tuple[str, ...]:
        """Unit of each entry of K: kV^2 per unit of the x_m entry ('kV^2/(mm s)', 'kV^2/mm', ...)."""
        return tuple(f"kV^2/({u})" if " " in u or "/" in u else f"kV^2/{u}" for u in self.state_units)


def nominal_force_range(force: ForceSpec, base_dir=None) -> tuple[float, float] | None:
    """Force range implied by the force input; for csv the range of the file's forces (its path
    relative to ``base_dir``), None if there is no file to read."""
    if force.kind == "sine":
        return force.mean_N - force.amplitude_N, force.mean_N + force.amplitude_N
    if force.kind == "am_square":
        return min(force.low_N, force.high_N), max(force.low_N, force.high_N)
    if force.kind in ("steps", "ramp"):
        fs = [p[1] for p in force.points]
        return float(min(fs)), float(max(fs))
    if force.kind == "csv" and force.path and (base_dir is not None or Path(force.path).is_absolute()):
        _, f = read_force_csv(force.path, base_dir)
        return float(f.min()), float(f.max())
    return None


def grids(spec) -> tuple[np.ndarray, np.ndarray]:
    """Design grid and verification grid (dense_factor times denser) over the domain."""
    d = spec.design
    y = np.linspace(d.y_min_mm, d.y_max_mm, d.grid_points)
    yd = np.linspace(d.y_min_mm, d.y_max_mm, d.grid_points * d.dense_factor)
    return y, yd


def model_from_spec(loaded: LoadedSpec) -> tuple[Plant, Profile, ShapingFilter]:
    spec = loaded.spec
    return plant_from_spec(spec.plant), profile_from_spec(spec.profile), shaping_from_spec(spec.shaping)


def _solve_balanced(aug, norm0: Normalisation, lam, W, margin):
    """Solve, rescale the solver coordinates by sqrt(diag P), solve again (exact substitution).

    Returns (solution, normalisation it lives in, all attempts, problem-construction seconds).
    """
    sol0 = solve_lmi(norm0.apply(aug), lam, W, margin, centre=False)
    attempts = list(sol0.attempts)
    builds = [sol0.build_s]
    if sol0.outcome != SOLVED or sol0.P1 is None or sol0.P2 is None:
        return sol0, norm0, attempts, builds
    d0 = np.ones(aug.n_a) if norm0.d is None else norm0.d
    d = d0 * np.sqrt(np.concatenate([np.diag(sol0.P1), sol0.P2.ravel()]))
    norm1 = norm0.balanced(d)
    sol1 = solve_lmi(norm1.apply(aug), lam, W, margin)
    attempts += sol1.attempts
    builds.append(sol1.build_s)
    if sol1.outcome == SOLVED:
        return sol1, norm1, attempts, builds
    log.warning("balanced re-solve ended %s; centring the first solution", sol1.outcome)
    sol0 = solve_lmi(norm0.apply(aug), lam, W, margin)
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


def design_from_spec(loaded: LoadedSpec) -> Design:
    """Run the whole synthesis of Sec. III-D/E for ``loaded`` and verify the answer."""
    t0 = time.perf_counter()
    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    y, yd = grids(spec)
    check_plant_on_domain(plant, yd)
    check_profile_on_domain(profile, yd)
    lam, margin, v_max = spec.design.lambda_, spec.design.lmi_margin, spec.v_max_kV

    warnings: list[str] = []
    # the physical model holds for any y > 0; an identified polynomial only where it was fitted
    if plant.kind == "identified":
        scan = (spec.design.y_min_mm, spec.design.y_max_mm)
    else:
        scan = (min(0.05, spec.design.y_min_mm), max(6.0, spec.design.y_max_mm))
    f_lo, f_hi = spec.design.f_min_N, spec.design.f_max_N
    base_dir = loaded.path.parent if loaded.path else None
    f_range = (f_lo, f_hi) if f_lo is not None and f_hi is not None else nominal_force_range(spec.force, base_dir)
    statics = static_analysis(plant, profile, v_max, scan, f_range)
    region, reach = statics.region, statics.reachable_mm
    if region is not None and not region.ok:
        spans = ", ".join(f"{a:.4g}-{b:.4g} N" for a, b in region.offending_ranges())
        warnings.append(f"the desired profile leaves the achievable region (between the 0 V and "
                        f"{v_max:g} kV static curves) for forces {spans}")
    if reach is not None and f_range is not None and (reach[0] < spec.design.y_min_mm
                                                      or reach[1] > spec.design.y_max_mm):
        warnings.append(f"static equilibria for forces {f_range[0]:.4g}-{f_range[1]:.4g} N and u in "
                        f"[0, {v_max**2:g}] kV^2 span y = {reach[0]:.2f}-{reach[1]:.2f} mm, beyond the design "
                        f"domain [{spec.design.y_min_mm:g}, {spec.design.y_max_mm:g}] mm: the guarantees hold "
                        f"only while y stays in the domain (simulate stops a run that leaves it)")

    aug = build_augmented(plant, profile, shaping, y)
    aug_dense = build_augmented(plant, profile, shaping, yd)
    W = weight_matrix(spec, aug.n_m)
    norm0 = normalisation_for(aug, plant, profile, shaping, v_max)
    t_build = time.perf_counter()
    sol, norm, attempts, builds = _solve_balanced(aug, norm0, lam, W, margin)
    t_solve = time.perf_counter()

    common = dict(lam=lam, W=W, normalisation=norm, y_grid_mm=y, aug=aug, attempts=tuple(attempts),
                  warnings=tuple(warnings), statics=statics,
                  state_names=aug.state_names[:aug.n_m], state_units=aug.state_units[:aug.n_m])
    setup_s = t_build - t0 + sum(builds)

    def timings(verify_s: float) -> dict[str, float]:
        return dict(build=setup_s, compile=float(np.nansum([a.compile_s for a in attempts])),
                    solver=float(np.nansum([a.solver_s for a in attempts])), solve=float(sum(a.solve_s for a in attempts)),
                    verify=verify_s, total=time.perf_counter() - t0)
    if sol.outcome != SOLVED:
        if sol.outcome == INFEASIBLE:
            min_lam, bad, advice = _diagnose(aug, norm0, lam, W, margin)
        else:
            min_lam, bad = None, []
            tried = "; ".join(f"{a.solver} [{a.settings}] -> {a.status}" for a in attempts)
            advice = (f"no solver reached an answer (tried: {tried}); try a coarser or finer grid "
                      f"(design.grid_points), a narrower domain, or a larger design.lmi_margin")
        return Design(status=DesignStatus(sol.outcome), K=None, K_tilde=None, gamma=None, norm_KW=None, P1=None, P2=None,
                      Y=None, verification=None, timings_s=timings(0.0), advice=advice, min_lambda=min_lam,
                      infeasible_points_mm=tuple(bad), **common)

    K_tilde = norm.gain_from_solver(sol.K_hat)
    K = norm.gain_to_physical(K_tilde)
    ver = verify_design(aug, aug_dense, norm, sol.P1, sol.P2, sol.Y, K, sol.gamma, lam, W)
    t_ver = time.perf_counter()
    status = DESIGNED if ver.passed else VERIFICATION_FAILED
    advice = ""
    if not ver.passed:
        advice = ("verification failed (" + "; ".join(c.describe() for c in ver.failures())
                  + "): increase design.grid_points so the LMI holds between grid points, or relax the spec")
    return Design(status=status, K=K, K_tilde=K_tilde, gamma=sol.gamma,
                  norm_KW=float(np.linalg.norm(K_tilde @ W, 2)), P1=sol.P1, P2=sol.P2, Y=sol.Y,
                  verification=ver, timings_s=timings(t_ver - t_solve), advice=advice, **common)


def reverify(loaded: LoadedSpec, normalisation: Normalisation, P1, P2, Y, K, gamma: float, lam: float,
             W) -> Verification:
    """Re-run every verification check of a stored certificate, without a solver.

    The plant and the augmented matrices are rebuilt from the stored spec text on the design grid
    and on the dense grid; the decision variables come from the stored design.
    """
    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    y, yd = grids(spec)
    aug = build_augmented(plant, profile, shaping, y)
    aug_dense = build_augmented(plant, profile, shaping, yd)
    return verify_design(aug, aug_dense, normalisation, np.asarray(P1), np.asarray(P2), np.asarray(Y),
                         np.asarray(K), float(gamma), float(lam), np.asarray(W))
