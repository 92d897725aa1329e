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
import stat
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import SpecError

MAX_NESTING_DEPTH = 16
"""Deepest nesting of mappings and lists below the document a spec may use.  The schema needs
four (``design`` > ``W`` > a row > an entry); 16 leaves room for anchors and merges while keeping
the recursive YAML composer far from Python's recursion limit."""

MAX_EXPANDED_VALUES = 200_000
"""Most values (mapping entries and list items, every alias counted at its full size) one spec
may expand to.  A ``force.points`` list of 60 000 steps is 180 000 values; longer recordings
belong in a CSV force.  Without a bound, nested aliases (a "billion laughs" document of a few
hundred bytes) expand to billions of values and exhaust memory."""

MAX_INT_DIGITS = 4000
"""Longest integer literal read (characters); Python refuses to convert decimal integers longer
than 4300 digits, and no spec key takes more than 20."""

EXTENSION_PREFIX = "x-"
"""Top-level keys starting with this are ignored: a place to hold YAML anchors that sections copy
with merge keys (``<<: *name``), as in docker-compose files."""

_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads 1e5 / 1.0e-3 (YAML 1.2 floats) as numbers, refuses duplicate keys
    (plain YAML silently keeps the last one) and non-scalar keys, supports merge keys, and bounds
    the nesting depth and the size that aliases expand to (see :func:`_load_yaml`)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._where: list[str] = []   # YAML path of the node being composed
        self.paths: dict[int, str] = {}  # id(node) -> YAML path, filled by _measure

    def compose_node(self, parent, index):
        if isinstance(index, yaml.ScalarNode):
            self._where.append(f".{index.value}" if self._where else str(index.value))
        elif isinstance(index, int):
            self._where.append(f"[{index}]")
        else:
            self._where.append("")
        try:
            if len(self._where) > MAX_NESTING_DEPTH + 1 and not self.check_event(yaml.AliasEvent):
                mark = self.peek_event().start_mark
                raise SpecError(f"{_path_text(self._where) or '<top>'}: nested deeper than {MAX_NESTING_DEPTH} "
                                f"levels (line {mark.line + 1}, column {mark.column + 1}); allowed: at most "
                                f"{MAX_NESTING_DEPTH} levels of mappings and lists")
            return super().compose_node(parent, index)
        finally:
            self._where.pop()

    def path_of(self, node) -> str:
        return self.paths.get(id(node), "") or "<top>"


def _path_text(parts) -> str:
    return "".join(parts).lstrip(".")


def _children(node):
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            yield k, None
            yield v, k
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            yield v, i


def _measure(root, paths: dict[int, str]) -> None:
    """Refuse alias cycles, nesting (through aliases) deeper than MAX_NESTING_DEPTH and documents
    that expand to more than MAX_EXPANDED_VALUES values; record each node's YAML path.

    An iterative depth-first walk, memoised per node, so that it takes time proportional to the
    text even when aliases make the expanded document astronomically large.
    """
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    on_path: set[int] = set()
    paths[id(root)] = ""
    stack: list[tuple[object, bool]] = [(root, False)]
    while stack:
        node, finished = stack.pop()
        nid = id(node)
        if finished:
            kids = [k for k, _ in _children(node)]
            size[nid] = 1 + sum(size[id(k)] for k in kids)
            depth[nid] = 1 + max((depth[id(k)] for k in kids), default=0)
            on_path.discard(nid)
            where = paths[nid] or "<top>"
            if size[nid] > MAX_EXPANDED_VALUES:
                raise SpecError(f"{where}: expands to more than {MAX_EXPANDED_VALUES} values, YAML aliases counted "
                                f"in full (line {node.start_mark.line + 1}); allowed: at most {MAX_EXPANDED_VALUES} "
                                f"(long recordings belong in a CSV force)")
            if depth[nid] > MAX_NESTING_DEPTH + 1:
                raise SpecError(f"{where}: nested deeper than {MAX_NESTING_DEPTH} levels through YAML aliases "
                                f"(line {node.start_mark.line + 1}); allowed: at most {MAX_NESTING_DEPTH} levels")
            continue
        if nid in size:
            continue
        if nid in on_path:
            raise SpecError(f"{paths.get(nid) or '<top>'}: a YAML alias refers to the value that contains it "
                            f"(line {node.start_mark.line + 1}); allowed: aliases of complete values only")
        on_path.add(nid)
        stack.append((node, True))
        base = paths[nid]
        for kid, index in _children(node):
            if id(kid) not in paths:
                if isinstance(index, yaml.ScalarNode):
                    paths[id(kid)] = f"{base}.{index.value}" if base else str(index.value)
                elif isinstance(index, int):
                    paths[id(kid)] = f"{base}[{index}]"
                else:
                    paths[id(kid)] = base
            if id(kid) not in size:
                stack.append((kid, False))


def _mapping_without_duplicates(loader, node, deep=False):
    """A mapping whose own keys are plain scalars given once; merge keys (``<<``) copy the keys of
    another mapping that the mapping's own keys then override (YAML merge, one level deep)."""
    where = loader.path_of(node)
    seen = {}
    for key_node, _ in node.value:
        if key_node.tag == _MERGE_TAG:
            continue
        if not isinstance(key_node, yaml.ScalarNode):
            kind = "list" if isinstance(key_node, yaml.SequenceNode) else "mapping"
            raise SpecError(f"{where}: a {kind} used as a key (line {key_node.start_mark.line + 1}, column "
                            f"{key_node.start_mark.column + 1}); allowed: plain keys such as 'design'")
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            full = f"{where}.{key}" if where != "<top>" else str(key)
            raise SpecError(f"{full}: duplicate key (lines {seen[key] + 1} and {key_node.start_mark.line + 1}); "
                            f"give each key once, merging its settings into one mapping")
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


def _int_within_limits(loader, node):
    if len(node.value) > MAX_INT_DIGITS:
        raise SpecError(f"{loader.path_of(node)}: an integer of {len(node.value)} characters (line "
                        f"{node.start_mark.line + 1}); allowed: at most {MAX_INT_DIGITS} digits")
    return yaml.SafeLoader.construct_yaml_int(loader, node)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_without_duplicates)
