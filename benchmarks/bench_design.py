"""Design timings against the grid density, and the same LMI problem as a naive per-point cvxpy loop.

For a static profile (fig8a) and the dynamic one (fig10a), at 10, 50, 200, 500 and 1000 grid
points:

* ``dea-ic``'s design (``design_from_spec``), split into model (plant, grids, statics, augmented
  plants), build (NumPy bases of the conditions and the sparse conic data), compile (the solvers'
  setup), solver (the time the solvers report for their iterations), verify, and total; the number
  of solver calls; total / solver, and (total - verify) / solver;
* phase 1 (min gamma^2) of the same problem, on the same normalised and balanced matrices, once
  as dea-ic builds it and once written the naive way: cvxpy atoms assembled point by point
  (``naive_phase1``), solved by Clarabel through cvxpy.  The fair comparison is one Clarabel call
  with default settings each (wall time from the matrices to the answer, and Clarabel's own
  time); dea-ic's ladder (validation in NumPy, further rungs) is shown beside it;
* the growth exponent of each column: the least-squares slope of log(time) against
  log(grid points) over 200-1000 points;
* the aim at 500 points: total / solver (aim: at most 2), with the verification's share.

Then the BMI refinement (``design.refine``) of both specs at their own 50 points.

The machine is shared, so timings scatter: each design runs REPEATS times up to 200 points (the
median is reported) and twice above (the faster run is reported); the two phase-1 solves run
twice, interleaved, and the faster of each is reported.  Writes benchmarks/out/design.txt.
"""

from __future__ import annotations

import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from dea_ic_cli.design import lmi
from dea_ic_cli.design.conditions import normalisation_for
from dea_ic_cli.design.synthesis import _solve_balanced, design_from_spec, grids, model_from_spec
from dea_ic_cli.model.augmented import build_augmented
from dea_ic_cli.model.build import weight_matrix
from dea_ic_cli.spec import load_spec, parse_spec

REPEATS = 3
ROOT = Path(__file__).resolve().parents[1]
CASES = {"static (fig8a)": ROOT / "specs/fig8a.yaml", "dynamic (fig10a)": ROOT / "specs/fig10a.yaml"}
GRIDS = (10, 50, 200, 500, 1000)
REPEAT_UP_TO = 200
SLOPE_FROM = 200
AIM_POINTS, AIM_RATIO = 500, 2.0
"""The design-time aim: at 500 grid points, total design time within 2x the solvers' own time."""


def naive_phase1(npl, lam: float, W: np.ndarray, margin: float) -> tuple[str, float, float, float]:
    """Phase 1 of (24), (27) written as a loop of cvxpy atoms per grid point, solved by Clarabel.

    Returns (status, gamma^2, wall seconds including construction, Clarabel's own seconds).
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    m = npl.n_m
    P1 = cp.Variable((m, m), symmetric=True)
    P2 = cp.Variable((1, 1))
    Y = cp.Variable((1, m))
    g = cp.Variable((1, 1))
    Wi = np.linalg.inv(W)
    Dm = np.diag(npl.d[:m])
    P1n, Yn = npl.time_scale * Dm @ P1 @ Dm, npl.time_scale * Y @ Dm
    z1 = np.zeros((1, 1))
    cons = [P1 >> margin * np.eye(m), P2 >= margin,
            cp.bmat([[P1n @ Wi.T + Wi @ P1n - np.eye(m), Yn.T], [Yn, g]]) >> margin * np.eye(m + 1)]  # (27)
    for k in range(npl.N):
        A = npl.A[k]
        b1u, b1f, c1z = npl.B_u[k, :m, None], npl.B_f[k, :m, None], npl.C_z[k, None, :m]
        H = A[:m, :m] @ P1 - b1u @ Y
        L12 = A[:m, m:] @ P2 + P1 @ A[m:, :m].T
        D = np.array([[npl.D_f[k]]])
        L = cp.bmat([[H + H.T, L12, b1f, P1 @ c1z.T],  # (24)
                     [L12.T, A[m:, m:] @ P2 + P2 @ A[m:, m:].T, z1, z1],
                     [b1f.T, z1, -np.ones((1, 1)), D],
                     [c1z @ P1, z1, D, -lam**2 * np.ones((1, 1))]])
        cons.append(-L >> margin * np.eye(m + 3))
    prob = cp.Problem(cp.Minimize(g[0, 0]), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver="CLARABEL")
    return prob.status, float(g.value[0, 0]), time.perf_counter() - t0, float(prob.solver_stats.solve_time)


def phase1_of(text: str):
    """The balanced normalised plant of a design (inputs of both phase-1 solves)."""
    loaded = parse_spec(text)
    pl, prof, sh = model_from_spec(loaded)
    y, _ = grids(loaded.spec)
    aug = build_augmented(pl, prof, sh, y)
    d = loaded.spec.design
    W = weight_matrix(loaded.spec, aug.n_m)
    _, norm, _, _ = _solve_balanced(aug, normalisation_for(aug, pl, prof, sh, loaded.spec.v_max_kV), d.lambda_, W,
                                    d.lmi_margin)
    return norm.apply(aug), d.lambda_, W, d.lmi_margin


def ours_phase1(npl, lam, W, margin):
    """dea-ic's phase-1 solve of the same problem: (solution, wall seconds)."""
    t0 = time.perf_counter()
    ours = lmi.solve_lmi(npl, lam, W, margin, centre=False)
    return ours, time.perf_counter() - t0


