"""The controller description: every coefficient of the controller as the emulation runs it.

:func:`describe` turns a stored design and its spec into one JSON-ready ``dict`` (the content of
``controller.json``, schema ``docs/export.schema.json``).  It reads the numbers from the kernel's
own parameter records and initial state, built by :func:`dea_ic_cli.sim.setup.build_setup` for
the ideal and the rig mode exactly as ``dea-ic simulate`` builds them; nothing is re-derived from
the spec here, so the export and the emulation cannot disagree.  The MATLAB file and the C code
are generated from this dict.

Every number is a *quantity*: ``{"value": ..., "units": ..., "description": ...}`` (plus
``"equation"`` where the paper has one); arrays state their axis order in the description.
Where a function of y is given both in closed form and as a table, the table is normative (it is
what the emulation interpolates) and the closed form is documentation.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from ..sensing.selfsensing import RE_SCALE_KV_PER_UA_PER_KOHM, design_bandpass
from ..sim.records import MAX_CONTROL_DELAY
from ..sim.setup import OBSERVER_DAMPING, RunSetup, build_setup, profile_zoh
from ..sim.tables import COLUMNS

if TYPE_CHECKING:
    from ..identity import SpecIdentity
    from ..io.hdf5 import DesignFile
    from ..spec import LoadedSpec

EXPORT_FORMAT = "dea-ic/controller"
EXPORT_FORMAT_VERSION = 1
"""Version of the description's layout (``docs/export.schema.json`` has the same number).  Raise
it when a key changes meaning or disappears; adding a key is compatible."""

SETUP_DURATION_S = 0.01
"""Duration of the runs built to read the parameters from: only the parameter records and the
initial state are used, which do not depend on the duration (the force enters through f(0))."""

MODES = ("ideal", "rig")

OBSERVER_MODEL_COLUMNS = ("g", "a22", "a23", "h", "a33", "b21", "Ce_nF", "Re_kohm")
OBSERVER_MODEL_UNITS = ("mm/s^2", "1/s", "mm/s^2", "1/s", "1/s", "mm/(s^2 kV^2)", "nF", "kOhm")


def q(value: Any, units: str, description: str, equation: str | None = None) -> dict[str, Any]:
    """One quantity of the description: a number, a list of numbers or a nested list."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, (np.floating, np.integer)):
        value = value.item()
    out = {"value": value, "units": units, "description": description}
    if equation:
        out["equation"] = equation
    return out


def _f(x) -> float:
    return float(x)


def build_setups(df: DesignFile, loaded: LoadedSpec) -> dict[str, RunSetup]:
    """The ideal and rig :class:`RunSetup` of the stored design, as ``simulate`` builds them."""
    from ..design.synthesis import model_from_spec

    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    sim = dataclasses.replace(spec.simulation, duration_s=min(spec.simulation.duration_s, SETUP_DURATION_S))
    base_dir = loaded.path.parent if loaded.path else None
    return {mode: build_setup(plant, profile, shaping, df.design.K, spec.v_max_kV, spec.force, sim, spec.sensing,
                              spec.rig, mode, df.design.y_domain_mm, base_dir=base_dir)
            for mode in MODES}


def _table(y0_mm: float, dy_mm: float, values, units: str, what: str, x_name: str = "y", x_units: str = "mm"):
    v = np.asarray(values, dtype=float)
    return {
        "x0": q(_f(y0_mm), x_units, f"first grid point of {x_name}"),
        "dx": q(_f(dy_mm), x_units, f"grid step of {x_name}"),
        "n": q(int(v.shape[0]), "-", "number of grid points"),
        "values": q(v, units, f"{what} at {x_name} = x0 + k dx, k = 0 .. n-1 (axis 0 = grid point)"),
        "interpolation": "linear between grid points; clamped to the first / last value outside the grid "
                         "(r = (x - x0) / dx; r <= 0 or NaN -> values[0]; r >= n - 1 -> values[n-1]; "
                         "else k = floor(r), w = r - k, (1 - w) values[k] + w values[k+1])",
    }


