"""Spec parsing: defaults, every shipped spec, and the bad-input table."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from dea_ic_cli.errors import SpecError
from dea_ic_cli.model.build import plant_from_spec, profile_from_spec, weight_matrix
from dea_ic_cli.spec import MAX_SPEC_BYTES, load_spec, parse_spec

SPECS = sorted((Path(__file__).resolve().parents[1] / "specs").glob("*.yaml"))


def test_empty_mapping_takes_the_reference_defaults():
    s = parse_spec("{}").spec
    assert s.v_max_kV == 2.5 and s.plant.kind == "reference"
    assert s.plant.reference.k_s_N_per_m == 45.0 and s.plant.reference.m_g == 2.05
    assert s.profile.kind == "linear" and s.design.lambda_ == 1.0 and s.design.W == "identity"
    assert s.sensing.probe_amplitude_V == 50.0 and s.sensing.forgetting == 0.995


def test_spec_hash_and_name():
    a, b = parse_spec("profile: {k_star_N_per_mm: 0.2}"), parse_spec("profile: {k_star_N_per_mm: 0.2}\n")
    assert a.sha256 != b.sha256 and len(a.sha256) == 64
    assert parse_spec("name: x1").name == "x1"


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_shipped_specs_parse(path):
    loaded = load_spec(path)
    assert loaded.name == path.stem
    assert profile_from_spec(loaded.spec.profile).kind == loaded.spec.profile.kind


def test_msd_from_tau_delta_and_from_m_b_agree():
    a = profile_from_spec(parse_spec("profile: {kind: msd, k_star_N_per_mm: 0.1, tau_s: 2, delta: 0.7}").spec.profile)
    b = profile_from_spec(parse_spec("profile: {kind: msd, k_star_N_per_mm: 0.1, m_star_N_s2_per_mm: 0.4, "
                                     f"b_star_N_s_per_mm: {2 * 0.7 * 0.2}}}").spec.profile)
    assert a.m_star_N_s2_per_mm == pytest.approx(b.m_star_N_s2_per_mm)
    assert a.b_star_N_s_per_mm == pytest.approx(b.b_star_N_s_per_mm)


def test_identified_plant_from_spec():
    text = """
plant:
  kind: identified
  identified: {m_g: 2.0, a21: [-5000, 0, 0], a22: [-50], a23: [1.0e5], a31: [0.04], a33: [-2], b21: [0, 2400],
               Ce_nF: [0.11, 0, 0.005], Re_kohm: [20]}
