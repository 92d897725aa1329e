"""Verification timings: the solver-free checks of a stored certificate (``dea-ic verify``) on 500
and 1000 dense points, without and with a 20-plant uncertainty sample, for a static and the
dynamic profile.  Each case runs REPEATS times; the median is reported per stage
(certificate = LMI and continuous checks, loops = sampled-data and rig loops with the noise
measurement, uncertainty = the plant sample).  Writes benchmarks/out/verify.txt.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

from dea_ic_cli.design.synthesis import design_from_spec, reverify
from dea_ic_cli.spec import load_spec, parse_spec

REPEATS = 3
ROOT = Path(__file__).resolve().parents[1]
CASES = {"static (fig8a)": ROOT / "specs/fig8a.yaml", "dynamic (fig10b)": ROOT / "specs/fig10b.yaml"}
UNCERTAINTY = "\nuncertainty: {parameters: {C10_MPa: 10%, E_v_MPa: 10%}, samples: 16}\n"
"""4 vertices + 16 space-filling samples = 20 plants."""


def main() -> int:
    lines = [f"dea-ic verify benchmark (median of {REPEATS}, seconds, one process)",
             f"{'case':18s} {'dense':>6s} {'plants':>7s} {'certificate':>12s} {'loops':>7s} {'uncertainty':>12s} "
             f"{'total':>7s} {'per frozen loop (ms)':>21s} {'passed':>7s}"]
    ok = True
    for label, path in CASES.items():
        base = load_spec(path)
        cert = design_from_spec(base).certificate()
        for factor in (10, 20):
            for unc in ("", UNCERTAINTY):
                text = base.text.replace("grid_points: 50}", f"grid_points: 50, dense_factor: {factor}}}") + unc
                loaded = parse_spec(text)
                runs = [reverify(loaded, cert) for _ in range(REPEATS)]
                med = {k: statistics.median(r.timings_s.get(k, 0.0) for r in runs) for k in
                       ("certificate", "loops", "uncertainty", "total")}
                M = runs[0].y_dense_mm.size
                plants = 1 + (0 if not unc else runs[0].uncertain_samples.shape[0])
                ok &= all(r.passed for r in runs)
                lines.append(f"{label:18s} {M:6d} {plants:7d} {med['certificate']:12.3f} {med['loops']:7.3f} "
                             f"{med['uncertainty']:12.3f} {med['total']:7.3f} {1e3 * med['total'] / (M * plants):21.3f} "
                             f"{runs[0].passed!s:>7s}")
    out = ROOT / "benchmarks/out/verify.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
