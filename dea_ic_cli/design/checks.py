"""The kinds of verification check, and one check's record.

Every check of :mod:`.verify` (and of :mod:`.integrity`) has a *kind*, declared once in
:data:`KINDS`: its label, unit, relation, how its limit is obtained and the group it belongs to.
A :class:`Check` carries its kind and its *scope* (the points or plants its value is the worst of);
its name is made from the two, and whether it passed follows from the kind's relation applied to
its value and limit.  Code that needs a particular check (advice, weight search, figures, page)
finds it by kind (:func:`find`, :func:`of_kind`, :func:`of_group`), never by its text.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum

from ..declare import declared
from .operating import U_NOISE_SIGMAS


class Relation(StrEnum):
    """How a check's value must compare with its limit."""

    LT = "<"
    LE = "<="
    GT = ">"
    GE = ">="

    def holds(self, value: float, limit: float) -> bool:
        """``value relation limit``; False for a NaN value (an unstable loop's noise is NaN)."""
        return bool(_OPERATORS[self](value, limit))


_OPERATORS: dict[Relation, Callable[[float, float], bool]] = {
    Relation.LT: operator.lt, Relation.LE: operator.le, Relation.GT: operator.gt, Relation.GE: operator.ge}


class Group(StrEnum):
    """What part of the claim a check belongs to."""

    CERTIFICATE = "certificate"
    """The matrix inequalities and the gain, on the nominal (and the robust design's) plants."""
    STORED = "stored"
    """Consistency of the stored numbers (K against Y P1^-1, K against K~)."""
    CONTINUOUS = "continuous"
    """The frozen continuous closed loop (15) + (18)."""
    SAMPLED = "sampled"
    """The sampled-data loop that runs at the control rate, with its computation delay."""
    RIG = "rig"
    """The self-sensed rig loop: Linear Actuator 2, load cell, force loop, sensing chain."""
    OPERATING = "operating"
    """The static operating points over the experiment's force range."""


@dataclass(frozen=True)
class CheckKind:
    """The declaration of one kind of check."""

    label: str
    unit: str
    relation: Relation
    limit: str
    """How the limit is obtained."""
    group: Group
    equation: str = ""


class Kind(StrEnum):
    """The kinds of check (values are the stable names stored in design.h5); see :data:`KINDS`."""

    LMI24 = "lmi24"
    BMI19 = "bmi19"
    P_MIN = "p_min"
    P1_MIN = "p1_min"
    P2_MIN = "p2_min"
    LMI27 = "lmi27"
    SAMPLED_LMI = "sampled_lmi"
    K32 = "k32"
    K_TILDE = "k_tilde"
    GAIN_BOUND = "gain_bound"
    GAIN_BOUND_REFINED = "gain_bound_refined"
    SPECTRAL_ABSCISSA = "spectral_abscissa"
    HINF = "hinf"
    SAMPLED_DECAY = "sampled_decay"
    SAMPLED_L2 = "sampled_l2"
    RIG_DECAY = "rig_decay"
    RIG_NOISE = "rig_noise"
    OP_DOMAIN = "op_domain"
    OP_HEADROOM = "op_headroom"
    OP_STATIC_ERROR = "op_static_error"

    @property
    def decl(self) -> CheckKind:
        return KINDS[self]


KINDS: dict[Kind, CheckKind] = {
    Kind.LMI24: CheckKind("LMI (24) max eigenvalue", "- (solver units)", Relation.LT, "0", Group.CERTIFICATE, "(24)"),
    Kind.BMI19: CheckKind("BMI (19) max eigenvalue", "- (solver units)", Relation.LT, "0", Group.CERTIFICATE,
                          "(19)"),
    Kind.P_MIN: CheckKind("P min eigenvalue (19)", "- (solver units)", Relation.GT, "0", Group.CERTIFICATE, "(19)"),
    Kind.P1_MIN: CheckKind("P1 min eigenvalue (22)", "- (solver units)", Relation.GT, "0", Group.CERTIFICATE,
                           "(22)"),
    Kind.P2_MIN: CheckKind("P2 min eigenvalue (22)", "- (solver units)", Relation.GT, "0", Group.CERTIFICATE,
                           "(22)"),
    Kind.LMI27: CheckKind("LMI (27) min eigenvalue", "- (solver units)", Relation.GT, "0", Group.CERTIFICATE,
                          "(27)"),
    Kind.SAMPLED_LMI: CheckKind("sampled-data LMI (extended, delta form) max eigenvalue", "- (solver units)",
                                Relation.LT, "0", Group.CERTIFICATE),
    Kind.K32: CheckKind("K = Y P1^-1 (32), relative difference of the stored K", "-", Relation.LE,
                        "K_CERTIFIED_REL_TOL (design/verify.py)", Group.STORED, "(32)"),
    Kind.K_TILDE: CheckKind("stored K~ against K in normalised coordinates, relative difference", "-", Relation.LE,
                            "K_TILDE_REL_TOL (design/integrity.py)", Group.STORED),
    Kind.GAIN_BOUND: CheckKind("||K~ W|| (28)", "- (solver units)", Relation.LT, "gamma of the design",
                               Group.CERTIFICATE, "(28)"),
    Kind.GAIN_BOUND_REFINED: CheckKind("||K~ W|| (20)", "- (solver units)", Relation.LT, "gamma of the design",
                                       Group.CERTIFICATE, "(20)"),
    Kind.SPECTRAL_ABSCISSA: CheckKind("continuous closed-loop spectral abscissa (1/s)", "1/s", Relation.LT, "0",
                                      Group.CONTINUOUS, "(15), (18)"),
    Kind.HINF: CheckKind("continuous H-inf norm f -> z", "-", Relation.LE, "design.lambda", Group.CONTINUOUS,
                         "(15), (18)"),
    Kind.SAMPLED_DECAY: CheckKind("sampled-data loop slowest decay ln|z|/T (1/s)", "1/s", Relation.LE,
                                  "DECAY_MARGIN_FRACTION x the continuous spectral abscissa", Group.SAMPLED),
    Kind.SAMPLED_L2: CheckKind("sampled-data loop l2 gain held f -> z", "-", Relation.LE, "design.lambda",
                               Group.SAMPLED),
    Kind.RIG_DECAY: CheckKind("self-sensed rig loop slowest decay ln|z|/T (1/s)", "1/s", Relation.LE,
                              "DECAY_MARGIN_FRACTION x the continuous spectral abscissa", Group.RIG),
    Kind.RIG_NOISE: CheckKind("self-sensed rig loop noise RMS of u / actuation range", "-", Relation.LE,
                              "NOISE_U_RMS_MAX_FRACTION (design/verify.py)", Group.RIG),
    Kind.OP_DOMAIN: CheckKind("operating point: true equilibrium beyond the design domain (mm)", "mm", Relation.LE,
                              "OP_DOMAIN_TOL_MM (design/operating.py)", Group.OPERATING),
    Kind.OP_HEADROOM: CheckKind(f"operating point: headroom of the holding u beyond {U_NOISE_SIGMAS:g} noise RMS / "
                                "actuation range",
                                "-", Relation.GE, "0", Group.OPERATING),
    Kind.OP_STATIC_ERROR: CheckKind("operating point: static error |e_i| of the rig loop at rest (mm)", "mm",
                                    Relation.LE, "design.static_error_max_mm, else STATIC_ERROR_MAX_MM",
                                    Group.OPERATING),
}
"""The one declaration of every kind of check."""


