"""batch never takes a damaged output for up to date, and --force repairs damaged results
without reading them first."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
from pathlib import Path

import h5py
import pytest
from conftest import FAST_DESIGN, QUICK_RUN, run_cli

pytestmark = pytest.mark.slow

SPEC = FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n"


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("repair")
    (d / "specs").mkdir()
    (d / "specs" / "r.yaml").write_text(SPEC)
    res = run_cli(["batch", "specs", "--jobs", "1"], d)
    assert res.code == 0, res.err
    return d


@pytest.fixture
def work(base, tmp_path) -> Path:
    w = tmp_path / "w"
    shutil.copytree(base, w)
    return w


def _batch(work: Path, *extra: str) -> dict:
    res = run_cli(["batch", "specs", "--jobs", "1", *extra], work)
    assert res.code == 0, res.out + res.err
    return next(csv.DictReader((work / "results" / "summary.csv").open()))


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _vouch(work: Path, rel: str) -> None:
    """Make the manifest record the damaged bytes of ``rel`` as what its step wrote."""
    m = work / "results" / "r" / "manifest.json"
    data = json.loads(m.read_text())
    sha = hashlib.sha256((work / "results" / "r" / rel).read_bytes()).hexdigest()
    for step in data["steps"].values():
        if rel in step["outputs"]:
            step["outputs"][rel] = sha
    m.write_text(json.dumps(data))


def _readable(work: Path) -> None:
    """The repaired files read back, belong together, and the manifest vouches for all of them."""
    from dea_ic_cli.identity import step_is_current
    from dea_ic_cli.io.hdf5 import read_design, read_traces

    r = work / "results" / "r"
    df, tf = read_design(r / "design.h5"), read_traces(r / "traces.h5")
    assert tf.design_sha256 == df.design_sha256
    rec = json.loads((r / "manifest.json").read_text())["steps"]
    for step in ("design", "simulate", "report"):
        assert step_is_current(r, step, rec[step]["key"]) is None, step


@pytest.mark.parametrize("damage, steps", [
    (lambda w: _truncate(w / "results/r/design.h5"), "design"),
    (lambda w: _truncate(w / "results/r/traces.h5"), "simulate"),  # same runs: the figures stay valid
    (lambda w: (w / "results/r/figures/run_r.png").write_bytes(b"not a png"), "report"),
    (lambda w: (w / "results/r/figures/statics.png").unlink(), "report"),
    (lambda w: (w / "results/r/manifest.json").write_text("{"), "design+simulate+report"),
])
def test_a_damaged_output_reruns_its_step(work, damage, steps):
    assert _batch(work)["steps"] == "up to date"
    damage(work)
    assert _batch(work)["steps"] == steps
    assert _batch(work)["steps"] == "up to date"
    _readable(work)


@pytest.mark.parametrize("rel, steps", [("design.h5", "design"), ("traces.h5", "simulate")])
def test_a_damaged_output_the_manifest_vouches_for_is_redone(work, rel, steps):
    """The bytes match the manifest (it was edited too), but the file does not read back."""
    with h5py.File(work / "results/r" / rel, "a") as f:
        if rel == "design.h5":
            del f["design/K"]
        else:
            del f["metrics/ideal"].attrs["peak_v_kV"]
    _vouch(work, rel)
    assert _batch(work)["steps"] == steps
    _readable(work)


def test_force_repairs_damaged_design_and_traces(work):
    _truncate(work / "results/r/design.h5")
    (work / "results/r/traces.h5").write_bytes(b"garbage")
    row = _batch(work, "--force")
    assert row["steps"] == "design+simulate+report" and row["error"] == ""
    _readable(work)
