"""Faults of the machine, not of the input: a full disk, a file-size limit, a read-only file
system, a folder without write permission, ``--out`` naming a file.

Each is a user condition: one ``error:`` line, exit 8 ("cannot write results"), the earlier
results byte for byte as they were, no temporary file left.  (Before, a full disk crashed
design, simulate and report with SIGSEGV after hundreds of lines of HDF5 tracebacks: HDF5 2.0
crashes when it closes a file whose writes failed, so the writers must never show it one.)

Where they run:

* an injected ENOSPC in the one low-level write of the HDF5 writers (``hdf5._write_bytes``), in
  matplotlib's PNG writer and in the text writer: in-process, everywhere;
* a real kernel refusal through ``RLIMIT_FSIZE`` (EFBIG), in a subprocess: everywhere (POSIX);
* a real tmpfs that fills up during the write and a read-only remount, in a user namespace (``unshare -rm``): skipped
  with the reason where user namespaces are not available;
* chmod: skipped where chmod does not deny (running as root).
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import COMPLETE_SPEC, ROOT, run_cli

from dea_ic_cli.io import hdf5

SPEC = COMPLETE_SPEC

WRITE_FAILED = 8


@pytest.fixture
def work(complete_results, tmp_path) -> Path:
    w = tmp_path / "w"
    shutil.copytree(complete_results, w)
    return w


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def temp_files(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob(".*.tmp-*")]


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0] and "Traceback" not in err, err
    return errors[0]


# -- injected ENOSPC (in-process) -----------------------------------------------------------------
def _enospc_after(limit: int):
    """A replacement for hdf5._write_bytes that lets ``limit`` bytes through, then fails."""
    state = {"written": 0}

    def write(fh, data):
        if state["written"] + len(data) > limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        state["written"] += len(data)
        return fh.write(data)
    return write


@pytest.mark.parametrize("command, limit, target", [
    (["design", "q.yaml"], 0, "design.h5"),
    (["design", "q.yaml"], 4096, "design.h5"),
    (["design", "q.yaml"], 100_000, "design.h5"),
    (["simulate", "q.yaml"], 0, "traces.h5"),
    (["simulate", "q.yaml"], 300_000, "traces.h5"),
    (["simulate", "q.yaml"], 2_000_000, "traces.h5"),
])
def test_injected_enospc_in_the_hdf5_writer(work, monkeypatch, command, limit, target):
    monkeypatch.setattr(hdf5, "_write_bytes", _enospc_after(limit))
    before = snapshot(work / "results")
    res = run_cli(command, work)
    assert res.code == WRITE_FAILED, res.err
    assert one_error_line(res.err) == (f"error: cannot write results/q/{target}: no space left on the device: free "
                                       f"some space or choose another --out; earlier results are unchanged")
    assert snapshot(work / "results") == before and temp_files(work) == []


def test_injected_enospc_in_the_png_writer(work, monkeypatch):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    real = FigureCanvasAgg.print_png
    calls = []

    def print_png(self, fname, *a, **kw):
        calls.append(fname)
        if len(calls) == 3:  # two figures are written, the third meets a full disk half-way
            Path(fname).write_bytes(b"\x89PNG partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, fname, *a, **kw)

    monkeypatch.setattr(FigureCanvasAgg, "print_png", print_png)
    manifest = (work / "results/q/manifest.json").read_bytes()
    res = run_cli(["report", "q.yaml", "--redraw"], work)  # the figures are up to date: drawn again
    assert res.code == WRITE_FAILED
    assert one_error_line(res.err).startswith(f"error: cannot write {Path(calls[2]).parent}/")
    assert temp_files(work) == []
    assert (work / "results/q/manifest.json").read_bytes() == manifest  # the report is not recorded as made


def test_injected_enospc_in_the_text_writer(work, monkeypatch):
    """The manifest and .current: the design is written, the manifest keeps its old record."""
    real = Path.write_text

    def write_text(self, *a, **kw):
        if self.name.startswith(".manifest.json.tmp-"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "write_text", write_text)
    manifest = (work / "results/q/manifest.json").read_bytes()
    res = run_cli(["design", "q.yaml"], work)
    assert res.code == WRITE_FAILED
    assert "cannot write results/q/manifest.json: no space left" in one_error_line(res.err)
    assert (work / "results/q/manifest.json").read_bytes() == manifest and temp_files(work) == []


def test_the_guarded_file_keeps_the_first_error_and_hdf5_closes_cleanly(tmp_path, monkeypatch):
    import h5py
    import numpy as np

    failing = _enospc_after(10_000)
    calls_after_error = []

    def write(fh, data):
        if guard.error is not None:
            calls_after_error.append(len(data))
        return failing(fh, data)

    monkeypatch.setattr(hdf5, "_write_bytes", write)
    guard = hdf5.GuardedFile(tmp_path / "x.h5")
    with h5py.File(guard, "w") as f:  # HDF5 never sees a failed write: no exception, no crash
        ds = f.create_dataset("x", shape=(0,), maxshape=(None,), chunks=(1000,), dtype="f8", compression="gzip")
        for k in range(20):
            ds.resize((1000 * (k + 1) + 7,))
            ds[1000 * k:] = np.random.default_rng(k).random(1007)
    guard.close()
    assert isinstance(guard.error, OSError) and guard.error.errno == errno.ENOSPC
    assert calls_after_error == []  # after the first refusal nothing more is sent to the disk


def test_a_failed_write_names_the_cause(tmp_path):
    from dea_ic_cli.errors import WriteError
    from dea_ic_cli.workspace import write_error

    (tmp_path / "afile").write_text("")
    e = write_error(tmp_path / "afile" / "q" / "design.h5", OSError(errno.ENOTDIR, "Not a directory"))
    assert isinstance(e, WriteError) and e.exit_code == WRITE_FAILED
    assert f"{tmp_path / 'afile'} is a file where a folder is needed (--out must name a folder)" in str(e)
    assert "read-only" in str(write_error(tmp_path / "x", OSError(errno.EROFS, "Read-only file system")))
    assert "quota" in str(write_error(tmp_path / "x", OSError(errno.EDQUOT, "Disk quota exceeded")))


# -- --out is a file, no permission ------------------------------------------------------------------
@pytest.mark.parametrize("command", [["design", "q.yaml", "--out", "afile"], ["simulate", "q.yaml", "--out", "afile"],
                                     ["report", "q.yaml", "--out", "afile"],
                                     ["design", "q.yaml", "--out", "afile/deeper"]])
def test_out_naming_a_file(work, command):
    (work / "afile").write_text("not a folder\n")
    res = run_cli(command, work)
    assert res.code == WRITE_FAILED, res.err
    assert "afile is a file where a folder is needed (--out must name a folder)" in one_error_line(res.err)
    assert (work / "afile").read_text() == "not a folder\n"


def _chmod_denies(folder: Path) -> bool:
    probe = folder / "probe"
    probe.mkdir()
    probe.chmod(0o555)
    try:
        (probe / "x").write_text("")
    except PermissionError:
        return True
    finally:
        probe.chmod(0o755)
        shutil.rmtree(probe)
    return False


@pytest.mark.parametrize("command", [["design", "q.yaml"], ["simulate", "q.yaml"], ["report", "q.yaml", "--redraw"]])
def test_a_results_folder_without_write_permission(work, command):
    if not _chmod_denies(work):
        pytest.skip("chmod does not deny writing here (running as root): permission denied cannot be provoked")
    before = snapshot(work / "results")
    folders = [work / "results/q", work / "results/q/figures"]
    for f in folders:
        f.chmod(0o555)
    try:
        res = run_cli(command, work)
    finally:
        for f in folders:
            f.chmod(0o755)
    assert res.code == WRITE_FAILED
    assert "permission denied" in one_error_line(res.err)
    assert snapshot(work / "results") == before and temp_files(work) == []


# -- real kernel refusals in subprocesses --------------------------------------------------------------
def _cli_subprocess(args: list[str], cwd: Path, fsize_limit: int | None = None) -> subprocess.CompletedProcess:
    def limit():
        if fsize_limit is not None:  # Python ignores SIGXFSZ: a write past the limit fails with EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize_limit, fsize_limit))
    return subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", *args], cwd=cwd, capture_output=True, text=True,
                          preexec_fn=limit, check=False, timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("command, limit", [(["design", "q.yaml"], 64 * 1024), (["simulate", "q.yaml"], 1 << 20),
                                            (["report", "q.yaml", "--redraw"], 128 * 1024)])
def test_a_file_size_limit(work, command, limit):
    """RLIMIT_FSIZE makes the kernel refuse the write (EFBIG), as a full disk does (ENOSPC)."""
    before = snapshot(work / "results")
    res = _cli_subprocess(command, work, fsize_limit=limit)
    assert res.returncode == WRITE_FAILED, res.stderr[-2000:]
    assert "file too large" in one_error_line(res.stderr)
    assert snapshot(work / "results") == before and temp_files(work) == []


NAMESPACE_SCRIPT = """\
set -u
mount -t tmpfs -o size=8m tmpfs "$MNT"
cp -r "$WORK"/. "$MNT"/
cd "$MNT"
{prepare}
for cmd in "design q.yaml" "simulate q.yaml" "report q.yaml --redraw" "batch . --force"; do
  "$PY" -m dea_ic_cli.cli $cmd > "$LOGS/out.txt" 2> "$LOGS/err.txt"
  echo "rc=$? cmd=$cmd"
  sed 's/^/  err: /' "$LOGS/err.txt"
  grep '^FAIL' "$LOGS/out.txt" | sed 's/^/  row: /'
