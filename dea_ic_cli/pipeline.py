"""The design -> simulate -> report chain on files, shared by the CLI and the batch runner.

This is an edge module: it touches spec files and result files and calls the pure core.  Every
step checks that the results it builds on belong together (spec hash -> design, design file
hash -> simulation) and refuses a stale chain unless ``force``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InfeasibleError, NumericalError, SimulationAborted, StaleResultError, UsageError
from .spec import LoadedSpec, load_spec, parse_spec
from .workspace import Experiment, experiment_for_spec

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
def design_step(spec_path: Path, out: Path):
    """Design one spec and write its design.h5; returns (loaded, design, experiment)."""
    from .design.synthesis import design_from_spec, model_from_spec
    from .io.hdf5 import write_design
    from .provenance import code_version

    loaded = load_spec(spec_path)
    exp = experiment_for_spec(loaded, out)
    design = design_from_spec(loaded)
    plant, _, _ = model_from_spec(loaded)
    write_design(exp.design_path, loaded, design, plant, code_version())
    return loaded, design, exp


def raise_for_design_status(status: str, advice: str, what: str = "design") -> None:
    """Map a non-designed status to its error (exit 3 infeasible, 4 numerical/verification)."""
    if status == "designed":
        return
    if status == "infeasible":
        raise InfeasibleError(f"{what} infeasible: {advice}")
    raise NumericalError(f"{what} {status.replace('_', ' ')}: {advice}")


def spec_for(exp: Experiment, stored_design) -> tuple[LoadedSpec, bool]:
    """The spec of an experiment: its file if it still exists, else the text stored in design.h5.

    Returns (loaded spec, whether it came from the file).
    """
    path = exp.spec_path
    if path is None and stored_design is not None and stored_design.spec_source_path:
        path = Path(stored_design.spec_source_path)
    if path is not None and path.exists():
        return load_spec(path), True
    if stored_design is None:
        raise UsageError(f"{exp.results_dir}: no design.h5 and no spec file to design from")
    return parse_spec(stored_design.spec_text, path), False


def check_spec_fresh(loaded: LoadedSpec, stored_design, force: bool) -> str | None:
    """A message if the spec changed after its design; raises unless ``force``."""
    if loaded.sha256 == stored_design.spec_sha256:
        return None
    msg = (f"spec {loaded.path or loaded.name} changed after its design "
           f"(spec {loaded.sha256[:12]}, design made from {stored_design.spec_sha256[:12]})")
    if not force:
        raise StaleResultError(f"{msg}: rerun 'dea-ic design {loaded.path or 'SPEC'}', or pass --force to use the old design")
    return msg + "; continuing because of --force"


# ---------------------------------------------------------------------------------------------
@dataclass
class SimulateOutcome:
    exp: Experiment
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    statuses: dict = field(default_factory=dict)


def simulate_step(exp: Experiment, out: Path, modes: list[str] | None = None, force: bool = False) -> SimulateOutcome:
    """Run the emulated experiment(s) of ``exp`` against its design; writes simulation.h5.

    Designs first when no design.h5 exists.  Runs that diverged or left the design domain are
    stored like the others; :func:`raise_if_aborted` turns them into an error.
    """
    from .design.synthesis import model_from_spec
    from .io.hdf5 import read_design, write_simulation
    from .provenance import code_version
    from .sim.runner import compute_metrics, simulate

    outcome = SimulateOutcome(exp)
    if not exp.design_path.exists():
        if exp.spec_path is None:
            raise UsageError(f"{exp.results_dir}: no design.h5 and no spec to design from")
        outcome.notes.append(f"no design for {exp.name} yet: designing first")
        _, d, _ = design_step(exp.spec_path, out)
        raise_for_design_status(d.status, d.advice)
    sd = read_design(exp.design_path)
    loaded, from_file = spec_for(exp, sd)
    if not from_file:
        outcome.notes.append("spec file not found: using the spec text stored in design.h5")
    stale = check_spec_fresh(loaded, sd, force)
    if stale:
        outcome.notes.append(stale)
    raise_for_design_status(sd.status, sd.advice, what=f"{exp.name}: stored design is")
    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    base_dir = loaded.path.parent if loaded.path else None
    outcome.warnings += reference_region_warnings(loaded, plant, profile, base_dir, sd.y_domain_mm)
    traces, metrics = {}, {}
    for mode in modes or list(spec.simulation.modes):
        tr = simulate(plant, profile, shaping, sd.K, spec.v_max_kV, spec.force, spec.simulation, spec.sensing,
                      spec.rig, mode, sd.y_domain_mm, base_dir=base_dir)
        traces[mode] = tr
        noise = spec.rig.load_cell_noise_mN * 1e-3 if mode == "rig" else 0.0
        metrics[mode] = compute_metrics(tr, profile, sd.y_domain_mm, spec.simulation.warmup_s, noise)
        outcome.statuses[mode] = (tr.status, tr.message, tr.wall_s, float(tr.time_s[-1]) if tr.time_s.size else 0.0)
    write_simulation(exp.simulation_path, loaded, sd.file_sha256, traces, metrics, code_version())
    outcome.metrics = metrics
    return outcome


def reference_region_warnings(loaded: LoadedSpec, plant, profile, base_dir, y_domain_mm) -> list[str]:
    """Warn where the reference force (as the run will apply it) asks for a displacement outside
    the achievable region between the 0 V and v_max static curves (paper Fig. 3)."""
    import numpy as np

    from .model.statics import profile_region_check
    from .sim.forces import force_reference

    s = loaded.spec
    t = np.arange(0.0, s.simulation.duration_s, 1e-3)
    f = force_reference(s.force, t, base_dir)
    region = profile_region_check(plant, profile, (float(f.min()), float(f.max())), s.v_max_kV,
                                  (min(0.05, y_domain_mm[0]), max(6.0, y_domain_mm[1])))
    out = []
    for a, b in region.offending_ranges():
        when = t[(f >= a) & (f <= b)]
        out.append(f"the reference force {a:.4g}-{b:.4g} N (first at t = {when[0]:.3g} s) asks for a "
                   f"desired displacement outside the achievable region of the actuator")
    return out


def raise_if_aborted(outcome: SimulateOutcome) -> None:
    """SimulationAborted (exit 5) if any run diverged or left the domain; its traces are on disk."""
    aborted = {m: (s, msg) for m, (s, msg, _, _) in outcome.statuses.items() if s != "completed"}
    if aborted:
        detail = "; ".join(f"{m}: {s} ({msg})" for m, (s, msg) in aborted.items())
        raise SimulationAborted(f"{outcome.exp.name}: run stopped early, traces kept in "
                                f"{outcome.exp.simulation_path}: {detail}")


# ---------------------------------------------------------------------------------------------
@dataclass
class ReportOutcome:
    exp: Experiment
    paths: list[Path]
    notes: list[str] = field(default_factory=list)


def report_step(exp: Experiment, force: bool = False) -> ReportOutcome:
    """Figures and traces.h5 from the stored results only (never recomputes)."""
    from .io.figures import design_figures, simulation_figures
    from .io.hdf5 import read_design, read_simulation, write_traces

    if not exp.design_path.exists():
        raise UsageError(f"{exp.results_dir}: no design.h5: run 'dea-ic design SPEC' first")
    sd = read_design(exp.design_path)
    notes: list[str] = []
    spec_path = exp.spec_path or (Path(sd.spec_source_path) if sd.spec_source_path else None)
    if spec_path is not None and spec_path.exists():
        stale = check_spec_fresh(load_spec(spec_path), sd, force)
        if stale:
            notes.append(stale)
    paths = list(design_figures(sd, exp.figures_dir))
    if not exp.simulation_path.exists():
        raise UsageError(f"{exp.name}: design figures written to {exp.figures_dir}, but there is no simulation.h5: "
                         f"run 'dea-ic simulate' first for the traces and the run figures")
    ss = read_simulation(exp.simulation_path)
    if ss.design_sha256 != sd.file_sha256 or ss.spec_sha256 != sd.spec_sha256:
        msg = f"{exp.name}: the design changed after its simulation (simulation.h5 was run against another design.h5)"
        if ss.design_sha256 == sd.file_sha256:
            msg = f"{exp.name}: the simulation was run with a different spec than its design (simulate --force)"
        if not force:
            raise StaleResultError(f"{msg}: rerun 'dea-ic simulate', or pass --force")
        notes.append(msg + "; continuing because of --force")
    paths += list(simulation_figures(sd, ss, exp.figures_dir))
    paths.append(write_traces(exp.traces_path, sd, ss, allow_stale=force))
    return ReportOutcome(exp, [Path(p) for p in paths], notes)
