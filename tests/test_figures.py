"""PNG figures from stored results: files written, paths returned, no solver imported.

Designs come from :func:`design_from_spec` on small specs; the traces are the synthetic runs of
``conftest.synthetic_runs`` (every SIGNALS entry filled).  Figures are drawn from what the
readers return (core types), never from objects still in memory.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import ROOT, synthetic_runs

from dea_ic_cli.identity import content_sha256
from dea_ic_cli.io.hdf5 import read_design, read_traces, write_design, write_traces

pytestmark = pytest.mark.slow  # drawing takes 1-3 s per figure set

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 20_000
"""A drawn multi-panel figure at 130 dpi is far above this; an empty canvas is ~5-10 kB."""


@pytest.fixture(scope="module")
def stored(designed, tmp_path_factory):
    root = tmp_path_factory.mktemp("fig")
    ls, d, ident = designed
    dpath = write_design(root / "design.h5", ls, ident, d)
    traces, metrics = synthetic_runs()
    tpath = write_traces(root / "traces.h5", ls, ident, d, content_sha256(d), traces, metrics)
    return root, dpath, tpath


def _assert_pngs(paths, names):
    assert [p.name for p in paths] == names
    for p in paths:
        data = Path(p).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > MIN_PNG_BYTES, p
    assert not [q for q in paths[0].parent.iterdir() if q.name.startswith(".")]  # no temp files left


def test_design_figures(stored, tmp_path):
    from dea_ic_cli.io.figures import design_figures

    _, dpath, _ = stored
    df = read_design(dpath)
    paths = design_figures(df.design, df.name, tmp_path / "figs")
    _assert_pngs(paths, ["statics.png", "capacitance.png", "verification.png"])


def test_design_figures_of_an_infeasible_design(infeasible, tmp_path):
    from dea_ic_cli.io.figures import design_figures

    ls, d, ident = infeasible
    df = read_design(write_design(tmp_path / "design.h5", ls, ident, d))
    assert df.design.status == "infeasible"
    _assert_pngs(design_figures(df.design, df.name, tmp_path / "figs"),
                 ["statics.png", "capacitance.png"])  # nothing to verify


def test_simulation_figures(stored, tmp_path):
    from dea_ic_cli.io.figures import simulation_figures

    _, _, tpath = stored
    tf = read_traces(tpath)
    paths = simulation_figures(tf.design, tf.runs, tf.metrics, tf.name, tmp_path)
    _assert_pngs(paths, ["run_lin.png", "sensing_lin.png"])


def test_figures_never_import_the_solver(stored, tmp_path):
    """Reports read stored results only: drawing every figure must not load cvxpy or a solver."""
    _, dpath, tpath = stored
    code = textwrap.dedent(f"""
        import json, sys
        from dea_ic_cli.io.hdf5 import read_design, read_traces
        from dea_ic_cli.io.figures import design_figures, simulation_figures
        d, t = read_design({str(dpath)!r}), read_traces({str(tpath)!r})
        paths = (design_figures(d.design, d.name, {str(tmp_path)!r})
                 + simulation_figures(t.design, t.runs, t.metrics, t.name, {str(tmp_path)!r}))
        bad = [m for m in ("cvxpy", "clarabel", "scs") if m in sys.modules]
        print(json.dumps(dict(bad=bad, n=len(paths))))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         check=False)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out == dict(bad=[], n=5)
