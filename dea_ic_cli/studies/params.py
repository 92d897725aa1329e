"""What a study varies: ``--vary`` distributions of the truth (montecarlo) and ``--grid`` axes
(sweep), parsed and checked against the spec schema once, before anything runs.

Syntax
------
``--vary KEY=DIST`` (montecarlo), DIST one of

- ``p%``: uniform on nominal +- p percent (0 < p < 100), as in the spec's ``uncertainty`` section;
- ``[lo,hi]``: uniform on [lo, hi];
- ``N(mu,sigma)``: normal, truncated to the key's allowed range (draws outside are redrawn).

KEY names a property of the truth only -- what the rig has and the design does not know: a
numeric parameter of the reference plant (``plant.reference.C10_MPa``), the mass or a scale factor
on a function of an identified plant (``plant.identified.m_g``, ``plant.identified.scale.Ce_nF``),
a measurement noise level or a hardware property of the rig (:data:`TRUTH_RIG_KEYS`).

``--grid KEY=V1,V2,...`` or ``--grid KEY=lo:hi:n`` (n values, evenly spaced) (sweep): any scalar
spec key; each value is checked by parsing the spec with it.

Each bad argument is one :class:`~dea_ic_cli.errors.UsageError` line (exit 2) naming the key, what
was given and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass

import numpy as np

from ..errors import SpecError, UsageError
from ..spec import YAML_KEY, LoadedSpec, Spec, _range, override_text, parse_spec

SCALE_PREFIX = "plant.identified.scale."
SCALED_FUNCTIONS = ("a21", "a22", "a23", "a31", "a33", "b21", "Ce_nF", "Re_kohm")

TRUTH_NOISE_KEYS = ("sensing.noise_v_V", "sensing.noise_i_uA", "rig.load_cell_noise_mN")
"""Measurement noise levels: properties of the rig's electronics, not of the controller."""

TRUTH_RIG_KEYS = ("rig.amplifier_bandwidth_hz", "rig.amplifier_current_limit_mA", "rig.actuator_mass_g",
                  "rig.actuator_damping_N_s_per_m", "rig.load_cell_stiffness_N_per_mm")
"""Hardware of the rig (amplifier, Linear Actuator 2, load cell) that the emulation and the loop
certificate both read from the spec."""

MAX_REDRAWS = 1000
"""A truncated normal draw outside the key's range is redrawn at most this often (the sample is an
error after that: the distribution hardly overlaps the allowed range)."""

MAX_GRID_VALUES = 10_000
"""Most values one --grid axis may have (and points a whole grid may have)."""

_DIST_HELP = ("'p%' (uniform, nominal +- p percent), '[lo,hi]' (uniform) or 'N(mu,sigma)' (normal, truncated to "
              "the key's range)")
_NUM = r"\s*([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*"
_PAIR = re.compile(r"^\s*\[" + _NUM + "," + _NUM + r"\]\s*$")
_NORMAL = re.compile(r"^\s*N\(" + _NUM + "," + _NUM + r"\)\s*$")
_LINSPACE = re.compile(r"^" + _NUM + ":" + _NUM + r":\s*([0-9]+)\s*$")


# ---------------------------------------------------------------------------------------------
# The schema, walked by YAML path
# ---------------------------------------------------------------------------------------------
def schema_field(key: str) -> tuple[dataclasses.Field, typing.Any] | None:
    """(field, resolved type) of the spec key at YAML path ``key``, None if there is none."""
    cls: typing.Any = Spec
    parts = key.split(".")
    for i, part in enumerate(parts):
        if not dataclasses.is_dataclass(cls):
            return None
        hints = typing.get_type_hints(cls)
        names = {YAML_KEY.get(f.name, f.name): f for f in dataclasses.fields(cls)}
        f = names.get(part)
        if f is None:
            return None
        tp = hints[f.name]
        if i == len(parts) - 1:
            return f, tp
        cls = tp
    return None


def _scalar_type(tp) -> type | None:
    """float, int or str for a scalar key (optional ones included), None otherwise."""
    args = typing.get_args(tp)
    if args and type(None) in args:
        tp = next(a for a in args if a is not type(None))
    return tp if tp in (float, int, str) else None


def _value_at(spec: Spec, key: str):
    obj: typing.Any = spec
    for part in key.split("."):
        obj = getattr(obj, {v: k for k, v in YAML_KEY.items()}.get(part, part))
    return obj