def _profile_section(spec, setup: RunSetup, Tc: float) -> dict[str, Any]:
    from ..model.build import profile_from_spec

    profile = profile_from_spec(spec.profile)
    cp = setup.params.controller
    out: dict[str, Any] = {
        "kind": profile.kind,
        "k_star_N_per_mm": q(profile.k_star_N_per_mm, "N/mm", "desired stiffness k* (at y = y0* for the nonlinear "
                                                               "kinds)", "(2), (9)"),
        "y0_star_mm": q(_f(cp.y0_star_mm), "mm", "displacement at zero force y0*", "(8)"),
        "n_i": q(int(cp.n_i), "-", "number of profile states x_i (2: mass-spring-damper, 0: static)"),
    }
    if profile.n_i == 0:
        closed = {"linear": "k*(y) = k*", "softening": "k*(y) = k* exp(-alpha (y0* - y))",
                  "stiffening": "k*(y) = k* exp(+alpha (y0* - y))"}[profile.kind]
        out["static_law"] = {
            "law": "y* = y0* - f / k*(y), with y the measured displacement and f the measured force",
            "equation": "(9)",
            "closed_form": closed,
            "alpha_per_mm": q(profile.alpha_per_mm, "1/mm", "exponent of k*(y) (0 for linear)", "(9)"),
            "normative": "table",
            "inv_k_star_table": _table(cp.inv_k_star_y0_mm, cp.inv_k_star_dy_mm, cp.inv_k_star_mm_per_N, "mm/N",
                                       "1/k*(y)"),
        }
    else:
        m = profile.matrices(np.array([profile.y0_star_mm]))
        Ad, Bfd, Byd = profile_zoh(profile, Tc)
        if not (np.array_equal(Ad, cp.A_i_d) and np.array_equal(Bfd, cp.B_fi_d) and np.array_equal(Byd, cp.B_y0i_d)):
            raise RuntimeError("the msd profile's ZOH differs from the kernel's record")  # one home: setup.profile_zoh
        out["dynamics"] = {
            "state": ["x_i1 (mm)", "x_i2 (mm/s)"],
            "inputs": ["f (N), the measured force", "y0* (mm)"],
            "m_star_N_s2_per_mm": q(profile.m_star_N_s2_per_mm, "N s^2/mm", "desired mass m*", "(10)"),
            "b_star_N_s_per_mm": q(profile.b_star_N_s_per_mm, "N s/mm", "desired damping b*", "(10)"),
            "continuous": {
                "A_i": q(m["A_i"][0], "[[-, 1/s], [1/s^2, 1/s]]", "dx_i/dt = A_i x_i + B_fi f + B_y0i y0* (rows, "
                                                               "columns = states)", "(10)"),
                "B_fi": q(m["B_fi"][0], "[mm/N, mm/(s N)]", "force input (sign: f > 0 compressive, static limit "
                                                             "y* = y0* - f/k*)", "(10)"),
                "B_y0i": q(m["B_y0i"][0], "[-, 1/s]", "y0* input", "(10)"),
                "C_i": q(m["C_i"][0], "[-, s]", "y* = C_i x_i", "(10)"),
            },
            "discrete": {
                "method": f"exact zero-order hold at the control period T_c = {Tc:.9g} s (f and y0* held over a "
                          "period): expm([[A_i, B_fi, B_y0i], [0, 0, 0]] T_c)",
                "A_i_d": q(cp.A_i_d, "[[-, s], [1/s, -]]", "x_i[j+1] = A_i_d x_i[j] + B_fi_d f[j] + B_y0i_d y0*", "(10)"),
                "B_fi_d": q(cp.B_fi_d, "[mm/N, mm/(s N)]", "force input of the ZOH", "(10)"),
                "B_y0i_d": q(cp.B_y0i_d, "[-, 1/s]", "y0* input of the ZOH", "(10)"),
            },
            "desired_displacement": "y* = x_i1, the profile state before this sample's update",
        }
    return out


