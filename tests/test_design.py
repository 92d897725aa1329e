"""Synthesis (24), (27), (32) and its solver-independent verification."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dea_ic_cli.design.checks import Kind, find
from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec, reverify
from dea_ic_cli.design.verify import K_CERTIFIED_REL_TOL, hinf_norm
from dea_ic_cli.model.augmented import build_augmented
from dea_ic_cli.spec import parse_spec

HINF_TOL = 1e-5
"""hinf_norm bisects to 1e-6 relative; 1e-5 leaves room for the oracle's own rounding."""

FAST = "design: {grid_points: 12, y_min_mm: 0.9, y_max_mm: 2.9}\n"
"""The default profile (k* = 0.013 N/mm) on the domain of specs/fig8a.yaml, whose gain passes the
loop certificate (the default 0.5-5 mm domain does not, see test_loop_certificate.py)."""
STIFF = "design: {grid_points: 12, y_min_mm: 2.2, y_max_mm: 3.2}\n"
"""k* = 0.2 N/mm on the domain of specs/fig8c.yaml."""
NARROW = "design: {grid_points: 12, y_min_mm: 1.8, y_max_mm: 3.2}\n"
"""The nonlinear specs of specs/fig9*.yaml use this domain: alpha = 0.5 turns back below 0.9 mm."""
MSD = "design: {grid_points: 12, y_min_mm: 1.0, y_max_mm: 4.0}\n"
"""The domain of specs/fig10*.yaml."""


def test_hinf_norm_closed_form_second_order():
    # |G| peak of wn^2/(s^2 + 2 z wn s + wn^2) is 1/(2 z sqrt(1 - z^2))
    for z in (0.05, 0.2, 0.5):
        wn = 40.0
        A = np.array([[0, 1], [-wn**2, -2 * z * wn]])
        B = np.array([[0.0], [wn**2]])
        C = np.array([[1.0, 0.0]])
        assert hinf_norm(A, B, C, np.zeros((1, 1))) == pytest.approx(1 / (2 * z * np.sqrt(1 - z * z)), rel=HINF_TOL)
    # well-damped: the peak is the DC gain or the feedthrough
    A = np.array([[-1.0]])
    assert hinf_norm(A, np.array([[1.0]]), np.array([[2.0]]), np.array([[0.5]])) == pytest.approx(2.5, rel=HINF_TOL)
    assert hinf_norm(np.array([[1.0]]), np.eye(1), np.eye(1), np.zeros((1, 1))) == np.inf


def test_hinf_norm_matches_a_frequency_sweep(plant):
    d = design_from_spec(parse_spec(FAST))
    aug = d.aug
    A, B, C, D = aug.closed_loop(d.K)
    j = 5
    w = np.logspace(-2, 4, 20001)
    n = A.shape[1]
    G = np.array([C[j] @ np.linalg.solve(1j * x * np.eye(n) - A[j], B[j]) + D[j] for x in w])
    h = hinf_norm(A[j], B[j][:, None], C[j][None, :], np.array([[D[j]]]))
    assert h >= np.abs(G).max() * (1 - HINF_TOL)
    assert h == pytest.approx(np.abs(G).max(), rel=1e-3)  # sweep resolution 6 decades / 2e4 points


SPECS = {
    "linear soft": "profile: {k_star_N_per_mm: 0.013}",
    "linear stiff": "profile: {k_star_N_per_mm: 0.2}\n"
                    "force: {kind: sine, frequency_hz: 0.1, mean_N: 0.038, amplitude_N: 0.026, phase_deg: -90}",
    "softening": "profile: {kind: softening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5}\n"
                 "force: {kind: sine, frequency_hz: 0.1, mean_N: 0.028, amplitude_N: 0.017, phase_deg: -90}",
    "stiffening": "profile: {kind: stiffening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5}\n"
                  "force: {kind: sine, frequency_hz: 0.1, mean_N: 0.035, amplitude_N: 0.022, phase_deg: -90}",
    "msd": "profile: {kind: msd, k_star_N_per_mm: 0.1, tau_s: 2, delta: 0.7}\nshaping: {omega_k_rad_per_s: 1.5}\n"
           "force: {kind: steps, points: [[0, 0.015], [5, 0.045], [20, 0.015]]}",
}
"""Each profile with the force of its shipped spec (fig8a, fig8c, fig9a, fig9c, fig10a): the operating-point
check needs forces the profile can carry (the default 0.006-0.026 N asks k* = 0.2 N/mm for u < 0)."""


