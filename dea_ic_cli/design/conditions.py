"""The design conditions (24) and (27) as NumPy functions, and the coordinates they live in.

This is the single home of Eqs. (24)-(27): the LMI solver builds its constraints by evaluating
these functions on a basis of the decision variables, and the verifier evaluates them at the
returned solution.  No solver is imported here.

Normalised coordinates
----------------------
Relaxation (27) is not invariant to a change of state coordinates, so W needs stated units.
dea-ic writes (24) and (27) for the augmented plant in *normalised coordinates*:

    x~ = T^-1 x_a,   f~ = f / f_ref,   z~ = z / f_ref,   u~ = u / u_ref

with T = diag(t) and

=========  ========================  ============================================
state      unit t                    meaning of one normalised unit
=========  ========================  ============================================
x_s        1 / omega_k   (mm s)      omega_k x_s = 1 mm of integrated error
x_i1       1 mm                      1 mm of desired displacement
x_i2       omega_n*  (mm/s)          desired velocity of 1 mm at omega_n* = sqrt(k*/m*)
x1         1 mm                      1 mm of displacement
x2         omega_ref (mm/s)          velocity of 1 mm at the plant's frequency scale
x3         x3_ref (-)                relaxed viscoelastic strain of 1 mm of displacement
=========  ========================  ============================================

omega_ref is the median over the design grid of the spectral radius of A(y) (4), x3_ref the
median of |a31(y) / a33(y)|, f_ref = k*(y0*) x 1 mm (the force that deflects the desired spring
by 1 mm) and u_ref = v_max^2.  The same f_ref on f and z leaves the gain f -> z, and so lambda,
unchanged.  W weights K~ = u_ref^-1 K T_m, the gain from normalised states to the fraction of
the voltage-squared range: ||K~|| = 1 means that 1 mm (or its equivalent in each state) of
error commands the full range v_max^2.  W = I is therefore a statement in these units.

Time scaling (numerical only)
-----------------------------
The solver additionally sees time in units of 1/omega_t, omega_t = sqrt(omega_ref omega_slow)
with omega_slow the slowest designed rate (omega_k, and omega_n* for (10)): A and B are divided
by omega_t and the decision variables are P/omega_t and Y/omega_t.  Congruence with
diag(I/omega_t, I, I) maps (24) onto itself, and (27) is written with the matching factors, so
this substitution is exact: it changes the conditioning, not the problem or K.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..declare import declared
from ..model.augmented import AugmentedPlant

if TYPE_CHECKING:
    from .loop import SampledLoop


@dataclass(frozen=True)
class Normalisation:
    """State, force and input scales of the normalised coordinates (see module docstring).

    Fields declare their units and meaning (``field(metadata=...)``).
    """

    t: np.ndarray = field(metadata=declared(
        "units of x_a (AugmentedPlant.state_units)", "unit of each augmented state in physical units (T = diag(t))",
        shape="(n_a,)"))
    f_ref_N: float = field(metadata=declared("N", "force scale of f and z: k*(y0*) x 1 mm"))
    u_ref_kV2: float = field(metadata=declared("kV^2", "input scale v_max^2"))
    omega_ref_rad_per_s: float = field(metadata=declared(
        "rad/s", "plant frequency scale: median spectral radius of A(y)", "(4)"))
    time_scale_rad_per_s: float = field(metadata=declared(
        "rad/s", "solver time scale omega_t = sqrt(omega_ref omega_slow)"))
    d: np.ndarray | None = field(default=None, metadata=declared(
        "-", "diagonal balancing of the solver coordinates (absent: none)", shape="(n_a,)"))
    d_sampled: np.ndarray | None = field(default=None, metadata=declared(
        "-", "diagonal balancing of the sampled loop's actuator-path states a, u_h, q_1..q_d (absent: none)",
        shape="(n - n_a,)"))

    def balanced(self, d: np.ndarray, d_sampled: np.ndarray | None = None) -> Normalisation:
        """Same normalised coordinates, solver coordinates rescaled by the diagonal ``d`` (n_a,)
        (and ``d_sampled`` on the actuator-path states of the sampled loop)."""
        return Normalisation(self.t, self.f_ref_N, self.u_ref_kV2, self.omega_ref_rad_per_s,
                             self.time_scale_rad_per_s, np.asarray(d, dtype=float),
                             None if d_sampled is None else np.asarray(d_sampled, dtype=float))

    def apply_sampled(self, loop: SampledLoop) -> SampledPlant:
        """The sampled loop in solver coordinates and delta form (see :func:`lmi_sampled`).

        States [x_m, x3 | a, u_h, q_1..q_d]: the first n_a share the units and the balancing of
        x_a; the actuator-path states are inputs u in kV^2 and take u_ref.  With Tc the control
        period, A^ = T^-1 (A0 - I) T / (Tc omega_t), b^ = T^-1 b u_ref / (Tc omega_t),
        B_f^ = T^-1 B_f f_ref / (Tc omega_t), C_z^ = C_z T / f_ref and tau = Tc omega_t: the delta
        operator (xi+ - xi) / Tc in the solver's time unit.  Exact: xi+ = (I + tau A^) xi + ...
        """
        n_a = self.t.size
        n = loop.n
        d = np.ones(n_a) if self.d is None else self.d
        ds = np.ones(n - n_a) if self.d_sampled is None else self.d_sampled
        t = np.concatenate([self.t * d, self.u_ref_kV2 * ds])
        w = self.time_scale_rad_per_s
        h = loop.period_s * w
        A = (loop.A0 - np.eye(n)[None]) * (t[None, None, :] / t[None, :, None]) / h
        return SampledPlant(
            y_mm=loop.y_mm, A=A, b=loop.b / t[None, :] * self.u_ref_kV2 / h,
            B_f=loop.B_f / t[None, :] * self.f_ref_N / h, C_z=loop.C_z * t[None, :] / self.f_ref_N,
            D_z=loop.D_z.copy(), n_m=loop.n_m, tau=h, time_scale=w, d=d[:loop.n_m])

    def apply(self, aug: AugmentedPlant) -> NormalisedPlant:
        """Exact change of coordinates (and of time scale) of the augmented plant (15) into the
        solver coordinates x^ = D^-1 T^-1 x_a."""
        d = np.ones(aug.n_a) if self.d is None else self.d
        t = self.t * d
        w = self.time_scale_rad_per_s
        A = aug.A_a * (t[None, None, :] / t[None, :, None]) / w  # T^-1 A T, time in 1/omega_t
        return NormalisedPlant(
            y_mm=aug.y_mm,
            A=A,
            B_f=aug.B_fa / t[None, :] * self.f_ref_N / w,
            B_u=aug.B_ua / t[None, :] * self.u_ref_kV2 / w,
            C_z=aug.C_za * t[None, :] / self.f_ref_N,
            D_f=aug.D_fa.copy(),
            n_m=aug.n_m,
            time_scale=w,
            d=d,
        )

    def gain_from_solver(self, K_hat: np.ndarray) -> np.ndarray:
        """K~ (normalised) from the solver-coordinate gain K^ = Y^ P1^-1: K~ = K^ D_m^-1."""
        d = np.ones(self.t.size) if self.d is None else self.d
        return np.asarray(K_hat) / d[: np.shape(K_hat)[-1]]

    def gain_to_physical(self, K_tilde: np.ndarray) -> np.ndarray:
        """K = u_ref K~ T_m^-1 (kV^2 per unit of each measurable state)."""
        return self.u_ref_kV2 * np.asarray(K_tilde) / self.t[: K_tilde.shape[-1]]

    def gain_to_normalised(self, K: np.ndarray) -> np.ndarray:
        return np.asarray(K) * self.t[: K.shape[-1]] / self.u_ref_kV2


@dataclass(frozen=True)
class NormalisedPlant:
    """Augmented plant (15) in normalised coordinates, grid point on axis 0.

    A (N, n_a, n_a), B_f (N, n_a), B_u (N, n_a), C_z (N, n_a), D_f (N,).
    """

    y_mm: np.ndarray
    A: np.ndarray
    B_f: np.ndarray
    B_u: np.ndarray
    C_z: np.ndarray
    D_f: np.ndarray
    n_m: int
    time_scale: float = 1.0
    d: np.ndarray | None = None

    @property
    def N(self) -> int:
        return self.y_mm.size

    def subset(self, idx) -> NormalisedPlant:
        """The same plant on the grid points ``idx`` only."""
        idx = np.atleast_1d(idx)
        return NormalisedPlant(self.y_mm[idx], self.A[idx], self.B_f[idx], self.B_u[idx], self.C_z[idx],
                               self.D_f[idx], self.n_m, self.time_scale, self.d)

    def joined(self, other: NormalisedPlant) -> NormalisedPlant:
        """This plant's grid points followed by those of ``other`` (same coordinates)."""
        def cat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.concatenate([a, b])
        return NormalisedPlant(cat(self.y_mm, other.y_mm), cat(self.A, other.A), cat(self.B_f, other.B_f),
                               cat(self.B_u, other.B_u), cat(self.C_z, other.C_z), cat(self.D_f, other.D_f),
                               self.n_m, self.time_scale, self.d)

    @property
    def lmi_size(self) -> int:
        """Side of the matrix in (24): n_m + 1 (x3) + 1 (f) + 1 (z)."""
        return self.n_m + 3


