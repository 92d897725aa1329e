"""Design timings at grid densities 10, 50 and 200 for a static and the dynamic profile.

Separates problem construction (grids, NumPy bases of (24)/(27), cvxpy problem objects) from
cvxpy's canonicalisation and from the solver's own time.  Each case runs REPEATS times; the
median is reported.  Writes benchmarks/out/design.txt.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

from dea_ic_cli.design.synthesis import design_from_spec
from dea_ic_cli.spec import load_spec, parse_spec

REPEATS = 3
ROOT = Path(__file__).resolve().parents[1]
CASES = {"static (fig8a, linear k*=0.013)": ROOT / "specs/fig8a.yaml",
         "dynamic (fig10b, msd delta=0.7)": ROOT / "specs/fig10b.yaml"}


def main() -> int:
    rows = []
    for label, path in CASES.items():
        base = load_spec(path).text
        for n in (10, 50, 200):
            text = base.replace("grid_points: 50", f"grid_points: {n}")
            runs = [design_from_spec(parse_spec(text)) for _ in range(REPEATS)]
            med = {k: statistics.median(r.timings_s[k] for r in runs) for k in runs[0].timings_s}
            status = {r.status for r in runs}
            rows.append((label, n, "/".join(sorted(status)), med))
    lines = [f"dea-ic design benchmark (median of {REPEATS}, seconds, one process)",
             f"{'case':34s} {'grid':>5s} {'status':>9s} {'build':>7s} {'compile':>8s} {'solver':>7s} "
             f"{'verify':>7s} {'total':>7s} {'build+compile share':>20s}"]
    for label, n, status, m in rows:
        share = (m["build"] + m["compile"]) / m["total"]
        lines.append(f"{label:34s} {n:5d} {status:>9s} {m['build']:7.3f} {m['compile']:8.3f} {m['solver']:7.3f} "
                     f"{m['verify']:7.3f} {m['total']:7.3f} {share:20.0%}")
    out = ROOT / "benchmarks/out/design.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if all(r[2] == "designed" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
