"""Fault campaign: real machine faults (nothing injected) against the command line.

    python benchmarks/fault_campaign.py [SOURCE_TREE]

runs each command as a subprocess (``python -m dea_ic_cli.cli``, with SOURCE_TREE first on
PYTHONPATH, default: this checkout) against a copy of a small experiment's complete results and
counts the faults handled cleanly: exit code neither 0 nor 1 nor a signal, one ``error:`` line,
no traceback, every earlier result byte for byte intact, no temporary file left (for the kill
and the two batches: as stated on their lines).  The faults: ``--out`` naming a file, a file-size
limit (RLIMIT_FSIZE, EFBIG), a full tmpfs, a tmpfs that fills up during the write (the case that
crashed HDF5 with SIGSEGV), a read-only remount, a kill -9 during a write followed by the next
run, and two batches at once on one folder.  The tmpfs cases need user namespaces
(``unshare -rm``) and are left out, saying so, where there are none.

Not part of ``make bench``; the same faults are tested (more briefly) in tests/test_faults.py
and tests/test_lock.py.
"""

from __future__ import annotations

import hashlib
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = ("design: {grid_points: 12, y_min_mm: 2.2, y_max_mm: 3.2}\n"
        "simulation: {duration_s: 0.6, warmup_s: 0.2, modes: [ideal, rig]}\n"
        "force: {kind: sine, frequency_hz: 2.0, mean_N: 0.04, amplitude_N: 0.02}\nprofile: {k_star_N_per_mm: 0.2}\n")
COMMANDS = (["design", "q.yaml"], ["simulate", "q.yaml"], ["report", "q.yaml"])
NAMESPACE_CASES = {
    "full tmpfs": "dd if=/dev/zero of=filler bs=64k 2>/dev/null || true",
    "tmpfs filling up mid-write": 'avail=$(df -k --output=avail "$MNT" | tail -1); '
                                  "dd if=/dev/zero of=filler bs=1k count=$((avail - 100)) 2>/dev/null",
    "read-only file system": 'mount -o remount,ro "$MNT"',
}


