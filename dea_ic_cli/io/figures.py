"""PNG figures from stored results.  The only module that imports matplotlib.

Every figure is drawn from the core objects read back from the results files (a
:class:`~dea_ic_cli.design.synthesis.Design` with its statics and verification, the runs'
:class:`~dea_ic_cli.sim.trace.Trace` and :class:`~dea_ic_cli.sim.trace.Metrics`): nothing here
designs, verifies or simulates, and axis units come from the fields' declared units.  Layouts follow the paper: the static
characteristics of Fig. 2(d) and the achievable region of Fig. 3, the capacitance of Fig. 5,
and the four-panel runs of Figs. 8-10 (simulation red, experiment blue; here the ideal run is
red and the emulated rig run blue).  PNGs are written atomically (temporary file + rename).
"""

from __future__ import annotations

import logging
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from ..declare import units_of
from ..design.synthesis import Design
from ..design.verify import Verification
from ..model.statics import Statics
from ..sim.trace import Metrics, RunStatus, Trace
from ..workspace import atomic_output, write_error

log = logging.getLogger(__name__)

DPI = 130
MAX_LINE_POINTS = 6000
"""Time traces are reduced to at most this many (min, max) pairs per line before plotting; the
envelope keeps peaks and noise bands (plain striding would alias the 1 kHz probe)."""

MODE_STYLE = {"ideal": dict(color="tab:red", label="ideal (simulation)"),
              "rig": dict(color="tab:blue", label="rig (emulated experiment)")}
OTHER_COLORS = ("tab:green", "tab:purple", "tab:brown")
TITLE_WRAP_CHARS = 160
WARMUP_COLOR = "0.92"
REGION_COLOR = "0.85"
WORST_COLOR = "tab:purple"
"""The worst-case plant sample of the uncertainty section, in every design figure."""
POLE_IMAG_UNITS = "rad/s"
"""Imaginary parts of the poles (Verification.poles_dense declares '1/s (real part), rad/s (imaginary part)')."""


# ---------------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------------
def _label(text: str, unit: str | None) -> str:
    return f"{text} [{unit}]" if unit else text


def _save(fig, path: Path) -> Path:
    try:
        with atomic_output(path) as tmp:
            try:
                fig.savefig(tmp, format="png", dpi=DPI)
            except OSError as exc:  # full disk, read-only folder, ...: one line, exit 8
                raise write_error(path, exc) from None
    finally:
        plt.close(fig)
    log.info("wrote %s", path)
    return path


def _mode_style(mode: str, k: int) -> dict:
    return dict(MODE_STYLE.get(mode, dict(color=OTHER_COLORS[k % len(OTHER_COLORS)], label=mode)))


def _run_label(mode: str, run: Trace, k: int) -> str:
    lab = _mode_style(mode, k)["label"]
    return lab if _completed(run) else f"{lab}, {run.status}"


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


def _stride(n: int, n_max: int = 4 * MAX_LINE_POINTS) -> slice:
    return slice(None, None, max(1, n // n_max))


def _plot_t(ax, run: Trace, name: str, **kw):
    t, x = _envelope(run.time_s, np.asarray(run.signals[name], dtype=float))
    return ax.plot(t, x, **kw)


def _shade_warmup(ax, metrics: dict[str, Metrics]) -> None:
    w = max((m.warmup_s for m in metrics.values()), default=0.0)
    if w > 0:
        ax.axvspan(0.0, w, color=WARMUP_COLOR, zorder=0, lw=0)


def _domain_lines(ax, d: Design, label: bool = True) -> None:
    lo, hi = d.y_domain_mm
    for k, y in enumerate((lo, hi)):
        ax.axvline(y, color="0.4", ls=":", lw=1.0, label="design domain" if label and k == 0 else None)


def _limits(values, pad: float = 0.08, floor: float = 0.0) -> tuple[float, float]:
    v = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in values])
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


def _mark_stops(ax, runs) -> None:
    """A vertical line where an aborted run stopped."""
    for k, (mode, run) in enumerate(runs):
        if not _completed(run) and run.time_s.size:
            ax.axvline(run.time_s[-1], color=_mode_style(mode, k)["color"], lw=1.0, ls=(0, (1, 2)),
                       label=f"{mode} stopped ({run.status})")


def _stop_notes(runs) -> list[str]:
    return [ln for mode, r in runs if not _completed(r) and r.message
            for ln in textwrap.wrap(f"{mode}: {r.message}", TITLE_WRAP_CHARS)]


