"""Spec sections -> model objects (Plant, Profile, ShapingFilter).  Reads dataclasses only."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..errors import SpecError
from ..spec import ForceSpec, PlantSpec, ProfileSpec, ShapingSpec, Spec, read_force_csv, weight_array
from .plant import IdentifiedPlant, Plant, ReferencePlant
from .profiles import Profile, msd_from_tau_delta
from .shaping import ShapingFilter
from .statics import Statics, static_analysis

REFERENCE_SCAN_MM = (0.05, 6.0)
"""Displacements the static analysis of the physical plant scans (widened to the design domain):
from nearly flat to beyond the stroke of the bias spring.  An identified polynomial plant is
scanned on its design domain only, where it was fitted."""


def plant_from_spec(ps: PlantSpec) -> Plant:
    """The reference plant with the spec's parameters, or the identified polynomial plant."""
    if ps.kind == "reference":
        return ReferencePlant(**dataclasses.asdict(ps.reference))
    ident = ps.identified
    return IdentifiedPlant(
        m_g=ident.m_g,
        a21_coef=tuple(map(float, ident.a21)), a22_coef=tuple(map(float, ident.a22)),
        a23_coef=tuple(map(float, ident.a23)), a31_coef=tuple(map(float, ident.a31)),
        a33_coef=tuple(map(float, ident.a33)), b21_coef=tuple(map(float, ident.b21)),
        Ce_nF_coef=tuple(map(float, ident.Ce_nF)), Re_kohm_coef=tuple(map(float, ident.Re_kohm)),
    )


def profile_from_spec(ps: ProfileSpec) -> Profile:
    """Profile (8) from its spec; a msd given as (tau, delta) is converted as in Sec. IV-E."""
    if ps.kind == "msd":
        if ps.tau_s is not None and ps.delta is not None:
            m, b = msd_from_tau_delta(ps.k_star_N_per_mm, ps.tau_s, ps.delta)
        elif ps.m_star_N_s2_per_mm is not None and ps.b_star_N_s_per_mm is not None:
            m, b = ps.m_star_N_s2_per_mm, ps.b_star_N_s_per_mm
        else:  # parse_spec's cross-checks refuse such a spec; reached only by hand-built ProfileSpecs
            raise SpecError("profile: a msd profile needs either (m_star_N_s2_per_mm, b_star_N_s_per_mm) or "
                            "(tau_s, delta)")
        return Profile("msd", ps.k_star_N_per_mm, ps.y0_star_mm, m_star_N_s2_per_mm=m, b_star_N_s_per_mm=b)
    return Profile(ps.kind, ps.k_star_N_per_mm, ps.y0_star_mm, alpha_per_mm=ps.alpha_per_mm if ps.kind != "linear" else 0.0)


def shaping_from_spec(ss: ShapingSpec) -> ShapingFilter:
    return ShapingFilter(ss.omega_k_rad_per_s, ss.M_s)


def weight_matrix(spec: Spec, n_m: int) -> np.ndarray:
    """W of (27) from ``design.W``: identity, a diagonal list or a full matrix; must be > 0.

    The rules live in :func:`dea_ic_cli.spec.weight_array`, which also checks them when the spec
    is parsed.
    """
    return weight_array(spec.design.W, n_m)


def probe_headroom_kV(spec: Spec) -> float:
    """Amplitude V_p of the self-sensing probe in kV, at most half of v_max (the spec allows no
    more): the rig's actuation voltage stays in [V_p, v_max - V_p]."""
    return probe_headroom(spec.sensing.probe_amplitude_V, spec.v_max_kV)


def probe_headroom(probe_amplitude_V: float, v_max_kV: float) -> float:
    """:func:`probe_headroom_kV` from the two numbers (kV)."""
    return min(probe_amplitude_V * 1e-3, 0.5 * v_max_kV)


def static_scan_mm(spec: Spec) -> tuple[float, float]:
    """The y range of the static analysis: REFERENCE_SCAN_MM (widened to an explicit design
    domain) for the physical plant; for an identified plant its explicit domain, or with an auto
    domain its fitted range (``plant.identified.fit_range_mm``, else REFERENCE_SCAN_MM)."""
    d = spec.design
    if d.y_min_mm is None or d.y_max_mm is None:  # design.domain: auto
        fit = tuple(spec.plant.identified.fit_range_mm) if spec.plant.kind == "identified" else ()
        return (float(fit[0]), float(fit[1])) if len(fit) == 2 else REFERENCE_SCAN_MM
    if spec.plant.kind == "identified":
        return d.y_min_mm, d.y_max_mm
    return min(REFERENCE_SCAN_MM[0], d.y_min_mm), max(REFERENCE_SCAN_MM[1], d.y_max_mm)


