"""dea-ic command line: validate, design, verify, simulate, report, export, batch, montecarlo, sweep.

Each command is load -> call -> write -> summarise; library errors become exit codes here:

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
removed, files already renamed into place are complete, batch workers are stopped, and one line
says so.  design, simulate, report and batch hold an exclusive lock on each results folder they
write (``<results>/.lock``, see :func:`dea_ic_cli.workspace.experiment_lock`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import traceback
from pathlib import Path

import typer

from . import __version__
from .errors import DeaIcError, Interrupted, NumericalError, ResultFileError, SpecError, UsageError
from .workspace import DEFAULT_OUT, LOCK_TIMEOUT_S, Experiment, resolve_target, set_current

log = logging.getLogger("dea_ic_cli")

EXIT_BATCH_FAILED = 7

app = typer.Typer(
    name="dea-ic",
    help="Design, verify and emulate robust interaction controllers for dielectric elastomer actuators.\n\n"
         "Typical flow: dea-ic design specs/fig8a.yaml; dea-ic simulate; dea-ic report",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

_state: dict = {"verbose": False, "lock_timeout_s": LOCK_TIMEOUT_S}


def _lock(exp: Experiment, command: str):
    """The results folder's lock for ``command``; says so on stderr when it has to wait."""
    from .workspace import experiment_lock

    return experiment_lock(exp.results_dir, command, _state["lock_timeout_s"],
                           on_wait=lambda msg: typer.echo(f"note: {msg}", err=True))


def _setup_logging(verbose: bool) -> None:
    _state["verbose"] = verbose
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr)


def _fail(exc: BaseException) -> None:
    """One line on stderr and the documented exit code; the traceback only with --verbose."""
    if _state["verbose"]:
        traceback.print_exception(exc, file=sys.stderr)
    if isinstance(exc, DeaIcError):
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exc.exit_code)
    typer.echo(f"internal error: {type(exc).__name__}: {exc} (rerun with --verbose for details)", err=True)
    raise typer.Exit(1)


def _interrupted_line(exc: Interrupted) -> str:
    return (f"error: interrupted by {exc.signal_name}: stopped; files already written are complete and no "
            f"partly written file is left")


def _run(fn):
    try:
        return fn()
    except typer.Exit:
        raise
    except Interrupted as exc:
        typer.echo(_interrupted_line(exc), err=True)
        raise typer.Exit(exc.exit_code) from None
    except Exception as exc:  # the edge: every failure becomes one line and an exit code
        _fail(exc)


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


@app.callback(invoke_without_command=True)
def _main(ctx: typer.Context,
          verbose: bool = typer.Option(False, "--verbose", "-v", help="Log progress and show tracebacks."),
          version: bool = typer.Option(False, "--version", help="Print the version and exit."),
          lock_timeout: float = typer.Option(
              LOCK_TIMEOUT_S, "--lock-timeout", min=0.0, metavar="SECONDS",
              help="How long to wait for another dea-ic writing the same results folder (then exit 9).")):
    _setup_logging(verbose)
    _state["lock_timeout_s"] = lock_timeout
    if version:
        typer.echo(f"dea-ic {__version__}")
        raise typer.Exit(0)
    if ctx.invoked_subcommand is None:
        typer.echo(ctx.get_help())
        raise typer.Exit(0)


# ---------------------------------------------------------------------------------------------
@app.command()
def validate(spec: Path = typer.Argument(..., help="Spec file (YAML).")):
    """Check a spec without running anything.

    Example: dea-ic validate specs/fig8a.yaml
    """
    def go():
        from .pipeline import check_model, force_input_warnings
        from .resources import check_run_memory
        from .spec import load_spec
        loaded = load_spec(spec)
        check_model(loaded)
        check_run_memory(loaded)
        for w in force_input_warnings(loaded, spec.parent):
            typer.echo(f"warning: {w}", err=True)
        typer.echo(f"{spec}: valid spec '{loaded.spec.name}' (profile {loaded.spec.profile.kind}, "
                   f"plant {loaded.spec.plant.kind}, sha256 {loaded.sha256[:12]})")
    _run(go)


