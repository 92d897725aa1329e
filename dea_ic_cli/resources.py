"""Memory a simulation run needs, and what the machine can give it.

Until the runner streams its samples to disk as it computes them, a run holds every stored
sample of the mode being run in memory.  :func:`check_run_memory` estimates that before the run
starts and refuses a run that would not fit, instead of letting the machine swap or the kernel's
out-of-memory killer end it.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import SpecError
from .spec import LoadedSpec, SimulationSpec

BYTES_PER_VALUE = 8  # float64

MEMORY_SHARE = 0.5
"""A run may use at most this share of the memory available when it starts (``MemAvailable``,
within the cgroup's limit if one is set): the rest stays for the system, other users and, in a
batch, the other workers."""

BASE_BYTES = 300 * 2**20
"""Interpreter, numpy, scipy, h5py and numba with the compiled kernel: 260 MB measured for a 1 s run."""

METRIC_TEMPORARIES = 6
"""Arrays of one record length that :func:`~dea_ic_cli.sim.runner.compute_metrics` allocates
(squares, masks, the running sum and its indices)."""

OVERHEAD_FACTOR = 1.3
"""Resident memory over the arrays counted: HDF5 chunk buffers, compression and allocator slack.
Measured (``/usr/bin/time -f %M``, 60 s at 20 kHz): 7.4 MB per simulated second above the base
against 5.9 MB counted, a factor of 1.25."""


def run_memory_bytes(sim: SimulationSpec, modes) -> int:
    """Estimated peak resident memory of ``simulate`` for these modes, bytes.

    Notes
    -----
    With n = duration x acquisition rate samples and r = n / decimate stored ones, the mode being
    run holds its record, (signals + time) x r values, its inputs at full rate (time, reference
    force and, in rig mode, voltage and current noise: 2 or 4 x n values) and the metric
    temporaries; each mode is written to traces.h5 and freed before the next one runs, so the
    peak is that of the largest mode, times OVERHEAD_FACTOR, plus the base.
    """
    from .sim.trace import SIGNALS

    n = int(round(sim.duration_s * sim.acquisition_rate_hz)) + 1
    r = n // int(sim.decimate) + 2
    inputs = 4 if "rig" in list(modes) else 2
    values = (len(SIGNALS) + 1 + METRIC_TEMPORARIES) * r + inputs * n
    return BASE_BYTES + int(OVERHEAD_FACTOR * BYTES_PER_VALUE * values)


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def available_memory_bytes() -> int | None:
    """Memory this process can still get, bytes: ``MemAvailable`` of /proc/meminfo, capped by a
    cgroup (v2) limit; ``os.sysconf`` where there is no /proc; None if unknown."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    cg = Path("/sys/fs/cgroup")
    limit, used = _read_int(cg / "memory.max"), _read_int(cg / "memory.current")
    if limit is not None and used is not None:
        avail = min(avail, max(limit - used, 0))
    return avail


def check_run_memory(loaded: LoadedSpec, modes=None) -> None:
    """SpecError (exit 2) if the run's estimated memory exceeds MEMORY_SHARE of what is available."""
    sim = loaded.spec.simulation
    modes = list(modes or sim.modes)
    need = run_memory_bytes(sim, modes)
    avail = available_memory_bytes()
    if avail is None or need <= MEMORY_SHARE * avail:
        return
    gb = 1e9
    raise SpecError(f"{loaded.path or loaded.name}: simulation.duration_s: {sim.duration_s:g} s at "
                    f"{sim.acquisition_rate_hz:g} Hz (decimate {sim.decimate}, modes {', '.join(modes)}) needs about "
                    f"{need / gb:.1f} GB of memory; allowed: at most {MEMORY_SHARE * avail / gb:.1f} GB here "
                    f"({MEMORY_SHARE:.0%} of the {avail / gb:.1f} GB available): shorten the run or raise "
                    f"simulation.decimate")