_Loader.add_constructor("tag:yaml.org,2002:int", _int_within_limits)
_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)$|^[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)$""", re.X),
    list("-+0123456789."),
)


def _load_yaml(text: str):
    """The YAML document of ``text`` as Python objects (None for an empty document).

    Composes the node graph first (depth-bounded), measures it (:func:`_measure`), and only then
    constructs objects, so that neither deep nesting nor alias bombs cost more than the text.
    """
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _measure(node, loader.paths)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _f(default, lo=None, hi=None, lo_open=False, hi_open=False, choices=None, doc="", mapping=False):
    """A spec field with its validation rule (``mapping``: a YAML mapping with free keys, read as a
    tuple of (key, value) pairs and validated by the section's cross-check)."""
    meta = dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices, doc=doc, mapping=mapping)
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


def _sub(cls):
    return field(default_factory=cls, metadata=dict(doc=cls.__doc__.splitlines()[0] if cls.__doc__ else ""))


FORCE_LIMIT_N = 100.0
"""Largest force magnitude any spec key takes: a mm-scale DEA works with mN to a few N, and no
rig of this scale applies 100 N."""

Y_LIMIT_MM = 100.0
"""Largest displacement any spec key takes: a membrane of cm radius moves mm, not metres."""

RATE_LIMIT_HZ = 200_000.0
"""Highest sampling rate: 10x the default 20 kHz, which already resolves the 1 kHz probe;
run time and stored data grow in proportion."""


# ---------------------------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferencePlantSpec:
    """Physical parameters of the reference actuator (docs/reference-plant.md)."""

    r_in_mm: float = _f(6.25, lo=0, lo_open=True, hi=100, doc="inner radius of the annular membrane (actuators of "
                                                              "this kind are mm to cm wide)")
    r_out_mm: float = _f(11.0, lo=0, lo_open=True, hi=200, doc="outer radius")
    z0_um: float = _f(40.0, lo=1, hi=5000, doc="membrane thickness (elastomer films are 10-1000 um; below 1 um none "
                                               "is free-standing)")
    lambda_p: float = _f(1.0, lo=1.0, hi=10, doc="pre-stretch (elastomer membranes tear beyond 6-8)")
    C10_MPa: float = _f(0.17, lo=0, lo_open=True, hi=100, doc="Yeoh coefficients C_i0 (elastomers: 0.01-10 MPa)")
    C20_MPa: float = _f(0.0, lo=-100, hi=100)
    C30_MPa: float = _f(0.0, lo=-100, hi=100)
    E_v_MPa: float = _f(0.30, lo=0, hi=100, doc="Maxwell branch modulus (viscoelastic state x3)")
    tau_v_s: float = _f(0.5, lo=1e-3, hi=1e4, doc="Maxwell branch time constant (below 1 ms x3 is stiffer than the "
                                                  "explicit RK4 step at the lowest acquisition rate can follow)")
    c_N_s_per_m: float = _f(0.10, lo=0, hi=100, doc="viscous damping")
    eps_r: float = _f(2.8, lo=1.0, hi=100, doc="relative permittivity (elastomers 2-10, filled composites up to ~100)")
    xi: float = _f(0.70, lo=0, hi=1, lo_open=True, doc="effective electrode coverage")
    C_par_pF: float = _f(0.0, lo=0, hi=1e5, doc="parallel (parasitic) capacitance (cables, amplifier: pF to nF)")
    k_s_N_per_m: float = _f(45.0, lo=0, hi=1e4, doc="linear bias spring rate (10 N/mm leaves a DEA of mN forces no "
                                                    "stroke)")
    y_s0_mm: float = _f(8.0, lo=-1000, hi=1000, doc="linear bias spring free position")
    F_n_N: float = _f(0.77, lo=0, hi=100, doc="negative-rate (bistable) spring force scale")
    delta_n_mm: float = _f(3.5, lo=0.1, hi=100, doc="bistable spring length scale (its cubic term overflows below "
                                                    "0.1 mm)")
    y_n_mm: float = _f(2.95, lo=-100, hi=100, doc="bistable spring centre (set by Linear Actuator 1)")
    m_g: float = _f(2.05, lo=0.01, hi=1000, doc="moving mass (spacer), paper Sec. IV-B")
    Re0_kohm: float = _f(20.0, lo=0, lo_open=True, hi=1e5, doc="electrode resistance at y = 0 (Re = Re0 lambda^2)")


@dataclass(frozen=True)
class IdentifiedPlantSpec:
    """Polynomial coefficients (ascending powers of y in mm) of an identified actuator (Fig. 7)."""

    m_g: float = _f(2.05, lo=0.01, hi=1000)
    a21: tuple = _f((), doc="a21(y), 1/s^2")
    a22: tuple = _f((), doc="a22(y), 1/s")
    a23: tuple = _f((), doc="a23(y), mm/s^2")
    a31: tuple = _f((), doc="a31(y), 1/(mm s)")
    a33: tuple = _f((), doc="a33(y), 1/s")
    b21: tuple = _f((), doc="b21(y), mm/(s^2 kV^2)")
    Ce_nF: tuple = _f((), doc="Ce(y), nF")
    Re_kohm: tuple = _f((), doc="Re(y), kOhm")
    fit_range_mm: tuple = _f((), doc="[lo, hi]: the displacements the polynomials were fitted on; an auto design "
                                     "domain stays inside it (default: 0.05-6 mm)")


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
    k_star_N_per_mm: float = _f(0.013, lo=1e-4, hi=100, doc="desired stiffness k*; the paper uses 0.01-0.1 N/mm")
    y0_star_mm: float = _f(2.9, lo=0, lo_open=True, hi=Y_LIMIT_MM)
    alpha_per_mm: float = _f(0.5, lo=0, lo_open=True, hi=10, doc="softening/stiffening rate of k*(y)")
    m_star_N_s2_per_mm: float | None = _f(None, lo=1e-9, hi=1e3, doc="msd: m*")
    b_star_N_s_per_mm: float | None = _f(None, lo=0, hi=1e3, doc="msd: b*")
    tau_s: float | None = _f(None, lo=1e-3, hi=1e3, doc="msd: time constant (m* = k* tau^2)")
    delta: float | None = _f(None, lo=0, lo_open=True, hi=100, doc="msd: damping ratio (b* = 2 delta sqrt(k* m*))")