def _design_summary(d, exp: Experiment) -> dict:
    v = d.verification
    return {
        "spec": exp.name, "status": str(d.status), "K": None if d.K is None else [float(k) for k in d.K],
        "K_candidate": None if d.K_candidate is None else [float(k) for k in d.K_candidate],
        "state_names": list(d.state_names), "state_units": list(d.state_units),
        "gamma": d.gamma, "norm_KW": d.norm_KW, "lambda": d.lam,
        "worst_lmi_margin": None if v is None else v.worst_lmi_margin,
        "hinf_max": None if v is None else float(v.hinf_dense.max()),
        "spectral_abscissa_max": None if v is None else float(v.spectral_abscissa_dense.max()),
        "checks": [] if v is None else [dataclasses.asdict(c) for c in v.checks],
        "uncertainty": None if v is None or v.uncertain_samples is None else _uncertainty_summary(v),
        "worst_plant": d.worst_plant_label or None,
        "warnings": list(d.warnings), "advice": d.advice, "timings_s": d.timings_s,
        "solver_attempts": [dict(solver=a.solver, settings=a.settings, status=a.status, seconds=a.solve_s)
                            for a in d.attempts],
        "design_file": str(exp.design_path if d.designed else exp.failed_design_path),
    }


def _uncertainty_summary(v) -> dict:
    """Worst case per uncertain metric: value, where (y and sample), and the driving parameters."""
    import numpy as np

    from .design.verify import UNCERTAIN_METRICS

    out = {"note": "verified on samples of the parameter box, not proven for the box",
           "parameters": list(v.uncertain_parameter_names), "samples": v.uncertain_samples.tolist(),
           "sample_kinds": list(v.uncertain_sample_kinds), "worst_sample": v.worst_sample, "metrics": {}}
    for i, name in enumerate(UNCERTAIN_METRICS):
        col = v.uncertain_worst_by_sample[:, i]
        j = int(np.argmax(col))
        out["metrics"][name] = dict(worst=float(col[j]), sample=j, y_mm=float(v.uncertain_worst_y_by_sample[j, i]),
                                    rank_correlation=dict(zip(v.uncertain_parameter_names,
                                                              (float(c) for c in v.uncertain_drivers[i]))))
    out["calibration_bias_mm_max"] = float(np.max(v.uncertain_calibration_bias_mm))
    return out


def _uncertainty_lines(v) -> list[str]:
    """Human-readable worst cases of the uncertainty checks."""
    import numpy as np

    from .design.verify import UNCERTAIN_METRICS

    names = v.uncertain_parameter_names
    lines = [f"uncertainty: {v.uncertain_samples.shape[0]} plant samples of {', '.join(names)} "
             f"(verified on these samples, not proven for the box)"]
    for i, name in enumerate(UNCERTAIN_METRICS):
        col = v.uncertain_worst_by_sample[:, i]
        j = int(np.argmax(col))
        pars = ", ".join(f"{n} = {x:.4g}" for n, x in zip(names, v.uncertain_samples[j]))
        drivers = sorted(zip(names, v.uncertain_drivers[i]), key=lambda t: -abs(t[1]) if np.isfinite(t[1]) else 0)
        drv = ", ".join(f"{n} ({c:+.2f})" for n, c in drivers if np.isfinite(c))
        lines.append(f"  worst {name}: {col[j]:.4g} at y = {v.uncertain_worst_y_by_sample[j, i]:.3f} mm, sample {j} "
                     f"({pars}); rank correlation: {drv or 'n/a'}")
    lines.append(f"  calibration bias (nominal Ce(y) on a sampled plant): up to "
                 f"{np.max(v.uncertain_calibration_bias_mm) * 1e3:.0f} um")
    return lines


