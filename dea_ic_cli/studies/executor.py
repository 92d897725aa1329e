"""Where study tasks run: a Dask cluster, local by default, or an existing one (``--scheduler``).

The local cluster is ``distributed.LocalCluster`` with worker *processes* (one thread each, the
numeric libraries limited to one thread), as many as the machine has cores unless told.  Its
worker processes are children of this process and exit as soon as it ends, even by SIGKILL
(each watches a pipe from its parent, ``distributed.process``); on SIGINT/SIGTERM/SIGHUP the
command stops the cluster, kills any worker still alive and removes the temporary files they
left.  Workers ignore SIGINT and SIGHUP themselves (a Ctrl-C in the terminal reaches the whole
process group: the command decides).

Nothing here schedules: tasks are submitted to Dask as they are, and results are handed back as
they complete.  A task whose worker died (Dask retries it on another worker first) or that raised
comes back as an exception, which the caller records for that sample alone.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from ..errors import UsageError

log = logging.getLogger(__name__)

THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
"""Set in every local worker before it imports numpy or numba: one process per core, one thread each."""

UNSET_PRE_SPAWN = ("MALLOC_TRIM_THRESHOLD_",)
"""Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers (to hand freed memory back to the
system at once); the certificate allocates and frees arrays of tens of MB per sample, and with that
setting every sample pays the page faults again: a Monte-Carlo sample took 1.00 s instead of
0.42 s (fig8a, 5 s rig run and dense certificate, measured in one process with and without it).
The local cluster's workers keep glibc's own (adaptive) threshold."""

CONNECT_TIMEOUT_S = 10.0
"""How long to wait for an existing scheduler (``--scheduler``) to answer."""

CLOSE_TIMEOUT_S = 5.0
"""How long the local cluster may take to close its workers before they are killed."""

LOCAL_HTTP_ADDRESS = "127.0.0.1:0"
"""Where the local scheduler's HTTP server listens: Dask starts it even with ``dashboard_address=None``
(and, without bokeh, serves no dashboard), on port 8787; a free port on loopback keeps it off the
network, and two studies at once no longer warn that 8787 is taken."""

WORKER_START_TIMEOUT_S = 120.0
"""How long the local workers may take to start (spawned interpreters importing Dask)."""


QUIET_LOGGERS = ("distributed", "dask", "tornado", "bokeh")
"""Loggers of the cluster machinery, kept at WARNING (INFO with ``--verbose``) in this process and
at ERROR in the workers: the study reports its own progress and outcomes."""


def quiet_cluster_logs(verbose: bool = False) -> None:
    """Keep the cluster's own INFO lines (workers starting and closing) out of the command's output."""
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.INFO if verbose else logging.WARNING)


def _ignore_terminal_signals() -> None:
    """In a worker process: let SIGINT and SIGHUP (sent to the whole process group by a terminal)
    reach only the command, which stops the study; and keep the core's warnings (a run that left
    the domain, ...) out of the terminal: they are recorded as the sample's outcome."""
    import threading

    for name in QUIET_LOGGERS + ("dea_ic_cli",):
        logging.getLogger(name).setLevel(logging.ERROR)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if hasattr(signal, "SIGHUP"):
            signal.signal(signal.SIGHUP, signal.SIG_IGN)


def _worker_plugin():
    from distributed.diagnostics.plugin import WorkerPlugin

    class IgnoreTerminalSignals(WorkerPlugin):
        name = "dea-ic-ignore-terminal-signals"

        def setup(self, worker):
            _ignore_terminal_signals()

    return IgnoreTerminalSignals()


