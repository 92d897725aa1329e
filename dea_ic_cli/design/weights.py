"""A verified search on the weight W of (27) when the self-sensed rig loop fails.

The LMIs (24), (27) model the frozen continuous loop (and, with the sampled formulation, the sampled
one); the self-sensed rig loop of the verification (self-sensing, observer, force loop, computation
delay) is not in them. When a solved design fails a rig-loop check while everything else but the
operating point passes (:func:`triggers_search`), this module re-designs with another W and keeps a
candidate only if it passes *every* check of the verification, so the search can only turn a failed
design into a verified one.

Method
------
W is the designer's weight on the gain in (27), (28) (Sec. III-D: "tuning parameters ... lambda and
W are chosen to specify a desired closed loop performance ... iterations between the last two
steps are needed to get a satisfactory transient behavior"); this is that iteration, automated,
with the independent verification as the judge.  The family is one-dimensional: the weight of
the displacement feedback x1 scaled by s,

    W(s) = D W D,   D = I except D[x1, x1] = sqrt(s),

so that for a diagonal W the x1 entry is multiplied by s (W(s) stays symmetric positive definite).
s < 1 makes displacement feedback cheaper than the integral and profile gains, s > 1 dearer.  The
rig loop fails either way: too little stiffness from the sensed displacement (a slow mode that
grows through the observer's model error at a plant of an uncertainty box), or a gain too fast
for the sensing; which side a failed design is on is not known before trying (the true-feedback
diagnosis of ``advice_for`` names the sensing in both cases).  The search is therefore a compass
search in log2 s: the two first candidates s = 1/2 and 2; if neither passes, steps of a factor 2
continue on the side whose rig-loop shortfall was smaller, up to WEIGHT_MAX_CANDIDATES designs in
all; the search also stops at a candidate whose rig-loop checks pass while another check fails (an
operating point outside the actuation range, say, which no gain moves).  Among passing candidates
of the first pair the smaller ||K~ W|| (the spec's W, so that candidates compare) wins; beyond it
the first passing one (the least change of W).

Measured (docs/design.md): the rig-loop decay is not monotone in a weight (over the weight of x_s
it passes on a window only), so the search steps rather than bisects.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..declare import declared
from .checks import Group, Kind, of_group, of_kind
from .verify import Verification

log = logging.getLogger(__name__)

WEIGHT_STATE = "x1"
"""The x_m entry whose weight the search scales: the displacement feedback."""

WEIGHT_FIRST_SCALES = (0.5, 2.0)
"""The two first candidates, one on each side of the spec's W."""

WEIGHT_STEP_FACTOR = 2.0
"""Factor between successive candidates on the chosen side."""

WEIGHT_MAX_CANDIDATES = 5
"""Designs the search may run (each a full synthesis and verification): the first pair, then up to
three steps on one side (s down to 1/16 or up to 16)."""

TRIGGER_GROUP = Group.RIG
"""Checks of the rig loop (nominal plant and 'worst of' the plant sample) that trigger the search."""

ALSO_FAILING_GROUPS = (TRIGGER_GROUP, Group.OPERATING)
"""Checks that may fail beside the rig loop's for the search to run: everything else (the LMIs, K =
Y P1^-1, the continuous and sampled-data loops, at the nominal plant and over a box) must pass, so
the search aims at what the LMIs do not model and not at a loop they do (a frozen loop unstable at
a sampled plant asks for robust synthesis, not another weight)."""


@dataclass(frozen=True)
class WeightStep:
    """One candidate of the search."""

    scale: float = field(metadata=declared("-", "factor s on the weight of the displacement state x1 in W", "(27)"))
    status: str = field(metadata=declared("-", "outcome: designed, verification_failed, or the solver's outcome"))
    gamma: float = field(metadata=declared("-", "bound of (27)-(28) for W(s) (nan: not solved)", "(27), (28)"))
    norm_KW: float = field(metadata=declared("-", "||K~ W|| with the spec's W, comparable across candidates (nan: "
                                                  "not solved)", "(28)"))
    rig_shortfall: float = field(metadata=declared(
        "-", "how far the rig-loop checks miss their limits, relative to the limit (0: they pass; inf: not solved)"))
    passed: bool = field(metadata=declared("-", "every verification check passed"))
    failures: str = field(default="", metadata=declared("-", "names of the failing checks ('' when passed)"))