def _static_region(ax, d: Statics, y_range: tuple[float, float] | None = None) -> None:
    """Achievable region between the 0 V and v_max static curves (Fig. 3) and the desired profile."""
    y = d.y_mm
    sel = slice(None) if y_range is None else (y >= y_range[0]) & (y <= y_range[1])
    ax.fill_between(y[sel], d.f_eq_0V_N[sel], d.f_eq_vmax_N[sel], color=REGION_COLOR, lw=0,
                    label=f"achievable (0 to {d.v_max_kV:g} kV)")
    ax.plot(y[sel], d.f_eq_0V_N[sel], color="0.25", lw=1.1, ls=":", label="DEA at 0 kV")
    ax.plot(y[sel], d.f_eq_vmax_N[sel], color="0.25", lw=1.1, ls="-.", label=f"DEA at {d.v_max_kV:g} kV")
    ax.plot(y[sel], d.profile_f_N[sel], color="k", lw=1.6, ls="--", label=f"desired ({d.profile_kind})")


# ---------------------------------------------------------------------------------------------
# Design figures
# ---------------------------------------------------------------------------------------------
def design_figures(design: Design, spec_name: str, out_dir: str | Path) -> list[Path]:
    """Write the design figures of one stored design; return their paths.

    Parameters
    ----------
    design : Design
        ``DesignFile.design`` from :func:`~dea_ic_cli.io.hdf5.read_design` (statics included).
    spec_name : str
        For the titles.
    out_dir : directory (created)

    Returns
    -------
    [statics.png, capacitance.png] and verification.png when the design was verified.
    """
    out = Path(out_dir)
    paths = [_statics_figure(design, spec_name, out / "statics.png"),
             _capacitance_figure(design, spec_name, out / "capacitance.png")]
    if design.verification is not None:
        paths.append(_verification_figure(design, design.verification, spec_name, out / "verification.png"))
    return paths


def _design_title(d: Design, spec_name: str, extra: str = "") -> str:
    """Spec name, status and K on the first line (+ ``extra``), then the advice and warnings, wrapped."""
    head = f"{spec_name}: {d.status}"
    gain = d.K if d.K is not None else d.K_candidate
    if gain is not None:
        units = d.K_element_units if len(d.K_element_units) == gain.size else ("",) * gain.size
        name = "K" if d.K is not None else "candidate gain (failed verification)"
        head += f", {name} = [" + ", ".join(f"{k:.4g} {un}".rstrip() for k, un in zip(gain, units)) + "]"
    head += extra
    notes = ([f"advice: {d.advice}"] if d.advice else []) + [f"warning: {w}" for w in d.warnings]
    lines = [ln for note in notes for ln in textwrap.wrap(note, TITLE_WRAP_CHARS)]
    return "\n".join([head] + lines)


