"""The design -> simulate -> report chain on files, shared by the CLI and the batch runner.

This is an edge module: it touches spec files and result files and calls the pure core.  Whether
a stored result still belongs to its inputs is decided by :mod:`dea_ic_cli.identity`; each step
records what it was made from in the results folder's manifest.  The steps do not lock: their
callers (the CLI commands, the batch runner) hold the results folder's lock
(:func:`dea_ic_cli.workspace.experiment_lock`) around them.

A design that does not produce a verified K is written to ``design.failed.h5``; ``design.h5``
keeps the previous good design (if any), which ``simulate`` and ``report`` go on using, saying so.
"""

from __future__ import annotations

import dataclasses
import logging
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import InfeasibleError, NumericalError, ResultFileError, SimulationAborted, SpecError, StaleResultError, UsageError
from .identity import (
    SpecIdentity,
    check_design_for_spec,
    check_traces_for_design,
    figure_set_key,
    record_step,
    recorded_outputs,
    report_key,
    simulation_key,
    spec_identity,
    step_is_current,
)
from .resources import check_run_memory
from .spec import LoadedSpec, load_spec, parse_spec
from .workspace import Experiment, experiment_for_spec

if TYPE_CHECKING:
    from collections.abc import Callable

    from .design.synthesis import Design
    from .io.hdf5 import DesignFile
    from .model.plant import Plant
    from .model.statics import Statics
    from .model.uncertainty import BoxStatics
    from .sim.trace import Metrics

    RunProgress = Callable[[str, float], Callable[[float], None]]
    """Called with (mode, duration_s) before each run; returns a function called with the
    simulated time reached (s) after each block of stored samples."""

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
@contextmanager
def naming_spec(loaded: LoadedSpec):
    """Let a SpecError raised by the core (a plant or profile the design domain cannot take, a
    calibration curve the self-sensing cannot invert) name the spec file, like the parser's."""
    try:
        yield
    except SpecError as exc:
        where = str(loaded.path or loaded.name)
        if str(exc).startswith(f"{where}: "):
            raise
        raise SpecError(f"{where}: {exc}") from None


def check_model(loaded: LoadedSpec) -> None:
    """What the design would refuse before solving, for ``validate``: the plant and the profile
    on the verification grid of the design domain (model.build); for an auto domain, the start
    of its search (the desired displacements must lie where the plant and the profile are usable)."""
    from .design.synthesis import auto_start_domain, grids, model_from_spec
    from .model.build import check_plant_on_domain, check_profile_on_domain

    with naming_spec(loaded):
        plant, profile, _ = model_from_spec(loaded)
        # an auto domain: the start of its search (the search never leaves where these checks hold)
        start = auto_start_domain(loaded) if loaded.spec.design.domain == "auto" else None
        _, y_dense = grids(loaded.spec, start)
        check_plant_on_domain(plant, y_dense)
        check_profile_on_domain(profile, y_dense)


def statics_step(spec_path: Path) -> tuple[LoadedSpec, Statics, BoxStatics | None]:
    """The static analysis of a spec (what ``dea-ic statics`` prints): no grid, no solver.

    The same :func:`~dea_ic_cli.model.build.statics_from_spec` that the design keeps in
    ``Design.statics``; with an ``uncertainty:`` box also the force windows every plant of the
    verification's sample can hold (:func:`~dea_ic_cli.model.build.box_statics_from_spec`, None
    without a box).
    """
    from .model.build import box_statics_from_spec, plant_from_spec, profile_from_spec, statics_from_spec

    loaded = load_spec(spec_path)
    with naming_spec(loaded):
        plant, profile = plant_from_spec(loaded.spec.plant), profile_from_spec(loaded.spec.profile)
        statics = statics_from_spec(loaded.spec, plant, profile, loaded.path.parent if loaded.path else None)
        box = box_statics_from_spec(loaded.spec, plant, profile)
    return loaded, statics, box