@app.command()
def design(spec: Path = typer.Argument(..., help="Spec file (YAML)."),
           out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root; writes OUT/<spec-name>/design.h5."),
           as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary.")):
    """Synthesise and verify the interaction-control gain K for a spec, and make it current.

    Example: dea-ic design specs/fig8a.yaml
    """
    def go():
        from .pipeline import design_step, raise_for_design_status
        from .spec import load_spec
        from .workspace import experiment_for_spec

        with _lock(experiment_for_spec(load_spec(spec), out), "design"):
            loaded, d, exp = design_step(spec, out)
            set_current(exp, out)
        summary = _design_summary(d, exp)
        if as_json:
            typer.echo(json.dumps(summary, indent=1))
        else:
            _print_design(d, exp)
        raise_for_design_status(d.status, d.advice)
    _run(go)


def _print_design(d, exp: Experiment) -> None:
    echo = typer.echo
    echo(f"experiment: {exp.name} (now current)  ->  {exp.design_path if d.designed else exp.failed_design_path}")
    for w in d.warnings:
        echo(f"warning: {w}", err=True)
    gain = d.K if d.K is not None else d.K_candidate
    if gain is not None:
        terms = ", ".join(f"{k:.4g} kV^2/({u})" if u != "mm" else f"{k:.4g} kV^2/mm"
                          for k, u in zip(gain, d.state_units))
        label = "K" if d.K is not None else "candidate gain (FAILED verification, not a result)"
        echo(f"{label} = [{terms}]  on x_m = [{', '.join(d.state_names)}]")
        echo(f"gamma = {d.gamma:.4g} (bound), ||K~ W|| = {d.norm_KW:.4g}, lambda = {d.lam:g}")
    if d.verification is not None:
        for c in d.verification.checks:
            echo(f"  {c.describe()}")
        if d.verification.uncertain_samples is not None:
            for line in _uncertainty_lines(d.verification):
                echo(line)
    t = d.timings_s
    echo(f"build {t['build']:.2f} s, solve {t['solve']:.2f} s, verify {t['verify']:.2f} s")
    status = {"designed": "DESIGNED and verified", "infeasible": "INFEASIBLE",
              "numerically_unsolved": "NUMERICALLY UNSOLVED", "verification_failed": "VERIFICATION FAILED"}[d.status]
    echo(f"status: {status}")
    if d.advice:
        echo(f"advice: {d.advice}")
    if not d.designed:
        kept = (f"{exp.design_path} (the previous good design) is unchanged and stays in use"
                if exp.design_path.exists() else f"there is no good design {exp.design_path} to fall back on")
        echo(f"the failed attempt is kept in {exp.failed_design_path}; {kept}")


@app.command()
def verify(design_file: Path = typer.Argument(..., help="A design.h5 written by 'dea-ic design'.")):
    """Re-check a stored design certificate without a solver.

    Example: dea-ic verify results/fig8a/design.h5
    """
    def go():
        from .design.integrity import stored_certificate_checks
        from .design.synthesis import reverify
        from .io.hdf5 import read_design
        from .pipeline import raise_for_design_status
        from .spec import parse_spec

        df = read_design(design_file)
        d = df.design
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
        if stored:
            typer.echo("the stored values (as simulate checks them before running K):")
            for c in stored:
                typer.echo(f"  {c.describe()}")
            typer.echo("the certificate, rebuilt from the stored spec:")
        for c in ver.checks:
            typer.echo(f"  {c.describe()}")
        if ver.uncertain_samples is not None:
            for line in _uncertainty_lines(ver):
                typer.echo(line)
        typer.echo(f"verify {ver.timings_s.get('total', float('nan')):.2f} s")
        failed = [c for c in stored if not c.passed] + ver.failures()
        if failed or not ver.passed:
            raise NumericalError(f"{design_file}: the stored certificate does not verify (failed: "
                                 f"{', '.join(c.name for c in failed)})")
        raise_for_design_status(d.status, d.advice, what=f"{design_file}: holds no verified design, its status is")
        typer.echo(f"{design_file}: certificate verified ({len(ver.checks)} checks passed)")
    _run(go)


def _targets(target: str | None, all_: bool, out: Path) -> list[Experiment]:
    from .workspace import all_experiments
    if all_:
        if target is not None:
            raise UsageError("give either a target or --all, not both")
        exps = all_experiments(out)
        if not exps:
            raise UsageError(f"--all: no experiments with a design.h5 under {out}/")
        return exps
    return [resolve_target(target, out)]


@app.command()
def simulate(target: str | None = typer.Argument(None, help="Spec file or results folder; default: the current experiment."),
             all_: bool = typer.Option(False, "--all", help="Every experiment under --out."),
             mode: str | None = typer.Option(None, "--mode", help="ideal or rig (default: the spec's modes, both)."),
             out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root."),
             force: bool = typer.Option(False, "--force", help="Use a design even if the spec changed since.")):
    """Emulate the experiment (ideal and rig modes) against the stored design; writes traces.h5.

    Example: dea-ic design specs/fig8a.yaml && dea-ic simulate
    """
    def go():
        from .pipeline import raise_if_aborted, simulate_step
        if mode is not None and mode not in ("ideal", "rig"):
            raise UsageError(f"--mode: {mode!r} is not one of ideal, rig")
        for exp in _targets(target, all_, out):
            typer.echo(f"experiment: {exp.name}" + (" (current)" if target is None and not all_ else ""))
            with _lock(exp, "simulate"):
                res = simulate_step(exp, out, [mode] if mode else None, force)
            for n in res.notes:
                typer.echo(f"note: {n}", err=True)
            for w in res.warnings:
                typer.echo(f"warning: {w}", err=True)
            _print_metrics(res)
            typer.echo(f"  -> {exp.traces_path}")
            raise_if_aborted(res)
    _run(go)


def _print_metrics(res) -> None:
    for m, met in res.metrics.items():
        status, msg, wall, t_end = res.statuses[m]
        st = [f"{x:.3f}" for x in met.settling_times_s]
        typer.echo(f"  {m:5s} {status}: {t_end:.2f} s simulated in {wall:.2f} s wall ({t_end / max(wall, 1e-9):.0f}x real time)")
        typer.echo(f"        RMS e_i {met.rms_e_i_mm * 1e3:.1f} um, peak {met.peak_e_i_mm * 1e3:.1f} um, stroke "
                   f"{met.stroke_mm:.3f} mm, sensing RMS {met.sensing_rms_mm * 1e3:.1f} um, saturated "
                   f"{met.saturation_share:.1%}, peak v {met.peak_v_kV:.3f} kV, in domain {met.in_domain}")
        if st:
            typer.echo(f"        settling after steps (s): {', '.join(st)}")


@app.command()
def report(target: str | None = typer.Argument(None, help="Spec file or results folder; default: the current experiment."),
           all_: bool = typer.Option(False, "--all", help="Every experiment under --out."),
           out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root."),
           force: bool = typer.Option(False, "--force", help="Report even if the results are stale.")):
    """Write the figures (PNG) from design.h5 and traces.h5; never recomputes.

    Example: dea-ic report results/fig8a
    """
    def go():
        from .pipeline import report_step
        for exp in _targets(target, all_, out):
            typer.echo(f"experiment: {exp.name}" + (" (current)" if target is None and not all_ else ""))
            with _lock(exp, "report"):
                res = report_step(exp, force)
            for n in res.notes:
                typer.echo(f"note: {n}", err=True)
            for p in res.paths:
                typer.echo(f"  {p}")
            typer.echo(f"  {exp.traces_path} (the traces and the design they used, written by simulate)")
    _run(go)


@app.command()
def export(target: str | None = typer.Argument(None, help="Spec file or results folder; default: the current experiment."),
           fmt: str = typer.Option(..., "--format", help="json, mat, c or python-control."),
           out: Path | None = typer.Option(None, "--out", help="Folder for the files (default: <results folder>/export)."),
           results: Path = typer.Option(DEFAULT_OUT, "--results", help="Results root the experiment is found in."),
           force: bool = typer.Option(False, "--force", help="Export even if the spec changed since the design.")):
    """Export the stored controller for a real-time target or another tool; never re-designs.

    Example: dea-ic export --format c --out target/
    """
    def go():
        from .export.step import FORMATS, export_step
        if fmt not in FORMATS:
            raise UsageError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
        exp = resolve_target(target, results)
        typer.echo(f"experiment: {exp.name}" + (" (current)" if target is None else ""))
        res = export_step(exp, fmt, out if out is not None else exp.results_dir / "export", force)
        for n in res.notes:
            typer.echo(f"note: {n}", err=True)
        for p in res.paths:
            typer.echo(f"  {p}")
    _run(go)


@app.command()
def batch(specs: Path = typer.Argument(Path("specs"), help="Folder of spec files (*.yaml)."),
          out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root."),
          jobs: int = typer.Option(0, "--jobs", "-j", help="Parallel processes (default: the core count)."),
          force: bool = typer.Option(False, "--force", help="Rerun even up-to-date results.")):
    """Design, simulate and report every spec in a folder; writes OUT/summary.md and summary.csv.

    Example: dea-ic batch specs --jobs 2
    """
    def go():
        import os

        from .batch import check_unique_names, run_batch, summary_csv, summary_markdown
        from .workspace import atomic_write_text
        if not specs.is_dir():
            raise UsageError(f"{specs}: not a folder of spec files")
        paths = sorted(list(specs.glob("*.yaml")) + list(specs.glob("*.yml")))
        if not paths:
            raise UsageError(f"{specs}: holds no *.yaml spec")
        check_unique_names(paths)
        n = jobs or os.cpu_count() or 1

        def show(r):
            typer.echo(f"{'FAIL' if r.failed else 'ok  '} {r.spec:12s} {r.steps:24s} {r.wall_s:7.1f} s"
                       + (f"  {r.error}" if r.failed else ""))
        rows = run_batch(paths, out, n, force, on_row=show, lock_timeout_s=_state["lock_timeout_s"])
        md, csv_text = summary_markdown(rows), summary_csv(rows)
        atomic_write_text(out / "summary.md", md)
        atomic_write_text(out / "summary.csv", csv_text)
        typer.echo(md)
        typer.echo(f"summary: {out / 'summary.md'}, {out / 'summary.csv'}")
        failed = [r.spec for r in rows if r.failed]
        if failed:
            typer.echo(f"error: {len(failed)} of {len(rows)} specs failed: {', '.join(failed)}", err=True)
            raise typer.Exit(EXIT_BATCH_FAILED)
    _run(go)


# ---------------------------------------------------------------------------------------------
# Studies on Dask: montecarlo, sweep
# ---------------------------------------------------------------------------------------------
def _study_progress(label: str):
    """A progress callback: a rich bar on a terminal (stderr), nothing when piped."""
    if not sys.stderr.isatty():
        return None, None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    bar = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                   console=Console(stderr=True), transient=True)
    task = bar.add_task(label, total=None)

    def update(done, total, frag):
        if frag is None:
            bar.start()
        bar.update(task, completed=done, total=total)
    return update, bar