@dataclass(frozen=True)
class ShapingSpec:
    """Error shaping filter (12), Table I; the row follows from the profile kind."""

    omega_k_rad_per_s: float = _f(15.0, lo=1e-3, hi=1e4, doc="bandwidth of the error weight (1e4 rad/s: 1.6 kHz, "
                                                             "beyond what a 5 kHz controller realises)")
    M_s: float = _f(2.0, lo=0.01, hi=100, doc="bound on the sensitivity peak (1-3 in practice)")


@dataclass(frozen=True)
class DesignSpec:
    """LMI problem (24), (27): bound, weight, grid and domain."""

    lambda_: float = _f(1.0, lo=1e-3, hi=1e3, doc="L2-gain bound lambda of (24) (YAML key 'lambda'), in normalised "
                                                  "units where 1 is the natural scale; outside 1e-3..1e3 the LMI "
                                                  "entries span too many orders for the solver")
    W: typing.Any = _f("identity", doc="'identity', a list (diagonal) or a list of lists (n_m x n_m)")
    domain: str | None = _f(None, choices=("auto", "explicit"),
                            doc="auto (the default without y_min_mm / y_max_mm): the narrowest domain holding the "
                                "desired displacements of the force range with a margin for transients, grown while "
                                "the loop certificate passes (docs/design.md); explicit (the default with them): "
                                "y_min_mm..y_max_mm")
    y_min_mm: float | None = _f(None, lo=0.01, hi=Y_LIMIT_MM, doc="explicit design domain (give both ends or "
                                                                   "neither); y -> 0 is a singular geometry")
    y_max_mm: float | None = _f(None, lo=0, lo_open=True, hi=Y_LIMIT_MM, doc="(a membrane of cm radius moves mm, "
                                                                             "not metres)")
    grid_points: int = _f(50, lo=2, hi=5000)
    search_grid_points: int = _f(20, lo=5, hi=1000, doc="auto domain: grid of each trial design while the domain is "
                                                        "searched (the final design uses grid_points)")
    domain_gain_limit: float = _f(3.0, lo=1.0, hi=1e6, doc="auto domain: an end grows only while ||K~ W|| stays within "
                                                           "this many times the narrowest domain's (docs/design.md)")
    formulation: str = _f("auto", choices=("auto", "continuous", "sampled"),
                          doc="continuous: (24) on the frozen continuous loop (the paper); sampled: (24) and its "
                              "sampled-data counterpart at the control rate with the delay and the amplifier; auto: "
                              "continuous, and sampled when the continuous gain fails a sampled-data check")
    dense_factor: int = _f(10, lo=10, hi=100, doc="verification grid = dense_factor x grid_points")
    lmi_margin: float = _f(1e-6, lo=0, lo_open=True, hi=1e-2, doc="strictness margin, solver units")
    refine: bool = _f(False, doc="refine the LMI gain on the BMI (19)-(20) with a full P (docs/design.md)")
    weight_search: bool = _f(True, doc="when the gain fails a self-sensed rig-loop check, re-design with the weight "
                                       "of x1 in W scaled (1/2, 2, then on one side to 1/16 or 16) and keep the "
                                       "first candidate that passes every check (docs/design.md)")
    f_min_N: float | None = _f(None, lo=-FORCE_LIMIT_N, hi=FORCE_LIMIT_N, doc="force range for the "
                                                                              "achievable-region check and the "
                                                                              "operating-point checks of the "
                                                                              "certificate: give both "
                                                                              "or neither (then it follows from the "
                                                                              "force input, a CSV force included)")
    f_max_N: float | None = _f(None, lo=-FORCE_LIMIT_N, hi=FORCE_LIMIT_N)
    static_error_max_mm: float | None = _f(None, lo=0, lo_open=True, hi=Y_LIMIT_MM, doc="limit of the "
                                           "operating-point check on the interaction error e_i at which "
                                           "the self-sensed loop rests; default: the floor of the emulation's settling band "
                                           "(a loop resting farther off never settles; docs/design.md)")


# ---------------------------------------------------------------------------------------------
# Experiment: force input, simulation, self-sensing, rig
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForceSpec:
    """Reference force applied by the linear actuator (compressive positive), N."""

    kind: str = _f("sine", choices=("sine", "am_square", "steps", "ramp", "csv"))
    frequency_hz: float = _f(0.1, lo=0, lo_open=True, hi=1000, doc="sine (the force loop cannot apply more than 1 kHz)")
    mean_N: float = _f(0.016, lo=-FORCE_LIMIT_N, hi=FORCE_LIMIT_N, doc="sine")
    amplitude_N: float = _f(0.010, lo=0, hi=FORCE_LIMIT_N, doc="sine")
    phase_deg: float = _f(-90.0, lo=-360, hi=360, doc="sine: -90 starts at the minimum")
    low_N: float = _f(0.005, lo=-FORCE_LIMIT_N, hi=FORCE_LIMIT_N, doc="am_square: level between pulses")
    high_N: float = _f(0.025, lo=-FORCE_LIMIT_N, hi=FORCE_LIMIT_N, doc="am_square: largest pulse level")
    carrier_period_s: float = _f(2.0, lo=1e-3, hi=1e5, doc="am_square: period of the square carrier")
    envelope_period_s: float = _f(10.0, lo=1e-3, hi=1e5, doc="am_square: period of the amplitude envelope")
    points: tuple = _f((), doc="steps/ramp: [[t_s, f_N], ...], held (steps) or interpolated (ramp); forces within "
                               "+-100 N")
    path: str = _f("", doc="csv: file with columns time_s, force_N (relative to the spec file), read and checked "
                           "when the spec is loaded; forces within +-100 N")


