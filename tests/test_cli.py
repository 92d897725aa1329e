"""Command line: exit codes, one-line errors, files written, the design -> simulate -> report flow."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import pytest
from conftest import DESIGNED_SPEC, FAST_DESIGN, run_cli, write_spec

SHORT_RUN = "simulation: {duration_s: 1.5, warmup_s: 0.5}\n"
WINDOW_FORCE = "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.04, amplitude_N: 0.02}\n"
"""0.02-0.06 N, inside the k* = 0.2 N/mm window (the default 0.006-0.026 N needs u < 0 at its low end)."""
FLOW_SPEC = FAST_DESIGN + SHORT_RUN + "profile: {k_star_N_per_mm: 0.2}\n" + WINDOW_FORCE
LIN_SPEC = FAST_DESIGN + "profile: {k_star_N_per_mm: 0.2}\n" + WINDOW_FORCE


def test_no_subcommand_prints_help_as_a_usage_error(tmp_path):
    res = run_cli([], tmp_path)
    # no subcommand is a usage error for click (exit 2, the code docs/cli.md gives to usage errors)
    assert res.code == 2
    assert "design" in res.out and "simulate" in res.out and "report" in res.out
    res = run_cli(["--version"], tmp_path)
    assert res.code == 0 and res.out.startswith("dea-ic ")


@pytest.mark.parametrize("cmd", ["validate", "design", "verify", "simulate", "report", "batch", "montecarlo", "sweep"])
def test_every_subcommand_has_help_with_an_example(cmd, tmp_path):
    res = run_cli([cmd, "--help"], tmp_path)
    assert res.code == 0 and "Example: dea-ic" in res.out


def test_bad_spec_is_one_line_exit_2_and_writes_nothing(tmp_path):
    spec = write_spec(tmp_path, "bad", "profile: {kind: linaer}\n")
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 2
    lines = [ln for ln in res.err.splitlines() if ln.strip()]
    # paths are shown relative to the working directory, as the user would type them
    assert lines == [f"error: {spec.name}: profile.kind: 'linaer' is not one of linear, softening, stiffening, msd"]
    assert "Traceback" not in res.out + res.err
    assert not (tmp_path / "results" / "bad").exists()


@pytest.mark.slow
def test_bad_spec_through_the_console_script(tmp_path):
    """The installed entry point, as a user runs it: exit 2, one line on stderr, no traceback."""
    spec = write_spec(tmp_path, "bad", "design: {grid_points: many}\n")
    res = subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", "validate", str(spec)], cwd=tmp_path,
                         capture_output=True, text=True, check=False)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [f"error: {spec.name}: design.grid_points: 'many' is not a number "
                                               "(an integer is required)"]


def test_design_writes_verified_design_and_json(tmp_path):
    spec = write_spec(tmp_path, "lin", LIN_SPEC)
    res = run_cli(["design", str(spec), "--json"], tmp_path)
    assert res.code == 0, res.err
    summary = json.loads(res.out)
    assert summary["status"] == "designed" and len(summary["K"]) == 3
    # 9 of the certificate, 4 of the loop, 3 of the operating point
    assert [c["passed"] for c in summary["checks"]] == [True] * 16
    assert summary["checks"][-1]["kind"] == "op_static_error"
    assert summary["checks"][-1]["name"].startswith("operating point: static error")  # the kind's label
    f = tmp_path / "results" / "lin" / "design.h5"
    with h5py.File(f) as h5:
        assert h5["design/K"].attrs["units"] == "kV^2 per unit of each x_m entry (K_element_units)"
        assert list(h5["design"].attrs["state_units"]) == ["mm s", "mm", "mm/s"]
    assert not list(f.parent.glob(".*tmp*"))  # no temporary file left behind
    res = run_cli(["verify", str(f)], tmp_path)
    assert res.code == 0 and "certificate verified (16 checks passed)" in res.out


def test_infeasible_design_exits_3(tmp_path):
    spec = write_spec(tmp_path, "hard", FAST_DESIGN + "shaping: {M_s: 0.8}\n")
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 3
    assert res.err.strip().splitlines()[-1].startswith("error: design infeasible: design.lambda = 1 is not above "
                                                       "the shaping filter's own feedthrough")
    assert "INFEASIBLE" in res.out


def test_simulate_without_current_experiment_exits_2(tmp_path):
    for cmd in ("simulate", "report"):
        res = run_cli([cmd], tmp_path)
        assert res.code == 2 and "run 'dea-ic design SPEC' first" in res.err


def test_a_results_file_of_the_previous_format_is_exit_6(tmp_path):
    spec = write_spec(tmp_path, "old", FAST_DESIGN)
    (tmp_path / "results" / "old").mkdir(parents=True)
    with h5py.File(tmp_path / "results" / "old" / "design.h5", "w") as h5:
        h5.attrs["format"], h5.attrs["format_version"] = "dea-ic/design", 1
    res = run_cli(["simulate", str(spec)], tmp_path)
    assert res.code == 6
    assert res.err.strip().splitlines() == ["error: results/old/design.h5: results format 1 "
                                            "(written by an older dea-ic) is not read by this version (format 2); "
                                            "rerun 'dea-ic design SPEC'"]


@pytest.mark.slow
def test_three_command_flow_and_stale_chain(tmp_path):
    """The README quick start on a shortened spec: design, then simulate and report without arguments;
    then what makes the chain stale and what does not."""
    spec = write_spec(tmp_path, "flow", FLOW_SPEC)
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 0, res.err
    assert "now current" in res.out
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 0, res.err
    assert "experiment: flow (current)" in res.out
    res = run_cli(["report"], tmp_path)
    assert res.code == 0, res.err
    out = tmp_path / "results" / "flow"
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert pngs == ["capacitance.png", "frequency.png", "run_flow.png", "sensing_flow.png", "statics.png",
                    "verification.png"]
    assert sorted(p.name for p in out.iterdir()) == ["design.h5", "figures", "manifest.json", "traces.h5"]
    with h5py.File(out / "traces.h5") as h5:
        assert list(h5["runs"]) == ["ideal", "rig"]
        assert h5["runs/rig/signals/y"].attrs["units"] == "mm"
        assert h5.attrs["stale_chain"] == ""

    # designing identical inputs again gives the same design content: the traces stay valid, and
    # so do the figures (none is drawn again)
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 0, res.err
    res = run_cli(["report"], tmp_path)
    assert res.code == 0, res.err
    assert _figure_lines(res.out) == {p: True for p in pngs}
    # an altered figure: its set (the run figures) is drawn again, the design figures are kept
    (out / "figures" / "sensing_flow.png").write_bytes(b"edited")
    res = run_cli(["report"], tmp_path)
    assert res.code == 0, res.err
    assert _figure_lines(res.out) == {p: not p.endswith("_flow.png") for p in pngs}
    assert (out / "figures" / "sensing_flow.png").read_bytes().startswith(b"\x89PNG")

    # a comment-only edit of the spec changes nothing the design depends on
    spec.write_text("# tuned on the bench\n" + spec.read_text().replace("{k_star_N_per_mm: 0.2}",
                                                                      "{k_star_N_per_mm: 0.20}  # N/mm"))
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 0, res.err
    assert "changed" not in res.err

    # the design changes after its simulation: report refuses, unless --force
    spec_b = write_spec(tmp_path, "other", "name: flow\n" + FLOW_SPEC.replace("grid_points: 12", "grid_points: 13"))
    res = run_cli(["design", str(spec_b), "--out", "elsewhere"], tmp_path)
    assert res.code == 0, res.err
    spec.write_text(spec_b.read_text())  # the flow spec now asks for the other design
    (out / "design.h5").write_bytes((tmp_path / "elsewhere" / "flow" / "design.h5").read_bytes())
    res = run_cli(["report", str(out)], tmp_path)
    assert res.code == 2 and "the design changed after its simulation" in res.err
    assert "rerun 'dea-ic simulate', or pass --force" in res.err

    # the spec changes after its design: simulate and report refuse, unless --force
    spec.write_text(spec.read_text().replace("mean_N: 0.04", "mean_N: 0.041"))
    for cmd in (["simulate"], ["report"]):
        res = run_cli(cmd, tmp_path)
        assert res.code == 2 and "changed after its design" in res.err, (cmd, res.err)
    res = run_cli(["simulate", "--force"], tmp_path)
    assert res.code == 0, res.err
    assert "continuing because of --force" in res.err
    with h5py.File(out / "traces.h5") as h5:
        assert "changed after its design" in h5.attrs["stale_chain"]
    res = run_cli(["report", "--force"], tmp_path)
    assert res.code == 0, res.err
    assert _figure_lines(res.out) == {p: False for p in pngs}  # another design, other runs: all drawn


def _figure_lines(out: str) -> dict[str, bool]:
    """Figure name -> whether report kept it as up to date, from report's lines."""
    lines = [ln.split() for ln in out.splitlines() if "/figures/" in ln]
    return {ln[0].rsplit("/", 1)[1]: ln[1:] == ["(up", "to", "date)"] for ln in lines}