@dataclass(frozen=True)
class SampledPlant:
    """The sampled loop (:class:`~dea_ic_cli.design.loop.SampledLoop`) in solver coordinates and
    delta form, grid point on axis 0 (:meth:`Normalisation.apply_sampled`).

    A (N, n, n), b (N, n), B_f (N, n), C_z (N, n), D_z (N,); the transition of the loop that runs is
    I + tau (A - b K^ C_m), K^ the solver-coordinate gain on the first n_m states.
    """

    y_mm: np.ndarray
    A: np.ndarray
    b: np.ndarray
    B_f: np.ndarray
    C_z: np.ndarray
    D_z: np.ndarray
    n_m: int
    tau: float
    time_scale: float = 1.0
    d: np.ndarray | None = None

    @property
    def N(self) -> int:
        return self.y_mm.size

    @property
    def n(self) -> int:
        return self.A.shape[1]

    @property
    def lmi_size(self) -> int:
        """Side of the matrix of :func:`lmi_sampled`: 2 n + 2."""
        return 2 * self.n + 2

    def subset(self, idx) -> SampledPlant:
        idx = np.atleast_1d(idx)
        return SampledPlant(self.y_mm[idx], self.A[idx], self.b[idx], self.B_f[idx], self.C_z[idx], self.D_z[idx],
                            self.n_m, self.tau, self.time_scale, self.d)

    def joined(self, other: SampledPlant) -> SampledPlant:
        """This plant's grid points followed by those of ``other`` (same coordinates)."""
        def cat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.concatenate([a, b])
        return SampledPlant(cat(self.y_mm, other.y_mm), cat(self.A, other.A), cat(self.b, other.b),
                            cat(self.B_f, other.B_f), cat(self.C_z, other.C_z), cat(self.D_z, other.D_z),
                            self.n_m, self.tau, self.time_scale, self.d)


