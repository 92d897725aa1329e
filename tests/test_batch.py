"""Batch reruns: every spec runs, one failure does not stop the others, up-to-date results are
skipped by content (not by file times), damaged outputs are redone, and the summary names what
failed."""

from __future__ import annotations

import csv

import pytest
from conftest import QUICK_RUN, run_cli

from dea_ic_cli.cli import EXIT_BATCH_FAILED

pytestmark = pytest.mark.slow

GOOD = "design: {grid_points: 12}\n" + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n"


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
