"""Shared fixtures, helpers, small specs and tolerances of the test suite.

Constants are imported by the test modules (``from conftest import ...``); fixtures are found by
pytest.  Every tolerance says where its size comes from.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dea_ic_cli.model.plant import ReferencePlant
from dea_ic_cli.sim.trace import SIGNALS, Metrics, Trace

ROOT = Path(__file__).resolve().parents[1]
SPECS_DIR = ROOT / "specs"

# -- small specs ---------------------------------------------------------------------------------
FAST_DESIGN = "design: {grid_points: 12, y_min_mm: 2.2, y_max_mm: 3.2}\n"
"""A 12-point design grid on the domain of specs/fig8c.yaml, for the k* = 0.2 N/mm specs: the
synthesis takes ~0.2 s and its gain passes every check on the 120-point dense grid (the default
0.5-5 mm domain asks for a gain the self-sensed rig loop cannot carry)."""

DESIGNED_SPEC = ("name: lin\nprofile: {k_star_N_per_mm: 0.013}\n"
                 "design: {grid_points: 20, y_min_mm: 0.9, y_max_mm: 2.9}\n")
"""The soft linear spring of Fig. 8(a) on a 20-point grid over its domain: designed and verified."""

INFEASIBLE_SPEC = "name: tight\nshaping: {M_s: 0.5}\ndesign: {grid_points: 20}\n"
"""M_s = 0.5 puts the shaping filter's own feedthrough 1/M_s = 2 above lambda = 1: infeasible
for every K, decided before any solver runs."""

QUICK_RUN = ("simulation: {duration_s: 1.0, warmup_s: 0.3, modes: [ideal]}\n"
             "force: {kind: sine, frequency_hz: 1.0, mean_N: 0.04, amplitude_N: 0.02}\n")
"""One second of the ideal run on a 1 Hz sine inside the k* = 0.2 N/mm window: ~0.1 s to simulate."""

COMPLETE_SPEC = ("design: {grid_points: 12, y_min_mm: 2.2, y_max_mm: 3.2}\n"
                 "simulation: {duration_s: 0.6, warmup_s: 0.2, modes: [ideal, rig]}\n"
                 "force: {kind: sine, frequency_hz: 2.0, mean_N: 0.04, amplitude_N: 0.02}\n"
                 "profile: {k_star_N_per_mm: 0.2}\n")
"""Both runs of the 0.2 N/mm spring for 0.6 s: real results with every group and figure the CLI
writes (design.h5 ~0.2 MB, traces.h5 ~2.5 MB); the ``complete_results`` fixture."""

# -- synthetic traces ----------------------------------------------------------------------------
SYNTH_RATE_HZ = 2000.0
SYNTH_DURATION_S = 4.0


def synthetic_runs(k_star_N_per_mm: float = 0.013, y0_star_mm: float = 2.9, rate_hz: float = SYNTH_RATE_HZ,
                   duration_s: float = SYNTH_DURATION_S, seed: int = 0) -> tuple[dict[str, Trace], dict[str, Metrics]]:
    """Plausible ideal and rig runs of a linear profile under a 0.5 Hz sine force.

    Not a simulation: y follows y* (2) with a small lag, the rig adds sensing and load-cell noise
    and a 1 kHz probe on v_dea.  Every signal of SIGNALS is present, so storage and figure tests do
    not depend on the simulator.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    f_ref = 0.016 + 0.010 * np.sin(2 * np.pi * 0.5 * t - np.pi / 2)
    traces, metrics = {}, {}
    for mode, noise, lag in (("ideal", 0.0, 0.02), ("rig", 1.0, 0.05)):
        f_dea = f_ref + noise * 3e-4 * rng.standard_normal(t.size)
        y_star = y0_star_mm - f_dea / k_star_N_per_mm
        y = y0_star_mm - (0.016 + 0.010 * np.sin(2 * np.pi * 0.5 * (t - lag) - np.pi / 2)) / k_star_N_per_mm
        y_hat = y + noise * 0.01 * rng.standard_normal(t.size)
        v_cmd = np.clip(0.8 + 60 * (f_ref - 0.006), 0, 2.5)
        sig = {k: np.zeros(t.size) for k in SIGNALS}
        sig.update(f_ref=f_ref, f_meas=f_dea if noise else f_ref, f_dea=f_dea, y=y, y_hat=y_hat, y_star=y_star,
                   e_i=y_hat - y_star, e_i_true=y - y_star, x2=np.gradient(y, t), x2_hat=np.gradient(y_hat, t),
                   u=v_cmd**2, u_raw=v_cmd**2, v_cmd=v_cmd,
                   v_dea=v_cmd + noise * 0.05 * np.sin(2 * np.pi * 1000 * t),
                   Ce_hat=ReferencePlant().Ce_nF(y) * (1 + 0.01 * rng.standard_normal(t.size)) if noise
                   else np.full(t.size, np.nan))
        traces[mode] = Trace(mode=mode, time_s=t, signals=sig, rates_hz=dict(acquisition=rate_hz, control=5000.0),
                             decimate=1, scheme="synthetic test data", wall_s=0.01)
        e = y - y_star
        metrics[mode] = Metrics(rms_e_i_mm=float(np.sqrt(np.mean(e**2))), peak_e_i_mm=float(np.abs(e).max()),
                                settling_times_s=(0.2, float("nan")), settling_band_mm=0.05,
                                sensing_rms_mm=float(np.sqrt(np.mean((y_hat - y) ** 2))),
                                stroke_mm=float(np.ptp(y)), saturation_share=0.0, peak_v_kV=float(v_cmd.max()),
                                in_domain=True, warmup_s=0.5, static_e_i_mm=float(abs(np.mean(e))))
    return traces, metrics