"""
    p = plant_from_spec(parse_spec(text).spec.plant)
    assert p.kind == "identified" and p.b21(2.0) == pytest.approx(4800) and p.m_kg == pytest.approx(2e-3)


def _nested_list(depth: int) -> str:
    return "design: {W: " + "[" * depth + "]" * depth + "}\n"


def _alias_bomb(where: str) -> str:
    """A 'billion laughs' document: 9 levels of 9 aliases each, 9^9 values once expanded (~400 bytes)."""
    levels = "[&l0 [0, 0.01]"
    for i in range(1, 9):
        levels += f", &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]"
    if where == "W":
        return "design:\n  W: " + levels + "]\n"
    return "force:\n  kind: steps\n  points: " + levels + "]\n"


def _merge_bomb() -> str:
    text = "x-l0: &l0 {grid_points: 12, lambda: 1}\n"
    for i in range(1, 9):
        text += f"x-l{i}: &l{i} {{<<: [" + ", ".join([f"*l{i - 1}"] * 9) + "]}\n"
    return text + "design: {<<: *l8}\n"


W5 = "[[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]]"
MSD = "profile: {kind: msd, tau_s: 2, delta: 0.7}\n"

# (id, spec text, expected message): every malformed spec fails with one line that starts with the
# YAML path (or <yaml>/<top> for the document itself), says what was given and what is allowed.
MALFORMED = [
    # -- the YAML document itself -------------------------------------------------------------
    ("unclosed flow", "profile: {kind: linear", r"^<yaml>: not valid YAML \(line"),
    ("tab indent", "design:\n\tgrid_points: 3\n", r"^<yaml>: not valid YAML \(line 2"),
    ("two documents", "name: a\n---\nname: b\n", r"^<yaml>: not valid YAML .*expected a single document"),
    ("undefined alias", "design: {W: *nope}\n", r"^<yaml>: not valid YAML .*undefined alias"),
    ("control character", "name: a\x07\n", r"^<yaml>: not valid YAML"),
    ("empty file", "", r"^<top>: empty spec .*allowed: a mapping of keys, or \{\} for a spec of all defaults$"),
    ("only comments", "# nothing yet\n\n# still nothing\n", r"^<top>: empty spec"),
    ("null document", "~\n", r"^<top>: empty spec"),
    ("list document", "[1, 2]\n", r"^<top>: expected a mapping of keys, got"),
    ("text document", "just text\n", r"^<top>: expected a mapping of keys, got 'just text'"),
    ("list key", "? [a, b]\n: 1\n", r"^<top>: a list used as a key \(line 1, column 3\); allowed: plain keys"),
    ("mapping key", "? [a, b]: 1\n", r"^<top>: a mapping used as a key"),
    ("nested list key", "design: {? [1, 2]: 3}\n", r"^design: a list used as a key"),
    ("3000-deep lists", _nested_list(3000), r"^design\.W(\[0\])+: nested deeper than 16 levels \(line 1, column \d+\); "
                                            r"allowed: at most 16"),
    ("3000-deep mappings", "a: " + "{a: " * 3000 + "1" + "}" * 3000 + "\n", r"^a(\.a)+: nested deeper than 16 levels"),
    ("alias chain too deep", "".join(f"x-{i}: &a{i} [{'*a' + str(i - 1) if i else 0}]\n" for i in range(40)),
     r"^x-\d+: nested deeper than 16 levels through YAML aliases"),
    ("alias bomb in W", _alias_bomb("W"), r"^design\.W\[\d\]: expands to more than 200000 values, YAML aliases counted in full"),
    ("alias bomb in points", _alias_bomb("points"), r"^force\.points\[\d\]: expands to more than 200000 values"),
    ("merge bomb", _merge_bomb(), r"^x-l\d\.<<: expands to more than 200000 values, YAML aliases counted in full"),
    ("self-referencing alias", "x-a: &a [1, *a]\n", r"^x-a: a YAML alias refers to the value that contains it"),
    ("merge of a number", "design: {<<: 3}\n", r"^<yaml>: not valid YAML .*expected a mapping or list of mappings for merging"),
    ("duplicate section", "design: {grid_points: 12}\ndesign: {y_min_mm: 1}",
     r"^design: duplicate key \(lines 1 and 2\)"),
    ("duplicate nested key", "design:\n  grid_points: 12\n  grid_points: 13\n",
     r"^design\.grid_points: duplicate key \(lines 2 and 3\)"),
    ("400-digit integer, float field", "design: {lambda: " + "9" * 400 + "}\n",
     r"^design\.lambda: an integer of 400 digits is too large for a number; allowed: >= 0\.001 and <= 1000"),
    ("400-digit integer, int field", "design: {grid_points: " + "9" * 400 + "}\n",
     r"^design\.grid_points: an integer of 400 digits is out of range; allowed: >= 2 and <= 5000$"),
    ("5000-digit integer", "design: {lambda: " + "9" * 5000 + "}\n",
     r"^design\.lambda: an integer of 5000 characters \(line 1\); allowed: at most 4000 digits$"),
    # -- keys -----------------------------------------------------------------------------------
    ("unknown section", "profle: {}", r"^profle: unknown key; allowed keys: name, .*profile"),
    ("unknown nested key", "profile: {k_star: 1}", r"^profile\.k_star: unknown key"),
    ("x_ is not x-", "x_base: 1\n", r"^x_base: unknown key; allowed keys: .*x-<anything>"),
    ("integer key", "1: 2\n", r"^1: unknown key"),
    ("x- key inside a section", "design: {x-a: 1}\n", r"^design\.x-a: unknown key"),
    # -- types ----------------------------------------------------------------------------------
    ("bool for a number", "v_max_kV: true", r"^v_max_kV: True is not a number$"),
    ("text for a number", "profile: {k_star_N_per_mm: fast}", r"^profile\.k_star_N_per_mm: 'fast' is not a number$"),
    ("quoted number", "v_max_kV: '2.5'", r"^v_max_kV: '2\.5' is not a number"),
    ("nan", "v_max_kV: .nan", r"^v_max_kV: nan is not a finite number; allowed: > 0 and <= 10"),
    ("inf", "v_max_kV: .inf", r"^v_max_kV: inf is not a finite number"),
    ("1e999", "v_max_kV: 1e999", r"^v_max_kV: inf is not a finite number"),
    ("fractional integer", "design: {grid_points: 2.5}", r"^design\.grid_points: 2\.5 is not an integer$"),
    ("infinite integer", "design: {grid_points: .inf}", r"^design\.grid_points: inf is not an integer$"),
    ("number for text", "name: 12\n", r"^name: 12 is not text$"),
    ("list for text", "profile: {kind: [linear]}", r"^profile\.kind: \['linear'\] is not text$"),
    ("null for a number", "v_max_kV: ~", r"^v_max_kV: a value is required"),
    ("section is a list", "profile: [1, 2]", r"^profile: expected a mapping of keys"),
    ("mapping inside W", "design: {W: [[1, 0, 0], [0, {a: 1}, 0], [0, 0, 1]]}",
     r"^design\.W\[1\]\[1\]: a mapping is not allowed here; allowed: numbers"),
    ("points not a list", "force: {kind: steps, points: 5}", r"^force\.points: 5 is not a list$"),
    ("point not a pair", "force: {kind: steps, points: [[0, 0.01], [1]]}", r"^force\.points\[1\]: \[1\] is not a pair"),
    ("point not a number", "force: {kind: steps, points: [[0, abc]]}", r"^force\.points\[0\]\[1\]: 'abc' is not a number"),
    ("modes not a list", "simulation: {modes: ideal}", r"^simulation\.modes: 'ideal' is not a list$"),
    ("modes empty", "simulation: {modes: []}", r"^simulation\.modes: \[\] must be a non-empty list"),
    ("modes unknown", "simulation: {modes: [ideal, lab]}", r"^simulation\.modes: \['ideal', 'lab'\] must be"),
    # -- choices and ranges ----------------------------------------------------------------------
    ("profile kind", "profile: {kind: linaer}", r"^profile\.kind: .linaer' is not one of linear, softening, stiffening, msd$"),
    ("plant kind", "plant: {kind: ideal}", r"^plant\.kind: 'ideal' is not one of reference, identified"),
    ("storage compression", "simulation: {storage_compression: lzf}",
     r"^simulation\.storage_compression: 'lzf' is not one of gzip, none$"),
    ("negative stiffness", "profile: {k_star_N_per_mm: -0.1}",
     r"^profile\.k_star_N_per_mm: -0\.1 is out of range; allowed: >= 0\.0001 and <= 100$"),
    ("tiny stiffness", "profile: {k_star_N_per_mm: 1e-300}", r"^profile\.k_star_N_per_mm: 1e-300 is out of range"),
    ("v_max above 10 kV", "v_max_kV: 12", r"^v_max_kV: 12\.0 is out of range; allowed: > 0 and <= 10"),
    ("lambda 1e300", "design: {lambda: 1e300}", r"^design\.lambda: 1e\+300 is out of range; allowed: >= 0\.001 and <= 1000"),
    ("lambda_p 1e300", "plant: {reference: {lambda_p: 1e300}}", r"^plant\.reference\.lambda_p: 1e\+300 is out of range; "
                                                               r"allowed: >= 1\.0 and <= 10$"),
    ("y_max 1e300", "design: {y_max_mm: 1e300}", r"^design\.y_max_mm: 1e\+300 is out of range; allowed: > 0 and <= 100"),
    ("y_min 1e-300", "design: {y_min_mm: 1e-300}", r"^design\.y_min_mm: 1e-300 is out of range; allowed: >= 0\.01"),
    ("acquisition 1e12", "simulation: {acquisition_rate_hz: 1e12}",
     r"^simulation\.acquisition_rate_hz: 1000000000000\.0 is out of range; allowed: >= 1000 and <= 200000"),
    ("control rate 1e300", "simulation: {control_rate_hz: 1e300}", r"^simulation\.control_rate_hz: 1e\+300 is out of range"),
    ("decimate 1e300", "simulation: {decimate: 1e300}",
     r"^simulation\.decimate: an integer of 301 digits is out of range; allowed: >= 1 and <= 100000$"),
    ("negative seed", "simulation: {seed: -1}",
     r"^simulation\.seed: -1 is out of range; allowed: >= 0 and <= 9223372036854775807"),
    ("seed beyond 64 bits", "simulation: {seed: 1180591620717411303424}", r"^simulation\.seed: 1180591620717411303424 is out"),
    ("duration beyond an hour", "simulation: {duration_s: 3601}", r"^simulation\.duration_s: 3601\.0 is out of range"),
    ("grid too fine", "design: {dense_factor: 5}", r"^design\.dense_factor: 5 is out of range; allowed: >= 10"),
    ("forgetting above 1", "sensing: {forgetting: 1.5}",
     r"^sensing\.forgetting: 1\.5 is out of range; allowed: >= 0\.5 and <= 1"),
    ("omega_k 1e-300", "shaping: {omega_k_rad_per_s: 1e-300}", r"^shaping\.omega_k_rad_per_s: 1e-300 is out of range"),
    ("M_s 1e-300", "shaping: {M_s: 1e-300}", r"^shaping\.M_s: 1e-300 is out of range"),
    ("thickness 1e-300", "plant: {reference: {z0_um: 1e-300}}", r"^plant\.reference\.z0_um: 1e-300 is out of range"),
    ("radius 1e12", "plant: {reference: {r_out_mm: 1e12}}", r"^plant\.reference\.r_out_mm: 1000000000000\.0 is out of range"),
    ("permittivity 1e300", "plant: {reference: {eps_r: 1e300}}", r"^plant\.reference\.eps_r: 1e\+300 is out of range"),
    ("bistable scale 1e-300", "plant: {reference: {delta_n_mm: 1e-300}}", r"^plant\.reference\.delta_n_mm: 1e-300 is out"),
    ("bistable centre 1e300", "plant: {reference: {y_n_mm: 1e300}}", r"^plant\.reference\.y_n_mm: 1e\+300 is out of range"),
    ("band-pass edge 1e-300", "sensing: {bandpass_low_hz: 1e-300}", r"^sensing\.bandpass_low_hz: 1e-300 is out of range"),
    ("observer 1e300", "sensing: {observer_hz: 1e300}", r"^sensing\.observer_hz: 1e\+300 is out of range"),
    ("mean force 1e300", "force: {mean_N: 1e300}", r"^force\.mean_N: 1e\+300 is out of range; allowed: >= -100\.0 and <= 100\.0"),
    ("step force 1e300", "force: {kind: steps, points: [[0, 1e300]]}", r"^force\.points\[0\]\[1\]: 1e\+300 is out of range"),
    # -- rules across fields ----------------------------------------------------------------------
    ("ragged W", "design: {W: [[1, 0], [0]]}", r"^design\.W\[0\]: a list of 2 given; allowed: a row of 3 numbers "
                                               r"\(this profile has n_m = 3"),
    ("short W diagonal", "design: {W: [1, 2]}", r"^design\.W: a diagonal of 2 entries given; this profile has n_m = 3"),
    ("3x3 W for msd", MSD + "design: {W: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}",
     r"^design\.W\[0\]: a list of 3 given; allowed: a row of 5 numbers"),
    ("asymmetric W", "design: {W: [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}", r"^design\.W\[0\]\[1\]: 2 differs from W\[1\]\[0\] = 0"),
    ("indefinite W", "design: {W: [1, -2, 3]}", r"^design\.W: eigenvalues -2 \.\. 3; allowed: symmetric positive definite"),
    ("W entry 1e300", "design: {W: [1e300, 1, 1]}", r"^design\.W\[0\]: 1e\+300 is out of range"),
    ("W text", "design: {W: diagonal}", r"^design\.W: 'diagonal' is not 'identity'"),
    ("W row of text", "design: {W: [[a, b, c], [0, 1, 0], [0, 0, 1]]}", r"^design\.W\[0\]\[0\]: 'a' is not a number"),
    ("f_min_N alone", "design: {f_min_N: 0.005}", r"^design\.f_max_N: missing while design\.f_min_N is given; "
                                                  r"allowed: both"),
    ("f_max_N alone", "design: {f_max_N: 0.02}", r"^design\.f_min_N: missing while design\.f_max_N is given"),
    ("f_max below f_min", "design: {f_min_N: 0.02, f_max_N: 0.01}", r"^design\.f_max_N: 0\.01 is below design\.f_min_N"),
    ("empty domain", "design: {y_min_mm: 3, y_max_mm: 2}", r"^design\.y_max_mm: 2\.0 must be greater than design\.y_min_mm"),
    ("y0* outside", "design: {y_min_mm: 0.5, y_max_mm: 5}\nprofile: {y0_star_mm: 9}",
     r"^profile\.y0_star_mm: 9\.0 lies outside the design domain"),
    ("half a domain", "design: {y_min_mm: 0.5}", r"^design\.y_max_mm: missing; an explicit design domain needs both"),
    ("auto with an end", "design: {domain: auto, y_max_mm: 4}", r"^design\.y_max_mm: 4\.0 given with design\.domain: auto"),
    ("msd half given", "profile: {kind: msd, tau_s: 2}", r"^profile\.delta: missing"),
    ("msd nothing given", "profile: {kind: msd}", r"^profile: a msd profile needs either"),
    ("msd key on linear", "profile: {tau_s: 2}", r"^profile\.tau_s: only allowed for kind msd"),
    ("identified without coefficients", "plant: {kind: identified}", r"^plant\.identified\.a21: missing"),
    ("identified coefficient 1e300", "plant: {kind: identified, identified: {a21: [1e300], a22: [1], a23: [1], a31: [1], "
                                     "a33: [-1], b21: [1], Ce_nF: [1], Re_kohm: [1]}}",
     r"^plant\.identified\.a21\[0\]: 1e\+300 is out of range; allowed: >= -1000000000000\.0"),
    ("identified polynomial of degree 20", "plant: {kind: identified, identified: {a21: [" + ", ".join(["1"] * 21)
     + "], a22: [1], a23: [1], a31: [1], a33: [-1], b21: [1], Ce_nF: [1], Re_kohm: [1]}}",
     r"^plant\.identified\.a21: 21 coefficients; allowed: at most 16$"),
    ("radii swapped", "plant: {reference: {r_in_mm: 12}}", r"^plant\.reference\.r_out_mm: 11\.0 must exceed r_in_mm"),
    ("steps without points", "force: {kind: steps}", r"^force\.points: missing"),
    ("steps not increasing", "force: {kind: steps, points: [[0, 0.01], [0, 0.02]]}",
     r"^force\.points\[1\]\[0\]: 0\.0 must be later"),
    ("csv without path", "force: {kind: csv}", r"^force\.path: missing"),
    ("am_square high below low", "force: {kind: am_square, low_N: 0.02, high_N: 0.01}",
     r"^force\.high_N: 0\.01 must be at least"),
    ("control rate not a divisor", "simulation: {control_rate_hz: 3000}", r"^simulation\.control_rate_hz: 3000\.0 must divide"),
    ("control faster than acquisition", "simulation: {control_rate_hz: 40000}",
     r"^simulation\.control_rate_hz: 40000\.0 exceeds acquisition_rate_hz \(20000\.0\)"),
    ("warm-up longer than the run", "simulation: {duration_s: 1, warmup_s: 1}",
     r"^simulation\.warmup_s: 1\.0 leaves no samples for the metrics"),
    ("probe above half of v_max", "v_max_kV: 0.05\nsensing: {probe_amplitude_V: 30}",
     r"^sensing\.probe_amplitude_V: 30\.0 V leaves the actuation less than half of v_max_kV \(0\.05 kV\); allowed: at most 25 V"),
    ("filter above Nyquist", "simulation: {acquisition_rate_hz: 4000, control_rate_hz: 1000, force_loop_rate_hz: 1000}\n"
                               "sensing: {bandpass_low_hz: 100, bandpass_high_hz: 1000, probe_frequency_hz: 500, "
                               "y_filter_hz: 2500}",
     r"^sensing\.y_filter_hz: 2500\.0 is not below the Nyquist rate 2000\.0"),
    ("probe outside the band", "sensing: {probe_frequency_hz: 3000}", r"^sensing\.probe_frequency_hz: 3000\.0 must lie inside"),
    # -- names: the results folder ------------------------------------------------------------------
    ("name ..", "name: '..'", r"^name: '\.\.' is not a usable results folder name; allowed: ASCII letters"),
    ("name .", "name: '.'", r"^name: '\.' is not a usable results folder name"),
    ("name ...", "name: '...'", r"^name: '\.\.\.' is not a usable"),
    ("hidden name", "name: .current", r"^name: '\.current' is not a usable"),
    ("name like an option", "name: -x", r"^name: '-x' is not a usable"),
    ("name with a slash", "name: a/../../b", r"^name: 'a/\.\./\.\./b' is not a usable"),
    ("name with a space", "name: 'a b'", r"^name: 'a b' is not a usable"),
    ("non-ASCII name", "name: 'caf\u00e9'", r"^name: 'caf\u00e9' is not a usable"),
    ("300-letter name", "name: " + "a" * 300, r"^name: 'a+\.\.\. is 300 characters long; allowed: at most 100$"),
]


@pytest.mark.parametrize("text,match", [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED])
def test_malformed_spec_fails_with_one_line_naming_path_value_and_allowed(text, match):
    with pytest.raises(SpecError, match=match) as exc:
        parse_spec(text)
    assert "\n" not in str(exc.value)


def test_every_malformed_spec_exits_2_with_one_line_through_the_cli(tmp_path):
    """The whole table through ``dea-ic validate``: exit 2 and one 'error: <file>: <path>: ...' line each.

    On the code before these checks, 63 of these 117 specs were handled this way; the others were
    accepted (exit 0), crashed (exit 1), ran for more than 15 s or printed more than one line.
    """
    from typer.testing import CliRunner

    from dea_ic_cli.cli import app

    clean = []
    for i, (case, text, _) in enumerate(MALFORMED):
        f = tmp_path / f"case{i}.yaml"
        f.write_text(text, encoding="utf-8")
        res = CliRunner().invoke(app, ["validate", str(f)])
        lines = res.stderr.strip().splitlines()
        if res.exit_code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {f}: "):
            clean.append(case)
    assert len(clean) == len(MALFORMED), sorted(set(m[0] for m in MALFORMED) - set(clean))


def test_alias_bombs_fail_fast_as_a_user_runs_them(tmp_path):
    """A ~400-byte alias bomb through the console entry point: exit 2 in well under the 20 s a
    pre-bound parser needs just to start expanding it (memory capped at 1 GiB in case it does)."""
    import resource
    import subprocess
    import sys
    import time

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (2**30, 2**30))

    for where in ("W", "points"):
        f = tmp_path / f"bomb_{where}.yaml"
        f.write_text(_alias_bomb(where))
        assert f.stat().st_size < 600
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "dea_ic_cli.cli", "validate", str(f)], capture_output=True,
                             text=True, timeout=20, preexec_fn=cap)
        wall = time.perf_counter() - t0
        assert res.returncode == 2, res.stderr
        assert res.stderr.strip().splitlines() == [res.stderr.strip()]
        assert "expands to more than 200000 values, YAML aliases counted in full" in res.stderr
        assert wall < 20


VALID = [
    ("all defaults", "{}\n"),
    ("anchors under x- keys", "x-note: free text\nx-rig: &rig {force_kp: 10}\nrig: *rig\n"),
    ("full W for msd", MSD + f"design: {{W: {W5}}}\n"),
    ("both force bounds", "design: {f_min_N: 0.005, f_max_N: 0.02}\n"),
    ("100-character name", "name: " + "a" * 100 + "\n"),
    ("dots inside a name", "name: fig8a.v2\n"),
]


@pytest.mark.parametrize("text", [v[1] for v in VALID], ids=[v[0] for v in VALID])
def test_valid_edge_cases_parse(text):
    parse_spec(text)


def test_merge_keys_share_settings_and_own_keys_override():
    text = """
