"""Figures of merit of a run, accumulated chunk by chunk on the full-rate samples.

:class:`MetricsAccumulator` is fed the samples of a run in order, in chunks of any size, and keeps
only running sums, extrema and the state of the settling detector (the last ``SETTLING_SMOOTH_S``
of the cumulative |e_i_true|), so its memory does not grow with the run.  The runner feeds it every
acquisition sample before decimation, so the metrics do not depend on ``simulation.decimate``.
:func:`dea_ic_cli.sim.runner.compute_metrics` feeds it a stored trace instead (at that trace's rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..compiled import jit
from .trace import Metrics

STEP_DETECT_FRACTION = 0.05
"""A force step is a jump of f_ref between two consecutive samples larger than this fraction of the
reference's range (max - min); a 0.1 Hz sine never jumps that much in one sample."""

SETTLING_BAND_FRACTION = 0.05
"""Settling band: this fraction of the step's desired displacement change |delta f| / k*(y0*) ..."""

SETTLING_BAND_FLOOR_MM = 0.02
"""... but at least this (mm), so that small steps can settle at all: about the self-sensing error
the rig leaves in y (6-20 um RMS on the shipped specs) ..."""

SETTLING_NOISE_FACTOR = 2.0
"""... and at least this many times the displacement that the force-measurement noise alone
commands through the desired spring, sigma_f / k*(y0*) (rig mode: 0.3 mN / 0.013 N/mm = 23 um),
because the controller follows the measured force by design."""

SETTLING_SMOOTH_S = 0.05
"""|e_i_true| is averaged over this trailing window (s) before the band test: settling concerns the
envelope of the transient, while the rig's e_i carries force-loop and load-cell noise (10-20 um RMS,
a few Hz to 100 Hz).  50 ms is a quarter of the 0.2-0.3 s settling the paper reports."""

REST_DELAY_S = 0.3
"""A sample counts as *at rest* (for ``Metrics.static_e_i_mm``) from this long after the last step of
f_ref on: the paper reports settling in 0.2-0.3 s.  On fig9d-robust's AM force (1 s holds), with the
observer on the soft corner of its box, the resting line moves by under 1 um between 0.3 s and
0.5 s; a step's transient left in would bias it by its area over the hold (tens of um)."""

METRIC_SIGNALS = ("f_ref", "e_i_true", "y", "y_hat", "saturated", "v_cmd", "v_in")
"""The signals :meth:`MetricsAccumulator.update` reads."""


@dataclass(frozen=True)
class MetricsSetup:
    """What the metrics of a run depend on besides its samples.

    Attributes
    ----------
    warmup_s : float
        Samples before this time are ignored (except for the peak voltage and the trailing mean).
    y_domain_mm : (y_min, y_max)
        Design domain, for ``in_domain``.
    k_star_N_per_mm : float
        k*(y0*): turns force steps into desired displacement changes.
    force_noise_N : float
        RMS noise of the force the controller measures (0 in ideal mode); a floor of the band.
    step_threshold_N : float
        A jump of f_ref between consecutive samples larger than this is a step
        (``STEP_DETECT_FRACTION`` times the range of f_ref over the run).
    sample_period_s : float
        Spacing of the samples fed (sets the length of the trailing mean).
    """

    warmup_s: float
    y_domain_mm: tuple[float, float]
    k_star_N_per_mm: float
    force_noise_N: float
    step_threshold_N: float
    sample_period_s: float


# rows of the running statistics: all samples, samples at or after the warm-up
_ALL, _KEPT = 0, 1
# columns: count, sum e^2, peak |e|, sum (y_hat - y)^2, min y, max y, saturated count, in domain (1/0)
_N, _SUM_E2, _PEAK_E, _SUM_S2, _Y_MIN, _Y_MAX, _N_SAT, _IN_DOM = range(8)


def _new_stats() -> np.ndarray:
    acc = np.zeros((2, 8))
    acc[:, _PEAK_E] = -math.inf
    acc[:, _Y_MIN] = math.inf
    acc[:, _Y_MAX] = -math.inf
    acc[:, _IN_DOM] = 1.0
    return acc