def _shaping_section(spec, Tc: float) -> dict[str, Any]:
    sh = spec.shaping
    dynamic = spec.profile.kind == "msd"
    return {
        "table_I_row": q(3 if dynamic else (1 if spec.profile.kind == "linear" else 2), "-",
                         "row of Table I the filter's parameterisation comes from", "Table I"),
        "omega_k_rad_per_s": q(sh.omega_k_rad_per_s, "rad/s", "integral corner frequency omega_k", "Table I"),
        "M_s": q(sh.M_s, "-", "high-frequency bound on the normalised interaction error", "Table I"),
        "continuous": {
            "A_s": q(0.0, "1/s", "dx_s/dt = A_s x_s + B_s e_i", "(12)"),
            "B_s": q(1.0, "-", "dx_s/dt = A_s x_s + B_s e_i", "(12)"),
            "C_s": "k*(y) omega_k (N/(mm s)); enters only the design's performance output z, not the controller",
            "D_s": "0 (mass-spring-damper)" if dynamic else "k*(y) / M_s (N/mm); enters only the design's "
                                                            "performance output z",
        },
        "discrete": {
            "method": f"zero-order hold of e_i at the control period T_c = {Tc:.9g} s; for A_s = 0, B_s = 1 it is "
                      "x_s[j+1] = x_s[j] + T_c e_i[j], identical to forward Euler (the emulation's form), plus the "
                      "anti-windup correction",
            "A_s_d": q(1.0, "-", "x_s[j+1] = A_s_d x_s[j] + B_s_d (e_i[j] - aw[j])", "(12)"),
            "B_s_d": q(Tc, "s", "= T_c", "(12)"),
        },
    }


def _clamps(setups: dict[str, RunSetup], v_max_kV: float, probe_V: float) -> dict[str, Any]:
    ideal, rig = setups["ideal"].params.controller, setups["rig"].params.controller
    V_h = min(probe_V * 1e-3, 0.5 * v_max_kV)
    return {
        "v_max_kV": q(v_max_kV, "kV", "voltage limit: neither the commanded voltage nor the amplifier input "
                                      "(actuation + probe) ever exceeds it"),
        "ideal": {
            "u_min_kV2": q(_f(ideal.u_min_kV2), "kV^2", "lower clamp of u in ideal mode"),
            "u_max_kV2": q(_f(ideal.u_max_kV2), "kV^2", "upper clamp of u in ideal mode = v_max^2"),
            "why": "no probe: u may use the whole range [0, v_max^2]",
        },
        "rig": {
            "u_min_kV2": q(_f(rig.u_min_kV2), "kV^2", "lower clamp of u with self-sensing = V_h^2"),
            "u_max_kV2": q(_f(rig.u_max_kV2), "kV^2", "upper clamp of u with self-sensing = (v_max - V_h)^2"),
            "probe_headroom_kV": q(V_h, "kV", "V_h = min(V_p, v_max / 2), V_p the probe amplitude"),
            "why": "the self-sensing probe V_p sin(w_p t) is added to the actuation voltage; keeping V_h from both "
                   "limits means the probe is never clipped (a clipped probe corrupts the capacitance estimate); "
                   "the amplifier input v + probe is clamped to [0, v_max] in any case",
        },
        "use": "the rig clamps on a target with self-sensing; the ideal clamps only to compare with the "
               "emulation's ideal mode",
    }


