"""Plan and run a study: the samples of ``dea-ic montecarlo`` and ``dea-ic sweep``, their content
keys, the Dask run of those not yet stored, then the table, the summary and the figures.

Monte-Carlo: the nominal stored design (K, calibration and observer model) is kept; each sample
draws the truth (:mod:`.params`) and a noise seed, runs the requested modes on that truth and
checks the loop certificate for it (:func:`dea_ic_cli.design.verify.plant_checks`).
Sweep: every grid point is its own spec (design -> verify -> simulate); a design that is not
designed is the outcome 'design_failed'.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import SpecError, UsageError
from ..workspace import LOCK_TIMEOUT_S, experiment_lock
from .params import Distribution, GridAxis, draw_sample, grid_points, noise_seed, overrides_for
from .store import StudyFolder, sample_key
from .tasks import MonteCarloTask, SweepTask, run_montecarlo_sample, run_sweep_point

log = logging.getLogger(__name__)

MODES = ("ideal", "rig")

STUDY_WARMUP_SHARE = 0.3
"""With ``--duration`` shorter than the spec's warm-up, the metrics skip this share of the run
instead (the spec's warm-up is kept when it is shorter than the run)."""

CERTIFICATE_GRIDS = ("dense", "design", "off")
"""Where the per-sample loop certificate is evaluated: the dense verification grid (as ``design``
verifies), the design grid (ten times coarser: a tenth of the time, but it can miss a narrow bad
spot between its points) or not at all."""

TRANSIENT_ERRORS = ("KilledWorker", "CancelledError", "FutureCancelledError", "CommClosedError")
"""Exceptions that say a sample's worker or connection was lost, not that the sample fails: such a
sample is recorded as an error and run again by the next invocation."""


@dataclass
class Plan:
    """What a study will run (built by :func:`plan_montecarlo` or :func:`plan_sweep`)."""

    kind: str
    folder: StudyFolder
    params: list[str]
    tasks: list[Any]
    study: dict[str, Any]
    store_traces: bool
    pre_failed: list[dict[str, Any]] = field(default_factory=list)

    @property
    def keys(self) -> list[str]:
        return self.study["keys"]


@dataclass
class StudyResult:
    folder: StudyFolder
    summary: dict[str, Any]
    paths: list[Path]
    ran: int
    reused: int
    errors: int


def parse_modes(text: str | None, default: tuple[str, ...]) -> tuple[str, ...]:
    if text is None:
        return default
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in modes if m not in MODES]
    if not modes or bad or len(set(modes)) != len(modes):
        raise UsageError(f"--modes: {text!r}; allowed: a comma-separated list of distinct modes from "
                         f"{', '.join(MODES)} (e.g. rig,ideal)")
    return modes


def _run_overrides(spec, duration_s: float | None) -> tuple[dict[str, Any], float, float]:
    """Overrides of the simulation section for the study's duration (and warm-up)."""
    sim = spec.simulation
    if duration_s is None:
        return {}, sim.duration_s, sim.warmup_s
    if not 1e-3 <= duration_s <= 3600:
        raise UsageError(f"--duration: {duration_s:g} s; allowed: 0.001 to 3600 s (simulation.duration_s)")
    warm = sim.warmup_s if sim.warmup_s < duration_s else STUDY_WARMUP_SHARE * duration_s
    return {"simulation.duration_s": float(duration_s), "simulation.warmup_s": float(warm)}, duration_s, warm