def design_step(spec_path: Path, out: Path) -> tuple[LoadedSpec, Design, Experiment]:
    """Design one spec; returns (loaded, design, experiment).

    A verified design is written to design.h5 (and an earlier design.failed.h5 is removed); any
    other outcome (infeasible, numerically unsolved, verification failed) to design.failed.h5,
    leaving design.h5, the previous good design, untouched.  The model is built once, inside the
    synthesis, which also does the static analysis the report draws (``Design.statics``).
    """
    from .design.synthesis import design_from_spec
    from .io.hdf5 import write_design

    loaded = load_spec(spec_path)
    inputs = spec_identity(loaded)
    exp = experiment_for_spec(loaded, out)
    with naming_spec(loaded):
        design = design_from_spec(loaded)
    target = exp.design_path if design.designed else exp.failed_design_path
    write_design(target, loaded, inputs, design)
    record_step(exp.results_dir, "design", inputs.design_key, [target])
    if design.designed:
        try:
            exp.failed_design_path.unlink(missing_ok=True)  # the failure it recorded is superseded
        except OSError as exc:
            log.warning("cannot remove %s: %s", exp.failed_design_path, exc.strerror or exc)
    return loaded, design, exp


def failed_attempt(exp: Experiment, inputs: SpecIdentity) -> str | None:
    """A note when the last design attempt of ``exp`` failed and design.h5 is an older good
    design; None when there is no failed attempt.  Says whether the failure was for the spec as
    it is now (``inputs``)."""
    from .io.hdf5 import read_design

    p = exp.failed_design_path
    if not p.exists():
        return None
    try:
        failed = read_design(p)
    except ResultFileError:
        return f"{p} (the last design attempt) is unreadable; design.h5 is the last good design"
    same = (failed.inputs.values_sha256, failed.inputs.force_csv_sha256) == (inputs.values_sha256,
                                                                           inputs.force_csv_sha256)
    whose = "for the spec as it is now" if same else "for another version of the spec"
    return (f"the last design attempt {whose} failed ({failed.design.status}, kept in {p.name}); "
            f"{exp.design_path.name} holds the previous good design")


def _check_design_inputs(exp: Experiment, inputs: SpecIdentity, recorded: SpecIdentity, label: str,
                         force: bool) -> tuple[list[str], list[str]]:
    """check_design_for_spec, with a failed later design attempt named in the error; returns
    (how the spec differs from the design's, [the failed-attempt note])."""
    note = failed_attempt(exp, inputs)
    try:
        chain = check_design_for_spec(inputs, recorded, label, force)
    except StaleResultError as exc:
        raise StaleResultError(f"{exc} ({note})" if note else str(exc)) from None
    return chain, [note] if note else []


def raise_for_design_status(status: str, advice: str, what: str = "design") -> None:
    """Map a non-designed status to its error (exit 3 infeasible, 4 numerical/verification)."""
    from .design.synthesis import DesignStatus

    if status == DesignStatus.DESIGNED:
        return
    tail = f": {advice}" if advice else ""
    if status == DesignStatus.INFEASIBLE:
        raise InfeasibleError(f"{what} infeasible{tail}")
    raise NumericalError(f"{what} {status.replace('_', ' ')}{tail}")


def spec_for(exp: Experiment, stored: DesignFile | None) -> tuple[LoadedSpec, bool]:
    """The spec of an experiment: its file if it still exists, else the text stored in design.h5.

    Returns (loaded spec, whether it came from the file).
    """
    path = exp.spec_path
    if path is None and stored is not None and stored.spec.source_path:
        path = Path(stored.spec.source_path)
    if path is not None and path.exists():
        return load_spec(path), True
    if stored is None:
        raise UsageError(f"{exp.results_dir}: no design.h5 and no spec file to design from")
    return parse_spec(stored.spec.text, path), False


# ---------------------------------------------------------------------------------------------
@dataclass
class SimulateOutcome:
    exp: Experiment
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    metrics: dict[str, Metrics] = field(default_factory=dict)
    statuses: dict[str, tuple[str, str, float, float]] = field(default_factory=dict)
    truth: str = "nominal"
    truth_parameters: dict[str, float] = field(default_factory=dict)
    traces_path: Path | None = None
    storage: tuple[str, str] = ("float64", "gzip")
    """(simulation.storage_dtype, simulation.storage_compression) of the traces.h5 written."""


