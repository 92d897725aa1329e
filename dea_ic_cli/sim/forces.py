"""Reference force f(t) applied by Linear Actuator 2 (compressive positive, N)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import SpecError
from ..spec import ForceSpec, read_force_csv


def force_reference(force: ForceSpec, t_s: np.ndarray, base_dir: Path | None = None) -> np.ndarray:
    """Reference force at times ``t_s``.

    Parameters
    ----------
    force : ForceSpec
        ``kind`` selects the waveform:

        - ``sine``: mean_N + amplitude_N sin(2 pi frequency_hz t + phase_deg);
        - ``am_square``: a square carrier of period carrier_period_s, at low_N for the first half of
          each period and at a pulse level for the second half; the pulse level is
          low_N + (high_N - low_N) e(t_p) with the raised-cosine envelope
          e(t) = (1 - cos(2 pi t / envelope_period_s)) / 2 sampled at the pulse start t_p and held
          (it reaches high_N where e = 1, at t = envelope_period_s / 2 + k envelope_period_s);
        - ``steps``: the values of ``points`` held from each time on (the first value before it);
        - ``ramp``: linear interpolation between ``points``, held constant outside them;
        - ``csv``: a file with a header row and columns time_s, force_N (strictly increasing times),
          linearly interpolated and held outside its time range.
    t_s : (n,)
        Sample times, s.
    base_dir : Path, optional
        Directory that a relative ``force.path`` is resolved against (the spec's folder).

    Returns
    -------
    (n,) array of forces in N.
    """
    return ForceReference(force, base_dir)(t_s)


class ForceReference:
    """The reference force of a :class:`ForceSpec` as a function of time, for evaluation in chunks.

    The waveform is a pointwise function of t (see :func:`force_reference`), so evaluating it on
    consecutive pieces of a time grid gives the same values as on the whole grid.  A CSV file is
    read (and checked) once, when the object is made.

    Parameters
    ----------
    force : ForceSpec
    base_dir : Path, optional
        Directory that a relative ``force.path`` is resolved against.
    """

    def __init__(self, force: ForceSpec, base_dir: Path | None = None):
        if force.kind not in ("sine", "am_square", "steps", "ramp", "csv"):
            raise SpecError(f"force.kind: {force.kind!r} is not one of sine, am_square, steps, ramp, csv")
        self.force = force
        self._csv = read_force_csv(force.path, base_dir) if force.kind == "csv" else None

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        """Forces (N) at the times ``t_s`` (s), shape of ``t_s``."""
        force = self.force
        t = np.asarray(t_s, dtype=float)
        if force.kind == "sine":
            return force.mean_N + force.amplitude_N * np.sin(2.0 * math.pi * force.frequency_hz * t
                                                              + math.radians(force.phase_deg))
        if force.kind == "am_square":
            Tc = force.carrier_period_s
            n_period = np.floor(t / Tc)
            pulse_on = (t - n_period * Tc) >= 0.5 * Tc
            t_pulse = n_period * Tc + 0.5 * Tc
            env = 0.5 * (1.0 - np.cos(2.0 * math.pi * t_pulse / force.envelope_period_s))
            return np.where(pulse_on, force.low_N + (force.high_N - force.low_N) * env, force.low_N)
        if force.kind in ("steps", "ramp"):
            pts = np.array(force.points, dtype=float).reshape(-1, 2)
            if force.kind == "ramp":
                return np.interp(t, pts[:, 0], pts[:, 1])
            idx = np.searchsorted(pts[:, 0], t, side="right") - 1
            return pts[np.clip(idx, 0, None), 1]
        assert self._csv is not None  # kind == 'csv', read in __init__
        tt, ff = self._csv
        return np.interp(t, tt, ff)
