"""Real-time factors and memory of the emulated experiment, the cost of each kernel stage, and the
force-loop bandwidth.

1. Real-time factor of a 20 s run of specs/fig8a.yaml in rig mode (self-sensed feedback, as
   `dea-ic simulate` runs it) and in ideal mode, at full rate (20 kHz, decimate 1), after a warm-up
   call that triggers (or loads) the numba compilation; median of REPEATS, one process.  Per mode:
   the kernel alone (time inside the kernel calls), the run into a sink that discards the samples
   (kernel + reference force + noise + full-rate metrics), the run into memory (a `Trace`; adds
   copying 25 signals x 400001 samples into fresh memory), and the stored run as `dea-ic simulate`
   writes it: into traces.h5 through the HDF5 sink, in float64 (the default) and in float32, each
   gzip-compressed (the default) and uncompressed (``simulation.storage_compression: none``) --
   the run with its writing (what `simulate` prints), the whole file (header with the spec and
   the design, the run, closing) as `dea-ic simulate --mode <mode>` writes it, and its size.
2. Peak memory of a 600 s full-rate rig run (12 million samples, 2.4 GB of float64 signals), each in a
   fresh subprocess: resident set size after building the setup and a short warm-up run (VmRSS),
   and its peak during the long run (VmHWM, reset just before the run), with (a) a sink that counts and discards the samples
   (the kernel side) and (b) the HDF5 sink of `dea-ic simulate`, writing traces.h5 in float32 (and
   (c) in float64; (d) float64 uncompressed, a 2.5 GB file) to a temporary folder (deleted afterwards).
3. Cost of each stage in ns per call (each stage called 400000 times in a compiled loop with fixed
   inputs; the kernel calls the controller every 4th and the force loop every 10th sample).
4. The closed force loop's gain |f_dea / f_ref| on the fig8c controller (k* = 0.2 N/mm) with the
   controller fed the true state, so that the force loop is seen alone.

Writes ``benchmarks/out/sim.txt``.  Run: ``make bench`` (or ``.venv/bin/python benchmarks/bench_sim.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.sim import kernel, stages
from dea_ic_cli.sim.runner import _simulate, run, run_in_memory
from dea_ic_cli.sim.setup import build_setup
from dea_ic_cli.spec import ForceSpec, load_spec

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
MEMORY_RUN_S = 600.0
STAGE_CALLS = 400_000
STORAGE = (("float64", "gzip"), ("float32", "gzip"), ("float64", "none"), ("float32", "none"))
"""(simulation.storage_dtype, simulation.storage_compression) of the stored runs measured."""
MEMORY_KINDS = {"discard": ("", ""), "hdf5": ("float32", "gzip"), "hdf5-float64": ("float64", "gzip"),
                "hdf5-float64-none": ("float64", "none")}
"""The sinks of the 600 s memory runs: (storage dtype, compression) of the traces.h5 written."""


@functools.cache
def _experiment(name):
    loaded = load_spec(ROOT / "specs" / f"{name}.yaml")
    d = design_from_spec(loaded)
    s = loaded.spec
    return s, d, model_from_spec(loaded), (s.design.y_min_mm, s.design.y_max_mm)


def _setup(name, mode, duration_s):
    s, d, (plant, profile, shaping), dom = _experiment(name)
    sim = dataclasses.replace(s.simulation, duration_s=duration_s)
    return build_setup(plant, profile, shaping, d.K, s.v_max_kV, s.force, sim, s.sensing, s.rig, mode, dom)


class DiscardSink:
    """Counts the samples it is handed and keeps nothing."""

    def __init__(self):
        self.samples = 0

    def begin(self, mode, names):
        pass

    def append(self, time_s, columns):
        self.samples += time_s.size

    def end(self, status, message):
        pass


def stored_run(setup, dtype: str, compression: str = "gzip") -> tuple[float, float, int]:
    """Wall seconds of a run into traces.h5 (a temporary folder) as `dea-ic simulate` writes it: the
    run through the HDF5 sink (``RunResult.total_wall_s``, writing included) and the whole file
    (header, run, run attributes and metrics, closing); and the file's size in bytes."""
    from dea_ic_cli.identity import content_sha256, spec_identity
    from dea_ic_cli.io.hdf5 import TracesWriter
    from dea_ic_cli.sim.runner import trace_of

    loaded = load_spec(ROOT / "specs" / "fig8a.yaml")
    design = _experiment("fig8a")[1]
    ident, sha = spec_identity(loaded), content_sha256(design)
    with tempfile.TemporaryDirectory(dir=ROOT / "benchmarks") as tmp:
        t0 = time.perf_counter()
        path = Path(tmp) / "traces.h5"
        with TracesWriter(path, loaded, ident, design, sha, dtype, storage_compression=compression) as w:
            res = run(setup, w.sink)
            w.finish_run(trace_of(setup, res), res.metrics)
        return res.total_wall_s, time.perf_counter() - t0, path.stat().st_size


