"""The weight search on W after a failed self-sensed rig-loop check (design/weights.py, docs/design.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import DESIGNED_SPEC, run_cli, write_spec

from dea_ic_cli.design.checks import Kind, Scope
from dea_ic_cli.design.synthesis import design_from_spec
from dea_ic_cli.design.weights import (
    WEIGHT_FIRST_SCALES,
    WEIGHT_MAX_CANDIDATES,
    WeightStep,
    scaled_weight,
    search_weight,
)
from dea_ic_cli.io.hdf5 import read_design
from dea_ic_cli.spec import parse_spec

SPECS = Path(__file__).resolve().parents[1] / "specs"
BOX = {"parameters": {"F_n_N": "3%", "E_v_MPa": "10%"}, "samples": 4, "design_samples": 2, "design": "robust"}
"""fig10a's F_n +-3 %, E_v +-10 % box on a small sample (4 vertices, 4 + 2 space-filling plants)."""


def _box_text(weight_search: bool) -> str:
    data = yaml.safe_load((SPECS / "fig10a.yaml").read_text())
    data["design"].update(grid_points=20, formulation="continuous", weight_search=weight_search)
    data["uncertainty"] = BOX
    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.slow
def test_the_weight_search_rescues_the_robust_box_whose_rig_loop_fails(tmp_path):
    """With the spec's W the robust gain fails the self-sensed rig loop at the low-F_n vertex
    (it grows at y = 1 mm); the search designs again with the x1 weight halved and doubled, and the
    halved one passes every check: exit 0, W(1/2) stored as the design's W, the record in design.h5
    and --json, and `dea-ic verify` re-runs every check on the stored certificate."""
    off = design_from_spec(parse_spec(_box_text(False)))
    assert off.status == "verification_failed" and off.weight_search is None
    assert Kind.RIG_DECAY in [c.kind for c in off.verification.failures()]

    write_spec(tmp_path, "box", _box_text(True))
    res = run_cli(["design", "box.yaml", "--json"], tmp_path)
    assert res.code == 0, res.out + res.err
    out = json.loads(res.out)
    ws = out["weight_search"]
    assert out["status"] == "designed" and ws["state"] == "x1" and ws["scale"] == 0.5
    assert [c["scale"] for c in ws["candidates"]] == list(WEIGHT_FIRST_SCALES)
    assert ws["candidates"][0]["passed"] and ws["candidates"][0]["failures"] == ""
    assert not ws["candidates"][1]["passed"] and "self-sensed rig loop" in ws["candidates"][1]["failures"]
    assert ws["start_rig_shortfall"] > 0 and all(c["passed"] for c in out["checks"])

    d = read_design(tmp_path / "results" / "box" / "design.h5").design
    assert d.designed and d.weight_search is not None and d.weight_search.scale == 0.5
    W_expected = np.eye(5)
    W_expected[3, 3] = 0.5  # x_m = [x_s, x_i1, x_i2, x1, x2]
    np.testing.assert_allclose(d.W, W_expected, rtol=1e-15, atol=0)  # D W D with D = sqrt(s): one rounding
    assert d.norm_KW < d.gamma  # (28) for the W the certificate was solved with
    assert run_cli(["verify", "results/box/design.h5"], tmp_path).code == 0
    assert d.weight_search.explain().endswith("s = 0.5 passed, s = 2 failed; s = 0.5 passed every check")


def test_a_design_that_passes_is_the_same_with_and_without_the_weight_search():
    """The search runs only after a failed rig-loop check: a design that passes is bitwise the
    design without it, and records no search."""
    on = design_from_spec(parse_spec(DESIGNED_SPEC))
    off = design_from_spec(parse_spec(DESIGNED_SPEC.replace("grid_points: 20", "grid_points: 20, weight_search: false")))
    assert on.designed and off.designed and on.weight_search is None
    for name in ("K", "K_tilde", "P1", "P2", "Y", "W"):
        np.testing.assert_array_equal(getattr(on, name), getattr(off, name))
    assert on.gamma == off.gamma and on.norm_KW == off.norm_KW
    assert [a.settings for a in on.attempts] == [a.settings for a in off.attempts]


def test_scaled_weight_scales_the_diagonal_entry_and_keeps_W_symmetric_positive_definite():
    W = np.diag([1.0, 2.0, 3.0])
    np.testing.assert_allclose(scaled_weight(W, 1, 0.25), np.diag([1.0, 0.5, 3.0]), rtol=1e-15)
    F = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.3], [0.0, 0.3, 1.0]])
    Fs = scaled_weight(F, 2, 4.0)
    np.testing.assert_array_equal(Fs, Fs.T)
    assert np.linalg.eigvalsh(Fs).min() > 0
    assert Fs[2, 2] == pytest.approx(4.0) and Fs[1, 2] == pytest.approx(0.6) and Fs[0, 0] == 2.0