def _statics_figure(d: Design, spec_name: str, path: Path) -> Path:
    s = d.statics
    y = s.y_mm
    ylab = _label("displacement y", units_of(Statics, "y_mm"))
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.2), layout="constrained")
    fig.suptitle(_design_title(d, spec_name), fontsize=10)

    # (a) Fig. 2(d): f_eq(y, v) for several voltages, zero-force equilibria, unstable band
    cmap = plt.get_cmap("viridis")
    nv = s.curve_v_kV.size
    for k, (v, f) in enumerate(zip(s.curve_v_kV, s.curve_f_eq_N)):
        ax0.plot(y, f, color=cmap(k / max(nv - 1, 1)), lw=1.4, label=f"{v:g} kV")
    ax0.axhline(0.0, color="k", lw=0.7)
    for band in s.unstable_band_0V_mm:
        ax0.axvspan(*band, color="tab:red", alpha=0.10, lw=0)
    for band in s.unstable_band_vmax_mm:
        ax0.axvspan(*band, fill=False, hatch="//", edgecolor="tab:red", alpha=0.35, lw=0)
    st = s.equilibria_f0_stable.astype(bool)
    ax0.plot(s.equilibria_f0_y_mm[st], np.zeros(st.sum()), "o", color="k", ms=6, zorder=5)
    ax0.plot(s.equilibria_f0_y_mm[~st], np.zeros((~st).sum()), "o", mfc="white", mec="k", ms=6, zorder=5)
    _domain_lines(ax0, d, label=False)
    lo, hi = d.y_domain_mm
    inside = (y >= lo) & (y <= hi)
    ws = d.worst_statics
    if ws is not None:  # the worst-case plant sample of the uncertainty section, beside the nominal curves
        ax0.plot(ws.y_mm, ws.f_eq_0V_N, color=WORST_COLOR, lw=1.0, ls=":")
        ax0.plot(ws.y_mm, ws.f_eq_vmax_N, color=WORST_COLOR, lw=1.0, ls="-.")
        wst = ws.equilibria_f0_stable.astype(bool)
        ax0.plot(ws.equilibria_f0_y_mm[wst], np.zeros(wst.sum()), "d", color=WORST_COLOR, ms=5, zorder=6)
        ax0.plot(ws.equilibria_f0_y_mm[~wst], np.zeros((~wst).sum()), "d", mfc="white", mec=WORST_COLOR, ms=5,
                 zorder=6)
    ax0.set_ylim(*_limits([s.curve_f_eq_N[:, inside], [0.0]]))
    ax0.set_xlim(y[0], y[-1])
    handles, labels = ax0.get_legend_handles_labels()
    handles += [Line2D([], [], ls="", marker="o", color="k"), Line2D([], [], ls="", marker="o", mfc="white", mec="k"),
                plt.Rectangle((0, 0), 1, 1, color="tab:red", alpha=0.15),
                plt.Rectangle((0, 0), 1, 1, fill=False, hatch="//", edgecolor="tab:red", alpha=0.5),
                Line2D([], [], color="0.4", ls=":")]
    labels += ["stable equilibrium (f = 0)", "unstable equilibrium (f = 0)", "open-loop unstable (0 kV)",
               f"open-loop unstable ({s.v_max_kV:g} kV)", "design domain"]
    if ws is not None:
        handles += [Line2D([], [], color=WORST_COLOR, ls=":"), Line2D([], [], ls="", marker="d", color=WORST_COLOR)]
        labels += [f"worst-case plant sample, 0 / {s.v_max_kV:g} kV", "its equilibria (f = 0)"]
    ax0.legend(handles, labels, fontsize=8, ncol=2, loc="lower left")
    ax0.set_title("Static characteristics f_eq(y, v) (Fig. 2(d))")
    ax0.set_xlabel(ylab)
    ax0.set_ylabel(_label("external force f", units_of(Statics, "curve_f_eq_N")))
    ax0.grid(alpha=0.3)

    # (b) Fig. 3: achievable region, desired profile, force range of the experiment
    _static_region(ax1, s)
    r = s.region
    if r is not None:
        ins = r.inside.astype(bool)
        ax1.plot(r.y_star_mm[ins], r.f_N[ins], color="tab:green", lw=3.5, alpha=0.6,
                 label="profile over the force range (inside)")
        out = ~ins & np.isfinite(r.y_star_mm)
        if out.any():
            ax1.plot(r.y_star_mm[out], r.f_N[out], "x", color="tab:red", ms=4,
                     label="profile outside the achievable region")
        for k, f in enumerate((r.f_N.min(), r.f_N.max())):
            ax1.axhline(f, color="tab:green", lw=0.9, ls=(0, (4, 3)),
                        label="force range of the experiment" if k == 0 else None)
    if ws is not None:
        ax1.plot(ws.y_mm, ws.f_eq_0V_N, color=WORST_COLOR, lw=1.0, ls=":", label="worst-case plant sample at 0 kV")
        ax1.plot(ws.y_mm, ws.f_eq_vmax_N, color=WORST_COLOR, lw=1.0, ls="-.",
                 label=f"worst-case plant sample at {s.v_max_kV:g} kV")
        wr = ws.region
        if wr is not None:
            out_w = ~wr.inside.astype(bool) & np.isfinite(wr.y_star_mm)
            if out_w.any():
                ax1.plot(wr.y_star_mm[out_w], wr.f_N[out_w], "+", color=WORST_COLOR, ms=5,
                         label="outside the worst-case plant's region")
    if s.reachable_mm is not None:  # a bar along the bottom: the y-interval, not a force region
        ax1.axvspan(*s.reachable_mm, ymin=0.0, ymax=0.03, color="tab:orange", alpha=0.7, lw=0,
                    label="reachable static equilibria")
    _domain_lines(ax1, d)
    if r is not None:  # zoom on the forces the experiment applies
        ax1.set_ylim(*_limits([r.f_N, [0.0]], pad=0.6))
    else:
        ax1.set_ylim(*_limits([s.profile_f_N[inside], [0.0]], pad=0.25))
    ax1.set_xlim(max(y[0], lo - 0.5), min(y[-1], hi + 0.5))
    ax1.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    title = "Achievable region and desired profile (Fig. 3)"
    if ws is not None:
        title += "\nworst-case plant: " + d.worst_plant_label
    ax1.set_title(title, fontsize=9 if ws is not None else None)
    ax1.set_xlabel(ylab)
    ax1.set_ylabel(_label("external force f", units_of(Statics, "profile_f_N")))
    ax1.grid(alpha=0.3)
    return _save(fig, path)