@dataclass(frozen=True)
class SimulationSpec:
    """Duration, rates, randomness and storage of the emulated experiment."""

    duration_s: float = _f(20.0, lo=1e-3, hi=3600, doc="runs needing more memory than the machine has are refused "
                                                       "(docs/cli.md)")
    seed: int = _f(0, lo=0, hi=2**63 - 1, doc="stored as a 64-bit integer")
    modes: tuple = _f(("ideal", "rig"), doc="any of ideal, rig")
    y_init_mm: float | None = _f(None, lo=0, lo_open=True, hi=Y_LIMIT_MM, doc="default: on the desired profile at f(0)")
    warmup_s: float = _f(1.0, lo=0, hi=3600, doc="metrics ignore the first warmup_s (less than duration_s)")
    acquisition_rate_hz: float = _f(20000.0, lo=1000, hi=RATE_LIMIT_HZ, doc="(run time and stored data grow with it; "
                                                                            "20 kHz already resolves the 1 kHz probe)")
    control_rate_hz: float = _f(5000.0, lo=100, hi=RATE_LIMIT_HZ, doc="at most acquisition_rate_hz")
    force_loop_rate_hz: float = _f(2000.0, lo=100, hi=RATE_LIMIT_HZ, doc="at most acquisition_rate_hz")
    control_delay_samples: int = _f(1, lo=0, hi=8, doc="computation delay of the interaction controller in control "
                                                         "periods: u computed at one control sample is applied from "
                                                         "the next (1) or later; 0: immediately")
    plant_substeps: int = _f(4, lo=1, hi=64, doc="electrical substeps (probe, amplifier, RC circuit) per "
                                                  "acquisition sample; the mechanics take one RK4 step per sample")
    decimate: int = _f(1, lo=1, hi=100000, doc="store every n-th 20 kHz sample (storage only)")
    storage_dtype: str = _f("float64", choices=("float64", "float32"),
                            doc="precision of the stored signals (time_s stays float64; metrics are computed "
                                "before storage); float32 makes traces.h5 about 3x smaller")
    storage_compression: str = _f("gzip", choices=("gzip", "none"),
                                  doc="encoding of the stored signals in traces.h5: gzip (byte shuffle + deflate, "
                                      "smaller file) or none (plain chunks, faster to write); the samples are the "
                                      "same, so the design does not go stale")


@dataclass(frozen=True)
class SensingSpec:
    """Self-sensing (Sec. III-F): probe, measurement noise, filters and RLS (34)."""

    probe_amplitude_V: float = _f(50.0, lo=0, lo_open=True, hi=1000, doc="at most half of v_max")
    probe_frequency_hz: float = _f(1000.0, lo=0, lo_open=True, hi=RATE_LIMIT_HZ / 2)
    noise_v_V: float = _f(0.2, lo=0, hi=1000, doc="(more noise than the largest probe leaves nothing to sense)")
    noise_i_uA: float = _f(0.2, lo=0, hi=1000)
    forgetting: float = _f(0.995, lo=0.5, hi=1.0)
    bandpass_low_hz: float = _f(500.0, lo=1, hi=RATE_LIMIT_HZ / 2, doc="(a lower edge below 1 Hz makes the filter "
                                                                       "singular at 20 kHz)")
    bandpass_high_hz: float = _f(2000.0, lo=1, hi=RATE_LIMIT_HZ / 2, doc="below the Nyquist rate")
    velocity_estimator: str = _f("observer", choices=("observer", "derivative"),
                                 doc="observer: model-based (3) driven by u and the measured force, corrected by y_raw; "
                                     "derivative: low-pass y and filtered derivative")
    observer_hz: float = _f(50.0, lo=0, lo_open=True, hi=1000, doc="observer: bandwidth of the correction by y_raw "
                                                                   "(above 1 kHz it follows the probe ripple)")
    y_filter_hz: float = _f(200.0, lo=0, lo_open=True, hi=RATE_LIMIT_HZ / 2, doc="derivative: low-pass on y_raw "
                                                                                 "before the controller (below the "
                                                                                 "Nyquist rate)")
    velocity_filter_hz: float = _f(100.0, lo=0, lo_open=True, hi=RATE_LIMIT_HZ / 2, doc="derivative: bandwidth of "
                                                                                        "the filtered derivative "
                                                                                        "(below the Nyquist rate)")


@dataclass(frozen=True)
class RigSpec:
    """Test rig (Sec. IV-A): amplifier, Linear Actuator 2, load cell, force loop."""

    amplifier_bandwidth_hz: float = _f(1000.0, lo=0, lo_open=True, hi=1e6)
    amplifier_current_limit_mA: float = _f(2.0, lo=0, lo_open=True, hi=1000)
    actuator_mass_g: float = _f(30.0, lo=0.1, hi=1e4)
    actuator_damping_N_s_per_m: float = _f(10.0, lo=0, hi=1e4, doc="viscous damping of Linear Actuator 2 (its drive)")
    motor_force_limit_N: float = _f(2.0, lo=0, lo_open=True, hi=FORCE_LIMIT_N)
    load_cell_stiffness_N_per_mm: float = _f(20.0, lo=0, lo_open=True, hi=1e4)
    load_cell_noise_mN: float = _f(0.3, lo=0, hi=1000)
    force_kp: float = _f(5.0, lo=0, hi=1e4, doc="PID on load-cell force: motor N per N of error (plus the reference "
                                                "as feedforward); 10 and ki 4000/s give a ~50 Hz closed force loop "
                                                "(benchmarks/bench_sim.py)")
    force_ki_per_s: float = _f(50.0, lo=0, hi=1e7)
    force_kd_s: float = _f(0.0, lo=0, hi=10)
    force_integral_band_N: float | None = _f(0.002, lo=0, lo_open=True, hi=FORCE_LIMIT_N,
                                             doc="integrate the force error only while it is below this "
                                                 "(conditional-integration anti-windup); null: always")
    anti_windup_per_s: float = _f(200.0, lo=0, hi=1e6, doc="back-calculation gain on the shaping-filter state")


