"""The emulated experiment behind ``dea-ic simulate``: ideal and rig modes, streamed in chunks.

``ideal`` is the paper's simulation: the nonlinear plant (3)-(7) with its viscoelastic state, the
reference force applied exactly to the DEA, and the controller (11), (12), (18) at the control
rate with zero-order hold, fed with the true y and dy/dt.

``rig`` emulates the experiment of Sec. IV-A: the controller sees only the self-sensed displacement
(Sec. III-F) and the load-cell force; the force on the DEA is the load-cell spring force produced
by Linear Actuator 2 under a 2 kHz PID force loop.  The schedule is in :mod:`.kernel`, the stages
in :mod:`.stages`, their parameters in :mod:`.records`, built by :func:`.setup.build_setup`.

A run (:func:`run`) calls the kernel on consecutive chunks of ``CHUNK_SAMPLES`` acquisition
samples, carrying the kernel state between calls.  For each chunk it evaluates the reference
force and draws the noise (on a second thread, one chunk ahead, while the kernel runs without the
GIL), lets the kernel record every signal at the full rate into a buffer, feeds
the full-rate samples to the metrics (:class:`.metrics.MetricsAccumulator`) and hands the
decimated samples to a :class:`~.trace.TraceSink`.  Memory is bounded by the chunk size (plus
whatever the sink keeps); the results do not depend on the chunk size.

Randomness: see :class:`.setup.NoiseSetup` -- three independent streams spawned from
``simulation.seed`` (voltage, current, load cell), each drawn in sample order; the same seed gives
identical traces whatever the chunk size.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter
from ..spec import ForceSpec, RigSpec, SensingSpec, SimulationSpec
from . import kernel as kn
from .metrics import METRIC_SIGNALS, STEP_DETECT_FRACTION, MetricsAccumulator, MetricsSetup
from .records import STATUS_COMPLETED, STATUS_DIVERGED, STATUS_LEFT_DOMAIN, STATUS_NAMES, KernelState
from .setup import NoiseSetup, RunSetup, build_setup
from .trace import SIGNALS, MemorySink, Metrics, RunStatus, Trace, TraceSink

logger = logging.getLogger(__name__)

CHUNK_SAMPLES = 1 << 16
"""Acquisition samples per kernel call (3.3 s at 20 kHz): the kernel's record buffer of all signals
is 13 MB, and the per-call overhead (noise draws, reference force, metrics) is well below 1 % of
the kernel time."""

STORE_BLOCK_SAMPLES = 1 << 16
"""Stored samples per ``append`` (the last one shorter): the runner collects the decimated samples
into blocks of this size, whatever the decimation and the chunk size, so that a chunked,
compressed store (64 Ki-sample HDF5 chunks) writes every chunk once instead of rewriting a
partial chunk on every append."""

NAMES = tuple(SIGNALS)


class NoiseStreams:
    """The noise generators of one rig run (see :class:`~.setup.NoiseSetup`)."""

    def __init__(self, noise: NoiseSetup):
        self.noise = noise
        ss = np.random.SeedSequence(noise.seed).spawn(3)
        self._v, self._i, self._f = (np.random.default_rng(s) for s in ss)

    def draw(self, n_samples: int, n_force: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The next ``n_samples`` voltage (kV) and current (uA) noise values and the next
        ``n_force`` load-cell noise values (N)."""
        z = self.noise
        return (self._v.standard_normal(n_samples) * z.sigma_v_kV,
                self._i.standard_normal(n_samples) * z.sigma_i_uA,
                self._f.standard_normal(n_force) * z.sigma_f_N)


@dataclass(frozen=True)
class RunResult:
    """How a run ended, and its full-rate metrics.

    Attributes
    ----------
    status : RunStatus
        completed, diverged or left_domain.
    message : str
        Why the run stopped early ('' when completed).
    metrics : Metrics
        Computed on every acquisition sample (independent of ``simulation.decimate``).
    t_end_s : float
        Time of the last sample simulated.
    wall_s : float
        Wall-clock seconds in the kernel.
    total_wall_s : float
        Wall-clock seconds of the whole run (kernel, reference force, noise, metrics, sink).
    samples_stored : int
        Samples handed to the sink.
    final_state : KernelState
        The kernel state at the end.
    """

    status: RunStatus
    message: str
    metrics: Metrics
    t_end_s: float
    wall_s: float
    total_wall_s: float
    samples_stored: int
    final_state: KernelState


