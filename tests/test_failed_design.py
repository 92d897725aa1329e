"""A design that fails keeps the earlier good one: the attempt goes to design.failed.h5,
design.h5 stays byte for byte, simulate and report go on with the good design and say so."""

from __future__ import annotations

from conftest import FAST_DESIGN, QUICK_RUN, run_cli, write_spec

GOOD = FAST_DESIGN + QUICK_RUN + "profile: {k_star_N_per_mm: 0.2}\n"
INFEASIBLE = GOOD + "shaping: {M_s: 0.8}\n"
"""M_s = 0.8 asks for more high-frequency attenuation than lambda = 1 allows: infeasible."""


def test_a_failed_design_keeps_the_previous_good_one(tmp_path):
    spec = write_spec(tmp_path, "fd", GOOD)
    out = tmp_path / "results" / "fd"
    assert run_cli(["design", str(spec)], tmp_path).code == 0
    assert run_cli(["simulate"], tmp_path).code == 0
    good = (out / "design.h5").read_bytes()

    spec.write_text(INFEASIBLE)
    res = run_cli(["design", str(spec)], tmp_path)
    assert res.code == 3
    assert (out / "design.h5").read_bytes() == good
    assert (out / "design.failed.h5").exists()
    assert ("the failed attempt is kept in results/fd/design.failed.h5; results/fd/design.h5 (the previous good "
            "design) is unchanged and stays in use") in res.out

    res = run_cli(["verify", "results/fd/design.failed.h5"], tmp_path)
    assert res.code == 3 and "holds no verified design, its status is infeasible" in res.err
    assert "certificate verified" not in res.out

    # the spec as it is now has no good design: simulate and report refuse, naming the failed attempt
    for cmd in (["simulate"], ["report"]):
        res = run_cli(cmd, tmp_path)
        assert res.code == 2, (cmd, res.err)
        assert "changed after its design" in res.err
        assert "the last design attempt for the spec as it is now failed (infeasible, kept in design.failed.h5)" in res.err
    res = run_cli(["simulate", "--force"], tmp_path)
    assert res.code == 0, res.err
    assert "continuing because of --force" in res.err
    assert "results/fd/design.h5 holds the previous good design" not in res.err  # names the file, not the path
    assert "design.h5 holds the previous good design" in res.err

    # back to a good spec: design.h5 is the new good design, the failure is gone
    spec.write_text(GOOD)
    assert run_cli(["design", str(spec)], tmp_path).code == 0
    assert not (out / "design.failed.h5").exists()
    assert run_cli(["simulate"], tmp_path).code == 0


def test_a_first_design_that_fails_writes_only_the_attempt(tmp_path):
    spec = write_spec(tmp_path, "bad", INFEASIBLE)
    res = run_cli(["design", str(spec), "--json"], tmp_path)
    assert res.code == 3
    out = tmp_path / "results" / "bad"
    assert not (out / "design.h5").exists() and (out / "design.failed.h5").exists()
    assert '"design_file": "results/bad/design.failed.h5"' in res.out
    res = run_cli(["report"], tmp_path)
    assert res.code == 2 and "no design.h5 (the last design attempt failed: see design.failed.h5)" in res.err
    res = run_cli(["simulate"], tmp_path)  # designs first (there is no design.h5): fails again, says why
    assert res.code == 3 and "design infeasible" in res.err
