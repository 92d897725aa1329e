"""Figures from stored results (PNG, PDF or SVG; screen or paper size).  The only module that
imports matplotlib.

Every figure is drawn from the core objects read back from the results files (a
:class:`~dea_ic_cli.design.synthesis.Design` with its statics, verification and frequency
responses, the runs' :class:`~dea_ic_cli.sim.trace.Trace` and
:class:`~dea_ic_cli.sim.trace.Metrics`): nothing here designs, verifies or simulates, and axis
units come from the fields' declared units.  Layouts follow the paper: the static characteristics
of Fig. 2(d) and the achievable region of Fig. 3, the capacitance of Fig. 5, and the four-panel
runs of Figs. 8-10 (simulation red, experiment blue; here the ideal run is red and the emulated
rig run blue), alone or several experiments in one figure like Fig. 8 (a)-(d).

Sizes (:class:`FigureStyle`): ``screen`` (large, with the design's status, gain and warnings in
the title), or an IEEE column, ``single`` (3.5 in) or ``double`` (7.16 in), with 8-9 pt text, no
title (the caption goes in the paper), panel letters and one legend per figure.  Files are
written atomically (temporary file + rename); PDF and SVG carry no creation date, so the same
results give the same bytes.
"""

from __future__ import annotations

import logging
import textwrap
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from ..declare import units_of
from ..design.checks import Kind, find
from ..design.frequency import FrequencyResponse
from ..design.synthesis import Design
from ..design.verify import Verification
from ..model.statics import Statics
from ..sim.trace import Metrics, RunStatus, Trace
from ..workspace import atomic_output, write_error

log = logging.getLogger(__name__)

FORMATS = ("png", "pdf", "svg")
SIZES = ("screen", "single", "double")
PAPER_WIDTH_IN = {"single": 3.5, "double": 7.16}
"""IEEE column widths (one column, the full text width of a two-column page)."""
PAPER_FONT_PT, PAPER_TITLE_PT = 8.0, 9.0
"""Text at paper size: 8 pt labels, ticks and legends, 9 pt panel titles (IEEE asks for 8-10 pt)."""
SCREEN_FONT_PT = 10.0
SCREEN_DPI, PAPER_DPI = 130, 300
"""PNG resolution: 130 dpi on screen; 300 dpi at paper size (the print resolution of line art)."""

MAX_LINE_POINTS = 6000
"""Time traces are reduced to at most this many (min, max) pairs per line before plotting; the
envelope keeps peaks and noise bands (plain striding would alias the 1 kHz probe)."""
PAPER_LINE_POINTS = 1500
"""The same at paper size: a panel is at most 7 in wide, 1500 pairs are two per 300-dpi pixel
column, and the PDF stays a few hundred kB."""

UM_PER_MM = 1e3
"""Interaction and sensing errors are drawn in um, the unit the command line prints them in."""

RED, BLUE = "tab:red", "tab:blue"
MODE_COLOR = {"ideal": RED, "rig": BLUE}
OTHER_COLORS = ("tab:green", "tab:purple", "tab:brown")
TITLE_WRAP_CHARS = 160
WARMUP_COLOR = "0.92"
REGION_COLOR = "0.85"
WORST_COLOR = "tab:purple"
"""The worst-case plant sample of the uncertainty section, in every design figure."""
POLE_IMAG_UNITS = "rad/s"
"""Imaginary parts of the poles (Verification.poles_dense declares '1/s (real part), rad/s (imaginary part)')."""
SAME_CURVE_RTOL = 1e-9
"""Two desired stiffness curves this close are one curve (a linear profile: k* at every y)."""


# ---------------------------------------------------------------------------------------------
# Style
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FigureStyle:
    """File format and size of the figures.

    Parameters
    ----------
    size : {'screen', 'single', 'double'}
        ``screen``: large, titled; ``single`` / ``double``: the IEEE column widths 3.5 / 7.16 in,
        8-9 pt text, untitled.
    fmt : {'png', 'pdf', 'svg'}
    """

    size: str = "screen"
    fmt: str = "png"

    def __post_init__(self):
        if self.size not in SIZES:
            raise ValueError(f"figure size {self.size!r} is not one of {', '.join(SIZES)}")
        if self.fmt not in FORMATS:
            raise ValueError(f"figure format {self.fmt!r} is not one of {', '.join(FORMATS)}")

    @property
    def paper(self) -> bool:
        return self.size != "screen"

    @property
    def single(self) -> bool:
        return self.size == "single"

    @property
    def dpi(self) -> int:
        return PAPER_DPI if self.paper else SCREEN_DPI

    def figsize(self, screen: tuple[float, float], double_h: float, single_h: float) -> tuple[float, float]:
        if self.size == "screen":
            return screen
        return PAPER_WIDTH_IN[self.size], single_h if self.single else double_h

    def rc(self) -> dict:
        f = PAPER_FONT_PT if self.paper else SCREEN_FONT_PT
        rc = {"font.size": f, "axes.titlesize": PAPER_TITLE_PT if self.paper else f + 2, "axes.labelsize": f,
              "xtick.labelsize": f, "ytick.labelsize": f, "legend.fontsize": f if self.paper else f - 2,
              "figure.titlesize": f + 1, "svg.fonttype": "none", "svg.hashsalt": "dea-ic", "pdf.fonttype": 42}
        if self.paper:
            rc.update({"lines.linewidth": 0.9, "axes.linewidth": 0.6, "grid.linewidth": 0.4, "xtick.major.width": 0.6,
                       "ytick.major.width": 0.6, "xtick.major.size": 2.5, "ytick.major.size": 2.5,
                       "legend.handlelength": 1.6, "legend.columnspacing": 1.0, "legend.borderaxespad": 0.2,
                       "figure.constrained_layout.h_pad": 0.02, "figure.constrained_layout.w_pad": 0.02})
        return rc

    @property
    def line_points(self) -> int:
        return PAPER_LINE_POINTS if self.paper else MAX_LINE_POINTS

    def lw(self, screen: float) -> float:
        """A line width: as given on screen, thinner at paper size."""
        return 0.6 * screen if self.paper else screen

    def label(self, long: str, short: str) -> str:
        return short if self.paper else long

    def name(self, stem: str) -> str:
        return f"{stem}.{self.fmt}"


def _figure(style: FigureStyle, screen, double_h, single_h, **kw):
    with plt.rc_context(style.rc()):
        return plt.figure(figsize=style.figsize(screen, double_h, single_h), layout="constrained", **kw)


def _save(fig, path: Path, style: FigureStyle) -> Path:
    """Write ``fig`` to ``path`` (atomically) and close it.

    A PNG is printed by the Agg canvas itself: ``savefig`` draws a figure with a layout engine
    twice (a pass with rendering disabled for the layout, then the drawing), the canvas once with
    the layout done inside that draw.  The pixels are the same; the report is ~15 % faster.
    """
    meta = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}.get(style.fmt)
    try:
        with plt.rc_context(style.rc()), atomic_output(path) as tmp:
            try:
                if style.fmt == "png":
                    fig.set_dpi(style.dpi)
                    fig.canvas.print_png(tmp)
                else:
                    fig.savefig(tmp, format=style.fmt, dpi=style.dpi, metadata=meta)
            except OSError as exc:  # full disk, read-only folder, ...: one line, exit 8
                raise write_error(path, exc) from None
    finally:
        plt.close(fig)
    log.info("wrote %s", path)
    return path


# ---------------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------------
def _label(text: str, unit: str | None) -> str:
    return f"{text} [{unit}]" if unit else text


def _mode_color(mode: str, k: int) -> str:
    return MODE_COLOR.get(mode, OTHER_COLORS[k % len(OTHER_COLORS)])


def _mode_label(mode: str, run: Trace, style: FigureStyle) -> str:
    lab = {"ideal": style.label("ideal (simulation)", "ideal"),
           "rig": style.label("rig (emulated experiment)", "rig")}.get(mode, mode)
    if run.truth != "nominal":
        lab += f", {run.truth} truth"
    return lab if _completed(run) else f"{lab}, {run.status}"


def _truth_notes(runs: list[tuple[str, Trace]]) -> list[str]:
    """A title line naming a truth plant other than the nominal one (none for nominal runs)."""
    out = []
    for _, run in runs:
        if run.truth == "nominal":
            continue
        pars = ", ".join(f"{n} = {v:.4g}" for n, v in run.truth_parameters.items())
        line = (f"truth: {run.truth} plant" + (f" ({pars})" if pars else "")
                + "; model, calibration, observer and K: the nominal plant's")
        if line not in out:
            out.append(line)
    return out


