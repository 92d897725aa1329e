"""Plant functions of y tabulated for the numba kernel.

The truth mechanics are written through the :class:`~dea_ic_cli.model.plant.Plant` methods only
(one code path for the reference and the identified plant): the kernel evaluates the quasi-LPV
right-hand side (3) as

    dx2/dt = g(y) + a22(y) x2 + a23(y) x3 + b21(y) u - acc f,   g = a21(y) y      (4)-(6)
    dx3/dt = h(y) + a33(y) x3,                                  h = a31(y) y      (4)

with g, a22, a23, h, a33, b21, Ce, Re and 1/k*(y) sampled on a uniform grid and linearly
interpolated.  Tabulating g = a21 y and h = a31 y rather than a21, a31 keeps the secant forms
exact at small y.  The default grid (0.02 .. 7 mm, 4096 points, step 1.7 um) gives a relative
interpolation error below 1e-6 on the reference plant (measured by :func:`interpolation_error`,
checked in the tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.plant import Plant
from ..model.profiles import Profile

COLUMNS = ("g", "a22", "a23", "h", "a33", "b21", "Ce_nF", "Re_kohm", "inv_k_star")
"""Column order of :attr:`PlantTable.values` (and of the kernel's table)."""

Y_TABLE_MIN_MM = 0.02
Y_TABLE_MAX_MM = 7.0
N_TABLE = 4096


@dataclass(frozen=True)
class PlantTable:
    """Plant and profile functions on a uniform grid y0 + k dy.

    Attributes
    ----------
    y0_mm, dy_mm : float
    values : (n, len(COLUMNS))
        Columns as in :data:`COLUMNS`: g (mm/s^2), a22 (1/s), a23 (mm/s^2), h (1/s), a33 (1/s),
        b21 (mm/(s^2 kV^2)), Ce (nF), Re (kOhm), 1/k* (mm/N).
    """

    y0_mm: float
    dy_mm: float
    values: np.ndarray

    @property
    def y_mm(self) -> np.ndarray:
        return self.y0_mm + self.dy_mm * np.arange(self.values.shape[0])

    @property
    def y_max_mm(self) -> float:
        return float(self.y0_mm + self.dy_mm * (self.values.shape[0] - 1))


def _columns(plant: Plant, profile: Profile, y: np.ndarray) -> np.ndarray:
    return np.stack([
        plant.a21(y) * y, plant.a22(y), plant.a23(y), plant.a31(y) * y, plant.a33(y), plant.b21(y),
        plant.Ce_nF(y), plant.Re_kohm(y), 1.0 / profile.k_star(y),
    ], axis=1).astype(float)


def tabulate(plant: Plant, profile: Profile, y_min_mm: float = Y_TABLE_MIN_MM,
             y_max_mm: float = Y_TABLE_MAX_MM, n: int = N_TABLE) -> PlantTable:
    """Sample the plant and profile functions on ``n`` uniform points of [y_min_mm, y_max_mm]."""
    y = np.linspace(y_min_mm, y_max_mm, n)
    vals = _columns(plant, profile, y)
    if not np.all(np.isfinite(vals)):
        bad = y[~np.all(np.isfinite(vals), axis=1)]
        raise ValueError(f"plant functions are not finite at y = {bad[0]:.3g} mm; cannot tabulate")
    return PlantTable(y0_mm=float(y[0]), dy_mm=float(y[1] - y[0]), values=np.ascontiguousarray(vals))


def interpolation_error(table: PlantTable, plant: Plant, profile: Profile) -> np.ndarray:
    """Largest error of linear interpolation at the midpoints, per column, relative to the
    column's largest magnitude on the grid, shape (len(COLUMNS),)."""
    ym = table.y_mm[:-1] + 0.5 * table.dy_mm
    exact = _columns(plant, profile, ym)
    interp = 0.5 * (table.values[:-1] + table.values[1:])
    scale = np.maximum(np.abs(table.values).max(axis=0), 1e-300)
    return np.abs(interp - exact).max(axis=0) / scale
