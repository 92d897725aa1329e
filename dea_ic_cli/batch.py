"""Batch reruns: design -> simulate -> report for every spec of a folder, in parallel processes,
skipping results that are up to date, ending with a summary table (Markdown and CSV).

Up to date is decided by content (:mod:`dea_ic_cli.identity`): a step is skipped when the
results folder's manifest records that it was made from the same key (spec values after
defaults, force CSV, code version; for simulate and report also the design's content hash) and
every file it wrote is still there with the same bytes.  A damaged or replaced traces.h5 or PNG
reruns its step.  One failing spec does not stop the others.
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import DeaIcError

if TYPE_CHECKING:
    from .sim.trace import Metrics

COLUMNS = ("spec", "design", "gamma", "worst_lmi_margin", "rms_e_i_ideal_mm", "rms_e_i_rig_mm",
           "settling_rig_s", "sensing_rms_mm", "peak_v_kV", "steps", "wall_s", "error")


@dataclass
class Row:
    """One line of the summary; ``error`` is '' when every step succeeded."""

    spec: str
    design: str = "-"
    gamma: float = math.nan
    worst_lmi_margin: float = math.nan
    rms_e_i_ideal_mm: float = math.nan
    rms_e_i_rig_mm: float = math.nan
    settling_rig_s: float = math.nan
    sensing_rms_mm: float = math.nan
    peak_v_kV: float = math.nan
    steps: str = ""
    wall_s: float = 0.0
    error: str = ""

    @property
    def failed(self) -> bool:
        return bool(self.error)


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_one(spec_path: str, out: str, force: bool) -> Row:
    """The whole chain for one spec, skipping up-to-date steps; never raises."""
    from .identity import report_key, simulation_key, spec_identity, step_is_current
    from .io.hdf5 import read_design, read_metrics
    from .pipeline import design_step, raise_for_design_status, raise_if_aborted, report_step, simulate_step
    from .spec import load_spec
    from .workspace import experiment_for_spec

    t0 = time.perf_counter()
    path, out_p = Path(spec_path), Path(out)
    row = Row(spec=path.stem)
    done: list[str] = []
    try:
        loaded = load_spec(path)
        row.spec = loaded.name
        exp = experiment_for_spec(loaded, out_p)
        inputs = spec_identity(loaded)
        if force or step_is_current(exp.results_dir, "design", inputs.design_key) is not None:
            design_step(path, out_p)
            done.append("design")
        df = read_design(exp.design_path)
        d = df.design
        row.design = str(d.status)
        row.gamma = d.gamma if d.gamma is not None else math.nan
        if d.verification is not None:
            row.worst_lmi_margin = d.verification.worst_lmi_margin
        raise_for_design_status(d.status, d.advice)
        sim_key = simulation_key(inputs, df.design_sha256, loaded.spec.simulation.modes)
        if force or step_is_current(exp.results_dir, "simulate", sim_key) is not None:
            res = simulate_step(exp, out_p, force=False)
            done.append("simulate")
            _fill_metrics(row, res.metrics)
            raise_if_aborted(res)
        _fill_metrics(row, read_metrics(exp.traces_path))
        if force or step_is_current(exp.results_dir, "report", report_key(df.design_sha256, sim_key)) is not None:
            report_step(exp, force=False)
            done.append("report")
    except DeaIcError as exc:
        row.error = f"[exit {exc.exit_code}] {exc}"
    except Exception as exc:  # a bug in one spec's chain must not stop the batch
        row.error = f"[internal] {type(exc).__name__}: {exc}"
    row.steps = "+".join(done) if done else "up to date"
    row.wall_s = time.perf_counter() - t0
    return row


def _fill_metrics(row: Row, metrics: dict[str, Metrics]) -> None:
    ideal, rig = metrics.get("ideal"), metrics.get("rig")
    if ideal is not None:
        row.rms_e_i_ideal_mm = ideal.rms_e_i_mm
    if rig is not None:
        row.rms_e_i_rig_mm = rig.rms_e_i_mm
        row.sensing_rms_mm = rig.sensing_rms_mm
        row.peak_v_kV = rig.peak_v_kV
        st = [s for s in rig.settling_times_s if math.isfinite(s)]
        row.settling_rig_s = max(st) if st else math.nan


def run_batch(spec_paths: list[Path], out: Path, jobs: int, force: bool, on_row=None) -> list[Row]:
    """Run every spec; ``on_row(row)`` is called as each finishes.  Rows come back in spec order."""
    rows: dict[str, Row] = {}
    jobs = max(1, min(jobs, len(spec_paths)))
    if jobs == 1:
        for p in spec_paths:
            rows[str(p)] = r = run_one(str(p), str(out), force)
            if on_row:
                on_row(r)
    else:
        with ProcessPoolExecutor(max_workers=jobs, initializer=_limit_threads) as pool:
            futs = {pool.submit(run_one, str(p), str(out), force): p for p in spec_paths}
            for fut in as_completed(futs):
                rows[str(futs[fut])] = r = fut.result()
                if on_row:
                    on_row(r)
    return [rows[str(p)] for p in spec_paths]


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def summary_markdown(rows: list[Row]) -> str:
    head = "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    body = "".join("| " + " | ".join(_cell(getattr(r, c)).replace("|", "/") for c in COLUMNS) + " |\n" for r in rows)
    return head + body


def summary_csv(rows: list[Row]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(v) for k, v in asdict(r).items()})
    return buf.getvalue()