@pytest.mark.slow
def test_an_edited_force_csv_makes_the_design_stale(tmp_path):
    (tmp_path / "force.csv").write_text("time_s,force_N\n0,0.03\n1,0.05\n")
    spec = write_spec(tmp_path, "csv", "profile: {k_star_N_per_mm: 0.2}\n"
                      "design: {grid_points: 12, y_min_mm: 2.2, y_max_mm: 3.2, f_min_N: 0.02, f_max_N: 0.06}\n"
                      "force: {kind: csv, path: force.csv}\n"
                      "simulation: {duration_s: 0.3, warmup_s: 0.1, modes: [ideal]}\n")
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 0, res.err
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 0, res.err
    (tmp_path / "force.csv").write_text("time_s,force_N\n0,0.03\n1,0.055\n")
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 2 and "the force CSV file changed" in res.err


def test_uncompressed_storage_keeps_the_design_current_and_is_recorded(tmp_path):
    """simulation.storage_compression changes how traces.h5 encodes the samples, not the samples:
    the design made with gzip is run without --force, the file says none, the samples are the
    gzip run's to the bit, and the manifest no longer counts the gzip simulation as current."""
    from dea_ic_cli.identity import step_is_current
    from dea_ic_cli.io.hdf5 import read_traces

    run_spec = "simulation: {duration_s: 0.3, warmup_s: 0.1, modes: [ideal]}\n"
    spec = write_spec(tmp_path, "raw", LIN_SPEC + run_spec)
    assert run_cli(["design", str(spec), "-q"], tmp_path).code == 0
    assert run_cli(["simulate", "-q"], tmp_path).code == 0
    results = tmp_path / "results" / "raw"
    gz = read_traces(results / "traces.h5")
    key = json.loads((results / "manifest.json").read_text())["steps"]["simulate"]["key"]
    spec.write_text(LIN_SPEC + run_spec.replace("modes: [ideal]", "modes: [ideal], storage_compression: none"))
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 0, res.err
    assert "changed after its design" not in res.err and "-> results/raw/traces.h5 (float64, none)" in res.out
    raw = read_traces(results / "traces.h5")
    assert (gz.storage_compression, raw.storage_compression) == ("gzip", "none") and raw.stale_chain == ""
    for name, x in gz.runs["ideal"].signals.items():
        assert x.tobytes() == raw.runs["ideal"].signals[name].tobytes(), name
    with h5py.File(results / "traces.h5", "r") as h5:
        assert h5["runs/ideal/signals/y"].compression is None
    assert step_is_current(results, "simulate", key) == "simulate: inputs changed"