# ---------------------------------------------------------------------------------------------
# Monte-Carlo: distributions of the truth
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Distribution:
    """The distribution of one varied truth parameter.

    Attributes
    ----------
    key : str
        YAML path (or ``plant.identified.scale.<function>``).
    kind : {'uniform', 'normal'}
    lo, hi : float
        Uniform: the bounds; normal: the key's allowed range (may be infinite) it is truncated to.
    mu, sigma : float
        Normal only (NaN for uniform).
    nominal : float
        The spec's value (1 for a scale factor).
    text : str
        As given on the command line.
    lo_open, hi_open : bool
        Whether the allowed range excludes its ends (normal only).
    """

    key: str
    kind: str
    lo: float
    hi: float
    nominal: float
    text: str
    mu: float = math.nan
    sigma: float = math.nan
    lo_open: bool = False
    hi_open: bool = False

    def draw(self, rng: np.random.Generator) -> float:
        """One value; SpecError if a normal's MAX_REDRAWS draws all fall outside its range."""
        if self.kind == "uniform":
            return float(rng.uniform(self.lo, self.hi))
        for _ in range(MAX_REDRAWS):
            v = float(rng.normal(self.mu, self.sigma))
            if self._inside(v):
                return v
        raise SpecError(f"--vary {self.key}={self.text}: {MAX_REDRAWS} draws fell outside the allowed range")

    def _inside(self, v: float) -> bool:
        return (v > self.lo if self.lo_open else v >= self.lo) and (v < self.hi if self.hi_open else v <= self.hi)

    def describe(self) -> str:
        if self.kind == "uniform":
            return f"{self.key} ~ uniform [{self.lo:.6g}, {self.hi:.6g}] (nominal {self.nominal:.6g})"
        return (f"{self.key} ~ normal (mu {self.mu:.6g}, sigma {self.sigma:.6g}) truncated to "
                f"[{self.lo:.6g}, {self.hi:.6g}] (nominal {self.nominal:.6g})")


def truth_keys(spec: Spec) -> tuple[str, ...]:
    """The keys ``--vary`` accepts for this spec's plant kind."""
    if spec.plant.kind == "reference":
        hints = typing.get_type_hints(type(spec.plant.reference))
        plant = tuple(f"plant.reference.{f.name}" for f in dataclasses.fields(spec.plant.reference)
                      if hints[f.name] is float)
    else:
        plant = ("plant.identified.m_g",) + tuple(SCALE_PREFIX + n for n in SCALED_FUNCTIONS)
    return plant + TRUTH_NOISE_KEYS + TRUTH_RIG_KEYS


def parse_vary(texts: list[str], loaded: LoadedSpec) -> tuple[Distribution, ...]:
    """The ``--vary KEY=DIST`` arguments as distributions; UsageError (exit 2) for the first bad one."""
    out: list[Distribution] = []
    allowed = truth_keys(loaded.spec)
    for text in texts:
        key, sep, dist = text.partition("=")
        key, dist = key.strip(), dist.strip()
        if not sep or not key or not dist:
            raise UsageError(f"--vary {text!r}: not KEY=DIST; allowed: e.g. plant.reference.C10_MPa=10%, "
                             f"with DIST {_DIST_HELP}")
        if key not in allowed:
            raise UsageError(f"--vary {key}: not a property of the truth of this {loaded.spec.plant.kind} plant "
                             f"that a Monte-Carlo study can vary; allowed: {', '.join(allowed)}")
        if any(d.key == key for d in out):
            raise UsageError(f"--vary {key}: given twice; allowed: one distribution per key")
        out.append(_distribution(key, dist, loaded.spec))
    if not out:
        raise UsageError(f"--vary: nothing to vary; allowed: one or more KEY=DIST, KEY one of {', '.join(allowed)}")
    return tuple(out)


def _distribution(key: str, dist: str, spec: Spec) -> Distribution:
    label = f"--vary {key}"
    if key.startswith(SCALE_PREFIX):
        meta: dict = dict(lo=0.0, lo_open=True)
        nominal = 1.0
    else:
        f, _ = schema_field(key)  # type: ignore[misc]  (truth_keys holds schema keys only)
        meta = dict(f.metadata)
        nominal = float(_value_at(spec, key))
    m = _NORMAL.match(dist)
    try:
        if m:
            mu, sigma = float(m.group(1)), float(m.group(2))
            if not sigma > 0:
                raise UsageError(f"{label}={dist}: sigma {sigma:g} must be > 0")
            lo = -math.inf if meta.get("lo") is None else float(meta["lo"])
            hi = math.inf if meta.get("hi") is None else float(meta["hi"])
            d = Distribution(key, "normal", lo, hi, nominal, dist, mu=mu, sigma=sigma,
                             lo_open=bool(meta.get("lo_open")), hi_open=bool(meta.get("hi_open")))
            if not d._inside(mu):
                raise UsageError(f"{label}={dist}: mu {mu:g} lies outside the key's allowed range "
                                 f"[{lo:g}, {hi:g}]; allowed: a mean inside it")
            return d
        pair = _PAIR.match(dist)
        given: typing.Any = (float(pair.group(1)), float(pair.group(2))) if pair else dist
        if not pair and not dist.endswith("%"):
            raise UsageError(f"{label}={dist}: not a distribution; allowed: {_DIST_HELP}")
        lo, hi = _range(label, given, nominal, meta)
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    return Distribution(key, "uniform", lo, hi, nominal, dist)


