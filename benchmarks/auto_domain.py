"""The automatic design domain against the hand-picked one, for every shipped spec.

For each ``specs/*.yaml``: the design as shipped (its explicit domain) and the same spec with the
domain removed (``design.domain: auto``), each followed by the ideal and the rig emulation of the
full experiment (the spec's duration and rates).  Per design: the domain, gamma (the bound (27)),
||K~ W|| (the normalised gain (20)), ||K|| (the 2-norm of the physical K, dominated by the
integral gain on x_s in kV^2/(mm s)), the formulation, whether every check passed, the design wall
time; per run: status, in domain, RMS e_i, the worst settling time after an AM step or force step
and, for the mass-spring-damper profiles, the displacement spike (the peak |e_i| after a step).

Then (``robust``) fig10a over two plant boxes: the nominal and the robust design, K, gamma,
the box's verification, the rig run on the nominal plant and on the worst-case plant of the
verification as the truth; (``formulation``) the continuous and the sampled-data formulation
on fig8a, fig8b and fig10a's shipped domains; and (``weights``) the weight search of
``design.weight_search`` (design/weights.py) off and on, for the cases whose self-sensed rig loop
fails (fig10a over both boxes, fig10a on its former 0.7-4.5 mm domain) and every shipped spec.

Writes the Markdown tables to benchmarks/out/auto_domain.md (and prints them).  Run:
``.venv/bin/python benchmarks/auto_domain.py [--tables=domain,robust,formulation] [spec names...]``
(spec names filter the domain table).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.sim.runner import run_in_memory
from dea_ic_cli.sim.setup import build_setup
from dea_ic_cli.spec import load_spec, parse_spec

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out" / "auto_domain.md"


def auto_text(text: str) -> str:
    """The spec text without its explicit design domain."""
    data = yaml.safe_load(text)
    for k in ("y_min_mm", "y_max_mm", "domain"):
        data.get("design", {}).pop(k, None)
    return yaml.safe_dump(data, sort_keys=False)


def emulate(loaded, d, mode: str):
    s = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    setup = build_setup(plant, profile, shaping, d.K, s.v_max_kV, s.force, s.simulation, s.sensing, s.rig, mode,
                        d.y_domain_mm, base_dir=loaded.path.parent if loaded.path else None)
    _, res = run_in_memory(setup)
    return res


def fmt_ms(x: float) -> str:
    return "-" if x is None else ("never" if not math.isfinite(x) else f"{x:.2f}")


def row(name: str, label: str, loaded, dynamic: bool) -> tuple[str, dict]:
    t0 = time.perf_counter()
    d = design_from_spec(loaded)
    wall = time.perf_counter() - t0
    dom = f"{d.y_domain_mm[0]:.2f}-{d.y_domain_mm[1]:.2f}"
    if not d.designed:
        return (f"| {name} | {label} | {dom} | - | - | - | - | {d.status} | {wall:.1f} | - | - | - | - |",
                dict(status=str(d.status)))
    runs = {m: emulate(loaded, d, m) for m in ("ideal", "rig")}

    def settle(r):
        st = [t for t in r.metrics.settling_times_s]
        return max(st) if st else None

    cells = []
    for m in ("ideal", "rig"):
        r = runs[m]
        ok = f"{r.status}" + ("" if r.metrics.in_domain else ", left domain")
        cells.append(ok)
    rms = " / ".join(f"{runs[m].metrics.rms_e_i_mm * 1e3:.0f}" for m in ("ideal", "rig"))
    st = " / ".join(fmt_ms(settle(runs[m])) for m in ("ideal", "rig"))
    spike = (" / ".join(f"{runs[m].metrics.peak_e_i_mm * 1e3:.0f}" for m in ("ideal", "rig")) if dynamic else "-")
    form = d.formulation + (" (note)" if d.formulation_note else "")
    line = (f"| {name} | {label} | {dom} | {d.gamma:.3g} | {d.norm_KW:.3g} | {np.linalg.norm(d.K):.3g} | {form} | "
            f"designed | {wall:.1f} | "
            f"{'; '.join(cells)} | {rms} | {st} | {spike} |")
    return line, dict(K=np.asarray(d.K).tolist())


ROBUST_BOXES = ({"parameters": {"F_n_N": "3%", "E_v_MPa": "10%"}}, {"parameters": {"C10_MPa": "10%", "E_v_MPa": "10%"}})
"""The boxes of the robust comparison (vertices and the default samples): F_n +-3 % and E_v +-10 %,
where the nominal gain fails the continuous loop of a sampled plant; C10 and E_v +-10 %, where the
softer membrane cannot hold the loop's equilibrium inside the actuation range for any gain."""


