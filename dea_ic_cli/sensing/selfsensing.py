"""Capacitive self-sensing, paper Sec. III-F: RC model (33), RLS on (34), Ce -> y.

Pipeline per 20 kHz acquisition sample (the same functions run inside the simulation kernel
and in :func:`estimate_capacitance`, which the tests call on synthetic signals):

1. measured v (kV) and i (uA) pass through the same band-pass (``sensing.bandpass_*``), a
   Butterworth of order 2 (one pole pair per edge) as second-order sections, started in its
   steady state for the initial DC level so that the start-up transient satisfies (34) too;
2. the current is measured as its mean over each acquisition period (an integrate-and-dump, i.e.
   anti-aliased, current channel): i_k = (q_k - q_k-1) / T.  Then (33) gives, exactly for sampled
   sequences, (v_k - v_k-1)/T = Re (i(t_k) - i(t_k-1))/T + i_k / Ce, whatever the waveform between
   the samples; the band-pass is linear and time-invariant, so the same relation holds for the
   filtered sequences.  (Pairing instantaneous current samples with a difference of voltage
   samples instead biases Ce by some 10 % at a 1 kHz probe behind a 1 kHz amplifier);
3. RLS with exponential forgetting (:func:`~dea_ic_cli.sensing.rls.rls_update`) on (34) written as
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

import numpy as np
from numba import njit
from scipy import signal

from .rls import rls_update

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


@njit(cache=True)
def sos_step(sos, zi, x):
    """One sample through second-order sections (transposed direct form II); updates ``zi`` in place."""
    for s in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
        yk = b0 * x + zi[s, 0]
        zi[s, 0] = b1 * x - a1 * yk + zi[s, 1]
        zi[s, 1] = b2 * x - a2 * yk
        x = yk
    return x


@njit(cache=True)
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


@njit(cache=True)
def sensing_step(sos, zi_v, zi_i, prev, theta, P, v_meas_kV, i_meas_uA, T_s, forgetting):
    """Band-pass, derivative pairing and RLS update for one acquisition sample.

    Parameters
    ----------
    sos : (n_sections, 6)
        Band-pass sections; ``zi_v``, ``zi_i`` are the filter states of v and i (updated in place).
    prev : (4,)
        Band-passed [v_k-1, v_k-2, i_k-1, i_k-2] (updated in place; zeros at the start).
    theta, P : (2,), (2, 2)
        RLS state [Re (kOhm), 1/Ce (1/nF)] and covariance.
    v_meas_kV, i_meas_uA : float
        Measured voltage at t_k and mean current over [t_k-1, t_k].
    T_s : float
        Acquisition period.

    Returns
    -------
    theta, P : new RLS state (the regression of the previous period, see the module notes).
    """
    vb = sos_step(sos, zi_v, v_meas_kV)
    ib = sos_step(sos, zi_i, i_meas_uA)
    z = (prev[0] - prev[1]) / T_s  # dv/dt over the previous period, (34)
    phi = np.empty(2)
    phi[0] = RE_SCALE_KV_PER_UA_PER_KOHM * (ib - prev[3]) / (2.0 * T_s)  # Re di/dt, (34)
    phi[1] = prev[2]  # i / Ce with i the period-mean current, (34)
    prev[1] = prev[0]
    prev[0] = vb
    prev[3] = prev[2]
    prev[2] = ib
    return rls_update(theta, P, phi, z, forgetting)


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


@njit(cache=True)
def _estimate_loop(v_kV, i_uA, sos, zi_v, zi_i, theta0, P0, T_s, forgetting):
    n = v_kV.shape[0]
    out = np.empty((n, 2))
    prev = np.zeros(4)  # filters start in their steady state, whose output is 0 (no DC gain)
    theta = theta0.copy()
    P = P0.copy()
    for k in range(n):
        theta, P = sensing_step(sos, zi_v, zi_i, prev, theta, P, v_kV[k], i_uA[k], T_s, forgetting)
        out[k, 0] = theta[0]
        out[k, 1] = theta[1]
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
        Initial [Re (kOhm), 1/Ce (1/nF)] and covariance.

    Returns
    -------
    Re_hat_kohm, Ce_hat_nF : (n,)
    """
    v = np.ascontiguousarray(v_kV, dtype=float)
    i = np.ascontiguousarray(i_uA, dtype=float)
    zi_v = bandpass.zi_unit * v[0]
    zi_i = bandpass.zi_unit * i[0]
    th = _estimate_loop(v, i, bandpass.sos, zi_v, zi_i, np.asarray(theta0, float), np.asarray(P0, float),
                        1.0 / rate_hz, forgetting)
    with np.errstate(divide="ignore"):
        return th[:, 0], 1.0 / th[:, 1]