def _capacitance_figure(d: Design, spec_name: str, path: Path) -> Path:
    s = d.statics
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    fig.suptitle(f"{spec_name}: electrical model of the {s.plant_kind} plant (RC circuit (33))")
    for ax, key, name in ((ax0, "Ce_nF", "capacitance Ce"), (ax1, "Re_kohm", "resistance Re")):
        ax.plot(s.y_mm, getattr(s, key), color="tab:blue", lw=1.6, label=f"{name}(y)")
        ax.axvspan(*d.y_domain_mm, color="tab:green", alpha=0.08, lw=0, label="design domain")
        ax.set_xlabel(_label("displacement y", units_of(Statics, "y_mm")))
        ax.set_ylabel(_label(name, units_of(Statics, key)))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    ax0.set_title("Equivalent capacitance (Fig. 5)")
    ax1.set_title("Equivalent series resistance")
    return _save(fig, path)


def _worst_curve(v: Verification, metric: str) -> np.ndarray | None:
    """Worst value over the plant samples per dense point for ``metric`` (None without uncertainty)."""
    if v.uncertain_worst_dense is None or v.uncertain_metric_names is None or metric not in v.uncertain_metric_names:
        return None
    return np.asarray(v.uncertain_worst_dense)[list(v.uncertain_metric_names).index(metric)]


