"""Batch reruns: every spec runs, one failure does not stop the others, up-to-date results are
skipped, and the summary names what failed."""

from __future__ import annotations

import csv
import os

from typer.testing import CliRunner

from dea_ic_cli.cli import EXIT_BATCH_FAILED, app

QUICK = ("design: {grid_points: 12}\nsimulation: {duration_s: 1.0, warmup_s: 0.3, modes: [ideal]}\n"
         "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.04, amplitude_N: 0.02}\n")


def invoke(args, cwd):
    old = os.getcwd()
    os.chdir(cwd)
    try:
        return CliRunner().invoke(app, args, catch_exceptions=False)
    finally:
        os.chdir(old)


def test_batch_runs_all_skips_up_to_date_and_names_failures(tmp_path):
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "good.yaml").write_text(QUICK + "profile: {k_star_N_per_mm: 0.2}\n")
    (specs / "infeasible.yaml").write_text(QUICK + "profile: {k_star_N_per_mm: 0.2}\nshaping: {M_s: 0.8}\n")
    (specs / "broken.yaml").write_text("profile: {kind: spring}\n")
    res = invoke(["batch", "specs", "--jobs", "2"], tmp_path)
    assert res.exit_code == EXIT_BATCH_FAILED
    assert "2 of 3 specs failed: broken, infeasible" in res.stderr
    rows = {r["spec"]: r for r in csv.DictReader((tmp_path / "results" / "summary.csv").open())}
    assert set(rows) == {"good", "infeasible", "broken"}
    assert rows["good"]["error"] == "" and rows["good"]["design"] == "designed"
    assert float(rows["good"]["rms_e_i_ideal_mm"]) > 0
    assert rows["infeasible"]["design"] == "infeasible" and rows["infeasible"]["error"].startswith("[exit 3]")
    assert rows["broken"]["error"].startswith("[exit 2]")
    assert (tmp_path / "results" / "good" / "traces.h5").exists()
    assert "| good |" in (tmp_path / "results" / "summary.md").read_text()
    # second run: the good spec is up to date and is not recomputed
    mtime = (tmp_path / "results" / "good" / "simulation.h5").stat().st_mtime_ns
    res = invoke(["batch", "specs", "--jobs", "1"], tmp_path)
    rows = {r["spec"]: r for r in csv.DictReader((tmp_path / "results" / "summary.csv").open())}
    assert rows["good"]["steps"] == "up to date"
    assert (tmp_path / "results" / "good" / "simulation.h5").stat().st_mtime_ns == mtime
    # editing the spec reruns its whole chain
    (specs / "good.yaml").write_text(QUICK + "profile: {k_star_N_per_mm: 0.19}\n")
    invoke(["batch", "specs", "--jobs", "1"], tmp_path)
    rows = {r["spec"]: r for r in csv.DictReader((tmp_path / "results" / "summary.csv").open())}
    assert rows["good"]["steps"] == "design+simulate+report"