def _envelope(t: np.ndarray, x: np.ndarray, n_max: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) reduced to interleaved per-bucket minima and maxima when longer than 2 n_max."""
    if t.size <= 2 * n_max:
        return t, x
    n = t.size // n_max
    m = n * n_max
    xb, tb = x[:m].reshape(n_max, n), t[:m].reshape(n_max, n)
    tt = np.repeat(tb[:, [0, -1]].mean(axis=1), 2)
    xx = np.stack([np.nanmin(xb, axis=1), np.nanmax(xb, axis=1)], axis=1).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([xx, x[m:]])


def _stride(n: int, n_max: int) -> slice:
    return slice(None, None, max(1, n // n_max))


def _signal(run: Trace, name: str, scale: float = 1.0) -> np.ndarray:
    return np.asarray(run.signals[name], dtype=float) * scale


def _plot_t(ax, run: Trace, name: str, style: FigureStyle, scale: float = 1.0, **kw):
    t, x = _envelope(run.time_s, _signal(run, name, scale), style.line_points)
    return ax.plot(t, x, **kw)


def _warmup_s(metrics: dict[str, Metrics]) -> float:
    return max((m.warmup_s for m in metrics.values()), default=0.0)


def _shade_warmup(ax, metrics: dict[str, Metrics], label: str | None = None) -> None:
    w = _warmup_s(metrics)
    if w > 0:
        ax.axvspan(0.0, w, color=WARMUP_COLOR, zorder=0, lw=0, label=label)


def _domain_lines(ax, d: Design, label: str | None = "design domain") -> None:
    lo, hi = d.y_domain_mm
    for k, y in enumerate((lo, hi)):
        ax.axvline(y, color="0.4", ls=":", lw=1.0, label=label if k == 0 else None)


def _limits(values, pad: float = 0.08, floor: float = 0.0) -> tuple[float, float]:
    v = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in values]) if len(values) else np.zeros(0)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return -1.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, floor, 1e-12)
    return lo - pad * span, hi + pad * span


def _completed(run: Trace) -> bool:
    return run.status == RunStatus.COMPLETED


def _run_limits(runs, names, pad: float = 0.08, floor: float = 0.0) -> tuple[float, float]:
    """Axis limits from the completed runs only, so that a run that diverged or left the domain
    (drawn, but clipped) does not squash the others; if none completed, the 2-98 % range.

    ``names`` holds signal names or functions of a Trace returning an array."""
    def get(r, n):
        return np.asarray(n(r) if callable(n) else r.signals[n], dtype=float)

    done = [r for _, r in runs if _completed(r)]
    if done:
        return _limits([get(r, n) for r in done for n in names], pad, floor)
    if not runs:
        return -1.0, 1.0
    vals = np.concatenate([get(r, n) for _, r in runs for n in names])
    vals = vals[np.isfinite(vals)]
    return _limits([np.percentile(vals, [2, 98])] if vals.size else [[-1.0, 1.0]], pad, floor)


def _mark_stops(ax, runs, style: FigureStyle) -> None:
    """A vertical line where an aborted run stopped."""
    for k, (mode, run) in enumerate(runs):
        if not _completed(run) and run.time_s.size:
            ax.axvline(run.time_s[-1], color=_mode_color(mode, k), lw=1.0, ls=(0, (1, 2)),
                       label=f"{mode} stopped ({run.status})")


def _stop_notes(runs) -> list[str]:
    return [ln for mode, r in runs if not _completed(r) and r.message
            for ln in textwrap.wrap(f"{mode}: {r.message}", TITLE_WRAP_CHARS)]


def _plot_displacements(ax, runs, style, lw: float) -> None:
    """The true y of every run, and beneath it (faint) the self-sensed y_hat of the runs that have one."""
    n = len(runs)
    for k, (mode, run) in enumerate(runs):
        c = _mode_color(mode, k)
        if _has_sensing(run):
            _plot_t(ax, run, "y_hat", style, color=c, lw=style.lw(0.6), alpha=0.35, zorder=2,
                    label=style.label(f"self-sensed y_hat, {mode}", f"y_hat, {mode}"))
        _plot_t(ax, run, "y", style, color=c, lw=lw, zorder=_z(k, n), label=_mode_label(mode, run, style))


def _has_sensing(run: Trace) -> bool:
    """Whether the run self-sensed (rig): in ideal mode y_hat is the true y and Ce_hat a placeholder."""
    return not np.array_equal(run.signals["y_hat"], run.signals["y"])


def _z(k: int, n: int) -> float:
    """Earlier runs on top: the ideal run (drawn first, usually cleaner) stays visible over the rig run."""
    return 3.0 + (n - k)


LEGEND_ORDER = ("ideal", "rig", "y = ", "y_hat", "self-sensed", "reference", "desired", "achievable", "DEA at 0", "DEA at",
                "v_cmd", "v_dea", "v_max", "Ce", "plant Ce", "warm-up")
"""Order of the entries of a figure's one legend (by label prefix): the runs first, then what they
are compared with, then the background."""


def _visible(ax, artist) -> bool:
    """Whether any of ``artist`` lies inside the axes' view (a curve zoomed out of view gets no
    legend entry)."""
    x0, x1 = sorted(ax.get_xlim())
    y0, y1 = sorted(ax.get_ylim())
    if isinstance(artist, Line2D):
        if artist.get_transform() != ax.transData:  # axhline / axvline: blended coordinates, across the view
            return True
        x = np.asarray(artist.get_xdata(), dtype=float)
        y = np.asarray(artist.get_ydata(), dtype=float)
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        return bool(inside.any())
    try:
        bb = artist.get_datalim(ax.transData)
    except (AttributeError, TypeError, ValueError):
        return True
    if not np.all(np.isfinite([bb.x0, bb.x1, bb.y0, bb.y1])):
        return True
    return bool(bb.x1 >= x0 and bb.x0 <= x1 and bb.y1 >= y0 and bb.y0 <= y1)


def _handles(axes, ordered: bool = True) -> tuple[list, list[str]]:
    """Legend entries of every axes, each label once, only for what is visible, in LEGEND_ORDER
    (or in drawing order)."""
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab and not lab.startswith("_") and lab not in seen and _visible(ax, h):
                seen[lab] = h

    def rank(lab: str) -> int:
        return next((i for i, p in enumerate(LEGEND_ORDER) if lab.startswith(p)), len(LEGEND_ORDER))
    labels = sorted(seen, key=rank) if ordered else list(seen)
    return [seen[lab] for lab in labels], labels


LEGEND_MIN_ALPHA, LEGEND_MIN_LW = 0.8, 1.2
"""A faint line (a noisy band drawn light, under the others) gets this much opacity and width in
its legend entry, so that the entry can be read at paper size."""


def _legible(leg) -> None:
    for line in leg.get_lines():
        alpha = line.get_alpha()
        if alpha is not None and alpha < LEGEND_MIN_ALPHA:
            line.set_alpha(LEGEND_MIN_ALPHA)
            line.set_linewidth(max(line.get_linewidth(), LEGEND_MIN_LW))


def _figure_legend(fig, axes, style: FigureStyle, ncol: int | None = None) -> None:
    """One legend for the figure, above the panels (paper sizes)."""
    handles, labels = _handles(axes)
    if handles:
        n = ncol or (2 if style.single else 4)
        _legible(fig.legend(handles, labels, loc="outside upper center", ncol=min(n, len(labels)), frameon=False))


def _legend_below(ax, ncol: int = 2, ordered: bool = True) -> None:
    """Legend under the axes and its x label (constrained layout makes room), so it never hides
    a curve."""
    handles, labels = _handles([ax], ordered)
    if handles:
        _legible(ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.2),
                           ncol=min(ncol, len(labels)), frameon=False))


def _legend_right(ax, ordered: bool = True) -> None:
    handles, labels = _handles([ax], ordered)
    if handles:
        _legible(ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False))


def _panel_title(ax, letter: str | None, text: str, style: FigureStyle, paper_text: str | None = None) -> None:
    """The long title on screen; at paper size the short one, after the panel letter (if any)."""
    if not style.paper:
        ax.set_title(text)
        return
    ax.set_title(paper_text or text if letter is None else f"({letter}) {paper_text or text}", loc="left")


def _usable(s: Statics) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """(lower, upper) static curve of the achievable region and their voltages: the usable
    voltages (V_p, v_max - V_p) when stored, else 0 V and v_max (results written before)."""
    if s.f_eq_usable_N is not None and s.usable_v_kV is not None:
        return s.f_eq_usable_N[0], s.f_eq_usable_N[1], (float(s.usable_v_kV[0]), float(s.usable_v_kV[1]))
    return s.f_eq_0V_N, s.f_eq_vmax_N, (0.0, float(s.v_max_kV))


def _static_region(ax, s: Statics, style: FigureStyle, y_range: tuple[float, float] | None = None,
                   desired: str | None = None) -> None:
    """Achievable region between the static curves at the usable voltages (Fig. 3), the 0 V and
    v_max curves, and the desired profile."""
    y = s.y_mm
    sel = slice(None) if y_range is None else (y >= y_range[0]) & (y <= y_range[1])
    lo, hi, (v_lo, v_hi) = _usable(s)
    region = f"achievable ({v_lo:g} to {v_hi:g} kV)" if v_lo > 0 or v_hi < s.v_max_kV else \
        f"achievable (0 to {s.v_max_kV:g} kV)"
    ax.fill_between(y[sel], lo[sel], hi[sel], color=REGION_COLOR, lw=0, label=region)
    ax.plot(y[sel], s.f_eq_0V_N[sel], color="0.25", lw=style.lw(1.1), ls=":", label="DEA at 0 kV")
    ax.plot(y[sel], s.f_eq_vmax_N[sel], color="0.25", lw=style.lw(1.1), ls="-.", label=f"DEA at {s.v_max_kV:g} kV")
    ax.plot(y[sel], s.profile_f_N[sel], color="k", lw=style.lw(1.6), ls="--",
            label=desired or style.label(f"desired ({s.profile_kind})", "desired"))


# ---------------------------------------------------------------------------------------------
# Design figures
# ---------------------------------------------------------------------------------------------
def design_figures(design: Design, spec_name: str, out_dir: str | Path, style: FigureStyle | None = None) -> list[Path]:
    """Write the design figures of one stored design; return their paths.

    Parameters
    ----------
    design : Design
        ``DesignFile.design`` from :func:`~dea_ic_cli.io.hdf5.read_design` (statics included).
    spec_name : str
        For the titles.
    out_dir : directory (created)
    style : FigureStyle (default: screen-sized PNG)

    Returns
    -------
    [statics, capacitance], then verification when the design was verified and frequency when it
    holds frequency responses (files ``<name>.<format>``).
    """
    style = style or FigureStyle()
    out = Path(out_dir)
    with plt.rc_context(style.rc()):
        paths = [_statics_figure(design, spec_name, out / style.name("statics"), style),
                 _capacitance_figure(design, spec_name, out / style.name("capacitance"), style)]
        if design.verification is not None:
            paths.append(_verification_figure(design, design.verification, spec_name,
                                              out / style.name("verification"), style))
        if design.frequency is not None:
            paths.append(_frequency_figure(design, design.frequency, spec_name, out / style.name("frequency"), style))
    return paths


def _design_title(d: Design, spec_name: str, extra: str = "") -> str:
    """Spec name, status and K on the first line (+ ``extra``), then the advice and warnings, wrapped."""
    head = f"{spec_name}: {d.status}"
    gain = d.gain
    if gain is not None:
        units = d.K_element_units if len(d.K_element_units) == gain.size else ("",) * gain.size
        name = "K" if d.K is not None else "candidate gain (failed verification)"
        head += f", {name} = [" + ", ".join(f"{k:.4g} {un}".rstrip() for k, un in zip(gain, units)) + "]"
    head += extra
    notes = ([f"advice: {d.advice}"] if d.advice else []) + [f"warning: {w}" for w in d.warnings]
    lines = [ln for note in notes for ln in textwrap.wrap(note, TITLE_WRAP_CHARS)]
    return "\n".join([head] + lines)


def _statics_figure(d: Design, spec_name: str, path: Path, style: FigureStyle) -> Path:
    s = d.statics
    y = s.y_mm
    ylab = _label("displacement y", units_of(Statics, "y_mm"))
    fig = _figure(style, (13, 6.0), 3.9, 6.4)
    ax0, ax1 = fig.subplots(2, 1) if style.single else fig.subplots(1, 2)
    if not style.paper:
        fig.suptitle(_design_title(d, spec_name), fontsize=10)

    # (a) Fig. 2(d): f_eq(y, v) for several voltages, zero-force equilibria, unstable band
    cmap = plt.get_cmap("viridis")
    nv = s.curve_v_kV.size
    for k, (v, f) in enumerate(zip(s.curve_v_kV, s.curve_f_eq_N)):
        ax0.plot(y, f, color=cmap(k / max(nv - 1, 1)), lw=style.lw(1.4), label=f"{v:g} kV")
    ax0.axhline(0.0, color="k", lw=0.7)
    for k, band in enumerate(s.unstable_band_0V_mm):
        ax0.axvspan(*band, color="tab:red", alpha=0.10, lw=0,
                    label=style.label("open-loop unstable (0 kV)", "unstable, 0 kV") if k == 0 else None)
    for k, band in enumerate(s.unstable_band_vmax_mm):
        ax0.axvspan(*band, fill=False, hatch="//", edgecolor="tab:red", alpha=0.35, lw=0,
                    label=style.label(f"open-loop unstable ({s.v_max_kV:g} kV)", f"unstable, {s.v_max_kV:g} kV")
                    if k == 0 else None)
    st = s.equilibria_f0_stable.astype(bool)
    ms = 4 if style.paper else 6
    if st.any():
        ax0.plot(s.equilibria_f0_y_mm[st], np.zeros(st.sum()), "o", color="k", ms=ms, zorder=5,
                 label=style.label("stable equilibrium (f = 0)", "stable (f = 0)"))
    if (~st).any():
        ax0.plot(s.equilibria_f0_y_mm[~st], np.zeros((~st).sum()), "o", mfc="white", mec="k", ms=ms, zorder=5,
                 label=style.label("unstable equilibrium (f = 0)", "unstable (f = 0)"))
    _domain_lines(ax0, d)
    lo, hi = d.y_domain_mm
    inside = (y >= lo) & (y <= hi)
    ws = d.worst_statics
    if ws is not None:  # the worst-case plant sample of the uncertainty section, beside the nominal curves
        ax0.plot(ws.y_mm, ws.f_eq_0V_N, color=WORST_COLOR, lw=style.lw(1.0), ls=":",
                 label=f"worst plant sample, 0 / {s.v_max_kV:g} kV")
        ax0.plot(ws.y_mm, ws.f_eq_vmax_N, color=WORST_COLOR, lw=style.lw(1.0), ls="-.")
        wst = ws.equilibria_f0_stable.astype(bool)
        ax0.plot(ws.equilibria_f0_y_mm[wst], np.zeros(wst.sum()), "d", color=WORST_COLOR, ms=ms - 1, zorder=6,
                 label="its equilibria (f = 0)")
        ax0.plot(ws.equilibria_f0_y_mm[~wst], np.zeros((~wst).sum()), "d", mfc="white", mec=WORST_COLOR,
                 ms=ms - 1, zorder=6)
    ax0.set_ylim(*_limits([s.curve_f_eq_N[:, inside], [0.0]]))
    ax0.set_xlim(y[0], y[-1])
    _panel_title(ax0, "a", "Static characteristics f_eq(y, v) (Fig. 2(d))", style, "static characteristics")
    ax0.set_xlabel(ylab)
    ax0.set_ylabel(_label("external force f", units_of(Statics, "curve_f_eq_N")))
    ax0.grid(alpha=0.3)

    # (b) Fig. 3: achievable region, desired profile, force range of the experiment
    _static_region(ax1, s, style)
    r = s.region
    if r is not None:
        ins = r.inside.astype(bool)
        if ins.any():
            ax1.plot(r.y_star_mm[ins], r.f_N[ins], color="tab:green", lw=style.lw(3.5), alpha=0.6,
                     label=style.label("profile over the force range (inside)", "over the force range"))
        out = ~ins & np.isfinite(r.y_star_mm)
        if out.any():
            ax1.plot(r.y_star_mm[out], r.f_N[out], "x", color="tab:red", ms=4,
                     label=style.label("profile outside the achievable region", "outside the region"))
        for k, f in enumerate((r.f_N.min(), r.f_N.max())):
            ax1.axhline(f, color="tab:green", lw=0.9, ls=(0, (4, 3)),
                        label=style.label("force range of the experiment", "force range") if k == 0 else None)
    if ws is not None:
        ax1.plot(ws.y_mm, ws.f_eq_0V_N, color=WORST_COLOR, lw=style.lw(1.0), ls=":",
                 label="worst plant sample, 0 / v_max")
        ax1.plot(ws.y_mm, ws.f_eq_vmax_N, color=WORST_COLOR, lw=style.lw(1.0), ls="-.")
        wr = ws.region
        if wr is not None:
            out_w = ~wr.inside.astype(bool) & np.isfinite(wr.y_star_mm)
            if out_w.any():
                ax1.plot(wr.y_star_mm[out_w], wr.f_N[out_w], "+", color=WORST_COLOR, ms=5,
                         label="outside the worst plant's region")
    _domain_lines(ax1, d)
    if r is not None:  # zoom on the forces the experiment applies
        ax1.set_ylim(*_limits([r.f_N, [0.0]], pad=0.6))
    else:
        ax1.set_ylim(*_limits([s.profile_f_N[inside], [0.0]], pad=0.25))
    ax1.set_xlim(max(y[0], lo - 0.5), min(y[-1], hi + 0.5))
    if s.reachable_mm is not None:  # an interval of y, drawn as a bracket on the axis, not as a band of forces
        _y_bracket(ax1, *(float(v) for v in s.reachable_mm),
                   style.label("reachable static equilibria", "reachable"), style)
    title = "Achievable region and desired profile (Fig. 3)"
    if ws is not None and not style.paper:
        title += "\nworst-case plant: " + d.worst_plant_label
    _panel_title(ax1, "b", title, style, "achievable region")
    ax1.set_xlabel(ylab)
    ax1.set_ylabel(_label("external force f", units_of(Statics, "profile_f_N")))
    ax1.grid(alpha=0.3)
    _legend_below(ax0, ncol=3 if not style.single else 2)
    _legend_below(ax1, ncol=2)
    return _save(fig, path, style)


def _y_bracket(ax, a: float, b: float, text: str, style: FigureStyle) -> None:
    """The interval [a, b] of y as a bracket just above the x axis, with its numbers; an end
    beyond the view is an arrowhead at the edge."""
    x0, x1 = ax.get_xlim()
    lo, hi = max(a, x0), min(b, x1)
    if hi <= lo:
        return
    arrow = {(False, False): "|-|", (True, False): "<-[", (False, True): "]->", (True, True): "<->"}[(a < x0, b > x1)]
    ax.annotate("", xy=(hi, 0.04), xytext=(lo, 0.04), xycoords=("data", "axes fraction"),
                arrowprops=dict(arrowstyle=arrow, color="tab:orange", lw=1.2, shrinkA=0, shrinkB=0,
                                mutation_scale=4 if style.paper else 7), annotation_clip=False)
    ax.annotate(f"{text}: y = {a:.2f} to {b:.2f} mm", xy=(0.5 * (lo + hi), 0.055), xycoords=("data", "axes fraction"),
                ha="center", va="bottom", color="tab:orange", zorder=20,
                bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=0.6),
                fontsize=PAPER_FONT_PT if style.paper else SCREEN_FONT_PT - 1)


def _capacitance_figure(d: Design, spec_name: str, path: Path, style: FigureStyle) -> Path:
    s = d.statics
    fig = _figure(style, (11, 4.2), 2.5, 4.4)
    ax0, ax1 = fig.subplots(2, 1) if style.single else fig.subplots(1, 2)
    if not style.paper:
        fig.suptitle(f"{spec_name}: electrical model of the {s.plant_kind} plant (RC circuit (33))")
    for ax, key, name in ((ax0, "Ce_nF", "capacitance Ce"), (ax1, "Re_kohm", "resistance Re")):
        ax.plot(s.y_mm, getattr(s, key), color="tab:blue", lw=style.lw(1.6), label=f"{name}(y)")
        ax.axvspan(*d.y_domain_mm, color="tab:green", alpha=0.08, lw=0, label="design domain")
        ax.set_xlabel(_label("displacement y", units_of(Statics, "y_mm")))
        ax.set_ylabel(_label(name, units_of(Statics, key)))
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", frameon=False)
    _panel_title(ax0, "a", "Equivalent capacitance (Fig. 5)", style, "capacitance")
    _panel_title(ax1, "b", "Equivalent series resistance", style, "resistance")
    return _save(fig, path, style)


def _worst_curve(v: Verification, metric: str) -> np.ndarray | None:
    """Worst value over the plant samples per dense point for ``metric`` (None without uncertainty)."""
    if v.uncertain_worst_dense is None or v.uncertain_metric_names is None or metric not in v.uncertain_metric_names:
        return None
    return np.asarray(v.uncertain_worst_dense)[list(v.uncertain_metric_names).index(metric)]


def _finite(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(np.isfinite(x), x, np.nan)


def _check_limit(v: Verification, kind: Kind) -> float | None:
    """The limit of the first check of ``kind``."""
    c = find(v.checks, kind)
    return None if c is None else c.limit


def _operating_point_panels(v: Verification, axs, worst: dict, style: FigureStyle) -> None:
    """The static operating points over the force range against the desired displacement y*(f)
    (nominal and, with uncertainty, the worst plant sample): panels g, h (and i, the holding u
    itself, when there is room) of the verification figure."""
    L = style.label
    titles = (("g", "Operating point: equilibrium beyond the domain; static error", "equilibrium beyond domain"),
              ("h", "Operating point: headroom of the holding u", "headroom of u"),
              ("i", "Operating point: holding u, nominal plant (rig)", "holding u"))
    for ax, (letter, text, short) in zip(axs, titles):
        _panel_title(ax, letter, text, style, short)
    if v.op_y_star_mm is None or v.op_domain_excess_mm is None or v.op_u_headroom is None:
        for ax in axs:
            ax.text(0.5, 0.5, "no force range: not evaluated", ha="center", va="center", transform=ax.transAxes)
        return
    ys = v.op_y_star_mm
    lw = style.lw(1.4)
    ax = axs[0]
    ax.plot(ys, _finite(v.op_domain_excess_mm), color="tab:blue", lw=lw, label=L("nominal plant", "nominal"))
    lim = _check_limit(v, Kind.OP_DOMAIN)
    ax.axhline(0.0 if lim is None else lim, color="tab:red", lw=style.lw(1.2), ls="--", label="limit")
    if v.uncertain_op_worst is not None:
        ax.plot(ys, _finite(v.uncertain_op_worst[0]), label=L("worst plant sample", "worst sample"), **worst)
    ax.set_ylabel(_label("excess", units_of(Verification, "op_domain_excess_mm")))
    if v.op_static_error_mm is not None:  # absent without a force range
        # tens of um against an excess of tenths of mm: its own axis (right), scaled to its limit;
        # the legend entries are proxies on panel g's own axis
        err = dict(color="tab:orange", lw=style.lw(1.1))  # purple dashes are the worst plant sample's
        tw = ax.twinx()
        lines = [(_finite(v.op_static_error_mm), "-", L("static error |e_i| at rest, nominal (right axis)",
                                                          "static error (right)"))]
        if v.uncertain_op_worst is not None and len(v.uncertain_op_worst) > 2:
            lines.append((_finite(v.uncertain_op_worst[2]), ":", L("static error, worst plant sample",
                                                                   "its worst sample")))
        for vals, ls, label in lines:
            tw.plot(ys, vals, ls=ls, label=label, **err)
            ax.plot([], [], ls=ls, label=label, **err)
        lim_e = _check_limit(v, Kind.OP_STATIC_ERROR)
        top = [float(np.nanmax(vals)) for vals, _, _ in lines if np.isfinite(vals).any()]
        if lim_e is not None:
            tw.axhline(lim_e, ls="-.", **err)
            ax.plot([], [], ls="-.", label=L("static error limit", "its limit"), **err)
            top.append(2.0 * float(lim_e))
        tw.set_ylim(0.0, max(top) * 1.05 if top and max(top) > 0 else 1.0)
        tw.set_ylabel(_label(L("static error |e_i|", "|e_i|"), units_of(Verification, "op_static_error_mm")),
                      color="tab:orange")
    ax = axs[1]
    ax.plot(ys, _finite(v.op_u_headroom), color="tab:blue", lw=lw, label=L("nominal plant", "nominal"))
    ax.axhline(0.0, color="tab:red", lw=style.lw(1.2), ls="--", label="limit")
    if v.uncertain_op_worst is not None:
        ax.plot(ys, _finite(v.uncertain_op_worst[1]), label=L("worst plant sample", "worst sample"), **worst)
    ax.set_ylabel(L("headroom beyond the noise margin / range [-]", "headroom / range [-]"))
    if len(axs) < 3:
        return
    ax = axs[2]
    if v.op_u_rig_kV2 is not None and v.op_u_margin_kV2 is not None:
        ax.plot(ys, _finite(v.op_u_rig_kV2), color="tab:blue", lw=lw, label="holding u")
        for lim_u, sign in ((v.u_min_kV2, 1.0), (v.u_max_kV2, -1.0)):
            ax.axhline(lim_u, color="tab:red", lw=style.lw(1.2))
            ax.plot(ys, lim_u + sign * v.op_u_margin_kV2, color="tab:red", lw=style.lw(0.9), ls="--")
        ax.plot([], [], color="tab:red", lw=style.lw(1.2), label=L("actuation range", "range"))
        ax.plot([], [], color="tab:red", lw=style.lw(0.9), ls="--",
                label=L("range less the noise margin", "less noise margin"))
    ax.set_ylabel(_label("u", units_of(Verification, "op_u_rig_kV2")))


def _verification_figure(d: Design, v: Verification, spec_name: str, path: Path, style: FigureStyle) -> Path:
    yd = v.y_dense_mm
    L = style.label
    ylab = _label(L("displacement y", "y"), units_of(Verification, "y_dense_mm"))
    fig = _figure(style, (17, 12.5), 9.9, 10.0)
    if style.single:  # a page high: the two checked operating-point quantities, not the holding u itself
        axs = fig.subplots(8, 1)
        for a in axs[1:6]:
            a.sharex(axs[0])  # the loop panels share y, the operating-point panels y*(f)
        axs[7].sharex(axs[6])
    else:
        axs = fig.subplots(3, 3)
    ax_lmi, ax_l2, ax_decay, ax_poles, ax_noise, ax_sense, *ax_op = axs.ravel()
    verdict = "passed" if v.passed else "FAILED"
    if not style.paper:
        extra = f"; verification {verdict}"
        if v.uncertain_samples is not None:
            extra += (f"; dashed purple: worst of {v.uncertain_samples.shape[0]} plant samples (verified on samples, "
                      f"not proven for the box)")
        fig.suptitle(_design_title(d, spec_name, extra), fontsize=10)
    worst = dict(color=WORST_COLOR, lw=style.lw(1.0), ls="--")
    lw = style.lw(1.4)

    ax = ax_lmi
    ax.plot(d.y_grid_mm, v.lmi24_max_eig_grid, "o", mfc="none", mec="tab:orange", mew=0.8,
            ms=3.0 if style.paper else 5, label=L(f"design grid ({d.y_grid_mm.size})", "design grid"))
    ax.plot(yd, v.lmi24_max_eig_dense, color="tab:blue", lw=style.lw(1.0), zorder=3,
            label=L(f"dense grid ({yd.size} points)", "dense grid"))
    ax.axhline(0.0, color="k", lw=0.9, label=L("limit (< 0)", "limit"))
    _panel_title(ax, "a", "LMI (24): largest eigenvalue", style, "LMI (24)")
    ax.set_ylabel(_label(L("max eig (24)", "max eig"), units_of(Verification, "lmi24_max_eig_dense")))

    ax = ax_l2  # l2 gains: continuous and sampled-data, nominal and worst plant sample
    curves = [v.hinf_dense]
    wide = dict(lw=style.lw(3.0), alpha=0.45)  # beneath: a curve drawn on it stays visible, and so does it
    ax.plot(yd, v.hinf_dense, color="tab:blue", label=L("continuous, frozen", "continuous"), **wide)
    if v.sampled_hinf_dense is not None:
        ax.plot(yd, _finite(v.sampled_hinf_dense), color="tab:green", lw=style.lw(1.2), ls="--",
                label=L("sampled-data (held f)", "sampled"))
        curves.append(_finite(v.sampled_hinf_dense))
    for metric, lab, ls in (("hinf", L("continuous, worst plant sample", "worst, cont."), "--"),
                            ("sampled_hinf", L("sampled-data, worst plant sample", "worst, sampled"), ":")):
        w = _worst_curve(v, metric)
        if w is not None:
            ax.plot(yd, _finite(w), label=lab, **(worst | dict(ls=ls)))
            curves.append(_finite(w))
    ax.axhline(d.lam, color="tab:red", lw=style.lw(1.2), ls="--", label=f"lambda = {d.lam:g}")
    top = max(d.lam, float(np.nanmax(np.concatenate([np.ravel(c) for c in curves]))))
    ax.set_ylim(0.0, 1.15 * top)
    _panel_title(ax, "b", "l2 gain f -> z (H-infinity norm)", style, "l2 gain f -> z")
    ax.set_ylabel(_label("gain", units_of(Verification, "hinf_dense")))

    ax = ax_decay  # decay rate of the slowest mode: continuous, sampled-data, rig
    ax.plot(yd, v.spectral_abscissa_dense, color="tab:blue", label=L("continuous: max Re(pole)", "continuous"),
            **wide)
    if v.sampled_decay_dense is not None and v.rig_decay_dense is not None:
        ax.plot(yd, v.sampled_decay_dense, color="tab:green", lw=style.lw(1.2), ls="--",
                label=L("sampled-data: ln|z|/T", "sampled"))
        ax.plot(yd, v.rig_decay_dense, color="tab:orange", lw=style.lw(1.2), label=L("self-sensed rig: ln|z|/T", "rig"))
        if v.rig_true_feedback_decay_dense is not None:
            ax.plot(yd, v.rig_true_feedback_decay_dense, color="tab:brown", lw=style.lw(1.0), ls=":",
                    label=L("rig fed the true y (diagnosis)", "rig, true y"))
        if np.isfinite(v.decay_limit_per_s):
            ax.axhline(v.decay_limit_per_s, color="tab:red", lw=style.lw(1.2), ls="--",
                       label=f"limit {v.decay_limit_per_s:.3g} 1/s")
    for metric, lab, ls in (("sampled_decay", L("sampled-data, worst plant sample", "worst, sampled"), "--"),
                            ("rig_decay", L("rig, worst plant sample", "worst, rig"), ":")):
        w = _worst_curve(v, metric)
        if w is not None:
            ax.plot(yd, w, label=lab, **(worst | dict(ls=ls)))
    ax.axhline(0.0, color="k", lw=0.9)
    ax.set_ylim(*_limits([ln.get_ydata() for ln in ax.get_lines()] + [[0.0]], pad=0.1))
    _panel_title(ax, "c", "Decay rate of the slowest mode (continuous equivalent)", style, "slowest decay")
    ax.set_ylabel(_label("decay rate", units_of(Verification, "spectral_abscissa_dense")))

    ax = ax_poles
    re = v.poles_dense.real
    sc = None
    for j in range(re.shape[1]):
        sc = ax.scatter(yd, re[:, j], c=np.abs(v.poles_dense.imag[:, j]), s=1.5 if style.paper else 4, cmap="plasma",
                        vmin=0.0, vmax=max(float(np.abs(v.poles_dense.imag).max()), 1e-9), rasterized=style.paper)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.axhline(0.0, color="k", lw=0.9)
    fig.colorbar(sc, ax=ax, label=_label("|Im(pole)|", POLE_IMAG_UNITS), pad=0.02, fraction=0.08)
    _panel_title(ax, "d", f"Frozen continuous closed-loop poles (15), (18) ({re.shape[1]} per point)", style,
                 "closed-loop poles")
    ax.set_ylabel(_label("Re(pole)", units_of(Verification, "spectral_abscissa_dense")))

    ax = ax_noise  # the noise check
    if v.u_noise_rms_dense is not None:
        ax.plot(yd, _finite(v.u_noise_rms_dense) / v.u_range_kV2, color="tab:orange", lw=lw,
                label=L("rig: noise RMS of u / actuation range", "rig"))
        w = _worst_curve(v, "u_noise_fraction")
        if w is not None:
            ax.plot(yd, _finite(w), label=L("worst plant sample", "worst sample"), **worst)
        lim = _check_limit(v, Kind.RIG_NOISE)
        if lim is not None:
            ax.axhline(lim, color="tab:red", lw=style.lw(1.2), ls="--", label=f"limit {lim:g}")
        ax.set_ylim(bottom=0.0)
    _panel_title(ax, "e", "Measurement noise through the loop: u", style, "noise of u")
    ax.set_ylabel("RMS of u / range [-]")

    ax = ax_sense
    if v.sensing_noise_rms_dense is not None and v.sensing_error_rms_dense is not None:
        ax.plot(yd, v.sensing_noise_rms_dense * UM_PER_MM, color="tab:blue", lw=style.lw(1.2),
                label=L("y_raw noise, static actuator (measured)", "y_raw noise"))
        ax.plot(yd, _finite(v.sensing_error_rms_dense) * UM_PER_MM, color="tab:orange", lw=style.lw(1.2),
                label=L("y_hat - y in the rig loop (predicted)", "loop error"))
        ax.set_ylim(bottom=0.0)
    _panel_title(ax, "f", "Self-sensing: noise and loop error", style, "self-sensing")
    ax.set_ylabel("RMS [µm]")
    _operating_point_panels(v, ax_op, worst, style)
    op_label = _label(L("desired displacement y*(f)", "y*"), units_of(Verification, "op_y_star_mm"))
    for ax in axs.ravel():
        ax.grid(alpha=0.3)
        if ax in ax_op:
            if not style.single or ax is ax_op[-1]:
                ax.set_xlabel(op_label)
        elif not style.single or ax is ax_sense:
            ax.set_xlabel(ylab)
        if ax is ax_poles:
            continue
        if style.single:
            _legend_right(ax, ordered=False)
        elif style.paper:
            _legend_below(ax, ncol=2, ordered=False)
        elif ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", frameon=False)
    return _save(fig, path, style)


def _frequency_figure(d: Design, fr: FrequencyResponse, spec_name: str, path: Path, style: FigureStyle) -> Path:
    """|T_fz| against lambda, and the achieved stiffness |f / y| against the desired one, over
    frequency at the frozen points of ``Design.frequency``."""
    fig = _figure(style, (12.5, 5.0), 3.0, 5.6)
    ax0, ax1 = fig.subplots(2, 1) if style.single else fig.subplots(1, 2)
    if not style.paper:
        fig.suptitle(f"{spec_name}: frozen closed loop (15), (18) at fixed p = y, "
                     f"{'K' if d.K is not None else 'candidate gain (FAILED verification)'}", fontsize=10)
    w = fr.omega_rad_per_s
    cmap = plt.get_cmap("viridis")
    n = fr.y_mm.size
    colors = [cmap(0.9 * k / max(n - 1, 1)) for k in range(n)]
    lw = style.lw(1.3)
    for k, y in enumerate(fr.y_mm):
        ax0.loglog(w, fr.T_fz_mag[k], color=colors[k], lw=lw, label=f"y = {y:.3g} mm")
        ax1.loglog(w, fr.stiffness_N_per_mm[k], color=colors[k], lw=lw, label=f"y = {y:.3g} mm")
    ax0.axhline(d.lam, color="tab:red", lw=style.lw(1.2), ls="--", label=f"lambda = {d.lam:g} (bound (24))")
    kd = fr.desired_stiffness_N_per_mm
    if np.allclose(kd, kd[:1], rtol=SAME_CURVE_RTOL):
        ax1.loglog(w, kd[0], color="k", lw=style.lw(1.6), ls="--",
                   label=style.label(f"desired ({d.statics.profile_kind})", "desired"))
    else:
        for k in range(n):
            ax1.loglog(w, kd[k], color=colors[k], lw=style.lw(1.0), ls="--",
                       label=style.label("desired (dashed, same y)", "desired (dashed)") if k == 0 else None)
    ax0.set_ylim(top=1.6 * max(d.lam, float(np.nanmax(fr.T_fz_mag))))
    lo, hi = np.nanmin(np.concatenate([fr.stiffness_N_per_mm.ravel(), kd.ravel()])), \
        np.nanmax(fr.stiffness_N_per_mm)
    ax1.set_ylim(0.5 * lo, 3.0 * max(hi, float(np.nanmax(kd[:, 0]))))
    _panel_title(ax0, "a", "|T_fz(jω)|: force to shaped error z", style, "|T_fz(jω)|")
    _panel_title(ax1, "b", "Stiffness |f / y|(jω): achieved (solid), desired (dashed)", style, "stiffness |f/y|")
    ax0.set_ylabel(_label("|T_fz|", units_of(FrequencyResponse, "T_fz_mag")))
    ax1.set_ylabel(_label("|f / y|", units_of(FrequencyResponse, "stiffness_N_per_mm")))
    for ax in (ax0, ax1):
        ax.set_xlabel(_label("angular frequency ω", units_of(FrequencyResponse, "omega_rad_per_s")))
        ax.set_xlim(w[0], w[-1])
        ax.grid(alpha=0.3, which="both")
    if style.paper:
        _figure_legend(fig, (ax0, ax1), style, ncol=3 if style.single else 4)
    else:
        _legend_below(ax0, ncol=3)
        _legend_below(ax1, ncol=3)
    return _save(fig, path, style)


# ---------------------------------------------------------------------------------------------
# Simulation figures
# ---------------------------------------------------------------------------------------------
def simulation_figures(design: Design, runs: dict[str, Trace], metrics: dict[str, Metrics], spec_name: str,
                       out_dir: str | Path, style: FigureStyle | None = None) -> list[Path]:
    """Write ``run_<spec>`` (Figs. 8-10 layout) and ``sensing_<spec>``; return their paths.

    Parameters
    ----------
    design : Design
        The design the runs used (``TracesFile.design``): static curves, desired profile, v_max.
    runs, metrics : dict mode -> Trace, Metrics
        All runs go into the same figures (ideal red, rig blue).
    spec_name : str
    out_dir : directory (created)
    style : FigureStyle (default: screen-sized PNG)
    """
    style = style or FigureStyle()
    out = Path(out_dir)
    items = list(runs.items())
    with plt.rc_context(style.rc()):
        return [_run_figure(design, items, metrics, spec_name, out / style.name(f"run_{spec_name}"), style),
                _sensing_figure(design, items, metrics, spec_name, out / style.name(f"sensing_{spec_name}"), style)]


def _metric_text(metrics: dict[str, Metrics], key: str, scale: float, fmt: str) -> str:
    return ", ".join(f"{m} {getattr(x, key) * scale:{fmt}}" for m, x in metrics.items())


def _force_of(run: Trace) -> np.ndarray:
    """The force drawn in the force and trajectory panels: the load-cell force f_meas (in ideal mode
    it is the reference, which acts on the DEA unchanged)."""
    return _signal(run, "f_meas")


def _run_panels(axes, design: Design, runs: list[tuple[str, Trace]], metrics: dict[str, Metrics],
                style: FigureStyle, titles: bool = True, xlabels: bool = True,
                letters: tuple[str | None, ...] = ("a", "b", "c", "d")) -> None:
    """The four panels of Figs. 8-10 into ``axes`` (force, displacement, interaction error,
    force-displacement trajectory).  Every legend entry is something drawn and visible."""
    d = design.statics
    n = len(runs)
    ax_f, ax_y, ax_e, ax_fy = axes
    first = runs[0][1] if runs else None
    un = first.units if first is not None else {}
    tlab = _label("time t", units_of(Trace, "time_s"))
    lw = style.lw(0.9)
    for ax in (ax_f, ax_y, ax_e):
        _shade_warmup(ax, metrics, label=style.label("warm-up (not in the metrics)", "warm-up") if ax is ax_f else None)

    # (a) reference force and the load-cell force where it is not the reference itself
    if first is not None:
        _plot_t(ax_f, first, "f_ref", style, color="k", lw=style.lw(1.2), ls="--", zorder=10,
                label=style.label("reference f_ref / desired y*", "reference / desired"))
    for k, (mode, run) in enumerate(runs):
        if np.array_equal(run.signals["f_meas"], run.signals["f_ref"]):
            continue  # ideal mode measures the reference itself: a second copy would hide under it
        _plot_t(ax_f, run, "f_meas", style, color=_mode_color(mode, k), lw=style.lw(0.8), zorder=_z(k, n),
                label=_mode_label(mode, run, style))
    ax_f.set_ylim(*_run_limits(runs, ("f_ref", "f_meas")))

    # (b) displacement: true, self-sensed (rig), desired
    _plot_displacements(ax_y, runs, style, lw)
    star = next((r for _, r in runs if not _has_sensing(r)), first)  # y* from f_dea: cleanest where exact
    if star is not None:
        _plot_t(ax_y, star, "y_star", style, color="k", lw=style.lw(1.0), ls="--", zorder=10,
                label=style.label("reference f_ref / desired y*", "reference / desired"))
    ax_y.set_ylim(*_run_limits(runs, ("y", "y_hat", "y_star")))

    # (c) interaction error against the force on the DEA, in um
    for k, (mode, run) in enumerate(runs):
        _plot_t(ax_e, run, "e_i_true", style, scale=UM_PER_MM, color=_mode_color(mode, k), lw=lw, zorder=_z(k, n),
                label=_mode_label(mode, run, style))
    ax_e.axhline(0.0, color="k", lw=0.6)
    ax_e.set_ylim(*_run_limits(runs, (lambda r: _signal(r, "e_i_true", UM_PER_MM),)))

    # (d) force-displacement trajectory (the force of panel (a)) over the achievable region (Fig. 3)
    xlim = _run_limits(runs, ("y", "y_star"), pad=0.15, floor=0.5)
    ylim = _run_limits(runs, (_force_of,), pad=0.15, floor=0.005)
    _static_region(ax_fy, d, style, (xlim[0] - 0.5, xlim[1] + 0.5),
                   desired=style.label(f"desired ({d.profile_kind})", "reference / desired"))
    for k, (mode, run) in enumerate(runs):
        s = _stride(run.time_s.size, 4 * style.line_points)
        ax_fy.plot(np.asarray(run.signals["y"])[s], _force_of(run)[s], color=_mode_color(mode, k),
                   lw=style.lw(0.8), zorder=_z(k, n), label=_mode_label(mode, run, style))
    ax_fy.set_xlim(*xlim)
    ax_fy.set_ylim(*ylim)

    force_unit, y_unit = un.get("f_meas", "N"), un.get("y", "mm")
    rms = _metric_text(metrics, "rms_e_i_mm", UM_PER_MM, ".3g")
    if titles:
        _panel_title(ax_f, letters[0], "Reference and load-cell force", style, "force")
        _panel_title(ax_y, letters[1], "Displacement: true, self-sensed and desired", style, "displacement")
        _panel_title(ax_e, letters[2], "Interaction error y - y*(f on the DEA) (11)" + (f"; RMS [µm]: {rms}"
                                                                                         if rms else ""),
                     style, "interaction error")
        _panel_title(ax_fy, letters[3], "Force-displacement trajectory (load-cell force)", style, "trajectory")
    ax_f.set_ylabel(_label(style.label("force f_ref, f_meas", "force"), force_unit))
    ax_y.set_ylabel(_label(style.label("displacement y", "y"), y_unit))
    ax_e.set_ylabel(_label(style.label("interaction error e_i", "e_i"), "µm"))
    ax_fy.set_ylabel(_label(style.label("load-cell force f_meas", "force"), force_unit))
    if xlabels:
        for ax in (ax_f, ax_y, ax_e):
            ax.set_xlabel(tlab)
        ax_fy.set_xlabel(_label(style.label("displacement y", "y"), y_unit))
    for ax in axes:
        ax.grid(alpha=0.3)
    for ax in (ax_f, ax_y, ax_e):
        _mark_stops(ax, runs, style)


def _run_figure(design: Design, runs: list[tuple[str, Trace]], metrics: dict[str, Metrics], spec_name: str,
                path: Path, style: FigureStyle) -> Path:
    d = design.statics
    fig = _figure(style, (14, 10), 4.9, 4.6)
    axs = fig.subplots(2, 2)
    _run_panels(axs.ravel(), design, runs, metrics, style)
    if style.paper:
        _figure_legend(fig, axs.ravel(), style)
    else:
        head = (f"{spec_name}: interaction control, {d.profile_kind} profile (k* = {d.k_star_N_per_mm:g} N/mm, "
                f"y0* = {d.y0_star_mm:g} mm); "
                + ", ".join(_mode_label(m, r, style) for m, r in runs))
        fig.suptitle("\n".join([head] + _truth_notes(runs) + _stop_notes(runs)), fontsize=10)
        for ax in axs.ravel()[:3]:
            _legend_below(ax)
        _legend_below(axs[1, 1], ncol=3)
    return _save(fig, path, style)


def _sensing_figure(design: Design, runs: list[tuple[str, Trace]], metrics: dict[str, Metrics], spec_name: str,
                    path: Path, style: FigureStyle) -> Path:
    d = design.statics
    n = len(runs)
    un = runs[0][1].units if runs else {}
    fig = _figure(style, (13, 11), 6.2, 6.8)
    axs = fig.subplots(4, 1, sharex=True)
    if not style.paper:
        fig.suptitle("\n".join([f"{spec_name}: self-sensing and voltage"] + _truth_notes(runs) + _stop_notes(runs)),
                     fontsize=10)
    for ax in axs:
        _shade_warmup(ax, metrics, label="warm-up" if ax is axs[0] else None)
    sensed = [(m, r) for m, r in runs if _has_sensing(r)]
    lw = style.lw(0.9)

    ax = axs[0]
    _plot_displacements(ax, runs, style, lw)
    ax.set_ylim(*_run_limits(runs, ("y", "y_hat")))
    _panel_title(ax, "a", "True and self-sensed displacement", style, "displacement")
    ax.set_ylabel(_label("y", un.get("y")))

    ax = axs[1]  # only runs that self-sensed: in ideal mode y_hat is y and the error is zero by definition
    for k, (mode, run) in enumerate(runs):
        if (mode, run) not in sensed:
            continue
        t, e = _envelope(run.time_s, (_signal(run, "y_hat") - _signal(run, "y")) * UM_PER_MM, style.line_points)
        ax.plot(t, e, color=_mode_color(mode, k), lw=style.lw(0.7), zorder=_z(k, n),
                label=_mode_label(mode, run, style))
    ax.axhline(0.0, color="k", lw=0.6)
    if sensed:
        ax.set_ylim(*_run_limits(sensed, (lambda r: (_signal(r, "y_hat") - _signal(r, "y")) * UM_PER_MM,), floor=1.0))
        srms = ", ".join(f"{m} {metrics[m].sensing_rms_mm * UM_PER_MM:.3g}" for m, _ in sensed if m in metrics)
    else:
        ax.text(0.5, 0.5, "no self-sensing in these runs (ideal mode feeds back the true y)", ha="center",
                va="center", transform=ax.transAxes)
        srms = ""
    _panel_title(ax, "b", "Self-sensing error y_hat - y" + (f"; RMS [µm]: {srms}" if srms else ""), style,
                 "sensing error")
    ax.set_ylabel(_label("y_hat - y", "µm"))

    ax = axs[2]  # only the RLS estimate of runs that self-sensed (ideal mode's Ce_hat is a placeholder)
    for k, (mode, run) in enumerate(runs):
        if (mode, run) not in sensed:
            continue
        _plot_t(ax, run, "Ce_hat", style, color=_mode_color(mode, k), lw=style.lw(2.6), alpha=0.5, zorder=2,
                label=style.label(f"Ce_hat (RLS (34)), {mode}", "Ce_hat (RLS)"))
        t, c = _envelope(run.time_s, np.interp(_signal(run, "y"), d.y_mm, d.Ce_nF), style.line_points)  # stored Ce(y)
        ax.plot(t, c, color="k", lw=style.lw(1.0), ls="--", zorder=10,
                label=style.label(f"plant Ce(y) at the true y, {mode}", "Ce(y), true y"))
    if sensed:
        ax.set_ylim(*_run_limits(sensed, ("Ce_hat",)))
    else:
        ax.text(0.5, 0.5, "no capacitance estimate in these runs", ha="center", va="center", transform=ax.transAxes)
    _panel_title(ax, "c", "Estimated capacitance", style, "capacitance")
    ax.set_ylabel(_label("Ce", un.get("Ce_hat", units_of(Statics, "Ce_nF"))))

    ax = axs[3]
    for k, (mode, run) in enumerate(runs):
        c = _mode_color(mode, k)
        if _has_sensing(run):  # with the probe on it; in ideal mode v_dea is v_cmd
            _plot_t(ax, run, "v_dea", style, color=c, lw=style.lw(0.5), alpha=0.35, zorder=2,
                    label=style.label(f"v_dea (at the DEA, with the probe), {mode}", "v_dea (with the probe)"))
        _plot_t(ax, run, "v_cmd", style, color=c, lw=style.lw(1.1), zorder=_z(k, n),
                label=style.label(f"v_cmd (commanded), {mode}", _mode_label(mode, run, style)))
    ax.axhline(d.v_max_kV, color="k", lw=style.lw(1.0), ls="--", label=f"v_max = {d.v_max_kV:g} kV")
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]), top=1.08 * d.v_max_kV)
    _panel_title(ax, "d", "Voltage", style, "voltage")
    ax.set_ylabel(_label("voltage", un.get("v_cmd")))
    ax.set_xlabel(_label("time t", units_of(Trace, "time_s")))
    for ax in axs:
        _mark_stops(ax, runs, style)
        ax.grid(alpha=0.3)
    if style.paper:
        _figure_legend(fig, axs, style, ncol=2 if style.single else 4)
    else:
        for ax in axs:
            _legend_right(ax)
    return _save(fig, path, style)


# ---------------------------------------------------------------------------------------------
# Several experiments in one figure (the paper's Fig. 8 (a)-(d))
# ---------------------------------------------------------------------------------------------
def _profile_text(design: Design) -> str:
    """The desired behaviour in a few words: 'linear, k* = 0.013 N/mm', 'msd, k* = 0.1 N/mm, tau = 2 s,
    delta = 0.7' (tau and delta from the stored m*, b*: m* = k* tau^2, b* = 2 delta sqrt(k* m*))."""
    s = design.statics
    text = f"{s.profile_kind}, k* = {s.k_star_N_per_mm:g} N/mm"
    p = design.profile
    if p is not None and p.kind == "msd" and p.m_star_N_s2_per_mm > 0:
        tau = np.sqrt(p.m_star_N_s2_per_mm / p.k_star_N_per_mm)
        delta = p.b_star_N_s_per_mm / (2.0 * np.sqrt(p.k_star_N_per_mm * p.m_star_N_s2_per_mm))
        text += f", τ = {tau:.3g} s, δ = {delta:.2g}"
    elif p is not None and p.kind in ("softening", "stiffening"):
        text += f", \N{GREEK SMALL LETTER ALPHA} = {p.alpha_per_mm:g} 1/mm"
    return text


