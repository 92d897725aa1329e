"""Checks as kinds: every limit is the one its kind declares, every check kind fails when its limit
is moved just past its measured value, and a check is found by its kind, never by its label."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import DESIGNED_SPEC

from dea_ic_cli.design import checks as C
from dea_ic_cli.design import verify
from dea_ic_cli.design.checks import KINDS, Check, Group, Kind, Relation, Scope, find, of_group, of_kind
from dea_ic_cli.design.synthesis import reverify
from dea_ic_cli.model.uncertainty import ParameterBox, sample_box
from dea_ic_cli.spec import parse_spec

PACKAGE = Path(__file__).resolve().parents[1] / "dea_ic_cli"

PAST = 1e-3
"""A limit moved past the measured value by this fraction of |value|: small against every margin
the shipped designs keep, large against rounding."""

ROBUST_SPEC = DESIGNED_SPEC + ("uncertainty: {parameters: {C10_MPa: '2%'}, samples: 0}\n"
                               "force: {kind: sine, frequency_hz: 0.5, mean_N: 0.016, amplitude_N: 0.004}\n")
"""DESIGNED_SPEC with a small box (two vertices) and a force range: every kind of the nominal
verification, the box checks and the operating point."""


@pytest.fixture(scope="module")
def robust(designed):
    from dea_ic_cli.design.synthesis import design_from_spec

    ls = parse_spec(ROBUST_SPEC)
    d = design_from_spec(ls)
    assert d.designed, d.advice
    return ls, d


def test_every_kind_is_declared_once_with_a_unit_and_a_relation():
    assert set(KINDS) == set(Kind)
    labels = [k.label for k in KINDS.values()]
    assert len(set(labels)) == len(labels)
    for k in KINDS.values():
        assert k.unit and k.limit and isinstance(k.relation, Relation) and isinstance(k.group, Group)


@pytest.mark.parametrize("rel, below, equal, above", [("<", True, False, False), ("<=", True, True, False),
                                                      (">", False, False, True), (">=", False, True, True)])
def test_a_relation_holds_as_written_and_never_for_nan(rel, below, equal, above):
    r = Relation(rel)
    assert (r.holds(0.5, 1.0), r.holds(1.0, 1.0), r.holds(1.5, 1.0)) == (below, equal, above)
    assert not r.holds(math.nan, 1.0) and not r.holds(1.0, math.nan)


def test_passed_follows_from_the_relation_and_the_name_from_kind_and_scope():
    c = Check(Kind.HINF, Scope.DENSE_GRID, 0.9, 1.0, 120, 2.0)
    assert c.passed and c.name == "continuous H-inf norm f -> z, dense grid (120 points)"
    assert not dataclasses.replace(c, value=1.0 + 1e-12).passed
    assert Check(Kind.OP_HEADROOM, Scope.BOX_SAMPLES, -0.1, 0.0, 8).name.endswith(", worst of 8 plant samples")
    assert Check(Kind.K32, Scope.WHOLE, 0.0, 1e-6).name == KINDS[Kind.K32].label
    assert c.excess() < 0 < dataclasses.replace(c, value=1.2).excess()
    assert dataclasses.replace(c, value=math.nan).excess() == math.inf


def test_no_code_finds_a_check_by_its_label():
    """Labels live in KINDS only: nothing outside design/checks.py matches a check's name."""
    offenders = []
    for p in sorted(PACKAGE.rglob("*.py")):
        if p.name == "checks.py":
            continue
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if ".name.startswith(" in line and ("c.name" in line or "check" in line.lower()):
                offenders.append(f"{p.relative_to(PACKAGE)}:{i}: {line.strip()}")
            if any(f'"{k.label}' in line or f"'{k.label}" in line for k in KINDS.values()):  # in a string
                offenders.append(f"{p.relative_to(PACKAGE)}:{i}: a check label outside design/checks.py")
    assert offenders == []