def _finite(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(np.isfinite(x), x, np.nan)


def _check_limit(v: Verification, prefix: str) -> float | None:
    """The limit of the first check whose name starts with ``prefix``."""
    return next((c.limit for c in v.checks if c.name.startswith(prefix)), None)


def _verification_figure(d: Design, v: Verification, spec_name: str, path: Path) -> Path:
    yd = v.y_dense_mm
    ylab = _label("displacement y", units_of(Verification, "y_dense_mm"))
    fig, axs = plt.subplots(2, 3, figsize=(17, 8.5), layout="constrained")
    verdict = "passed" if v.passed else "FAILED"
    extra = f"; verification {verdict}"
    if v.uncertain_samples is not None:
        extra += (f"; dashed purple: worst of {v.uncertain_samples.shape[0]} plant samples (verified on samples, not "
                  f"proven for the box)")
    fig.suptitle(_design_title(d, spec_name, extra), fontsize=10)
    worst = dict(color=WORST_COLOR, lw=1.0, ls="--")

    ax = axs[0, 0]
    ax.plot(yd, v.lmi24_max_eig_dense, color="tab:blue", lw=1.4, label=f"dense grid ({yd.size} points)")
    ax.plot(d.y_grid_mm, v.lmi24_max_eig_grid, "o", color="tab:orange", ms=4, label=f"design grid ({d.y_grid_mm.size})")
    ax.axhline(0.0, color="k", lw=0.9, label="limit (< 0)")
    ax.set_title("LMI (24): largest eigenvalue")
    ax.set_xlabel(ylab)
    ax.set_ylabel(_label("max eig (24)", units_of(Verification, "lmi24_max_eig_dense")))

    ax = axs[0, 1]  # l2 gains: continuous and sampled-data, nominal and worst plant sample
    curves = [v.hinf_dense]
    ax.plot(yd, v.hinf_dense, color="tab:blue", lw=1.4, label="continuous, frozen")
    if v.sampled_hinf_dense is not None:
        ax.plot(yd, _finite(v.sampled_hinf_dense), color="tab:green", lw=1.2, label="sampled-data (held f)")
        curves.append(_finite(v.sampled_hinf_dense))
    for metric, lab, ls in (("hinf", "continuous, worst plant sample", "--"),
                            ("sampled_hinf", "sampled-data, worst plant sample", ":")):
        w = _worst_curve(v, metric)
        if w is not None:
            ax.plot(yd, _finite(w), label=lab, **(worst | dict(ls=ls)))
            curves.append(_finite(w))
    ax.axhline(d.lam, color="tab:red", lw=1.2, ls="--", label=f"lambda = {d.lam:g}")
    top = max(d.lam, float(np.nanmax(np.concatenate([np.ravel(c) for c in curves]))))
    ax.set_ylim(0.0, 1.15 * top)
    ax.set_title("l2 gain f -> z (H-infinity norm)")
    ax.set_xlabel(ylab)
    ax.set_ylabel(_label("gain", units_of(Verification, "hinf_dense")))

    ax = axs[0, 2]  # decay rate of the slowest mode: continuous, sampled-data, rig
    ax.plot(yd, v.spectral_abscissa_dense, color="tab:blue", lw=1.4, label="continuous: max Re(pole)")
    if v.sampled_decay_dense is not None and v.rig_decay_dense is not None:
        ax.plot(yd, v.sampled_decay_dense, color="tab:green", lw=1.2, label="sampled-data: ln|z|/T")
        ax.plot(yd, v.rig_decay_dense, color="tab:orange", lw=1.2, label="self-sensed rig: ln|z|/T")
        if v.rig_true_feedback_decay_dense is not None:
            ax.plot(yd, v.rig_true_feedback_decay_dense, color="tab:orange", lw=0.9, ls=":",
                    label="rig fed the true y (diagnosis)")
        if np.isfinite(v.decay_limit_per_s):
            ax.axhline(v.decay_limit_per_s, color="tab:red", lw=1.2, ls="--",
                       label=f"limit {v.decay_limit_per_s:.3g} 1/s")
    for metric, lab, ls in (("sampled_decay", "sampled-data, worst plant sample", "--"),
                            ("rig_decay", "rig, worst plant sample", ":")):
        w = _worst_curve(v, metric)
        if w is not None:
            ax.plot(yd, w, label=lab, **(worst | dict(ls=ls)))
    ax.axhline(0.0, color="k", lw=0.9)
    ax.set_ylim(*_limits([ln.get_ydata() for ln in ax.get_lines()] + [[0.0]], pad=0.1))
    ax.set_title("Decay rate of the slowest mode (continuous equivalent)")
    ax.set_xlabel(ylab)
    ax.set_ylabel(_label("decay rate", units_of(Verification, "spectral_abscissa_dense")))

    ax = axs[1, 0]
    re = v.poles_dense.real
    sc = None
    for j in range(re.shape[1]):
        sc = ax.scatter(yd, re[:, j], c=np.abs(v.poles_dense.imag[:, j]), s=4, cmap="plasma",
                        vmin=0.0, vmax=max(float(np.abs(v.poles_dense.imag).max()), 1e-9))
    ax.set_yscale("symlog", linthresh=1.0)
    ax.axhline(0.0, color="k", lw=0.9)
    fig.colorbar(sc, ax=ax, label=_label("|imaginary part|", POLE_IMAG_UNITS))
    ax.set_title(f"Frozen continuous closed-loop poles (15), (18) ({re.shape[1]} per point)")
    ax.set_xlabel(ylab)
    ax.set_ylabel(_label("Re(pole)", units_of(Verification, "spectral_abscissa_dense")))

    ax = axs[1, 1]  # the noise check
    if v.u_noise_rms_dense is not None:
        ax.plot(yd, _finite(v.u_noise_rms_dense) / v.u_range_kV2, color="tab:orange", lw=1.4,
                label="rig: noise RMS of u / actuation range")
        w = _worst_curve(v, "u_noise_fraction")
        if w is not None:
            ax.plot(yd, _finite(w), label="worst plant sample", **worst)
        lim = _check_limit(v, "self-sensed rig loop noise")
        if lim is not None:
            ax.axhline(lim, color="tab:red", lw=1.2, ls="--", label=f"limit {lim:g}")
        ax.set_ylim(bottom=0.0)
    ax.set_title("Measurement noise through the loop: u")
    ax.set_xlabel(ylab)
    ax.set_ylabel("RMS of u / range [-]")

    ax = axs[1, 2]
    if v.sensing_noise_rms_dense is not None and v.sensing_error_rms_dense is not None:
        ax.plot(yd, v.sensing_noise_rms_dense * 1e3, color="tab:blue", lw=1.2,
                label="y_raw noise, static actuator (measured)")
        ax.plot(yd, _finite(v.sensing_error_rms_dense) * 1e3, color="tab:orange", lw=1.2,
                label="y_hat - y in the rig loop (predicted)")
        ax.set_ylim(bottom=0.0)
    ax.set_title("Self-sensing: noise and loop error")
    ax.set_xlabel(ylab)
    ax.set_ylabel("RMS [um]")
    for ax in axs.ravel():
        ax.grid(alpha=0.3)
        if ax is not axs[1, 0] and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7.5, loc="best")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# Simulation figures