def main() -> None:
    src = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1]).resolve()
    env = dict(os.environ, PYTHONPATH=str(src))
    tmp = Path(tempfile.mkdtemp(prefix="dea-ic-faults-"))

    def cli(args, cwd, fsize=None):
        def limit():
            if fsize:
                resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
        return subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", *args], cwd=cwd, env=env, capture_output=True,
                              text=True, preexec_fn=limit, check=False)

    base = tmp / "base"
    (base / "specs").mkdir(parents=True)
    (base / "q.yaml").write_text(SPEC)
    (base / "specs" / "q.yaml").write_text(SPEC)
    for c in COMMANDS:
        r = cli(c, base)
        if r.returncode != 0:
            sys.exit(f"setting up: {' '.join(c)} failed: {r.stderr}")

    def work() -> Path:
        w = Path(tempfile.mkdtemp(dir=tmp)) / "w"
        shutil.copytree(base, w)
        return w

    def sums(folder: Path) -> dict[str, str]:
        return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(folder.rglob("*")) if p.is_file() and ".tmp-" not in p.name and p.name != ".lock"}

    def temps(folder: Path) -> int:
        return len(list(folder.rglob(".*.tmp-*")))

    def one_line(r) -> bool:
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        return bool(lines) and lines[-1].startswith("error:") and sum(ln.startswith("error:") for ln in lines) == 1

    rows: list[tuple[str, bool, str]] = []
    for c in COMMANDS:
        w = work()
        (w / "afile").write_text("x")
        r = cli([*c, "--out", "afile"], w)
        rows.append((f"--out a file: {c[0]}", r.returncode not in (0, 1) and r.returncode > 0 and one_line(r)
                     and "Traceback" not in r.stderr, f"rc={r.returncode}"))
    for c, fsize in zip(COMMANDS, (64 << 10, 1 << 20, 128 << 10)):
        w = work()
        before = sums(w / "results")
        r = cli(c, w, fsize)
        ok = r.returncode not in (0, 1) and r.returncode > 0 and one_line(r) and "Traceback" not in r.stderr
        ok = ok and sums(w / "results") == before and temps(w) == 0
        rows.append((f"file-size limit: {c[0]}", ok, f"rc={r.returncode} temporary files {temps(w)}"))

    probe = subprocess.run(["unshare", "-rm", "true"], capture_output=True, check=False) if shutil.which("unshare") \
        else None
    for label, prepare in NAMESPACE_CASES.items():
        if probe is None or probe.returncode != 0:
            print(f"left out ({label}): no user namespaces (unshare -rm)")
            continue
        w = work()
        mnt, logs = Path(tempfile.mkdtemp(dir=tmp)), Path(tempfile.mkdtemp(dir=tmp))
        (logs / "sums").write_text("".join(f"{h}  results/{rel}\n" for rel, h in sums(w / "results").items()))
        script = f'''mount -t tmpfs -o size=8m tmpfs "$MNT"; cp -r "$WORK"/. "$MNT"/; cd "$MNT"; {prepare}
for c in "design q.yaml" "simulate q.yaml" "report q.yaml" "batch specs --force"; do
  "$PY" -m dea_ic_cli.cli $c > "$LOGS/o" 2> "$LOGS/e"; rc=$?
  echo "R|$c|$rc|$(find . -name '.*.tmp-*' | wc -l)|$(grep -c Traceback "$LOGS/e")|$(grep -c '^error:' "$LOGS/e")|\
$(sha256sum -c --quiet "$LOGS/sums" >/dev/null 2>&1 && echo 1 || echo 0)"
done'''
        out = subprocess.run(["unshare", "-rm", "bash", "-c", script], capture_output=True, text=True, check=False,
                             env=dict(env, MNT=str(mnt), LOGS=str(logs), WORK=str(w), PY=sys.executable)).stdout
        for ln in out.splitlines():
            if ln.startswith("R|"):
                _, c, rc, t, tb, el, intact = ln.split("|")
                ok = 1 < int(rc) < 128 and t == "0" and tb == "0" and el == "1" and intact == "1"
                rows.append((f"{label}: {c.split()[0]}", ok, f"rc={rc} temporary files {t} tracebacks {tb} "
                                                            f"error lines {el} intact {intact == '1'}"))

    w = work()
    (w / "q.yaml").write_text(SPEC.replace("duration_s: 0.6", "duration_s: 20.0"))
    p = subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli", "simulate", "q.yaml", "--force"], cwd=w, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = w / "results" / "q" / f".traces.h5.tmp-{p.pid}"
    t0 = time.monotonic()
    while not partial.exists() and p.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    (w / "q.yaml").write_text(SPEC)
    r = cli(["simulate", "q.yaml"], w)
    rows.append(("kill -9 while writing, then the next run", r.returncode == 0 and temps(w) == 0,
                 f"next run rc={r.returncode}, temporary files left {temps(w)}"))

    w = work()
    shutil.rmtree(w / "results")
    (w / "specs" / "b.yaml").write_text(SPEC.replace("k_star_N_per_mm: 0.2", "k_star_N_per_mm: 0.25"))
    procs = [subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli", "batch", "specs", "--jobs", "1"], cwd=w, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [x.communicate() for x in procs]
    designed = sum("design" in ln.split()[2] for o, _ in outs for ln in o.splitlines() if ln.startswith(("ok ", "FAIL")))
    rows.append(("two batches at once on one folder", all(x.returncode == 0 for x in procs) and designed == 2,
                 f"rc={[x.returncode for x in procs]}, 2 specs designed {designed} times"))

    print(f"{src}: faults handled cleanly {sum(ok for _, ok, _ in rows)}/{len(rows)}")
    for name, ok, detail in rows:
        print(f"  {'clean' if ok else 'NOT  '}  {name}: {detail}")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
