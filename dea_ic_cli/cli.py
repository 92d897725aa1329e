"""dea-ic command line: validate, statics, design, verify, simulate, report, export, batch, montecarlo, sweep.

Each command is load -> call -> write -> summarise, registered with :func:`command`, which gives
it the options every command has and the one way of reporting (:mod:`dea_ic_cli.output`):

* ``--json``: one JSON object on stdout (the result; on failure with an ``"error"`` member
  ``{"code", "kind", "message"}``);
* ``-q/--quiet``: only warnings and errors; ``-v/--verbose``: details and tracebacks (both also
  accepted before the command name);
* library errors become one line ``error: ...`` on stderr and their exit code:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     success (designed and verified / run completed / report written)
1     internal error (a bug: please report it with --verbose output)
2     bad spec or usage, stale results (without --force), no current experiment
3     design infeasible
4     numerical failure: no solver answer, or the answer failed verification; a stored
      certificate that does not verify (verify; simulate checks it before running K)
5     simulation diverged or left the design domain (traces up to then are kept)
6     a results file is missing, unreadable, damaged or of an unknown layout
7     batch: at least one spec failed (the summary names it); montecarlo/sweep: at least one
      sample could not run (outcome 'error'; physical failures are outcomes, not errors)
8     cannot write results: no space left, read-only file system, permission denied,
      --out not a folder (earlier results are unchanged, no temporary file is left)
9     the results folder is busy: another dea-ic held its lock longer than --lock-timeout
130   interrupted by SIGINT (Ctrl-C); 143 by SIGTERM, 129 by SIGHUP (128 + the signal number)
====  ==========================================================================

SIGINT, SIGTERM and SIGHUP stop every command the same way: the temporary file being written is
removed, files already renamed into place are complete, batch and study workers are stopped, and
one line says so.  design, simulate, report and batch hold an exclusive lock on each results
folder they write (``<results>/.lock``, see :func:`dea_ic_cli.workspace.experiment_lock`);
montecarlo holds the experiment's while it reads (or writes) design.h5, and a study its own
folder's while it runs.

A new command is a function of ``out`` (an :class:`~dea_ic_cli.output.Output`) and its own
parameters; it fills ``out.data`` for ``--json``, prints with ``out.line`` / ``out.warn`` /
``out.note``, shows long work with ``out.progress()`` and raises a
:class:`~dea_ic_cli.errors.DeaIcError` to fail::

    @command()
    def export(out: Output, target: str = typer.Argument(...)):
        \"\"\"One line of help.

        Example: dea-ic export results/fig8a
        \"\"\"
        path = export_step(target)
        out.data["file"] = out.path(path)
        out.line(f"wrote {out.path(path)}")
"""

from __future__ import annotations

import functools
import inspect
import logging
import sys
import traceback
from enum import StrEnum
from pathlib import Path

import typer
from typer.core import TyperGroup

from . import __version__
from .errors import BatchFailed, DeaIcError, Interrupted, NumericalError, ResultFileError, SpecError, StudyFailed, UsageError
from .output import Output, error_message, error_object, relative_text
from .workspace import DEFAULT_OUT, LOCK_TIMEOUT_S, Experiment, resolve_target, set_current

log = logging.getLogger("dea_ic_cli")

EXIT_BATCH_FAILED = BatchFailed.exit_code
EXIT_USAGE = 2

_state: dict = {"verbose": False, "quiet": False, "lock_timeout_s": LOCK_TIMEOUT_S}


def _lock(out: Output, exp: Experiment, command: str):
    """The results folder's lock for ``command``; a note when it has to wait."""
    from .workspace import experiment_lock

    return experiment_lock(exp.results_dir, command, _state["lock_timeout_s"], on_wait=out.note)


