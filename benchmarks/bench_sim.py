"""Real-time factors of the emulated experiment and the force-loop bandwidth.

Times a 20 s rig run and a 20 s ideal run at full rate (20 kHz acquisition, decimate 1) after a
warm-up call that triggers (or loads) the numba compilation, and measures the closed force loop's
gain |f_dea / f_ref| at a few frequencies (controller fed the true state, so that the force loop
is seen alone).  Prints the figures and writes them to ``benchmarks/out/sim.txt``.

Run: ``.venv/bin/python benchmarks/bench_sim.py``
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.model.profiles import Profile
from dea_ic_cli.model.shaping import ShapingFilter
from dea_ic_cli.sim.runner import _simulate
from dea_ic_cli.spec import ForceSpec, RigSpec, SensingSpec, SimulationSpec

K_SOFT = np.array([2.06e3, 74.0, 0.247])  # k* = 0.013 N/mm design (see tests/test_sim_runner.py)
DOMAIN = (0.5, 4.5)


def main() -> str:
    plant, profile, shaping = ReferencePlant(), Profile("linear", 0.013, 2.9), ShapingFilter(15.0, 2.0)
    force = ForceSpec(kind="sine", mean_N=0.016, amplitude_N=0.010)
    lines = []
    # The rig run with self-sensed feedback leaves the domain within 0.1 s with the designed K (see
    # the report), so the 20 s rig timing feeds the controller the true state: every other part of
    # the rig (probe, amplifier, RC circuit, noise, band-pass, RLS, force loop) runs as usual.
    for mode, true_fb in (("rig", True), ("ideal", False)):
        _simulate(plant, profile, shaping, K_SOFT, 2.5, force, SimulationSpec(duration_s=0.01), SensingSpec(),
                  RigSpec(), mode, DOMAIN, true_feedback=true_fb)  # JIT warm-up
        sim = SimulationSpec(duration_s=20.0)
        t0 = time.perf_counter()
        tr = _simulate(plant, profile, shaping, K_SOFT, 2.5, force, sim, SensingSpec(), RigSpec(), mode, DOMAIN,
                       true_feedback=true_fb)
        wall = time.perf_counter() - t0
        simulated = float(tr.time_s[-1])
        lines.append(f"{mode:5s}: {simulated:.3f} s simulated at 20 kHz in {wall:.3f} s wall (kernel {tr.wall_s:.3f} s) "
                     f"-> real-time factor {simulated / wall:.0f}x (kernel only {simulated / tr.wall_s:.0f}x), "
                     f"status {tr.status}" + (" (controller on the true state)" if true_fb else ""))
    # force loop: controller on the true state, 2 mN sine around 12 mN
    gains = []
    for f_hz in (5.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 120.0):
        amp = 0.002
        fs = ForceSpec(kind="sine", mean_N=0.012, amplitude_N=amp, frequency_hz=f_hz, phase_deg=0.0)
        tr = _simulate(plant, profile, shaping, K_SOFT, 2.5, fs, SimulationSpec(duration_s=0.2 + 10.0 / f_hz),
                       SensingSpec(), RigSpec(), "rig", DOMAIN, true_feedback=True)
        k = tr.time_s > 0.2
        z = np.exp(-2j * np.pi * f_hz * tr.time_s[k])
        f = tr.signals["f_dea"][k]
        G = np.mean((f - f.mean()) * z) / np.mean(amp * np.sin(2 * np.pi * f_hz * tr.time_s[k]) * z)
        gains.append((f_hz, abs(G), np.degrees(np.angle(G))))
    lines.append("force loop |f_dea/f_ref| (phase): " + ", ".join(f"{f:g} Hz {g:.2f} ({p:.0f} deg)" for f, g, p in gains))
    g = np.array([x[1] for x in gains])
    fr = np.array([x[0] for x in gains])
    below = np.nonzero(g < 1 / np.sqrt(2))[0]
    if below.size:
        i = below[0]
        bw = np.interp(1 / np.sqrt(2), [g[i], g[i - 1]], [fr[i], fr[i - 1]])
        lines.append(f"force loop -3 dB bandwidth ~ {bw:.0f} Hz")
    text = "\n".join(lines) + "\n"
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    (out / "sim.txt").write_text(text)
    print(text, end="")
    return text


if __name__ == "__main__":
    main()