def _initial(setup: RunSetup) -> dict[str, Any]:
    st = setup.initial
    c = st.controller
    return {
        "y_mm": q(_f(st.mechanics.y_mm), "mm", "displacement at the start"),
        "x3": q(_f(st.mechanics.x3), "-", "relaxed viscoelastic state x3 = -a31(y0) y0 / a33(y0)", "(4)"),
        "f_N": q(_f(st.f_meas_N), "N", "force at the start f(0) (the spec's reference force at t = 0)"),
        "u_kV2": q(_f(st.command.u_kV2), "kV^2", "holding u (clamped): the applied u at the start and every slot "
                                                  "of the delay line"),
        "x_s_mm_s": q(_f(c.x_s_mm_s), "mm s", "shaping-filter state, chosen so that -K x_m = u at rest"),
        "x_i_mm": q([_f(c.x_i1_mm), _f(c.x_i2_mm_per_s)], "[mm, mm/s]", "profile states at rest [y0* - f(0)/k*, 0] "
                                                                          "(zeros for a static profile)"),
    }


def _controller_section(spec, design, setups: dict[str, RunSetup]) -> dict[str, Any]:
    cp = setups["rig"].params.controller
    ci = setups["ideal"].params.controller
    for name in ("K", "n_i", "control_period_s", "anti_windup_per_s", "y0_star_mm", "inv_k_star_mm_per_N",
                 "A_i_d", "delay_samples"):
        if not np.array_equal(np.asarray(getattr(cp, name)), np.asarray(getattr(ci, name))):
            raise RuntimeError(f"controller record field {name} differs between the ideal and the rig mode")
    Tc = float(cp.control_period_s)
    n_i = int(cp.n_i)
    names = ["x_s"] + (["x_i1", "x_i2"] if n_i else []) + ["y", "dy/dt"]
    K_units = list(design.K_element_units)
    return {
        "rate_hz": q(setups["rig"].rates_hz["control"], "Hz", "control rate 1 / T_c"),
        "control_period_s": q(Tc, "s", "T_c"),
        "inputs": {
            "y_mm": "measured displacement (self-sensed y_hat on the rig; the true y in ideal mode)",
            "v_mm_per_s": "measured velocity (x2_hat of the self-sensing chain; the true dy/dt in ideal mode)",
            "f_N": "measured force, compressive positive (the last load-cell sample; the reference in ideal mode)",
        },
        "outputs": {
            "u_kV2": "applied u = v^2 (after the delay line), held until the next control sample",
            "v_cmd_kV": "commanded voltage sqrt(u), never above v_max",
        },
        "gain": {
            "K": q(np.asarray(cp.K), "kV^2 per unit of each x_m entry (see units)", "u_raw = -K x_m", "(18), (32)"),
            "state_names": names,
            "state_units": list(design.state_units),
            "units": K_units,
        },
        "profile": _profile_section(spec, setups["rig"], Tc),
        "shaping_filter": _shaping_section(spec, Tc),
        "clamps": _clamps(setups, float(spec.v_max_kV), float(spec.sensing.probe_amplitude_V)),
        "anti_windup": {
            "k_aw_per_s": q(_f(cp.anti_windup_per_s), "1/s", "back-calculation gain k_aw"),
            "law": "x_s <- x_s + T_c (e_i - (k_aw / K_s) (u_c - u_raw)), K_s = K[0]; no correction when K_s = 0. "
                   "For u = -K x_m it makes u_raw relax towards the clamped u_c by (1 - k_aw T_c) per sample",
        },
        "delay_line": {
            "delay_samples": q(int(cp.delay_samples), "control periods", "computation delay d: the u computed at "
                                                                           "control sample j is applied from sample j + d"),
            "slots": q(MAX_CONTROL_DELAY, "-", "length of the line in the emulation (only the first d slots are used)"),
            "rule": "applied u = the clamped u of d samples ago (slot d-1, newest first; d = 0: this sample's u_c), "
                    "then u_c enters the line at slot 0; every slot starts at the holding u",
        },
        "integrator_initialisation": {
            "rule": "y0 on the desired static curve at f(0) (or simulation.y_init_mm); x3 relaxed, "
                    "x3_0 = -a31(y0) y0 / a33(y0); at rest (dy/dt = 0); holding u0 = (acc f0 - a21(y0) y0 - a23(y0) x3_0) "
                    "/ b21(y0) clamped to [u_min, u_max]; msd: x_i0 = [y0* - f0 / k*, 0]; x_s0 = -(u0 + K_i x_i0 + "
                    "K_y y0) / K_s so that -K x_m = u0 (x_s0 = 0 when K_s = 0); every delay slot = u0",
            "equation": "(3)-(7), (18)",
            "ideal": _initial(setups["ideal"]),
            "rig": _initial(setups["rig"]),
        },
        "step_order": [
            "1. y* from the profile: static (9) y* = y0* - f 1/k*(y) with 1/k* interpolated in its table at the "
            "measured y; msd (10) y* = x_i1; e_i = y - y*  (11)",
            "2. u_raw = -K x_m, x_m = [x_s, x_i1, x_i2, y, v] (msd) or [x_s, y, v]  (18)",
            "3. u_c = min(max(u_raw, u_min), u_max); saturated = (u_c != u_raw)",
            "4. x_s <- x_s + T_c (e_i - (k_aw / K_s)(u_c - u_raw))  (12) with anti-windup",
            "5. applied u = slot d-1 of the delay line (d = 0: u_c); shift the line and put u_c in slot 0; "
            "v_cmd = sqrt(u)",
            "6. msd: x_i <- A_i_d x_i + B_fi_d f + B_y0i_d y0*  (10)",
        ],
    }