@jit()
def _stats_pass(t, e, y, y_hat, sat, v_cmd, v_in, warmup_s, y_lo, y_hi, acc, peak_v):
    """Add samples to the running statistics ``acc`` (2, 8) and ``peak_v`` (1,), in place, one pass.

    Sums run in sample order; extrema propagate NaN (a diverged run's NaN shows in its metrics)."""
    for i in range(t.shape[0]):
        ei = e[i]
        ae = abs(ei)
        yi = y[i]
        ds = y_hat[i] - yi
        for r in (0, 1):
            if r == 1 and not t[i] >= warmup_s:
                continue
            acc[r, 0] += 1.0
            acc[r, 1] += ei * ei
            if ae > acc[r, 2] or ae != ae:
                if acc[r, 2] == acc[r, 2]:
                    acc[r, 2] = ae
            acc[r, 3] += ds * ds
            if yi < acc[r, 4] or yi != yi:
                if acc[r, 4] == acc[r, 4]:
                    acc[r, 4] = yi
            if yi > acc[r, 5] or yi != yi:
                if acc[r, 5] == acc[r, 5]:
                    acc[r, 5] = yi
            acc[r, 6] += sat[i]
            if not (yi >= y_lo and yi <= y_hi):
                acc[r, 7] = 0.0
        for v in (v_cmd[i], v_in[i]):
            if v > peak_v[0] or v != v:
                if peak_v[0] == peak_v[0]:
                    peak_v[0] = v


# the resting line's running sums, over the samples at rest (x = f_ref - x0, x0 the first one's f_ref)
_R_N, _R_X, _R_XX, _R_E, _R_XE, _R_XMIN, _R_XMAX, _R_X0 = range(8)


def _new_rest() -> np.ndarray:
    acc = np.zeros((2, 8))  # rows _ALL, _KEPT as for the running statistics
    acc[:, _R_XMIN], acc[:, _R_XMAX], acc[:, _R_X0] = math.inf, -math.inf, math.nan
    return acc


@jit()
def _rest_pass(t, e, f, is_step, warmup_s, rest_delay_s, acc, t_step):
    """Add the samples at rest to the resting line's sums ``acc`` (2, 8), in place, in sample order.

    ``is_step`` (n,) marks the samples at which f_ref steps; ``t_step`` (1,) carries the time of the
    last step seen (-inf: none yet) across calls.  A sample is at rest ``rest_delay_s`` or more
    after the last step at or before it; row 1 takes those at or after the warm-up, row 0 all of
    them (for a run that ends before the warm-up)."""
    for i in range(t.shape[0]):
        if is_step[i]:
            t_step[0] = t[i]
        if not t[i] - t_step[0] >= rest_delay_s:
            continue
        for r in (0, 1):
            if r == 1 and not t[i] >= warmup_s:
                continue
            if acc[r, _R_X0] != acc[r, _R_X0]:  # the first sample at rest: the origin of x (keeps the sums well conditioned)
                acc[r, _R_X0] = f[i]
            x = f[i] - acc[r, _R_X0]
            acc[r, _R_N] += 1.0
            acc[r, _R_X] += x
            acc[r, _R_XX] += x * x
            acc[r, _R_E] += e[i]
            acc[r, _R_XE] += x * e[i]
            if x < acc[r, _R_XMIN]:
                acc[r, _R_XMIN] = x
            if x > acc[r, _R_XMAX]:
                acc[r, _R_XMAX] = x


def resting_offset(acc: np.ndarray) -> float:
    """Largest |e| of the least-squares line e = a + b x over the samples at rest (one row of the
    sums), at the ends of their range of x (nan without a sample at rest); see :class:`MetricsAccumulator`."""
    n = acc[_R_N]
    if n == 0:
        return math.nan
    x_mean, e_mean = acc[_R_X] / n, acc[_R_E] / n
    sxx = acc[_R_XX] - n * x_mean * x_mean  # centred sums
    sxe = acc[_R_XE] - n * x_mean * e_mean
    b = sxe / sxx if acc[_R_XMAX] > acc[_R_XMIN] and sxx > 0 else 0.0  # one force: the mean
    return float(max(abs(e_mean + b * (acc[_R_XMIN] - x_mean)), abs(e_mean + b * (acc[_R_XMAX] - x_mean))))


