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
stays untouched.  Reading a missing, corrupt, foreign or older-format file raises
:class:`~dea_ic_cli.errors.ResultFileError` with a one-line message naming the file.
"""

from __future__ import annotations

import importlib.metadata
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..declare import declaration, declared
from ..design.synthesis import Design
from ..errors import ResultFileError
from ..identity import SpecIdentity, content_sha256, file_sha256, resolved_spec_json, sha256_text
from ..sim.trace import SIGNALS, Metrics, Trace, emit
from ..spec import LoadedSpec
from ..workspace import atomic_output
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
        "-", "the spec values after defaults, canonical JSON (what SpecIdentity hashes)"))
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
    with atomic_output(path) as tmp, h5py.File(tmp, "w", track_order=True) as h5:
        mapper.write(h5, obj)
    log.info("wrote %s (%s)", path, design.status)
    return path


# ---------------------------------------------------------------------------------------------
# traces.h5
# ---------------------------------------------------------------------------------------------
class H5TraceSink:
    """A :class:`~dea_ic_cli.sim.trace.TraceSink` appending runs to ``/runs/<mode>`` of an open file.

    ``begin`` creates ``time_s`` (float64) and one dataset per signal (``dtype``), chunked by
    :data:`TRACE_CHUNK_SAMPLES`, resizable and gzip-compressed, with the declared units;
    ``append`` extends them by one chunk of samples; ``end`` records the status.  Memory use is
    one chunk, whatever the length of the run.
    """

    def __init__(self, runs: h5py.Group, dtype: Any = np.float64, chunk_samples: int = TRACE_CHUNK_SAMPLES):
        self._runs = runs
        self._dtype = np.dtype(dtype)
        self._chunk = int(chunk_samples)
        self._group: h5py.Group | None = None
        self._names: tuple[str, ...] = ()
        self.n_samples = 0

    def _create(self, group: h5py.Group, name: str, dtype: Any, meta: dict[str, Any]) -> None:
        ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(self._chunk,),
                                  **mapper.COMPRESSION)
        for k, v in mapper.declaration_attrs(meta).items():
            ds.attrs[k] = v

    def begin(self, mode: str, names: tuple[str, ...]) -> None:
        if mode in self._runs:
            raise ValueError(f"run {mode!r} is already stored")
        g = self._runs.create_group(mode, track_order=True)
        g.attrs["dataclass"] = Trace.__name__
        g.attrs["mode"] = mode
        self._create(g, "time_s", np.float64, declaration(Trace, "time_s"))
        sig = g.create_group("signals", track_order=True)
        sig.attrs["description"] = declaration(Trace, "signals")["description"]
        unknown = [n for n in names if n not in SIGNALS]
        if unknown:
            log.warning("signals without a SIGNALS entry are stored without units: %s", ", ".join(unknown))
        for n in names:
            unit, desc = SIGNALS.get(n, ("", ""))
            self._create(sig, n, self._dtype, {"units": unit, "description": desc})
        self._group, self._names, self.n_samples = g, tuple(names), 0

    def append(self, time_s: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        g = self._group
        if g is None:
            raise RuntimeError("append before begin")
        t = np.asarray(time_s, dtype=np.float64).reshape(-1)
        n0, n1 = self.n_samples, self.n_samples + t.size
        if set(columns) != set(self._names):
            raise ValueError(f"chunk has columns {sorted(columns)}, the run began with {sorted(self._names)}")
        for name, data, target in [("time_s", t, g["time_s"])] + [(n, columns[n], g["signals"][n]) for n in self._names]:
            arr = np.asarray(data).reshape(-1)
            if arr.size != t.size:
                raise ValueError(f"chunk column {name!r} has {arr.size} samples, time_s has {t.size}")
            target.resize((n1,))
            target[n0:n1] = arr
        self.n_samples = n1

    def end(self, status: str, message: str) -> None:
        g = self._group
        if g is None:
            raise RuntimeError("end before begin")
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
    """

    def __init__(self, path: str | Path, loaded: LoadedSpec, inputs: SpecIdentity, design: Design,
                 design_sha256: str, storage_dtype: str = "float64", stale_chain: str = ""):
        if storage_dtype not in STORAGE_DTYPES:
            raise ValueError(f"storage_dtype {storage_dtype!r} is not one of {', '.join(STORAGE_DTYPES)}")
        self.path = Path(path)
        self._obj = TracesFile(format=FORMAT_TRACES, format_version=FORMAT_VERSION, provenance=provenance_now(),
                               spec=spec_record(loaded), inputs=inputs, design_sha256=design_sha256,
                               storage_dtype=storage_dtype, stale_chain=stale_chain, design=design, runs={},
                               metrics={})
        self._dtype = STORAGE_DTYPES[storage_dtype]
        self._atomic: Any = None
        self._h5: h5py.File | None = None
        self.sink: H5TraceSink

    def __enter__(self) -> TracesWriter:
        self._atomic = atomic_output(self.path)
        tmp = self._atomic.__enter__()
        try:
            self._h5 = h5py.File(tmp, "w", track_order=True)
            _write_header(self._h5, self._obj, upto="runs")
            runs = self._h5.create_group("runs", track_order=True)
            runs.attrs["description"] = declaration(TracesFile, "runs")["description"]
            met = self._h5.create_group("metrics", track_order=True)
            met.attrs["description"] = declaration(TracesFile, "metrics")["description"]
            self.sink = H5TraceSink(runs, self._dtype)
        except BaseException as exc:
            self._close()
            self._atomic.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def _close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None

    def __exit__(self, et, ev, tb) -> bool:
        self._close()
        if et is None:
            self._atomic.__exit__(None, None, None)
            log.info("wrote %s", self.path)
        else:
            try:
                self._atomic.__exit__(et, ev, tb)
            except BaseException as exc:
                if exc is not ev:
                    raise
        return False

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
                 traces: dict[str, Trace], metrics: dict[str, Metrics], storage_dtype: str = "float64") -> Path:
    """Write in-memory runs to traces.h5 atomically (see :class:`TracesWriter`)."""
    with TracesWriter(path, loaded, inputs, design, design_sha256, storage_dtype) as w:
        for mode, tr in traces.items():
            w.add_run(tr, metrics.get(mode))
    return Path(path)


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
@contextmanager
def _open(path: str | Path, fmt: str) -> Iterator[h5py.File]:
    path = Path(path)
    if not path.exists():
        raise ResultFileError(f"{path}: no such file")
    try:
        h5 = h5py.File(path, "r")
    except OSError:
        raise ResultFileError(f"{path}: not an HDF5 file (or corrupt)") from None
    with h5:
        got = mapper._text(h5.attrs.get("format", ""))
        if got == "dea-ic/simulation":
            raise ResultFileError(f"{path}: a simulation.h5 of results format 1; dea-ic now writes traces.h5 "
                                  f"only: rerun 'dea-ic simulate'")
        if got != fmt:
            raise ResultFileError(f"{path}: format is {got or 'missing'!r}, expected {fmt!r}")
        version = int(h5.attrs.get("format_version", 0))
        if version < FORMAT_VERSION:
            step = "design SPEC" if fmt == FORMAT_DESIGN else "simulate"
            raise ResultFileError(f"{path}: results format {version} (written by an older dea-ic) is not read by "
                                  f"this version (format {FORMAT_VERSION}); rerun 'dea-ic {step}'")
        if version > FORMAT_VERSION:
            raise ResultFileError(f"{path}: format_version {version} is newer than this dea-ic reads "
                                  f"({FORMAT_VERSION}); update dea-ic")
        try:
            yield h5
        except ResultFileError:
            raise
        except (KeyError, ValueError, TypeError, OSError) as exc:  # MappingError is a ValueError
            raise ResultFileError(f"{path}: unreadable entry ({exc})") from None