class _ReportingSink:
    """A TraceSink that passes everything on and reports the simulated time reached."""

    def __init__(self, sink, report):
        self._sink, self._report = sink, report

    def begin(self, mode: str, names: tuple[str, ...]) -> None:
        self._sink.begin(mode, names)

    def append(self, time_s, columns) -> None:
        self._sink.append(time_s, columns)
        if len(time_s):
            self._report(float(time_s[-1]))

    def end(self, status: str, message: str) -> None:
        self._sink.end(status, message)


def worst_case_truth(design: Design, spec, plant, where: str) -> tuple[Plant, dict[str, float], str]:
    """The verification's worst-case plant of ``spec.uncertainty`` for ``design``: (plant, its
    parameter values, a description).  UsageError (exit 2) when the spec has no uncertainty box or
    the stored verification has no worst-case sample of it."""
    import numpy as np

    from .model.uncertainty import box_from_spec, plant_at

    box = box_from_spec(spec)
    if box is None:
        raise UsageError(f"--truth: 'worst-case' needs an uncertainty box, and {where} has no uncertainty: "
                         f"section; allowed: nominal, or a spec with uncertainty.parameters")
    v = design.verification
    if v is None or v.worst_sample is None or v.uncertain_samples is None:
        raise UsageError("--truth: 'worst-case': the stored design's verification holds no worst-case plant of the "
                         "box; rerun 'dea-ic design'")
    names = tuple(v.uncertain_parameter_names or ())
    if names != box.names:
        raise UsageError(f"--truth: 'worst-case': the stored verification's parameters {', '.join(names)} are not "
                         f"the spec's box ({', '.join(box.names)}); rerun 'dea-ic design'")
    values = np.asarray(v.uncertain_samples[v.worst_sample], dtype=float)
    pars = {n: float(x) for n, x in zip(names, values)}
    what = (f"worst-case plant of the box, sample {v.worst_sample} ("
            + ", ".join(f"{n} = {x:.4g}" for n, x in pars.items()) + ")")
    return plant_at(plant, box, values), pars, what


def simulate_step(exp: Experiment, out: Path, modes: list[str] | None = None, force: bool = False,
                  progress: RunProgress | None = None, truth: str = "nominal") -> SimulateOutcome:
    """Run the emulated experiment(s) of ``exp`` against its design; writes traces.h5.

    Designs first when no design.h5 exists.  Runs that diverged or left the design domain are
    stored like the others; :func:`raise_if_aborted` turns them into an error.  ``progress``
    (optional) hears how far each run got.  ``truth`` 'worst-case' runs the emulation on the
    verification's worst-case plant of the uncertainty box (:func:`worst_case_truth`) while the
    calibration, the observer and K stay those of the nominal plant, and writes
    traces.worst-case.h5 (the nominal traces.h5 is left as it is).
    """
    from .design.synthesis import model_from_spec
    from .io.hdf5 import TracesWriter, read_design
    from .sim.runner import run, trace_of
    from .sim.setup import build_setup

    outcome = SimulateOutcome(exp)
    if not exp.design_path.exists():
        if exp.spec_path is None:
            raise UsageError(f"{exp.results_dir}: no design.h5 and no spec to design from")
        outcome.notes.append(f"no design for {exp.name} yet: designing first")
        _, d, _ = design_step(exp.spec_path, out)
        raise_for_design_status(d.status, d.advice)
    df = read_design(exp.design_path)
    loaded, from_file = spec_for(exp, df)
    if not from_file:
        outcome.notes.append("spec file not found: using the spec text stored in design.h5")
    inputs = spec_identity(loaded)
    chain, failed_note = _check_design_inputs(exp, inputs, df.inputs, str(loaded.path or loaded.name), force)
    outcome.notes += chain + failed_note
    design = df.design
    raise_for_design_status(design.status, design.advice, what=f"{exp.name}: stored design is")
    require_certificate(exp.design_path, design)
    spec = loaded.spec
    run_modes = list(modes or spec.simulation.modes)
    check_run_memory(loaded, run_modes)
    plant, profile, shaping = model_from_spec(loaded)
    truth_plant, pars = plant, {}
    if truth != "nominal":
        truth_plant, pars, what = worst_case_truth(design, spec, plant, str(loaded.path or loaded.name))
        outcome.notes.append(f"truth: the {what}; K and the controller's model of the plant (the self-sensing "
                             f"calibration, the observer) stay nominal")
    outcome.truth, outcome.truth_parameters = truth, pars
    traces_path = outcome.traces_path = exp.traces_path_for(truth)
    outcome.storage = (spec.simulation.storage_dtype, spec.simulation.storage_compression)
    base_dir = loaded.path.parent if loaded.path else None
    with naming_spec(loaded):
        outcome.warnings += force_input_warnings(loaded, base_dir)
        outcome.warnings += reference_region_warnings(loaded, truth_plant, profile, base_dir, design.y_domain_mm,
                                                      run_modes)
    with TracesWriter(traces_path, loaded, inputs, design, df.design_sha256, spec.simulation.storage_dtype,
                      stale_chain="; ".join(chain), storage_compression=spec.simulation.storage_compression) as writer:
        for mode in run_modes:
            with naming_spec(loaded):
                setup = build_setup(truth_plant, profile, shaping, design.K, spec.v_max_kV, spec.force,
                                    spec.simulation, spec.sensing, spec.rig, mode, design.y_domain_mm,
                                    base_dir=base_dir, model=plant)
                sink = writer.sink if progress is None else _ReportingSink(writer.sink, progress(
                    mode, spec.simulation.duration_s))
                res = run(setup, sink)  # streamed to the file chunk by chunk; metrics at the full rate
            writer.finish_run(trace_of(setup, res, truth=truth, truth_parameters=pars), res.metrics)
            outcome.metrics[mode] = res.metrics
            outcome.warnings += [f"{mode}: {w}" for w in run_warnings(res.metrics.saturation_share,
                                                                      res.metrics.settling_times_s)]
            outcome.statuses[mode] = (res.status, res.message, res.total_wall_s, res.t_end_s)  # storage included
    step = "simulate" if truth == "nominal" else f"simulate.{truth}"
    record_step(exp.results_dir, step, simulation_key(inputs, df.design_sha256, run_modes,
                                                      spec.simulation.storage_compression), [traces_path])
    return outcome