# ---------------------------------------------------------------------------------------------
# Plant uncertainty (verified on samples, not proven for the box)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UncertaintySpec:
    """Ranges of plant parameters over which verification samples the loop."""

    parameters: tuple = _f((), mapping=True,
                           doc="plant parameter -> 'p%' (nominal +- p percent) or [lo, hi]; any numeric key of "
                               "plant.reference, or m_g of plant.identified")
    identified_scale: tuple = _f((), mapping=True,
                                 doc="identified plants: function (a21, a22, a23, a31, a33, b21, Ce_nF, Re_kohm) -> "
                                     "scale factor 'p%' (1 +- p/100) or [lo, hi]")
    samples: int = _f(16, lo=0, hi=1000, doc="space-filling (Latin hypercube) plant samples besides the vertices")
    max_vertices: int = _f(16, lo=0, hi=1024, doc="all 2^P vertices of the box when there are at most this many, "
                                                  "else a seeded subset of this many (incl. the all-low and all-high corners)")
    seed: int = _f(0, lo=0, doc="seed of the vertex subset and of the space-filling sample")
    design: str = _f("robust", choices=("robust", "nominal"),
                     doc="robust: the LMIs are imposed for the nominal plant and every plant of the design sample "
                         "(docs/design.md); nominal: for the nominal plant only (the box is then only verified)")
    design_samples: int = _f(4, lo=0, hi=200, doc="robust design: space-filling plant samples besides the vertices "
                                                  "(drawn with seed + 1, so that they differ from the verification's)")

    @property
    def enabled(self) -> bool:
        return bool(self.parameters or self.identified_scale)


_PERCENT = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*%\s*$")
_SCALED_FUNCTIONS = ("a21", "a22", "a23", "a31", "a33", "b21", "Ce_nF", "Re_kohm")


def _range(path: str, given, nominal: float, meta) -> tuple[float, float]:
    """[lo, hi] from 'p%' (relative to ``nominal``) or a two-number list, checked against ``meta``."""
    if isinstance(given, str) and _PERCENT.match(given):
        p = float(_PERCENT.match(given).group(1))
        if not 0.0 < p < 100.0:
            raise SpecError(f"{path}: {_fmt(given)} is out of range; allowed: a percentage > 0 and < 100")
        if nominal == 0.0:
            raise SpecError(f"{path}: {_fmt(given)} is relative to the nominal value 0 and spans nothing; "
                            f"give an absolute range [lo, hi]")
        lo, hi = sorted((nominal * (1 - p / 100.0), nominal * (1 + p / 100.0)))
    elif isinstance(given, tuple) and len(given) == 2:
        lo = _number(f"{path}[0]", given[0], integer=False)
        hi = _number(f"{path}[1]", given[1], integer=False)
        if not lo < hi:
            raise SpecError(f"{path}: {list(given)} is not a range; allowed: [lo, hi] with lo < hi")
    else:
        shown = list(given) if isinstance(given, tuple) else given
        raise SpecError(f"{path}: {_fmt(shown)} is not a range; allowed: 'p%' (nominal +- p percent, e.g. '10%') "
                        f"or [lo, hi]")
    for end, v in (("lower", lo), ("upper", hi)):
        try:
            _check_range(path, v, meta)
        except SpecError:
            raise SpecError(f"{path}: the {end} end {v:.6g} of {_fmt(list(given) if isinstance(given, tuple) else given)} "
                            f"is out of range; allowed: {_allowed(meta)}") from None
    return float(lo), float(hi)


def _check_uncertainty(spec: Spec) -> Spec:
    """Validate ``uncertainty`` against the plant kind and turn its values into (name, lo, hi)."""
    u, ps = spec.uncertainty, spec.plant
    section = ps.reference if ps.kind == "reference" else ps.identified
    numeric = {f.name: f for f in dataclasses.fields(section) if f.type in (float, "float")}
    if ps.kind == "identified":
        numeric = {k: f for k, f in numeric.items() if k == "m_g"}
    params = []
    for name, given in u.parameters:
        path = f"uncertainty.parameters.{name}"
        if name not in numeric:
            hint = "" if ps.kind == "reference" else "; scale the identified functions with uncertainty.identified_scale"
            raise SpecError(f"{path}: unknown parameter of the {ps.kind} plant; allowed: {', '.join(numeric)}{hint}")
        params.append((name,) + _range(path, given, float(getattr(section, name)), numeric[name].metadata))
    scales = []
    if u.identified_scale and ps.kind != "identified":
        raise SpecError(f"uncertainty.identified_scale: only for plant.kind identified (this plant is {ps.kind}); "
                        f"give ranges of its parameters in uncertainty.parameters")
    for name, given in u.identified_scale:
        path = f"uncertainty.identified_scale.{name}"
        if name not in _SCALED_FUNCTIONS:
            raise SpecError(f"{path}: unknown function; allowed: {', '.join(_SCALED_FUNCTIONS)}")
        scales.append((name,) + _range(path, given, 1.0, dict(lo=0, lo_open=True)))
    if ps.kind == "reference":
        r = dict((n, (lo, hi)) for n, lo, hi in params)
        r_in = r.get("r_in_mm", (section.r_in_mm,) * 2)
        r_out = r.get("r_out_mm", (section.r_out_mm,) * 2)
        if r_out[0] <= r_in[1]:
            raise SpecError(f"uncertainty.parameters: r_out_mm (down to {r_out[0]:g}) must exceed r_in_mm "
                            f"(up to {r_in[1]:g}) everywhere in the box")
    return dataclasses.replace(spec, uncertainty=dataclasses.replace(u, parameters=tuple(params),
                                                                     identified_scale=tuple(scales)))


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
    uncertainty: UncertaintySpec = _sub(UncertaintySpec)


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
MAX_SHOWN_CHARS = 60
"""Longest given value quoted in an error message (keeps each message to one readable line)."""


def _fmt(v) -> str:
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**MAX_SHOWN_CHARS:
        return f"an integer of {len(str(abs(v)))} digits"
    text = repr(v) if isinstance(v, str) else str(v)
    return text if len(text) <= MAX_SHOWN_CHARS else f"{text[:MAX_SHOWN_CHARS]}..."


