"""Profiles (8)-(10), Table I filters (12) and the augmented plant (13)-(17), against matrices
derived by hand."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.model.augmented import build_augmented
from dea_ic_cli.model.profiles import Profile, msd_from_tau_delta
from dea_ic_cli.model.shaping import ShapingFilter


def test_table_I_rows():
    y = np.array([1.0, 2.9, 4.0])
    lin = Profile("linear", 0.2, 2.9)
    sh = ShapingFilter(15.0, 2.0).matrices(lin, y)
    assert np.all(sh["A_s"] == 0) and np.all(sh["B_s"] == 1)
    assert np.allclose(sh["C_s"][:, 0], 0.2 * 15.0) and np.allclose(sh["D_s"], 0.2 / 2.0)
    soft = Profile("softening", 0.1, 2.9, alpha_per_mm=0.5)
    sh = ShapingFilter(15.0, 2.0).matrices(soft, y)
    k = 0.1 * np.exp(-0.5 * (2.9 - y))
    assert np.allclose(sh["C_s"][:, 0], k * 15.0) and np.allclose(sh["D_s"], k / 2.0)
    msd = Profile("msd", 0.1, 2.9, m_star_N_s2_per_mm=0.4, b_star_N_s_per_mm=0.4)
    sh = ShapingFilter(1.5, 2.0).matrices(msd, y)
    assert np.allclose(sh["C_s"][:, 0], 0.1 * 1.5) and np.all(sh["D_s"] == 0)


def test_nonlinear_profiles_soften_and_stiffen():
    y = np.linspace(0.5, 2.9, 20)  # compressed below y0*
    soft = Profile("softening", 0.1, 2.9, alpha_per_mm=0.5).k_star(y)
    stiff = Profile("stiffening", 0.1, 2.9, alpha_per_mm=0.5).k_star(y)
    assert np.all(soft > 0) and np.all(np.diff(soft) > 0)  # stiffness falls with compression
    assert np.all(np.diff(stiff) < 0)  # stiffness grows with compression


def test_msd_from_tau_delta_sec_IV_E():
    m, b = msd_from_tau_delta(0.1, 2.0, 0.7)
    assert m == pytest.approx(0.4) and b == pytest.approx(2 * 0.7 * np.sqrt(0.1 * 0.4))
    assert np.sqrt(0.1 / m) == pytest.approx(1 / 2.0)  # natural frequency 1/tau


def test_msd_static_limit_is_the_linear_spring():
    """At rest (10) must give y* = y0* - f/k* like (2) (compressive f positive)."""
    p = Profile("msd", 0.1, 2.9, m_star_N_s2_per_mm=0.4, b_star_N_s_per_mm=0.3)
    M = p.matrices(np.array([2.0]))
    f = 0.03
    x_ss = -np.linalg.solve(M["A_i"][0], M["B_fi"][0] * f + M["B_y0i"][0] * 2.9)
    assert M["C_i"][0] @ x_ss == pytest.approx(2.9 - f / 0.1)


def test_augmented_static_profile_by_hand(plant):
    """Linear profile: x_a = [x_s, x1, x2, x3]; e_i = x1 - y0* + f/k*."""
    k, wk, Ms, y0 = 0.013, 15.0, 2.0, 2.9
    yg = np.array([1.5, 3.0])
    aug = build_augmented(plant, Profile("linear", k, y0), ShapingFilter(wk, Ms), yg)
    for j, y in enumerate(yg):
        A = plant.A(np.array([y]))[0]
        A_hand = np.zeros((4, 4))
        A_hand[0, 1] = 1.0  # x_s' = e_i = x1 - y* (11)
        A_hand[1:, 1:] = A
        assert np.allclose(aug.A_a[j], A_hand)
        acc = 1000 / 2.05e-3
        assert np.allclose(aug.B_fa[j], [1 / k, 0, -acc, 0])  # x_s' gets +f/k*
        assert np.allclose(aug.B_y0a[j], [-1, 0, 0, 0])
        assert np.allclose(aug.B_ua[j], [0, 0, plant.b21(np.array([y]))[0], 0])
        assert np.allclose(aug.C_za[j], [k * wk, k / Ms, 0, 0])  # z = k* wk x_s + (k*/Ms) e_i
        assert aug.D_fa[j] == pytest.approx(1 / Ms)  # (k*/Ms)(1/k*)
        assert aug.D_y0a[j] == pytest.approx(-k / Ms)
    assert np.all(aug.C_ma == np.eye(3, 4))
    assert aug.state_names == ("x_s", "x1", "x2", "x3")


def test_augmented_dynamic_profile_by_hand(plant):
    """Mass-spring-damper: x_a = [x_s, x_i1, x_i2, x1, x2, x3]; e_i = x1 - x_i1."""
    k, m, b, wk, y0 = 0.1, 0.4, 0.3, 1.5, 2.9
    y = 2.0
    aug = build_augmented(plant, Profile("msd", k, y0, m_star_N_s2_per_mm=m, b_star_N_s_per_mm=b),
                          ShapingFilter(wk, 2.0), np.array([y]))
    A = plant.A(np.array([y]))[0]
    A_hand = np.zeros((6, 6))
    A_hand[0, 1] = -1.0  # -B_s C_i
    A_hand[0, 3] = 1.0  # B_s C
    A_hand[1, 2] = 1.0
    A_hand[2, 1:3] = [-k / m, -b / m]
    A_hand[3:, 3:] = A
    assert np.allclose(aug.A_a[0], A_hand)
    acc = 1000 / 2.05e-3
    assert np.allclose(aug.B_fa[0], [0, 0, -1 / m, 0, -acc, 0])
    assert np.allclose(aug.B_y0a[0], [0, 0, k / m, 0, 0, 0])
    assert np.allclose(aug.C_za[0], [k * wk, 0, 0, 0, 0, 0])  # D_s = 0 (Table I row 3)
    assert aug.D_fa[0] == 0 and aug.D_y0a[0] == 0
    assert aug.n_m == 5


def test_augmented_matches_the_closed_form_interaction_error(plant, rng):
    """z and x_s' from (13) equal k* wk x_s + (k*/Ms) e_i and e_i computed directly from (11)."""
    prof = Profile("stiffening", 0.1, 2.9, alpha_per_mm=0.5)
    sh = ShapingFilter(15.0, 2.0)
    y = rng.uniform(0.6, 4.8, 20)
    aug = build_augmented(plant, prof, sh, y)
    xs, x2, x3, f = rng.normal(size=(4, 20))
    x_a = np.column_stack([xs, y, x2, x3])
    e_i = y - (2.9 - f / prof.k_star(y))
    z = np.einsum("ni,ni->n", aug.C_za, x_a) + aug.D_fa * f + aug.D_y0a * 2.9
    xs_dot = np.einsum("ni,ni->n", aug.A_a[:, 0, :], x_a) + aug.B_fa[:, 0] * f + aug.B_y0a[:, 0] * 2.9
    assert np.allclose(xs_dot, e_i)
    assert np.allclose(z, prof.k_star(y) * (15.0 * xs + e_i / 2.0))