def require_certificate(path: Path, design: Design) -> None:
    """NumericalError (exit 4) unless the cheap checks of the stored certificate pass
    (:func:`dea_ic_cli.design.integrity.stored_certificate_checks`): run before a stored K is run."""
    from .design.integrity import stored_certificate_checks

    failed = [c for c in stored_certificate_checks(design) if not c.passed]
    if failed:
        more = "".join(f"; {c.name} FAILED" for c in failed[1:])
        raise NumericalError(f"{path}: the stored certificate does not verify ({failed[0].describe()}{more}): the K "
                             f"it holds is not run; rerun 'dea-ic design'")


REGION_SAMPLE_S = 1e-3
"""Time step at which the reference force is sampled for the achievable-region check (plus the
times of every step or CSV row, so that no level is missed)."""

REGION_MAX_SAMPLES = 4_000_000
"""At most this many samples for that check (a 3600 s run at REGION_SAMPLE_S)."""

SATURATION_WARN_SHARE = 0.05
"""A run whose u sat at a voltage limit for more than this share of its control samples (after
warm-up) gets a warning: the clamp at a force step lasts a few ms, well under 1 % of a run; 5 %
means the limit, not the design, shaped the response."""


def _force_samples(loaded: LoadedSpec, base_dir):
    """(t, f): the reference force as the run applies it, on REGION_SAMPLE_S and at every
    breakpoint of a steps, ramp or CSV force."""
    import numpy as np

    from .sim.forces import force_reference
    from .spec import read_force_csv

    s = loaded.spec
    dur = s.simulation.duration_s
    dt = REGION_SAMPLE_S
    if s.force.kind == "am_square":
        dt = min(dt, s.force.carrier_period_s / 4)
    dt = max(dt, dur / REGION_MAX_SAMPLES)
    t = np.arange(0.0, dur, dt)
    if s.force.kind in ("steps", "ramp"):
        t = np.concatenate([t, [float(p[0]) for p in s.force.points]])
    elif s.force.kind == "csv":
        t = np.concatenate([t, read_force_csv(s.force.path, base_dir)[0]])
    t = np.unique(t[(t >= 0.0) & (t <= dur)])
    return t, force_reference(s.force, t, base_dir)