class Scope(StrEnum):
    """What a check's value is the worst of."""

    DESIGN_GRID = "design grid"
    STORED_GRID = "design grid (stored plant)"
    DENSE_GRID = "dense grid"
    POINTS = "frozen points"
    DESIGN_SAMPLES = "design grid x design plant samples"
    BOX_SAMPLES = "plant samples"
    WHOLE = "whole design"
    """A check of the stored numbers or the gain alone, at no point."""

    def describe(self, count: int = 0) -> str:
        n = f"{count} " if count else ""
        return {Scope.DENSE_GRID: f"dense grid ({count} points)" if count else "dense grid",
                Scope.POINTS: f"{n}frozen points",
                Scope.DESIGN_SAMPLES: f"design grid x {n}design plant samples",
                Scope.BOX_SAMPLES: f"worst of {n}plant samples"}.get(self, self.value)


@dataclass(frozen=True)
class Check:
    """One verification check: ``value`` compared with ``limit`` by its kind's relation."""

    kind: Kind = field(metadata=declared("-", "what is checked: a kind of KINDS (design/checks.py)"))
    scope: Scope = field(metadata=declared("-", "what the value is the worst of"))
    value: float = field(metadata=declared("unit of the kind", "the evaluated quantity (its worst)"))
    limit: float = field(metadata=declared("unit of the kind", "the bound the value is compared with"))
    count: int = field(default=0, metadata=declared(
        "-", "number of points or plant samples of the scope (0 when the scope names no count)"))
    where_y_mm: float | None = field(default=None, metadata=declared(
        "mm", "grid point of the worst value (absent for global checks)"))

    @property
    def relation(self) -> Relation:
        return self.kind.decl.relation

    @property
    def passed(self) -> bool:
        return self.relation.holds(self.value, self.limit)

    @property
    def name(self) -> str:
        """The label of the kind, then the scope (nothing for a check of the whole design)."""
        label = self.kind.decl.label
        return label if self.scope is Scope.WHOLE else f"{label}, {self.scope.describe(self.count)}"

    def describe(self) -> str:
        at = f" at y = {self.where_y_mm:.3f} mm" if self.where_y_mm is not None else ""
        return (f"{self.name}: {self.value:.4g} {self.relation.value} {self.limit:.4g}{at} -> "
                f"{'ok' if self.passed else 'FAILED'}")

    def excess(self) -> float:
        """How far the value misses its limit, relative to |limit| (> 0 when it fails); inf for NaN."""
        if math.isnan(self.value):
            return math.inf
        sign = 1.0 if self.relation in (Relation.LT, Relation.LE) else -1.0
        return sign * (self.value - self.limit) / max(abs(self.limit), 1e-300)


def of_kind(checks: Iterable[Check], *kinds: Kind, scopes: Iterable[Scope] | None = None) -> list[Check]:
    """The checks of any of ``kinds`` (in ``scopes`` when given), in their order."""
    sc = None if scopes is None else set(scopes)
    return [c for c in checks if c.kind in kinds and (sc is None or c.scope in sc)]


def of_group(checks: Iterable[Check], *groups: Group) -> list[Check]:
    return [c for c in checks if c.kind.decl.group in groups]


def find(checks: Iterable[Check], *kinds: Kind, scopes: Iterable[Scope] | None = None) -> Check | None:
    """The first check of any of ``kinds`` (in ``scopes`` when given), or None."""
    found = of_kind(checks, *kinds, scopes=scopes)
    return found[0] if found else None


def data(c: Check) -> dict:
    """A check as plain values (the --json documents)."""
    return {"name": c.name, "kind": c.kind.value, "scope": c.scope.value, "count": c.count, "value": c.value,
            "relation": c.relation.value, "limit": c.limit, "passed": c.passed, "where_y_mm": c.where_y_mm}
