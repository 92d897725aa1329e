"""BMI (19)-(20) refinement from the LMI solution (design/refine.py) and its own certificate."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from dea_ic_cli.design.checks import Kind
from dea_ic_cli.design.conditions import bmi19
from dea_ic_cli.design.refine import refine_bmi
from dea_ic_cli.design.synthesis import design_from_spec, grids, model_from_spec, reverify
from dea_ic_cli.design.verify import VerificationSetup
from dea_ic_cli.spec import parse_spec

STATIC = "design: {grid_points: 12, y_min_mm: 0.9, y_max_mm: 2.9, refine: REFINE}\n" \
         "profile: {k_star_N_per_mm: 0.013, y0_star_mm: 2.9}\nshaping: {omega_k_rad_per_s: 15, M_s: 2}\n"
"""fig8a's profile, filter and domain on a coarse grid."""

DYNAMIC = "design: {grid_points: 12, y_min_mm: 1.0, y_max_mm: 4.0, refine: REFINE}\nshaping: {omega_k_rad_per_s: 1.5}\n" \
          "profile: {kind: msd, k_star_N_per_mm: 0.1, tau_s: 2, delta: 0.7}\n" \
          "force: {kind: steps, points: [[0, 0.015], [5, 0.045], [20, 0.015]]}\n"
"""A mass-spring-damper profile on the domain and under the forces of specs/fig10a.yaml, coarse grid
(the default force asks this profile for u < 0 at its low end: the operating-point check fails it)."""


@functools.cache
def designs(text: str):
    """(spec with refine on, its design, the LMI design of the same spec), computed once."""
    on = parse_spec(text.replace("REFINE", "true"))
    return on, design_from_spec(on), design_from_spec(parse_spec(text.replace("REFINE", "false")))


@pytest.mark.slow
@pytest.mark.parametrize("text", [STATIC, DYNAMIC], ids=["static", "msd"])
def test_the_refined_gain_is_never_worse_and_carries_a_certificate_that_verifies(text):
    loaded, d, lmi_d = designs(text)
    r = d.refinement
    assert d.status == "designed" and lmi_d.status == "designed"
    # the start is the LMI design of the same spec
    assert r.norm_KW_start == pytest.approx(lmi_d.norm_KW, rel=1e-9)
    assert d.norm_KW <= lmi_d.norm_KW
    accepted = [s.norm_KW for s in r.steps if s.accepted]
    assert all(b < a for a, b in zip([r.norm_KW_start] + accepted, accepted))  # monotone
    if r.improved:
        assert d.P12 is not None and d.norm_KW == pytest.approx(accepted[-1], rel=1e-12)
        kinds = {c.kind for c in d.verification.checks}
        assert Kind.BMI19 in kinds and Kind.LMI27 not in kinds and Kind.LMI24 not in kinds
        # the certificate re-checks without a solver: (19) with the stored full P, K = Y P1^-1
        again = reverify(loaded, d.certificate())
        assert again.passed and d.certificate().refined
        K_hat = np.linalg.solve(d.P1, d.Y)
        assert np.allclose(d.normalisation.gain_to_physical(d.normalisation.gain_from_solver(K_hat)), d.K)
        assert d.norm_KW < d.gamma < lmi_d.gamma
    else:
        assert d.P12 is None and np.array_equal(d.K, lmi_d.K)


@pytest.mark.slow
def test_the_static_refinement_reduces_the_gain_substantially():
    # measured: ||K~ W|| falls by 33 % on fig8a (50 points) and by 33 % on this coarse grid; the
    # assertion asks for at least a fifth
    _, d, lmi_d = designs(STATIC)
    assert d.refinement.improved and d.norm_KW < 0.8 * lmi_d.norm_KW


def test_a_tampered_refined_certificate_fails():
    loaded, d, _ = designs(STATIC)
    assert d.refinement.improved
    cert = d.certificate()
    bad = reverify(loaded, replace(cert, Y=-cert.Y, K=-cert.K), uncertainty=False)
    kinds = {c.kind for c in bad.failures()}
    assert Kind.BMI19 in kinds and Kind.SPECTRAL_ABSCISSA in kinds
    tight = reverify(loaded, replace(cert, gamma=0.99 * d.norm_KW), uncertainty=False)
    assert Kind.GAIN_BOUND_REFINED in [c.kind for c in tight.failures()]
    # the full P is part of the claim: without P12 the same gain is not certified by (24), (27)
    flat = reverify(loaded, replace(cert, P12=None), uncertainty=False)
    assert not flat.passed


