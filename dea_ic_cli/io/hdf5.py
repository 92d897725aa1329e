"""Results on disk: design.h5 and traces.h5.  With :mod:`.mapper`, the only code that imports h5py.

Two files per experiment, both readable with plain h5py and laid out by the storage mapper from
the declarations of the core dataclasses (``docs/hdf5.md`` is generated from the same):

* ``design.h5`` (:class:`DesignFile`): the spec (exact text and resolved values), what the design
  was made from (:class:`~dea_ic_cli.identity.SpecIdentity`), the content hash of the design and
  the :class:`~dea_ic_cli.design.synthesis.Design` itself (with its augmented plant,
  normalisation, verification and statics).
* ``traces.h5`` (:class:`TracesFile`), the self-contained deliverable written by ``simulate``:
  the spec the runs used, the design they ran against (the same Design again, ~0.2 MB), and per
  run the :class:`~dea_ic_cli.sim.trace.Trace` and its :class:`~dea_ic_cli.sim.trace.Metrics`.
  There is no second copy of the traces: figures and reports read this file.

Every write is atomic: the file is built under a temporary name in the target directory
(``.<name>.tmp-<pid>``) and moved into place with :func:`os.replace` only after it was closed,
so an interrupted or failing write never leaves a half-written result, and the previous file
stays untouched.  HDF5 writes through :class:`GuardedFile` (h5py's file-object driver): a write
the disk refuses (no space left, ...) is remembered and HDF5 is never shown a failed write
(HDF5 2.0 crashes the process closing a file whose writes failed); the writer then raises
:class:`~dea_ic_cli.errors.WriteError` (exit 8) and removes the temporary file.

Reading checks what it reads: a missing, corrupt, foreign or older-format file, an entry that is
missing, of the wrong kind or type, an array whose shape disagrees with its declaration or with
the arrays it shares a dimension with (:mod:`.mapper`), a design that is not internally
consistent (:func:`dea_ic_cli.design.integrity.structural_findings`) or whose values do not
match its content hash, and runs with missing, short or non-increasing samples all raise
:class:`~dea_ic_cli.errors.ResultFileError` (exit 6) with one line naming the file and the entry.
"""

from __future__ import annotations

import errno
import importlib.metadata
import io
import logging
import math
import os
import zlib
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..compiled import jit
from ..declare import declaration, declared
from ..design.integrity import structural_findings
from ..design.synthesis import Design
from ..errors import DeaIcError, ResultFileError
from ..identity import SpecIdentity, content_sha256, file_sha256, resolved_spec_json, sha256_text
from ..provenance import code_version
from ..sim.trace import SIGNALS, Metrics, Trace, emit
from ..spec import LoadedSpec
from ..workspace import atomic_output, write_error
from . import mapper

log = logging.getLogger(__name__)

FORMAT_DESIGN = "dea-ic/design"
FORMAT_TRACES = "dea-ic/traces"
FORMAT_VERSION = 2
"""Layout version written into every file.  Version 1 (hand-written layout, with a separate
simulation.h5) is not read: such files are refused with a message to rerun the step."""

VERSIONED_PACKAGES = ("numpy", "scipy", "cvxpy", "clarabel", "h5py", "numba")

TRACE_CHUNK_SAMPLES = 1 << 16
"""Chunk length of the streamed trace datasets (64 Ki samples: 512 KiB of float64 before
compression), large enough for gzip to work well, small enough to append in bounded memory."""

TRACE_COMPRESSION: dict[str, Any] = mapper.COMPRESSION
"""Filter pipeline declared on the trace datasets, the mapper's (byte shuffle, then deflate): what
a reader undoes.  :class:`H5TraceSink` applies it itself (:func:`shuffle_into`, :func:`deflate_chunk`)."""

TRACE_FILTERS: dict[str, dict[str, Any]] = {"gzip": TRACE_COMPRESSION, "none": {}}
"""Filters of the trace datasets per ``simulation.storage_compression``: 'none' stores plain
chunks (same chunk length, same datasets, no filter), which any HDF5 reader reads as they are.
Measured on fig8a's 20 s rig run (benchmarks/bench_sim.py, docs/simulation.md): 'none' writes a
file about 2.4 (float64) or 2.7 (float32) times the size of gzip's, written two to three times faster."""

TRACE_DEFLATE_LEVEL: int = TRACE_COMPRESSION["compression_opts"]
"""zlib level of the trace chunks (the level the pipeline declares)."""

TRACE_DEFLATE_STRATEGY = zlib.Z_RLE
"""zlib strategy of the trace chunks: run-length matches only.  The runs of held and constant
signals are what compresses in these traces; the noisy low mantissa bytes have no long matches to
find.  Storing fig8a's 20 s rig run (one thread, noise planes stored, :data:`PLANE_STORE_ENTROPY_BITS`)
costs 0.3 s of CPU against 1.06 s for HDF5's own filters at the default strategy in float64, for a
file of 40.4 MB against 37.4 MB; float32: 0.17 s against 0.48 s, 17.9 MB against 14.0 MB."""

ZLIB_HEADER = zlib.compressobj(TRACE_DEFLATE_LEVEL, zlib.DEFLATED, 15, 8, TRACE_DEFLATE_STRATEGY).flush()[:2]
"""The two header bytes zlib writes for that level and strategy (RFC 1950)."""