# -- issue 11: silent wrong answers, memory, path safety -------------------------------------------
ABOVE = ("design: {grid_points: 12, y_min_mm: 0.9, y_max_mm: 4.0, f_min_N: 0.015, f_max_N: 0.03}\n"
         "profile: {kind: linear, k_star_N_per_mm: 0.013, y0_star_mm: 4.0}\n"
         "simulation: {duration_s: 1.0, warmup_s: 0.2, modes: [ideal]}\n")
"""A soft spring whose achievable force window (0 V to 2.5 kV) has a hole at 0.034-0.039 N and
ends at 0.044 N (model.statics.profile_region_check on the reference plant).  The design covers
0.015-0.03 N (its operating-point check holds there); the runs then apply forces beyond it."""


@pytest.mark.parametrize("force, applied", [
    ("{kind: steps, points: [[0, 0.01], [0.5, 0.05]]}", r"0\.05 N \(first at t = 0\.5 s\)"),
    ("{kind: am_square, low_N: 0.01, high_N: 0.06, carrier_period_s: 0.4, envelope_period_s: 0.4}",
     r"0\.06 N \(first at t = 0\.2 s\)"),
    ("{kind: am_square, low_N: 0.01, high_N: 0.06, carrier_period_s: 0.4, envelope_period_s: 0.8}",
     r"0\.035 N \(first at t = 0\.2 s\)"),  # a pulse level inside the window's hole
])
def test_a_force_beyond_the_achievable_region_warns_and_runs_for_every_kind(tmp_path, force, applied):
    """Steps and AM levels above the window (and jumping over its hole): a warning naming the applied
    force and when, the run, its traces; never an internal error."""
    import re

    spec = write_spec(tmp_path, "above", ABOVE + f"force: {force}\n")
    res = run_cli(["simulate", str(spec)], tmp_path)
    assert res.code in (0, 5), res.err
    assert "internal error" not in res.err
    assert re.search(r"warning: the reference force " + applied + " asks for a desired displacement outside the "
                     r"achievable region", res.err), res.err
    assert (tmp_path / "results" / "above" / "traces.h5").exists()