# ---------------------------------------------------------------------------------------------
def _plot_true_and_sensed_y(ax, runs, n: int) -> None:
    """True y of every run, and its self-sensed y_hat where the run had self-sensing."""
    for k, (mode, run) in enumerate(runs):
        st = _mode_style(mode, k)
        if not np.array_equal(run.signals["y_hat"], run.signals["y"]):
            _plot_t(ax, run, "y_hat", color=st["color"], lw=0.6, alpha=0.3, zorder=2,
                    label=f"self-sensed y_hat, {mode}")
        _plot_t(ax, run, "y", color=st["color"], lw=1.1, zorder=_z(k, n), label=f"true y, {st['label']}")


def simulation_figures(design: Design, runs: dict[str, Trace], metrics: dict[str, Metrics], spec_name: str,
                       out_dir: str | Path) -> list[Path]:
    """Write ``run_<spec>.png`` (Figs. 8-10 layout) and ``sensing_<spec>.png``; return their paths.

    Parameters
    ----------
    design : Design
        The design the runs used (``TracesFile.design``): static curves, desired profile, v_max.
    runs, metrics : dict mode -> Trace, Metrics
        All runs go into the same figures (ideal red, rig blue).
    spec_name : str
    out_dir : directory (created)
    """
    out = Path(out_dir)
    items = list(runs.items())
    return [_run_figure(design, items, metrics, spec_name, out / f"run_{spec_name}.png"),
            _sensing_figure(design, items, metrics, spec_name, out / f"sensing_{spec_name}.png")]


def _metric_text(metrics: dict[str, Metrics], key: str, fmt: str) -> str:
    return ", ".join(f"{m} {getattr(x, key):{fmt}}" for m, x in metrics.items())


def _legend_below(ax, ncol: int = 2) -> None:
    """Legend under the axes (constrained layout makes room), so it never hides a trace."""
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=ncol, frameon=False)


def _legend_right(ax) -> None:
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)


def _z(k: int, n: int) -> float:
    """Earlier runs on top: the ideal run (drawn first, usually cleaner) stays visible over the rig run."""
    return 3.0 + (n - k)