def _status_mb(key: str) -> float:
    """VmRSS (current) or VmHWM (peak since the last reset) of this process, MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # no /proc: the lifetime peak


def _reset_peak() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux: 5 > /proc/self/clear_refs)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def memory_child(kind: str) -> None:
    """Run in a subprocess: peak RSS of a MEMORY_RUN_S full-rate rig run of fig8a into ``kind``
    (one of MEMORY_KINDS: 'discard'; 'hdf5': traces.h5 in float32 through the TracesWriter of
    `dea-ic simulate`; 'hdf5-float64': the same in float64; 'hdf5-float64-none': float64,
    uncompressed)."""
    from dea_ic_cli.identity import content_sha256, spec_identity
    from dea_ic_cli.io.hdf5 import TracesWriter
    from dea_ic_cli.sim.runner import trace_of

    run(_setup("fig8a", "rig", 0.05), DiscardSink())  # compile / load the kernel
    dtype, compression = MEMORY_KINDS[kind]
    if kind != "discard":
        stored_run(_setup("fig8a", "rig", 0.05), dtype, compression)  # and the sink's shuffle
    setup = _setup("fig8a", "rig", MEMORY_RUN_S)
    loaded = load_spec(ROOT / "specs" / "fig8a.yaml")
    design = _experiment("fig8a")[1]
    reset = _reset_peak()
    before = _status_mb("VmRSS")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=ROOT / "benchmarks") as tmp:
        path = Path(tmp) / "traces.h5"
        if kind == "discard":
            sink = DiscardSink()
            res = run(setup, sink)
            samples = sink.samples
        else:
            with TracesWriter(path, loaded, spec_identity(loaded), design, content_sha256(design), dtype,
                              storage_compression=compression) as w:
                res = run(setup, w.sink)
                w.finish_run(trace_of(setup, res), res.metrics)
                samples = w.sink.n_samples
        wall = time.perf_counter() - t0
        written = path.stat().st_size if path.exists() else 0
    print(json.dumps(dict(kind=kind, rss_before_MB=before, rss_peak_MB=_status_mb("VmHWM") if reset else math.nan,
                          wall_s=wall, kernel_s=res.wall_s,
                          samples=samples, written_MB=written / 1e6, status=res.status,
                          sensing_rms_um=res.metrics.sensing_rms_mm * 1e3)))


@njit
def _loop_sensing(p, s, n):
    p = kernel.unmanaged_params(p)  # as the kernel reads them
    acc = 0.0
    for i in range(n):
        s = stages.sensing_tick(p.sensing, s, 1.2 + 0.05 * ((i % 20) - 10) / 10.0, 2.0 * ((i % 7) - 3), 1.4, 0.015)
        acc += s.y_hat_mm
    return acc


@njit
def _loop_electrical(p, s, n):
    p = kernel.unmanaged_params(p)  # as the kernel reads them
    acc = 0.0
    for i in range(n):
        s, u = stages.electrical_tick(p.electrical, s, 1.2, i * 5e-5, 0.14, 25.0)
        acc += u
    return acc


@njit
def _loop_mechanics(p, s, n):
    p = kernel.unmanaged_params(p)  # as the kernel reads them
    acc = 0.0
    for _ in range(n):
        s = stages.mechanics_rk4(p.mechanics, p.plant, s, 1.4, 0.015, 0.015, True)
        acc += s.y_mm
    return acc


@njit
def _loop_controller(p, s, n):
    p = kernel.unmanaged_params(p)  # as the kernel reads them
    acc = 0.0
    for i in range(n):
        out, s = stages.controller_step(p.controller, s, 2.2 + 1e-7 * i, 0.0, 0.015)
        acc += out.u_kV2
    return acc


@njit
def _loop_force(p, s, n):
    p = kernel.unmanaged_params(p)  # as the kernel reads them
    acc = 0.0
    for i in range(n):
        s = stages.force_loop_step(p.force_loop, s, 0.015, 0.015 + 1e-4 * ((i % 5) - 2), False)
        acc += s.F_motor_N
    return acc


def stage_costs() -> str:
    setup = _setup("fig8a", "rig", 1.0)
    p, st = setup.params, setup.initial
    loops = [("sensing_tick", _loop_sensing, st.sensing), ("electrical_tick", _loop_electrical, st.electrical),
             ("mechanics_rk4", _loop_mechanics, st.mechanics), ("controller_step", _loop_controller, st.controller),
             ("force_loop_step", _loop_force, st.force_loop)]
    parts = []
    for name, loop, s0 in loops:
        loop(p, s0, 10)
        best = min(_timed(loop, p, s0) for _ in range(REPEATS))
        parts.append(f"{name} {best * 1e9 / STAGE_CALLS:.0f}")
    return (f"stage cost, ns per call (min of {REPEATS} x {STAGE_CALLS} calls, parameters read as the kernel reads "
            f"them): " + ", ".join(parts))


def _timed(loop, p, s0) -> float:
    t0 = time.perf_counter()
    loop(p, s0, STAGE_CALLS)
    return time.perf_counter() - t0


def main() -> str:
    if len(sys.argv) > 2 and sys.argv[1] == "--memory-child":
        memory_child(sys.argv[2])
        return ""
    lines = ["dea-ic simulation benchmark (real-time factor = simulated s / wall s)"]
    for mode in ("rig", "ideal"):
        setup = _setup("fig8a", mode, 20.0)
        run(_setup("fig8a", mode, 0.01), DiscardSink())
        for dtype, compression in STORAGE:  # compile / load the sink's shuffle, open each code path once
            stored_run(_setup("fig8a", mode, 0.01), dtype, compression)
        kern, disc, mem = [], [], []
        h5: dict[tuple[str, str], tuple[list, list, list]] = {st: ([], [], []) for st in STORAGE}
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            r = run(setup, DiscardSink())
            disc.append(time.perf_counter() - t0)
            kern.append(r.wall_s)
            t0 = time.perf_counter()
            tr, r2 = run_in_memory(setup)
            mem.append(time.perf_counter() - t0)
            del tr
            for (dtype, compression), (runs, files, sizes) in h5.items():
                run_s, file_s, size = stored_run(setup, dtype, compression)
                runs.append(run_s)
                files.append(file_s)
                sizes.append(size)
        simulated = r.t_end_s
        k, d, m = (float(np.median(x)) for x in (kern, disc, mem))
        lines.append(f"{mode:5s}: {simulated:.1f} s of fig8a at 20 kHz (median of {REPEATS}, load average "
                     f"{os.getloadavg()[0]:.2f} after them): kernel {k:.3f} s "
                     f"({simulated / k:.0f}x real time), run into a discarding sink {d:.3f} s ({simulated / d:.0f}x), "
                     f"run into memory {m:.3f} s ({simulated / m:.0f}x); status {r.status}")
        for (dtype, compression), (runs, files, sizes) in h5.items():
            rs, fs = float(np.median(runs)), float(np.median(files))
            lines.append(f"{mode:5s}: stored run into traces.h5, {dtype}, {compression:4s}: run with its writing "
                         f"{rs:.3f} s ({simulated / rs:.0f}x real time, what simulate prints), whole file {fs:.3f} s "
                         f"({simulated / fs:.0f}x real time), {sizes[-1] / 1e6:.1f} MB")
    for kind in MEMORY_KINDS:
        out = subprocess.run([sys.executable, __file__, "--memory-child", kind], capture_output=True, text=True,
                             check=True).stdout
        m = json.loads(out.strip().splitlines()[-1])
        dtype, compression = MEMORY_KINDS[kind]
        written = f", traces.h5 of {m['written_MB']:.0f} MB in {dtype}, {compression}" if dtype else ""
        lines.append(f"memory, {MEMORY_RUN_S:.0f} s full-rate rig run of fig8a into a {kind} sink "
                     f"({m['samples']} samples{written}): "
                     f"peak RSS during the run {m['rss_peak_MB']:.0f} MB, {m['rss_before_MB']:.0f} MB before it "
                     f"(+{m['rss_peak_MB'] - m['rss_before_MB']:.0f} MB); {m['wall_s']:.1f} s wall "
                     f"({MEMORY_RUN_S / m['wall_s']:.0f}x real time), status {m['status']}, "
                     f"self-sensing RMS {m['sensing_rms_um']:.2f} um; load average {os.getloadavg()[0]:.2f}")
    lines.append(stage_costs())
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
