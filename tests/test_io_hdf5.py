"""design.h5 / simulation.h5 / traces.h5: round trips, units, atomic writes, bad files.

The designs come from :func:`design_from_spec` on small specs (one designed, one infeasible);
the simulation traces are synthetic (every signal of SIGNALS filled, see :func:`synthetic_runs`)
so that these tests do not depend on the simulator.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.errors import ResultFileError, StaleResultError
from dea_ic_cli.io import hdf5
from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.io.hdf5 import (file_sha256, read_design, read_simulation, write_design, write_simulation,
                                write_traces)
from dea_ic_cli.sim.trace import SIGNALS, Metrics, Trace
from dea_ic_cli.spec import parse_spec

DESIGNED_SPEC = "name: lin\nprofile: {k_star_N_per_mm: 0.013}\ndesign: {grid_points: 20}\n"
INFEASIBLE_SPEC = "name: tight\nshaping: {M_s: 0.5}\ndesign: {grid_points: 20}\n"
"""M_s = 0.5 asks for a high-frequency interaction-error bound the plant cannot meet with
lambda = 1 (synthesis reports min lambda ~ 2.1): a certified-infeasible design."""

SYNTH_RATE_HZ = 2000.0
SYNTH_DURATION_S = 4.0


def synthetic_runs(k_star_N_per_mm: float = 0.013, y0_star_mm: float = 2.9,
                   rate_hz: float = SYNTH_RATE_HZ, duration_s: float = SYNTH_DURATION_S,
                   seed: int = 0) -> tuple[dict[str, Trace], dict[str, Metrics]]:
    """Plausible ideal and rig runs of a linear profile under the default 0.1 Hz-like sine force.

    Not a simulation: y follows y* (2) with a small lag, the rig adds sensing and load-cell noise
    and a 1 kHz probe on v_dea.  Every signal of SIGNALS is present.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    f_ref = 0.016 + 0.010 * np.sin(2 * np.pi * 0.5 * t - np.pi / 2)
    traces, metrics = {}, {}
    for mode, noise, lag in (("ideal", 0.0, 0.02), ("rig", 1.0, 0.05)):
        f_dea = f_ref + noise * 3e-4 * rng.standard_normal(t.size)
        y_star = y0_star_mm - f_dea / k_star_N_per_mm
        y = y0_star_mm - (0.016 + 0.010 * np.sin(2 * np.pi * 0.5 * (t - lag) - np.pi / 2)) / k_star_N_per_mm
        y_hat = y + noise * 0.01 * rng.standard_normal(t.size)
        v_cmd = np.clip(0.8 + 60 * (f_ref - 0.006), 0, 2.5)
        sig = {k: np.zeros(t.size) for k in SIGNALS}
        sig.update(f_ref=f_ref, f_meas=f_dea if noise else f_ref, f_dea=f_dea, y=y, y_hat=y_hat, y_star=y_star,
                   e_i=y_hat - y_star, e_i_true=y - y_star, x2=np.gradient(y, t), x2_hat=np.gradient(y_hat, t),
                   u=v_cmd**2, u_raw=v_cmd**2, v_cmd=v_cmd,
                   v_dea=v_cmd + noise * 0.05 * np.sin(2 * np.pi * 1000 * t),
                   Ce_hat=ReferencePlant().Ce_nF(y) * (1 + 0.01 * rng.standard_normal(t.size)) if noise
                   else np.full(t.size, np.nan))
        traces[mode] = Trace(mode=mode, time_s=t, signals=sig, rates_hz=dict(acquisition=rate_hz, control=5000.0),
                             decimate=1, scheme="synthetic test data", wall_s=0.01)
        e = y - y_star
        metrics[mode] = Metrics(rms_e_i_mm=float(np.sqrt(np.mean(e**2))), peak_e_i_mm=float(np.abs(e).max()),
                                settling_times_s=(0.2, float("nan")), settling_band_mm=0.05,
                                sensing_rms_mm=float(np.sqrt(np.mean((y_hat - y) ** 2))),
                                stroke_mm=float(np.ptp(y)), saturation_share=0.0, peak_v_kV=float(v_cmd.max()),
                                in_domain=True, warmup_s=0.5)
    return traces, metrics


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    ls = parse_spec(DESIGNED_SPEC)
    d = design_from_spec(ls)
    plant, _, _ = model_from_spec(ls)
    path = write_design(tmp_path_factory.mktemp("lin") / "results" / "design.h5", ls, d, plant, "code-1")
    return ls, d, plant, path


@pytest.fixture(scope="module")
def simulated(designed):
    ls, _, _, dpath = designed
    traces, metrics = synthetic_runs()
    path = write_simulation(dpath.parent / "simulation.h5", ls, file_sha256(dpath), traces, metrics, "code-1")
    return traces, metrics, path


