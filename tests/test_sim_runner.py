"""The emulated experiment: ideal and rig modes on the reference plant (shortened runs).

Gains come from the shipped specs (specs/fig8*.yaml, fig9d.yaml) designed here, so the
tests exercise the designs users get, not hand-copied numbers.
"""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.errors import SpecError
from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.model.profiles import Profile
from dea_ic_cli.sim import kernel as kn
from dea_ic_cli.sim.runner import _simulate, compute_metrics, simulate
from dea_ic_cli.sim.tables import interpolation_error, tabulate
from dea_ic_cli.sim.trace import SIGNALS
from dea_ic_cli.spec import ForceSpec, SensingSpec, parse_spec

SPECS = Path(__file__).resolve().parents[1] / "specs"
PLANT = ReferencePlant()
V_MAX = 2.5

RMS_ERROR_SHARE_OF_STROKE = 0.10
"""Behaviour 1: RMS interaction error below 10 % of the displacement swing."""

SETTLING_LIMIT_S = 0.5
"""Behaviour 2: 'well under a second'; the paper observes 0.2-0.3 s."""

SENSING_SHARE_OF_STROKE = 0.03
"""Behaviour 4: self-sensing RMS error 'a few percent' of the stroke."""


@cache
def experiment(name: str):
    """(loaded spec, design, plant, profile, shaping) of specs/<name>.yaml, as shipped."""
    text = (SPECS / f"{name}.yaml").read_text()
    loaded = parse_spec(text)
    d = design_from_spec(loaded)
    assert d.status == "designed", d.advice
    return (loaded, d) + model_from_spec(loaded)


def _run(name, mode, duration_s, force=None, seed=None, sensing=None, true_feedback=False, **sim_kw):
    loaded, d, plant, profile, shaping = experiment(name)
    s = loaded.spec
    sim = dataclasses.replace(s.simulation, duration_s=duration_s, **({"seed": seed} if seed is not None else {}),
                              **sim_kw)
    dom = (s.design.y_min_mm, s.design.y_max_mm)
    trace = _simulate(plant, profile, shaping, d.K, s.v_max_kV, force or s.force, sim, sensing or s.sensing, s.rig,
                      mode, dom, true_feedback=true_feedback)
    return trace, profile, dom


def test_plant_table_interpolation_error_is_negligible():
    profile = Profile("softening", 0.1, 2.9, alpha_per_mm=0.5)
    table = tabulate(PLANT, profile)
    # documented in sim/tables.py: relative error below 1e-6 on the 4096-point grid
    assert interpolation_error(table, PLANT, profile).max() < 1e-6


def test_kernel_columns_are_the_trace_signals():
    assert kn.KERNEL_COLUMNS == tuple(SIGNALS)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["ideal", "rig"])
@pytest.mark.parametrize("name", ["fig8a", "fig8c"])
def test_sine_stays_on_the_desired_curve(name, mode):
    trace, profile, dom = _run(name, mode, 6.0)
    m = compute_metrics(trace, profile, dom, warmup_s=1.0)
    assert trace.status == "completed" and m.in_domain
    assert m.stroke_mm > 0.15  # the 0.1 Hz sine really moves the actuator (0.26 mm at k* = 0.2)
    assert m.rms_e_i_mm < RMS_ERROR_SHARE_OF_STROKE * m.stroke_mm
    assert m.saturation_share == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("name,mode", [("fig8b", "ideal"), ("fig8d", "ideal"), ("fig8d", "rig"), ("fig9d", "rig"),
                                       ("fig8b", "rig")])