def normalisation_for(aug: AugmentedPlant, plant, profile, shaping, v_max_kV: float) -> Normalisation:
    """The normalised coordinates of the module docstring for this design problem."""
    y = aug.y_mm
    A = plant.A(y)
    omega_ref = float(np.median(np.max(np.abs(np.linalg.eigvals(A)), axis=1)))
    x3_ref = float(np.median(np.abs(plant.a31(y) / plant.a33(y))))
    t = [1.0 / shaping.omega_k_rad_per_s]
    if profile.is_dynamic:
        t += [1.0, float(np.sqrt(profile.k_star_N_per_mm / profile.m_star_N_s2_per_mm))]
    t += [1.0, omega_ref, x3_ref]
    f_ref = float(profile.k_star(np.array([profile.y0_star_mm]))[0]) * 1.0
    omega_slow = shaping.omega_k_rad_per_s
    if profile.is_dynamic:
        omega_slow = min(omega_slow, t[2])
    return Normalisation(t=np.array(t), f_ref_N=f_ref, u_ref_kV2=v_max_kV**2, omega_ref_rad_per_s=omega_ref,
                         time_scale_rad_per_s=float(np.sqrt(omega_ref * omega_slow)))


def sym(M: np.ndarray) -> np.ndarray:
    """He{M} = M + M^T on the last two axes."""
    return M + np.swapaxes(M, -1, -2)