def test_design_round_trip(designed):
    ls, d, _, path = designed
    s = read_design(path)
    assert d.status == "designed" and s.status == "designed" and s.designed
    np.testing.assert_array_equal(s.K, d.K)
    np.testing.assert_array_equal(s.P1, d.P1)
    np.testing.assert_array_equal(s.Y, d.Y)
    np.testing.assert_array_equal(s.A_a, d.aug.A_a)
    np.testing.assert_array_equal(s.y_grid_mm, d.y_grid_mm)
    assert s.gamma == d.gamma and s.lam == d.lam and s.norm_KW == d.norm_KW
    assert s.spec_text == ls.text and s.spec_sha256 == ls.sha256 and s.spec_name == "lin"
    assert s.code_version == "code-1" and s.file_sha256 == file_sha256(path)
    assert s.state_names == d.state_names and s.state_units == d.state_units
    norm = s.normalisation()
    np.testing.assert_array_equal(norm.t, d.normalisation.t)
    np.testing.assert_array_equal(norm.d, d.normalisation.d)
    assert norm.f_ref_N == d.normalisation.f_ref_N
    assert [a.status for a in s.attempts] == [a.status for a in d.attempts]
    assert set(s.timings_s) == set(d.timings_s)
    # verification: checks as rows, curves, complex poles
    v = d.verification
    assert s.verification_passed is True
    assert [c.name for c in s.checks] == [c.name for c in v.checks]
    assert [c.where_y_mm for c in s.checks] == [c.where_y_mm for c in v.checks]
    np.testing.assert_array_equal(s.hinf_dense, v.hinf_dense)
    np.testing.assert_array_equal(s.poles_dense, v.poles_dense)
    # plant curves for the figures: a stable and an unstable zero-force equilibrium at 0 V (Fig. 2(d))
    assert s.statics_f_eq_N.shape == (s.statics_v_kV.size, s.y_plant_mm.size)
    np.testing.assert_array_equal(s.statics_v_kV, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    at0 = s.equilibria_f0_v_kV == 0.0
    assert s.equilibria_f0_stable[at0].any() and not s.equilibria_f0_stable[at0].all()
    assert s.unstable_band_0V_mm.shape[1] == 2 and s.reachable_mm is not None


def test_design_file_has_units_and_provenance(designed):
    _, _, _, path = designed
    with h5py.File(path, "r") as h5:
        missing = []
        h5.visititems(lambda name, obj: missing.append(name)
                      if isinstance(obj, h5py.Dataset) and "units" not in obj.attrs else None)
        assert missing == []
        a = h5.attrs
        assert a["format"] == "dea-ic/design" and a["format_version"] == 1
        for key in ("dea_ic_version", "numpy_version", "h5py_version", "created_utc", "spec_sha256", "spec_name",
                    "code_version"):
            assert key in a, key
        assert h5["design/K"].attrs["equation"] == "(18), (32)"
        assert list(h5["design/K"].attrs["element_units"]) == ["kV^2/(mm s)", "kV^2/mm", "kV^2/(mm/s)"]
        assert h5["plant/f_eq_0V_N"].attrs["units"] == "N"
        assert h5["spec"].attrs["sha256"] == a["spec_sha256"]


def test_infeasible_design_is_writable(tmp_path, designed):
    ls = parse_spec(INFEASIBLE_SPEC)
    d = design_from_spec(ls)
    assert d.status == "infeasible" and d.K is None
    plant, _, _ = model_from_spec(ls)
    s = read_design(write_design(tmp_path / "design.h5", ls, d, plant, "code-1"))
    assert s.status == "infeasible" and not s.designed
    assert s.K is None and s.P1 is None and s.gamma is None and s.verification_passed is None and s.checks == ()
    assert s.y_dense_mm is None and s.poles_dense is None
    assert s.advice == d.advice and s.min_lambda == d.min_lambda
    np.testing.assert_array_equal(s.infeasible_points_mm, d.infeasible_points_mm)
    assert s.attempts[-1].status == "infeasible"


def test_simulation_round_trip(designed, simulated):
    _, _, _, dpath = designed
    traces, metrics, path = simulated
    s = read_simulation(path)
    assert list(s.runs) == ["ideal", "rig"]
    assert s.design_sha256 == file_sha256(dpath) and s.code_version == "code-1"
    for mode, tr in traces.items():
        run = s.runs[mode]
        np.testing.assert_array_equal(run.time_s, tr.time_s)
        assert set(run.signals) == set(SIGNALS)
        for k in SIGNALS:
            np.testing.assert_array_equal(run.signals[k], tr.signals[k])
            assert run.units[k] == SIGNALS[k][0]
        assert run.units["time_s"] == "s"
        assert run.status == "completed" and run.scheme == tr.scheme and run.rates_hz == tr.rates_hz
        assert run.metrics["rms_e_i_mm"] == metrics[mode].rms_e_i_mm and run.metrics["in_domain"] is True
        np.testing.assert_array_equal(run.settling_times_s, metrics[mode].settling_times_s)
    with h5py.File(path, "r") as h5:
        ds = h5["simulation/rig/y"]
        assert ds.compression == "gzip" and ds.shuffle and ds.chunks is not None
        assert ds.attrs["units"] == "mm"
        assert h5.attrs["format"] == "dea-ic/simulation" and h5["spec"].attrs["text"] == DESIGNED_SPEC


def test_traces_readable_with_plain_h5py(designed, simulated, tmp_path):
    _, d, _, dpath = designed
    traces, _, spath = simulated
    out = write_traces(tmp_path / "traces.h5", read_design(dpath), read_simulation(spath))
    with h5py.File(out, "r") as h5:
        assert h5.attrs["format"] == "dea-ic/traces"
        assert h5.attrs["design_sha256"] == file_sha256(dpath)
        assert h5["spec"].attrs["text"] == DESIGNED_SPEC
        np.testing.assert_array_equal(h5["design/K"][()], d.K)
        assert h5["design"].attrs["status"] == "designed"
        assert [r["name"].decode() for r in h5["design/checks"][()]] == [c.name for c in d.verification.checks]
        for mode in ("ideal", "rig"):
            assert h5[f"{mode}/f_dea"].attrs["units"] == "N"
            np.testing.assert_array_equal(h5[f"{mode}/y"][()], traces[mode].signals["y"])
            assert "rms_e_i_mm" in h5[f"{mode}/metrics"].attrs


def test_traces_refuses_a_simulation_of_another_design(designed, simulated, tmp_path):
    ls, d, plant, _ = designed
    other = write_design(tmp_path / "other.h5", ls, d, plant, "code-2")  # other bytes -> other hash
    with pytest.raises(StaleResultError, match="re-run simulate"):
        write_traces(tmp_path / "traces.h5", read_design(other), read_simulation(simulated[2]))
    assert not (tmp_path / "traces.h5").exists()


def test_failed_write_leaves_previous_file_and_no_temp(designed, monkeypatch):
    ls, d, plant, path = designed
    before = path.read_bytes()
    real = hdf5._write

    def failing(group, name, *args, **kw):
        if name == "K":
            raise RuntimeError("disk full (simulated)")
        return real(group, name, *args, **kw)

    monkeypatch.setattr(hdf5, "_write", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_design(path, ls, d, plant, "code-2")
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir() if p.name.startswith(".")) == []


def test_write_creates_parents_and_leaves_no_temp(designed, tmp_path):
    ls, d, plant, _ = designed
    out = write_design(tmp_path / "a" / "b" / "design.h5", ls, d, plant, "x")
    assert out.exists() and os.listdir(out.parent) == ["design.h5"]


@pytest.mark.parametrize("content, match", [
    (None, "no such file"),
    (b"not an hdf5 file at all", "not an HDF5 file"),
])
def test_bad_files_raise_result_file_error(tmp_path, content, match):
    p = tmp_path / "design.h5"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(ResultFileError, match=match) as exc:
        read_design(p)
    assert str(p) in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ResultFileError, match=match):
        read_simulation(p)


def test_wrong_format_and_missing_entries(designed, simulated, tmp_path):
    _, _, _, dpath = designed
    with pytest.raises(ResultFileError, match="expected 'dea-ic/simulation'"):
        read_simulation(dpath)
    with pytest.raises(ResultFileError, match="expected 'dea-ic/design'"):
        read_design(simulated[2])
    broken = tmp_path / "broken.h5"
    broken.write_bytes(dpath.read_bytes())
    with h5py.File(broken, "a") as h5:
        del h5["design/lambda"]
    with pytest.raises(ResultFileError, match=r"missing dataset /design/lambda"):
        read_design(broken)
    newer = tmp_path / "newer.h5"
    newer.write_bytes(dpath.read_bytes())
    with h5py.File(newer, "a") as h5:
        h5.attrs["format_version"] = 99
    with pytest.raises(ResultFileError, match="format_version 99"):
        read_design(newer)


def test_file_sha256_matches_bytes(designed):
    import hashlib

    path = designed[3]
    assert file_sha256(path) == hashlib.sha256(Path(path).read_bytes()).hexdigest()
    with pytest.raises(ResultFileError, match="no such file"):
        file_sha256(path.parent / "nope.h5")