def _run_study(plan, scheduler, workers, as_json: bool, label: str) -> None:
    from .studies.run import run_study

    update, bar = _study_progress(label)
    if not as_json:
        typer.echo(f"{plan.kind}: {plan.study['samples']} samples x {len(plan.study['modes'])} mode(s) "
                   f"({', '.join(plan.study['modes'])}), {plan.study['duration_s']:g} s each  ->  {plan.folder.root}")
    try:
        res = run_study(plan, scheduler, workers, update, _state["lock_timeout_s"],
                        on_wait=lambda msg: typer.echo(f"note: {msg}", err=True))
    finally:
        if bar is not None:
            bar.stop()
    if as_json:  # the summary.json text: strict JSON, NaN and inf spelled "nan", "inf"
        from .studies.store import dumps

        typer.echo(dumps(res.summary).rstrip("\n"))
    else:
        typer.echo(f"ran {res.ran} samples ({res.reused} already stored)")
        for mode, m in res.summary["modes"].items():
            lo, hi = m["failure_rate_95ci"]
            outcomes = ", ".join(f"{o} {c}" for o, c in m["outcomes"].items() if c)
            typer.echo(f"  {mode}: {m['runs']} runs ({outcomes}); failure rate {m['failure_rate']:.1%} "
                       f"(95 % CI {lo:.1%}-{hi:.1%})")
            if m.get("most_correlated_with_failure"):
                p = m["most_correlated_with_failure"]
                typer.echo(f"        most correlated with failure: {p} "
                           f"(point-biserial {m['failure_correlation'][p]['point_biserial']:+.2f})")
            if "certificate_vs_emulation" in m:
                a = m["certificate_vs_emulation"]
                typer.echo(f"        certificate passes: {a['certificate_passes_run_completes']} completed, "
                           f"{a['certificate_passes_run_fails']} failed; certificate fails: "
                           f"{a['certificate_fails_run_completes']} completed, {a['certificate_fails_run_fails']} failed")
        for p in res.paths:
            typer.echo(f"  {p}")
    if res.errors:
        typer.echo(f"error: {res.errors} run(s) could not run (outcome 'error'; reasons in "
                   f"{plan.folder.root / 'table.csv'})", err=True)
        raise typer.Exit(EXIT_BATCH_FAILED)


