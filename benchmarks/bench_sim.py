"""Real-time factors of the emulated experiment and the force-loop bandwidth.

Times a 20 s run of specs/fig8a.yaml in rig mode (self-sensed feedback, as `dea-ic simulate`
runs it) and in ideal mode, at full rate (20 kHz acquisition, decimate 1), after a warm-up call that
triggers (or loads) the numba compilation; single process.  Then measures the closed force loop's
gain |f_dea / f_ref| on the fig8c controller (k* = 0.2 N/mm) with the controller fed the true
state, so that the force loop is seen alone.  Writes ``benchmarks/out/sim.txt``.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/bench_sim.py``)
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.sim.runner import _simulate
from dea_ic_cli.spec import ForceSpec, load_spec

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3


def _experiment(name):
    loaded = load_spec(ROOT / "specs" / f"{name}.yaml")
    d = design_from_spec(loaded)
    s = loaded.spec
    return s, d, model_from_spec(loaded), (s.design.y_min_mm, s.design.y_max_mm)


def main() -> str:
    lines = ["dea-ic simulation benchmark (one process; real-time factor = simulated s / wall s)"]
    s, d, (plant, profile, shaping), dom = _experiment("fig8a")
    for mode in ("rig", "ideal"):
        warm = dataclasses.replace(s.simulation, duration_s=0.01)
        _simulate(plant, profile, shaping, d.K, s.v_max_kV, s.force, warm, s.sensing, s.rig, mode, dom)
        sim = dataclasses.replace(s.simulation, duration_s=20.0)
        walls, kernels = [], []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            tr = _simulate(plant, profile, shaping, d.K, s.v_max_kV, s.force, sim, s.sensing, s.rig, mode, dom)
            walls.append(time.perf_counter() - t0)
            kernels.append(tr.wall_s)
        wall, kern = float(np.median(walls)), float(np.median(kernels))
        simulated = float(tr.time_s[-1])
        lines.append(f"{mode:5s}: {simulated:.1f} s of fig8a at 20 kHz in {wall:.3f} s wall (kernel {kern:.3f} s, "
                     f"median of {REPEATS}) -> {simulated / wall:.0f}x real time (kernel alone {simulated / kern:.0f}x), "
                     f"status {tr.status}")
    s, d, (plant, profile, shaping), dom = _experiment("fig8c")
    gains = []
    for f_hz in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0):
        amp = 0.002
        fs = ForceSpec(kind="sine", mean_N=0.03, amplitude_N=amp, frequency_hz=f_hz, phase_deg=0.0)
        sim = dataclasses.replace(s.simulation, duration_s=0.5 + 10.0 / f_hz)
        tr = _simulate(plant, profile, shaping, d.K, s.v_max_kV, fs, sim, s.sensing, s.rig, "rig", dom,
                       true_feedback=True)
        k = tr.time_s > 0.5
        z = np.exp(-2j * np.pi * f_hz * tr.time_s[k])
        f = tr.signals["f_dea"][k]
        G = np.mean((f - f.mean()) * z) / np.mean(amp * np.sin(2 * np.pi * f_hz * tr.time_s[k]) * z)
        gains.append((f_hz, abs(G), np.degrees(np.angle(G))))
    lines.append("force loop on the fig8c controller, |f_dea/f_ref| (phase): "
                 + ", ".join(f"{f:g} Hz {g:.2f} ({p:.0f} deg)" for f, g, p in gains))
    text = "\n".join(lines) + "\n"
    out = ROOT / "benchmarks" / "out"
    out.mkdir(exist_ok=True)
    (out / "sim.txt").write_text(text)
    print(text, end="")
    return text


if __name__ == "__main__":
    main()