# ---------------------------------------------------------------------------------------------
# Usage errors: one plain line, like the tool's own errors
# ---------------------------------------------------------------------------------------------
class PlainGroup(TyperGroup):
    """The command group with plain usage errors: ``error: dea-ic design: No such option: --bogus
    (see 'dea-ic design --help')`` and exit 2, on a terminal or not, whatever TERM and NO_COLOR
    say (typer would draw a box); with ``--json`` also the error object on stdout."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        argv = list(sys.argv[1:] if args is None else args)
        try:
            rv = super().main(args=argv, prog_name=prog_name, complete_var=complete_var, standalone_mode=False,
                              **extra)
            code = rv if isinstance(rv, int) else 0
        except typer.Abort:
            print("error: aborted", file=sys.stderr, flush=True)
            code = 1
        except Exception as exc:
            if not _is_usage_error(exc):
                raise
            code = _show_usage_error(exc, argv, prog_name)
        if standalone_mode:
            sys.exit(code)
        return code

    def get_command(self, ctx, cmd_name):
        cmd = super().get_command(ctx, cmd_name)
        for p in getattr(cmd, "params", ()):
            # recent typer prints an argument's Python type after its name ('SPEC <path>'); the
            # metavar and the help say it already
            if getattr(p, "param_type_name", "") == "argument" and hasattr(p, "display_type_rich"):
                p.display_type_rich = lambda ctx: None
        return cmd


def _is_usage_error(exc: BaseException) -> bool:
    """A click usage error (typer vendors click in recent versions: matched by its interface)."""
    return hasattr(exc, "format_message") and isinstance(getattr(exc, "exit_code", None), int)


def _show_usage_error(exc, argv: list[str], prog_name: str | None) -> int:
    if type(exc).__name__ == "NoArgsIsHelpError":  # 'dea-ic' alone: the help, as a usage error
        print(exc.format_message(), flush=True)
        return EXIT_USAGE
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else (prog_name or "dea-ic")
    message = relative_text(f"{where}: {exc.format_message()} (see '{where} --help')")
    print(f"error: {message}", file=sys.stderr, flush=True)
    if "--json" in argv:
        import json

        print(json.dumps({"error": {"code": exc.exit_code, "kind": "usage", "message": message}}, indent=1), flush=True)
    return int(exc.exit_code)


app = typer.Typer(
    name="dea-ic",
    cls=PlainGroup,
    help="Design, verify and emulate robust interaction controllers for dielectric elastomer actuators.\n\n"
         "Typical flow: dea-ic statics SPEC (pick forces and a domain); dea-ic design SPEC; dea-ic simulate; "
         "dea-ic report",
    no_args_is_help=True,
    add_completion=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


class _StderrHandler(logging.StreamHandler):
    """A handler writing to whatever ``sys.stderr`` is when a record arrives: while a progress bar
    is shown it is the bar's proxy, so that log lines print above the bar instead of through it."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ assigns it; the property always answers sys.stderr
        pass


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s",
                        handlers=[_StderrHandler()], force=True)


@app.callback(invoke_without_command=True)
def _main(ctx: typer.Context,
          verbose: bool = typer.Option(False, "--verbose", "-v", help="Show details, progress logs and tracebacks."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="Show only warnings and errors."),
          version: bool = typer.Option(False, "--version", "-V", help="Print the version and exit."),
          lock_timeout: float = typer.Option(
              LOCK_TIMEOUT_S, "--lock-timeout", min=0.0, metavar="SECONDS",
              help="How long to wait for another dea-ic writing the same results folder (then exit 9).")):
    _state["verbose"], _state["quiet"], _state["lock_timeout_s"] = verbose, quiet, lock_timeout
    _setup_logging(verbose)
    if version:
        print(f"dea-ic {__version__}")
        raise typer.Exit(0)
    if ctx.invoked_subcommand is None:
        print(ctx.get_help())
        raise typer.Exit(0)


# ---------------------------------------------------------------------------------------------
# The output layer every command uses
# ---------------------------------------------------------------------------------------------
_COMMON = (
    inspect.Parameter("as_json", inspect.Parameter.KEYWORD_ONLY, annotation=bool, default=typer.Option(
        False, "--json", help="Print one JSON object on stdout: the result, with an \"error\" member on failure.")),
    inspect.Parameter("quiet", inspect.Parameter.KEYWORD_ONLY, annotation=bool, default=typer.Option(
        False, "--quiet", "-q", help="Show only warnings and errors.")),
    inspect.Parameter("verbose", inspect.Parameter.KEYWORD_ONLY, annotation=bool, default=typer.Option(
        False, "--verbose", "-v", help="Show details and tracebacks.")),
)