@jit()
def _trailing_mean_pass(e, ring, n_seen, n_avg, out):
    """Trailing mean of |e| over n_avg samples (fewer at the start of the run), in place into ``out``.

    ``ring`` (n_avg + 1,) holds the cumulative sums c[j] = |e_0| + ... + |e_j-1| at j % (n_avg + 1)
    for the last n_avg + 1 indices j <= n_seen (c[0] = 0); the mean over samples lo .. i is
    (c[i + 1] - c[lo]) / (i + 1 - lo), lo = max(i + 1 - n_avg, 0).  Returns the new n_seen."""
    m = n_avg + 1
    c = ring[n_seen % m]
    for i in range(e.shape[0]):
        g = n_seen + i  # global sample index
        c = c + abs(e[i])
        ring[(g + 1) % m] = c
        lo = g + 1 - n_avg
        if lo < 0:
            lo = 0
        out[i] = (c - ring[lo % m]) / (g + 1 - lo)
    return n_seen + e.shape[0]


class MetricsAccumulator:
    """Streaming :class:`~dea_ic_cli.sim.trace.Metrics` of one run.

    Parameters
    ----------
    setup : MetricsSetup

    Notes
    -----
    After ``warmup_s`` (all samples if none is later): RMS and peak of e_i_true, RMS of y_hat - y,
    stroke (peak-to-peak y), share of samples with u clamped, whether y stayed in the design domain;
    over the whole run: the peak of v_cmd and v_in.  Settling after each step of f_ref at or after
    the warm-up: the time from the step until the trailing mean of |e_i_true| over
    ``SETTLING_SMOOTH_S`` (the window shortened at the start of the run) enters the band
    max(SETTLING_BAND_FRACTION |delta f| / k*, SETTLING_BAND_FLOOR_MM, SETTLING_NOISE_FACTOR
    sigma_f / k*) and stays in it until the next step; nan if it is still outside at the step's
    last sample, 0 if never outside.  The trailing mean is the difference of a running cumulative
    sum (carried over chunks, summed in sample order) over the window, divided by its length.

    Resting offset ``static_e_i_mm``: the samples *at rest* are those at or after the warm-up (all
    samples if none is later, as above) and at least ``REST_DELAY_S`` after the last step of f_ref
    (every such sample for a force without steps); over
    them, the least-squares line e_i_true = a + b f_ref, and the largest |a + b f| at the two ends of
    their range of f_ref (for one force level: |mean e_i_true|).  This is the emulated counterpart of
    the certificate's static error (``design.operating.static_error``: |e_i| at the true
    equilibrium, worst over the force range): the mean removes the noise, the line keeps the
    error's drift with the force (calibration bias grows with y), and leaving out the transients
    after a step keeps their area out.  A moving force adds its tracking lag (on fig8a's 0.1 Hz
    sine about 10 um over a rising half period, cancelling over whole periods).
    All sums run in sample order, so the result does not depend on how the samples are chunked.
    """

    def __init__(self, setup: MetricsSetup):
        self.setup = setup
        self._n_avg = max(1, int(round(SETTLING_SMOOTH_S / setup.sample_period_s)))
        self._acc = _new_stats()
        self._peak_v = np.full(1, -math.inf)
        self._n = 0  # samples seen
        self._f_last = math.nan
        self._ring = np.zeros(self._n_avg + 1)  # cumulative sums of |e_i_true|, see _trailing_mean_pass
        self._settle: list[float] = []
        self._bands: list[float] = []
        self._step: tuple[int, float, float] | None = None  # open step: (index, time, band)
        self._last_out = -1  # last index with the trailing mean outside the band since the open step
        self._t_after_out: float | None = None  # time of the sample after _last_out (None: not seen yet)
        self._rest = _new_rest()
        self._t_step = np.full(1, -math.inf)  # time of the last step of f_ref seen (any time, warm-up included)

    def update(self, time_s: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        """Add the next samples (in order) of the signals :data:`METRIC_SIGNALS`."""
        t = np.asarray(time_s, dtype=float)
        m = t.size
        if m == 0:
            return
        s = self.setup
        e = np.ascontiguousarray(columns["e_i_true"], dtype=float)
        f = np.ascontiguousarray(columns["f_ref"], dtype=float)
        _stats_pass(t, e, np.ascontiguousarray(columns["y"], dtype=float),
                    np.ascontiguousarray(columns["y_hat"], dtype=float),
                    np.ascontiguousarray(columns["saturated"], dtype=float),
                    np.ascontiguousarray(columns["v_cmd"], dtype=float),
                    np.ascontiguousarray(columns["v_in"], dtype=float),
                    float(s.warmup_s), float(s.y_domain_mm[0]), float(s.y_domain_mm[1]), self._acc, self._peak_v)
        keep = t >= s.warmup_s
        # -- settling: trailing mean of |e| over n_avg samples from a cumulative sum in sample order
        n0 = self._n
        e_s = np.empty(m)
        _trailing_mean_pass(e, self._ring, n0, self._n_avg, e_s)
        # -- steps: jumps between consecutive samples (across chunks), at or after the warm-up
        if self._t_after_out is None and self._last_out == n0 - 1 and self._step is not None:
            self._t_after_out = float(t[0])
        f_prev = np.concatenate([[self._f_last], f[:-1]])
        jump = np.abs(f - f_prev)
        is_step = jump > s.step_threshold_N
        if n0 == 0:
            is_step[0] = False  # the first sample has no predecessor
        starts = np.nonzero(is_step & keep)[0]
        # -- resting line: samples after the warm-up and REST_DELAY_S after the last step (any step)
        _rest_pass(t, e, f, is_step, float(s.warmup_s), REST_DELAY_S, self._rest, self._t_step)
        bounds = list(starts) + [m]
        self._scan(e_s, t, 0, bounds[0], n0)
        for j, i0 in enumerate(starts):
            self._close(n0 + i0)
            b = max(SETTLING_BAND_FRACTION * abs(f[i0] - f_prev[i0]) / s.k_star_N_per_mm, SETTLING_BAND_FLOOR_MM,
                    SETTLING_NOISE_FACTOR * s.force_noise_N / s.k_star_N_per_mm)
            self._bands.append(b)
            self._step = (n0 + int(i0), float(t[i0]), b)
            self._last_out = -1
            self._t_after_out = None
            self._scan(e_s, t, i0, bounds[j + 1], n0)
        self._f_last = float(f[-1])
        self._n = n0 + m

    def _scan(self, e_s, t, a, b, n0):
        """Samples a .. b-1 of the chunk belong to the open step (if any): track the last outside."""
        if self._step is None or b <= a:
            return
        out = np.nonzero(e_s[a:b] > self._step[2])[0]
        if out.size:
            last = a + int(out[-1])
            self._last_out = n0 + last
            self._t_after_out = float(t[last + 1]) if last + 1 < t.size else None

    def _settling_time(self, i1: int) -> float:
        """Settling time of the open step, if it ends before sample i1."""
        assert self._step is not None
        t0 = self._step[1]
        if self._last_out < 0:
            return 0.0
        if self._last_out == i1 - 1:
            return float("nan")
        assert self._t_after_out is not None  # the sample after the last one outside has been seen
        return self._t_after_out - t0

    def _close(self, i1):
        """Close the open step (if any) before sample i1."""
        if self._step is not None:
            self._settle.append(self._settling_time(i1))
            self._step = None

    def result(self) -> Metrics:
        """The metrics of the samples fed so far (more samples may follow)."""
        s = self.setup
        times = list(self._settle)
        if self._step is not None:
            times.append(self._settling_time(self._n))
        st = self._acc[_KEPT] if self._acc[_KEPT, _N] > 0 else self._acc[_ALL]
        n = st[_N]
        if n == 0:
            raise ValueError("no samples: the metrics of an empty run are undefined")
        settle: tuple[float, ...] = tuple(times)
        band = float(max(self._bands)) if self._bands else SETTLING_BAND_FLOOR_MM
        if self._n <= 2:
            settle, band = (), SETTLING_BAND_FLOOR_MM
        return Metrics(rms_e_i_mm=math.sqrt(st[_SUM_E2] / n), peak_e_i_mm=float(st[_PEAK_E]),
                       settling_times_s=settle, settling_band_mm=band, sensing_rms_mm=math.sqrt(st[_SUM_S2] / n),
                       stroke_mm=float(st[_Y_MAX] - st[_Y_MIN]), saturation_share=float(st[_N_SAT] / n),
                       peak_v_kV=float(self._peak_v[0]), in_domain=bool(st[_IN_DOM] > 0.5), warmup_s=float(s.warmup_s),
                       static_e_i_mm=resting_offset(self._rest[_KEPT] if self._acc[_KEPT, _N] > 0 else self._rest[_ALL]))
