"""Error shaping filter (12) with the parameterisations of Table I.

    dx_s/dt = A_s(p) x_s + B_s(p) e_i,    z = C_s(p) x_s + D_s(p) e_i

All rows of Table I have one integrating state (A_s = 0, B_s = 1), which gives zero
steady-state interaction error.  z has the unit of a force (N) because C_s and D_s carry k*.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from .profiles import Profile


@dataclass(frozen=True)
class ShapingFilter:
    """Table I filter, evaluated on a grid of p = y.

    Attributes
    ----------
    omega_k_rad_per_s : float
        Integral corner frequency omega_k.
    M_s : float
        High-frequency bound on the normalised interaction error (D_s = k*/M_s).
    """

    omega_k_rad_per_s: float = field(metadata=declared(
        "rad/s", "integral corner frequency omega_k of the error weight (C_s = k* omega_k)", "(12), Table I"))
    M_s: float = field(metadata=declared(
        "-", "high-frequency bound on the normalised interaction error (D_s = k*/M_s; unused for msd)",
        "(12), Table I"))

    n_s = 1

    def matrices(self, profile: Profile, y) -> dict[str, np.ndarray]:
        """A_s, B_s (N, 1, 1), (N, 1) and C_s, D_s (N, 1), (N,) for ``profile`` at p = y."""
        y = np.atleast_1d(np.asarray(y, dtype=float))
        N = y.size
        k = profile.k_star(y)
        A_s = np.zeros((N, 1, 1))  # Table I: A_s = 0 (integral action)
        B_s = np.ones((N, 1))  # Table I: B_s = 1
        C_s = (k * self.omega_k_rad_per_s)[:, None]  # Table I: C_s = k*(p) omega_k
        if profile.is_dynamic:
            D_s = np.zeros(N)  # Table I row 3: D_s = 0
        else:
            D_s = k / self.M_s  # Table I rows 1-2: D_s = k*(p) / M_s
        return dict(A_s=A_s, B_s=B_s, C_s=C_s, D_s=D_s)
