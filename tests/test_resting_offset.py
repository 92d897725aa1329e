"""The emulation's resting offset (``Metrics.static_e_i_mm``, sim/metrics.py) and the Monte-Carlo
summary's verdict built on it (studies/summary.py).

Oracles: a synthetic run whose interaction error is a known line in the force plus decaying
transients after each step and white noise (the offset is the line at the ends of the force range);
a constant force (the offset is |mean|); the emulation against the certificate's predicted static
error is in tests/test_operating_point.py, the files written before the field in
tests/test_io_hdf5.py.  The summary's table on hand-counted columns.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dea_ic_cli.sim.metrics import REST_DELAY_S, STEP_DETECT_FRACTION, MetricsAccumulator, MetricsSetup
from dea_ic_cli.studies.summary import build_table, summarise, summary_markdown

RATE_HZ = 2000.0
WARMUP_S = 1.0
NOISE_MM = 0.01
"""White noise on e_i_true (the rig's load-cell and sensing noise is 10-20 um RMS)."""

LINE_TOL_MM = 2e-3
"""The fitted line's end values against the true line: about 6000 samples at rest with 10 um of
white noise give a standard error of about 0.3 um at the ends of the force range; 2 um is six of them."""

TRANSIENT_MM, TRANSIENT_TAU_S = 0.3, 0.03
"""After each step e_i_true jumps by 0.3 mm and decays with 30 ms: at REST_DELAY_S it is 0.3 exp(-10),
0.01 um, while over the whole hold its area would bias a plain mean by several um."""


def _run(t, f, e, chunk=None):
    setup = MetricsSetup(warmup_s=WARMUP_S, y_domain_mm=(0.0, 10.0), k_star_N_per_mm=0.013, force_noise_N=0.0,
                         step_threshold_N=STEP_DETECT_FRACTION * float(np.ptp(f)), sample_period_s=1.0 / RATE_HZ)
    acc = MetricsAccumulator(setup)
    cols = dict(f_ref=f, e_i_true=e, y=np.full(t.size, 2.0), y_hat=np.full(t.size, 2.0), saturated=np.zeros(t.size),
                v_cmd=np.ones(t.size), v_in=np.ones(t.size))
    step = chunk or t.size
    for a in range(0, t.size, step):
        acc.update(t[a:a + step], {k: v[a:a + step] for k, v in cols.items()})
    return acc.result()


def _steps(rng, a_mm=0.03, b_mm_per_N=4.0):
    """Force steps (the first before the warm-up, one at it) and e_i_true = a + b f + transients + noise."""
    t = np.arange(0.0, 7.0, 1.0 / RATE_HZ)
    times, levels = [0.0, 1.0, 2.5, 4.0, 5.5], [0.010, 0.020, 0.005, 0.015, 0.008]
    idx = np.searchsorted(times, t, side="right") - 1
    f = np.array(levels)[idx]
    since = t - np.array(times)[idx]
    e = a_mm + b_mm_per_N * f + NOISE_MM * rng.standard_normal(t.size)
    e += np.where(idx > 0, TRANSIENT_MM * np.exp(-since / TRANSIENT_TAU_S), 0.0)
    return t, f, e, (a_mm + b_mm_per_N * 0.005, a_mm + b_mm_per_N * 0.020)


def test_the_resting_offset_is_the_error_line_at_the_ends_of_the_force_range(rng):
    t, f, e, (e_lo, e_hi) = _steps(rng)
    m = _run(t, f, e)
    assert m.static_e_i_mm == pytest.approx(max(abs(e_lo), abs(e_hi)), abs=LINE_TOL_MM)  # 0.11 mm at 20 mN
    # the transients are left out: the plain mean over the same samples is pulled by them
    rest = t >= WARMUP_S
    assert abs(e[rest].mean() - (0.03 + 4.0 * f[rest].mean())) > 2 * LINE_TOL_MM
    # a line falling through zero: the larger end in magnitude, whatever its sign
    t, f, e, (e_lo, e_hi) = _steps(rng, a_mm=0.05, b_mm_per_N=-8.0)
    assert e_lo > 0 > e_hi
    assert _run(t, f, e).static_e_i_mm == pytest.approx(max(abs(e_lo), abs(e_hi)), abs=LINE_TOL_MM)


def test_the_resting_offset_does_not_depend_on_the_chunks(rng):
    t, f, e, _ = _steps(rng)
    whole = _run(t, f, e).static_e_i_mm
    assert _run(t, f, e, chunk=777).static_e_i_mm == whole  # sums in sample order: exactly equal
    assert _run(t, f, e, chunk=1).static_e_i_mm == whole


def test_at_one_force_the_resting_offset_is_the_mean_and_without_rest_it_is_nan(rng):
    t = np.arange(0.0, 3.0, 1.0 / RATE_HZ)
    e = -0.04 + NOISE_MM * rng.standard_normal(t.size)
    m = _run(t, np.full(t.size, 0.015), e)
    assert m.static_e_i_mm == pytest.approx(abs(e[t >= WARMUP_S].mean()), rel=1e-12)
    # a step every REST_DELAY_S / 2: no sample is ever at rest
    f = 0.01 + 0.01 * (np.floor(t / (REST_DELAY_S / 2)) % 2)
    assert math.isnan(_run(t, f, e).static_e_i_mm)


# ---------------------------------------------------------------------------------------------
# The Monte-Carlo summary's verdict
# ---------------------------------------------------------------------------------------------
# (certificate passed, outcome, resting offset mm): hand-counted below
_RUNS = [(True, "completed", 0.010), (True, "completed", 0.030), (True, "left_domain", math.nan),
         (False, "completed", 0.015), (False, "completed", 0.100), (False, "completed", math.nan),
         (None, "completed", 0.010), (False, "completed", 0.020)]


def _cols():
    frags = [dict(key=f"k{i}", inputs={}, extra=dict(draw=i), runs=[dict(mode="rig", outcome=o, static_e_i_mm=s)],
                  certificate={} if c is None else dict(passed=c, binding="")) for i, (c, o, s) in enumerate(_RUNS)]
    return build_table(frags, [], "montecarlo")


def test_the_summary_judges_the_emulation_as_the_certificate_does():
    cols = _cols()
    assert cols["static_e_i_mm"][0] == 0.010 and math.isnan(cols["static_e_i_mm"][2])
    m = summarise(cols, [], "montecarlo", {"static_error_max_mm": 0.02})["modes"]["rig"]
    # the completed-or-not table stands: passes 2 completed / 1 failed, fails 4 / 0, 1 not evaluated
    assert m["certificate_vs_emulation"] == dict(certificate_passes_run_completes=2, certificate_passes_run_fails=1,
                                                 certificate_fails_run_completes=4, certificate_fails_run_fails=0,
                                                 certificate_not_evaluated=1)
    assert m["certificate_agreement_share"] == pytest.approx(2 / 7)
    # resting within 20 um (inclusive): runs 0, 3, 7 (and 6, without a certificate)
    assert m["certificate_vs_resting"] == dict(certificate_passes_run_rests=1, certificate_passes_run_does_not=2,
                                               certificate_fails_run_rests=2, certificate_fails_run_does_not=2,
                                               certificate_not_evaluated=1)
    assert m["certificate_resting_agreement_share"] == pytest.approx(3 / 7)
    assert m["completed_without_resting_offset"] == 1 and m["static_error_max_mm"] == 0.02
    assert m["completed_static_e_i_mm"]["certificate_passes"] == dict(n=2, median=pytest.approx(0.02), max=0.03)
    assert m["completed_static_e_i_mm"]["certificate_fails"]["n"] == 3
    md = summary_markdown({"study": {}, "modes": {"rig": m}}, "montecarlo")
    assert "| passes | 1 | 2 |" in md and "| fails | 2 | 2 |" in md and "agree on 42.9% of the runs judged this way" in md
    # the study's own limit counts: at 50 um run 1 rests too; without one, the certificate's default (20 um)
    wide = summarise(cols, [], "montecarlo", {"static_error_max_mm": 0.05})["modes"]["rig"]["certificate_vs_resting"]
    assert wide["certificate_passes_run_rests"] == 2
    assert summarise(cols, [], "montecarlo", {})["modes"]["rig"]["certificate_vs_resting"] == m["certificate_vs_resting"]