def study_folder(results_dir: Path, name: str) -> StudyFolder:
    if not name or "/" in name or "\\" in name or name in (".", "..") or name.startswith("."):
        raise UsageError(f"--study: {name!r}; allowed: a plain folder name (e.g. montecarlo-c10)")
    return StudyFolder(results_dir / name)


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MonteCarloRequest:
    """A Monte-Carlo study as asked for: the arguments of ``dea-ic montecarlo`` (docs/studies.md)."""

    target: str | None
    """Spec file, results folder, experiment name, or None for the current experiment."""
    vary: tuple[str, ...]
    """``KEY=DIST`` per varied key."""
    n: int = 200
    seeds: int = 1
    """Noise realisations per draw; 0: the spec's simulation.seed for every draw."""
    seed: int = 0
    modes: str | None = None
    duration_s: float | None = None
    study: str = "montecarlo"
    store_traces: bool = False
    certificate: str = "dense"

    def check(self) -> None:
        """UsageError naming the option for an argument out of its range."""
        if not 1 <= self.n <= 1_000_000:
            raise UsageError(f"--n: {self.n}; allowed: 1 to 1000000 draws")
        if not 0 <= self.seeds <= 1000:
            raise UsageError(f"--seeds: {self.seeds}; allowed: 0 (the spec's simulation.seed for every draw) to 1000 "
                             f"noise realisations per draw")
        if self.seed < 0:
            raise UsageError(f"--seed: {self.seed}; allowed: a non-negative integer")
        if self.certificate not in CERTIFICATE_GRIDS:
            raise UsageError(f"--certificate: {self.certificate!r}; allowed: {', '.join(CERTIFICATE_GRIDS)}")


def plan_montecarlo(req: MonteCarloRequest, out: Path, lock_timeout_s: float = LOCK_TIMEOUT_S, on_wait=None,
                    on_note=None) -> Plan:
    """The samples of the Monte-Carlo study ``req`` (its target: spec file, results folder or current).

    Designs first when the experiment has no design.h5 (holding the experiment's lock, like
    ``dea-ic design``, and saying so through ``on_note``); a bad argument is refused before that."""
    from ..workspace import resolve_target

    req.check()
    run_modes = parse_modes(req.modes, ("rig",))
    exp = resolve_target(req.target, out)
    with experiment_lock(exp.results_dir, "montecarlo", lock_timeout_s, on_wait):
        return _plan_montecarlo(exp, out, req, run_modes, on_note)


