"""The storage mapper: every stored core type round-trips into the same type, and the file
carries each field's declaration (units, description, equation)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import h5py
import numpy as np
import pytest
from conftest import assert_same, synthetic_runs

from dea_ic_cli.declare import declared
from dea_ic_cli.design.conditions import Normalisation
from dea_ic_cli.identity import content_sha256
from dea_ic_cli.io import mapper
from dea_ic_cli.io.hdf5 import Provenance, SpecRecord, provenance_now, spec_record


def _round_trip(tmp_path, obj, cls=None):
    path = tmp_path / "obj.h5"
    with h5py.File(path, "w") as h5:
        mapper.write(h5.create_group("obj", track_order=True), obj)
    with h5py.File(path, "r") as h5:
        return mapper.read(h5["obj"], cls or type(obj))


def _objects(designed, infeasible):
    ls, d, ident = designed
    traces, metrics = synthetic_runs(duration_s=0.5)
    v = d.verification
    return {
        "Design (designed)": d,
        "Design (infeasible)": infeasible[1],
        "AugmentedPlant": d.aug,
        "Normalisation (balanced)": d.normalisation,
        "Normalisation (without d)": dataclasses.replace(d.normalisation, d=None),
        "Verification": v,
        "Check (at a grid point)": v.checks[0],
        "Check (global)": next(c for c in v.checks if c.where_y_mm is None),
        "Attempt": d.attempts[0],
        "Statics": d.statics,
        "RegionCheck": d.statics.region,
        "Trace": traces["rig"],
        "Metrics": metrics["rig"],
        "SpecIdentity": ident,
        "SpecRecord": spec_record(ls),
        "Provenance": provenance_now(),
    }


TYPES = ("Design (designed)", "Design (infeasible)", "AugmentedPlant", "Normalisation (balanced)",
         "Normalisation (without d)", "Verification", "Check (at a grid point)", "Check (global)", "Attempt",
         "Statics", "RegionCheck", "Trace", "Metrics", "SpecIdentity", "SpecRecord", "Provenance")


@pytest.mark.parametrize("name", TYPES)
def test_every_stored_type_round_trips_into_itself(name, designed, infeasible, tmp_path):
    obj = _objects(designed, infeasible)[name]
    back = _round_trip(tmp_path, obj)
    assert_same(obj, back)
    if name.startswith("Design"):
        assert content_sha256(back) == content_sha256(obj)


def test_optional_entries_are_absent_not_empty(infeasible, tmp_path):
    d = infeasible[1]
    assert d.K is None and d.verification is None and d.gamma is None
    path = tmp_path / "d.h5"
    with h5py.File(path, "w") as h5:
        mapper.write(h5, d)
    with h5py.File(path, "r") as h5:
        assert "K" not in h5 and "verification" not in h5 and "gamma" not in h5.attrs
        # the structural infeasibility (1/M_s above lambda) is decided without the lambda diagnosis
        assert d.min_lambda is None and "min_lambda" not in h5.attrs and "advice" in h5.attrs


def test_declarations_travel_with_every_value(designed, tmp_path):
    """Every dataset has units and a description; every scalar attribute has its companions;
    booleans are HDF5 booleans; tables name their column units; complex arrays stay complex."""
    d = designed[1]
    path = tmp_path / "d.h5"
    with h5py.File(path, "w") as h5:
        mapper.write(h5, d)
    with h5py.File(path, "r") as h5:
        datasets, scalars = [], []
        h5.visititems(lambda n, o: datasets.append((n, o)) if isinstance(o, h5py.Dataset) else None)
        assert len(datasets) > 40
        for name, ds in datasets:
            assert ds.attrs["units"] != "" and ds.attrs["description"] != "", name
        groups = [h5]
        h5.visititems(lambda n, o: groups.append(o) if isinstance(o, h5py.Group) else None)
        for g in groups:
            if "dataclass" not in g.attrs:  # dict groups (timings_s) hold plain values
                continue
            for key in g.attrs:
                if "." in key or key in mapper.RESERVED_ATTRS:
                    continue
                scalars.append(key)
                assert g.attrs[f"{key}.units"] != "" and g.attrs[f"{key}.description"] != "", f"{g.name}/{key}"
        assert {"status", "lam", "gamma", "passed", "n_s", "f_ref_N"} <= set(scalars)
        assert h5["K"].attrs["equation"] == "(18), (32)"
        assert h5.attrs["lam.equation"] == "(24)" and h5.attrs["lam.units"] == "- (N/N)"
        assert h5["verification"].attrs["passed"].dtype == np.bool_
        assert h5["statics/equilibria_f0_stable"].dtype == np.bool_
        assert h5["verification/poles_dense"].dtype.kind == "c"
        checks = h5["verification/checks"]
        assert checks.dtype.names == ("kind", "scope", "value", "limit", "count", "where_y_mm")
        assert list(checks.attrs["column_units"])[-1] == "mm"
        assert checks[()]["count"].dtype.kind == "i"


@dataclass(frozen=True)
class _Old:
    a_mm: float = field(metadata=declared("mm", "a length"))


@dataclass(frozen=True)
class _New:
    a_mm: float = field(metadata=declared("mm", "a length"))
    b_s: tuple[float, ...] = field(default=(), metadata=declared("s", "times added later"))
    c: bool = field(default=False, metadata=declared("-", "a flag added later"))


def test_adding_a_field_is_one_edit(tmp_path):
    """A new declared field is stored, read and documented with no other change, and a file
    written before it existed still reads (the field takes its default)."""
    new = _New(1.5, (0.1, float("nan")), True)
    assert_same(_round_trip(tmp_path, new), new)
    rows = {r.path: r for r in mapper.layout(_New)}
    assert rows["b_s"].units == "s" and rows["c"].kind == "attribute (bool)"
    assert_same(_round_trip(tmp_path, _Old(2.0), _New), _New(2.0))


def test_missing_required_entry_names_its_path(designed, tmp_path):
    path = tmp_path / "n.h5"
    with h5py.File(path, "w") as h5:
        mapper.write(h5.create_group("norm"), designed[1].normalisation)
        del h5["norm/t"]
    with h5py.File(path, "r") as h5, pytest.raises(mapper.MappingError, match=r"missing /norm/t"):
        mapper.read(h5["norm"], Normalisation)


def test_an_unknown_status_is_refused(designed, tmp_path):
    from dea_ic_cli.design.synthesis import Design

    path = tmp_path / "d.h5"
    with h5py.File(path, "w") as h5:
        mapper.write(h5, designed[1])
        h5.attrs["status"] = "designd"
    with h5py.File(path, "r") as h5, pytest.raises(mapper.MappingError, match="'designd' is not one of designed"):
        mapper.read(h5, Design)


def test_provenance_and_spec_record_are_plain_attributes(designed, tmp_path):
    ls = designed[0]
    rec = spec_record(ls)
    assert isinstance(rec, SpecRecord) and rec.text == ls.text
    back = _round_trip(tmp_path, provenance_now())
    assert isinstance(back, Provenance) and back.versions["h5py"] == h5py.__version__
