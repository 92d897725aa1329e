"""Batch reruns: every spec runs, one failure does not stop the others, up-to-date results are
skipped by content (not by file times), damaged outputs are redone, and the summary names what
failed."""

from __future__ import annotations

import csv
import io

import pytest
from conftest import QUICK_RUN, run_cli

from dea_ic_cli.cli import EXIT_BATCH_FAILED

pytestmark = pytest.mark.slow

GOOD = "design: {grid_points: 12, y_min_mm: 2.2, y_max_mm: 3.2}\n" + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n"


def _rows(tmp_path):
    return {r["spec"]: r for r in csv.DictReader((tmp_path / "results" / "summary.csv").open())}


def _batch(tmp_path, jobs="1"):
    run_cli(["batch", "specs", "--jobs", jobs], tmp_path)
    return _rows(tmp_path)


def test_batch_runs_all_skips_up_to_date_and_names_failures(tmp_path):
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "good.yaml").write_text(GOOD)
    (specs / "infeasible.yaml").write_text(GOOD + "shaping: {M_s: 0.8}\n")
    (specs / "broken.yaml").write_text("profile: {kind: spring}\n")
    res = run_cli(["batch", "specs", "--jobs", "2"], tmp_path)
    assert res.code == EXIT_BATCH_FAILED
    assert "2 of 3 specs failed: broken, infeasible" in res.err
    rows = _rows(tmp_path)
    assert set(rows) == {"good", "infeasible", "broken"}
    assert rows["good"]["error"] == "" and rows["good"]["design"] == "designed"
    assert rows["good"]["steps"] == "design+simulate+report"
    assert float(rows["good"]["rms_e_i_ideal_mm"]) > 0
    assert rows["infeasible"]["design"] == "infeasible" and rows["infeasible"]["error"].startswith("[exit 3]")
    assert rows["broken"]["error"].startswith("[exit 2]")
    good = tmp_path / "results" / "good"
    assert (good / "traces.h5").exists() and not (good / "simulation.h5").exists()
    assert "| good |" in (tmp_path / "results" / "summary.md").read_text()
    page = (tmp_path / "results" / "index.html").read_text()
    assert 'href="good/traces.h5"' in page and 'src="good/figures/run_good.png"' in page
    assert page.count('<tr class="fail">') == 2

    # --json: one object with every row, the summary files and the failures
    import json

    doc = json.loads(run_cli(["batch", "specs", "--jobs", "1", "--json"], tmp_path).out)
    assert [r["spec"] for r in doc["rows"]] == ["broken", "good", "infeasible"]
    assert doc["failed"] == ["broken", "infeasible"] and doc["error"]["kind"] == "batch_failed"
    assert doc["summary"] == {"markdown": "results/summary.md", "csv": "results/summary.csv",
                              "html": "results/index.html"}

    # second run: the good spec is up to date and is not recomputed, its metrics still reported
    before = (good / "traces.h5").read_bytes()
    rows = _batch(tmp_path)
    assert rows["good"]["steps"] == "up to date"
    assert rows["good"]["rms_e_i_ideal_mm"] != ""
    assert (good / "traces.h5").read_bytes() == before

    # a comment in the spec is not a change
    (specs / "good.yaml").write_text("# a note\n" + GOOD)
    assert _batch(tmp_path)["good"]["steps"] == "up to date"


def test_batch_redoes_damaged_outputs_and_edited_specs(tmp_path):
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "good.yaml").write_text(GOOD)
    assert _batch(tmp_path)["good"]["steps"] == "design+simulate+report"
    good = tmp_path / "results" / "good"

    # an overwritten figure: only the report is redone
    (good / "figures" / "statics.png").write_bytes(b"not a figure")
    assert _batch(tmp_path)["good"]["steps"] == "report"
    # a truncated traces.h5 (its mtime is newer than everything): simulate is redone; the figures,
    # drawn from a simulation with the same identity, stay
    data = (good / "traces.h5").read_bytes()
    (good / "traces.h5").write_bytes(data[: len(data) // 2])
    assert _batch(tmp_path)["good"]["steps"] == "simulate"
    assert _batch(tmp_path)["good"]["steps"] == "up to date"
    # a lost manifest: nothing can be trusted, everything is redone
    (good / "manifest.json").unlink()
    assert _batch(tmp_path)["good"]["steps"] == "design+simulate+report"
    # editing a value reruns the whole chain
    (specs / "good.yaml").write_text(GOOD.replace("0.2}", "0.19}"))
    assert _batch(tmp_path)["good"]["steps"] == "design+simulate+report"


def test_two_specs_with_one_name_exit_2_before_anything_runs(tmp_path):
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "a.yaml").write_text(GOOD + "name: shared\n")
    (specs / "b.yaml").write_text(GOOD + "name: Shared\n")  # one folder on case-insensitive file systems
    (specs / "c.yaml").write_text(GOOD)
    res = run_cli(["batch", "specs", "--jobs", "1"], tmp_path)
    assert res.code == 2
    assert res.err.strip().splitlines() == [
        "error: specs/a.yaml and specs/b.yaml both name the experiment 'Shared' and would write the same results "
        "folder; allowed: one spec per name (set 'name:' in one of them)"]
    assert not (tmp_path / "results").exists()


def test_summary_shows_steps_that_never_settled_and_saturated_runs():
    """A nan settling time is a step that never settled: the worst settling is 'never', with the count,
    and the run's warnings are in the row."""
    import math
    from types import SimpleNamespace

    from dea_ic_cli.batch import Row, _fill_metrics, summary_csv, summary_markdown

    rig = SimpleNamespace(rms_e_i_mm=0.1, sensing_rms_mm=0.01, peak_v_kV=2.4, saturation_share=0.2,
                          settling_times_s=(0.12, math.nan, 0.2), static_e_i_mm=0.031)
    ideal = SimpleNamespace(rms_e_i_mm=0.05, saturation_share=0.0, settling_times_s=(0.1, 0.1))
    row = Row(spec="sat")
    _fill_metrics(row, {"ideal": ideal, "rig": rig})
    assert row.settling_rig_s == math.inf and row.unsettled_rig == "1/3" and row.rest_offset_rig_mm == 0.031
    assert row.warnings == "rig: 1/3 steps never settled; rig: saturated 20%"
    md = summary_markdown([row])
    assert "| never | 1/3 | 0.031 |" in md and "rig: saturated 20%" in md
    rows = list(csv.DictReader(io.StringIO(summary_csv([row]))))
    assert rows[0]["settling_rig_s"] == "inf" and float(rows[0]["settling_rig_s"]) == math.inf
    # every step settled: the worst one, no warning
    rig.settling_times_s, rig.saturation_share = (0.12, 0.3), 0.01
    row = Row(spec="ok")
    _fill_metrics(row, {"rig": rig})
    assert (row.settling_rig_s, row.unsettled_rig, row.warnings) == (0.3, "0/2", "")
    rig.static_e_i_mm = None  # a traces.h5 written before the resting offset was stored
    row = Row(spec="old")
    _fill_metrics(row, {"rig": rig})
    assert math.isnan(row.rest_offset_rig_mm)