def test_a_run_that_saturates_and_never_settles_says_so(tmp_path):
    spec = write_spec(tmp_path, "above", ABOVE + "force: {kind: steps, points: [[0, 0.01], [0.5, 0.05]]}\n")
    res = run_cli(["simulate", str(spec)], tmp_path)
    assert res.code == 0, res.err
    assert "warning: ideal: 1 of 1 force steps never settled" in res.err
    assert "warning: ideal: u sat at a voltage limit during" in res.err


def test_a_force_in_the_probe_strip_below_v_max_warns_for_rig_runs():
    """k* = 0.2 N/mm: 0.077 N is reachable with 2.5 kV (window up to 0.0779 N) but not within the
    2.45 kV the 50 V probe leaves in rig mode (window up to 0.0755 N)."""
    from dea_ic_cli.design.synthesis import model_from_spec
    from dea_ic_cli.pipeline import reference_region_warnings
    from dea_ic_cli.spec import parse_spec

    text = "profile: {k_star_N_per_mm: 0.2}\nforce: {kind: steps, points: [[0, 0.01], [2, 0.077]]}\n"
    for modes, expected in (("[ideal, rig]", 1), ("[ideal]", 0)):
        loaded = parse_spec(text + f"simulation: {{modes: {modes}}}\n")
        plant, profile, _ = model_from_spec(loaded)
        warnings = reference_region_warnings(loaded, plant, profile, None, (0.5, 5.0))
        assert len(warnings) == expected, warnings
        if expected:
            assert warnings[0].startswith("rig: the reference force 0.077 N (first at t = 2 s) needs an actuation "
                                          "voltage outside 0.05-2.45 kV")


def test_csv_force_warns_when_held_and_is_checked_against_the_achievable_region(tmp_path):
    (tmp_path / "rec.csv").write_text("time_s,force_N\n0.5,0.01\n2,0.06\n")
    spec = write_spec(tmp_path, "rec", FAST_DESIGN + "force: {kind: csv, path: rec.csv}\n"
                 "simulation: {duration_s: 5, warmup_s: 0.2}\n")
    res = run_cli(["validate", str(spec)], tmp_path)
    assert res.code == 0, res.err
    assert ("warning: force.path: 'rec.csv' starts at t = 0.5 s: its first force 0.01 N is held from t = 0" in res.err)
    assert ("warning: force.path: 'rec.csv' ends at t = 2 s, before simulation.duration_s = 5 s: its last force "
            "0.06 N is held from there" in res.err)
    res = run_cli(["design", str(spec)], tmp_path)
    assert "the desired profile leaves the achievable region" in res.err, res.out + res.err


def test_csv_errors_name_the_spec_file(tmp_path):
    (tmp_path / "rec.csv").write_text("time_s,force_N\n0,0.01\n0,0.02\n")
    spec = write_spec(tmp_path, "rec", "force: {kind: csv, path: rec.csv}\n")
    for cmd in (["validate", str(spec)], ["design", str(spec)], ["simulate", str(spec)]):
        res = run_cli(cmd, tmp_path)
        assert res.code == 2
        assert res.err.strip().splitlines() == [f"error: {spec.name}: force.path: 'rec.csv' line 3: time 0 s is not "
                                                f"later than the previous 0 s; allowed: strictly increasing times"]


