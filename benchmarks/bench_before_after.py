"""`dea-ic simulate` before and after: an older revision against the current tree, in one run.

The older revision (default 2d81f6d, the code before the streaming storage and the staged kernel:
its `simulate` held every run in memory and wrote simulation.h5) is exported with `git archive`
into ``benchmarks/out/before-<commit>/src`` and installed into its own venv there
(``python -m venv`` + ``pip install -e``; kept for the next run, ``--fresh`` rebuilds it).  The
current tree is the one this script runs from (its ``.venv``).

Both run the same spec (``--spec``, default specs/fig8a.yaml; the file of the current tree),
copied to a temporary folder with only ``simulation.duration_s`` changed (and, for the extra rows
of the current tree, ``simulation.storage_dtype`` / ``simulation.storage_compression``), in rig
mode (``--mode rig``).  Per row: ``dea-ic design`` first (not timed), one short ``simulate``
that loads the numba cache (not timed), then ``dea-ic simulate`` timed, REPEATS times for the
20 s run (rows interleaved, the median reported) and once for the 600 s run.  Measured per
process:

* the wall time of the whole process (Python start, imports, reading the design, the run, the
  file written and closed), and of the simulate step alone (``pipeline.simulate_step``, timed by
  a wrapper that calls the CLI's ``main()`` in the same process: no start-up and imports);
  real-time factor = simulated seconds / wall seconds;
* the real-time factor the command prints (the old one times the kernel call alone, the new one
  the run with its writing);
* the peak resident set size of the process (``os.wait4`` ru_maxrss) and the size of the file
  written;
* the 1-minute load average after each measurement (2 shared cores: read the numbers with it).

Writes ``benchmarks/out/before_after.txt``.  Run: ``.venv/bin/python benchmarks/bench_before_after.py``
(``--rev REV``, ``--short-s 20``, ``--long-s 600``, ``--repeats 3``); ``make bench`` runs it.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"
DEFAULT_REV = "2d81f6d"
WARMUP_S = 2.0
"""Duration of the untimed simulate that loads (or compiles) the numba cache of each tree (longer
than the spec's ``simulation.warmup_s``, 1 s by default, as the spec requires)."""

WRAPPER = """
import sys, time
from dea_ic_cli import pipeline
_step = pipeline.simulate_step
def _timed(*a, **k):
    t0 = time.perf_counter()
    try:
        return _step(*a, **k)
    finally:
        print(f"SIMULATE_STEP_S {time.perf_counter() - t0:.6f}", file=sys.stderr)
pipeline.simulate_step = _timed
from dea_ic_cli.cli import main
sys.argv = ["dea-ic"] + sys.argv[1:]
main()
"""
"""Runs `dea-ic <args>` with ``pipeline.simulate_step`` timed (both revisions import it from the
pipeline module when the simulate command runs)."""

PRINTED = re.compile(r"rig\s+\w+: ([0-9.]+) s simulated in ([0-9.]+) s wall")


@dataclass
class Tree:
    label: str
    python: Path
    cwd: Path


@dataclass
class Row:
    tree: Tree
    storage: dict[str, str]
    label: str
    runs: dict[float, list[dict]] = field(default_factory=dict)


def _sh(args: list[str], **kw) -> subprocess.CompletedProcess:
    res = subprocess.run(args, capture_output=True, text=True, **kw)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} exited {res.returncode}:\n{res.stdout}{res.stderr}")
    return res


