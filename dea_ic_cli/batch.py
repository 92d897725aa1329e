"""Batch reruns: design -> simulate -> report for every spec of a folder, in parallel processes,
skipping results that are up to date, ending with a summary table (Markdown and CSV).

Up to date is decided by content (:mod:`dea_ic_cli.identity`): a step is skipped when the
results folder's manifest records that it was made from the same key (spec values after
defaults, force CSV, code version; for simulate and report also the design's content hash) and
every file it wrote is still there with the same bytes.  A damaged or replaced design.h5,
traces.h5 or PNG reruns its step, and so does a recorded output that cannot be read back (a
manifest that vouches for a damaged file); ``--force`` reruns every step without reading the
old results first, so it also repairs them.  Each spec's chain holds the lock of its results
folder (:func:`dea_ic_cli.workspace.experiment_lock`): a second batch, or a command, on the same
folder waits for it.  One failing spec does not stop the others.

Workers are separate processes (``spawn``) that die with the batch: on Linux the kernel kills
them when the batch process ends for any reason (``PR_SET_PDEATHSIG``), elsewhere a watchdog
thread polls the parent pid.  On SIGINT/SIGTERM/SIGHUP the batch asks its workers to stop
(SIGTERM: each removes its temporary file), kills those still running after
``WORKER_GRACE_S`` and removes their temporary files, then exits 128 + the signal number.
"""

from __future__ import annotations

import csv
import ctypes
import io
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import DeaIcError, Interrupted, UsageError
from .identity import step_is_current
from .workspace import LOCK_TIMEOUT_S

if TYPE_CHECKING:
    from .sim.trace import Metrics

log = logging.getLogger(__name__)

COLUMNS = ("spec", "design", "gamma", "worst_lmi_margin", "rms_e_i_ideal_mm", "rms_e_i_rig_mm",
           "settling_rig_s", "unsettled_rig", "rest_offset_rig_mm", "sensing_rms_mm", "peak_v_kV", "steps", "wall_s",
           "warnings", "error")

WORKER_GRACE_S = 5.0
"""After SIGTERM, how long a worker may take to remove its temporary file and exit before it is
killed.  A worker inside a compiled kernel or a solver call only reacts when that call returns
(well under a second for the shipped specs)."""

WATCHDOG_PERIOD_S = 1.0
"""Where the kernel cannot kill workers with their parent (not Linux): how often a worker checks
that the batch process is still its parent."""

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


@dataclass
class Row:
    """One line of the summary; ``error`` is '' when every step succeeded."""

    spec: str
    design: str = "-"
    gamma: float = math.nan
    worst_lmi_margin: float = math.nan
    rms_e_i_ideal_mm: float = math.nan
    rms_e_i_rig_mm: float = math.nan
    settling_rig_s: float = math.nan
    unsettled_rig: str = ""
    rest_offset_rig_mm: float = math.nan
    """The rig run's resting offset (Metrics.static_e_i_mm): how far it rests off the desired curve."""
    sensing_rms_mm: float = math.nan
    peak_v_kV: float = math.nan
    steps: str = ""
    wall_s: float = 0.0
    warnings: str = ""
    error: str = ""

    @property
    def failed(self) -> bool:
        return bool(self.error)

    def as_dict(self) -> dict:
        return asdict(self)


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_one(spec_path: str, out: str, force: bool, lock_timeout_s: float = LOCK_TIMEOUT_S) -> Row:
    """The whole chain for one spec, skipping up-to-date steps, under the lock of its results
    folder; never raises."""
    from .spec import load_spec
    from .workspace import experiment_for_spec, experiment_lock

    t0 = time.perf_counter()
    path, out_p = Path(spec_path), Path(out)
    row = Row(spec=path.stem)
    done: list[str] = []
    try:
        loaded = load_spec(path)
        row.spec = loaded.name
        exp = experiment_for_spec(loaded, out_p)
        with experiment_lock(exp.results_dir, "batch", lock_timeout_s,
                             on_wait=lambda msg: log.warning("%s", msg)):
            _chain(row, done, path, out_p, loaded, exp, force)
    except DeaIcError as exc:
        row.error = f"[exit {exc.exit_code}] {exc}"
    except Exception as exc:  # a bug in one spec's chain must not stop the batch
        row.error = f"[internal] {type(exc).__name__}: {exc}"
    row.steps = "+".join(done) if done else "up to date"
    row.wall_s = time.perf_counter() - t0
    return row


def _current(results_dir: Path, step: str, key: str, force: bool) -> bool:
    if force:
        return False
    why = step_is_current(results_dir, step, key)
    if why is not None:
        log.info("%s: rerunning %s", results_dir.name, why)
    return why is None


