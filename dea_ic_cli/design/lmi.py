"""LMI eigenvalue problem (24), (27) on a grid of y, laid out for the conic solvers; K = Y P1^-1 (32).

The only module that imports a solver (clarabel, scs).

Construction
------------
Every condition is affine in the decision vector, here theta = [svec(P1), P2, Y, gamma^2], so its
value at every grid point is ``G @ theta + h``.  G and h come from evaluating the single NumPy
home of the condition (:mod:`dea_ic_cli.design.conditions`) on the basis of theta
(:func:`affine_basis`: n_theta + 1 vectorised evaluations, each linear in the number of grid
points N).  :class:`ConicBuilder` then stacks these blocks, in NumPy, into the standard conic form
that Clarabel and SCS both solve::

    minimise c^T x   subject to   A x + s = b,   s in K = R+^l x SOC x PSD_1 x ... x PSD_N

with each symmetric block written as its scaled svec (upper triangle by columns, off-diagonal
entries times sqrt(2): Clarabel's ``PSDTriangleConeT`` convention; SCS takes the lower triangle by
columns, a fixed permutation of the same rows).  Nothing in the construction loops over grid points
in Python, so building and compiling grow linearly in N, and the solver receives the problem
without a modelling layer in between.

Outcomes
--------
Each solve walks the solver ladder :data:`LADDER`.  An answer the solver calls optimal or
inaccurate is a candidate only after an evaluation of the original conditions in NumPy
(``conditions.lmi24``/``lmi27``, not the assembled rows) shows it strictly feasible on the design
grid; the one exception is a solve whose answer only sets the scaling of the next one.  An
infeasibility claim counts only when a Farkas certificate checks out in NumPy
(:func:`certifies_infeasible`), and a certified infeasibility from any rung is decisive: it
outweighs an inaccurate candidate from another rung.  When phase 1 yields neither a point nor a
certificate, the always-feasible margin-maximisation problem decides (its dual, checked in NumPy,
either bounds the margin below the required one or yields a certificate).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..declare import declared
from .conditions import NormalisedPlant, SampledPlant, lmi24, lmi27, lmi_sampled

log = logging.getLogger(__name__)

SOLVED, INFEASIBLE, UNSOLVED = "solved", "infeasible", "numerically_unsolved"

OPTIMAL, OPTIMAL_INACCURATE = "optimal", "optimal_inaccurate"
INFEASIBLE_STATUS, INFEASIBLE_INACCURATE = "infeasible", "infeasible_inaccurate"
"""Solver statuses, in cvxpy's vocabulary (what design.h5 has always recorded)."""

INFEASIBILITY_BOX = 1e6
"""Bound on |x_i| (solver coordinates) within which a Farkas certificate must prove infeasibility.

In solver coordinates the balanced P1 is close to the identity and a normalised gain of 1e6 would
command a million times the actuation range per millimetre, so no acceptable design lies outside
this box; a certificate that only excludes a smaller box is not counted as a proof."""

CERTIFICATE_SLACK = 0.5
"""A certificate z with b^T z = -1 proves infeasibility in the box when ||A^T z||_1 x BOX <= 0.5:
then z^T (b - A x) <= -0.5 < 0 for every x in the box, impossible for b - A x in K and z in K*."""


@dataclass(frozen=True)
class Attempt:
    """One solver call: name, settings, status and seconds spent.

    ``solve_s`` is the wall time of the call; of it, ``compile_s`` is the solver's setup (its
    problem object: presolve, equilibration, KKT structure) and ``solver_s`` the time the solver
    itself reports for the iterations.
    """

    solver: str = field(metadata=declared("-", "solver name"))
    settings: str = field(metadata=declared("-", "phase and settings of the call"))
    status: str = field(metadata=declared(
        "-", "solver status (optimal, optimal_inaccurate, infeasible, ...) and what the NumPy checks made of "
        "the answer (rejected / infeasibility certificate verified or not)"))
    solve_s: float = field(metadata=declared("s", "wall time of the call", volatile=True))
    compile_s: float = field(default=float("nan"), metadata=declared(
        "s", "of solve_s, the solver's setup (nan: not reported)", volatile=True))
    solver_s: float = field(default=float("nan"), metadata=declared(
        "s", "of solve_s, time the solver reports for its iterations (nan: not reported)", volatile=True))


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
        Seconds spent constructing the problems: NumPy bases of the conditions and the sparse
        conic data.
    Pt, G21, G2 : arrays or None
        The sampled-data certificate (:func:`~.conditions.lmi_sampled`) when it was imposed.
    """

    outcome: str
    P1: np.ndarray | None
    P2: np.ndarray | None
    Y: np.ndarray | None
    gamma: float | None
    K_hat: np.ndarray | None
    attempts: list[Attempt] = field(default_factory=list)
    build_s: float = 0.0
    Pt: np.ndarray | None = None
    G21: np.ndarray | None = None
    G2: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------
# Conic data
# ---------------------------------------------------------------------------------------------
def svec_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and scale of the scaled svec of an n x n symmetric matrix.

    Order: upper triangle by columns (0,0), (0,1), (1,1), (0,2), ... -- equal to the lower triangle
    by rows, which is how ``np.tril_indices`` enumerates it -- with off-diagonal entries times
    sqrt(2) so that svec(X) . svec(Z) = trace(X Z) (Clarabel's ``PSDTriangleConeT``).
    """
    r, c = np.tril_indices(n)
    return r, c, np.where(r == c, 1.0, np.sqrt(2.0))


