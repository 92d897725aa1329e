"""Exception types of dea-ic; the CLI maps each to a documented exit code (docs/cli.md).

Each class names its ``exit_code`` and its ``kind``: the word that ``--json`` puts into the error
object (``{"error": {"code": 2, "kind": "spec", "message": "..."}}``).  A subclass without a
``kind`` of its own is reported under its class name in snake case, without "Error".
"""

from __future__ import annotations


class DeaIcError(Exception):
    """Base class: a failure the user can act on, reported as one line."""

    exit_code = 1
    kind = "internal"


class SpecError(DeaIcError):
    """Bad spec or usage: the message names the YAML path, the value given and what is allowed."""

    exit_code = 2
    kind = "spec"


class UsageError(DeaIcError):
    """Bad command-line usage (missing current experiment, unknown results folder, ...)."""

    exit_code = 2
    kind = "usage"


class StaleResultError(DeaIcError):
    """A stored result does not belong to the current spec or design (hash mismatch)."""

    exit_code = 2
    kind = "stale"


class InfeasibleError(DeaIcError):
    """The LMI problem is infeasible for this specification."""

    exit_code = 3
    kind = "infeasible"


class NumericalError(DeaIcError):
    """The solver did not reach a usable answer, or the answer failed verification."""

    exit_code = 4
    kind = "numerical"


class SimulationAborted(DeaIcError):
    """The run diverged or left the design domain; traces up to that point are kept."""

    exit_code = 5
    kind = "simulation_aborted"


class ResultFileError(DeaIcError):
    """A results file is missing, unreadable or of an unknown layout."""

    exit_code = 6
    kind = "results_file"


class BatchFailed(DeaIcError):
    """At least one spec of a batch failed; the summary names each and why."""

    exit_code = 7
    kind = "batch_failed"


class StudyFailed(DeaIcError):
    """At least one sample of a study (montecarlo, sweep) could not run (outcome 'error'; a
    physical failure -- diverged, saturated, design infeasible -- is an outcome, not this)."""

    exit_code = 7
    kind = "study_failed"


def error_kind(exc: BaseException) -> str:
    """The ``kind`` of an error for the JSON error object (see the module docstring)."""
    if isinstance(exc, Interrupted):
        return "interrupted"
    if not isinstance(exc, DeaIcError):
        return "internal"
    for cls in type(exc).__mro__:
        if "kind" in vars(cls) and cls is not DeaIcError:
            return str(vars(cls)["kind"])
        if cls is DeaIcError:
            break
    name = type(exc).__name__.removesuffix("Error")
    return "".join(f"_{c.lower()}" if c.isupper() else c for c in name).lstrip("_") or "internal"


class Interrupted(BaseException):
    """SIGINT, SIGTERM or SIGHUP arrived: stop like Ctrl-C, exit 128 + the signal number.

    A BaseException (like KeyboardInterrupt), so that ``except Exception`` handlers that keep a
    batch going after one spec's failure do not swallow it, while ``finally`` blocks and the
    atomic writers' cleanup still run as it unwinds.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum

    @property
    def signal_name(self) -> str:
        import signal

        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"


class WriteError(DeaIcError):
    """Results cannot be written: no space left, a read-only file system, permission denied, or
    ``--out`` naming something that is not a folder.  The previous results are left as they were
    and the temporary file is removed."""

    exit_code = 8
    kind = "write"


class BusyError(DeaIcError):
    """Another dea-ic process holds the results folder's lock for longer than the wait allowed."""

    exit_code = 9
    kind = "busy"