def composite_figure(items: list[tuple[str, Design, dict[str, Trace], dict[str, Metrics]]], path: str | Path,
                     style: FigureStyle | None = None) -> Path:
    """One figure of several experiments, one block of the four run panels each, like Fig. 8 (a)-(d).

    Parameters
    ----------
    items : [(label, design, runs, metrics), ...]
        Each experiment as :func:`simulation_figures` takes it, in the order of the blocks; the
        label (the experiment's name, its force input) heads the block.
    path : file to write (its format is ``style.fmt``)
    style : FigureStyle (default: double column, the width a four-experiment figure needs)

    Notes
    -----
    Blocks are rows of four panels (two rows of two at single-column width), labelled (a), (b),
    ... with the experiment's name and profile; one legend for the whole figure.
    """
    style = style or FigureStyle(size="double")
    n = len(items)
    per = 2 if style.single else 1  # panel rows per experiment
    row_in = {"single": 2.45, "double": 1.55, "screen": 3.3}[style.size]
    with plt.rc_context(style.rc()):
        fig = _figure(style, (16, row_in * n + 0.8), row_in * n + 0.5, row_in * n + 0.6)
        subs = np.atleast_1d(fig.subfigures(n, 1))
        all_axes = []
        panel_style = style if style.paper else FigureStyle(size="double", fmt=style.fmt)  # short labels
        for k, ((name, design, runs, metrics), sub) in enumerate(zip(items, subs)):
            axs = np.atleast_1d(sub.subplots(2, 2) if per == 2 else sub.subplots(1, 4)).ravel()
            sub.suptitle(f"({chr(ord('a') + k)}) {name}, {_profile_text(design)}", x=0.01, ha="left",
                         fontsize=PAPER_FONT_PT if style.single else PAPER_TITLE_PT if style.paper else SCREEN_FONT_PT + 1)
            _run_panels(axs, design, list(runs.items()), metrics, panel_style, titles=k == 0,
                        xlabels=(k == n - 1) or per == 2, letters=(None,) * 4)
            all_axes += list(axs)
        _figure_legend(fig, all_axes, style, ncol=2 if style.single else 4)
        return _save(fig, Path(path), style)


