"""What each command reports, as plain data (the ``--json`` document) and as text lines.

Functions here read the core result objects (Design, Verification, Statics, Metrics, batch rows)
and return dicts of JSON types or lists of lines; they print nothing and know nothing of the
command line (:mod:`dea_ic_cli.output` prints, :mod:`dea_ic_cli.cli` decides what).  Paths are
shown as :func:`~dea_ic_cli.output.show_path` shows them.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from typing import Any

import numpy as np

from .output import show_path

WRAP_CHARS = 100
"""Width at which long lists (settling times) are wrapped, with their indent."""


def _f(x) -> float | None:
    """A float for JSON (None for a missing value; the output layer turns nan/inf into null)."""
    return None if x is None else float(x)


def _span(lo: float, hi: float, digits: int = 4) -> str:
    return f"{lo:.{digits}g} to {hi:.{digits}g}"


# ---------------------------------------------------------------------------------------------
# design, verify
# ---------------------------------------------------------------------------------------------
DESIGN_STATUS_TEXT = {"designed": "DESIGNED and verified", "infeasible": "INFEASIBLE",
                      "numerically_unsolved": "NUMERICALLY UNSOLVED", "verification_failed": "VERIFICATION FAILED"}


def checks_data(checks) -> list[dict[str, Any]]:
    from .design.checks import data

    return [data(c) for c in checks]


def uncertain_worst(v):
    """(metric, worst sample, worst value, y there, rank correlations (P,)) per uncertain metric: the
    dense-grid metrics, then the operating-point ones (the least u headroom is the worst)."""
    from .design.operating import OP_METRICS
    from .design.verify import UNCERTAIN_METRICS

    for i, name in enumerate(UNCERTAIN_METRICS):
        col = v.uncertain_worst_by_sample[:, i]
        j = int(np.argmax(col))
        yield name, j, float(col[j]), float(v.uncertain_worst_y_by_sample[j, i]), v.uncertain_drivers[i]
    if v.uncertain_op_worst_by_sample is not None:
        for i, name in enumerate(OP_METRICS):
            col = v.uncertain_op_worst_by_sample[:, i]
            j = int(np.argmin(col)) if name == "op_u_headroom" else int(np.argmax(col))
            yield name, j, float(col[j]), float(v.uncertain_op_y_by_sample[j, i]), v.uncertain_op_drivers[i]


def uncertainty_data(v) -> dict[str, Any]:
    """Worst case per uncertain metric: value, where (y and sample), and the driving parameters."""
    out: dict[str, Any] = {"note": "verified on samples of the parameter box, not proven for the box",
                           "parameters": list(v.uncertain_parameter_names), "samples": v.uncertain_samples.tolist(),
                           "sample_kinds": list(v.uncertain_sample_kinds), "worst_sample": v.worst_sample,
                           "metrics": {}}
    for name, j, val, y, drv in uncertain_worst(v):
        out["metrics"][name] = dict(worst=val, sample=j, y_mm=y,
                                    rank_correlation=dict(zip(v.uncertain_parameter_names, (float(c) for c in drv))))
    out["calibration_bias_mm_max"] = float(np.max(v.uncertain_calibration_bias_mm))
    return out


def uncertainty_lines(v) -> list[str]:
    """Human-readable worst cases of the uncertainty checks."""
    names = v.uncertain_parameter_names
    lines = [f"uncertainty: {v.uncertain_samples.shape[0]} plant samples of {', '.join(names)} "
             f"(verified on these samples, not proven for the box)"]
    for name, j, val, y, corr in uncertain_worst(v):
        pars = ", ".join(f"{n} = {x:.4g}" for n, x in zip(names, v.uncertain_samples[j]))
        drivers = sorted(zip(names, corr), key=lambda t: -abs(t[1]) if np.isfinite(t[1]) else 0)
        drv = ", ".join(f"{n} ({c:+.2f})" for n, c in drivers if np.isfinite(c))
        lines.append(f"  worst {name}: {val:.4g} at y = {y:.3f} mm, sample {j} ({pars}); rank correlation: "
                     f"{drv or 'n/a'}")
    lines.append(f"  calibration bias (nominal Ce(y) on a sampled plant): up to "
                 f"{np.max(v.uncertain_calibration_bias_mm) * 1e3:.0f} um")
    return lines


def verification_lines(v) -> list[str]:
    lines = [f"  {c.describe()}" for c in v.checks]
    if v.uncertain_samples is not None:
        lines += uncertainty_lines(v)
    return lines


def design_data(d, exp) -> dict[str, Any]:
    v = d.verification
    return {
        "spec": exp.name, "status": str(d.status), "K": None if d.K is None else [float(k) for k in d.K],
        "K_candidate": None if d.K_candidate is None else [float(k) for k in d.K_candidate],
        "K_units": list(d.K_element_units), "state_names": list(d.state_names), "state_units": list(d.state_units),
        "gamma": _f(d.gamma), "norm_KW": _f(d.norm_KW), "lambda": float(d.lam),
        "y_domain_mm": list(d.y_domain_mm), "domain": domain_data(d.domain),
        "formulation": d.formulation, "formulation_note": d.formulation_note or None,
        "weight_search": weight_search_data(d.weight_search),
        "robust_design_samples": None if d.design_samples is None else np.asarray(d.design_samples).tolist(),
        "worst_lmi_margin": None if v is None else v.worst_lmi_margin,
        "hinf_max": None if v is None else float(v.hinf_dense.max()),
        "spectral_abscissa_max": None if v is None else float(v.spectral_abscissa_dense.max()),
        "checks": [] if v is None else checks_data(v.checks),
        "uncertainty": None if v is None or v.uncertain_samples is None else uncertainty_data(v),
        "worst_plant": d.worst_plant_label or None,
        "advice": d.advice, "timings_s": d.timings_s,
        "solver_attempts": [dict(solver=a.solver, settings=a.settings, status=a.status, seconds=a.solve_s)
                            for a in d.attempts],
        "design_file": show_path(exp.design_path if d.designed else exp.failed_design_path),
    }


def weight_search_data(w) -> dict[str, Any] | None:
    """The weight search after a failed rig-loop check: the chosen scale (None: none passed) and every candidate."""
    if w is None:
        return None
    return {"state": w.state, "scale": _f(w.scale) if w.found else None, "stop": w.stop,
            "start_rig_shortfall": _f(w.start_rig_shortfall), "seconds": w.seconds,
            "candidates": [{k: (_f(v) if isinstance(v, float) else v) for k, v in dataclasses.asdict(st).items()}
                           for st in w.steps]}


def domain_data(c) -> dict[str, Any] | None:
    """The auto domain: what was chosen, the limits and why each end stopped, every trial."""
    if c is None:
        return None
    keys = ("y_min_mm", "y_max_mm", "f_min_N", "f_max_N", "y_star_min_mm", "y_star_max_mm", "start_min_mm",
            "start_max_mm", "limit_min_mm", "limit_max_mm", "limit_min_reason", "limit_max_reason", "transient_down_mm",
            "transient_up_mm", "required_min_mm", "required_max_mm", "stop_min", "stop_max", "search_grid_points",
            "search_s")
    out: dict[str, Any] = {k: getattr(c, k) for k in keys}
    out["trials"] = [dataclasses.asdict(t) for t in c.trials]
    return out


def design_lines(d, exp) -> list[str]:
    written = exp.design_path if d.designed else exp.failed_design_path
    lines = [f"experiment: {exp.name} (now current)  ->  {show_path(written)}"]
    if d.domain is not None:
        lines += d.domain.explain()
    else:
        lines.append(f"domain: explicit {d.y_domain_mm[0]:g}-{d.y_domain_mm[1]:g} mm")
    form = "continuous (24)" if d.formulation == "continuous" else "sampled-data: (24) and its counterpart at the control rate"
    lines.append(f"formulation: {form}" + (f"; {d.formulation_note}" if d.formulation_note else ""))
    if d.weight_search is not None:
        lines.append(d.weight_search.explain())
    if d.design_samples is not None:
        lines.append(f"robust design: the LMIs hold for the nominal plant and {len(d.design_samples)} plant samples of "
                     f"the uncertainty box")
    gain = d.gain
    if gain is not None:
        terms = ", ".join(f"{k:.4g} {u}" for k, u in zip(gain, d.K_element_units))
        label = "K" if d.K is not None else "candidate gain (FAILED verification, not a result)"
        lines.append(f"{label} = [{terms}]  on x_m = [{', '.join(d.state_names)}]")
        lines.append(f"gamma = {d.gamma:.4g} (bound), ||K~ W|| = {d.norm_KW:.4g}, lambda = {d.lam:g}")
    if d.verification is not None:
        lines += verification_lines(d.verification)
    t = d.timings_s
    lines.append(f"build {t['build']:.2f} s, solve {t['solve']:.2f} s, verify {t['verify']:.2f} s"
                 + (f", domain search {t['domain']:.1f} s" if "domain" in t else "") + f", total {t['total']:.1f} s")
    lines.append(f"status: {DESIGN_STATUS_TEXT.get(str(d.status), str(d.status))}")
    if d.advice and d.designed:  # a refused design's advice is its error line (pipeline.raise_for_design_status)
        lines.append(f"advice: {d.advice}")
    if not d.designed:
        kept = (f"{show_path(exp.design_path)} (the previous good design) is unchanged and stays in use"
                if exp.design_path.exists() else f"there is no good design {show_path(exp.design_path)} to fall back on")
        lines.append(f"the failed attempt is kept in {show_path(exp.failed_design_path)}; {kept}")
    return lines


# ---------------------------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------------------------
def settling_stats(settling_times_s) -> dict[str, Any]:
    """Count, median and worst of the settled steps, and how many never settled (nan or inf)."""
    st = np.asarray([float(x) for x in settling_times_s], dtype=float)
    done = st[np.isfinite(st)]
    return {"steps": int(st.size), "never_settled": int(st.size - done.size),
            "median_s": float(np.median(done)) if done.size else None,
            "worst_s": float(done.max()) if done.size else None}


def settling_line(settling_times_s) -> str | None:
    """One line however many steps: 'settling: 60 steps, median 0.120 s, worst 0.340 s, 2 never settled'."""
    s = settling_stats(settling_times_s)
    if not s["steps"]:
        return None
    parts = [f"{s['steps']} step{'s' if s['steps'] != 1 else ''}"]
    if s["median_s"] is not None:
        parts += [f"median {s['median_s']:.3f} s", f"worst {s['worst_s']:.3f} s"]
    if s["never_settled"]:
        parts.append(f"{s['never_settled']} never settled")
    return "settling: " + ", ".join(parts)


def settling_details(settling_times_s, indent: str) -> list[str]:
    """Every settling time, wrapped (for --verbose); 'never' for a step that never settled."""
    items = [f"{x:.3f}" if math.isfinite(float(x)) else "never" for x in settling_times_s]
    if not items:
        return []
    return textwrap.wrap("settling after each step (s): " + ", ".join(items), WRAP_CHARS, initial_indent=indent,
                         subsequent_indent=indent + "  ")


def rest_line(static_e_i_mm: float | None) -> str:
    """Where the run rests against the desired curve (``Metrics.static_e_i_mm``), for the summary."""
    from .sim.metrics import REST_DELAY_S  # (numba: only where runs are shown)

    if static_e_i_mm is None:
        return "resting offset |e_i|: not stored (traces written by an older dea-ic)"
    if not math.isfinite(static_e_i_mm):
        return (f"resting offset |e_i|: no sample at rest (each within {REST_DELAY_S:g} s of a force step, or before "
                "the warm-up)")
    return f"resting offset |e_i| {static_e_i_mm * 1e3:.1f} um (mean line over the samples at rest)"


def run_data(res) -> dict[str, Any]:
    """One experiment's simulate outcome: per mode the status, times and metrics."""
    runs = {}
    for m, met in res.metrics.items():
        status, msg, wall, t_end = res.statuses[m]
        runs[m] = {"status": str(status), "message": msg, "simulated_s": float(t_end), "wall_s": float(wall),
                   "metrics": dataclasses.asdict(met), "settling": settling_stats(met.settling_times_s)}
    path = res.traces_path or res.exp.traces_path
    return {"name": res.exp.name, "traces_file": show_path(path), "storage_dtype": res.storage[0],
            "storage_compression": res.storage[1], "truth": res.truth,
            "truth_parameters": dict(res.truth_parameters), "runs": runs}