def test_a_run_too_large_for_the_memory_is_refused_before_it_starts(tmp_path, monkeypatch):
    import re

    import dea_ic_cli.resources as resources
    from dea_ic_cli.spec import parse_spec

    # the runner streams to traces.h5: 3600 s at 200 kHz (some 270 GB of samples) needs no more
    # memory than a short run
    spec = write_spec(tmp_path, "huge", "simulation: {duration_s: 3600, acquisition_rate_hz: 200000}\n")
    assert run_cli(["validate", str(spec)], tmp_path).code == 0
    short = resources.run_memory_bytes(parse_spec(FAST_DESIGN).spec.simulation, ["ideal", "rig"])
    huge = resources.run_memory_bytes(parse_spec(spec.read_text()).spec.simulation, ["ideal", "rig"])
    assert huge == short
    # a machine with 0.4 GB free: simulate refuses before running anything
    monkeypatch.setattr(resources, "available_memory_bytes", lambda: 4 * 10**8)
    spec = write_spec(tmp_path, "long", LIN_SPEC + "simulation: {duration_s: 120}\n")
    res = run_cli(["simulate", str(spec)], tmp_path)
    assert res.code == 2
    assert re.search(r"needs about 0\.\d GB of memory; allowed: at most 0\.2 GB here \(50% of the 0\.4 GB available\)",
                     res.err), res.err
    assert not (tmp_path / "results" / "long" / "traces.h5").exists()


@pytest.mark.parametrize("file_name, text", [("..yaml", ""), ("...yaml", ""), ("x.yaml", "name: '..'\n"),
                                             ("y.yaml", "name: '.'\n")])
def test_a_spec_named_by_dots_writes_nothing_anywhere(tmp_path, file_name, text):
    work = tmp_path / "work"
    work.mkdir()
    (work / file_name).write_text(FAST_DESIGN + text)
    res = run_cli(["design", file_name, "--out", "results"], work)
    assert res.code == 2 and "is not a usable results folder name" in res.err
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted(["work", file_name])


@pytest.mark.parametrize("text, message", [
    ("design: {y_min_mm: 0.5, y_max_mm: 5.0}\nprofile: {kind: softening, k_star_N_per_mm: 0.1, alpha_per_mm: 0.9}\n",
     "profile.alpha_per_mm: 0.9 makes the desired force k*(y) (y0* - y) turn back at y = 1.79 mm"),
    ("design: {y_min_mm: 0.5, y_max_mm: 5.0}\n"
     "plant: {kind: identified, identified: {m_g: 2.0, a21: [-5000], a22: [-50], a23: [1.0e5], a31: [0.04], "
     "a33: [-2], b21: [-1], Ce_nF: [0.11], Re_kohm: [20]}}\n",
     "plant: b21(y) must be positive on the design domain"),
    # an auto domain: its start already holds the desired displacements, where b21 < 0
    ("plant: {kind: identified, identified: {m_g: 2.0, a21: [-5000], a22: [-50], a23: [1.0e5], a31: [0.04], "
     "a33: [-2], b21: [-1], Ce_nF: [0.11], Re_kohm: [20]}}\n",
     "design.domain: auto: the desired displacements"),
])
def test_validate_refuses_what_design_would_refuse_naming_the_spec(tmp_path, text, message):
    spec = write_spec(tmp_path, "model", text)
    for cmd in ("validate", "design"):
        res = run_cli([cmd, str(spec)], tmp_path)
        assert res.code == 2
        assert res.err.strip().splitlines()[-1].startswith(f"error: {spec.name}: {message}")


def test_a_tampered_gain_fails_verify(tmp_path):
    """design.h5 whose K was multiplied by 3: (24) certifies Y P1^-1, not 3 K.  Edited in place the
    file no longer matches its content hash (exit 6); rewritten consistently, with a fresh hash, the
    certificate check (32) fails it (exit 4)."""
    import dataclasses

    from dea_ic_cli.io.hdf5 import read_design, write_design
    from dea_ic_cli.spec import load_spec

    spec = write_spec(tmp_path, "lin", LIN_SPEC)
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 0, res.err
    f = tmp_path / "results" / "lin" / "design.h5"
    df = read_design(f)
    write_design(f, load_spec(spec), df.inputs, dataclasses.replace(df.design, K=3.0 * df.design.K))
    res = run_cli(["verify", str(f)], tmp_path)
    assert res.code == 4
    assert "K = Y P1^-1 (32), relative difference of the stored K: 2 <= 1e-06 -> FAILED" in res.out
    assert "does not verify" in res.err and "Traceback" not in res.out + res.err
    with h5py.File(f, "a") as h5:
        h5["design/K"][...] = h5["design/K"][()] / 3.0
    assert run_cli(["verify", str(f)], tmp_path).code == 6  # edited in place: damaged