@app.command()
def montecarlo(target: str | None = typer.Argument(None, help="Spec file or results folder; default: the current experiment."),
               n: int = typer.Option(200, "--n", help="Draws of the truth."),
               vary: list[str] = typer.Option([], "--vary", help="KEY=DIST: 'p%', '[lo,hi]' or 'N(mu,sigma)' "
                                                                 "(repeat for several keys)."),
               seeds: int = typer.Option(1, "--seeds", help="Noise realisations per draw; 0: the spec's simulation.seed "
                                                           "for every draw."),
               seed: int = typer.Option(0, "--seed", help="Seed of the study's draws and noise seeds."),
               modes: str | None = typer.Option(None, "--modes", help="rig (default), ideal or rig,ideal."),
               duration: float | None = typer.Option(None, "--duration", help="Seconds per run (default: the spec's)."),
               scheduler: str | None = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler "
                                                                              "(tcp://host:8786); default: a local cluster."),
               workers: int | None = typer.Option(None, "--workers", help="Local cluster: worker processes (default: "
                                                                          "the core count)."),
               out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root."),
               study: str = typer.Option("montecarlo", "--study", help="Study folder inside the experiment's results."),
               store_traces: bool = typer.Option(False, "--store-traces", help="Keep every run's traces (traces/*.h5)."),
               certificate: str = typer.Option("dense", "--certificate", help="Per-sample loop certificate on the "
                                                                              "dense grid, the design grid, or off."),
               as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON.")):
    """Robustness of the stored design: emulate it on truth plants drawn from distributions.

    Keeps the nominal design, calibration and observer; draws the truth (plant parameters, noise,
    rig hardware) and a noise seed per sample, runs the modes and checks the loop certificate for
    that truth.  Resumes: samples already stored are not run again.

    Example: dea-ic montecarlo specs/fig8a.yaml --n 200 --vary plant.reference.C10_MPa=10% --duration 2
    """
    def go():
        from .studies.run import plan_montecarlo
        plan = plan_montecarlo(target, out, vary, n, seeds, seed, modes, duration, study, store_traces, certificate,
                               _state["lock_timeout_s"], on_wait=lambda msg: typer.echo(f"note: {msg}", err=True))
        _run_study(plan, scheduler, workers, as_json, "montecarlo")
    _run(go)


