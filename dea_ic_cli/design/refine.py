"""Local refinement of the BMI (19)-(20) from the LMI solution: full P, true ||K~ W||.

The relaxation (22)-(27) buys convexity twice: P is block-diagonal (22), and ||K~ W|| is bounded
through (27), which is loose (gamma is several times ||K~ W|| on the shipped specs).  Starting from
the verified LMI design, this module decreases the true ||K~ W|| subject to (19) with a *full*
symmetric P, by inner convex approximations in the sense of Tran Dinh, Gumussoy, Michiels and Diehl
(IEEE TAC 57(6), 2012).

Method
------
(19) is affine in P except for the bilinear term -He{B_u K C_m P}.  At the current iterate
(P_k, K_k), with dP = P - P_k and dK = K - K_k,

    -He{b K C_m P} = -He{b (K_k C_m P + K C_m P_k - K_k C_m P_k)} - He{b dK C_m dP}

and for any eps > 0 (Young's inequality; ||dP||_2^2 <= ||dP||_F^2 and C_m^T C_m <= I)

    -He{b dK C_m dP}  <=  ||dK||^2 / eps  b b^T  +  eps ||dP||_F^2 I.

Replacing the bilinear term by the linearisation plus this bound gives a matrix F_k(P, K, s, t),
affine in (P, K, s, t) with s >= ||dK||^2 and t >= ||dP||_F^2 (two second-order cones), such that
F_k >= (19) everywhere and F_k = (19) at (P_k, K_k).  The subproblem

    minimise  gamma + rho_K s + rho_P t
    s.t.      F_k(P, K, s, t) <= -margin I at every grid point,  P >= margin I,
              ||K~ W|| <= gamma (20),  s >= ||dK||^2,  t >= ||dP||_F^2

is convex (an SDP of the size of (24)); its feasible set lies inside the BMI's and contains the
current iterate.

Guarantees
----------
In exact arithmetic: every iterate satisfies (19) on the grid (it satisfies F_k <= -margin I);
||K~ W|| never increases (the current iterate is feasible for the next subproblem with s = t = 0);
the costs converge.  Under the regularity assumptions of Tran Dinh et al. (Slater point of the
subproblems, bounded level set) every accumulation point is a KKT point of the BMI problem; this
is a local method and makes no claim of global optimality.  In floating point, nothing is taken on
trust: each solver answer must satisfy the true (19) on the design grid in NumPy, must decrease
||K~ W||, and must pass the full independent verification (callback ``verify``); the first iterate
that does not ends the refinement and the last verified one is returned, so the result is never
worse than, nor less verified than, the LMI design it started from.

Weights
-------
Any eps > 0 keeps the guarantees; it only sets how the step divides between K and P.  With
eps_j = ||b_j|| sigma at grid point j and sigma = REFINE_SIGMA ||K_k|| / ||P_k||_F, the bound
is ||b_j|| (||dK||^2 / sigma + sigma ||dP||_F^2).

Between grid points
-------------------
The iterates move to the boundary of (19) at the grid points, where the LMI design had been
centred; between them (19) can then fail.  Before a candidate is handed to the verification, (19)
is evaluated on the dense verification grid; if it fails there, the dense points where the
violation peaks are added to the constraint grid and the same subproblem is solved again (at
most REFINE_CUTS times per iteration).  The verification then still evaluates every dense point.
The added points are points where the current iterate was verified, so it normally stays feasible
for the next subproblem; should its margin there be below ``design.lmi_margin``, that subproblem
can be infeasible, and the refinement stops with the last verified iterate.

No centring step follows (unlike the LMI phase 2): every iterate is verified on the dense grid
as it stands, and a back-off would return part of the reduction.  The returned gamma is the
||K~ W|| of the previous iterate, which the verified one is strictly below.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from .conditions import NormalisedPlant, bmi19, norm_KW
from .lmi import Attempt, ConicBuilder, affine_basis, svec, walk_ladder
from .verify import Verification

log = logging.getLogger(__name__)

REFINE_MAX_ITER = 30
"""Iterations of the convex-concave loop (each one SDP of the size of (24))."""

REFINE_REL_TOL = 1e-3
"""Stop when one iteration decreases ||K~ W|| by less than this fraction."""

REFINE_PROX = 1e-3
"""Weight of the proximal terms rho_K s + rho_P t, relative to gamma / ||K_k||^2 and
gamma / ||P_k||_F^2: small, so that the step is set by the curvature bound, not by the damping."""


REFINE_CUTS = 4
"""Re-solves of one iteration with dense points added where (19) failed between grid points."""

REFINE_SIGMA = 0.1
"""Young weight sigma relative to ||K_k|| / ||P_k||_F (see Weights).  Tried during development on
fig8a, fig8c, fig9c and fig10a with 0.03, 0.1, 0.3 and 1: the final ||K~ W|| agreed within 4 %;
0.1 and 0.03 took 54 iterations over the four specs, 1 took 85 (49 on fig8a alone).  P has to
move much further than K from the block-diagonal start."""


@dataclass(frozen=True)
class RefineStep:
    """One iterate of the refinement.

    Attributes
    ----------
    norm_KW : float
        ||K~ W|| of the candidate.
    accepted : bool
        Passed the NumPy checks and the independent verification.
    note : str
        Why it was rejected ('' when accepted).
    """

    norm_KW: float = field(metadata=declared("-", "||K~ W|| of the candidate", "(20)"))
    accepted: bool = field(metadata=declared("-", "passed the NumPy checks and the independent verification"))
    note: str = field(default="", metadata=declared("-", "why it was rejected ('' when accepted)"))


@dataclass(frozen=True)
class Refinement:
    """Outcome of :func:`refine_bmi` (solver coordinates of the LMI solution it started from).

    Attributes
    ----------
    P : (n_a, n_a)
        Full Lyapunov matrix of (19) certifying ``K_hat``.
    K_hat : (n_m,)
        Refined gain in solver coordinates.
    gamma : float
        Certified bound on ||K~ W|| (20).
    norm_KW_start, norm_KW : float
        ||K~ W|| of the LMI design and of the returned one.
    steps : tuple of RefineStep
    stop : str
        Why the loop ended.
    attempts : tuple of Attempt
    seconds : float
    """

    P: np.ndarray = field(metadata=declared(
        "- (solver coordinates)", "full Lyapunov matrix of (19) certifying K_hat", "(19)", shape="(n_a, n_a)"))
    K_hat: np.ndarray = field(metadata=declared(
        "- (solver coordinates)", "refined gain u^ = -K^ x^_m (the start's when nothing was accepted)", "(18)",
        shape="(n_m,)"))
    gamma: float = field(metadata=declared("-", "certified bound on ||K~ W|| (nan when nothing was accepted)", "(20)"))
    norm_KW_start: float = field(metadata=declared("-", "||K~ W|| of the LMI design the refinement started from",
                                                   "(20)"))
    norm_KW: float = field(metadata=declared("-", "||K~ W|| of the returned gain", "(20)"))
    steps: tuple[RefineStep, ...] = field(metadata=declared("-", "every candidate, in order"))
    stop: str = field(metadata=declared("-", "why the loop ended"))
    attempts: tuple[Attempt, ...] = field(default=(), metadata=declared("-", "solver calls of the subproblems"))
    seconds: float = field(default=0.0, metadata=declared("s", "wall time of the refinement", volatile=True))
    verification: Verification | None = field(default=None, metadata=declared(
        "-", "verification of the returned certificate (the design's own when it was improved)", stored=False))

    @property
    def improved(self) -> bool:
        return self.norm_KW < self.norm_KW_start


def _layout(n: int, m: int):
    iu = np.triu_indices(n)
    n_p = iu[0].size
    return iu, n_p, n_p + m + 3  # svec(P), K, s, t, gamma


def _unpack(xi: np.ndarray, n: int, m: int):
    iu, n_p, _ = _layout(n, m)
    P = np.zeros((n, n))
    P[iu] = xi[:n_p]
    P = P + np.triu(P, 1).T
    K = np.asarray(xi[n_p:n_p + m])
    s, t, g = xi[n_p + m:n_p + m + 3]
    return P, K, float(s), float(t), float(g)


def subproblem(npl: NormalisedPlant, P_k: np.ndarray, K_k: np.ndarray, lam: float, W: np.ndarray,
               margin: float, rho: float = REFINE_PROX, sigma_rel: float = REFINE_SIGMA):
    """Conic data of the convex subproblem at (P_k, K_k) (module docstring).

    Decision vector [svec(P) (upper triangle by rows), K, s, t, gamma].
    """
    n = npl.A.shape[1]
    m = npl.n_m
    iu, n_p, n_x = _layout(n, m)
    lam2 = lam**2
    b = npl.B_u  # (N, n)
    nb = np.linalg.norm(b, axis=1)
    sigma = sigma_rel * max(float(np.linalg.norm(K_k)), 1e-12) / max(float(np.linalg.norm(P_k)), 1e-12)
    eps = np.maximum(nb * sigma, 1e-300)  # (N,) Young weight per grid point
    bbT = np.einsum("ni,nj->nij", b, b) / eps[:, None, None]
    base = bmi19(npl, P_k, K_k, lam2)

    def F(xi):  # the inner convex approximation F_k, affine in xi
        P, K, s, t, _ = _unpack(xi, n, m)
        L = bmi19(npl, P, K_k, lam2) + bmi19(npl, P_k, K, lam2) - base  # linearisation of (19)
        L[:, :n, :n] += s * bbT + t * eps[:, None, None] * np.eye(n)  # bound on the remainder
        return L

    G, h = affine_basis(F, n_x)
    bld = ConicBuilder(n_x)
    bld.psd(-G, -h - margin * np.eye(n + 2))  # (19) through F_k <= -margin I at every grid point

    def sel(k0, k1):  # rows picking xi[k0:k1]
        S = np.zeros((k1 - k0, n_x))
        S[np.arange(k1 - k0), np.arange(k0, k1)] = 1.0
        return S

    SP = np.zeros((n, n, n_x))
    SP[iu[0], iu[1], np.arange(n_p)] = 1.0
    SP[iu[1], iu[0], np.arange(n_p)] = 1.0
    bld.psd(SP, -margin * np.eye(n))  # P > 0
    i_s, i_t, i_g = n_p + m, n_p + m + 1, n_p + m + 2
    # s >= ||K - K_k||^2 as ((s + 1)/2, (s - 1)/2, K - K_k) in the second-order cone
    Gs = np.zeros((2 + m, n_x))
    Gs[0, i_s], Gs[1, i_s] = 0.5, 0.5
    Gs[2:] = sel(n_p, n_p + m)
    bld.soc(Gs, np.concatenate([[0.5, -0.5], -K_k]))
    # t >= ||P - P_k||_F^2, with the scaled svec (its Euclidean norm is the Frobenius norm)
    r, c = np.tril_indices(n)
    Gt = np.zeros((2 + r.size, n_x))
    Gt[0, i_t], Gt[1, i_t] = 0.5, 0.5
    Gt[2:] = svec(np.moveaxis(SP, -1, 0)).T
    bld.soc(Gt, np.concatenate([[0.5, -0.5], -svec(P_k)]))
    # (20): ||K~ W|| <= gamma, K~ = K^ D_m^-1
    d = np.ones(n) if npl.d is None else npl.d
    M = W / d[:m, None]  # K~ W = K^ (D_m^-1 W)
    Gg = np.zeros((1 + W.shape[1], n_x))
    Gg[0, i_g] = 1.0
    Gg[1:, n_p:n_p + m] = M.T
    bld.soc(Gg, np.zeros(1 + W.shape[1]))
    g0 = norm_KW(K_k / d[:m], W)
    c = np.zeros(n_x)
    c[i_g] = 1.0
    c[i_s] = rho * g0 / max(float(K_k @ K_k), 1e-12)  # proximal terms
    c[i_t] = rho * g0 / max(float(np.sum(P_k * P_k)), 1e-12)
    return bld.build(c)


def _peaks(e: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of e (N,) among its non-negative entries."""
    left = np.r_[True, e[1:] >= e[:-1]]
    right = np.r_[e[:-1] >= e[1:], True]
    return np.flatnonzero((e >= 0) & left & right)


