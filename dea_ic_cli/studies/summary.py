"""The study's tidy table (one row per run: sample x mode) and its summary.

The table is built from the stored fragments in the order the study planned them, and written as
Parquet (pyarrow) and CSV; the summary (Markdown and JSON) is computed from the table only:

- outcome counts and the failure rate (every outcome but 'completed') with its Wilson score
  interval at 95 %;
- quantiles of each metric over the runs where it is finite;
- for every varied parameter, its point-biserial correlation with failure (the Pearson correlation
  of the 0/1 failure indicator with the parameter) and the rank (Spearman) correlation; the one with
  the largest |point-biserial| is named;
- Monte-Carlo: the agreement of the loop certificate with the emulation (certificate passes / fails
  x run completed / failed), and with the emulation judged as the certificate judges: completed *and*
  resting within the static-error limit (``static_error_max_mm`` of the study: the spec's
  ``design.static_error_max_mm`` or the certificate's default) of the desired curve, by the run's
  resting offset ``static_e_i_mm``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..workspace import atomic_output, atomic_write_text
from .store import dumps
from .tasks import CERT_METRICS, METRIC_COLUMNS

WILSON_Z = 1.959963984540054
"""Standard normal quantile of 97.5 %: the two-sided 95 % Wilson score interval."""

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)

SUMMARY_METRICS = ("rms_e_i_mm", "peak_e_i_mm", "static_e_i_mm", "settling_max_s", "sensing_rms_mm", "stroke_mm",
                   "saturation_share", "peak_v_kV")
"""Metrics summarised by quantiles and drawn (the rest of METRIC_COLUMNS are counts and times)."""

FAILURE_OUTCOMES = ("left_domain", "diverged", "saturated", "design_failed", "error")


# ---------------------------------------------------------------------------------------------
# The table
# ---------------------------------------------------------------------------------------------
def build_table(fragments: list[dict[str, Any]], params: list[str], kind: str) -> dict[str, list]:
    """Columns (name -> list, one entry per run) from the fragments, in the given order."""
    cols: dict[str, list] = {"sample": [], "key": [], "mode": []}
    if kind == "montecarlo":
        cols.update(replicate=[], noise_seed=[])
    for p in params:
        cols[p] = []
    cols.update(outcome=[], reason=[], cert_passed=[], cert_binding=[])
    if kind == "montecarlo":
        for m in CERT_METRICS:
            cols[f"cert_{m}"] = []
    else:
        cols.update(design_status=[], gamma=[], worst_lmi_margin=[])
    for m in METRIC_COLUMNS:
        cols[m] = []
    cols["sample_wall_s"] = []
    for frag in fragments:
        ex, cert = frag.get("extra", {}), frag.get("certificate", {}) or {}
        for run in frag["runs"]:
            cols["sample"].append(int(ex.get("draw", ex.get("index", -1))))
            cols["key"].append(frag["key"])
            cols["mode"].append(run["mode"])
            if kind == "montecarlo":
                cols["replicate"].append(int(ex.get("replicate", 0)))
                cols["noise_seed"].append(int(ex.get("noise_seed", -1)))
            for p in params:
                cols[p].append(frag["inputs"].get(p))
            cols["outcome"].append(run["outcome"])
            cols["reason"].append(run.get("reason", ""))
            cols["cert_passed"].append(cert.get("passed"))
            cols["cert_binding"].append(cert.get("binding", ""))
            if kind == "montecarlo":
                for m in CERT_METRICS:
                    cols[f"cert_{m}"].append(_float(cert.get(m)))
            else:
                cols["design_status"].append(ex.get("design_status", ""))
                cols["gamma"].append(_float(ex.get("gamma")))
                cols["worst_lmi_margin"].append(_float(ex.get("worst_lmi_margin")))
            for m in METRIC_COLUMNS:
                v = run.get(m)
                cols[m].append(bool(v) if m == "in_domain" and isinstance(v, bool) else
                               (int(v) if m in ("unsettled_steps", "steps") and _finite(v) else _float(v)))
            cols["sample_wall_s"].append(_float(frag.get("wall_s")))
    return cols


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def write_table(cols: dict[str, list], root: Path) -> tuple[Path, Path]:
    """table.parquet and table.csv in ``root`` (each written atomically)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    fields = []
    for name, values in cols.items():
        if {type(v) for v in values if not _missing(v)} == {bool}:  # a flag: missing entries are null
            values = [None if _missing(v) else v for v in values]
        fields.append(pa.array(values, type=_arrow_type(name, values)))
    table = pa.table(dict(zip(cols, fields)))
    pq_path, csv_path = root / "table.parquet", root / "table.csv"
    with atomic_output(pq_path) as tmp:
        pq.write_table(table, tmp)
    with atomic_output(csv_path) as tmp:
        pacsv.write_csv(table, tmp)
    return pq_path, csv_path


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _arrow_type(name: str, values: list):
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if kinds <= {bool}:
        return pa.bool_()
    if kinds <= {int} and name in ("sample", "replicate", "noise_seed", "unsettled_steps", "steps"):
        return pa.int64()
    if kinds <= {int, float}:
        return pa.float64()
    return pa.string() if kinds <= {str} else None


