"""Command-line conventions (docs/cli.md, "Output"): --json on every command with one error
object, --quiet, -v after the command, -V, plain usage errors, help text, paths relative to the
working directory, progress only on a terminal.

The terminal cases run the console entry point in a subprocess whose stderr is a pseudo-terminal
(python ``pty``), with TERM=xterm, TERM=dumb and NO_COLOR, and with stderr piped.
"""

from __future__ import annotations

import json
import os
import pty
import re
import select
import subprocess
import sys
import time

import pytest
from conftest import FAST_DESIGN, QUICK_RUN, ROOT, run_cli, write_spec

LIN = FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n"
"""A spec that designs in ~0.2 s and simulates one second of the ideal mode."""
BOX_CHARS = re.compile("[\u2500-\u257f]")
"""Box-drawing characters (rich's panels)."""
ANSI = re.compile(r"\x1b\[")
ANSI_COLOR = re.compile(r"\x1b\[(?:[0-9;]*;)?(?:3[0-7]|9[0-7]|38;[25])")
"""Foreground colour SGR codes (what NO_COLOR turns off; cursor movement and bold may stay)."""
COMMANDS = ("validate", "statics", "design", "verify", "simulate", "report", "export", "batch", "montecarlo",
            "sweep")
PTY_TIMEOUT_S = 120.0


def _json(res) -> dict:
    """The one JSON object a --json command prints on stdout (the whole stdout parses)."""
    return json.loads(res.out)


@pytest.fixture(scope="module")
def designed_dir(tmp_path_factory):
    """A folder with lin.yaml designed and simulated (the current experiment)."""
    d = tmp_path_factory.mktemp("conv")
    write_spec(d, "lin", LIN)
    assert run_cli(["design", "lin.yaml", "-q"], d).code == 0
    assert run_cli(["simulate", "-q"], d).code == 0
    return d


# -- --json ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_every_command_that_reports_has_json(designed_dir):
    d = designed_dir
    docs = {}
    for args in (["validate", "lin.yaml"], ["statics", "lin.yaml"], ["design", "lin.yaml"],
                 ["verify", "results/lin/design.h5"], ["simulate"], ["report"]):
        res = run_cli(args + ["--json"], d)
        assert res.code == 0, (args, res.err)
        doc = docs[args[0]] = _json(res)
        assert doc["command"] == args[0] and "error" not in doc, args
    run = docs["simulate"]["experiments"][0]["runs"]["ideal"]
    assert run["status"] == "completed" and run["metrics"]["rms_e_i_mm"] > 0
    assert docs["simulate"]["experiments"][0]["traces_file"] == "results/lin/traces.h5"  # relative, as printed
    assert (docs["simulate"]["experiments"][0]["storage_dtype"],
            docs["simulate"]["experiments"][0]["storage_compression"]) == ("float64", "gzip")
    assert "results/lin/figures/run_lin.png" in docs["report"]["experiments"][0]["figures"]
    assert docs["verify"]["passed"] is True and all(c["passed"] for c in docs["verify"]["checks"])
    statics = docs["statics"]
    assert statics["inside_usable"] is True and statics["force_windows_N"][0][0] < 0.02 < statics["force_windows_N"][0][1]


@pytest.mark.parametrize("args, spec_text, code, kind", [
    (["validate", "bad.yaml"], "profile: {kind: linaer}\n", 2, "spec"),
    (["design", "bad.yaml"], FAST_DESIGN + "shaping: {M_s: 0.8}\n", 3, "infeasible"),
    (["simulate", "nowhere.yaml"], None, 2, "spec"),
    (["report"], None, 2, "usage"),
    (["verify", "missing.h5"], None, 6, "results_file"),
    (["batch", "no-such-folder"], None, 2, "usage"),
    (["design", "--bogus"], None, 2, "usage"),
    (["montecarlo", "bad.yaml", "--vary", "plant.reference.xi=[0.5,1.5]"], LIN, 2, "usage"),
    (["sweep", "bad.yaml", "--grid", "shaping.omega_k_rad_per_s=5,-1"], LIN, 2, "usage"),
])
def test_json_failures_print_one_object_with_the_error(tmp_path, args, spec_text, code, kind):
    if spec_text is not None:
        write_spec(tmp_path, "bad", spec_text)
    res = run_cli(args + ["--json"], tmp_path)
    assert res.code == code, res.err
    doc = _json(res)
    assert set(doc["error"]) == {"code", "kind", "message"}
    assert doc["error"]["code"] == code and doc["error"]["kind"] == kind
    assert res.err.strip().splitlines()[-1] == f"error: {doc['error']['message']}"


