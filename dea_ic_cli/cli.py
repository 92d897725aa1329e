"""dea-ic command line: validate, design, verify, simulate, report, batch.

Each command is load -> call -> write -> summarise; library errors become exit codes here:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     success (designed and verified / run completed / report written)
1     internal error (a bug: please report it with --verbose output)
2     bad spec or usage, stale results (without --force), no current experiment
3     design infeasible
4     numerical failure: no solver answer, or the answer failed verification
5     simulation diverged or left the design domain (traces up to then are kept)
6     a results file is missing, unreadable or of an unknown layout
7     batch: at least one spec failed (the summary names it)
====  ==========================================================================
"""

from __future__ import annotations

import json
import logging
import sys
import traceback
from pathlib import Path
from typing import Optional

import typer

from . import __version__
from .errors import DeaIcError, InfeasibleError, NumericalError, ResultFileError, SpecError, StaleResultError, UsageError
from .workspace import DEFAULT_OUT, Experiment, experiment_for_spec, resolve_target, set_current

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

_state = {"verbose": False}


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


def _run(fn):
    try:
        return fn()
    except typer.Exit:
        raise
    except Exception as exc:  # the edge: every failure becomes one line and an exit code
        _fail(exc)


@app.callback()
def _main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Log progress and show tracebacks."),
          version: bool = typer.Option(False, "--version", help="Print the version and exit.")):
    _setup_logging(verbose)
    if version:
        typer.echo(f"dea-ic {__version__}")
        raise typer.Exit(0)


# ---------------------------------------------------------------------------------------------
@app.command()
def validate(spec: Path = typer.Argument(..., help="Spec file (YAML).")):
    """Check a spec without running anything.

    Example: dea-ic validate specs/fig8a.yaml
    """
    def go():
        from .spec import load_spec
        loaded = load_spec(spec)
        typer.echo(f"{spec}: valid spec '{loaded.spec.name}' (profile {loaded.spec.profile.kind}, "
                   f"plant {loaded.spec.plant.kind}, sha256 {loaded.sha256[:12]})")
    _run(go)


def _design_summary(d, exp: Experiment) -> dict:
    v = d.verification
    return {
        "spec": exp.name, "status": d.status, "K": None if d.K is None else [float(k) for k in d.K],
        "state_names": list(d.state_names), "state_units": list(d.state_units),
        "gamma": d.gamma, "norm_KW": d.norm_KW, "lambda": d.lam,
        "worst_lmi_margin": None if v is None else v.worst_lmi_margin,
        "hinf_max": None if v is None else float(v.hinf_dense.max()),
        "spectral_abscissa_max": None if v is None else float(v.spectral_abscissa_dense.max()),
        "checks": [] if v is None else [dict(name=c.name, value=c.value, relation=c.relation, limit=c.limit,
                                             passed=c.passed, where_y_mm=c.where_y_mm) for c in v.checks],
        "warnings": list(d.warnings), "advice": d.advice, "timings_s": d.timings_s,
        "solver_attempts": [dict(solver=a.solver, settings=a.settings, status=a.status, seconds=a.solve_s)
                            for a in d.attempts],
        "design_file": str(exp.design_path),
    }


def run_design(spec: Path, out: Path):
    """Design one spec and write its design.h5; returns (loaded, design, experiment)."""
    from .design.synthesis import design_from_spec, model_from_spec
    from .io.hdf5 import write_design
    from .provenance import code_version
    from .spec import load_spec

    loaded = load_spec(spec)
    exp = experiment_for_spec(loaded, out)
    design = design_from_spec(loaded)
    plant, _, _ = model_from_spec(loaded)
    write_design(exp.design_path, loaded, design, plant, code_version())
    return loaded, design, exp


def design_exit(design) -> None:
    if design.status == "infeasible":
        raise InfeasibleError(f"design infeasible: {design.advice}")
    if design.status != "designed":
        raise NumericalError(f"design {design.status.replace('_', ' ')}: {design.advice}")


@app.command()
def design(spec: Path = typer.Argument(..., help="Spec file (YAML)."),
           out: Path = typer.Option(DEFAULT_OUT, "--out", help="Results root; writes OUT/<spec-name>/design.h5."),
           as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary.")):
    """Synthesise and verify the interaction-control gain K for a spec, and make it current.

    Example: dea-ic design specs/fig8a.yaml
    """
    def go():
        loaded, d, exp = run_design(spec, out)
        set_current(exp, out)
        summary = _design_summary(d, exp)
        if as_json:
            typer.echo(json.dumps(summary, indent=1))
        else:
            _print_design(d, exp)
        design_exit(d)
    _run(go)


def _print_design(d, exp: Experiment) -> None:
    echo = typer.echo
    echo(f"experiment: {exp.name} (now current)  ->  {exp.design_path}")
    for w in d.warnings:
        echo(f"warning: {w}", err=True)
    if d.K is not None:
        terms = ", ".join(f"{k:.4g} kV^2/({u})" if u != "mm" else f"{k:.4g} kV^2/mm"
                          for k, u in zip(d.K, d.state_units))
        echo(f"K = [{terms}]  on x_m = [{', '.join(d.state_names)}]")
        echo(f"gamma = {d.gamma:.4g} (bound), ||K~ W|| = {d.norm_KW:.4g}, lambda = {d.lam:g}")
    if d.verification is not None:
        for c in d.verification.checks:
            echo(f"  {c.describe()}")
    t = d.timings_s
    echo(f"build {t['build']:.2f} s, solve {t['solve']:.2f} s, verify {t['verify']:.2f} s")
    status = {"designed": "DESIGNED and verified", "infeasible": "INFEASIBLE",
              "numerically_unsolved": "NUMERICALLY UNSOLVED", "verification_failed": "VERIFICATION FAILED"}[d.status]
    echo(f"status: {status}")
    if d.advice:
        echo(f"advice: {d.advice}")


@app.command()
def verify(design_file: Path = typer.Argument(..., help="A design.h5 written by 'dea-ic design'.")):
    """Re-check a stored design certificate without a solver.

    Example: dea-ic verify results/fig8a/design.h5
    """
    def go():
        from .design.synthesis import reverify
        from .io.hdf5 import read_design
        from .spec import parse_spec

        sd = read_design(design_file)
        if sd.K is None or sd.P1 is None:
            raise NumericalError(f"{design_file}: holds no certificate (status {sd.status})")
        loaded = parse_spec(sd.spec_text)
        ver = reverify(loaded, sd)
        for c in ver.checks:
            typer.echo(f"  {c.describe()}")
        if not ver.passed:
            raise NumericalError(f"{design_file}: the stored certificate does not verify")
        typer.echo(f"{design_file}: certificate verified ({len(ver.checks)} checks passed)")
    _run(go)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