def _span(lo: float, hi: float) -> str:
    return f"{lo:.4g}" if f"{lo:.4g}" == f"{hi:.4g}" else f"{lo:.4g}-{hi:.4g}"


def _applied_offending(region, t, f) -> list[tuple[float, float, float]]:
    """(lowest, highest applied force, first time) for each offending interval of ``region`` that
    the applied force ``f`` actually visits; each sample is judged at its nearest checked force."""
    import numpy as np

    grid = region.f_N
    step = (grid[-1] - grid[0]) / (grid.size - 1) if grid.size > 1 else 0.0
    idx = np.clip(np.rint((f - grid[0]) / step), 0, grid.size - 1).astype(int) if step > 0 else np.zeros(f.size, int)
    bad = ~region.inside[idx]
    out = []
    for a, b in region.offending_ranges():
        hit = bad & (grid[idx] >= a) & (grid[idx] <= b)
        if hit.any():
            out.append((float(f[hit].min()), float(f[hit].max()), float(t[hit][0])))
    return out


def reference_region_warnings(loaded: LoadedSpec, plant, profile, base_dir, y_domain_mm, modes=None) -> list[str]:
    """Warn where the reference force (as the run will apply it, every force kind) asks for a
    displacement outside the achievable region between the 0 V and v_max static curves (paper
    Fig. 3), and, for rig runs, outside the usable region [V_p, v_max - V_p] that the self-sensing
    probe of amplitude V_p leaves to the actuation voltage."""
    from .model.statics import profile_region_check

    s = loaded.spec
    t, f = _force_samples(loaded, base_dir)
    f_range = (float(f.min()), float(f.max()))
    scan = (min(0.05, y_domain_mm[0]), max(6.0, y_domain_mm[1]))
    region = profile_region_check(plant, profile, f_range, s.v_max_kV, scan)
    out = [f"the reference force {_span(lo, hi)} N (first at t = {when:.3g} s) asks for a desired displacement "
           f"outside the achievable region of the actuator (between its 0 V and {s.v_max_kV:g} kV static curves)"
           for lo, hi, when in _applied_offending(region, t, f)]
    if "rig" in (modes or s.simulation.modes):
        from .model.build import probe_headroom_kV

        V_p = probe_headroom_kV(s)
        usable = profile_region_check(plant, profile, f_range, s.v_max_kV - V_p, scan, v_min_kV=V_p)
        strip = dataclasses.replace(usable, inside=usable.inside | ~region.inside)  # only what the probe costs
        out += [f"rig: the reference force {_span(lo, hi)} N (first at t = {when:.3g} s) needs an actuation "
                f"voltage outside {V_p:g}-{s.v_max_kV - V_p:g} kV, the range the {s.sensing.probe_amplitude_V:g} V "
                f"self-sensing probe leaves below v_max = {s.v_max_kV:g} kV: u will saturate there"
                for lo, hi, when in _applied_offending(strip, t, f)]
    return out


def force_input_warnings(loaded: LoadedSpec, base_dir) -> list[str]:
    """A CSV force that does not cover the run is held at its first / last value: say so."""
    s = loaded.spec
    if s.force.kind != "csv":
        return []
    from .spec import read_force_csv

    t, f = read_force_csv(s.force.path, base_dir)
    out = []
    if t[0] > 0.0:
        out.append(f"force.path: {s.force.path!r} starts at t = {t[0]:g} s: its first force {f[0]:.4g} N is held "
                   f"from t = 0")
    if t[-1] < s.simulation.duration_s:
        out.append(f"force.path: {s.force.path!r} ends at t = {t[-1]:g} s, before simulation.duration_s = "
                   f"{s.simulation.duration_s:g} s: its last force {f[-1]:.4g} N is held from there")
    return out