def svec(X: np.ndarray) -> np.ndarray:
    """Scaled svec of the last two axes of X (..., n, n) -> (..., n (n + 1) / 2)."""
    r, c, s = svec_index(X.shape[-1])
    return X[..., r, c] * s


def smat(v: np.ndarray, n: int) -> np.ndarray:
    """Inverse of :func:`svec` for one block."""
    r, c, s = svec_index(n)
    X = np.zeros((n, n))
    X[r, c] = v / s
    X[c, r] = v / s
    return X


def _scs_permutation(n: int) -> np.ndarray:
    """Row order of SCS's svec (lower triangle by columns) in terms of :func:`svec_index` rows."""
    r, c, _ = svec_index(n)
    pos = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(r, c))}
    ru, cu = np.triu_indices(n)  # lower triangle by columns = upper triangle by rows
    return np.array([pos[(int(b), int(a))] for a, b in zip(ru, cu)])


@dataclass(frozen=True)
class ConicProblem:
    """minimise c^T x subject to A x + s = b, s in R+^l x SOC(q_1) x ... x PSD(n_1) x ...

    Attributes
    ----------
    c : (n_x,)
    A : sparse (n_rows, n_x) CSC
    b : (n_rows,)
    n_nonneg : int
        Rows of the nonnegative orthant (first).
    soc : tuple of int
        Dimensions of the second-order cones (next), each (t, v) with ||v|| <= t.
    psd : tuple of int
        Sides of the PSD cones (last), each as :func:`svec` rows.
    """

    c: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    n_nonneg: int
    soc: tuple[int, ...]
    psd: tuple[int, ...]

    @property
    def n_x(self) -> int:
        return self.c.size

    def cone_slices(self):
        """(kind, slice, size) of every cone in row order; kind in 'l', 'q', 's'."""
        out = [("l", slice(0, self.n_nonneg), self.n_nonneg)] if self.n_nonneg else []
        k = self.n_nonneg
        for q in self.soc:
            out.append(("q", slice(k, k + q), q))
            k += q
        for n in self.psd:
            nv = n * (n + 1) // 2
            out.append(("s", slice(k, k + nv), n))
            k += nv
        return out

    def project_dual_cone(self, z: np.ndarray) -> np.ndarray:
        """Euclidean projection of z onto K* = K (every cone here is self-dual)."""
        z = np.array(z, dtype=float)
        if self.n_nonneg:
            z[:self.n_nonneg] = np.maximum(z[:self.n_nonneg], 0.0)
        k = self.n_nonneg
        for q in self.soc:
            t, v = z[k], z[k + 1:k + q]
            nv = float(np.linalg.norm(v))
            if nv > t:
                if nv <= -t:
                    z[k:k + q] = 0.0
                else:
                    a = 0.5 * (t + nv)
                    z[k] = a
                    z[k + 1:k + q] = a * v / nv
            k += q
        sizes = set(self.psd)
        starts = np.cumsum((k,) + tuple(n * (n + 1) // 2 for n in self.psd))[:-1]
        for n in sizes:  # one batched eigendecomposition per block size
            idx = np.flatnonzero(np.asarray(self.psd) == n)
            nv = n * (n + 1) // 2
            rows = starts[idx][:, None] + np.arange(nv)[None, :]
            r, c, s = svec_index(n)
            M = np.zeros((idx.size, n, n))
            M[:, r, c] = z[rows] / s
            M[:, c, r] = z[rows] / s
            w, V = np.linalg.eigh(M)
            Mp = np.einsum("kij,kj,klj->kil", V, np.maximum(w, 0.0), V)
            z[rows] = Mp[:, r, c] * s
        return z


class ConicBuilder:
    """Stacks affine conic constraints ``G x + h in cone`` on a decision vector of n_x entries.

    Constraints are added as whole blocks (all grid points at once); :meth:`build` lays them out in
    the row order both solvers accept (nonnegative orthant, second-order cones, PSD cones).
    """

    def __init__(self, n_x: int):
        self.n_x = n_x
        self._l: list[tuple[np.ndarray, np.ndarray]] = []
        self._q: list[tuple[np.ndarray, np.ndarray]] = []
        self._s: list[tuple[np.ndarray, np.ndarray]] = []

    def nonneg(self, G: np.ndarray, h: np.ndarray) -> None:
        """G (k, n_x) x + h (k,) >= 0."""
        self._l.append((np.atleast_2d(G), np.atleast_1d(h)))

    def soc(self, G: np.ndarray, h: np.ndarray) -> None:
        """G (q, n_x) x + h (q,) in the second-order cone (first entry >= norm of the rest)."""
        self._q.append((G, h))

    def psd(self, G: np.ndarray, h: np.ndarray) -> None:
        """G (k, n, n, n_x) x + h (k, n, n) positive semidefinite, for each of the k blocks.

        Only the lower triangle of each block is read (G and h are assumed symmetric).
        """
        if G.ndim == 3:
            G, h = G[None], h[None]
        self._s.append((G, h))

    def build(self, c: np.ndarray) -> ConicProblem:
        rows_A, rows_b, psd = [], [], []
        for G, h in self._l:
            rows_A.append(-G)
            rows_b.append(h)
        for G, h in self._q:
            rows_A.append(-G)
            rows_b.append(h)
        for G, h in self._s:
            n = G.shape[1]
            r, cc, s = svec_index(n)
            rows_A.append(-(G[:, r, cc, :] * s[None, :, None]).reshape(-1, self.n_x))  # s = svec(G x + h)
            rows_b.append((h[:, r, cc] * s[None, :]).reshape(-1))
            psd += [n] * G.shape[0]
        A = sp.csc_matrix(np.vstack(rows_A)) if rows_A else sp.csc_matrix((0, self.n_x))
        return ConicProblem(c=np.asarray(c, dtype=float), A=A, b=np.concatenate(rows_b),
                            n_nonneg=sum(G.shape[0] for G, _ in self._l),
                            soc=tuple(G.shape[0] for G, _ in self._q), psd=tuple(psd))


def _farkas_ok(prob: ConicProblem, z: np.ndarray) -> bool:
    """The box test of :func:`certifies_infeasible` for a z already in K*."""
    bz = float(prob.b @ z)
    if not bz < 0:
        return False
    r = prob.A.T @ (z / -bz)
    return bool(np.abs(r).sum() * INFEASIBILITY_BOX <= CERTIFICATE_SLACK)


PURIFY_REL = 1e-3
"""Rows of a PSD block whose diagonal dual entry is below this fraction of the block's largest are
dropped when a certificate is purified (see :func:`certifies_infeasible`)."""


def certifies_infeasible(prob: ConicProblem, z: np.ndarray | None) -> bool:
    """NumPy check of a Farkas certificate of primal infeasibility.

    Notes
    -----
    z is projected onto K* and scaled to b^T z = -1; with r = A^T z, every x with
    ||x||_inf <= INFEASIBILITY_BOX gives z^T (b - A x) = -1 - r^T x <= -1 + ||r||_1 BOX, which is
    negative when ||r||_1 BOX <= CERTIFICATE_SLACK; but s = b - A x in K and z in K* would make it
    >= 0, so no such x is feasible.

    When the whole z fails this test, each PSD block of z is *purified* on its own: its principal
    submatrix on the rows that carry dual mass (diagonal >= PURIFY_REL x the block's largest), with
    every other entry set to zero, which keeps it positive semidefinite.  A block whose constant
    part alone is infeasible (no decision variable enters those rows) then gives a certificate with
    r = 0 exactly, free of the solver's rounding.  Every candidate is tested by the same exact rule.
    """
    if z is None or not np.all(np.isfinite(z)) or not np.any(z):
        return False
    zp = prob.project_dual_cone(z)
    if _farkas_ok(prob, zp):
        return True
    psd = [(sl, n) for kind, sl, n in prob.cone_slices() if kind == "s"]
    for n in sorted({n for _, n in psd}):  # one batched pass per block size
        starts = np.array([sl.start for sl, k in psd if k == n])
        nv = n * (n + 1) // 2
        rows = starts[:, None] + np.arange(nv)[None, :]
        r, c, sc = svec_index(n)
        Z = np.zeros((starts.size, n, n))
        Z[:, r, c] = zp[rows] / sc
        Z[:, c, r] = zp[rows] / sc
        dg = np.einsum("kii->ki", Z)
        keep = dg >= PURIFY_REL * np.maximum(dg.max(axis=1, keepdims=True), 1e-300)
        Zk = Z * keep[:, :, None] * keep[:, None, :]  # principal submatrices of PSD blocks: PSD
        vals = Zk[:, r, c] * sc
        cols = np.repeat(np.arange(starts.size), nv)
        Zc = sp.csc_matrix((vals.ravel(), (rows.ravel(), cols)), shape=(prob.b.size, starts.size))
        bz = prob.b @ Zc
        res = np.abs(prob.A.T @ Zc).sum(axis=0)
        res = np.asarray(res).ravel()
        ok = (bz < 0) & (res * INFEASIBILITY_BOX <= CERTIFICATE_SLACK * np.maximum(-bz, 0.0))
        if np.any(ok):
            return True
    return False


def transplant_psd_duals(src: ConicProblem, z: np.ndarray | None, dst: ConicProblem) -> np.ndarray | None:
    """The PSD-block part of a dual point of ``src`` laid out on ``dst`` (same PSD blocks in the same
    order, possibly different linear rows); every other entry zero."""
    if z is None:
        return None
    a = [sl for k, sl, _ in src.cone_slices() if k == "s"]
    b = [sl for k, sl, _ in dst.cone_slices() if k == "s"]
    if src.psd != dst.psd:
        raise ValueError("transplant_psd_duals: the PSD blocks differ")
    out = np.zeros(dst.b.size)
    out[b[0].start:b[-1].stop] = z[a[0].start:a[-1].stop]
    return out


def certified_lower_bound(prob: ConicProblem, z: np.ndarray | None) -> float:
    """Lower bound on c^T x over every feasible x with ||x||_inf <= INFEASIBILITY_BOX, from a dual
    point z (weak duality, checked in NumPy); -inf when z gives none.

    Notes
    -----
    With z projected onto K* and r = A^T z + c: c^T x = -b^T z + z^T s + r^T x >= -b^T z - ||r||_1 BOX
    for every feasible x in the box, since z^T s >= 0 for s = b - A x in K.
    """
    if z is None or not np.all(np.isfinite(z)):
        return -np.inf
    zp = prob.project_dual_cone(z)
    r = prob.A.T @ zp + prob.c
    return float(-(prob.b @ zp) - np.abs(r).sum() * INFEASIBILITY_BOX)


# ---------------------------------------------------------------------------------------------
# Solvers
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RawSolution:
    """What one solver call returned, in the vocabulary of :class:`Attempt`."""

    status: str
    x: np.ndarray | None
    z: np.ndarray | None
    setup_s: float
    solver_s: float


CLARABEL_STATUS = {"Solved": OPTIMAL, "AlmostSolved": OPTIMAL_INACCURATE, "PrimalInfeasible": INFEASIBLE_STATUS,
                   "AlmostPrimalInfeasible": INFEASIBLE_INACCURATE, "DualInfeasible": "unbounded",
                   "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit",
                   "MaxTime": "user_limit", "NumericalError": "solver_error: NumericalError",
                   "InsufficientProgress": "solver_error: InsufficientProgress"}
SCS_STATUS = {1: OPTIMAL, 2: OPTIMAL_INACCURATE, -2: INFEASIBLE_STATUS, -7: INFEASIBLE_INACCURATE, -1: "unbounded",
              -6: "unbounded_inaccurate", 0: "user_limit"}
"""SCS ``status_val`` -> status (-3 indeterminate, -4 failed, -5 interrupted are solver errors)."""


def _run_clarabel(prob: ConicProblem, opts: dict) -> RawSolution:
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for k, v in opts.items():
        setattr(settings, k, v)
    cones = ([clarabel.NonnegativeConeT(prob.n_nonneg)] if prob.n_nonneg else []) \
        + [clarabel.SecondOrderConeT(q) for q in prob.soc] + [clarabel.PSDTriangleConeT(n) for n in prob.psd]
    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(sp.csc_matrix((prob.n_x, prob.n_x)), prob.c, prob.A, prob.b, cones, settings)
    setup = time.perf_counter() - t0
    sol = solver.solve()
    status = CLARABEL_STATUS.get(str(sol.status), f"solver_error: {sol.status}")
    x = np.array(sol.x) if sol.x is not None else None
    z = np.array(sol.z) if sol.z is not None else None
    return RawSolution(status, x, z, setup, float(sol.solve_time))


def _run_scs(prob: ConicProblem, opts: dict) -> RawSolution:
    import scs

    k = prob.n_nonneg + sum(prob.soc)
    parts = [np.arange(k)]
    for n in prob.psd:
        parts.append(k + _scs_permutation_cached(n))
        k += n * (n + 1) // 2
    perm = np.concatenate(parts)
    t0 = time.perf_counter()
    solver = scs.SCS(dict(A=prob.A[perm, :].tocsc(), b=prob.b[perm], c=prob.c),
                     dict(l=prob.n_nonneg, q=list(prob.soc), s=list(prob.psd)), verbose=False, **opts)
    setup = time.perf_counter() - t0
    sol = solver.solve()
    info = sol["info"]
    status = SCS_STATUS.get(int(info["status_val"]), f"solver_error: {info['status']}")
    z = np.empty(prob.b.size)
    z[perm] = sol["y"]
    return RawSolution(status, np.array(sol["x"]), z, setup, float(info["solve_time"]) / 1e3)


_PERMS: dict[int, np.ndarray] = {}


def _scs_permutation_cached(n: int) -> np.ndarray:
    if n not in _PERMS:
        _PERMS[n] = _scs_permutation(n)
    return _PERMS[n]


SCS_TIME_LIMIT_S = 30.0
"""Wall-time cap of the SCS rung: at 1000 grid points its 2e4 iterations took 350 s on this
problem; an SCS answer has never been validated where the Clarabel rungs failed."""

LADDER: tuple[tuple[str, dict[str, float | int], str], ...] = (
    ("CLARABEL", {}, "defaults"),
    ("CLARABEL", dict(max_iter=400, static_regularization_constant=1e-7, equilibrate_max_iter=50),
     "max_iter=400, static_reg=1e-7, equilibrate_max_iter=50"),
    ("CLARABEL", dict(max_iter=400, tol_gap_abs=1e-7, tol_gap_rel=1e-7, tol_feas=1e-7,
                      static_regularization_constant=1e-6, equilibrate_max_iter=50),
     "max_iter=400, tol=1e-7, static_reg=1e-6, equilibrate_max_iter=50"),
    ("SCS", dict(eps_abs=1e-7, eps_rel=1e-7, max_iters=20000, time_limit_secs=SCS_TIME_LIMIT_S),
     f"eps=1e-7, max_iters=2e4, time limit {SCS_TIME_LIMIT_S:g} s"),
)
"""Solver ladder, tried in order until one gives an accepted answer."""

LAST_RESORT = frozenset({"SCS"})
"""Rungs tried only while no rung has produced a validated candidate: SCS (first-order, eps 1e-7)
cannot improve on a validated interior-point answer, and on large grids it takes minutes
(128 s at 500 grid points against 2 s for a Clarabel rung)."""

_RUNNERS = {"CLARABEL": _run_clarabel, "SCS": _run_scs}


def walk_ladder(prob: ConicProblem, phase: str, validate: Callable[[np.ndarray], bool] | None,
                attempts: list[Attempt], refute: Callable[[RawSolution], bool] | None = None
                ) -> tuple[np.ndarray | None, str]:
    """Solve ``prob`` down the ladder; returns (x or None, SOLVED / INFEASIBLE / UNSOLVED).

    Parameters
    ----------
    prob : ConicProblem
    phase : str
        Label recorded in every :class:`Attempt`.
    validate : callable x -> bool, or None
        Independent NumPy check that x is strictly feasible for the conditions ``prob`` encodes.
        None: any finite x the solver calls optimal or inaccurate is accepted and ends the walk
        (for a solve whose answer only sets a scaling).
    attempts : list
        Every solver call is appended here.
    refute : callable RawSolution -> bool, optional
        NumPy check that the solver's dual proves the problem the caller cares about infeasible;
        default :func:`certifies_infeasible` on ``prob``.

    Notes
    -----
    'optimal' with a validated x ends the walk.  A validated 'optimal_inaccurate' x is kept as a
    candidate and the next rung tried (the LAST_RESORT rungs only while there is no candidate).
    A candidate that fails validation is rejected whatever the solver said.  A Farkas certificate
    that passes :func:`certifies_infeasible` (or ``refute``), from any rung and whatever the status
    text, ends the walk as INFEASIBLE: it outweighs any candidate.
    """
    candidate = None
    for solver, opts, label in LADDER:
        if solver in LAST_RESORT and candidate is not None:
            continue
        t1 = time.perf_counter()
        try:
            raw = _RUNNERS[solver](prob, opts)
        except Exception as exc:  # a solver crash is recorded and the next rung tried
            raw = RawSolution(f"solver_error: {type(exc).__name__}: {str(exc).splitlines()[0][:100] if str(exc) else ''}",
                              None, None, float("nan"), float("nan"))
        status = raw.status
        note = ""
        accepted = False
        if status in (OPTIMAL, OPTIMAL_INACCURATE) and raw.x is not None and np.all(np.isfinite(raw.x)):
            if validate is None or validate(raw.x):
                accepted = True
                if candidate is None or status == OPTIMAL:
                    candidate = raw.x
            else:
                note = ", rejected: not strictly feasible on the design grid"
        certified = False
        if not accepted and raw.z is not None:
            certified = refute(raw) if refute is not None else certifies_infeasible(prob, raw.z)
            if status in (INFEASIBLE_STATUS, INFEASIBLE_INACCURATE) or certified:
                note += ", infeasibility certificate " + ("verified" if certified else "not verified")
        attempts.append(Attempt(solver, f"{phase}: {label}", status + note, time.perf_counter() - t1,
                                raw.setup_s, raw.solver_s))
        log.info("%s, %s (%s): %s in %.2fs", phase, solver, label, attempts[-1].status, attempts[-1].solve_s)
        if certified:
            return None, INFEASIBLE
        if accepted and (status == OPTIMAL or validate is None):
            return candidate, SOLVED
    return (candidate, SOLVED) if candidate is not None else (None, UNSOLVED)


# The LMI eigenvalue problem (24), (27), with the sampled-data condition when asked
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """The decision variables in solver coordinates (see :class:`Layout`).

    P1 (n_m, n_m), P2 (1, 1), Y (n_m,), gamma2 of (22)-(27); lam2 when lambda is a variable; Pt
    (n, n), G21 (n - n_m, n_m), G2 (n - n_m, n - n_m) of the sampled-data condition
    (:func:`~.conditions.lmi_sampled`) when it is imposed, else None.
    """

    P1: np.ndarray
    P2: np.ndarray
    Y: np.ndarray
    gamma2: float
    lam2: float | None = None
    Pt: np.ndarray | None = None
    G21: np.ndarray | None = None
    G2: np.ndarray | None = None


@dataclass(frozen=True)
class Layout:
    """Where each decision variable sits in the decision vector theta.

    theta = [triu(P1), P2, Y, triu(Pt), vec(G21), vec(G2), gamma^2, (lambda^2)]: the sampled-data
    block only when ``n`` (side of the sampled loop's state) is given, lambda^2 only when it is
    free (the diagnosis).  Without both, theta = [triu(P1), P2, Y, gamma^2] as always.
    """

    m: int
    n: int = 0
    lam_free: bool = False

    @property
    def nu(self) -> int:
        return self.n - self.m if self.n else 0

    @property
    def n_p1(self) -> int:
        return self.m * (self.m + 1) // 2

    @property
    def i_p2(self) -> int:
        return self.n_p1

    @property
    def i_y(self) -> int:
        return self.n_p1 + 1

    @property
    def i_pt(self) -> int:
        return self.i_y + self.m

    @property
    def n_pt(self) -> int:
        return self.n * (self.n + 1) // 2

    @property
    def i_g21(self) -> int:
        return self.i_pt + self.n_pt

    @property
    def i_g2(self) -> int:
        return self.i_g21 + self.nu * self.m

    @property
    def i_gamma2(self) -> int:
        return self.i_g2 + self.nu * self.nu

    @property
    def n_theta(self) -> int:
        return self.i_gamma2 + 1 + (1 if self.lam_free else 0)

    @property
    def i_obj(self) -> int:
        """The minimised entry: gamma^2, or lambda^2 when lambda is free."""
        return self.n_theta - 1

    @property
    def sampled(self) -> bool:
        return self.n > 0

    def unpack(self, theta: np.ndarray) -> Decision:
        m = self.m
        P1 = _sym_from_triu(theta[:self.n_p1], m)
        P2 = np.array([[theta[self.i_p2]]])
        Y = np.asarray(theta[self.i_y:self.i_y + m])
        Pt = G21 = G2 = None
        if self.sampled:
            Pt = _sym_from_triu(theta[self.i_pt:self.i_pt + self.n_pt], self.n)
            G21 = np.asarray(theta[self.i_g21:self.i_g2]).reshape(self.nu, m)
            G2 = np.asarray(theta[self.i_g2:self.i_gamma2]).reshape(self.nu, self.nu)
        lam2 = float(theta[-1]) if self.lam_free else None
        return Decision(P1, P2, Y, float(theta[self.i_gamma2]), lam2, Pt, G21, G2)

    def triu_selector(self, start: int, k: int) -> np.ndarray:
        """S (k, k, n_theta) with S @ theta the symmetric matrix stored as triu at ``start``."""
        S = np.zeros((k, k, self.n_theta))
        iu = np.triu_indices(k)
        cols = start + np.arange(iu[0].size)
        S[iu[0], iu[1], cols] = 1.0
        S[iu[1], iu[0], cols] = 1.0
        return S


def _sym_from_triu(v: np.ndarray, k: int) -> np.ndarray:
    X = np.zeros((k, k))
    X[np.triu_indices(k)] = v
    return X + np.triu(X, 1).T


def _layout(m: int):
    """(triu indices of P1, entries of triu(P1), n_theta) of the continuous problem."""
    lay = Layout(m)
    return np.triu_indices(m), lay.n_p1, lay.n_theta


def unpack(theta: np.ndarray, m: int):
    """theta -> (P1, P2, Y, gamma^2) of the continuous problem."""
    d = Layout(m).unpack(theta)
    return d.P1, d.P2, d.Y, d.gamma2


def affine_basis(fun, n_theta: int):
    """Write an affine ``fun(theta)`` as h + G theta; returns (G (..., n_theta), h).

    n_theta + 1 evaluations of ``fun``; when ``fun`` is vectorised over the grid, the cost is
    linear in the number of grid points.
    """
    zero = np.zeros(n_theta)
    h = fun(zero)
    G = np.empty(h.shape + (n_theta,))
    for j in range(n_theta):
        e = zero.copy()
        e[j] = 1.0
        G[..., j] = fun(e) - h
    return G, h


def lmi_bases(npl: NormalisedPlant, lam: float, W: np.ndarray, lam_free: bool,
              sampled: SampledPlant | None = None):
    """NumPy bases of (24) (G24 (N, n, n, n_theta), h24), (27) (G27, h27) and, with ``sampled``, of
    the sampled-data condition (Gs, hs; None otherwise) in theta; returns them with the Layout.

    With ``lam_free`` lambda^2 is appended to theta as its last entry.
    """
    lay = Layout(npl.n_m, sampled.n if sampled is not None else 0, lam_free)

    def lam2(d: Decision):
        return d.lam2 if lam_free else lam**2

    def f24(th):
        d = lay.unpack(th)
        return lmi24(npl, d.P1, d.P2, d.Y, lam2(d))

    def f27(th):
        d = lay.unpack(th)
        return lmi27(d.P1, d.Y, d.gamma2, W, npl)

    G24, h24 = affine_basis(f24, lay.n_theta)
    G27, h27 = affine_basis(f27, lay.n_theta)
    Gs = hs = None
    if sampled is not None:
        def fs(th):
            d = lay.unpack(th)
            return lmi_sampled(sampled, d.P1, d.Y, d.G21, d.G2, d.Pt, lam2(d))
        Gs, hs = affine_basis(fs, lay.n_theta)
    return G24, h24, G27, h27, Gs, hs, lay


def lmi_problem(npl: NormalisedPlant, lam: float, W: np.ndarray, margin: float, lam_free: bool = False,
                mode: str = "min", g_max: float | None = None, sampled: SampledPlant | None = None) -> ConicProblem:
    """Conic data of one phase of :func:`solve_lmi`.

    Parameters
    ----------
    mode : {'min', 'centre', 'feasibility'}
        'min' (phase 1), decision vector theta: minimise gamma^2 s.t. -(24) - margin I >= 0 at
        every grid point, (27) - margin I >= 0, P1 - margin I >= 0, P2 - margin >= 0.
        'centre' (phase 2), decision vector [theta, t]: maximise t s.t. -(24) - t I >= 0 at every
        grid point, the (27), P1 and P2 rows of phase 1, gamma^2 <= ``g_max`` and t <= 1.
        'feasibility', decision vector [theta, t]: maximise t s.t. -(24) - t I >= 0,
        (27) - t I >= 0, P1 - t I >= 0, P2 - t >= 0, t <= 1.  Always strictly feasible; phase 1
        is feasible exactly when its optimum is >= margin.
    sampled : SampledPlant, optional
        Also impose the sampled-data condition (:func:`~.conditions.lmi_sampled`) at every grid
        point, treated like (24) in every mode (Pt > 0 is implied by it).
    """
    m = npl.n_m
    n = npl.lmi_size
    G24, h24, G27, h27, Gs, hs, lay = lmi_bases(npl, lam, W, lam_free, sampled)
    n_theta = lay.n_theta
    i_obj = lay.i_obj  # gamma^2, or lambda^2 in diagnostic mode
    with_t = mode in ("centre", "feasibility")
    n_x = n_theta + (1 if with_t else 0)

    def pad(G):  # column of t
        return np.concatenate([G, np.zeros(G.shape[:-1] + (n_x - n_theta,))], axis=-1) if with_t else G

    def strict(G, h, k, t_here):
        """Rows of ``G x + h - (t or margin) I >= 0`` for a k x k block (k = 0: a scalar row)."""
        G = pad(G)
        eye = np.eye(k) if k else np.ones(1)
        if t_here:
            G = G.copy()
            G[..., -1] = -eye
            return G, h
        return G, h - margin * eye

    b = ConicBuilder(n_x)
    e = np.zeros((1, n_theta))
    e[0, lay.i_p2] = 1.0
    b.nonneg(*strict(e, np.zeros(1), 0, mode == "feasibility"))  # P2 > 0 (22)
    if with_t:
        rows = np.zeros((2, n_x))
        rows[0, -1] = -1.0  # t <= 1
        rows[1, i_obj] = -1.0  # gamma^2 <= g_max
        if mode == "centre":
            b.nonneg(rows, np.array([1.0, g_max]))
        else:
            b.nonneg(rows[:1], np.array([1.0]))
    b.psd(*strict(-G24, -h24, n, with_t))  # (24) < 0 at every grid point
    if Gs is not None and hs is not None and sampled is not None:
        b.psd(*strict(-Gs, -hs, sampled.lmi_size, with_t))  # the sampled-data condition < 0 at every grid point
    b.psd(*strict(G27, h27, m + 1, mode == "feasibility"))  # (27) > 0
    b.psd(*strict(lay.triu_selector(0, m), np.zeros((m, m)), m, mode == "feasibility"))  # P1 > 0 (22)
    c = np.zeros(n_x)
    if with_t:
        c[-1] = -1.0
    else:
        c[i_obj] = 1.0
    return b.build(c)


GAMMA2_BACKOFF = 1.10
"""Phase 2 allows gamma^2 up to 1.10 x the phase-1 optimum (gamma within 4.9 %) in exchange for a
solution pushed into the interior of (24), (27): the certificate then survives rounding and is
checked with a clear margin instead of sitting on the boundary where interior-point solvers
stop ('AlmostSolved')."""


def solve_lmi(npl: NormalisedPlant, lam: float, W: np.ndarray, margin: float,
              lam_free: bool = False, centre: bool = True, validate: bool = True,
              g_opt: float | None = None, sampled: SampledPlant | None = None) -> LmiSolution:
    """Minimise gamma^2 subject to (24) at every grid point, (27), P1 > 0, P2 > 0 (and the
    sampled-data condition at every grid point of ``sampled``).

    Parameters
    ----------
    npl : NormalisedPlant
        Augmented plant on the design grid, normalised coordinates (for a robust design: the
        grid points of every plant of the design sample, joined).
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
    validate : bool
        Accept only answers that are strictly feasible in NumPy on the design grid.  Off for a
        solve whose answer only sets the scaling of the next one (balancing): an unbalanced
        problem can be solved to the solver's tolerance and still miss the margin, and the
        scaling needs no more.  Certified infeasibility is decisive either way.
    g_opt : float, optional
        The phase-1 optimum gamma^2 (lambda^2 with ``lam_free``), known from a solve of the same
        problem in other coordinates: phase 1 is skipped and phase 2 centres under
        GAMMA2_BACKOFF x g_opt.  'numerically_unsolved' when phase 2 gives no validated point
        (the caller then solves both phases).
    sampled : SampledPlant, optional
        The sampled loop on the same grid points: its condition (:func:`~.conditions.lmi_sampled`)
        is imposed with the same P1 and Y (implementation-aware synthesis).

    Notes
    -----
    Phase 1 minimises gamma^2 (the LMI eigenvalue problem after (32)).  Phase 2 fixes
    gamma^2 <= GAMMA2_BACKOFF x optimum and maximises the margin t of (24) at every grid point,
    which returns a strictly interior, well-conditioned certificate.  Each phase walks the solver
    ladder (:func:`walk_ladder`).  Whatever is returned is only a candidate:
    :mod:`dea_ic_cli.design.verify` decides.
    """
    t0 = time.perf_counter()
    lay = Layout(npl.n_m, sampled.n if sampled is not None else 0, lam_free)
    n_theta = lay.n_theta
    attempts: list[Attempt] = []

    def lam2(d: Decision) -> float:
        return d.lam2 if lam_free and d.lam2 is not None else lam**2

    def strictly_feasible(x) -> bool:
        """NumPy check of a candidate on the design grid: (24) < 0, (27) > 0, P1, P2 > 0 (and the
        sampled-data condition < 0)."""
        d = lay.unpack(x[:n_theta])
        ok = bool(np.linalg.eigvalsh(lmi24(npl, d.P1, d.P2, d.Y, lam2(d))).max() < 0
                  and np.linalg.eigvalsh(lmi27(d.P1, d.Y, d.gamma2, W, npl)).min() > 0
                  and np.linalg.eigvalsh(d.P1).min() > 0 and d.P2[0, 0] > 0)
        if ok and sampled is not None:
            assert d.G21 is not None and d.G2 is not None and d.Pt is not None  # the layout has the sampled block
            ok = bool(np.linalg.eigvalsh(lmi_sampled(sampled, d.P1, d.Y, d.G21, d.G2, d.Pt, lam2(d))).max() < 0)
        return ok

    def _solution(th) -> LmiSolution:
        d = lay.unpack(th)
        g = float(d.lam2) if lam_free and d.lam2 is not None else d.gamma2
        K_hat = np.linalg.solve(d.P1, d.Y)  # (32): K = Y P1^-1 (P1 symmetric)
        return LmiSolution(SOLVED, d.P1, d.P2, d.Y, float(np.sqrt(max(g, 0.0))), K_hat, attempts, build_s,
                           Pt=d.Pt, G21=d.G21, G2=d.G2)

    def problem(mode="min", g_max=None):
        return lmi_problem(npl, lam, W, margin, lam_free, mode=mode, g_max=g_max, sampled=sampled)

    if g_opt is not None:  # phase 2 only
        phase2 = problem("centre", GAMMA2_BACKOFF * max(g_opt, margin))
        build_s = time.perf_counter() - t0
        x2, _ = walk_ladder(phase2, "phase 2 (centre)", strictly_feasible, attempts)
        if x2 is None:
            return LmiSolution(UNSOLVED, None, None, None, None, None, attempts, build_s)
        return _solution(x2[:n_theta])
    phase1 = problem()
    build_s = time.perf_counter() - t0

    th1, out1 = walk_ladder(phase1, "phase 1 (min gamma^2)", strictly_feasible if validate else None, attempts)
    if out1 == UNSOLVED:
        # neither a point nor a certificate: the margin-maximisation problem is always strictly
        # feasible and bounded, and its dual bounds the best margin (weak duality)
        t2 = time.perf_counter()
        feas = problem("feasibility")
        build_s += time.perf_counter() - t2

        def refute(raw) -> bool:
            return (certifies_infeasible(phase1, transplant_psd_duals(feas, raw.z, phase1))
                    or -certified_lower_bound(feas, raw.z) < margin)

        _, out0 = walk_ladder(feas, "phase 1b (max margin, decides feasibility)", strictly_feasible, attempts,
                              refute=refute)
        if out0 == INFEASIBLE:
            out1 = INFEASIBLE
    if th1 is None:
        return LmiSolution(out1, None, None, None, None, None, attempts, build_s)
    th = th1
    if centre:
        t2 = time.perf_counter()
        phase2 = problem("centre", GAMMA2_BACKOFF * max(float(th1[lay.i_obj]), margin))
        build_s += time.perf_counter() - t2
        x2, _ = walk_ladder(phase2, "phase 2 (centre)", strictly_feasible, attempts)
        th = x2[:n_theta] if x2 is not None else th1
    return _solution(th)
