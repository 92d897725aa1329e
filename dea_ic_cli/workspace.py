"""Where an experiment's results live, which experiment is current, and how results are written
safely.  Paths and files only; whether a result is stale is decided in :mod:`dea_ic_cli.identity`.

Layout: ``<out>/<spec-name>/design.h5``, ``traces.h5``, ``figures/*.png`` and ``manifest.json``
(what each step was made from, see :mod:`dea_ic_cli.identity`), ``design.failed.h5`` (the last
design attempt when it failed; ``design.h5`` keeps the previous good design); the current
experiment is recorded in ``<out>/.current`` (JSON: spec path and results folder).

Writing
-------
* :func:`atomic_output`: every result is written under a temporary name
  (``.<name>.tmp-<pid>``, :func:`temp_name`) and renamed into place when complete, so a file
  that exists is complete and a failed write leaves the previous file as it was.  A write the
  system refuses (no space left, read-only file system, permission denied, ``--out`` not a
  folder) becomes a :class:`~dea_ic_cli.errors.WriteError` (exit 8) naming the file, and the
  temporary file is removed (:func:`write_error`).
* :func:`experiment_lock`: a command that writes into a results folder holds an exclusive
  ``flock`` on ``<results>/.lock`` while it runs; a second command on the same folder waits
  (with a message) up to a timeout, then fails with :class:`~dea_ic_cli.errors.BusyError`
  (exit 9).  Taking the lock removes the temporary files of processes that no longer run
  (:func:`remove_stale_temp_files`).
"""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from .errors import BusyError, UsageError, WriteError
from .spec import LoadedSpec, load_spec

try:  # POSIX; elsewhere results folders are not locked
    import fcntl
except ImportError:  # pragma: no cover - not on Linux
    fcntl = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("results")
CURRENT_FILE = ".current"
DESIGN_FILE, TRACES_FILE, FIGURES_DIR = "design.h5", "traces.h5", "figures"
FAILED_DESIGN_FILE = "design.failed.h5"
TRUTHS = ("nominal", "worst-case")
"""Truth plants of ``simulate --truth``: the spec's plant, or the verification's worst-case plant of
the uncertainty box (its runs go to ``traces.worst-case.h5`` and its figures to
``figures/worst-case/``, beside the nominal ones)."""
LOCK_FILE = ".lock"

LOCK_TIMEOUT_S = 600.0
"""Default wait for another dea-ic working on the same results folder (``--lock-timeout``):
longer than one spec's design, simulation and report take on this machine (under a minute for
the shipped specs), so that a second batch waits for the first instead of failing."""

LOCK_POLL_S = 0.1
"""How often a waiting command retries the lock."""

TEMP_RE = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)$")
"""Temporary names of :func:`temp_name`: ``.<name>.tmp-<pid>``."""


@dataclass(frozen=True)
class Experiment:
    """One experiment: its spec file (may be None if only results exist) and results folder."""

    spec_path: Path | None
    results_dir: Path

    @property
    def name(self) -> str:
        return self.results_dir.name

    @property
    def design_path(self) -> Path:
        return self.results_dir / DESIGN_FILE

    @property
    def traces_path(self) -> Path:
        return self.results_dir / TRACES_FILE

    @property
    def figures_dir(self) -> Path:
        return self.results_dir / FIGURES_DIR

    def traces_path_for(self, truth: str = "nominal") -> Path:
        """traces.h5 for the nominal truth, traces.<truth>.h5 for another (:data:`TRUTHS`)."""
        return self.traces_path if truth == "nominal" else self.results_dir / f"traces.{truth}.h5"

    def figures_dir_for(self, truth: str = "nominal") -> Path:
        """figures/ for the nominal truth, figures/<truth>/ for another."""
        return self.figures_dir if truth == "nominal" else self.figures_dir / truth

    @property
    def failed_design_path(self) -> Path:
        """Where a design attempt that did not produce a verified K is written (design.h5 keeps
        the previous good design)."""
        return self.results_dir / FAILED_DESIGN_FILE


_WRITE_REASONS = {
    errno.ENOSPC: "no space left on the device: free some space or choose another --out",
    errno.EDQUOT: "disk quota exceeded: free some space or choose another --out",
    errno.EROFS: "the file system is read-only: choose another --out",
    errno.EACCES: "permission denied: choose another --out or change the folder's permissions",
    errno.EPERM: "operation not permitted: choose another --out or change the folder's permissions",
    errno.EFBIG: "file too large (for the file system, or the file-size limit of this process)",
}


def _not_a_folder(path: Path) -> Path | None:
    """The first ancestor of ``path`` (or ``path`` itself) that exists and is not a folder."""
    for p in reversed((path, *path.parents)):
        if p.exists() and not p.is_dir():
            return p
    return None


