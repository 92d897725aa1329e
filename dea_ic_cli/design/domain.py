"""The design domain chosen for the user (``design.domain: auto``).

The LMIs (24) are imposed on a grid of y, and the domain decides the gain: the secant a21 ~ 1/y
makes the gain grow fast as y_min falls, and a gain the self-sensed loop cannot carry fails the
loop certificate.  A domain too narrow, on the other hand, lets the transients of the experiment
leave it (the emulation then stops the run) and leaves static equilibria outside the guarantees.
:func:`choose_domain` picks the domain from the statics, the force range and the profile, and
then lets the loop certificate decide how far it may grow.

Rule
----
1. **Desired displacements.** y*(f) (2), (9) over the force range [f_min, f_max] of the
   experiment (the force input, or ``design.f_min_N`` / ``f_max_N``): the core [y*_lo, y*_hi].
2. **Limits.** The domain never leaves the largest interval around the core where the plant and
   the profile are usable (b21 > 0, a33 < 0, Ce > 0, Re > 0; k*(y) > 0 and the desired force
   falling with y), the reachable interval of Sec. III-B (every static equilibrium for the force
   range and u in [0, v_max^2]: beyond it the actuator cannot rest), the fitted range of an
   identified plant, and ``AUTO_Y_FLOOR_MM``.
3. **Start.** The core widened by ``AUTO_MIN_MARGIN_MM`` on each side: the narrowest domain that
   holds y*(f).  With an uncertainty box, the core also takes in the true static equilibria of
   every plant of the verification's sample over the force range (rig and ideal mode,
   :func:`~.operating.box_equilibria`: the operating point the certificate checks, which does not
   depend on K), so that the start can pass the operating-point check of the box.  It must pass
   the loop certificate; if it does not, no domain is chosen.
4. **Transient margin.** From the chosen design, the excursion of the continuous closed loop
   (15) + (18) beyond y*(f): for a sine force the steady-state amplitude of the frozen loop beyond
   the desired one; for every other force the response of the quasi-LPV loop (the nonlinear plant)
   to a step over the whole force range, up and down (the msd spike, the AM steps; conservative
   for ramps and recordings), with the desired msd's own overshoot.  The domain should hold
   y*(f) widened by ``TRANSIENT_SAFETY`` times these excursions (at least ``AUTO_MIN_MARGIN_MM``);
   if the certificate stops the growth short of it, a warning says so.
5. **Growth.** Each end in turn moves outwards by a step (``GROW_STEP_MM`` at first, doubled after a
   pass, halved after a failure) while the trial design on ``design.search_grid_points`` passes
   every check of the certificate and its ||K~ W|| stays within ``design.domain_gain_limit``
   times the start domain's (the wider the domain, the larger the gain -- the secant a21 ~ 1/y
   -- and the more self-sensing noise the loop feeds back: the certificate bounds that noise,
   the budget keeps the emulated settling close to the narrow domain's); an end stops at its
   limit or when its step falls below ``GROW_MIN_STEP_MM``, and the reason is recorded (which
   check failed, where, or the gain).
6. **Final design** on ``design.grid_points``; should it fail (the finer grid can differ from the
   search grid), the domain steps back through the accepted trials until one passes.

Every trial is recorded (:class:`DomainTrial`) in ``Design.domain``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np

from ..declare import declared
from ..errors import SpecError
from ..model.augmented import build_augmented
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..model.statics import desired_displacement, reachable_interval


class Trial(Protocol):
    """What the search reads of a design it tried (``synthesis.Design`` has it)."""

    @property
    def designed(self) -> bool: ...

    @property
    def status(self) -> Any: ...

    @property
    def advice(self) -> str: ...

    @property
    def verification(self) -> Any: ...

    @property
    def gamma(self) -> float | None: ...

    @property
    def norm_KW(self) -> float | None: ...

    @property
    def gain(self) -> np.ndarray | None: ...


D = TypeVar("D", bound=Trial)

AUTO_MIN_MARGIN_MM = 0.05
"""Smallest margin on each side of y*(f): a few times the self-sensing noise (6-18 um RMS on the
shipped specs), so that noise alone does not leave the domain."""

TRANSIENT_SAFETY = 1.5
"""The domain should hold this many times the predicted transient excursion: the prediction is
the continuous loop with exact feedback, and sampling, delay, the rig's force loop and the sensing
add to it."""

GROW_STEP_MM = 0.2
"""First step of each end; doubled after a passing trial, halved after a failing one."""

GROW_MIN_STEP_MM = 0.05
"""An end stops growing when its step falls below this (the resolution of the chosen domain)."""

AUTO_Y_FLOOR_MM = 0.2
"""Lowest y_min an auto domain takes: y -> 0 is the flat membrane, where the secant a21 ~ 1/y
and the capacitance slope dCe/dy = 0 make the model and the self-sensing singular."""

AUTO_Y_CEILING_MM = 10.0
"""Highest y_max an auto domain takes (the reference actuator strokes a few mm)."""

LIMIT_SCAN_POINTS = 4001
"""Resolution of the scan for the usable interval of the plant and the profile."""

MAX_TRIALS = 40
"""Most trial designs of one search (each a design and a verification on the search grid)."""


@dataclass(frozen=True)
class DomainTrial:
    """One trial design of the domain search (a row of the growth log)."""

    y_min_mm: float = field(metadata=declared("mm", "lower end of the trial domain"))
    y_max_mm: float = field(metadata=declared("mm", "upper end of the trial domain"))
    move: str = field(metadata=declared(
        "-", "what the trial tried: 'start', 'lower' or 'upper' (one end moved out), 'final' (the spec's grid on "
             "the chosen domain) or 'retreat' (a final design on an earlier domain)"))
    grid_points: int = field(metadata=declared("-", "design grid of the trial"))
    passed: bool = field(metadata=declared("-", "designed and every check of the certificate passed"))
    status: str = field(metadata=declared("-", "design status of the trial"))
    binding: str = field(metadata=declared("-", "the first failing check or the reason ('' when passed)"))
    where_y_mm: float = field(metadata=declared("mm", "where the binding check is worst (nan: global or passed)"))
    gamma: float = field(metadata=declared("-", "gamma of the trial design (nan: none)", "(27)"))
    norm_KW: float = field(metadata=declared("-", "||K~ W|| of the trial design (nan: none)", "(28)"))
    seconds: float = field(metadata=declared("s", "wall time of the trial", volatile=True))


@dataclass(frozen=True)
class DomainChoice:
    """How an auto domain was chosen (:func:`choose_domain`); every field declares its units."""

    y_min_mm: float = field(metadata=declared("mm", "lower end of the chosen domain"))
    y_max_mm: float = field(metadata=declared("mm", "upper end of the chosen domain"))
    f_min_N: float = field(metadata=declared("N", "lowest force of the experiment's range"))
    f_max_N: float = field(metadata=declared("N", "highest force of the experiment's range"))
    y_star_min_mm: float = field(metadata=declared("mm", "lowest desired displacement y*(f) over the force range",
                                                   "(2), (9)"))
    y_star_max_mm: float = field(metadata=declared("mm", "highest desired displacement y*(f) over the force range",
                                                   "(2), (9)"))
    start_min_mm: float = field(metadata=declared("mm", "lower end of the start domain (core + minimum margin)"))
    start_max_mm: float = field(metadata=declared("mm", "upper end of the start domain"))
    limit_min_mm: float = field(metadata=declared("mm", "lowest y_min the search may take"))
    limit_max_mm: float = field(metadata=declared("mm", "highest y_max the search may take"))
    limit_min_reason: str = field(metadata=declared("-", "what sets limit_min_mm"))
    limit_max_reason: str = field(metadata=declared("-", "what sets limit_max_mm"))
    transient_down_mm: float = field(metadata=declared(
        "mm", "predicted excursion below y*_lo of the chosen design's frozen loop (step down / sine)", "(15), (18)"))
    transient_up_mm: float = field(metadata=declared(
        "mm", "predicted excursion above y*_hi of the chosen design's frozen loop", "(15), (18)"))
    required_min_mm: float = field(metadata=declared(
        "mm", "y*_lo minus the transient margin (max of the minimum margin and TRANSIENT_SAFETY x excursion)"))
    required_max_mm: float = field(metadata=declared("mm", "y*_hi plus the transient margin"))
    stop_min: str = field(metadata=declared("-", "why the lower end stopped growing"))
    stop_max: str = field(metadata=declared("-", "why the upper end stopped growing"))
    search_grid_points: int = field(metadata=declared("-", "design grid of the search trials"))
    trials: tuple[DomainTrial, ...] = field(metadata=declared("-", "every trial design, in order"))
    search_s: float = field(metadata=declared("s", "wall time of the search, final design included", volatile=True))
    box_equilibria_min_mm: float = field(default=float("nan"), metadata=declared(
        "mm", "lowest true static equilibrium of the uncertainty box's sampled plants over the force range (nan: "
              "no box)"))
    box_equilibria_max_mm: float = field(default=float("nan"), metadata=declared(
        "mm", "highest true static equilibrium of the box's sampled plants over the force range (nan: no box)"))
    box_equilibria_plants: str = field(default="", metadata=declared(
        "-", "the sampled plants at the two ends of that span ('' without a box)"))

    @property
    def holds_transients(self) -> bool:
        return self.y_min_mm <= self.required_min_mm and self.y_max_mm >= self.required_max_mm

    def explain(self) -> list[str]:
        """What was chosen and why, for the command line."""
        passed = sum(t.passed for t in self.trials)
        lines = [f"domain: auto {self.y_min_mm:.3g}-{self.y_max_mm:.3g} mm, chosen in {len(self.trials)} trial designs "
                 f"({passed} passed) on {self.search_grid_points} grid points, {self.search_s:.1f} s",
                 f"  desired displacements y*(f) = {self.y_star_min_mm:.3g}-{self.y_star_max_mm:.3g} mm for forces "
                 f"{self.f_min_N:.4g}-{self.f_max_N:.4g} N; start {self.start_min_mm:.3g}-{self.start_max_mm:.3g} mm"]
        if math.isfinite(self.box_equilibria_min_mm):
            held = (self.start_min_mm <= self.box_equilibria_min_mm - AUTO_MIN_MARGIN_MM + 1e-9
                    and self.start_max_mm >= self.box_equilibria_max_mm + AUTO_MIN_MARGIN_MM - 1e-9)
            lines.append(f"  the uncertainty box's sampled plants settle at {self.box_equilibria_min_mm:.3g}-"
                         f"{self.box_equilibria_max_mm:.3g} mm over those forces ({self.box_equilibria_plants}); "
                         + ("the start holds them with the same margin" if held else
                            "the search limits cut them off the start: the operating-point check will fail"))
        lines += [f"  transient margin: frozen-loop excursion {self.transient_down_mm * 1e3:.0f} um below, "
                 f"{self.transient_up_mm * 1e3:.0f} um above -> wants {self.required_min_mm:.3g}-"
                 f"{self.required_max_mm:.3g} mm" + ("" if self.holds_transients else " (NOT held: see warnings)"),
                 f"  lower end: {self.stop_min}",
                 f"  upper end: {self.stop_max}"]
        return lines


@dataclass(frozen=True)
class DomainProblem:
    """What the search needs to know about the experiment (built by the synthesis)."""

    plant: Plant
    profile: Profile
    shaping: ShapingFilter
    v_max_kV: float
    force_kind: str
    f_range_N: tuple[float, float]
    sine_hz: float | None
    sine_amplitude_N: float
    fit_range_mm: tuple[float, float] | None
    search_grid_points: int
    grid_points: int
    gain_limit: float = math.inf
    box_equilibria_mm: tuple[float, float] | None = None
    """Span of the true static equilibria of the box's sampled plants (None without a box)."""
    box_equilibria_why: tuple[str, str] = ("", "")
    """The sampled plant at each end of that span, in words."""