def _start(text: str):
    """The LMI design of ``text`` and what refine_design hands to refine_bmi: (design, P0, K0,
    the real per-iterate verification, the dense plant in solver coordinates)."""
    from dea_ic_cli.design.verify import Certificate, verify_design

    loaded = parse_spec(text.replace("REFINE", "false"))
    d = design_from_spec(loaded)
    pl, prof, sh = model_from_spec(loaded)
    y, yd = grids(loaded.spec)
    setup = VerificationSetup.from_spec(loaded.spec, pl, prof, sh, y, yd)
    m = d.aug.n_m
    P0 = np.zeros((d.aug.n_a, d.aug.n_a))
    P0[:m, :m], P0[m:, m:] = d.P1, d.P2
    K0 = np.linalg.solve(d.P1, d.Y)
    norm = d.normalisation

    def check(P, K_hat, gamma):
        K = norm.gain_to_physical(norm.gain_from_solver(K_hat))
        c = Certificate(P[:m, :m], P[m:, m:], K_hat @ P[:m, :m], K, gamma, d.lam, d.W, norm, y, yd, P12=P[:m, m:])
        v = verify_design(setup, c)
        return v.passed, v
    return d, P0, K0, check, norm.apply(setup.aug_dense)


def test_the_start_comes_back_when_no_iterate_verifies():
    d, P0, K0, _, dense = _start(STATIC)
    r = refine_bmi(d.normalisation.apply(d.aug), P0, K0, d.lam, d.W, 1e-6, lambda P, K, g: (False, None),
                   npl_dense=dense)
    assert not r.improved and np.array_equal(r.K_hat, K0) and np.array_equal(r.P, P0)
    assert r.steps and not r.steps[0].accepted and "failed verification" in r.stop


def test_the_refinement_stops_at_the_first_iterate_that_fails_and_keeps_the_one_before():
    d, P0, K0, check, dense = _start(STATIC)
    seen = []

    def flaky(P, K, g):  # the real verification, failing from the third candidate on
        seen.append(K)
        ok, v = check(P, K, g)
        return (ok and len(seen) < 3), v
    r = refine_bmi(d.normalisation.apply(d.aug), P0, K0, d.lam, d.W, 1e-6, flaky, npl_dense=dense)
    assert len(seen) == 3 and r.stop == "iterate 3 failed verification"
    assert np.array_equal(r.K_hat, seen[1]) and r.norm_KW == r.steps[1].norm_KW


@pytest.mark.slow
def test_every_accepted_iterate_satisfies_19_with_its_own_P():
    d, P0, K0, check, dense = _start(DYNAMIC)
    iterates = []

    def record(P, K, g):
        ok, v = check(P, K, g)
        iterates.append((P, K, ok))
        return ok, v
    r = refine_bmi(d.normalisation.apply(d.aug), P0, K0, d.lam, d.W, 1e-6, record, npl_dense=dense)
    for P, K, ok in iterates:
        if ok:
            assert np.linalg.eigvalsh(P).min() > 0
            assert np.linalg.eigvalsh(bmi19(dense, P, K, d.lam**2)).max() < 0
    assert r.norm_KW <= r.norm_KW_start


@pytest.mark.slow
def test_a_refined_design_is_stored_and_reverified_by_the_cli(tmp_path):
    import h5py
    from conftest import run_cli, write_spec

    spec = write_spec(tmp_path, "soft", STATIC.replace("REFINE", "true"))
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 0, res.err
    f = tmp_path / "results" / "soft" / "design.h5"
    with h5py.File(f) as h5:
        assert h5["design/P12"].shape == (3, 1) and h5["design/refinement/steps"].shape[0] >= 1
    res = run_cli(["verify", str(f)], tmp_path)
    assert res.code == 0 and "BMI (19) max eigenvalue" in res.out and "certificate verified" in res.out