def lmi24(npl: NormalisedPlant, P1: np.ndarray, P2: np.ndarray, Y: np.ndarray, lam2) -> np.ndarray:
    """Left-hand side of (24) at every grid point, shape (N, n_m + 3, n_m + 3).

    Parameters
    ----------
    P1 : (n_m, n_m), P2 : (1, 1), Y : (n_m,), lam2 : float
        Decision variables of (22)-(23) and lambda^2, in normalised coordinates.

    Notes
    -----
    Rows/columns (x_m, x3, f, z); (24) requires the result to be negative definite::

        [ H           A12 P2 + P1 A21^T   B_1f    P1 C_1z^T ]
        [ .           He{A22 P2}          0       0         ]
        [ .           .                   -I      D_f^T     ]
        [ .           .                   .       -lam^2 I  ]

    with H = He{A11 P1 - B_1u Y} (25).  z does not depend on x3, so C_z = [C_1z, 0].
    """
    m = npl.n_m
    N = npl.N
    A11, A12 = npl.A[:, :m, :m], npl.A[:, :m, m:]
    A21, A22 = npl.A[:, m:, :m], npl.A[:, m:, m:]
    B1u, B1f, C1z = npl.B_u[:, :m], npl.B_f[:, :m], npl.C_z[:, :m]
    n = m + 3
    L = np.zeros((N, n, n))
    H = sym(A11 @ P1 - B1u[:, :, None] * Y[None, None, :])  # (25)
    L[:, :m, :m] = H
    L12 = A12 @ P2 + P1 @ np.swapaxes(A21, 1, 2)  # (24), block (1,2)
    L[:, :m, m:m + 1] = L12
    L[:, m:m + 1, :m] = np.swapaxes(L12, 1, 2)
    L[:, m:m + 1, m:m + 1] = sym(A22 @ P2)
    L[:, :m, m + 1] = B1f
    L[:, m + 1, :m] = B1f
    PC = np.einsum("ij,nj->ni", P1, C1z)
    L[:, :m, m + 2] = PC
    L[:, m + 2, :m] = PC
    L[:, m + 1, m + 1] = -1.0
    L[:, m + 1, m + 2] = npl.D_f
    L[:, m + 2, m + 1] = npl.D_f
    L[:, m + 2, m + 2] = -lam2
    return L


def lmi27(P1: np.ndarray, Y: np.ndarray, gamma2, W: np.ndarray, npl: NormalisedPlant) -> np.ndarray:
    """Left-hand side of (27), shape (n_m + 1, n_m + 1); (27) requires it positive definite.

    [[P1~ W^-T + W^-1 P1~ - I, Y~^T], [Y~, gamma^2]] in normalised coordinates; by Proposition 1
    it implies ||K~ W|| < gamma (28).  ``P1``, ``Y`` are the solver variables; with the solver
    scaling D_m and time scale omega_t, P1~ = omega_t D_m P1 D_m and Y~ = omega_t Y D_m, which
    restores the normalised (27) exactly.
    """
    m = P1.shape[0]
    Wi = np.linalg.inv(W)
    w = npl.time_scale
    d = np.ones(m) if npl.d is None else npl.d[:m]
    P1n = w * (d[:, None] * P1 * d[None, :])
    Yn = w * Y * d
    out = np.zeros((m + 1, m + 1))
    out[:m, :m] = P1n @ Wi.T + Wi @ P1n - np.eye(m)  # (27)
    out[:m, m] = Yn
    out[m, :m] = Yn
    out[m, m] = gamma2
    return out


