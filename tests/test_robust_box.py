"""A robust spec end to end over its uncertainty box: the force window the whole box can hold
(`dea-ic statics`), the auto domain's start holding the box's operating points, a robust design
that passes every check over the box, and the emulation on the verification's worst-case plant
(`dea-ic simulate --truth worst-case`); docs/design.md, docs/cli.md."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import run_cli, write_spec

from dea_ic_cli.design.checks import Kind, Scope
from dea_ic_cli.design.domain import AUTO_MIN_MARGIN_MM
from dea_ic_cli.design.loop import LoopSettings
from dea_ic_cli.design.operating import force_points, operating_points
from dea_ic_cli.design.synthesis import auto_domain_bounds
from dea_ic_cli.io.hdf5 import read_design, read_traces
from dea_ic_cli.model.build import (
    box_statics_from_spec,
    force_range,
    plant_from_spec,
    probe_headroom_kV,
    profile_from_spec,
    static_scan_mm,
)
from dea_ic_cli.model.statics import profile_region_check
from dea_ic_cli.model.uncertainty import box_from_spec, intersect_windows, plant_at, sample_box
from dea_ic_cli.spec import parse_spec

ROBUST = {
    "profile": {"kind": "stiffening", "k_star_N_per_mm": 0.1, "alpha_per_mm": 0.5, "y0_star_mm": 2.9},
    "shaping": {"omega_k_rad_per_s": 15, "M_s": 2},
    "design": {"lambda": 1.0, "W": "identity", "y_min_mm": 2.0, "y_max_mm": 3.2, "grid_points": 20},
    "force": {"kind": "am_square", "low_N": 0.027, "high_N": 0.052, "carrier_period_s": 2.0,
              "envelope_period_s": 10.0},
    "simulation": {"duration_s": 3, "seed": 8},
    "sensing": {"velocity_estimator": "derivative"},
    "uncertainty": {"parameters": {"C10_MPa": "10%", "E_v_MPa": "10%"}, "samples": 4, "design_samples": 2},
}
"""Fig. 9(d)'s profile with C10 and E_v +-10 % and forces inside the box's window (specs/fig9d-robust.yaml
on a 20-point grid, 4 vertices + 4 space-filling verification plants, 3 s runs)."""

EDGE_STEP_N = 2e-4
"""How far beyond a window edge a force is tried: far above the edges' numerical error (1e-9 N),
far below the window's width (35 mN) and the nominal plant's margin beyond the box's (> 10 mN)."""


OP_INTERPOLATION_MM = 2e-4
"""Error of an operating point from its scan's linear interpolation (below 0.2 um, docs/design.md)."""


def _text(drop_domain: bool = False, drop_box: bool = False, **sections) -> str:
    data = yaml.safe_load(yaml.safe_dump(ROBUST))
    if drop_domain:
        for k in ("y_min_mm", "y_max_mm"):
            data["design"].pop(k)
    if drop_box:
        data.pop("uncertainty")
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return yaml.safe_dump(data, sort_keys=False)


def test_intersect_windows_of_hand_made_sets():
    a = np.array([[0.0, 1.0], [2.0, 4.0]])
    b = np.array([[0.5, 2.5], [3.0, 5.0]])
    assert intersect_windows(a, b).tolist() == [[0.5, 1.0], [2.0, 2.5], [3.0, 4.0]]
    assert intersect_windows(a, np.array([[1.2, 1.8]])).shape == (0, 2)


def test_the_box_window_holds_a_force_for_every_sampled_plant_and_no_more(tmp_path):
    """Checked against the achievable-region test of each plant (its desired point between the
    usable static curves, :func:`profile_region_check`), not against the window scan itself."""
    s = parse_spec(_text()).spec
    plant, profile = plant_from_spec(s.plant), profile_from_spec(s.profile)
    box = box_statics_from_spec(s, plant, profile)
    u = s.uncertainty
    smp = sample_box(box_from_spec(s), u.samples, u.max_vertices, u.seed)
    w = box.usable
    assert np.array_equal(w.values[1:], smp.values)  # the verification's plants, after the nominal one
    plants = [plant] + [plant_at(plant, smp.box, v) for v in smp.values]
    vp = probe_headroom_kV(s)
    scan = static_scan_mm(s)

    def holds(p, f):
        return bool(profile_region_check(p, profile, (f, f), s.v_max_kV - vp, scan, n=1, v_min_kV=vp).inside[0])

    k = int(np.flatnonzero(w.windows_N[:, 1] > 0)[0])  # the compressive window
    a, b = w.windows_N[k]
    assert 0.021 < a < 0.023 and 0.056 < b < 0.058  # what the C10 +-10 % box leaves of 0.0065-0.068 N
    for f in np.linspace(a + EDGE_STEP_N, b - EDGE_STEP_N, 5):
        assert all(holds(p, f) for p in plants), f
    assert not holds(plants[w.binding_lo[k]], a - EDGE_STEP_N)
    assert not holds(plants[w.binding_hi[k]], b + EDGE_STEP_N)
    assert holds(plant, a - EDGE_STEP_N) and holds(plant, b + EDGE_STEP_N)  # the nominal window is wider
    assert w.values[w.binding_lo[k], 0] == pytest.approx(0.153) and w.values[w.binding_hi[k], 0] == pytest.approx(0.187)

    write_spec(tmp_path, "inside", _text())
    write_spec(tmp_path, "fig9d_forces", _text(force={"low_N": 0.013, "high_N": 0.050}))
    res = run_cli(["statics", "inside.yaml"], tmp_path)
    assert res.code == 0 and "force range of the experiment 0.027 to 0.052 N: inside the box's usable window" in res.out
    assert "set by C10_MPa = 0.153" in res.out
    doc = json.loads(run_cli(["statics", "fig9d_forces.yaml", "--json"], tmp_path).out)
    assert doc["box"]["usable"]["force_range_inside"] is False and doc["inside_usable"] is True
    assert doc["box"]["plants"] == 1 + smp.size
    assert json.loads(run_cli(["statics", "inside.yaml", "--json"], tmp_path).out)["box"]["usable"][
        "force_range_inside"] is True