x-plant: &plant {m_g: 2.5, k_s_N_per_m: 40, y_n_mm: 3.0}
x-design: &design {grid_points: 12, y_min_mm: 0.8}
plant:
  reference:
    <<: *plant
    k_s_N_per_m: 42          # overrides the merged value
design:
  <<: [*design, {lambda: 2}]
  y_max_mm: 3.5
"""
    s = parse_spec(text).spec
    assert (s.plant.reference.m_g, s.plant.reference.k_s_N_per_m, s.plant.reference.y_n_mm) == (2.5, 42.0, 3.0)
    assert (s.design.grid_points, s.design.y_min_mm, s.design.y_max_mm, s.design.lambda_) == (12, 0.8, 3.5, 2.0)
    # a real duplicate beside a merge is still refused
    with pytest.raises(SpecError, match=r"^design\.y_max_mm: duplicate key \(lines 3 and 4\)"):
        parse_spec("x-d: &d {grid_points: 12}\ndesign:\n  y_max_mm: 3\n  y_max_mm: 4\n  <<: *d\n")
    # merged values are range-checked like written ones
    with pytest.raises(SpecError, match=r"^design\.grid_points: 1 is out of range"):
        parse_spec("x-d: &d {grid_points: 1}\ndesign: {<<: *d}\n")


def test_empty_spec_file_is_refused(tmp_path):
    f = tmp_path / "blank.yaml"
    f.write_text("# to be written\n")
    with pytest.raises(SpecError, match=rf"^{f}: <top>: empty spec"):
        load_spec(f)


@pytest.mark.parametrize("file_name, shown", [("..yaml", "."), ("...yaml", ".."), ("....yaml", "...")])
def test_names_of_dots_from_the_file_name_are_refused(tmp_path, file_name, shown):
    f = tmp_path / file_name
    f.write_text("{}\n")
    with pytest.raises(SpecError, match=rf"^{tmp_path}/\.+yaml: name: '{re.escape(shown)}' \(from the file name\) is not "
                                        r"a usable results folder name"):
        load_spec(f)


CSV_CASES = [
    (None, r"force\.path: 'f\.csv': no such file"),
    ("", r"force\.path: 'f\.csv' is empty; allowed: a header"),
    ("t,f\n0,1\n", r"force\.path: 'f\.csv': header 't,f' does not name the columns"),
    ("time_s,force_N\n", r"force\.path: 'f\.csv' has a header but no data rows"),
    ("time_s,force_N\n0,abc\n", r"force\.path: 'f\.csv' line 2: '0,abc' is not two numbers"),
    ("time_s,force_N\n0\n", r"force\.path: 'f\.csv' line 2: '0' is not two numbers"),
    ("time_s,force_N\n0,nan\n", r"force\.path: 'f\.csv' line 2: '0,nan' is not finite"),
    ("time_s,force_N\n0,0.01\n1,1e300\n", r"force\.path: 'f\.csv' line 3: force 1e\+300 N; allowed: within \+-100 N"),
    ("time_s,force_N\n0,0.01\n0,0.02\n", r"force\.path: 'f\.csv' line 3: time 0 s is not later than the previous 0 s"),
    (b"time_s,force_N\n0,\xff\n", r"force\.path: 'f\.csv': cannot read the file"),
]


@pytest.mark.parametrize("content, match", CSV_CASES, ids=[c[1][14:50] for c in CSV_CASES])
def test_csv_force_is_checked_when_the_spec_is_loaded_and_errors_name_the_spec(tmp_path, content, match):
    spec = tmp_path / "rec.yaml"
    spec.write_text("force: {kind: csv, path: f.csv}\n")
    if isinstance(content, bytes):
        (tmp_path / "f.csv").write_bytes(content)
    elif content is not None:
        (tmp_path / "f.csv").write_text(content)
    with pytest.raises(SpecError, match=rf"^{spec}: {match}") as exc:
        load_spec(spec)
    assert "\n" not in str(exc.value)


def test_spec_files_that_cannot_be_read(tmp_path):
    with pytest.raises(SpecError, match=r"no such spec file"):
        load_spec(tmp_path / "nope.yaml")
    (tmp_path / "dir.yaml").mkdir()
    with pytest.raises(SpecError, match=rf"^{tmp_path}/dir\.yaml: cannot read the spec file"):
        load_spec(tmp_path / "dir.yaml")
    (tmp_path / "latin1.yaml").write_bytes(b"description: caf\xe9\n")
    with pytest.raises(SpecError, match=r"cannot read the spec file"):
        load_spec(tmp_path / "latin1.yaml")
    if Path("/dev/zero").exists():  # a device reports size 0 and never ends: refused before any read
        with pytest.raises(SpecError, match=r"^/dev/zero: cannot read the spec file \(not a regular file\)"):
            load_spec("/dev/zero")
    (tmp_path / "big.yaml").write_bytes(b"#" * (MAX_SPEC_BYTES + 1))
    with pytest.raises(SpecError, match=rf"^{tmp_path}/big\.yaml: the spec file has more than {MAX_SPEC_BYTES} bytes"):
        load_spec(tmp_path / "big.yaml")


def test_validate_of_a_device_exits_2_at_once(tmp_path):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero here")
    res = run_cli(["validate", "/dev/zero"], tmp_path)
    assert res.code == 2 and res.err.strip() == ("error: /dev/zero: cannot read the spec file (not a regular file); "
                                                 "allowed: a YAML file")


def test_weight_matrix_rules():
    spec = parse_spec("design: {W: [1, 2, 3]}").spec
    assert weight_matrix(spec, 3).tolist() == [[1, 0, 0], [0, 2, 0], [0, 0, 3]]
    with pytest.raises(SpecError, match=r"^design\.W: a diagonal of 3 entries given; this profile has n_m = 5"):
        weight_matrix(spec, 5)
    full = parse_spec(MSD + f"design: {{W: {W5}}}").spec
    assert weight_matrix(full, 5).tolist() == np.eye(5).tolist()


def test_docs_list_every_key_with_its_default():
    """docs/spec.md's tables are generated from the dataclasses; this fails when they drift."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("build_spec_doc", root / "docs" / "build_spec_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = (root / "docs" / "spec.md").read_text()
    assert mod.render(text) == text, "docs/spec.md is out of date: run `make docs`"