class _Block:
    """Collects stored samples and hands them to the sink in blocks of ``size`` samples."""

    def __init__(self, sink: TraceSink, size: int):
        self.sink = sink
        self.size = max(int(size), 1)
        self.n = 0
        self.time_s = np.empty(self.size)
        self.rows = np.empty((kn.N_REC, self.size))

    def add(self, time_s: np.ndarray, out: np.ndarray, keep: np.ndarray | None) -> int:
        """Add the samples ``keep`` (None: all) of a chunk; returns how many."""
        if keep is not None:
            time_s, out = time_s[keep], out[:, keep]
        m = time_s.size
        if self.n == 0 and m == self.size:  # exactly one block: hand it over without copying
            self.sink.append(time_s, {name: out[j] for j, name in enumerate(NAMES)})
            return m
        a = 0
        while a < m:
            take = min(self.size - self.n, m - a)
            self.time_s[self.n:self.n + take] = time_s[a:a + take]
            self.rows[:, self.n:self.n + take] = out[:, a:a + take]
            self.n += take
            a += take
            if self.n == self.size:
                self.flush()
        return m

    def flush(self) -> None:
        if self.n:
            self.sink.append(self.time_s[:self.n], {name: self.rows[j, :self.n] for j, name in enumerate(NAMES)})
            self.n = 0