def execute(out: Output, body) -> None:
    """Run ``body()``; turn what it raises into one line, the JSON error object and the exit code."""
    err: BaseException | None = None
    code = 0
    try:
        body()
    except Interrupted as exc:
        err, code = exc, exc.exit_code
    except DeaIcError as exc:
        err, code = exc, exc.exit_code
    except Exception as exc:  # the edge: every failure becomes one line and an exit code
        err, code = exc, 1
    if err is None:
        out.finish()
        return
    if out.verbose and not isinstance(err, Interrupted):
        traceback.print_exception(err, file=sys.stderr)
    if isinstance(err, DeaIcError | Interrupted):
        out.error_line(error_message(err))
    else:
        print(f"internal error: {type(err).__name__}: {relative_text(str(err))} (rerun with --verbose for details)",
              file=sys.stderr, flush=True)
    out.finish(error_object(err, code))
    raise typer.Exit(code)


def command(name: str | None = None):
    """Register ``fn(out, **params)`` as the subcommand ``name`` (default: the function's name).

    The command gets ``--json``, ``-q/--quiet`` and ``-v/--verbose`` besides its own parameters,
    and an :class:`~dea_ic_cli.output.Output` built from them as its first argument; whatever it
    raises is reported by :func:`execute`.
    """
    def register(fn):
        cmd = name or fn.__name__
        sig = inspect.signature(fn, eval_str=True)
        own = [p for p in sig.parameters.values() if p.name != "out"]

        @functools.wraps(fn)
        def wrapper(**kw):
            out = Output(cmd, as_json=kw.pop("as_json"), quiet=kw.pop("quiet") or _state["quiet"],
                         verbose=kw.pop("verbose") or _state["verbose"])
            if out.verbose:
                _setup_logging(True)
            execute(out, lambda: fn(out, **kw))

        del wrapper.__wrapped__  # typer reads the signature below, not fn's
        params = own + list(_COMMON)
        wrapper.__signature__ = sig.replace(parameters=params)
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        app.command(cmd)(wrapper)
        return fn
    return register


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------
SPEC_ARG = typer.Argument(..., help="Spec file (YAML).", show_default=False, metavar="SPEC")
OUT_OPT = typer.Option(DEFAULT_OUT, "--out", help="Results root.", metavar="DIR")
TARGETS_ARG = typer.Argument(None, help="Spec files, results folders or experiment names under --out; default: "
                                        "the current experiment.", show_default=False, metavar="TARGET")


@command()
def validate(out: Output, spec: Path = SPEC_ARG):
    """Check a spec without running anything.

    Example: dea-ic validate specs/fig8a.yaml
    """
    from .pipeline import check_model, force_input_warnings
    from .resources import check_run_memory
    from .spec import load_spec

    loaded = load_spec(spec)
    check_model(loaded)
    check_run_memory(loaded)
    for w in force_input_warnings(loaded, spec.parent):
        out.warn(w)
    s = loaded.spec
    out.data.update(spec=out.path(spec), name=s.name, valid=True, profile=s.profile.kind, plant=s.plant.kind,
                    sha256=loaded.sha256)
    out.line(f"{out.path(spec)}: valid spec '{s.name}' (profile {s.profile.kind}, plant {s.plant.kind}, "
             f"sha256 {loaded.sha256[:12]})")


@command()
def statics(out: Output, spec: Path = SPEC_ARG):
    """Print the statics a spec needs: force windows, unstable band, reachable displacements.

    What the actuator can hold for the spec's profile (between its 0 V and usable-voltage static
    curves), the open-loop-unstable band, the displacements the force range can reach and the
    zero-force equilibria; with an uncertainty box, the force window every sampled plant of the box
    can hold and the plant that binds each end. No grid, no solver: run it before choosing forces
    and a design domain.

    Example: dea-ic statics specs/fig8a.yaml
    """
    from .pipeline import statics_step
    from .views import statics_data, statics_lines

    loaded, st, box = statics_step(spec)
    out.data.update(statics_data(loaded, st, box))
    out.lines(statics_lines(loaded, st, box))


