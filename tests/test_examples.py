"""examples/plot_fig8.py on a small simulated result: it loads traces.h5 into pandas, recomputes
the RMS interaction error from the samples (equal to the stored metric: undecimated storage) and
writes the figure."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from conftest import FAST_DESIGN, QUICK_RUN, ROOT, run_cli, write_spec

pytest.importorskip("pandas", reason="the example needs pandas: pip install -e '.[examples]'")

EXAMPLE = ROOT / "examples" / "plot_fig8.py"
RMS_PRINT_DIGITS_UM = 1e-3
"""The script prints the RMS in um with three decimals."""


@pytest.mark.slow
def test_plot_fig8_reads_traces_into_pandas(tmp_path):
    write_spec(tmp_path, "lin", FAST_DESIGN + QUICK_RUN.replace("modes: [ideal]", "modes: [ideal, rig]")
               + "profile: {k_star_N_per_mm: 0.2}\n")
    assert run_cli(["design", "lin.yaml", "-q"], tmp_path).code == 0
    assert run_cli(["simulate", "-q"], tmp_path).code == 0
    res = subprocess.run([sys.executable, str(EXAMPLE), "results/lin/traces.h5", "--out", "replot.png"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    rows = re.findall(r"^(\w+): (\d+) samples, completed, RMS e_i ([\d.]+) um from the samples, ([\d.]+) um stored$",
                      res.stdout, flags=re.M)
    assert [r[0] for r in rows] == ["ideal", "rig"]
    for _, n, from_samples, stored in rows:
        assert int(n) == 20001  # 1 s at 20 kHz, both ends
        assert abs(float(from_samples) - float(stored)) <= RMS_PRINT_DIGITS_UM
    png = (tmp_path / "replot.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
