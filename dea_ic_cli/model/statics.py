"""Static analysis of the actuator (paper Fig. 2(d), Fig. 3, Sec. III-B).

All functions work on the static blocking force f_eq(y, v) of the plant (viscoelastic branch
relaxed).  Under a constant compressive force f, an equilibrium y solves f_eq(y, v) = f; it is
stable where f_eq falls with y and open-loop unstable where it rises.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ..declare import declared
from .plant import Plant
from .profiles import Profile

SCAN_POINTS = 4001
"""Resolution of the y scans (4001 points over a few mm: ~1 um steps)."""

PLOT_POINTS = 601
"""Samples of the plant functions and static curves kept for the report (~10 um steps over 6 mm)."""

CURVE_VOLTAGES_KV = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
"""Voltages of the static curves of Fig. 2(d); those at or above v_max are dropped and v_max added."""

VOLTAGE_EPS_KV = 1e-9
"""A listed voltage this close below v_max counts as v_max (it is not drawn twice)."""


@dataclass(frozen=True)
class Equilibrium:
    y_mm: float
    stable: bool


def _intervals(y: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """Contiguous runs of ``mask`` as (y_start, y_end) pairs."""
    out = []
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for a, b in zip(idx[::2], idx[1::2]):
        out.append((float(y[a]), float(y[b - 1])))
    return out


def equilibria(plant: Plant, f_N: float, v_kV: float, y_range_mm: tuple[float, float]) -> list[Equilibrium]:
    """All solutions of f_eq(y, v) = f in the range, with their open-loop stability."""
    y = np.linspace(*y_range_mm, SCAN_POINTS)
    g = plant.f_eq(y, v_kV) - f_N
    out = []
    for k in np.flatnonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0):
        r = brentq(lambda s: float(plant.f_eq(np.array([s]), v_kV)[0] - f_N), y[k], y[k + 1], xtol=1e-10)
        out.append(Equilibrium(float(r), bool(plant.df_eq_dy(np.array([r]), v_kV)[0] < 0)))
    return out


def unstable_band(plant: Plant, v_kV: float, y_range_mm: tuple[float, float]) -> list[tuple[float, float]]:
    """Intervals of y where the static curve rises with y (open-loop unstable under constant f)."""
    y = np.linspace(*y_range_mm, SCAN_POINTS)
    return _intervals(y, plant.df_eq_dy(y, v_kV) > 0)


def reachable_interval(plant: Plant, f_range_N: tuple[float, float], v_max_kV: float,
                       y_range_mm: tuple[float, float]) -> tuple[float, float] | None:
    """Smallest interval holding every static equilibrium possible for f in f_range and
    u in [0, v_max^2] (the bounded-output remark of Sec. III-B).

    A y can be an equilibrium iff [f_eq(y, 0), f_eq(y, v_max)] meets [f_min, f_max]
    (f_eq is increasing in u because the electrostatic force pushes towards larger y).
    """
    y = np.linspace(*y_range_mm, SCAN_POINTS)
    lo, hi = plant.f_eq(y, 0.0), plant.f_eq(y, v_max_kV)
    ok = (hi >= f_range_N[0]) & (lo <= f_range_N[1])
    if not ok.any():
        return None
    return float(y[ok].min()), float(y[ok].max())


def desired_displacement(profile: Profile, f_N, y_range_mm: tuple[float, float]) -> np.ndarray:
    """Static desired displacement y*(f): the solution of k*(y) (y0* - y) = f (2), (9).

    For the mass-spring-damper (10) this is its rest position under constant f.
    Returns nan where no solution lies in the range.
    """
    f = np.atleast_1d(np.asarray(f_N, dtype=float))
    if profile.kind in ("linear", "msd"):
        return profile.y0_star_mm - f / profile.k_star_N_per_mm
    y = np.linspace(*y_range_mm, SCAN_POINTS)
    g = profile.static_force(y)
    out = np.full(f.shape, np.nan)
    for j, fj in enumerate(f):
        h = g - fj
        ks = np.flatnonzero(np.sign(h[:-1]) * np.sign(h[1:]) <= 0)
        if ks.size:  # the root closest to y0*
            k = ks[np.argmin(np.abs(y[ks] - profile.y0_star_mm))]
            out[j] = brentq(lambda s, fj=fj: float(profile.static_force(np.array([s]))[0] - fj), y[k], y[k + 1])
    return out


@dataclass(frozen=True)
class RegionCheck:
    """Whether the desired profile stays between the 0 V and v_max static curves (Fig. 3).

    Fields declare their units (axis 0 = force checked).
    """

    f_N: np.ndarray = field(metadata=declared("N", "forces checked", shape="(n_f,)"))
    y_star_mm: np.ndarray = field(metadata=declared(
        "mm", "desired displacement at each force (nan: none in the scan)", "(2), (9)", shape="(n_f,)"))
    inside: np.ndarray = field(metadata=declared(
        "-", "the desired point lies between the 0 V and v_max static curves", shape="(n_f,)"))
    v_needed_kV: np.ndarray = field(metadata=declared(
        "kV", "static voltage that holds y* under f (nan outside)", shape="(n_f,)"))

    @property
    def ok(self) -> bool:
        return bool(self.inside.all())

    def offending_ranges(self) -> list[tuple[float, float]]:
        return _intervals(self.f_N, ~self.inside)


def profile_region_check(plant: Plant, profile: Profile, f_range_N: tuple[float, float], v_max_kV: float,
                         y_range_mm: tuple[float, float], n: int = 201, v_min_kV: float = 0.0) -> RegionCheck:
    """Check the profile against the achievable region over the force range (paper Fig. 3):
    between the static curves at ``v_min_kV`` (0 V unless a probe needs headroom) and v_max."""
    f = np.linspace(f_range_N[0], f_range_N[1], n)
    ys = desired_displacement(profile, f, y_range_mm)
    valid = np.isfinite(ys) & (ys > 0)
    yv = np.where(valid, ys, 1.0)
    lo, hi = plant.f_eq(yv, v_min_kV), plant.f_eq(yv, v_max_kV)
    inside = valid & (f >= lo) & (f <= hi)
    beta = plant.beta_N_per_kV2(yv)
    u = np.where(inside, (f - plant.f_eq(yv, 0.0)) / beta, np.nan)
    return RegionCheck(f, ys, inside, np.sqrt(np.clip(u, 0, None)))


def force_windows(plant: Plant, profile: Profile, v_lo_kV: float, v_hi_kV: float,
                  y_range_mm: tuple[float, float]) -> np.ndarray:
    """The forces the actuator can hold on the desired profile: intervals of f whose desired
    displacement y*(f) (2), (9) lies between the static curves at ``v_lo_kV`` and ``v_hi_kV``
    (the achievable region of Fig. 3).

    Parameters
    ----------
    plant, profile : the model
    v_lo_kV, v_hi_kV : float
        The voltages of the lower and upper static curve.
    y_range_mm : (y_lo, y_hi)
        Displacements scanned.

    Returns
    -------
    array (k, 2): (f_lo, f_hi) in N per window, increasing in f; (0, 2) when there is none.  The
    set can have holes (a soft spring crosses the 0 V curve's hump).

    Notes
    -----
    Scanned along the profile rather than in f: the desired point at y is (y, k*(y) (y0* - y)),
    on the branch of the curve through y0* where the desired force falls with y (the branch
    :func:`desired_displacement` picks), and it is inside where
    f_eq(y, v_lo) <= k*(y) (y0* - y) <= f_eq(y, v_hi).  Each edge is then solved for (brentq).
    """
    y = np.linspace(*y_range_mm, SCAN_POINTS)
    g = profile.static_force(y)
    falling = np.diff(g) < 0
    k0 = int(np.clip(np.searchsorted(y, profile.y0_star_mm), 1, y.size - 1)) - 1
    lo_i, hi_i = k0, k0 + 1
    while lo_i > 0 and falling[lo_i - 1]:
        lo_i -= 1
    while hi_i < y.size - 1 and falling[hi_i]:
        hi_i += 1
    yb, gb = y[lo_i:hi_i + 1], g[lo_i:hi_i + 1]
    below = plant.f_eq(yb, v_lo_kV) - gb   # <= 0 inside
    above = gb - plant.f_eq(yb, v_hi_kV)   # <= 0 inside
    ok = (below <= 0) & (above <= 0)

    def force_at(y_mm: float) -> float:
        return float(profile.static_force(np.array([y_mm]))[0])

    def edge(i: int) -> float:
        """y where the inside test changes between scan points i and i + 1."""
        for h in (below, above):
            if (h[i] <= 0) != (h[i + 1] <= 0):
                fn = (lambda s: float(plant.f_eq(np.array([s]), v_lo_kV)[0]) - force_at(s)) if h is below else \
                    (lambda s: force_at(s) - float(plant.f_eq(np.array([s]), v_hi_kV)[0]))
                return float(brentq(fn, yb[i], yb[i + 1], xtol=1e-12))
        return float(yb[i])

    out = []
    for a, b in _intervals(np.arange(yb.size, dtype=float), ok):
        ia, ib = int(a), int(b)
        y_a = yb[ia] if ia == 0 else edge(ia - 1)
        y_b = yb[ib] if ib == yb.size - 1 else edge(ib)
        out.append((force_at(y_b), force_at(y_a)))  # the force falls with y
    return np.array(sorted(out), dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class Statics:
    """The static analysis the design rests on and the report draws (Fig. 2(d), 3, 5).

    Computed once by :func:`static_analysis` (the synthesis does it and keeps it in
    ``Design.statics``); every field declares its units.  Curves are sampled on ``y_mm``.
    """

    plant_kind: str = field(metadata=declared("-", "'reference' (physical model) or 'identified' (polynomial fit)"))
    v_max_kV: float = field(metadata=declared("kV", "voltage limit of the spec"))
    y_mm: np.ndarray = field(metadata=declared("mm", "displacement scan of the curves below", shape="(n_y,)"))
    a21: np.ndarray = field(metadata=declared("1/s^2", "a21(y), stiffness term of A(y) on y_mm", "(4)", shape="(n_y,)"))
    a22: np.ndarray = field(metadata=declared("1/s", "a22(y), damping term of A(y) on y_mm", "(4)", shape="(n_y,)"))
    a23: np.ndarray = field(metadata=declared(
        "mm/s^2", "a23(y), viscoelastic coupling of A(y) on y_mm", "(4)", shape="(n_y,)"))
    a31: np.ndarray = field(metadata=declared(
        "1/(mm s)", "a31(y), viscoelastic strain rate per displacement on y_mm", "(4)", shape="(n_y,)"))
    a33: np.ndarray = field(metadata=declared(
        "1/s", "a33(y), viscoelastic relaxation rate on y_mm", "(4)", shape="(n_y,)"))
    b21: np.ndarray = field(metadata=declared(
        "mm/(s^2 kV^2)", "b21(y), acceleration per unit u = v^2 on y_mm", "(6)", shape="(n_y,)"))
    Ce_nF: np.ndarray = field(metadata=declared(
        "nF", "equivalent capacitance Ce(y) of the RC model on y_mm (Fig. 5)", "(33)", shape="(n_y,)"))
    Re_kohm: np.ndarray = field(metadata=declared(
        "kOhm", "equivalent series resistance Re(y) of the RC model on y_mm", "(33)", shape="(n_y,)"))
    f_eq_0V_N: np.ndarray = field(metadata=declared(
        "N", "static blocking force f_eq(y, 0) on y_mm", "(1), (3)-(4)", shape="(n_y,)"))
    f_eq_vmax_N: np.ndarray = field(metadata=declared(
        "N", "static blocking force f_eq(y, v_max) on y_mm", "(1), (3)-(4)", shape="(n_y,)"))
    curve_v_kV: np.ndarray = field(metadata=declared("kV", "voltages of the rows of curve_f_eq_N", shape="(n_v,)"))
    curve_f_eq_N: np.ndarray = field(metadata=declared(
        "N", "static curves f_eq(y, v), axis 0 = voltage (curve_v_kV), axis 1 = y_mm (Fig. 2(d))", "(1), (3)-(4)",
        shape="(n_v, n_y)"))
    equilibria_f0_v_kV: np.ndarray = field(metadata=declared(
        "kV", "voltage of each zero-force equilibrium", shape="(n_e,)"))
    equilibria_f0_y_mm: np.ndarray = field(metadata=declared(
        "mm", "zero-force equilibria, f_eq(y, v) = 0", shape="(n_e,)"))
    equilibria_f0_stable: np.ndarray = field(metadata=declared(
        "-", "open-loop stable under constant force (f_eq falls with y)", shape="(n_e,)"))
    unstable_band_0V_mm: np.ndarray = field(metadata=declared(
        "mm", "intervals (y_start, y_end) where the 0 V static curve rises with y (open-loop unstable), axis 0 = "
        "interval", shape="(n_b, 2)"))
    unstable_band_vmax_mm: np.ndarray = field(metadata=declared(
        "mm", "intervals (y_start, y_end) where the v_max static curve rises with y, axis 0 = interval",
        shape="(n_c, 2)"))
    profile_kind: str = field(metadata=declared("-", "desired behaviour: linear, softening, stiffening or msd", "(8)"))
    k_star_N_per_mm: float = field(metadata=declared("N/mm", "desired stiffness k* at y0*", "(2), (9)"))
    y0_star_mm: float = field(metadata=declared("mm", "desired displacement at zero force", "(2)"))
    profile_f_N: np.ndarray = field(metadata=declared(
        "N", "desired static force k*(y) (y0* - y) on y_mm", "(2), (9)", shape="(n_y,)"))
    reachable_mm: np.ndarray | None = field(default=None, metadata=declared(
        "mm", "interval (y_lo, y_hi) of every static equilibrium for the force range and u in [0, v_max^2] (absent "
        "without a force range)", shape="(2,)"))
    region: RegionCheck | None = field(default=None, metadata=declared(
        "-", "achievable-region check of the profile over the force range (absent without a force range)"))
    usable_v_kV: np.ndarray | None = field(default=None, metadata=declared(
        "kV", "actuation voltages the self-sensed rig can hold, (V_p, v_max - V_p): the probe of amplitude V_p "
        "rides on the actuation voltage inside [0, v_max]", shape="(2,)"))
    f_eq_usable_N: np.ndarray | None = field(default=None, metadata=declared(
        "N", "static curves at the usable voltages, axis 0 = (V_p, v_max - V_p), axis 1 = y_mm", "(1), (3)-(4)",
        shape="(2, n_y)"))
    force_windows_N: np.ndarray | None = field(default=None, metadata=declared(
        "N", "force windows of the profile: intervals (f_lo, f_hi) whose desired displacement lies between the "
        "0 V and v_max static curves, axis 0 = window", "(2), (9)", shape="(n_w, 2)"))
    usable_force_windows_N: np.ndarray | None = field(default=None, metadata=declared(
        "N", "the same between the usable voltages (V_p, v_max - V_p): what the rig can hold, axis 0 = window",
        "(2), (9)", shape="(n_u, 2)"))


def static_analysis(plant: Plant, profile: Profile, v_max_kV: float, scan_mm: tuple[float, float],
                    f_range_N: tuple[float, float] | None = None, n_points: int = PLOT_POINTS,
                    probe_kV: float = 0.0) -> Statics:
    """Static curves, equilibria, unstable bands, reachable interval, force windows and region
    check, once.

    Parameters
    ----------
    plant, profile : the model
    v_max_kV : float
    scan_mm : (y_lo, y_hi)
        Range of the scans (the synthesis takes 0.05-6 mm for the physical plant, widened to the
        design domain, and the design domain for an identified polynomial plant).
    f_range_N : (f_lo, f_hi) or None
        Force range of the experiment; without it there is no region check and no reachable interval.
    n_points : int
        Samples of the stored curves.
    probe_kV : float
        Amplitude V_p of the self-sensing probe: the usable actuation voltages are
        (V_p, v_max - V_p).

    Returns
    -------
    Statics

    Notes
    -----
    Static curves are f_eq(y, v) (the steady state of (3)-(4), i.e. (1)); the desired profile is
    k*(y) (y0* - y), Eqs. (2), (9).
    """
    y = np.linspace(*scan_mm, n_points)
    volts = [v for v in CURVE_VOLTAGES_KV if v < v_max_kV - VOLTAGE_EPS_KV] + [float(v_max_kV)]
    eqs = [(v, e.y_mm, e.stable) for v in volts for e in equilibria(plant, 0.0, v, scan_mm)]
    region = reach = None
    if f_range_N is not None:
        region = profile_region_check(plant, profile, f_range_N, v_max_kV, scan_mm)
        r = reachable_interval(plant, (min(f_range_N), max(f_range_N)), v_max_kV, scan_mm)
        reach = None if r is None else np.array(r, dtype=float)

    usable = (float(probe_kV), float(v_max_kV - probe_kV))

    def bands(v: float) -> np.ndarray:
        return np.array(unstable_band(plant, v, scan_mm), dtype=float).reshape(-1, 2)

    return Statics(
        plant_kind=plant.kind, v_max_kV=float(v_max_kV), y_mm=y,
        a21=plant.a21(y), a22=plant.a22(y), a23=plant.a23(y), a31=plant.a31(y), a33=plant.a33(y),
        b21=plant.b21(y), Ce_nF=plant.Ce_nF(y), Re_kohm=plant.Re_kohm(y),
        f_eq_0V_N=plant.f_eq(y, 0.0), f_eq_vmax_N=plant.f_eq(y, v_max_kV),
        curve_v_kV=np.array(volts), curve_f_eq_N=np.array([plant.f_eq(y, v) for v in volts]),
        equilibria_f0_v_kV=np.array([e[0] for e in eqs], dtype=float),
        equilibria_f0_y_mm=np.array([e[1] for e in eqs], dtype=float),
        equilibria_f0_stable=np.array([e[2] for e in eqs], dtype=bool),
        unstable_band_0V_mm=bands(0.0), unstable_band_vmax_mm=bands(v_max_kV),
        profile_kind=profile.kind, k_star_N_per_mm=float(profile.k_star_N_per_mm),
        y0_star_mm=float(profile.y0_star_mm), profile_f_N=profile.static_force(y),
        reachable_mm=reach, region=region, usable_v_kV=np.array(usable),
        f_eq_usable_N=np.array([plant.f_eq(y, v) for v in usable]),
        force_windows_N=force_windows(plant, profile, 0.0, v_max_kV, scan_mm),
        usable_force_windows_N=force_windows(plant, profile, usable[0], usable[1], scan_mm),
    )