def _chain(row: Row, done: list[str], path: Path, out: Path, loaded, exp, force: bool) -> None:
    from .errors import ResultFileError
    from .identity import recorded_outputs, report_key, simulation_key, spec_identity
    from .io.hdf5 import read_design, read_metrics
    from .pipeline import design_step, raise_for_design_status, raise_if_aborted, report_step, simulate_step

    inputs = spec_identity(loaded)
    df = None
    if _current(exp.results_dir, "design", inputs.design_key, force):
        try:  # the file the design step wrote: design.h5, or design.failed.h5 when it failed
            df = read_design(recorded_outputs(exp.results_dir, "design")[0])
        except ResultFileError as exc:
            log.warning("%s; designing again", exc)
    if df is None:
        _, d, _ = design_step(path, out)
        done.append("design")
        df = read_design(exp.design_path if d.designed else exp.failed_design_path)
    d = df.design
    row.design = str(d.status)
    row.gamma = d.gamma if d.gamma is not None else math.nan
    if d.verification is not None:
        row.worst_lmi_margin = d.verification.worst_lmi_margin
    raise_for_design_status(d.status, d.advice)
    sim_key = simulation_key(inputs, df.design_sha256, loaded.spec.simulation.modes,
                             loaded.spec.simulation.storage_compression)
    metrics = None
    if _current(exp.results_dir, "simulate", sim_key, force):
        try:
            metrics = read_metrics(exp.traces_path)
        except ResultFileError as exc:
            log.warning("%s; simulating again", exc)
    if metrics is None:
        res = simulate_step(exp, out, force=False)
        done.append("simulate")
        _fill_metrics(row, res.metrics)
        raise_if_aborted(res)
        metrics = res.metrics
    _fill_metrics(row, metrics)
    if not _current(exp.results_dir, "report", report_key(df.design_sha256, sim_key), force):
        report_step(exp, force=False)
        done.append("report")


def _fill_metrics(row: Row, metrics: dict[str, Metrics]) -> None:
    """Summary cells from the metrics of each mode: worst settling of the rig run (inf, shown as
    'never', if a step never settled, with the count in ``unsettled_rig``) and the run warnings
    of :func:`pipeline.run_warnings`."""
    from .pipeline import run_warnings

    ideal, rig = metrics.get("ideal"), metrics.get("rig")
    if ideal is not None:
        row.rms_e_i_ideal_mm = ideal.rms_e_i_mm
    if rig is not None:
        row.rms_e_i_rig_mm = rig.rms_e_i_mm
        row.sensing_rms_mm = rig.sensing_rms_mm
        row.peak_v_kV = rig.peak_v_kV
        st = [float(s) for s in rig.settling_times_s]
        never = sum(1 for s in st if not math.isfinite(s))
        row.settling_rig_s = math.inf if never else (max(st) if st else math.nan)
        row.unsettled_rig = f"{never}/{len(st)}" if st else ""
        row.rest_offset_rig_mm = math.nan if rig.static_e_i_mm is None else rig.static_e_i_mm  # None: not stored
    row.warnings = "; ".join(f"{mode}: {w}" for mode, m in metrics.items()
                             for w in run_warnings(m.saturation_share, m.settling_times_s, short=True))


def check_unique_names(spec_paths: list[Path]) -> None:
    """UsageError (exit 2) naming both files if two specs write the same results folder.

    Names are compared case-insensitively (on macOS and Windows ``Fig8a`` and ``fig8a`` are one
    folder).  Specs that do not parse are left to fail on their own in the batch.
    """
    from .spec import load_spec

    seen: dict[str, Path] = {}
    for p in spec_paths:
        try:
            name = load_spec(p).name
        except DeaIcError:
            continue
        if name.casefold() in seen:
            raise UsageError(f"{seen[name.casefold()]} and {p} both name the experiment '{name}' and would write the "
                             f"same results folder; allowed: one spec per name (set 'name:' in one of them)")
        seen[name.casefold()] = p


def run_batch(spec_paths: list[Path], out: Path, jobs: int, force: bool, on_row=None,
              lock_timeout_s: float = LOCK_TIMEOUT_S) -> list[Row]:
    """Run every spec; ``on_row(row)`` is called as each finishes.  Rows come back in spec order.
    ``lock_timeout_s``: how long a spec waits for another process holding its results folder."""
    jobs = max(1, min(jobs, len(spec_paths)))
    if jobs == 1:
        rows = []
        for p in spec_paths:
            rows.append(run_one(str(p), str(out), force, lock_timeout_s))
            if on_row:
                on_row(rows[-1])
        return rows
    return _run_parallel(spec_paths, out, jobs, force, on_row, lock_timeout_s)