def nominal_force_range(force: ForceSpec, base_dir=None) -> tuple[float, float] | None:
    """Force range implied by the force input; for csv the range of the file's forces (its path
    relative to ``base_dir``), None if there is no file to read."""
    if force.kind == "sine":
        return force.mean_N - force.amplitude_N, force.mean_N + force.amplitude_N
    if force.kind == "am_square":
        return min(force.low_N, force.high_N), max(force.low_N, force.high_N)
    if force.kind in ("steps", "ramp"):
        fs = [p[1] for p in force.points]
        return float(min(fs)), float(max(fs))
    if force.kind == "csv" and force.path and (base_dir is not None or Path(force.path).is_absolute()):
        _, f = read_force_csv(force.path, base_dir)
        return float(f.min()), float(f.max())
    return None


def force_range(spec: Spec, base_dir=None) -> tuple[float, float] | None:
    """The force range of the experiment: ``design.f_min_N``/``f_max_N`` when given, else the
    range of the force input (:func:`nominal_force_range`)."""
    d = spec.design
    if d.f_min_N is not None and d.f_max_N is not None:
        return d.f_min_N, d.f_max_N
    return nominal_force_range(spec.force, base_dir)


def statics_from_spec(spec: Spec, plant: Plant, profile: Profile, base_dir=None) -> Statics:
    """The static analysis of a spec's plant and profile (Fig. 2(d), 3): what the design keeps
    in ``Design.statics`` and what ``dea-ic statics`` prints."""
    return static_analysis(plant, profile, spec.v_max_kV, static_scan_mm(spec), force_range(spec, base_dir),
                           probe_kV=probe_headroom_kV(spec))


def check_plant_on_domain(plant: Plant, y_mm: np.ndarray) -> None:
    """Reject plants that the design cannot use on the domain (identified fits out of range)."""
    checks = {
        "plant: b21(y) must be positive on the design domain (voltage must push towards larger y)": plant.b21(y_mm) > 0,
        "plant: a33(y) must be negative on the design domain (A22 Hurwitz, needed by (24))": plant.a33(y_mm) < 0,
        "plant: Ce(y) must be positive on the design domain": plant.Ce_nF(y_mm) > 0,
        "plant: Re(y) must be positive on the design domain": plant.Re_kohm(y_mm) > 0,
    }
    for msg, ok in checks.items():
        if not np.all(ok):
            bad = y_mm[~np.asarray(ok)]
            raise SpecError(f"{msg}; violated at y = {bad[0]:.3g} mm" + (f" .. {bad[-1]:.3g} mm" if bad.size > 1 else ""))
    if plant.m_kg <= 0:
        raise SpecError("plant: mass must be positive")


def check_profile_on_domain(profile: Profile, y_mm: np.ndarray) -> None:
    """The desired static curve must give one y* per force on the domain (9): k*(y) > 0, and the
    force k*(y) (y0* - y) must fall strictly as y rises (a softening curve turns back beyond
    y0* - 1/alpha)."""
    k = profile.k_star(y_mm)
    if not np.all(k > 0):
        bad = y_mm[k <= 0]
        raise SpecError(f"profile: k*(y) must be positive on the design domain; it is not at y = {bad[0]:.3g} mm")
    if profile.kind in ("softening", "stiffening"):
        f = profile.static_force(y_mm)
        rising = np.flatnonzero(np.diff(f) >= 0)
        if rising.size:
            y_bad = y_mm[rising[-1] + 1]
            raise SpecError(f"profile.alpha_per_mm: {profile.alpha_per_mm:g} makes the desired force "
                            f"k*(y) (y0* - y) turn back at y = {y_bad:.3g} mm inside the design domain, so a force "
                            f"has two desired displacements; allowed: alpha_per_mm < 1 / (y0* - design.y_min_mm)")


def box_statics_from_spec(spec: Spec, plant: Plant, profile: Profile):
    """The force windows every plant of the verification's sample of ``spec.uncertainty`` can
    hold (:func:`~dea_ic_cli.model.uncertainty.box_statics`: the same vertices and space-filling
    points as the verification); None without an uncertainty box."""
    from .uncertainty import box_from_spec, box_statics, sample_box

    box = box_from_spec(spec)
    if box is None:
        return None
    u = spec.uncertainty
    samples = sample_box(box, u.samples, u.max_vertices, u.seed)
    return box_statics(plant, samples, profile, spec.v_max_kV, probe_headroom_kV(spec), static_scan_mm(spec))