def slope(n, t) -> float:
    """Least-squares slope of log t against log n."""
    n, t = np.asarray(n, float), np.asarray(t, float)
    return float(np.polyfit(np.log(n), np.log(t), 1)[0])


def main() -> int:
    lines = [f"dea-ic design benchmark (seconds; designs: median of {REPEATS} up to {REPEAT_UP_TO} points, faster of 2 "
             "above; phase-1 solves: faster of 2; one process on a shared 2-core machine)", ""]
    ok = True
    for label, path in CASES.items():
        base = load_spec(path).text
        rows = []
        for n in GRIDS:
            text = base.replace("grid_points: 50", f"grid_points: {n}")
            runs = [design_from_spec(parse_spec(text)) for _ in range(REPEATS if n <= REPEAT_UP_TO else 2)]
            ok &= all(r.status == "designed" for r in runs)
            if n <= REPEAT_UP_TO:
                med = {k: statistics.median(r.timings_s[k] for r in runs) for k in runs[0].timings_s}
                calls = statistics.median(len(r.attempts) for r in runs)
            else:
                best = min(runs, key=lambda r: r.timings_s["total"])
                med, calls = best.timings_s, len(best.attempts)
            npl, lam, W, margin = phase1_of(text)
            pairs = [(ours_phase1(npl, lam, W, margin), naive_phase1(npl, lam, W, margin)) for _ in range(2)]
            ours, ours_wall = min((p[0] for p in pairs), key=lambda o: o[0].build_s + o[0].attempts[0].solve_s)
            st, g_naive, naive_wall, naive_solver = min((p[1] for p in pairs), key=lambda q: q[2])
            first = ours.attempts[0]
            rows.append(dict(n=n, status="/".join(sorted({r.status for r in runs})), calls=calls, **med,
                             ours_build=ours.build_s, ours_one=ours.build_s + first.solve_s, ours_one_solver=first.solver_s,
                             ours_one_status=first.status.split(",")[0], ours_calls=len(ours.attempts),
                             ours_wall=ours_wall, naive_wall=naive_wall, naive_solver=naive_solver, naive_status=st,
                             g_ours=ours.gamma**2 if ours.gamma else float("nan"), g_naive=g_naive))
            print(label, n, f"{med['total']:.2f} s", flush=True)
        lines.append(f"== {label}: design_from_spec")
        lines.append(f"{'grid':>5s} {'status':>9s} {'calls':>5s} {'model':>7s} {'build':>7s} {'compile':>8s} "
                     f"{'solver':>7s} {'verify':>7s} {'total':>7s} {'total/solver':>13s} {'(total-verify)/solver':>22s}")
        for r in rows:
            lines.append(f"{r['n']:5d} {r['status']:>9s} {r['calls']:5.0f} {r['model']:7.3f} {r['build']:7.3f} "
                         f"{r['compile']:8.3f} {r['solver']:7.3f} {r['verify']:7.3f} {r['total']:7.3f} "
                         f"{r['total'] / r['solver']:13.2f} {(r['total'] - r['verify']) / r['solver']:22.2f}")
        aim = next(r for r in rows if r["n"] == AIM_POINTS)
        ratio = aim["total"] / aim["solver"]
        lines.append(f"aim at {AIM_POINTS} points: total / solver = {ratio:.2f} (aim <= {AIM_RATIO:g}: "
                     f"{'met' if ratio <= AIM_RATIO else 'NOT met'}); verify {aim['verify']:.2f} s of "
                     f"{aim['total']:.2f} s total, solver {aim['solver']:.2f} s; naive loop / dea-ic one call "
                     f"{aim['naive_wall'] / aim['ours_one']:.1f}")
        big = [r for r in rows if r["n"] >= SLOPE_FROM]
        ns = [r["n"] for r in big]
        lines.append("growth exponent (log-log slope, " + f"{SLOPE_FROM}-{GRIDS[-1]} points): "
                     + ", ".join(f"{k} {slope(ns, [r[k] for r in big]):.2f}"
                                 for k in ("build", "compile", "solver", "verify", "total")))
        lines.append("")
        lines.append(f"== {label}: phase 1 (min gamma^2) of the same problem, dea-ic vs naive per-point cvxpy loop")
        lines.append("   one Clarabel call each (default settings): construction + setup + solve, and Clarabel's own time;")
        lines.append("   dea-ic's ladder then validates the answer in NumPy and may try further rungs (calls, wall)")
        lines.append(f"{'grid':>5s} {'build':>7s} {'1 call wall':>12s} {'Clarabel':>9s} {'status':>19s} "
                     f"{'naive wall':>11s} {'Clarabel':>9s} {'status':>19s} {'naive/dea-ic':>13s} "
                     f"{'ladder calls':>13s} {'ladder wall':>12s} {'gamma^2 diff':>13s}")
        for r in rows:
            lines.append(f"{r['n']:5d} {r['ours_build']:7.3f} {r['ours_one']:12.3f} {r['ours_one_solver']:9.3f} "
                         f"{r['ours_one_status']:>19s} {r['naive_wall']:11.3f} {r['naive_solver']:9.3f} "
                         f"{r['naive_status']:>19s} {r['naive_wall'] / r['ours_one']:13.1f} {r['ours_calls']:13d} "
                         f"{r['ours_wall']:12.3f} {abs(r['g_naive'] / r['g_ours'] - 1):13.1e}")
        lines.append("growth exponent (" + f"{SLOPE_FROM}-{GRIDS[-1]} points): dea-ic build "
                     f"{slope(ns, [r['ours_build'] for r in big]):.2f}, dea-ic one call "
                     f"{slope(ns, [r['ours_one'] for r in big]):.2f}, naive wall "
                     f"{slope(ns, [r['naive_wall'] for r in big]):.2f}, naive construction + canonicalisation "
                     f"{slope(ns, [r['naive_wall'] - r['naive_solver'] for r in big]):.2f}")
        lines.append("")

    lines.append("== BMI refinement (design.refine: true) at each spec's own 50 points")
    lines.append(f"{'case':>18s} {'||K~W|| LMI':>12s} {'refined':>8s} {'change':>7s} {'gamma LMI':>10s} {'refined':>8s} "
                 f"{'iterates':>8s} {'refine s':>9s} {'LMI design s':>13s}  stop")
    for label, path in CASES.items():
        text = load_spec(path).text.replace("design: {", "design: {refine: true, ")
        d = design_from_spec(parse_spec(text))
        lmi_d = design_from_spec(load_spec(path))
        r = d.refinement
        lines.append(f"{label:>18s} {r.norm_KW_start:12.4g} {d.norm_KW:8.4g} {d.norm_KW / r.norm_KW_start - 1:7.0%} "
                     f"{lmi_d.gamma:10.4g} {d.gamma:8.4g} {len(r.steps):8d} {d.timings_s['refine']:9.2f} "
                     f"{lmi_d.timings_s['total']:13.2f}  {r.stop}")
        ok &= d.status == "designed"
    out = ROOT / "benchmarks/out/design.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