# ---------------------------------------------------------------------------------------------
# uncertainty section
# ---------------------------------------------------------------------------------------------
IDENT = ("plant: {kind: identified, identified: {m_g: 2.0, a21: [-5000], a22: [-50], a23: [1.0e5], a31: [0.04], "
         "a33: [-2], b21: [0, 2400], Ce_nF: [0.11, 0, 0.005], Re_kohm: [20]}}\n")


def test_uncertainty_ranges_relative_and_absolute():
    u = parse_spec("uncertainty: {parameters: {C10_MPa: 10%, xi: [0.65, 0.75], m_g: '5 %'}, samples: 3}").spec.uncertainty
    assert u.enabled and u.samples == 3
    (n1, lo1, hi1), (n2, lo2, hi2), (n3, lo3, hi3) = u.parameters
    assert (n1, n2, n3) == ("C10_MPa", "xi", "m_g")
    assert (lo1, hi1) == pytest.approx((0.153, 0.187)) and (lo2, hi2) == (0.65, 0.75)
    assert (lo3, hi3) == pytest.approx((2.05 * 0.95, 2.05 * 1.05))
    v = parse_spec(IDENT + "uncertainty: {parameters: {m_g: [1.8, 2.2]}, identified_scale: {b21: 5%}}").spec.uncertainty
    assert v.parameters == (("m_g", 1.8, 2.2),) and v.identified_scale == (("b21", 0.95, 1.05),)
    assert not parse_spec("{}").spec.uncertainty.enabled