# ---------------------------------------------------------------------------------------------
# Studies (dea-ic montecarlo, dea-ic sweep): from the study's table
# ---------------------------------------------------------------------------------------------
STUDY_METRICS = ("rms_e_i_mm", "peak_e_i_mm", "settling_max_s", "sensing_rms_mm", "saturation_share", "peak_v_kV")
"""Metrics drawn per study (columns of the study table)."""

OUTCOME_COLORS = {"completed": "tab:green", "saturated": "tab:orange", "left_domain": "tab:red",
                  "diverged": "tab:purple", "design_failed": "0.5", "error": "black"}

STUDY_STYLE = FigureStyle()
"""Study figures are screen-size PNGs (they are looked at, not printed)."""

_UNIT_SUFFIXES = (("_mm", "mm"), ("_s", "s"), ("_kV", "kV"), ("_share", "-"))


def _column_label(name: str) -> str:
    """'rms_e_i_mm' -> 'rms e_i [mm]'; a spec key keeps its last part with its unit suffix."""
    short = name.rsplit(".", 1)[-1]
    for suffix, unit in _UNIT_SUFFIXES:
        if short.endswith(suffix):
            return _label(short[: -len(suffix)].replace("_", " ") if suffix != "_share" else short.replace("_", " "),
                          unit)
    return short


