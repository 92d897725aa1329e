"""The emulated experiment: ideal and rig modes on the reference plant (shortened runs).

Gains come from the shipped specs (specs/fig8*.yaml, fig9d.yaml) designed here, so the
tests exercise the designs users get, not hand-copied numbers.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from dea_ic_cli.compiled import jit
from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.errors import SpecError
from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.model.profiles import Profile
from dea_ic_cli.sim import kernel as kn
from dea_ic_cli.sim import stages
from dea_ic_cli.sim.metrics import MetricsAccumulator, MetricsSetup
from dea_ic_cli.sim.records import MechanicsState
from dea_ic_cli.sim.runner import _simulate, compute_metrics, run, run_in_memory, simulate
from dea_ic_cli.sim.setup import build_setup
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


@pytest.mark.parametrize("mode", ["ideal", "rig"])
def test_kernel_records_every_signal_at_every_sample(mode):
    # the kernel's record buffer is filled row by row from trace.SIGNALS: a signal it does not
    # write would keep the NaN the buffer is filled with here
    loaded, d, plant, profile, shaping = experiment("fig8a")
    s = loaded.spec
    setup = build_setup(plant, profile, shaping, d.K, s.v_max_kV, s.force,
                        dataclasses.replace(s.simulation, duration_s=0.01), s.sensing, s.rig, mode,
                        (s.design.y_min_mm, s.design.y_max_mm))
    n = setup.n_steps + 1
    out = np.full((kn.N_REC, n), np.nan)
    f = setup.force(np.arange(n) * setup.sample_period_s)
    noise = np.zeros(n)
    _, filled, done = kn.run_chunk(setup.params, setup.initial, n, f, noise, noise, noise, out)
    assert filled == n and done and kn.N_REC == len(SIGNALS)
    assert np.all(np.isfinite(out)), [name for name, row in zip(SIGNALS, out) if not np.all(np.isfinite(row))]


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


# -- streaming: chunks, decimation, sinks, full-rate metrics ---------------------------------------
class CountingSink:
    """A TraceSink that keeps only counts and the call order (the kernel-side memory test)."""

    def __init__(self):
        self.calls, self.samples, self.status = [], 0, None

    def begin(self, mode, names):
        self.calls.append("begin")
        self.names = names

    def append(self, time_s, columns):
        self.calls.append("append")
        assert set(columns) == set(self.names) and all(c.size == time_s.size for c in columns.values())
        self.samples += time_s.size

    def end(self, status, message):
        self.calls.append("end")
        self.status = status


def _setup(name, mode, duration_s, force=None, **sim_kw):
    loaded, d, plant, profile, shaping = experiment(name)
    s = loaded.spec
    sim = dataclasses.replace(s.simulation, duration_s=duration_s, **sim_kw)
    return build_setup(plant, profile, shaping, d.K, s.v_max_kV, force or s.force, sim, s.sensing, s.rig, mode,
                       (s.design.y_min_mm, s.design.y_max_mm))


def test_chunk_size_does_not_change_the_run():
    setup = _setup("fig8a", "rig", 0.3)
    ref, ref_res = run_in_memory(setup)
    for chunk in (1, 777, 6001, 10000):
        if chunk == 1:  # one sample per kernel call: check the first 20 ms only (1 s of Python loop)
            short = _setup("fig8a", "rig", 0.02)
            tr, res = run_in_memory(short, chunk_samples=1)
            n = tr.time_s.size
            for name in SIGNALS:
                np.testing.assert_array_equal(tr.signals[name], ref.signals[name][:n])
            continue
        tr, res = run_in_memory(setup, chunk_samples=chunk)
        for name in SIGNALS:
            np.testing.assert_array_equal(tr.signals[name], ref.signals[name])
        assert res.metrics == ref_res.metrics  # the metrics' sums run in sample order too


def test_a_longer_run_extends_a_shorter_one_with_the_same_seed():
    short, _ = run_in_memory(_setup("fig8a", "rig", 0.1))
    long, _ = run_in_memory(_setup("fig8a", "rig", 0.25))
    n = short.time_s.size
    for name in SIGNALS:
        np.testing.assert_array_equal(short.signals[name], long.signals[name][:n])


def test_metrics_are_full_rate_whatever_the_storage_decimation():
    full, res1 = run_in_memory(_setup("fig8d", "rig", 1.6))
    dec, res1000 = run_in_memory(_setup("fig8d", "rig", 1.6, decimate=1000))
    assert res1.metrics == res1000.metrics
    assert len(res1.metrics.settling_times_s) == 1  # the step at 1 s after the 1 s warm-up
    # the stored samples are every 1000th full-rate sample, nothing recomputed
    np.testing.assert_array_equal(dec.time_s, full.time_s[::1000])
    for name in SIGNALS:
        np.testing.assert_array_equal(dec.signals[name], full.signals[name][::1000])
    # computed from the decimated samples instead, the probe peaks of v_in are missed
    m_dec = compute_metrics(dec, experiment("fig8d")[3], dec_domain("fig8d"), 1.0, 3e-4)
    assert m_dec.peak_v_kV < res1.metrics.peak_v_kV


def dec_domain(name):
    s = experiment(name)[0].spec
    return (s.design.y_min_mm, s.design.y_max_mm)


def _whole_array_metrics(t, sig, k0, y_domain_mm, warmup_s, force_noise_N):
    """The whole-array metrics computation of the previous release (one pass over a stored trace,
    numpy cumsum for the trailing mean), kept here as the oracle of the streaming accumulator."""
    keep = t >= warmup_s
    if not np.any(keep):
        keep = np.ones_like(t, dtype=bool)
    e, y = sig["e_i_true"], sig["y"]
    out = dict(rms_e_i_mm=float(np.sqrt(np.mean(e[keep] ** 2))), peak_e_i_mm=float(np.max(np.abs(e[keep]))),
               sensing_rms_mm=float(np.sqrt(np.mean((sig["y_hat"][keep] - y[keep]) ** 2))),
               stroke_mm=float(np.ptp(y[keep])), saturation_share=float(np.mean(sig["saturated"][keep])),
               peak_v_kV=float(max(np.max(sig["v_cmd"]), np.max(sig["v_in"]))),
               in_domain=bool(np.all((y[keep] >= y_domain_mm[0]) & (y[keep] <= y_domain_mm[1]))))
    f = sig["f_ref"]
    settle, band = [], 0.02
    dt = float(t[1] - t[0])
    jumps = np.abs(np.diff(f))
    span = float(np.ptp(f))
    steps = np.nonzero(jumps > 0.05 * span)[0] + 1 if span > 0 else np.array([], int)
    steps = steps[t[steps] >= warmup_s]
    n_avg = max(1, int(round(0.05 / dt)))
    c = np.concatenate([[0.0], np.cumsum(np.abs(e))])
    idx = np.arange(t.size)
    lo = np.maximum(idx + 1 - n_avg, 0)
    e_s = (c[idx + 1] - c[lo]) / (idx + 1 - lo)
    bands = []
    for n, i0 in enumerate(steps):
        i1 = steps[n + 1] if n + 1 < steps.size else t.size
        b = max(0.05 * abs(f[i0] - f[i0 - 1]) / k0, 0.02, 2.0 * force_noise_N / k0)
        bands.append(b)
        outside = np.nonzero(e_s[i0:i1] > b)[0]
        if outside.size == 0:
            settle.append(0.0)
        elif outside[-1] == i1 - i0 - 1:
            settle.append(float("nan"))
        else:
            settle.append(float(t[i0 + outside[-1] + 1] - t[i0]))
    if bands:
        band = float(max(bands))
    out.update(settling_times_s=tuple(settle), settling_band_mm=band)
    return out


STREAM_SUM_RTOL = 1e-12
"""Sums in sample order (streaming) against numpy's pairwise sums (oracle): rounding only."""