def test_the_auto_start_holds_the_static_equilibria_of_every_sampled_plant():
    """With the observer, which runs the nominal mechanics, a softer or stiffer membrane settles off
    y*(f).  The operating points are recomputed here for each plant of the verification's sample;
    without the box the start holds y*(f) only, and some of them lie outside it."""
    observer = {"velocity_estimator": "observer"}
    loaded = parse_spec(_text(drop_domain=True, sensing=observer))
    s = loaded.spec
    plant, profile = plant_from_spec(s.plant), profile_from_spec(s.profile)
    start, _, _ = auto_domain_bounds(loaded)
    start_nominal, _, _ = auto_domain_bounds(parse_spec(_text(drop_domain=True, drop_box=True, sensing=observer)))
    u = s.uncertainty
    smp = sample_box(box_from_spec(s), u.samples, u.max_vertices, u.seed)
    f = force_points(force_range(s))
    ys = []
    for v in smp.values:
        ops = operating_points(plant_at(plant, smp.box, v), plant, profile, LoopSettings.from_spec(s), f, start)
        assert np.all(np.isfinite(ops.y_rig_mm))
        ys += [ops.y_rig_mm, ops.y_star_mm]
    y = np.concatenate(ys)
    tol = 1e-9
    assert start[0] <= y.min() - AUTO_MIN_MARGIN_MM + tol and y.max() + AUTO_MIN_MARGIN_MM - tol <= start[1]
    assert y.min() < start_nominal[0] or y.max() > start_nominal[1]
    # the derivative estimator has unit static gain and C10, E_v leave Ce(y) alone: the box settles on y*(f)
    start_derivative, _, _ = auto_domain_bounds(parse_spec(_text(drop_domain=True)))
    assert start_derivative == pytest.approx(start_nominal, abs=OP_INTERPOLATION_MM)


@pytest.mark.slow
def test_a_robust_design_passes_every_check_over_the_box_and_runs_on_the_worst_case_plant(tmp_path):
    write_spec(tmp_path, "robust", _text())
    res = run_cli(["design", "robust.yaml"], tmp_path)
    assert res.code == 0, res.out + res.err
    d = read_design(tmp_path / "results" / "robust" / "design.h5").design
    v = d.verification
    assert d.design_samples is not None and v.passed and all(c.passed for c in v.checks)
    n = v.uncertain_samples.shape[0]
    assert n == 8  # 4 vertices and 4 space-filling points
    box_checks = [c for c in v.checks if c.scope is Scope.BOX_SAMPLES and c.count == n]
    assert {c.kind for c in box_checks} >= {Kind.OP_DOMAIN, Kind.RIG_DECAY}
    assert run_cli(["verify", "results/robust/design.h5"], tmp_path).code == 0

    res = run_cli(["simulate", "--mode", "rig", "--truth", "worst-case", "--json"], tmp_path)
    assert res.code == 0, res.out + res.err
    folder = tmp_path / "results" / "robust"
    assert (folder / "traces.worst-case.h5").exists() and not (folder / "traces.h5").exists()
    worst = {n: float(x) for n, x in zip(v.uncertain_parameter_names, v.uncertain_samples[v.worst_sample])}
    exp = json.loads(res.out)["experiments"][0]
    assert exp["truth"] == "worst-case" and exp["truth_parameters"] == pytest.approx(worst)
    assert exp["runs"]["rig"]["status"] == "completed" and exp["runs"]["rig"]["metrics"]["in_domain"]
    run = read_traces(folder / "traces.worst-case.h5").runs["rig"]
    assert run.truth == "worst-case" and run.truth_parameters == pytest.approx(worst)
    assert run_cli(["report", "--truth", "worst-case"], tmp_path).code == 0
    assert (folder / "figures" / "worst-case" / "run_robust.png").exists()

    res = run_cli(["simulate", "--mode", "rig"], tmp_path)  # the nominal truth: traces.h5, the other file kept
    assert res.code == 0 and "truth: nominal plant" in res.out
    assert read_traces(folder / "traces.h5").runs["rig"].truth == "nominal"
    assert read_traces(folder / "traces.worst-case.h5").runs["rig"].truth == "worst-case"


def test_the_worst_case_truth_needs_an_uncertainty_box(tmp_path):
    write_spec(tmp_path, "nobox", _text(drop_box=True, design={"grid_points": 10}))
    assert run_cli(["design", "nobox.yaml"], tmp_path).code == 0
    res = run_cli(["simulate", "--truth", "worst-case"], tmp_path)
    assert res.code == 2
    assert res.err.strip().splitlines()[-1].startswith("error: --truth: 'worst-case' needs an uncertainty box")
    assert not (tmp_path / "results" / "nobox" / "traces.worst-case.h5").exists()
    res = run_cli(["simulate", "--truth", "worst"], tmp_path)
    assert res.code == 2 and "'worst' is not one of 'nominal', 'worst-case'" in res.err