def truth_text(truth: str, parameters: dict[str, float]) -> str:
    """'nominal plant' or 'worst-case plant (C10_MPa = 0.153, E_v_MPa = 0.27)'."""
    if truth == "nominal" and not parameters:
        return "nominal plant"
    return f"{truth} plant" + (" (" + ", ".join(f"{n} = {v:.4g}" for n, v in parameters.items()) + ")"
                               if parameters else "")


def run_lines(res, verbose: bool = False) -> list[str]:
    lines = []
    for m, met in res.metrics.items():
        status, msg, wall, t_end = res.statuses[m]
        lines.append(f"  {m:5s} {status}: {t_end:.2f} s simulated in {wall:.2f} s wall, writing included "
                     f"({t_end / max(wall, 1e-9):.0f}x real time), truth: {truth_text(res.truth, res.truth_parameters)}")
        sensing = ("y measured (ideal mode)" if m == "ideal"
                   else f"sensing RMS {met.sensing_rms_mm * 1e3:.1f} um")
        lines.append(f"        RMS e_i {met.rms_e_i_mm * 1e3:.1f} um, peak {met.peak_e_i_mm * 1e3:.1f} um, stroke "
                     f"{met.stroke_mm:.3f} mm, {sensing}, saturated "
                     f"{met.saturation_share:.1%}, peak v {met.peak_v_kV:.3f} kV, in domain {met.in_domain}")
        lines.append(f"        {rest_line(met.static_e_i_mm)}")
        st = settling_line(met.settling_times_s)
        if st:
            lines.append(f"        {st}")
            if verbose:
                lines += settling_details(met.settling_times_s, "        ")
    lines.append(f"  -> {show_path(res.traces_path or res.exp.traces_path)} ({', '.join(res.storage)})")
    return lines