def test_am_square_settles_after_each_step(name, mode):
    trace, profile, dom = _run(name, mode, 8.0)
    loaded = experiment(name)[0]
    noise = loaded.spec.rig.load_cell_noise_mN * 1e-3 if mode == "rig" else 0.0
    m = compute_metrics(trace, profile, dom, warmup_s=0.5, force_noise_N=noise)
    assert trace.status == "completed"
    assert len(m.settling_times_s) >= 6  # steps at 1, 2, ..., 7 s
    assert np.all(np.isfinite(m.settling_times_s))
    assert max(m.settling_times_s) < SETTLING_LIMIT_S


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["ideal", "rig"])
def test_soft_profile_holds_the_actuator_inside_the_open_loop_unstable_band(mode):
    # y* = 2.9 - f/0.013: 2.44 mm and 2.00 mm, both inside the 0 V unstable band 1.66-3.17 mm
    force = ForceSpec(kind="steps", points=((0.0, 0.006), (2.0, 0.0117)))
    trace, _, _ = _run("fig8a", mode, 4.0, force=force)
    assert trace.status == "completed"
    t, y, v = trace.time_s, trace.signals["y"], trace.signals["v_dea" if mode == "rig" else "v_cmd"]
    # ideal: within 10 um of y* at every sample; rig: the load-cell noise (0.3 mN RMS) alone moves y*
    # by 23 um RMS at k* = 0.013 N/mm, so the mean over the window is checked to 20 um
    for t0, t1, y_star in [(0.5, 2.0, 2.9 - 0.006 / 0.013), (2.5, 4.0, 2.9 - 0.0117 / 0.013)]:
        k = (t >= t0) & (t <= t1)
        if mode == "ideal":
            assert np.max(np.abs(y[k] - y_star)) < 0.01
        else:
            assert abs(np.mean(y[k]) - y_star) < 0.02 and np.ptp(y[k]) < 0.3
        # ... where the actuator, at the voltage it receives, is open-loop unstable (rising f_eq)
        assert np.all(PLANT.df_eq_dy(y[k][::200], v[k][::200]) > 0)


@pytest.mark.slow
def test_self_sensing_tracks_the_true_displacement():
    trace, profile, dom = _run("fig8a", "rig", 6.0)
    m = compute_metrics(trace, profile, dom, warmup_s=1.0)
    assert trace.status == "completed" and m.stroke_mm > 0.5
    assert m.sensing_rms_mm < SENSING_SHARE_OF_STROKE * m.stroke_mm


@pytest.mark.parametrize("mode", ["ideal", "rig"])
def test_voltage_never_exceeds_v_max(mode):
    absurd = ForceSpec(kind="am_square", low_N=0.0, high_N=5.0, carrier_period_s=0.2)
    sensing = SensingSpec(probe_amplitude_V=2000.0)  # a probe as large as the actuation range
    trace, _, _ = _run("fig8a", mode, 0.5, force=absurd, sensing=sensing)
    s = trace.signals
    assert s["saturated"].max() == 1.0  # the case really saturates
    for name in ("v_cmd", "v_in", "v_dea"):
        assert np.nanmax(s[name]) <= V_MAX
    assert np.nanmin(s["v_dea"]) >= 0.0


def test_same_seed_same_trace_and_other_seed_differs():
    a, _, _ = _run("fig8a", "rig", 0.05, seed=3)
    b, _, _ = _run("fig8a", "rig", 0.05, seed=3)
    c, _, _ = _run("fig8a", "rig", 0.05, seed=4)
    for name in SIGNALS:
        np.testing.assert_array_equal(a.signals[name], b.signals[name])
    assert not np.array_equal(a.signals["y_hat"], c.signals["y_hat"])


def test_run_that_leaves_the_domain_stops_and_keeps_its_traces():
    crush = ForceSpec(kind="steps", points=((0.0, 0.01), (0.05, 1.0)))
    trace, _, dom = _run("fig8a", "ideal", 2.0, force=crush)
    assert trace.status == "left_domain"
    assert "left the design domain" in trace.message
    assert 0.05 < trace.time_s[-1] < 2.0
    assert trace.signals["y"][-1] < dom[0] - 0.1 * (dom[1] - dom[0])
    assert all(v.size == trace.time_s.size for v in trace.signals.values())


def test_non_finite_state_stops_with_diverged():
    trace, _, _ = _run("fig8a", "ideal", 1.0, y_init_mm=float("nan"))
    assert trace.status == "diverged" and "non-finite" in trace.message
    assert trace.time_s.size >= 1


def test_public_simulate_feeds_the_controller_the_sensed_displacement():
    """The public entry point runs the rig with self-sensing in the loop: its controller input
    differs from the true displacement, and so does its command from a true-feedback run."""
    loaded, d, plant, profile, shaping = experiment("fig8a")
    s = loaded.spec
    sim = dataclasses.replace(s.simulation, duration_s=0.05)
    dom = (s.design.y_min_mm, s.design.y_max_mm)
    a = simulate(plant, profile, shaping, d.K, V_MAX, s.force, sim, s.sensing, s.rig, "rig", dom)
    truth, _, _ = _run("fig8a", "rig", 0.05, true_feedback=True)
    assert not np.array_equal(a.signals["y_hat"], a.signals["y"])
    assert not np.array_equal(a.signals["u_raw"], truth.signals["u_raw"])
    with pytest.raises(SpecError, match=r"simulation\.modes: 'bench' is not one of ideal, rig"):
        simulate(plant, profile, shaping, d.K, V_MAX, s.force, sim, s.sensing, s.rig, "bench", dom)


