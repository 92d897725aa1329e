"""PNG figures from stored results: files written, paths returned, no solver imported.

Designs come from :func:`design_from_spec` on small specs; the traces are the synthetic runs of
``test_io_hdf5.synthetic_runs`` (every SIGNALS entry filled).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.io.hdf5 import file_sha256, read_design, read_simulation, write_design, write_simulation
from dea_ic_cli.spec import parse_spec
from test_io_hdf5 import DESIGNED_SPEC, INFEASIBLE_SPEC, synthetic_runs

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 20_000
"""A drawn multi-panel figure at 130 dpi is far above this; an empty canvas is ~5-10 kB."""


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    root = tmp_path_factory.mktemp("fig")
    ls = parse_spec(DESIGNED_SPEC)
    plant, _, _ = model_from_spec(ls)
    dpath = write_design(root / "design.h5", ls, design_from_spec(ls), plant, "code-1")
    traces, metrics = synthetic_runs()
    spath = write_simulation(root / "simulation.h5", ls, file_sha256(dpath), traces, metrics, "code-1")
    return root, dpath, spath


def _assert_pngs(paths, names):
    assert [p.name for p in paths] == names
    for p in paths:
        data = Path(p).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > MIN_PNG_BYTES, p
    assert not [q for q in paths[0].parent.iterdir() if q.name.startswith(".")]  # no temp files left


def test_design_figures(stored, tmp_path):
    from dea_ic_cli.io.figures import design_figures

    _, dpath, _ = stored
    paths = design_figures(read_design(dpath), tmp_path / "figs")
    _assert_pngs(paths, ["statics.png", "capacitance.png", "verification.png"])


def test_design_figures_of_an_infeasible_design(tmp_path):
    from dea_ic_cli.io.figures import design_figures

    ls = parse_spec(INFEASIBLE_SPEC)
    plant, _, _ = model_from_spec(ls)
    sd = read_design(write_design(tmp_path / "design.h5", ls, design_from_spec(ls), plant, "c"))
    assert sd.status == "infeasible"
    _assert_pngs(design_figures(sd, tmp_path / "figs"), ["statics.png", "capacitance.png"])  # nothing to verify


def test_simulation_figures(stored, tmp_path):
    from dea_ic_cli.io.figures import simulation_figures

    _, dpath, spath = stored
    paths = simulation_figures(read_design(dpath), read_simulation(spath), tmp_path)
    _assert_pngs(paths, ["run_lin.png", "sensing_lin.png"])


def test_figures_never_import_the_solver(stored, tmp_path):
    """Reports read stored results only: drawing every figure must not load the LMI code or cvxpy."""
    _, dpath, spath = stored
    code = textwrap.dedent(f"""
        import json, sys
        from dea_ic_cli.io.hdf5 import read_design, read_simulation
        from dea_ic_cli.io.figures import design_figures, simulation_figures
        d, s = read_design({str(dpath)!r}), read_simulation({str(spath)!r})
        paths = design_figures(d, {str(tmp_path)!r}) + simulation_figures(d, s, {str(tmp_path)!r})
        bad = [m for m in ("cvxpy", "clarabel", "dea_ic_cli.design.lmi", "dea_ic_cli.design.synthesis")
               if m in sys.modules]
        print(json.dumps(dict(bad=bad, n=len(paths))))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out == dict(bad=[], n=5)