def usable_interval(plant: Plant, profile: Profile, core: tuple[float, float], lo: float, hi: float
                    ) -> tuple[tuple[float, str], tuple[float, str]]:
    """The largest interval around ``core`` inside [lo, hi] where the plant and the profile are
    usable (the rules of ``model.build.check_plant_on_domain`` / ``check_profile_on_domain``),
    with the reason that bounds each end."""
    y = np.linspace(lo, hi, LIMIT_SCAN_POINTS)
    tests = {"b21(y) > 0": plant.b21(y) > 0, "a33(y) < 0": plant.a33(y) < 0, "Ce(y) > 0": plant.Ce_nF(y) > 0,
             "Re(y) > 0": plant.Re_kohm(y) > 0, "k*(y) > 0": profile.k_star(y) > 0}
    f = profile.static_force(y)
    falling = np.concatenate([[True], np.diff(f) < 0])
    falling[0] = falling[1] if y.size > 1 else True
    tests["the desired force k*(y) (y0* - y) falls with y (one y* per force)"] = falling
    ok = np.logical_and.reduce(list(tests.values()))
    i_lo = int(np.searchsorted(y, core[0]))
    i_hi = int(np.searchsorted(y, core[1], side="right")) - 1
    if not ok[max(i_lo, 0):i_hi + 1].all():
        bad = y[max(i_lo, 0):i_hi + 1][~ok[max(i_lo, 0):i_hi + 1]]
        raise SpecError(f"design.domain: auto: the desired displacements {core[0]:.3g}-{core[1]:.3g} mm include "
                        f"y = {bad[0]:.3g} mm where the plant or the profile is not usable; allowed: a profile and "
                        f"force range whose y*(f) lies where b21 > 0, a33 < 0, Ce, Re, k* > 0 and the desired force "
                        f"falls with y")

    def reason_at(k: int) -> str:
        return ", ".join(name for name, m in tests.items() if not m[k])

    a = i_lo
    while a > 0 and ok[a - 1]:
        a -= 1
    b = i_hi
    while b < y.size - 1 and ok[b + 1]:
        b += 1
    lo_r = (float(y[a]), f"{reason_at(a - 1)} fails below" if a > 0 else "")
    hi_r = (float(y[b]), f"{reason_at(b + 1)} fails above" if b < y.size - 1 else "")
    return lo_r, hi_r


