"""Command line: exit codes, one-line errors, files written, the design -> simulate -> report flow."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from dea_ic_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
FAST_DESIGN = "design: {grid_points: 12}\n"
SHORT_RUN = "simulation: {duration_s: 1.5, warmup_s: 0.5}\n"


def run(args, cwd: Path):
    """Invoke the CLI in ``cwd`` and return (exit code, stdout, stderr)."""
    import os

    old = os.getcwd()
    os.chdir(cwd)
    try:
        res = CliRunner().invoke(app, args, catch_exceptions=False)
    finally:
        os.chdir(old)
    return res.exit_code, res.stdout, res.stderr


def write(tmp: Path, name: str, text: str) -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(text)
    return p


def test_no_subcommand_prints_help(tmp_path):
    code, out, _ = run([], tmp_path)
    assert "design" in out and "simulate" in out and "report" in out and code in (0, 2)
    code, out, _ = run(["--version"], tmp_path)
    assert code == 0 and out.startswith("dea-ic ")


@pytest.mark.parametrize("cmd", ["validate", "design", "verify", "simulate", "report", "batch"])
def test_every_subcommand_has_help_with_an_example(cmd, tmp_path):
    code, out, _ = run([cmd, "--help"], tmp_path)
    assert code == 0 and "Example: dea-ic" in out


def test_bad_spec_is_one_line_exit_2_and_writes_nothing(tmp_path):
    spec = write(tmp_path, "bad", "profile: {kind: linaer}\n")
    code, out, err = run(["design", str(spec)], tmp_path)
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == [f"error: {spec}: profile.kind: 'linaer' is not one of linear, softening, stiffening, msd"]
    assert "Traceback" not in out + err
    assert not (tmp_path / "results" / "bad").exists()


def test_bad_spec_through_the_console_script(tmp_path):
    """The installed entry point, as a user runs it: exit 2, one line on stderr, no traceback."""
    spec = write(tmp_path, "bad", "design: {grid_points: many}\n")
    res = subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", "validate", str(spec)], cwd=tmp_path,
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [f"error: {spec}: design.grid_points: 'many' is not a number "
                                               "(an integer is required)"]


def test_design_writes_verified_design_and_json(tmp_path):
    spec = write(tmp_path, "lin", FAST_DESIGN + "profile: {k_star_N_per_mm: 0.2}\n")
    code, out, err = run(["design", str(spec), "--json"], tmp_path)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["status"] == "designed" and len(summary["K"]) == 3
    assert all(c["passed"] for c in summary["checks"])
    f = tmp_path / "results" / "lin" / "design.h5"
    with h5py.File(f) as h5:
        assert h5["design/K"].attrs["units"] is not None
    assert not list(f.parent.glob(".*tmp*"))  # no temporary file left behind
    code, out, _ = run(["verify", str(f)], tmp_path)
    assert code == 0 and "certificate verified" in out


def test_infeasible_design_exits_3(tmp_path):
    spec = write(tmp_path, "hard", FAST_DESIGN + "shaping: {M_s: 0.8}\n")
    code, out, err = run(["design", str(spec)], tmp_path)
    assert code == 3
    assert err.strip().splitlines()[-1].startswith("error: design infeasible: the smallest lambda")
    assert "INFEASIBLE" in out


def test_simulate_without_current_experiment_exits_2(tmp_path):
    code, _, err = run(["simulate"], tmp_path)
    assert code == 2 and "run 'dea-ic design SPEC' first" in err
    code, _, err = run(["report"], tmp_path)
    assert code == 2 and "run 'dea-ic design SPEC' first" in err


def test_three_command_flow_and_stale_chain(tmp_path):
    """The README quick start on a shortened spec: design, then simulate and report without arguments."""
    spec = write(tmp_path, "flow", FAST_DESIGN + SHORT_RUN + "profile: {k_star_N_per_mm: 0.2}\n"
                 "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.04, amplitude_N: 0.02}\n")
    code, out, err = run(["design", str(spec)], tmp_path)
    assert code == 0, err
    assert "now current" in out
    code, out, err = run(["simulate"], tmp_path)
    assert code == 0, err
    assert "experiment: flow (current)" in out
    code, out, err = run(["report"], tmp_path)
    assert code == 0, err
    res = tmp_path / "results" / "flow"
    pngs = sorted(p.name for p in (res / "figures").glob("*.png"))
    assert {"statics.png", "verification.png", "run_flow.png"} <= set(pngs)
    with h5py.File(res / "traces.h5") as h5:
        assert {"ideal", "rig"} <= set(h5.keys())
        assert h5["rig/y"].attrs["units"] == "mm"
    # the design changes after its simulation: report refuses, unless --force
    design_h5 = res / "design.h5"
    design_h5.write_bytes(design_h5.read_bytes())  # same content: same hash, still accepted
    code, _, err = run(["report"], tmp_path)
    assert code == 0, err
    time.sleep(1.1)  # design.h5 records its creation time to the second: a new design, new bytes
    code, _, err = run(["design", str(spec), "--out", "other"], tmp_path)
    assert code == 0, err
    (res / "design.h5").write_bytes((tmp_path / "other" / "flow" / "design.h5").read_bytes())
    code, _, err = run(["report", str(res)], tmp_path)
    assert code == 2 and "design changed after its simulation" in err
    # the spec changes after its design: simulate and report refuse, unless --force
    spec.write_text(spec.read_text() + "# edited\n")
    code, _, err = run(["simulate"], tmp_path)
    assert code == 2 and "changed after its design" in err
    code, _, err = run(["report"], tmp_path)
    assert code == 2 and "changed after its design" in err
    code, _, err = run(["report", "--force"], tmp_path)
    assert code == 0, err