def _run_parallel(spec_paths: list[Path], out: Path, jobs: int, force: bool, on_row,
                  lock_timeout_s: float = LOCK_TIMEOUT_S) -> list[Row]:
    """One task at a time per worker over a pipe; a worker that dies fails only its own spec."""
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads or signal handlers
    _limit_threads()  # before the workers start: they import numpy before any code of theirs runs
    pending = list(range(len(spec_paths)))[::-1]
    rows: dict[int, Row] = {}
    workers: dict[object, list] = {}  # parent end of the pipe -> [process, index of its spec or None]

    def start() -> None:
        conn, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, args=(child, os.getpid()), daemon=True, name="dea-ic-batch-worker")
        proc.start()
        child.close()  # the worker holds the only other end: its death reads as EOF here
        workers[conn] = [proc, None]

    def assign(conn) -> None:
        if pending:
            i = pending.pop()
            conn.send((str(spec_paths[i]), str(out), force, lock_timeout_s))
            workers[conn][1] = i
        else:
            workers[conn][1] = None

    try:
        for _ in range(jobs):
            start()
        for conn in list(workers):
            assign(conn)
        while any(task is not None for _, task in workers.values()):
            busy = [c for c, (_, task) in workers.items() if task is not None]
            for conn in multiprocessing.connection.wait(busy):
                proc, i = workers[conn]
                try:
                    row = conn.recv()
                except (EOFError, OSError):
                    proc.join(1.0)
                    row = Row(spec=spec_paths[i].stem, steps="worker died",
                              error=f"[internal] the worker process ended (exit code {proc.exitcode}) while running "
                                    f"{spec_paths[i]}")
                    del workers[conn]
                    conn.close()
                    if pending:
                        start()
                        assign(list(workers)[-1])
                else:
                    assign(conn)
                rows[i] = row
                if on_row:
                    on_row(row)
    except BaseException:
        _stop_workers([proc for proc, _ in workers.values()], out)
        raise
    for conn, (proc, _) in workers.items():
        try:
            conn.send(None)
        except OSError:
            pass
        proc.join(WORKER_GRACE_S)
        if proc.is_alive():
            proc.kill()
            proc.join()
        conn.close()
    return [rows[i] for i in range(len(spec_paths))]


def _stop_workers(procs, out: Path) -> None:
    """SIGTERM every worker, wait up to WORKER_GRACE_S, then SIGKILL the rest and remove the
    temporary files those left behind."""
    from .workspace import remove_temp_files

    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + WORKER_GRACE_S
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
    for proc in procs:
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
            remove_temp_files(out, proc.pid)


def _worker_main(conn, parent_pid: int) -> None:
    """A batch worker: run the specs the parent sends until it sends None or goes away."""
    _limit_threads()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the parent decides
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _raise_interrupted)
    _die_with_parent(parent_pid)
    try:
        while True:
            try:
                task = conn.recv()
            except (EOFError, OSError):
                return  # the parent closed the pipe or died
            if task is None:
                return
            conn.send(run_one(*task))
    except Interrupted as exc:  # temporary files were removed while unwinding
        sys.exit(exc.exit_code)


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def _die_with_parent(parent_pid: int) -> None:
    """Make this process end when the batch process ends, even by SIGKILL."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0:
                if os.getppid() != parent_pid:  # the parent died before the request took effect
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watchdog").start()


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(WATCHDOG_PERIOD_S)
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), signal.SIGKILL)


def _cell(v, markdown: bool = False) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        if math.isinf(v) and markdown:
            return "never"
        return f"{v:.4g}"
    return str(v)


def summary_markdown(rows: list[Row]) -> str:
    head = "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    body = "".join("| " + " | ".join(_cell(getattr(r, c), markdown=True).replace("|", "/") for c in COLUMNS) + " |\n"
                   for r in rows)
    return head + body


def summary_csv(rows: list[Row]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(v) for k, v in asdict(r).items()})
    return buf.getvalue()


def write_summaries(rows: list[Row], out: Path) -> dict[str, Path]:
    """Write summary.md, summary.csv and index.html (the batch as a page, :mod:`dea_ic_cli.io.page`)
    under ``out``, each atomically; return their paths."""
    from .io.hdf5 import dea_ic_version
    from .io.page import batch_page
    from .workspace import atomic_write_text

    paths = {"markdown": out / "summary.md", "csv": out / "summary.csv", "html": out / "index.html"}
    atomic_write_text(paths["markdown"], summary_markdown(rows))
    atomic_write_text(paths["csv"], summary_csv(rows))
    atomic_write_text(paths["html"], batch_page(rows, out, dea_ic_version()))
    return paths
