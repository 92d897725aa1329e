"""What one study task does on a worker: a Monte-Carlo sample or a sweep point, returned as a
small JSON-able fragment (inputs, outcome and metrics per run, the loop certificate).

Tasks carry text and numbers only (the spec text, the overrides of the sample, the seed, the
nominal gain K and a few scalars of the nominal design), so that any Dask worker that has dea-ic
installed can run them without the client's files; only ``--store-traces`` writes files from the
worker (the study folder must then be reachable from the workers).  A task never raises: every
failure becomes an 'error' outcome with its reason.

Per-spec work that does not depend on the sample (parsing the nominal spec, the augmented plant
on the dense grid, the self-sensing noise measurement) is cached in the worker process.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

OUTCOMES = ("completed", "left_domain", "diverged", "saturated", "design_failed", "error")
"""Outcome of one run: the runner's status, 'saturated' for a completed run that sat at a voltage
limit for more than ``pipeline.SATURATION_WARN_SHARE`` of its samples after warm-up,
'design_failed' (sweep: the point has no designed K) and 'error' (the sample could not run)."""

METRIC_COLUMNS = ("rms_e_i_mm", "peak_e_i_mm", "static_e_i_mm", "settling_max_s", "unsettled_steps", "steps", "sensing_rms_mm",
                  "stroke_mm", "saturation_share", "peak_v_kV", "in_domain", "t_end_s", "wall_s")
"""Per-run metrics of the table (:class:`~dea_ic_cli.sim.trace.Metrics` flattened: the worst settling
time over the force steps, inf if one never settled; how many never settled; simulated and wall time)."""

CERT_METRICS = ("spectral_abscissa", "hinf", "sampled_decay", "sampled_hinf", "rig_decay", "u_noise_fraction",
                "op_domain_mm", "op_u_headroom", "op_static_error_mm")
"""The loop-certificate values per Monte-Carlo sample, in the order of the checks of
``design.verify.plant_checks`` (``design.verify.PLANT_METRICS``)."""


class NullSink:
    """A TraceSink that keeps nothing (the metrics come from the runner, at the full rate)."""

    def begin(self, mode: str, names: tuple[str, ...]) -> None:
        pass

    def append(self, time_s, columns) -> None:
        pass

    def end(self, status: str, message: str) -> None:
        pass


@dataclass(frozen=True)
class MonteCarloTask:
    """One Monte-Carlo sample: the nominal spec, the truth's overrides and the nominal design's numbers.

    ``overrides`` (YAML path -> value) set the truth parameters, the noise seed and the duration;
    the nominal spec stays the model (design, calibration, observer).  ``certificate`` is the grid
    of the per-sample loop certificate: 'dense' (the verification grid), 'design' (the design grid)
    or 'off'.
    """

    key: str
    draw: int
    replicate: int
    spec_text: str
    spec_path: str
    values: dict[str, float]
    overrides: dict[str, Any]
    K: tuple[float, ...]
    y_domain_mm: tuple[float, float]
    lam: float
    decay_limit_per_s: float
    modes: tuple[str, ...]
    code_version: str
    certificate: str = "dense"
    design_path: str = ""
    traces_path: str = ""


@dataclass(frozen=True)
class SweepTask:
    """One sweep point: the spec text with the point's values (and the study's duration) set."""

    key: str
    index: int
    point: dict[str, Any]
    spec_text: str
    spec_path: str
    modes: tuple[str, ...]
    code_version: str
    traces_path: str = ""


@dataclass
class _Fragment:
    key: str
    kind: str
    inputs: dict[str, Any]
    runs: list[dict[str, Any]] = field(default_factory=list)
    certificate: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    code_version: str = ""
    worker_code_version: str = ""
    traces: str = ""
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _reason(exc: BaseException) -> str:
    from ..errors import DeaIcError

    if isinstance(exc, DeaIcError):
        return f"[exit {exc.exit_code}] {exc}"
    last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" ({Path(last.filename).name}:{last.lineno})" if last else ""
    return f"[internal] {type(exc).__name__}: {exc}{where}"


def _error_runs(modes, reason: str) -> list[dict[str, Any]]:
    return [dict(mode=m, outcome="error", reason=reason, **{c: math.nan for c in METRIC_COLUMNS}) for m in modes]


def run_row(mode: str, res) -> dict[str, Any]:
    """The table cells of one run (:class:`~dea_ic_cli.sim.runner.RunResult`)."""
    from ..pipeline import SATURATION_WARN_SHARE

    m = res.metrics
    st = [float(s) for s in m.settling_times_s]
    never = sum(1 for s in st if not math.isfinite(s))
    outcome, reason = str(res.status), res.message
    if outcome == "completed" and m.saturation_share > SATURATION_WARN_SHARE:
        outcome = "saturated"
        reason = f"u at a voltage limit during {m.saturation_share:.0%} of the run after warm-up"
    return dict(mode=mode, outcome=outcome, reason=reason, rms_e_i_mm=m.rms_e_i_mm, peak_e_i_mm=m.peak_e_i_mm,
                static_e_i_mm=math.nan if m.static_e_i_mm is None else m.static_e_i_mm,
                settling_max_s=math.inf if never else (max(st) if st else math.nan), unsettled_steps=never,
                steps=len(st), sensing_rms_mm=m.sensing_rms_mm, stroke_mm=m.stroke_mm,
                saturation_share=m.saturation_share, peak_v_kV=m.peak_v_kV, in_domain=bool(m.in_domain),
                t_end_s=res.t_end_s, wall_s=res.total_wall_s)


# ---------------------------------------------------------------------------------------------
# Per-process caches
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Nominal:
    loaded: Any
    plant: Any
    profile: Any
    shaping: Any
    verification: Any  # VerificationSetup


@lru_cache(maxsize=4)
def _nominal(spec_text: str, spec_path: str, y_domain_mm: tuple[float, float]) -> _Nominal:
    """The nominal model and its verification setup on the stored design's domain (an auto domain
    is the one the design chose)."""
    from ..design.synthesis import grids, model_from_spec
    from ..design.verify import VerificationSetup
    from ..model.build import force_range
    from ..spec import parse_spec

    loaded = parse_spec(spec_text, Path(spec_path) if spec_path else None)
    plant, profile, shaping = model_from_spec(loaded)
    y, yd = grids(loaded.spec, (float(y_domain_mm[0]), float(y_domain_mm[1])))
    f_range = force_range(loaded.spec, _base_dir(spec_path))
    return _Nominal(loaded, plant, profile, shaping,
                    VerificationSetup.from_spec(loaded.spec, plant, profile, shaping, y, yd, f_range))


@lru_cache(maxsize=32)
def _sensing_noise(spec_text: str, spec_path: str, y_domain_mm: tuple[float, float], sensing, rig, v_max_kV: float):
    """Self-sensing noise of the nominal plant with these sensing and rig sections (the noise
    levels and the amplifier are the truth's)."""
    from ..design.verify import SENSING_NOISE_POINTS
    from ..sensing.linear import measure_sensing_noise

    nom = _nominal(spec_text, spec_path, y_domain_mm)
    yd = nom.verification.aug_dense.y_mm
    return measure_sensing_noise(nom.plant, np.linspace(yd.min(), yd.max(), SENSING_NOISE_POINTS), sensing, rig,
                                 nom.loaded.spec.simulation, v_max_kV)


@lru_cache(maxsize=2)
def _stored_design(path: str):
    from ..io.hdf5 import read_design

    return read_design(path)


def _base_dir(spec_path: str) -> Path | None:
    return Path(spec_path).parent if spec_path else None


# ---------------------------------------------------------------------------------------------
# Monte-Carlo sample
# ---------------------------------------------------------------------------------------------
def run_montecarlo_sample(task: MonteCarloTask) -> dict[str, Any]:
    """Emulate the nominal design on the truth of ``task`` (each mode), and check the loop
    certificate for that truth; returns the fragment (never raises)."""
    from ..provenance import code_version

    t0 = time.perf_counter()
    frag = _Fragment(task.key, "montecarlo", dict(task.values), code_version=task.code_version,
                     worker_code_version=code_version(),
                     extra=dict(draw=task.draw, replicate=task.replicate,
                                noise_seed=int(task.overrides.get("simulation.seed", -1))))
    if frag.worker_code_version != task.code_version:
        reason = (f"[internal] the worker runs dea-ic {frag.worker_code_version}, the study was planned with "
                  f"{task.code_version}: install the same dea-ic on every worker")
        frag.runs = _error_runs(task.modes, reason)
        return frag.as_dict()
    try:
        from ..model.build import plant_from_spec
        from ..spec import override_text, parse_spec

        nom = _nominal(task.spec_text, task.spec_path, tuple(task.y_domain_mm))
        truth_loaded = parse_spec(override_text(task.spec_text, task.overrides),
                                  Path(task.spec_path) if task.spec_path else None)
        truth = plant_from_spec(truth_loaded.spec.plant)
    except Exception as exc:  # a draw the spec refuses (r_out <= r_in, ...) is this sample's error
        frag.runs = _error_runs(task.modes, _reason(exc))
        frag.wall_s = time.perf_counter() - t0
        return frag.as_dict()
    if task.certificate != "off":
        frag.certificate = _certificate(task, nom, truth_loaded, truth)
    frag.runs, frag.traces = _emulate(task, nom, truth_loaded, truth)
    frag.wall_s = time.perf_counter() - t0
    return frag.as_dict()


def _certificate(task: MonteCarloTask, nom: _Nominal, truth_loaded, truth) -> dict[str, Any]:
    from ..design.loop import LoopSettings
    from ..design.verify import plant_checks

    try:
        ts = truth_loaded.spec
        setup = dataclasses.replace(nom.verification, settings=LoopSettings.from_spec(ts))
        noise = _sensing_noise(task.spec_text, task.spec_path, tuple(task.y_domain_mm), ts.sensing, ts.rig, ts.v_max_kV)
        grid = nom.verification.aug_grid.y_mm if task.certificate == "design" else None
        checks = plant_checks(setup, np.asarray(task.K), truth, task.lam, task.decay_limit_per_s, noise, y_mm=grid)
    except Exception as exc:
        return dict(passed=None, binding="", reason=_reason(exc), **{m: math.nan for m in CERT_METRICS})
    failed = [c for c in checks if not c.passed]
    return dict(passed=not failed, binding=failed[0].name if failed else "",
                reason="; ".join(c.describe() for c in failed),
                **{m: float(c.value) for m, c in zip(CERT_METRICS, checks)})


def _emulate(task: MonteCarloTask, nom: _Nominal, truth_loaded, truth) -> tuple[list[dict[str, Any]], str]:
    from ..sim.setup import build_setup

    ts = truth_loaded.spec
    return _run_modes(
        task.modes, task.traces_path,
        lambda: _traces_writer(task.traces_path, truth_loaded, task.design_path),
        lambda mode: build_setup(truth, nom.profile, nom.shaping, np.asarray(task.K), ts.v_max_kV, ts.force,
                                 ts.simulation, ts.sensing, ts.rig, mode, task.y_domain_mm,
                                 base_dir=_base_dir(task.spec_path), model=nom.plant), truth="drawn")


def _run_modes(modes, traces_path: str, open_writer: Callable[[], Any],
               setup_of: Callable[[str], Any], truth: str = "nominal") -> tuple[list[dict[str, Any]], str]:
    """Run each mode (``setup_of(mode)`` its RunSetup) and return a table row per mode, with the path
    of the traces file when ``traces_path`` is given (``open_writer()`` opens it).  A mode that
    cannot run is its row's error; a traces file that cannot be written leaves the metrics standing,
    each row saying why the traces were not stored (and the path is then '').  ``truth`` is what the
    stored traces record as their truth plant (``Trace.truth``)."""
    from ..sim.runner import run, trace_of

    rows: list[dict[str, Any]] = []
    writer = None
    try:
        if traces_path:
            writer = open_writer()
            writer.__enter__()
        for mode in modes:
            try:
                setup = setup_of(mode)
                res = run(setup, writer.sink if writer else NullSink())
            except Exception as exc:
                rows.append(_error_runs([mode], _reason(exc))[0])
                continue
            if writer:
                writer.finish_run(trace_of(setup, res, truth=truth), res.metrics)
            rows.append(run_row(mode, res))
        if writer:
            writer.__exit__(None, None, None)
            writer = None
            return rows, traces_path
    except Exception as exc:  # the traces file could not be written: the metrics still stand
        if writer:
            writer.__exit__(type(exc), exc, exc.__traceback__)
        for r in rows:
            r["reason"] = (r["reason"] + "; " if r["reason"] else "") + f"traces not stored: {_reason(exc)}"
    return rows, ""


def _traces_writer(path: str, loaded, design_path: str):
    from ..identity import spec_identity
    from ..io.hdf5 import TracesWriter

    df = _stored_design(design_path)
    return TracesWriter(path, loaded, spec_identity(loaded), df.design, df.design_sha256,
                        loaded.spec.simulation.storage_dtype, stale_chain="montecarlo sample: truth differs from "
                                                                          "the design's model",
                        storage_compression=loaded.spec.simulation.storage_compression)


# ---------------------------------------------------------------------------------------------
# Sweep point
# ---------------------------------------------------------------------------------------------
def run_sweep_point(task: SweepTask) -> dict[str, Any]:
    """Design -> verify -> simulate one grid point; a design that is not designed is the outcome
    'design_failed' with the design's status and advice (never raises)."""
    from ..provenance import code_version

    t0 = time.perf_counter()
    frag = _Fragment(task.key, "sweep", dict(task.point), code_version=task.code_version,
                     worker_code_version=code_version(), extra=dict(index=task.index))
    if frag.worker_code_version != task.code_version:
        frag.runs = _error_runs(task.modes, f"[internal] the worker runs dea-ic {frag.worker_code_version}, the "
                                            f"study was planned with {task.code_version}")
        return frag.as_dict()
    try:
        from ..design.synthesis import design_from_spec, model_from_spec
        from ..pipeline import naming_spec
        from ..spec import parse_spec

        loaded = parse_spec(task.spec_text, Path(task.spec_path) if task.spec_path else None)
        with naming_spec(loaded):
            d = design_from_spec(loaded)
        plant, profile, shaping = model_from_spec(loaded)
    except Exception as exc:
        frag.runs = _error_runs(task.modes, _reason(exc))
        frag.wall_s = time.perf_counter() - t0
        return frag.as_dict()
    v = d.verification
    failed = v.failures() if v is not None else []
    frag.certificate = dict(passed=bool(d.designed), binding=failed[0].name if failed else "",
                            reason="" if d.designed else d.advice)
    frag.extra.update(design_status=str(d.status), gamma=d.gamma if d.gamma is not None else math.nan,
                      worst_lmi_margin=v.worst_lmi_margin if v is not None else math.nan,
                      K=[float(k) for k in d.K] if d.K is not None else None, design_s=d.timings_s.get("total", math.nan))
    if not d.designed:
        frag.runs = [dict(mode=m, outcome="design_failed", reason=f"{d.status}: {d.advice}",
                          **{c: math.nan for c in METRIC_COLUMNS}) for m in task.modes]
        frag.wall_s = time.perf_counter() - t0
        return frag.as_dict()
    frag.runs, frag.traces = _emulate_designed(task, loaded, d, plant, profile, shaping)
    frag.wall_s = time.perf_counter() - t0
    return frag.as_dict()


def _emulate_designed(task: SweepTask, loaded, d, plant, profile, shaping) -> tuple[list[dict[str, Any]], str]:
    from ..sim.setup import build_setup

    s = loaded.spec

    def open_writer():
        from ..identity import content_sha256, spec_identity
        from ..io.hdf5 import TracesWriter

        return TracesWriter(task.traces_path, loaded, spec_identity(loaded), d, content_sha256(d),
                            s.simulation.storage_dtype, storage_compression=s.simulation.storage_compression)

    return _run_modes(
        task.modes, task.traces_path, open_writer,
        lambda mode: build_setup(plant, profile, shaping, d.K, s.v_max_kV, s.force, s.simulation, s.sensing, s.rig,
                                 mode, d.y_domain_mm, base_dir=_base_dir(task.spec_path)))


def empty_task(x: int) -> int:
    """A task that does nothing (the scheduling overhead in the benchmark)."""
    return x
