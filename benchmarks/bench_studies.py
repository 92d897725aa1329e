"""Study throughput on Dask: a Monte-Carlo of specs/fig8a.yaml (N_DRAWS draws of the truth, the rig
for DURATION_S each, the per-sample loop certificate on the dense grid) on a local cluster of 1 and
of 2 worker processes, measured in the same run; and the scheduling overhead per task (N_EMPTY
tasks that do nothing, against the real tasks' time in one process without Dask).

Reported: cluster start-up, wall time of the study once the cluster is up, runs per second, and
the 100-draw result (failure rate with its Wilson interval, certificate-vs-emulation counts).
Writes benchmarks/out/studies.txt.
"""

from __future__ import annotations

import logging
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy loads (in main): one thread, as in the workers (studies.executor.THREAD_ENV)

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs/fig8a.yaml"
N_DRAWS = 100
DURATION_S = 5.0
VARY = ["plant.reference.C10_MPa=5%", "plant.reference.xi=[0.68,0.72]", "sensing.noise_v_V=[0.1,0.4]"]
LEG_ORDER = (1, 2, 2, 1)
"""The study runs with 1 and 2 workers, twice each, alternated; the faster of each pair is reported
(the machine is shared: other processes take cores at times)."""
N_EMPTY = 400
N_INPROCESS = 10
"""Real tasks timed in this process without Dask (after one warm-up task that loads the caches)."""


def _run(plan, workers: int):
    """(cluster start s, study wall s, fragments) of the plan's tasks on a local cluster."""
    from dea_ic_cli.studies.executor import StudyExecutor
    from dea_ic_cli.studies.tasks import run_montecarlo_sample

    frags = []
    t0 = time.perf_counter()
    with StudyExecutor(None, workers) as ex:
        t1 = time.perf_counter()
        ex.run(run_montecarlo_sample, plan.tasks, lambda t, f, e: frags.append(f if e is None else e))
        t2 = time.perf_counter()
    bad = [f for f in frags if isinstance(f, BaseException)]
    bad += [r["reason"] for f in frags if not isinstance(f, BaseException) for r in f["runs"] if r["outcome"] == "error"]
    if bad:
        raise RuntimeError(f"{len(bad)} samples could not run: {bad[0]!r}")
    return t1 - t0, t2 - t1, frags


def _overhead(workers: int) -> tuple[float, float]:
    """(start-up s, seconds per empty task) on a local cluster."""
    from dea_ic_cli.studies.executor import StudyExecutor
    from dea_ic_cli.studies.tasks import empty_task

    t0 = time.perf_counter()
    with StudyExecutor(None, workers) as ex:
        t1 = time.perf_counter()
        ex.run(empty_task, range(N_EMPTY), lambda t, r, e: None)
        t2 = time.perf_counter()
    return t1 - t0, (t2 - t1) / N_EMPTY


def main() -> int:
    from dea_ic_cli.pipeline import design_step
    from dea_ic_cli.studies.run import MonteCarloRequest, plan_montecarlo
    from dea_ic_cli.studies.summary import build_table, summarise
    from dea_ic_cli.studies.tasks import run_montecarlo_sample

    logging.getLogger("dea_ic_cli").setLevel(logging.ERROR)  # runs that leave the domain are outcomes here
    tmp = Path(tempfile.mkdtemp(prefix="bench-studies-"))
    try:
        shutil.copy(SPEC, tmp / SPEC.name)
        os.chdir(tmp)
        design_step(Path(SPEC.name), Path("results"))
        plan = plan_montecarlo(MonteCarloRequest(SPEC.name, tuple(VARY), N_DRAWS, duration_s=DURATION_S, study="bench"),
                               Path("results"))
        run_montecarlo_sample(plan.tasks[0])  # caches, compiled kernels
        t = time.perf_counter()
        per = []
        for task in plan.tasks[1:1 + N_INPROCESS]:
            t0 = time.perf_counter()
            run_montecarlo_sample(task)
            per.append(time.perf_counter() - t0)
        inproc = statistics.mean(per)
        t_in = time.perf_counter() - t
        legs = []  # alternated, so that a change of the machine's load shows rather than biases one side
        for w in LEG_ORDER:
            load = os.getloadavg()[0]
            legs.append((w, load, _run(plan, w)))
        results = {w: min((r for ww, _, r in legs if ww == w), key=lambda r: r[1]) for w in (1, 2)}
        empty = {w: _overhead(w) for w in (1, 2)}
        cols = build_table(results[2][2], plan.params, "montecarlo")
        same = sorted((f["key"], f["runs"][0]["rms_e_i_mm"]) for f in results[1][2]) == \
            sorted((f["key"], f["runs"][0]["rms_e_i_mm"]) for f in results[2][2])
        summary = summarise(cols, plan.params, "montecarlo", plan.study)["modes"]["rig"]
    finally:
        os.chdir(ROOT)
        shutil.rmtree(tmp, ignore_errors=True)
    cores = os.cpu_count()
    lines = [f"dea-ic study benchmark: Monte-Carlo of {SPEC.name}, {N_DRAWS} draws, rig {DURATION_S:g} s each, loop "
             f"certificate per draw on the dense grid; varied: {', '.join(VARY)}; {cores} cores (shared machine: "
             f"load average at the end {os.getloadavg()[0]:.1f})",
             f"one process, no Dask: {inproc:.3f} s per sample (mean of {N_INPROCESS}, {t_in:.1f} s)"]
    for w, load, (start, wall, _) in legs:
        lines.append(f"  leg: {w} worker(s), load average before {load:.1f}: start-up {start:.2f} s, study {wall:.2f} s, "
                     f"{N_DRAWS / wall:.2f} runs/s")
    lines.append(f"best of each: {'workers':>8s} {'start-up s':>11s} {'study wall s':>13s} {'runs/s':>8s} "
                 f"{'speed-up':>9s} {'overhead/task ms':>17s}")
    base = N_DRAWS / results[1][1]
    for w, (start, wall, _) in results.items():
        rate = N_DRAWS / wall
        over = (wall * w / N_DRAWS - inproc) * 1e3  # worker-seconds per task beyond the in-process time
        lines.append(f"{'':14s}{w:8d} {start:11.2f} {wall:13.2f} {rate:8.2f} {rate / base:9.2f} {over:17.1f}")
    lines.append(f"empty tasks ({N_EMPTY}): " + "; ".join(
        f"{w} worker(s): start-up {s:.2f} s, {1e3 * p:.2f} ms per task" for w, (s, p) in empty.items()))
    lo, hi = summary["failure_rate_95ci"]
    lines.append(f"result (2-worker run): outcomes {summary['outcomes']}; failure rate {summary['failure_rate']:.1%} "
                 f"(95 % Wilson {lo:.1%}-{hi:.1%}); most correlated with failure: "
                 f"{summary['most_correlated_with_failure']}")
    lines.append(f"certificate vs emulation: {summary['certificate_vs_emulation']}")
    lines.append(f"1-worker and 2-worker runs give the same metrics for every sample: {same}")
    out = ROOT / "benchmarks/out/studies.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