def test_a_failed_design_keeps_its_result_next_to_the_error(tmp_path):
    write_spec(tmp_path, "hard", FAST_DESIGN + "shaping: {M_s: 0.8}\n")
    doc = _json(run_cli(["design", "hard.yaml", "--json"], tmp_path))
    assert doc["status"] == "infeasible" and doc["K"] is None and doc["error"]["kind"] == "infeasible"


# -- options, help ---------------------------------------------------------------------------------
def test_quiet_verbose_after_the_command_and_version(designed_dir):
    d = designed_dir
    res = run_cli(["design", "lin.yaml", "--quiet"], d)
    assert res.code == 0 and res.out == ""
    res = run_cli(["-q", "design", "lin.yaml"], d)
    assert res.code == 0 and res.out == ""
    for args in (["validate", "lin.yaml", "-v"], ["-v", "validate", "lin.yaml"], ["validate", "-v", "lin.yaml"]):
        assert run_cli(args, d).code == 0, args
    for flag in ("-V", "--version"):
        res = run_cli([flag], d)
        assert res.code == 0 and re.fullmatch(r"dea-ic \S+\n", res.out)


def test_verbose_shows_every_settling_time(tmp_path):
    write_spec(tmp_path, "am", FAST_DESIGN + "profile: {k_star_N_per_mm: 0.2}\n"
               "simulation: {duration_s: 2.0, warmup_s: 0.2, modes: [ideal]}\n"
               "force: {kind: am_square, low_N: 0.02, high_N: 0.06, carrier_period_s: 0.4, envelope_period_s: 0.8}\n")
    res = run_cli(["simulate", "am.yaml"], tmp_path)
    assert res.code == 0, res.err
    assert re.search(r"settling: \d+ steps, median [\d.]+ s, worst [\d.]+ s", res.out)
    assert "settling after each step" not in res.out
    res = run_cli(["simulate", "am.yaml", "-v"], tmp_path)
    assert "settling after each step (s): " in res.out


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help_is_plain_and_every_command_has_json(cmd, tmp_path):
    res = run_cli([cmd, "--help"], tmp_path)
    assert res.code == 0
    assert "<bool>" not in res.out and not BOX_CHARS.search(res.out)
    assert "--json" in res.out and "--quiet" in res.out and "--verbose" in res.out
    if cmd == "batch":
        assert "[default: 0]" not in res.out and "[default: the number of cores]" in res.out


def test_shell_completion_is_offered(tmp_path):
    res = run_cli(["--help"], tmp_path)
    assert "--install-completion" in res.out and "--show-completion" in res.out


def test_usage_errors_are_one_plain_line(tmp_path):
    for args, start in ((["design", "--bogus"], "error: dea-ic design: No such option: --bogus"),
                        (["design"], "error: dea-ic design: Missing argument 'SPEC'."),
                        (["frobnicate"], "error: dea-ic: No such command 'frobnicate'."),
                        (["simulate", "--mode", "both"], "error: dea-ic simulate: Invalid value for '--mode'")):
        res = run_cli(args, tmp_path)
        assert res.code == 2, args
        lines = res.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(start), (args, res.err)
        assert not BOX_CHARS.search(res.err + res.out)


@pytest.mark.slow
def test_paths_are_relative_to_the_working_directory(designed_dir):
    """The current experiment is recorded with absolute paths; what is printed is relative."""
    res = run_cli(["simulate"], designed_dir)
    assert res.code == 0 and "  -> results/lin/traces.h5" in res.out
    assert str(designed_dir) not in res.out + res.err
    res = run_cli(["report"], designed_dir)
    assert "  results/lin/figures/statics.png" in res.out and str(designed_dir) not in res.out + res.err