def _number(path: str, v, integer: bool, meta=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SpecError(f"{path}: {_fmt(v)} is not a number" + (" (an integer is required)" if integer else ""))
    allowed = _allowed(meta or {}) or "a finite number"
    if integer:
        if isinstance(v, float) and not v.is_integer():
            raise SpecError(f"{path}: {_fmt(v)} is not an integer")
        return int(v)
    try:
        v = float(v)
    except OverflowError:
        raise SpecError(f"{path}: {_fmt(v)} is too large for a number; allowed: {allowed}") from None
    if not math.isfinite(v):
        raise SpecError(f"{path}: {_fmt(v)} is not a finite number; allowed: {allowed}")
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
        return _freeze(path, v)
    if v is None:
        raise SpecError(f"{path}: a value is required (got nothing)")
    if tp is float or tp is int:
        v = _number(path, v, integer=tp is int, meta=meta)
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
    if tp is tuple and meta.get("mapping"):
        if not isinstance(v, dict):
            raise SpecError(f"{path}: {_fmt(v)} is not a mapping of keys to values")
        return tuple((str(k), _freeze(f"{path}.{k}", x)) for k, x in v.items())
    if tp is tuple:
        if not isinstance(v, (list, tuple)):
            raise SpecError(f"{path}: {_fmt(v)} is not a list")
        return _freeze(path, v)
    raise TypeError(f"unsupported spec field type {tp!r} at {path}")


def _freeze(path: str, v):
    """Lists -> tuples (frozen), recursively; a mapping inside a value list is an error."""
    if isinstance(v, list):
        return tuple(_freeze(f"{path}[{i}]", x) for i, x in enumerate(v))
    if isinstance(v, dict):
        raise SpecError(f"{path}: a mapping is not allowed here; allowed: numbers, text or lists of them")
    return v


def _parse_section(path: str, cls, data):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{path or '<top>'}: expected a mapping of keys, got {_fmt(data)}")
    hints = typing.get_type_hints(cls)
    fields = {YAML_KEY.get(f.name, f.name): f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields
               and not (not path and isinstance(k, str) and k.startswith(EXTENSION_PREFIX))]
    if unknown:
        key = str(unknown[0]) if len(str(unknown[0])) <= MAX_SHOWN_CHARS else str(unknown[0])[:MAX_SHOWN_CHARS] + "..."
        where = f"{path}.{key}" if path else key
        extra = f" (or, at the top level, {EXTENSION_PREFIX}<anything> for anchors)" if not path else ""
        raise SpecError(f"{where}: unknown key; allowed keys: {', '.join(fields)}{extra}")
    kwargs = {}
    for key, f in fields.items():
        sub = f"{path}.{key}" if path else key
        if key in data:
            kwargs[f.name] = _parse_value(sub, hints[f.name], data[key], f.metadata)
        elif dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = _parse_section(sub, hints[f.name], {})
    return cls(**kwargs)


MAX_POLY_COEFFICIENTS = 16
"""Most coefficients of an identified polynomial (degree 15): fits of Fig. 7 use 2-6."""

COEF_RULE = dict(lo=-1e12, hi=1e12)
"""Range of an identified polynomial coefficient: the fitted ones (y in mm) stay below 1e7;
beyond 1e12 the polynomial overflows or cancels catastrophically on the design domain."""

FORCE_RULE = dict(lo=-FORCE_LIMIT_N, hi=FORCE_LIMIT_N)

W_RULE = dict(lo=-1e6, hi=1e6)
"""Range of a W entry, in the normalised units of docs/design.md where 1 is the natural scale."""

W_CONDITION_LIMIT = 1e12
"""Largest eigenvalue ratio of W: (27) then still leaves the solver a few significant digits."""


def weight_array(W, n_m: int) -> np.ndarray:
    """W of (27) from ``design.W`` for a profile with ``n_m`` measurable states.

    ``'identity'``, a list (the diagonal) or a list of ``n_m`` lists of ``n_m`` numbers;
    symmetric positive definite (W > 0 in Proposition 1), with an eigenvalue ratio at most
    ``W_CONDITION_LIMIT``.  Raises SpecError naming the offending entry.
    """
    if isinstance(W, str):
        if W != "identity":
            raise SpecError(f"design.W: {_fmt(W)} is not 'identity', a list or a list of lists")
        return np.eye(n_m)
    if not isinstance(W, tuple):
        raise SpecError(f"design.W: {_fmt(W)} is not 'identity', a list or a list of lists")
    full = any(isinstance(row, tuple) for row in W)
    for i, row in enumerate(W):
        if full and not (isinstance(row, tuple) and len(row) == n_m):
            given = f"a list of {len(row)}" if isinstance(row, tuple) else _fmt(row)
            raise SpecError(f"design.W[{i}]: {given} given; allowed: a row of {n_m} numbers (this profile has "
                            f"n_m = {n_m} measurable states)")
        for j, c in enumerate(row if full else (row,)):
            where = f"design.W[{i}]" + (f"[{j}]" if full else "")
            _check_range(where, _number(where, c, False, W_RULE), W_RULE)
    if len(W) != n_m:
        raise SpecError(f"design.W: {'a matrix of' if full else 'a diagonal of'} {len(W)} "
                        f"{'rows' if full else 'entries'} given; this profile has n_m = {n_m} measurable states")
    arr = np.array(W, dtype=float) if full else np.diag(np.array(W, dtype=float))
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=0.0):
        i, j = np.unravel_index(int(np.argmax(np.abs(arr - arr.T))), arr.shape)
        raise SpecError(f"design.W[{i}][{j}]: {arr[i, j]:g} differs from W[{j}][{i}] = {arr[j, i]:g}; allowed: a "
                        f"symmetric positive definite matrix (W > 0 in Proposition 1)")
    eig = np.linalg.eigvalsh(arr)
    if eig.min() <= eig.max() / W_CONDITION_LIMIT:
        raise SpecError(f"design.W: eigenvalues {eig.min():.3g} .. {eig.max():.3g}; allowed: symmetric positive "
                        f"definite (W > 0 in Proposition 1) with an eigenvalue ratio up to {W_CONDITION_LIMIT:g}")
    return arr


