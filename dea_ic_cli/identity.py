"""Identity of results by content, and the one place that decides whether a result is stale.

Identities
----------
* A spec's identity (:class:`SpecIdentity`) is the SHA-256 of its values after defaults (a
  canonical JSON of the :class:`~dea_ic_cli.spec.Spec` dataclass, not the YAML text, so a comment
  or a reordering does not change it; without the keys that only choose how traces.h5 encodes
  its samples, :data:`ENCODING_KEYS`), the SHA-256 of the force CSV file when the spec uses one,
  and the code version.  ``design_key`` combines the three: a design made from the same key is
  the same design.
* A design's content hash (:func:`content_sha256` of the :class:`~dea_ic_cli.design.synthesis.Design`)
  covers every stored value except the wall-clock ones (fields declared ``volatile``), so
  re-designing identical inputs gives the same hash, whatever the file's creation time.
* A simulation's key (:func:`simulation_key`) is the spec identity it ran with plus the content
  hash of the design it ran against and the encoding of its traces.h5; the report's key (:func:`report_key`) is the simulation's.

Staleness
---------
:func:`spec_changes` says how a spec differs from the one a result was made from;
:func:`check_design_for_spec` and :func:`check_traces_for_design` apply the CLI's policy (refuse
unless ``--force``); :func:`step_is_current` / :func:`record_step` keep ``manifest.json`` in each
results folder: per step (design, simulate, report) the key it was made from and the SHA-256 of
the bytes of each output, so that ``batch`` reruns a step whose inputs changed or whose outputs
are missing or damaged (a truncated traces.h5, an overwritten PNG).

Pure Python and JSON: no file formats beyond the manifest.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from .declare import declared
from .errors import ResultFileError, SpecError, StaleResultError
from .spec import YAML_KEY, LoadedSpec, Spec
from .workspace import atomic_write_text

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "dea-ic/manifest"
MANIFEST_VERSION = 1
STEPS = ("design", "simulate", "report", "report.design", "report.runs", "simulate.worst-case", "report.worst-case")
"""The steps of the manifest; ``report.design`` and ``report.runs`` are the two figure sets of
``report`` (each redrawn only when its own inputs changed)."""


# ---------------------------------------------------------------------------------------------
# Hashing
# ---------------------------------------------------------------------------------------------
def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of the bytes of ``path``; ResultFileError if it cannot be read."""
    path = Path(path)
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except FileNotFoundError:
        raise ResultFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise ResultFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return h.hexdigest()


def _feed(h: Any, obj: Any) -> None:
    """Feed a canonical, type-tagged serialisation of ``obj`` to the hash ``h``."""
    if obj is None:
        h.update(b"N;")
    elif isinstance(obj, Enum):
        _feed(h, obj.value)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"D{type(obj).__name__}{{".encode())
        for f in dataclasses.fields(obj):
            if f.metadata.get("volatile") or f.metadata.get("stored") is False:
                continue
            h.update(f"{f.name}=".encode())
            _feed(h, getattr(obj, f.name))
        h.update(b"}")
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype.kind in "OUS":
            _feed(h, tuple(str(x) for x in a.ravel()))
            h.update(repr(a.shape).encode())
            return
        h.update(f"A{a.dtype.str}{a.shape};".encode())
        h.update(a.tobytes())
    elif isinstance(obj, (bool, np.bool_)):
        h.update(b"b1;" if obj else b"b0;")
    elif isinstance(obj, (int, np.integer)):
        h.update(f"i{int(obj)};".encode())
    elif isinstance(obj, (float, np.floating)):
        h.update(f"f{float(obj).hex()};".encode())
    elif isinstance(obj, str):
        b = obj.encode("utf-8")
        h.update(f"s{len(b)}:".encode() + b)
    elif isinstance(obj, (tuple, list)):
        h.update(f"T{len(obj)}[".encode())
        for x in obj:
            _feed(h, x)
        h.update(b"]")
    elif isinstance(obj, dict):
        h.update(f"M{len(obj)}{{".encode())
        for k in sorted(obj):
            _feed(h, str(k))
            _feed(h, obj[k])
        h.update(b"}")
    else:
        raise TypeError(f"content_sha256: cannot hash a {type(obj).__name__}")


