"""DEA plant: the quasi-LPV model (3)-(7) for the reference and the identified actuator.

Units throughout: displacement in mm, time in s, force in N, u = v^2 in kV^2 (v in kV),
capacitance in nF, resistance in kOhm.  With these units the electrostatic force
(u/2) dCe/dy needs no conversion factor: 1 nF kV^2 / mm = 1 N.

State x = [x1, x2, x3] = [y (mm), dy/dt (mm/s), viscoelastic strain x3 (-)].
Sign convention (paper Sec. III-B): a compressive external force f > 0 pushes towards y = 0.

Both plant kinds expose the same methods, evaluated on arrays of y (axis 0 = grid point),
so everything downstream (statics, augmented plant, design, simulation) follows one path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.polynomial import polynomial as npoly

EPS0_F_PER_M = 8.8541878128e-12


class Plant:
    """Interface of a DEA plant in quasi-LPV form, Eqs. (3)-(7).

    Subclasses provide the scalar functions of (4) and (6); the matrices are assembled here.
    Every method takes ``y`` in mm as a scalar or 1-D array and returns an array of the same shape.
    """

    m_kg: float
    kind: ClassVar[str]
    """'reference' or 'identified', as plant.kind of the spec: a property of the class, not a parameter."""

    # -- coefficient functions of (4), (6) -----------------------------------------------------
    def a21(self, y):  # 1/s^2
        raise NotImplementedError

    def a22(self, y):  # 1/s
        raise NotImplementedError

    def a23(self, y):  # mm/s^2
        raise NotImplementedError

    def a31(self, y):  # 1/(mm s)
        raise NotImplementedError

    def a33(self, y):  # 1/s
        raise NotImplementedError

    def b21(self, y):  # mm/(s^2 kV^2)
        raise NotImplementedError

    def Ce_nF(self, y):
        """Equivalent capacitance Ce(y) of the RC model (33), nF."""
        raise NotImplementedError

    def Re_kohm(self, y):
        """Equivalent series resistance Re(y) of the RC model (33), kOhm."""
        raise NotImplementedError

    # -- derived quantities ---------------------------------------------------------------------
    @property
    def acc_mm_per_s2_per_N(self) -> float:
        """Acceleration (mm/s^2) produced by 1 N on the moving mass: 1000 / m_kg."""
        return 1000.0 / self.m_kg

    def A(self, y) -> np.ndarray:
        """State matrix A(y) of (4), shape (len(y), 3, 3)."""
        y = np.atleast_1d(np.asarray(y, dtype=float))
        out = np.zeros((y.size, 3, 3))
        out[:, 0, 1] = 1.0  # (4)
        out[:, 1, 0] = self.a21(y)
        out[:, 1, 1] = self.a22(y)
        out[:, 1, 2] = self.a23(y)
        out[:, 2, 0] = self.a31(y)
        out[:, 2, 2] = self.a33(y)
        return out

    @property
    def B_f(self) -> np.ndarray:
        """Force input matrix B_f = [0, -1/m, 0]^T of (5), in mm/s^2 per N, shape (3,)."""
        return np.array([0.0, -self.acc_mm_per_s2_per_N, 0.0])  # (5)

    def B_u(self, y) -> np.ndarray:
        """Control input matrix B_u(y) = [0, b21(y), 0]^T of (6), shape (len(y), 3)."""
        y = np.atleast_1d(np.asarray(y, dtype=float))
        out = np.zeros((y.size, 3))
        out[:, 1] = self.b21(y)  # (6)
        return out

    C = np.array([1.0, 0.0, 0.0])  # (7)

    def rhs(self, x, f, u) -> np.ndarray:
        """Quasi-LPV right-hand side A(y) x + B_f f + B_u(y) u of (3).

        Parameters
        ----------
        x : array, shape (n, 3)
            States [y (mm), dy/dt (mm/s), x3 (-)].
        f, u : array, shape (n,)
            Compressive force (N) and u = v^2 (kV^2).
        """
        x = np.atleast_2d(x)
        y = x[:, 0]
        return np.einsum("nij,nj->ni", self.A(y), x) + np.outer(f, self.B_f) + self.B_u(y) * np.asarray(u)[:, None]

    def beta_N_per_kV2(self, y):
        """Electrostatic force per unit u, b21(y) / acc (N/kV^2)."""
        return self.b21(y) / self.acc_mm_per_s2_per_N

    def f_eq(self, y, v_kV):
        """Static blocking force f_eq(y, v) in N with the viscoelastic branch relaxed.

        Notes
        -----
        Setting x2 = 0, dx3/dt = 0 in (3)-(4) gives x3 = -a31 y / a33 and
        acc f = a21 y + a23 x3 + b21 v^2, which for the reference plant equals
        F_b(y) - F_el(y) + beta(y) v^2 (the paper's Eq. (1) at steady state).
        """
        y = np.asarray(y, dtype=float)
        x3 = -self.a31(y) * y / self.a33(y)
        return (self.a21(y) * y + self.a23(y) * x3 + self.b21(y) * np.asarray(v_kV) ** 2) / self.acc_mm_per_s2_per_N

    def df_eq_dy(self, y, v_kV, h_mm: float = 1e-5):
        """Slope of the static curve, N/mm (central difference; positive means open-loop unstable)."""
        y = np.asarray(y, dtype=float)
        return (self.f_eq(y + h_mm, v_kV) - self.f_eq(y - h_mm, v_kV)) / (2.0 * h_mm)

    def dCe_dy(self, y, h_mm: float = 1e-5):
        """Sensitivity of the capacitance to displacement, nF/mm (central difference)."""
        y = np.asarray(y, dtype=float)
        return (self.Ce_nF(y + h_mm) - self.Ce_nF(y - h_mm)) / (2.0 * h_mm)


@dataclass(frozen=True)
class ReferencePlant(Plant):
    """Physics-based default actuator of ``docs/reference-plant.md``: Yeoh cone membrane, Maxwell
    viscoelastic branch, linear + bistable bias spring.

    Notes
    -----
    Secant quasi-LPV coefficients (the form (3) holds exactly on y > 0):
    a21 = acc (F_b - F_el - V0 E_v eps eps') / y, a22 = -acc c, a23 = acc V0 E_v eps',
    a31 = eps / (tau_v y), a33 = -1/tau_v, b21 = acc beta, beta = xi C0 y / L0^2.
    """

    r_in_mm: float = 6.25
    r_out_mm: float = 11.0
    z0_um: float = 40.0
    lambda_p: float = 1.0
    C10_MPa: float = 0.17
    C20_MPa: float = 0.0
    C30_MPa: float = 0.0
    E_v_MPa: float = 0.30
    tau_v_s: float = 0.5
    c_N_s_per_m: float = 0.10
    eps_r: float = 2.8
    xi: float = 0.70
    C_par_pF: float = 0.0
    k_s_N_per_m: float = 45.0
    y_s0_mm: float = 8.0
    F_n_N: float = 0.77
    delta_n_mm: float = 3.5
    y_n_mm: float = 2.95
    m_g: float = 2.05
    Re0_kohm: float = 20.0
    kind: ClassVar[str] = "reference"

    # -- geometry -----------------------------------------------------------------------------
    @property
    def m_kg(self) -> float:  # type: ignore[override]
        return self.m_g * 1e-3

    @property
    def L0_mm(self) -> float:
        return self.r_out_mm - self.r_in_mm

    @property
    def A0_mm2(self) -> float:
        return math.pi * (self.r_out_mm**2 - self.r_in_mm**2)

    @property
    def V0_mm3(self) -> float:
        return self.A0_mm2 * self.z0_um * 1e-3

    @property
    def C0_nF(self) -> float:
        """Flat-membrane capacitance eps0 eps_r A0 / z0, nF."""
        return EPS0_F_PER_M * self.eps_r * (self.A0_mm2 * 1e-6) / (self.z0_um * 1e-6) * 1e9

    def stretch(self, y):
        y = np.asarray(y, dtype=float)
        return np.sqrt(self.L0_mm**2 + y**2) / self.L0_mm

    def strain(self, y):
        return self.stretch(y) - 1.0

    def dstrain_dy(self, y):
        y = np.asarray(y, dtype=float)
        return y / (self.L0_mm**2 * self.stretch(y))

    # -- forces (N) ---------------------------------------------------------------------------
    def F_el(self, y):
        """Hyperelastic (Yeoh) membrane force, N."""
        l1 = self.lambda_p * self.stretch(y)
        l2 = self.lambda_p
        I1m3 = l1**2 + l2**2 + 1.0 / (l1 * l2) ** 2 - 3.0
        dW = 2.0 * (l1 - 1.0 / (l1**3 * l2**2)) * (
            self.C10_MPa + 2.0 * self.C20_MPa * I1m3 + 3.0 * self.C30_MPa * I1m3**2
        )
        return self.V0_mm3 * dW * self.lambda_p * self.dstrain_dy(y)

    def F_b(self, y):
        """Bias force: linear spring plus negative-rate (bistable) spring, N."""
        y = np.asarray(y, dtype=float)
        s = (y - self.y_n_mm) / self.delta_n_mm
        return self.k_s_N_per_m * 1e-3 * (self.y_s0_mm - y) + self.F_n_N * (s - s**3)

    def beta(self, y):
        """Electrostatic force per kV^2, (1/2) dCe/dy = xi C0 y / L0^2 (N/kV^2)."""
        return self.xi * self.C0_nF * np.asarray(y, dtype=float) / self.L0_mm**2

    # -- quasi-LPV coefficients (4), (6) ------------------------------------------------------
    def a21(self, y):
        y = np.asarray(y, dtype=float)
        Ev = self.V0_mm3 * self.E_v_MPa
        return self.acc_mm_per_s2_per_N * (self.F_b(y) - self.F_el(y) - Ev * self.strain(y) * self.dstrain_dy(y)) / y

    def a22(self, y):
        return np.full(np.shape(y), -self.acc_mm_per_s2_per_N * self.c_N_s_per_m * 1e-3)

    def a23(self, y):
        return self.acc_mm_per_s2_per_N * self.V0_mm3 * self.E_v_MPa * self.dstrain_dy(y)

    def a31(self, y):
        y = np.asarray(y, dtype=float)
        return self.strain(y) / (self.tau_v_s * y)

    def a33(self, y):
        return np.full(np.shape(y), -1.0 / self.tau_v_s)

    def b21(self, y):
        return self.acc_mm_per_s2_per_N * self.beta(y)

    def Ce_nF(self, y):
        return self.C_par_pF * 1e-3 + self.xi * self.C0_nF * self.stretch(y) ** 2

    def Re_kohm(self, y):
        return self.Re0_kohm * self.stretch(y) ** 2

    def nonlinear_rhs(self, x, f, u):
        """The physical right-hand side, written from the forces, for checking (3) against it."""
        x = np.atleast_2d(x)
        y, v, x3 = x[:, 0], x[:, 1], x[:, 2]
        Ev = self.V0_mm3 * self.E_v_MPa
        F_v = Ev * (self.strain(y) - x3) * self.dstrain_dy(y)
        F_d = self.c_N_s_per_m * 1e-3 * v
        acc = self.acc_mm_per_s2_per_N
        dv = acc * (self.F_b(y) - self.F_el(y) - F_v - F_d + self.beta(y) * u - f)
        dx3 = (self.strain(y) - x3) / self.tau_v_s
        return np.stack([v, dv, dx3], axis=1)


@dataclass(frozen=True)
class IdentifiedPlant(Plant):
    """An identified actuator (paper Fig. 7): each function of (4), (6) a polynomial in y (mm).

    Coefficients are in ascending powers of y (``numpy.polynomial`` convention):
    ``a21 = (c0, c1, c2)`` means a21(y) = c0 + c1 y + c2 y^2.
    """

    m_g: float
    a21_coef: tuple[float, ...]
    a22_coef: tuple[float, ...]
    a23_coef: tuple[float, ...]
    a31_coef: tuple[float, ...]
    a33_coef: tuple[float, ...]
    b21_coef: tuple[float, ...]
    Ce_nF_coef: tuple[float, ...]
    Re_kohm_coef: tuple[float, ...]
    kind: ClassVar[str] = "identified"

    @property
    def m_kg(self) -> float:  # type: ignore[override]
        return self.m_g * 1e-3

    @staticmethod
    def _ev(coef, y):
        return npoly.polyval(np.asarray(y, dtype=float), np.asarray(coef, dtype=float))

    def a21(self, y):
        return self._ev(self.a21_coef, y)

    def a22(self, y):
        return self._ev(self.a22_coef, y) + 0.0 * np.asarray(y, dtype=float)

    def a23(self, y):
        return self._ev(self.a23_coef, y) + 0.0 * np.asarray(y, dtype=float)

    def a31(self, y):
        return self._ev(self.a31_coef, y) + 0.0 * np.asarray(y, dtype=float)

    def a33(self, y):
        return self._ev(self.a33_coef, y) + 0.0 * np.asarray(y, dtype=float)

    def b21(self, y):
        return self._ev(self.b21_coef, y) + 0.0 * np.asarray(y, dtype=float)

    def Ce_nF(self, y):
        return self._ev(self.Ce_nF_coef, y) + 0.0 * np.asarray(y, dtype=float)

    def Re_kohm(self, y):
        return self._ev(self.Re_kohm_coef, y) + 0.0 * np.asarray(y, dtype=float)


def fit_identified(plant: Plant, y_min_mm: float, y_max_mm: float, degree: int = 6) -> IdentifiedPlant:
    """Least-squares polynomial fit of every function of ``plant`` on [y_min, y_max].

    This is how an identified plant (Fig. 7) is usually obtained from measured curves; here it
    also lets the tests push a known plant through the identified-plant path.
    """
    y = np.linspace(y_min_mm, y_max_mm, 400)

    def fit(fun):
        return tuple(float(c) for c in npoly.polyfit(y, fun(y), degree))

    return IdentifiedPlant(
        m_g=plant.m_kg * 1e3,
        a21_coef=fit(plant.a21),
        a22_coef=fit(plant.a22),
        a23_coef=fit(plant.a23),
        a31_coef=fit(plant.a31),
        a33_coef=fit(plant.a33),
        b21_coef=fit(plant.b21),
        Ce_nF_coef=fit(plant.Ce_nF),
        Re_kohm_coef=fit(plant.Re_kohm),
    )