def search_limits(dp: DomainProblem, core: tuple[float, float]) -> tuple[float, str, float, str]:
    """(lowest y_min, reason, highest y_max, reason) the search may take (rule 2)."""
    lo, lo_why = AUTO_Y_FLOOR_MM, f"the floor {AUTO_Y_FLOOR_MM:g} mm of auto domains (y -> 0 is the flat membrane)"
    hi, hi_why = AUTO_Y_CEILING_MM, f"the ceiling {AUTO_Y_CEILING_MM:g} mm of auto domains"
    if dp.fit_range_mm is not None:
        lo, lo_why = max(lo, dp.fit_range_mm[0]), f"the fitted range of the identified plant ({dp.fit_range_mm[0]:g} mm)"
        hi, hi_why = min(hi, dp.fit_range_mm[1]), f"the fitted range of the identified plant ({dp.fit_range_mm[1]:g} mm)"
    (u_lo, u_lo_why), (u_hi, u_hi_why) = usable_interval(dp.plant, dp.profile, core, lo, hi)
    if u_lo_why:
        lo, lo_why = u_lo, f"the plant or profile limit at {u_lo:.3g} mm ({u_lo_why})"
    if u_hi_why:
        hi, hi_why = u_hi, f"the plant or profile limit at {u_hi:.3g} mm ({u_hi_why})"
    reach = reachable_interval(dp.plant, dp.f_range_N, dp.v_max_kV, (lo, hi))
    what = (f"static equilibria for {dp.f_range_N[0]:.4g}-{dp.f_range_N[1]:.4g} N and u in [0, {dp.v_max_kV**2:g}] "
            f"kV^2")
    if reach is not None:
        if reach[0] > lo:
            lo, lo_why = reach[0], f"the reachable interval's lower end {reach[0]:.3g} mm ({what})"
        if reach[1] < hi:
            hi, hi_why = reach[1], f"the reachable interval's upper end {reach[1]:.3g} mm ({what})"
    return float(lo), lo_why, float(hi), hi_why


