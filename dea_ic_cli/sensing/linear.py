"""Linear model of the self-sensing chain of Sec. III-F, as the loop certificate uses it.

The estimator of :mod:`.selfsensing` (band-pass, derivative pairing, RLS with forgetting on (34),
Ce_hat -> y through the calibration inverse) is nonlinear in its data, but for a displacement that
moves slowly against the 1 kHz probe its *tracking* of Ce is, to a good approximation, linear and
time-invariant:

    Ce_hat(z) = z^-n_lat (1 - lambda) / (1 - lambda z^-1) Ce(z)        at the acquisition rate,

a first-order low-pass whose pole is the forgetting factor lambda (exponentially weighted least
squares weighs the sample j steps back by lambda^j), behind a latency of n_lat samples: the
regression made at sample k pairs the period-mean current of period k-1, measured in period
k-2's capacitance (2 samples), and both signals pass the band-pass, whose group delay at the
probe frequency delays the modulation of the probe's amplitude by Ce (4.2 samples for the
default 0.5-2 kHz band-pass at 20 kHz).  n_lat = ceil(2 + group delay), rounded up so that the
model errs on the side of more delay.  Through the calibration inverse y = Ce^-1(Ce_hat) the same
transfer function holds from y to y_raw, scaled by Ce'_true(y) / Ce'_cal(y_raw) when the
calibration curve is not the truth.

The estimator's noise is measured, not modelled: :func:`measure_sensing_noise` runs the project's
own compiled chain (:func:`~.selfsensing.estimate_capacitance`) on synthetic measurements of a
static actuator with the spec's probe, amplifier lag, noise levels and seed, and returns the RMS
and the bias of y_raw - y.  ``tests/test_sensing_linear.py`` checks the transfer function above
against the compiled chain driven by a sinusoidally moving capacitance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from ..compiled import jit
from .selfsensing import RE_SCALE_KV_PER_UA_PER_KOHM, BandPass, design_bandpass, estimate_capacitance

REGRESSION_LATENCY_SAMPLES = 2
"""Samples between a capacitance and the regression that sees it (see the module notes)."""

NOISE_RECORD_S = 4.0
"""Length of the synthetic static record whose y_raw noise is measured (after the transient);
with the default forgetting (memory 200 samples) it holds about 400 independent noise samples,
so the RMS is known to about 4 % (1 / sqrt(2 x 400))."""

NOISE_TRANSIENT_MEMORIES = 20
"""Samples discarded at the start of the record, in RLS memories 1 / (1 - lambda)."""

NOISE_DC_V_FRACTION = 0.6
"""Actuation voltage of the static record, as a fraction of v_max (the probe's current, hence
the noise, does not depend on it; it only has to leave the probe unclipped)."""


def rls_latency_samples(bandpass: BandPass, probe_frequency_hz: float, rate_hz: float) -> int:
    """n_lat of the module notes: regression latency plus the band-pass group delay at the probe,
    rounded up (acquisition samples)."""
    b, a = signal.sos2tf(bandpass.sos)
    _, gd = signal.group_delay((b, a), w=[probe_frequency_hz], fs=rate_hz)
    return int(math.ceil(REGRESSION_LATENCY_SAMPLES + float(gd[0]) - 1e-9))


def rls_tracking_response(frequency_hz: np.ndarray, forgetting: float, latency_samples: int,
                          rate_hz: float) -> np.ndarray:
    """Frequency response of the tracking model Ce_hat / Ce at ``frequency_hz`` (complex)."""
    z = np.exp(2j * np.pi * np.asarray(frequency_hz, dtype=float) / rate_hz)
    return z ** (-latency_samples) * (1.0 - forgetting) / (1.0 - forgetting / z)


@jit()
def rc_mean_currents(v_kV, Ce_nF, Re_kohm, T_s):
    """Period-mean currents (uA) of the RC model (33) driven by ``v_kV`` at the samples.

    v is linear between samples; Ce and Re are frozen over each period at their value at its
    start; the charge is integrated exactly (exponential solution), the way the emulation
    integrates (33).  Returns i with i[k] = (q_k - q_k-1) / T (i[0] = 0, q_0 = Ce v_0).
    """
    n = v_kV.shape[0]
    i = np.zeros(n)
    q = Ce_nF[0] * v_kV[0]
    for k in range(1, n):
        ce = Ce_nF[k - 1]
        tau = Re_kohm[k - 1] * RE_SCALE_KV_PER_UA_PER_KOHM * ce
        e = math.exp(-T_s / tau)
        sv = (v_kV[k] - v_kV[k - 1]) / T_s
        qp0 = ce * (v_kV[k - 1] - sv * tau)
        qp1 = ce * (v_kV[k] - sv * tau)
        q_new = qp1 + (q - qp0) * e
        i[k] = (q_new - q) / T_s
        q = q_new
    return i


def probe_at_dea(probe_amplitude_V: float, probe_frequency_hz: float, amplifier_bandwidth_hz: float):
    """Amplitude (kV) and phase (rad) of the probe across the DEA behind the amplifier's
    first-order lag."""
    h = 1.0 / (1.0 + 1j * probe_frequency_hz / amplifier_bandwidth_hz)
    return probe_amplitude_V * 1e-3 * abs(h), float(np.angle(h))


def synthetic_measurements(Ce_nF: np.ndarray, Re_kohm: np.ndarray, v_dc_kV: float, probe_amplitude_kV: float,
                           probe_phase_rad: float, probe_frequency_hz: float, rate_hz: float):
    """Noise-free v (kV) and period-mean i (uA) of an actuator whose Ce and Re follow the given
    sequences (one value per acquisition sample)."""
    n = Ce_nF.size
    t = np.arange(n) / rate_hz
    v = v_dc_kV + probe_amplitude_kV * np.sin(2.0 * np.pi * probe_frequency_hz * t + probe_phase_rad)
    i = rc_mean_currents(v, np.ascontiguousarray(Ce_nF, dtype=float), np.ascontiguousarray(Re_kohm, dtype=float),
                         1.0 / rate_hz)
    return v, i


def stationary_rls_start(Ce_nF: float, Re_kohm: float, probe_amplitude_kV: float, probe_frequency_hz: float,
                         forgetting: float) -> tuple[np.ndarray, np.ndarray]:
    """theta0 = [Re, 1/Ce] and the stationary covariance (1 - lambda) E[phi phi^T]^-1 of the probe alone."""
    w_p = 2.0 * math.pi * probe_frequency_hz
    I_p = Ce_nF * w_p * probe_amplitude_kV
    phi_rms = np.array([RE_SCALE_KV_PER_UA_PER_KOHM * I_p * w_p, I_p]) / math.sqrt(2.0)
    n_mem = 1.0 / (1.0 - forgetting) if forgetting < 1.0 else 1000.0
    return np.array([Re_kohm, 1.0 / Ce_nF]), np.diag(1.0 / (phi_rms**2 * n_mem))


@dataclass(frozen=True)
class SensingNoise:
    """Measured noise of y_raw = Ce^-1(Ce_hat) for a static actuator (axis 0 = y point).

    Attributes
    ----------
    y_mm : (n,)
    rms_mm : (n,)
        RMS of y_raw - mean(y_raw), mm.
    bias_mm : (n,)
        mean(y_raw) - y, mm (the estimator's static bias).
    lag1_correlation : (n,)
        Sample autocorrelation of the noise at one acquisition sample (the first-order model
        predicts the forgetting factor).
    """

    y_mm: np.ndarray
    rms_mm: np.ndarray
    bias_mm: np.ndarray
    lag1_correlation: np.ndarray

    def rms_at(self, y_mm) -> np.ndarray:
        """RMS interpolated (linearly, clamped at the ends) to ``y_mm``."""
        return np.interp(np.asarray(y_mm, dtype=float), self.y_mm, self.rms_mm)


def measure_sensing_noise(plant, y_mm: np.ndarray, sensing, rig, sim, v_max_kV: float) -> SensingNoise:
    """Run the compiled self-sensing chain on a static actuator at each ``y_mm`` with the spec's
    noise and seed; see the module notes.

    Parameters
    ----------
    plant : Plant
        Supplies Ce(y), Re(y) and dCe/dy (the calibration is the plant's own curve).
    y_mm : (n,)
    sensing, rig, sim : spec sections (probe, noise levels, band-pass, forgetting; amplifier
        bandwidth; acquisition rate and seed)
    v_max_kV : float
    """
    fs = float(sim.acquisition_rate_hz)
    lam = float(sensing.forgetting)
    n_mem = 1.0 / (1.0 - lam) if lam < 1.0 else 1000.0
    n0 = int(NOISE_TRANSIENT_MEMORIES * n_mem)
    n = n0 + int(NOISE_RECORD_S * fs)
    bp = design_bandpass(sensing.bandpass_low_hz, sensing.bandpass_high_hz, fs)
    A_p, ph_p = probe_at_dea(sensing.probe_amplitude_V, sensing.probe_frequency_hz, rig.amplifier_bandwidth_hz)
    rng = np.random.default_rng(sim.seed)
    noise_v = rng.standard_normal(n) * (sensing.noise_v_V * 1e-3)  # V -> kV, the order the emulation draws
    noise_i = rng.standard_normal(n) * sensing.noise_i_uA
    y_mm = np.atleast_1d(np.asarray(y_mm, dtype=float))
    rms, bias, rho = (np.empty(y_mm.size) for _ in range(3))
    for j, y in enumerate(y_mm):
        Ce = float(plant.Ce_nF(np.array([y]))[0])
        Re = float(plant.Re_kohm(np.array([y]))[0])
        dCe = float(plant.dCe_dy(np.array([y]))[0])
        v, i = synthetic_measurements(np.full(n, Ce), np.full(n, Re), NOISE_DC_V_FRACTION * v_max_kV, A_p, ph_p,
                                      sensing.probe_frequency_hz, fs)
        theta0, P0 = stationary_rls_start(Ce, Re, A_p, sensing.probe_frequency_hz, lam)
        _, Ce_hat = estimate_capacitance(v + noise_v, i + noise_i, fs, bp, lam, theta0, P0)
        e = (Ce_hat[n0:] - Ce) / dCe  # y_raw - y, linearised calibration inverse
        m = float(e.mean())
        d = e - m
        rms[j] = float(np.sqrt(np.mean(d**2)))
        bias[j] = m
        rho[j] = float(np.mean(d[1:] * d[:-1]) / np.mean(d**2))
    return SensingNoise(y_mm, rms, bias, rho)