def _sensing_section(spec, setup: RunSetup) -> dict[str, Any]:
    sp = setup.params.sensing
    ep = setup.params.electrical
    est = sp.estimator
    sn = spec.sensing
    fs = float(setup.rates_hz["acquisition"])
    bp = design_bandpass(sn.bandpass_low_hz, sn.bandpass_high_hz, fs)
    if not np.array_equal(bp.sos[0], [est.b0, est.b1, est.b2, 1.0, est.a1, est.a2]):
        raise RuntimeError("the band-pass differs from the kernel's record")
    e0 = setup.initial.sensing.estimator
    s0 = setup.initial.sensing
    m = sp.model
    cols = [COLUMNS.index(c) for c in OBSERVER_MODEL_COLUMNS]
    observer = sp.use_observer
    out: dict[str, Any] = {
        "rate_hz": q(fs, "Hz", "acquisition (self-sensing) rate 1 / T"),
        "sample_period_s": q(_f(est.sample_period_s), "s", "T"),
        "probe": {
            "amplitude_kV": q(_f(ep.probe_amplitude_kV), "kV", "probe amplitude V_p"),
            "frequency_hz": q(sn.probe_frequency_hz, "Hz", "probe frequency"),
            "rad_per_s": q(_f(ep.probe_rad_per_s), "rad/s", "w_p"),
            "amplifier_input": "v_in(t) = min(max(v_cmd + V_p sin(w_p t), 0), v_max): the probe is added to the "
                               "actuation voltage at the output rate of the target (the emulation synthesises it "
                               "at the amplifier substep rate)",
        },
        "measurements": {
            "v_meas_kV": "amplifier (DEA) voltage sampled at t_k",
            "i_meas_uA": "mean current over [t_k-1, t_k] (an integrate-and-dump current channel: charge difference "
                         "over T)",
        },
        "bandpass": {
            "design": f"Butterworth band-pass of order 2 (one second-order section), {sn.bandpass_low_hz:g}-"
                      f"{sn.bandpass_high_hz:g} Hz at -3 dB, at {fs:g} Hz (scipy.signal.butter(1, ..., output='sos'))",
            "form": "transposed direct form II: y = b0 x + z0; z0 <- b1 x - a1 y + z1; z1 <- b2 x - a2 y; the same "
                    "section filters v and i",
            "b": q([_f(est.b0), _f(est.b1), _f(est.b2)], "-", "numerator b0, b1, b2"),
            "a": q([1.0, _f(est.a1), _f(est.a2)], "-", "denominator a0 = 1, a1, a2"),
            "zi_unit": q(bp.zi_unit[0], "-", "steady-state section state [z0, z1] for a unit constant input"),
            "initial_state": "v section at zi_unit x v0 (the holding voltage), i section at 0: the filters start in "
                             "their steady state for the initial DC levels",
        },
        "rls": {
            "model": "dv/dt = Re di/dt + i / Ce on the band-passed signals, theta = [Re (kOhm), 1/Ce (1/nF)]",
            "equation": "(34)",
            "regression": "the update at sample k+1 uses z = (v_k - v_k-1) / T and phi = [s_Re (i_k+1 - i_k-1) / "
                          "(2 T), i_k] of the band-passed v and i (one sample of latency)",
            "s_Re_kV_per_uA_per_kOhm": q(RE_SCALE_KV_PER_UA_PER_KOHM, "kV/(uA kOhm)", "scales the di/dt regressor so "
                                                                                       "that theta[0] is Re in kOhm"),
            "forgetting": q(_f(est.forgetting), "-", "forgetting factor lambda"),
            "update": "k = P phi / (lambda + phi' P phi); theta <- theta + k (z - phi' theta); "
                      "P <- (P - P phi phi' P / (lambda + phi' P phi)) / lambda",
            "initial_theta": q([_f(e0.Re_hat_kohm), _f(e0.inv_Ce_hat_per_nF)], "[kOhm, 1/nF]",
                               "[Re(y0), 1/Ce(y0)] of the model at the initial displacement"),
            "initial_P": q([[_f(e0.P00), _f(e0.P01)], [_f(e0.P01), _f(e0.P11)]], "[[kOhm^2, kOhm/nF], [kOhm/nF, 1/nF^2]]",
                           "stationary covariance of the probe alone, diag(1 / (phi_rms^2 n_mem))"),
            "initial_rule": "P0 = diag(1 / (phi_rms^2 n_mem)), phi_rms = [s_Re I_p w_p, I_p] / sqrt(2), I_p = Ce(y0) "
                            "w_p V_p (probe current amplitude, uA), n_mem = 1 / (1 - lambda) (1000 when lambda = 1)",
        },
        "capacitance": {
            "rule": "Ce_hat = 1 / theta[1] while theta[1] > 0 (else the previous Ce_hat), clamped to the "
                    "calibration table's range [x0, x0 + (n-1) dx]",
            "initial_Ce_hat_nF": q(_f(s0.Ce_hat_nF), "nF", "Ce(y0) of the model"),
        },
        "calibration_inverse": _table(sp.cal_Ce0_nF, sp.cal_dCe_nF, sp.cal_y_mm, "mm",
                                      "y_raw = Ce^-1(Ce_hat), the inverse of the calibration curve Ce(y) (Fig. 5)",
                                      x_name="Ce", x_units="nF"),
        "velocity_estimator": "observer" if observer else "derivative",
    }
    out["observer"] = {
        "used": observer,
        "law": "Luenberger observer on (3), forward Euler at T with the model frozen at the observer's y_o: "
               "innov = y_raw - y_o; a = g(y_o) + a22 v_o + a23 x3_o + b21 u - acc f; x3_o <- x3_o + T (h(y_o) + "
               "a33 x3_o); y_o <- y_o + T (v_o + l1 innov); v_o <- v_o + T (a + l2 innov) (a computed before any "
               "update); y_hat = y_o, x2_hat = v_o; u the applied u and f the force measured before this sample",
        "equation": "(3)-(6)",
        "observer_hz": q(sn.observer_hz, "Hz", "bandwidth of the error dynamics w_o / (2 pi)"),
        "damping": q(OBSERVER_DAMPING, "-", "damping ratio zeta of s^2 + 2 zeta w_o s + w_o^2"),
        "l1_per_s": q(_f(sp.observer_l1_per_s), "1/s", "l1 = 2 zeta w_o"),
        "l2_per_s2": q(_f(sp.observer_l2_per_s2), "1/s^2", "l2 = w_o^2"),
        "acc_mm_per_s2_per_N": q(_f(sp.acc_mm_per_s2_per_N), "mm/(s^2 N)", "force-to-acceleration factor 1000 / m",
                                 "(5)"),
        "model_table": {
            "x0": q(_f(m.y0_mm), "mm", "first grid point of y"),
            "dx": q(_f(m.dy_mm), "mm", "grid step of y"),
            "n": q(int(m.values.shape[0]), "-", "number of grid points"),
            "columns": list(OBSERVER_MODEL_COLUMNS),
            "column_units": list(OBSERVER_MODEL_UNITS),
            "values": q(np.asarray(m.values)[:, cols], "per column (column_units)",
                        "the design model's functions of y, axis 0 = grid point, axis 1 = column: g = a21(y) y, a22, "
                        "a23, h = a31(y) y, a33, b21, Ce, Re (Ce and Re serve the initialisation rule)", "(4)-(7)"),
            "interpolation": "linear in y, clamped at the ends (as the other tables) with the cell of y_o shared by "
                             "all columns",
        },
        "initial_state": q([_f(s0.obs_y_mm), _f(s0.obs_x2_mm_per_s), _f(s0.obs_x3)], "[mm, mm/s, -]",
                           "[y_o, v_o, x3_o] = [y0, 0, x3_0]"),
    }
    out["derivative"] = {
        "used": not observer,
        "law": "y_lp <- a_y y_lp + (1 - a_y) y_raw; x2_hat = w_v (y_raw - z_v); z_v <- z_v + (1 - a_v)(y_raw - z_v); "
               "y_hat = y_lp (first-order low-pass and filtered derivative s w_v / (s + w_v), exact ZOH)",
        "y_lowpass_decay": q(_f(sp.y_lowpass_decay), "-", "a_y = exp(-2 pi y_filter_hz T)"),
        "y_filter_hz": q(sn.y_filter_hz, "Hz", "low-pass corner"),
        "velocity_filter_rad_per_s": q(_f(sp.velocity_filter_rad_per_s), "rad/s", "w_v"),
        "velocity_filter_decay": q(_f(sp.velocity_filter_decay), "-", "a_v = exp(-w_v T)"),
        "initial_state": q([_f(s0.y_lp_mm), _f(s0.vf_z_mm)], "[mm, mm]", "[y_lp, z_v] = [y0, y0]"),
    }
    out["initial_state"] = {
        "bandpass_v": q([_f(e0.zv0), _f(e0.zv1)], "kV", "[z0, z1] of the v section"),
        "bandpass_i": q([_f(e0.zi0), _f(e0.zi1)], "uA", "[z0, z1] of the i section"),
        "previous_v_kV": q([_f(e0.v1_kV), _f(e0.v2_kV)], "kV", "band-passed v of samples k-1, k-2 (zeros)"),
        "previous_i_uA": q([_f(e0.i1_uA), _f(e0.i2_uA)], "uA", "band-passed i of samples k-1, k-2 (zeros)"),
        "y_hat_mm": q(_f(s0.y_hat_mm), "mm", "y_hat before the first sample = y0"),
        "x2_hat_mm_per_s": q(_f(s0.x2_hat_mm_per_s), "mm/s", "x2_hat before the first sample = 0"),
        "applied_u_kV2": q(_f(setup.initial.command.u_kV2), "kV^2", "u the first sample's observer update uses"),
        "f_meas_N": q(_f(setup.initial.f_meas_N), "N", "force the first sample's observer update uses (f(0))"),
    }
    out["step_order"] = [
        "1. band-pass v_meas and i_meas (one section each)",
        "2. RLS update (34) with the regression of the previous period",
        "3. Ce_hat = 1/theta[1] (if > 0), clamped to the calibration range; y_raw = Ce^-1(Ce_hat) by the table",
        "4. observer (or low-pass + filtered derivative) -> y_hat, x2_hat, with the applied u and the force measured "
        "before this sample",
    ]
    return out


