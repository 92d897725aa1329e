"""design.h5 / traces.h5: round trips into the core types, streaming, float32, plain-h5py
readability, atomic writes, bad and older files, and the generated docs/hdf5.md.

The designs come from :func:`design_from_spec` on small specs (one designed, one infeasible);
the traces are synthetic (every signal of SIGNALS filled, :func:`conftest.synthetic_runs`) so
that these tests do not depend on the simulator.
"""

from __future__ import annotations

import hashlib
import importlib.util
import itertools
import os
import zlib

import h5py
import numpy as np
import pytest
from conftest import DESIGNED_SPEC, ROOT, assert_same, synthetic_runs

from dea_ic_cli.design.synthesis import DesignStatus
from dea_ic_cli.errors import ResultFileError
from dea_ic_cli.identity import content_sha256, file_sha256
from dea_ic_cli.io import hdf5, mapper
from dea_ic_cli.io.hdf5 import H5TraceSink, TracesWriter, read_design, read_metrics, read_traces, write_design, write_traces
from dea_ic_cli.sim.trace import SIGNALS, RunStatus

FLOAT32_REL = 2.0**-23
"""Relative rounding of float32 (24-bit significand): the largest error of storing in single precision."""


@pytest.fixture(scope="module")
def design_path(designed, tmp_path_factory):
    ls, d, ident = designed
    return write_design(tmp_path_factory.mktemp("lin") / "results" / "design.h5", ls, ident, d)


@pytest.fixture(scope="module")
def traces_path(designed, design_path):
    ls, d, ident = designed
    traces, metrics = synthetic_runs()
    return write_traces(design_path.parent / "traces.h5", ls, ident, d, content_sha256(d), traces, metrics)