def overrides_for(values: dict[str, float], spec: Spec) -> dict[str, typing.Any]:
    """Spec overrides (YAML path -> value) that set the truth to ``values`` (key -> drawn value).

    A scale factor on an identified function multiplies its polynomial coefficients (the function
    is linear in them)."""
    out: dict[str, typing.Any] = {}
    for key, v in values.items():
        if key.startswith(SCALE_PREFIX):
            fn = key[len(SCALE_PREFIX):]
            out[f"plant.identified.{fn}"] = [float(c) * float(v) for c in getattr(spec.plant.identified, fn)]
        else:
            out[key] = float(v)
    return out


def draw_sample(dists: tuple[Distribution, ...], study_seed: int, draw: int) -> dict[str, float]:
    """The truth parameters of draw number ``draw``: a generator seeded by (study seed, draw), so a
    draw does not depend on how many draws the study has or in which order they run."""
    rng = np.random.default_rng(np.random.SeedSequence([int(study_seed), int(draw)]))
    return {d.key: d.draw(rng) for d in dists}


def noise_seed(study_seed: int, draw: int, replicate: int) -> int:
    """The simulation seed of noise realisation ``replicate`` of draw ``draw`` (a 63-bit integer)."""
    state = np.random.SeedSequence([int(study_seed), int(draw), int(replicate) + 1]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


# ---------------------------------------------------------------------------------------------
# Sweep: grid axes
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GridAxis:
    """One ``--grid`` axis: a spec key and its values (numbers or strings)."""

    key: str
    values: tuple


def parse_grid(texts: list[str], loaded: LoadedSpec) -> tuple[GridAxis, ...]:
    """The ``--grid KEY=...`` arguments; each value is checked by parsing the spec with it alone."""
    axes: list[GridAxis] = []
    for text in texts:
        key, sep, vals = text.partition("=")
        key, vals = key.strip(), vals.strip()
        if not sep or not key or not vals:
            raise UsageError(f"--grid {text!r}: not KEY=V1,V2,... or KEY=lo:hi:n; allowed: e.g. "
                             f"shaping.omega_k_rad_per_s=5,10,15")
        found = schema_field(key)
        tp = _scalar_type(found[1]) if found is not None else None
        if found is None or tp is None or found[0].metadata.get("mapping"):
            raise UsageError(f"--grid {key}: not a scalar spec key; allowed: a key of docs/spec.md that takes one "
                             f"number or word (e.g. shaping.omega_k_rad_per_s, profile.k_star_N_per_mm)")
        if any(a.key == key for a in axes):
            raise UsageError(f"--grid {key}: given twice; allowed: one axis per key")
        values = _grid_values(key, vals, tp)
        for v in values:
            try:
                parse_spec(override_text(loaded.text, {key: v}), loaded.path)
            except SpecError as exc:
                raise UsageError(f"--grid {key}={v}: {exc}") from None
        axes.append(GridAxis(key, values))
    if not axes:
        raise UsageError("--grid: no axis; allowed: one or more KEY=V1,V2,... (e.g. shaping.omega_k_rad_per_s=5,10,15)")
    n = math.prod(len(a.values) for a in axes)
    if n > MAX_GRID_VALUES:
        raise UsageError(f"--grid: {n} points; allowed: at most {MAX_GRID_VALUES}")
    return tuple(axes)


def _grid_values(key: str, text: str, tp) -> tuple:
    m = _LINSPACE.match(text)
    if m:
        if tp is str:
            raise UsageError(f"--grid {key}={text}: lo:hi:n needs a numeric key; give the words as V1,V2,...")
        lo, hi, n = float(m.group(1)), float(m.group(2)), int(m.group(3))
        if not 2 <= n <= MAX_GRID_VALUES:
            raise UsageError(f"--grid {key}={text}: n = {n}; allowed: 2 to {MAX_GRID_VALUES} values")
        vals = np.linspace(lo, hi, n)
        out = tuple(int(round(v)) for v in vals) if tp is int else tuple(float(v) for v in vals)
    else:
        items = [s.strip() for s in text.split(",")]
        if any(not s for s in items):
            raise UsageError(f"--grid {key}={text}: an empty value; allowed: V1,V2,... or lo:hi:n")
        conv = []
        for s in items:
            if tp is str:
                conv.append(s)
                continue
            try:
                x = float(s)
            except ValueError:
                raise UsageError(f"--grid {key}={s}: not a number; allowed: numbers V1,V2,... or lo:hi:n") from None
            if tp is int:
                if x != int(x):
                    raise UsageError(f"--grid {key}={s}: not an integer; allowed: integers")
                conv.append(int(x))
            else:
                conv.append(x)
        out = tuple(conv)
    if len(set(out)) != len(out):
        raise UsageError(f"--grid {key}={text}: a value is repeated; allowed: distinct values")
    if len(out) > MAX_GRID_VALUES:
        raise UsageError(f"--grid {key}: {len(out)} values; allowed: at most {MAX_GRID_VALUES}")
    return out


def grid_points(axes: tuple[GridAxis, ...]) -> list[dict[str, typing.Any]]:
    """Every combination of the axes (the last axis fastest)."""
    import itertools

    return [dict(zip([a.key for a in axes], combo)) for combo in itertools.product(*[a.values for a in axes])]
