"""Experiment specification: YAML -> frozen dataclasses.  The only module that imports yaml.

Every section is a frozen dataclass whose fields carry their unit in the name and a validation
rule in ``field(metadata=...)``; :func:`parse_spec` walks the YAML mapping against those
dataclasses once, so nothing downstream ever sees a dict.  Unknown keys and bad values raise
:class:`~dea_ic_cli.errors.SpecError` naming the YAML path, the value given and what is allowed.
The schema with an annotated example is documented in ``docs/spec.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import SpecError


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads 1e5 / 1.0e-3 (YAML 1.2 floats) as numbers, not strings, and
    refuses duplicate keys (plain YAML silently keeps the last one)."""


def _mapping_without_duplicates(loader, node, deep=False):
    seen = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise SpecError(f"{key}: duplicate key (lines {seen[key] + 1} and {key_node.start_mark.line + 1}); "
                            f"give each key once, merging its settings into one mapping")
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_without_duplicates)
_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)$|^[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)$""", re.X),
    list("-+0123456789."),
)


def _f(default, lo=None, hi=None, lo_open=False, hi_open=False, choices=None, doc=""):
    """A spec field with its validation rule."""
    meta = dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices, doc=doc)
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


def _sub(cls):
    return field(default_factory=cls, metadata=dict(doc=cls.__doc__.splitlines()[0] if cls.__doc__ else ""))


# ---------------------------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferencePlantSpec:
    """Physical parameters of the reference actuator (reference-plant.md)."""

    r_in_mm: float = _f(6.25, lo=0, lo_open=True, doc="inner radius of the annular membrane")
    r_out_mm: float = _f(11.0, lo=0, lo_open=True, doc="outer radius")
    z0_um: float = _f(40.0, lo=0, lo_open=True, doc="membrane thickness")
    lambda_p: float = _f(1.0, lo=1.0, doc="pre-stretch")
    C10_MPa: float = _f(0.17, lo=0, lo_open=True, doc="Yeoh coefficients C_i0")
    C20_MPa: float = _f(0.0)
    C30_MPa: float = _f(0.0)
    E_v_MPa: float = _f(0.30, lo=0, doc="Maxwell branch modulus (viscoelastic state x3)")
    tau_v_s: float = _f(0.5, lo=0, lo_open=True, doc="Maxwell branch time constant")
    c_N_s_per_m: float = _f(0.10, lo=0, doc="viscous damping")
    eps_r: float = _f(2.8, lo=1.0, doc="relative permittivity")
    xi: float = _f(0.70, lo=0, hi=1, lo_open=True, doc="effective electrode coverage")
    C_par_pF: float = _f(0.0, lo=0, doc="parallel (parasitic) capacitance")
    k_s_N_per_m: float = _f(45.0, lo=0, doc="linear bias spring rate")
    y_s0_mm: float = _f(8.0, doc="linear bias spring free position")
    F_n_N: float = _f(0.77, lo=0, doc="negative-rate (bistable) spring force scale")
    delta_n_mm: float = _f(3.5, lo=0, lo_open=True, doc="bistable spring length scale")
    y_n_mm: float = _f(2.95, doc="bistable spring centre (set by Linear Actuator 1)")
    m_g: float = _f(2.05, lo=0, lo_open=True, doc="moving mass (spacer), paper Sec. IV-B")
    Re0_kohm: float = _f(20.0, lo=0, lo_open=True, doc="electrode resistance at y = 0 (Re = Re0 lambda^2)")


@dataclass(frozen=True)
class IdentifiedPlantSpec:
    """Polynomial coefficients (ascending powers of y in mm) of an identified actuator (Fig. 7)."""

    m_g: float = _f(2.05, lo=0, lo_open=True)
    a21: tuple = _f((), doc="a21(y), 1/s^2")
    a22: tuple = _f((), doc="a22(y), 1/s")
    a23: tuple = _f((), doc="a23(y), mm/s^2")
    a31: tuple = _f((), doc="a31(y), 1/(mm s)")
    a33: tuple = _f((), doc="a33(y), 1/s")
    b21: tuple = _f((), doc="b21(y), mm/(s^2 kV^2)")
    Ce_nF: tuple = _f((), doc="Ce(y), nF")
    Re_kohm: tuple = _f((), doc="Re(y), kOhm")


@dataclass(frozen=True)
class PlantSpec:
    """The actuator: the reference plant or an identified one."""

    kind: str = _f("reference", choices=("reference", "identified"))
    reference: ReferencePlantSpec = _sub(ReferencePlantSpec)
    identified: IdentifiedPlantSpec = _sub(IdentifiedPlantSpec)


# ---------------------------------------------------------------------------------------------
# Profile, shaping filter, design
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProfileSpec:
    """Desired force-displacement behaviour (8)."""

    kind: str = _f("linear", choices=("linear", "softening", "stiffening", "msd"))
    k_star_N_per_mm: float = _f(0.013, lo=0, lo_open=True)
    y0_star_mm: float = _f(2.9, lo=0, lo_open=True)
    alpha_per_mm: float = _f(0.5, lo=0, lo_open=True, doc="softening/stiffening rate of k*(y)")
    m_star_N_s2_per_mm: float | None = _f(None, lo=0, lo_open=True, doc="msd: m*")
    b_star_N_s_per_mm: float | None = _f(None, lo=0, doc="msd: b*")
    tau_s: float | None = _f(None, lo=0, lo_open=True, doc="msd: time constant (m* = k* tau^2)")
    delta: float | None = _f(None, lo=0, lo_open=True, doc="msd: damping ratio (b* = 2 delta sqrt(k* m*))")


@dataclass(frozen=True)
class ShapingSpec:
    """Error shaping filter (12), Table I; the row follows from the profile kind."""

    omega_k_rad_per_s: float = _f(15.0, lo=0, lo_open=True)
    M_s: float = _f(2.0, lo=0, lo_open=True)


@dataclass(frozen=True)
class DesignSpec:
    """LMI problem (24), (27): bound, weight, grid and domain."""

    lambda_: float = _f(1.0, lo=0, lo_open=True, doc="L2-gain bound lambda of (24) (YAML key 'lambda')")
    W: typing.Any = _f("identity", doc="'identity', a list (diagonal) or a list of lists (n_m x n_m)")
    y_min_mm: float = _f(0.5, lo=0, lo_open=True)
    y_max_mm: float = _f(5.0, lo=0, lo_open=True)
    grid_points: int = _f(50, lo=2, hi=5000)
    dense_factor: int = _f(10, lo=10, hi=100, doc="verification grid = dense_factor x grid_points")
    lmi_margin: float = _f(1e-6, lo=0, lo_open=True, hi=1e-2, doc="strictness margin, solver units")
    f_min_N: float | None = _f(None, doc="force range for the achievable-region check; default from the force input")
    f_max_N: float | None = _f(None)


# ---------------------------------------------------------------------------------------------
# Experiment: force input, simulation, self-sensing, rig
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForceSpec:
    """Reference force applied by the linear actuator (compressive positive), N."""

    kind: str = _f("sine", choices=("sine", "am_square", "steps", "ramp", "csv"))
    frequency_hz: float = _f(0.1, lo=0, lo_open=True, doc="sine")
    mean_N: float = _f(0.016, doc="sine")
    amplitude_N: float = _f(0.010, lo=0, doc="sine")
    phase_deg: float = _f(-90.0, doc="sine: -90 starts at the minimum")
    low_N: float = _f(0.005, doc="am_square: level between pulses")
    high_N: float = _f(0.025, doc="am_square: largest pulse level")
    carrier_period_s: float = _f(2.0, lo=0, lo_open=True, doc="am_square: period of the square carrier")
    envelope_period_s: float = _f(10.0, lo=0, lo_open=True, doc="am_square: period of the amplitude envelope")
    points: tuple = _f((), doc="steps/ramp: [[t_s, f_N], ...], held (steps) or interpolated (ramp)")
    path: str = _f("", doc="csv: file with columns time_s, force_N (relative to the spec file)")


@dataclass(frozen=True)
class SimulationSpec:
    """Duration, rates, randomness and storage of the emulated experiment."""

    duration_s: float = _f(20.0, lo=0, lo_open=True, hi=3600)
    seed: int = _f(0, lo=0)
    modes: tuple = _f(("ideal", "rig"), doc="any of ideal, rig")
    y_init_mm: float | None = _f(None, lo=0, lo_open=True, doc="default: on the desired profile at f(0)")
    warmup_s: float = _f(1.0, lo=0, doc="metrics ignore the first warmup_s")
    acquisition_rate_hz: float = _f(20000.0, lo=1000)
    control_rate_hz: float = _f(5000.0, lo=100)
    force_loop_rate_hz: float = _f(2000.0, lo=100)
    control_delay_samples: int = _f(1, lo=0, hi=8, doc="computation delay of the interaction controller in control "
                                                         "periods: u computed at one control sample is applied from "
                                                         "the next (1) or later; 0: immediately")
    plant_substeps: int = _f(4, lo=1, hi=64, doc="electrical substeps (probe, amplifier, RC circuit) per "
                                                  "acquisition sample; the mechanics take one RK4 step per sample")
    decimate: int = _f(1, lo=1, doc="store every n-th 20 kHz sample (storage only)")
    storage_dtype: str = _f("float64", choices=("float64", "float32"),
                            doc="precision of the stored signals (time_s stays float64; metrics are computed "
                                "before storage); float32 makes traces.h5 about 3x smaller")


@dataclass(frozen=True)
class SensingSpec:
    """Self-sensing (Sec. III-F): probe, measurement noise, filters and RLS (34)."""

    probe_amplitude_V: float = _f(50.0, lo=0, lo_open=True)
    probe_frequency_hz: float = _f(1000.0, lo=0, lo_open=True)
    noise_v_V: float = _f(0.2, lo=0)
    noise_i_uA: float = _f(0.2, lo=0)
    forgetting: float = _f(0.995, lo=0.5, hi=1.0)
    bandpass_low_hz: float = _f(500.0, lo=0, lo_open=True)
    bandpass_high_hz: float = _f(2000.0, lo=0, lo_open=True)
    velocity_estimator: str = _f("observer", choices=("observer", "derivative"),
                                 doc="observer: model-based (3) driven by u and the measured force, corrected by y_raw; "
                                     "derivative: low-pass y and filtered derivative")
    observer_hz: float = _f(50.0, lo=0, lo_open=True, doc="observer: bandwidth of the correction by y_raw")
    y_filter_hz: float = _f(200.0, lo=0, lo_open=True, doc="derivative: low-pass on y_raw before the controller")
    velocity_filter_hz: float = _f(100.0, lo=0, lo_open=True, doc="derivative: bandwidth of the filtered derivative")


@dataclass(frozen=True)
class RigSpec:
    """Test rig (Sec. IV-A): amplifier, Linear Actuator 2, load cell, force loop."""

    amplifier_bandwidth_hz: float = _f(1000.0, lo=0, lo_open=True)
    amplifier_current_limit_mA: float = _f(2.0, lo=0, lo_open=True)
    actuator_mass_g: float = _f(30.0, lo=0, lo_open=True)
    actuator_damping_N_s_per_m: float = _f(10.0, lo=0, doc="viscous damping of Linear Actuator 2 (its drive)")
    motor_force_limit_N: float = _f(2.0, lo=0, lo_open=True)
    load_cell_stiffness_N_per_mm: float = _f(20.0, lo=0, lo_open=True)
    load_cell_noise_mN: float = _f(0.3, lo=0)
    force_kp: float = _f(5.0, lo=0, doc="PID on load-cell force: motor N per N of error (plus the reference as feedforward); "
                                        "10 and ki 4000/s give a ~50 Hz closed force loop (benchmarks/bench_sim.py)")
    force_ki_per_s: float = _f(50.0, lo=0)
    force_kd_s: float = _f(0.0, lo=0)
    force_integral_band_N: float | None = _f(0.002, lo=0, lo_open=True,
                                             doc="integrate the force error only while it is below this "
                                                 "(conditional-integration anti-windup); null: always")
    anti_windup_per_s: float = _f(200.0, lo=0, doc="back-calculation gain on the shaping-filter state")


@dataclass(frozen=True)
class Spec:
    """One experiment: plant, desired behaviour, design and (for simulate) the rig run."""

    name: str = _f("", doc="default: the file name without extension")
    description: str = _f("")
    v_max_kV: float = _f(2.5, lo=0, lo_open=True, hi=10.0, doc="voltage limit; the commanded voltage never exceeds it")
    plant: PlantSpec = _sub(PlantSpec)
    profile: ProfileSpec = _sub(ProfileSpec)
    shaping: ShapingSpec = _sub(ShapingSpec)
    design: DesignSpec = _sub(DesignSpec)
    force: ForceSpec = _sub(ForceSpec)
    simulation: SimulationSpec = _sub(SimulationSpec)
    sensing: SensingSpec = _sub(SensingSpec)
    rig: RigSpec = _sub(RigSpec)


@dataclass(frozen=True)
class LoadedSpec:
    """A parsed spec with its provenance: source path, exact text and SHA-256 of the text."""

    spec: Spec
    path: Path | None
    text: str
    sha256: str

    @property
    def name(self) -> str:
        return self.spec.name


YAML_KEY = {"lambda_": "lambda"}  # Python field name -> YAML key where they differ


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    return repr(v) if isinstance(v, str) else str(v)


def _number(path: str, v, integer: bool):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SpecError(f"{path}: {_fmt(v)} is not a number" + (" (an integer is required)" if integer else ""))
    if integer:
        if isinstance(v, float) and not v.is_integer():
            raise SpecError(f"{path}: {_fmt(v)} is not an integer")
        return int(v)
    v = float(v)
    if not math.isfinite(v):
        raise SpecError(f"{path}: {_fmt(v)} is not a finite number")
    return v


def _allowed(meta) -> str:
    parts = []
    if meta.get("lo") is not None:
        parts.append(f"{'>' if meta.get('lo_open') else '>='} {meta['lo']}")
    if meta.get("hi") is not None:
        parts.append(f"{'<' if meta.get('hi_open') else '<='} {meta['hi']}")
    return " and ".join(parts)


def _check_range(path: str, v, meta) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    below = lo is not None and (v < lo or (meta.get("lo_open") and v == lo))
    above = hi is not None and (v > hi or (meta.get("hi_open") and v == hi))
    if below or above:
        raise SpecError(f"{path}: {_fmt(v)} is out of range; allowed: {_allowed(meta)}")


def _parse_value(path: str, tp, v, meta):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        if v is None:
            return None
        tp = next(a for a in args if a is not type(None))
    if dataclasses.is_dataclass(tp):
        return _parse_section(path, tp, v)
    if tp is typing.Any:
        return _freeze(v)
    if v is None:
        raise SpecError(f"{path}: a value is required (got nothing)")
    if tp is float or tp is int:
        v = _number(path, v, integer=tp is int)
        _check_range(path, v, meta)
        return v
    if tp is str:
        if not isinstance(v, str):
            raise SpecError(f"{path}: {_fmt(v)} is not text")
        choices = meta.get("choices")
        if choices and v not in choices:
            raise SpecError(f"{path}: {_fmt(v)} is not one of {', '.join(choices)}")
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise SpecError(f"{path}: {_fmt(v)} is not true or false")
        return v
    if tp is tuple:
        if not isinstance(v, (list, tuple)):
            raise SpecError(f"{path}: {_fmt(v)} is not a list")
        return _freeze(v)
    raise TypeError(f"unsupported spec field type {tp!r} at {path}")


def _freeze(v):
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, dict):
        raise SpecError("nested mappings are not allowed here")
    return v


def _parse_section(path: str, cls, data):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{path or '<top>'}: expected a mapping of keys, got {_fmt(data)}")
    hints = typing.get_type_hints(cls)
    fields = {YAML_KEY.get(f.name, f.name): f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        where = f"{path}.{unknown[0]}" if path else str(unknown[0])
        raise SpecError(f"{where}: unknown key; allowed keys: {', '.join(fields)}")
    kwargs = {}
    for key, f in fields.items():
        sub = f"{path}.{key}" if path else key
        if key in data:
            kwargs[f.name] = _parse_value(sub, hints[f.name], data[key], f.metadata)
        elif dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = _parse_section(sub, hints[f.name], {})
    return cls(**kwargs)


def _cross_checks(spec: Spec) -> Spec:
    """Rules that involve more than one field."""
    d, p, s = spec.design, spec.profile, spec.simulation
    if d.y_max_mm <= d.y_min_mm:
        raise SpecError(f"design.y_max_mm: {d.y_max_mm} must be greater than design.y_min_mm ({d.y_min_mm})")
    if not d.y_min_mm <= p.y0_star_mm <= d.y_max_mm:
        raise SpecError(f"profile.y0_star_mm: {p.y0_star_mm} lies outside the design domain "
                        f"[{d.y_min_mm}, {d.y_max_mm}] mm")
    if p.kind == "msd":
        by_mb = p.m_star_N_s2_per_mm is not None or p.b_star_N_s_per_mm is not None
        by_td = p.tau_s is not None or p.delta is not None
        if by_mb == by_td:
            raise SpecError("profile: a msd profile needs either (m_star_N_s2_per_mm, b_star_N_s_per_mm) "
                            "or (tau_s, delta), not " + ("both" if by_mb else "neither"))
        pair = ("m_star_N_s2_per_mm", "b_star_N_s_per_mm") if by_mb else ("tau_s", "delta")
        for k in pair:
            if getattr(p, k) is None:
                raise SpecError(f"profile.{k}: missing; a msd profile given this way needs both {pair[0]} and {pair[1]}")
    else:
        for k in ("m_star_N_s2_per_mm", "b_star_N_s_per_mm", "tau_s", "delta"):
            if getattr(p, k) is not None:
                raise SpecError(f"profile.{k}: only allowed for kind msd, got kind {p.kind!r}")
    if spec.plant.kind == "identified":
        ident = spec.plant.identified
        for k in ("a21", "a22", "a23", "a31", "a33", "b21", "Ce_nF", "Re_kohm"):
            coef = getattr(ident, k)
            if len(coef) == 0:
                raise SpecError(f"plant.identified.{k}: missing; an identified plant needs the polynomial "
                                f"coefficients (ascending powers of y in mm) of a21, a22, a23, a31, a33, b21, Ce_nF, Re_kohm")
            for i, c in enumerate(coef):
                _number(f"plant.identified.{k}[{i}]", c, integer=False)
    elif spec.plant.reference.r_out_mm <= spec.plant.reference.r_in_mm:
        raise SpecError(f"plant.reference.r_out_mm: {spec.plant.reference.r_out_mm} must exceed r_in_mm "
                        f"({spec.plant.reference.r_in_mm})")
    W = d.W
    if not (W == "identity" or isinstance(W, tuple)):
        raise SpecError(f"design.W: {_fmt(W)} is not 'identity', a list or a list of lists")
    if isinstance(W, tuple):
        for i, row in enumerate(W):
            for j, c in enumerate(row if isinstance(row, tuple) else (row,)):
                _number(f"design.W[{i}]" + (f"[{j}]" if isinstance(row, tuple) else ""), c, integer=False)
    bad = [m for m in s.modes if m not in ("ideal", "rig")]
    if bad or len(s.modes) == 0:
        raise SpecError(f"simulation.modes: {list(s.modes)} must be a non-empty list of ideal, rig")
    ratios = (s.acquisition_rate_hz / s.control_rate_hz, s.acquisition_rate_hz / s.force_loop_rate_hz)
    for key, r in zip(("control_rate_hz", "force_loop_rate_hz"), ratios):
        if abs(r - round(r)) > 1e-9:
            raise SpecError(f"simulation.{key}: {getattr(s, key)} must divide acquisition_rate_hz "
                            f"({s.acquisition_rate_hz}) into a whole number of samples")
    sn = spec.sensing
    if sn.bandpass_high_hz <= sn.bandpass_low_hz:
        raise SpecError(f"sensing.bandpass_high_hz: {sn.bandpass_high_hz} must exceed bandpass_low_hz ({sn.bandpass_low_hz})")
    if sn.bandpass_high_hz >= s.acquisition_rate_hz / 2:
        raise SpecError(f"sensing.bandpass_high_hz: {sn.bandpass_high_hz} must be below the Nyquist rate "
                        f"{s.acquisition_rate_hz / 2}")
    if not sn.bandpass_low_hz < sn.probe_frequency_hz < sn.bandpass_high_hz:
        raise SpecError(f"sensing.probe_frequency_hz: {sn.probe_frequency_hz} must lie inside the band-pass "
                        f"[{sn.bandpass_low_hz}, {sn.bandpass_high_hz}] Hz")
    f = spec.force
    if f.kind in ("steps", "ramp"):
        if len(f.points) == 0:
            raise SpecError(f"force.points: missing; kind {f.kind} needs [[t_s, f_N], ...]")
        last = -math.inf
        for i, pt in enumerate(f.points):
            if not (isinstance(pt, tuple) and len(pt) == 2):
                raise SpecError(f"force.points[{i}]: {_fmt(list(pt) if isinstance(pt, tuple) else pt)} is not a pair [t_s, f_N]")
            t = _number(f"force.points[{i}][0]", pt[0], integer=False)
            _number(f"force.points[{i}][1]", pt[1], integer=False)
            if t <= last:
                raise SpecError(f"force.points[{i}][0]: {t} must be later than the previous time {last}")
            last = t
    if f.kind == "csv" and not f.path:
        raise SpecError("force.path: missing; kind csv needs the path of a CSV file with columns time_s, force_N")
    if f.kind == "am_square" and f.high_N < f.low_N:
        raise SpecError(f"force.high_N: {f.high_N} must be at least force.low_N ({f.low_N})")
    return spec


def parse_spec(text: str, path: Path | None = None) -> LoadedSpec:
    """Parse and validate spec ``text``; ``path`` only names it and resolves relative files."""
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise SpecError(f"<yaml>: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    if data is None:
        data = {}
    spec = _parse_section("", Spec, data)
    if not spec.name:
        spec = dataclasses.replace(spec, name=path.stem if path is not None else "spec")
    if not all(c.isalnum() or c in "-_." for c in spec.name):
        raise SpecError(f"name: {spec.name!r} may contain only letters, digits, '-', '_' and '.'")
    spec = _cross_checks(spec)
    return LoadedSpec(spec=spec, path=path, text=text, sha256=hashlib.sha256(text.encode()).hexdigest())


def load_spec(path: str | Path) -> LoadedSpec:
    """Read and parse a spec file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read the spec file ({exc})") from None
    try:
        return parse_spec(text, path)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None