def _check_domain(spec: Spec) -> Spec:
    """Resolve ``design.domain`` (auto without y_min_mm / y_max_mm, explicit with both) and check it."""
    d, p = spec.design, spec.profile
    given = [k for k in ("y_min_mm", "y_max_mm") if getattr(d, k) is not None]
    domain = d.domain or ("explicit" if given else "auto")
    if domain == "auto" and given:
        raise SpecError(f"design.{given[0]}: {getattr(d, given[0])} given with design.domain: auto; allowed: "
                        f"either domain: auto (chosen by the design) or both y_min_mm and y_max_mm")
    if domain == "explicit":
        if len(given) < 2:
            missing = "y_max_mm" if given == ["y_min_mm"] else "y_min_mm"
            raise SpecError(f"design.{missing}: missing; an explicit design domain needs both y_min_mm and y_max_mm "
                            f"(or neither, for domain: auto)")
        if d.y_max_mm <= d.y_min_mm:
            raise SpecError(f"design.y_max_mm: {d.y_max_mm} must be greater than design.y_min_mm ({d.y_min_mm})")
        if not d.y_min_mm <= p.y0_star_mm <= d.y_max_mm:
            raise SpecError(f"profile.y0_star_mm: {p.y0_star_mm} lies outside the design domain "
                            f"[{d.y_min_mm}, {d.y_max_mm}] mm")
    return dataclasses.replace(spec, design=dataclasses.replace(d, domain=domain))


def _cross_checks(spec: Spec) -> Spec:
    """Rules that involve more than one field."""
    spec = _check_domain(spec)
    d, p, s = spec.design, spec.profile, spec.simulation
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
            if len(coef) > MAX_POLY_COEFFICIENTS:
                raise SpecError(f"plant.identified.{k}: {len(coef)} coefficients; allowed: at most "
                                f"{MAX_POLY_COEFFICIENTS}")
            for i, c in enumerate(coef):
                _check_range(f"plant.identified.{k}[{i}]", _number(f"plant.identified.{k}[{i}]", c, False, COEF_RULE),
                             COEF_RULE)
        fr = ident.fit_range_mm
        if fr:
            rule = dict(lo=0.01, hi=Y_LIMIT_MM)
            lo_hi = [_number(f"plant.identified.fit_range_mm[{i}]", v, False, rule) for i, v in enumerate(fr)]
            if len(lo_hi) != 2 or not lo_hi[0] < lo_hi[1]:
                raise SpecError(f"plant.identified.fit_range_mm: {list(fr)} is not a range; allowed: [lo, hi] with "
                                f"0.01 <= lo < hi <= {Y_LIMIT_MM:g} mm")
            for i, v in enumerate(lo_hi):
                _check_range(f"plant.identified.fit_range_mm[{i}]", v, rule)
    elif spec.plant.reference.r_out_mm <= spec.plant.reference.r_in_mm:
        raise SpecError(f"plant.reference.r_out_mm: {spec.plant.reference.r_out_mm} must exceed r_in_mm "
                        f"({spec.plant.reference.r_in_mm})")
    weight_array(d.W, 5 if p.kind == "msd" else 3)
    if (d.f_min_N is None) != (d.f_max_N is None):
        given, missing = ("f_min_N", "f_max_N") if d.f_max_N is None else ("f_max_N", "f_min_N")
        raise SpecError(f"design.{missing}: missing while design.{given} is given; allowed: both (the force range "
                        f"of the achievable-region check) or neither (the range of the force input)")
    if d.f_min_N is not None and d.f_max_N < d.f_min_N:
        raise SpecError(f"design.f_max_N: {d.f_max_N} is below design.f_min_N ({d.f_min_N}); "
                        f"allowed: f_max_N >= f_min_N")
    bad = [m for m in s.modes if m not in ("ideal", "rig")]
    if bad or len(s.modes) == 0:
        raise SpecError(f"simulation.modes: {list(s.modes)} must be a non-empty list of ideal, rig")
    for key in ("control_rate_hz", "force_loop_rate_hz"):
        if getattr(s, key) > s.acquisition_rate_hz:
            raise SpecError(f"simulation.{key}: {getattr(s, key)} exceeds acquisition_rate_hz "
                            f"({s.acquisition_rate_hz}); allowed: at most acquisition_rate_hz")
    if s.warmup_s >= s.duration_s:
        raise SpecError(f"simulation.warmup_s: {s.warmup_s} leaves no samples for the metrics of a {s.duration_s} s "
                        f"run; allowed: less than simulation.duration_s")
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
    for key in ("observer_hz", "y_filter_hz", "velocity_filter_hz"):
        if getattr(sn, key) >= s.acquisition_rate_hz / 2:
            raise SpecError(f"sensing.{key}: {getattr(sn, key)} is not below the Nyquist rate "
                            f"{s.acquisition_rate_hz / 2} of simulation.acquisition_rate_hz; "
                            f"allowed: < {s.acquisition_rate_hz / 2}")
    if sn.probe_amplitude_V * 1e-3 > 0.5 * spec.v_max_kV:
        raise SpecError(f"sensing.probe_amplitude_V: {sn.probe_amplitude_V} V leaves the actuation less than half of "
                        f"v_max_kV ({spec.v_max_kV} kV); allowed: at most {500 * spec.v_max_kV:g} V")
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
            where = f"force.points[{i}][1]"
            _check_range(where, _number(where, pt[1], False, FORCE_RULE), FORCE_RULE)
            if t <= last:
                raise SpecError(f"force.points[{i}][0]: {t} must be later than the previous time {last}")
            last = t
    if f.kind == "csv" and not f.path:
        raise SpecError("force.path: missing; kind csv needs the path of a CSV file with columns time_s, force_N")
    if f.kind == "am_square" and f.high_N < f.low_N:
        raise SpecError(f"force.high_N: {f.high_N} must be at least force.low_N ({f.low_N})")
    return _check_uncertainty(spec)