def refine_bmi(npl: NormalisedPlant, P0: np.ndarray, K0: np.ndarray, lam: float, W: np.ndarray, margin: float,
               verify: Callable[[np.ndarray, np.ndarray, float], tuple[bool, Verification | None]],
               npl_dense: NormalisedPlant | None = None,
               max_iter: int = REFINE_MAX_ITER, rel_tol: float = REFINE_REL_TOL) -> Refinement:
    """Decrease ||K~ W|| subject to (19) with a full P, from a verified start (P0, K0).

    Parameters
    ----------
    npl : NormalisedPlant
        Design-grid plant in the solver coordinates of the start.
    P0 : (n_a, n_a)
        Lyapunov matrix of the start, e.g. diag(P1, P2) of the LMI solution.
    K0 : (n_m,)
        Gain of the start in solver coordinates.
    lam, W, margin
        As in :func:`dea_ic_cli.design.lmi.solve_lmi`.
    verify : callable (P, K_hat, gamma) -> (passed, verification)
        The independent verification of a candidate certificate; only candidates that pass are
        accepted.
    npl_dense : NormalisedPlant, optional
        The dense verification grid in the same coordinates: where a candidate fails (19) there,
        those points join the constraint grid (module docstring).
    max_iter, rel_tol
        Iteration limit and relative-decrease stopping rule.

    Returns
    -------
    Refinement
        With ``K_hat = K0`` and ``P = P0`` when no candidate was accepted.
    """
    t0 = time.perf_counter()
    n = npl.A.shape[1]
    m = npl.n_m
    d = np.ones(n) if npl.d is None else npl.d
    lam2 = lam**2

    def kw(K):
        return norm_KW(K / d[:m], W)

    def holds(x) -> bool:
        """The true (19) on the design grid and P > 0, in NumPy."""
        P, K, *_ = _unpack(x, n, m)
        return bool(np.linalg.eigvalsh(P).min() > 0 and np.linalg.eigvalsh(bmi19(npl, P, K, lam2)).max() < 0)

    attempts: list[Attempt] = []
    steps: list[RefineStep] = []
    P_k, K_k = np.array(P0, dtype=float), np.array(K0, dtype=float)
    kw0 = kw(K_k)
    gamma_out, ver_out = None, None  # bound the accepted iterate was verified with, its verification
    stop = f"iteration limit ({max_iter})"
    grid = npl  # constraint grid: the design grid and the dense points added so far
    for it in range(max_iter):
        for _ in range(REFINE_CUTS + 1):
            prob = subproblem(grid, P_k, K_k, lam, W, margin)
            x, outcome = walk_ladder(prob, f"refine {it + 1} (min ||K~ W||, {grid.N} points)", holds, attempts)
            if x is None or npl_dense is None:
                break
            P, K, *_ = _unpack(x, n, m)
            bad = _peaks(np.linalg.eigvalsh(bmi19(npl_dense, P, K, lam2)).max(axis=1))
            if bad.size == 0:
                break
            grid = grid.joined(npl_dense.subset(bad))
        if x is None:
            stop = f"subproblem {it + 1} {outcome}"
            break
        P, K, *_ = _unpack(x, n, m)
        k_new, k_old = kw(K), kw(K_k)
        if not k_new < k_old:
            steps.append(RefineStep(k_new, False, "no decrease"))
            stop = "no decrease"
            break
        # verified against the previous norm: (20) with gamma = ||K~_k W|| is the descent itself
        ok, ver = verify(P, K, k_old)
        steps.append(RefineStep(k_new, ok, "" if ok else "failed verification"))
        if not ok:
            stop = f"iterate {it + 1} failed verification"
            break
        P_k, K_k, gamma_out, ver_out = P, K, k_old, ver
        if k_old - k_new < rel_tol * k_old:
            stop = "converged"
            break
    log.info("BMI refinement: ||K~ W|| %.4g -> %.4g (%s)", kw0, kw(K_k), stop)
    return Refinement(P=P_k, K_hat=K_k, gamma=float("nan") if gamma_out is None else float(gamma_out),
                      norm_KW_start=kw0, norm_KW=kw(K_k), steps=tuple(steps), stop=stop,
                      attempts=tuple(attempts), seconds=time.perf_counter() - t0, verification=ver_out)