# ---------------------------------------------------------------------------------------------
# statics
# ---------------------------------------------------------------------------------------------
def _windows(w) -> list[list[float]]:
    return [] if w is None else [[float(a), float(b)] for a, b in np.asarray(w).reshape(-1, 2)]


def _covered(lo: float, hi: float, windows) -> bool | None:
    """Whether one window holds every force of [lo, hi] (None without windows stored)."""
    if windows is None:
        return None
    return any(a <= lo and hi <= b for a, b in np.asarray(windows).reshape(-1, 2))


def _box_windows_data(w, f_range) -> dict[str, Any]:
    return {"voltages_kV": list(w.v_kV), "windows_N": _windows(w.windows_N),
            "binding_lo": [{"plant": int(j), "parameters": dict(zip(w.names, map(float, w.values[j]))),
                            "kind": w.labels[j]} for j in w.binding_lo],
            "binding_hi": [{"plant": int(j), "parameters": dict(zip(w.names, map(float, w.values[j]))),
                            "kind": w.labels[j]} for j in w.binding_hi],
            "tied_lo": list(w.tied_lo), "tied_hi": list(w.tied_hi),
            "force_range_inside": None if f_range is None else bool(w.covers(*f_range))}


def box_statics_data(box, f_range) -> dict[str, Any] | None:
    """The box's force windows for --json (None without a box)."""
    if box is None:
        return None
    return {"parameters": list(box.ideal.names), "plants": len(box.ideal.labels),
            "ideal": _box_windows_data(box.ideal, f_range), "usable": _box_windows_data(box.usable, f_range)}