BAD_UNCERTAINTY = [
    ("uncertainty: {parameters: {C11_MPa: 10%}}",
     r"^uncertainty\.parameters\.C11_MPa: unknown parameter of the reference plant; allowed: r_in_mm, .*C10_MPa"),
    ("uncertainty: {parameters: {C10_MPa: 0.1}}",
     r"^uncertainty\.parameters\.C10_MPa: 0\.1 is not a range; allowed: 'p%' .* or \[lo, hi\]$"),
    ("uncertainty: {parameters: {C10_MPa: 150%}}",
     r"^uncertainty\.parameters\.C10_MPa: '150%' is out of range; allowed: a percentage > 0 and < 100$"),
    ("uncertainty: {parameters: {C10_MPa: [0.2, 0.1]}}",
     r"^uncertainty\.parameters\.C10_MPa: \[0\.2, 0\.1\] is not a range; allowed: \[lo, hi\] with lo < hi$"),
    ("uncertainty: {parameters: {xi: [0.6, 1.2]}}",
     r"^uncertainty\.parameters\.xi: the upper end 1\.2 of \[0\.6, 1\.2\] is out of range; allowed: > 0 and <= 1$"),
    ("uncertainty: {parameters: {C10_MPa: [0.1, ten]}}", r"^uncertainty\.parameters\.C10_MPa\[1\]: 'ten' is not a number$"),
    ("uncertainty: {parameters: {C20_MPa: 10%}}",
     r"^uncertainty\.parameters\.C20_MPa: '10%' is relative to the nominal value 0 and spans nothing"),
    ("uncertainty: {parameters: [C10_MPa]}", r"^uncertainty\.parameters: \['C10_MPa'\] is not a mapping"),
    ("uncertainty: {identified_scale: {a21: 5%}}",
     r"^uncertainty\.identified_scale: only for plant\.kind identified \(this plant is reference\)"),
    (IDENT + "uncertainty: {parameters: {C10_MPa: 10%}}",
     r"^uncertainty\.parameters\.C10_MPa: unknown parameter of the identified plant; allowed: m_g; scale"),
    (IDENT + "uncertainty: {identified_scale: {a24: 5%}}",
     r"^uncertainty\.identified_scale\.a24: unknown function; allowed: a21, a22, a23, a31, a33, b21, Ce_nF, Re_kohm$"),
    ("uncertainty: {parameters: {r_in_mm: [6, 12]}}", r"^uncertainty\.parameters: r_out_mm \(down to 11\) must exceed"),
    ("uncertainty: {samples: -1}", r"^uncertainty\.samples: -1 is out of range; allowed: >= 0"),
    ("uncertainty: {sample: 4}", r"^uncertainty\.sample: unknown key; allowed keys: parameters, identified_scale"),
]


@pytest.mark.parametrize("text, match", BAD_UNCERTAINTY, ids=[m[:40] for _, m in BAD_UNCERTAINTY])
def test_bad_uncertainty_names_the_yaml_path(text, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(text)
