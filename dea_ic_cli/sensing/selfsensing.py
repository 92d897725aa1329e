"""Capacitive self-sensing, paper Sec. III-F: RC model (33), RLS on (34), Ce -> y.

Pipeline per 20 kHz acquisition sample (the same :func:`estimator_step` runs inside the simulation
kernel and in :func:`estimate_capacitance`, which the tests call on synthetic signals):

1. measured v (kV) and i (uA) pass through the same band-pass (``sensing.bandpass_*``), a
   Butterworth of order 2 (one pole pair per edge) as second-order sections, started in its
   steady state for the initial DC level so that the start-up transient satisfies (34) too;
2. the current is measured as its mean over each acquisition period (an integrate-and-dump, i.e.
   anti-aliased, current channel): i_k = (q_k - q_k-1) / T.  Then (33) gives, exactly for sampled
   sequences, (v_k - v_k-1)/T = Re (i(t_k) - i(t_k-1))/T + i_k / Ce, whatever the waveform between
   the samples; the band-pass is linear and time-invariant, so the same relation holds for the
   filtered sequences.  (Pairing instantaneous current samples with a difference of voltage
   samples instead biases Ce by some 10 % at a 1 kHz probe behind a 1 kHz amplifier);
3. RLS with exponential forgetting (:func:`~dea_ic_cli.sensing.rls.rls_update`, run as its
   two-parameter scalar form ``rls_update_2``) on (34) written as
   dv/dt = Re di/dt + i/Ce, parameters ``theta = [Re (kOhm), 1/Ce (1/nF)]`` (the paper's (34)
   misprints the first term as Re i).  Units: kV, uA, s, so 1 nF = 1 uA s/kV and the factor
   1e-6 turns kOhm into kV/uA.  The instantaneous currents of the Re term are taken as means of
   neighbouring period-mean currents, i(t_k) ~ (i_k + i_k+1)/2, which costs one sample of latency:
   the update made at sample k+1 uses z = (v_k - v_k-1)/T and phi = [1e-6 (i_k+1 - i_k-1)/(2T), i_k].
   (Using (i_k - i_k-1)/T instead shifts the Re regressor by half a sample, which leaks into 1/Ce:
   a 0.35 % bias of Ce at a 1 kHz probe.)
4. Ce_hat = 1 / theta[1];
5. y_hat = Ce^-1(Ce_hat) from a tabulated inverse of the monotonic calibration curve Ce(y).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import signal

from ..compiled import jit
from .rls import rls_update_2

RE_SCALE_KV_PER_UA_PER_KOHM = 1e-6
"""1 kOhm * 1 uA = 1e-6 kV: scales the di/dt regressor so that theta[0] is Re in kOhm."""


@dataclass(frozen=True)
class BandPass:
    """Band-pass applied identically to v and i before differentiation.

    Attributes
    ----------
    sos : (n_sections, 6)
        Second-order sections (scipy convention b0 b1 b2 a0 a1 a2, a0 = 1).
    zi_unit : (n_sections, 2)
        Steady-state section states for a unit constant input (``scipy.signal.sosfilt_zi``).
    """

    sos: np.ndarray
    zi_unit: np.ndarray


def design_bandpass(low_hz: float, high_hz: float, rate_hz: float) -> BandPass:
    """Butterworth band-pass of order 2 ([low_hz, high_hz] at -3 dB) for sampling rate ``rate_hz``."""
    sos = signal.butter(1, [low_hz, high_hz], btype="bandpass", fs=rate_hz, output="sos")
    return BandPass(sos=np.ascontiguousarray(sos, dtype=float), zi_unit=signal.sosfilt_zi(sos))


class EstimatorParams(NamedTuple):
    """Parameters of :func:`estimator_step`.

    Attributes
    ----------
    b0, b1, b2, a1, a2 : float
        The band-pass, one second-order section (scipy convention, a0 = 1), on v and i alike.
    sample_period_s : float
        Acquisition period T.
    forgetting : float
        RLS forgetting factor lambda.
    """

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float
    sample_period_s: float
    forgetting: float


class EstimatorState(NamedTuple):
    """State of :func:`estimator_step` (steps 1-3 of the module notes).

    Attributes
    ----------
    zv0, zv1, zi0, zi1 : float
        Band-pass section states (transposed direct form II) of v and i.
    v1_kV, v2_kV, i1_uA, i2_uA : float
        Band-passed v and i of the previous two samples (k-1, k-2); zeros at the start.
    Re_hat_kohm, inv_Ce_hat_per_nF : float
        RLS estimate theta = [Re, 1/Ce].
    P00, P01, P11 : float
        RLS covariance (symmetric).
    """

    zv0: float
    zv1: float
    zi0: float
    zi1: float
    v1_kV: float
    v2_kV: float
    i1_uA: float
    i2_uA: float
    Re_hat_kohm: float
    inv_Ce_hat_per_nF: float
    P00: float
    P01: float
    P11: float


def estimator_params(bandpass: BandPass, rate_hz: float, forgetting: float) -> EstimatorParams:
    """:class:`EstimatorParams` of a one-section band-pass (what :func:`design_bandpass` returns)."""
    if bandpass.sos.shape[0] != 1:
        raise ValueError(f"the estimator runs one band-pass section; got {bandpass.sos.shape[0]}")
    b0, b1, b2, _, a1, a2 = (float(c) for c in bandpass.sos[0])
    return EstimatorParams(b0, b1, b2, a1, a2, 1.0 / rate_hz, float(forgetting))


def estimator_initial(bandpass: BandPass, v0_kV: float, i0_uA: float, theta0, P0) -> EstimatorState:
    """Estimator state with the band-pass in its steady state for constant v0, i0 (output 0)."""
    P0 = np.asarray(P0, dtype=float)
    if P0.shape != (2, 2) or P0[0, 1] != P0[1, 0]:
        raise ValueError("P0 must be a symmetric 2 x 2 covariance")
    zv = bandpass.zi_unit[0] * v0_kV
    zi = bandpass.zi_unit[0] * i0_uA
    # (+ 0.0 turns a -0.0 of zi_unit * 0 into +0.0, like a zero-initialised state)
    return EstimatorState(float(zv[0]) + 0.0, float(zv[1]) + 0.0, float(zi[0]) + 0.0, float(zi[1]) + 0.0,
                          0.0, 0.0, 0.0, 0.0,
                          float(theta0[0]), float(theta0[1]), float(P0[0, 0]), float(P0[0, 1]), float(P0[1, 1]))


@jit(inline="always")
def estimator_step(p, s, v_meas_kV, i_meas_uA):
    """Band-pass, derivative pairing and RLS update (34) for one acquisition sample.

    Parameters
    ----------
    p : EstimatorParams
    s : EstimatorState
    v_meas_kV, i_meas_uA : float
        Measured voltage at t_k and mean current over [t_k-1, t_k].

    Returns
    -------
    EstimatorState
        With the RLS estimate updated by the regression of the previous period (module notes, 3).
    """
    # 1. band-pass, one section in transposed direct form II
    vb = p.b0 * v_meas_kV + s.zv0
    zv0 = p.b1 * v_meas_kV - p.a1 * vb + s.zv1
    zv1 = p.b2 * v_meas_kV - p.a2 * vb
    ib = p.b0 * i_meas_uA + s.zi0
    zi0 = p.b1 * i_meas_uA - p.a1 * ib + s.zi1
    zi1 = p.b2 * i_meas_uA - p.a2 * ib
    # 2.-3. regression of (34) over the previous period: dv/dt = Re di/dt + i / Ce
    T = p.sample_period_s
    z = (s.v1_kV - s.v2_kV) / T
    phi0 = RE_SCALE_KV_PER_UA_PER_KOHM * (ib - s.i2_uA) / (2.0 * T)  # Re di/dt, (34)
    phi1 = s.i1_uA  # i / Ce with i the period-mean current, (34)
    th0, th1, P00, P01, P11 = rls_update_2(s.Re_hat_kohm, s.inv_Ce_hat_per_nF, s.P00, s.P01, s.P11,
                                           phi0, phi1, z, p.forgetting)
    return EstimatorState(zv0, zv1, zi0, zi1, vb, s.v1_kV, ib, s.i1_uA, th0, th1, P00, P01, P11)


@jit(inline="always")
def interp_uniform(x0, dx, table, x):
    """Linear interpolation in a table sampled at x0 + k dx; clamps outside the table."""
    r = (x - x0) / dx
    n = table.shape[0]
    if not r > 0.0:  # also catches NaN
        return table[0]
    if r >= n - 1:
        return table[n - 1]
    k = int(r)
    w = r - k
    return table[k] * (1.0 - w) + table[k + 1] * w


@dataclass(frozen=True)
class Calibration:
    """Calibration curve Ce(y) and its tabulated inverse y(Ce) (Fig. 5 of the paper).

    Attributes
    ----------
    Ce0_nF, dCe_nF : float
        The inverse table is sampled at Ce0 + k dCe.
    y_of_Ce_mm : (n,)
        Displacement at each tabulated capacitance.
    """

    Ce0_nF: float
    dCe_nF: float
    y_of_Ce_mm: np.ndarray

    def y_mm(self, Ce_nF):
        """y = Ce^-1(Ce) by linear interpolation in the table (clamped to its ends)."""
        Ce = np.asarray(Ce_nF, dtype=float)
        grid = self.Ce0_nF + self.dCe_nF * np.arange(self.y_of_Ce_mm.size)
        return np.interp(Ce, grid, self.y_of_Ce_mm)


def calibration_inverse(y_mm: np.ndarray, Ce_nF: np.ndarray, n: int = 4096) -> Calibration:
    """Tabulate the inverse of a monotonic increasing calibration curve on a uniform Ce grid.

    Parameters
    ----------
    y_mm, Ce_nF : (m,)
        The curve Ce(y) on increasing y; must be strictly increasing (the reference plant's
        Ce = C_par + xi C0 lambda(y)^2 is, on y > 0).
    n : int
        Points of the inverse table.
    """
    y_mm = np.asarray(y_mm, dtype=float)
    Ce_nF = np.asarray(Ce_nF, dtype=float)
    if not np.all(np.diff(Ce_nF) > 0):
        raise ValueError("calibration curve Ce(y) is not strictly increasing on the tabulated range; "
                         "self-sensing needs a monotonic Ce(y)")
    grid = np.linspace(Ce_nF[0], Ce_nF[-1], n)
    return Calibration(Ce0_nF=float(grid[0]), dCe_nF=float(grid[1] - grid[0]), y_of_Ce_mm=np.interp(grid, Ce_nF, y_mm))


@jit()
def _estimate_loop(p, s, v_kV, i_uA):
    n = v_kV.shape[0]
    out = np.empty((n, 2))
    for k in range(n):
        s = estimator_step(p, s, v_kV[k], i_uA[k])
        out[k, 0] = s.Re_hat_kohm
        out[k, 1] = s.inv_Ce_hat_per_nF
    return out


def estimate_capacitance(v_kV: np.ndarray, i_uA: np.ndarray, rate_hz: float, bandpass: BandPass,
                         forgetting: float, theta0: np.ndarray,
                         P0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run the self-sensing estimator (steps 1-4 of the module notes) over recorded v and i.

    Parameters
    ----------
    v_kV, i_uA : (n,)
        Voltage samples at t_k and mean currents over [t_k-1, t_k], at ``rate_hz``.
    theta0, P0 : (2,), (2, 2)
        Initial [Re (kOhm), 1/Ce (1/nF)] and covariance (symmetric).

    Returns
    -------
    Re_hat_kohm, Ce_hat_nF : (n,)
    """
    v = np.ascontiguousarray(v_kV, dtype=float)
    i = np.ascontiguousarray(i_uA, dtype=float)
    th = _estimate_loop(estimator_params(bandpass, rate_hz, forgetting),
                        estimator_initial(bandpass, float(v[0]), float(i[0]), theta0, P0), v, i)
    with np.errstate(divide="ignore"):
        return th[:, 0], 1.0 / th[:, 1]