def run_warnings(saturation_share: float, settling_times_s, short: bool = False) -> list[str]:
    """What a completed run's metrics say the user should know: steps that never settled, and
    a run that spent more than SATURATION_WARN_SHARE of its time at a voltage limit."""
    import math

    st = [float(x) for x in settling_times_s]
    never = sum(1 for x in st if not math.isfinite(x))
    out = []
    if never:
        out.append(f"{never}/{len(st)} steps never settled" if short else
                   f"{never} of {len(st)} force steps never settled (|e_i| did not stay inside the settling band "
                   f"before the next step)")
    if saturation_share > SATURATION_WARN_SHARE:
        out.append(f"saturated {saturation_share:.0%}" if short else
                   f"u sat at a voltage limit during {saturation_share:.0%} of the run after warm-up: there the "
                   f"actuator could not follow the desired profile")
    return out


def raise_if_aborted(outcome: SimulateOutcome) -> None:
    """SimulationAborted (exit 5) if any run diverged or left the domain; its traces are on disk."""
    from .sim.trace import RunStatus

    aborted = {m: (s, msg) for m, (s, msg, _, _) in outcome.statuses.items() if s != RunStatus.COMPLETED}
    if aborted:
        detail = "; ".join(f"{m}: {s} ({msg})" for m, (s, msg) in aborted.items())
        raise SimulationAborted(f"{outcome.exp.name}: run stopped early, traces kept in "
                                f"{outcome.traces_path or outcome.exp.traces_path}: {detail}")


# ---------------------------------------------------------------------------------------------
@dataclass
class ReportOutcome:
    exp: Experiment
    paths: list[Path]
    notes: list[str] = field(default_factory=list)
    kept: list[Path] = field(default_factory=list)
    """The figures of ``paths`` that were up to date and not drawn again."""


def _stored_results(exp: Experiment, force: bool, need_traces: bool = True, truth: str = "nominal"):
    """(design file, traces file or None, notes) of an experiment, with the staleness rules of
    :mod:`dea_ic_cli.identity` applied (StaleResultError unless ``force``); the traces of the
    ``truth`` runs (:meth:`~dea_ic_cli.workspace.Experiment.traces_path_for`)."""
    from .io.hdf5 import read_design, read_traces

    if not exp.design_path.exists():
        extra = " (the last design attempt failed: see design.failed.h5)" if exp.failed_design_path.exists() else ""
        raise UsageError(f"{exp.results_dir}: no design.h5{extra}: run 'dea-ic design SPEC' first")
    df = read_design(exp.design_path)
    notes: list[str] = []
    spec_path = exp.spec_path or (Path(df.spec.source_path) if df.spec.source_path else None)
    if spec_path is not None and spec_path.exists():
        chain, failed_note = _check_design_inputs(exp, spec_identity(load_spec(spec_path)), df.inputs, str(spec_path),
                                                  force)
        notes += chain + failed_note
    # every check before the first figure is written: a stale or damaged traces.h5 leaves the figures as they were
    traces_path = exp.traces_path_for(truth)
    if not traces_path.exists():
        if need_traces:
            how = "" if truth == "nominal" else f" --truth {truth}"
            raise UsageError(f"{exp.name}: there is no {traces_path.name}: run 'dea-ic simulate{how}' first")
        return df, None, notes
    tf = read_traces(traces_path)
    notes += check_traces_for_design(exp.name, df, tf, force)
    return df, tf, notes


def _figure_set(exp: Experiment, step: str, key: str, draw: Callable[[], list[Path]], redraw: bool,
                outcome: ReportOutcome) -> None:
    """Draw one set of figures unless the manifest records it drawn from ``key`` with every file
    intact (then its files are listed as kept); record what was drawn."""
    if not redraw and step_is_current(exp.results_dir, step, key) is None:
        kept = recorded_outputs(exp.results_dir, step)
        outcome.paths += kept
        outcome.kept += kept
        return
    paths = [Path(p) for p in draw()]
    record_step(exp.results_dir, step, key, paths)
    outcome.paths += paths


