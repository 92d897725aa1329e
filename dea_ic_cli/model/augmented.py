"""Augmented plant (13)-(17) and its partition (21).

The augmented state is x_a = [x_s, x_i, x1, x2, x3] (16); the measurable part is
x_m = [x_s, x_i, x1, x2] (14) and x3 is the unmeasurable viscoelastic strain (17).
Arrays carry the grid point on axis 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from .plant import Plant
from .profiles import Profile
from .shaping import ShapingFilter

STATE_UNITS_STATIC = ("mm s", "mm", "mm/s")
"""Units of x_m = [x_s, x1, x2] for a static profile: x_s integrates e_i (mm) over time."""

STATE_UNITS_DYNAMIC = ("mm s", "mm", "mm/s", "mm", "mm/s")
"""Units of x_m = [x_s, x_i1, x_i2, x1, x2] for the mass-spring-damper profile (10)."""


@dataclass(frozen=True)
class AugmentedPlant:
    """Augmented plant (15) on a grid of y (p = y).

    Every field declares its units, description and equation (``field(metadata=...)``);
    arrays carry the grid point on axis 0.
    """

    y_mm: np.ndarray = field(metadata=declared("mm", "grid of the scheduling parameter p = y", shape="(N,)"))
    A_a: np.ndarray = field(metadata=declared(
        "mixed (row/column units follow state_units)", "augmented state matrix, axis 0 = grid point", "(13), (15)",
        shape="(N, n_a, n_a)"))
    B_fa: np.ndarray = field(metadata=declared(
        "mixed (state_units) per N", "force input, axis 0 = grid point", "(13), (15)", shape="(N, n_a)"))
    B_y0a: np.ndarray = field(metadata=declared(
        "mixed (state_units) per mm", "y0* input, axis 0 = grid point", "(13)", shape="(N, n_a)"))
    B_ua: np.ndarray = field(metadata=declared(
        "mixed (state_units) per kV^2", "control input u = v^2, axis 0 = grid point", "(13), (15)", shape="(N, n_a)"))
    C_za: np.ndarray = field(metadata=declared(
        "N per unit of each x_a entry", "performance output z, axis 0 = grid point", "(13), (15)", shape="(N, n_a)"))
    D_fa: np.ndarray = field(metadata=declared(
        "N/N", "feedthrough f -> z, axis 0 = grid point", "(13), (15)", shape="(N,)"))
    D_y0a: np.ndarray = field(metadata=declared(
        "N/mm", "feedthrough y0* -> z, axis 0 = grid point", "(13)", shape="(N,)"))
    C_ma: np.ndarray = field(metadata=declared("-", "selects x_m from x_a", "(14)", shape="(n_m, n_a)"))
    n_s: int = field(metadata=declared("-", "number of shaping-filter states x_s", "(12)"))
    n_i: int = field(metadata=declared(
        "-", "number of profile states x_i (2 for the mass-spring-damper (10), else 0)", "(8)"))
    state_names: tuple[str, ...] = field(metadata=declared("-", "names of the augmented states x_a", "(16)"))
    state_units: tuple[str, ...] = field(metadata=declared("-", "unit of each augmented state x_a", "(16)"))

    @property
    def n_a(self) -> int:
        return self.A_a.shape[1]

    @property
    def n_m(self) -> int:
        return self.C_ma.shape[0]

    def partition(self) -> dict[str, np.ndarray]:
        """Blocks of (21) for x_a = [x_m | x3]: A_11 (N, n_m, n_m), A_12 (N, n_m, 1),
        A_21 (N, 1, n_m), A_22 (N, 1, 1), B_1u (N, n_m), B_1f (N, n_m), C_1z (N, n_m)."""
        m = self.n_m
        return dict(
            A_11=self.A_a[:, :m, :m], A_12=self.A_a[:, :m, m:], A_21=self.A_a[:, m:, :m], A_22=self.A_a[:, m:, m:],
            B_1u=self.B_ua[:, :m], B_1f=self.B_fa[:, :m], C_1z=self.C_za[:, :m],
        )

    def closed_loop(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Closed loop of (15) with u = -K x_m (18): (A_cl (N, n_a, n_a), B_fa, C_za, D_fa)."""
        A_cl = self.A_a - np.einsum("ni,j->nij", self.B_ua, K @ self.C_ma)  # (18) in (15)
        return A_cl, self.B_fa, self.C_za, self.D_fa


