"""Conic construction of (24), (27) and the solver ladder (design/lmi.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.design import lmi
from dea_ic_cli.design.conditions import NormalisedPlant, bmi19, lmi24, lmi27, normalisation_for
from dea_ic_cli.design.synthesis import _solve_balanced, grids, model_from_spec
from dea_ic_cli.design.verify import HINF_REL_TOL, hinf_norm, hinf_norm_batch
from dea_ic_cli.model.augmented import build_augmented
from dea_ic_cli.model.build import weight_matrix
from dea_ic_cli.spec import load_spec, parse_spec

ROUND = 1e-10
"""Construction and reference evaluate the same sums in a different order: agreement to rounding."""

HINF_AGREE = 2.5 * HINF_REL_TOL
"""Both iterations stop at (1 + 2 HINF_REL_TOL) times a lower bound of the norm (an upper bound
that no Hamiltonian eigenvalue crosses); the batched one raises its lower bounds by a golden-section
search of the crossing intervals, so the two stopping points differ by up to 2 HINF_REL_TOL."""

SCS_TOL = 1e-4
"""SCS (first-order, eps 1e-7 on the scaled problem) against a closed-form optimum."""


def random_plant(rng, N: int, n_m: int) -> NormalisedPlant:
    """Random data with the structure of (21): x3 (last state) enters neither B_f, B_u nor C_z."""
    n = n_m + 1
    B_f, B_u, C_z = (rng.normal(size=(N, n)) for _ in range(3))
    for M in (B_f, B_u, C_z):
        M[:, n_m:] = 0.0
    return NormalisedPlant(y_mm=np.linspace(1, 3, N), A=rng.normal(size=(N, n, n)), B_f=B_f, B_u=B_u, C_z=C_z,
                           D_f=rng.normal(size=N), n_m=n_m, time_scale=float(rng.uniform(0.5, 3)),
                           d=rng.uniform(0.5, 2, n))


def blocks(prob: lmi.ConicProblem, x: np.ndarray):
    """The cone values s = b - A x: nonnegative rows, then each PSD block as a matrix."""
    s = prob.b - prob.A @ x
    out = [("l", s[sl]) if kind == "l" else ("s", lmi.smat(s[sl], n)) for kind, sl, n in prob.cone_slices()]
    return out


@pytest.mark.parametrize("n_m", [3, 5])  # static and mass-spring-damper profiles
@pytest.mark.parametrize("lam_free", [False, True])
def test_construction_equals_the_reference_evaluation_on_random_data(rng, n_m, lam_free):
    N = 7
    npl = random_plant(rng, N, n_m)
    W = rng.normal(size=(n_m, n_m)) + 3 * np.eye(n_m)
    lam, margin = 0.8, 1e-3
    n_theta = lmi._layout(n_m)[2] + (1 if lam_free else 0)
    th = rng.normal(size=n_theta)
    P1, P2, Y, g = lmi.unpack(th[:-1] if lam_free else th, n_m)
    lam2 = th[-1] if lam_free else lam**2
    L24 = lmi24(npl, P1, P2, Y, lam2)
    L27 = lmi27(P1, Y, g, W, npl)
    n = n_m + 3
    i_obj = n_theta - 1

    # phase 1: P2 - margin; -(24) - margin I at each point; (27) - margin I; P1 - margin I
    got = blocks(lmi.lmi_problem(npl, lam, W, margin, lam_free), th)
    assert len(got) == 1 + N + 2
    assert np.allclose(got[0][1], [P2[0, 0] - margin], atol=ROUND)
    for k in range(N):
        assert np.allclose(got[1 + k][1], -L24[k] - margin * np.eye(n), atol=ROUND)
    assert np.allclose(got[1 + N][1], L27 - margin * np.eye(n_m + 1), atol=ROUND)
    assert np.allclose(got[2 + N][1], P1 - margin * np.eye(n_m), atol=ROUND)

    # phase 2 (centre): t replaces the margin of (24); gamma^2 <= g_max and t <= 1
    t, g_max = 0.3, 4.0
    x = np.append(th, t)
    got = blocks(lmi.lmi_problem(npl, lam, W, margin, lam_free, mode="centre", g_max=g_max), x)
    assert np.allclose(got[0][1], [P2[0, 0] - margin, 1 - t, g_max - th[i_obj]], atol=ROUND)
    for k in range(N):
        assert np.allclose(got[1 + k][1], -L24[k] - t * np.eye(n), atol=ROUND)
    assert np.allclose(got[1 + N][1], L27 - margin * np.eye(n_m + 1), atol=ROUND)

    # feasibility: t in every strict inequality
    got = blocks(lmi.lmi_problem(npl, lam, W, margin, lam_free, mode="feasibility"), x)
    assert np.allclose(got[0][1], [P2[0, 0] - t, 1 - t], atol=ROUND)
    assert np.allclose(got[1 + N][1], L27 - t * np.eye(n_m + 1), atol=ROUND)
    assert np.allclose(got[2 + N][1], P1 - t * np.eye(n_m), atol=ROUND)


def test_construction_equals_the_reference_on_a_spec(plant, rng):
    loaded = parse_spec("design: {grid_points: 12, y_min_mm: 0.5, y_max_mm: 5.0}\n")
    pl, prof, sh = model_from_spec(loaded)
    y, _ = grids(loaded.spec)
    aug = build_augmented(pl, prof, sh, y)
    npl = normalisation_for(aug, pl, prof, sh, 2.5).apply(aug)
    th = rng.normal(size=lmi._layout(aug.n_m)[2])
    P1, P2, Y, _ = lmi.unpack(th, aug.n_m)
    got = blocks(lmi.lmi_problem(npl, 1.0, np.eye(aug.n_m), 0.0), th)
    L24 = lmi24(npl, P1, P2, Y, 1.0)
    assert all(np.allclose(got[1 + k][1], -L24[k], atol=ROUND * np.abs(L24).max()) for k in range(y.size))


def test_svec_is_the_trace_inner_product(rng):
    X, Z = rng.normal(size=(2, 5, 5))
    X, Z = X + X.T, Z + Z.T
    assert lmi.svec(X) @ lmi.svec(Z) == pytest.approx(np.trace(X @ Z))
    assert np.allclose(lmi.smat(lmi.svec(X), 5), X)


@pytest.mark.parametrize("solver", ["CLARABEL", "SCS"])
def test_both_solvers_read_the_psd_rows_alike(rng, solver):
    # min trace(C X) s.t. trace(X) = 1, X >= 0 has the optimum lambda_min(C) (closed form)
    n = 4
    C = rng.normal(size=(n, n))
    C = C + C.T
    iu = np.triu_indices(n)
    n_x = iu[0].size
    S = np.zeros((n, n, n_x))
    S[iu[0], iu[1], np.arange(n_x)] = 1.0
    S[iu[1], iu[0], np.arange(n_x)] = 1.0
    b = lmi.ConicBuilder(n_x)
    tr = np.einsum("iik->k", S)
    b.nonneg(np.vstack([tr, -tr]), np.array([-1.0, 1.0]))
    b.psd(S, np.zeros((n, n)))
    prob = b.build(np.einsum("ij,ijk->k", C, S))
    raw = lmi._RUNNERS[solver](prob, dict(lmi.LADDER[-1][1]) if solver == "SCS" else {})
    assert raw.status in (lmi.OPTIMAL, lmi.OPTIMAL_INACCURATE)
    assert prob.c @ raw.x == pytest.approx(np.linalg.eigvalsh(C)[0], abs=SCS_TOL)


# ---------------------------------------------------------------------------------------------
# Infeasible is decisive
# ---------------------------------------------------------------------------------------------
def _problem_of(spec_path: str, lam: float, n: int):
    text = load_spec(spec_path).text.replace("lambda: 1.0", f"lambda: {lam}").replace("grid_points: 50",
                                                                                      f"grid_points: {n}")
    loaded = parse_spec(text)
    pl, prof, sh = model_from_spec(loaded)
    y, _ = grids(loaded.spec)
    aug = build_augmented(pl, prof, sh, y)
    norm0 = normalisation_for(aug, pl, prof, sh, loaded.spec.v_max_kV)
    return aug, norm0, weight_matrix(loaded.spec, aug.n_m), loaded.spec.design.lmi_margin


@pytest.mark.parametrize("n", [30, 40, 50, 60, 100, 200])
@pytest.mark.parametrize("spec", ["specs/fig8b.yaml", "specs/fig9a.yaml"])
def test_structural_infeasibility_is_certified_on_every_grid(spec, n):
    # Table I static filters: |D_f,a| = 1/M_s = 0.5 > lambda = 0.3, so the (f, z) block of (24),
    # [[-1, D_f], [D_f, -lambda^2]], is indefinite at every y: infeasible for every K.  These
    # specs used to end 'verification_failed' (exit 4) on some of these grids (30-100 points).
    aug, norm0, W, margin = _problem_of(spec, 0.3, n)
    assert np.all(np.abs(aug.D_fa) > 0.3)
    npl = norm0.apply(aug)
    for validate in (False, True):
        sol = lmi.solve_lmi(npl, 0.3, W, margin, centre=False, validate=validate)
        assert sol.outcome == lmi.INFEASIBLE and sol.K_hat is None
        assert any("certificate verified" in a.status for a in sol.attempts)
    sol, *_ = _solve_balanced(aug, norm0, 0.3, W, margin)
    assert sol.outcome == lmi.INFEASIBLE


def _infeasible_toy() -> lmi.ConicProblem:
    """x >= 1 and x <= 0: infeasible, with the Farkas certificate z = (1, 1)."""
    b = lmi.ConicBuilder(1)
    b.nonneg(np.array([[1.0], [-1.0]]), np.array([-1.0, 0.0]))
    return b.build(np.zeros(1))


def _fake_ladder(monkeypatch, answers):
    rungs = tuple(("FAKE", {"i": i}, f"rung {i}") for i in range(len(answers)))
    monkeypatch.setattr(lmi, "LADDER", rungs)
    monkeypatch.setattr(lmi, "_RUNNERS", {"FAKE": lambda prob, opts: answers[opts["i"]]})


INACCURATE = lmi.RawSolution(lmi.OPTIMAL_INACCURATE, np.array([0.5]), None, 0.0, 0.0)
CERTIFICATE = lmi.RawSolution(lmi.INFEASIBLE_STATUS, None, np.array([1.0, 1.0]), 0.0, 0.0)
NOT_A_CERTIFICATE = lmi.RawSolution(lmi.INFEASIBLE_STATUS, None, np.array([1.0, 0.0]), 0.0, 0.0)


@pytest.mark.parametrize("order", [(INACCURATE, CERTIFICATE), (CERTIFICATE, INACCURATE)])
def test_a_certified_infeasibility_outweighs_an_inaccurate_candidate(monkeypatch, order):
    _fake_ladder(monkeypatch, order)
    x, outcome = lmi.walk_ladder(_infeasible_toy(), "test", lambda x: True, [])
    assert outcome == lmi.INFEASIBLE and x is None


def test_an_unverified_infeasibility_claim_does_not_decide(monkeypatch):
    _fake_ladder(monkeypatch, (NOT_A_CERTIFICATE, INACCURATE))
    attempts = []
    x, outcome = lmi.walk_ladder(_infeasible_toy(), "test", lambda x: True, attempts)
    assert outcome == lmi.SOLVED and x[0] == 0.5
    assert "certificate not verified" in attempts[0].status


def test_a_candidate_that_fails_validation_is_never_returned(monkeypatch):
    _fake_ladder(monkeypatch, (INACCURATE, lmi.RawSolution(lmi.OPTIMAL, np.array([2.0]), None, 0.0, 0.0)))
    attempts = []
    x, outcome = lmi.walk_ladder(_infeasible_toy(), "test", lambda x: False, attempts)
    assert outcome == lmi.UNSOLVED and x is None
    assert all("rejected" in a.status for a in attempts)


def test_no_dual_point_certifies_a_feasible_problem(rng):
    aug, norm0, W, margin = _problem_of("specs/fig8a.yaml", 1.0, 12)
    prob = lmi.lmi_problem(norm0.apply(aug), 1.0, W, margin)
    m = prob.b.size
    for _ in range(200):  # random points of K*, and sparse ones that purification looks at
        z = rng.normal(size=m) * (rng.random(m) < rng.choice([1.0, 0.05]))
        assert not lmi.certifies_infeasible(prob, z)
    raw = lmi._run_clarabel(prob, {})
    assert raw.status == lmi.OPTIMAL and not lmi.certifies_infeasible(prob, raw.z)


# ---------------------------------------------------------------------------------------------
# Shared pieces of the certificate checks
# ---------------------------------------------------------------------------------------------
def test_bmi19_with_block_diagonal_P_is_lmi24(rng):
    npl = random_plant(rng, 6, 5)
    m = 5
    X = rng.normal(size=(m, m))
    P1, P2, Y = X @ X.T + np.eye(m), np.array([[1.3]]), rng.normal(size=m)
    P = np.zeros((m + 1, m + 1))
    P[:m, :m], P[m:, m:] = P1, P2
    assert np.allclose(bmi19(npl, P, np.linalg.solve(P1, Y), 0.7), lmi24(npl, P1, P2, Y, 0.7), atol=ROUND)


def test_batched_hinf_norm_equals_the_scalar_one(rng):
    M, n = 40, 4
    A = rng.normal(size=(M, n, n)) - 3.5 * np.eye(n)  # mostly stable, some not
    B, C, D = rng.normal(size=(M, n, 1)), rng.normal(size=(M, 1, n)), rng.normal(size=(M, 1, 1))
    ref = np.array([hinf_norm(A[j], B[j], C[j], D[j]) for j in range(M)])
    got = hinf_norm_batch(A, B, C, D)
    assert np.isinf(ref).any() and np.isfinite(ref).any()
    assert np.array_equal(np.isinf(got), np.isinf(ref))
    f = np.isfinite(ref)
    assert np.allclose(got[f], ref[f], rtol=HINF_AGREE, atol=0.0)