@pytest.mark.parametrize("name", SPECS)
def test_every_reported_design_verifies(name):
    head = {"softening": NARROW, "stiffening": NARROW, "linear stiff": STIFF, "msd": MSD}.get(name, FAST)
    d = design_from_spec(parse_spec(head + SPECS[name]))
    assert d.status == "designed", d.advice
    v = d.verification
    assert v.passed and all(c.passed for c in v.checks)
    # the properties the status stands for, recomputed here from the returned gain
    A, B, C, D = build_augmented(*model_from_spec(parse_spec(head + SPECS[name])), v.y_dense_mm).closed_loop(d.K)
    assert np.linalg.eigvals(A).real.max() < 0
    assert v.hinf_dense.max() <= d.lam
    assert d.norm_KW < d.gamma
    assert v.y_dense_mm.size >= 10 * d.y_grid_mm.size


def test_k_equals_y_p1_inverse_in_physical_units():
    d = design_from_spec(parse_spec(FAST))
    norm = d.normalisation
    K_hat = np.linalg.solve(d.P1, d.Y)  # (32), solver coordinates
    assert np.allclose(norm.gain_to_physical(norm.gain_from_solver(K_hat)), d.K)
    assert np.allclose(norm.gain_to_normalised(d.K), d.K_tilde)


def test_verification_rejects_a_tampered_certificate():
    loaded = parse_spec(FAST)
    d = design_from_spec(loaded)
    cert = d.certificate()
    ok = reverify(loaded, cert)
    assert ok.passed
    bad = reverify(loaded, replace(cert, Y=-cert.Y, K=-cert.K))
    assert not bad.passed
    kinds = {c.kind for c in bad.failures()}
    assert Kind.LMI24 in kinds and Kind.SPECTRAL_ABSCISSA in kinds
    tight = reverify(loaded, replace(cert, gamma=0.5 * d.norm_KW))
    assert Kind.GAIN_BOUND in [c.kind for c in tight.failures()]  # and (27), which holds gamma too


def test_a_gain_multiplied_by_3_is_not_the_certified_gain():
    """(24) with these P1, P2, Y certifies Y P1^-1 (32); a stored K three times larger must fail even
    where the frozen-point checks happen to hold for it."""
    loaded = parse_spec(FAST)
    d = design_from_spec(loaded)
    v = reverify(loaded, replace(d.certificate(), K=3.0 * d.K))
    failed = v.failures()
    assert failed and failed[0].kind is Kind.K32
    assert failed[0].value == pytest.approx(2.0, rel=1e-9)  # |3K - K| / |K|
    assert find(reverify(loaded, d.certificate()).checks, Kind.K32).value <= K_CERTIFIED_REL_TOL


def test_infeasible_is_a_result_with_advice():
    # |D_f,a| = 1/M_s = 1.25 > lambda = 1: (24) cannot hold at any y, decided before solving
    d = design_from_spec(parse_spec(FAST + "shaping: {M_s: 0.8}"))
    assert d.status == "infeasible" and d.K is None and d.K_candidate is None and d.attempts == ()
    assert "shaping.M_s" in d.advice and "design.lambda" in d.advice and "1.25" in d.advice


@pytest.mark.parametrize("grid_points", [30, 40, 50, 60, 100, 200])
def test_lambda_below_the_feedthrough_is_infeasible_on_every_grid(grid_points):
    """lambda = 0.3 < 1/M_s = 0.5: infeasible for every K on every grid density (once exit 4 with a
    candidate K on 40, 50, 100 and 200 points)."""
    d = design_from_spec(parse_spec(f"design: {{grid_points: {grid_points}, lambda: 0.3}}\nshaping: {{M_s: 2}}\n"))
    assert d.status == "infeasible" and d.K is None and d.K_candidate is None and d.verification is None
    assert d.attempts == ()  # no solver ran
    assert "0.5" in d.advice and "shaping.M_s above 3.333" in d.advice


def test_profile_outside_the_achievable_region_warns():
    d = design_from_spec(parse_spec(FAST + "profile: {k_star_N_per_mm: 0.013}\n"
                                    "force: {kind: sine, mean_N: 0.03, amplitude_N: 0.02}"))
    assert any("leaves the achievable region" in w for w in d.warnings)
    # 0.013 N/mm: the window of reference-plant.md ends at 0.0279 N
    region = d.statics.region
    assert region is not None and not region.ok
    a, b = region.offending_ranges()[-1]
    assert a == pytest.approx(0.0279, abs=5e-4) and b == pytest.approx(0.05)


def test_a_softening_curve_that_turns_back_is_refused():
    from dea_ic_cli.errors import SpecError

    with pytest.raises(SpecError, match=r"^profile\.alpha_per_mm: 0\.5 makes the desired force .* turn back at y = 0\.[89]"):
        design_from_spec(parse_spec("design: {y_min_mm: 0.5, y_max_mm: 5.0}\n"
                                    "profile: {kind: softening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.5}"))
