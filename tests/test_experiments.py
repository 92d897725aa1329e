"""Every shipped experiment, end to end: `dea-ic batch specs/` in a temporary folder, then the
paper's observations (Sec. IV-C..E) checked on the stored results.

The specs run at their full durations and rates; only the *storage* is decimated (every 20th
20 kHz sample, `simulation.decimate`) so that the run fits on a CI disk: metrics are computed
before decimation.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from dea_ic_cli.cli import app
from dea_ic_cli.io.hdf5 import read_traces

SPECS = Path(__file__).resolve().parents[1] / "specs"
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]
"""The batch of every shipped spec is built in the first test's setup: about 75 s on a quiet 2-core
machine, several times that on a loaded one, so this module has a longer limit than the suite's."""
STORAGE_DECIMATION = 20

SINE = ("fig8a", "fig8c", "fig9a", "fig9c", "identified")
AM_SQUARE = ("fig8b", "fig8d", "fig9b", "fig9d")
MSD = ("fig10a", "fig10b", "fig10c")
ROBUST = {"fig9d-robust": "fig9d"}
"""Robust specs (an uncertainty box) and the shipped spec whose profile and sensing they share."""

RMS_ERROR_SHARE_OF_STROKE = 0.10
SETTLING_LIMIT_S = 0.5
SENSING_SHARE_OF_STROKE = 0.03
SPIKE_OVER_RMS = 5.0
"""Fig. 10: 'the displacement exhibits a spike every time the force undergoes a sudden change'."""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("experiments")
    specs = tmp / "specs"
    specs.mkdir()
    for p in sorted(SPECS.glob("*.yaml")):
        data = yaml.safe_load(p.read_text())
        data.setdefault("simulation", {})["decimate"] = STORAGE_DECIMATION
        (specs / p.name).write_text(yaml.safe_dump(data, sort_keys=False))
    old = os.getcwd()
    os.chdir(tmp)
    try:
        res = CliRunner().invoke(app, ["batch", "specs", "--out", "results", "--jobs", "2"], catch_exceptions=False)
    finally:
        os.chdir(old)
    return tmp / "results", res


def _runs(results_dir: Path, name: str):
    """(design, runs, metrics) from the deliverable traces.h5 alone."""
    t = read_traces(results_dir / name / "traces.h5")
    return t.design, t.runs, t.metrics


def test_batch_succeeds_for_every_spec(results):
    results_dir, res = results
    assert res.exit_code == 0, res.stdout + res.stderr
    rows = list(csv.DictReader((results_dir / "summary.csv").open()))
    assert sorted(r["spec"] for r in rows) == sorted(p.stem for p in SPECS.glob("*.yaml"))
    for r in rows:
        assert r["error"] == "" and r["design"] == "designed"
        assert (results_dir / r["spec"] / "traces.h5").exists()
        assert len(list((results_dir / r["spec"] / "figures").glob("*.png"))) == 6  # frequency.png included


def test_the_batch_page_shows_every_experiment_and_its_links_resolve(results):
    from test_page import _Links

    results_dir, _ = results
    html = (results_dir / "index.html").read_text(encoding="utf-8")
    p = _Links()
    p.feed(html)
    files = [u for u in p.links if not u.startswith("#")]
    assert [u for u in files if not (results_dir / u).is_file()] == []
    for spec in SPECS.glob("*.yaml"):
        assert f'id="{spec.stem}"' in html and f'src="{spec.stem}/figures/run_{spec.stem}.png"' in html
    assert '<tr class="fail">' not in html and 'class="bad"' not in html


@pytest.mark.parametrize("name", sorted(p.stem for p in SPECS.glob("*.yaml")))
def test_every_experiment_verifies_completes_and_respects_v_max(results, name):
    d, runs, metrics = _runs(results[0], name)
    assert d.verification.passed and all(c.passed for c in d.verification.checks)
    assert set(runs) == {"ideal", "rig"}
    v_max = d.statics.v_max_kV
    for mode, run in runs.items():
        assert run.status == "completed", (mode, run.message)
        assert metrics[mode].in_domain
        assert metrics[mode].peak_v_kV <= v_max
        assert np.nanmax(run.signals["v_in"]) <= v_max


@pytest.mark.parametrize("name", SINE)
def test_sine_experiments_follow_the_desired_curve(results, name):
    _, _, metrics = _runs(results[0], name)
    for mode, m in metrics.items():
        assert m.rms_e_i_mm < RMS_ERROR_SHARE_OF_STROKE * m.stroke_mm, mode


def test_every_shipped_spec_is_checked_for_its_kind():
    assert sorted(SINE + AM_SQUARE + MSD + tuple(ROBUST)) == sorted(p.stem for p in SPECS.glob("*.yaml"))


@pytest.mark.parametrize("name", AM_SQUARE + tuple(ROBUST))
def test_am_square_error_settles_after_each_step(results, name):
    _, _, metrics = _runs(results[0], name)
    for mode in ("ideal", "rig"):
        st = np.array(metrics[mode].settling_times_s)
        assert st.size >= 15 and np.all(np.isfinite(st)) and st.max() < SETTLING_LIMIT_S, (mode, st)


@pytest.mark.parametrize("name", SINE + AM_SQUARE + MSD)
def test_self_sensing_error_is_a_few_percent_of_the_stroke(results, name):
    _, _, metrics = _runs(results[0], name)
    m = metrics["rig"]
    assert m.sensing_rms_mm < SENSING_SHARE_OF_STROKE * m.stroke_mm


@pytest.mark.parametrize("name", sorted(ROBUST))
def test_a_robust_spec_senses_no_worse_than_its_nominal_sibling(results, name):
    """The box's common force window is narrower (fig9d-robust: 0.027-0.052 N against fig9d's
    0.013-0.050 N), so its stroke is smaller and the share of the stroke is no measure of the
    sensing: the self-sensing error itself must be no larger than that of the shipped spec with the
    same profile, probe and RLS (fig9d runs the observer, fig9d-robust the filtered derivative)."""
    _, _, metrics = _runs(results[0], name)
    _, _, sibling = _runs(results[0], ROBUST[name])
    assert metrics["rig"].sensing_rms_mm <= sibling["rig"].sensing_rms_mm


@pytest.mark.parametrize("name", MSD)
def test_dynamic_profile_spikes_at_each_force_step(results, name):
    _, _, metrics = _runs(results[0], name)
    for mode, m in metrics.items():
        assert m.peak_e_i_mm > SPIKE_OVER_RMS * m.rms_e_i_mm, mode