def read_table(path: Path) -> dict[str, list]:
    """The columns of a stored table.parquet."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pydict()


# ---------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------
def wilson_interval(failures: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (failures of n); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = failures / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _ranks(a: np.ndarray) -> np.ndarray:
    """Average ranks (ties share their mean rank)."""
    order = np.argsort(a, kind="stable")
    r = np.empty(a.size)
    r[order] = np.arange(a.size, dtype=float)
    vals = a[order]
    i = 0
    while i < a.size:
        j = i
        while j + 1 < a.size and vals[j + 1] == vals[i]:
            j += 1
        if j > i:
            r[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return r


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    x, y = x - x.mean(), y - y.mean()
    den = math.sqrt(float((x * x).sum() * (y * y).sum()))
    return float((x * y).sum() / den) if den > 0 else math.nan


def failure_correlations(values: np.ndarray, failed: np.ndarray) -> tuple[float, float]:
    """(point-biserial, rank correlation) of a parameter with the failure indicator; NaN where
    either is constant."""
    ok = np.isfinite(values)
    x, f = values[ok], failed[ok].astype(float)
    if x.size < 3:
        return math.nan, math.nan
    return _pearson(x, f), _pearson(_ranks(x), _ranks(f))


def summarise(cols: dict[str, list], params: list[str], kind: str, study: dict[str, Any]) -> dict[str, Any]:
    """The summary of a table (see the module docstring), per mode."""
    mode_col = np.array(cols["mode"], dtype=object)
    outcome = np.array(cols["outcome"], dtype=object)
    out: dict[str, Any] = {"study": {k: v for k, v in study.items() if k != "keys"}, "modes": {}}
    for mode in dict.fromkeys(cols["mode"]):
        sel = mode_col == mode
        n = int(sel.sum())
        failed = np.isin(outcome[sel], FAILURE_OUTCOMES)
        k = int(failed.sum())
        lo, hi = wilson_interval(k, n)
        m: dict[str, Any] = {"runs": n, "outcomes": {o: int((outcome[sel] == o).sum()) for o in
                                                     ("completed",) + FAILURE_OUTCOMES},
                             "failure_rate": k / n if n else math.nan, "failure_rate_95ci": [lo, hi],
                             "quantiles": {}, "failure_correlation": {}}
        for name in SUMMARY_METRICS:
            v = np.array(cols[name], dtype=float)[sel]
            v = v[np.isfinite(v)]
            m["quantiles"][name] = {"n": int(v.size), **{f"q{int(q * 100):02d}": float(np.quantile(v, q))
                                                          if v.size else math.nan for q in QUANTILES}}
        for p in params:
            vals = np.array([_float(x) for x in np.array(cols[p], dtype=object)[sel]])
            pb, rank = failure_correlations(vals, failed)
            m["failure_correlation"][p] = {"point_biserial": pb, "rank": rank}
        finite = {p: c["point_biserial"] for p, c in m["failure_correlation"].items() if math.isfinite(c["point_biserial"])}
        m["most_correlated_with_failure"] = max(finite, key=lambda p: abs(finite[p])) if finite else None
        if kind == "montecarlo":
            cert = np.array(cols["cert_passed"], dtype=object)[sel]
            run_ok = ~failed
            # completed, but y left the design domain after the warm-up (inside the stop tolerance)
            outside = run_ok & np.array([v is False or v == 0 for v in np.array(cols["in_domain"], dtype=object)[sel]])
            m["certificate_vs_emulation"] = {
                "certificate_passes_run_completes": int(sum((c is True) and r for c, r in zip(cert, run_ok))),
                "certificate_passes_run_fails": int(sum((c is True) and not r for c, r in zip(cert, run_ok))),
                "certificate_fails_run_completes": int(sum((c is False) and r for c, r in zip(cert, run_ok))),
                "certificate_fails_run_fails": int(sum((c is False) and not r for c, r in zip(cert, run_ok))),
                "certificate_not_evaluated": int(sum(c is None for c in cert)),
            }
            m["completed_outside_domain"] = {  # a subset of the completed runs above
                "certificate_passes": int(sum((c is True) and o for c, o in zip(cert, outside))),
                "certificate_fails": int(sum((c is False) and o for c, o in zip(cert, outside))),
            }
            # how well the completed runs track the profile, by verdict: a run can complete (stay in the
            # domain, unsaturated) and still rest off the desired curve, which the certificate's static-error
            # check judges and the outcome does not
            m["completed_rms_e_i_mm"] = completed_by_verdict(np.array(cols["rms_e_i_mm"], dtype=float)[sel], cert,
                                                             run_ok)
            agree = m["certificate_vs_emulation"]
            judged = n - agree["certificate_not_evaluated"]
            m["certificate_agreement_share"] = ((agree["certificate_passes_run_completes"] +
                                                 agree["certificate_fails_run_fails"]) / judged) if judged else math.nan
            m.update(resting_verdict(cert, run_ok, np.array(cols["static_e_i_mm"], dtype=float)[sel],
                                     static_error_limit_of(study)))
        else:
            rms = np.array(cols["rms_e_i_mm"], dtype=float)
            idx = [i for i in np.flatnonzero(sel) if outcome[i] == "completed" and math.isfinite(rms[i])]
            best = sorted(idx, key=lambda i: rms[i])[:5]
            m["best_by_rms_e_i"] = [{**{p: cols[p][i] for p in params}, "rms_e_i_mm": float(rms[i])} for i in best]
            m["designs_failed"] = int((np.array(cols["design_status"], dtype=object)[sel] != "designed").sum())
        out["modes"][mode] = m
    return out


def static_error_limit_of(study: dict[str, Any]) -> float:
    """The study's static-error limit (mm); the certificate's default for a study that did not record one."""
    from ..design.operating import STATIC_ERROR_MAX_MM

    lim = study.get("static_error_max_mm")
    return STATIC_ERROR_MAX_MM if lim is None else float(lim)


def completed_by_verdict(values: np.ndarray, cert: np.ndarray, run_ok: np.ndarray) -> dict[str, dict[str, Any]]:
    """n, median and largest of a per-run metric over the completed runs (finite values only), for the
    runs whose certificate passes and for those whose certificate fails."""
    out = {}
    for key, verdict in (("certificate_passes", True), ("certificate_fails", False)):
        v = values[run_ok & np.array([c is verdict for c in cert], dtype=bool) & np.isfinite(values)]
        out[key] = {"n": int(v.size), "median": float(np.median(v)) if v.size else math.nan,
                    "max": float(v.max()) if v.size else math.nan}
    return out


def resting_verdict(cert: np.ndarray, run_ok: np.ndarray, static_e_i_mm: np.ndarray, limit_mm: float) -> dict[str, Any]:
    """The certificate against the emulation judged as the certificate judges it.

    Parameters
    ----------
    cert : (n,) object
        The per-run certificate verdict: True, False or None (not evaluated).
    run_ok : (n,) bool
        The run completed (no failure outcome).
    static_e_i_mm : (n,) float
        The run's resting offset (``Metrics.static_e_i_mm``; nan where it has none).
    limit_mm : float
        The static-error limit.

    Returns
    -------
    dict
        ``static_error_max_mm``; ``certificate_vs_resting`` (certificate passes / fails x run
        completed resting within the limit / not, and the runs without a certificate);
        ``completed_without_resting_offset`` (completed runs whose offset is nan: counted as not
        resting within); ``certificate_resting_agreement_share``; ``completed_static_e_i_mm`` (n,
        median and largest resting offset of the completed runs by verdict).
    """
    rests = run_ok & (static_e_i_mm <= limit_mm)  # nan compares False
    passes = np.array([c is True for c in cert], dtype=bool)
    fails = np.array([c is False for c in cert], dtype=bool)
    table = {"certificate_passes_run_rests": int((passes & rests).sum()),
             "certificate_passes_run_does_not": int((passes & ~rests).sum()),
             "certificate_fails_run_rests": int((fails & rests).sum()),
             "certificate_fails_run_does_not": int((fails & ~rests).sum()),
             "certificate_not_evaluated": int((~passes & ~fails).sum())}
    judged = int((passes | fails).sum())
    share = (table["certificate_passes_run_rests"] + table["certificate_fails_run_does_not"]) / judged if judged \
        else math.nan
    return {"static_error_max_mm": float(limit_mm), "certificate_vs_resting": table,
            "completed_without_resting_offset": int((run_ok & ~np.isfinite(static_e_i_mm)).sum()),
            "certificate_resting_agreement_share": share,
            "completed_static_e_i_mm": completed_by_verdict(static_e_i_mm, cert, run_ok)}


# ---------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------
def _g(v, fmt: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "never" if v > 0 else "-inf"
    return format(v, fmt) if isinstance(v, (int, float)) else str(v)


def summary_markdown(summary: dict[str, Any], kind: str) -> str:
    st = summary["study"]
    lines = [f"# {kind} study of {st.get('spec_name', '')}", ""]
    for k in ("command", "spec", "design_sha256", "distributions", "grid", "n", "seeds", "seed", "modes",
              "duration_s", "warmup_s", "workers", "samples", "ran", "reused"):
        if k in st:
            v = st[k]
            if isinstance(v, list):
                v = "; ".join(str(x) for x in v)
            lines.append(f"- {k}: {v}")
    lines.append("")
    for mode, m in summary["modes"].items():
        lo, hi = m["failure_rate_95ci"]
        lines += [f"## {mode} runs", "",
                  f"{m['runs']} runs; failure rate {_g(m['failure_rate'], '.1%')} (95 % Wilson interval "
                  f"{_g(lo, '.1%')} - {_g(hi, '.1%')})", "",
                  "| outcome | runs |", "|---|---|"]
        lines += [f"| {o} | {c} |" for o, c in m["outcomes"].items() if c]
        lines += ["", "| metric | n | q05 | q25 | median | q75 | q95 |", "|---|---|---|---|---|---|---|"]
        for name, q in m["quantiles"].items():
            lines.append(f"| {name} | {q['n']} | " + " | ".join(_g(q[f"q{int(x * 100):02d}"]) for x in QUANTILES) + " |")
        if m["failure_correlation"]:
            lines += ["", "| parameter | point-biserial r with failure | rank correlation |", "|---|---|---|"]
            lines += [f"| {p} | {_g(c['point_biserial'], '+.3f')} | {_g(c['rank'], '+.3f')} |"
                      for p, c in m["failure_correlation"].items()]
            top = m["most_correlated_with_failure"]
            lines += ["", f"Most correlated with failure: {top}" if top else
                      "No parameter correlates with failure (no failures, or none but failures)."]
        if kind == "montecarlo":
            a = m["certificate_vs_emulation"]
            lines += ["", "| loop certificate | run completed | run failed |", "|---|---|---|",
                      f"| passes | {a['certificate_passes_run_completes']} | {a['certificate_passes_run_fails']} |",
                      f"| fails | {a['certificate_fails_run_completes']} | {a['certificate_fails_run_fails']} |",
                      "", f"Certificate and emulation agree on {_g(m['certificate_agreement_share'], '.1%')} of the "
                          f"runs judged ({a['certificate_not_evaluated']} without a certificate).",
                      "", f"Completed runs whose y left the design domain after the warm-up (inside the emulation's "
                          f"stop tolerance): {m['completed_outside_domain']['certificate_passes']} where the "
                          f"certificate passes, {m['completed_outside_domain']['certificate_fails']} where it fails."]
            lines += _by_verdict_markdown(m["completed_rms_e_i_mm"], "RMS e_i")
            lines += _resting_markdown(m)
        else:
            lines += ["", f"Designs failed: {m['designs_failed']}"]
            if m["best_by_rms_e_i"]:
                lines += ["", "Lowest RMS interaction error (completed runs):", ""]
                lines += [f"- {', '.join(f'{k} = {_g(v)}' for k, v in b.items())}" for b in m["best_by_rms_e_i"]]
        lines.append("")
    return "\n".join(lines)


def _resting_markdown(m: dict[str, Any]) -> list[str]:
    """The certificate against "completed and resting within the limit" (see :func:`resting_verdict`)."""
    a, lim = m["certificate_vs_resting"], m["static_error_max_mm"]
    lines = ["", f"Judged as the certificate judges (its static-error check): a run succeeds when it completed and "
                 f"rests within {_g(lim * 1e3, '.3g')} um of the desired curve (resting offset static_e_i_mm, the "
                 f"mean line of e_i over the samples at rest, at most {_g(lim, '.3g')} mm).", "",
             "| loop certificate | completed, resting within the limit | failed, or resting farther |", "|---|---|---|",
             f"| passes | {a['certificate_passes_run_rests']} | {a['certificate_passes_run_does_not']} |",
             f"| fails | {a['certificate_fails_run_rests']} | {a['certificate_fails_run_does_not']} |",
             "", f"Certificate and emulation agree on {_g(m['certificate_resting_agreement_share'], '.1%')} of the runs "
                 f"judged this way ({a['certificate_not_evaluated']} without a certificate; "
                 f"{m['completed_without_resting_offset']} completed runs without a resting offset count as "
                 f"resting farther)."]
    return lines + _by_verdict_markdown(m["completed_static_e_i_mm"], "resting offset")


def _by_verdict_markdown(r: dict[str, dict[str, Any]], what: str) -> list[str]:
    """The table of :func:`completed_by_verdict` (a metric in mm, named ``what``)."""
    return ["", f"| loop certificate | completed runs | median {what} (mm) | largest {what} (mm) |", "|---|---|---|---|"] + \
        [f"| {label} | {r[key]['n']} | {_g(r[key]['median'])} | {_g(r[key]['max'])} |"
         for label, key in (("passes", "certificate_passes"), ("fails", "certificate_fails"))]


def write_summary(summary: dict[str, Any], kind: str, root: Path) -> tuple[Path, Path]:
    md, js = root / "summary.md", root / "summary.json"
    atomic_write_text(md, summary_markdown(summary, kind))
    atomic_write_text(js, dumps(summary))
    return md, js