FORCE_GAIN_10HZ_MIN = 0.707
"""-3 dB at 10 Hz or above: with the k* = 0.2 N/mm controller holding the DEA the force loop passes
1-5 Hz within 7 % and 10 Hz at 0.82 (measured).  That is ten times faster than the slowest designed
behaviour (tau = 2 s, Sec. IV-E asks for a motor loop an order of magnitude faster).  On the
k* = 0.013 N/mm spring the same loop is mass-limited to about 2 Hz (docs/simulation.md)."""


def _force_gain(name, f_hz, mean_N):
    amp = 0.002
    force = ForceSpec(kind="sine", mean_N=mean_N, amplitude_N=amp, frequency_hz=f_hz, phase_deg=0.0)
    trace, _, _ = _run(name, "rig", 0.5 + 10 / f_hz, force=force, true_feedback=True)
    t = trace.time_s
    k = t > 0.5
    z = np.exp(-2j * np.pi * f_hz * t[k])
    f = trace.signals["f_dea"][k]
    return abs(np.mean((f - f.mean()) * z) / np.mean(amp * np.sin(2 * np.pi * f_hz * t[k]) * z))


def test_force_loop_follows_the_reference_up_to_10_hz():
    assert _force_gain("fig8c", 1.0, 0.03) == pytest.approx(1.0, abs=0.05)
    assert _force_gain("fig8c", 5.0, 0.03) == pytest.approx(1.0, abs=0.1)
    assert _force_gain("fig8c", 10.0, 0.03) > FORCE_GAIN_10HZ_MIN


@pytest.mark.slow
def test_interaction_error_grows_with_the_force_frequency():
    """Sec. IV-C: 'increasing the frequency of the applied force makes the interaction error larger'."""
    rms = []
    for f_hz in (0.1, 0.5, 2.0):
        force = ForceSpec(kind="sine", frequency_hz=f_hz, mean_N=0.015, amplitude_N=0.008)
        trace, profile, dom = _run("fig8c", "ideal", 1.0 + 2.0 / f_hz, force=force)
        rms.append(compute_metrics(trace, profile, dom, warmup_s=1.0).rms_e_i_mm)
    assert rms[0] < rms[1] < rms[2]


def test_velocity_estimator_option_selects_the_filter():
    """The observer (default) and the filtered derivative give different controller inputs, and the
    observer's velocity is the less noisy one, the reason it is the default (measured RMS error
    0.36 against 0.65 mm/s on this run)."""
    loaded = experiment("fig8c")[0]
    deriv = dataclasses.replace(loaded.spec.sensing, velocity_estimator="derivative")
    rms = []
    for sensing in (None, deriv):
        tr, _, _ = _run("fig8c", "rig", 0.5, sensing=sensing, true_feedback=True)
        k = tr.time_s > 0.2
        rms.append(float(np.sqrt(np.mean((tr.signals["x2_hat"][k] - tr.signals["x2"][k]) ** 2))))
    assert rms[0] < rms[1]


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_computation_delay_applies_u_that_many_control_periods_later(delay):
    # the delay line of the kernel: the u applied from control sample j on is the clamped u_raw
    # computed at control sample j - delay (ideal mode: u_raw never saturates on this spec)
    trace, _, _ = _run("fig8c", "ideal", 0.05, control_delay_samples=delay)
    ctrl = int(round(trace.rates_hz["acquisition"] / trace.rates_hz["control"]))
    u, u_raw = trace.signals["u"][::ctrl], trace.signals["u_raw"][::ctrl]
    assert np.all(trace.signals["saturated"] == 0.0)
    np.testing.assert_allclose(u[delay + 1:], u_raw[1:u.size - delay], rtol=0, atol=1e-12)
    if delay:
        assert not np.allclose(u[1:], u_raw[1:], rtol=0, atol=1e-9)