def test_design_file_round_trips_into_the_core_design(designed, design_path):
    ls, d, ident = designed
    df = read_design(design_path)
    assert_same(d, df.design)
    assert df.design.status is DesignStatus.DESIGNED and df.design.designed
    assert df.inputs == ident and df.design_sha256 == content_sha256(d)
    assert df.spec.text == ls.text and df.spec.name == "lin" and df.spec.text_sha256 == ls.sha256
    assert df.format == "dea-ic/design" and df.format_version == hdf5.FORMAT_VERSION
    assert df.file_sha256 == hashlib.sha256(design_path.read_bytes()).hexdigest()
    # the statics the report draws: a stable and an unstable zero-force equilibrium at 0 V (Fig. 2(d))
    st = df.design.statics
    assert st.curve_f_eq_N.shape == (st.curve_v_kV.size, st.y_mm.size)
    np.testing.assert_array_equal(st.curve_v_kV, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    at0 = st.equilibria_f0_v_kV == 0.0
    assert st.equilibria_f0_stable[at0].any() and not st.equilibria_f0_stable[at0].all()


def test_infeasible_design_round_trips(infeasible, tmp_path):
    ls, d, ident = infeasible
    assert d.status is DesignStatus.INFEASIBLE and d.K is None
    df = read_design(write_design(tmp_path / "design.h5", ls, ident, d))
    assert_same(d, df.design)
    assert df.design.attempts == () and "feedthrough" in df.design.advice  # decided without a solver
    assert df.design.advice == d.advice


def test_the_resolved_spec_is_stored_beside_the_text(designed, design_path):
    import json

    with h5py.File(design_path, "r") as h5:
        assert h5["spec"].attrs["text"] == DESIGNED_SPEC
        resolved = json.loads(h5["spec"].attrs["resolved"])
    assert resolved["profile"]["k_star_N_per_mm"] == 0.013 and resolved["design"]["grid_points"] == 20
    assert resolved["design"]["lambda"] == 1.0 and resolved["simulation"]["storage_dtype"] == "float64"


def test_traces_file_round_trips_runs_metrics_and_design(designed, traces_path):
    ls, d, ident = designed
    traces, metrics = synthetic_runs()
    tf = read_traces(traces_path)
    assert list(tf.runs) == ["ideal", "rig"] and list(tf.metrics) == ["ideal", "rig"]
    for mode in traces:
        assert_same(traces[mode], tf.runs[mode])
        assert_same(metrics[mode], tf.metrics[mode])
        assert list(tf.runs[mode].signals) == list(SIGNALS)
        assert tf.runs[mode].status is RunStatus.COMPLETED
    assert_same(d, tf.design)
    assert tf.design_sha256 == content_sha256(d) and tf.inputs == ident and tf.storage_dtype == "float64"
    assert_same(read_metrics(traces_path), tf.metrics)


def test_traces_readable_with_plain_h5py_as_documented(designed, traces_path):
    """The example of docs/hdf5.md, on a real file."""
    _, d, _ = designed
    traces, metrics = synthetic_runs()
    with h5py.File(traces_path, "r") as f:
        assert f.attrs["format"] == "dea-ic/traces" and f["spec"].attrs["text"] == DESIGNED_SPEC
        np.testing.assert_array_equal(f["design/K"][()], d.K)
        assert f["design"].attrs["status"] == "designed"
        assert [r["kind"].decode() for r in f["design/verification/checks"][()]] == [c.kind.value for c in
                                                                                     d.verification.checks]
        for mode, run in f["runs"].items():
            y = run["signals/y"]
            assert y.attrs["units"] == "mm" and y.compression == "gzip" and y.shuffle and y.chunks is not None
            np.testing.assert_array_equal(y[()], traces[mode].signals["y"])
            assert run.attrs["status"] == "completed"
            assert f["metrics"][mode].attrs["rms_e_i_mm"] == metrics[mode].rms_e_i_mm
            assert f["metrics"][mode].attrs["rms_e_i_mm.units"] == "mm"
            assert f["metrics"][mode].attrs["in_domain"].dtype == np.bool_


def test_the_deliverable_holds_each_trace_once(designed, traces_path):
    """traces.h5 is the only results file of a run: the samples are in it exactly once, and it is
    little more than the compressed samples themselves."""
    with h5py.File(traces_path, "r") as f:
        sample_sets = []
        f.visititems(lambda n, o: sample_sets.append(n) if isinstance(o, h5py.Dataset) and o.size == f[
            "runs/rig/time_s"].size else None)
        assert sorted(sample_sets) == sorted([f"runs/{m}/time_s" for m in ("ideal", "rig")]
                                             + [f"runs/{m}/signals/{k}" for m in ("ideal", "rig") for k in SIGNALS])


def test_streamed_chunks_equal_one_chunk(designed, tmp_path):
    """The HDF5 sink appends chunk by chunk; the result is the same trace as written at once."""
    ls, d, ident = designed
    traces, metrics = synthetic_runs()
    tr = traces["rig"]
    with TracesWriter(tmp_path / "traces.h5", ls, ident, d, content_sha256(d)) as w:
        sink = w.sink
        sink.begin(tr.mode, tuple(tr.signals))
        edges = [0, 1, 1000, 1001, 5000, tr.time_s.size]  # uneven chunks, one of a single sample
        for a, b in itertools.pairwise(edges):
            sink.append(tr.time_s[a:b], {k: v[a:b] for k, v in tr.signals.items()})
        sink.end(tr.status, tr.message)
        w.finish_run(tr, metrics["rig"])
    assert_same(tr, read_traces(tmp_path / "traces.h5").runs["rig"])


def test_sink_refuses_chunks_that_do_not_fit(tmp_path):
    with h5py.File(tmp_path / "s.h5", "w") as h5:
        sink = H5TraceSink(h5.create_group("runs"))
        sink.begin("rig", ("y", "u"))
        with pytest.raises(ValueError, match="columns"):
            sink.append(np.zeros(3), {"y": np.zeros(3)})
        with pytest.raises(ValueError, match="'u' has 2 samples"):
            sink.append(np.zeros(3), {"y": np.zeros(3), "u": np.zeros(2)})
        with pytest.raises(ValueError, match="already stored"):
            sink.begin("rig", ("y",))


def test_float32_storage_halves_the_signals_within_float32_rounding(designed, tmp_path):
    ls, d, ident = designed
    traces, metrics = synthetic_runs(duration_s=8.0)
    p64 = write_traces(tmp_path / "t64.h5", ls, ident, d, content_sha256(d), traces, metrics, "float64")
    p32 = write_traces(tmp_path / "t32.h5", ls, ident, d, content_sha256(d), traces, metrics, "float32")
    tf = read_traces(p32)
    assert tf.storage_dtype == "float32"
    for mode, tr in traces.items():
        run = tf.runs[mode]
        assert run.time_s.dtype == np.float64 and run.signals["y"].dtype == np.float32
        np.testing.assert_array_equal(run.time_s, tr.time_s)
        for k in SIGNALS:
            np.testing.assert_allclose(run.signals[k], tr.signals[k], rtol=FLOAT32_REL, atol=0, equal_nan=True)
    assert p32.stat().st_size < 0.65 * p64.stat().st_size
    with pytest.raises(ValueError, match="float16"):
        write_traces(tmp_path / "t16.h5", ls, ident, d, content_sha256(d), traces, metrics, "float16")


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_uncompressed_traces_read_back_as_the_gzip_file(designed, tmp_path, dtype):
    """storage_compression 'none': the same datasets and samples as gzip, stored as plain chunks
    (readable by plain h5py without any filter), recorded in /storage_compression; a larger file."""
    ls, d, ident = designed
    traces, metrics = synthetic_runs(duration_s=8.0)
    pz = write_traces(tmp_path / "gz.h5", ls, ident, d, content_sha256(d), traces, metrics, dtype)
    pn = write_traces(tmp_path / "raw.h5", ls, ident, d, content_sha256(d), traces, metrics, dtype, "none")
    gz, raw = read_traces(pz), read_traces(pn)
    assert (gz.storage_compression, raw.storage_compression) == ("gzip", "none")
    assert raw.storage_dtype == dtype and list(raw.runs) == list(gz.runs)
    for mode in gz.runs:
        assert_same(gz.runs[mode], raw.runs[mode])
        assert_same(gz.metrics[mode], raw.metrics[mode])
    with h5py.File(pn, "r") as h5:
        assert h5.attrs["storage_compression"] == "none"
        for name, ds in h5["runs/rig/signals"].items():
            assert ds.compression is None and not ds.shuffle and ds.chunks == (hdf5.TRACE_CHUNK_SAMPLES,), name
            assert ds.id.get_create_plist().get_nfilters() == 0
    assert pn.stat().st_size > pz.stat().st_size
    with pytest.raises(ValueError, match="'lz4' is not one of gzip, none"):
        write_traces(tmp_path / "x.h5", ls, ident, d, content_sha256(d), traces, metrics, dtype, "lz4")


def test_a_traces_file_without_storage_compression_reads_as_gzip(traces_path, tmp_path):
    """Files written before the key existed were all gzip: the attribute's absence reads as that."""
    old = tmp_path / "old.h5"
    old.write_bytes(traces_path.read_bytes())
    with h5py.File(old, "r+") as h5:
        del h5.attrs["storage_compression"]
    assert read_traces(old).storage_compression == "gzip"


def test_a_traces_file_without_the_resting_offset_reads_it_as_not_stored(traces_path, tmp_path):
    """Files written before Metrics.static_e_i_mm existed: it reads as None, shown as 'not stored'."""
    from dea_ic_cli.views import rest_line

    assert read_metrics(traces_path)["rig"].static_e_i_mm > 0  # stored by this code
    old = tmp_path / "old.h5"
    old.write_bytes(traces_path.read_bytes())
    with h5py.File(old, "r+") as h5:
        for mode in h5["metrics"]:
            del h5["metrics"][mode].attrs["static_e_i_mm"]
    assert read_metrics(old)["rig"].static_e_i_mm is None
    tf = read_traces(old)
    assert tf.metrics["rig"].static_e_i_mm is None and tf.metrics["ideal"].rms_e_i_mm > 0
    assert "not stored" in rest_line(None)


def test_failed_write_leaves_previous_file_and_no_temp(designed, design_path, monkeypatch):
    ls, d, ident = designed
    before = design_path.read_bytes()
    real = mapper.write_dataset

    def failing(group, name, *args, **kw):
        if name == "K":
            raise RuntimeError("disk full (simulated)")
        return real(group, name, *args, **kw)

    monkeypatch.setattr(mapper, "write_dataset", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_design(design_path, ls, ident, d)
    assert design_path.read_bytes() == before
    assert sorted(p.name for p in design_path.parent.iterdir() if p.name.startswith(".")) == []


def test_a_run_that_fails_midway_leaves_no_traces_file(designed, tmp_path):
    ls, d, ident = designed
    traces, metrics = synthetic_runs()
    with pytest.raises(RuntimeError, match="kernel failed"):
        with TracesWriter(tmp_path / "traces.h5", ls, ident, d, content_sha256(d)) as w:
            w.add_run(traces["ideal"], metrics["ideal"])
            raise RuntimeError("kernel failed (simulated)")
    assert os.listdir(tmp_path) == []


def test_write_creates_parents_and_leaves_no_temp(designed, tmp_path):
    ls, d, ident = designed
    out = write_design(tmp_path / "a" / "b" / "design.h5", ls, ident, d)
    assert out.exists() and os.listdir(out.parent) == ["design.h5"]


@pytest.mark.parametrize("content, match", [
    (None, "no such file"),
    (b"not an hdf5 file at all", "not an HDF5 file"),
])
def test_bad_files_raise_result_file_error(tmp_path, content, match):
    p = tmp_path / "design.h5"
    if content is not None:
        p.write_bytes(content)
    for reader in (read_design, read_traces):
        with pytest.raises(ResultFileError, match=match) as exc:
            reader(p)
        assert str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_wrong_format_missing_entries_and_newer_versions(design_path, traces_path, tmp_path):
    with pytest.raises(ResultFileError, match="expected 'dea-ic/traces'"):
        read_traces(design_path)
    with pytest.raises(ResultFileError, match="expected 'dea-ic/design'"):
        read_design(traces_path)
    broken = tmp_path / "broken.h5"
    broken.write_bytes(design_path.read_bytes())
    with h5py.File(broken, "a") as h5:
        del h5["design/W"]
    with pytest.raises(ResultFileError, match=r"missing /design/W"):
        read_design(broken)
    newer = tmp_path / "newer.h5"
    newer.write_bytes(design_path.read_bytes())
    with h5py.File(newer, "a") as h5:
        h5.attrs["format_version"] = 99
    with pytest.raises(ResultFileError, match="format_version 99 is newer"):
        read_design(newer)


@pytest.mark.parametrize("fmt, reader, step", [("dea-ic/design", read_design, "rerun 'dea-ic design SPEC'"),
                                               ("dea-ic/traces", read_traces, "rerun 'dea-ic simulate'"),
                                               ("dea-ic/simulation", read_traces, "rerun 'dea-ic simulate'")])
def test_previous_format_says_which_step_to_rerun(tmp_path, fmt, reader, step):
    """Format-1 files (hand-written layout, simulation.h5) are refused with one line and exit 6."""
    p = tmp_path / "old.h5"
    with h5py.File(p, "w") as h5:
        h5.attrs["format"] = fmt
        h5.attrs["format_version"] = 1
    with pytest.raises(ResultFileError, match=step) as exc:
        reader(p)
    assert exc.value.exit_code == 6 and "\n" not in str(exc.value)


def test_damaged_design_values_are_detected(design_path, tmp_path):
    bad = tmp_path / "design.h5"
    bad.write_bytes(design_path.read_bytes())
    with h5py.File(bad, "a") as h5:
        h5["design/K"][0] *= 1.0001
    with pytest.raises(ResultFileError, match="does not match its content hash"):
        read_design(bad)


def test_file_sha256_matches_bytes(design_path):
    assert file_sha256(design_path) == hashlib.sha256(design_path.read_bytes()).hexdigest()
    with pytest.raises(ResultFileError, match="no such file"):
        file_sha256(design_path.parent / "nope.h5")


def test_docs_list_every_stored_entry():
    """docs/hdf5.md's layout tables are generated from the declarations; this fails when they drift."""
    spec = importlib.util.spec_from_file_location("build_hdf5_doc", ROOT / "docs" / "build_hdf5_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = (ROOT / "docs" / "hdf5.md").read_text()
    assert mod.render(text) == text, "docs/hdf5.md is out of date: run `make docs`"
    design = (ROOT / "docs" / "design.md").read_text()
    assert mod.render_design(design) == design, "docs/design.md's check kinds are out of date: run `make docs`"
    for name in list(SIGNALS) + ["stale_chain", "storage_dtype", "design_sha256", "values_sha256", "checks[where_y_mm]"]:
        assert f"/{name}`" in text or f"/signals/{name}`" in text, name


@pytest.mark.parametrize("compression", ["gzip", "none"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sink_stores_what_the_hdf5_filter_pipeline_stores(tmp_path, dtype, compression):
    """The sink shuffles and deflates the chunks itself (on worker threads), or stages them plain
    ('none'), and writes them directly: the file holds the samples that h5py writing through the
    dataset's own filter pipeline holds, bit for bit (float32: NumPy's rounding, overflow to inf,
    NaN and -0 kept), for uneven appends across many chunks and a partial last chunk; the chunk
    bytes do not depend on the threads."""
    rng = np.random.default_rng(7)
    n, chunk = 5321, 1000
    cols = {"y": np.cumsum(rng.standard_normal(n)) * 1e-3, "u": np.repeat(rng.uniform(0, 6, n // 4 + 1), 4)[:n],
            "zero": np.zeros(n)}
    cols["y"][[3, 17, 2500, 4999]] = [np.nan, -0.0, 1e300, -np.inf]  # 1e300 overflows float32 to inf
    t = np.arange(n) * 5e-5
    edges = [0, 1, 999, 1000, 3333, 3334, n]
    chunk_bytes = []
    for workers in (1, 3):
        path = tmp_path / f"w{workers}.h5"
        with h5py.File(path, "w") as h5:
            sink = H5TraceSink(h5.create_group("runs"), dtype, chunk_samples=chunk, workers=workers,
                               compression=compression)
            sink.begin("rig", tuple(cols))
            for a, b in itertools.pairwise(edges):
                sink.append(t[a:b], {k: v[a:b] for k, v in cols.items()})
            sink.end(RunStatus.COMPLETED, "")
            ref = h5.create_group("ref")
            for k, v in cols.items():
                ref.create_dataset(k, data=v, dtype=dtype, chunks=(chunk,), **hdf5.TRACE_FILTERS[compression])
        with h5py.File(path, "r") as h5:
            run = h5["runs/rig"]
            np.testing.assert_array_equal(run["time_s"][()], t)
            for k, v in cols.items():
                got = run["signals"][k]
                assert got.dtype == dtype and got.shape == (n,) and got.chunks == (chunk,)
                assert (got.compression, got.shuffle) == (("gzip", True) if compression == "gzip" else (None, False))
                assert got[()].tobytes() == h5["ref"][k][()].tobytes()
                with np.errstate(over="ignore"):
                    assert got[()].tobytes() == v.astype(dtype).tobytes()
            chunk_bytes.append([run["signals"]["y"].id.read_direct_chunk((c,))[1] for c in range(0, n, chunk)])
    assert chunk_bytes[0] == chunk_bytes[1]


def test_deflate_chunk_stores_noise_planes_and_compresses_the_rest():
    """A chunk's zlib stream decodes to its shuffled bytes; byte planes of noise go in stored
    (the stream is at most the raw size plus block headers), constant planes shrink to almost
    nothing.  One chunk of the traces' length, whose every 4th byte estimates the entropy."""
    n = hdf5.TRACE_CHUNK_SAMPLES
    rng = np.random.default_rng(3)
    stage = np.zeros((8, n), np.uint8)
    stage[:5] = rng.integers(0, 256, (5, n), dtype=np.uint8)  # noise: the low mantissa bytes
    stage[5] = np.repeat(rng.integers(0, 256, n // 4, dtype=np.uint8), 4)  # held values: runs of 4
    z = hdf5.deflate_chunk(stage)
    assert zlib.decompress(z) == stage.tobytes()
    stats = hdf5._plane_stats(stage)
    assert np.all(stats[:5, 0] > hdf5.PLANE_STORE_ENTROPY_BITS) and np.all(stats[5:, 1] > 0.5)
    noise_bytes = 5 * n
    assert noise_bytes < len(z) < noise_bytes + 0.6 * n  # noise stored (a few header bytes), the held plane shrunk
