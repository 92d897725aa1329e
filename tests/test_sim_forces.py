"""Reference force waveforms (dea_ic_cli.sim.forces)."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.errors import SpecError
from dea_ic_cli.sim.forces import force_reference
from dea_ic_cli.spec import ForceSpec


def test_sine_closed_form():
    f = ForceSpec(kind="sine", frequency_hz=0.1, mean_N=0.016, amplitude_N=0.01, phase_deg=-90.0)
    t = np.array([0.0, 2.5, 5.0])
    np.testing.assert_allclose(force_reference(f, t), [0.006, 0.016, 0.026], atol=1e-15)


def test_am_square_levels_and_timing():
    f = ForceSpec(kind="am_square", low_N=0.005, high_N=0.025, carrier_period_s=2.0, envelope_period_s=10.0)
    t = np.array([0.0, 0.99, 1.0, 1.5, 2.0, 5.0, 5.9, 6.0])
    out = force_reference(f, t)
    env1 = 0.5 * (1 - np.cos(2 * np.pi * 1.0 / 10.0))  # envelope sampled at the pulse start, held
    np.testing.assert_allclose(out[:5], [0.005, 0.005, 0.005 + 0.02 * env1, 0.005 + 0.02 * env1, 0.005])
    np.testing.assert_allclose(out[5:7], 0.025)  # the pulse starting at t = 5 s reaches high_N
    assert out[7] == pytest.approx(0.005)


def test_steps_are_held_and_ramp_interpolates():
    pts = ((0.0, 0.01), (1.0, 0.02), (2.0, 0.0))
    t = np.array([-1.0, 0.5, 1.0, 1.5, 3.0])
    np.testing.assert_allclose(force_reference(ForceSpec(kind="steps", points=pts), t), [0.01, 0.01, 0.02, 0.02, 0.0])
    np.testing.assert_allclose(force_reference(ForceSpec(kind="ramp", points=pts), t), [0.01, 0.015, 0.02, 0.01, 0.0])


def test_csv_relative_to_base_dir(tmp_path):
    (tmp_path / "f.csv").write_text("time_s,force_N\n0,0.01\n1,0.03\n")
    out = force_reference(ForceSpec(kind="csv", path="f.csv"), np.array([0.0, 0.5, 2.0]), tmp_path)
    np.testing.assert_allclose(out, [0.01, 0.02, 0.03])


@pytest.mark.parametrize("content, match", [
    (None, "no such file"),
    ("t,f\n0,1\n", "does not name the columns"),
    ("time_s,force_N\n0,abc\n", "line 2"),
    ("time_s,force_N\n0,1\n0,2\n", "strictly increasing"),
    ("", "empty"),
])
def test_csv_errors_name_force_path(tmp_path, content, match):
    if content is not None:
        (tmp_path / "f.csv").write_text(content)
    with pytest.raises(SpecError, match=match) as exc:
        force_reference(ForceSpec(kind="csv", path="f.csv"), np.array([0.0]), tmp_path)
    assert str(exc.value).startswith("force.path")