def _plan_montecarlo(exp, out: Path, req: MonteCarloRequest, run_modes: tuple[str, ...], on_note=None) -> Plan:
    """:func:`plan_montecarlo` with the experiment's lock held (it may design, and reads design.h5)."""
    from ..design.operating import static_error_limit
    from ..identity import check_design_for_spec, spec_identity
    from ..io.hdf5 import read_design
    from ..pipeline import design_step, raise_for_design_status, spec_for
    from ..provenance import code_version
    from ..spec import load_spec
    from .params import parse_vary

    if exp.design_path.exists():
        df = read_design(exp.design_path)
        loaded, _ = spec_for(exp, df)
    elif exp.spec_path is not None:
        df, loaded = None, load_spec(exp.spec_path)
    else:
        raise UsageError(f"{exp.results_dir}: no design.h5 and no spec to design from")
    vary, n, seeds, seed, certificate = list(req.vary), req.n, req.seeds, req.seed, req.certificate
    dists = parse_vary(vary, loaded)  # bad arguments are refused before anything is designed
    sim_over, dur, warm = _run_overrides(loaded.spec, req.duration_s)
    if df is None:
        if on_note is not None:
            on_note(f"no design for {exp.name} yet: designing first")
        _, d, _ = design_step(exp.spec_path, out)
        raise_for_design_status(d.status, d.advice)
        df = read_design(exp.design_path)
    inputs = spec_identity(loaded)
    check_design_for_spec(inputs, df.inputs, str(loaded.path or loaded.name), False)
    d = df.design
    raise_for_design_status(d.status, d.advice, what=f"{exp.name}: stored design is")
    folder = study_folder(exp.results_dir, req.study)
    version = code_version()
    spec_path = str(loaded.path.resolve()) if loaded.path else ""
    decay_limit = d.verification.decay_limit_per_s if d.verification is not None else math.nan
    tasks, pre_failed, keys = [], [], []
    params = [x.key for x in dists]
    for i in range(n):
        try:
            values = draw_sample(dists, seed, i)
            err = ""
        except SpecError as exc:
            values, err = {x.key: math.nan for x in dists}, f"[exit 2] {exc}"
        for r in range(max(seeds, 1)):
            ns = int(loaded.spec.simulation.seed) if seeds == 0 else noise_seed(seed, i, r)
            over = {**(overrides_for(values, loaded.spec) if not err else {}), **sim_over, "simulation.seed": ns}
            key = sample_key(kind="montecarlo", spec=inputs.values_sha256, force_csv=inputs.force_csv_sha256,
                             code=version, design=df.design_sha256, overrides=over, values=values, modes=list(run_modes),
                             certificate=certificate)
            keys.append(key)
            if err:
                pre_failed.append(dict(key=key, kind="montecarlo", inputs=values, certificate={}, traces="",
                                       runs=[dict(mode=m, outcome="error", reason=err) for m in run_modes],
                                       extra=dict(draw=i, replicate=r, noise_seed=ns), code_version=version,
                                       wall_s=0.0))
                continue
            tasks.append(MonteCarloTask(
                key=key, draw=i, replicate=r, spec_text=loaded.text, spec_path=spec_path, values=values,
                overrides=over, K=tuple(float(k) for k in d.K), y_domain_mm=d.y_domain_mm, lam=float(d.lam),
                decay_limit_per_s=float(decay_limit), modes=run_modes, code_version=version,
                certificate=certificate, design_path=str(exp.design_path.resolve()),
                traces_path=str(folder.traces_path(key).resolve()) if req.store_traces else ""))
    info = dict(kind="montecarlo", spec_name=loaded.name, spec=spec_path or "(text stored in design.h5)",
                design=str(exp.design_path), design_sha256=df.design_sha256, code_version=version,
                distributions=[x.describe() for x in dists], vary=list(vary), n=n, seeds=seeds, seed=seed,
                modes=list(run_modes), duration_s=dur, warmup_s=warm, certificate=certificate,
                static_error_max_mm=static_error_limit(loaded.spec), samples=len(keys), keys=keys,
                command="dea-ic montecarlo")
    return Plan("montecarlo", folder, params, tasks, info, req.store_traces, pre_failed)


def plan_sweep(spec: Path, out: Path, grid: list[str], modes: str | None, duration_s: float | None, study: str,
               store_traces: bool) -> Plan:
    """The points of a sweep of the spec file ``spec`` over the ``--grid`` axes."""
    from ..identity import spec_identity
    from ..provenance import code_version
    from ..spec import load_spec, override_text
    from ..workspace import experiment_for_spec
    from .params import parse_grid

    loaded = load_spec(spec)
    inputs = spec_identity(loaded)
    run_modes = parse_modes(modes, tuple(loaded.spec.simulation.modes))
    axes: tuple[GridAxis, ...] = parse_grid(grid, loaded)
    sim_over, dur, warm = _run_overrides(loaded.spec, duration_s)
    exp = experiment_for_spec(loaded, out)
    folder = study_folder(exp.results_dir, study)
    version = code_version()
    spec_path = str(loaded.path.resolve()) if loaded.path else ""
    tasks, keys = [], []
    for i, point in enumerate(grid_points(axes)):
        over = {**point, **sim_over}
        key = sample_key(kind="sweep", spec=inputs.values_sha256, force_csv=inputs.force_csv_sha256, code=version,
                         overrides=over, modes=list(run_modes))
        keys.append(key)
        tasks.append(SweepTask(key=key, index=i, point=point, spec_text=override_text(loaded.text, over),
                               spec_path=spec_path, modes=run_modes, code_version=version,
                               traces_path=str(folder.traces_path(key).resolve()) if store_traces else ""))
    info = dict(kind="sweep", spec_name=loaded.name, spec=spec_path, code_version=version,
                grid=[f"{a.key} = {', '.join(str(v) for v in a.values)}" for a in axes],
                modes=list(run_modes), duration_s=dur, warmup_s=warm, samples=len(keys), keys=keys,
                command="dea-ic sweep")
    return Plan("sweep", folder, [a.key for a in axes], tasks, info, store_traces)


