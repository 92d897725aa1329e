"""Identity by content: what makes a result stale and what does not, in one module."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import DESIGNED_SPEC

from dea_ic_cli.design.synthesis import design_from_spec
from dea_ic_cli.errors import SpecError, StaleResultError
from dea_ic_cli.identity import (
    MANIFEST_FILE,
    SpecIdentity,
    check_design_for_spec,
    content_sha256,
    record_step,
    resolved_spec_json,
    simulation_key,
    spec_changes,
    spec_identity,
    step_is_current,
)
from dea_ic_cli.spec import load_spec, parse_spec


def _values(text: str) -> str:
    return spec_identity(parse_spec(text), code_version="c").values_sha256


def test_the_spec_identity_is_its_values_not_its_text():
    base = "name: a\nprofile: {k_star_N_per_mm: 0.013}\ndesign: {lambda: 1, grid_points: 20}\n"
    same = ("# a comment\nname: a\ndesign:\n  grid_points: 20   # trailing comment\n  lambda: 1.0\n"
            "profile: {k_star_N_per_mm: 1.3e-2}\n")
    defaults_spelled_out = base + "shaping: {omega_k_rad_per_s: 15.0, M_s: 2.0}\n"
    assert _values(base) == _values(same) == _values(defaults_spelled_out)
    assert _values(base) != _values(base.replace("0.013", "0.0131"))
    assert _values(base) != _values(base + "simulation: {seed: 3}\n")
    resolved = json.loads(resolved_spec_json(parse_spec(base).spec))
    assert resolved["design"]["lambda"] == 1.0 and resolved["rig"]["force_kp"] == 5.0


def test_the_force_csv_content_is_part_of_the_identity(tmp_path):
    csv = tmp_path / "f.csv"
    csv.write_text("time_s,force_N\n0,0.01\n1,0.02\n")
    spec = tmp_path / "s.yaml"
    spec.write_text("force: {kind: csv, path: f.csv}\n")
    a = spec_identity(load_spec(spec), code_version="c")
    csv.write_text("time_s,force_N\n0,0.01\n1,0.03\n")
    b = spec_identity(load_spec(spec), code_version="c")
    assert a.values_sha256 == b.values_sha256 and a.force_csv_sha256 != b.force_csv_sha256
    assert a.design_key != b.design_key
    assert [c.kind for c in spec_changes(b, a)] == ["force_csv"]
    csv.unlink()
    # a missing CSV is refused when the spec is loaded, naming the spec file
    with pytest.raises(SpecError, match=rf"^{spec}: force\.path: 'f\.csv': .*no such file"):
        spec_identity(load_spec(spec), code_version="c")


def test_designing_identical_inputs_twice_gives_the_same_content_hash(designed):
    """The 1.1 s sleep of the old stale-chain test is gone: a design's identity is its content."""
    ls, d, _ = designed
    again = design_from_spec(parse_spec(DESIGNED_SPEC))
    assert again.timings_s != d.timings_s  # wall-clock times differ ...
    assert content_sha256(again) == content_sha256(d)  # ... but they are not part of the identity
    moved = dataclasses.replace(d, K=d.K * (1 + 1e-12))
    assert content_sha256(moved) != content_sha256(d)


def test_content_hash_tells_apart_what_equality_of_repr_would_not():
    @dataclasses.dataclass(frozen=True)
    class Box:
        a: object

    assert content_sha256(Box(np.zeros(2))) != content_sha256(Box(np.zeros(2, dtype=np.float32)))
    assert content_sha256(Box(np.zeros(2))) != content_sha256(Box(np.zeros((2, 1))))
    assert content_sha256(Box(1)) != content_sha256(Box(1.0)) != content_sha256(Box(True))
    assert content_sha256(Box(None)) != content_sha256(Box(""))
    assert content_sha256(Box({"a": 1, "b": 2})) == content_sha256(Box({"b": 2, "a": 1}))


def test_only_spec_and_csv_changes_block_the_cli():
    rec = SpecIdentity("v1", "", "code-1")
    assert check_design_for_spec(rec, rec, "s.yaml", force=False) == []
    notes = check_design_for_spec(SpecIdentity("v1", "", "code-2"), rec, "s.yaml", force=False)
    assert len(notes) == 1 and "code version code-1" in notes[0]
    with pytest.raises(StaleResultError, match=r"^spec s\.yaml changed after its design .*rerun 'dea-ic design"):
        check_design_for_spec(SpecIdentity("v2", "", "code-1"), rec, "s.yaml", force=False)
    notes = check_design_for_spec(SpecIdentity("v2", "", "code-1"), rec, "s.yaml", force=True)
    assert notes and notes[-1].endswith("continuing because of --force")


def test_simulation_key_depends_on_design_content_modes_and_encoding():
    ident = SpecIdentity("v", "", "c")
    k = simulation_key(ident, "d1", ["ideal", "rig"], "gzip")
    assert k == simulation_key(ident, "d1", ("ideal", "rig"), "gzip")
    assert k != simulation_key(ident, "d2", ["ideal", "rig"], "gzip") != simulation_key(ident, "d1", ["rig"], "gzip")
    assert k != simulation_key(ident, "d1", ["ideal", "rig"], "none")


def test_the_storage_encoding_is_not_part_of_the_spec_identity():
    """gzip and none store the same samples: a design (or study sample) made with one is current
    for the other; the stored resolved spec still says which was asked for.  storage_dtype, which
    rounds the stored values, stays part of the identity."""
    base = "name: a\nprofile: {k_star_N_per_mm: 0.013}\n"
    raw = base + "simulation: {storage_compression: none}\n"
    assert _values(raw) == _values(base) != _values(base + "simulation: {storage_dtype: float32}\n")
    assert json.loads(resolved_spec_json(parse_spec(raw).spec))["simulation"]["storage_compression"] == "none"


def test_manifest_records_bytes_and_keys(tmp_path):
    out = tmp_path / "res"
    (out / "figures").mkdir(parents=True)
    a, b = out / "design.h5", out / "figures" / "x.png"
    a.write_bytes(b"design")
    b.write_bytes(b"figure")
    assert "no record" in step_is_current(out, "design", "k1")
    record_step(out, "design", "k1", [a])
    record_step(out, "report", "r1", [b])
    assert step_is_current(out, "design", "k1") is None and step_is_current(out, "report", "r1") is None
    assert step_is_current(out, "design", "k2") == "design: inputs changed"
    b.write_bytes(b"figure, overwritten")
    assert "figures/x.png differs from what was written" in step_is_current(out, "report", "r1")
    a.unlink()
    assert step_is_current(out, "design", "k1") == "design: design.h5 is missing"
    (out / MANIFEST_FILE).write_text("{not json")
    assert "no record" in step_is_current(out, "report", "r1")
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