@command()
def design(out: Output, spec: Path = SPEC_ARG, results: Path = OUT_OPT):
    """Synthesise and verify the interaction-control gain K for a spec, and make it current.

    Writes OUT/<spec-name>/design.h5.

    Example: dea-ic design specs/fig8a.yaml
    """
    from .pipeline import design_step, raise_for_design_status
    from .spec import load_spec
    from .views import design_data, design_lines
    from .workspace import experiment_for_spec

    with _lock(out, experiment_for_spec(load_spec(spec), results), "design"), out.progress() as bar:
        bar.task(f"designing {out.path(spec)}")
        loaded, d, exp = design_step(spec, results)
        set_current(exp, results)
    for w in d.warnings:
        out.warn(w)
    out.data.update(design_data(d, exp))
    out.lines(design_lines(d, exp))
    raise_for_design_status(d.status, d.advice)


@command()
def verify(out: Output, design_file: Path = typer.Argument(..., help="A design.h5 written by 'dea-ic design'.",
                                                           show_default=False, metavar="DESIGN_H5")):
    """Re-check a stored design certificate without a solver.

    Example: dea-ic verify results/fig8a/design.h5
    """
    from .design.integrity import stored_certificate_checks
    from .design.synthesis import reverify
    from .io.hdf5 import read_design
    from .pipeline import raise_for_design_status
    from .spec import parse_spec
    from .views import checks_data, uncertainty_data, verification_lines

    df = read_design(design_file)
    d = df.design
    out.data.update(design_file=out.path(design_file), status=str(d.status))
    cert = d.certificate()
    if cert is None:  # infeasible or unsolved: exit 3 or 4 with the advice, never "verified"
        raise_for_design_status(d.status, d.advice, what=f"{design_file}: holds no verified design, its status is")
        raise NumericalError(f"{design_file}: holds no certificate (status {d.status})")
    try:
        loaded = parse_spec(df.spec.text)
    except SpecError as exc:
        raise ResultFileError(f"{design_file}: /spec/text is not a valid spec ({exc})") from None
    stored = stored_certificate_checks(d) if d.designed else ()
    ver = reverify(loaded, cert)
    failed = [c for c in stored if not c.passed] + ver.failures()
    out.data.update(passed=bool(ver.passed and not failed), stored_checks=checks_data(stored),
                    checks=checks_data(ver.checks), timings_s=ver.timings_s,
                    uncertainty=None if ver.uncertain_samples is None else uncertainty_data(ver))
    if stored:
        out.line("the stored values (as simulate checks them before running K):")
        out.lines(f"  {c.describe()}" for c in stored)
        out.line("the certificate, rebuilt from the stored spec:")
    out.lines(verification_lines(ver))
    out.line(f"verify {ver.timings_s.get('total', float('nan')):.2f} s")
    if failed or not ver.passed:
        raise NumericalError(f"{design_file}: the stored certificate does not verify (failed: "
                             f"{', '.join(c.name for c in failed)})")
    raise_for_design_status(d.status, d.advice, what=f"{design_file}: holds no verified design, its status is")
    out.line(f"{out.path(design_file)}: certificate verified ({len(ver.checks)} checks passed)")


def _targets(targets: list[str] | None, all_: bool, results: Path) -> list[tuple[Experiment, bool]]:
    """(experiment, whether it is the current one by default) for the TARGETS or --all."""
    from .workspace import all_experiments

    if all_:
        if targets:
            raise UsageError("give either targets or --all, not both")
        exps = all_experiments(results)
        if not exps:
            raise UsageError(f"--all: no experiments with a design.h5 under {results}/")
        return [(e, False) for e in exps]
    if not targets:
        return [(resolve_target(None, results), True)]
    return [(resolve_target(t, results), False) for t in targets]


class Mode(StrEnum):
    ideal = "ideal"
    rig = "rig"


class Truth(StrEnum):
    nominal = "nominal"
    worst_case = "worst-case"


TRUTH_HELP = ("The plant the emulation integrates: the spec's (nominal), or the verification's worst-case plant "
              "of the uncertainty box (worst-case: calibration, observer and K stay nominal; the runs go to "
              "traces.worst-case.h5).")