def _limits_as_declared(ver, cert) -> dict[Kind, float]:
    """The limit each kind declares, computed here from the certificate and the module constants."""
    decay = verify.DECAY_MARGIN_FRACTION * float(ver.spectral_abscissa_dense.max())
    return {Kind.LMI24: 0.0, Kind.BMI19: 0.0, Kind.P_MIN: 0.0, Kind.P1_MIN: 0.0, Kind.P2_MIN: 0.0, Kind.LMI27: 0.0,
            Kind.SAMPLED_LMI: 0.0, Kind.K32: verify.K_CERTIFIED_REL_TOL, Kind.GAIN_BOUND: float(cert.gamma),
            Kind.GAIN_BOUND_REFINED: float(cert.gamma), Kind.SPECTRAL_ABSCISSA: 0.0, Kind.HINF: float(cert.lam),
            Kind.SAMPLED_DECAY: decay, Kind.SAMPLED_L2: float(cert.lam), Kind.RIG_DECAY: decay,
            Kind.RIG_NOISE: verify.NOISE_U_RMS_MAX_FRACTION, Kind.OP_DOMAIN: verify.OP_DOMAIN_TOL_MM,
            Kind.OP_HEADROOM: 0.0}


def test_every_limit_is_the_one_its_kind_declares(designed, robust):
    """lambda for the l2 gains (not gamma), gamma for ||K~ W||, the decay limit, the noise fraction,
    the tolerances: on the nominal verification, the box checks and the operating point."""
    from dea_ic_cli.design.operating import static_error_limit

    for ls, d in ((designed[0], designed[1]), robust):
        cert, ver = d.certificate(), d.verification
        want = _limits_as_declared(ver, cert) | {Kind.OP_STATIC_ERROR: static_error_limit(ls.spec)}
        seen = {c.kind for c in ver.checks}
        assert seen >= {Kind.LMI24, Kind.K32, Kind.GAIN_BOUND, Kind.SPECTRAL_ABSCISSA, Kind.HINF, Kind.SAMPLED_DECAY,
                        Kind.SAMPLED_L2, Kind.RIG_DECAY, Kind.RIG_NOISE}
        for c in ver.checks:
            assert c.limit == pytest.approx(want[c.kind], rel=1e-12, abs=1e-300), c.describe()
    scopes = {c.scope for c in robust[1].verification.checks}
    assert {Scope.DESIGN_GRID, Scope.DENSE_GRID, Scope.WHOLE, Scope.BOX_SAMPLES} <= scopes
    assert of_group(robust[1].verification.checks, Group.OPERATING)


@pytest.mark.parametrize("kind, moved", [
    (Kind.HINF, "lam"), (Kind.SAMPLED_L2, "lam"), (Kind.GAIN_BOUND, "gamma"),
    (Kind.SAMPLED_DECAY, "DECAY_MARGIN_FRACTION"), (Kind.RIG_DECAY, "DECAY_MARGIN_FRACTION"),
    (Kind.RIG_NOISE, "NOISE_U_RMS_MAX_FRACTION"), (Kind.K32, "K_CERTIFIED_REL_TOL"),
])
def test_a_limit_just_past_the_value_fails_that_check_and_the_verification(designed, monkeypatch, kind, moved):
    """Move the limit of ``kind`` just past the check's measured value (the certificate's lambda or
    gamma, the decay fraction, the noise fraction, the tolerance of (32)): that check, and with it
    the verification, fails; the checks of other kinds whose limits did not move keep passing."""
    ls, d, _ = designed
    cert = d.certificate()
    ver = d.verification
    c = find(ver.checks, kind, scopes=[Scope.DENSE_GRID, Scope.WHOLE])
    assert c is not None and c.passed
    if moved in ("lam", "gamma"):
        # both limits are compared with "<=" or "<": just below the value
        cert = dataclasses.replace(cert, **{moved: c.value * (1.0 - PAST)})
    elif moved == "DECAY_MARGIN_FRACTION":
        # decay limit = fraction x spectral abscissa, both < 0 and the decay must be <= it: a fraction that
        # puts the limit just below (more negative than) the measured decay
        abscissa = float(ver.spectral_abscissa_dense.max())
        monkeypatch.setattr(verify, moved, c.value * (1.0 + PAST) / abscissa)
    elif moved == "K_CERTIFIED_REL_TOL":
        cert = dataclasses.replace(cert, K=np.asarray(cert.K) * (1.0 + 2e-6))  # 2e-6 off: the tolerance 1e-6
    else:
        monkeypatch.setattr(verify, moved, c.value * (1.0 - PAST))
    again = reverify(ls, cert, uncertainty=False)
    failed = {x.kind for x in again.failures()}
    assert kind in failed and not again.passed, [x.describe() for x in again.failures()]
    if moved in ("DECAY_MARGIN_FRACTION", "NOISE_U_RMS_MAX_FRACTION", "K_CERTIFIED_REL_TOL"):
        assert failed <= {Kind.SAMPLED_DECAY, Kind.RIG_DECAY, Kind.RIG_NOISE, Kind.K32}