@app.command()
def sweep(spec: Path = typer.Argument(..., help="Spec file (YAML)."),
          grid: list[str] = typer.Option([], "--grid", help="KEY=V1,V2,... or KEY=lo:hi:n (repeat for more axes)."),
          modes: str | None = typer.Option(None, "--modes", help="Modes per point (default: the spec's)."),
          duration: float | None = typer.Option(None, "--duration", help="Seconds per run (default: the spec's)."),
          scheduler: str | None = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler."),
          workers: int | None = typer.Option(None, "--workers", help="Local cluster: worker processes."),
          out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root."),
          study: str = typer.Option("sweep", "--study", help="Study folder inside the experiment's results."),
          store_traces: bool = typer.Option(False, "--store-traces", help="Keep every run's traces (traces/*.h5)."),
          as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON.")):
    """Design -> verify -> simulate the spec at every combination of the grid values.

    A design that fails (infeasible, unsolved, verification failed) is the point's outcome.
    Resumes: points already stored are not run again.

    Example: dea-ic sweep specs/fig8a.yaml --grid shaping.omega_k_rad_per_s=5,10,15 --duration 2
    """
    def go():
        from .studies.run import plan_sweep
        plan = plan_sweep(spec, out, grid, modes, duration, study, store_traces)
        _run_study(plan, scheduler, workers, as_json, "sweep")
    _run(go)


def main() -> None:
    install_signal_handlers()
    try:
        app()
    except Interrupted as exc:  # a signal outside a command's body (while parsing arguments, ...)
        typer.echo(_interrupted_line(exc), err=True)
        sys.exit(exc.exit_code)


if __name__ == "__main__":
    main()
