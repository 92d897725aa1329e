"""Provenance in the result files: the seed of each run, the profile and the shaping filter with
all their parameters, booleans stored as HDF5 booleans, the spec after defaults beside its text."""

from __future__ import annotations

import dataclasses
import json

import h5py
import numpy as np
import pytest
from conftest import synthetic_runs

from dea_ic_cli.identity import content_sha256, resolved_spec
from dea_ic_cli.io import mapper
from dea_ic_cli.io.hdf5 import LAYOUT_KEYS, DesignFile, TracesFile, read_design, write_design, write_traces
from dea_ic_cli.spec import parse_spec


@pytest.fixture(scope="module")
def files(designed, tmp_path_factory):
    root = tmp_path_factory.mktemp("prov")
    ls, d, ident = designed
    dpath = write_design(root / "design.h5", ls, ident, d)
    traces, metrics = synthetic_runs()
    traces = {m: dataclasses.replace(t, seed=123456789012) for m, t in traces.items()}
    tpath = write_traces(root / "traces.h5", ls, ident, d, content_sha256(d), traces, metrics)
    return dpath, tpath


def test_each_run_carries_its_seed(files):
    _, tpath = files
    with h5py.File(tpath) as h5:
        for mode in h5["runs"]:
            assert h5[f"runs/{mode}"].attrs["seed"] == 123456789012
            assert h5[f"runs/{mode}"].attrs["seed.description"].startswith("simulation.seed")


def test_the_simulator_records_the_seed_of_the_spec():
    from dea_ic_cli.sim.runner import run_in_memory
    from dea_ic_cli.sim.setup import build_setup

    spec = parse_spec("simulation: {duration_s: 0.05, warmup_s: 0.0, seed: 77, modes: [rig]}\n"
                      "design: {y_min_mm: 2.2, y_max_mm: 3.2}\nprofile: {k_star_N_per_mm: 0.2}\n").spec
    from dea_ic_cli.model.build import plant_from_spec, profile_from_spec, shaping_from_spec

    setup = build_setup(plant_from_spec(spec.plant), profile_from_spec(spec.profile), shaping_from_spec(spec.shaping),
                        np.array([30.0, 2.0, 0.01]), spec.v_max_kV, spec.force, spec.simulation, spec.sensing,
                        spec.rig, "rig", (2.2, 3.2))
    trace, _ = run_in_memory(setup)
    assert trace.seed == 77


def test_profile_and_shaping_filter_are_stored_with_every_parameter(files):
    dpath, _ = files
    with h5py.File(dpath) as h5:
        prof, shp = h5["design/profile"].attrs, h5["design/shaping"].attrs
        assert prof["kind"] == "linear" and prof["k_star_N_per_mm"] == 0.013 and prof["y0_star_mm"] == 2.9
        for key in ("alpha_per_mm", "m_star_N_s2_per_mm", "b_star_N_s_per_mm"):
            assert key in prof and f"{key}.units" in prof
        assert prof["m_star_N_s2_per_mm.units"] == "N s^2/mm"
        assert shp["omega_k_rad_per_s"] == 15.0 and shp["M_s"] == 2.0
        assert shp["omega_k_rad_per_s.units"] == "rad/s"


def test_msd_parameters_are_stored_resolved_from_tau_and_delta(tmp_path):
    from dea_ic_cli.model.build import profile_from_spec

    ls = parse_spec("profile: {kind: msd, k_star_N_per_mm: 0.1, tau_s: 2.0, delta: 0.7}\n")
    p = profile_from_spec(ls.spec.profile)
    with h5py.File(tmp_path / "p.h5", "w") as h5:
        mapper.write(h5.create_group("profile"), p)
    with h5py.File(tmp_path / "p.h5") as h5:
        a = h5["profile"].attrs
        # m* = k* tau^2, b* = 2 delta sqrt(k* m*) (Sec. IV-E)
        assert a["m_star_N_s2_per_mm"] == pytest.approx(0.4) and a["b_star_N_s_per_mm"] == pytest.approx(0.28)


def test_booleans_are_stored_as_booleans(files):
    """Every field declared bool (attribute, table column, array) is an HDF5 boolean, read back as
    numpy.bool_ by plain h5py: never 0/1 integers or 'True' strings."""
    dpath, tpath = files
    for path, cls in ((dpath, DesignFile), (tpath, TracesFile)):
        rows = mapper.layout(cls, "", LAYOUT_KEYS)
        bools = [r for r in rows if r.kind == "attribute (bool)"]
        assert bools, cls
        with h5py.File(path) as h5:
            for r in bools:
                concrete = r.path.replace("<mode>", "rig")
                group, _, name = concrete.rpartition("/")
                g = h5[group] if group else h5
                if name not in g.attrs:
                    assert r.optional or group not in h5, r.path
                    continue
                assert isinstance(g.attrs[name], np.bool_), (r.path, type(g.attrs[name]))
            assert h5["design/statics/equilibria_f0_stable"].dtype == np.bool_


def test_the_resolved_spec_is_stored_beside_the_text(files, designed):
    dpath, _ = files
    ls = designed[0]
    df = read_design(dpath)
    assert df.spec.text == ls.text
    stored = json.loads(df.spec.resolved)
    assert stored == json.loads(json.dumps(resolved_spec(ls.spec)))
    assert stored["design"]["grid_points"] == 20 and stored["shaping"]["M_s"] == 2.0  # a default, resolved
    assert stored["simulation"]["seed"] == 0


def test_the_code_version_covers_the_core_and_not_the_edges(tmp_path):
    """A result's code version hashes the core (model, design, sim, sensing), spec.py and the result
    file writers: an edit of the command line, the batch or the page leaves every stored result
    current, an edit of the core does not; the figures' version also follows the figure code."""
    import shutil

    from dea_ic_cli import provenance

    copy = tmp_path / "dea_ic_cli"
    shutil.copytree(provenance.PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))

    def versions() -> tuple[str, str]:
        core = provenance.source_sha256(provenance.core_sources(copy), copy)
        figs = provenance.source_sha256([copy / m for m in provenance.FIGURE_MODULES], copy)
        return core, figs

    before = versions()
    assert provenance.code_version().endswith("+" + before[0][:12])
    for edge in ("cli.py", "io/page.py", "batch.py", "studies/run.py"):
        (copy / edge).write_text((copy / edge).read_text() + "\n# a comment\n")
    assert versions() == before
    (copy / "io" / "figures.py").write_text((copy / "io" / "figures.py").read_text() + "\n# a comment\n")
    assert versions()[0] == before[0] and versions()[1] != before[1]
    for core in ("design/verify.py", "spec.py", "io/hdf5.py"):
        text = (copy / core).read_text()
        (copy / core).write_text(text + "\n# a comment\n")
        assert versions()[0] != before[0], core
        (copy / core).write_text(text)
    assert versions()[0] == before[0]