def _assert_metrics_match(m, ref):
    for key in ("rms_e_i_mm", "sensing_rms_mm", "saturation_share"):
        assert getattr(m, key) == pytest.approx(ref[key], rel=STREAM_SUM_RTOL), key
    for key in ("peak_e_i_mm", "stroke_mm", "peak_v_kV", "in_domain", "settling_band_mm"):
        assert getattr(m, key) == ref[key], key
    np.testing.assert_array_equal(m.settling_times_s, ref["settling_times_s"])  # same cumulative sums: exact


def test_streaming_settling_matches_the_whole_array_computation_on_a_run():
    loaded, _, _, profile, _ = experiment("fig8b")
    setup = _setup("fig8b", "rig", 4.05)  # steps at 1, 2, 3, 4 s; the one at 4 s cannot settle in 50 ms
    tr, res = run_in_memory(setup, chunk_samples=3333)
    k0 = profile.k_star(np.array([profile.y0_star_mm]))[0]
    ref = _whole_array_metrics(tr.time_s, tr.signals, k0, setup.y_domain_mm, 1.0, 3e-4)
    assert len(ref["settling_times_s"]) == 4 and np.isnan(ref["settling_times_s"][-1])
    assert np.nanmax(ref["settling_times_s"]) > 0  # the transients really leave the band
    _assert_metrics_match(res.metrics, ref)