def schema_rows(cls=Spec, prefix: str = ""):
    """(yaml path, default, rule, doc) for every field: the source of ``docs/spec.md`` tables."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{YAML_KEY.get(f.name, f.name)}"
        if dataclasses.is_dataclass(hints[f.name]):
            yield from schema_rows(hints[f.name], key + ".")
            continue
        m = f.metadata
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        rule = "one of " + ", ".join(m["choices"]) if m.get("choices") else _allowed(m)
        yield key, default, rule, m.get("doc", "")


def schema_markdown() -> str:
    """The field tables of ``docs/spec.md`` (between its schema markers), one table per section."""
    sections: dict[str, list] = {}
    for key, default, rule, doc in schema_rows():
        sections.setdefault(key.rsplit(".", 1)[0] if "." in key else "(top level)", []).append((key, default, rule, doc))
    out = []
    for sec, items in sections.items():
        out.append(f"\n### `{sec}`\n\n| key | default | allowed | meaning |\n|---|---|---|---|")
        for key, default, rule, doc in items:
            if default is None:
                d = "(none)"
            elif isinstance(default, tuple):
                d = str(list(default))
            else:
                d = repr(default) if isinstance(default, str) else str(default)
            out.append(f"| `{key}` | `{d}` | {rule} | {doc} |")
    return "\n".join(out).lstrip("\n") + "\n"