def start_domain(dp: DomainProblem, core: tuple[float, float], lim_lo: float, lim_hi: float) -> tuple[float, float]:
    """The start domain (rule 3): the core -- and, with an uncertainty box, the span of its sampled
    plants' static equilibria -- widened by ``AUTO_MIN_MARGIN_MM``, clipped to the search limits."""
    lo, hi = core
    if dp.box_equilibria_mm is not None:
        lo, hi = min(lo, dp.box_equilibria_mm[0]), max(hi, dp.box_equilibria_mm[1])
    return max(lim_lo, lo - AUTO_MIN_MARGIN_MM), min(lim_hi, hi + AUTO_MIN_MARGIN_MM)


def desired_core(dp: DomainProblem) -> tuple[float, float]:
    """[y*_lo, y*_hi]: the desired displacements over the force range (rule 1)."""
    f = np.linspace(dp.f_range_N[0], dp.f_range_N[1], 201)
    lo = AUTO_Y_FLOOR_MM if dp.fit_range_mm is None else max(AUTO_Y_FLOOR_MM, dp.fit_range_mm[0])
    hi = AUTO_Y_CEILING_MM if dp.fit_range_mm is None else min(AUTO_Y_CEILING_MM, dp.fit_range_mm[1])
    ys = desired_displacement(dp.profile, f, (lo, hi))
    if not np.all(np.isfinite(ys)) or np.any(ys <= lo) or np.any(ys >= hi):
        raise SpecError(f"design.domain: auto: the desired profile has no displacement inside {lo:g}-{hi:g} mm for "
                        f"some forces of {dp.f_range_N[0]:.4g}-{dp.f_range_N[1]:.4g} N; allowed: forces whose "
                        f"desired displacement y*(f) lies on the actuator (or an explicit design domain)")
    return float(ys.min()), float(ys.max())


