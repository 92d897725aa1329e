"""Damaged result files: a table of mutations of a real design.h5 and traces.h5 (made by the CLI
from a small spec), each run through the commands that read it.

Every damaged file that can still be opened must give its documented exit code (6 for a
malformed or damaged file; 3 or 4 where the file is well formed but says the design is not a
verified one, or holds a K its certificate does not back), one ``error:`` line naming the file
and, where there is one, the entry; never a traceback, never exit 1.  ``report`` must refuse a
damaged traces.h5 before it rewrites any figure.

Mutations are made with plain h5py (delete, retype, reshape, NaN, wrong attribute types, links)
or on the bytes (truncation, overwritten data and superblock).  "rehash" marks mutations after
which the content hash ``/design_sha256`` is recomputed, so that the checks behind the hash are
reached (a file edited consistently rather than damaged at random).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import COMPLETE_SPEC, run_cli

from dea_ic_cli.identity import content_sha256
from dea_ic_cli.io import mapper
from dea_ic_cli.io.hdf5 import DesignFile

pytestmark = pytest.mark.slow

SPEC = COMPLETE_SPEC

DESIGN, TRACES = "results/q/design.h5", "results/q/traces.h5"


# -- mutations ------------------------------------------------------------------------------------
Mutation = Callable[[Path], None]


def on_h5(fn: Callable[[h5py.File], None], rehash: bool = False) -> Mutation:
    def apply(path: Path) -> None:
        with h5py.File(path, "a") as f:
            fn(f)
            if rehash:  # recompute the content hash of /design from what the file now holds
                df = mapper.read(f, DesignFile, extra=dict(path=path, file_sha256=""))
                f.attrs["design_sha256"] = content_sha256(df.design)
    return apply


def delete(p: str, **kw) -> Mutation:
    return on_h5(lambda f: f.__delitem__(p), **kw)


def replace(p: str, data, **kw) -> Mutation:
    """Dataset ``p`` replaced by ``data`` (keeping its attributes)."""
    def fn(f):
        attrs = dict(f[p].attrs)
        del f[p]
        ds = f.create_dataset(p, data=data)
        for k, v in attrs.items():
            ds.attrs[k] = v
    return on_h5(fn, **kw)


def transform(p: str, fn_data: Callable[[np.ndarray], np.ndarray], **kw) -> Mutation:
    def fn(f):
        data = fn_data(np.asarray(f[p][()]))
        attrs = dict(f[p].attrs)
        del f[p]
        ds = f.create_dataset(p, data=data)
        for k, v in attrs.items():
            ds.attrs[k] = v
    return on_h5(fn, **kw)


def set_attr(p: str, name: str, value, **kw) -> Mutation:
    return on_h5(lambda f: f[p].attrs.__setitem__(name, value), **kw)


def del_attr(p: str, name: str, **kw) -> Mutation:
    return on_h5(lambda f: f[p].attrs.__delitem__(name), **kw)


def soft_link(p: str, target: str) -> Mutation:
    def fn(f):
        del f[p]
        f[p] = h5py.SoftLink(target)
    return on_h5(fn)


def external_link(p: str) -> Mutation:
    def fn(f):
        del f[p]
        f[p] = h5py.ExternalLink("missing.h5", "/x")
    return on_h5(fn)


def group_for_dataset(p: str) -> Mutation:
    def fn(f):
        del f[p]
        f.create_group(p)
    return on_h5(fn)


def dataset_for_group(p: str) -> Mutation:
    def fn(f):
        del f[p]
        f.create_dataset(p, data=np.zeros(3))
    return on_h5(fn)


def truncate(keep: float | int) -> Mutation:
    def apply(path: Path) -> None:
        data = path.read_bytes()
        n = int(len(data) * keep) if isinstance(keep, float) else keep
        path.write_bytes(data[:n])
    return apply


def overwrite_storage(p: str, chunk: int | None = None) -> Mutation:
    """Garbage over the stored bytes of dataset ``p`` (its first chunk when chunked)."""
    def apply(path: Path) -> None:
        with h5py.File(path, "r") as f:
            ds = f[p]
            if ds.chunks is None:
                offset, size = ds.id.get_offset(), ds.id.get_storage_size()
            else:
                info = ds.id.get_chunk_info(chunk or 0)
                offset, size = info.byte_offset, info.size
        with open(path, "r+b") as fh:
            fh.seek(offset)
            fh.write(bytes((7 * i + 3) % 256 for i in range(size)))
    return apply


def overwrite_bytes(offset: int, n: int) -> Mutation:
    def apply(path: Path) -> None:
        with open(path, "r+b") as fh:
            fh.seek(offset)
            fh.write(b"\xff" * n)
    return apply


def delete_members(p: str, names: tuple[str, ...] | None = None) -> Mutation:
    """Delete the members ``names`` of group ``p`` (all of them when None)."""
    def fn(f):
        for k in list(f[p]) if names is None else names:
            del f[p][k]
    return on_h5(fn)


def make_folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def make_empty(path: Path) -> None:
    path.write_bytes(b"")


@dataclass(frozen=True)
class Case:
    id: str
    file: str  # DESIGN or TRACES
    mutate: Mutation
    entry: str = ""  # a text the error line must contain (the entry), besides the file
    codes: dict[str, int] = field(default_factory=dict)  # command -> exit code where not 6


CERT = {"verify": 4, "simulate": 4, "report": 2}
"""A well-formed design whose K its certificate does not back: verify and simulate refuse it
(exit 4); report refuses it as a design other than the one the traces were run with (exit 2)."""

DESIGN_CASES = [
    Case("K deleted", DESIGN, delete("design/K"), "/design/K"),
    Case("K a string", DESIGN, replace("design/K", np.array(["a", "b", "c"], dtype=h5py.string_dtype())),
         "/design/K"),
    Case("K nan", DESIGN, transform("design/K", lambda k: k * np.array([1, np.nan, 1])), "/design/K"),
    Case("K nan, rehashed", DESIGN, transform("design/K", lambda k: k * np.array([1, np.nan, 1]), rehash=True),
         "/design/K"),
    Case("K inf, rehashed", DESIGN, transform("design/K", lambda k: k * np.array([np.inf, 1, 1]), rehash=True),
         "/design/K"),
    Case("K too short", DESIGN, transform("design/K", lambda k: k[:2]), "/design/K"),
    Case("K too long", DESIGN, transform("design/K", lambda k: np.r_[k, 1.0]), "/design/K"),
    Case("K 2-D", DESIGN, transform("design/K", lambda k: k[:, None]), "/design/K"),
    Case("K scalar", DESIGN, replace("design/K", 1.0), "/design/K"),
    Case("K a group", DESIGN, group_for_dataset("design/K"), "/design/K"),
    Case("K integers", DESIGN, transform("design/K", lambda k: np.round(k).astype(np.int64)), "design_sha256"),
    Case("K compound", DESIGN, replace("design/K", np.zeros(3, dtype=[("a", "f8"), ("b", "f8")])), "/design/K"),
    Case("K dangling soft link", DESIGN, soft_link("design/K", "/nowhere"), "/design/K"),
    Case("K external link to a missing file", DESIGN, external_link("design/K"), "/design/K"),
    Case("K scaled", DESIGN, transform("design/K", lambda k: k * 1.001), "design_sha256"),
    Case("K scaled, rehashed", DESIGN, transform("design/K", lambda k: k * 1.001, rehash=True), "K~", CERT),
    Case("K~ scaled, rehashed", DESIGN, transform("design/K_tilde", lambda k: k * 2, rehash=True), "K~", CERT),
    Case("P1 negated, rehashed", DESIGN, transform("design/P1", lambda p: -p, rehash=True), "P1", CERT),
    Case("Y scaled, rehashed", DESIGN, transform("design/Y", lambda y: 1e3 * y, rehash=True), "(24)", CERT),
    Case("P1 wrong shape", DESIGN, transform("design/P1", lambda p: p[:2, :2]), "/design/P1"),
    Case("P2 wrong shape", DESIGN, replace("design/P2", np.eye(2)), "/design/P2"),
    Case("Y too short", DESIGN, transform("design/Y", lambda y: y[:1]), "/design/Y"),
    Case("W wrong shape", DESIGN, replace("design/W", np.eye(4)), "/design/W"),
    Case("W deleted", DESIGN, delete("design/W"), "/design/W"),
    Case("y_grid_mm deleted", DESIGN, delete("design/y_grid_mm"), "/design/y_grid_mm"),
    Case("y_grid_mm empty", DESIGN, replace("design/y_grid_mm", np.zeros(0)), "y_grid_mm"),
    Case("y_grid_mm one point", DESIGN, transform("design/y_grid_mm", lambda y: y[:1]), "y_grid_mm"),
    Case("y_grid_mm reversed, rehashed", DESIGN, transform("design/y_grid_mm", lambda y: y[::-1], rehash=True),
         "/design/y_grid_mm"),
    Case("y_grid_mm nan, rehashed", DESIGN,
         transform("design/y_grid_mm", lambda y: np.where(np.arange(y.size) == 3, np.nan, y), rehash=True),
         "/design/y_grid_mm"),
    Case("augmented plant deleted", DESIGN, delete("design/aug"), "/design/aug"),
    Case("A_a one grid point short", DESIGN, transform("design/aug/A_a", lambda a: a[1:]), "/design/aug/A_a"),
    Case("A_a transposed grid axis", DESIGN, transform("design/aug/A_a", lambda a: np.moveaxis(a, 0, 2)),
         "/design/aug/A_a"),
    Case("C_ma wrong rows", DESIGN, transform("design/aug/C_ma", lambda c: c[:2]), "/design/aug/C_ma"),
    Case("aug grid not the design grid, rehashed", DESIGN,
         transform("design/aug/y_mm", lambda y: y + 0.01, rehash=True), "/design/aug/y_mm"),
    Case("normalisation t wrong length", DESIGN, transform("design/normalisation/t", lambda t: t[:3]),
         "/design/normalisation/t"),
    Case("statics deleted", DESIGN, delete("design/statics"), "/design/statics"),
    Case("statics curve wrong shape", DESIGN, transform("design/statics/curve_f_eq_N", lambda c: c[:, :10]),
         "/design/statics/curve_f_eq_N"),
    Case("verification deleted, rehashed", DESIGN, delete("design/verification", rehash=True),
         "/design/verification"),
    Case("verification checks deleted", DESIGN, delete("design/verification/checks"), "/design/verification/checks"),
    Case("verification checks a float array", DESIGN, replace("design/verification/checks", np.zeros(8)),
         "/design/verification/checks"),
    Case("verification checks a column retyped", DESIGN,
         replace("design/verification/checks", np.zeros(8, dtype=[("name", "f8"), ("value", "f8"), ("relation", "f8"),
                                                                   ("limit", "f8"), ("passed", "?"),
                                                                   ("where_y_mm", "f8")])),
         "/design/verification/checks"),
    Case("verification says failed, rehashed", DESIGN, set_attr("design/verification", "passed", False, rehash=True),
         "/design/verification/passed"),
    Case("dense grid empty", DESIGN, replace("design/verification/y_dense_mm", np.zeros(0)), "y_dense_mm"),
    Case("poles as strings", DESIGN,
         replace("design/verification/poles_dense", np.array(["x"] * 4, dtype=h5py.string_dtype())),
         "/design/verification/poles_dense"),
    Case("status unknown", DESIGN, set_attr("design", "status", "perfect"), "/design/status"),
    Case("status a number", DESIGN, set_attr("design", "status", 3), "/design/status"),
    Case("status deleted", DESIGN, del_attr("design", "status"), "status"),
    Case("status infeasible, rehashed", DESIGN, set_attr("design", "status", "infeasible", rehash=True),
         "infeasible", {"verify": 3, "simulate": 3, "report": 2}),
    Case("status verification_failed, rehashed", DESIGN,
         set_attr("design", "status", "verification_failed", rehash=True), "verification failed",
         {"verify": 4, "simulate": 4, "report": 2}),
    Case("gamma a string", DESIGN, set_attr("design", "gamma", "large"), "/design/gamma"),
    Case("gamma negative, rehashed", DESIGN, set_attr("design", "gamma", -1.0, rehash=True), "/design/gamma"),
    Case("lambda nan, rehashed", DESIGN, set_attr("design", "lam", np.nan, rehash=True), "/design/lam"),
    Case("lambda an array", DESIGN, set_attr("design", "lam", np.ones(2)), "/design/lam"),
    Case("state names deleted, rehashed", DESIGN, del_attr("design", "state_names", rehash=True),
         "/design/state_names"),
    Case("state names numbers", DESIGN, set_attr("design", "state_names", np.arange(3)), "/design/state_names"),
    Case("timings deleted", DESIGN, delete("design/timings_s"), "/design/timings_s"),
    Case("attempts deleted", DESIGN, delete("design/attempts"), "/design/attempts"),
    Case("design group deleted", DESIGN, delete("design"), "/design"),
    Case("design a dataset", DESIGN, dataset_for_group("design"), "/design"),
    Case("format_version a string", DESIGN, set_attr("/", "format_version", "two"), "/format_version"),
    Case("format_version 2.5", DESIGN, set_attr("/", "format_version", 2.5), "/format_version"),
    Case("format_version deleted", DESIGN, del_attr("/", "format_version"), "/format_version"),
    Case("format_version 1", DESIGN, set_attr("/", "format_version", 1), "results format 1"),
    Case("format_version 99", DESIGN, set_attr("/", "format_version", 99), "format_version 99"),
    Case("format deleted", DESIGN, del_attr("/", "format"), "/format"),
    Case("format a number", DESIGN, set_attr("/", "format", 7), "/format"),
    Case("format of traces", DESIGN, set_attr("/", "format", "dea-ic/traces"), "expected 'dea-ic/design'"),
    Case("design_sha256 deleted", DESIGN, del_attr("/", "design_sha256"), "design_sha256"),
    Case("design_sha256 wrong", DESIGN, set_attr("/", "design_sha256", "0" * 64), "design_sha256"),
    Case("spec text edited", DESIGN, set_attr("spec", "text", "profile: {k_star_N_per_mm: 0.3}\n"), "/spec/text"),
    Case("spec group deleted", DESIGN, delete("spec"), "/spec"),
    Case("inputs deleted", DESIGN, delete("inputs"), "/inputs"),
    Case("provenance versions a dataset", DESIGN, dataset_for_group("provenance/versions"), "/provenance/versions"),
    Case("K storage overwritten", DESIGN, overwrite_storage("design/K"), "design_sha256"),
    Case("truncated to half", DESIGN, truncate(0.5), ""),
    Case("truncated to 2 KiB", DESIGN, truncate(2048), ""),
    Case("superblock overwritten", DESIGN, overwrite_bytes(0, 8), "not an HDF5 file"),
    Case("empty file", DESIGN, make_empty, "not an HDF5 file"),
    Case("a folder", DESIGN, make_folder, "not a file"),
]

TRACES_CASES = [
    Case("signal deleted", TRACES, delete("runs/rig/signals/y"), "/runs/rig/signals/y"),
    Case("signals group deleted", TRACES, delete("runs/ideal/signals"), "/runs/ideal/signals"),
    Case("signal short", TRACES, transform("runs/rig/signals/y", lambda y: y[: y.size // 2]), "/runs/rig/signals/y"),
    Case("signal one sample long", TRACES, transform("runs/ideal/signals/u", lambda u: np.r_[u, 0.0]),
         "/runs/ideal/signals/u"),
    Case("signal 2-D", TRACES, transform("runs/rig/signals/v_cmd", lambda v: v[:, None]), "/runs/rig/signals/v_cmd"),
    Case("signal strings", TRACES, replace("runs/rig/signals/f_ref", np.array(["x"] * 3, dtype=h5py.string_dtype())),
         "/runs/rig/signals/f_ref"),
    Case("extra signal short", TRACES, on_h5(lambda f: f["runs/rig/signals"].create_dataset("extra", data=np.zeros(5))),
         "/runs/rig/signals/extra"),
    Case("signal chunk overwritten", TRACES, overwrite_storage("runs/rig/signals/y"), "/runs/rig/signals/y"),
    Case("time_s deleted", TRACES, delete("runs/rig/time_s"), "/runs/rig/time_s"),
    Case("time_s reversed", TRACES, transform("runs/rig/time_s", lambda t: t[::-1]), "/runs/rig/time_s"),
    Case("time_s nan", TRACES, transform("runs/ideal/time_s", lambda t: np.where(t > 0.3, np.nan, t)),
         "/runs/ideal/time_s"),
    Case("time_s strings", TRACES, replace("runs/ideal/time_s", np.array(["0"] * 3, dtype=h5py.string_dtype())),
         "/runs/ideal/time_s"),
    Case("run empty", TRACES, delete_members("runs/rig", ("time_s", "signals")), "/runs/rig"),
    Case("run a dataset", TRACES, dataset_for_group("runs/rig"), "/runs/rig"),
    Case("no runs", TRACES, delete_members("runs"), "/runs"),
    Case("runs deleted", TRACES, delete("runs"), "/runs"),
    Case("run says another mode", TRACES, set_attr("runs/rig", "mode", "ideal"), "/runs/rig"),
    Case("run status unknown", TRACES, set_attr("runs/rig", "status", "fine"), "/runs/rig/status"),
    Case("decimate 1.5", TRACES, set_attr("runs/rig", "decimate", 1.5), "/runs/rig/decimate"),
    Case("rates a string", TRACES, set_attr("runs/rig/rates_hz", "control", "fast"), "/runs/rig/rates_hz"),
    Case("metrics deleted", TRACES, delete("metrics"), "/metrics"),
    Case("metrics of a missing run", TRACES, on_h5(lambda f: f.copy(f["metrics/rig"], "metrics/other")),
         "/metrics/other"),
    Case("metric a string", TRACES, set_attr("metrics/rig", "rms_e_i_mm", "small"), "/metrics/rig/rms_e_i_mm"),
    Case("metric deleted", TRACES, del_attr("metrics/ideal", "peak_v_kV"), "peak_v_kV"),
    Case("settling times 2-D", TRACES, transform("metrics/rig/settling_times_s", lambda s: np.zeros((2, 2))),
         "/metrics/rig/settling_times_s"),
    Case("storage_dtype deleted", TRACES, del_attr("/", "storage_dtype"), "storage_dtype"),
    Case("design K nan", TRACES, transform("design/K", lambda k: k * np.nan), "/design/K"),
    Case("design deleted", TRACES, delete("design"), "/design"),
    Case("design_sha256 wrong", TRACES, set_attr("/", "design_sha256", "1" * 64), "design_sha256"),
    Case("spec text edited", TRACES, set_attr("spec", "text", "name: other\n"), "/spec/text"),
    Case("format_version a string", TRACES, set_attr("/", "format_version", "2"), "/format_version"),
    Case("format of a design", TRACES, set_attr("/", "format", "dea-ic/design"), "expected 'dea-ic/traces'"),
    Case("truncated to half", TRACES, truncate(0.5), ""),
    Case("truncated to 4 KiB", TRACES, truncate(4096), ""),
    Case("superblock overwritten", TRACES, overwrite_bytes(0, 8), "not an HDF5 file"),
    Case("a folder", TRACES, make_folder, "not a file"),
]

CASES = DESIGN_CASES + TRACES_CASES


def _commands(case: Case) -> dict[str, list[str]]:
    if case.file == DESIGN:
        return {"verify": ["verify", DESIGN], "simulate": ["simulate", "q.yaml"], "report": ["report", "q.yaml"]}
    return {"report": ["report", "q.yaml"]}


def _figures(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((folder / "results/q/figures").glob("*.png"))}


@pytest.mark.parametrize("case", CASES, ids=[f"{'design' if c.file == DESIGN else 'traces'}: {c.id}" for c in CASES])
def test_a_damaged_file_is_one_line_and_its_exit_code(complete_results, tmp_path, case):
    work = tmp_path / "w"
    shutil.copytree(complete_results, work)
    case.mutate(work / case.file)
    figures = _figures(work)
    for command, args in _commands(case).items():
        want = case.codes.get(command, 6)
        res = run_cli(args, work)
        text = res.out + res.err
        assert "Traceback" not in text and res.code != 1, (command, text)
        assert res.code == want, (command, res.code, text)
        if want == 0:
            continue
        errors = [ln for ln in res.err.splitlines() if ln.startswith("error:")]
        assert len(errors) == 1 and res.err.strip().splitlines()[-1] == errors[0], (command, res.err)
        if want == 6:
            assert case.file in errors[0], (command, errors[0])
        if want == 6 or want != case.codes.get("report"):
            assert case.entry in errors[0], (command, errors[0])
        else:  # the other design makes the traces stale
            assert "the design changed after its simulation" in errors[0], errors[0]
        if command == "report":  # refused before any figure was written
            assert _figures(work) == figures, "report rewrote figures before it refused"
        assert "certificate verified" not in res.out, (command, res.out)


def test_the_table_is_as_large_as_the_issue_asks():
    """At least ~60 damaged files (the campaign had 97)."""
    assert len(CASES) >= 60 and len({(c.file, c.id) for c in CASES}) == len(CASES)


def test_a_file_of_other_code_that_does_not_read_says_so(complete_results, tmp_path):
    """A design.h5 whose recorded code version is not this one's and that fails to read (here: its
    content hash no longer covers what it holds, as after a later dea-ic stores more) names the
    code that wrote it instead of calling it damaged; the same damage under this code's version
    stays 'damaged'."""
    work = tmp_path / "w"
    shutil.copytree(complete_results, work)
    path = work / DESIGN
    with h5py.File(path, "a") as f:
        f.attrs["design_sha256"] = "0" * 64
    res = run_cli(["verify", DESIGN], work)
    assert res.code == 6 and "damaged" in res.err and "written by dea-ic" not in res.err, res.err
    with h5py.File(path, "a") as f:
        f["inputs"].attrs["code_version"] = "0.0.1+000000000000"
    res = run_cli(["verify", DESIGN], work)
    assert res.code == 6 and "Traceback" not in res.err, res.err
    assert "written by dea-ic 0.0.1+000000000000, not readable by this one" in res.err, res.err
    assert "rerun 'dea-ic design SPEC'" in res.err and len(res.err.strip().splitlines()) == 1, res.err
