"""LMI eigenvalue problem (24), (27) on a grid of y, solved with cvxpy; K = Y P1^-1 (32).

The only module that imports cvxpy.  Constraints are assembled without a per-point loop of
cvxpy atoms: (24) is affine in the decision vector theta = [svec(P1), P2, Y, gamma^2], so its
value at every grid point is ``G @ theta + h`` with G and h computed in NumPy by evaluating
:func:`conditions.lmi24` on the basis of theta.  cvxpy then sees one affine expression and N
PSD cones.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from .conditions import NormalisedPlant, lmi24, lmi27

log = logging.getLogger(__name__)

SOLVED, INFEASIBLE, UNSOLVED = "solved", "infeasible", "numerically_unsolved"


@dataclass(frozen=True)
class Attempt:
    """One solver call: name, settings, cvxpy status and seconds spent.

    ``solve_s`` is the wall time of ``Problem.solve``; of it, ``compile_s`` is cvxpy's
    canonicalisation and ``solver_s`` the time the solver itself reports.
    """

    solver: str = field(metadata=declared("-", "solver name"))
    settings: str = field(metadata=declared("-", "phase and settings of the call"))
    status: str = field(metadata=declared("-", "cvxpy status (and why an answer was rejected)"))
    solve_s: float = field(metadata=declared("s", "wall time of Problem.solve", volatile=True))
    compile_s: float = field(default=float("nan"), metadata=declared(
        "s", "of solve_s, cvxpy canonicalisation (nan: not reported)", volatile=True))
    solver_s: float = field(default=float("nan"), metadata=declared(
        "s", "of solve_s, time the solver reports (nan: not reported)", volatile=True))


@dataclass(frozen=True)
class LmiSolution:
    """Outcome of the LMI problem in normalised coordinates.

    Attributes
    ----------
    outcome : {'solved', 'infeasible', 'numerically_unsolved'}
    P1 : (n_m, n_m), P2 : (1, 1), Y : (n_m,), gamma : float
        Decision variables (None unless solved).
    K_hat : (n_m,)
        Gain Y P1^-1 (32) in solver coordinates (see ``Normalisation.gain_from_solver``).
    attempts : list of Attempt
    build_s : float
        Seconds spent building the problem (NumPy basis + cvxpy problem object).
    """

    outcome: str
    P1: np.ndarray | None
    P2: np.ndarray | None
    Y: np.ndarray | None
    gamma: float | None
    K_hat: np.ndarray | None
    attempts: list[Attempt] = field(default_factory=list)
    build_s: float = 0.0


def _layout(m: int):
    iu = np.triu_indices(m)
    n_p1 = iu[0].size
    return iu, n_p1, n_p1 + 1 + m + 1  # svec(P1), P2, Y, gamma^2


def unpack(theta: np.ndarray, m: int):
    """theta -> (P1, P2, Y, gamma^2)."""
    iu, n_p1, _ = _layout(m)
    P1 = np.zeros((m, m))
    P1[iu] = theta[:n_p1]
    P1 = P1 + np.triu(P1, 1).T
    P2 = np.array([[theta[n_p1]]])
    Y = np.asarray(theta[n_p1 + 1:n_p1 + 1 + m])
    return P1, P2, Y, float(theta[-1])


def affine_basis(fun, n_theta: int):
    """Write an affine ``fun(theta)`` as h + G theta; returns (G (..., n_theta), h)."""
    zero = np.zeros(n_theta)
    h = fun(zero)
    G = np.empty(h.shape + (n_theta,))
    for j in range(n_theta):
        e = zero.copy()
        e[j] = 1.0
        G[..., j] = fun(e) - h
    return G, h


def _build(npl: NormalisedPlant, lam: float, W: np.ndarray, lam_free: bool):
    """NumPy bases of (24) (G24 (N, n, n, n_theta), h24) and (27) (G27, h27) in theta."""
    m = npl.n_m
    _, _, n_theta = _layout(m)
    if lam_free:  # lambda^2 becomes the last entry of theta
        def f24(th):
            P1, P2, Y, _ = unpack(th[:-1], m)
            return lmi24(npl, P1, P2, Y, th[-1])

        def f27(th):
            P1, _, Y, g = unpack(th[:-1], m)
            return lmi27(P1, Y, g, W, npl)
        n_theta += 1
    else:
        def f24(th):
            P1, P2, Y, _ = unpack(th, m)
            return lmi24(npl, P1, P2, Y, lam**2)

        def f27(th):
            P1, _, Y, g = unpack(th, m)
            return lmi27(P1, Y, g, W, npl)
    return affine_basis(f24, n_theta) + affine_basis(f27, n_theta) + (n_theta,)


LADDER: tuple[tuple[str, dict[str, float | int], str], ...] = (
    ("CLARABEL", {}, "defaults"),
    ("CLARABEL", dict(max_iter=400, static_regularization_constant=1e-7, equilibrate_max_iter=50),
     "max_iter=400, static_reg=1e-7, equilibrate_max_iter=50"),
    ("CLARABEL", dict(max_iter=400, tol_gap_abs=1e-7, tol_gap_rel=1e-7, tol_feas=1e-7,
                      static_regularization_constant=1e-6, equilibrate_max_iter=50),
     "max_iter=400, tol=1e-7, static_reg=1e-6, equilibrate_max_iter=50"),
    ("SCS", dict(eps_abs=1e-7, eps_rel=1e-7, max_iters=20000), "eps=1e-7, max_iters=2e4"),
)
"""Solver ladder, tried in order until one gives an accepted answer."""

GAMMA2_BACKOFF = 1.10
"""Phase 2 allows gamma^2 up to 1.10 x the phase-1 optimum (gamma within 4.9 %) in exchange for a
solution pushed into the interior of (24), (27): the certificate then survives rounding and is
checked with a clear margin instead of sitting on the boundary where interior-point solvers
stop ('AlmostSolved')."""


def solve_lmi(npl: NormalisedPlant, lam: float, W: np.ndarray, margin: float,
              lam_free: bool = False, centre: bool = True) -> LmiSolution:
    """Minimise gamma^2 subject to (24) at every grid point, (27), P1 > 0, P2 > 0.

    Parameters
    ----------
    npl : NormalisedPlant
        Augmented plant on the design grid, normalised coordinates.
    lam : float
        L2-gain bound lambda of (24).
    W : (n_m, n_m)
        Weight of (27), normalised coordinates.
    margin : float
        Strict inequalities are imposed as ``<= -margin I`` / ``>= margin I`` (normalised units).
    lam_free : bool
        Diagnostic mode: lambda^2 becomes a variable and is minimised instead of gamma^2; the
        returned ``gamma`` is then the smallest achievable lambda.
    centre : bool
        Run phase 2; without it the phase-1 optimum is returned (used to balance coordinates).

    Notes
    -----
    Phase 1 minimises gamma^2 (the LMI eigenvalue problem after (32)).  Phase 2 fixes
    gamma^2 <= GAMMA2_BACKOFF x optimum and maximises the margin t of (24) at every grid point,
    of (24), which returns a strictly interior, well-conditioned certificate.  Each phase walks the
    solver ladder LADDER: an 'optimal' or certified 'infeasible' ends the walk, an inaccurate
    outcome is kept as a candidate and the next rung tried, a solver error moves on.  Whatever
    is returned is only a candidate: :mod:`dea_ic_cli.design.verify` decides.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    m = npl.n_m
    n = npl.lmi_size
    N = npl.N
    G24, h24, G27, h27, n_theta = _build(npl, lam, W, lam_free)
    _, n_p1, _ = _layout(m)
    i_obj = n_theta - 1  # gamma^2, or lambda^2 in diagnostic mode

    theta = cp.Variable(n_theta)
    t = cp.Variable()
    E24 = G24.reshape(N * n * n, n_theta) @ theta + h24.reshape(-1)
    L27 = cp.reshape(G27.reshape(-1, n_theta) @ theta + h27.reshape(-1), (m + 1, m + 1), order="C")
    P1e = cp.reshape(theta[:n_p1] @ _svec_to_full(m, n_p1), (m, m), order="C")

    def constraints(slack):
        cons = []
        for k in range(N):  # one affine slice per grid point; the algebra was done in NumPy
            Lk = cp.reshape(E24[k * n * n:(k + 1) * n * n], (n, n), order="C")
            cons.append(-Lk >> slack * np.eye(n))  # (24) < 0
        cons.append(L27 >> margin * np.eye(m + 1))  # (27) > 0
        cons.append(P1e >> margin * np.eye(m))  # P1 > 0
        cons.append(theta[n_p1] >= margin)  # P2 > 0
        return cons

    phase1 = cp.Problem(cp.Minimize(theta[i_obj]), constraints(margin))
    g_max = cp.Parameter(nonneg=True)
    phase2 = cp.Problem(cp.Maximize(t), constraints(t) + [theta[i_obj] <= g_max, t <= 1.0])
    build_s = time.perf_counter() - t0

    attempts: list[Attempt] = []

    def strictly_feasible(th) -> bool:
        """NumPy check of the candidate on the design grid: (24) < 0, (27) > 0, P1, P2 > 0."""
        P1, P2, Y, g = unpack(th[:-1] if lam_free else th, m)
        lam2 = th[-1] if lam_free else lam**2
        return bool(np.linalg.eigvalsh(lmi24(npl, P1, P2, Y, lam2)).max() < 0
                    and np.linalg.eigvalsh(lmi27(P1, Y, g, W, npl)).min() > 0
                    and np.linalg.eigvalsh(P1).min() > 0 and P2[0, 0] > 0)

    def walk(prob, phase, validate):
        candidate = None
        for solver, opts, label in LADDER:
            t1 = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    prob.solve(solver=solver, **opts)
                status = prob.status
            except cp.error.SolverError as exc:
                status = f"solver_error: {str(exc).splitlines()[0][:120]}"
            stats = getattr(prob, "solver_stats", None)
            attempts.append(Attempt(solver, f"{phase}: {label}", status, time.perf_counter() - t1,
                                    float(getattr(prob, "compilation_time", None) or float("nan")),
                                    float(getattr(stats, "solve_time", None) or float("nan"))))
            log.info("LMI %s, %s (%s): %s in %.2fs", phase, solver, label, status, attempts[-1].solve_s)
            if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and theta.value is not None:
                th = np.array(theta.value)
                if validate and not strictly_feasible(th):
                    a = attempts[-1]
                    attempts[-1] = Attempt(solver, a.settings, f"{status}, rejected: not strictly feasible on "
                                           "the design grid", a.solve_s, a.compile_s, a.solver_s)
                    continue
                candidate = th
                if status == cp.OPTIMAL:
                    return candidate, status
            if status == cp.INFEASIBLE:
                return None, status
        return candidate, "inaccurate" if candidate is not None else "unsolved"

    th1, st1 = walk(phase1, "phase 1 (min gamma^2)", validate=False)
    if th1 is None:
        outcome = INFEASIBLE if st1 == cp.INFEASIBLE else UNSOLVED
        return LmiSolution(outcome, None, None, None, None, None, attempts, build_s)
    th = th1
    if centre:
        g_max.value = GAMMA2_BACKOFF * max(float(th1[i_obj]), margin)
        th2, _ = walk(phase2, "phase 2 (centre)", validate=True)
        th = th2 if th2 is not None else th1
    P1, P2, Y, g = unpack(th[:-1] if lam_free else th, m)
    if lam_free:
        g = float(th[-1])
    K_hat = np.linalg.solve(P1, Y)  # (32): K = Y P1^-1 (P1 symmetric)
    return LmiSolution(SOLVED, P1, P2, Y, float(np.sqrt(max(g, 0.0))), K_hat, attempts, build_s)


def _svec_to_full(m: int, n_p1: int) -> np.ndarray:
    """Matrix S (n_p1, m*m) with full(P1).ravel() = svec(P1) @ S."""
    iu = np.triu_indices(m)
    S = np.zeros((n_p1, m * m))
    for j, (a, b) in enumerate(zip(*iu)):
        S[j, a * m + b] = 1.0
        S[j, b * m + a] = 1.0
    return S
