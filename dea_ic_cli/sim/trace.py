"""Named results of a simulation run: the time traces and the metrics computed from them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# name -> (unit, description); the order is the storage order.
SIGNALS: dict[str, tuple[str, str]] = {
    "f_ref": ("N", "reference force"),
    "f_meas": ("N", "measured force (load cell in rig mode, the reference in ideal mode)"),
    "f_dea": ("N", "force acting on the DEA spacer"),
    "y": ("mm", "true displacement"),
    "y_hat": ("mm", "self-sensed displacement (true displacement in ideal mode)"),
    "y_star": ("mm", "desired displacement y* of the profile (8)"),
    "e_i": ("mm", "interaction error y - y* (11) as seen by the controller"),
    "e_i_true": ("mm", "interaction error from the true displacement and the force on the DEA"),
    "x2": ("mm/s", "true velocity"),
    "x2_hat": ("mm/s", "velocity used by the controller"),
    "x3": ("-", "viscoelastic strain (plant state)"),
    "x_s": ("mm s", "shaping-filter state (12)"),
    "x_i1": ("mm", "profile state 1 of (10) (zero for static profiles)"),
    "x_i2": ("mm/s", "profile state 2 of (10) (zero for static profiles)"),
    "u": ("kV^2", "commanded u = v^2 after saturation"),
    "u_raw": ("kV^2", "u = -K x_m before saturation (18)"),
    "v_cmd": ("kV", "commanded voltage sqrt(u)"),
    "v_dea": ("kV", "voltage across the DEA (amplifier output incl. probe)"),
    "i_dea": ("uA", "current into the DEA, mean over each acquisition period (0 in ideal mode)"),
    "Ce_hat": ("nF", "RLS estimate of Ce (34)"),
    "Re_hat": ("kOhm", "RLS estimate of Re (34)"),
    "saturated": ("-", "1 where u was clamped to [u_min, u_max] (held between control samples)"),
    "v_in": ("kV", "commanded amplifier input: actuation + probe, clamped to [0, v_max]"),
    "x_act": ("mm", "tip position of Linear Actuator 2 (rig mode; y in ideal mode)"),
    "F_motor": ("N", "motor force of Linear Actuator 2 (rig mode; the reference in ideal mode)"),
}


@dataclass(frozen=True)
class Trace:
    """Time traces of one run (mode 'ideal' or 'rig').

    Attributes
    ----------
    mode : str
    time_s : (n,)
        Sample times (acquisition rate, or every ``decimate``-th sample).
    signals : dict name -> (n,) array
        Keys of :data:`SIGNALS`; units in ``SIGNALS[name][0]``.
    status : {'completed', 'diverged', 'left_domain'}
    message : str
        Why the run stopped early ('' when completed).
    rates_hz : dict
        'acquisition', 'control', 'force_loop', 'plant' (integration) rates.
    decimate : int
    scheme : str
        One-line statement of the discretisation used.
    wall_s : float
        Wall-clock seconds of the run (kernel only).
    """

    mode: str
    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    status: str = "completed"
    message: str = ""
    rates_hz: dict[str, float] = field(default_factory=dict)
    decimate: int = 1
    scheme: str = ""
    wall_s: float = 0.0

    @property
    def units(self) -> dict[str, str]:
        return {k: SIGNALS[k][0] for k in self.signals}


@dataclass(frozen=True)
class Metrics:
    """Figures of merit of one run, computed after ``warmup_s``.

    Attributes
    ----------
    rms_e_i_mm, peak_e_i_mm : float
        Interaction error (true displacement vs desired profile under the force on the DEA).
    settling_times_s : tuple of float
        Per force step (changes larger than a threshold), time until |e_i| stays within the band;
        nan if it never settles before the next step.
    settling_band_mm : float
    sensing_rms_mm : float
        RMS of y_hat - y (0 in ideal mode).
    stroke_mm : float
        Peak-to-peak true displacement after warm-up.
    saturation_share : float
        Fraction of control samples with u clamped.
    peak_v_kV : float
        Largest commanded voltage (never above v_max).
    in_domain : bool
        Whether y stayed inside the design domain after warm-up.
    """

    rms_e_i_mm: float
    peak_e_i_mm: float
    settling_times_s: tuple[float, ...]
    settling_band_mm: float
    sensing_rms_mm: float
    stroke_mm: float
    saturation_share: float
    peak_v_kV: float
    in_domain: bool
    warmup_s: float