def write_error(path: str | Path, exc: OSError) -> WriteError:
    """The one-line :class:`WriteError` for an OSError met while writing ``path``."""
    path = Path(path)
    if exc.errno in (errno.ENOTDIR, errno.EEXIST, errno.EISDIR) and (bad := _not_a_folder(path)) is not None:
        reason = f"{bad} is a file where a folder is needed (--out must name a folder)"
    else:
        reason = _WRITE_REASONS.get(exc.errno) or (exc.strerror or str(exc)).splitlines()[0]
    return WriteError(f"cannot write {path}: {reason}; earlier results are unchanged")


def _mkdir(folder: Path, for_path: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(for_path, exc) from None


def temp_name(path: Path, pid: int | None = None) -> Path:
    """The temporary name a file is written under before it is renamed into place."""
    return path.with_name(f".{path.name}.tmp-{os.getpid() if pid is None else pid}")


def remove_temp_files(out: Path, pid: int) -> list[Path]:
    """Remove the temporary files that process ``pid`` left under the results root ``out``
    (for a worker that had to be killed); returns what was removed."""
    removed = []
    for pattern in (f".*.tmp-{pid}", f"*/.*.tmp-{pid}", f"*/{FIGURES_DIR}/.*.tmp-{pid}"):
        for p in Path(out).glob(pattern):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` when the block succeeds.

    The parent directory is created and the data is on disk (fsync) before the rename makes it
    visible.  On any exception the temporary file is removed and the previous ``path`` (if any)
    is left untouched, so a file that exists is complete.  A refused folder creation, fsync or
    rename raises :class:`WriteError` (exit 8); the block converts its own write errors (see
    :func:`write_error`).
    """
    path = Path(path)
    _mkdir(path.parent, path)
    tmp = temp_name(path)
    try:
        yield tmp
        try:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            raise write_error(path, exc) from None
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:  # pragma: no cover - the folder vanished or turned read-only meanwhile
            pass
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_output`."""
    with atomic_output(path) as tmp:
        try:
            tmp.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise write_error(path, exc) from None


# ---------------------------------------------------------------------------------------------
# Left-over temporary files and the per-experiment lock
# ---------------------------------------------------------------------------------------------
def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (a process of another user counts as alive)."""
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temp_files(results_dir: Path) -> list[Path]:
    """Remove the temporary files (``.<name>.tmp-<pid>``) in a results folder and its figures
    folder whose process is no longer running (a run killed before it could clean up); the
    files of running processes are left alone.  Returns what was removed."""
    removed = []
    for folder in (Path(results_dir), Path(results_dir) / FIGURES_DIR):
        try:
            entries = list(folder.iterdir())
        except OSError:
            continue
        for p in entries:
            m = TEMP_RE.match(p.name)
            if m is None or pid_alive(int(m["pid"])):
                continue
            try:
                p.unlink()
            except OSError as exc:
                log.warning("cannot remove the left-over temporary file %s: %s", p, exc.strerror or exc)
                continue
            removed.append(p)
            log.info("removed %s (left by process %s, which no longer runs)", p, m["pid"])
    return removed


_held_locks: dict[str, list] = {}
"""Results folders whose lock this process holds: resolved path -> [fd, depth] (re-entrant)."""


def _holder(fd: int) -> str:
    """Who holds a lock, from what it wrote into the lock file."""
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode("utf-8"))
        return f"dea-ic {data['command']} (pid {data['pid']}, since {data['since']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another dea-ic"


def _acquire(results_dir: Path, command: str, timeout_s: float, on_wait: Callable[[str], None] | None) -> int:
    path = results_dir / LOCK_FILE
    deadline = time.monotonic() + max(0.0, timeout_s)
    told = False
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except FileNotFoundError:  # the previous holder removed the folder it had created, empty
            _mkdir(results_dir, results_dir)
            continue
        except OSError as exc:
            raise write_error(results_dir, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            who = _holder(fd)
            os.close(fd)
            if time.monotonic() >= deadline:
                raise BusyError(f"{results_dir} is in use by {who} (still after {timeout_s:g} s): try again when it "
                                f"has finished, or wait longer with --lock-timeout SECONDS") from None
            if not told and on_wait is not None:
                on_wait(f"{results_dir} is in use by {who}: waiting up to {timeout_s:g} s (--lock-timeout)")
                told = True
            time.sleep(min(LOCK_POLL_S, max(0.0, deadline - time.monotonic())))
            continue
        except OSError as exc:  # a file system without flock: work unlocked rather than not at all
            log.warning("cannot lock %s (%s): continuing without a lock", path, exc.strerror or exc)
            return fd
        try:  # the previous holder removes the file as it lets go: lock the file that is there now
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        info = json.dumps({"pid": os.getpid(), "command": command,
                           "since": datetime.now(UTC).astimezone().isoformat(timespec="seconds")})
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, info.encode("utf-8"), 0)
        except OSError:  # only the waiting message uses it (a full disk must not stop the lock)
            pass
        return fd


