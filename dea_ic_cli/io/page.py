"""The batch as a page: ``<out>/index.html``, a static HTML summary of every experiment.

One self-contained file (inline CSS, no script, no external assets, no server): the summary
table of the batch (status coloured, steps that never settled and saturated runs marked), the
verification margins of each design (continuous, sampled-data and rig loop decay, noise of u),
and per experiment thumbnails of its figures linking to the full images and to its files.  Every
link is relative to the page, so the results folder can be copied or archived as it is.
Values come from the batch rows and from each experiment's design.h5 (read, never recomputed).
"""

from __future__ import annotations

import html
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..design.checks import Kind, Scope, find
from ..errors import ResultFileError
from ..workspace import DESIGN_FILE, FIGURES_DIR, TRACES_FILE

MANIFEST = "manifest.json"
FIGURE_ORDER = ("run_", "sensing_", "statics", "frequency", "verification", "capacitance")
"""Thumbnails in this order (by file-name prefix): the runs first, then the design."""
THUMB_WIDTH_PX = 260

MARGIN_CHECKS = (
    ((Kind.LMI24, Kind.BMI19), "LMI (24), dense grid"),
    ((Kind.SPECTRAL_ABSCISSA,), "continuous: slowest decay (1/s)"),
    ((Kind.HINF,), "continuous: H-inf f -> z"),
    ((Kind.SAMPLED_DECAY,), "sampled-data: slowest decay (1/s)"),
    ((Kind.SAMPLED_L2,), "sampled-data: l2 gain"),
    ((Kind.RIG_DECAY,), "rig: slowest decay (1/s)"),
    ((Kind.RIG_NOISE,), "rig: noise RMS of u / range"),
)
"""The verification checks shown as margins (check kinds, column heading): nominal plant, dense grid."""

CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 2em; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; vertical-align: top; }
th { background: #f2f2f2; } td.text { text-align: left; max-width: 32em; }
tr.ok td.status { background: #d8f3dc; } tr.fail td.status { background: #ffd6d6; font-weight: bold; }
td.pass { background: #eef9f0; } td.bad { background: #ffd6d6; font-weight: bold; }
.mark { display: inline-block; padding: 0 0.35em; border-radius: 0.3em; font-size: 0.8em; margin: 0.1em;
        background: #ffe8a3; border: 1px solid #d9b84a; white-space: nowrap; }
.mark.never { background: #ffd6d6; border-color: #d98a8a; }
.figures { display: flex; flex-wrap: wrap; gap: 0.6em; }
.figures figure { margin: 0; } .figures figcaption { font-size: 0.8em; text-align: center; }
.figures img { width: THUMB_PXpx; border: 1px solid #ccc; }
.files { font-size: 0.85em; } .note { color: #666; font-size: 0.85em; }
""".replace("THUMB_PX", str(THUMB_WIDTH_PX))


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _num(v: float, digits: int = 4, scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float) and math.isinf(v):
        return "never"
    return f"{v * scale:.{digits}g}"


def _link(href: str, text: str) -> str:
    return f'<a href="{_e(href)}">{_e(text)}</a>'


def _design_of(results_dir: Path):
    """The stored design of an experiment, None when there is none or it cannot be read."""
    from .hdf5 import read_design

    p = results_dir / DESIGN_FILE
    if not p.exists():
        return None
    try:
        return read_design(p).design
    except ResultFileError:
        return None


def _marks(row) -> str:
    """Badges for the runs that need a second look: steps that never settled (any mode) and
    runs that sat at a voltage limit (the batch's short run warnings)."""
    out = []
    for w in filter(None, (x.strip() for x in row.warnings.split(";"))):
        if "never settled" in w:
            out.append(f'<span class="mark never">{_e(w)}</span>')
        elif "saturated" in w:
            out.append(f'<span class="mark">{_e(w)}</span>')
    return "".join(out)


def _summary_table(rows) -> str:
    head = ("spec", "status", "design", "gamma", "LMI margin", "RMS e_i ideal [µm]", "RMS e_i rig [µm]",
            "worst settling rig [s]", "marks",
            "resting offset rig [µm]", "sensing RMS [µm]", "peak v [kV]", "steps", "wall [s]", "error")
    out = ["<table>", "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for r in rows:
        cls = "fail" if r.failed else "ok"
        cells = [f'<td class="text"><a href="#{_e(r.spec)}">{_e(r.spec)}</a></td>',
                 f'<td class="status">{"FAIL" if r.failed else "ok"}</td>',
                 f'<td class="text">{_e(r.design)}</td>', f"<td>{_num(r.gamma)}</td>",
                 f"<td>{_num(r.worst_lmi_margin, 3)}</td>", f"<td>{_num(r.rms_e_i_ideal_mm, 3, 1e3)}</td>",
                 f"<td>{_num(r.rms_e_i_rig_mm, 3, 1e3)}</td>", f"<td>{_num(r.settling_rig_s, 3)}</td>",
                 f'<td class="text">{_marks(r)}</td>', f"<td>{_num(r.rest_offset_rig_mm, 3, 1e3)}</td>",
                 f"<td>{_num(r.sensing_rms_mm, 3, 1e3)}</td>",
                 f"<td>{_num(r.peak_v_kV, 4)}</td>", f'<td class="text">{_e(r.steps)}</td>',
                 f"<td>{r.wall_s:.1f}</td>", f'<td class="text">{_e(r.error)}</td>']
        out.append(f'<tr class="{cls}">' + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _margins_table(designs: dict[str, Any]) -> str:
    """value / limit of each check of MARGIN_CHECKS per design, coloured by pass/fail."""
    head = ["spec"] + [h for _, h in MARGIN_CHECKS]
    out = ["<table>", "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for name, d in designs.items():
        v = None if d is None else d.verification
        cells = [f'<td class="text"><a href="#{_e(name)}">{_e(name)}</a></td>']
        for kinds, _ in MARGIN_CHECKS:
            c = None if v is None else find(v.checks, *kinds, scopes=[Scope.DENSE_GRID])
            if c is None:
                cells.append("<td></td>")
                continue
            at = f" at {c.where_y_mm:.2f} mm" if c.where_y_mm is not None else ""
            cells.append(f'<td class="{"pass" if c.passed else "bad"}" title="{_e(c.describe())}">'
                         f"{_num(c.value, 3)} {_e(c.relation)} {_num(c.limit, 3)}{_e(at)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _figure_key(p: Path) -> tuple[int, str]:
    return next((i for i, pre in enumerate(FIGURE_ORDER) if p.name.startswith(pre)), len(FIGURE_ORDER)), p.name


def _experiment_section(name: str, results_dir: Path, out: Path, d) -> str:
    rel = results_dir.relative_to(out).as_posix()
    parts = [f'<h2 id="{_e(name)}">{_e(name)}</h2>']
    if d is not None:
        gain = d.gain
        k = "" if gain is None else ", ".join(f"{x:.4g} {u}" for x, u in zip(gain, d.K_element_units))
        parts.append(f'<p class="note">status {_e(d.status)}; {"K" if d.K is not None else "candidate"} = '
                     f"[{_e(k)}]; domain {d.y_domain_mm[0]:g} to {d.y_domain_mm[1]:g} mm"
                     + (f"; advice: {_e(d.advice)}" if d.advice else "") + "</p>")
    fig_dir = results_dir / FIGURES_DIR
    pngs = sorted(fig_dir.glob("*.png"), key=_figure_key) if fig_dir.is_dir() else []
    if pngs:
        parts.append('<div class="figures">')
        for p in pngs:
            href = f"{rel}/{FIGURES_DIR}/{p.name}"
            parts.append(f'<figure><a href="{_e(href)}"><img src="{_e(href)}" alt="{_e(p.stem)}" loading="lazy">'
                         f"</a><figcaption>{_e(p.stem)}</figcaption></figure>")
        parts.append("</div>")
    else:
        parts.append('<p class="note">no figures</p>')
    files = [(f"{rel}/{f}", f) for f in (DESIGN_FILE, TRACES_FILE, MANIFEST) if (results_dir / f).exists()]
    others = sorted(p for p in fig_dir.iterdir() if p.is_file() and p.suffix in (".pdf", ".svg")) \
        if fig_dir.is_dir() else []
    files += [(f"{rel}/{FIGURES_DIR}/{p.name}", p.name) for p in others]
    if files:
        parts.append('<p class="files">files: ' + " &middot; ".join(_link(h, t) for h, t in files) + "</p>")
    return "\n".join(parts)


def batch_page(rows, out: Path, version: str = "") -> str:
    """The HTML of ``<out>/index.html`` for the batch ``rows`` (:class:`dea_ic_cli.batch.Row`).

    Experiments are looked up as ``out/<row.spec>``; a failed spec without results has its row
    and its error only.
    """
    out = Path(out)
    designs = {}
    sections = []
    for r in rows:
        results_dir = out / r.spec
        d = _design_of(results_dir) if results_dir.is_dir() else None
        designs[r.spec] = d
        if results_dir.is_dir():
            sections.append(_experiment_section(r.spec, results_dir, out, d))
    n_fail = sum(1 for r in rows if r.failed)
    when = datetime.now(UTC).isoformat(timespec="seconds")
    links = " &middot; ".join(_link(f, f) for f in ("summary.md", "summary.csv") if (out / f).exists())
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>dea-ic batch: {len(rows)} specs</title>", f"<style>{CSS}</style>", "</head>", "<body>",
        f"<h1>dea-ic batch: {len(rows)} specs, {n_fail} failed</h1>",
        f'<p class="note">written {when} UTC by dea-ic {_e(version)}; {links}</p>',
        "<h2>Summary</h2>", _summary_table(rows),
        "<h2>Verification margins (nominal plant: value, relation, limit)</h2>", _margins_table(designs),
        *sections, "</body>", "</html>", ""])