def build_augmented(plant: Plant, profile: Profile, shaping: ShapingFilter, y_mm) -> AugmentedPlant:
    """Assemble (13) on the grid ``y_mm`` (the scheduling parameter is p = y).

    Notes
    -----
    Eq. (13), with e_i = y - y* = C x - C_i x_i - D_f,i f - D_y0*,i y0* (11):

    ::

                 x_s      x_i          x     |   f             y0*            u
        x_s' [ A_s    -B_s C_i      B_s C    | -B_s D_fi      -B_s D_y0i      0    ]
        x_i' [ 0       A_i          0        |  B_fi           B_y0i          0    ]
        x'   [ 0       0            A(y)     |  B_f            0              B_u  ]
        -----+-------------------------------+------------------------------------
        z    [ C_s    -D_s C_i      D_s C    | -D_s D_fi      -D_s D_y0i      0    ]
        x_m  [ I       0            0        |  0              0              0    ]
             [ 0       I            0        |                                     ]
             [ 0       0            [I2 0]   |                                     ]

    The printed (13) has +D_s C_i in the z row; the sign follows from (11) and (12) and is -.
    """
    y = np.atleast_1d(np.asarray(y_mm, dtype=float))
    N = y.size
    pm = profile.matrices(y)
    sm = shaping.matrices(profile, y)
    n_s, n_i, n_x = shaping.n_s, profile.n_i, 3
    n_a = n_s + n_i + n_x
    s, i, x = slice(0, n_s), slice(n_s, n_s + n_i), slice(n_s + n_i, n_a)
    C = plant.C

    A_a = np.zeros((N, n_a, n_a))
    A_a[:, s, s] = sm["A_s"]
    A_a[:, s, i] = -np.einsum("na,nb->nab", sm["B_s"], pm["C_i"])  # -B_s C_i
    A_a[:, s, x] = np.einsum("na,b->nab", sm["B_s"], C)  # B_s C
    A_a[:, i, i] = pm["A_i"]
    A_a[:, x, x] = plant.A(y)  # (4)

    B_fa = np.zeros((N, n_a))
    B_fa[:, s] = -sm["B_s"] * pm["D_fi"][:, None]
    B_fa[:, i] = pm["B_fi"]
    B_fa[:, x] = plant.B_f  # (5)

    B_y0a = np.zeros((N, n_a))
    B_y0a[:, s] = -sm["B_s"] * pm["D_y0i"][:, None]
    B_y0a[:, i] = pm["B_y0i"]

    B_ua = np.zeros((N, n_a))
    B_ua[:, x] = plant.B_u(y)  # (6)

    D_s = sm["D_s"]
    C_za = np.zeros((N, n_a))
    C_za[:, s] = sm["C_s"]
    C_za[:, i] = -D_s[:, None] * pm["C_i"]
    C_za[:, x] = D_s[:, None] * C[None, :]
    D_fa = -D_s * pm["D_fi"]
    D_y0a = -D_s * pm["D_y0i"]

    n_m = n_a - 1
    C_ma = np.eye(n_m, n_a)  # (14): x_m = [x_s, x_i, x1, x2], x3 excluded

    names = ("x_s",) + tuple(f"x_i{k + 1}" for k in range(n_i)) + ("x1", "x2", "x3")
    units = (STATE_UNITS_DYNAMIC if n_i else STATE_UNITS_STATIC) + ("-",)
    return AugmentedPlant(y_mm=y, A_a=A_a, B_fa=B_fa, B_y0a=B_y0a, B_ua=B_ua, C_za=C_za, D_fa=D_fa,
                          D_y0a=D_y0a, C_ma=C_ma, n_s=n_s, n_i=n_i, state_names=names, state_units=units)