def test_a_static_error_limit_just_below_the_rest_offset_fails_the_design(robust):
    """The operating point's static-error limit comes from the spec (design.static_error_max_mm):
    set just below the nominal plant's rest offset, the design is refused with that check failing."""
    from dea_ic_cli.design.synthesis import design_from_spec

    ls, d = robust
    c = find(d.verification.checks, Kind.OP_STATIC_ERROR, scopes=[Scope.WHOLE])
    assert c is not None and c.passed and c.value > 0
    tight = design_from_spec(parse_spec(ROBUST_SPEC.replace(
        "design: {", f"design: {{static_error_max_mm: {c.value * (1 - PAST)!r}, weight_search: false, ")))
    assert tight.status == "verification_failed"
    assert Kind.OP_STATIC_ERROR in {x.kind for x in tight.verification.failures()}


def test_lookups_by_kind_and_scope():
    cs = [Check(Kind.LMI24, Scope.DESIGN_GRID, -1.0, 0.0), Check(Kind.LMI24, Scope.DENSE_GRID, -0.5, 0.0, 50),
          Check(Kind.RIG_DECAY, Scope.BOX_SAMPLES, 1.0, -2.0, 4), Check(Kind.OP_DOMAIN, Scope.WHOLE, 0.0, 1e-3)]
    assert find(cs, Kind.LMI24, scopes=[Scope.DENSE_GRID]) is cs[1]
    assert of_kind(cs, Kind.LMI24) == cs[:2] and find(cs, Kind.HINF) is None
    assert of_group(cs, Group.RIG, Group.OPERATING) == cs[2:]
    assert C.data(cs[2])["passed"] is False and C.data(cs[2])["kind"] == "rig_decay"


def test_a_vertex_subset_keeps_both_extreme_corners():
    """2^P > max_vertices: the seeded subset always holds the all-low and the all-high corner and
    max_vertices distinct vertices of the box."""
    box = ParameterBox(("a", "b", "c", "d"), np.zeros(4), np.array([1.0, 2.0, 3.0, 4.0]), np.full(4, 0.5))
    for seed in range(5):
        smp = sample_box(box, 0, 5, seed)
        assert smp.values.shape == (5, 4) and smp.kinds == ("vertex",) * 5
        rows = {tuple(r) for r in smp.values}
        assert len(rows) == 5 and tuple(box.lo) in rows and tuple(box.hi) in rows
        assert np.all((smp.values == box.lo) | (smp.values == box.hi))
    np.testing.assert_array_equal(sample_box(box, 0, 5, 3).values, sample_box(box, 0, 5, 3).values)
    assert len({tuple(r) for r in sample_box(box, 0, 16, 0).values}) == 16  # all 2^4 when they fit