@command()
def simulate(out: Output, targets: list[str] | None = TARGETS_ARG,
             all_: bool = typer.Option(False, "--all", help="Every experiment under --out."),
             mode: Mode | None = typer.Option(None, "--mode", help="Run one mode only (default: the spec's modes).",
                                              show_default=False),
             results: Path = OUT_OPT,
             force: bool = typer.Option(False, "--force", help="Use a design even if the spec changed since."),
             truth: Truth = typer.Option(Truth.nominal, "--truth", help=TRUTH_HELP)):
    """Emulate the experiment (ideal and rig modes) against the stored design; writes traces.h5.

    Example: dea-ic design specs/fig8a.yaml && dea-ic simulate

    Example: dea-ic simulate fig9c-robust --mode rig --truth worst-case
    """
    from .pipeline import raise_if_aborted, simulate_step
    from .views import run_data, run_lines

    out.data["experiments"] = done = []
    for exp, is_current in _targets(targets, all_, results):
        out.line(f"experiment: {exp.name}" + (" (current)" if is_current else ""))
        with _lock(out, exp, "simulate"), out.progress() as bar:
            def progress(m, duration_s, exp=exp, bar=bar):
                task = bar.task(f"{exp.name} {m}", total=duration_s, unit="s")
                return task.update
            res = simulate_step(exp, results, [mode.value] if mode else None, force, progress=progress,
                                truth=truth.value)
        for n in res.notes:
            out.note(n)
        for w in res.warnings:
            out.warn(w)
        done.append(run_data(res))
        out.lines(run_lines(res, verbose=out.verbose))
        raise_if_aborted(res)


class FigFormat(StrEnum):
    png = "png"
    pdf = "pdf"
    svg = "svg"


class FigSize(StrEnum):
    screen = "screen"
    single = "single"
    double = "double"


@command()
def report(out: Output, targets: list[str] | None = TARGETS_ARG,
           all_: bool = typer.Option(False, "--all", help="Every experiment under --out."),
           results: Path = OUT_OPT,
           fmt: FigFormat = typer.Option(FigFormat.png, "--format", help="File format of the figures."),
           size: FigSize = typer.Option(FigSize.screen, "--size",
                                        help="screen, or a paper column: single (3.5 in) or double (7.16 in)."),
           compose: Path | None = typer.Option(None, "--compose", metavar="FILE", show_default=False,
                                               help="Instead: one figure of the runs of every target, like the "
                                                    "paper's Fig. 8 (a)-(d), written to FILE."),
           force: bool = typer.Option(False, "--force", help="Report even if the results are stale."),
           redraw: bool = typer.Option(False, "--redraw", help="Draw every figure again, also those up to date."),
           truth: Truth = typer.Option(Truth.nominal, "--truth",
                                       help="worst-case: the run figures of traces.worst-case.h5 (written by "
                                            "'simulate --truth worst-case') into figures/worst-case/.")):
    """Write the figures from design.h5 and traces.h5; never recomputes.

    A set of figures (design, runs) already drawn from the same results, in the same format and
    size by the same code, is kept as it is (listed 'up to date'); --redraw draws it again.

    Example: dea-ic report results/fig8a --format pdf --size double

    Example: dea-ic report fig8a fig8b fig8c fig8d --compose fig8.pdf
    """
    from .pipeline import compose_step, report_step

    exps = _targets(targets, all_, results)
    if compose is not None:
        if truth != Truth.nominal:
            raise UsageError("--truth: --compose draws the nominal runs only; allowed with --compose: nominal")
        with out.progress() as bar:
            bar.task(f"composing {len(exps)} experiments")
            path, notes = compose_step([e for e, _ in exps], compose, fmt.value, size.value, force)
        for n in notes:
            out.note(n)
        out.data.update(figure=out.path(path), experiments=[e.name for e, _ in exps])
        out.line(f"wrote {out.path(path)} ({', '.join(e.name for e, _ in exps)})")
        return
    out.data["experiments"] = done = []
    for exp, is_current in exps:
        out.line(f"experiment: {exp.name}" + (" (current)" if is_current else ""))
        with _lock(out, exp, "report"), out.progress() as bar:
            task = bar.task(f"{exp.name} figures", total=2, unit="sets")
            res = report_step(exp, force, fmt=fmt.value, size=size.value, on_set=task.advance, truth=truth.value,
                              redraw=redraw)
        for n in res.notes:
            out.note(n)
        traces = exp.traces_path_for(truth.value)
        done.append({"name": exp.name, "figures": [out.path(p) for p in res.paths], "truth": truth.value,
                     "up_to_date": [out.path(p) for p in res.kept], "traces_file": out.path(traces)})
        out.lines(f"  {out.path(p)}" + (" (up to date)" if p in res.kept else "") for p in res.paths)
        out.line(f"  {out.path(traces)} (the traces and the design they used, written by simulate)")