@dataclass(frozen=True)
class WeightSearch:
    """What the weight search tried and what it chose (``Design.weight_search``)."""

    state: str = field(metadata=declared("-", "the x_m entry whose weight was scaled"))
    start_rig_shortfall: float = field(metadata=declared(
        "-", "rig-loop shortfall of the design with the spec's W, the one that triggered the search"))
    steps: tuple[WeightStep, ...] = field(metadata=declared("-", "every candidate, in order"))
    scale: float = field(metadata=declared("-", "the chosen s (nan: no candidate passed, the design keeps the "
                                                "spec's W and fails)", "(27)"))
    stop: str = field(metadata=declared("-", "why the search ended"))
    seconds: float = field(default=0.0, metadata=declared("s", "wall time of the search", volatile=True))

    @property
    def found(self) -> bool:
        return math.isfinite(self.scale)

    def explain(self) -> str:
        tried = ", ".join(f"s = {st.scale:g} {'passed' if st.passed else 'failed'}" for st in self.steps)
        return (f"weight search (the spec's W failed the self-sensed rig loop, shortfall {self.start_rig_shortfall:.3g}"
                f" of the limit), the {self.state} entry of W scaled by s: {tried}; {self.stop}")


def rig_failures(ver: Verification) -> list:
    """The failing rig-loop checks of a verification."""
    return of_group(ver.failures(), TRIGGER_GROUP)


def triggers_search(ver: Verification) -> bool:
    """A failed verification the weight search aims at: a rig-loop check fails, and every failing
    check is a rig-loop or an operating-point check (:data:`ALSO_FAILING_GROUPS`)."""
    fails = ver.failures()
    return bool(rig_failures(ver)) and len(of_group(fails, *ALSO_FAILING_GROUPS)) == len(fails)


def rig_shortfall(ver: Verification | None) -> float:
    """How far the rig-loop checks miss: the largest relative excess (:meth:`~.checks.Check.excess`,
    (value - limit) / |limit|) of the failing decay checks, else of the failing noise checks; 0 when
    they pass, inf without a verification.

    The decay comes first: an unstable loop has no stationary noise (its noise check reads inf)."""
    if ver is None:
        return math.inf
    fails = rig_failures(ver)
    for kind in (Kind.RIG_DECAY, Kind.RIG_NOISE):
        ex = [c.excess() for c in of_kind(fails, kind)]
        if ex:
            return float(max(ex))
    return 0.0


def scaled_weight(W: np.ndarray, i: int, s: float) -> np.ndarray:
    """W(s) = D W D with D = I except D[i, i] = sqrt(s) (module docstring)."""
    d = np.ones(W.shape[0])
    d[i] = math.sqrt(s)
    return d[:, None] * np.asarray(W, dtype=float) * d[None, :]


def _rig_passes(st: WeightStep, n: int) -> str:
    """Why the search stops at a candidate whose rig loop passes while other checks fail."""
    return (f"none of {n} candidates passed: at s = {st.scale:g} the rig-loop checks pass but {st.failures} "
            f"fail, which the weight does not address")


def search_weight(state: str, start: Verification,
                  evaluate: Callable[[float], tuple[Any, WeightStep]]) -> tuple[WeightSearch, Any]:
    """Run the compass search of the module docstring.

    Parameters
    ----------
    state : str
        Name of the scaled entry (for the record).
    start : Verification
        The failed verification of the design with the spec's W.
    evaluate : callable s -> (result, WeightStep)
        Designs and verifies with W(s); ``result`` is handed back for the chosen candidate.

    Returns
    -------
    (WeightSearch, result of the chosen candidate or None)
    """
    t0 = time.perf_counter()
    steps: list[WeightStep] = []
    results: list[Any] = []

    def run(s: float) -> WeightStep:
        res, step = evaluate(s)
        steps.append(step)
        results.append(res)
        log.info("weight search: s = %g -> %s (rig shortfall %.3g)", s, step.status, step.rig_shortfall)
        return step

    first = [run(s) for s in WEIGHT_FIRST_SCALES]
    chosen: int | None = None
    passing = [k for k, st in enumerate(first) if st.passed]
    if passing:
        chosen = min(passing, key=lambda k: first[k].norm_KW)
        stop = f"s = {first[chosen].scale:g} passed every check"
    else:
        def badness(st: WeightStep) -> tuple[float, int]:
            return (st.rig_shortfall, st.failures.count(";"))
        k = min(range(len(first)), key=lambda j: badness(first[j]))
        if not math.isfinite(first[k].rig_shortfall):
            stop = f"none of {len(steps)} candidates passed (neither first candidate was solved and verified)"
        elif first[k].rig_shortfall == 0.0:
            stop = _rig_passes(first[k], len(steps))
        else:
            s = first[k].scale
            factor = WEIGHT_STEP_FACTOR if s > 1 else 1.0 / WEIGHT_STEP_FACTOR
            stop = f"none of {WEIGHT_MAX_CANDIDATES} candidates passed"
            while len(steps) < WEIGHT_MAX_CANDIDATES:
                s *= factor
                st = run(s)
                if st.passed:
                    chosen = len(steps) - 1
                    stop = f"s = {s:g} passed every check"
                    break
                if st.rig_shortfall == 0.0:
                    stop = _rig_passes(st, len(steps))
                    break
    search = WeightSearch(state, rig_shortfall(start), tuple(steps),
                          steps[chosen].scale if chosen is not None else float("nan"), stop,
                          time.perf_counter() - t0)
    return search, (results[chosen] if chosen is not None else None)
