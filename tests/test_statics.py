"""`dea-ic statics` and the force windows behind it (model.statics.force_windows).

Oracles: each window edge is checked against the independent point test of the achievable region
(profile_region_check, which solves y*(f) per force) just inside and just outside; the numbers of
the reference plant's windows are those of docs/reference-plant.md.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import ROOT, SPECS_DIR, run_cli

from dea_ic_cli.model.build import plant_from_spec, profile_from_spec, statics_from_spec
from dea_ic_cli.model.statics import force_windows, profile_region_check
from dea_ic_cli.spec import load_spec, parse_spec

EDGE_PROBE_N = 1e-6
"""How far inside and outside an edge the point test is made: 1 uN, far above the 1e-12 mm
bisection of the edge and far below the forces' scale (mN)."""


@pytest.mark.parametrize("name", ["fig8a", "fig8c", "fig9a", "fig9c", "fig10a", "identified"])
def test_window_edges_agree_with_the_point_test(name):
    loaded = load_spec(SPECS_DIR / f"{name}.yaml")
    spec = loaded.spec
    plant, profile = plant_from_spec(spec.plant), profile_from_spec(spec.profile)
    st = statics_from_spec(spec, plant, profile, SPECS_DIR)
    scan = (float(st.y_mm[0]), float(st.y_mm[-1]))
    for windows, v_lo, v_hi in ((st.force_windows_N, 0.0, spec.v_max_kV),
                                (st.usable_force_windows_N, *st.usable_v_kV)):
        assert windows.shape[0] >= 1
        for lo, hi in windows:
            inner = profile_region_check(plant, profile, (lo + EDGE_PROBE_N, hi - EDGE_PROBE_N), v_hi, scan, n=2,
                                         v_min_kV=v_lo)
            outer = profile_region_check(plant, profile, (lo - EDGE_PROBE_N, hi + EDGE_PROBE_N), v_hi, scan, n=2,
                                         v_min_kV=v_lo)
            edge_of_scan = [np.isclose(f, st.profile_f_N).any() for f in (lo, hi)]
            assert inner.inside.all(), (name, lo, hi)
            assert [not x or e for x, e in zip(outer.inside, edge_of_scan)] == [True, True], (name, lo, hi)
    # the usable voltages hold less than 0 V to v_max
    assert st.usable_force_windows_N[-1, 1] <= st.force_windows_N[-1, 1]


def test_the_reference_windows_of_the_docs():
    """docs/reference-plant.md: 0.0032-0.0280 N for k* = 0.013 N/mm and 0.0069-0.0780 N for 0.2 N/mm
    (0 to 2.5 kV, compressive forces)."""
    plant = plant_from_spec(parse_spec("{}").spec.plant)
    for k_star, (lo, hi) in ((0.013, (0.0032, 0.0280)), (0.2, (0.0069, 0.0780))):
        profile = profile_from_spec(parse_spec(f"profile: {{k_star_N_per_mm: {k_star}}}").spec.profile)
        w = force_windows(plant, profile, 0.0, 2.5, (0.05, 6.0))
        comp = w[w[:, 1] > 0][-1]
        assert np.round(comp, 4).tolist() == [lo, hi]


def test_a_soft_spring_far_out_has_a_hole_in_its_window():
    """k* = 0.013 N/mm at y0* = 4 mm: the desired line crosses the 0 V curve's hump, so the forces
    0.034-0.039 N are not holdable (tests/test_cli.py, ABOVE)."""
    loaded = parse_spec("profile: {k_star_N_per_mm: 0.013, y0_star_mm: 4.0}\ndesign: {y_min_mm: 0.5, y_max_mm: 4.0}\n")
    plant, profile = plant_from_spec(loaded.spec.plant), profile_from_spec(loaded.spec.profile)
    w = force_windows(plant, profile, 0.0, 2.5, (0.05, 6.0))
    comp = w[w[:, 1] > 0]
    assert comp.shape[0] == 2 and 0.033 < comp[0, 1] < comp[1, 0] < 0.040 and 0.043 < comp[1, 1] < 0.045


def test_statics_command_prints_what_a_spec_needs(tmp_path):
    spec = tmp_path / "fig8a.yaml"
    spec.write_text((SPECS_DIR / "fig8a.yaml").read_text())
    res = run_cli(["statics", "fig8a.yaml"], tmp_path)
    assert res.code == 0, res.err
    out = res.out
    assert "0 to 2.5 kV (ideal mode):" in out and "0.003231 to 0.02796 N" in out
    assert "0.05 to 2.45 kV (usable in rig mode: v_max minus the 50 V probe)" in out
    assert "force range of the experiment: 0.005 to 0.025 N, inside the usable window" in out
    assert "open-loop unstable (static curve rising with y): 1.66 to 3.17 mm at 0 V" in out
    assert "zero-force equilibria: 0 kV: 1.11, 2.5 (unstable), 3.68 mm" in out
    assert "design domain of the spec: 0.9 to 2.9 mm (holds the desired displacements" in out
    doc = json.loads(run_cli(["statics", "fig8a.yaml", "--json"], tmp_path).out)
    assert doc["desired_y_mm"][0] == pytest.approx(2.9 - 0.025 / 0.013, abs=1e-9)
    assert doc["reachable_mm"][0] < doc["design_domain_mm"][0] and doc["usable_v_kV"] == [0.05, 2.45]
    eq = doc["zero_force_equilibria"]
    assert [e["stable"] for e in eq if e["v_kV"] == 0.0] == [True, False, True]


def test_a_force_range_beyond_the_window_is_named(tmp_path):
    spec = tmp_path / "far.yaml"
    spec.write_text("profile: {k_star_N_per_mm: 0.2}\nforce: {kind: steps, points: [[0, 0.01], [2, 0.077]]}\n")
    res = run_cli(["statics", "far.yaml"], tmp_path)
    assert res.code == 0
    assert "inside the 0-v_max window but not the usable one: rig runs will saturate u at its ends" in res.out


def test_statics_needs_no_solver():
    code = textwrap.dedent("""
        import sys
        from dea_ic_cli.pipeline import statics_step
        statics_step("specs/fig9a.yaml")
        print([m for m in ("cvxpy", "clarabel", "scs") if m in sys.modules])
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == "[]"