@command()
def export(out: Output, target: str | None = typer.Argument(None, help="Spec file, results folder or experiment name; "
                                                                        "default: the current experiment.",
                                                           show_default=False, metavar="TARGET"),
           fmt: str = typer.Option(..., "--format", help="What to write.", show_default=False,
                                   metavar="json|mat|c|python-control"),
           dest: Path | None = typer.Option(None, "--out", metavar="EXPORT_DIR", show_default=False,
                                            help="Folder for the files [default: <results folder>/export]."),
           results: Path = typer.Option(DEFAULT_OUT, "--results", metavar="DIR",
                                        help="Results root the experiment is found in."),
           force: bool = typer.Option(False, "--force", help="Export even if the spec changed since the design.")):
    """Export the stored controller for a real-time target or another tool; never re-designs.

    Example: dea-ic export --format c --out target/
    """
    from .export.step import FORMATS, export_step

    if fmt not in FORMATS:
        raise UsageError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    exp = resolve_target(target, results)
    out.line(f"experiment: {exp.name}" + (" (current)" if target is None else ""))
    res = export_step(exp, fmt, dest if dest is not None else exp.results_dir / "export", force)
    for n in res.notes:
        out.note(n)
    out.data.update(name=exp.name, format=fmt, files=[out.path(p) for p in res.paths])
    out.lines(f"  {out.path(p)}" for p in res.paths)


@command()
def batch(out: Output, specs: Path = typer.Argument(Path("specs"), help="Folder of spec files (*.yaml).",
                                                    metavar="SPECS_DIR"),
          results: Path = OUT_OPT,
          jobs: int | None = typer.Option(None, "--jobs", "-j", show_default=False, metavar="N",
                                          help="Parallel processes [default: the number of cores]."),
          force: bool = typer.Option(False, "--force", help="Rerun even up-to-date results.")):
    """Design, simulate and report every spec in a folder.

    Writes OUT/summary.md, summary.csv and index.html (the summary as a page with the figures).

    Example: dea-ic batch specs --jobs 2
    """
    import os

    from .batch import check_unique_names, run_batch, write_summaries
    from .views import batch_row_line

    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs: {jobs}; allowed: 1 or more")
    if not specs.is_dir():
        raise UsageError(f"{specs}: not a folder of spec files")
    paths = sorted(list(specs.glob("*.yaml")) + list(specs.glob("*.yml")))
    if not paths:
        raise UsageError(f"{specs}: holds no *.yaml spec")
    check_unique_names(paths)
    with out.progress() as bar:
        task = bar.task(f"batch of {len(paths)} specs", total=len(paths), unit="specs")

        def show(r):
            out.line(batch_row_line(r))
            task.advance()
        rows = run_batch(paths, results, jobs or os.cpu_count() or 1, force, on_row=show,
                         lock_timeout_s=_state["lock_timeout_s"])
    written = write_summaries(rows, results)
    out.data.update(rows=[r.as_dict() for r in rows], summary={k: out.path(p) for k, p in written.items()},
                    failed=[r.spec for r in rows if r.failed])
    out.line((results / "summary.md").read_text(encoding="utf-8").rstrip("\n"))
    out.line("summary: " + ", ".join(out.path(p) for p in written.values()))
    failed = [r.spec for r in rows if r.failed]
    if failed:
        raise BatchFailed(f"{len(failed)} of {len(rows)} specs failed: {', '.join(failed)}")


# ---------------------------------------------------------------------------------------------
# Studies on Dask: montecarlo, sweep
# ---------------------------------------------------------------------------------------------
CERTIFICATE_HELP = "Per-sample loop certificate on the dense grid, the design grid, or off."


