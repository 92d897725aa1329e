"""dea-ic export: the controller description (JSON + schema), the MATLAB file, the generated C99
code against the emulation, and the python-control models against dea-ic's own certificate.

The experiments are shipped specs (a linear and a softening static profile, a mass-spring-damper)
shortened to 0.3 s, run through the command line as a user would: design, simulate (both modes,
traces.h5 at the full rate), export.  The C code is compiled with the system compiler and driven
with the inputs the emulation recorded.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from conftest import INFEASIBLE_SPEC, SPECS_DIR, run_cli, write_spec

from dea_ic_cli.export.description import build_setups
from dea_ic_cli.io.hdf5 import read_design, read_traces
from dea_ic_cli.sim.runner import NoiseStreams, _force_samples
from dea_ic_cli.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]
SCHEMA_PATH = ROOT / "docs" / "export.schema.json"
RUN_S = 0.3
"""Length of the recorded runs: 6000 acquisition and 1500 control samples, past the start-up of the
estimator and through a part of each spec's force input."""

C_MATCH_REL_TOL = 1e-9
"""The C controller against the emulation's recorded u, sample for sample (the issue's figure).  The
C functions repeat the kernel's operations in the same order in double precision, compiled with
-std=c99 (no contraction of a * b + c into fused multiply-adds), so they agree to rounding; the
measured difference is printed."""

C_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]

INIT_AT_REL_TOL = 1e-5
"""dea_ic_init_at evaluates the initialisation rule on the tabulated model (linear interpolation on
1.7 um steps, relative error below 1e-6 of each column's largest value, tested in test_sim_runner),
the emulation on the plant functions themselves; x_s = -(u0 + K_y y0) / K_s amplifies that by the
ratio K_y y0 / u0 (about 10 on the shipped specs)."""

HINF_REL_TOL = 1e-5
"""python-control's H-infinity norm (scipy method, relative accuracy 1e-6 asked) against dea-ic's
Hamiltonian iteration (relative accuracy 1e-6): both bisect to 1e-6, so they agree to a few 1e-6."""

POLE_REL_TOL = 1e-9
"""Poles of the same matrices computed twice by LAPACK (python-control and the certificate)."""

SWEEP_POINTS = 20000
"""Log-spaced frequencies of the discrete-time norm sweep (python-control computes no discrete
H-infinity norm with poles at the origin, the delay line's, without slycot): refined around the peak."""

SWEEP_REL_TOL = 1e-4
"""The refined sweep (a lower bound) against dea-ic's bisection on the bilinear equivalent."""


def _cc() -> str | None:
    return shutil.which("cc") or shutil.which("gcc")


# -- the experiments ----------------------------------------------------------------------------------
CASES = {"fig8a": "linear", "fig9a": "softening", "fig10a": "msd"}


@cache
def experiment(name: str, root: Path):
    """Design, simulate (0.3 s, both modes) and export (every format) shipped spec ``name`` via the CLI."""
    text = re.sub(r"duration_s: [0-9.]+", f"duration_s: {RUN_S}, warmup_s: 0.1", (SPECS_DIR / f"{name}.yaml").read_text())
    folder = root / name
    folder.mkdir(parents=True, exist_ok=True)
    spec = write_spec(folder, name, text)
    assert run_cli(["design", str(spec), "--out", "res"], folder).code == 0
    assert run_cli(["simulate", str(spec), "--out", "res"], folder).code == 0
    out = folder / "export"
    for fmt in ("json", "mat", "c", "python-control"):
        r = run_cli(["export", str(spec), "--format", fmt, "--results", "res", "--out", str(out)], folder)
        assert r.code == 0, r.err
    return folder, spec, out


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("export")


def _description(name, root) -> dict:
    _, _, out = experiment(name, root)
    return json.loads((out / "controller.json").read_text())