# -- a real terminal -------------------------------------------------------------------------------
def _run_with_tty_stderr(args, cwd, env_extra) -> tuple[int, str, str]:
    """Run the console entry point with stderr (and stdin) on a pseudo-terminal and stdout piped;
    returns (exit code, stdout, what the terminal received)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "TERM", "FORCE_COLOR")}
    env.update(env_extra)
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "dea_ic_cli.cli", *args], cwd=cwd, env=env, stdin=slave,
                            stdout=subprocess.PIPE, stderr=slave, close_fds=True)
    os.close(slave)
    received = b""
    deadline = time.monotonic() + PTY_TIMEOUT_S
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.1)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: every process holding the terminal has closed it
                chunk = b""
            if not chunk:
                break
            received += chunk
        elif proc.poll() is not None:
            break
    os.close(master)
    out = proc.stdout.read().decode()
    return proc.wait(timeout=10), out, received.decode(errors="replace")


@pytest.mark.slow
@pytest.mark.parametrize("env, live", [({"TERM": "xterm-256color"}, True), ({"TERM": "xterm", "NO_COLOR": "1"}, True),
                                       ({"TERM": "dumb"}, False)])
def test_progress_on_a_terminal(designed_dir, env, live):
    code, out, tty = _run_with_tty_stderr(["simulate"], designed_dir, env)
    assert code == 0, tty
    assert out.startswith("experiment: lin (current)\n") and not ANSI.search(out)  # stdout piped: plain
    if live:
        assert "lin ideal" in tty and ANSI.search(tty)  # a bar redrawn in place
    else:
        assert "lin ideal ..." in tty and not ANSI.search(tty)  # TERM=dumb: one plain line per run
    if env.get("NO_COLOR"):
        assert not ANSI_COLOR.search(tty)


@pytest.mark.slow
@pytest.mark.parametrize("env", [{"TERM": "xterm"}, {"TERM": "dumb"}, {"TERM": "xterm", "NO_COLOR": "1"}])
def test_usage_errors_are_plain_on_a_terminal_too(tmp_path, env):
    code, out, tty = _run_with_tty_stderr(["design", "--bogus"], tmp_path, env)
    assert code == 2
    assert not BOX_CHARS.search(tty) and not ANSI.search(tty)
    lines = tty.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: dea-ic design: No such option: --bogus")
    assert lines[0].endswith("(see 'dea-ic design --help')")


@pytest.mark.slow
def test_a_study_reports_through_the_same_layer(tmp_path, dask_scheduler):
    """montecarlo: the progress bar on a terminal counts samples; piped, --json is the summary and
    nothing else, --quiet prints nothing; paths relative.  (Two draws of a one-second ideal run
    without the certificate: the second and third invocations reuse the stored samples.)"""
    write_spec(tmp_path, "lin", LIN)
    args = ["montecarlo", "lin.yaml", "--n", "2", "--vary", "plant.reference.C10_MPa=5%", "--modes", "ideal",
            "--certificate", "off", "--scheduler", dask_scheduler]
    code, out, tty = _run_with_tty_stderr(args, tmp_path, {"TERM": "xterm"})
    assert code == 0, tty
    assert "montecarlo of lin" in tty and ANSI.search(tty)  # the bar, on stderr
    assert out.startswith("montecarlo: 2 samples x 1 mode(s) (ideal), 1 s each  ->  results/lin/montecarlo\n")
    assert "ran 2 samples (0 already stored)" in out and not ANSI.search(out)
    res = subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", *args, "--json"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=PTY_TIMEOUT_S, env=dict(os.environ, TERM="xterm"))
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["command"] == "montecarlo" and "error" not in doc
    assert (doc["ran"], doc["reused"], doc["errors"]) == (0, 2, 0) and doc["modes"]["ideal"]["runs"] == 2
    assert doc["folder"] == "results/lin/montecarlo" and "results/lin/montecarlo/table.csv" in doc["files"]
    assert doc["study"]["spec"] == "lin.yaml"
    assert "montecarlo of" not in res.stderr and not ANSI.search(res.stderr)  # piped: no bar
    assert str(tmp_path) not in res.stdout + res.stderr
    res = run_cli([*args, "-q"], tmp_path)
    assert res.code == 0 and res.out == "", res.out


@pytest.mark.slow
def test_no_progress_when_piped(designed_dir):
    res = subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", "simulate"], cwd=designed_dir, capture_output=True,
                         text=True, timeout=PTY_TIMEOUT_S, env=dict(os.environ, TERM="xterm"), check=False)
    assert res.returncode == 0, res.stderr
    assert "lin ideal" not in res.stderr and not ANSI.search(res.stderr + res.stdout)


def test_the_console_script_is_installed():
    assert (ROOT / "pyproject.toml").read_text().count('dea-ic = "dea_ic_cli.cli:main"') == 1
