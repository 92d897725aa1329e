"""Signals, as a user or a scheduler sends them to real processes: SIGINT/SIGTERM stop every
command like Ctrl-C (exit 130/143, one line, no partly written file), and batch workers never
outlive their batch, not even when it is killed with SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find child processes")

GONE_WITHIN_S = 5.0
"""Workers must be gone this soon after their batch ends (the kernel kills them at once on
Linux; elsewhere the watchdog polls once a second)."""

# A design slow enough (hundreds of grid points) that the workers are busy when the signal comes.
SLOW = ("design: {grid_points: 400, y_min_mm: 2.2, y_max_mm: 3.2}\n"  # the k* = 0.2 N/mm domain of specs/fig8c.yaml
        "simulation: {duration_s: 1.0, warmup_s: 0.3, modes: [ideal]}\n"
        "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.04, amplitude_N: 0.02}\n")

SLOWER_DESIGN = SLOW.replace("grid_points: 400", "grid_points: 1000")
"""SLOW with a 1000-point grid for the single-process design test: at 400 points the whole command
(imports, design, file) ends in about 4.3 s on this machine, so a SIGTERM sent at 4 s could land
after the design, in the write or the interpreter's exit; at 1000 points the command takes
about 12 s, and the signal falls inside the design."""


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc/<p>/stat, field 4 = parent pid)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _workers(pid: int) -> list[int]:
    """The batch's worker processes: its children except multiprocessing's resource tracker."""
    out = []
    for c in _children(pid):
        try:
            if "resource_tracker" not in Path(f"/proc/{c}/cmdline").read_text():
                out.append(c)
        except OSError:
            pass
    return out


def _wait_gone(pids, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def _start_batch(tmp_path: Path, n_specs: int = 3) -> tuple[subprocess.Popen, list[int]]:
    specs = tmp_path / "specs"
    specs.mkdir()
    for i in range(n_specs):
        (specs / f"s{i}.yaml").write_text(SLOW + f"profile: {{k_star_N_per_mm: {0.2 + 0.01 * i}}}\n")
    proc = subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli", "batch", "specs", "--jobs", "2"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while time.monotonic() < deadline and proc.poll() is None:
        workers = _workers(proc.pid)
        if len(workers) == 2:
            break
        time.sleep(0.1)
    time.sleep(3.0)  # imports done, designs under way
    if len(workers) != 2 or proc.poll() is not None:
        _kill_all(proc)
        pytest.fail(f"the batch did not run two workers: {proc.communicate()}")
    return proc, workers


def _kill_all(proc: subprocess.Popen) -> None:
    """Clean up after a failed test: the batch and whatever it left running."""
    for c in _children(proc.pid):
        os.kill(c, signal.SIGKILL)
    proc.kill()


def _reap(pids) -> None:
    """Kill the given processes if they still run (this test's own workers, left by a failure)."""
    for p in pids:
        try:
            if _alive(p) and "dea_ic_cli" in Path(f"/proc/{p}/cmdline").read_text() + \
                    Path(f"/proc/{p}/environ").read_text(errors="replace"):
                os.kill(p, signal.SIGKILL)
        except OSError:
            pass


def _temp_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if ".tmp-" in p.name]


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_batch_stops_its_workers_on_sigterm_and_sigint(tmp_path, sig, code):
    proc, workers = _start_batch(tmp_path)
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    left = _wait_gone(workers, GONE_WITHIN_S)
    _reap(left)
    assert left == []
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert lines[-1] == (f"error: interrupted by {signal.Signals(sig).name}: stopped; files already written are "
                         f"complete and no partly written file is left")
    assert "Traceback" not in err
    assert _temp_files(tmp_path) == []
    assert not (tmp_path / "results" / "summary.md").exists()


@pytest.mark.slow
def test_batch_workers_die_when_the_batch_is_killed(tmp_path):
    proc, workers = _start_batch(tmp_path)
    proc.kill()  # SIGKILL: no handler runs in the batch process
    proc.communicate(timeout=10)
    left = _wait_gone(workers, GONE_WITHIN_S)
    _reap(left)
    assert left == []


@pytest.mark.slow
def test_a_worker_that_dies_fails_only_its_spec(tmp_path):
    """The OOM killer or a user may kill one worker: its spec fails (exit 7), the other finishes."""
    proc, workers = _start_batch(tmp_path, n_specs=2)
    os.kill(workers[0], signal.SIGKILL)
    try:
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
        _reap(_wait_gone(workers, GONE_WITHIN_S))
    assert proc.returncode == 7, err
    assert "error: 1 of 2 specs failed" in err
    assert "the worker process ended (exit code -9)" in out


@pytest.mark.slow
def test_design_stops_on_sigterm_without_a_partial_file(tmp_path):
    """A single-process command: SIGTERM during the design -> exit 143, one line, no design.h5."""
    (tmp_path / "slow.yaml").write_text(SLOWER_DESIGN + "profile: {k_star_N_per_mm: 0.2}\n")
    proc = subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli", "design", "slow.yaml"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)  # past the imports, inside the design
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == ["error: interrupted by SIGTERM: stopped; files already written are complete "
                                        "and no partly written file is left"]
    assert not (tmp_path / "results" / "slow" / "design.h5").exists()
    assert _temp_files(tmp_path) == []


def test_a_signal_during_an_atomic_write_removes_the_temporary_file(tmp_path):
    """The mechanism behind 'nothing half-written': a real SIGTERM delivered while a results file
    is being written unwinds through the atomic writer, which removes its temporary file."""
    from dea_ic_cli.cli import _received, install_signal_handlers
    from dea_ic_cli.errors import Interrupted
    from dea_ic_cli.io.hdf5 import atomic_output

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    target = tmp_path / "simulation.h5"
    target.write_bytes(b"earlier complete result")
    install_signal_handlers()
    try:
        with pytest.raises(Interrupted) as exc:
            with atomic_output(target) as tmp:
                tmp.write_bytes(b"half")
                threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
                deadline = time.monotonic() + 10
                while time.monotonic() < deadline:  # a long write, in Python: the handler runs here
                    time.sleep(0.01)
        assert exc.value.exit_code == 143
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _received.clear()
    assert target.read_bytes() == b"earlier complete result"
    assert _temp_files(tmp_path) == []
