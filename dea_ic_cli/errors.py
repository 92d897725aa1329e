"""Exception types of dea-ic; the CLI maps each to a documented exit code (docs/cli.md)."""

from __future__ import annotations


class DeaIcError(Exception):
    """Base class: a failure the user can act on, reported as one line."""

    exit_code = 1


class SpecError(DeaIcError):
    """Bad spec or usage: the message names the YAML path, the value given and what is allowed."""

    exit_code = 2


class UsageError(DeaIcError):
    """Bad command-line usage (missing current experiment, unknown results folder, ...)."""

    exit_code = 2


class StaleResultError(DeaIcError):
    """A stored result does not belong to the current spec or design (hash mismatch)."""

    exit_code = 2


class InfeasibleError(DeaIcError):
    """The LMI problem is infeasible for this specification."""

    exit_code = 3


class NumericalError(DeaIcError):
    """The solver did not reach a usable answer, or the answer failed verification."""

    exit_code = 4


class SimulationAborted(DeaIcError):
    """The run diverged or left the design domain; traces up to that point are kept."""

    exit_code = 5


class ResultFileError(DeaIcError):
    """A results file is missing, unreadable or of an unknown layout."""

    exit_code = 6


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


class BusyError(DeaIcError):
    """Another dea-ic process holds the results folder's lock for longer than the wait allowed."""

    exit_code = 9
