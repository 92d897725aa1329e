"""Solver-independent verification of a design (NumPy/SciPy only).

Given the returned P1, P2, Y and K, re-evaluate on the design grid and on a grid at least ten
times denser: the LMI (24) (largest eigenvalue, must be < 0), P1 > 0, P2 > 0, (27) (smallest
eigenvalue, must be > 0), the closed-loop spectral abscissa of (15) with (18) (must be < 0), the
frozen-point H-infinity norm from f to z (Hamiltonian bisection, must be <= lambda) and
||K~ W|| against gamma (28).  A design is reported as designed only if every check passes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from ..model.augmented import AugmentedPlant
from .conditions import Normalisation, NormalisedPlant, lmi24, lmi27

HINF_REL_TOL = 1e-6
"""Relative accuracy of the H-infinity norm bisection."""


@dataclass(frozen=True)
class Check:
    """One verification check: ``value`` compared with ``limit`` by ``relation``."""

    name: str = field(metadata=declared("-", "what is checked, with its unit where it has one"))
    value: float = field(metadata=declared("unit named in the check", "the evaluated quantity"))
    relation: str = field(metadata=declared("-", "'<', '<=' or '>': how value must compare with limit"))
    limit: float = field(metadata=declared("unit named in the check", "the bound the value is compared with"))
    passed: bool = field(metadata=declared("-", "value relation limit holds"))
    where_y_mm: float | None = field(default=None, metadata=declared(
        "mm", "grid point of the worst value (absent for global checks)"))

    def describe(self) -> str:
        at = f" at y = {self.where_y_mm:.3f} mm" if self.where_y_mm is not None else ""
        return f"{self.name}: {self.value:.4g} {self.relation} {self.limit:.4g}{at} -> {'ok' if self.passed else 'FAILED'}"


@dataclass(frozen=True)
class Verification:
    """All checks and the per-point curves behind them (axis 0 = dense grid point).

    Fields declare their units and meaning (``field(metadata=...)``).
    """

    passed: bool = field(metadata=declared("-", "every check passed"))
    checks: tuple[Check, ...] = field(metadata=declared(
        "-", "one entry per check, in the order they were run", "(22), (24), (27), (28)"))
    y_dense_mm: np.ndarray = field(metadata=declared(
        "mm", "dense verification grid (at least 10x the design grid)", shape="(M,)"))
    lmi24_max_eig_dense: np.ndarray = field(metadata=declared(
        "- (solver units)", "largest eigenvalue of (24) on the dense grid (< 0 required), axis 0 = dense grid point",
        "(24)", shape="(M,)"))
    lmi24_max_eig_grid: np.ndarray = field(metadata=declared(
        "- (solver units)", "largest eigenvalue of (24) on the design grid, axis 0 = design grid point", "(24)",
        shape="(N,)"))
    spectral_abscissa_dense: np.ndarray = field(metadata=declared(
        "1/s", "max Re eig of the frozen closed loop, axis 0 = dense grid point", "(15), (18)", shape="(M,)"))
    hinf_dense: np.ndarray = field(metadata=declared(
        "N/N", "frozen-point H-infinity norm f -> z (<= lambda), axis 0 = dense grid point", "(24)", shape="(M,)"))
    poles_dense: np.ndarray = field(repr=False, metadata=declared(
        "1/s (real part), rad/s (imaginary part)", "frozen closed-loop poles (complex), axis 0 = dense grid point",
        "(15), (18)", shape="(M, n_a)"))

    @property
    def worst_lmi_margin(self) -> float:
        """-max eigenvalue of (24) over the dense grid (> 0 means satisfied)."""
        return float(-self.lmi24_max_eig_dense.max())

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]


def hinf_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, rel_tol: float = HINF_REL_TOL) -> float:
    """H-infinity norm of a stable (A, B, C, D) by the Boyd-Balakrishnan / Bruinsma-Steinbuch
    Hamiltonian iteration.

    Parameters
    ----------
    A : (n, n), B : (n, m), C : (p, n), D : (p, m)

    Notes
    -----
    For gamma > sigma_max(D), gamma is below the norm iff the Hamiltonian
    H(gamma) has an eigenvalue on the imaginary axis; the frequencies of those eigenvalues bound
    the intervals where sigma_max(G(jw)) > gamma, and their midpoints give the next lower bound.
    Returns inf if A is not Hurwitz.
    """
    n = A.shape[0]
    if np.max(np.linalg.eigvals(A).real) >= 0:
        return float("inf")

    def sigma(w):
        G = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
        return float(np.linalg.svd(G, compute_uv=False)[0])

    ev = np.linalg.eigvals(A)
    cands = [0.0] + [abs(e) for e in ev] + [abs(e.imag) for e in ev]
    g_lb = max([float(np.linalg.svd(D, compute_uv=False)[0])] + [sigma(w) for w in cands])
    for _ in range(60):
        g = (1.0 + 2.0 * rel_tol) * g_lb
        R = g**2 * np.eye(D.shape[1]) - D.T @ D
        Ri = np.linalg.inv(R)
        Ah = A + B @ Ri @ D.T @ C
        H = np.block([[Ah, B @ Ri @ B.T],
                      [-C.T @ (np.eye(D.shape[0]) + D @ Ri @ D.T) @ C, -Ah.T]])
        lam = np.linalg.eigvals(H)
        scale = max(1.0, np.abs(lam).max())
        wi = np.sort(np.abs(lam[np.abs(lam.real) < 1e-8 * scale].imag))
        wi = np.unique(np.round(wi, 12))
        if wi.size < 2:
            return float(g)
        mids = 0.5 * (wi[:-1] + wi[1:])
        g_new = max(sigma(w) for w in mids)
        if g_new <= g_lb * (1 + rel_tol):
            return float(g)
        g_lb = g_new
    return float(g_lb)


def verify_design(aug_grid: AugmentedPlant, aug_dense: AugmentedPlant, norm: Normalisation,
                  P1: np.ndarray, P2: np.ndarray, Y: np.ndarray, K: np.ndarray, gamma: float,
                  lam: float, W: np.ndarray) -> Verification:
    """Run every check of the module docstring; ``K`` is the physical gain (n_m,)."""
    npg: NormalisedPlant = norm.apply(aug_grid)
    npd: NormalisedPlant = norm.apply(aug_dense)
    checks: list[Check] = []

    e_grid = np.linalg.eigvalsh(lmi24(npg, P1, P2, Y, lam**2)).max(axis=1)
    e_dense = np.linalg.eigvalsh(lmi24(npd, P1, P2, Y, lam**2)).max(axis=1)
    k = int(np.argmax(e_grid))
    checks.append(Check("LMI (24) max eigenvalue, design grid", float(e_grid[k]), "<", 0.0, bool(e_grid[k] < 0),
                        float(aug_grid.y_mm[k])))
    k = int(np.argmax(e_dense))
    checks.append(Check(f"LMI (24) max eigenvalue, dense grid ({aug_dense.y_mm.size} points)", float(e_dense[k]),
                        "<", 0.0, bool(e_dense[k] < 0), float(aug_dense.y_mm[k])))
    p1 = float(np.linalg.eigvalsh(P1).min())
    checks.append(Check("P1 min eigenvalue (22)", p1, ">", 0.0, p1 > 0))
    p2 = float(np.linalg.eigvalsh(np.atleast_2d(P2)).min())
    checks.append(Check("P2 min eigenvalue (22)", p2, ">", 0.0, p2 > 0))
    l27 = float(np.linalg.eigvalsh(lmi27(P1, Y, gamma**2, W, npg)).min())
    checks.append(Check("LMI (27) min eigenvalue", l27, ">", 0.0, l27 > 0))

    A_cl, B_f, C_z, D_f = aug_dense.closed_loop(K)
    poles = np.linalg.eigvals(A_cl)
    alpha = poles.real.max(axis=1)
    k = int(np.argmax(alpha))
    checks.append(Check("closed-loop spectral abscissa, dense grid (1/s)", float(alpha[k]), "<", 0.0,
                        bool(alpha[k] < 0), float(aug_dense.y_mm[k])))
    hinf = np.array([hinf_norm(A_cl[j], B_f[j][:, None], C_z[j][None, :], np.array([[D_f[j]]]))
                     for j in range(aug_dense.y_mm.size)])
    k = int(np.argmax(hinf))
    checks.append(Check("frozen-point H-inf norm f -> z, dense grid", float(hinf[k]), "<=", lam,
                        bool(hinf[k] <= lam), float(aug_dense.y_mm[k])))
    K_tilde = norm.gain_to_normalised(K)
    kw = float(np.linalg.norm(K_tilde @ W, 2))
    checks.append(Check("||K~ W|| (28)", kw, "<", gamma, kw < gamma))
    passed = all(c.passed for c in checks)
    return Verification(passed, tuple(checks), aug_dense.y_mm, e_dense, e_grid, alpha, hinf, poles)
