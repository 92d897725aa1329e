"""Is a stored design usable?  The structure of a :class:`~dea_ic_cli.design.synthesis.Design`
read back from a file, and the cheap checks of its certificate that ``simulate`` re-runs before
it runs a K.

Two levels, both pure NumPy and fast (well under a millisecond for the shipped specs):

* :func:`structural_findings`: what makes a design unusable whatever its numbers mean: an
  empty or non-increasing grid, a K that is missing although the status says designed, not
  finite or of the wrong length, decision variables of the wrong size, a stored verification
  that does not agree with the status.  The readers (:mod:`dea_ic_cli.io.hdf5`) refuse a file
  with any finding (exit 6), naming the entry.
* :func:`stored_certificate_checks`: the checks of the certificate that need no model rebuild,
  evaluated on what the file holds (the augmented plant on the design grid, the normalisation
  and the decision variables), with the verifier's own check functions: the stored K is
  K = Y P1^-1 (32), the gain K~ in normalised coordinates is the stored K, LMI (24) on the design
  grid, P1 > 0 and P2 > 0 (22), (27) and ||K~ W|| < gamma (28) -- for a refined design BMI (19),
  P > 0 and (20) instead.  ``verify`` runs the full certificate (dense grid, closed-loop poles,
  H-infinity norm, the loop that runs) from the spec as well.  This function is the one place
  where ``simulate`` asks whether a stored K may run: a further cheap check belongs here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import Check, Kind, Scope
from .synthesis import Design, DesignStatus
from .verify import check_certified_gain, check_gain_bound, inequality_check, lyapunov_checks

K_TILDE_REL_TOL = 1e-9
"""Relative 2-norm difference allowed between the stored K~ and K mapped to normalised
coordinates: both are written from one computation (K = u_ref K~ T_m^-1), so only rounding of
a few ulp separates them."""

MIN_GRID_POINTS = 2
"""A design grid needs two points to define the domain [y_min, y_max] (the spec's lower bound)."""


@dataclass(frozen=True)
class Finding:
    """One reason a stored design is unusable: the field path (``K``, ``aug.A_a``, ...) and why."""

    entry: str
    message: str


def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=complex if np.iscomplexobj(a) else float))))


def _grid_findings(name: str, y, out: list[Finding]) -> None:
    y = np.asarray(y)
    if y.ndim != 1 or y.size < MIN_GRID_POINTS:
        out.append(Finding(name, f"holds {y.size} points, at least {MIN_GRID_POINTS} are needed"))
    elif not _finite(y):
        out.append(Finding(name, "holds values that are not finite"))
    elif not np.all(np.diff(y) > 0):
        out.append(Finding(name, "is not strictly increasing"))


def structural_findings(d: Design) -> list[Finding]:
    """What makes ``d`` unusable as read from a file (empty list: nothing).

    The shapes the declarations state (K (n_m,), A_a (N, n_a, n_a), ...) are checked by the
    storage mapper as it reads; this adds what the declarations cannot say.
    """
    out: list[Finding] = []
    _grid_findings("y_grid_mm", d.y_grid_mm, out)
    _plant_findings(d, out)
    if not (np.isfinite(d.lam) and d.lam > 0):
        out.append(Finding("lam", f"lambda = {d.lam!r}, a positive number is required"))
    _gain_findings(d, out)
    ver = d.verification
    if ver is not None:
        _grid_findings("verification/y_dense_mm", ver.y_dense_mm, out)
        if ver.passed != all(c.passed for c in ver.checks) or not ver.checks:
            out.append(Finding("verification/passed", "does not agree with its checks"))
        if d.status == DesignStatus.DESIGNED and not ver.passed:
            out.append(Finding("status", "is 'designed' although the stored verification did not pass"))
    return out


def _plant_findings(d: Design, out: list[Finding]) -> None:
    """The augmented plant against the design grid, the state names and the normalisation."""
    n_m = len(d.state_names)
    if d.aug.C_ma.shape[0] != n_m or len(d.state_units) != n_m:
        out.append(Finding("state_names", f"{n_m} measurable states, but {len(d.state_units)} units and "
                                          f"{d.aug.C_ma.shape[0]} rows of aug/C_ma"))
    if d.aug.A_a.shape[0] != np.size(d.y_grid_mm) or not np.array_equal(d.aug.y_mm, d.y_grid_mm):
        out.append(Finding("aug/y_mm", "the augmented plant is not on the design grid y_grid_mm"))
    n_a = d.aug.A_a.shape[-1]
    for name in ("t", "d"):
        v = getattr(d.normalisation, name)
        if v is not None and np.shape(v) != (n_a,):
            out.append(Finding(f"normalisation/{name}", f"has shape {np.shape(v)}, ({n_a},) expected for {n_a} "
                                                        f"augmented states"))


def _gain_findings(d: Design, out: list[Finding]) -> None:
    """The gain and the decision variables: present when designed, of their shapes, finite."""
    n_m = len(d.state_names)
    if d.status == DesignStatus.DESIGNED:
        for name in ("K", "K_tilde", "gamma", "norm_KW", "P1", "P2", "Y", "verification"):
            if getattr(d, name) is None:
                out.append(Finding(name, "is missing although the status is 'designed'"))
    for name in ("K", "K_tilde", "K_candidate", "P1", "P2", "P12", "Y", "W"):
        v = getattr(d, name)
        if v is None:
            continue
        shape = np.shape(v)
        want = {"P1": (n_m, n_m), "P2": (1, 1), "P12": (n_m, 1), "W": (n_m, n_m)}.get(name, (n_m,))
        if shape != want:
            out.append(Finding(name, f"has shape {shape}, {want} expected for {n_m} measurable states"))
        elif not _finite(v):
            out.append(Finding(name, "holds values that are not finite"))
    for name in ("gamma", "norm_KW"):
        v = getattr(d, name)
        if v is not None and not (np.isfinite(v) and v >= 0):
            out.append(Finding(name, f"is {v!r}, a finite non-negative number is required"))


def stored_certificate_checks(d: Design) -> tuple[Check, ...]:
    """The cheap checks of a stored designed ``d`` (module docstring), in a fixed order: the
    verifier's own check functions, on the augmented plant stored with the design (its design
    grid) instead of one rebuilt from the spec.

    Requires ``d`` to have no :func:`structural_findings` and a K (status designed).
    """
    cert = d.certificate()
    if d.K is None or d.K_tilde is None or cert is None:
        raise ValueError("stored_certificate_checks needs a designed design (K, K~, P1, P2, Y and gamma)")
    npg = d.normalisation.apply(d.aug)
    K_tilde = d.normalisation.gain_to_normalised(np.asarray(d.K))
    rel = float(np.linalg.norm(K_tilde - d.K_tilde) / max(np.linalg.norm(d.K_tilde), np.finfo(float).tiny))
    return (check_certified_gain(cert)[0],
            Check(Kind.K_TILDE, Scope.WHOLE, rel, K_TILDE_REL_TOL),
            inequality_check(cert, npg, d.y_grid_mm, Scope.STORED_GRID)[0],
            *lyapunov_checks(cert, npg),
            check_gain_bound(cert))
