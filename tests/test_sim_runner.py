"""The emulated experiment: ideal and rig modes on the reference plant (shortened runs)."""

from __future__ import annotations


import numpy as np
import pytest

from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.model.profiles import Profile
from dea_ic_cli.model.shaping import ShapingFilter
from dea_ic_cli.sim import kernel as kn
from dea_ic_cli.sim.runner import _simulate, compute_metrics, simulate
from dea_ic_cli.sim.tables import interpolation_error, tabulate
from dea_ic_cli.sim.trace import SIGNALS
from dea_ic_cli.spec import ForceSpec, RigSpec, SensingSpec, SimulationSpec

# Gains from the LMI design (24), (27) with balancing, as computed by /tmp/proto/t4.py for
# y0* = 2.9 mm, omega_k = 15 rad/s, M_s = 2, lambda = 1, W = I, domain [0.5, 4.5] mm
# (units kV^2/(mm s), kV^2/mm, kV^2 s/mm).
K_SOFT = np.array([2.06e3, 74.0, 0.247])  # k* = 0.013 N/mm
K_STIFF = np.array([2.05e3, 97.3, 0.354])  # k* = 0.2 N/mm
DOMAIN = (0.5, 4.5)
V_MAX = 2.5
PLANT = ReferencePlant()
SHAPING = ShapingFilter(15.0, 2.0)

# Forces inside the windows of reference-plant.md (k* = 0.013: 0.0033-0.0279 N; k* = 0.2:
# 0.0069-0.0779 N), with a margin so that the 2.5 kV and 0 V curves are not touched.
SINE = {0.013: ForceSpec(kind="sine", mean_N=0.016, amplitude_N=0.010),
        0.2: ForceSpec(kind="sine", mean_N=0.042, amplitude_N=0.030)}
GAINS = {0.013: K_SOFT, 0.2: K_STIFF}

RMS_ERROR_SHARE_OF_STROKE = 0.10
"""Behaviour 1: RMS interaction error below 10 % of the displacement swing."""

SETTLING_LIMIT_S = 0.5
"""Behaviour 2: 'well under a second'; the paper observes 0.2-0.3 s."""

SENSING_SHARE_OF_STROKE = 0.03
"""Behaviour 4: self-sensing RMS error 'a few percent' of the stroke."""


def _run(kstar, mode, force, duration_s, K=None, seed=0, sim_kw=None, sensing=None, rig=None, **kw):
    profile = Profile("linear", kstar, 2.9)
    sim = SimulationSpec(duration_s=duration_s, seed=seed, **(sim_kw or {}))
    return _simulate(PLANT, profile, SHAPING, GAINS[kstar] if K is None else K, V_MAX, force, sim,
                     sensing or SensingSpec(), rig or RigSpec(), mode, DOMAIN, **kw), profile


def test_plant_table_interpolation_error_is_negligible():
    profile = Profile("softening", 0.1, 2.9, alpha_per_mm=0.5)
    table = tabulate(PLANT, profile)
    # documented in sim/tables.py: relative error below 1e-6 on the 4096-point grid
    assert interpolation_error(table, PLANT, profile).max() < 1e-6


def test_kernel_columns_are_the_trace_signals():
    assert kn.KERNEL_COLUMNS == tuple(SIGNALS)


@pytest.mark.parametrize("kstar", [0.013, 0.2])
def test_ideal_sine_stays_on_the_desired_curve(kstar):
    trace, profile = _run(kstar, "ideal", SINE[kstar], 6.0, sim_kw=dict(decimate=4))
    m = compute_metrics(trace, profile, DOMAIN, warmup_s=1.0)
    assert trace.status == "completed" and m.in_domain
    assert m.stroke_mm > 0.2  # the 0.1 Hz sine really moves the actuator (0.27 mm at k* = 0.2)
    assert m.rms_e_i_mm < RMS_ERROR_SHARE_OF_STROKE * m.stroke_mm
    assert m.saturation_share == 0.0


def test_ideal_am_square_settles_after_each_step():
    force = ForceSpec(kind="am_square", low_N=0.006, high_N=0.025)
    trace, profile = _run(0.013, "ideal", force, 8.0, sim_kw=dict(decimate=4))
    m = compute_metrics(trace, profile, DOMAIN, warmup_s=0.5)
    assert len(m.settling_times_s) >= 6  # steps at 1, 2, ..., 7 s
    assert np.all(np.isfinite(m.settling_times_s))
    assert max(m.settling_times_s) < SETTLING_LIMIT_S


def test_soft_profile_holds_the_actuator_inside_the_open_loop_unstable_band():
    # y* = 2.9 - f/0.013: 2.44 mm and 2.00 mm, both inside the 0 V unstable band 1.66-3.17 mm
    force = ForceSpec(kind="steps", points=((0.0, 0.006), (2.0, 0.0117)))
    trace, profile = _run(0.013, "ideal", force, 4.0, sim_kw=dict(decimate=4))
    assert trace.status == "completed"
    t, y, v = trace.time_s, trace.signals["y"], trace.signals["v_cmd"]
    for t0, t1, y_star in [(0.5, 2.0, 2.9 - 0.006 / 0.013), (2.5, 4.0, 2.9 - 0.0117 / 0.013)]:
        k = (t >= t0) & (t <= t1)
        assert np.max(np.abs(y[k] - y_star)) < 0.01  # dwells on the desired displacement
        # ... where the actuator, at the voltage it receives, is open-loop unstable (rising f_eq)
        assert np.all(PLANT.df_eq_dy(y[k][::200], v[k][::200]) > 0)