def box_statics_lines(box, f_range) -> list[str]:
    """What every sampled plant of the box can hold, and which plant binds each end."""
    if box is None:
        return []
    n = len(box.ideal.labels)
    lines = [f"over the uncertainty box ({', '.join(box.ideal.names)}; the nominal plant and the {n - 1} plant samples "
             f"verification uses), forces every plant can hold:"]
    for w, what in ((box.ideal, "ideal mode"), (box.usable, "usable in rig mode")):
        lines.append(f"  {w.v_kV[0]:g} to {w.v_kV[1]:g} kV ({what}): {_window_text(w.windows_N)}")
        for k, (a, b) in enumerate(w.windows_N):
            if b <= 0:
                continue
            def alike(n):
                return f" and {n} other plant{'s' if n > 1 else ''} alike" if n else ""
            lines.append(f"    {a:.4g} N set by {w.describe(w.binding_lo[k])}{alike(w.tied_lo[k])}; {b:.4g} N set by "
                         f"{w.describe(w.binding_hi[k])}{alike(w.tied_hi[k])}")
    if f_range is not None:
        lo, hi = f_range
        if box.usable.covers(lo, hi):
            verdict = "inside the box's usable window"
        elif box.ideal.covers(lo, hi):
            verdict = "inside the box's 0-v_max window but not its usable one: some plant's rig run saturates u"
        else:
            verdict = "OUTSIDE the box's window: some sampled plant cannot hold it"
        lines.append(f"  force range of the experiment {_span(lo, hi)} N: {verdict}")
    return lines


