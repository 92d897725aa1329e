"""Memory a simulation run needs, and what the machine can give it.

The runner streams its samples to ``traces.h5`` chunk by chunk, so a run holds a fixed set of
buffers whatever its duration.  :func:`check_run_memory` estimates that before the run starts and
refuses a run that would not fit (on a machine with very little free memory), instead of letting
the machine swap or the kernel's out-of-memory killer end it.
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
"""Arrays of one chunk that the streaming metrics allocate (the trailing mean, masks, jumps)."""

OVERHEAD_FACTOR = 1.3
"""Resident memory over the arrays counted (allocator slack, compression buffers), kept from the
measurement of the in-memory runner (1.25).  For the streaming runner it errs on the safe side:
a 600 s full-rate rig run into traces.h5 grew by 41 MB during the run (``benchmarks/bench_sim.py``)
against 46 MB counted here (60 MB with the factor)."""


def run_memory_bytes(sim: SimulationSpec, modes) -> int:
    """Estimated peak resident memory of ``simulate`` for these modes, bytes.

    Notes
    -----
    With n = duration x acquisition rate samples and r = n / decimate + 2 stored ones, a run holds
    (:mod:`dea_ic_cli.sim.runner`): the kernel's record of one chunk, signals x c values with
    c = min(CHUNK_SAMPLES, n); the block of stored samples handed to the file, (signals + time) x
    min(STORE_BLOCK_SAMPLES, r); the chunk's inputs (sample index, time, reference force and, in
    rig mode, voltage and current noise: 3 or 5 x c) and the metric temporaries; and the HDF5
    chunk buffers of traces.h5, (signals + time) x min(TRACE_CHUNK_SAMPLES, r) values.  None of
    these grows with the duration; the modes run one after the other.  Times OVERHEAD_FACTOR,
    plus the base.
    """
    from .sim.runner import CHUNK_SAMPLES, STORE_BLOCK_SAMPLES
    from .sim.trace import SIGNALS

    hdf5_chunk = 1 << 16  # io.hdf5.TRACE_CHUNK_SAMPLES (not imported here: validate needs no h5py)
    n = int(round(sim.duration_s * sim.acquisition_rate_hz)) + 1
    r = n // int(sim.decimate) + 2
    c = min(CHUNK_SAMPLES, n)
    inputs = 5 if "rig" in list(modes) else 3
    values = (len(SIGNALS) * c + (len(SIGNALS) + 1) * (min(STORE_BLOCK_SAMPLES, r) + min(hdf5_chunk, r))
              + (inputs + METRIC_TEMPORARIES) * c)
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
                    f"({MEMORY_SHARE:.0%} of the {avail / gb:.1f} GB available): free memory for it (a streamed run "
                    f"needs about the same whatever its duration)")