PLANE_STORE_ENTROPY_BITS = 7.9
"""A byte plane of a chunk whose byte histogram carries more than this entropy (of at most 8
bits per byte) ..."""

PLANE_STORE_REPEAT_SHARE = 0.02
"""... and whose bytes repeat their predecessor less often than this (noise: 1/256) is stored
uncompressed: deflate would save at most about 1 % of it, at the full cost of compressing it."""

PLANE_STATS_STRIDE = 4
"""The plane test reads every 4th byte: 16 Ki bytes of a 64 Ki-sample chunk estimate the entropy
to about 0.01 bit, far inside the margin of the threshold, at a quarter of the cost."""

TRACE_DEFLATE_WORKERS = max(1, min(4, os.cpu_count() or 1))
"""Threads compressing trace chunks while the simulation computes the next ones."""

TRACE_PENDING_ROWS = 1
"""At most this many chunks per dataset wait for compression before ``append`` waits for the
oldest: bounds the memory of a run, whatever its length."""

STORAGE_DTYPES = {"float64": np.float64, "float32": np.float32}

__all__ = ["FORMAT_DESIGN", "FORMAT_TRACES", "FORMAT_VERSION", "DesignFile", "H5TraceSink", "Provenance",
           "SpecRecord", "TracesFile", "TracesWriter", "file_sha256", "read_design",
           "read_metrics", "read_traces", "write_design", "write_traces"]


# ---------------------------------------------------------------------------------------------
# What the files hold besides the core objects
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpecRecord:
    """The spec a result was made from: the exact YAML and the values after defaults."""

    name: str = field(metadata=declared("-", "spec name (the results folder)"))
    text: str = field(metadata=declared("-", "the exact spec YAML as read"))
    text_sha256: str = field(metadata=declared("-", "SHA-256 of the YAML text"))
    resolved: str = field(metadata=declared(
        "-", "the spec values after defaults, canonical JSON (SpecIdentity hashes them without the "
        "storage-encoding key simulation.storage_compression)"))
    source_path: str = field(metadata=declared("-", "the spec file ('' when parsed from text)"))


@dataclass(frozen=True)
class Provenance:
    """Where a file comes from: the software that wrote it and when."""

    dea_ic_version: str = field(metadata=declared(
        "-", "installed dea-ic version ('0+unknown' from a source tree without metadata)"))
    created_utc: str = field(metadata=declared("-", "ISO 8601 creation time, UTC, seconds"))
    versions: dict[str, str] = field(metadata=declared(
        "-", "version of each package present when the file was written"))


@dataclass(frozen=True)
class DesignFile:
    """Everything design.h5 holds: provenance, spec, identity and the :class:`Design`.

    ``path`` and ``file_sha256`` (of the bytes) are filled by :func:`read_design`, not stored.
    """

    format: str = field(metadata=declared("-", "'dea-ic/design'"))
    format_version: int = field(metadata=declared("-", "layout version (2)"))
    provenance: Provenance = field(metadata=declared("-", "software versions and creation time"))
    spec: SpecRecord = field(metadata=declared("-", "the spec the design was made from"))
    inputs: SpecIdentity = field(metadata=declared(
        "-", "identity of what the design was made from: spec values, force CSV, code version"))
    design_sha256: str = field(metadata=declared(
        "-", "content hash of /design (every value except timings): the design's identity, recorded by the "
        "simulations that use it"))
    design: Design = field(metadata=declared("-", "the synthesis result", "(13)-(32)"))
    path: Path = field(default=Path(), metadata={"stored": False})
    file_sha256: str = field(default="", metadata={"stored": False})

    @property
    def name(self) -> str:
        return self.spec.name


@dataclass(frozen=True)
class TracesFile:
    """Everything traces.h5 holds: provenance, spec, identity, the design the runs used, the runs.

    ``runs`` and ``metrics`` are keyed by mode ('ideal', 'rig') in run order.
    """

    format: str = field(metadata=declared("-", "'dea-ic/traces'"))
    format_version: int = field(metadata=declared("-", "layout version (2)"))
    provenance: Provenance = field(metadata=declared("-", "software versions and creation time"))
    spec: SpecRecord = field(metadata=declared("-", "the spec the runs used"))
    inputs: SpecIdentity = field(metadata=declared(
        "-", "identity of the spec the runs used: values, force CSV, code version"))
    design_sha256: str = field(metadata=declared(
        "-", "content hash of the design the runs used (= /design of its design.h5)"))
    storage_dtype: str = field(metadata=declared(
        "-", "precision of the stored signals: float64 or float32 (time_s is float64)"))
    storage_compression: str = field(default="gzip", kw_only=True, metadata=declared(
        "-", "encoding of the trace datasets: gzip (byte shuffle + deflate) or none (plain chunks); "
        "the samples are the same (a file without it: gzip)"))
    stale_chain: str = field(metadata=declared(
        "-", "how the spec differed from the design's when simulate ran anyway ('' when it did not)"))
    design: Design = field(metadata=declared("-", "the design the runs used, as in design.h5"))
    runs: dict[str, Trace] = field(metadata=declared("-", "one group per run, in run order"))
    metrics: dict[str, Metrics] = field(metadata=declared(
        "-", "figures of merit of each run (computed before storage, at the stored rate)"))
    path: Path = field(default=Path(), metadata={"stored": False})
    file_sha256: str = field(default="", metadata={"stored": False})

    @property
    def name(self) -> str:
        return self.spec.name


