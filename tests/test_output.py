"""The output layer alone (dea_ic_cli.output, dea_ic_cli.views): the JSON document and its error
object, paths relative to the working directory, the settling statistics line."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from dea_ic_cli.errors import (
    BatchFailed,
    DeaIcError,
    InfeasibleError,
    Interrupted,
    NumericalError,
    ResultFileError,
    SimulationAborted,
    SpecError,
    StaleResultError,
    UsageError,
    error_kind,
)
from dea_ic_cli.output import Output, error_object, relative_text, show_path
from dea_ic_cli.views import settling_details, settling_line, settling_stats


@pytest.mark.parametrize("exc, code, kind", [
    (SpecError("x.yaml: profile.kind: bad"), 2, "spec"), (UsageError("no current experiment"), 2, "usage"),
    (StaleResultError("changed"), 2, "stale"), (InfeasibleError("lambda"), 3, "infeasible"),
    (NumericalError("no answer"), 4, "numerical"), (SimulationAborted("diverged"), 5, "simulation_aborted"),
    (ResultFileError("damaged"), 6, "results_file"), (BatchFailed("1 of 2"), 7, "batch_failed"),
    (Interrupted(15), 143, "interrupted"), (ValueError("a bug"), 1, "internal"),
])
def test_every_error_has_one_object_shape(exc, code, kind):
    obj = error_object(exc, getattr(exc, "exit_code", 1))
    assert set(obj) == {"code", "kind", "message"}
    assert obj["code"] == code and obj["kind"] == kind and isinstance(obj["message"], str) and obj["message"]


def test_a_new_error_class_without_a_kind_is_named_after_itself():
    class WriteError(DeaIcError):
        exit_code = 8

    class DiskFullError(SpecError):  # inherits the kind of its parent
        pass

    assert error_kind(WriteError("no space")) == "write"
    assert error_kind(DiskFullError("x")) == "spec"


def test_the_json_document_is_one_object_with_notes_warnings_and_the_error(capsys):
    out = Output("design", as_json=True)
    out.data.update(K=np.array([1.0, 2.0]), gamma=math.inf, status="verification_failed")
    out.line("not shown with --json")
    out.note("a note")
    out.warn("a warning")
    out.finish(error_object(NumericalError("verification failed"), 4))
    captured = capsys.readouterr()
    doc = json.loads(captured.out)  # exactly one JSON object on stdout
    assert doc["command"] == "design" and doc["K"] == [1.0, 2.0] and doc["gamma"] is None  # no NaN/inf in JSON
    assert doc["notes"] == ["a note"] and doc["warnings"] == ["a warning"]
    assert doc["error"] == {"code": 4, "kind": "numerical", "message": "verification failed"}
    assert captured.err.splitlines() == ["note: a note", "warning: a warning"]


def test_quiet_keeps_warnings_and_drops_lines_and_notes(capsys):
    out = Output("simulate", quiet=True)
    out.line("result")
    out.note("note")
    out.warn("warning")
    out.detail("detail")
    out.finish()
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == "warning: warning\n"


def test_details_only_with_verbose(capsys):
    Output("simulate", verbose=False).detail("hidden")
    Output("simulate", verbose=True).detail("shown")
    assert capsys.readouterr().out == "shown\n"


def test_paths_are_shown_relative_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cwd = os.getcwd()
    assert show_path(os.path.join(cwd, "results", "fig8a", "traces.h5")) == "results/fig8a/traces.h5"
    assert show_path("results/x") == "results/x"  # relative paths stay as given
    assert show_path("/elsewhere/file.h5") == "/elsewhere/file.h5"  # outside: absolute
    assert show_path(cwd) == "."
    msg = f"spec {cwd}/specs/a.yaml changed after its design; see {cwd}/results/a/design.h5"
    assert relative_text(msg) == "spec specs/a.yaml changed after its design; see results/a/design.h5"


def test_no_progress_display_when_stderr_is_not_a_terminal(capsys):
    out = Output("simulate")
    with out.progress() as bar:
        task = bar.task("fig8a rig", total=20.0, unit="s")
        task.update(10.0)
    assert capsys.readouterr().err == ""


def test_the_settling_line_stays_one_line_for_60_steps():
    """60 AM steps, two never settled: count, median, worst and the never-settled count on one line;
    every value (wrapped, 'never' for the two) only in the details."""
    rng = np.random.default_rng(0)
    times = list(np.round(rng.uniform(0.05, 0.4, 60), 3))
    times[7] = times[41] = math.nan
    line = settling_line(times)
    done = [t for t in times if math.isfinite(t)]
    assert line == (f"settling: 60 steps, median {np.median(done):.3f} s, worst {max(done):.3f} s, "
                    f"2 never settled")
    assert len(line) < 80
    stats = settling_stats(times)
    assert stats == {"steps": 60, "never_settled": 2, "median_s": float(np.median(done)), "worst_s": max(done)}
    details = settling_details(times, "  ")
    assert all(len(d) <= 100 for d in details) and len(details) > 3
    assert " ".join(details).count("never") == 2
    assert settling_line([]) is None
    assert settling_line([math.nan]) == "settling: 1 step, 1 never settled"