def bmi19(npl: NormalisedPlant, P: np.ndarray, K_hat: np.ndarray, lam2) -> np.ndarray:
    """Left-hand side of the BMI (19) at every grid point, shape (N, n_a + 2, n_a + 2).

    Parameters
    ----------
    P : (n_a, n_a)
        Full symmetric Lyapunov matrix (solver coordinates), not restricted to (22).
    K_hat : (n_m,)
        Gain in solver coordinates (u^ = -K^ x^_m); ``Normalisation.gain_from_solver`` maps it to K~.
    lam2 : float
        lambda^2.

    Notes
    -----
    Rows/columns (x_a, f, z); (19) requires the result to be negative definite::

        [ He{(A_a - B_ua K C_ma) P}   B_fa    P C_za^T ]
        [ .                           -I      D_fa^T   ]
        [ .                           .       -lam^2 I ]

    The printed (19) writes the (1,1) block as He{A_a P - B_ua K C_ma P}: the same matrix.  With
    P = diag(P1, P2) (22) and K = Y P1^-1 (23) this is (24) entry by entry (x_a = [x_m, x3]).
    The time scale and the balancing of the solver coordinates act on (19) by congruence exactly
    as on (24), so the solver-coordinate P certifies the same K.
    """
    N = npl.N
    n = npl.A.shape[1]
    m = npl.n_m
    KC = np.zeros(n)
    KC[:m] = K_hat  # K C_ma
    A_cl = npl.A - npl.B_u[:, :, None] * KC[None, None, :]  # (18) in (15)
    L = np.zeros((N, n + 2, n + 2))
    L[:, :n, :n] = sym(A_cl @ P)  # (19), block (1,1)
    L[:, :n, n] = npl.B_f
    L[:, n, :n] = npl.B_f
    PC = npl.C_z @ P  # rows: (P C_z^T)^T, P symmetric
    L[:, :n, n + 1] = PC
    L[:, n + 1, :n] = PC
    L[:, n, n] = -1.0
    L[:, n, n + 1] = npl.D_f
    L[:, n + 1, n] = npl.D_f
    L[:, n + 1, n + 1] = -lam2
    return L


def sampled_slack(P1: np.ndarray, G21: np.ndarray, G2: np.ndarray) -> np.ndarray:
    """The slack G = [[P1, 0], [G21, G2]] of :func:`lmi_sampled` (rows x_m, then the other states)."""
    m, nu = P1.shape[0], G2.shape[0]
    G = np.zeros((m + nu, m + nu))
    G[:m, :m] = P1
    G[m:, :m] = G21
    G[m:, m:] = G2
    return G