def _force_samples(k0: int, k1: int, div: int) -> int:
    """Number of k in [k0, k1) with k % div == 0."""
    return -(-k1 // div) - -(-k0 // div)


def run(setup: RunSetup, sink: TraceSink, chunk_samples: int = CHUNK_SAMPLES) -> RunResult:
    """Run the experiment of ``setup``, streaming the stored samples to ``sink``.

    Parameters
    ----------
    setup : RunSetup
        From :func:`~.setup.build_setup`.
    sink : TraceSink
        Receives ``begin``, ``append`` with the stored (decimated) samples in blocks of
        ``STORE_BLOCK_SAMPLES`` (the last one shorter), ``end``.
    chunk_samples : int
        Acquisition samples per kernel call; the results do not depend on it.

    Returns
    -------
    RunResult
    """
    if chunk_samples < 1:
        raise ValueError(f"chunk_samples must be at least 1, got {chunk_samples}")
    p = setup.params
    T = p.acquisition_period_s
    n_total = p.n_steps + 1
    dec = setup.decimate
    noise = NoiseStreams(setup.noise) if p.rig else None
    no_noise = np.zeros(0)
    acc = MetricsAccumulator(setup.metrics)
    st = setup.initial
    wall = 0.0
    stored = 0
    t_start = time.perf_counter()
    buf = np.empty((kn.N_REC, min(chunk_samples, n_total)))  # the kernel's record, reused chunk by chunk
    block = _Block(sink, min(STORE_BLOCK_SAMPLES, n_total // dec + 2))

    def inputs(k0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample indices, times, reference force and noise of the chunk starting at k0."""
        k1 = max(min(k0 + chunk_samples, n_total), k0 + 1)
        k = np.arange(k0, k1)
        t = k * T
        f = np.ascontiguousarray(setup.force(t), dtype=float)
        if noise is not None:
            nv, ni, nf = noise.draw(k1 - k0, _force_samples(k0, k1, p.force_divider))
        else:
            nv = ni = nf = no_noise
        return k, t, f, nv, ni, nf

    sink.begin(setup.mode, NAMES)
    # The next chunk's inputs are prepared on a second thread while the kernel (which releases the
    # GIL) runs: chunks start where the previous one ended, so the noise is drawn in the same order.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="run-inputs") as ahead:
        try:
            done = False
            pending = ahead.submit(inputs, st.k)
            while not done:
                k, t, f, nv, ni, nf = pending.result()
                if k[-1] + 1 < n_total:
                    pending = ahead.submit(inputs, int(k[-1]) + 1)
                t0 = time.perf_counter()
                st, n, done = kn.run_chunk(p, st, int(k[-1]) + 1, f, nv, ni, nf, buf)  # one compiled layout
                wall += time.perf_counter() - t0
                out = buf[:, :n]
                acc.update(t[:n], {name: out[j] for j, name in enumerate(NAMES) if name in METRIC_SIGNALS})
                if dec == 1:
                    keep = None
                else:
                    keep = np.nonzero(k[:n] % dec == 0)[0]
                    if done and st.status != STATUS_COMPLETED and (keep.size == 0 or keep[-1] != n - 1):
                        keep = np.append(keep, n - 1)  # the sample at which the run stopped
                stored += block.add(t[:n], out, keep)
            block.flush()
        except BaseException as exc:
            sink.end("failed", f"{type(exc).__name__}: {exc}")
            raise
    status = STATUS_NAMES[st.status]
    t_end = st.k * T
    message = ""
    if st.status == STATUS_DIVERGED:
        message = f"the state became non-finite at t = {t_end:.4f} s"
    elif st.status == STATUS_LEFT_DOMAIN:
        y_min, y_max = setup.y_domain_mm
        message = (f"y = {st.mechanics.y_mm:.3f} mm left the design domain [{y_min:g}, {y_max:g}] mm by more than "
                   f"{setup.domain_tolerance_mm:.3g} mm at t = {t_end:.4f} s")
    if message:
        logger.warning("%s run stopped: %s", setup.mode, message)
    metrics = acc.result()
    sink.end(status, message)
    total = time.perf_counter() - t_start
    logger.info("%s run: %.3g s simulated in %.3g s wall (kernel %.3g s, %.0fx real time), status %s", setup.mode,
                t_end, total, wall, t_end / total if total > 0 else float("inf"), status)
    return RunResult(status=status, message=message, metrics=metrics, t_end_s=t_end, wall_s=wall,
                     total_wall_s=total, samples_stored=stored, final_state=st)


def trace_of(setup: RunSetup, result: RunResult, time_s: np.ndarray | None = None,
             signals: dict[str, np.ndarray] | None = None, truth: str = "nominal",
             truth_parameters: dict[str, float] | None = None) -> Trace:
    """The :class:`Trace` of a run: mode, status, rates, scheme, decimation and wall time from
    ``setup`` and ``result``, with the given samples (none: the trace of a run whose samples a
    sink has stored elsewhere), and which truth plant it ran on (``Trace.truth``)."""
    return Trace(mode=setup.mode, time_s=np.zeros(0) if time_s is None else time_s,
                 signals={} if signals is None else signals, status=result.status, message=result.message,
                 rates_hz=dict(setup.rates_hz), decimate=setup.decimate, scheme=setup.scheme, wall_s=result.wall_s,
                 seed=int(setup.noise.seed), truth=truth,
                 truth_parameters={} if truth_parameters is None else dict(truth_parameters))


def run_in_memory(setup: RunSetup, chunk_samples: int = CHUNK_SAMPLES) -> tuple[Trace, RunResult]:
    """:func:`run` into a :class:`MemorySink`: the stored trace and the result (with the metrics)."""
    sink = MemorySink(capacity=setup.n_steps // setup.decimate + 2)
    result = run(setup, sink, chunk_samples)
    return trace_of(setup, result, *sink.arrays()), result


def simulate(plant: Plant, profile: Profile, shaping: ShapingFilter, K, v_max_kV: float, force: ForceSpec,
             sim: SimulationSpec, sensing: SensingSpec, rig: RigSpec, mode: str,
             y_domain_mm: tuple[float, float], base_dir: Path | None = None) -> Trace:
    """Run one emulated experiment in memory (:func:`~.setup.build_setup` + :func:`run_in_memory`).

    Parameters
    ----------
    plant, profile, shaping, K, v_max_kV, force, sim, sensing, rig, mode, y_domain_mm, base_dir
        As for :func:`~.setup.build_setup`.

    Returns
    -------
    Trace
        Signals of :data:`~dea_ic_cli.sim.trace.SIGNALS` at every ``sim.decimate``-th acquisition
        sample; ``status`` is 'completed', 'diverged' or 'left_domain' (traces kept up to the stop).
        The full-rate metrics come with :func:`run_in_memory`.
    """
    return _simulate(plant, profile, shaping, K, v_max_kV, force, sim, sensing, rig, mode, y_domain_mm, base_dir)


def _simulate(plant, profile, shaping, K, v_max_kV, force, sim, sensing, rig, mode, y_domain_mm, base_dir=None,
              true_feedback: bool = False) -> Trace:
    """:func:`simulate`, plus ``true_feedback`` (rig mode: the controller reads the true y, dy/dt;
    for measuring the force loop in isolation)."""
    setup = build_setup(plant, profile, shaping, K, v_max_kV, force, sim, sensing, rig, mode, y_domain_mm, base_dir,
                        true_feedback=true_feedback)
    return run_in_memory(setup)[0]


def compute_metrics(trace: Trace, profile: Profile, y_domain_mm: tuple[float, float], warmup_s: float,
                    force_noise_N: float = 0.0) -> Metrics:
    """Figures of merit of a stored trace, at the trace's own sample rate.

    A run's own metrics come with :func:`run` on every acquisition sample; this computes the same
    definitions (:class:`~.metrics.MetricsAccumulator`) from a trace, e.g. one read back from a
    file, with the step threshold from the trace's own range of f_ref.  On a full-rate trace of a
    completed run the two agree to rounding.

    Parameters
    ----------
    trace : Trace
    profile : Profile
        Only k*(y0*) is used, to turn force steps into desired displacement changes.
    y_domain_mm : (y_min, y_max)
    warmup_s : float
        Samples before this time are ignored (except for the peak voltage, taken over the whole run).
    force_noise_N : float
        RMS noise of the force the controller measures (the load cell in rig mode, 0 in ideal mode);
        it sets a floor of the settling band.
    """
    t = trace.time_s
    f = trace.signals["f_ref"]
    span = float(np.ptp(f)) if f.size else 0.0
    setup = MetricsSetup(warmup_s=float(warmup_s), y_domain_mm=(float(y_domain_mm[0]), float(y_domain_mm[1])),
                         k_star_N_per_mm=float(profile.k_star(np.array([profile.y0_star_mm]))[0]),
                         force_noise_N=float(force_noise_N), step_threshold_N=STEP_DETECT_FRACTION * span,
                         sample_period_s=float(t[1] - t[0]) if t.size > 1 else 1.0)
    acc = MetricsAccumulator(setup)
    acc.update(t, {name: trace.signals[name] for name in METRIC_SIGNALS})
    return acc.result()