LAYOUT_KEYS = {"runs": "mode", "metrics": "mode"}
"""Placeholders of the dict keys in docs/hdf5.md."""


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------
def _package_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def dea_ic_version() -> str:
    """Installed version of dea-ic, '0+unknown' when run from a source tree without metadata."""
    return _package_version("dea-ic") or "0+unknown"


def provenance_now() -> Provenance:
    versions = {p: v for p in VERSIONED_PACKAGES if (v := _package_version(p)) is not None}
    return Provenance(dea_ic_version=dea_ic_version(),
                      created_utc=datetime.now(UTC).isoformat(timespec="seconds"), versions=versions)


def spec_record(loaded: LoadedSpec) -> SpecRecord:
    return SpecRecord(name=loaded.spec.name, text=loaded.text, text_sha256=sha256_text(loaded.text),
                      resolved=resolved_spec_json(loaded.spec),
                      source_path="" if loaded.path is None else str(loaded.path))


def _write_header(h5: h5py.File, obj: Any, upto: str) -> None:
    """Write the fields of a file object before field ``upto`` (root attributes and groups)."""
    names = [f.name for f, _ in mapper._fields(type(obj))]
    mapper.write(h5, obj, skip=tuple(names[names.index(upto):]))


def _write_bytes(fh: io.FileIO, data: memoryview) -> int:
    """The one low-level write of every HDF5 result file (tests replace it to inject faults)."""
    return fh.write(data) or 0


class GuardedFile(io.RawIOBase):
    """The file object HDF5 writes a result through (h5py's ``fileobj`` driver).

    The first OSError of a write (no space left, quota, file-size limit, I/O error) or of a read
    back is kept in :attr:`error`; from then on writes are discarded and reads return zeros, so that HDF5 never
    sees a failed write and closes the file normally: HDF5 2.0 crashes the process (SIGSEGV)
    when it closes a file whose writes failed.  The writer checks :attr:`error` and raises
    :class:`~dea_ic_cli.errors.WriteError`; the temporary file is then removed.  Unbuffered, so
    that every failure happens in :meth:`write`.
    """

    def __init__(self, path: str | Path):
        super().__init__()
        self._fh = open(path, "w+b", buffering=0)
        self.error: OSError | None = None
        self._pos = 0
        self._size = 0

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buffer) -> int:
        mv = memoryview(buffer).cast("B")
        n = 0
        if self.error is None:
            try:
                self._fh.seek(self._pos)
                n = self._fh.readinto(mv) or 0
            except OSError as exc:  # an I/O error reading back: as fatal for the file as a refused write
                self.error = exc
        mv[n:] = bytes(len(mv) - n)  # beyond what reached the disk: zeros, as past the end of a file
        self._pos += len(mv)
        return len(mv)

    def write(self, data) -> int:
        mv = memoryview(data).cast("B")
        if self.error is None:
            try:
                self._fh.seek(self._pos)
                done = 0
                while done < len(mv):  # a short write is retried: the retry reports why
                    k = _write_bytes(self._fh, mv[done:])
                    if k <= 0:
                        raise OSError(errno.EIO, "the write made no progress")
                    done += k
            except OSError as exc:
                self.error = exc
                log.debug("write refused at byte %d: %s", self._pos, exc)
        self._pos += len(mv)
        self._size = max(self._size, self._pos)
        return len(mv)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else int(size)
        if self.error is None:
            try:
                self._fh.truncate(size)
            except OSError as exc:
                self.error = exc
        self._size = size
        return size

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if not self.closed:
            try:
                self._fh.close()
            except OSError as exc:
                self.error = self.error or exc
        super().close()


@contextmanager
def _h5_created(path: Path) -> Iterator[tuple[h5py.File, Callable[[], None]]]:
    """A new HDF5 file for ``path``: written under its temporary name through a
    :class:`GuardedFile`, renamed into place when the block succeeds.

    Yields (file, check); ``check()`` raises WriteError as soon as a write was refused (the
    streaming sink calls it after each chunk, so that a long run stops when the disk is full).
    Any failure of the block after a refused write is reported as that WriteError.
    """
    with atomic_output(path) as tmp:
        try:
            guard = GuardedFile(tmp)
        except OSError as exc:
            raise write_error(path, exc) from None

        def check() -> None:
            if guard.error is not None:
                raise write_error(path, guard.error)

        try:
            h5 = h5py.File(guard, "w", track_order=True)
        except BaseException:
            guard.close()
            raise
        try:
            yield h5, check
        except BaseException as exc:
            for close in (h5.close, guard.close):
                try:
                    close()
                except Exception:  # already failing: the first error is the one to report
                    pass
            if guard.error is not None and isinstance(exc, Exception) and not isinstance(exc, DeaIcError):
                raise write_error(path, guard.error) from None
            raise
        h5.close()
        guard.close()
        check()


