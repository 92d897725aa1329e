"""Named results of a simulation run: the time traces and the metrics computed from them, and
the sink protocol through which a run hands its samples to storage."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np

from ..declare import declared

# name -> (unit, description); the order is the storage order.
SIGNALS: dict[str, tuple[str, str]] = {
    "f_ref": ("N", "reference force"),
    "f_meas": ("N", "measured force (load cell in rig mode, the reference in ideal mode)"),
    "f_dea": ("N", "force acting on the DEA spacer"),
    "y": ("mm", "true displacement"),
    "y_hat": ("mm", "self-sensed displacement (true displacement in ideal mode)"),
    "y_star": ("mm", "desired displacement y* of the profile (8)"),
    "e_i": ("mm", "interaction error y - y* (11) as seen by the controller"),
    "e_i_true": ("mm", "interaction error from the true displacement and the force on the DEA"),
    "x2": ("mm/s", "true velocity"),
    "x2_hat": ("mm/s", "velocity used by the controller"),
    "x3": ("-", "viscoelastic strain (plant state)"),
    "x_s": ("mm s", "shaping-filter state (12)"),
    "x_i1": ("mm", "profile state 1 of (10) (zero for static profiles)"),
    "x_i2": ("mm/s", "profile state 2 of (10) (zero for static profiles)"),
    "u": ("kV^2", "commanded u = v^2 after saturation"),
    "u_raw": ("kV^2", "u = -K x_m before saturation (18)"),
    "v_cmd": ("kV", "commanded voltage sqrt(u)"),
    "v_dea": ("kV", "voltage across the DEA (amplifier output incl. probe)"),
    "i_dea": ("uA", "current into the DEA, mean over each acquisition period (0 in ideal mode)"),
    "Ce_hat": ("nF", "RLS estimate of Ce (34)"),
    "Re_hat": ("kOhm", "RLS estimate of Re (34)"),
    "saturated": ("-", "1 where u was clamped to [u_min, u_max] (held between control samples)"),
    "v_in": ("kV", "commanded amplifier input: actuation + probe, clamped to [0, v_max]"),
    "x_act": ("mm", "tip position of Linear Actuator 2 (rig mode; y in ideal mode)"),
    "F_motor": ("N", "motor force of Linear Actuator 2 (rig mode; the reference in ideal mode)"),
}




class RunStatus(StrEnum):
    """How a run ended (the strings are what files and JSON hold)."""

    COMPLETED = "completed"
    DIVERGED = "diverged"
    LEFT_DOMAIN = "left_domain"


@dataclass(frozen=True)
class Trace:
    """Time traces of one run (mode 'ideal' or 'rig'); every field declares its units.

    ``signals`` holds the keys of :data:`SIGNALS`, each an (n,) array over the samples of
    ``time_s`` (axis 0 = stored sample).
    """

    mode: str = field(metadata=declared("-", "'ideal' (the paper's simulation) or 'rig' (the emulated experiment)"))
    time_s: np.ndarray = field(metadata=declared(
        "s", "sample times (acquisition rate, or every decimate-th sample)", shape="(n,)"))
    signals: dict[str, np.ndarray] = field(metadata=declared(
        "per signal", "recorded signals, axis 0 = stored sample", shape="(n,) each", items=SIGNALS))
    status: RunStatus = field(default=RunStatus.COMPLETED, metadata=declared("-", "completed, diverged or left_domain"))
    message: str = field(default="", metadata=declared("-", "why the run stopped early ('' when completed)"))
    rates_hz: dict[str, float] = field(default_factory=dict, metadata=declared(
        "Hz", "'acquisition', 'control', 'force_loop', 'plant' (integration) and 'electrical' (substep) rates"))
    decimate: int = field(default=1, metadata=declared("-", "every decimate-th acquisition sample is stored"))
    scheme: str = field(default="", metadata=declared("-", "one-line statement of the discretisation used"))
    wall_s: float = field(default=0.0, metadata=declared(
        "s", "wall-clock seconds of the run (kernel only)", volatile=True))
    seed: int = field(default=0, metadata=declared(
        "-", "simulation.seed of the run: the seed its noise streams (voltage, current, load cell) are spawned "
        "from"))
    truth: str = field(default="nominal", metadata=declared(
        "-", "the plant the emulation integrated: 'nominal' (the spec's plant), 'worst-case' (the verification's "
        "worst-case plant of the uncertainty box, dea-ic simulate --truth worst-case) or 'drawn' (a Monte-Carlo "
        "draw); the model of the calibration and the observer is the nominal plant in every case"))
    truth_parameters: dict[str, float] = field(default_factory=dict, metadata=declared(
        "per parameter", "the truth's values of the uncertain plant parameters (empty for the nominal truth)"))

    @property
    def units(self) -> dict[str, str]:
        return {k: SIGNALS[k][0] for k in self.signals}


@dataclass(frozen=True)
class Metrics:
    """Figures of merit of one run, computed after ``warmup_s``; every field declares its units."""

    rms_e_i_mm: float = field(metadata=declared(
        "mm", "RMS interaction error (true displacement against the desired profile under the force on the DEA)",
        "(11)"))
    peak_e_i_mm: float = field(metadata=declared("mm", "largest |interaction error|", "(11)"))
    settling_times_s: tuple[float, ...] = field(metadata=declared(
        "s", "per force step (changes larger than a threshold), time until |e_i| stays within the band; nan if it "
        "never settles before the next step", shape="(k,)"))
    settling_band_mm: float = field(metadata=declared("mm", "widest settling band used"))
    sensing_rms_mm: float = field(metadata=declared("mm", "RMS of y_hat - y (0 in ideal mode)"))
    stroke_mm: float = field(metadata=declared("mm", "peak-to-peak true displacement"))
    saturation_share: float = field(metadata=declared("-", "fraction of samples with u clamped"))
    peak_v_kV: float = field(metadata=declared(
        "kV", "largest commanded voltage over the whole run (never above v_max)"))
    in_domain: bool = field(metadata=declared("-", "y stayed inside the design domain after warm-up"))
    warmup_s: float = field(metadata=declared("s", "samples before this time are left out of the metrics"))
    static_e_i_mm: float | None = field(default=None, metadata=declared(
        "mm", "resting offset: largest |e_i| of the least-squares line of the interaction error against f_ref over "
        "the samples at rest (after the warm-up, at least REST_DELAY_S = 0.3 s after the last force step), at the ends "
        "of their force range -- the emulated counterpart of the certificate's static error; nan without a sample at "
        "rest; absent (None) in files written before it was stored", "(11)"))


@runtime_checkable
class TraceSink(Protocol):
    """Where a run puts its stored (already decimated) samples, chunk by chunk.

    The runner (:func:`dea_ic_cli.sim.runner.run`) calls :meth:`begin` once per run, :meth:`append`
    once per chunk and :meth:`end` once when the run stops:

    - ``begin(mode, names)``: ``mode`` is 'ideal' or 'rig'; ``names`` are the signal names in
      storage order (the keys of :data:`SIGNALS`, units in ``SIGNALS[name][0]``).
    - ``append(time_s, columns)``: ``time_s`` (n,) float64 sample times in s; ``columns`` maps each
      name to an (n,) float64 array.  n may be 0.  The arrays are views of buffers the runner
      reuses for the next chunk: they are valid during the call only, a sink that keeps data
      must copy it.
    - ``end(status, message)``: ``status`` is a :class:`RunStatus` (the run stopped early for
      'diverged' and 'left_domain'; its samples up to the stop were appended), or the string
      'failed' when the run raised an exception (the exception propagates after ``end``; a file
      sink should discard its output).  ``message`` says why the run stopped ('' when completed).

    Rates, discretisation scheme, decimation and wall time of the run are in the ``RunSetup`` and
    ``RunResult`` of :mod:`dea_ic_cli.sim.runner`, not passed through the sink.
    :class:`MemorySink` builds a :class:`Trace`; :class:`dea_ic_cli.io.hdf5.H5TraceSink` appends to
    chunked datasets on disk.
    """

    def begin(self, mode: str, names: tuple[str, ...]) -> None: ...

    def append(self, time_s: np.ndarray, columns: dict[str, np.ndarray]) -> None: ...

    def end(self, status: str, message: str) -> None: ...


def emit(trace: Trace, sink: TraceSink) -> None:
    """Hand an in-memory ``trace`` to ``sink`` as one chunk (begin, append, end)."""
    sink.begin(trace.mode, tuple(trace.signals))
    sink.append(trace.time_s, trace.signals)
    sink.end(trace.status, trace.message)


class MemorySink:
    """A :class:`TraceSink` that copies every chunk into one growing in-memory array.

    Parameters
    ----------
    capacity : int
        Samples to reserve at ``begin`` (the runner knows how many it will store); the storage
        doubles when more arrive.

    Notes
    -----
    Time and signals share one (1 + n_signals, capacity) array (one row each, so every signal is a
    contiguous row view): one large allocation is backed by huge pages where the system offers
    them, which makes filling fresh memory several times cheaper than many separate arrays.
    """

    def __init__(self, capacity: int = 0):
        self.capacity = int(capacity)
        self.mode = ""
        self.names: tuple[str, ...] = ()
        self.status = ""
        self.message = ""
        self._n = 0
        self._data = np.zeros((1, 0))

    def begin(self, mode: str, names: tuple[str, ...]) -> None:
        self.mode, self.names = mode, tuple(names)
        self._n = 0
        self._data = np.empty((1 + len(self.names), self.capacity))

    def append(self, time_s: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        m = len(time_s)
        a, b = self._n, self._n + m
        if b > self._data.shape[1]:
            grown = np.empty((self._data.shape[0], max(2 * self._data.shape[1], b, 1024)))
            grown[:, :a] = self._data[:, :a]
            self._data = grown
        self._data[0, a:b] = time_s
        for j, n in enumerate(self.names, start=1):
            self._data[j, a:b] = columns[n]
        self._n = b

    def end(self, status: str, message: str) -> None:
        self.status, self.message = status, message

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(time_s, signals) of everything appended: contiguous (row) views of the samples received."""
        n = self._n
        return self._data[0, :n], {name: self._data[j, :n] for j, name in enumerate(self.names, start=1)}