def old_tree(rev: str, fresh: bool) -> Tree:
    """The revision ``rev`` exported and installed into its own venv (built once, then reused)."""
    commit = _sh(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"]).stdout.strip()
    home = OUT / f"before-{commit[:7]}"
    stamp = home / ".installed"
    if fresh or not stamp.exists():
        shutil.rmtree(home, ignore_errors=True)
        (home / "src").mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(home / "src")], input=archive, check=True)
        t0 = time.perf_counter()
        _sh([sys.executable, "-m", "venv", str(home / "venv")])
        _sh([str(home / "venv" / "bin" / "python"), "-m", "pip", "install", "--quiet", "-e", str(home / "src")])
        stamp.write_text(commit + "\n")
        print(f"built {home} ({commit[:12]}) in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return Tree(f"before ({commit[:7]})", home / "venv" / "bin" / "python", home)


def current_tree() -> Tree:
    head = _sh(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"]).stdout.strip()
    dirty = _sh(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"]).stdout.strip()
    return Tree(f"after ({head}{'+' if dirty else ''})", Path(sys.executable), ROOT)


def write_spec(folder: Path, base: dict, name: str, duration_s: float, storage: dict[str, str]) -> Path:
    """A copy of the spec with its duration (and storage keys) replaced, as ``folder/<name>.yaml``."""
    spec = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    spec["simulation"] = {**spec.get("simulation", {}), "duration_s": duration_s, **storage}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def measure(tree: Tree, spec: Path, results: Path) -> dict:
    """Run `dea-ic simulate SPEC --out RESULTS --mode rig` in a fresh process; its wall time, the
    step's wall time, the printed real-time factor and its peak RSS."""
    args = ["simulate", str(spec), "--out", str(results), "--mode", "rig"]
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen([str(tree.python), "-c", WRAPPER, *args], cwd=tree.cwd, stdout=fo, stderr=fe)
        _, status, usage = os.wait4(proc.pid, 0)  # reaped here: the rusage of this one process
        wall = time.perf_counter() - t0
        proc.returncode = code = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
    if code != 0:
        raise RuntimeError(f"{tree.label}: {' '.join(args)} exited {code}:\n{out}\n{err}")
    step = re.search(r"SIMULATE_STEP_S ([0-9.]+)", err)
    printed = PRINTED.search(out)
    written = sum(p.stat().st_size for p in (results / spec.stem).glob("*.h5") if p.name != "design.h5")
    return dict(wall_s=wall, step_s=float(step.group(1)) if step else float("nan"),
                printed_rtf=float(printed.group(1)) / float(printed.group(2)) if printed else float("nan"),
                peak_rss_MB=usage.ru_maxrss / 1024.0,
                file_MB=written / 1e6, load=os.getloadavg()[0])


def design(tree: Tree, spec: Path, results: Path) -> None:
    _sh([str(tree.python.parent / "dea-ic"), "design", str(spec), "--out", str(results)], cwd=tree.cwd)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default=DEFAULT_REV, help="the older revision (default %(default)s)")
    ap.add_argument("--spec", type=Path, default=ROOT / "specs" / "fig8a.yaml")
    ap.add_argument("--short-s", type=float, default=20.0, help="duration of the timed runs")
    ap.add_argument("--long-s", type=float, default=600.0, help="duration of the peak-memory run (0: none)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fresh", action="store_true", help="rebuild the older revision's venv")
    a = ap.parse_args(argv)
    before, after = old_tree(a.rev, a.fresh), current_tree()
    base = yaml.safe_load(a.spec.read_text())
    name = a.spec.stem
    f32, raw = {"storage_dtype": "float32"}, {"storage_compression": "none"}
    rows = [Row(before, {}, "float64, gzip (the only storage)"), Row(after, {}, "float64, gzip (default)"),
            Row(after, f32, "float32, gzip"), Row(after, raw, "float64, none"), Row(after, {**f32, **raw}, "float32, none")]
    long_rows = [rows[0], rows[1], rows[3]]
    with tempfile.TemporaryDirectory(dir=OUT if OUT.exists() else None, prefix="before-after-") as tmp:
        tmp = Path(tmp)
        folders = {}
        for i, row in enumerate(rows):
            for dur in (WARMUP_S, a.short_s) + ((a.long_s,) if row in long_rows and a.long_s > 0 else ()):
                folder = tmp / f"r{i}-{dur:g}"
                spec = write_spec(folder, base, name, dur, row.storage)
                design(row.tree, spec, folder / "results")
                folders[i, dur] = spec, folder / "results"
        for tree in (before, after):  # load (or compile) each tree's numba cache
            i = next(i for i, r in enumerate(rows) if r.tree is tree)
            measure(tree, *folders[i, WARMUP_S])
        for _ in range(a.repeats):
            for i, row in enumerate(rows):
                row.runs.setdefault(a.short_s, []).append(measure(row.tree, *folders[i, a.short_s]))
        if a.long_s > 0:
            for row in long_rows:
                i = rows.index(row)
                row.runs[a.long_s] = [measure(row.tree, *folders[i, a.long_s])]
    lines = [f"dea-ic simulate before vs after: spec {a.spec.relative_to(ROOT) if a.spec.is_relative_to(ROOT) else a.spec} "
             f"(duration replaced), rig mode, full rate; {os.cpu_count()} cores; real-time factor = simulated s / wall s",
             f"{'tree':18s} {'storage':34s} {'run':>6s} {'process':>15s} {'simulate step':>15s} {'printed':>8s} "
             f"{'peak RSS':>9s} {'file':>8s} {'load':>5s}"]
    for dur in (a.short_s, a.long_s):
        for row in rows:
            ms = row.runs.get(dur)
            if not ms:
                continue
            med = {k: statistics.median(m[k] for m in ms) for k in ms[0]}
            lines.append(f"{row.tree.label:18s} {row.label:34s} {dur:5g}s {med['wall_s']:6.2f}s {dur / med['wall_s']:5.0f}x "
                         f"{med['step_s']:6.2f}s {dur / med['step_s']:5.0f}x {med['printed_rtf']:7.0f}x "
                         f"{med['peak_rss_MB']:6.0f} MB {med['file_MB']:5.0f} MB "
                         f"{'/'.join(format(m['load'], '.1f') for m in ms)}")
    for row in long_rows:  # the fixed costs (start-up, numba cache, design, file header) cancel
        if a.long_s > 0 and row.runs.get(a.long_s):
            short = statistics.median(m["step_s"] for m in row.runs[a.short_s])
            extra = row.runs[a.long_s][0]["step_s"] - short
            lines.append(f"{row.tree.label:18s} {row.label:34s} marginal rate of the simulate step from {a.short_s:g} s "
                         f"to {a.long_s:g} s: {(a.long_s - a.short_s) / extra:.0f}x real time")
    lines.append(f"{a.short_s:g} s rows: median of {a.repeats} (rows interleaved); {a.long_s:g} s rows: one run each. "
                 f"process: the whole `dea-ic simulate` (start-up and imports included); simulate step: "
                 f"pipeline.simulate_step (reading the design, the run, writing the file); printed: what simulate "
                 f"prints (before: the kernel call alone; after: the run with its writing); file: the results file "
                 f"simulate wrote (before: simulation.h5; after: traces.h5); load: 1-minute load average after each run.")
    text = "\n".join(lines) + "\n"
    OUT.mkdir(exist_ok=True)
    (OUT / "before_after.txt").write_text(text)
    print(text, end="")
    return text


if __name__ == "__main__":
    main()