def statics_data(loaded, s, box=None) -> dict[str, Any]:
    spec = loaded.spec
    r = s.region
    ys = None if r is None else r.y_star_mm[np.isfinite(r.y_star_mm)]
    f_range = None if r is None else (float(r.f_N.min()), float(r.f_N.max()))
    return {"box": box_statics_data(box, f_range),
        "spec": show_path(loaded.path) if loaded.path else loaded.name, "name": spec.name,
        "plant": s.plant_kind, "profile": {"kind": s.profile_kind, "k_star_N_per_mm": s.k_star_N_per_mm,
                                           "y0_star_mm": s.y0_star_mm},
        "v_max_kV": s.v_max_kV, "usable_v_kV": None if s.usable_v_kV is None else [float(v) for v in s.usable_v_kV],
        "force_windows_N": _windows(s.force_windows_N), "usable_force_windows_N": _windows(s.usable_force_windows_N),
        "unstable_band_0V_mm": _windows(s.unstable_band_0V_mm),
        "unstable_band_vmax_mm": _windows(s.unstable_band_vmax_mm),
        "zero_force_equilibria": [{"v_kV": float(v), "y_mm": float(y), "stable": bool(st)} for v, y, st in
                                  zip(s.equilibria_f0_v_kV, s.equilibria_f0_y_mm, s.equilibria_f0_stable)],
        "force_range_N": None if r is None else [float(r.f_N.min()), float(r.f_N.max())],
        "desired_y_mm": None if ys is None or not ys.size else [float(ys.min()), float(ys.max())],
        "inside_force_range": None if r is None else bool(r.ok),
        "inside_usable": None if r is None else _covered(float(r.f_N.min()), float(r.f_N.max()),
                                                         s.usable_force_windows_N),
        "reachable_mm": None if s.reachable_mm is None else [float(v) for v in s.reachable_mm],
        "design_domain_mm": [spec.design.y_min_mm, spec.design.y_max_mm],
        "design_domain": spec.design.domain,
        "auto_domain": _auto_domain(loaded),
        "scan_mm": [float(s.y_mm[0]), float(s.y_mm[-1])],
    }


def _auto_domain(loaded) -> dict[str, Any] | None:
    """Where an auto design domain starts and may grow (for an auto spec with a force range)."""
    if loaded.spec.design.domain != "auto":
        return None
    from .design.synthesis import auto_domain_bounds
    from .model.build import force_range

    if force_range(loaded.spec, loaded.path.parent if loaded.path else None) is None:
        return None
    start, (lo, lo_why), (hi, hi_why) = auto_domain_bounds(loaded)
    return {"start_mm": [float(start[0]), float(start[1])], "limits_mm": [float(lo), float(hi)],
            "limit_reasons": [lo_why, hi_why]}


def _window_text(w, unit: str = "N") -> str:
    if w is None or not len(w):
        return "none"
    parts = []
    for a, b in np.asarray(w).reshape(-1, 2):
        tag = " (tensile)" if b <= 0 else ""
        parts.append(f"{_span(a, b)} {unit}{tag}")
    return ", ".join(parts)