# ---------------------------------------------------------------------------------------------
def _lost_fragment(task, modes, exc: BaseException, kind: str) -> dict[str, Any]:
    name = type(exc).__name__
    transient = name in TRANSIENT_ERRORS
    reason = (f"[internal] the worker running this sample was lost ({name}: {exc})" if transient
              else f"[internal] {name}: {exc}")
    ex = dict(draw=task.draw, replicate=task.replicate, noise_seed=int(task.overrides.get("simulation.seed", -1))) \
        if kind == "montecarlo" else dict(index=task.index)
    return dict(key=task.key, kind=kind, inputs=dict(task.values if kind == "montecarlo" else task.point),
                runs=[dict(mode=m, outcome="error", reason=reason) for m in modes], certificate={}, extra=ex,
                code_version=task.code_version, traces="", wall_s=math.nan, transient=transient)


def run_study(plan: Plan, scheduler: str | None, workers: int | None,
              on_progress: Callable[[int, int, dict[str, Any] | None], None] | None = None,
              lock_timeout_s: float = LOCK_TIMEOUT_S, on_wait=None) -> StudyResult:
    """Run the samples of ``plan`` not yet stored, then write the table, summary and figures.

    ``on_progress(done, total, fragment)`` is called once before the run (fragment None) and after
    every sample stored.  The study folder's lock is held throughout (one run of a study at a time;
    the experiment's own results stay free for other commands).
    """
    with experiment_lock(plan.folder.root, plan.kind, lock_timeout_s, on_wait):
        return _run_study(plan, scheduler, workers, on_progress)


def _run_study(plan: Plan, scheduler: str | None, workers: int | None, on_progress) -> StudyResult:
    from .executor import StudyExecutor
    from .summary import build_table, summarise, write_summary, write_table

    folder = plan.folder
    folder.root.mkdir(parents=True, exist_ok=True)
    for frag in plan.pre_failed:
        folder.write_fragment(frag)
    todo = [t for t in plan.tasks if not folder.is_done(t.key, plan.store_traces)]
    total = len(todo)
    done = [0]
    if on_progress:
        on_progress(0, total, None)
    fn = run_montecarlo_sample if plan.kind == "montecarlo" else run_sweep_point
    modes = plan.study["modes"]

    def on_done(task, frag, exc):
        if exc is not None:
            frag = _lost_fragment(task, modes, exc, plan.kind)
        folder.write_fragment(frag)
        done[0] += 1
        if on_progress:
            on_progress(done[0], total, frag)

    n_workers = 0
    if todo:
        with StudyExecutor(scheduler, workers, cleanup_root=folder.root) as ex:
            n_workers = ex.workers
            ex.run(fn, todo, on_done, key_of=lambda t: t.key[:20])
    fragments = []
    for key in plan.keys:
        frag = folder.read_fragment(key)
        if frag is None:  # unreachable unless the folder was changed under the study
            raise UsageError(f"{folder.fragment_path(key)}: the sample's result is missing after the run")
        fragments.append(frag)
    study = dict(plan.study, ran=total, reused=len(plan.keys) - total - len(plan.pre_failed),
                 workers=n_workers if todo else "none (every sample was stored)")
    folder.write_study(study)
    cols = build_table(fragments, plan.params, plan.kind)
    paths = list(write_table(cols, folder.root))
    summary = summarise(cols, plan.params, plan.kind, study)
    paths += list(write_summary(summary, plan.kind, folder.root))
    from ..io.figures import study_figures

    paths += study_figures(cols, plan.params, plan.kind, f"{plan.kind} of {plan.study['spec_name']}", folder.figures)
    errors = sum(1 for o in cols["outcome"] if o == "error")
    return StudyResult(folder, summary, paths, total, study["reused"], errors)


__all__ = ["Distribution", "MonteCarloRequest", "Plan", "StudyResult", "plan_montecarlo", "plan_sweep", "run_study"]