@pytest.mark.parametrize("seed", range(4))
def test_streaming_settling_matches_the_whole_array_computation_on_any_chunking(seed):
    # synthetic signals: steps of f at random samples (also at chunk edges, before the warm-up and in
    # the last samples), a decaying error after each, noise; fed in random chunks
    rng = np.random.default_rng(seed)
    n, dt = 6000, 1e-3
    t = np.arange(n) * dt
    f = np.zeros(n)
    e = 0.005 * rng.standard_normal(n)
    for i0 in sorted(rng.choice(np.arange(1, n), size=8, replace=False)):
        f[i0:] += rng.choice([-1, 1]) * rng.uniform(0.01, 0.05)
        e[i0:] += rng.uniform(0.0, 0.5) * np.exp(-(t[i0:] - t[i0]) / rng.uniform(0.01, 0.3))
    sig = dict(f_ref=f, e_i_true=e, y=2.0 + e, y_hat=2.0 + e + 1e-3 * rng.standard_normal(n),
               saturated=(rng.random(n) > 0.9).astype(float), v_cmd=rng.random(n), v_in=rng.random(n))
    k0, warmup = 0.2, 0.5
    ref = _whole_array_metrics(t, sig, k0, (1.9, 2.4), warmup, 3e-4)
    setup = MetricsSetup(warmup_s=warmup, y_domain_mm=(1.9, 2.4), k_star_N_per_mm=k0, force_noise_N=3e-4,
                         step_threshold_N=0.05 * np.ptp(f), sample_period_s=dt)
    cuts = np.sort(rng.choice(np.arange(1, n), size=30, replace=False))
    acc = MetricsAccumulator(setup)
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, n]):
        acc.update(t[a:b], {k: v[a:b] for k, v in sig.items()})
    _assert_metrics_match(acc.result(), ref)


def test_memory_of_a_run_does_not_grow_with_its_duration():
    import tracemalloc

    peaks = []
    for duration in (4.0, 16.0):  # both longer than one kernel chunk and one store block (3.3 s)
        setup = _setup("fig8a", "rig", duration)
        run(setup, CountingSink())  # compiled / warmed up
        tracemalloc.start()
        sink = CountingSink()
        run(setup, sink)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert sink.samples == setup.n_steps + 1
    # the kernel's record buffer and the store block (25 signals x 65536 samples, 13 MB each), the
    # noise and reference force of one chunk
    assert peaks[1] < 1.1 * peaks[0] + 100_000, peaks
    assert peaks[1] < 40_000_000


def test_sink_protocol_and_the_stop_sample_under_decimation():
    crush = ForceSpec(kind="steps", points=((0.0, 0.01), (0.05, 1.0)))
    setup = _setup("fig8a", "ideal", 2.0, force=crush, decimate=1000)
    sink = CountingSink()
    res = run(setup, sink)
    assert sink.calls[0] == "begin" and sink.calls[-1] == "end" and set(sink.calls[1:-1]) == {"append"}
    assert sink.status == res.status == "left_domain"
    mem, _ = run_in_memory(setup)
    assert mem.time_s[-1] == pytest.approx(res.t_end_s) and mem.time_s[-1] % 0.05 != 0.0  # the stop sample
    assert mem.signals["y"][-1] < setup.y_domain_mm[0] - setup.domain_tolerance_mm


def test_a_failing_run_ends_its_sink_with_failed():
    class Exploding(CountingSink):
        def append(self, time_s, columns):
            super().append(time_s, columns)
            raise OSError("disk full")

    sink = Exploding()
    with pytest.raises(OSError, match="disk full"):
        run(_setup("fig8a", "ideal", 4.0), sink, chunk_samples=1000)  # the first block fills at 3.3 s
    assert sink.calls == ["begin", "append", "end"] and sink.status == "failed"


@pytest.mark.parametrize("name,mode", [("fig8a", "rig"), ("fig10a", "rig"), ("fig8c", "ideal")])
def test_recorded_run_replays_through_the_controller_step_alone(name, mode):
    # what an exported controller is checked against: fed the recorded y_hat, x2_hat, f_meas at the
    # control samples, the stand-alone controller_step reproduces the recorded u sample for sample
    from dea_ic_cli.sim.stages import controller_step

    setup = _setup(name, mode, 0.2)
    tr, _ = run_in_memory(setup)
    sig = tr.signals
    p, s = setup.params.controller, setup.initial.controller
    div = setup.params.control_divider
    u, u_raw, x_s = [], [], []
    for k in range(0, tr.time_s.size, div):
        out, s = controller_step(p, s, sig["y_hat"][k], sig["x2_hat"][k], sig["f_meas"][k])
        u.append(out.u_kV2)
        u_raw.append(out.u_raw_kV2)
        x_s.append(s.x_s_mm_s)
    np.testing.assert_array_equal(u, sig["u"][::div])
    np.testing.assert_array_equal(u_raw, sig["u_raw"][::div])
    np.testing.assert_array_equal(x_s, sig["x_s"][::div])
    assert np.ptp(u) > 0.01  # the controller really acts