def read_force_csv(path_text: str, base_dir: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """The (time_s, force_N) columns of a CSV force file, checked.

    The file has a header row naming the columns ``time_s`` and ``force_N`` (others are ignored)
    and one row per sample; times strictly increase, every value is finite and every force lies
    within +-``FORCE_LIMIT_N``.  A relative ``path_text`` is resolved against ``base_dir`` (the
    spec's folder).  Errors name ``force.path``, the line and what is allowed.
    """
    path = Path(path_text)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    where = f"force.path: {path_text!r}"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"{where}: no such file ({path})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{where}: cannot read the file ({exc})") from None
    lines = [(n, ln.strip()) for n, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    if not lines:
        raise SpecError(f"{where} is empty; allowed: a header 'time_s,force_N' and rows of numbers")
    header = [h.strip() for h in lines[0][1].split(",")]
    if "time_s" not in header or "force_N" not in header:
        raise SpecError(f"{where}: header {_fmt(lines[0][1])} does not name the columns; allowed: a header "
                        f"naming time_s and force_N")
    it, jf = header.index("time_s"), header.index("force_N")
    t = np.empty(len(lines) - 1)
    f = np.empty(len(lines) - 1)
    for k, (n, ln) in enumerate(lines[1:]):
        cells = [c.strip() for c in ln.split(",")]
        try:
            t[k], f[k] = float(cells[it]), float(cells[jf])
        except (ValueError, IndexError):
            raise SpecError(f"{where} line {n}: {_fmt(ln)} is not two numbers; allowed: time_s, force_N") from None
        if not (math.isfinite(t[k]) and math.isfinite(f[k])):
            raise SpecError(f"{where} line {n}: {_fmt(ln)} is not finite; allowed: finite numbers")
        if abs(f[k]) > FORCE_LIMIT_N:
            raise SpecError(f"{where} line {n}: force {f[k]:g} N; allowed: within +-{FORCE_LIMIT_N:g} N")
        if k and t[k] <= t[k - 1]:
            raise SpecError(f"{where} line {n}: time {t[k]:g} s is not later than the previous {t[k - 1]:g} s; "
                            f"allowed: strictly increasing times")
    if t.size == 0:
        raise SpecError(f"{where} has a header but no data rows; allowed: at least one row time_s, force_N")
    return t, f


MAX_NAME_CHARS = 100
"""Longest experiment name: it names the results folder (file systems allow 255 bytes, and the
files inside add their own names) and appears in tables and figure titles."""

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")

MAX_SPEC_BYTES = 16 * 2**20
"""Largest spec file read (16 MiB): a hand-written spec is a few kB; recordings belong in a CSV force."""


def _check_name(name: str, from_file: bool) -> None:
    """The name becomes the results folder ``<out>/<name>/``: it must stay a plain child of it."""
    origin = " (from the file name)" if from_file else ""
    if len(name) > MAX_NAME_CHARS:
        raise SpecError(f"name: {_fmt(name)}{origin} is {len(name)} characters long; allowed: at most {MAX_NAME_CHARS}")
    if not _NAME.fullmatch(name):
        raise SpecError(f"name: {name!r}{origin} is not a usable results folder name; allowed: ASCII letters, digits, "
                        f"'-', '_' and '.', starting with a letter or digit")


def parse_spec(text: str, path: Path | None = None) -> LoadedSpec:
    """Parse and validate spec ``text``; ``path`` only names it and resolves relative files.

    An empty document (no keys: an empty file or only comments) is an error; ``{}`` is a spec of
    all defaults.
    """
    try:
        data = _load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        what = " ".join(str(x) for x in (getattr(exc, "context", None), getattr(exc, "problem", None)) if x) or str(exc)
        raise SpecError(f"<yaml>: not valid YAML{where}: {' '.join(what.split())}") from None
    if data is None:
        raise SpecError("<top>: empty spec (no keys, only blank lines or comments); allowed: a mapping of keys, "
                        "or {} for a spec of all defaults")
    spec = _parse_section("", Spec, data)
    from_file = not spec.name
    if from_file:
        spec = dataclasses.replace(spec, name=path.stem if path is not None else "spec")
    _check_name(spec.name, from_file)
    spec = _cross_checks(spec)
    return LoadedSpec(spec=spec, path=path, text=text, sha256=hashlib.sha256(text.encode()).hexdigest())


def override_text(text: str, overrides: dict[str, typing.Any]) -> str:
    """Spec YAML ``text`` with the values at dotted YAML paths set (one study sample or grid point).

    ``overrides`` maps a YAML path (``plant.reference.C10_MPa``) to a plain value (number, string,
    list); missing mappings on the way are created.  The result is YAML text to parse with
    :func:`parse_spec`, which validates it like any spec.  Comments are not kept; anchors and merge
    keys are expanded.
    """
    data = _load_yaml(text)
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise SpecError("<top>: the spec is not a mapping; allowed: a mapping of keys")
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise SpecError(f"{'.'.join(parts[:i + 1])}: is {_fmt(child)}, not a mapping; cannot set {key}")
            node = child
        node[parts[-1]] = value
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True)


def load_spec(path: str | Path) -> LoadedSpec:
    """Read, parse and validate a spec file, including the files it refers to (a CSV force)."""
    path = Path(path)
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):  # a directory, a device (/dev/zero), a pipe: never read
            raise SpecError(f"{path}: cannot read the spec file (not a regular file); allowed: a YAML file")
        with path.open("rb") as fh:  # bounded read: a file that grows while it is read stops at the limit
            data = fh.read(MAX_SPEC_BYTES + 1)
        if len(data) > MAX_SPEC_BYTES:
            raise SpecError(f"{path}: the spec file has more than {MAX_SPEC_BYTES} bytes; allowed: at most "
                            f"{MAX_SPEC_BYTES} (use a CSV force for long recordings)")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read the spec file ({exc})") from None
    try:
        loaded = parse_spec(text, path)
        if loaded.spec.force.kind == "csv":
            read_force_csv(loaded.spec.force.path, path.parent)
        return loaded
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
        if m.get("mapping"):
            default, rule = {}, "a mapping"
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