@pytest.mark.slow
def test_a_domain_too_wide_is_never_reported_as_designed(tmp_path):
    """The domain 0.5-5 mm (the default before domains were chosen automatically) gives gains the
    rig loop cannot run: exit 4, the failing check and the fix named, K null in --json (the
    candidate under its own name), verify re-runs it."""
    spec = write_spec(tmp_path, "plain", "design: {y_min_mm: 0.5, y_max_mm: 5.0}\n")
    res = run_cli(["design", str(spec), "--json"], tmp_path)
    assert res.code == 4
    summary = json.loads(res.out)
    assert summary["status"] == "verification_failed" and summary["K"] is None
    assert len(summary["K_candidate"]) == 3
    assert "rig_decay" in [c["kind"] for c in summary["checks"] if not c["passed"]]
    assert "Binding:" in summary["advice"] and "narrow the design domain" in summary["advice"]
    ws = summary["weight_search"]  # tried, nothing passed: the design fails with what was tried
    assert ws["scale"] is None and ws["candidates"] and not any(c["passed"] for c in ws["candidates"])
    assert "weight search" in summary["advice"]
    assert "self-sensed rig loop" in res.err and "DESIGNED" not in res.out
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 4 and "DESIGNED and verified" not in res.out and "VERIFICATION FAILED" in res.out
    assert "candidate gain (FAILED verification, not a result)" in res.out
    f = tmp_path / "results" / "plain" / "design.failed.h5"  # a failed design never becomes design.h5
    assert not (tmp_path / "results" / "plain" / "design.h5").exists()
    with h5py.File(f) as h5:
        assert "K" not in h5["design"] and "K_candidate" in h5["design"]
    res = run_cli(["verify", str(f)], tmp_path)
    assert res.code == 4 and "self-sensed rig loop slowest decay" in res.err
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 4 and "verification failed" in res.err


def test_the_ideal_run_line_does_not_report_a_sensing_error(tmp_path):
    """Ideal mode feeds back the measured y: its run line says so instead of a 0.0 um sensing RMS."""
    spec = write_spec(tmp_path, "above", ABOVE + "force: {kind: steps, points: [[0, 0.02]]}\n")
    res = run_cli(["simulate", str(spec)], tmp_path)
    assert res.code == 0, res.err
    ideal = [ln for ln in res.out.splitlines() if "RMS e_i" in ln]
    assert ideal and "y measured (ideal mode)" in ideal[0] and "sensing RMS" not in ideal[0], res.out


def test_a_symbolic_link_where_the_experiment_folder_goes_is_refused(tmp_path):
    """`ln -s ../outside r/lin`: design, simulate, report and batch refuse it (exit 2, naming the
    link) and write nothing through it."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "lin").symlink_to(outside)
    write_spec(tmp_path, "lin", DESIGNED_SPEC)
    (tmp_path / "specs").mkdir()
    write_spec(tmp_path / "specs", "lin", DESIGNED_SPEC)
    for args in (["design", "lin.yaml", "--out", "r"], ["simulate", "lin.yaml", "--out", "r"],
                 ["report", "lin", "--out", "r"]):
        res = run_cli(args, tmp_path)
        assert res.code == 2, (args, res.err)
        assert res.err.strip().startswith("error: r/lin is a symbolic link (to "), (args, res.err)
    res = run_cli(["batch", "specs", "--out", "r", "--jobs", "1"], tmp_path)
    assert res.code == 7 and "[exit 2] r/lin is a symbolic link" in res.out, res.out  # the spec's row
    assert list(outside.iterdir()) == []


def test_a_refused_design_prints_its_advice_once(tmp_path):
    """The advice of a refused design is its error line, not a second copy on stdout."""
    spec = write_spec(tmp_path, "hard", FAST_DESIGN + "shaping: {M_s: 0.8}\n")
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 3
    advice = "design.lambda = 1 is not above the shaping filter's own feedthrough"
    assert (res.out + res.err).count(advice) == 1 and advice in res.err.strip().splitlines()[-1]
