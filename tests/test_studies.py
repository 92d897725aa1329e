"""Studies on a local Dask cluster: ``dea-ic montecarlo`` and ``dea-ic sweep``.

The argument checks run in-process (no cluster starts for a refused argument); the studies run
as a user runs them, through the CLI, each on its own local cluster of worker processes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_DESIGN, QUICK_RUN, SPECS_DIR, run_cli, write_spec

from dea_ic_cli.studies.summary import failure_correlations, read_table, wilson_interval
from dea_ic_cli.studies.tasks import OUTCOMES

MC_N = 100
MC_DURATION_S = 0.5
"""The 100-draw Monte-Carlo of specs/fig8a.yaml: half a second of the rig per draw (its 0.1 Hz sine
moves little in that time; the runs are about the truth's calibration and loop, not the tracking).
The per-sample certificate is evaluated on the design grid (50 points; the dense grid takes ten
times as long)."""

MC_VARY = ("plant.reference.C10_MPa=5%", "plant.reference.xi=[0.68,0.72]")

# ---------------------------------------------------------------------------------------------
# Statistics against reference values
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("k, n, lo, hi", [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (1, 100, 0.0018, 0.0545)])
def test_wilson_interval_matches_published_values(k, n, lo, hi):
    """Wilson score intervals at 95 %, worked by hand from the closed form (centre (p + z^2/2n) / (1 +
    z^2/n), half-width z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n), z = 1.96): 0/10 -> 0-0.2775
    (the textbook case: the interval of no failures is not empty), 5/10 -> 0.2366-0.7634, 1/100 ->
    0.0018-0.0545."""
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_failure_correlations_match_scipy(rng):
    from scipy import stats

    x = rng.uniform(0, 1, 60)
    failed = (x + 0.3 * rng.standard_normal(60)) > 0.7
    pb, rank = failure_correlations(x, failed)
    assert pb == pytest.approx(stats.pointbiserialr(failed, x).statistic, rel=1e-12)
    assert rank == pytest.approx(stats.spearmanr(x, failed).statistic, rel=1e-12)
    assert math.isnan(failure_correlations(x, np.zeros(60, bool))[0])  # no failures: undefined


# ---------------------------------------------------------------------------------------------
# Bad arguments: one line, exit 2, nothing run
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("vary, message", [
    ("plant.reference.C11_MPa=10%", r"--vary plant.reference.C11_MPa: not a property of the truth .* allowed: "
                                    r"plant.reference.r_in_mm"),
    ("profile.k_star_N_per_mm=10%", r"--vary profile.k_star_N_per_mm: not a property of the truth"),
    ("plant.reference.C10_MPa=ten", r"--vary plant.reference.C10_MPa=ten: not a distribution; allowed: 'p%'"),
    ("plant.reference.C10_MPa=150%", r"--vary plant.reference.C10_MPa: '150%' is out of range; allowed: a "
                                     r"percentage > 0 and < 100"),
    ("plant.reference.xi=[0.8,0.6]", r"--vary plant.reference.xi: \[0.8, 0.6\] is not a range; allowed: \[lo, hi\]"),
    ("plant.reference.xi=[0.5,1.5]", r"--vary plant.reference.xi: the upper end 1.5 .* is out of range; allowed: "
                                     r"> 0 and <= 1"),
    ("plant.reference.xi=N(0.7,0)", r"--vary plant.reference.xi=N\(0.7,0\): sigma 0 must be > 0"),
    ("plant.reference.xi=N(1.7,0.1)", r"--vary plant.reference.xi=N\(1.7,0.1\): mu 1.7 lies outside"),
    ("plant.reference.xi", r"--vary 'plant.reference.xi': not KEY=DIST"),
])
def test_bad_vary_is_one_line_and_exit_2(tmp_path, vary, message):
    import re

    spec = write_spec(tmp_path, "lin", FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n")
    res = run_cli(["montecarlo", str(spec), "--n", "3", "--vary", vary], tmp_path)
    assert res.code == 2, res.err
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and re.search(message, lines[0]), lines
    assert not (tmp_path / "results" / "lin").exists()  # refused before any design or run


def test_the_same_key_twice_and_no_vary_are_refused(tmp_path):
    spec = write_spec(tmp_path, "lin", FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n")
    res = run_cli(["montecarlo", str(spec), "--vary", "plant.reference.xi=5%", "--vary", "plant.reference.xi=6%"],
                  tmp_path)
    assert res.code == 2 and "given twice" in res.err
    res = run_cli(["montecarlo", str(spec)], tmp_path)
    assert res.code == 2 and "--vary: nothing to vary" in res.err


@pytest.mark.parametrize("args, message", [
    (["--grid", "shaping.omega_kk=5,10"], r"--grid shaping.omega_kk: not a scalar spec key"),
    (["--grid", "design.W=1,2"], r"--grid design.W: not a scalar spec key"),
    (["--grid", "shaping.omega_k_rad_per_s=5,x"], r"--grid shaping.omega_k_rad_per_s=x: not a number"),
    (["--grid", "shaping.omega_k_rad_per_s=5,-1"], r"--grid shaping.omega_k_rad_per_s=-1.0: shaping.omega_k_rad_per_s: "
                                                   r"-1.0 is out of range; allowed: >= 0.001"),
    (["--grid", "shaping.omega_k_rad_per_s=5:10:1"], r"n = 1; allowed: 2 to"),
    (["--grid", "shaping.omega_k_rad_per_s=5,5"], r"a value is repeated"),
    (["--grid", "design.grid_points=10,12.5"], r"--grid design.grid_points=12.5: not an integer"),
    (["--grid", "profile.kind=linear,linaer"], r"profile.kind: 'linaer' is not one of"),
    ([], r"--grid: no axis"),
    (["--grid", "shaping.M_s=2", "--modes", "rig,bench"], r"--modes: 'rig,bench'; allowed"),
])
def test_bad_grid_is_one_line_and_exit_2(tmp_path, args, message):
    import re

    spec = write_spec(tmp_path, "lin", FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n")
    res = run_cli(["sweep", str(spec)] + args, tmp_path)
    assert res.code == 2, res.err
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and re.search(message, lines[0]), lines
    assert not (tmp_path / "results" / "lin").exists()


# ---------------------------------------------------------------------------------------------
# Runs on a local cluster
# ---------------------------------------------------------------------------------------------
def _cli(args, cwd, **kw):
    return subprocess.run([sys.executable, "-m", "dea_ic_cli.cli"] + args, cwd=cwd, capture_output=True, text=True,
                          timeout=600, **kw)


def _fragments(folder: Path) -> dict[str, float]:
    return {p.name: p.stat().st_mtime_ns for p in (folder / "samples").glob("*.json")}


@pytest.mark.slow
def test_a_100_draw_montecarlo_of_a_shipped_spec(tmp_path, dask_scheduler):
    spec = tmp_path / "fig8a.yaml"
    spec.write_text((SPECS_DIR / "fig8a.yaml").read_text())
    t0 = time.perf_counter()
    res = _cli(["montecarlo", "fig8a.yaml", "--n", str(MC_N)] + [a for v in MC_VARY for a in ("--vary", v)] +
               ["--duration", str(MC_DURATION_S), "--scheduler", dask_scheduler, "--certificate", "design", "--json"],
               tmp_path)
    wall = time.perf_counter() - t0
    assert res.returncode == 0, res.stderr
    folder = tmp_path / "results" / "fig8a" / "montecarlo"
    table = read_table(folder / "table.parquet")
    assert len(table["sample"]) == MC_N and sorted(table["sample"]) == list(range(MC_N))
    assert set(table["outcome"]) <= set(OUTCOMES)
    for key, (lo, hi) in {"plant.reference.C10_MPa": (0.1615, 0.1785), "plant.reference.xi": (0.68, 0.72)}.items():
        v = np.array(table[key])
        assert np.all((v >= lo) & (v <= hi)) and np.ptp(v) > 0.8 * (hi - lo)  # spread over the box
    assert len(set(table["noise_seed"])) == MC_N  # one noise realisation each
    assert all(isinstance(c, bool) for c in table["cert_passed"])  # the certificate ran for every draw
    summary = json.loads(res.stdout)
    rig = summary["modes"]["rig"]
    lo, hi = rig["failure_rate_95ci"]
    assert lo <= rig["failure_rate"] <= hi and rig["runs"] == MC_N
    agree = rig["certificate_vs_emulation"]
    assert sum(agree.values()) == MC_N
    # every draw the certificate passes completes: the operating-point check fails the draws whose biased
    # self-sensing moves the equilibrium out of the domain or the u range (without it, 21 of these passed)
    assert agree["certificate_passes_run_fails"] == 0 and agree["certificate_passes_run_completes"] > 0
    assert set(rig["completed_outside_domain"]) == {"certificate_passes", "certificate_fails"}
    acc = rig["completed_rms_e_i_mm"]  # the RMS error of the completed runs, split by verdict
    assert acc["certificate_passes"]["n"] == agree["certificate_passes_run_completes"]
    assert acc["certificate_fails"]["n"] == agree["certificate_fails_run_completes"]
    assert acc["certificate_passes"]["max"] <= acc["certificate_fails"]["max"]  # the static-error check fails the worst
    rest = rig["certificate_vs_resting"]  # the emulation judged as the certificate judges: completed and at rest near y*
    assert sum(rest.values()) == MC_N and rig["static_error_max_mm"] == 0.02
    assert rest["certificate_passes_run_rests"] + rest["certificate_passes_run_does_not"] == \
        agree["certificate_passes_run_completes"] + agree["certificate_passes_run_fails"]
    assert rest["certificate_fails_run_rests"] <= agree["certificate_fails_run_completes"]
    assert rig["quantiles"]["static_e_i_mm"]["n"] >= agree["certificate_passes_run_completes"]
    assert json.loads((folder / "summary.json").read_text())["modes"]["rig"]["outcomes"] == rig["outcomes"]
    assert (folder / "table.csv").read_text().count("\n") == MC_N + 1
    assert (folder / "figures" / "study_distributions.png").stat().st_size > 10_000
    assert (folder / "figures" / "study_vs_plant_reference_xi.png").exists()
    # a stored sample is what the task gives when run again here, in this process
    from dea_ic_cli.studies.run import MonteCarloRequest, plan_montecarlo
    from dea_ic_cli.studies.tasks import run_montecarlo_sample

    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        req = MonteCarloRequest("fig8a.yaml", tuple(MC_VARY), MC_N, duration_s=MC_DURATION_S, certificate="design")
        plan = plan_montecarlo(req, Path("results"))
    finally:
        os.chdir(cwd)
    again = run_montecarlo_sample(plan.tasks[7])
    i = table["sample"].index(7)
    assert again["runs"][0]["rms_e_i_mm"] == table["rms_e_i_mm"][i]
    assert again["certificate"]["passed"] == table["cert_passed"][i]
    print(f"100-draw Monte-Carlo: {wall:.1f} s wall, rig outcomes {rig['outcomes']}, certificate {agree}")


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _start_study(tmp_path: Path, n: int) -> tuple[subprocess.Popen, Path, list[str]]:
    spec = write_spec(tmp_path, "lin", FAST_DESIGN + "profile: {k_star_N_per_mm: 0.2}\n"
                      "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.04, amplitude_N: 0.02}\n")
    args = ["montecarlo", str(spec.name), "--n", str(n), "--vary", "plant.reference.C10_MPa=5%", "--duration", "2",
            "--workers", "1"]
    assert _cli(["design", spec.name], tmp_path).returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli"] + args, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    return proc, tmp_path / "results" / "lin" / "montecarlo", args


def _wait_for_fragments(proc, folder: Path, k: int, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if len(_fragments(folder)) >= k:
            return
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"fewer than {k} samples stored in time: {proc.communicate()}")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_an_interrupted_study_resumes_where_it_stopped(tmp_path):
    n = 8
    proc, folder, args = _start_study(tmp_path, n)
    _wait_for_fragments(proc, folder, 2)
    workers = [c for c in _children(proc.pid) if "resource_tracker" not in Path(f"/proc/{c}/cmdline").read_text()]
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1].startswith("error: interrupted by SIGTERM: stopped")
    assert "Traceback" not in err
    deadline = time.monotonic() + 5
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert workers and not any(_alive(w) for w in workers)  # the local cluster's workers are gone
    assert not [p for p in folder.rglob("*") if ".tmp-" in p.name]
    first = _fragments(folder)
    assert 2 <= len(first) < n, "the study must be stopped part-way for this test to mean anything"
    res = _cli(args, tmp_path)
    assert res.returncode == 0, res.stderr
    assert f"ran {n - len(first)} samples ({len(first)} already stored)" in res.stdout
    after = _fragments(folder)
    assert len(after) == n and all(after[k] == t for k, t in first.items())  # stored samples not rewritten
    res = _cli(args, tmp_path)  # nothing left to run: no cluster starts
    assert f"ran 0 samples ({n} already stored)" in res.stdout


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_the_workers_die_when_the_study_is_killed(tmp_path):
    proc, folder, _ = _start_study(tmp_path, 12)
    _wait_for_fragments(proc, folder, 1)
    workers = [c for c in _children(proc.pid) if "resource_tracker" not in Path(f"/proc/{c}/cmdline").read_text()]
    proc.kill()  # SIGKILL: no handler runs in the command
    proc.communicate(timeout=10)
    deadline = time.monotonic() + 5
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert workers and left == []


@pytest.mark.slow
def test_a_failing_sample_is_recorded_and_the_others_run(tmp_path, dask_scheduler):
    """Truths with r_out below r_in (= 6.25 mm) are refused by the spec's own check: those samples
    are errors with that reason; the others run; the command exits 7."""
    spec = write_spec(tmp_path, "lin", FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n")
    res = _cli(["montecarlo", spec.name, "--n", "8", "--vary", "plant.reference.r_out_mm=[5.5,11.0]",
                "--vary", "sensing.noise_v_V=N(0.2,0.05)", "--duration", "0.3", "--scheduler", dask_scheduler,
                "--modes", "ideal",
                "--store-traces", "--json"], tmp_path)
    assert res.returncode == 7, res.stderr
    table = read_table(tmp_path / "results" / "lin" / "montecarlo" / "table.parquet")
    r_out = np.array(table["plant.reference.r_out_mm"])
    bad = r_out <= 6.25
    assert bad.any() and (~bad).any(), "the seed must draw both kinds for this test"
    outcome = np.array(table["outcome"])
    assert np.all(outcome[bad] == "error")
    assert all("r_out_mm" in table["reason"][i] for i in np.flatnonzero(bad))
    assert np.all(outcome[~bad] != "error")
    assert f"error: {int(bad.sum())} run(s) could not run" in res.stderr
    doc = json.loads(res.stdout)  # the summary, and the error object of every command
    assert doc["error"]["code"] == 7 and doc["error"]["kind"] == "study_failed"
    assert doc["errors"] == int(bad.sum()) and doc["modes"]["ideal"]["outcomes"]["error"] == int(bad.sum())
    _assert_traces_stored(tmp_path / "results" / "lin" / "montecarlo", int((~bad).sum()), ["ideal"])


def _assert_traces_stored(folder: Path, n: int, modes: list[str]) -> None:
    """--store-traces: one readable traces file per sample that ran, holding each of its runs."""
    from dea_ic_cli.io.hdf5 import read_traces

    files = sorted((folder / "traces").glob("*.h5"))
    assert len(files) == n, files
    for f in files:
        assert sorted(read_traces(f).runs) == sorted(modes), f


@pytest.mark.slow
def test_a_sweep_on_a_2x2_grid_records_design_failures_as_outcomes(tmp_path, dask_scheduler):
    """lambda = 0.3 is below the Table I filter's feedthrough 1/M_s = 0.5: infeasible at every omega_k,
    decided before solving; lambda = 1 designs."""
    spec = write_spec(tmp_path, "lin", FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n")
    res = _cli(["sweep", spec.name, "--grid", "shaping.omega_k_rad_per_s=10,15", "--grid", "design.lambda=0.3,1.0",
                "--duration", "0.5", "--scheduler", dask_scheduler, "--store-traces", "--json"], tmp_path)
    assert res.returncode == 0, res.stderr
    table = read_table(tmp_path / "results" / "lin" / "sweep" / "table.parquet")
    assert table["shaping.omega_k_rad_per_s"] == [10.0, 10.0, 15.0, 15.0]
    assert table["design.lambda"] == [0.3, 1.0, 0.3, 1.0]
    assert table["design_status"] == ["infeasible", "designed", "infeasible", "designed"]
    assert table["outcome"][0] == table["outcome"][2] == "design_failed"
    assert table["outcome"][1] == table["outcome"][3] == "completed"
    assert table["cert_passed"] == [False, True, False, True]
    assert math.isfinite(table["rms_e_i_mm"][1]) and math.isnan(table["rms_e_i_mm"][0])
    summary = json.loads(res.stdout)
    assert summary["modes"]["ideal"]["designs_failed"] == 2
    assert summary["modes"]["ideal"]["outcomes"]["design_failed"] == 2
    modes = sorted(summary["modes"])
    _assert_traces_stored(tmp_path / "results" / "lin" / "sweep", 2, modes)  # the two designed samples
