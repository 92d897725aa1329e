"""The checks a stored design passes before it is used: structure (design/integrity.py), the
cheap certificate checks simulate re-runs, and the declaration-driven checks of the reader."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from dea_ic_cli.declare import declared
from dea_ic_cli.design.checks import Kind
from dea_ic_cli.design.integrity import stored_certificate_checks, structural_findings
from dea_ic_cli.design.synthesis import DesignStatus
from dea_ic_cli.io import mapper


def test_a_fresh_design_passes_every_stored_check(designed, infeasible):
    _, d, _ = designed
    assert structural_findings(d) == []
    checks = stored_certificate_checks(d)
    assert [c.passed for c in checks] == [True] * len(checks) and len(checks) == 7
    _, bad, _ = infeasible
    assert structural_findings(bad) == []  # infeasible is a result, not a damaged file


@pytest.mark.parametrize("change, failing", [
    (lambda d: dict(K=d.K * 1.01), Kind.K32),
    (lambda d: dict(K=d.K * 1.01), Kind.K_TILDE),
    (lambda d: dict(K_tilde=d.K_tilde * 1.01), Kind.K_TILDE),
    (lambda d: dict(P1=-d.P1), Kind.P1_MIN),
    (lambda d: dict(Y=d.Y * 1e3), Kind.LMI24),
    (lambda d: dict(gamma=d.norm_KW * 0.5), Kind.GAIN_BOUND),
])
def test_a_tampered_certificate_fails_its_stored_checks(designed, change, failing):
    _, d, _ = designed
    bad = dataclasses.replace(d, **change(d))
    failed = [c.kind for c in stored_certificate_checks(bad) if not c.passed]
    assert failing in failed, failed


@pytest.mark.parametrize("change, entry", [
    (lambda d: dict(y_grid_mm=d.y_grid_mm[::-1]), "y_grid_mm"),
    (lambda d: dict(y_grid_mm=d.y_grid_mm[:1]), "y_grid_mm"),
    (lambda d: dict(K=np.r_[d.K, 1.0]), "K"),
    (lambda d: dict(K=d.K * np.nan), "K"),
    (lambda d: dict(K=None), "K"),
    (lambda d: dict(lam=float("nan")), "lam"),
    (lambda d: dict(gamma=-1.0), "gamma"),
    (lambda d: dict(state_names=d.state_names[:2]), "state_names"),
    (lambda d: dict(verification=dataclasses.replace(d.verification, passed=False)), "verification/passed"),
    (lambda d: dict(status=DesignStatus.DESIGNED, verification=None), "verification"),
])
def test_structural_findings_name_the_entry(designed, change, entry):
    _, d, _ = designed
    findings = structural_findings(dataclasses.replace(d, **change(d)))
    assert entry in [f.entry for f in findings]


@pytest.mark.parametrize("text, parsed", [
    ("(N, n_a, n_a)", ("N", "n_a", "n_a")), ("(1, 1)", (1, 1)), ("(n,) each", ("n",)), ("(n_m,)", ("n_m",)),
    ("(2,)", (2,)), ("", None), ("per grid point", None), ("(N, 2 x n)", None),
])
def test_declared_shapes_parse(text, parsed):
    assert mapper._parse_shape(text) == parsed


@dataclasses.dataclass(frozen=True)
class _Inner:
    b: np.ndarray = dataclasses.field(metadata=declared("-", "b", shape="(N, 2)"))


@dataclasses.dataclass(frozen=True)
class _Outer:
    count: int = dataclasses.field(metadata=declared("-", "an integer"))
    a: np.ndarray = dataclasses.field(metadata=declared("-", "a", shape="(N,)"))
    inner: _Inner = dataclasses.field(metadata=declared("-", "nested: shares N"))
    runs: dict[str, _Inner] = dataclasses.field(metadata=declared("-", "each entry starts afresh"))


def _file(tmp_path, obj):
    f = h5py.File(tmp_path / "o.h5", "w")
    mapper.write(f, obj)
    return f


def test_the_reader_checks_declared_shapes_across_nested_objects(tmp_path):
    ok = _Outer(3, np.zeros(4), _Inner(np.zeros((4, 2))), {"x": _Inner(np.zeros((7, 2)))})
    with _file(tmp_path, ok) as f:
        back = mapper.read(f, _Outer)
    assert back.count == 3 and back.runs["x"].b.shape == (7, 2)  # a dict entry has its own N
    bad = _Outer(3, np.zeros(4), _Inner(np.zeros((5, 2))), {})
    with _file(tmp_path, bad) as f:
        with pytest.raises(mapper.MappingError, match=r"^/inner/b has N = 5 \(axis 0 of shape \(5, 2\)\), but /a has "
                                                      r"N = 4$"):
            mapper.read(f, _Outer)
    rank = _Outer(3, np.zeros((4, 1)), _Inner(np.zeros((4, 2))), {})
    with _file(tmp_path, rank) as f:
        with pytest.raises(mapper.MappingError, match=r"^/a has shape \(4, 1\), \(N,\) is declared$"):
            mapper.read(f, _Outer)


@pytest.mark.parametrize("value, message", [
    (2.5, "/count: 2.5 is not an integer"), ("three", "/count: 'three' is not an integer"),
    (np.ones(2), r"/count: an array of shape \(2,\) where a single value belongs"),
    (True, "/count: True is not an integer"),
])
def test_the_reader_checks_attribute_types(tmp_path, value, message):
    ok = _Outer(3, np.zeros(4), _Inner(np.zeros((4, 2))), {})
    with _file(tmp_path, ok) as f:
        f.attrs["count"] = value
        with pytest.raises(mapper.MappingError, match=message):
            mapper.read(f, _Outer)