def with_sections(text: str, **sections) -> str:
    data = yaml.safe_load(text)
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return yaml.safe_dump(data, sort_keys=False)


def robust_table(name: str = "fig10a") -> list[str]:
    out: list[str] = []
    for box in ROBUST_BOXES:
        out += robust_rows(name, box) + [""]
    return out


def robust_rows(name: str, box: dict) -> list[str]:
    """Nominal against robust design over ``box``: K, gamma, the box's verification, and the rig
    run on the nominal plant and on the verification's worst-case plant."""
    from dea_ic_cli.pipeline import worst_case_truth

    p = ROOT / "specs" / f"{name}.yaml"
    text = load_spec(p).text
    what = ", ".join(f"{k} +-{v}" for k, v in box["parameters"].items())
    out = [f"{name}, {what}:", "",
           "| design | K | gamma | norm K~W | verified over the box | design s | rig on the nominal plant: RMS e_i (um), "
           "worst settling (s), spike (um) | rig on the worst-case plant |", "|---|---|---|---|---|---|---|---|"]
    for mode in ("nominal", "robust"):
        loaded = parse_spec(with_sections(text, uncertainty={**box, "design": mode}), p)
        t0 = time.perf_counter()
        d = design_from_spec(loaded)
        wall = time.perf_counter() - t0
        gain = d.K if d.K is not None else d.K_candidate
        failing = [c.name for c in d.verification.checks if not c.passed] if d.verification else []
        verdict = "passed" if not failing else "FAILED: " + "; ".join(failing)
        runs = []
        if gain is not None:
            s = loaded.spec
            plant, profile, shaping = model_from_spec(loaded)
            worst, _, _ = worst_case_truth(d, s, plant, loaded.name)  # what simulate --truth worst-case runs
            for truth in (plant, worst):
                setup = build_setup(truth, profile, shaping, gain, s.v_max_kV, s.force, s.simulation, s.sensing,
                                    s.rig, "rig", d.y_domain_mm, model=plant)
                _, res = run_in_memory(setup)
                m = res.metrics
                st = max(m.settling_times_s) if m.settling_times_s else float("nan")
                runs.append(f"{res.status}: {m.rms_e_i_mm * 1e3:.0f}, {fmt_ms(st)}, {m.peak_e_i_mm * 1e3:.0f}")
        k = "[" + ", ".join(f"{x:.4g}" for x in gain) + "]" if gain is not None else "-"
        out.append(f"| {mode} | {k} | {d.gamma:.4g} | {d.norm_KW:.3g} | {verdict} | {wall:.1f} | "
                   f"{runs[0] if runs else '-'} | {runs[1] if runs else '-'} |")
    return out


def formulation_table(names=("fig8a", "fig8b", "fig10a")) -> list[str]:
    """Continuous against sampled formulation on the shipped domains: gamma, K, design time."""
    out = ["| spec | formulation | gamma | norm K~W | K | design s | fastest sampled pole abs(z) |",
           "|---|---|---|---|---|---|---|"]
    for name in names:
        p = ROOT / "specs" / f"{name}.yaml"
        text = load_spec(p).text
        for form in ("continuous", "sampled"):
            loaded = parse_spec(with_sections(text, design={"formulation": form}), p)
            t0 = time.perf_counter()
            d = design_from_spec(loaded)
            wall = time.perf_counter() - t0
            if not d.designed:
                out.append(f"| {name} | {form} | {d.status} | | | {wall:.1f} | |")
                continue
            c = next(c for c in d.verification.checks if c.name.startswith("sampled-data loop slowest decay"))
            z = math.exp(c.value / loaded.spec.simulation.control_rate_hz)
            k = "[" + ", ".join(f"{x:.4g}" for x in d.K) + "]"
            out.append(f"| {name} | {d.formulation} | {d.gamma:.4g} | {d.norm_KW:.3g} | {k} | {wall:.1f} | {z:.6f} |")
    return out


WEIGHT_CASES = (
    ("fig10a", "F_n +-3 %, E_v +-10 %, robust", {"uncertainty": {**ROBUST_BOXES[0], "design": "robust"}}),
    ("fig10a", "C10 +-10 %, E_v +-10 %, nominal", {"uncertainty": {**ROBUST_BOXES[1], "design": "nominal"}}),
    ("fig10a", "C10 +-10 %, E_v +-10 %, robust", {"uncertainty": {**ROBUST_BOXES[1], "design": "robust"}}),
    ("fig10a", "former domain 0.7-4.5 mm", {"design": {"y_min_mm": 0.7, "y_max_mm": 4.5}}),
)
"""The documented cases whose self-sensed rig loop fails (docs/design.md)."""


