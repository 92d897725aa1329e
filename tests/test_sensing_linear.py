"""The linear model of the self-sensing chain that the loop certificate uses, against the compiled
chain it models (band-pass, derivative pairing, RLS on (34) with forgetting)."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.sensing.linear import (
    measure_sensing_noise,
    probe_at_dea,
    rc_mean_currents,
    rls_latency_samples,
    rls_tracking_response,
    stationary_rls_start,
    synthetic_measurements,
)
from dea_ic_cli.sensing.selfsensing import design_bandpass, estimate_capacitance
from dea_ic_cli.spec import parse_spec

RATE_HZ = 20000.0
MOD_HZ = (2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0)
"""Frequencies of the capacitance modulation: from well inside the estimator's ~16 Hz bandwidth
to the closed-loop frequencies of the fastest shipped designs."""

TRACKING_GAIN_TOL = 0.05
"""|Ce_hat / Ce| of the chain within 5 % of the model: the forgetting weighs the regression, not
the parameter, exponentially, so the low-pass is first-order only approximately (measured: -0.6 %
at 2 Hz to -4.2 % at 200 Hz)."""

TRACKING_PHASE_TOL_DEG = 3.0
"""Phase within 3 degrees: the model's latency is rounded up to whole samples (7 for an effective
~6.5: 1.8 degrees at 200 Hz, measured)."""


def _fit(t, x, f):
    """Complex amplitude H of x ~ Im(H exp(j 2 pi f t)) + c (least squares)."""
    M = np.stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)], axis=1)
    c = np.linalg.lstsq(M, x, rcond=None)[0]
    return c[0] + 1j * c[1]


def test_rc_currents_integrate_the_rc_circuit_exactly():
    """Constant Ce, v a ramp: the period-mean current tends to Ce dv/dt (the RC transient decays in
    Re Ce ~ 5 us, a tenth of a sample)."""
    n, T = 200, 1.0 / RATE_HZ
    v = 0.5 + 1e3 * T * np.arange(n)  # 1 kV/s
    i = rc_mean_currents(v, np.full(n, 0.15), np.full(n, 25.0), T)
    assert i[-1] == pytest.approx(0.15 * 1e3, rel=1e-9)  # nF kV/s = uA


def test_ce_tracking_of_the_compiled_chain_matches_the_first_order_model():
    plant = ReferencePlant()
    y0 = 2.9
    Ce0, Re0 = float(plant.Ce_nF(np.array([y0]))[0]), float(plant.Re_kohm(np.array([y0]))[0])
    lam = 0.995
    bp = design_bandpass(500.0, 2000.0, RATE_HZ)
    n_lat = rls_latency_samples(bp, 1000.0, RATE_HZ)
    assert n_lat == 7  # 2 samples of pairing + 4.2 of band-pass group delay at 1 kHz, rounded up
    A_p, ph = probe_at_dea(50.0, 1000.0, 1000.0)
    theta0, P0 = stationary_rls_start(Ce0, Re0, A_p, 1000.0, lam)
    n = int(3.0 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    k0 = int(1.0 * RATE_HZ)  # after the start-up transient
    eps = 0.02
    for f in MOD_HZ:
        Ce = Ce0 * (1.0 + eps * np.sin(2 * np.pi * f * t))
        v, i = synthetic_measurements(Ce, np.full(n, Re0), 1.5, A_p, ph, 1000.0, RATE_HZ)
        _, Ce_hat = estimate_capacitance(v, i, RATE_HZ, bp, lam, theta0, P0)
        H = _fit(t[k0:], (Ce_hat[k0:] - Ce0) / (Ce0 * eps), f)
        model = complex(rls_tracking_response(np.array([f]), lam, n_lat, RATE_HZ)[0])
        assert abs(H) == pytest.approx(abs(model), rel=TRACKING_GAIN_TOL), f
        assert abs(np.degrees(np.angle(H / model))) < TRACKING_PHASE_TOL_DEG, f


def test_measured_noise_follows_the_spec_levels_and_seed():
    s = parse_spec("sensing: {noise_v_V: 0.2, noise_i_uA: 0.2}").spec
    plant = ReferencePlant()
    y = np.array([1.0, 3.0])
    a = measure_sensing_noise(plant, y, s.sensing, s.rig, s.simulation, s.v_max_kV)
    b = measure_sensing_noise(plant, y, s.sensing, s.rig, s.simulation, s.v_max_kV)
    np.testing.assert_array_equal(a.rms_mm, b.rms_mm)  # seeded
    assert np.all(a.rms_mm > 0) and a.rms_mm[0] > a.rms_mm[1]  # dCe/dy vanishes at y = 0
    quiet = parse_spec("sensing: {noise_v_V: 0.02, noise_i_uA: 0.02}").spec
    c = measure_sensing_noise(plant, y, quiet.sensing, quiet.rig, quiet.simulation, quiet.v_max_kV)
    np.testing.assert_allclose(c.rms_mm, 0.1 * a.rms_mm, rtol=0.1)  # linear in the noise level