def test_a_run_streamed_into_traces_h5_reads_back_as_the_in_memory_run(tmp_path):
    # the path `dea-ic simulate` takes: the runner feeds the HDF5 sink chunk by chunk
    from dea_ic_cli.identity import content_sha256, spec_identity
    from dea_ic_cli.io.hdf5 import TracesWriter, read_traces
    from dea_ic_cli.sim.runner import trace_of

    loaded, d, *_ = experiment("fig8d")
    setup = _setup("fig8d", "rig", 0.4, decimate=7)
    mem, mem_res = run_in_memory(setup)
    with TracesWriter(tmp_path / "traces.h5", loaded, spec_identity(loaded), d, content_sha256(d)) as w:
        res = run(setup, w.sink, chunk_samples=1234)
        w.finish_run(trace_of(setup, res), res.metrics)
    back = read_traces(tmp_path / "traces.h5")
    stored = back.runs["rig"]
    np.testing.assert_array_equal(stored.time_s, mem.time_s)
    for name in SIGNALS:
        np.testing.assert_array_equal(stored.signals[name], mem.signals[name])
    assert back.metrics["rig"] == res.metrics == mem_res.metrics
    assert stored.status == "completed" and stored.decimate == 7 and stored.rates_hz == setup.rates_hz


@jit()  # compiling every stage twice takes ~10 s; cached (keyed on the package's kernel code) for the next run
def _stages_both_ways(p, st, n):
    """Every stage on the records as built and on their unmanaged views, from the same inputs: the
    largest difference of their outputs (0 when each view holds the same values in the same fields)."""
    q = kn.unmanaged_params(p)
    worst = 0.0
    for i in range(n):
        y = 1.0 + 2.0 * i / n
        a, _ = stages.controller_step(p.controller, st.controller, y, 0.3, 0.012)
        b, _ = stages.controller_step(q.controller, st.controller, y, 0.3, 0.012)
        worst = max(worst, abs(a.u_raw_kV2 - b.u_raw_kV2), abs(a.y_star_mm - b.y_star_mm))
        ea, ua = stages.electrical_tick(p.electrical, st.electrical, 1.2, i * 5e-5, 0.14, 25.0)
        eb, ub = stages.electrical_tick(q.electrical, st.electrical, 1.2, i * 5e-5, 0.14, 25.0)
        worst = max(worst, abs(ua - ub), abs(ea.q_uC - eb.q_uC))
        sa = stages.sensing_tick(p.sensing, st.sensing, 1.2 + 0.01 * (i % 7), 0.5 * (i % 5), 1.4, 0.015)
        sb = stages.sensing_tick(q.sensing, st.sensing, 1.2 + 0.01 * (i % 7), 0.5 * (i % 5), 1.4, 0.015)
        worst = max(worst, abs(sa.y_hat_mm - sb.y_hat_mm), abs(sa.x2_hat_mm_per_s - sb.x2_hat_mm_per_s))
        m = st.mechanics
        m0 = MechanicsState(y, m.x2_mm_per_s, m.x3, m.s_mm, m.s_dot_mm_per_s)
        ma = stages.mechanics_rk4(p.mechanics, p.plant, m0, 1.4, 0.015, 0.015, p.rig)
        mb = stages.mechanics_rk4(q.mechanics, q.plant, m0, 1.4, 0.015, 0.015, q.rig)
        worst = max(worst, abs(ma.y_mm - mb.y_mm), abs(ma.x2_mm_per_s - mb.x2_mm_per_s))
    same_scalars = (q.n_steps == p.n_steps and q.control_divider == p.control_divider
                    and q.force_divider == p.force_divider and q.y_stop_max_mm == p.y_stop_max_mm
                    and q.controller.delay_samples == p.controller.delay_samples
                    and q.electrical.substeps == p.electrical.substeps and q.sensing.model.dy_mm == p.sensing.model.dy_mm)
    return worst if same_scalars else math.inf


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig8a", "fig10a"])
def test_the_kernel_reads_the_same_parameters_through_unmanaged_views(name):
    """run_chunk reads the records through kn.unmanaged_params (arrays without reference
    counting, for speed): every stage gives the same outputs, to the bit, as on the records as built
    (fig10a: the msd profile's arrays)."""
    setup = _setup(name, "rig", 0.01)
    assert _stages_both_ways(setup.params, setup.initial, 200) == 0.0