def describe(df: DesignFile, loaded: LoadedSpec, inputs: SpecIdentity, version: str,
             notes: tuple[str, ...] = ()) -> dict[str, Any]:
    """The controller description of a stored, designed design (the content of controller.json).

    Parameters
    ----------
    df : DesignFile
        From :func:`dea_ic_cli.io.hdf5.read_design`; ``df.design.status`` must be 'designed'.
    loaded : LoadedSpec
        The spec the design runs with (as ``simulate`` chooses it: the file, else the stored text).
    inputs : SpecIdentity
        Identity of ``loaded``.
    version : str
        dea-ic version that writes the export.
    notes : tuple of str
        Stale-chain notes (a spec that changed since the design, used with --force).
    """
    design = df.design
    if not design.designed or design.K is None:
        raise ValueError(f"design status {design.status}: there is no designed K to export")
    spec = loaded.spec
    setups = build_setups(df, loaded)
    rig = setups["rig"]
    return {
        "format": EXPORT_FORMAT,
        "format_version": EXPORT_FORMAT_VERSION,
        "dea_ic_version": version,
        "experiment": spec.name,
        "provenance": {
            "spec_values_sha256": inputs.values_sha256,
            "spec_force_csv_sha256": inputs.force_csv_sha256,
            "design_sha256": df.design_sha256,
            "design_made_from_spec_values_sha256": df.inputs.values_sha256,
            "design_code_version": df.inputs.code_version,
            "design_file_sha256": df.file_sha256,
            "stale_notes": list(notes),
        },
        "conventions": {
            "units": "mm, s, N, kV, kV^2 (u = v^2), uA, nF, kOhm; charge uC = nF kV",
            "force_sign": "f > 0 is compressive and pushes towards y = 0",
            "actuation": "u = v^2 (kV^2) is what the controller computes; the commanded voltage is v = sqrt(u)",
            "normative_tables": "where a function of y is given in closed form and as a table, the table is what the "
                                "emulation interpolates and is normative",
        },
        "rates": {
            "acquisition_hz": q(rig.rates_hz["acquisition"], "Hz", "self-sensing rate (sense step)"),
            "control_hz": q(rig.rates_hz["control"], "Hz", "controller rate (controller step)"),
            "control_divider": q(int(rig.params.control_divider), "acquisition periods",
                                 "the controller runs on every control_divider-th acquisition sample, k = 0, d, 2d, ..."),
        },
        "design": {
            "status": str(design.status),
            "y_domain_mm": q(list(design.y_domain_mm), "mm", "design domain [y_min, y_max]: the guarantees hold "
                                                              "while y stays inside"),
            "lambda": q(float(design.lam), "N/N", "L2-gain bound of f -> z", "(24)"),
            "gamma": q(float(design.gamma), "-", "certified bound on ||K~ W||", "(27), (28)"),
            "hinf_max": q(float(design.verification.hinf_dense.max()),
                          "N/N", "largest frozen-point H-inf norm f -> z on the dense grid", "(24)"),
        },
        "controller": _controller_section(spec, design, setups),
        "sensing": _sensing_section(spec, rig),
        "schedule": [
            "every acquisition sample k (T): measure v and i; sense step -> y_hat, x2_hat",
            "on control samples (k % control_divider == 0): controller step on (y_hat, x2_hat, f_meas) -> applied u, "
            "v_cmd = sqrt(u), held until the next control sample",
            "output: v_in = min(max(v_cmd + V_p sin(w_p t), 0), v_max) to the amplifier",
            "the sense step of sample k uses the u applied and the force measured before sample k's controller step",
        ],
    }
