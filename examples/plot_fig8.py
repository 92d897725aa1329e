"""Load a traces.h5 into pandas and re-plot the four panels of the paper's Fig. 8.

Needs only h5py, numpy, pandas and matplotlib (``pip install -e '.[examples]'`` adds pandas), not
dea-ic itself: everything is read from the file, whose layout is in docs/hdf5.md.

    python examples/plot_fig8.py results/fig8a/traces.h5 --out fig8a.png

Each run becomes a DataFrame indexed by time (s), one column per signal, with the units in
``df.attrs["units"]``; the metrics of the run are in ``df.attrs["metrics"]``.  The script prints,
per run, the RMS interaction error recomputed from the samples after the warm-up next to the one
dea-ic stored (they agree when the run was stored undecimated).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

COLORS = {"ideal": "tab:red", "rig": "tab:blue"}  # the paper: simulation red, experiment blue


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def load_runs(path: str | Path) -> dict[str, pd.DataFrame]:
    """Every run of a traces.h5 as a DataFrame (index: time_s; columns: the signals)."""
    runs = {}
    with h5py.File(path, "r") as h5:
        for mode, g in h5["runs"].items():
            sig = g["signals"]
            df = pd.DataFrame({name: sig[name][()] for name in sig},
                              index=pd.Index(g["time_s"][()], name="time_s"))
            df.attrs["units"] = {name: _text(sig[name].attrs["units"]) for name in sig}
            df.attrs["status"] = _text(g.attrs["status"])
            df.attrs["metrics"] = {k: v.item() if hasattr(v, "item") else v
                                   for k, v in h5["metrics"][mode].attrs.items() if "." not in k}
            runs[mode] = df
    return runs


def load_statics(path: str | Path) -> pd.DataFrame:
    """The static curves the design stored: f_eq at 0 V and v_max and the desired profile, by y."""
    with h5py.File(path, "r") as h5:
        s = h5["design/statics"]
        return pd.DataFrame({"f_eq_0V_N": s["f_eq_0V_N"][()], "f_eq_vmax_N": s["f_eq_vmax_N"][()],
                             "profile_f_N": s["profile_f_N"][()]}, index=pd.Index(s["y_mm"][()], name="y_mm"))


def plot(runs: dict[str, pd.DataFrame], statics: pd.DataFrame, title: str, out: Path) -> None:
    fig, axs = plt.subplots(2, 2, figsize=(7.16, 5.0), layout="constrained")
    ax_f, ax_y, ax_e, ax_fy = axs.ravel()
    first = next(iter(runs.values()))
    ax_f.plot(first.index, first["f_ref"], "k--", lw=1.0, label="reference")
    for mode, df in runs.items():
        c = COLORS.get(mode, "tab:green")
        if not np.array_equal(df["f_meas"], df["f_ref"]):  # ideal mode measures the reference itself
            ax_f.plot(df.index, df["f_meas"], color=c, lw=0.6, label=f"{mode}, load cell")
        ax_y.plot(df.index, df["y"], color=c, lw=0.8, label=mode)
        ax_e.plot(df.index, 1e3 * df["e_i_true"], color=c, lw=0.6, label=mode)  # mm -> um
        ax_fy.plot(df["y"], df["f_meas"], color=c, lw=0.6, label=mode)
    ax_y.plot(first.index, first["y_star"], "k--", lw=0.9, label="desired y*")
    near = statics.loc[first["y"].min() - 0.5:first["y"].max() + 0.5]
    ax_fy.fill_between(near.index, near["f_eq_0V_N"], near["f_eq_vmax_N"], color="0.85", lw=0, label="achievable")
    ax_fy.plot(near.index, near["profile_f_N"], "k--", lw=1.0, label="desired")
    ax_fy.set_ylim(1.2 * min(0.0, first["f_meas"].min()), 1.2 * max(df["f_meas"].max() for df in runs.values()))
    units = first.attrs["units"]
    for ax, ylab, xlab in ((ax_f, f"force [{units['f_ref']}]", "time [s]"), (ax_y, f"y [{units['y']}]", "time [s]"),
                           (ax_e, "e_i [um]", "time [s]"), (ax_fy, f"force [{units['f_meas']}]", f"y [{units['y']}]")):
        ax.set_ylabel(ylab)
        ax.set_xlabel(xlab)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.savefig(out, dpi=200)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("traces", type=Path, help="a traces.h5 written by 'dea-ic simulate'")
    ap.add_argument("--out", type=Path, default=Path("fig8_replot.png"), help="image to write")
    args = ap.parse_args(argv)
    runs = load_runs(args.traces)
    for mode, df in runs.items():
        m = df.attrs["metrics"]
        after = df[df.index >= m["warmup_s"]]
        rms = float(np.sqrt(np.mean(after["e_i_true"] ** 2)))
        print(f"{mode}: {len(df)} samples, {df.attrs['status']}, RMS e_i {rms * 1e3:.3f} um from the samples, "
              f"{m['rms_e_i_mm'] * 1e3:.3f} um stored")
    with h5py.File(args.traces, "r") as h5:
        name = _text(h5["spec"].attrs["name"])
    plot(runs, load_statics(args.traces), f"{name}: re-plotted from {args.traces.name}", args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