TRANSIENT_HORIZON_S = 1.5
"""The simulated step responses last this long: the AM steps settle in 0.1-0.3 s and the msd spike
is over within 0.3 s on the shipped specs; the slower part of the msd response is the desired
motion, whose own overshoot is added from (10) directly."""

TRANSIENT_DT_S = 2.5e-4
"""RK4 step of the step responses (at most 1 / the fastest closed-loop rate)."""

TRANSIENT_TABLE_POINTS = 801
"""Displacements at which the quasi-LPV matrices are tabulated for the step responses."""


def _desired_overshoot(profile: Profile, dy_mm: float) -> float:
    """Overshoot (mm) of the desired msd response (10) itself to a step of |dy_mm| (0 for static profiles)."""
    if not profile.is_dynamic or dy_mm == 0.0:
        return 0.0
    k, m, b = profile.k_star_N_per_mm, profile.m_star_N_s2_per_mm, profile.b_star_N_s_per_mm
    zeta = b / (2.0 * math.sqrt(k * m))
    return abs(dy_mm) * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2)) if zeta < 1.0 else 0.0


def transient_excursion(dp: DomainProblem, K: np.ndarray, core: tuple[float, float],
                        table_mm: tuple[float, float]) -> tuple[float, float]:
    """(below y*_lo, above y*_hi) excursions (mm) of the continuous closed loop (15) + (18) (rule 4).

    Sine force: the steady-state amplitude of y at the sine frequency (frozen loop at the mean
    force's y*) beyond the desired amplitude.  Any other force: the closed loop is simulated on the
    quasi-LPV model itself (A(y) x is the nonlinear plant exactly, with the matrices tabulated over
    ``table_mm``; u clipped to [0, v_max^2]; RK4) for TRANSIENT_HORIZON_S after a step over the whole
    force range, up from the equilibrium at y*(f_min) and down from the one at y*(f_max); the
    excursion is how far y goes beyond y*(f); the desired msd's own overshoot counts too.  A
    trajectory that leaves ``table_mm`` counts as reaching its end.
    """
    K = np.asarray(K, dtype=float)
    f_lo, f_hi = dp.f_range_N
    plant, profile, shaping = dp.plant, dp.profile, dp.shaping
    if dp.force_kind == "sine" and dp.sine_hz is not None:
        y0 = np.array([0.5 * (core[0] + core[1])])
        aug = build_augmented(plant, profile, shaping, y0)
        A, B, _, _ = aug.closed_loop(K)
        c = np.zeros(aug.n_a)
        c[aug.n_s + aug.n_i] = 1.0  # y = x1
        w = 2.0 * math.pi * dp.sine_hz
        G = c @ np.linalg.solve(1j * w * np.eye(aug.n_a) - A[0], B[0])
        e = max(0.0, float(abs(G)) * dp.sine_amplitude_N - 0.5 * (core[1] - core[0]))
        return e, e
    if f_hi <= f_lo:
        return 0.0, 0.0
    y_tab = np.linspace(table_mm[0], table_mm[1], TRANSIENT_TABLE_POINTS)
    tab = build_augmented(plant, profile, shaping, y_tab)
    n = tab.n_a
    i_y = tab.n_s + tab.n_i
    KC = K @ tab.C_ma  # u = -K x_m (18)
    y0s = profile.y0_star_mm
    u_max = dp.v_max_kV**2
    dy_tab = y_tab[1] - y_tab[0]
    # equilibria at y*(f_min) (top, force steps up) and y*(f_max) (bottom, steps down)
    starts = np.array([core[1], core[0]])
    forces = np.array([f_hi, f_lo])
    f0 = np.array([f_lo, f_hi])
    X = np.zeros((2, n))
    a = plant.A(starts)
    x3 = -a[:, 2, 0] * starts / a[:, 2, 2]
    u0 = np.clip((plant.acc_mm_per_s2_per_N * f0 - a[:, 1, 0] * starts - a[:, 1, 2] * x3) / plant.b21(starts), 0, u_max)
    X[:, i_y], X[:, i_y + 2] = starts, x3
    if tab.n_i:
        X[:, tab.n_s] = starts  # the desired msd at rest at y*
    X[:, 0] = -(u0 + X[:, 1:n - 1] @ K[1:]) / K[0]  # x_s so that -K x_m = u0

    def rhs(X):
        y = np.clip(X[:, i_y], y_tab[0], y_tab[-1])
        k = np.minimum(((y - y_tab[0]) / dy_tab).astype(int), y_tab.size - 2)
        w = ((y - y_tab[k]) / dy_tab)[:, None]

        def at(M):
            return M[k] * (1 - w if M.ndim == 2 else (1 - w)[:, :, None]) + M[k + 1] * (w if M.ndim == 2 else w[:, :, None])
        u = np.clip(-(X @ KC), 0.0, u_max)
        return (np.einsum("kij,kj->ki", at(tab.A_a), X) + at(tab.B_fa) * forces[:, None] + at(tab.B_y0a) * y0s
                + at(tab.B_ua) * u[:, None])

    fastest = float(np.abs(np.linalg.eigvals(tab.closed_loop(K)[0])).max())
    dt = min(TRANSIENT_DT_S, 1.0 / max(fastest, 1e-9))
    lo, hi = X[:, i_y].copy(), X[:, i_y].copy()
    for _ in range(int(math.ceil(TRANSIENT_HORIZON_S / dt))):  # RK4
        k1 = rhs(X)
        k2 = rhs(X + 0.5 * dt * k1)
        k3 = rhs(X + 0.5 * dt * k2)
        k4 = rhs(X + dt * k3)
        X = X + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        lo, hi = np.minimum(lo, X[:, i_y]), np.maximum(hi, X[:, i_y])
        if np.any(X[:, i_y] <= y_tab[0]) or np.any(X[:, i_y] >= y_tab[-1]) or not np.all(np.isfinite(X)):
            break
    lo, hi = np.clip(lo, y_tab[0], None), np.clip(hi, None, y_tab[-1])
    overshoot = _desired_overshoot(profile, core[1] - core[0])
    below = max(0.0, core[0] - float(lo[0]), overshoot)
    above = max(0.0, float(hi[1]) - core[1], overshoot)
    return below, above


