"""One writer per results folder: the per-experiment lock (``<results>/.lock``, flock).

A second command on the same folder waits, says so, and gives up after ``--lock-timeout`` with
exit 9 naming the holder; two batches on one folder share the work instead of redoing (or
breaking) each other's results.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import FAST_DESIGN, QUICK_RUN, ROOT, run_cli, write_spec

from dea_ic_cli.errors import BusyError
from dea_ic_cli.workspace import LOCK_FILE, experiment_lock

BUSY = 9
SPEC = FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n"

HOLD = """\
import sys, time
from dea_ic_cli.workspace import experiment_lock
with experiment_lock(sys.argv[1], "simulate"):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _hold(results_dir: Path, seconds: float) -> subprocess.Popen:
    """Another process holding the lock of ``results_dir`` for ``seconds`` (returns once it holds it)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(results_dir), str(seconds)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_a_busy_folder_waits_then_gives_up_naming_the_holder(tmp_path):
    spec = write_spec(tmp_path, "lk", SPEC)
    assert run_cli(["design", str(spec)], tmp_path).code == 0
    holder = _hold(tmp_path / "results" / "lk", 30)
    try:
        res = run_cli(["--lock-timeout", "0.3", "simulate", str(spec)], tmp_path)
        assert res.code == BUSY
        err = [ln for ln in res.err.splitlines() if ln.startswith("error:")]
        assert err == [f"error: results/lk is in use by dea-ic simulate (pid {holder.pid}, since "
                       + err[0].split("since ")[1]] and "still after 0.3 s" in err[0] and "--lock-timeout" in err[0]
        assert not (tmp_path / "results" / "lk" / "traces.h5").exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_busy_folder_is_waited_for_and_then_used(tmp_path):
    spec = write_spec(tmp_path, "lk", SPEC)
    assert run_cli(["design", str(spec)], tmp_path).code == 0
    holder = _hold(tmp_path / "results" / "lk", 1.5)
    try:
        res = run_cli(["--lock-timeout", "60", "simulate", str(spec)], tmp_path)
    finally:
        holder.wait()
    assert res.code == 0, res.err
    assert f"note: results/lk is in use by dea-ic simulate (pid {holder.pid}" in res.err
    assert "waiting up to 60 s (--lock-timeout)" in res.err
    assert (tmp_path / "results" / "lk" / "traces.h5").exists()
    assert not (tmp_path / "results" / "lk" / LOCK_FILE).exists()  # released and removed


def test_the_lock_is_reentrant_and_leaves_nothing_behind(tmp_path):
    d = tmp_path / "res" / "x"
    with experiment_lock(d, "design"):
        assert (d / LOCK_FILE).exists()
        with experiment_lock(d, "simulate"):  # the same process: design first, then simulate
            pass
        assert (d / LOCK_FILE).exists()
    assert not d.exists()  # created for the lock, left empty: removed again
    d.mkdir(parents=True)
    with experiment_lock(d, "report"):
        (d / "kept").write_text("")
    assert sorted(p.name for p in d.iterdir()) == ["kept"]


def test_busy_from_another_process_raises_busy_error(tmp_path):
    d = tmp_path / "x"
    holder = _hold(d, 30)
    try:
        with pytest.raises(BusyError, match=r"is in use by dea-ic simulate .*still after 0 s") as exc:
            with experiment_lock(d, "design", timeout_s=0.0):
                pass
        assert exc.value.exit_code == BUSY
    finally:
        holder.kill()
        holder.wait()


COUNT = """\
import sys
from pathlib import Path
from dea_ic_cli.workspace import experiment_lock
d = Path(sys.argv[1])
for _ in range(int(sys.argv[2])):
    with experiment_lock(d, "batch"):
        f = d / "count"
        n = int(f.read_text()) if f.exists() else 0
        f.write_text(str(n + 1))
"""


def test_the_lock_excludes_under_contention(tmp_path):
    """Four processes increment one counter 50 times each, read-modify-write under the lock: no
    increment is lost although every release removes the lock file (the next holder must lock
    the file that is there, not the one it opened before it was removed)."""
    d = tmp_path / "x"
    d.mkdir()
    procs = [subprocess.Popen([sys.executable, "-c", COUNT, str(d), "50"], cwd=ROOT) for _ in range(4)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0, 0]
    assert (d / "count").read_text() == "200"
    assert sorted(p.name for p in d.iterdir()) == ["count"]


@pytest.mark.slow
def test_two_batches_on_one_folder_share_the_work(tmp_path):
    """Two `dea-ic batch` at once on the same specs and results: both succeed and every step of
    every spec is done once, by one of them (the other finds it up to date)."""
    specs = tmp_path / "specs"
    specs.mkdir()
    for name, k in (("a", "0.2"), ("b", "0.25")):
        (specs / f"{name}.yaml").write_text(FAST_DESIGN + QUICK_RUN + f"profile: {{k_star_N_per_mm: {k}}}\n")
    cmd = [sys.executable, "-m", "dea_ic_cli.cli", "batch", "specs", "--jobs", "1"]
    procs = [subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    rows = [ln.split() for out, _ in outs for ln in out.splitlines() if ln.startswith("ok ")]
    assert len(rows) == 4, outs
    for spec in ("a", "b"):
        steps = [r[2] for r in rows if r[1] == spec]
        assert sorted(steps) == ["design+simulate+report", "up"], (spec, steps)  # "up to date"
    for spec in ("a", "b"):
        assert run_cli(["report", f"results/{spec}"], tmp_path).code == 0