# ---------------------------------------------------------------------------------------------
# design.h5
# ---------------------------------------------------------------------------------------------
def write_design(path: str | Path, loaded: LoadedSpec, inputs: SpecIdentity, design: Design) -> Path:
    """Write ``design`` (designed or not) with its spec and identity to ``path`` atomically.

    Parameters
    ----------
    path : path of design.h5 (parent directories are created)
    loaded : LoadedSpec
        Its text and resolved values go to ``/spec``.
    inputs : SpecIdentity
        What the design was made from (:func:`dea_ic_cli.identity.spec_identity`).
    design : Design
        Result of :func:`~dea_ic_cli.design.synthesis.design_from_spec`, statics included; entries
        it lacks (K, P1, ... of an infeasible design) are not written and ``status`` says why.

    Returns
    -------
    Path written.
    """
    path = Path(path)
    obj = DesignFile(format=FORMAT_DESIGN, format_version=FORMAT_VERSION, provenance=provenance_now(),
                     spec=spec_record(loaded), inputs=inputs, design_sha256=content_sha256(design), design=design)
    with _h5_created(path) as (h5, _):
        mapper.write(h5, obj)
    log.info("wrote %s (%s)", path, design.status)
    return path


# ---------------------------------------------------------------------------------------------
# traces.h5
# ---------------------------------------------------------------------------------------------
@jit(nogil=True)
def shuffle_into(x: np.ndarray, stage: np.ndarray, fill: int) -> None:
    """Write samples ``x`` into a shuffled chunk from position ``fill``, in the stage's storage type.

    Parameters
    ----------
    x : (m,) float64
        Samples; m <= chunk length - ``fill``.
    stage : (itemsize, chunk length) uint8
        The chunk as HDF5's shuffle filter lays it out: row j holds byte j (little-endian order)
        of every element.  itemsize 8 stores float64, 4 stores float32 (``x`` rounded to the
        nearest float32, as a NumPy or HDF5 conversion rounds it).
    fill : int
        Elements of the chunk already written.
    """
    m = x.shape[0]
    if stage.shape[0] == 8:
        w64 = x.view(np.uint64)
        for i in range(m):
            w = w64[i]
            for j in range(8):
                stage[j, fill + i] = (w >> np.uint64(8 * j)) & np.uint64(0xFF)
    else:
        w32 = x.astype(np.float32).view(np.uint32)
        for i in range(m):
            w = w32[i]
            for j in range(4):
                stage[j, fill + i] = (w >> np.uint32(8 * j)) & np.uint32(0xFF)


@jit(nogil=True)
def _plane_stats(stage: np.ndarray) -> np.ndarray:
    """Per byte plane (row) of a shuffled chunk, on every PLANE_STATS_STRIDE-th byte: the entropy of
    the byte histogram (bits per byte) and the share of bytes equal to their predecessor.
    Returns (itemsize, 2)."""
    s, n = stage.shape
    out = np.empty((s, 2))
    counts = np.zeros(256, np.int64)
    for j in range(s):
        counts[:] = 0
        repeats = 0
        m = 0
        for i in range(1, n, PLANE_STATS_STRIDE):
            v = stage[j, i]
            counts[v] += 1
            m += 1
            if v == stage[j, i - 1]:
                repeats += 1
        h = 0.0
        for c in counts:
            if c > 0:
                q = c / m
                h -= q * math.log2(q)
        out[j, 0] = h
        out[j, 1] = repeats / max(m, 1)
    return out


def deflate_chunk(stage: np.ndarray) -> bytes:
    """The zlib stream of one shuffled chunk: what the dataset's deflate filter stores.

    Parameters
    ----------
    stage : (itemsize, chunk length) uint8, C-contiguous
        From :func:`shuffle_into` (the byte shuffle done, zeros past the last sample).

    Notes
    -----
    Any zlib stream of the shuffled bytes decodes the same, so the stream is built for speed, one
    byte plane (row) at a time: a plane that looks like noise (:data:`PLANE_STORE_ENTROPY_BITS`,
    :data:`PLANE_STORE_REPEAT_SHARE`: the low mantissa bytes of a noisy signal) goes in as stored
    blocks, the others are deflated with :data:`TRACE_DEFLATE_STRATEGY`; each plane's raw deflate
    stream ends byte-aligned (a sync flush), the last one final, behind the zlib header and before
    the Adler-32 of all the bytes (RFC 1950/1951).  zlib releases the GIL while it compresses, so
    this runs on worker threads alongside the simulation.
    """
    stats = _plane_stats(stage)
    parts = [ZLIB_HEADER]
    last = stage.shape[0] - 1
    for j in range(stage.shape[0]):
        noise = stats[j, 0] > PLANE_STORE_ENTROPY_BITS and stats[j, 1] < PLANE_STORE_REPEAT_SHARE
        z = zlib.compressobj(0 if noise else TRACE_DEFLATE_LEVEL, zlib.DEFLATED, -15, 8, TRACE_DEFLATE_STRATEGY)
        parts.append(z.compress(stage[j]))
        parts.append(z.flush(zlib.Z_FINISH if j == last else zlib.Z_SYNC_FLUSH))
    parts.append(zlib.adler32(stage).to_bytes(4, "big"))
    return b"".join(parts)