# -- json -----------------------------------------------------------------------------------------------
def _quantities(obj, path=""):
    """Every quantity {value, units, description} of a description, with its path."""
    if isinstance(obj, dict):
        if "value" in obj and "units" in obj:
            yield path, obj
            return
        for k, v in obj.items():
            yield from _quantities(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for j, v in enumerate(obj):
            yield from _quantities(v, f"{path}[{j}]")


def _bare_numbers(obj, path=""):
    """Paths of numbers that are not the value of a quantity (so carry no units)."""
    if isinstance(obj, dict):
        if "value" in obj and "units" in obj:
            return []
        return [p for k, v in obj.items() for p in _bare_numbers(v, f"{path}.{k}")]
    if isinstance(obj, list):
        return [p for j, v in enumerate(obj) for p in _bare_numbers(v, f"{path}[{j}]")]
    return [path] if isinstance(obj, (int, float)) and not isinstance(obj, bool) else []


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_number_of_the_description_has_units(name, root):
    assert _bare_numbers(_description(name, root)) == [".format_version"]


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_export_validates_against_the_schema(name, root):
    import jsonschema

    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    d = _description(name, root)
    jsonschema.Draft202012Validator(schema).validate(d)
    assert d["format_version"] == schema["properties"]["format_version"]["const"]


def test_the_schema_rejects_a_description_missing_a_coefficient(root):
    import jsonschema

    schema = json.loads(SCHEMA_PATH.read_text())
    d = _description("fig8a", root)
    del d["controller"]["anti_windup"]["k_aw_per_s"]
    with pytest.raises(jsonschema.ValidationError, match="k_aw_per_s"):
        jsonschema.validate(d, schema)
    d = _description("fig8a", root)
    d["controller"]["gain"]["K"]["units"] = 3
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(d, schema)


@pytest.mark.parametrize("name", sorted(CASES))
def test_json_holds_the_kernels_records_and_the_identities(name, root):
    # the numbers are the ones simulate's build_setup gives the kernel, to the bit
    folder, spec, _ = experiment(name, root)
    d = _description(name, root)
    df = read_design(folder / "res" / name / "design.h5")
    setups = build_setups(df, load_spec(spec))
    cp, sp = setups["rig"].params.controller, setups["rig"].params.sensing
    c = d["controller"]
    assert c["gain"]["K"]["value"] == df.design.K.tolist()
    assert c["clamps"]["rig"]["u_max_kV2"]["value"] == cp.u_max_kV2
    assert c["clamps"]["ideal"]["u_max_kV2"]["value"] == setups["ideal"].params.controller.u_max_kV2
    assert c["clamps"]["rig"]["u_max_kV2"]["value"] < c["clamps"]["ideal"]["u_max_kV2"]["value"]  # probe headroom
    assert c["control_period_s"]["value"] == cp.control_period_s
    assert c["integrator_initialisation"]["rig"]["x_s_mm_s"]["value"] == setups["rig"].initial.controller.x_s_mm_s
    if CASES[name] == "msd":
        assert c["profile"]["dynamics"]["discrete"]["A_i_d"]["value"] == cp.A_i_d.tolist()
        assert "static_law" not in c["profile"]
    else:
        assert c["profile"]["static_law"]["inv_k_star_table"]["values"]["value"] == cp.inv_k_star_mm_per_N.tolist()
        assert c["profile"]["static_law"]["normative"] == "table"
    assert d["sensing"]["calibration_inverse"]["values"]["value"] == sp.cal_y_mm.tolist()
    assert d["sensing"]["rls"]["forgetting"]["value"] == sp.estimator.forgetting
    assert d["provenance"]["design_sha256"] == df.design_sha256
    assert d["provenance"]["spec_values_sha256"] == df.inputs.values_sha256  # not stale
    units = [(p, q["units"]) for p, q in _quantities(d)]
    assert len(units) > 60 and all(isinstance(u, str) and u for _, u in units)


# -- mat ------------------------------------------------------------------------------------------------
def _same_as_json(mat, js, path=""):
    if isinstance(js, dict):
        assert isinstance(mat, dict), path
        assert set(mat) == set(js), f"{path}: fields {sorted(mat)} != {sorted(js)}"
        for k in js:
            _same_as_json(mat[k], js[k], f"{path}.{k}")
    elif isinstance(js, str):  # MATLAB has no empty char row: '' reads back as an empty array
        assert (mat if isinstance(mat, str) else "".join(np.atleast_1d(mat).tolist())) == js, path
    elif isinstance(js, bool):
        assert bool(mat) == js, path
    elif isinstance(js, list) and js and all(isinstance(x, str) for x in js):
        assert [str(x) for x in np.atleast_1d(mat)] == js, path
    else:
        a = np.asarray(js, dtype=float)
        b = np.asarray(mat, dtype=float)
        assert b.size == a.size, f"{path}: {b.shape} != {a.shape}"
        assert np.array_equal(b.reshape(a.shape), a), path


@pytest.mark.parametrize("name", ["fig8a", "fig10a"])
def test_mat_file_reads_back_as_the_json(name, root):
    from scipy import io as sio

    _, _, out = experiment(name, root)
    js = json.loads((out / "controller.json").read_text())
    mat = sio.loadmat(out / "controller.mat", simplify_cells=True)
    mat = {k: v for k, v in mat.items() if not k.startswith("__")}
    _same_as_json(mat, js)
    assert mat["controller"]["gain"]["K"]["units"] == js["controller"]["gain"]["K"]["units"]


# -- C --------------------------------------------------------------------------------------------------
DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include "dea_ic_controller.h"
/* driver MODE N in.bin out.bin: input rows v_meas, i_meas, f_before, y, v, f, v_cmd, t; output rows y_hat,
   x2_hat, u (replayed), u_raw, v_kV, u (whole chain), v_in; NaN where no control sample */
int main(int argc, char **argv)
{
    int mode = atoi(argv[1]);
    long n = atol(argv[2]), k;
    FILE *fi = fopen(argv[3], "rb"), *fo = fopen(argv[4], "wb");
    dea_ic_state a, b;
    if (argc != 5 || fi == NULL || fo == NULL) return 2;
    if (mode == 0) { dea_ic_init(&a); dea_ic_init(&b); } else { dea_ic_init_ideal(&a); dea_ic_init_ideal(&b); }
    for (k = 0; k < n; ++k) {
        double r[8], o[7];
        dea_ic_inputs in;
        dea_ic_output out;
        int j;
        if (fread(r, sizeof(double), 8, fi) != 8) return 3;
        for (j = 0; j < 7; ++j) o[j] = NAN;
        if (mode == 0) {
            dea_ic_sense_step(&a, r[0], r[1], r[2]);
            dea_ic_sense_step(&b, r[0], r[1], r[2]);
        }
        o[0] = a.y_hat_mm;
        o[1] = a.x2_hat_mm_per_s;
        if (k % DEA_IC_CONTROL_DIVIDER == 0) {
            in.y_mm = r[3]; in.v_mm_per_s = r[4]; in.f_N = r[5];
            o[2] = dea_ic_step(&a, &in, &out);
            o[3] = out.u_raw_kV2;
            o[4] = out.v_kV;
            if (mode == 0) { in.y_mm = b.y_hat_mm; in.v_mm_per_s = b.x2_hat_mm_per_s; }
            o[5] = dea_ic_step(&b, &in, NULL);
        }
        o[6] = dea_ic_amplifier_input(&a, r[6], r[7]);
        fwrite(o, sizeof(double), 7, fo);
    }
    fclose(fi);
    fclose(fo);
    return 0;
}
"""


def _build(folder: Path, export_dir: Path, main_c: str, name: str) -> Path:
    cc = _cc()
    if cc is None:
        pytest.skip("no C compiler (cc or gcc) on this machine: the generated C code is not compiled")
    work = folder / f"build_{name}"
    work.mkdir(exist_ok=True)
    for f in ("dea_ic_controller.h", "dea_ic_controller.c"):
        shutil.copy(export_dir / f, work / f)
    (work / f"{name}.c").write_text(main_c)
    r = subprocess.run([cc, *C_FLAGS, "-o", name, f"{name}.c", "dea_ic_controller.c", "-lm"], cwd=work,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return work / name


def _recorded(name, root, mode):
    folder, spec, out = experiment(name, root)
    tf = read_traces(folder / "res" / name / "traces.h5")
    tr = tf.runs[mode]
    assert tr.status == "completed" and tr.decimate == 1 and tf.storage_dtype == "float64"
    sig = {k: np.asarray(v) for k, v in tr.signals.items()}
    n = tr.time_s.size
    setup = build_setups(read_design(folder / "res" / name / "design.h5"), load_spec(spec))[mode]
    p = setup.params
    if mode == "rig":  # the measurement noise the sensing saw: the same seeded streams, drawn in sample order
        nv, ni, _ = NoiseStreams(setup.noise).draw(n, _force_samples(0, n, p.force_divider))
    else:
        nv = ni = np.zeros(n)
    f_before = np.concatenate([[setup.initial.f_meas_N], sig["f_meas"][:-1]])
    rows = np.stack([sig["v_dea"] + nv, sig["i_dea"] + ni, f_before, sig["y_hat"], sig["x2_hat"], sig["f_meas"],
                     sig["v_cmd"], np.arange(n) * p.acquisition_period_s], axis=1)
    return folder, out, sig, rows, p.control_divider


def _drive(name, root, mode):
    folder, out, sig, rows, div = _recorded(name, root, mode)
    exe = _build(folder, out, DRIVER, "driver")
    rows.astype("<f8").tofile(exe.parent / f"in_{mode}.bin")
    r = subprocess.run([str(exe), "0" if mode == "rig" else "1", str(rows.shape[0]), f"in_{mode}.bin",
                        f"out_{mode}.bin"], cwd=exe.parent, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    o = np.fromfile(exe.parent / f"out_{mode}.bin", dtype="<f8").reshape(-1, 7)
    return sig, o, div


def _rel(a, b):
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


@pytest.mark.parametrize("name", sorted(CASES))
def test_c_code_reproduces_the_rig_run_sample_for_sample(name, root):
    sig, o, div = _drive(name, root, "rig")
    c = slice(0, None, div)
    rel_u = _rel(o[c, 2], sig["u"][c])
    rel_chain = _rel(o[c, 5], sig["u"][c])
    rel_y = _rel(o[:, 0], sig["y_hat"])
    print(f"{name} rig: max relative error u {rel_u:.3g}, u of the whole C chain {rel_chain:.3g}, y_hat {rel_y:.3g}")
    assert rel_u <= C_MATCH_REL_TOL
    assert _rel(o[c, 3], sig["u_raw"][c]) <= C_MATCH_REL_TOL
    assert _rel(o[c, 4], sig["v_cmd"][c]) <= C_MATCH_REL_TOL
    assert rel_y <= C_MATCH_REL_TOL and _rel(o[:, 1] + 1.0, sig["x2_hat"] + 1.0) <= C_MATCH_REL_TOL
    assert rel_chain <= C_MATCH_REL_TOL  # sensing and controller in C, fed only the measurements
    assert np.max(np.abs(o[:, 6] - sig["v_in"])) <= 1e-12  # probe + clamp (sin of the C library)
    assert np.ptp(sig["u"]) > 0.01 and np.ptp(sig["y_hat"]) > 1e-3  # the loop really acts


@pytest.mark.parametrize("name", ["fig8a", "fig10a"])
def test_c_code_reproduces_the_ideal_run(name, root):
    sig, o, div = _drive(name, root, "ideal")
    c = slice(0, None, div)
    assert _rel(o[c, 2], sig["u"][c]) <= C_MATCH_REL_TOL
    assert np.array_equal(o[:, 6], np.minimum(sig["v_cmd"], 2.5))


INIT_MAIN = r"""
#include <stdio.h>
#include "dea_ic_controller.h"
int main(void)
{
    dea_ic_state a, b, c;
    int rc, rc_out;
    dea_ic_init(&a);
    rc = dea_ic_init_at(&b, DEA_IC_INIT_Y_MM, DEA_IC_INIT_F_N);
    rc_out = dea_ic_init_at(&c, 100.0, DEA_IC_INIT_F_N);
    printf("%d %d\n", rc, rc_out);
    printf("%.17g %.17g\n", a.x_s_mm_s, b.x_s_mm_s);
    printf("%.17g %.17g\n", a.u_applied_kV2, b.u_applied_kV2);
    printf("%.17g %.17g\n", a.P11, b.P11);
    printf("%.17g %.17g\n", a.Re_hat_kohm, b.Re_hat_kohm);
    printf("%.17g %.17g\n", a.obs_x3, b.obs_x3);
    printf("%.17g %.17g\n", a.zv0, b.zv0);
    return 0;
}
"""


@pytest.mark.parametrize("name", ["fig8a", "fig10a"])
def test_c_initialisation_rule_at_the_exported_start_gives_the_exported_state(name, root):
    folder, _, out = experiment(name, root)
    exe = _build(folder, out, INIT_MAIN, "init")
    lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("\n")
    assert lines[0] == "0 -1"  # inside the table; 100 mm is outside
    for line in lines[1:-1]:
        a, b = (float(x) for x in line.split())
        assert abs(a - b) <= INIT_AT_REL_TOL * abs(a), line


SAFETY_MAIN = r"""
#include <stdio.h>
#include <math.h>
#include "dea_ic_controller.h"
int main(void)
{
    static const double ys[] = {-100.0, 0.0, 1e9, -1e9, NAN, INFINITY};
    dea_ic_state s;
    dea_ic_inputs in;
    dea_ic_output out;
    double worst = 0.0, worst_in = 0.0, u_worst = 0.0;
    int i, j, k;
    for (i = 0; i < 6; ++i)
        for (j = 0; j < 6; ++j) {
            dea_ic_init(&s);
            for (k = 0; k < 50; ++k) {
                in.y_mm = ys[i]; in.v_mm_per_s = ys[j]; in.f_N = ys[(i + j) % 6];
                dea_ic_step(&s, &in, &out);
                if (!(out.v_kV <= worst)) worst = isnan(out.v_kV) ? 1e300 : out.v_kV;
                if (!(out.u_kV2 <= u_worst)) u_worst = isnan(out.u_kV2) ? 1e300 : out.u_kV2;
                {
                    double v = dea_ic_amplifier_input(&s, out.v_kV, k * 1e-4);
                    if (!(v <= worst_in)) worst_in = isnan(v) ? 1e300 : v;
                }
            }
        }
    printf("%.17g %.17g %.17g\n", worst, worst_in, u_worst);
    return 0;
}
"""


def test_c_commanded_voltage_never_exceeds_v_max(root):
    # absurd, infinite and NaN measurements: the clamps hold (a NaN u_raw clamps to u_min)
    folder, _, out = experiment("fig8a", root)
    d = _description("fig8a", root)
    exe = _build(folder, out, SAFETY_MAIN, "safety")
    v, v_in, u = (float(x) for x in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split())
    v_max = d["controller"]["clamps"]["v_max_kV"]["value"]
    assert 0.0 < v <= v_max and v_in <= v_max
    assert u <= d["controller"]["clamps"]["rig"]["u_max_kV2"]["value"]


# -- python-control ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["fig8a", "fig9a", "fig10a"])
def test_control_models_match_the_certificate_norms_and_poles(name, root):
    import control as ct

    from dea_ic_cli.export.control_models import control_models

    folder, _, _ = experiment(name, root)
    df = read_design(folder / "res" / name / "design.h5")
    ver = df.design.verification
    yd = ver.y_dense_mm
    for j in np.linspace(0, yd.size - 1, 4).round().astype(int):
        m = control_models(df, float(yd[j]))
        h = ct.norm(m.closed_loop, "inf", method="scipy", tol=1e-7)
        assert abs(h - ver.hinf_dense[j]) <= HINF_REL_TOL * ver.hinf_dense[j]
        p = np.sort_complex(ct.poles(m.closed_loop))
        q = np.sort_complex(ver.poles_dense[j])
        assert np.allclose(p, q, rtol=POLE_REL_TOL, atol=0.0)
        decay = float(np.log(np.abs(ct.poles(m.sampled_loop)).max()) / m.sampled_loop.dt)
        assert abs(decay - ver.sampled_decay_dense[j]) <= 1e-9 * abs(ver.sampled_decay_dense[j])
        w = np.geomspace(1e-2, np.pi / m.sampled_loop.dt, SWEEP_POINTS)
        mag = np.abs(ct.frequency_response(m.sampled_loop, w).magnitude).ravel()
        k = int(np.argmax(mag))
        w2 = np.linspace(w[max(k - 1, 0)], w[min(k + 1, w.size - 1)], 2001)
        peak = max(mag.max(), float(np.abs(ct.frequency_response(m.sampled_loop, w2).magnitude).max()))
        assert abs(peak - ver.sampled_hinf_dense[j]) <= SWEEP_REL_TOL * ver.sampled_hinf_dense[j]
        assert m.controller.dt == m.sampled_loop.dt == pytest.approx(2e-4)


@pytest.mark.parametrize("name,mode", [("fig8a", "ideal"), ("fig10a", "ideal"), ("fig10a", "rig")])
def test_controller_state_space_reproduces_the_recorded_u(name, mode, root):
    # the linear part of the controller: exact while the clamp does not act (and y* is linear in f)
    import control as ct

    from dea_ic_cli.export.control_models import control_models

    folder, _, out = experiment(name, root)
    d = _description(name, root)
    sig = {k: np.asarray(v) for k, v in read_traces(folder / "res" / name / "traces.h5").runs[mode].signals.items()}
    div = d["rates"]["control_divider"]["value"]
    c = slice(0, None, div)
    assert not sig["saturated"][c].any()
    ini = d["controller"]["integrator_initialisation"][mode]
    m = control_models(folder / "res" / name / "design.h5", 2.5)
    n_delay = d["controller"]["delay_line"]["delay_samples"]["value"]
    x0 = [ini["x_s_mm_s"]["value"]] + (ini["x_i_mm"]["value"] if CASES[name] == "msd" else []) \
        + [ini["u_kV2"]["value"]] * n_delay
    y0s = d["controller"]["profile"]["y0_star_mm"]["value"]
    U = np.stack([sig["y_hat"][c], sig["x2_hat"][c], sig["f_meas"][c], np.full(sig["u"][c].size, y0s)])
    resp = ct.forced_response(m.controller, U=U, X0=x0)
    assert _rel(resp.outputs.ravel(), sig["u"][c]) <= 1e-9


def test_generated_python_module_rebuilds_the_models(root):
    import importlib.util

    import control as ct

    from dea_ic_cli.export.control_models import control_models

    folder, _, out = experiment("fig10a", root)
    spec = importlib.util.spec_from_file_location("dea_ic_control_fig10a", out / "dea_ic_control.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a = mod.models(2.6)
    b = control_models(folder / "res" / "fig10a" / "design.h5", 2.6)
    for sys_a, sys_b in ((a.closed_loop, b.closed_loop), (a.sampled_loop, b.sampled_loop), (a.controller, b.controller)):
        assert np.array_equal(ct.ssdata(sys_a)[0], ct.ssdata(sys_b)[0]) and sys_a.dt == sys_b.dt
    assert mod.DESIGN_SHA256 == read_design(folder / "res" / "fig10a" / "design.h5").design_sha256


# -- the command ----------------------------------------------------------------------------------------
def test_export_refuses_what_it_cannot_export(tmp_path, root):
    folder, spec, _ = experiment("fig8a", root)
    # no design yet: exit 6, nothing written
    other = write_spec(tmp_path, "nodesign", "profile: {k_star_N_per_mm: 0.013}\n")
    r = run_cli(["export", str(other), "--format", "json", "--out", "x"], tmp_path)
    assert r.code == 6 and "no such file" in r.err and not (tmp_path / "x").exists()
    # an infeasible design: exit 4
    bad = write_spec(tmp_path, "tight", INFEASIBLE_SPEC)
    assert run_cli(["design", str(bad)], tmp_path).code == 3
    r = run_cli(["export", str(bad), "--format", "c", "--out", "x"], tmp_path)
    assert r.code == 4 and "infeasible" in r.err and not (tmp_path / "x").exists()
    # a bad format: exit 2
    r = run_cli(["export", str(spec), "--format", "simulink", "--results", "res"], folder)
    assert r.code == 2 and "json, mat, c, python-control" in r.err
    # a damaged design file: exit 6
    dmg = tmp_path / "res2" / "fig8a"
    dmg.mkdir(parents=True)
    (dmg / "design.h5").write_bytes(b"not hdf5")
    r = run_cli(["export", str(dmg), "--format", "json", "--out", "y"], tmp_path)
    assert r.code == 6 and not (tmp_path / "y").exists()


def test_export_refuses_a_stale_spec_unless_forced(tmp_path, root):
    folder, spec, _ = experiment("fig8a", root)
    changed = folder / "changed"
    changed.mkdir(exist_ok=True)
    shutil.copytree(folder / "res", changed / "res", dirs_exist_ok=True)
    s2 = changed / "fig8a.yaml"
    s2.write_text(spec.read_text().replace("seed: 1", "seed: 77"))
    r = run_cli(["export", str(s2), "--format", "json", "--results", "res", "--out", "e"], changed)
    assert r.code == 2 and "changed after its design" in r.err and not (changed / "e").exists()
    r = run_cli(["export", str(s2), "--format", "json", "--results", "res", "--out", "e", "--force"], changed)
    assert r.code == 0
    d = json.loads((changed / "e" / "controller.json").read_text())
    assert d["provenance"]["spec_values_sha256"] != d["provenance"]["design_made_from_spec_values_sha256"]
    assert any("continuing because of --force" in n for n in d["provenance"]["stale_notes"])


def test_export_defaults_to_the_current_experiment(root):
    folder, _, _ = experiment("fig10a", root)
    r = run_cli(["export", "--format", "json", "--results", "res"], folder)
    assert r.code == 0 and "(current)" in r.out
    assert (folder / "res" / "fig10a" / "export" / "controller.json").exists()