done
{after}
find . -name '.*.tmp-*' | sed 's/^/  temp: /'
sha256sum results/q/design.h5 results/q/traces.h5 results/q/manifest.json results/q/figures/*.png
"""


def _in_user_namespace(work: Path, tmp_path: Path, prepare: str, after: str = "") -> str:
    if shutil.which("unshare") is None:
        pytest.skip("unshare is not installed: no user namespace for a private tmpfs")
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=1m tmpfs {tmp_path}"],
                           capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"no user namespace with a tmpfs here (unshare -rm: {probe.stderr.strip()[:120]})")
    mnt, logs = tmp_path / "mnt", tmp_path / "logs"  # the logs outside the full or read-only mount
    mnt.mkdir()
    logs.mkdir()
    env = dict(os.environ, MNT=str(mnt), LOGS=str(logs), WORK=str(work), PY=sys.executable,
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    script = NAMESPACE_SCRIPT.format(prepare=prepare, after=after)
    res = subprocess.run(["unshare", "-rm", "bash", "-c", script], env=env, capture_output=True, text=True,
                         check=False, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


def _check_namespace_run(out: str, work: Path, reason: str) -> None:
    results = [ln for ln in out.splitlines() if ln.startswith("rc=")]
    assert len(results) == 4, out
    for ln in results:  # batch: 8 when even its summary cannot be written, else 7 with the spec's [exit 8]
        assert ln.startswith((f"rc={WRITE_FAILED} ", "rc=7 cmd=batch")), out
    errs = {}
    block = None
    for ln in out.splitlines():
        if ln.startswith("rc="):
            block = ln.split("cmd=")[1]
            errs[block] = []
        elif ln.startswith(("  err: ", "  row: ")) and block is not None:
            errs[block].append(ln[len("  err: "):])
    for cmd, lines in errs.items():
        if cmd.startswith("batch"):
            assert any(reason in ln for ln in lines) and not any("Traceback" in ln for ln in lines), (cmd, lines)
            continue
        assert len([ln for ln in lines if ln.startswith("error:")]) == 1 and reason in lines[-1], (cmd, lines)
        assert not any("Traceback" in ln for ln in lines), (cmd, lines)
    assert "  temp: " not in out, out
    sums = {ln.split()[1]: ln.split()[0] for ln in out.splitlines() if "results/q/" in ln and len(ln.split()) == 2}
    import hashlib
    for rel, sha in sums.items():
        assert hashlib.sha256((work / rel).read_bytes()).hexdigest() == sha, f"{rel} changed"


@pytest.mark.slow
def test_a_file_system_that_fills_up_during_the_write(work, tmp_path):
    """100 KiB left: every file is refused part-way (the case that crashed with SIGSEGV).  A disk
    full from the first byte is the injected ENOSPC at byte 0 above."""
    fill = ('avail=$(df -k --output=avail "$MNT" | tail -1); '
            'dd if=/dev/zero of=filler bs=1k count=$((avail - 100)) 2>/dev/null')
    out = _in_user_namespace(work, tmp_path, prepare=fill)
    _check_namespace_run(out, work, "no space left on the device")


@pytest.mark.slow
def test_a_read_only_file_system(work, tmp_path):
    out = _in_user_namespace(work, tmp_path, prepare='mount -o remount,ro "$MNT"')
    _check_namespace_run(out, work, "the file system is read-only")


# -- the temporary files of killed runs ---------------------------------------------------------
def test_temporary_files_of_dead_processes_are_removed_by_the_next_run(work):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        q = work / "results/q"
        stale = [q / f".design.h5.tmp-{dead.pid}", q / f".traces.h5.tmp-{dead.pid}",
                 q / "figures" / f".run_q.png.tmp-{dead.pid}"]
        running = q / f".traces.h5.tmp-{alive.pid}"
        for p in stale + [running]:
            p.write_bytes(b"half a file")
        res = run_cli(["verify", "results/q/design.h5"], work)  # reads only: takes no lock, removes nothing
        assert res.code == 0 and all(p.exists() for p in stale)
        res = run_cli(["design", "q.yaml"], work)
        assert res.code == 0, res.err
        assert not any(p.exists() for p in stale)
        assert running.exists()  # its process still runs: not ours to remove
    finally:
        alive.kill()
        alive.wait()


@pytest.mark.slow
def test_a_run_killed_mid_write_is_cleaned_up_by_the_next_run(work):
    """kill -9 while simulate writes traces.h5: the temporary file and the lock file stay behind
    (nothing can clean up after SIGKILL); the next simulate of the experiment removes the first,
    takes over the second, and writes complete traces."""
    import signal
    import time

    spec = work / "q.yaml"
    spec.write_text(SPEC.replace("duration_s: 0.6", "duration_s: 20.0"))
    before = (work / "results/q/traces.h5").read_bytes()
    proc = subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli", "simulate", "q.yaml", "--force"], cwd=work,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tmp = work / "results/q" / f".traces.h5.tmp-{proc.pid}"
    deadline = time.monotonic() + 120
    while not tmp.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert tmp.exists(), "simulate never started writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert tmp.exists() and (work / "results/q/.lock").exists()
    assert (work / "results/q/traces.h5").read_bytes() == before  # the previous traces are intact
    spec.write_text(SPEC)
    res = run_cli(["simulate", "q.yaml"], work)
    assert res.code == 0, res.err
    assert temp_files(work) == [] and not (work / "results/q/.lock").exists()