def content_sha256(obj: Any) -> str:
    """SHA-256 of the values of a (nested) dataclass, leaving out fields declared ``volatile``.

    Arrays are hashed with their dtype and shape, floats exactly (``float.hex``), so a value read
    back from a file hashes like the one written.
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Spec identity
# ---------------------------------------------------------------------------------------------
def resolved_spec(spec: Spec) -> dict[str, Any]:
    """The spec's values after defaults as plain JSON types, keyed by their YAML names."""
    def conv(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            return {YAML_KEY.get(f.name, f.name): conv(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        if isinstance(obj, (tuple, list)):
            return [conv(x) for x in obj]
        return obj
    return conv(spec)


def resolved_spec_json(spec: Spec) -> str:
    """Canonical JSON of :func:`resolved_spec` (sorted keys, no spaces): what is stored."""
    return json.dumps(resolved_spec(spec), sort_keys=True, separators=(",", ":"), allow_nan=False)


ENCODING_KEYS: tuple[tuple[str, str], ...] = (("simulation", "storage_compression"),)
"""Spec keys (section, key) that choose how traces.h5 encodes its samples, not which samples it
holds: gzip and none store the same values bit for bit.  They are left out of the spec's identity
(a design, a study sample or a stored run made with one is current for the other) and enter the
:func:`simulation_key` instead, so that ``batch`` rewrites traces.h5 when one changes.
``simulation.storage_dtype`` is not one of them: float32 rounds the stored values."""


def identity_spec_json(spec: Spec) -> str:
    """Canonical JSON of the spec values that make its identity: :func:`resolved_spec_json`
    without the :data:`ENCODING_KEYS` (what ``values_sha256`` hashes)."""
    values = resolved_spec(spec)
    for section, key in ENCODING_KEYS:
        values[section].pop(key)
    return json.dumps(values, sort_keys=True, separators=(",", ":"), allow_nan=False)


def force_csv_path(loaded: LoadedSpec) -> Path | None:
    """The force CSV file a spec reads (resolved against the spec's folder), None if it reads none."""
    f = loaded.spec.force
    if f.kind != "csv":
        return None
    p = Path(f.path)
    if not p.is_absolute() and loaded.path is not None:
        p = loaded.path.parent / p
    return p


@dataclass(frozen=True)
class SpecIdentity:
    """What a result was made from, by content (see the module docstring)."""

    values_sha256: str = field(metadata=declared(
        "-", "SHA-256 of the spec values after defaults (canonical JSON of the Spec dataclass; comments and "
        "formatting of the YAML do not enter, nor simulation.storage_compression, which only encodes traces.h5)"))
    force_csv_sha256: str = field(metadata=declared(
        "-", "SHA-256 of the bytes of the force CSV file ('' when the force is not read from a file)"))
    code_version: str = field(metadata=declared("-", "dea-ic version + hash of its source files"))

    @property
    def design_key(self) -> str:
        """SHA-256 combining the three: equal keys give the same design."""
        return sha256_text(f"design|{self.values_sha256}|{self.force_csv_sha256}|{self.code_version}")


def spec_identity(loaded: LoadedSpec, code_version: str | None = None) -> SpecIdentity:
    """The identity of a parsed spec, reading its force CSV if it has one.

    Raises
    ------
    SpecError
        The spec names a force CSV file that cannot be read.
    """
    from .provenance import code_version as current_code_version

    csv = force_csv_path(loaded)
    csv_sha = ""
    if csv is not None:
        try:
            csv_sha = file_sha256(csv)
        except ResultFileError as exc:
            raise SpecError(f"force.path: {loaded.spec.force.path!r}: {exc}") from None
    return SpecIdentity(values_sha256=sha256_text(identity_spec_json(loaded.spec)), force_csv_sha256=csv_sha,
                        code_version=code_version if code_version is not None else current_code_version())


def simulation_key(inputs: SpecIdentity, design_sha256: str, modes: Iterable[str], compression: str) -> str:
    """Identity of a simulation: the spec it runs (values, CSV, code), the content of the design
    it runs against, the modes run (``simulate --mode`` may run fewer than the spec lists) and the
    encoding of traces.h5 (``simulation.storage_compression``, one of the :data:`ENCODING_KEYS`)."""
    return sha256_text(f"simulation|{inputs.design_key}|{design_sha256}|{','.join(modes)}|{compression}")


def report_key(design_sha256: str, simulation: str) -> str:
    """Identity of the figures: the design they show (design.h5) and the simulation they draw."""
    return sha256_text(f"report|{design_sha256}|{simulation}")


def figure_set_key(figure_set: str, source: str, style: str, code: str) -> str:
    """Identity of one set of figures: what it is drawn from (the design's content hash for the
    design figures, :func:`report_key` for the run figures), the file format and size, and the code
    version that draws it."""
    return sha256_text(f"figures|{figure_set}|{source}|{style}|{code}")


# ---------------------------------------------------------------------------------------------
# Staleness
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Change:
    """One way a current input differs from the one a result was made from.

    ``kind`` is 'spec' (the values), 'force_csv' (the CSV file's content) or 'code' (the code
    version); the CLI refuses stale results for 'spec' and 'force_csv' (``blocking``) and only
    notes a different code version.
    """

    kind: str
    message: str

    @property
    def blocking(self) -> bool:
        return self.kind != "code"


def spec_changes(current: SpecIdentity, recorded: SpecIdentity) -> list[Change]:
    """How the current inputs differ from the recorded ones (empty: the same)."""
    out = []
    if current.values_sha256 != recorded.values_sha256:
        out.append(Change("spec", f"spec values {current.values_sha256[:12]}, result made from "
                                  f"{recorded.values_sha256[:12]}"))
    if current.force_csv_sha256 != recorded.force_csv_sha256:
        out.append(Change("force_csv", "the force CSV file changed" if current.force_csv_sha256 and
                          recorded.force_csv_sha256 else "the force CSV file was added or removed"))
    if current.code_version != recorded.code_version:
        out.append(Change("code", f"made by code version {recorded.code_version}, this is {current.code_version}"))
    return out


def check_design_for_spec(current: SpecIdentity, recorded: SpecIdentity, spec_label: str,
                          force: bool) -> list[str]:
    """Notes for a design used with the current spec; StaleResultError if the spec or its CSV
    changed after the design, unless ``force``.

    Parameters
    ----------
    current : identity of the spec as it is now
    recorded : identity the design was made from (``DesignFile.inputs``)
    spec_label : spec path or name, for the messages
    """
    changes = spec_changes(current, recorded)
    blocking = [c for c in changes if c.blocking]
    notes = [f"{spec_label}: design {c.message}" for c in changes if not c.blocking]
    if blocking:
        what = "; ".join(c.message for c in blocking)
        msg = f"spec {spec_label} changed after its design ({what})"
        if not force:
            raise StaleResultError(f"{msg}: rerun 'dea-ic design {spec_label}', or pass --force to use the old design")
        notes.append(msg + "; continuing because of --force")
    return notes


def check_traces_for_design(name: str, design_file: Any, traces_file: Any, force: bool) -> list[str]:
    """Notes for reporting ``traces_file`` with ``design_file``; StaleResultError unless ``force``
    when the runs were made against another design or with another spec.

    Both arguments need ``inputs`` (:class:`SpecIdentity`) and ``design_sha256`` (content hash).
    """
    problems = []
    if traces_file.design_sha256 != design_file.design_sha256:
        problems.append(f"{name}: the design changed after its simulation (the runs used design "
                        f"{traces_file.design_sha256[:12]}, design.h5 holds {design_file.design_sha256[:12]})")
    elif traces_file.inputs.values_sha256 != design_file.inputs.values_sha256 or \
            traces_file.inputs.force_csv_sha256 != design_file.inputs.force_csv_sha256:
        problems.append(f"{name}: the simulation was run with a different spec than its design (simulate --force)")
    if problems and not force:
        raise StaleResultError(f"{problems[0]}: rerun 'dea-ic simulate', or pass --force")
    return [p + "; continuing because of --force" for p in problems]


# ---------------------------------------------------------------------------------------------
# manifest.json: what each step was made from and the bytes it wrote
# ---------------------------------------------------------------------------------------------
def _manifest_path(results_dir: Path) -> Path:
    return Path(results_dir) / MANIFEST_FILE


def read_manifest(results_dir: Path) -> dict[str, Any]:
    """The manifest's steps ({} when it is missing or unreadable: nothing counts as up to date)."""
    p = _manifest_path(results_dir)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        return {}
    steps = data.get("steps")
    return steps if isinstance(steps, dict) else {}


def record_step(results_dir: Path, step: str, key: str, outputs: Iterable[Path]) -> None:
    """Record that ``step`` made ``outputs`` (paths inside ``results_dir``) from ``key``.

    The SHA-256 of each output's bytes is taken now; the manifest is rewritten atomically.
    """
    if step not in STEPS:
        raise ValueError(f"unknown step {step!r}")
    results_dir = Path(results_dir)
    files = {Path(p).resolve().relative_to(results_dir.resolve()).as_posix(): file_sha256(p) for p in outputs}
    steps = read_manifest(results_dir)
    steps[step] = {"key": key, "outputs": files}
    text = json.dumps({"format": MANIFEST_FORMAT, "format_version": MANIFEST_VERSION, "steps": steps},
                      indent=1, sort_keys=True) + "\n"
    atomic_write_text(_manifest_path(results_dir), text)


def step_is_current(results_dir: Path, step: str, key: str) -> str | None:
    """None when ``step`` was made from ``key`` and every output it recorded is there with the
    same bytes; otherwise why not (one line)."""
    rec = read_manifest(Path(results_dir)).get(step)
    if not isinstance(rec, dict) or not isinstance(rec.get("outputs"), dict):
        return f"{step}: no record in {MANIFEST_FILE}"
    if rec.get("key") != key:
        return f"{step}: inputs changed"
    if not rec["outputs"]:
        return f"{step}: no outputs recorded"
    for rel, sha in rec["outputs"].items():
        p = Path(results_dir) / rel
        if not p.exists():
            return f"{step}: {rel} is missing"
        try:
            if file_sha256(p) != sha:
                return f"{step}: {rel} differs from what was written (damaged or replaced)"
        except ResultFileError as exc:
            return f"{step}: {exc}"
    return None


def recorded_outputs(results_dir: Path, step: str) -> list[Path]:
    """The files ``step`` recorded as its outputs in the manifest, in the order recorded
    (for 'design': design.h5, or design.failed.h5 when the design failed); [] without a record."""
    rec = read_manifest(Path(results_dir)).get(step)
    outputs = rec.get("outputs") if isinstance(rec, dict) else None
    return [Path(results_dir) / rel for rel in outputs] if isinstance(outputs, dict) else []