def report_step(exp: Experiment, force: bool = False, fmt: str = "png", size: str = "screen",
                on_set=None, truth: str = "nominal", redraw: bool = False) -> ReportOutcome:
    """Figures from the stored results only (never recomputes): design figures from design.h5,
    run figures from traces.h5 (the deliverable, written by simulate).

    Every check (staleness, damaged files) runs before the first figure is written.  ``fmt``
    (png, pdf, svg) and ``size`` (screen, single, double: :class:`~dea_ic_cli.io.figures.FigureStyle`)
    choose the files; ``on_set()`` is called after each of the two sets of figures.  A set whose
    inputs, style and code version are those it was drawn from, with its files as written, is not
    drawn again (``ReportOutcome.kept``) unless ``redraw``.  ``truth`` 'worst-case' draws the run
    figures of traces.worst-case.h5 into figures/worst-case/ (the design figures are the nominal
    report's).
    """
    from .io.figures import FigureStyle, design_figures, simulation_figures
    from .provenance import figures_version

    style = FigureStyle(size=size, fmt=fmt)
    look = f"{fmt}|{size}"
    if truth != "nominal":  # the runs on another truth: their figures only, in figures/<truth>/
        df, tf, notes = _stored_results(exp, force, truth=truth)
        paths = list(simulation_figures(tf.design, tf.runs, tf.metrics, tf.name, exp.figures_dir_for(truth), style))
        if on_set is not None:
            on_set()
        sim_key = simulation_key(tf.inputs, tf.design_sha256, list(tf.runs), tf.storage_compression)
        record_step(exp.results_dir, f"report.{truth}", report_key(df.design_sha256, sim_key), paths)
        return ReportOutcome(exp, [Path(p) for p in paths], notes)
    df, tf, notes = _stored_results(exp, force, need_traces=False)
    outcome = ReportOutcome(exp, [], notes)
    _figure_set(exp, "report.design", figure_set_key("design", df.design_sha256, look, figures_version()),
                lambda: design_figures(df.design, df.name, exp.figures_dir, style), redraw, outcome)
    if on_set is not None:
        on_set()
    if tf is None:
        raise UsageError(f"{exp.name}: design figures written to {exp.figures_dir}, but there is no traces.h5: "
                         f"run 'dea-ic simulate' first for the traces and the run figures")
    sim_key = simulation_key(tf.inputs, tf.design_sha256, list(tf.runs), tf.storage_compression)
    key = report_key(df.design_sha256, sim_key)
    _figure_set(exp, "report.runs", figure_set_key("runs", key, look, figures_version()),
                lambda: simulation_figures(tf.design, tf.runs, tf.metrics, tf.name, exp.figures_dir, style),
                redraw, outcome)
    if on_set is not None:
        on_set()
    record_step(exp.results_dir, "report", key, outcome.paths)
    return outcome


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _force_text(resolved_json: str) -> str:
    """The force input of a stored spec in a few words ('sine 0.1 Hz', 'AM square wave', ...)."""
    import json

    f = json.loads(resolved_json).get("force", {})
    kind = f.get("kind", "")
    if kind == "sine":
        return f"sine {f.get('frequency_hz', 0):g} Hz"
    return {"am_square": "AM square wave", "steps": "steps", "ramp": "ramp", "csv": "force from CSV"}.get(kind, kind)


def compose_step(exps: list[Experiment], path: Path, fmt: str = "png", size: str = "double",
                 force: bool = False) -> tuple[Path, list[str]]:
    """One figure of the runs of several experiments (rows), like the paper's Fig. 8 (a)-(d).

    The format follows the suffix of ``path`` when it is .png, .pdf or .svg, else ``fmt`` (whose
    suffix is then appended).  Returns (path written, notes).
    """
    from .io.figures import FigureStyle, composite_figure

    path = Path(path)
    if path.suffix.lower() in FIGURE_SUFFIXES:
        fmt = path.suffix.lower().lstrip(".")
    else:
        path = path.with_name(path.name + "." + fmt)
    if not exps:
        raise UsageError("--compose: name the experiments to compose")
    if len({e.name for e in exps}) != len(exps):
        raise UsageError("--compose: an experiment is named twice")
    notes: list[str] = []
    items = []
    for exp in exps:
        _, tf, n = _stored_results(exp, force)
        notes += n
        items.append((f"{tf.name}: {_force_text(tf.spec.resolved)}", tf.design, tf.runs, tf.metrics))
    return composite_figure(items, path, FigureStyle(size=size, fmt=fmt)), notes