@contextmanager
def experiment_lock(results_dir: str | Path, command: str, timeout_s: float = LOCK_TIMEOUT_S,
                    on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the exclusive lock of a results folder for the block (re-entrant in one process).

    Parameters
    ----------
    results_dir : the experiment's results folder (created if missing; removed again on release
        if it was created here and stayed empty)
    command : what holds the lock ('design', 'simulate', 'report', 'batch'), for others' messages
    timeout_s : how long to wait for another process holding it, then :class:`BusyError` (exit 9)
    on_wait : called once with a one-line message when the lock is busy and the wait begins

    Raises
    ------
    WriteError
        The folder or its lock file cannot be created.
    BusyError
        Another process held the lock for longer than ``timeout_s``.
    """
    results_dir = Path(results_dir)
    key = os.path.abspath(results_dir)
    if key in _held_locks:
        _held_locks[key][1] += 1
        try:
            yield
        finally:
            _held_locks[key][1] -= 1
        return
    created = not results_dir.exists()
    _mkdir(results_dir, results_dir)
    if fcntl is None:  # pragma: no cover - not on POSIX
        yield
        return
    fd = _acquire(results_dir, command, timeout_s, on_wait)
    _held_locks[key] = [fd, 1]
    try:
        remove_stale_temp_files(results_dir)
        yield
    finally:
        del _held_locks[key]
        try:  # remove it while still holding it, so that a waiting process retries on a fresh file
            (results_dir / LOCK_FILE).unlink(missing_ok=True)
        except OSError:
            pass
        os.close(fd)
        if created:
            try:
                results_dir.rmdir()  # only if empty: a command that wrote nothing leaves no folder
            except OSError:
                pass


def experiment_for_spec(loaded: LoadedSpec, out: Path) -> Experiment:
    """The experiment of a parsed spec: results in ``out/<name>/``, a plain child of ``out``."""
    results = out / loaded.spec.name
    if os.path.dirname(os.path.abspath(results)) != os.path.abspath(out) or not loaded.spec.name:
        raise UsageError(f"name: {loaded.spec.name!r} would put results outside {out}/; allowed: a plain folder name")
    _refuse_link(results, out)
    return Experiment(loaded.path.resolve() if loaded.path else None, results)


def _refuse_link(results: Path, out: Path) -> None:
    """An experiment folder under ``out`` is a real folder: a symbolic link there would send every
    result (and the removal of stale temporary files) wherever it points, outside ``out``."""
    if results.is_symlink():
        raise UsageError(f"{results} is a symbolic link (to {os.readlink(results)}); allowed: a folder, or "
                         f"nothing, at {out}/{results.name} (remove the link, or choose another --out)")


def set_current(exp: Experiment, out: Path) -> None:
    data = {"spec_path": str(exp.spec_path) if exp.spec_path else None, "results_dir": str(exp.results_dir.resolve())}
    atomic_write_text(out / CURRENT_FILE, json.dumps(data, indent=1) + "\n")


def current(out: Path) -> Experiment:
    """The current experiment, or a UsageError telling to run ``dea-ic design SPEC`` first."""
    f = out / CURRENT_FILE
    if not f.exists():
        raise UsageError(f"no current experiment under {out}/: run 'dea-ic design SPEC' first "
                         f"(or name a spec or results folder)")
    try:
        data = json.loads(f.read_text(encoding="utf-8"))
        spec = Path(data["spec_path"]) if data.get("spec_path") else None
        return Experiment(spec, Path(data["results_dir"]))
    except (ValueError, KeyError, TypeError):
        raise UsageError(f"{f}: unreadable current-experiment record; run 'dea-ic design SPEC' again") from None


def resolve_target(target: str | None, out: Path) -> Experiment:
    """A spec path, a results folder, an experiment name under ``out``, or (None) the current
    experiment."""
    if target is None:
        return current(out)
    p = Path(target)
    if p.is_dir():
        spec = _spec_of_results(p)
        return Experiment(spec, p)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        loaded = load_spec(p)
        return experiment_for_spec(loaded, out)
    named = Path(out) / target
    if p.name == target and named.is_dir():
        _refuse_link(named, Path(out))
        return Experiment(_spec_of_results(named), named)
    raise UsageError(f"{target}: neither a spec file, a results folder nor an experiment under {out}/")


def _spec_of_results(results_dir: Path) -> Path | None:
    """The spec path a results folder was made from, if the current record or a sibling says so."""
    for cand in (results_dir.parent / CURRENT_FILE,):
        if cand.exists():
            try:
                data = json.loads(cand.read_text(encoding="utf-8"))
                if Path(data.get("results_dir", "")).resolve() == results_dir.resolve() and data.get("spec_path"):
                    return Path(data["spec_path"])
            except ValueError:
                pass
    return None


def all_experiments(out: Path) -> list[Experiment]:
    """Every results folder under ``out`` that holds a design."""
    if not out.is_dir():
        return []
    return [Experiment(_spec_of_results(d), d) for d in sorted(out.iterdir()) if (d / DESIGN_FILE).exists()]