# -- the command line ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CliResult:
    code: int
    out: str
    err: str


def run_cli(args: list[str], cwd: Path) -> CliResult:
    """Invoke the CLI in-process in ``cwd``; exceptions are not caught (a bug fails the test)."""
    from dea_ic_cli.cli import app

    old = os.getcwd()
    os.chdir(cwd)
    try:
        res = CliRunner().invoke(app, args, catch_exceptions=False)
    finally:
        os.chdir(old)
    return CliResult(res.exit_code, res.stdout, res.stderr)


def write_spec(folder: Path, name: str, text: str) -> Path:
    p = folder / f"{name}.yaml"
    p.write_text(text)
    return p


# -- the compiled kernels, once -----------------------------------------------------------------------
WARM_UP_SPEC = FAST_DESIGN + "profile: {k_star_N_per_mm: 0.2}\n" + QUICK_RUN.replace(
    "duration_s: 1.0, warmup_s: 0.3, modes: [ideal]", "duration_s: 0.05, warmup_s: 0.01, modes: [ideal, rig]")
"""Design, simulate (both modes) and store: every kernel of the package is compiled on the way."""


def pytest_configure(config):
    """Under pytest-xdist, compile the numba kernels in the controlling process before the workers
    start: on a cold cache (a fresh machine, or the first run after a core edit) every worker and
    every command a test starts would otherwise compile the same kernels at once (~15 s each).
    Done once per kernel code version (a marker in its cache folder)."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    import tempfile

    from dea_ic_cli.compiled import cache_dir

    where = cache_dir()
    marker = where / "warm-up-done" if where is not None else None
    if marker is not None and marker.exists():
        return
    with tempfile.TemporaryDirectory(prefix="dea-ic-warm-up-") as d:
        write_spec(Path(d), "warm", WARM_UP_SPEC)
        for args in (["design", "warm.yaml", "-q"], ["simulate", "-q"]):
            res = run_cli(args, Path(d))
            if res.code != 0:
                raise pytest.UsageError(f"the kernel warm-up failed: dea-ic {' '.join(args)}: {res.err.strip()}")
    if marker is not None:
        marker.touch()


# -- fixtures ----------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def plant() -> ReferencePlant:
    return ReferencePlant()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def designed():
    """(loaded spec, design, identity) of DESIGNED_SPEC, designed once per session."""
    from dea_ic_cli.design.synthesis import design_from_spec
    from dea_ic_cli.identity import spec_identity
    from dea_ic_cli.spec import parse_spec

    ls = parse_spec(DESIGNED_SPEC)
    return ls, design_from_spec(ls), spec_identity(ls, code_version="code-1")


@pytest.fixture(scope="session")
def infeasible():
    """(loaded spec, design, identity) of INFEASIBLE_SPEC."""
    from dea_ic_cli.design.synthesis import design_from_spec
    from dea_ic_cli.identity import spec_identity
    from dea_ic_cli.spec import parse_spec

    ls = parse_spec(INFEASIBLE_SPEC)
    return ls, design_from_spec(ls), spec_identity(ls, code_version="code-1")


@pytest.fixture(scope="session")
def complete_results(tmp_path_factory) -> Path:
    """A folder with q.yaml (COMPLETE_SPEC) and its complete results (design, simulate, report),
    made once per test run: under pytest-xdist the first worker to ask makes it, under a lock, in
    the run's common temporary folder and the others use it.  Read-only: copy it before a change."""
    import fcntl

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the folder every worker's own temporary folder is in
    d = root / "complete-results"
    with open(root / "complete-results.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "complete-results.done").exists():
            d.mkdir(exist_ok=True)
            (d / "q.yaml").write_text(COMPLETE_SPEC)
            for cmd in (["design", "q.yaml"], ["simulate", "q.yaml"], ["report", "q.yaml"]):
                res = run_cli(cmd, d)
                assert res.code == 0, (cmd, res.err)
            (root / "complete-results.done").touch()
    return d


@pytest.fixture(scope="session")
def dask_scheduler():
    """The address of one local Dask cluster (2 worker processes, started as a study starts its own),
    shared by every study test that does not test the cluster's own start-up, shutdown or worker
    deaths: those pass ``--scheduler`` and skip a cluster start each."""
    from dea_ic_cli.studies.executor import StudyExecutor

    with StudyExecutor(None, 2) as ex:
        yield ex.cluster.scheduler_address


def assert_same(a, b, where: str = "") -> None:
    """Deep equality of (nested) dataclasses as read back from a file: same types (enums stay
    enums, tuples stay tuples), arrays with the same dtype, shape and values (nan equals nan)."""
    import dataclasses
    from enum import Enum

    where = where or type(a).__name__
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{where}: {type(b).__name__} is not an array"
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), f"{where}: values differ"
    elif isinstance(a, Enum):
        assert type(b) is type(a) and a is b, f"{where}: {a!r} != {b!r}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), f"{where}: {b!r} is not a tuple of {len(a)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float):  # np.float64 is a float too; the reader returns Python floats
        assert isinstance(b, float), f"{where}: {b!r} is not a float"
        assert (np.isnan(a) and np.isnan(b)) or a == b, f"{where}: {a!r} != {b!r}"
    elif isinstance(a, (bool, np.bool_)):
        assert type(b) is bool and bool(a) == b, f"{where}: {a!r} != {b!r}"
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} ({type(a).__name__}) != {b!r} ({type(b).__name__})"