class StudyExecutor:
    """Context manager around a Dask client: ``with StudyExecutor(None, 2) as ex: ex.run(...)``.

    Parameters
    ----------
    scheduler : str or None
        Address of an existing Dask scheduler (``tcp://host:8786``); None starts a local cluster.
    workers : int or None
        Local cluster only: worker processes (default: the machine's core count).
    cleanup_root : Path, optional
        Local cluster only: after a stop, temporary files left there by killed workers are removed.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None, cleanup_root: Path | None = None):
        if workers is not None and workers < 1:
            raise UsageError(f"--workers: {workers}; allowed: at least 1")
        if scheduler is not None and workers is not None:
            raise UsageError("--workers sizes the local cluster; with --scheduler the cluster has its own workers")
        self.scheduler = scheduler
        self.n_workers = workers or os.cpu_count() or 1
        self.cleanup_root = cleanup_root
        self.client: Any = None
        self.cluster: Any = None
        self.worker_pids: list[int] = []

    # -- lifetime ------------------------------------------------------------------------------
    def __enter__(self) -> StudyExecutor:
        from distributed import Client, LocalCluster

        quiet_cluster_logs(logging.getLogger("dea_ic_cli").getEffectiveLevel() <= logging.INFO)
        try:
            if self.scheduler:
                try:
                    self.client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
                except (OSError, TimeoutError, ValueError) as exc:
                    raise UsageError(f"--scheduler {self.scheduler}: no Dask scheduler answers there ({exc}); allowed: "
                                     f"the address a running 'dask scheduler' prints, e.g. tcp://host:8786") from None
            else:
                import dask

                unset = {f"distributed.nanny.pre-spawn-environ.{k}": None for k in UNSET_PRE_SPAWN}
                with dask.config.set(unset):
                    self.cluster = LocalCluster(n_workers=self.n_workers, threads_per_worker=1, processes=True,
                                                dashboard_address=LOCAL_HTTP_ADDRESS, silence_logs=logging.ERROR,
                                                env=dict(THREAD_ENV))
                self.client = Client(self.cluster)
                self.client.wait_for_workers(self.n_workers, timeout=WORKER_START_TIMEOUT_S)
                self.worker_pids = sorted(self.client.run(os.getpid).values())
            self.client.register_plugin(_worker_plugin())
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, et, ev, tb) -> bool:
        self._close()
        return False

    def _close(self) -> None:
        """Close the client and the local cluster; kill local workers that outlive the close and
        remove the temporary files they left."""
        try:
            if self.client is not None:
                self.client.close(timeout=CLOSE_TIMEOUT_S)
        except Exception as exc:  # closing after a signal: the cluster may already be half gone
            log.info("closing the Dask client: %s", exc)
        try:
            if self.cluster is not None:
                self.cluster.close(timeout=CLOSE_TIMEOUT_S)
        except Exception as exc:
            log.info("closing the local cluster: %s", exc)
        self._reap()
        self.client = self.cluster = None

    def _reap(self) -> None:
        from ..workspace import remove_temp_files

        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        for pid in self.worker_pids:
            while _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if _alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
            if self.cleanup_root is not None:
                remove_temp_files(self.cleanup_root, pid)
        if self.cleanup_root is not None and self.cluster is not None:
            # workers the nannies restarted after a death have pids not seen at the start
            for p in Path(self.cleanup_root).rglob(".*.tmp-*"):
                pid = p.name.rsplit(".tmp-", 1)[1]
                if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                    p.unlink(missing_ok=True)

    # -- work ------------------------------------------------------------------------------------
    @property
    def workers(self) -> int:
        """Workers the cluster has now."""
        return len(self.client.scheduler_info().get("workers", {})) if self.client is not None else 0

    def run(self, fn: Callable[[Any], Any], tasks: Iterable[Any], on_done: Callable[[Any, Any, BaseException | None], None],
            key_of: Callable[[Any], str] | None = None) -> None:
        """Submit ``fn(task)`` for every task; call ``on_done(task, result, exception)`` in this
        thread as each completes (in completion order)."""
        from distributed import as_completed

        tasks = list(tasks)
        if not tasks:
            return
        keys = [f"dea-ic-{fn.__name__}-{key_of(t)}" for t in tasks] if key_of else None
        futures = dict(zip(self.client.map(fn, tasks, key=keys, pure=False), tasks))  # one message for all
        try:
            for fut, res in as_completed(list(futures), with_results=True, raise_errors=False):
                t = futures.pop(fut)
                if fut.status == "finished":
                    on_done(t, res, None)
                elif isinstance(res, tuple) and len(res) == 3 and isinstance(res[1], BaseException):
                    on_done(t, None, res[1])  # the task raised, or its worker died too often (KilledWorker)
                else:
                    on_done(t, None, RuntimeError(f"the task ended with status {fut.status}"))
        finally:
            if futures:
                try:
                    self.client.cancel(list(futures), force=True)
                except Exception as exc:
                    log.info("cancelling the remaining tasks: %s", exc)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` (one of this process's workers) still runs (a zombie does not)."""
    stat = Path(f"/proc/{pid}/stat")
    if stat.exists():
        try:
            return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except (OSError, IndexError):
            return False
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True