def study_figures(cols: dict[str, list], params: list[str], kind: str, title: str, out_dir: str | Path) -> list[Path]:
    """study_distributions.png (histogram of each metric, per mode) and, for every varied
    parameter, study_vs_<parameter>.png (each metric against it, coloured by outcome)."""
    out_dir = Path(out_dir)
    modes = list(dict.fromkeys(cols["mode"]))
    outcome = np.array(cols["outcome"], dtype=object)
    mode_col = np.array(cols["mode"], dtype=object)
    paths = []
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for ax, name in zip(axes.ravel(), STUDY_METRICS):
        vals = np.array(cols[name], dtype=float)
        for k, mode in enumerate(modes):
            v = vals[(mode_col == mode) & np.isfinite(vals)]
            if v.size:
                ax.hist(v, bins=min(30, max(5, v.size // 4)), alpha=0.6, color=_mode_color(mode, k), label=mode)
        never = int(np.sum(np.isinf(vals))) if name == "settling_max_s" else 0
        ax.set_xlabel(_column_label(name) + (f" ({never} runs never settled)" if never else ""))
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    axes.ravel()[0].legend(fontsize=8)
    counts = ", ".join(f"{o} {int((outcome == o).sum())}" for o in OUTCOME_COLORS if (outcome == o).any())
    fig.suptitle(textwrap.fill(f"{title}: metric distributions ({len(outcome)} runs: {counts})", TITLE_WRAP_CHARS))
    paths.append(_save(fig, out_dir / "study_distributions.png", STUDY_STYLE))
    for p in params:
        x = np.array([float(v) if v is not None and not isinstance(v, str) else np.nan for v in cols[p]], dtype=float)
        categorical = not np.isfinite(x).any()
        if categorical:  # a sweep over words (profile.kind): categories on the axis
            cats = list(dict.fromkeys(str(v) for v in cols[p]))
            x = np.array([cats.index(str(v)) for v in cols[p]], dtype=float)
        fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
        for ax, name in zip(axes.ravel(), STUDY_METRICS):
            vals = np.array(cols[name], dtype=float)
            for k, mode in enumerate(modes):
                for o, color in OUTCOME_COLORS.items():
                    sel = (mode_col == mode) & (outcome == o) & np.isfinite(vals)
                    if sel.any():
                        ax.scatter(x[sel], vals[sel], s=14, color=color, marker="o" if k == 0 else "^",
                                   alpha=0.8, label=f"{mode}: {o}")
            ax.set_xlabel(_column_label(p) if not categorical else p.rsplit(".", 1)[-1])
            ax.set_ylabel(_column_label(name))
            if categorical:
                ax.set_xticks(range(len(cats)), cats)
            ax.grid(alpha=0.3)
        handles, labels = axes.ravel()[0].get_legend_handles_labels()
        if handles:
            fig.legend(handles, labels, loc="outside lower center", ncol=min(6, len(labels)), fontsize=8)
        fig.suptitle(textwrap.fill(f"{title}: metrics against {p} (colour: outcome; settling 'never' and failed "
                                   f"runs without the metric are not drawn)", TITLE_WRAP_CHARS))
        safe = p.replace(".", "_").replace("/", "_")
        paths.append(_save(fig, out_dir / f"study_vs_{safe}.png", STUDY_STYLE))
    return paths