def statics_lines(loaded, s, box=None) -> list[str]:
    """What a user needs to pick forces and a design domain, in the order they are needed."""
    spec = loaded.spec
    uv = s.usable_v_kV if s.usable_v_kV is not None else np.array([0.0, s.v_max_kV])
    probe_V = 1e3 * float(uv[0])
    lines = [f"{show_path(loaded.path) if loaded.path else spec.name}: {s.plant_kind} plant, {s.profile_kind} profile "
             f"(k* = {s.k_star_N_per_mm:g} N/mm, y0* = {s.y0_star_mm:g} mm), v_max = {s.v_max_kV:g} kV",
             "forces the actuator can hold on the desired profile (desired point between the static curves):",
             f"  0 to {s.v_max_kV:g} kV (ideal mode):    {_window_text(s.force_windows_N)}",
             f"  {uv[0]:g} to {uv[1]:g} kV (usable in rig mode: v_max minus the {probe_V:g} V probe): "
             f"{_window_text(s.usable_force_windows_N)}"]
    r = s.region
    if r is not None:
        ys = r.y_star_mm[np.isfinite(r.y_star_mm)]
        lo, hi = float(r.f_N.min()), float(r.f_N.max())
        if not r.ok:
            verdict = "OUTSIDE the 0-v_max window for " + ", ".join(f"{_span(a, b)} N" for a, b in r.offending_ranges())
        elif _covered(lo, hi, s.usable_force_windows_N) is False:
            verdict = "inside the 0-v_max window but not the usable one: rig runs will saturate u at its ends"
        else:
            verdict = "inside the usable window"
        lines.append(f"force range of the experiment: {_span(lo, hi)} N, {verdict}")
        if ys.size:
            lines.append(f"  desired displacement over it: y* = {ys.min():.2f} to {ys.max():.2f} mm")
    else:
        lines.append("force range of the experiment: unknown (set design.f_min_N and f_max_N)")
    if s.reachable_mm is not None:
        lines.append(f"  static equilibria reachable with u in [0, {s.v_max_kV ** 2:g}] kV^2 over that range: "
                     f"y = {s.reachable_mm[0]:.2f} to {s.reachable_mm[1]:.2f} mm")
    bands0 = ", ".join(f"{_span(a, b, 3)} mm" for a, b in s.unstable_band_0V_mm) or "none"
    bandsv = ", ".join(f"{_span(a, b, 3)} mm" for a, b in s.unstable_band_vmax_mm) or "none"
    lines.append(f"open-loop unstable (static curve rising with y): {bands0} at 0 V; {bandsv} at {s.v_max_kV:g} kV")
    eq = []
    for v in np.unique(s.equilibria_f0_v_kV):
        sel = s.equilibria_f0_v_kV == v
        pts = ", ".join(f"{y:.3g}{'' if st else ' (unstable)'}" for y, st in
                        zip(s.equilibria_f0_y_mm[sel], s.equilibria_f0_stable[sel]))
        eq.append(f"{v:g} kV: {pts} mm")
    lines.append("zero-force equilibria: " + ("; ".join(eq) if eq else "none in the scan"))
    lines += box_statics_lines(box, None if r is None else (float(r.f_N.min()), float(r.f_N.max())))
    d = spec.design
    if d.domain == "auto":
        a = _auto_domain(loaded)
        if a is None:
            lines.append("design domain: auto, but the force range is unknown (set design.f_min_N and f_max_N)")
        else:
            held = " (y*(f) and the box's sampled plants' static equilibria, widened by the margin)" if box else ""
            lines.append(f"design domain: auto, starting at {_span(*a['start_mm'], 3)} mm{held} and growing at most to "
                         f"{_span(*a['limits_mm'], 3)} mm while the loop certificate passes")
            lines.append(f"  lower limit: {a['limit_reasons'][0]}; upper limit: {a['limit_reasons'][1]}")
        return lines
    lines.append(f"design domain of the spec: {d.y_min_mm:g} to {d.y_max_mm:g} mm"
                 + _domain_verdict(s, d.y_min_mm, d.y_max_mm))
    if s.reachable_mm is not None and (s.reachable_mm[0] < d.y_min_mm or s.reachable_mm[1] > d.y_max_mm):
        lines.append("  the reachable equilibria extend beyond it: the design's guarantees hold while y stays inside, "
                     "and simulate stops a run that leaves it")
    return lines


def _domain_verdict(s, lo: float, hi: float) -> str:
    r = s.region
    if r is None:
        return ""
    ys = r.y_star_mm[np.isfinite(r.y_star_mm)]
    if not ys.size:
        return ""
    if ys.min() >= lo and ys.max() <= hi:
        return f" (holds the desired displacements, {ys.min() - lo:.2f} / {hi - ys.max():.2f} mm to spare)"
    return " (does NOT hold every desired displacement: widen it)"


# ---------------------------------------------------------------------------------------------
# batch
# ---------------------------------------------------------------------------------------------
def batch_row_line(r) -> str:
    return (f"{'FAIL' if r.failed else 'ok  '} {r.spec:12s} {r.steps:24s} {r.wall_s:7.1f} s"
            + (f"  {r.error}" if r.failed else ""))
