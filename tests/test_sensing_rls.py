"""Self-sensing estimator: RLS (34) on known parameters, covariance property, RC circuit (33)."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.sensing.rls import rls_update
from dea_ic_cli.sensing.selfsensing import calibration_inverse, design_bandpass, estimate_capacitance

PARAM_RTOL = 1e-3
"""Relative error allowed on parameters recovered from 2000 samples with 1e-4 relative noise."""

CE_RTOL_EXACT = 1e-6
"""Noise-free RC signal: (34) holds exactly for period-mean currents, only rounding remains."""

CE_RTOL_NOISY = 2e-3
"""With the default 0.2 V / 0.2 uA noise and a 50 V probe the Ce estimate scatters ~0.05 %;
a 0.2 % bound is ~0.01 mm of displacement at y = 2.4 mm."""


def test_rls_recovers_known_parameters():
    rng = np.random.default_rng(1)
    theta_true = np.array([2.5, -0.7])
    theta = np.zeros(2)
    P = np.eye(2) * 1e3
    for _ in range(2000):
        phi = rng.standard_normal(2)
        z = phi @ theta_true + 1e-4 * rng.standard_normal()
        theta, P = rls_update(theta, P, phi, z, 0.995)
    np.testing.assert_allclose(theta, theta_true, rtol=PARAM_RTOL)


def test_rls_tracks_a_parameter_change_with_forgetting():
    rng = np.random.default_rng(2)
    theta = np.zeros(2)
    P = np.eye(2)
    for k in range(3000):
        true = np.array([1.0, 2.0]) if k < 1500 else np.array([1.0, 3.0])
        phi = rng.standard_normal(2)
        theta, P = rls_update(theta, P, phi, float(phi @ true), 0.98)
    # memory of 1/(1-0.98) = 50 samples: 1500 samples after the change nothing of the old value is left
    np.testing.assert_allclose(theta, [1.0, 3.0], rtol=PARAM_RTOL)


def test_rls_does_not_modify_its_inputs():
    theta, P, phi = np.array([1.0, 2.0]), np.eye(2), np.array([0.3, -0.2])
    t2, P2 = rls_update(theta, P, phi, 1.0, 0.99)
    assert np.array_equal(theta, [1.0, 2.0]) and np.array_equal(P, np.eye(2))
    assert not np.array_equal(t2, theta)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("forgetting", [0.8, 0.995, 1.0])
def test_rls_covariance_stays_symmetric_positive_definite(seed, forgetting):
    rng = np.random.default_rng(seed)
    theta = np.zeros(2)
    P = np.diag([1e-2, 1e2])
    scale = np.array([1e-3, 1e2])  # regressors as unequal in size as (34)'s [1e-6 di/dt, i]
    for _ in range(3000):
        phi = rng.standard_normal(2) * scale * (1.0 if rng.random() > 0.1 else 1e-6)  # incl. weak excitation
        theta, P = rls_update(theta, P, phi, float(rng.standard_normal()), forgetting)
        assert P[0, 1] == P[1, 0]
        assert np.all(np.linalg.eigvalsh(P) > 0)


def _rc_signals(Ce_nF, Re_kohm, rate_hz, n, probe_hz=1000.0, probe_kV=0.05, v0_kV=0.8):
    """Exact sampled RC response (33): voltage at t_k and mean current over [t_k-1, t_k]."""
    T = 1.0 / rate_hz
    t = np.arange(n + 1) * T
    w = 2 * np.pi * probe_hz
    tau = Re_kohm * 1e-6 * Ce_nF
    H = 1.0 / (1.0 + 1j * w * tau)  # capacitor voltage / source voltage
    v = v0_kV + probe_kV * np.sin(w * t)
    q = Ce_nF * (v0_kV + probe_kV * np.imag(H * np.exp(1j * w * t)))
    i_mean = np.concatenate([[0.0], np.diff(q) / T])
    return v[1:], i_mean[1:]


def test_estimator_recovers_Ce_of_an_exact_RC_circuit():
    fs = 20000.0
    Ce, Re = 0.14, 25.0
    v, i = _rc_signals(Ce, Re, fs, 4000)
    bp = design_bandpass(500.0, 2000.0, fs)
    Re_hat, Ce_hat = estimate_capacitance(v, i, fs, bp, 0.995, np.array([10.0, 1 / 0.1]), np.diag([1e-3, 1e-5]))
    np.testing.assert_allclose(Ce_hat[-500:], Ce, rtol=CE_RTOL_EXACT)


def test_estimator_with_default_noise():
    fs = 20000.0
    Ce, Re = 0.14, 25.0
    v, i = _rc_signals(Ce, Re, fs, 6000)
    rng = np.random.default_rng(0)
    v = v + 0.2e-3 * rng.standard_normal(v.size)
    i = i + 0.2 * rng.standard_normal(i.size)
    bp = design_bandpass(500.0, 2000.0, fs)
    _, Ce_hat = estimate_capacitance(v, i, fs, bp, 0.995, np.array([Re, 1 / Ce]), np.diag([1e-3, 1e-5]))
    np.testing.assert_allclose(Ce_hat[-3000:], Ce, rtol=CE_RTOL_NOISY)


def test_calibration_inverse_roundtrip():
    p = ReferencePlant()
    y = np.linspace(0.3, 5.0, 2000)
    cal = calibration_inverse(y, p.Ce_nF(y))
    y_test = np.array([0.5, 1.0, 2.44, 4.2])
    # linear interpolation of a smooth curve on 4096 points: sub-micrometre
    np.testing.assert_allclose(cal.y_mm(p.Ce_nF(y_test)), y_test, atol=1e-4)


def test_calibration_inverse_rejects_non_monotonic_curve():
    y = np.linspace(-1, 1, 50)
    with pytest.raises(ValueError, match="not strictly increasing"):
        calibration_inverse(y, 1 + y**2)