def _run_figure(design: Design, runs: list[tuple[str, Trace]], metrics: dict[str, Metrics], spec_name: str,
                path: Path) -> Path:
    d = design.statics
    n = len(runs)
    first = runs[0][1] if runs else None
    un = first.units if first is not None else {}
    fig, axs = plt.subplots(2, 2, figsize=(14, 10), layout="constrained")
    head = (f"{spec_name}: interaction control, {d.profile_kind} profile (k* = {d.k_star_N_per_mm:g} N/mm, "
            f"y0* = {d.y0_star_mm:g} mm); " + ", ".join(_run_label(m, r, k) for k, (m, r) in enumerate(runs)))
    fig.suptitle("\n".join([head] + _stop_notes(runs)), fontsize=10)
    ax_f, ax_y, ax_e, ax_fy = axs[0, 0], axs[0, 1], axs[1, 0], axs[1, 1]
    for ax in (ax_f, ax_y, ax_e):
        _shade_warmup(ax, metrics)
    tlab = _label("time t", units_of(Trace, "time_s"))

    # (a) reference and measured force
    if first is not None:
        _plot_t(ax_f, first, "f_ref", color="k", lw=1.2, ls="--", label="reference f_ref", zorder=10)
    for k, (mode, run) in enumerate(runs):
        st = _mode_style(mode, k)
        _plot_t(ax_f, run, "f_meas", color=st["color"], lw=0.8, zorder=_z(k, n),
                label=f"measured f_meas, {_run_label(mode, run, k)}")
    ax_f.set_ylim(*_run_limits(runs, ("f_ref", "f_meas")))
    ax_f.set_title("Reference and measured force")
    ax_f.set_xlabel(tlab)
    ax_f.set_ylabel(_label("force f", un.get("f_ref")))

    # (b) displacement: true, self-sensed, desired
    _plot_true_and_sensed_y(ax_y, runs, n)
    for k, (mode, run) in enumerate(runs):
        _plot_t(ax_y, run, "y_star", color="k" if k == 0 else "0.55", lw=1.0, ls="--",
                zorder=10 if k == 0 else 1, label=f"desired y*, {mode}")
    ax_y.set_ylim(*_run_limits(runs, ("y", "y_hat", "y_star")))
    ax_y.set_title("Displacement: true, self-sensed and desired")
    ax_y.set_xlabel(tlab)
    ax_y.set_ylabel(_label("displacement y", un.get("y")))

    # (c) interaction error
    for k, (mode, run) in enumerate(runs):
        st = _mode_style(mode, k)
        _plot_t(ax_e, run, "e_i_true", color=st["color"], lw=0.9, zorder=_z(k, n), label=_run_label(mode, run, k))
    ax_e.axhline(0.0, color="k", lw=0.7)
    ax_e.set_ylim(*_run_limits(runs, ("e_i_true",)))
    rms = _metric_text(metrics, "rms_e_i_mm", ".3g")
    ax_e.set_title("Interaction error y - y* (11)" + (f"; RMS [mm]: {rms}" if rms else ""))
    ax_e.set_xlabel(tlab)
    ax_e.set_ylabel(_label("interaction error e_i", un.get("e_i_true")))

    # (d) force-displacement trajectory over the achievable region (Fig. 3)
    xlim = _run_limits(runs, ("y", "y_star"), pad=0.15, floor=0.5)
    ylim = _run_limits(runs, ("f_dea",), pad=0.15, floor=0.005)
    _static_region(ax_fy, d, (xlim[0] - 0.5, xlim[1] + 0.5))
    for k, (mode, run) in enumerate(runs):
        st = _mode_style(mode, k)
        s = _stride(run.time_s.size)
        ax_fy.plot(run.signals["y"][s], run.signals["f_dea"][s], color=st["color"], lw=0.8, zorder=_z(k, n),
                   label=_run_label(mode, run, k))
    ax_fy.set_xlim(*xlim)
    ax_fy.set_ylim(*ylim)
    ax_fy.set_title("Force-displacement trajectory")
    ax_fy.set_xlabel(_label("displacement y", un.get("y")))
    ax_fy.set_ylabel(_label("force on the DEA f_dea", un.get("f_dea")))

    for ax in axs.ravel():
        ax.grid(alpha=0.3)
    if any(ax_f.patches):
        ax_f.patches[0].set_label("warm-up (not in the metrics)")
    for ax in (ax_f, ax_y, ax_e):
        _mark_stops(ax, runs)
    for ax in (ax_f, ax_y, ax_e):
        _legend_below(ax)
    _legend_below(ax_fy, ncol=3)
    return _save(fig, path)


def _sensing_error(run: Trace) -> np.ndarray:
    return np.asarray(run.signals["y_hat"], dtype=float) - np.asarray(run.signals["y"], dtype=float)


def _has_estimate(run: Trace, name: str) -> bool:
    x = np.asarray(run.signals.get(name, np.zeros(0)), dtype=float)
    return bool(x.size and np.isfinite(x).any() and np.nanmax(np.abs(x)) > 0)


