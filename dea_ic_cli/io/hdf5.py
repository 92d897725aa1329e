"""Results on disk: design.h5, simulation.h5 and the self-contained traces.h5.  The only module
that imports h5py.

The files mirror the pipeline (``/spec``, ``/plant``, ``/profile``, ``/design``,
``/design/verification``, ``/simulation/<mode>``).  Every dataset carries a ``units`` attribute
(and ``description`` / ``equation`` where they help); provenance (format, versions, spec hash,
code version, creation time) sits in root attributes.  The layout is documented in
``docs/hdf5.md``.

Every write is atomic: the file is built under a temporary name in the target directory
(``.<name>.tmp-<pid>``) and moved into place with :func:`os.replace` only after it was closed,
so an interrupted or failing write never leaves a half-written result, and the previous file
stays untouched.  Reading a missing, corrupt or foreign file raises
:class:`~dea_ic_cli.errors.ResultFileError` with a one-line message naming the file.

Reports read the stored objects (:class:`StoredDesign`, :class:`StoredSimulation`) and never
recompute a design or a simulation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import logging
import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

import h5py
import numpy as np

from ..design.conditions import Normalisation  # pure NumPy (no solver)
from ..design.verify import Check
from ..errors import ResultFileError, StaleResultError
from ..model.build import profile_from_spec
from ..model.plant import Plant
from ..model.statics import equilibria
from ..sim.trace import SIGNALS

if TYPE_CHECKING:  # type hints only: reading and writing never import the solver
    from ..design.synthesis import Design
    from ..sim.trace import Metrics, Trace
    from ..spec import LoadedSpec

log = logging.getLogger(__name__)

FORMAT_DESIGN = "dea-ic/design"
FORMAT_SIMULATION = "dea-ic/simulation"
FORMAT_TRACES = "dea-ic/traces"
FORMAT_VERSION = 1
"""Layout version written into every file; a reader refuses files with a larger number."""

STATICS_VOLTAGES_KV = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
"""Voltages of the static curves stored for the Fig. 2(d) style plot (those above v_max are
dropped, v_max is added)."""

PLANT_SCAN_POINTS = 601
"""Samples of the plant functions on the figure scan (~10 um steps over 6 mm)."""

SCAN_MIN_MM, SCAN_MAX_MM = 0.05, 6.0
"""The y scan of the static analysis (the same range the synthesis uses for its bands)."""

VERSIONED_PACKAGES = ("numpy", "scipy", "cvxpy", "clarabel", "h5py")

COMPRESSION = dict(compression="gzip", compression_opts=4, shuffle=True)
"""Trace datasets: chunked, byte-shuffled gzip (lossless)."""

# Plant functions stored on the scan: name -> (unit, description, equation).
PLANT_FUNCTIONS: dict[str, tuple[str, str, str]] = {
    "a21": ("1/s^2", "a21(y), stiffness term of A(y)", "(4)"),
    "a22": ("1/s", "a22(y), damping term of A(y)", "(4)"),
    "a23": ("mm/s^2", "a23(y), viscoelastic coupling of A(y)", "(4)"),
    "a31": ("1/(mm s)", "a31(y), viscoelastic strain rate per displacement", "(4)"),
    "a33": ("1/s", "a33(y), viscoelastic relaxation rate", "(4)"),
    "b21": ("mm/(s^2 kV^2)", "b21(y), acceleration per unit u = v^2", "(6)"),
    "Ce_nF": ("nF", "equivalent capacitance Ce(y) of the RC model", "(33)"),
    "Re_kohm": ("kOhm", "equivalent series resistance Re(y) of the RC model", "(33)"),
}

CHECK_DTYPE = np.dtype([("name", h5py.string_dtype()), ("value", "f8"), ("relation", h5py.string_dtype()),
                        ("limit", "f8"), ("passed", "?"), ("where_y_mm", "f8")])
ATTEMPT_DTYPE = np.dtype([("solver", h5py.string_dtype()), ("settings", h5py.string_dtype()),
                          ("status", h5py.string_dtype()), ("seconds", "f8")])


# ---------------------------------------------------------------------------------------------
# Stored objects
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Provenance:
    """Where a stored result comes from (the fields every dea-ic results file carries).

    Attributes
    ----------
    path : Path
        File read.
    file_sha256 : str
        SHA-256 of the file bytes.
    format_version : int
    code_version, dea_ic_version, created_utc : str
    versions : dict package -> version
    spec_text, spec_sha256, spec_name : str
    """

    path: Path
    file_sha256: str
    format_version: int
    code_version: str
    dea_ic_version: str
    created_utc: str
    versions: dict[str, str]
    spec_text: str
    spec_sha256: str
    spec_name: str


@dataclass(frozen=True, eq=False)
class StoredAttempt:
    """One solver call of the synthesis: solver, settings, cvxpy status, seconds."""

    solver: str
    settings: str
    status: str
    solve_s: float


@dataclass(frozen=True, eq=False)
class StoredDesign(Provenance):
    """Everything ``design.h5`` holds, as plain NumPy arrays and strings.

    Enough to re-run the verification without a solver (the plant is rebuilt from
    ``spec_text``; P1, P2, Y, K, gamma, lambda, W and the normalisation are here) and to draw
    every design figure.  Optional entries are None when the design did not produce them
    (an infeasible design has no K, P1, P2, Y, gamma and no verification).

    Attributes
    ----------
    path : Path
        File read.
    file_sha256 : str
        SHA-256 of the file bytes (what a simulation records as ``design_sha256``).
    format_version : int
    code_version, dea_ic_version, created_utc : str
    versions : dict package -> version
    spec_text, spec_sha256, spec_name, spec_source_path : str
    plant_kind : {'reference', 'identified'}
    v_max_kV : float
    y_plant_mm : (n_y,)
        Fine y scan of the plant functions and static curves.
    plant_functions : dict name -> (n_y,)
        a21, a22, a23, a31, a33 (4), b21 (6), Ce_nF, Re_kohm (33) on ``y_plant_mm``.
    f_eq_0V_N, f_eq_vmax_N : (n_y,)
        Static blocking force at 0 V and at v_max (N).
    statics_v_kV : (n_v,)
    statics_f_eq_N : (n_v, n_y)
        Static curves f_eq(y, v) for each voltage (axis 0 = voltage).
    equilibria_f0_v_kV, equilibria_f0_y_mm : (n_e,)
    equilibria_f0_stable : (n_e,) bool
        Zero-force equilibria of each static curve and their open-loop stability.
    unstable_band_0V_mm, unstable_band_vmax_mm : (n_b, 2)
        Intervals (y_start, y_end) where the static curve rises with y.
    reachable_mm : (y_lo, y_hi) or None
    profile_kind : str
    k_star_N_per_mm, y0_star_mm : float
    profile_f_N : (n_y,)
        Desired static force k*(y) (y0* - y) on ``y_plant_mm``, Eqs. (2), (9).
    region_f_N, region_y_star_mm, region_inside, region_v_needed_kV : (n_f,) or None
        Achievable-region check of the profile (Fig. 3).
    status, advice : str
    warnings : tuple of str
    K : (n_m,) or None
        Physical gain of u = -K x_m (18), (32), kV^2 per unit of each x_m entry.
    K_element_units : tuple of str
        Unit of each entry of K ('kV^2/(mm s)', 'kV^2/mm', ...); () without K.
    K_tilde : (n_m,) or None
    gamma, norm_KW : float or None
    lam : float
        lambda of (24).
    W : (n_m, n_m)
    P1 : (n_m, n_m) or None;  P2 : (1, 1) or None;  Y : (n_m,) or None
    norm_t : (n_a,)
    f_ref_N, u_ref_kV2, omega_ref_rad_per_s, time_scale_rad_per_s : float
    norm_d : (n_a,) or None
        Normalisation (design.conditions.Normalisation); see :meth:`normalisation`.
    y_grid_mm : (N,)
    state_names, state_units : tuple of str (x_m)
    aug_state_names, aug_state_units : tuple of str (x_a)
    n_s, n_i : int
    A_a : (N, n_a, n_a);  B_fa, B_y0a, B_ua, C_za : (N, n_a);  D_fa, D_y0a : (N,);  C_ma : (n_m, n_a)
        Augmented plant (13)-(17) on the design grid.
    min_lambda : float or None
    infeasible_points_mm : (k,)
    attempts : tuple of StoredAttempt
    timings_s : dict
    verification_passed : bool or None
    checks : tuple of Check (dea_ic_cli.design.verify)
    y_dense_mm, lmi24_max_eig_dense, spectral_abscissa_dense, hinf_dense : (M,) or None
    lmi24_max_eig_grid : (N,) or None
    poles_dense : (M, n_a) complex or None
        Frozen closed-loop poles; units['poles_dense'] (real parts) and
        units['poles_dense_imag'] (imaginary parts).
    units : dict field name -> unit
        The ``units`` attribute of the dataset behind each array field.
    """

    spec_source_path: str
    plant_kind: str
    v_max_kV: float
    y_plant_mm: np.ndarray
    plant_functions: dict[str, np.ndarray]
    f_eq_0V_N: np.ndarray
    f_eq_vmax_N: np.ndarray
    statics_v_kV: np.ndarray
    statics_f_eq_N: np.ndarray
    equilibria_f0_v_kV: np.ndarray
    equilibria_f0_y_mm: np.ndarray
    equilibria_f0_stable: np.ndarray
    unstable_band_0V_mm: np.ndarray
    unstable_band_vmax_mm: np.ndarray
    reachable_mm: tuple[float, float] | None
    profile_kind: str
    k_star_N_per_mm: float
    y0_star_mm: float
    profile_f_N: np.ndarray
    region_f_N: np.ndarray | None
    region_y_star_mm: np.ndarray | None
    region_inside: np.ndarray | None
    region_v_needed_kV: np.ndarray | None
    status: str
    advice: str
    warnings: tuple[str, ...]
    K: np.ndarray | None
    K_element_units: tuple[str, ...]
    K_tilde: np.ndarray | None
    gamma: float | None
    norm_KW: float | None
    lam: float
    W: np.ndarray
    P1: np.ndarray | None
    P2: np.ndarray | None
    Y: np.ndarray | None
    norm_t: np.ndarray
    f_ref_N: float
    u_ref_kV2: float
    omega_ref_rad_per_s: float
    time_scale_rad_per_s: float
    norm_d: np.ndarray | None
    y_grid_mm: np.ndarray
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    aug_state_names: tuple[str, ...]
    aug_state_units: tuple[str, ...]
    n_s: int
    n_i: int
    A_a: np.ndarray
    B_fa: np.ndarray
    B_y0a: np.ndarray
    B_ua: np.ndarray
    C_za: np.ndarray
    D_fa: np.ndarray
    D_y0a: np.ndarray
    C_ma: np.ndarray
    min_lambda: float | None
    infeasible_points_mm: np.ndarray
    attempts: tuple[StoredAttempt, ...]
    timings_s: dict[str, float]
    verification_passed: bool | None
    checks: tuple[Check, ...]
    y_dense_mm: np.ndarray | None
    lmi24_max_eig_dense: np.ndarray | None
    lmi24_max_eig_grid: np.ndarray | None
    spectral_abscissa_dense: np.ndarray | None
    hinf_dense: np.ndarray | None
    poles_dense: np.ndarray | None
    units: dict[str, str] = field(default_factory=dict)

    @property
    def designed(self) -> bool:
        return self.status == "designed"

    @property
    def y_domain_mm(self) -> tuple[float, float]:
        """Design domain [y_min, y_max] (mm): the ends of the design grid."""
        return float(self.y_grid_mm[0]), float(self.y_grid_mm[-1])

    def normalisation(self) -> Normalisation:
        """The stored normalised coordinates as a :class:`~dea_ic_cli.design.conditions.Normalisation`."""
        return Normalisation(self.norm_t, self.f_ref_N, self.u_ref_kV2, self.omega_ref_rad_per_s,
                             self.time_scale_rad_per_s, self.norm_d)


@dataclass(frozen=True, eq=False)
class StoredRun:
    """One stored run (mode 'ideal' or 'rig'), axis 0 of every signal = sample.

    Attributes
    ----------
    mode : str
    time_s : (n,)
    signals : dict name -> (n,)
    units, descriptions : dict name -> str
        From the datasets' ``units`` / ``description`` attributes (``units`` also has 'time_s').
    status, message : str
    rates_hz : dict
    decimate : int
    scheme : str
    wall_s : float
    metrics : dict name -> float or bool
        Scalar fields of :class:`~dea_ic_cli.sim.trace.Metrics` (empty if none were stored).
    settling_times_s : (k,)
    """

    mode: str
    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    descriptions: dict[str, str]
    status: str
    message: str
    rates_hz: dict[str, float]
    decimate: int
    scheme: str
    wall_s: float
    metrics: dict[str, Any]
    settling_times_s: np.ndarray


@dataclass(frozen=True, eq=False)
class StoredSimulation(Provenance):
    """Everything ``simulation.h5`` holds.

    Attributes
    ----------
    path : Path
    file_sha256 : str
    format_version : int
    code_version, dea_ic_version, created_utc : str
    versions : dict
    spec_text, spec_sha256, spec_name : str
    design_sha256 : str
        SHA-256 of the design.h5 bytes the runs used.
    runs : dict mode -> StoredRun
    """

    design_sha256: str
    runs: dict[str, StoredRun]


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------
def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of the bytes of ``path``; ResultFileError if it cannot be read."""
    path = Path(path)
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except FileNotFoundError:
        raise ResultFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise ResultFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return h.hexdigest()


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` when the block succeeds.

    The parent directory is created.  On any exception the temporary file is removed and the
    previous ``path`` (if any) is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        with open(tmp, "rb+") as fh:  # the data is on disk before the rename makes it visible
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _package_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def dea_ic_version() -> str:
    """Installed version of dea-ic, '0+unknown' when run from a source tree without metadata."""
    return _package_version("dea-ic") or "0+unknown"


def _provenance(h5: h5py.File, fmt: str, loaded_spec_sha256: str, spec_name: str, code_version: str) -> None:
    a = h5.attrs
    a["format"] = fmt
    a["format_version"] = FORMAT_VERSION
    a["dea_ic_version"] = dea_ic_version()
    for pkg in VERSIONED_PACKAGES:
        v = _package_version(pkg)
        if v is not None:
            a[f"{pkg}_version"] = v
    a["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    a["spec_sha256"] = loaded_spec_sha256
    a["spec_name"] = spec_name
    a["code_version"] = code_version


def _strings(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype())


def _write(group: h5py.Group, name: str, data, units: str, description: str = "", equation: str = "",
           compress: bool = False, **attrs) -> h5py.Dataset:
    """Create dataset ``name`` with its ``units`` (and optional description / equation) attributes."""
    arr = np.asarray(data)
    kw = COMPRESSION if compress and arr.size > 0 and arr.ndim > 0 else {}
    ds = group.create_dataset(name, data=arr, **kw)
    ds.attrs["units"] = units
    if description:
        ds.attrs["description"] = description
    if equation:
        ds.attrs["equation"] = equation
    for k, v in attrs.items():
        ds.attrs[k] = _strings(v) if isinstance(v, (tuple, list)) else v
    return ds


def _write_spec(h5: h5py.File, text: str, sha256: str, name: str, source_path: str) -> None:
    g = h5.create_group("spec")
    g.attrs["text"] = text
    g.attrs["sha256"] = sha256
    g.attrs["name"] = name
    g.attrs["source_path"] = source_path


def _bands(bands) -> np.ndarray:
    return np.asarray(list(bands), dtype=float).reshape(-1, 2)


def _check_rows(checks) -> np.ndarray:
    return np.array([(c.name, float(c.value), c.relation, float(c.limit), bool(c.passed),
                      np.nan if c.where_y_mm is None else float(c.where_y_mm)) for c in checks], dtype=CHECK_DTYPE)


def _write_checks(group: h5py.Group, checks) -> None:
    _write(group, "checks", _check_rows(checks), units="value and limit in the unit named in each check",
           description="one row per verification check: value relation limit, passed, where_y_mm "
                       "(nan when the check is not per grid point)", equation="(22), (24), (27), (28)")


def _k_units(state_units) -> tuple[str, ...]:
    return tuple(f"kV^2/({u})" if " " in u or "/" in u else f"kV^2/{u}" for u in state_units)


# ---------------------------------------------------------------------------------------------
# design.h5
# ---------------------------------------------------------------------------------------------
def write_design(path: str | Path, loaded_spec: LoadedSpec, design: Design, plant: Plant, code_version: str) -> Path:
    """Write the synthesis result ``design`` (designed or not) to ``path`` atomically.

    Parameters
    ----------
    path : path of design.h5 (parent directories are created)
    loaded_spec : LoadedSpec
        Its text and SHA-256 go to ``/spec`` and the root attributes.
    design : Design
        Result of :func:`~dea_ic_cli.design.synthesis.design_from_spec`; entries it lacks
        (K, P1, ... of an infeasible design) are simply not written and ``status`` says why.
    plant : Plant
        The plant the design used; sampled on a fine y scan for the figures (Fig. 2(d), 3, 5).
    code_version : str
        Root attribute ``code_version`` (what batch reruns compare to decide staleness).

    Returns
    -------
    Path written.

    Notes
    -----
    Static curves are f_eq(y, v) of ``Plant.f_eq`` (the paper's (1) at steady state, from
    (3)-(4)); the desired profile is k*(y)(y0* - y), Eqs. (2), (9).
    """
    path = Path(path)
    spec = loaded_spec.spec
    v_max = float(spec.v_max_kV)
    y_lo, y_hi = float(design.y_grid_mm[0]), float(design.y_grid_mm[-1])
    scan = (min(SCAN_MIN_MM, y_lo), max(SCAN_MAX_MM, y_hi))
    y = np.linspace(*scan, PLANT_SCAN_POINTS)
    volts = [v for v in STATICS_VOLTAGES_KV if v < v_max - 1e-9] + [v_max]
    eqs = [(v, e.y_mm, e.stable) for v in volts for e in equilibria(plant, 0.0, v, scan)]
    profile = profile_from_spec(spec.profile)

    with atomic_output(path) as tmp, h5py.File(tmp, "w") as h5:
        _provenance(h5, FORMAT_DESIGN, loaded_spec.sha256, spec.name, code_version)
        _write_spec(h5, loaded_spec.text, loaded_spec.sha256, spec.name,
                    "" if loaded_spec.path is None else str(loaded_spec.path))

        # /plant ----------------------------------------------------------------------------
        g = h5.create_group("plant")
        g.attrs["kind"] = plant.kind
        g.attrs["v_max_kV"] = v_max
        g.attrs["m_g"] = plant.m_kg * 1e3
        _write(g, "y_mm", y, "mm", "displacement scan of the plant functions and static curves")
        for name, (unit, desc, eq) in PLANT_FUNCTIONS.items():
            _write(g, name, getattr(plant, name)(y), unit, desc, eq)
        _write(g, "f_eq_0V_N", plant.f_eq(y, 0.0), "N", "static blocking force at 0 V", "(1), (3)-(4)")
        _write(g, "f_eq_vmax_N", plant.f_eq(y, v_max), "N", f"static blocking force at v_max = {v_max:g} kV",
               "(1), (3)-(4)")
        _write(g, "statics_v_kV", np.array(volts), "kV", "voltages of the rows of statics_f_eq_N")
        _write(g, "statics_f_eq_N", np.array([plant.f_eq(y, v) for v in volts]), "N",
               "static curves f_eq(y, v), axis 0 = voltage, axis 1 = y_mm (Fig. 2(d))", "(1), (3)-(4)")
        _write(g, "equilibria_f0_v_kV", np.array([e[0] for e in eqs], dtype=float), "kV",
               "voltage of each zero-force equilibrium")
        _write(g, "equilibria_f0_y_mm", np.array([e[1] for e in eqs], dtype=float), "mm",
               "zero-force equilibria f_eq(y, v) = 0")
        _write(g, "equilibria_f0_stable", np.array([e[2] for e in eqs], dtype=bool), "-",
               "open-loop stable (f_eq falls with y) under constant force")
        _write(g, "unstable_band_0V_mm", _bands(design.unstable_band_0V_mm), "mm",
               "intervals (y_start, y_end) where the 0 V static curve rises with y (open-loop unstable)")
        _write(g, "unstable_band_vmax_mm", _bands(design.unstable_band_vmax_mm), "mm",
               "intervals (y_start, y_end) where the v_max static curve rises with y")
        if design.reachable_mm is not None:
            _write(g, "reachable_mm", np.asarray(design.reachable_mm, dtype=float), "mm",
                   "interval of all static equilibria for the force range and u in [0, v_max^2]")

        # /profile --------------------------------------------------------------------------
        g = h5.create_group("profile")
        g.attrs["kind"] = profile.kind
        g.attrs["k_star_N_per_mm"] = profile.k_star_N_per_mm
        g.attrs["y0_star_mm"] = profile.y0_star_mm
        _write(g, "f_star_N", profile.static_force(y), "N",
               "desired static force k*(y) (y0* - y) on /plant/y_mm", "(2), (9)")
        if design.region is not None:
            r = h5.create_group("profile/region")
            r.attrs["ok"] = bool(design.region.ok)
            _write(r, "f_N", design.region.f_N, "N", "forces checked")
            _write(r, "y_star_mm", design.region.y_star_mm, "mm", "desired displacement at each force", "(2), (9)")
            _write(r, "inside", design.region.inside.astype(bool), "-",
                   "desired point lies between the 0 V and v_max static curves (Fig. 3)")
            _write(r, "v_needed_kV", design.region.v_needed_kV, "kV", "static voltage holding y* (nan outside)")

        # /design ---------------------------------------------------------------------------
        g = h5.create_group("design")
        g.attrs["status"] = design.status
        g.attrs["advice"] = design.advice
        g.attrs["warnings"] = _strings(design.warnings)
        aug = design.aug
        g.attrs["state_names"] = _strings(design.state_names)
        g.attrs["state_units"] = _strings(design.state_units)
        g.attrs["aug_state_names"] = _strings(aug.state_names)
        g.attrs["aug_state_units"] = _strings(aug.state_units)
        g.attrs["n_s"] = aug.n_s
        g.attrs["n_i"] = aug.n_i
        if design.K is not None:
            _write(g, "K", design.K, "kV^2 per unit of each x_m entry (element_units)",
                   "physical gain of u = -K x_m", "(18), (32)", element_units=_k_units(design.state_units))
        if design.K_tilde is not None:
            _write(g, "K_tilde", design.K_tilde, "-", "gain in normalised coordinates (the one W weighs)",
                   "(27), (28)")
        if design.gamma is not None:
            _write(g, "gamma", float(design.gamma), "-", "certified bound on ||K~ W||", "(27), (28)")
        if design.norm_KW is not None:
            _write(g, "norm_KW", float(design.norm_KW), "-", "actual ||K~ W||", "(28)")
        _write(g, "lambda", float(design.lam), "-", "L2-gain bound f -> z (N/N)", "(24)")
        _write(g, "W", design.W, "-", "weight of the gain in normalised coordinates", "(27)")
        for name, val, eq in (("P1", design.P1, "(22)"), ("P2", design.P2, "(22)"), ("Y", design.Y, "(23)")):
            if val is not None:
                _write(g, name, val, "- (solver coordinates)", f"decision variable {name}", eq)
        if design.min_lambda is not None:
            _write(g, "min_lambda", float(design.min_lambda), "-",
                   "smallest lambda achievable on the domain (infeasibility diagnosis)", "(24)")
        _write(g, "infeasible_points_mm", np.asarray(design.infeasible_points_mm, dtype=float), "mm",
               "grid points infeasible on their own (infeasibility diagnosis)")
        _write(g, "y_grid_mm", design.y_grid_mm, "mm", "design grid of the scheduling parameter p = y")
        mixed = "mixed (row/column units follow aug_state_units)"
        _write(g, "A_a", aug.A_a, mixed, "augmented state matrix, axis 0 = grid point", "(13), (15)")
        _write(g, "B_fa", aug.B_fa, mixed + " per N", "force input, axis 0 = grid point", "(13), (15)")
        _write(g, "B_y0a", aug.B_y0a, mixed + " per mm", "y0* input, axis 0 = grid point", "(13)")
        _write(g, "B_ua", aug.B_ua, mixed + " per kV^2", "control input u = v^2, axis 0 = grid point",
               "(13), (15)")
        _write(g, "C_za", aug.C_za, "N per unit of each x_a entry", "performance output z, axis 0 = grid point",
               "(13), (15)")
        _write(g, "D_fa", aug.D_fa, "N/N", "feedthrough f -> z, axis 0 = grid point", "(13), (15)")
        _write(g, "D_y0a", aug.D_y0a, "N/mm", "feedthrough y0* -> z, axis 0 = grid point", "(13)")
        _write(g, "C_ma", aug.C_ma, "-", "selects x_m from x_a", "(14)")

        n = h5.create_group("design/normalisation")
        norm = design.normalisation
        _write(n, "t", norm.t, "units of x_a (element_units)", "unit of each augmented state",
               element_units=tuple(aug.state_units))
        _write(n, "f_ref_N", float(norm.f_ref_N), "N", "force scale of f and z")
        _write(n, "u_ref_kV2", float(norm.u_ref_kV2), "kV^2", "input scale v_max^2")
        _write(n, "omega_ref_rad_per_s", float(norm.omega_ref_rad_per_s), "rad/s", "plant frequency scale")
        _write(n, "time_scale_rad_per_s", float(norm.time_scale_rad_per_s), "rad/s", "solver time scale omega_t")
        if norm.d is not None:
            _write(n, "d", norm.d, "-", "diagonal balancing of the solver coordinates")

        _write(g, "attempts", np.array([(a.solver, a.settings, a.status, float(a.solve_s)) for a in design.attempts],
                                       dtype=ATTEMPT_DTYPE), "seconds: s", "solver calls in order")
        t = g.create_group("timings")
        t.attrs["units"] = "s"
        for k, v in design.timings_s.items():
            t.attrs[f"{k}_s"] = float(v)

        # /design/verification --------------------------------------------------------------
        ver = design.verification
        if ver is not None:
            vg = h5.create_group("design/verification")
            vg.attrs["passed"] = bool(ver.passed)
            _write_checks(vg, ver.checks)
            _write(vg, "y_dense_mm", ver.y_dense_mm, "mm", "dense verification grid")
            _write(vg, "lmi24_max_eig_dense", ver.lmi24_max_eig_dense, "- (solver units)",
                   "largest eigenvalue of (24) on the dense grid (< 0 required)", "(24)")
            _write(vg, "lmi24_max_eig_grid", ver.lmi24_max_eig_grid, "- (solver units)",
                   "largest eigenvalue of (24) on the design grid /design/y_grid_mm", "(24)")
            _write(vg, "spectral_abscissa_dense", ver.spectral_abscissa_dense, "1/s",
                   "max Re eig of the frozen closed loop (15), (18)", "(15), (18)")
            _write(vg, "hinf_dense", ver.hinf_dense, "N/N", "frozen-point H-infinity norm f -> z (<= lambda)",
                   "(24)")
            _write(vg, "poles_dense_real", ver.poles_dense.real, "1/s",
                   "real parts of the frozen closed-loop poles, axis 0 = dense grid point", "(15), (18)")
            _write(vg, "poles_dense_imag", ver.poles_dense.imag, "rad/s",
                   "imaginary parts of the frozen closed-loop poles", "(15), (18)")
    log.info("wrote %s (%s)", path, design.status)
    return path


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
class _Reader:
    """Typed access to an open file that turns a missing entry into a one-line ResultFileError."""

    def __init__(self, h5: h5py.File, path: Path):
        self.h5, self.path = h5, path
        self.units: dict[str, str] = {}

    def fail(self, what: str) -> ResultFileError:
        return ResultFileError(f"{self.path}: {what}")

    def has(self, name: str) -> bool:
        return name in self.h5

    def array(self, name: str, key: str | None = None) -> np.ndarray:
        if name not in self.h5 or not isinstance(self.h5[name], h5py.Dataset):
            raise self.fail(f"missing dataset /{name}")
        ds = self.h5[name]
        if key is not None:
            self.units[key] = _text(ds.attrs.get("units", ""))
        return np.asarray(ds[()])

    def opt(self, name: str, key: str | None = None) -> np.ndarray | None:
        return self.array(name, key) if name in self.h5 else None

    def scalar(self, name: str, key: str | None = None) -> float:
        return float(self.array(name, key))

    def opt_scalar(self, name: str, key: str | None = None) -> float | None:
        return self.scalar(name, key) if name in self.h5 else None

    def attr(self, obj: str, name: str, default=None, required: bool = True):
        if obj not in self.h5 and obj != "/":
            raise self.fail(f"missing group /{obj.lstrip('/')}")
        attrs = self.h5[obj].attrs
        if name not in attrs:
            if required:
                raise self.fail(f"missing attribute {name!r} of /{obj.lstrip('/')}")
            return default
        return attrs[name]


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _texts(v) -> tuple[str, ...]:
    return tuple(_text(x) for x in np.atleast_1d(v)) if v is not None and np.size(v) else ()


@contextmanager
def _open(path: str | Path, fmt: str) -> Iterator[_Reader]:
    path = Path(path)
    if not path.exists():
        raise ResultFileError(f"{path}: no such file")
    try:
        h5 = h5py.File(path, "r")
    except OSError:
        raise ResultFileError(f"{path}: not an HDF5 file (or corrupt)") from None
    with h5:
        got = _text(h5.attrs.get("format", ""))
        if got != fmt:
            raise ResultFileError(f"{path}: format is {got or 'missing'!r}, expected {fmt!r}")
        version = int(h5.attrs.get("format_version", 0))
        if not 1 <= version <= FORMAT_VERSION:
            raise ResultFileError(f"{path}: format_version {version} is not supported (this dea-ic reads "
                                  f"1..{FORMAT_VERSION}; update dea-ic)")
        try:
            yield _Reader(h5, path)
        except ResultFileError:
            raise
        except (KeyError, ValueError, TypeError, OSError) as exc:
            raise ResultFileError(f"{path}: unreadable entry ({exc})") from None


def _root(r: _Reader) -> dict[str, Any]:
    a = r.h5.attrs
    return dict(format_version=int(a["format_version"]), code_version=_text(r.attr("/", "code_version")),
                dea_ic_version=_text(a.get("dea_ic_version", "")), created_utc=_text(a.get("created_utc", "")),
                versions={pkg: _text(a[f"{pkg}_version"]) for pkg in VERSIONED_PACKAGES if f"{pkg}_version" in a})


def _checks(r: _Reader, name: str) -> tuple[Check, ...]:
    rows = r.array(name)
    return tuple(Check(_text(c["name"]), float(c["value"]), _text(c["relation"]), float(c["limit"]),
                             bool(c["passed"]), None if np.isnan(c["where_y_mm"]) else float(c["where_y_mm"]))
                 for c in rows)


def read_design(path: str | Path) -> StoredDesign:
    """Read a design.h5 written by :func:`write_design`.

    Raises
    ------
    ResultFileError
        Missing file, not HDF5, another format, or a required entry absent.
    """
    path = Path(path)
    with _open(path, FORMAT_DESIGN) as r:
        root = _root(r)
        a = r.array
        pf = {name: a(f"plant/{name}", name) for name in PLANT_FUNCTIONS}
        reach = r.opt("plant/reachable_mm", "reachable_mm")
        status = _text(r.attr("design", "status"))
        has_ver = r.has("design/verification")
        poles = None
        if has_ver:
            poles = a("design/verification/poles_dense_real", "poles_dense") \
                + 1j * a("design/verification/poles_dense_imag", "poles_dense_imag")
        v = "design/verification/"
        stored = StoredDesign(
            path=path, file_sha256=file_sha256(path), **root,
            spec_text=_text(r.attr("spec", "text")), spec_sha256=_text(r.attr("spec", "sha256")),
            spec_name=_text(r.attr("spec", "name")), spec_source_path=_text(r.attr("spec", "source_path", "", False)),
            plant_kind=_text(r.attr("plant", "kind")), v_max_kV=float(r.attr("plant", "v_max_kV")),
            y_plant_mm=a("plant/y_mm", "y_plant_mm"), plant_functions=pf,
            f_eq_0V_N=a("plant/f_eq_0V_N", "f_eq_0V_N"), f_eq_vmax_N=a("plant/f_eq_vmax_N", "f_eq_vmax_N"),
            statics_v_kV=a("plant/statics_v_kV", "statics_v_kV"),
            statics_f_eq_N=a("plant/statics_f_eq_N", "statics_f_eq_N"),
            equilibria_f0_v_kV=a("plant/equilibria_f0_v_kV", "equilibria_f0_v_kV"),
            equilibria_f0_y_mm=a("plant/equilibria_f0_y_mm", "equilibria_f0_y_mm"),
            equilibria_f0_stable=a("plant/equilibria_f0_stable", "equilibria_f0_stable").astype(bool),
            unstable_band_0V_mm=a("plant/unstable_band_0V_mm", "unstable_band_0V_mm").reshape(-1, 2),
            unstable_band_vmax_mm=a("plant/unstable_band_vmax_mm", "unstable_band_vmax_mm").reshape(-1, 2),
            reachable_mm=None if reach is None else (float(reach[0]), float(reach[1])),
            profile_kind=_text(r.attr("profile", "kind")),
            k_star_N_per_mm=float(r.attr("profile", "k_star_N_per_mm")),
            y0_star_mm=float(r.attr("profile", "y0_star_mm")),
            profile_f_N=a("profile/f_star_N", "profile_f_N"),
            region_f_N=r.opt("profile/region/f_N", "region_f_N"),
            region_y_star_mm=r.opt("profile/region/y_star_mm", "region_y_star_mm"),
            region_inside=r.opt("profile/region/inside", "region_inside"),
            region_v_needed_kV=r.opt("profile/region/v_needed_kV", "region_v_needed_kV"),
            status=status, advice=_text(r.attr("design", "advice", "", False)),
            warnings=_texts(r.attr("design", "warnings", None, False)),
            K=r.opt("design/K", "K"),
            K_element_units=_texts(r.attr("design/K", "element_units", None, False)) if r.has("design/K") else (),
            K_tilde=r.opt("design/K_tilde", "K_tilde"),
            gamma=r.opt_scalar("design/gamma", "gamma"), norm_KW=r.opt_scalar("design/norm_KW", "norm_KW"),
            lam=r.scalar("design/lambda", "lam"), W=a("design/W", "W"),
            P1=r.opt("design/P1", "P1"), P2=r.opt("design/P2", "P2"), Y=r.opt("design/Y", "Y"),
            norm_t=a("design/normalisation/t", "norm_t"),
            f_ref_N=r.scalar("design/normalisation/f_ref_N", "f_ref_N"),
            u_ref_kV2=r.scalar("design/normalisation/u_ref_kV2", "u_ref_kV2"),
            omega_ref_rad_per_s=r.scalar("design/normalisation/omega_ref_rad_per_s", "omega_ref_rad_per_s"),
            time_scale_rad_per_s=r.scalar("design/normalisation/time_scale_rad_per_s", "time_scale_rad_per_s"),
            norm_d=r.opt("design/normalisation/d", "norm_d"),
            y_grid_mm=a("design/y_grid_mm", "y_grid_mm"),
            state_names=_texts(r.attr("design", "state_names")), state_units=_texts(r.attr("design", "state_units")),
            aug_state_names=_texts(r.attr("design", "aug_state_names")),
            aug_state_units=_texts(r.attr("design", "aug_state_units")),
            n_s=int(r.attr("design", "n_s")), n_i=int(r.attr("design", "n_i")),
            A_a=a("design/A_a", "A_a"), B_fa=a("design/B_fa", "B_fa"), B_y0a=a("design/B_y0a", "B_y0a"),
            B_ua=a("design/B_ua", "B_ua"), C_za=a("design/C_za", "C_za"), D_fa=a("design/D_fa", "D_fa"),
            D_y0a=a("design/D_y0a", "D_y0a"), C_ma=a("design/C_ma", "C_ma"),
            min_lambda=r.opt_scalar("design/min_lambda", "min_lambda"),
            infeasible_points_mm=a("design/infeasible_points_mm", "infeasible_points_mm"),
            attempts=tuple(StoredAttempt(_text(x["solver"]), _text(x["settings"]), _text(x["status"]),
                                         float(x["seconds"])) for x in a("design/attempts")),
            timings_s={k[:-2]: float(val) for k, val in r.h5["design/timings"].attrs.items() if k.endswith("_s")},
            verification_passed=bool(r.attr("design/verification", "passed")) if has_ver else None,
            checks=_checks(r, v + "checks") if has_ver else (),
            y_dense_mm=r.opt(v + "y_dense_mm", "y_dense_mm"),
            lmi24_max_eig_dense=r.opt(v + "lmi24_max_eig_dense", "lmi24_max_eig_dense"),
            lmi24_max_eig_grid=r.opt(v + "lmi24_max_eig_grid", "lmi24_max_eig_grid"),
            spectral_abscissa_dense=r.opt(v + "spectral_abscissa_dense", "spectral_abscissa_dense"),
            hinf_dense=r.opt(v + "hinf_dense", "hinf_dense"),
            poles_dense=poles, units=r.units,
        )
    return stored


# ---------------------------------------------------------------------------------------------
# simulation.h5
# ---------------------------------------------------------------------------------------------
def _metric_scalars(metrics: Metrics) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(metrics):
        v = getattr(metrics, f.name)
        if not isinstance(v, (tuple, list, np.ndarray)):
            out[f.name] = bool(v) if isinstance(v, (bool, np.bool_)) else float(v)
    return out


def _write_run(parent: h5py.Group, mode: str, time_s: np.ndarray, signals: dict[str, np.ndarray],
               units: dict[str, str], descriptions: dict[str, str], run_attrs: dict[str, Any],
               metrics: dict[str, Any] | None, settling_times_s) -> None:
    """One run group: time_s, one compressed dataset per signal, run attributes, metrics."""
    g = parent.create_group(mode, track_order=True)  # signals listed in SIGNALS order, not alphabetically
    g.attrs["mode"] = mode
    for k, v in run_attrs.items():
        g.attrs[k] = v
    _write(g, "time_s", np.asarray(time_s, dtype=float), "s", "sample times", compress=True)
    for name, data in signals.items():
        _write(g, name, np.asarray(data), units.get(name, ""), descriptions.get(name, ""), compress=True)
    if metrics is not None:
        m = g.create_group("metrics")
        m.attrs["note"] = "each attribute name ends with its unit (_mm, _s, _kV); share and in_domain are unitless"
        for k, v in metrics.items():
            m.attrs[k] = v
        _write(m, "settling_times_s", np.asarray(settling_times_s, dtype=float), "s",
               "per force step, time until |e_i| stays within settling_band_mm (nan: never)")


def _run_attrs(status, message, rates_hz, decimate, scheme, wall_s) -> dict[str, Any]:
    out = dict(status=status, message=message, decimate=int(decimate), scheme=scheme, wall_s=float(wall_s))
    for k, v in rates_hz.items():
        out[f"rate_{k}_hz"] = float(v)
    return out


def write_simulation(path: str | Path, loaded_spec: LoadedSpec, design_sha256: str, traces: dict[str, Trace],
                     metrics: dict[str, Metrics], code_version: str) -> Path:
    """Write simulated runs to ``path`` atomically.

    Parameters
    ----------
    path : path of simulation.h5
    loaded_spec : LoadedSpec
    design_sha256 : str
        :func:`file_sha256` of the design.h5 the runs used (root attribute ``design_sha256``).
    traces : dict mode -> Trace
        Each signal's units and description come from :data:`~dea_ic_cli.sim.trace.SIGNALS`.
    metrics : dict mode -> Metrics
        Modes without metrics get no ``metrics`` subgroup.
    code_version : str

    Returns
    -------
    Path written.
    """
    path = Path(path)
    unknown = sorted({k for t in traces.values() for k in t.signals if k not in SIGNALS})
    if unknown:
        log.warning("signals without a SIGNALS entry are stored without units: %s", ", ".join(unknown))
    units = {k: u for k, (u, _) in SIGNALS.items()}
    desc = {k: d for k, (_, d) in SIGNALS.items()}
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as h5:
        _provenance(h5, FORMAT_SIMULATION, loaded_spec.sha256, loaded_spec.spec.name, code_version)
        h5.attrs["design_sha256"] = design_sha256
        _write_spec(h5, loaded_spec.text, loaded_spec.sha256, loaded_spec.spec.name,
                    "" if loaded_spec.path is None else str(loaded_spec.path))
        sim = h5.create_group("simulation")
        sim.attrs["modes"] = _strings(traces)
        for mode, tr in traces.items():
            m = metrics.get(mode)
            _write_run(sim, mode, tr.time_s, tr.signals, units, desc,
                       _run_attrs(tr.status, tr.message, tr.rates_hz, tr.decimate, tr.scheme, tr.wall_s),
                       None if m is None else _metric_scalars(m), () if m is None else m.settling_times_s)
    log.info("wrote %s (%s)", path, ", ".join(traces))
    return path


def _read_run(r: _Reader, group: str) -> StoredRun:
    g = r.h5[group]
    a = g.attrs
    signals, units, descs = {}, {}, {}
    for name, ds in g.items():
        if isinstance(ds, h5py.Dataset) and name != "time_s":
            signals[name] = np.asarray(ds[()])
            units[name] = _text(ds.attrs.get("units", ""))
            descs[name] = _text(ds.attrs.get("description", ""))
    metrics, settling = {}, np.zeros(0)
    if "metrics" in g:
        metrics = {k: (bool(v) if isinstance(v, (bool, np.bool_)) else v.item() if isinstance(v, np.generic) else v)
                   for k, v in g["metrics"].attrs.items() if k != "note"}
        settling = r.array(f"{group}/metrics/settling_times_s")
    units["time_s"] = _text(g["time_s"].attrs.get("units", "s")) if "time_s" in g else "s"
    rates = {k[len("rate_"):-len("_hz")]: float(v) for k, v in a.items() if k.startswith("rate_") and k.endswith("_hz")}
    return StoredRun(mode=_text(a.get("mode", group.rsplit("/", 1)[-1])), time_s=r.array(f"{group}/time_s"),
                     signals=signals, units=units, descriptions=descs, status=_text(a.get("status", "")),
                     message=_text(a.get("message", "")), rates_hz=rates, decimate=int(a.get("decimate", 1)),
                     scheme=_text(a.get("scheme", "")), wall_s=float(a.get("wall_s", 0.0)), metrics=metrics,
                     settling_times_s=settling)


def read_simulation(path: str | Path) -> StoredSimulation:
    """Read a simulation.h5 written by :func:`write_simulation` (ResultFileError if unusable)."""
    path = Path(path)
    with _open(path, FORMAT_SIMULATION) as r:
        if "simulation" not in r.h5:
            raise r.fail("missing group /simulation")
        runs = {name: _read_run(r, f"simulation/{name}") for name, g in r.h5["simulation"].items()
                if isinstance(g, h5py.Group)}
        order = _texts(r.attr("simulation", "modes", None, False))
        runs = {m: runs[m] for m in order if m in runs} | runs
        return StoredSimulation(
            path=path, file_sha256=file_sha256(path), **_root(r),
            spec_text=_text(r.attr("spec", "text")), spec_sha256=_text(r.attr("spec", "sha256")),
            spec_name=_text(r.attr("spec", "name")), design_sha256=_text(r.attr("/", "design_sha256")), runs=runs)


# ---------------------------------------------------------------------------------------------
# traces.h5: the self-contained deliverable
# ---------------------------------------------------------------------------------------------
def write_traces(path: str | Path, stored_design: StoredDesign, stored_sim: StoredSimulation,
                 allow_stale: bool = False) -> Path:
    """Write the self-contained ``traces.h5`` from the stored design and simulation.

    Nothing is recomputed: the design summary, the verification table and the traces are
    copied from ``stored_design`` and ``stored_sim``.  The file needs only h5py to read
    (layout in docs/hdf5.md).

    Raises
    ------
    StaleResultError
        The simulation belongs to another spec or was run against another design.h5, unless
        ``allow_stale`` (then the root attribute ``stale_chain`` says what does not match).
    """
    path = Path(path)
    d, s = stored_design, stored_sim
    stale = []
    if d.spec_sha256 != s.spec_sha256:
        stale.append(f"{s.path}: simulated for spec {s.spec_sha256[:12]}, but {d.path} belongs to spec "
                     f"{d.spec_sha256[:12]}; re-run simulate")
    if d.file_sha256 != s.design_sha256:
        stale.append(f"{s.path}: run against design {s.design_sha256[:12]}, but {d.path} is "
                     f"{d.file_sha256[:12]}; re-run simulate")
    if stale and not allow_stale:
        raise StaleResultError(stale[0])
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as h5:
        _provenance(h5, FORMAT_TRACES, s.spec_sha256, s.spec_name, s.code_version)
        h5.attrs["stale_chain"] = "; ".join(stale)
        h5.attrs["design_sha256"] = s.design_sha256
        h5.attrs["design_created_utc"] = d.created_utc
        h5.attrs["simulation_created_utc"] = s.created_utc
        h5.attrs["modes"] = _strings(s.runs)
        _write_spec(h5, s.spec_text, s.spec_sha256, s.spec_name, d.spec_source_path)

        g = h5.create_group("design")
        g.attrs["status"] = d.status
        g.attrs["advice"] = d.advice
        g.attrs["state_names"] = _strings(d.state_names)
        g.attrs["state_units"] = _strings(d.state_units)
        g.attrs["y_min_mm"], g.attrs["y_max_mm"] = d.y_domain_mm
        g.attrs["v_max_kV"] = d.v_max_kV
        if d.verification_passed is not None:
            g.attrs["verification_passed"] = d.verification_passed
        if d.K is not None:
            _write(g, "K", d.K, d.units.get("K", "kV^2 per unit of each x_m entry"), "gain of u = -K x_m",
                   "(18), (32)", element_units=_k_units(d.state_units))
        if d.gamma is not None:
            _write(g, "gamma", d.gamma, "-", "certified bound on ||K~ W||", "(27), (28)")
        _write(g, "lambda", d.lam, "-", "L2-gain bound f -> z (N/N)", "(24)")
        _write(g, "W", d.W, "-", "weight of the gain in normalised coordinates", "(27)")
        if d.checks:
            _write_checks(g, d.checks)

        for mode, run in s.runs.items():
            if mode in h5:
                raise ValueError(f"run name {mode!r} collides with the group /{mode} of traces.h5")
            _write_run(h5, mode, run.time_s, run.signals, run.units, run.descriptions,
                       _run_attrs(run.status, run.message, run.rates_hz, run.decimate, run.scheme, run.wall_s),
                       run.metrics if run.metrics else None, run.settling_times_s)
    log.info("wrote %s", path)
    return path