def _run_study(out: Output, plan, scheduler: str | None, workers: int | None) -> None:
    """Run a planned study with the output layer's progress bar; report its summary.

    ``--json``: the document holds the summary's members (``study``, ``modes``; as summary.json,
    with NaN and infinity as null), the study folder, the samples run and reused and the files.
    """
    from .studies.run import run_study

    study = plan.study
    out.line(f"{plan.kind}: {study['samples']} samples x {len(study['modes'])} mode(s) ({', '.join(study['modes'])}), "
             f"{study['duration_s']:g} s each  ->  {out.path(plan.folder.root)}")
    with out.progress() as bar:
        task = None

        def update(done, total, frag):
            nonlocal task
            if task is None:  # the first call (before the run) gives the count still to run
                task = bar.task(f"{plan.kind} of {study['spec_name']}", total=total, unit="samples")
            task.update(done)
        res = run_study(plan, scheduler, workers, update, _state["lock_timeout_s"], on_wait=out.note)
    summary = dict(res.summary)
    summary["study"] = {k: out.path(v) if k in ("spec", "design") else v for k, v in summary["study"].items()}
    out.data.update(summary, folder=out.path(plan.folder.root), ran=res.ran, reused=res.reused, errors=res.errors,
                    files=[out.path(p) for p in res.paths])
    out.line(f"ran {res.ran} samples ({res.reused} already stored)")
    for mode, m in res.summary["modes"].items():
        lo, hi = m["failure_rate_95ci"]
        outcomes = ", ".join(f"{o} {c}" for o, c in m["outcomes"].items() if c)
        out.line(f"  {mode}: {m['runs']} runs ({outcomes}); failure rate {m['failure_rate']:.1%} "
                 f"(95 % CI {lo:.1%}-{hi:.1%})")
        if m.get("most_correlated_with_failure"):
            p = m["most_correlated_with_failure"]
            out.line(f"        most correlated with failure: {p} "
                     f"(point-biserial {m['failure_correlation'][p]['point_biserial']:+.2f})")
        if "certificate_vs_emulation" in m:
            a = m["certificate_vs_emulation"]
            out.line(f"        certificate passes: {a['certificate_passes_run_completes']} completed, "
                     f"{a['certificate_passes_run_fails']} failed; certificate fails: "
                     f"{a['certificate_fails_run_completes']} completed, {a['certificate_fails_run_fails']} failed")
            o = m.get("completed_outside_domain")
            if o is not None:
                out.line(f"        completed but left the design domain after the warm-up: {o['certificate_passes']} "
                         f"where the certificate passes, {o['certificate_fails']} where it fails")
            r = m.get("certificate_vs_resting")
            if r is not None:
                out.line(f"        completed and resting within {m['static_error_max_mm'] * 1e3:.3g} um of y*: certificate "
                         f"passes {r['certificate_passes_run_rests']} yes, {r['certificate_passes_run_does_not']} no; "
                         f"fails {r['certificate_fails_run_rests']} yes, {r['certificate_fails_run_does_not']} no "
                         f"(agreement {m['certificate_resting_agreement_share']:.1%}, against "
                         f"{m['certificate_agreement_share']:.1%} on 'completed')")
    out.lines(f"  {out.path(p)}" for p in res.paths)
    if res.errors:
        raise StudyFailed(f"{res.errors} run(s) could not run (outcome 'error'; reasons in "
                          f"{out.path(plan.folder.root / 'table.csv')})")


SCHEDULER_OPT = typer.Option(None, "--scheduler", metavar="ADDR", show_default=False,
                             help="Address of a running Dask scheduler (tcp://host:8786) [default: a local cluster].")
WORKERS_OPT = typer.Option(None, "--workers", metavar="N", show_default=False,
                           help="Local cluster: worker processes [default: the core count].")
DURATION_OPT = typer.Option(None, "--duration", metavar="SECONDS", show_default=False,
                            help="Seconds per run [default: the spec's].")
TRACES_OPT = typer.Option(False, "--store-traces", help="Keep every run's traces (traces/*.h5).")