def _sensing_figure(design: Design, runs: list[tuple[str, Trace]], metrics: dict[str, Metrics], spec_name: str,
                    path: Path) -> Path:
    d = design.statics
    n = len(runs)
    un = runs[0][1].units if runs else {}
    fig, axs = plt.subplots(4, 1, figsize=(13, 11), sharex=True, layout="constrained")
    fig.suptitle("\n".join([f"{spec_name}: self-sensing and voltage"] + _stop_notes(runs)), fontsize=10)
    for ax in axs:
        _shade_warmup(ax, metrics)

    ax = axs[0]
    _plot_true_and_sensed_y(ax, runs, n)
    ax.set_ylim(*_run_limits(runs, ("y", "y_hat")))
    ax.set_title("True and self-sensed displacement")
    ax.set_ylabel(_label("displacement", un.get("y")))

    ax = axs[1]
    for k, (mode, run) in enumerate(runs):
        st = _mode_style(mode, k)
        t, e = _envelope(run.time_s, _sensing_error(run))
        ax.plot(t, e, color=st["color"], lw=0.7, zorder=_z(k, n), label=st["label"])
    ax.axhline(0.0, color="k", lw=0.7)
    sensed = [(m, r) for m, r in runs if not np.array_equal(r.signals["y_hat"], r.signals["y"])]
    ax.set_ylim(*_run_limits(sensed, (_sensing_error,), floor=1e-3))
    srms = _metric_text(metrics, "sensing_rms_mm", ".3g")
    ax.set_title("Self-sensing error y_hat - y" + (f"; RMS [mm]: {srms}" if srms else ""))
    ax.set_ylabel(_label("sensing error", un.get("y_hat")))

    ax = axs[2]
    estimated = [(m, r) for m, r in runs if _has_estimate(r, "Ce_hat")]
    if any(mr in sensed for mr in estimated):  # ideal mode's Ce_hat, if any, is the model itself
        estimated = [mr for mr in estimated if mr in sensed]
    for k, (mode, run) in enumerate(runs):
        if (mode, run) not in estimated:
            continue
        st = _mode_style(mode, k)
        _plot_t(ax, run, "Ce_hat", color=st["color"], lw=0.8, zorder=2, label=f"Ce_hat (RLS (34)), {mode}")
        model = np.interp(run.signals["y"], d.y_mm, d.Ce_nF)  # stored Ce(y) curve
        t, c = _envelope(run.time_s, model)
        ax.plot(t, c, color="k", lw=1.0, ls="--", zorder=10, label=f"plant Ce(y) at the true y, {mode}")
    if estimated:
        ax.set_ylim(*_run_limits(estimated, ("Ce_hat",)))
    else:
        ax.text(0.5, 0.5, "no capacitance estimate in these runs", ha="center", va="center", transform=ax.transAxes)
    ax.set_title("Estimated capacitance")
    ax.set_ylabel(_label("capacitance", un.get("Ce_hat", units_of(Statics, "Ce_nF"))))

    ax = axs[3]
    for k, (mode, run) in enumerate(runs):
        st = _mode_style(mode, k)
        _plot_t(ax, run, "v_dea", color=st["color"], lw=0.5, alpha=0.35, zorder=2, label=f"v_dea (at the DEA), {mode}")
        _plot_t(ax, run, "v_cmd", color=st["color"], lw=1.1, zorder=_z(k, n), label=f"v_cmd (commanded), {mode}")
    ax.axhline(d.v_max_kV, color="k", lw=1.0, ls="--", label=f"v_max = {d.v_max_kV:g} kV")
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]), top=1.08 * d.v_max_kV)
    ax.set_title("Voltage")
    ax.set_ylabel(_label("voltage", un.get("v_cmd")))
    ax.set_xlabel(_label("time t", units_of(Trace, "time_s")))
    for ax in axs:
        _mark_stops(ax, runs)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            _legend_right(ax)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# Studies (dea-ic montecarlo, dea-ic sweep): from the study's table
# ---------------------------------------------------------------------------------------------
STUDY_METRICS = ("rms_e_i_mm", "peak_e_i_mm", "settling_max_s", "sensing_rms_mm", "saturation_share", "peak_v_kV")
"""Metrics drawn per study (columns of the study table)."""

OUTCOME_COLORS = {"completed": "tab:green", "saturated": "tab:orange", "left_domain": "tab:red",
                  "diverged": "tab:purple", "design_failed": "0.5", "error": "black"}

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
                ax.hist(v, bins=min(30, max(5, v.size // 4)), alpha=0.6, **_mode_style(mode, k))
        never = int(np.sum(np.isinf(vals))) if name == "settling_max_s" else 0
        ax.set_xlabel(_column_label(name) + (f" ({never} runs never settled)" if never else ""))
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    axes.ravel()[0].legend(fontsize=8)
    counts = ", ".join(f"{o} {int((outcome == o).sum())}" for o in OUTCOME_COLORS if (outcome == o).any())
    fig.suptitle(textwrap.fill(f"{title}: metric distributions ({len(outcome)} runs: {counts})", TITLE_WRAP_CHARS))
    paths.append(_save(fig, out_dir / "study_distributions.png"))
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
        paths.append(_save(fig, out_dir / f"study_vs_{safe}.png"))
    return paths
