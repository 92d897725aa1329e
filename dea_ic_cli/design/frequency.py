"""Frequency responses of the frozen closed loop, computed when a gain is designed.

A control engineer reads a design in the frequency domain as well: the closed-loop transfer from
the force to the shaped error z, |T_fz(j omega)|, whose peak the design bounds by lambda (24),
and the stiffness the actuator shows, |f / y|(j omega), against the desired profile's.  Both are
evaluated at a few frozen points p = y of the design domain on the closed loop (15) with
u = -K x_m (18) -- the frozen-parameter view that the certificate is about, not a linearisation
of the nonlinear plant -- and kept in ``Design.frequency`` so that reports draw them without
recomputing anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..declare import declared
from ..model.augmented import build_augmented
from ..model.plant import Plant
from ..model.profiles import Profile
from ..model.shaping import ShapingFilter

FREQUENCY_POINTS = 300
"""Frequencies per response, log-spaced: 300 over up to six decades is ~50 per decade, enough to
resolve a resonance of damping ratio 0.05 (its -3 dB width is 0.1 omega_n)."""

FROZEN_POINTS = 5
"""Frozen points p = y at which the responses are evaluated: the ends, quarters and middle of the
design domain."""

DECADES_BELOW_SLOWEST, DECADES_ABOVE_FASTEST = 1.5, 1.0
"""The frequency axis runs from 10^-1.5 x the slowest to 10 x the fastest closed-loop pole modulus
over the frozen points: flat at both ends."""

OMEGA_LIMITS_RAD_PER_S = (1e-3, 1e6)
"""Outer bounds of the frequency axis whatever the poles (a pole at 0 or beyond 1 MHz)."""


@dataclass(frozen=True)
class FrequencyResponse:
    """|T_fz| and the achieved and desired stiffness over frequency at frozen points p = y.

    Every field declares its units; arrays have the frozen point on axis 0 and the frequency on
    axis 1.
    """

    omega_rad_per_s: np.ndarray = field(metadata=declared(
        "rad/s", "angular frequencies, log-spaced", shape="(n_w,)"))
    y_mm: np.ndarray = field(metadata=declared(
        "mm", "frozen points p = y of the design domain", shape="(n_p,)"))
    T_fz_mag: np.ndarray = field(metadata=declared(
        "N/N", "|T_fz(j omega)| of the frozen closed loop (15), (18), force f to shaped error z (its peak is the "
        "H-infinity norm, <= lambda), axis 0 = frozen point, axis 1 = frequency", "(15), (18), (24)",
        shape="(n_p, n_w)"))
    stiffness_N_per_mm: np.ndarray = field(metadata=declared(
        "N/mm", "achieved dynamic stiffness |f / y|(j omega) of the frozen closed loop: 1 / |G_fy|, axis 0 = "
        "frozen point, axis 1 = frequency", "(15), (18)", shape="(n_p, n_w)"))
    desired_stiffness_N_per_mm: np.ndarray = field(metadata=declared(
        "N/mm", "desired dynamic stiffness |f / y*|(j omega) of the profile (k*(y) for a static profile, "
        "|m* s^2 + b* s + k*| for the mass-spring-damper), axis 0 = frozen point, axis 1 = frequency",
        "(8)-(10)", shape="(n_p, n_w)"))


def _transfer(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float, omega: np.ndarray) -> np.ndarray:
    """C (j omega I - A)^-1 B + D for one state-space system, at every omega (complex, (n_w,))."""
    n = A.shape[0]
    s = 1j * omega
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    x = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (omega.size, n))[..., None])[..., 0]
    return x @ C + D


def frequency_axis(poles: np.ndarray) -> np.ndarray:
    """Log-spaced frequencies around the moduli of ``poles`` (see DECADES_*)."""
    mod = np.abs(poles[np.isfinite(poles)])
    mod = mod[mod > 0]
    lo_lim, hi_lim = OMEGA_LIMITS_RAD_PER_S
    lo = max(float(mod.min()) * 10 ** -DECADES_BELOW_SLOWEST, lo_lim) if mod.size else 1e-2
    hi = min(float(mod.max()) * 10 ** DECADES_ABOVE_FASTEST, hi_lim) if mod.size else 1e4
    return np.logspace(np.log10(lo), np.log10(max(hi, 10 * lo)), FREQUENCY_POINTS)


def frozen_frequency_response(plant: Plant, profile: Profile, shaping: ShapingFilter, K: np.ndarray,
                              y_domain_mm: tuple[float, float], n_points: int = FROZEN_POINTS) -> FrequencyResponse:
    """|T_fz|, |f / y| and the desired |f / y*| at ``n_points`` frozen points of the domain.

    Parameters
    ----------
    plant, profile, shaping : the model of the design
    K : (n_m,)
        The gain of u = -K x_m (18), physical units.
    y_domain_mm : (y_min, y_max)

    Returns
    -------
    FrequencyResponse

    Notes
    -----
    At each frozen p = y the closed loop is A_cl = A_a - B_u,a K C_m,a (15), (18);
    T_fz = C_z,a (sI - A_cl)^-1 B_f,a + D_f,a and G_fy = e_x1 (sI - A_cl)^-1 B_f,a, the response of
    the displacement x1 to the force.  The achieved stiffness is 1 / |G_fy| (compressive force
    against displacement; its sign is not shown).  The desired one follows from (8):
    y* = (D_f,i + C_i (sI - A_i)^-1 B_f,i) f.
    """
    y = np.linspace(y_domain_mm[0], y_domain_mm[1], n_points)
    aug = build_augmented(plant, profile, shaping, y)
    A_cl, B_f, C_z, D_f = aug.closed_loop(np.asarray(K, dtype=float))
    omega = frequency_axis(np.linalg.eigvals(A_cl).ravel())
    x1 = aug.state_names.index("x1")
    e1 = np.zeros(aug.n_a)
    e1[x1] = 1.0
    pm = profile.matrices(y)
    T = np.empty((y.size, omega.size))
    k = np.empty_like(T)
    kd = np.empty_like(T)
    for j in range(y.size):
        T[j] = np.abs(_transfer(A_cl[j], B_f[j], C_z[j], float(D_f[j]), omega))   # (15), (18)
        k[j] = 1.0 / np.abs(_transfer(A_cl[j], B_f[j], e1, 0.0, omega))
        if profile.n_i:
            g_star = _transfer(pm["A_i"][j], pm["B_fi"][j], pm["C_i"][j], float(pm["D_fi"][j]), omega)  # (8)
        else:
            g_star = np.full(omega.size, complex(pm["D_fi"][j]))  # (9): y* = y0* - f / k*(y)
        kd[j] = 1.0 / np.abs(g_star)
    return FrequencyResponse(omega_rad_per_s=omega, y_mm=y, T_fz_mag=T, stiffness_N_per_mm=k,
                             desired_stiffness_N_per_mm=kd)