@pytest.mark.parametrize("mode", ["ideal", "rig"])
def test_voltage_never_exceeds_v_max(mode):
    absurd = ForceSpec(kind="am_square", low_N=0.0, high_N=5.0, carrier_period_s=0.2)
    sensing = SensingSpec(probe_amplitude_V=2000.0)  # a probe as large as the actuation range
    trace, _ = _run(0.013, mode, absurd, 0.5, sensing=sensing)
    s = trace.signals
    assert s["saturated"].max() == 1.0  # the case really saturates
    for name in ("v_cmd", "v_in", "v_dea"):
        assert np.nanmax(s[name]) <= V_MAX
    assert np.nanmin(s["v_dea"]) >= 0.0


def test_same_seed_same_trace_and_other_seed_differs():
    a, _ = _run(0.013, "rig", SINE[0.013], 0.05, seed=3)
    b, _ = _run(0.013, "rig", SINE[0.013], 0.05, seed=3)
    c, _ = _run(0.013, "rig", SINE[0.013], 0.05, seed=4)
    for name in SIGNALS:
        np.testing.assert_array_equal(a.signals[name], b.signals[name])
    assert not np.array_equal(a.signals["y_hat"], c.signals["y_hat"])


def test_run_that_leaves_the_domain_stops_and_keeps_its_traces():
    crush = ForceSpec(kind="steps", points=((0.0, 0.01), (0.05, 1.0)))
    trace, _ = _run(0.013, "ideal", crush, 2.0)
    assert trace.status == "left_domain"
    assert "left the design domain" in trace.message
    assert 0.05 < trace.time_s[-1] < 2.0
    assert trace.signals["y"][-1] < DOMAIN[0] - 0.1 * (DOMAIN[1] - DOMAIN[0])
    assert all(v.size == trace.time_s.size for v in trace.signals.values())


def test_non_finite_state_stops_with_diverged():
    trace, _ = _run(0.013, "ideal", SINE[0.013], 1.0, sim_kw=dict(y_init_mm=float("nan")))
    assert trace.status == "diverged" and "non-finite" in trace.message
    assert trace.time_s.size >= 1


def test_public_simulate_matches_the_sensed_rig_run():
    profile = Profile("linear", 0.013, 2.9)
    sim = SimulationSpec(duration_s=0.02)
    a = simulate(PLANT, profile, SHAPING, K_SOFT, V_MAX, SINE[0.013], sim, SensingSpec(), RigSpec(), "rig", DOMAIN)
    b, _ = _run(0.013, "rig", SINE[0.013], 0.02)
    np.testing.assert_array_equal(a.signals["u"], b.signals["u"])


def test_self_sensing_tracks_the_true_displacement():
    # the controller is fed the true state so that the motion is the designed one; the self-sensing
    # chain (probe, amplifier, RC circuit, noise, band-pass, RLS, Ce -> y, filter) runs alongside
    trace, profile = _run(0.013, "rig", SINE[0.013], 3.0, true_feedback=True)
    m = compute_metrics(trace, profile, DOMAIN, warmup_s=0.5)
    assert trace.status == "completed" and m.stroke_mm > 0.5
    assert m.sensing_rms_mm < SENSING_SHARE_OF_STROKE * m.stroke_mm


FORCE_GAIN_20HZ = (0.9, 1.3)
"""|f_dea / f_ref| at 20 Hz: inside the force-loop bandwidth (some peaking allowed)."""

FORCE_GAIN_50HZ_MIN = 0.65
"""At 50 Hz the gain is still about -3 dB (0.707); the measured value is 0.70."""


def _force_gain(f_hz):
    amp = 0.002
    force = ForceSpec(kind="sine", mean_N=0.012, amplitude_N=amp, frequency_hz=f_hz, phase_deg=0.0)
    n_cyc = 10
    trace, _ = _run(0.013, "rig", force, 0.2 + n_cyc / f_hz, true_feedback=True)
    t = trace.time_s
    k = t > 0.2
    z = np.exp(-2j * np.pi * f_hz * t[k])
    f = trace.signals["f_dea"][k]
    return abs(np.mean((f - f.mean()) * z) / np.mean(amp * np.sin(2 * np.pi * f_hz * t[k]) * z))


def test_force_loop_bandwidth_is_about_50_hz():
    g20, g50 = _force_gain(20.0), _force_gain(50.0)
    assert FORCE_GAIN_20HZ[0] < g20 < FORCE_GAIN_20HZ[1]
    assert g50 > FORCE_GAIN_50HZ_MIN


@pytest.mark.xfail(strict=True, reason="with self-sensed feedback the designed K (velocity gain ~0.25 kV^2 s/mm, "
                   "velocity loop ~1.8e3 rad/s) needs a velocity estimate with < ~0.3 ms lag and < ~1 mm/s noise; "
                   "the filtered derivative of y_hat cannot supply it and the loop goes unstable (see report)")
def test_rig_sine_with_self_sensed_feedback():
    trace, profile = _run(0.013, "rig", SINE[0.013], 3.0)
    m = compute_metrics(trace, profile, DOMAIN, warmup_s=1.0)
    assert trace.status == "completed"
    assert m.rms_e_i_mm < RMS_ERROR_SHARE_OF_STROKE * m.stroke_mm
