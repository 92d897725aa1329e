"""What a command shows: the one output layer of the command line (the only rich importer).

Every command reports through an :class:`Output`, which the CLI creates from the options every
command has (``--json``, ``-q/--quiet``, ``-v/--verbose``):

=====================  ============================================================================
call                   shows
=====================  ============================================================================
``out.line(text)``     a result line on stdout; not with ``--json`` or ``--quiet``
``out.detail(text)``   a line on stdout with ``--verbose`` only
``out.note(text)``     ``note: ...`` on stderr; not with ``--quiet``; kept in the JSON ``notes``
``out.warn(text)``     ``warning: ...`` on stderr (also with ``--quiet``); kept in ``warnings``
``out.data``           the JSON document (a dict), printed once when the command ends
``out.progress(...)``  a live progress bar on stderr when stderr is a terminal (nothing when piped,
                       one plain line per task under ``TERM=dumb``)
``out.path(p)``        how every path is shown: relative to the working directory when inside it
=====================  ============================================================================

With ``--json`` stdout holds exactly one JSON object: the command's document, and on failure an
``"error"`` member ``{"code": <exit code>, "kind": <word>, "message": <the error line>}``
(:func:`error_object`; a failure before any result is ``{"error": {...}}`` alone).  Errors are
also printed as one line ``error: ...`` on stderr, with or without ``--json``.

Pure Python plus rich (lazily, for the progress bar); no typer, so the rules are testable alone.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import DeaIcError, Interrupted, error_kind

PROGRESS_REFRESH_PER_S = 4
"""Redraws of a live progress bar per second: smooth enough to see it move, cheap on a slow terminal."""


# ---------------------------------------------------------------------------------------------
# Paths
# ---------------------------------------------------------------------------------------------
def _cwd_forms() -> list[str]:
    cwd = os.getcwd()
    forms = [cwd, os.path.realpath(cwd)]
    return sorted({f.rstrip(os.sep) for f in forms if f}, key=len, reverse=True)


def show_path(p: str | Path) -> str:
    """``p`` as shown to the user: relative to the working directory when it lies inside it
    (``results/fig8a/traces.h5``), else as given (absolute paths elsewhere stay absolute)."""
    text = os.fspath(p)
    if not os.path.isabs(text):
        return text
    for cwd in _cwd_forms():
        if text == cwd:
            return "."
        if text.startswith(cwd + os.sep):
            return text[len(cwd) + 1:]
    return text


def relative_text(text: str) -> str:
    """A message with every absolute path inside the working directory shown relative to it
    (library messages name files as they hold them, some absolute)."""
    for cwd in _cwd_forms():
        text = text.replace(cwd + os.sep, "")
    return text


# ---------------------------------------------------------------------------------------------
# JSON
# ---------------------------------------------------------------------------------------------
def _jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays to numbers and lists, paths to shown paths,
    non-finite floats to null (JSON has no NaN or infinity)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return show_path(obj)
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):
        return _jsonable(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "item"):
        return _jsonable(obj.item())
    return str(obj)


def error_object(exc: BaseException, code: int) -> dict[str, Any]:
    """The documented error object of ``--json``: ``{"code", "kind", "message"}``."""
    if isinstance(exc, DeaIcError | Interrupted):
        message = error_message(exc)
    else:
        message = f"internal error: {type(exc).__name__}: {exc}"
    return {"code": int(code), "kind": error_kind(exc), "message": relative_text(message)}


def error_message(exc: BaseException) -> str:
    """The text after ``error: `` for an error of dea-ic."""
    if isinstance(exc, Interrupted):
        return (f"interrupted by {exc.signal_name}: stopped; files already written are complete and no partly "
                f"written file is left")
    return str(exc)


# ---------------------------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------------------------
class Task:
    """One line of a progress display: ``update(done)`` with the amount done so far."""

    def __init__(self, progress: Any = None, task_id: Any = None):
        self._progress, self._id = progress, task_id

    def update(self, done: float, description: str | None = None) -> None:
        if self._progress is not None:
            kw = {} if description is None else {"description": description}
            self._progress.update(self._id, completed=done, **kw)

    def advance(self, amount: float = 1.0) -> None:
        if self._progress is not None:
            self._progress.advance(self._id, amount)


def _terminal_kind(stream) -> str:
    """'live' (a terminal that can redraw), 'dumb' (TERM=dumb: a terminal that cannot) or ''."""
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    if not tty:
        return ""
    return "dumb" if os.environ.get("TERM", "") in ("dumb", "unknown") else "live"


# ---------------------------------------------------------------------------------------------
# The output of one command
# ---------------------------------------------------------------------------------------------
class Output:
    """The output of one command (see the module docstring).

    Parameters
    ----------
    command : name of the command (the JSON document's ``command``)
    as_json, quiet, verbose : the command-line options
    """

    def __init__(self, command: str, as_json: bool = False, quiet: bool = False, verbose: bool = False):
        self.command = command
        self.json = bool(as_json)
        self.quiet = bool(quiet)
        self.verbose = bool(verbose)
        self.data: dict[str, Any] = {"command": command}
        self._notes: list[str] = []
        self._warnings: list[str] = []
        self._live: Any = None  # the rich Progress while one is shown

    # -- lines ---------------------------------------------------------------------------------
    @staticmethod
    def path(p: str | Path) -> str:
        return show_path(p)

    def _print(self, text: str, err: bool) -> None:
        stream = sys.stderr if err else sys.stdout
        if self._live is not None:  # above the bar, not through it
            self._live.console.print(text, markup=False, highlight=False, soft_wrap=True)
            return
        print(text, file=stream, flush=True)

    def line(self, text: str = "") -> None:
        """A result line on stdout (not with --json or --quiet)."""
        if not (self.json or self.quiet):
            self._print(relative_text(text), err=False)

    def lines(self, texts) -> None:
        for t in texts:
            self.line(t)

    def detail(self, text: str) -> None:
        """A line shown only with --verbose (not with --json)."""
        if self.verbose and not self.json:
            self._print(relative_text(text), err=False)

    def note(self, text: str) -> None:
        """``note: ...`` on stderr (not with --quiet); kept for the JSON document."""
        text = relative_text(text)
        self._notes.append(text)
        if not self.quiet:
            self._print(f"note: {text}", err=True)

    def warn(self, text: str) -> None:
        """``warning: ...`` on stderr, also with --quiet; kept for the JSON document."""
        text = relative_text(text)
        self._warnings.append(text)
        self._print(f"warning: {text}", err=True)

    def error_line(self, text: str) -> None:
        self._print(f"error: {relative_text(text)}", err=True)

    # -- the document ---------------------------------------------------------------------------
    def document(self, error: dict[str, Any] | None = None) -> dict[str, Any]:
        doc = dict(self.data)
        if self._notes:
            doc.setdefault("notes", list(self._notes))
        if self._warnings:
            doc.setdefault("warnings", list(self._warnings))
        if error is not None:
            doc["error"] = error
        return _jsonable(doc)

    def finish(self, error: dict[str, Any] | None = None) -> None:
        """Print the JSON document (with --json); called once when the command ends."""
        if self.json:
            print(json.dumps(self.document(error), indent=1, allow_nan=False), file=sys.stdout, flush=True)

    # -- progress -------------------------------------------------------------------------------
    @contextmanager
    def progress(self) -> Iterator[Progress]:
        """A progress display for the duration of the block; add lines with ``.task(...)``."""
        kind = "" if self.quiet else _terminal_kind(sys.stderr)
        if kind != "live":
            yield Progress(self, None, plain=kind == "dumb")
            return
        from rich.console import Console
        from rich.progress import BarColumn, TaskProgressColumn, TextColumn, TimeElapsedColumn
        from rich.progress import Progress as RichProgress

        console = Console(file=sys.stderr)
        bar = RichProgress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                           TextColumn("{task.fields[amount]}"), TimeElapsedColumn(), console=console,
                           transient=True, refresh_per_second=PROGRESS_REFRESH_PER_S,
                           redirect_stdout=_terminal_kind(sys.stdout) != "", redirect_stderr=True)
        with bar:
            self._live = bar
            try:
                yield Progress(self, bar)
            finally:
                self._live = None


class Progress:
    """The progress display of :meth:`Output.progress`: ``task(description, total, unit)``."""

    def __init__(self, out: Output, bar: Any, plain: bool = False):
        self._out, self._bar, self._plain = out, bar, plain

    def task(self, description: str, total: float | None = None, unit: str = "") -> Task:
        """A new line of the display; ``total`` None: no known end (a spinner-like line)."""
        if self._bar is None:
            if self._plain:
                self._out._print(f"{description} ...", err=True)
            return Task()
        amount = f"of {total:g} {unit}".rstrip() if total is not None and unit else ""
        return Task(self._bar, self._bar.add_task(description, total=total, amount=amount))
