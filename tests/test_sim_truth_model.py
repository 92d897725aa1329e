"""Truth and model apart in the emulation: the plant the rig integrates and the plant the
calibration curve and the observer are built from (``build_setup(..., model=...)``).

A truth whose electrode coverage xi is larger than the model's has a larger capacitance Ce(y) at
every y; the nominal calibration inverse then reads a displacement larger than the true one.  The
bias predicted by statics, Ce_model^-1(Ce_truth(y)) - y, must appear in y_hat - y of the rig run,
and must be absent when the model is the truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.design.verify import believed_displacement
from dea_ic_cli.sim.runner import run_in_memory
from dea_ic_cli.sim.setup import build_setup
from dea_ic_cli.spec import parse_spec

SPEC = ("name: lin\nprofile: {k_star_N_per_mm: 0.013}\n"
        "design: {grid_points: 20, y_min_mm: 0.9, y_max_mm: 2.9}\n"
        "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.015, amplitude_N: 0.005}\n")
"""The soft linear spring of Fig. 8(a) (conftest.DESIGNED_SPEC) under a 1 Hz sine."""

DURATION_S, WARMUP_S = 1.0, 0.3

XI_TRUTH = (0.72, 0.68)
"""Electrode coverage of the truth, +-3 % around the nominal 0.70: Ce is 3 % larger (smaller) at
every y, which the nominal calibration reads as about 0.25 mm more (less) displacement (Ce changes
slowly with y), keeping the run inside the 0.9-2.9 mm domain."""

UNBIASED_MM = 0.01
"""Truth = model: mean y_hat - y after warm-up within 10 um: what is left is the lag of the RLS
and the observer on the 1 Hz sine over 0.7 of its period (3.6 um measured) and noise (18 um RMS
over 14 000 samples); two orders below the biases of XI_TRUTH."""

BIAS_AGREEMENT = 0.10
"""The rig's mean bias (minus the truth = model run's, same noise seed) agrees with the static
prediction Ce_model^-1(Ce_truth(y)) - y averaged over the run's samples within 10 %: the RLS and
the observer track Ce and y with a lag, which the static prediction leaves out (2 % and 6 % measured
for XI_TRUTH)."""


SHIFT_AGREEMENT = 0.5
"""The true displacement moves against the bias by about its size, not exactly: the measured force
and with it y* change with the truth's stiffness at the new displacement (10 % and 42 % off
measured for XI_TRUTH).  This checks the direction and the order of magnitude."""


@pytest.fixture(scope="module")
def case():
    loaded = parse_spec(SPEC)
    d = design_from_spec(loaded)
    assert d.status == "designed", d.advice
    return (loaded, d) + model_from_spec(loaded)


def _rig(case, truth, model):
    loaded, d, plant, profile, shaping = case
    s = loaded.spec
    sim = dataclasses.replace(s.simulation, duration_s=DURATION_S, warmup_s=WARMUP_S)
    setup = build_setup(truth, profile, shaping, d.K, s.v_max_kV, s.force, sim, s.sensing, s.rig, "rig",
                        d.y_domain_mm, model=model)
    trace, res = run_in_memory(setup)
    assert res.status == "completed", res.message
    keep = trace.time_s >= WARMUP_S
    y, y_hat = trace.signals["y"][keep], trace.signals["y_hat"][keep]
    return y, y_hat, res


def test_the_default_model_is_the_truth(case):
    _, _, plant, _, _ = case
    y, y_hat, res = _rig(case, plant, None)
    y2, y_hat2, _ = _rig(case, plant, plant)
    np.testing.assert_array_equal(y, y2)
    np.testing.assert_array_equal(y_hat, y_hat2)
    assert abs(float(np.mean(y_hat - y))) < UNBIASED_MM


@pytest.mark.parametrize("xi", XI_TRUTH)
def test_a_truth_other_than_the_model_shows_its_calibration_bias(case, xi):
    _, _, plant, _, _ = case
    y0, y_hat0, _ = _rig(case, plant, None)
    truth = dataclasses.replace(plant, xi=xi)
    y, y_hat, _ = _rig(case, truth, plant)
    bias = float(np.mean(y_hat - y)) - float(np.mean(y_hat0 - y0))
    y_raw, _ = believed_displacement(truth, plant, y, (0.05, 6.0))
    predicted = float(np.mean(y_raw - y))
    assert np.sign(predicted) == np.sign(xi - plant.xi) and abs(predicted) > 0.1  # larger Ce reads as larger y
    assert bias == pytest.approx(predicted, rel=BIAS_AGREEMENT)
    # the controller regulates what it sees: the true y moves the other way, by about the bias
    assert float(np.mean(y) - np.mean(y0)) == pytest.approx(-predicted, rel=SHIFT_AGREEMENT)


def test_the_truth_drives_the_mechanics_and_the_model_the_observer(case):
    """A heavier truth with the nominal model is not the nominal truth with a heavier model:
    the two plants have separate roles."""
    _, _, plant, _, _ = case
    heavy = dataclasses.replace(plant, m_g=plant.m_g * 1.5)
    y_a, _, _ = _rig(case, heavy, plant)
    y_b, _, _ = _rig(case, plant, heavy)
    assert not np.allclose(y_a, y_b)