def _rig_runs(loaded, d) -> str:
    """The rig run on the nominal plant and on the verification's worst-case plant (with a box)."""
    from dea_ic_cli.pipeline import worst_case_truth

    s = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    truths = [("nominal", plant)]
    if d.verification is not None and d.verification.worst_sample is not None:
        worst, _, _ = worst_case_truth(d, s, plant, loaded.name)
        truths.append((f"worst-case (sample {d.verification.worst_sample})", worst))
    out = []
    for label, truth in truths:
        setup = build_setup(truth, profile, shaping, d.K, s.v_max_kV, s.force, s.simulation, s.sensing, s.rig, "rig",
                            d.y_domain_mm, model=plant)
        _, res = run_in_memory(setup)
        m = res.metrics
        st = max(m.settling_times_s) if m.settling_times_s else float("nan")
        out.append(f"{label}: {res.status}, {m.rms_e_i_mm * 1e3:.0f} um, {fmt_ms(st)} s, {m.peak_e_i_mm * 1e3:.0f} um")
    return "; ".join(out)


def weight_table() -> list[str]:
    """design.weight_search off and on: status, gamma, ||K~ W|| (the spec's W), K, the failing checks,
    design time, the search, and the rig runs of a designed gain (RMS e_i, worst settling, spike)."""
    out = ["| case | search | status | gamma | norm K~W (spec W) | K | failing checks | design s | search: candidates "
           "(s: result) | rig runs: truth: status, RMS e_i, worst settling, spike |", "|---|---|---|---|---|---|---|---|---|---|"]
    cases = [(n, lbl, sec, True) for n, lbl, sec in WEIGHT_CASES]
    cases += [(p.stem, "shipped", {}, False) for p in sorted((ROOT / "specs").glob("*.yaml"))]
    for name, label, sections, both in cases:
        p = ROOT / "specs" / f"{name}.yaml"
        text = load_spec(p).text
        for on in ((False, True) if both else (True,)):
            loaded = parse_spec(with_sections(text, **{**sections, "design": {**sections.get("design", {}),
                                                                              "weight_search": on}}), p)
            t0 = time.perf_counter()
            d = design_from_spec(loaded)
            wall = time.perf_counter() - t0
            gain = d.gain
            spec_W = np.eye(len(gain)) if gain is not None else None
            nkw = "-" if d.K_tilde is None else f"{np.linalg.norm(d.K_tilde @ spec_W):.3g}"
            fails = "; ".join(c.describe().replace(" -> FAILED", "") for c in d.verification.failures()) \
                if d.verification else "-"
            ws = d.weight_search
            srch = "not triggered" if ws is None else ", ".join(
                f"{st.scale:g}: {'pass' if st.passed else f'fail ({st.rig_shortfall:.3g})'}" for st in ws.steps)
            k = "[" + ", ".join(f"{x:.4g}" for x in gain) + "]" if gain is not None else "-"
            runs = _rig_runs(loaded, d) if d.designed else "-"
            line = (f"| {name}, {label} | {'on' if on else 'off'} | {d.status} | "
                    f"{'-' if d.gamma is None else f'{d.gamma:.4g}'} | {nkw} | {k} | {fails or 'none'} | {wall:.1f} | "
                    f"{srch} | {runs} |")
            print(line, flush=True)
            out.append(line)
    return out


def main(names: list[str]) -> None:
    tables = {"domain", "robust", "formulation", "weights"}
    if names and names[0].startswith("--tables="):
        tables = set(names[0].split("=", 1)[1].split(","))
        names = names[1:]
    lines: list[str] = []
    if "domain" in tables:
        lines += domain_table(names)
    for key, fun in (("robust", robust_table), ("formulation", formulation_table), ("weights", weight_table)):
        if key in tables:
            part = [""] + fun()
            print("\n".join(part), flush=True)
            lines += part
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(f"-> {OUT}")


def domain_table(names: list[str]) -> list[str]:
    specs = sorted((ROOT / "specs").glob("*.yaml"))
    if names:
        specs = [p for p in specs if p.stem in names]
    head = ("| spec | domain | y (mm) | gamma | norm K~W | norm K | formulation | design | design s | runs ideal; rig | "
            "RMS e_i ideal / rig (um) | worst settling ideal / rig (s) | spike ideal / rig (um) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    print(head, flush=True)
    for p in specs:
        shipped = load_spec(p)
        dynamic = shipped.spec.profile.kind == "msd"
        auto = parse_spec(auto_text(shipped.text), p)
        for label, loaded in (("hand-picked", shipped), ("auto", auto)):
            line, _ = row(p.stem, label, loaded, dynamic)
            lines.append(line)
            print(line, flush=True)
    return lines


if __name__ == "__main__":
    main(sys.argv[1:])
