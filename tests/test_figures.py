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
    _assert_pngs(paths, ["statics.png", "capacitance.png", "verification.png", "frequency.png"])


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
    assert out == dict(bad=[], n=6)


# -- formats, paper sizes, the composite -----------------------------------------------------------
PAPER_PNG_DPI = 300


def _png_size(path: Path) -> tuple[int, int]:
    import struct

    data = Path(path).read_bytes()
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


@pytest.mark.parametrize("size, width_in", [("single", 3.5), ("double", 7.16)])
def test_paper_sizes_are_ieee_column_widths(stored, tmp_path, size, width_in):
    from dea_ic_cli.io.figures import FigureStyle, design_figures, simulation_figures

    _, dpath, tpath = stored
    df, tf = read_design(dpath), read_traces(tpath)
    style = FigureStyle(size=size)
    paths = design_figures(df.design, df.name, tmp_path, style) + simulation_figures(
        tf.design, tf.runs, tf.metrics, tf.name, tmp_path, style)
    for p in paths:
        w, h = _png_size(p)
        assert w == round(width_in * PAPER_PNG_DPI), (p.name, w)
        assert h <= 10 * PAPER_PNG_DPI  # at most a page high


@pytest.mark.parametrize("fmt, magic", [("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_vector_formats_carry_no_date_and_repeat_byte_for_byte(stored, tmp_path, fmt, magic):
    from dea_ic_cli.io.figures import FigureStyle, simulation_figures

    _, _, tpath = stored
    tf = read_traces(tpath)
    style = FigureStyle(size="double", fmt=fmt)
    a = simulation_figures(tf.design, tf.runs, tf.metrics, tf.name, tmp_path / "a", style)
    b = simulation_figures(tf.design, tf.runs, tf.metrics, tf.name, tmp_path / "b", style)
    assert [p.name for p in a] == [f"run_lin.{fmt}", f"sensing_lin.{fmt}"]
    for pa, pb in zip(a, b):
        data = pa.read_bytes()
        assert data[:len(magic)] == magic and b"CreationDate" not in data
        assert data == pb.read_bytes()  # the same results give the same bytes (manifest hashes stay valid)


def test_composite_of_several_experiments(stored, tmp_path):
    from dea_ic_cli.io.figures import FigureStyle, composite_figure

    _, _, tpath = stored
    tf = read_traces(tpath)
    items = [(f"{tf.name} {k}", tf.design, tf.runs, tf.metrics) for k in "ab"]
    p = composite_figure(items, tmp_path / "fig8.png", FigureStyle(size="double"))
    assert _png_size(p)[0] == round(7.16 * PAPER_PNG_DPI)
    assert composite_figure(items, tmp_path / "fig8.pdf", FigureStyle(size="double", fmt="pdf")).read_bytes()[:4] \
        == b"%PDF"


def _panel_axes(stored, style=None):
    """The four run panels drawn into a figure kept open, for inspection."""
    import matplotlib.pyplot as plt

    from dea_ic_cli.io.figures import FigureStyle, _run_panels

    _, _, tpath = stored
    tf = read_traces(tpath)
    fig, axs = plt.subplots(2, 2)
    _run_panels(axs.ravel(), tf.design, list(tf.runs.items()), tf.metrics, style or FigureStyle())
    return fig, axs.ravel(), tf


def test_legends_hold_only_what_is_drawn_and_visible(stored):
    import matplotlib.pyplot as plt

    from dea_ic_cli.io.figures import _handles

    fig, (ax_f, ax_y, ax_e, ax_fy), tf = _panel_axes(stored)
    labels_f = _handles([ax_f])[1]
    # the ideal run's load-cell force is the reference itself: not drawn a second time, not in the legend
    assert not any(lab.startswith("ideal") for lab in labels_f)
    assert any(lab.startswith("rig") for lab in labels_f)
    # y_hat only for the run that self-sensed, the desired y* once, drawn as its legend says (black dashed)
    labels_y, handles_y = _handles([ax_y])[1], _handles([ax_y])[0]
    assert [lab for lab in labels_y if "y_hat" in lab] == ["self-sensed y_hat, rig"]
    star = [h for h, lab in zip(handles_y, labels_y) if "desired y*" in lab]
    assert len(star) == 1 and star[0].get_color() == "k" and star[0].get_linestyle() == "--"
    # a curve zoomed out of view gets no entry: the 2.5 kV static curve lies above the trajectory panel
    lo, hi = ax_fy.get_ylim()
    v_max_line = next(ln for ln in ax_fy.get_lines() if ln.get_label().startswith("DEA at 2.5"))
    assert (v_max_line.get_ydata()[(v_max_line.get_xdata() >= ax_fy.get_xlim()[0])
                                   & (v_max_line.get_xdata() <= ax_fy.get_xlim()[1])] > hi).all()
    assert "DEA at 2.5 kV" not in _handles([ax_fy])[1]
    plt.close(fig)


def test_force_and_trajectory_panels_use_the_same_force_and_the_error_is_in_um(stored):
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_f, ax_y, ax_e, ax_fy), tf = _panel_axes(stored)
    rig_f = next(ln for ln in ax_f.get_lines() if ln.get_label().startswith("rig"))
    rig_fy = next(ln for ln in ax_fy.get_lines() if ln.get_label().startswith("rig"))
    f_meas = np.asarray(tf.runs["rig"].signals["f_meas"])
    assert set(np.round(rig_fy.get_ydata(), 12)) <= set(np.round(f_meas, 12))  # y against f_meas, as panel (a)
    assert rig_f.get_ydata().max() == pytest.approx(f_meas.max())
    assert "µm" in ax_e.get_ylabel()
    e = np.asarray(tf.runs["rig"].signals["e_i_true"])
    rig_e = next(ln for ln in ax_e.get_lines() if ln.get_label().startswith("rig"))
    assert rig_e.get_ydata().max() == pytest.approx(1e3 * e.max())
    plt.close(fig)


def test_no_sensing_curve_for_a_run_without_sensing(stored, tmp_path):
    """Ideal mode feeds back the true y: its y_hat - y is zero and its Ce_hat a placeholder, drawn nowhere."""
    import matplotlib.pyplot as plt

    from dea_ic_cli.io import figures

    _, _, tpath = stored
    tf = read_traces(tpath)
    kept = []
    real_save = figures._save

    def keep(fig, path, style):
        kept.append(fig)
        return path
    figures._save = keep
    try:
        figures._sensing_figure(tf.design, [("ideal", tf.runs["ideal"])], tf.metrics, tf.name, tmp_path / "s.png",
                                figures.FigureStyle())
    finally:
        figures._save = real_save
    axs = kept[0].axes
    assert [ln.get_label() for ln in axs[1].get_lines() if not ln.get_label().startswith("_")] == []
    assert any("no self-sensing" in t.get_text() for t in axs[1].texts)
    assert any("no capacitance estimate" in t.get_text() for t in axs[2].texts)
    plt.close(kept[0])


def test_the_reachable_interval_is_a_bracket_not_a_band(stored, tmp_path):
    import matplotlib.pyplot as plt

    from dea_ic_cli.io import figures

    _, dpath, _ = stored
    d = read_design(dpath).design
    kept = []
    real_save = figures._save
    figures._save = lambda fig, path, style: kept.append(fig) or path
    try:
        figures._statics_figure(d, "lin", tmp_path / "s.png", figures.FigureStyle())
    finally:
        figures._save = real_save
    ax1 = kept[0].axes[1]
    a, b = d.statics.reachable_mm
    assert any(t.get_text().startswith(f"reachable static equilibria: y = {a:.2f} to {b:.2f} mm")
               for t in ax1.texts)
    assert not [p for p in ax1.patches if "reachable" in str(p.get_label())]  # no axvspan band
    labels = figures._handles([kept[0].axes[0]])[1]
    # the reference plant has both unstable bands; each legend entry once
    assert labels.count("open-loop unstable (0 kV)") == 1 and labels.count("open-loop unstable (2.5 kV)") == 1
    plt.close(kept[0])
