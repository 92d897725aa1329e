"""The operating-point check of the loop certificate (design/operating.py, verify.operating_checks).

Oracles: the nominal plant settles exactly on the desired point; with the derivative estimator the
loop settles where the calibration reads the desired point (closed form through the Ce curve); with
the observer the prediction is checked against the emulation's rig mode at constant force; a truth
whose calibration bias moves the equilibrium out of the domain -- verified by the frozen-point checks,
aborted by the emulation -- fails the new check; the observer's static offset on fig9d-robust's
softer vertex, solved by hand from the fixed-point equation, fails the static-error check.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from conftest import run_cli
from scipy.optimize import brentq

from dea_ic_cli.design.checks import Kind, Scope, find
from dea_ic_cli.design.loop import LoopSettings
from dea_ic_cli.design.operating import (
    OP_METRICS,
    OP_SCAN_STEP_MM,
    STATIC_ERROR_MAX_MM,
    force_points,
    operating_points,
    static_error,
)
from dea_ic_cli.design.synthesis import design_from_spec, grids, model_from_spec
from dea_ic_cli.design.verify import PLANT_METRICS, VerificationSetup, operating_checks, operating_metrics, plant_checks
from dea_ic_cli.model.build import force_range, plant_from_spec
from dea_ic_cli.model.uncertainty import ScaledPlant, box_from_spec, plant_at
from dea_ic_cli.sim.metrics import SETTLING_BAND_FLOOR_MM
from dea_ic_cli.sim.runner import run_in_memory
from dea_ic_cli.sim.setup import build_setup
from dea_ic_cli.spec import load_spec, override_text, parse_spec
from dea_ic_cli.studies.tasks import CERT_METRICS

SPECS = Path(__file__).resolve().parents[1] / "specs"

ROOT_TOL_MM = 1e-4
"""Root of the residual by linear interpolation on a 2 um scan of a smooth function: the error is
of order (step)^2 x curvature, far below 0.1 um; 0.1 um leaves room for the calibration inverse's
own 4001-point interpolation."""

EMULATION_TOL_MM = 0.015
"""Predicted static y against the emulated mean over the last second at constant force: measured
agreement 2 um with the default 50 Hz observer and 10 um with a 10 Hz one (whose static offset is
25 times larger, so small model errors weigh more); 15 um stays below the 36 um the observer term
contributes at 10 Hz and the 0.1-0.26 mm the calibration bias moves y."""


@lru_cache(maxsize=1)
def _fig8a():
    loaded = load_spec(SPECS / "fig8a.yaml")
    plant, profile, shaping = model_from_spec(loaded)
    y, yd = grids(loaded.spec)
    setup = VerificationSetup.from_spec(loaded.spec, plant, profile, shaping, y, yd,
                                        force_range(loaded.spec))
    d = design_from_spec(loaded)
    assert d.designed
    return loaded, setup, np.asarray(d.K), d


def _truth(loaded, **overrides):
    """The spec with overrides and its plant (what a Monte-Carlo draw builds)."""
    tl = parse_spec(override_text(loaded.text, overrides), loaded.path)
    return tl, plant_from_spec(tl.spec.plant)


def test_the_nominal_plant_settles_on_the_desired_point():
    loaded, setup, _, _ = _fig8a()
    f = force_points(setup.f_range_N)
    ops = operating_points(setup.plant, setup.plant, setup.profile, setup.settings, f, setup.y_domain_mm)
    y_star = setup.profile.y0_star_mm - f / setup.profile.k_star_N_per_mm  # (2)
    np.testing.assert_allclose(ops.y_star_mm, y_star, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ops.y_rig_mm, y_star, rtol=0, atol=ROOT_TOL_MM)
    # u of the static curve (1): f_eq(y*, sqrt(u)) = f
    np.testing.assert_allclose(setup.plant.f_eq(ops.y_rig_mm, np.sqrt(ops.u_rig_kV2)), f, rtol=1e-9, atol=0)
    np.testing.assert_allclose(ops.u_ideal_kV2, ops.u_rig_kV2, rtol=1e-3)


def test_with_the_derivative_estimator_the_loop_settles_where_the_calibration_reads_the_desired_point():
    """A truth whose Ce is 10 % above the model's (only Ce: the mechanics are the model's).  The
    low-pass estimator has unit static gain, so y_raw = Ce_model^-1(1.1 Ce_model(y)) = y*: the true
    y solves Ce_model(y) = Ce_model(y*) / 1.1, found here by an independent root search."""
    loaded = load_spec(SPECS / "identified.yaml")
    model = plant_from_spec(loaded.spec.plant)
    truth = ScaledPlant(model, (("Ce_nF", 1.1),), model.m_g)
    profile = model_from_spec(loaded)[1]
    tl, _ = _truth(loaded, **{"sensing.velocity_estimator": "derivative"})
    st = LoopSettings.from_spec(tl.spec)
    f = np.array([0.015, 0.026, 0.04])
    ops = operating_points(truth, model, profile, st, f, (1.6, 3.2))
    for j in range(f.size):
        c = float(model.Ce_nF(np.array([ops.y_star_mm[j]]))[0]) / 1.1
        y_true = brentq(lambda y, c=c: float(model.Ce_nF(np.array([y]))[0]) - c, 0.05, ops.y_star_mm[j])
        assert ops.y_rig_mm[j] == pytest.approx(y_true, abs=ROOT_TOL_MM)
        assert ops.y_star_mm[j] - ops.y_rig_mm[j] > 0.3  # the bias is large: ~0.4 mm
    # with the observer the model's static force at y_hat also enters: another, nearby point
    ops_o = operating_points(truth, model, profile, LoopSettings.from_spec(loaded.spec), f, (1.6, 3.2))
    assert np.all(np.abs(ops_o.y_rig_mm - ops.y_rig_mm) > 10 * OP_SCAN_STEP_MM)


@pytest.mark.parametrize("C10, xi, f, observer_hz", [(0.17, 0.70, 0.015, 50.0), (0.1622, 0.7111, 0.015, 50.0),
                                                     (0.175, 0.68, 0.02, 50.0), (0.175, 0.68, 0.02, 10.0)])
def test_the_observer_operating_point_matches_the_emulation(C10, xi, f, observer_hz):
    """The rig emulation (truth integrated, nominal calibration and observer) at a constant force:
    its mean y over the last second against the predicted static y.  With the 10 Hz observer its
    static offset alone moves y by 36 um (against the unit-gain estimator's point)."""
    loaded, setup, K, _ = _fig8a()
    tl, truth = _truth(loaded, **{"plant.reference.C10_MPa": C10, "plant.reference.xi": xi,
                                  "simulation.duration_s": 3.0, "force.kind": "steps", "force.points": [[0.0, f]],
                                  "sensing.observer_hz": observer_hz})
    st = LoopSettings.from_spec(tl.spec)
    ops = operating_points(truth, setup.plant, setup.profile, st, np.array([f]), setup.y_domain_mm)
    ts = tl.spec
    rs = build_setup(truth, setup.profile, setup.shaping, K, ts.v_max_kV, ts.force, ts.simulation, ts.sensing, ts.rig,
                     "rig", setup.y_domain_mm, model=setup.plant)
    tr, res = run_in_memory(rs)
    assert res.status == "completed"
    last = tr.time_s > 2.0
    assert float(tr.signals["y"][last].mean()) == pytest.approx(float(ops.y_rig_mm[0]), abs=EMULATION_TOL_MM)
    assert float(tr.signals["u"][last].mean()) == pytest.approx(float(ops.u_rig_kV2[0]), rel=0.03)
    # the emulation's resting offset (mean e_i_true after the warm-up) against the predicted static error: measured
    # 2 um (nominal-like truth, 0.0 predicted), 113 / 115, 243 / 241 and (10 Hz observer) 207 / 196 um
    assert res.metrics.static_e_i_mm == pytest.approx(float(static_error(ops, setup.profile)[0]), abs=EMULATION_TOL_MM)


def test_plant_checks_catch_a_calibration_bias_that_the_frozen_points_miss():
    """fig8a on a truth with C10 -4.6 % and xi +1.6 %: every frozen-point check of the loop certificate
    passes, but the self-sensed loop's equilibrium at the low-force end needs u below the range, and
    the emulation of the spec's force leaves the domain.  The nominal plant passes everything."""
    loaded, setup, K, d = _fig8a()
    lam, decay = d.lam, d.verification.decay_limit_per_s
    nominal = plant_checks(setup, K, setup.plant, lam, decay)
    assert [c.passed for c in nominal] == [True] * len(PLANT_METRICS)
    assert PLANT_METRICS == CERT_METRICS  # the study's columns follow the checks
    tl, truth = _truth(loaded, **{"plant.reference.C10_MPa": 0.1622, "plant.reference.xi": 0.7111,
                                  "simulation.duration_s": 2.0})
    checks = plant_checks(setup, K, truth, lam, decay)
    by = dict(zip(PLANT_METRICS, checks))
    assert all(by[m].passed for m in PLANT_METRICS if m not in OP_METRICS)
    assert not by["op_u_headroom"].passed and by["op_u_headroom"].value < 0
    assert by["op_u_headroom"].where_y_mm == pytest.approx(2.515, abs=0.01)  # f = 0.005 N, y* = 2.9 - f / k*
    ts = tl.spec
    rs = build_setup(truth, setup.profile, setup.shaping, K, ts.v_max_kV, ts.force, ts.simulation, ts.sensing, ts.rig,
                     "rig", setup.y_domain_mm, model=setup.plant)
    assert run_in_memory(rs)[1].status == "left_domain"


def test_a_force_range_outside_the_achievable_region_fails_the_nominal_design():
    """k* = 0.2 N/mm from y0* = 2.9 mm under the default 0.006-0.026 N: at the low end the desired
    point needs u < 0 (the 0 V static curve already carries more than the force)."""
    data = yaml.safe_load((SPECS / "fig8c.yaml").read_text())
    data.pop("force")
    data["design"]["grid_points"] = 12
    d = design_from_spec(parse_spec(yaml.safe_dump(data)))
    assert d.status == "verification_failed"
    c = find(d.verification.checks, Kind.OP_HEADROOM)
    assert not c.passed and c.value < 0
    assert d.verification.op_u_rig_kV2[0] < 0  # the lowest force of the range
    assert "noise margin to the actuation range" in d.advice
    # the same profile under its own force range (fig8c's) passes
    ok = dict(data, force=yaml.safe_load((SPECS / "fig8c.yaml").read_text())["force"])
    assert design_from_spec(parse_spec(yaml.safe_dump(ok))).designed


def test_the_uncertainty_section_finds_the_capacitance_scale_that_moves_the_equilibrium():
    """Identified plant, Ce scaled by +-12 %: the vertices read y some 0.5 mm off, and the true
    equilibria leave the 1.6-3.2 mm domain; the worst case and its driver is the Ce scale."""
    data = yaml.safe_load((SPECS / "identified.yaml").read_text())
    data["design"].update(grid_points=20, weight_search=False)  # the check's finding, not a re-design
    data["uncertainty"] = {"identified_scale": {"Ce_nF": "12%", "b21": "2%"}, "samples": 2, "seed": 3}
    d = design_from_spec(parse_spec(yaml.safe_dump(data)))
    v = d.verification
    assert d.status == "verification_failed"
    dom = find(v.checks, Kind.OP_DOMAIN, scopes=[Scope.BOX_SAMPLES])
    assert not dom.passed and dom.value > 0
    assert all(c.passed for c in v.checks if c.scope is not Scope.BOX_SAMPLES)  # the nominal design holds
    i = OP_METRICS.index("op_domain_mm")
    corr = dict(zip(v.uncertain_parameter_names, v.uncertain_op_drivers[i]))
    assert abs(corr["scale:Ce_nF"]) > abs(corr["scale:b21"])
    assert v.uncertain_op_worst.shape == (len(OP_METRICS), v.op_f_N.size)
    assert "settles outside the design domain" in d.advice


def test_operating_arrays_round_trip_through_design_h5(tmp_path):
    from dea_ic_cli.identity import spec_identity
    from dea_ic_cli.io.hdf5 import read_design, write_design

    loaded, _, _, d = _fig8a()
    f = tmp_path / "design.h5"
    write_design(f, loaded, spec_identity(loaded), d)
    v = read_design(f).design.verification
    for name in ("op_f_N", "op_y_star_mm", "op_y_rig_mm", "op_u_rig_kV2", "op_u_margin_kV2", "op_domain_excess_mm",
                 "op_u_headroom", "op_static_error_mm"):
        np.testing.assert_array_equal(getattr(v, name), getattr(d.verification, name))
    assert v.u_min_kV2 == d.verification.u_min_kV2 and v.checks == d.verification.checks
    assert find(v.checks, Kind.OP_HEADROOM).relation == ">="


def _fig9d_robust_observer(**design):
    """fig9d-robust with the default observer (the shipped spec takes the derivative estimator), on
    a coarser grid and the box's 4 vertices only (the worst static error sits at a vertex)."""
    data = yaml.safe_load((SPECS / "fig9d-robust.yaml").read_text())
    data["sensing"]["velocity_estimator"] = "observer"
    data["design"].update(grid_points=20, **design)
    data["uncertainty"].update(samples=0, design_samples=0)
    return parse_spec(yaml.safe_dump(data))


def _observer_rest_by_hand(truth, model, settings, y_star: float, f: float) -> float:
    """The true y of the observer's fixed point (module notes of design/operating.py, step 4),
    solved with brentq: acc (f_eq,model(y*, u) - f) + (l2 - a22,model(y*) l1) (y - y*) = 0 with
    u = (f - f_eq,truth(y, 0)) / beta_truth(y) and y_raw = y (C10 and E_v leave Ce(y) alone)."""
    l1, l2 = settings.observer_gains
    ys = np.array([y_star])

    def residual(y):
        ya = np.array([y])
        u = (f - truth.f_eq(ya, 0.0)[0]) / truth.beta_N_per_kV2(ya)[0]
        miss = model.f_eq(ys, 0.0)[0] + model.beta_N_per_kV2(ys)[0] * u - f
        return model.acc_mm_per_s2_per_N * miss + (l2 - model.a22(ys)[0] * l1) * (y - y_star)
    return brentq(residual, y_star - 0.3, y_star + 0.3, xtol=1e-10)


def test_the_observer_offset_on_a_softer_membrane_fails_the_static_error_check():
    """fig9d-robust with the observer: every other check passes over the C10/E_v +-10 % box, but on
    the soft vertex the loop rests 82 um off y*(f) at the lowest force, an interaction error of
    92 um (the emulation's worst-case rig run never settles, docs/design.md): the design fails on
    the static error, with the advice to take the derivative estimator.  The value agrees with a
    hand solution of the observer's fixed point; the nominal plant rests on y*(f); a spec limit
    above the offset passes."""
    loaded = _fig9d_robust_observer()
    d = design_from_spec(loaded)
    v = d.verification
    assert d.status == "verification_failed"
    assert [(c.kind, c.scope, c.count) for c in v.failures()] == [(Kind.OP_STATIC_ERROR, Scope.BOX_SAMPLES, 4)]
    assert "sensing.velocity_estimator: derivative" in d.advice
    assert "the robust design (the LMIs at 4 design plant samples besides the nominal plant)" in d.advice
    nominal = find(v.checks, Kind.OP_STATIC_ERROR, scopes=[Scope.WHOLE])
    assert nominal.passed and nominal.value < ROOT_TOL_MM
    assert nominal.limit == STATIC_ERROR_MAX_MM == SETTLING_BAND_FLOOR_MM  # the emulation's band floor
    np.testing.assert_array_less(v.op_static_error_mm, ROOT_TOL_MM)
    # the worst sample against the hand solution, at the force where the check found it
    i = OP_METRICS.index("op_static_error_mm")
    j = int(np.argmax(v.uncertain_op_worst_by_sample[:, i]))
    k = int(np.argmax(v.uncertain_op_worst[i]))
    plant, profile, _ = model_from_spec(loaded)
    truth = plant_at(plant, box_from_spec(loaded.spec), v.uncertain_samples[j])
    np.testing.assert_array_equal(truth.Ce_nF(v.y_dense_mm), plant.Ce_nF(v.y_dense_mm))  # y_raw = y
    y_star, f = float(v.op_y_star_mm[k]), float(v.op_f_N[k])
    y_hand = _observer_rest_by_hand(truth, plant, LoopSettings.from_spec(loaded.spec), y_star, f)
    k_star = profile.k_star_N_per_mm * np.exp(profile.alpha_per_mm * (profile.y0_star_mm - y_hand))  # stiffening (9)
    e_hand = y_hand - (profile.y0_star_mm - f / k_star)  # (11) at the true y
    assert e_hand == pytest.approx(v.uncertain_op_worst_by_sample[j, i], abs=ROOT_TOL_MM)
    assert 0.07 < y_hand - y_star < 0.09 and 0.085 < e_hand < 0.1  # 82 um off y*, e_i 92 um: 4.6x the limit
    # the emulation on that plant at that force rests there too (its resting offset: 95 um against 92 um)
    tl = parse_spec(override_text(loaded.text, {"simulation.duration_s": 3.0, "force.kind": "steps",
                                                "force.points": [[0.0, f]]}), loaded.path)
    ts = tl.spec
    rs = build_setup(truth, profile, model_from_spec(loaded)[2], d.K_candidate, ts.v_max_kV, ts.force, ts.simulation,
                     ts.sensing, ts.rig, "rig", d.y_domain_mm, model=plant)
    res = run_in_memory(rs)[1]
    assert res.status == "completed"
    assert res.metrics.static_e_i_mm == pytest.approx(e_hand, abs=EMULATION_TOL_MM)
    # the limit is the spec's when given: 0.1 mm passes this offset
    loose = _fig9d_robust_observer(static_error_max_mm=0.1)
    setup = VerificationSetup.from_spec(loose.spec, plant, profile, model_from_spec(loose)[2], *grids(loose.spec),
                                        force_range(loose.spec))
    op = operating_metrics(setup, truth, v.y_dense_mm, np.zeros_like(v.y_dense_mm))
    c = operating_checks(op)[i]
    assert c.limit == 0.1 and c.passed and c.value == pytest.approx(e_hand, abs=ROOT_TOL_MM)
    assert static_error(op.points, profile)[k] == c.value


def test_a_design_file_without_the_static_error_reads_as_written_by_other_code(tmp_path):
    """A design.h5 from before the static-error check lacks /design/verification/op_static_error_mm
    (and its box arrays have 2 operating-point columns): reading it gives the one-line 'written by
    other code, rerun' error (exit 6 from the CLI), not a traceback."""
    from dea_ic_cli.errors import ResultFileError
    from dea_ic_cli.identity import spec_identity
    from dea_ic_cli.io.hdf5 import read_design, write_design

    loaded, _, _, d = _fig8a()
    f = tmp_path / "design.h5"
    write_design(f, loaded, spec_identity(loaded), d)
    with h5py.File(f, "r+") as h5:
        names = []
        h5.visititems(lambda n, o: names.append(n) if n.endswith("op_static_error_mm") else None)
        assert names  # the new array is stored
        for n in names:
            del h5[n]
        h5["inputs"].attrs["code_version"] = "0.1.0+000000000000"  # what the older code wrote
    with pytest.raises(ResultFileError, match=r"written by dea-ic 0\.1\.0\+000000000000, not readable by this one.*"
                                              r"rerun 'dea-ic design SPEC'"):
        read_design(f)
    res = run_cli(["verify", str(f)], tmp_path)
    assert res.code == 6 and "Traceback" not in res.err, res.err
    assert "written by dea-ic 0.1.0+000000000000" in res.err and len(res.err.strip().splitlines()) == 1, res.err


def test_panel_g_draws_the_static_error_on_a_scale_that_shows_it_against_its_limit():
    """The static error (um) and its limit share panel g with the domain excess (down to -0.65 mm on
    fig8a): the static error has its own axis, scaled to its limit, so that a value at, under or
    over the limit can be read off; the legend names it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dea_ic_cli.io.figures import FigureStyle, _operating_point_panels

    v = _fig8a()[3].verification
    lim = find(v.checks, Kind.OP_STATIC_ERROR).limit
    fig, axs = plt.subplots(1, 3)
    try:
        _operating_point_panels(v, list(axs), dict(color="tab:purple", ls="--"), FigureStyle())
        ax = axs[0]
        assert float(np.min(v.op_domain_excess_mm)) < -10 * lim  # the excess alone sets a tenth-of-mm scale
        err_axes = [a for a in fig.axes if any(ln.get_label().startswith("static error |e_i|") and len(ln.get_xdata())
                                               for ln in a.get_lines())]
        assert len(err_axes) == 1
        lo, hi = err_axes[0].get_ylim()
        assert lo <= 0.0 < lim < hi and hi - lo <= 3 * lim, (lo, hi, lim)  # a scale of the limit, not of the excess
        assert any(lbl.startswith("static error |e_i|") for lbl in ax.get_legend_handles_labels()[1])
    finally:
        plt.close(fig)


def test_a_nominal_design_that_fails_over_the_box_is_advised_to_design_over_it():
    """The same failure with ``uncertainty.design: nominal``: the advice names the nominal design as
    what does not carry the worst-case plant and suggests the robust synthesis (a robust design's
    advice names its design plant samples instead, test above)."""
    data = yaml.safe_load(_fig9d_robust_observer().text)
    data["uncertainty"]["design"] = "nominal"
    d = design_from_spec(parse_spec(yaml.safe_dump(data)))
    assert d.status == "verification_failed"
    assert "the design for the nominal plant does not carry it" in d.advice
    assert "design over the box (uncertainty.design: robust)" in d.advice