@command()
def montecarlo(out: Output, target: str | None = typer.Argument(None, help="Spec file or results folder; default: "
                                                                            "the current experiment.",
                                                               show_default=False, metavar="TARGET"),
               n: int = typer.Option(200, "--n", metavar="N", help="Draws of the truth."),
               vary: list[str] = typer.Option([], "--vary", metavar="KEY=DIST", show_default=False,
                                              help="'p%', '[lo,hi]' or 'N(mu,sigma)' (repeat for several keys)."),
               seeds: int = typer.Option(1, "--seeds", metavar="K", help="Noise realisations per draw; 0: the spec's "
                                                                         "simulation.seed for every draw."),
               seed: int = typer.Option(0, "--seed", metavar="S", help="Seed of the study's draws and noise seeds."),
               modes: str | None = typer.Option(None, "--modes", metavar="MODES", show_default=False,
                                                help="rig, ideal or rig,ideal [default: rig]."),
               duration: float | None = DURATION_OPT,
               scheduler: str | None = SCHEDULER_OPT,
               workers: int | None = WORKERS_OPT,
               results: Path = OUT_OPT,
               study: str = typer.Option("montecarlo", "--study", metavar="NAME",
                                         help="Study folder inside the experiment's results."),
               store_traces: bool = TRACES_OPT,
               certificate: str = typer.Option("dense", "--certificate", metavar="dense|design|off",
                                               help=CERTIFICATE_HELP)):
    """Robustness of the stored design: emulate it on truth plants drawn from distributions.

    Keeps the nominal design, calibration and observer; draws the truth (plant parameters, noise,
    rig hardware) and a noise seed per sample, runs the modes and checks the loop certificate for
    that truth.  Resumes: samples already stored are not run again.

    Example: dea-ic montecarlo specs/fig8a.yaml --n 200 --vary plant.reference.C10_MPa=10% --duration 2
    """
    from .studies.run import MonteCarloRequest, plan_montecarlo

    req = MonteCarloRequest(target, tuple(vary), n, seeds, seed, modes, duration, study, store_traces, certificate)
    plan = plan_montecarlo(req, results, _state["lock_timeout_s"], on_wait=out.note, on_note=out.note)
    _run_study(out, plan, scheduler, workers)


@command()
def sweep(out: Output, spec: Path = SPEC_ARG,
          grid: list[str] = typer.Option([], "--grid", metavar="KEY=V1,V2,...", show_default=False,
                                         help="Values of a spec key, or KEY=lo:hi:n (repeat for more axes)."),
          modes: str | None = typer.Option(None, "--modes", metavar="MODES", show_default=False,
                                           help="Modes per point [default: the spec's]."),
          duration: float | None = DURATION_OPT,
          scheduler: str | None = SCHEDULER_OPT,
          workers: int | None = WORKERS_OPT,
          results: Path = OUT_OPT,
          study: str = typer.Option("sweep", "--study", metavar="NAME", help="Study folder inside the experiment's "
                                                                            "results."),
          store_traces: bool = TRACES_OPT):
    """Design -> verify -> simulate the spec at every combination of the grid values.

    A design that fails (infeasible, unsolved, verification failed) is the point's outcome.
    Resumes: points already stored are not run again.

    Example: dea-ic sweep specs/fig8a.yaml --grid shaping.omega_k_rad_per_s=5,10,15 --duration 2
    """
    from .studies.run import plan_sweep

    plan = plan_sweep(spec, results, grid, modes, duration, study, store_traces)
    _run_study(out, plan, scheduler, workers)


HANDLED_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")

_received: list[int] = []


def _on_signal(signum, frame):
    """The first signal unwinds the command (removing temporary files); later ones are ignored so
    that the cleanup completes (SIGKILL still ends the process at once)."""
    if _received:
        return
    _received.append(signum)
    raise Interrupted(signum)


def install_signal_handlers() -> None:
    """Handle SIGINT, SIGTERM and SIGHUP like Ctrl-C: raise :class:`Interrupted` in the main thread.

    A signal that arrives while a compiled kernel or a solver runs is acted on when that call
    returns to Python.
    """
    import signal

    for name in HANDLED_SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), _on_signal)


def main() -> None:
    install_signal_handlers()
    try:
        app(prog_name="dea-ic")  # also when run as 'python -m dea_ic_cli.cli'
    except Interrupted as exc:  # a signal outside a command's body (while parsing arguments, ...)
        print(f"error: {error_message(exc)}", file=sys.stderr, flush=True)
        sys.exit(exc.exit_code)


if __name__ == "__main__":
    main()
