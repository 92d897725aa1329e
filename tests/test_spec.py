"""Spec parsing: defaults, every shipped spec, and the bad-input table."""

from __future__ import annotations

from pathlib import Path

import pytest

from dea_ic_cli.errors import SpecError
from dea_ic_cli.model.build import plant_from_spec, profile_from_spec, weight_matrix
from dea_ic_cli.spec import load_spec, parse_spec

SPECS = sorted((Path(__file__).resolve().parents[1] / "specs").glob("*.yaml"))


def test_empty_spec_takes_the_reference_defaults():
    s = parse_spec("").spec
    assert s.v_max_kV == 2.5 and s.plant.kind == "reference"
    assert s.plant.reference.k_s_N_per_m == 45.0 and s.plant.reference.m_g == 2.05
    assert s.profile.kind == "linear" and s.design.lambda_ == 1.0 and s.design.W == "identity"
    assert s.sensing.probe_amplitude_V == 50.0 and s.sensing.forgetting == 0.995


def test_spec_hash_and_name():
    a, b = parse_spec("profile: {k_star_N_per_mm: 0.2}"), parse_spec("profile: {k_star_N_per_mm: 0.2}\n")
    assert a.sha256 != b.sha256 and len(a.sha256) == 64
    assert parse_spec("name: x1").name == "x1"


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_shipped_specs_parse(path):
    loaded = load_spec(path)
    assert loaded.name == path.stem
    assert profile_from_spec(loaded.spec.profile).kind == loaded.spec.profile.kind


def test_msd_from_tau_delta_and_from_m_b_agree():
    a = profile_from_spec(parse_spec("profile: {kind: msd, k_star_N_per_mm: 0.1, tau_s: 2, delta: 0.7}").spec.profile)
    b = profile_from_spec(parse_spec("profile: {kind: msd, k_star_N_per_mm: 0.1, m_star_N_s2_per_mm: 0.4, "
                                     f"b_star_N_s_per_mm: {2 * 0.7 * 0.2}}}").spec.profile)
    assert a.m_star_N_s2_per_mm == pytest.approx(b.m_star_N_s2_per_mm)
    assert a.b_star_N_s_per_mm == pytest.approx(b.b_star_N_s_per_mm)


def test_identified_plant_from_spec():
    text = """
plant:
  kind: identified
  identified: {m_g: 2.0, a21: [-5000, 0, 0], a22: [-50], a23: [1.0e5], a31: [0.04], a33: [-2], b21: [0, 2400],
               Ce_nF: [0.11, 0, 0.005], Re_kohm: [20]}
"""
    p = plant_from_spec(parse_spec(text).spec.plant)
    assert p.kind == "identified" and p.b21(2.0) == pytest.approx(4800) and p.m_kg == pytest.approx(2e-3)


BAD = [
    ("profile: {kind: linaer}", r"^profile\.kind: .linaer' is not one of linear, softening, stiffening, msd$"),
    ("profle: {}", r"^profle: unknown key; allowed keys: name, .*profile"),
    ("profile: {k_star: 1}", r"^profile\.k_star: unknown key"),
    ("profile: {k_star_N_per_mm: -0.1}", r"^profile\.k_star_N_per_mm: -0\.1 is out of range; allowed: > 0"),
    ("profile: {k_star_N_per_mm: fast}", r"^profile\.k_star_N_per_mm: 'fast' is not a number"),
    ("v_max_kV: 12", r"^v_max_kV: 12\.0 is out of range; allowed: > 0 and <= 10"),
    ("design: {grid_points: 2.5}", r"^design\.grid_points: 2\.5 is not an integer"),
    ("design: {y_min_mm: 3, y_max_mm: 2}", r"^design\.y_max_mm: 2\.0 must be greater than design\.y_min_mm"),
    ("profile: {y0_star_mm: 9}", r"^profile\.y0_star_mm: 9\.0 lies outside the design domain"),
    ("design: {dense_factor: 5}", r"^design\.dense_factor: 5 is out of range; allowed: >= 10"),
    ("design: {W: diagonal}", r"^design\.W: 'diagonal' is not 'identity'"),
    ("profile: {kind: msd, tau_s: 2}", r"^profile\.delta: missing"),
    ("profile: {kind: msd}", r"^profile: a msd profile needs either"),
    ("profile: {tau_s: 2}", r"^profile\.tau_s: only allowed for kind msd"),
    ("plant: {kind: identified}", r"^plant\.identified\.a21: missing"),
    ("plant: {kind: ideal}", r"^plant\.kind: 'ideal' is not one of reference, identified"),
    ("force: {kind: steps}", r"^force\.points: missing"),
    ("force: {kind: steps, points: [[0, 0.01], [0, 0.02]]}", r"^force\.points\[1\]\[0\]: 0\.0 must be later"),
    ("force: {kind: csv}", r"^force\.path: missing"),
    ("simulation: {modes: [ideal, lab]}", r"^simulation\.modes: \['ideal', 'lab'\] must be"),
    ("simulation: {control_rate_hz: 3000}", r"^simulation\.control_rate_hz: 3000\.0 must divide"),
    ("sensing: {probe_frequency_hz: 3000}", r"^sensing\.probe_frequency_hz: 3000\.0 must lie inside"),
    ("sensing: {forgetting: 1.5}", r"^sensing\.forgetting: 1\.5 is out of range; allowed: >= 0\.5 and <= 1"),
    ("profile: [1, 2]", r"^profile: expected a mapping of keys"),
    ("name: 'a b'", r"^name: 'a b' may contain only"),
    ("profile: {kind: linear", r"^<yaml>: not valid YAML \(line"),
    ("design: {grid_points: 12}\ndesign: {y_min_mm: 1}", r"^design: duplicate key \(lines 1 and 2\)"),
]


@pytest.mark.parametrize("text,match", BAD, ids=[b[0][:40] for b in BAD])
def test_bad_input_names_path_value_and_allowed(text, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(text)


def test_weight_matrix_rules():
    spec = parse_spec("design: {W: [1, 2, 3]}").spec
    assert weight_matrix(spec, 3).tolist() == [[1, 0, 0], [0, 2, 0], [0, 0, 3]]
    with pytest.raises(SpecError, match=r"^design\.W: a diagonal of 3 entries given; this profile has n_m = 5"):
        weight_matrix(spec, 5)
    with pytest.raises(SpecError, match=r"positive definite"):
        weight_matrix(parse_spec("design: {W: [1, -2, 3]}").spec, 3)


def test_missing_spec_file(tmp_path):
    with pytest.raises(SpecError, match=r"no such spec file"):
        load_spec(tmp_path / "nope.yaml")


def test_docs_list_every_key_with_its_default():
    """docs/spec.md's tables are generated from the dataclasses; this fails when they drift."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("build_spec_doc", root / "docs" / "build_spec_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = (root / "docs" / "spec.md").read_text()
    assert mod.render(text) == text, "docs/spec.md is out of date: run `make docs`"
