"""Desired force-displacement behaviour, Eq. (8): linear (2), nonlinear static (9), and
mass-spring-damper (10).

Every profile is returned as the LPV realisation (8),

    dx_i/dt = A_i(p) x_i + B_f,i(p) f + B_y0*,i(p) y0*
    y*      = C_i(p) x_i + D_f,i(p) f + D_y0*,i(p) y0*

with the scheduling parameter p = y (mm).  Arrays carry the grid point on axis 0.

Sign convention: f > 0 is compressive and pushes towards y = 0, so a stiffer desired spring
deflects less: y* = y0* - f / k* in (2) and (9).  Eq. (10) as printed has +1/m* in front of f,
which gives y* = y0* + f/k* at rest and contradicts (2); it is implemented with -1/m* so that the
static limit of (10) is (2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..declare import declared


@dataclass(frozen=True)
class Profile:
    """A desired behaviour (8).

    Attributes
    ----------
    kind : {'linear', 'softening', 'stiffening', 'msd'}
    k_star_N_per_mm : float
        Stiffness k* at y = y0* (for the nonlinear kinds) or everywhere (linear, msd).
    y0_star_mm : float
        Displacement at zero force.
    alpha_per_mm : float
        Nonlinear kinds only: k*(y) = k* exp(+-alpha (y0* - y)); '+' stiffening, '-' softening.
    m_star_N_s2_per_mm, b_star_N_s_per_mm : float
        Mass-spring-damper only, Eq. (10).
    """

    kind: str = field(metadata=declared("-", "desired behaviour: linear (2), softening or stiffening (9), msd (10)",
                                        "(8)"))
    k_star_N_per_mm: float = field(metadata=declared("N/mm", "desired stiffness k* (at y0* for the nonlinear kinds)",
                                                     "(2), (9), (10)"))
    y0_star_mm: float = field(metadata=declared("mm", "desired displacement at zero force", "(2)"))
    alpha_per_mm: float = field(default=0.0, metadata=declared(
        "1/mm", "softening/stiffening rate: k*(y) = k* exp(-+alpha (y0* - y)) (0 for linear and msd)", "(9)"))
    m_star_N_s2_per_mm: float = field(default=0.0, metadata=declared(
        "N s^2/mm", "desired mass m* of the mass-spring-damper (0 for static profiles)", "(10)"))
    b_star_N_s_per_mm: float = field(default=0.0, metadata=declared(
        "N s/mm", "desired damping b* of the mass-spring-damper (0 for static profiles)", "(10)"))

    @property
    def n_i(self) -> int:
        """Number of internal states x_i of (8)."""
        return 2 if self.kind == "msd" else 0

    @property
    def is_dynamic(self) -> bool:
        return self.kind == "msd"

    def k_star(self, y) -> np.ndarray:
        """Desired stiffness k*(y), N/mm (constant for linear and msd), Eq. (9)."""
        y = np.asarray(y, dtype=float)
        if self.kind == "stiffening":
            return self.k_star_N_per_mm * np.exp(self.alpha_per_mm * (self.y0_star_mm - y))
        if self.kind == "softening":
            return self.k_star_N_per_mm * np.exp(-self.alpha_per_mm * (self.y0_star_mm - y))
        return np.full(y.shape, self.k_star_N_per_mm)

    def static_force(self, y) -> np.ndarray:
        """Force (N) at which displacement y lies on the desired static curve: k*(y) (y0* - y)."""
        y = np.asarray(y, dtype=float)
        return self.k_star(y) * (self.y0_star_mm - y)  # (2), (9) with e_i = 0

    def matrices(self, y) -> dict[str, np.ndarray]:
        """Realisation (8) at scheduling points p = y.

        Returns
        -------
        dict with 'A_i' (N, n_i, n_i), 'B_fi' (N, n_i), 'B_y0i' (N, n_i), 'C_i' (N, n_i),
        'D_fi' (N,), 'D_y0i' (N,).
        """
        y = np.atleast_1d(np.asarray(y, dtype=float))
        N = y.size
        if self.kind == "msd":
            k, m, b = self.k_star_N_per_mm, self.m_star_N_s2_per_mm, self.b_star_N_s_per_mm
            A_i = np.broadcast_to(np.array([[0.0, 1.0], [-k / m, -b / m]]), (N, 2, 2))  # (10)
            B_fi = np.broadcast_to(np.array([0.0, -1.0 / m]), (N, 2))  # (10), sign as in (2)
            B_y0i = np.broadcast_to(np.array([0.0, k / m]), (N, 2))  # (10)
            C_i = np.broadcast_to(np.array([1.0, 0.0]), (N, 2))  # (10)
            return dict(A_i=A_i.copy(), B_fi=B_fi.copy(), B_y0i=B_y0i.copy(), C_i=C_i.copy(),
                        D_fi=np.zeros(N), D_y0i=np.zeros(N))
        return dict(
            A_i=np.zeros((N, 0, 0)), B_fi=np.zeros((N, 0)), B_y0i=np.zeros((N, 0)), C_i=np.zeros((N, 0)),
            D_fi=-1.0 / self.k_star(y),  # (9): y* = y0* - f / k*(y)
            D_y0i=np.ones(N),
        )


def msd_from_tau_delta(k_star_N_per_mm: float, tau_s: float, delta: float) -> tuple[float, float]:
    """(m*, b*) of Eq. (10) from a time constant and damping ratio, as in Sec. IV-E.

    m* = k* tau^2 (so the natural frequency is 1/tau) and b* = 2 delta sqrt(k* m*).
    """
    m = k_star_N_per_mm * tau_s**2
    b = 2.0 * delta * np.sqrt(k_star_N_per_mm * m)
    return float(m), float(b)