class H5TraceSink:
    """A :class:`~dea_ic_cli.sim.trace.TraceSink` appending runs to ``/runs/<mode>`` of an open file.

    ``begin`` creates ``time_s`` (float64) and one dataset per signal (``dtype``), chunked by
    ``chunk_samples``, resizable, byte-shuffled and gzip-compressed (``compression`` 'gzip') or
    plain (``compression`` 'none'), with the declared units.
    ``append`` writes the samples straight into one shuffled staging chunk per dataset
    (:func:`shuffle_into`, converting to ``dtype``); every full chunk is compressed on a worker
    thread (:func:`deflate_chunk`) and written, in order, by HDF5's direct chunk write, which skips
    the library's (single-threaded) filter pipeline; ``end`` writes the last, partial chunk
    (padded with the fill value 0, as HDF5 pads an edge chunk) and records the status.  The file
    holds the same samples as one written through the filter pipeline.  Uncompressed
    (``compression`` 'none'), each staging chunk holds the samples in ``dtype`` as HDF5 stores
    them and is written by a direct chunk write when it is full, on the calling thread: no
    shuffle, no worker.

    Memory use is bounded whatever the length of the run: one staging chunk per dataset plus at
    most ``TRACE_PENDING_ROWS`` chunks per dataset being compressed, reused chunk by chunk.

    Parameters
    ----------
    runs : h5py.Group
        The group the runs go to.
    dtype : float64 or float32
        Storage type of the signals.
    chunk_samples : int
        Chunk length of the datasets.
    check : callable, optional
        Called after each batch of writes; raises when the disk refused one.
    workers : int
        Compression threads; 1 compresses on the calling thread.
    compression : {'gzip', 'none'}
        Encoding of the datasets (:data:`TRACE_FILTERS`).
    """

    def __init__(self, runs: h5py.Group, dtype: Any = np.float64, chunk_samples: int = TRACE_CHUNK_SAMPLES,
                 check: Callable[[], None] | None = None, workers: int = TRACE_DEFLATE_WORKERS,
                 compression: str = "gzip"):
        self._runs = runs
        self._dtype = np.dtype(dtype)
        if self._dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"trace storage dtype {self._dtype} is not float64 or float32")
        if compression not in TRACE_FILTERS:
            raise ValueError(f"trace compression {compression!r} is not one of {', '.join(TRACE_FILTERS)}")
        self._compression = compression
        self._chunk = int(chunk_samples)
        self._check = check or (lambda: None)
        self._workers = max(int(workers), 1)
        self._group: h5py.Group | None = None
        self._names: tuple[str, ...] = ()
        self._datasets: list[h5py.Dataset] = []
        self._stage: list[np.ndarray] = []
        self._free: list[list[np.ndarray]] = []  # staging rows whose chunks are written, for reuse
        self._fill = 0
        self._chunk_start = 0
        self._pending: deque[tuple[int, list[Future[bytes]], list[np.ndarray]]] = deque()
        self._pool: ThreadPoolExecutor | None = None
        self.n_samples = 0

    def _create(self, group: h5py.Group, name: str, dtype: Any, meta: dict[str, Any]) -> h5py.Dataset:
        ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(self._chunk,),
                                  **TRACE_FILTERS[self._compression])
        for k, v in mapper.declaration_attrs(meta).items():
            ds.attrs[k] = v
        return ds

    def begin(self, mode: str, names: tuple[str, ...]) -> None:
        if mode in self._runs:
            raise ValueError(f"run {mode!r} is already stored")
        g = self._runs.create_group(mode, track_order=True)
        g.attrs["dataclass"] = Trace.__name__
        g.attrs["mode"] = mode
        datasets = [self._create(g, "time_s", np.float64, declaration(Trace, "time_s"))]
        sig = g.create_group("signals", track_order=True)
        sig.attrs["description"] = declaration(Trace, "signals")["description"]
        unknown = [n for n in names if n not in SIGNALS]
        if unknown:
            log.warning("signals without a SIGNALS entry are stored without units: %s", ", ".join(unknown))
        for n in names:
            unit, desc = SIGNALS.get(n, ("", ""))
            datasets.append(self._create(sig, n, self._dtype, {"units": unit, "description": desc}))
        self._group, self._names, self._datasets, self.n_samples = g, tuple(names), datasets, 0
        self._free = []
        self._stage = self._new_stage()
        self._fill = self._chunk_start = 0
        self._pending.clear()
        if self._workers > 1 and self._pool is None and self._compression == "gzip":
            self._pool = ThreadPoolExecutor(max_workers=self._workers, thread_name_prefix="traces-deflate")

    def _new_stage(self) -> list[np.ndarray]:
        if self._free:
            return self._free.pop()
        if self._compression == "none":  # the chunk as stored
            return [np.empty(self._chunk, dtype=ds.dtype) for ds in self._datasets]
        return [np.empty((ds.dtype.itemsize, self._chunk), dtype=np.uint8) for ds in self._datasets]

    def append(self, time_s: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        g = self._group
        if g is None:
            raise RuntimeError("append before begin")
        t = np.asarray(time_s, dtype=np.float64).reshape(-1)
        if set(columns) != set(self._names):
            raise ValueError(f"chunk has columns {sorted(columns)}, the run began with {sorted(self._names)}")
        for name in self._names:
            if np.size(columns[name]) != t.size:
                raise ValueError(f"chunk column {name!r} has {np.size(columns[name])} samples, time_s has {t.size}")
        m = t.size
        if m == 0:
            return
        data = [t] + [np.asarray(columns[n], dtype=np.float64).reshape(-1) for n in self._names]
        try:
            n1 = self.n_samples + m
            for ds in self._datasets:
                ds.resize((n1,))
            a = 0
            while a < m:
                take = min(self._chunk - self._fill, m - a)
                if self._compression == "none" and self._fill == 0 and take == self._chunk:
                    self._write_plain(self._chunk_start, [x[a:a + take] for x in data])  # a whole chunk
                    self._chunk_start += self._chunk
                    a += take
                    continue
                if self._compression == "none":  # float32: rounded to nearest, beyond its range inf, as HDF5 converts
                    with np.errstate(over="ignore"):
                        for stage, x in zip(self._stage, data, strict=True):
                            stage[self._fill:self._fill + take] = x[a:a + take]
                else:
                    for stage, x in zip(self._stage, data, strict=True):
                        shuffle_into(x[a:a + take], stage, self._fill)
                self._fill += take
                a += take
                if self._fill == self._chunk:
                    self._submit()
            self._write(block=False)
        except (OSError, RuntimeError):
            self._check()  # a write the disk refused: WriteError, not HDF5's consequence of it
            raise
        self._check()
        self.n_samples = n1

    def _submit(self) -> None:
        """Hand the staging chunks (full, or the padded last one) to the compressor; start new ones."""
        stage = self._stage
        if self._compression == "none":  # written now, the staging chunks are reused at once
            self._write_plain(self._chunk_start, stage)
            self._chunk_start += self._chunk
            self._fill = 0
            return
        if self._pool is None:
            futures = []
            for s in stage:
                fut: Future[bytes] = Future()
                fut.set_result(deflate_chunk(s))
                futures.append(fut)
        else:
            futures = [self._pool.submit(deflate_chunk, s) for s in stage]
        self._pending.append((self._chunk_start, futures, stage))
        self._chunk_start += self._chunk
        self._fill = 0
        self._write(block=False)
        self._stage = self._new_stage()

    def _write_plain(self, offset: int, chunks: list[np.ndarray]) -> None:
        """Write one whole uncompressed chunk per dataset at sample ``offset``: a float64 chunk
        straight from the samples (the runner hands over whole, aligned chunks: no copy), any
        other through a conversion to the dataset's type."""
        with np.errstate(over="ignore"):  # float32: beyond its range inf, as HDF5 converts
            for ds, x in zip(self._datasets, chunks, strict=True):
                ds.id.write_direct_chunk((offset,), np.ascontiguousarray(x, dtype=ds.dtype))

    def _write(self, block: bool) -> None:
        """Write the compressed chunks in order: those already done, all of them when ``block``,
        and always enough to leave at most ``TRACE_PENDING_ROWS`` chunks per dataset pending."""
        while self._pending and (block or len(self._pending) > TRACE_PENDING_ROWS
                                 or all(f.done() for f in self._pending[0][1])):
            offset, futures, stage = self._pending.popleft()
            for ds, fut in zip(self._datasets, futures, strict=True):
                ds.id.write_direct_chunk((offset,), fut.result())
            self._free.append(stage)

    def _close_pool(self) -> None:
        for _, futures, _ in self._pending:
            for fut in futures:
                fut.cancel()
        self._pending.clear()
        self._free = []
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def end(self, status: str, message: str) -> None:
        g = self._group
        if g is None:
            raise RuntimeError("end before begin")
        try:
            if status != "failed":
                try:
                    if self._fill:
                        for stage in self._stage:
                            stage[..., self._fill:] = 0  # HDF5's fill value, what it pads an edge chunk with
                        self._submit()
                    self._write(block=True)
                except (OSError, RuntimeError):
                    self._check()
                    raise
                self._check()
        finally:
            self._close_pool()
        g.attrs["status"] = str(status)
        g.attrs["message"] = str(message)
        self._group = None


class TracesWriter:
    """Write traces.h5 run by run; the file appears (atomically) only when the block succeeds.

    ::

        with TracesWriter(path, loaded, inputs, design_file) as w:
            sink = w.sink          # hand it to the runner: begin / append ... / end
            ...
            w.finish_run(trace, metrics)   # the run's remaining fields (rates, scheme, ...)
        # or, for a trace held in memory: w.add_run(trace, metrics)

    Parameters
    ----------
    path : path of traces.h5
    loaded : LoadedSpec
        The spec the runs use.
    inputs : SpecIdentity
        Its identity.
    design : Design
    design_sha256 : str
        Content hash of ``design`` (``DesignFile.design_sha256``).
    storage_dtype : {'float64', 'float32'}
        Precision of the stored signals.
    stale_chain : str
        Root attribute ``stale_chain``: how the spec differed from the design's ('' when it did not).
    storage_compression : {'gzip', 'none'}
        Encoding of the trace datasets (:data:`TRACE_FILTERS`).
    """

    def __init__(self, path: str | Path, loaded: LoadedSpec, inputs: SpecIdentity, design: Design,
                 design_sha256: str, storage_dtype: str = "float64", stale_chain: str = "",
                 storage_compression: str = "gzip"):
        if storage_dtype not in STORAGE_DTYPES:
            raise ValueError(f"storage_dtype {storage_dtype!r} is not one of {', '.join(STORAGE_DTYPES)}")
        if storage_compression not in TRACE_FILTERS:
            raise ValueError(f"storage_compression {storage_compression!r} is not one of {', '.join(TRACE_FILTERS)}")
        self.path = Path(path)
        self._obj = TracesFile(format=FORMAT_TRACES, format_version=FORMAT_VERSION, provenance=provenance_now(),
                               spec=spec_record(loaded), inputs=inputs, design_sha256=design_sha256,
                               storage_dtype=storage_dtype, storage_compression=storage_compression,
                               stale_chain=stale_chain, design=design, runs={}, metrics={})
        self._dtype = STORAGE_DTYPES[storage_dtype]
        self._stack = ExitStack()
        self._h5: h5py.File | None = None
        self.sink: H5TraceSink

    def __enter__(self) -> TracesWriter:
        self._stack = ExitStack()
        try:
            self._h5, check = self._stack.enter_context(_h5_created(self.path))
            _write_header(self._h5, self._obj, upto="runs")
            runs = self._h5.create_group("runs", track_order=True)
            runs.attrs["description"] = declaration(TracesFile, "runs")["description"]
            met = self._h5.create_group("metrics", track_order=True)
            met.attrs["description"] = declaration(TracesFile, "metrics")["description"]
            self.sink = H5TraceSink(runs, self._dtype, check=check, compression=self._obj.storage_compression)
        except BaseException as exc:
            if not self._stack.__exit__(type(exc), exc, exc.__traceback__):
                raise
        return self

    def __exit__(self, et, ev, tb) -> bool:
        self._h5 = None
        suppressed = self._stack.__exit__(et, ev, tb)
        if et is None:
            log.info("wrote %s", self.path)
        return bool(suppressed)

    def finish_run(self, trace: Trace, metrics: Metrics | None) -> None:
        """Store the fields of ``trace`` other than its samples (streamed through :attr:`sink`)
        and its ``metrics`` (None: a run without metrics)."""
        assert self._h5 is not None, "finish_run outside the with block"
        mapper.write(self._h5["runs"][trace.mode], trace, skip=("time_s", "signals"))
        if metrics is not None:
            mapper.write(self._h5["metrics"].create_group(trace.mode, track_order=True), metrics)

    def add_run(self, trace: Trace, metrics: Metrics | None) -> None:
        """Store an in-memory ``trace`` (fed to the sink as one chunk) and its metrics."""
        emit(trace, self.sink)
        self.finish_run(trace, metrics)


def write_traces(path: str | Path, loaded: LoadedSpec, inputs: SpecIdentity, design: Design, design_sha256: str,
                 traces: dict[str, Trace], metrics: dict[str, Metrics], storage_dtype: str = "float64",
                 storage_compression: str = "gzip") -> Path:
    """Write in-memory runs to traces.h5 atomically (see :class:`TracesWriter`)."""
    with TracesWriter(path, loaded, inputs, design, design_sha256, storage_dtype,
                      storage_compression=storage_compression) as w:
        for mode, tr in traces.items():
            w.add_run(tr, metrics.get(mode))
    return Path(path)


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
@contextmanager
def _open(path: str | Path, fmt: str) -> Iterator[h5py.File]:
    """Open a result file of format ``fmt`` for reading; every problem with it, inside the block
    too, becomes a one-line ResultFileError naming the file (and the entry, where known)."""
    path = Path(path)
    if not path.exists():
        raise ResultFileError(f"{path}: no such file")
    if not path.is_file():
        raise ResultFileError(f"{path}: not a file")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise ResultFileError(f"{path}: not an HDF5 file, or a damaged one ({mapper._first_line(exc)})") from None
    with h5:
        try:
            _check_format(h5, path, fmt)
            yield h5
        except ResultFileError:
            raise
        except mapper.MappingError as exc:
            raise ResultFileError(f"{path}: {exc}") from None
        except mapper.READ_ERRORS as exc:
            raise ResultFileError(f"{path}: unreadable entry ({mapper._first_line(exc)})") from None


def _check_format(h5: h5py.File, path: Path, fmt: str) -> None:
    if "format" not in h5.attrs:
        raise ResultFileError(f"{path}: attribute /format is missing (not a dea-ic results file)")
    got = mapper._read_scalar(h5.attrs["format"], str, "/format")
    if got == "dea-ic/simulation":
        raise ResultFileError(f"{path}: a simulation.h5 of results format 1; dea-ic now writes traces.h5 "
                              f"only: rerun 'dea-ic simulate'")
    if got != fmt:
        raise ResultFileError(f"{path}: format is {got!r}, expected {fmt!r}")
    if "format_version" not in h5.attrs:
        raise ResultFileError(f"{path}: attribute /format_version is missing")
    version = mapper.read_int(h5.attrs["format_version"], "/format_version")
    if version < FORMAT_VERSION:
        step = "design SPEC" if fmt == FORMAT_DESIGN else "simulate"
        raise ResultFileError(f"{path}: results format {version} (written by an older dea-ic) is not read by "
                              f"this version (format {FORMAT_VERSION}); rerun 'dea-ic {step}'")
    if version > FORMAT_VERSION:
        raise ResultFileError(f"{path}: format_version {version} is newer than this dea-ic reads "
                              f"({FORMAT_VERSION}); update dea-ic")


def _check_design(path: Path, spec: SpecRecord, design: Design, design_sha256: str, step: str = "design") -> None:
    """ResultFileError for a stored spec text or design that is inconsistent or does not match its hash."""
    if sha256_text(spec.text) != spec.text_sha256:
        raise ResultFileError(f"{path}: /spec/text does not match /spec/text_sha256 (damaged file); rerun 'dea-ic {step}'")
    findings = structural_findings(design)
    if findings:
        f = findings[0]
        more = f" (and {len(findings) - 1} more problems)" if len(findings) > 1 else ""
        raise ResultFileError(f"{path}: /design/{f.entry} {f.message}{more}; rerun 'dea-ic {step}'")
    if content_sha256(design) != design_sha256:
        raise ResultFileError(f"{path}: the stored design does not match its content hash /design_sha256 (damaged "
                              f"file); rerun 'dea-ic {step}'")


@contextmanager
def _written_by_other_code(path: Path, step: str) -> Iterator[None]:
    """A file that does not read, written by other code than this (its /inputs/code_version), says so.

    Within one format version, a later dea-ic may store more (or other) entries, which an older file
    lacks or whose content hash no longer covers them; "damaged" would mislead there.  A file
    written by this very code keeps the original message.
    """
    try:
        yield
    except ResultFileError as exc:
        try:
            with h5py.File(path, "r") as h5:
                written_by = h5["inputs"].attrs["code_version"]
            written_by = written_by.decode() if isinstance(written_by, bytes) else str(written_by)
        except (OSError, KeyError, TypeError, ValueError):  # no recorded code version: the original error stands
            raise exc from None
        if written_by == code_version():
            raise
        raise ResultFileError(f"{path}: written by dea-ic {written_by}, not readable by this one "
                              f"({code_version()}): {str(exc).removeprefix(f'{path}: ')}; rerun "
                              f"'dea-ic {step}'") from None


def read_design(path: str | Path) -> DesignFile:
    """Read a design.h5 written by :func:`write_design` into a :class:`DesignFile`.

    Raises
    ------
    ResultFileError
        Missing file, not HDF5, another format or version, a required entry absent or of the
        wrong type or shape, a design that is not internally consistent, or values that no longer
        match their recorded content hash (a damaged file).
    """
    path = Path(path)
    with _written_by_other_code(path, "design SPEC"):
        with _open(path, FORMAT_DESIGN) as h5:
            df = mapper.read(h5, DesignFile, extra=dict(path=path, file_sha256=file_sha256(path)))
        _check_design(path, df.spec, df.design, df.design_sha256)
    return df


def _check_runs(path: Path, tf: TracesFile) -> None:
    if not tf.runs:
        raise ResultFileError(f"{path}: /runs holds no run; rerun 'dea-ic simulate'")
    for mode, run in tf.runs.items():
        where = f"{path}: /runs/{mode}"
        if run.mode != mode:
            raise ResultFileError(f"{where} says it is run {run.mode!r}; rerun 'dea-ic simulate'")
        t = run.time_s
        if t.size == 0:
            raise ResultFileError(f"{where}/time_s holds no sample; rerun 'dea-ic simulate'")
        if t.dtype.kind not in "fiu" or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
            raise ResultFileError(f"{where}/time_s is not a finite, increasing time axis; rerun 'dea-ic simulate'")
    for mode in tf.metrics:
        if mode not in tf.runs:
            raise ResultFileError(f"{path}: /metrics/{mode} belongs to no run in /runs; rerun 'dea-ic simulate'")


def read_traces(path: str | Path) -> TracesFile:
    """Read a traces.h5 written by :class:`TracesWriter` (every run, every signal).

    Raises
    ------
    ResultFileError
        As :func:`read_design` for the file and the design it holds; also a run without samples,
        with a signal missing or shorter than its time axis, or a time axis that is not increasing.
    """
    path = Path(path)
    with _written_by_other_code(path, "simulate"):
        with _open(path, FORMAT_TRACES) as h5:
            tf = mapper.read(h5, TracesFile, extra=dict(path=path, file_sha256=file_sha256(path)))
        _check_design(path, tf.spec, tf.design, tf.design_sha256, step="simulate")
        _check_runs(path, tf)
    return tf


def read_metrics(path: str | Path) -> dict[str, Metrics]:
    """Only the metrics of a traces.h5 (no signal is loaded)."""
    path = Path(path)
    with _open(path, FORMAT_TRACES) as h5:
        if "metrics" not in h5:
            raise mapper.MappingError("missing /metrics")
        g = mapper._subgroup(h5, "metrics", "/metrics")
        return {mode: mapper.read(mapper._subgroup(g, mode, f"/metrics/{mode}"), Metrics) for mode in g}


# ---------------------------------------------------------------------------------------------
# docs/hdf5.md
# ---------------------------------------------------------------------------------------------
def _markdown_table(rows: list[mapper.Row], drop_prefix: str = "") -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    out = ["| path | stored as | shape | units | eq. | description |", "|---|---|---|---|---|---|"]
    for r in rows:
        if drop_prefix and r.path.startswith(drop_prefix):
            continue
        opt = " *opt*" if r.optional else ""
        out.append(f"| `{cell('/' + r.path)}`{opt} | {cell(r.kind)} | {cell(r.shape)} | {cell(r.units)} | {cell(r.equation)} "
                   f"| {cell(r.description)} |")
    return "\n".join(out) + "\n"


def layout_markdown() -> str:
    """The generated tables of docs/hdf5.md: every group, dataset and attribute of both files,
    from the field declarations (``make docs`` writes them; a test checks the drift)."""
    design = mapper.layout(DesignFile, "", LAYOUT_KEYS)
    traces = mapper.layout(TracesFile, "", LAYOUT_KEYS)
    return ("### design.h5 (`format = \"dea-ic/design\"`)\n\n" + _markdown_table(design)
            + "\n### traces.h5 (`format = \"dea-ic/traces\"`)\n\n"
            + "`/design` and everything under it is laid out as in design.h5 (the design the runs used).\n\n"
            + _markdown_table(traces, drop_prefix="design/"))
