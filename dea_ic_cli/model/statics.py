"""Static analysis of the actuator (paper Fig. 2(d), Fig. 3, Sec. III-B).

All functions work on the static blocking force f_eq(y, v) of the plant (viscoelastic branch
relaxed).  Under a constant compressive force f, an equilibrium y solves f_eq(y, v) = f; it is
stable where f_eq falls with y and open-loop unstable where it rises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from .plant import Plant
from .profiles import Profile

SCAN_POINTS = 4001
"""Resolution of the y scans (4001 points over a few mm: ~1 um steps)."""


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

    Attributes
    ----------
    f_N : (n,) forces checked
    y_star_mm : (n,) desired displacement at each force
    inside : (n,) bool
    v_needed_kV : (n,) static voltage that holds y* under f (nan outside)
    """

    f_N: np.ndarray
    y_star_mm: np.ndarray
    inside: np.ndarray
    v_needed_kV: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(self.inside.all())

    def offending_ranges(self) -> list[tuple[float, float]]:
        return _intervals(self.f_N, ~self.inside)


def profile_region_check(plant: Plant, profile: Profile, f_range_N: tuple[float, float], v_max_kV: float,
                         y_range_mm: tuple[float, float], n: int = 201) -> RegionCheck:
    """Check the profile against the achievable region over the force range (paper Fig. 3)."""
    f = np.linspace(f_range_N[0], f_range_N[1], n)
    ys = desired_displacement(profile, f, y_range_mm)
    valid = np.isfinite(ys) & (ys > 0)
    yv = np.where(valid, ys, 1.0)
    lo, hi = plant.f_eq(yv, 0.0), plant.f_eq(yv, v_max_kV)
    inside = valid & (f >= lo) & (f <= hi)
    beta = plant.beta_N_per_kV2(yv)
    u = np.where(inside, (f - lo) / beta, np.nan)
    return RegionCheck(f, ys, inside, np.sqrt(np.clip(u, 0, None)))