def _first_failure(d: Trial) -> tuple[str, float]:
    if d.verification is None:
        return (d.advice.split(";")[0][:200] if d.advice else str(d.status)), float("nan")
    for c in d.verification.checks:
        if not c.passed:
            return c.describe(), float("nan") if c.where_y_mm is None else float(c.where_y_mm)
    return "", float("nan")


def _trial_row(d: Trial, domain: tuple[float, float], move: str, n: int, seconds: float) -> DomainTrial:
    binding, where = ("", float("nan")) if d.designed else _first_failure(d)
    return DomainTrial(float(domain[0]), float(domain[1]), move, int(n), bool(d.designed), str(d.status), binding,
                       where, float(d.gamma) if d.gamma is not None else float("nan"),
                       float(d.norm_KW) if d.norm_KW is not None else float("nan"), float(seconds))


def choose_domain(dp: DomainProblem, trial: Callable[[tuple[float, float], int, bool], D]) -> tuple[DomainChoice, D]:
    """Search the domain by the rule of the module docstring; returns (the record, the final design).

    ``trial(domain, grid_points, final)`` designs and verifies on a domain; ``final`` is True for
    the designs on ``dp.grid_points`` that may become the result (moves 'final' and 'retreat'),
    False for the search's trials, also when ``dp.search_grid_points`` equals ``dp.grid_points``.  The returned design is the
    last one tried on ``dp.grid_points`` (designed unless no domain passed, in which case it is the
    failing design of the start domain and the record says so).
    """
    t0 = time.perf_counter()
    core = desired_core(dp)
    lim_lo, lim_lo_why, lim_hi, lim_hi_why = search_limits(dp, core)
    start = start_domain(dp, core, lim_lo, lim_hi)
    rows: list[DomainTrial] = []
    n_s = dp.search_grid_points
    eq = dp.box_equilibria_mm
    box = (float("nan"), float("nan"), "") if eq is None else (
        float(eq[0]), float(eq[1]), f"lowest: {dp.box_equilibria_why[0]}; highest: {dp.box_equilibria_why[1]}")

    def run(domain, move, n):
        t1 = time.perf_counter()
        d = trial(domain, n, move in ("final", "retreat"))
        rows.append(_trial_row(d, domain, move, n, time.perf_counter() - t1))
        return d

    def record(domain, design, stop_lo, stop_hi):
        K = design.gain
        exc = transient_excursion(dp, K, core, (lim_lo, lim_hi)) if K is not None else (float("nan"), float("nan"))
        req_lo = core[0] - max(AUTO_MIN_MARGIN_MM, TRANSIENT_SAFETY * exc[0])
        req_hi = core[1] + max(AUTO_MIN_MARGIN_MM, TRANSIENT_SAFETY * exc[1])
        return DomainChoice(float(domain[0]), float(domain[1]), float(dp.f_range_N[0]), float(dp.f_range_N[1]),
                            core[0], core[1], float(start[0]), float(start[1]), lim_lo, lim_hi, lim_lo_why,
                            lim_hi_why, float(exc[0]), float(exc[1]), float(req_lo), float(req_hi), stop_lo,
                            stop_hi, n_s, tuple(rows), time.perf_counter() - t0, *box)

    d = start_design = run(start, "start", n_s)
    if not d.designed:
        why = f"the start domain {start[0]:.3g}-{start[1]:.3g} mm fails: {rows[-1].binding}"
        final = run(start, "final", dp.grid_points)  # also on the search grid: the final options apply
        if final.designed:  # the finer grid passes where the search grid did not
            return record(start, final, "not grown: " + why, "not grown: " + why), final
        return record(start, final, why, why), final
    accepted = [start]
    failed: dict[tuple[float, ...], str] = {}
    base_gain = float(start_design.norm_KW) if start_design.norm_KW is not None else math.inf
    gain_cap = dp.gain_limit * base_gain
    cur = list(start)
    step = [GROW_STEP_MM, GROW_STEP_MM]
    limit = (lim_lo, lim_hi)
    at_limit = (f"at its limit, {lim_lo_why}", f"at its limit, {lim_hi_why}")
    stop = [at_limit[side] if abs(cur[side] - limit[side]) < 1e-9 else "" for side in (0, 1)]
    while not (stop[0] and stop[1]):
        for side in (0, 1):
            if stop[side]:
                continue
            if len(rows) >= MAX_TRIALS:
                stop[side] = f"the search's budget of {MAX_TRIALS} trials ran out"
                continue
            trial_dom = list(cur)
            trial_dom[side] = max(limit[0], cur[0] - step[0]) if side == 0 else min(limit[1], cur[1] + step[1])
            if tuple(trial_dom) in failed:  # the step was clipped to the limit: the same trial again
                step[side] *= 0.5
                if step[side] < GROW_MIN_STEP_MM:
                    stop[side] = (f"widening to {('y_min', 'y_max')[side]} = {trial_dom[side]:.3g} mm fails "
                                  f"{failed[tuple(trial_dom)]}")
                continue
            d = run(tuple(trial_dom), ("lower", "upper")[side], n_s)
            over = d.designed and d.norm_KW is not None and d.norm_KW > gain_cap
            if over:  # certified, but the gain the wider domain asks for is beyond the budget
                rows[-1] = dataclasses.replace(rows[-1], binding=(
                    f"||K~ W|| = {d.norm_KW:.3g} above design.domain_gain_limit = {dp.gain_limit:g} x the start "
                    f"domain's {base_gain:.3g}"))
            if d.designed and not over:
                cur = trial_dom
                accepted.append((cur[0], cur[1]))
                step[side] *= 2.0
                if abs(cur[side] - limit[side]) < 1e-9:
                    stop[side] = at_limit[side]
            else:
                failed[tuple(trial_dom)] = rows[-1].binding
                step[side] *= 0.5
                if step[side] < GROW_MIN_STEP_MM:
                    what = "asks for a gain beyond the budget:" if over else "fails"
                    stop[side] = (f"widening to {('y_min', 'y_max')[side]} = {trial_dom[side]:.3g} mm {what} "
                                  f"{rows[-1].binding}")
    # final design on the spec's grid; step back through the accepted domains if it fails
    final = start_design
    for k, dom in enumerate(reversed(accepted)):
        final = run(dom, "final" if k == 0 else "retreat", dp.grid_points)
        if final.designed:
            if k:
                note = f"; the final design on {dp.grid_points} points failed on wider domains: stepped back {k} trial(s)"
                stop = [stop[0] + note, stop[1] + note]
            return record(dom, final, stop[0], stop[1]), final
    return record(accepted[0], final, stop[0], stop[1]), final