def lmi_sampled(spl: SampledPlant, P1: np.ndarray, Y: np.ndarray, G21: np.ndarray, G2: np.ndarray,
                Pt: np.ndarray, lam2) -> np.ndarray:
    """Sampled-data counterpart of (24): left-hand side at every grid point, shape (N, 2n + 2, 2n + 2),
    required negative definite.

    Parameters
    ----------
    spl : SampledPlant
        The loop at the control rate with the computation delay and the amplifier (delta form).
    P1 : (n_m, n_m), Y : (n_m,)
        The decision variables of (22)-(23), shared with (24): K^ = Y P1^-1 (32).
    G21 : (n - n_m, n_m), G2 : (n - n_m, n - n_m)
        The rest of the slack G = [[P1, 0], [G21, G2]].
    Pt : (n, n)
        Lyapunov matrix of the sampled loop (full, one for the whole grid).
    lam2 : float
        lambda^2.

    Notes
    -----
    For the discrete system xi+ = A_d xi + B w, z = C xi + D w, the extended bounded-real lemma of
    de Oliveira, Geromel and Bernussou (2002) states ||T_wz||_inf < lambda iff some P = P^T and G
    satisfy

        [ P        A_d G       B    0      ]
        [ .        G + G^T - P  0    G^T C^T ]  > 0 .
        [ .        .            I    D^T    ]
        [ .        .            .    lam^2 I ]

    The slack decouples the gain from the Lyapunov matrix: with A_d = A0 - b K C_m and a slack
    G = [[P1, 0], [G21, G2]] (zero upper-right block), K C_m G = [K P1, 0] = [Y, 0], so the
    condition is linear in (Pt, P1, G21, G2, Y) while P itself is full.  Block-diagonal P (22)
    is too restrictive here: the delay line and the amplifier carry the input to x_m, and with
    P = diag(P1, P2) the condition failed even for gains whose sampled loop has an l2 gain of 0.88.

    At 5 kHz A_d = I + Tc A_delta is close to I and the matrix above is ill-conditioned; with
    A_d = I + tau A^, B = tau B^ (solver time unit), P = tau Pt and G = tau G~, the congruence that
    subtracts the second block row from the first and scales the rows by 1 / tau and 1 / sqrt(tau)
    gives the equivalent, well-scaled form evaluated here (its negative)::

        [ -He{A^ G}   sqrt(tau) A^ G + (Pt - G^T)/sqrt(tau)   B^   -G^T C^T          ]
        [ .           G + G^T - Pt                            0    sqrt(tau) G^T C^T  ]  > 0
        [ .           .                                       1    D                 ]
        [ .           .                                       .    lam^2             ]

    As tau -> 0 it becomes the continuous bounded-real lemma of (24) in Pt.  Pt > 0 follows from
    it.  The frozen-point certificate of the discrete l2 gain from the held force to z at the
    control samples, and of the stability of the loop that runs.
    """
    n, m = spl.n, spl.n_m
    N = spl.N
    G = sampled_slack(P1, G21, G2)
    KC = np.zeros(n)
    KC[:m] = Y  # K^ C_m G = [Y, 0]
    AG = spl.A @ G - spl.b[:, :, None] * KC[None, None, :]
    r = math.sqrt(spl.tau)
    CG = spl.C_z @ G  # rows: (G^T C^T)^T
    M = np.zeros((N, 2 * n + 2, 2 * n + 2))
    M[:, :n, :n] = -sym(AG)
    M12 = r * AG + (Pt - G.T)[None] / r
    M[:, :n, n:2 * n] = M12
    M[:, n:2 * n, :n] = np.swapaxes(M12, 1, 2)
    M[:, n:2 * n, n:2 * n] = (G + G.T - Pt)[None]
    M[:, :n, 2 * n] = spl.B_f
    M[:, 2 * n, :n] = spl.B_f
    M[:, :n, 2 * n + 1] = -CG
    M[:, 2 * n + 1, :n] = -CG
    M[:, n:2 * n, 2 * n + 1] = r * CG
    M[:, 2 * n + 1, n:2 * n] = r * CG
    M[:, 2 * n, 2 * n] = 1.0
    M[:, 2 * n, 2 * n + 1] = spl.D_z
    M[:, 2 * n + 1, 2 * n] = spl.D_z
    M[:, 2 * n + 1, 2 * n + 1] = lam2
    return -M


def norm_KW(K_tilde: np.ndarray, W: np.ndarray) -> float:
    """||K~ W|| (the induced 2-norm of the row K~ W), which (20) bounds by gamma."""
    return float(np.linalg.norm(np.atleast_2d(K_tilde) @ W, 2))