def _fake(passes, shortfall, norm=lambda s: 1.0):
    """evaluate(s) for search_weight: passes(s) decides, shortfall(s) the rig shortfall of a failure."""
    calls = []

    def evaluate(s):
        calls.append(s)
        ok = passes(s)
        return s, WeightStep(s, "designed" if ok else "verification_failed", 1.0, norm(s),
                             0.0 if ok else shortfall(s), ok, "" if ok else "self-sensed rig loop slowest decay")
    return evaluate, calls


class _Start:
    def failures(self):
        return []


def test_the_search_steps_to_the_side_with_the_smaller_shortfall_and_stops_at_the_first_pass():
    ev, calls = _fake(lambda s: s <= 0.125, lambda s: s)  # shortfall falls with s: go down
    search, found = search_weight("x1", _Start(), ev)
    assert calls == [0.5, 2.0, 0.25, 0.125] and found == 0.125 and search.scale == 0.125 and search.found
    ev, calls = _fake(lambda s: s >= 8.0, lambda s: 1.0 / s)  # falls as s grows: go up
    search, found = search_weight("x1", _Start(), ev)
    assert calls == [0.5, 2.0, 4.0, 8.0] and found == 8.0


def test_the_search_takes_the_smaller_gain_of_a_passing_first_pair_and_fails_honestly_when_nothing_passes():
    ev, calls = _fake(lambda s: True, lambda s: 0.0, norm=lambda s: 3.0 if s < 1 else 2.0)
    search, found = search_weight("x1", _Start(), ev)
    assert calls == [0.5, 2.0] and found == 2.0
    ev, calls = _fake(lambda s: False, lambda s: 1.0 + abs(math.log2(s)) * (1 if s > 1 else 0.5))
    search, found = search_weight("x1", _Start(), ev)
    assert len(calls) == WEIGHT_MAX_CANDIDATES and calls[2:] == [0.25, 0.125, 0.0625]
    assert found is None and not search.found and math.isnan(search.scale)
    assert search.stop == f"none of {WEIGHT_MAX_CANDIDATES} candidates passed"
    assert len(search.steps) == WEIGHT_MAX_CANDIDATES and not any(st.passed for st in search.steps)


def test_the_search_stops_where_the_rig_loop_passes_but_another_check_fails():
    """A failure the weight does not address (the operating point, say) ends the search at the first
    candidate whose rig loop passes, instead of stepping on."""
    calls = []

    def evaluate(s):
        calls.append(s)
        rig_ok = s < 1
        return s, WeightStep(s, "verification_failed", 1.0, 1.0, 0.0 if rig_ok else 2.0, False,
                             "operating point: headroom" if rig_ok else "self-sensed rig loop slowest decay")
    search, found = search_weight("x1", _Start(), evaluate)
    assert calls == [0.5, 2.0] and found is None and "rig-loop checks pass" in search.stop
    assert "operating point: headroom" in search.stop


@pytest.mark.slow
def test_an_auto_domain_searches_the_weight_on_its_final_design_only(monkeypatch):
    """docs/design.md: the weight search (and the refinement) run on the final design of an auto
    domain, not on the domain's trials -- also when design.search_grid_points equals
    design.grid_points, so that the trials are on the final grid."""
    from dea_ic_cli.design import synthesis

    calls = []
    real = synthesis.design_on_domain

    def spy(ctx, domain_mm, grid_points, refine=False, t0=None, weight_search=False):
        d = real(ctx, domain_mm, grid_points, refine=refine, t0=t0, weight_search=weight_search)
        calls.append((tuple(domain_mm), weight_search, refine))
        return d

    monkeypatch.setattr(synthesis, "design_on_domain", spy)
    data = yaml.safe_load((SPECS / "fig8b.yaml").read_text())
    for k in ("y_min_mm", "y_max_mm"):
        data["design"].pop(k)
    data["design"].update(grid_points=8, search_grid_points=8, refine=True)
    d = design_from_spec(parse_spec(yaml.safe_dump(data, sort_keys=False)))
    assert d.domain is not None and len(d.domain.trials) == len(calls) > 2
    moves = [t.move for t in d.domain.trials]
    flagged = [m for m, (_, ws, rf) in zip(moves, calls, strict=True) if ws or rf]
    assert flagged and set(flagged) <= {"final", "retreat"}, list(zip(moves, calls, strict=True))


@pytest.mark.slow
def test_a_refined_robust_design_verifies_as_stored():
    """design.refine on a robust design (here the box the weight search rescues): the refined
    certificate is verified at design time with the robust conditions over the design plant
    samples, as `dea-ic verify` re-runs them on the stored design, so a design reported as designed
    is one whose stored certificate verifies."""
    from dea_ic_cli.design.synthesis import reverify

    data = yaml.safe_load(_box_text(True))
    data["design"]["refine"] = True
    loaded = parse_spec(yaml.safe_dump(data, sort_keys=False))
    d = design_from_spec(loaded)
    assert d.designed and d.design_samples is not None
    assert any(c.scope is Scope.DESIGN_SAMPLES for c in d.verification.checks)
    again = reverify(loaded, d.certificate())
    assert again.passed, [c.describe() for c in again.failures()]
