"""Synthesis that meets the implementation: the auto design domain, the sampled-data formulation
and robust synthesis over the plant-uncertainty box (docs/design.md)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_cli, write_spec

from dea_ic_cli.design.checks import Group, Kind, Scope, find, of_group, of_kind
from dea_ic_cli.design.conditions import lmi_sampled
from dea_ic_cli.design.loop import LoopSettings, sampled_loop
from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.sim.runner import compute_metrics, run_in_memory, simulate
from dea_ic_cli.sim.setup import build_setup
from dea_ic_cli.spec import parse_spec

SPECS = Path(__file__).resolve().parents[1] / "specs"
OWN_ACTUATOR = {"reference": {"z0_um": 50, "k_s_N_per_m": 55, "m_g": 3, "y_n_mm": 3.1}}
"""The own actuator of the loop-certificate issue (z0 50 um, k_s 55 N/m, m 3 g, y_n 3.1 mm)."""


def _spec(base: str, drop_domain: bool = False, **sections):
    """A shipped spec with sections updated (one level deep); ``drop_domain`` removes its explicit
    domain (design.domain then defaults to auto)."""
    data = yaml.safe_load((SPECS / f"{base}.yaml").read_text())
    if drop_domain:
        for k in ("y_min_mm", "y_max_mm"):
            data["design"].pop(k)
    for k, v in sections.items():
        if k == "plant":
            data["plant"] = v
        else:
            data.setdefault(k, {}).update(v)
    return parse_spec(yaml.safe_dump(data, sort_keys=False))


def _rig_run(loaded, d, truth=None, duration_s=None):
    s = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    sim = s.simulation if duration_s is None else dataclasses.replace(s.simulation, duration_s=duration_s)
    if truth is None:
        tr = simulate(plant, profile, shaping, d.K, s.v_max_kV, s.force, sim, s.sensing, s.rig, "rig", d.y_domain_mm)
        return tr, compute_metrics(tr, profile, d.y_domain_mm, sim.warmup_s, s.rig.load_cell_noise_mN * 1e-3)
    setup = build_setup(truth, profile, shaping, d.K, s.v_max_kV, s.force, sim, s.sensing, s.rig, "rig",
                        d.y_domain_mm, model=plant)
    tr, res = run_in_memory(setup)
    return tr, res


# ---------------------------------------------------------------------------------------------
# design.domain: auto
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_an_auto_domain_holds_the_desired_displacements_passes_and_the_rig_runs_inside():
    """fig8b without its domain: y*(f) = y0* - f / k* over the AM forces (computed here from the
    linear profile, independently of the statics code) lies inside the chosen domain, every check
    passes, the search log ends with the final design, and the rig emulation stays in the domain."""
    loaded = _spec("fig8b", drop_domain=True, design={"grid_points": 12, "search_grid_points": 8})
    assert loaded.spec.design.domain == "auto"
    d = design_from_spec(loaded)
    assert d.designed and d.verification.passed, d.advice
    c = d.domain
    f_lo, f_hi = loaded.spec.force.low_N, loaded.spec.force.high_N
    k, y0 = loaded.spec.profile.k_star_N_per_mm, loaded.spec.profile.y0_star_mm
    y_star = (y0 - f_hi / k, y0 - f_lo / k)
    assert c.y_star_min_mm == pytest.approx(y_star[0], abs=1e-3) and c.y_star_max_mm == pytest.approx(y_star[1], abs=1e-3)
    assert d.y_domain_mm[0] <= y_star[0] and d.y_domain_mm[1] >= y_star[1]
    assert (c.y_min_mm, c.y_max_mm) == pytest.approx(d.y_domain_mm)
    assert c.trials[0].move == "start" and c.trials[-1].move in ("final", "retreat") and c.trials[-1].passed
    assert c.stop_min and c.stop_max  # why each end stopped
    tr, m = _rig_run(loaded, d, duration_s=6.0)
    assert tr.status == "completed" and m.in_domain
    assert float(tr.signals["y"].min()) >= d.y_domain_mm[0] - 0.05 * (d.y_domain_mm[1] - d.y_domain_mm[0])


@pytest.mark.slow
def test_growth_stops_where_the_certificate_fails_and_says_which_check():
    """fig10a without its domain: the lower end cannot reach the reachable interval's end (0.61 mm):
    the gain a lower y_min asks for makes the self-sensed rig loop grow (the reason the shipped spec
    left 0.7-4.5 mm for 1.0-4.0 mm), so the search stops short of the limit and says why; every
    failing trial lies below the chosen y_min and records its check; the upper end stops at its
    limit; the predicted transients fit inside."""
    loaded = _spec("fig10a", drop_domain=True, design={"grid_points": 12, "search_grid_points": 8})
    d = design_from_spec(loaded)
    assert d.designed, d.advice
    c = d.domain
    assert c.limit_min_mm < c.y_min_mm - 0.2
    assert c.stop_min.startswith("widening to y_min") and "self-sensed rig loop" in c.stop_min
    failed = [t for t in c.trials if not t.passed]
    assert failed and all(t.y_min_mm < c.y_min_mm and "FAILED" in t.binding for t in failed)
    assert len({(t.y_min_mm, t.y_max_mm) for t in failed}) == len(failed)  # no trial repeated
    assert c.stop_max.startswith("at its limit") and c.y_max_mm == pytest.approx(c.limit_max_mm)
    assert c.holds_transients and c.required_min_mm > c.y_min_mm


@pytest.mark.slow
def test_the_gain_budget_stops_growth_with_its_reason():
    """fig8b with design.domain_gain_limit: 1.2: trials that pass the certificate but raise ||K~ W||
    above 1.2 x the start domain's are not accepted; the chosen design's ||K~ W|| stays within the
    budget (up to the final design's finer grid) and its domain is narrower than with the default."""
    budget = 1.2
    tight = design_from_spec(_spec("fig8b", drop_domain=True, design={
        "grid_points": 12, "search_grid_points": 8, "domain_gain_limit": budget}))
    wide = design_from_spec(_spec("fig8b", drop_domain=True, design={"grid_points": 12, "search_grid_points": 8}))
    assert tight.designed and wide.designed
    over = [t for t in tight.domain.trials if t.passed and "design.domain_gain_limit" in t.binding]
    assert over
    assert "beyond the budget" in tight.domain.stop_min + tight.domain.stop_max
    start = tight.domain.trials[0]
    assert start.move == "start" and all(t.norm_KW > budget * start.norm_KW for t in over)
    assert tight.norm_KW <= budget * start.norm_KW * 1.05
    w_t = tight.y_domain_mm[1] - tight.y_domain_mm[0]
    assert w_t < wide.y_domain_mm[1] - wide.y_domain_mm[0]


@pytest.mark.slow
def test_a_spec_without_design_block_designs_on_an_auto_domain_and_simulates_inside(tmp_path):
    """`{}`: the default plant, profile and force; the auto domain's design passes every check of
    the certificate and both emulated runs complete inside it."""
    spec = write_spec(tmp_path, "plain", "simulation: {duration_s: 4}\n")
    res = run_cli(["design", str(spec), "--json"], tmp_path)
    assert res.code == 0, res.err
    s = json.loads(res.out)
    assert s["status"] == "designed" and all(c["passed"] for c in s["checks"])
    assert s["domain"] is not None and s["domain"]["trials"][-1]["passed"]
    lo, hi = s["y_domain_mm"]
    assert lo <= s["domain"]["y_star_min_mm"] and hi >= s["domain"]["y_star_max_mm"]
    res = run_cli(["simulate"], tmp_path)
    assert res.code == 0, res.err
    lines = res.out.splitlines()
    assert [ln.split()[:2] for ln in lines if ln.split()[:1] in (["ideal"], ["rig"])] == [["ideal", "completed:"],
                                                                                        ["rig", "completed:"]]
    assert sum("in domain True" in ln for ln in lines) == 2


# ---------------------------------------------------------------------------------------------
# design.formulation
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_own_actuator_on_a_wide_domain_exits_with_the_reason_and_its_auto_domain_designs():
    """On the domain 0.5-5 mm the continuous gain's sampled loop is unstable (|z| > 1 at 5 kHz with
    one period of delay); formulation auto then solves the sampled-data condition, which is
    infeasible with (24) there: verification_failed, the note and the advice say so.  Without a
    domain, fig8b's forces (up to 0.024 N, beyond this actuator's window of about 0.015 N) exit
    with the reason: no start domain holds the loop's equilibrium.  With forces inside the window
    the auto domain designs a gain whose sampled loop passes, and the rig run completes inside."""
    wide = _spec("fig8b", plant=OWN_ACTUATOR, design={"grid_points": 10, "y_min_mm": 0.5, "y_max_mm": 5.0})
    d = design_from_spec(wide)
    assert d.status == "verification_failed" and d.K is None
    c = find(d.verification.checks, Kind.SAMPLED_DECAY)
    assert not c.passed and math.exp(c.value / wide.spec.simulation.control_rate_hz) > 1.0
    assert "failed the sampled-data check" in d.formulation_note and "infeasible" in d.formulation_note
    assert "Formulation (auto)" in d.advice
    beyond = design_from_spec(_spec("fig8b", drop_domain=True, plant=OWN_ACTUATOR,
                                    design={"grid_points": 10, "search_grid_points": 8}))
    assert beyond.status == "verification_failed" and beyond.K is None
    assert beyond.advice.startswith("no auto domain passes: the start domain") and "operating point" in beyond.advice
    auto = _spec("fig8b", drop_domain=True, plant=OWN_ACTUATOR, design={"grid_points": 10, "search_grid_points": 8},
                 force={"low_N": 0.002, "high_N": 0.012})
    a = design_from_spec(auto)
    assert a.designed, a.advice
    c = find(a.verification.checks, Kind.SAMPLED_DECAY)
    assert c.passed and math.exp(c.value / auto.spec.simulation.control_rate_hz) < 1.0
    tr, m = _rig_run(auto, a, duration_s=6.0)
    assert tr.status == "completed" and m.in_domain


def test_the_sampled_formulation_certifies_a_stable_sampled_loop():
    """formulation sampled on fig8a: the stored certificate satisfies the sampled-data condition
    on the dense grid (checked by the verifier), and independently of it the closed sampled loop
    A0 - b K C_m of that gain has spectral radius < 1 at every dense point; a gain made 30 times
    larger violates the condition with the same certificate matrices."""
    loaded = _spec("fig8a", design={"grid_points": 10, "formulation": "sampled"})
    d = design_from_spec(loaded)
    assert d.designed and d.formulation == "sampled" and d.Pt is not None, d.advice
    lmis = of_kind(d.verification.checks, Kind.SAMPLED_LMI)
    assert [c.scope for c in lmis] == [Scope.DESIGN_GRID, Scope.DENSE_GRID] and all(c.passed for c in lmis)
    plant, profile, shaping = model_from_spec(loaded)
    settings = LoopSettings.from_spec(loaded.spec)
    yd = d.verification.y_dense_mm
    lp = sampled_loop(plant, profile, shaping, yd, settings)
    rho = np.abs(np.linalg.eigvals(lp.closed(d.K))).max(axis=1)
    assert rho.max() < 1.0
    spl = d.normalisation.apply_sampled(lp)
    lam2 = d.lam**2
    e = np.linalg.eigvalsh(lmi_sampled(spl, d.P1, d.Y, d.G21, d.G2, d.Pt, lam2)).max(axis=1)
    assert e.max() < 0
    e_bad = np.linalg.eigvalsh(lmi_sampled(spl, d.P1, 30.0 * d.Y, d.G21, d.G2, d.Pt, lam2)).max(axis=1)
    assert e_bad.max() > 0


# ---------------------------------------------------------------------------------------------
# uncertainty.design: robust
# ---------------------------------------------------------------------------------------------
BOX = {"parameters": {"F_n_N": "3%", "E_v_MPa": "10%"}, "samples": 4, "design_samples": 2}


@pytest.mark.slow
def test_robust_design_passes_the_continuous_loop_over_the_box_that_the_nominal_design_fails():
    """fig10a with F_n +-3 % and E_v +-10 %: at a plant of the sample the nominal gain's frozen
    continuous loop breaks lambda (H-inf f -> z above 1 at y = 1 mm); the robust design (the LMIs
    for the nominal plant, the 4 vertices and 2 space-filling samples, one gain) passes (24) at
    every design plant and the continuous and sampled-data checks over the verification's 8 plants,
    at some cost in gamma.  What the LMIs do not impose -- the self-sensed rig loop of the sampled
    plants -- still fails, and the design says so (verification_failed); without the weight search
    (tests/test_weight_search.py, which rescues this box) the LMI design is what is checked."""
    nominal = design_from_spec(_spec("fig10a", design={"grid_points": 20, "formulation": "continuous",
                                                       "weight_search": False},
                                     uncertainty={**BOX, "design": "nominal"}))
    assert nominal.status == "verification_failed" and nominal.design_samples is None
    hinf = find(nominal.verification.checks, Kind.HINF, scopes=[Scope.BOX_SAMPLES])
    assert not hinf.passed and hinf.value > 1.0
    loaded = _spec("fig10a", design={"grid_points": 20, "formulation": "continuous", "weight_search": False},
                   uncertainty={**BOX, "design": "robust"})
    d = design_from_spec(loaded)
    assert d.design_samples is not None and d.design_samples.shape == (6, 2)
    checks = d.verification.checks
    assert find(checks, Kind.LMI24, scopes=[Scope.DESIGN_SAMPLES]).passed
    box_checks = [c for c in of_group(checks, Group.CONTINUOUS, Group.SAMPLED)
                  if c.scope is Scope.BOX_SAMPLES and c.count == 8]
    assert len(box_checks) == 4 and all(c.passed for c in box_checks)
    assert d.gamma > nominal.gamma  # the nominal plant is one of the constraints
    rig = of_kind(checks, Kind.RIG_DECAY, scopes=[Scope.BOX_SAMPLES])
    assert rig and not rig[0].passed and d.status == "verification_failed"