def read_design(path: str | Path) -> DesignFile:
    """Read a design.h5 written by :func:`write_design` into a :class:`DesignFile`.

    Raises
    ------
    ResultFileError
        Missing file, not HDF5, another format or version, a required entry absent, or values that
        no longer match their recorded content hash (a damaged file).
    """
    path = Path(path)
    with _open(path, FORMAT_DESIGN) as h5:
        df = mapper.read(h5, DesignFile, extra=dict(path=path, file_sha256=file_sha256(path)))
    if content_sha256(df.design) != df.design_sha256:
        raise ResultFileError(f"{path}: the stored design does not match its content hash (damaged file); "
                              f"rerun 'dea-ic design'")
    return df


def read_traces(path: str | Path) -> TracesFile:
    """Read a traces.h5 written by :class:`TracesWriter` (every run, every signal)."""
    path = Path(path)
    with _open(path, FORMAT_TRACES) as h5:
        return mapper.read(h5, TracesFile, extra=dict(path=path, file_sha256=file_sha256(path)))


def read_metrics(path: str | Path) -> dict[str, Metrics]:
    """Only the metrics of a traces.h5 (no signal is loaded)."""
    path = Path(path)
    with _open(path, FORMAT_TRACES) as h5:
        g = h5["metrics"]
        return {mode: mapper.read(g[mode], Metrics) for mode in g}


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
