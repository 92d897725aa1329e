"""Frozen closed-loop frequency responses kept with a design (design.frequency).

Oracles: the peak of |T_fz(j omega)| cannot exceed the H-infinity norm computed by the
verification's Hamiltonian iteration at the same y, and with 50 points per decade it lies close
to it; integral action makes the static stiffness equal k*(y) (Table I: A_s = 0); the desired
stiffness of (10) is |k* - m* omega^2 + j b* omega| in closed form.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DESIGNED_SPEC

from dea_ic_cli.design.frequency import frozen_frequency_response
from dea_ic_cli.design.norms import hinf_norm_batch
from dea_ic_cli.model.augmented import build_augmented
from dea_ic_cli.model.build import plant_from_spec, profile_from_spec, shaping_from_spec
from dea_ic_cli.spec import parse_spec

PEAK_SAMPLING_REL = 0.02
"""The sampled peak may fall short of the true H-inf norm by the curvature between two of the
~50-per-decade frequencies: about 1 % for the lightly damped peaks of these loops; 2 % allowed."""
HINF_ABOVE_REL = 1e-6
"""A sampled |T_fz| never exceeds the norm, up to the norm's own relative tolerance."""
STATIC_STIFFNESS_REL = 1e-2
"""At the lowest frequency (1.5 decades below the slowest pole) the integrator has not fully
taken over: the stiffness is within 1 % of k*."""


def _model(text):
    s = parse_spec(text).spec
    return plant_from_spec(s.plant), profile_from_spec(s.profile), shaping_from_spec(s.shaping)


def test_tfz_peak_is_the_hinf_norm_and_static_stiffness_is_k_star(designed):
    ls, d, _ = designed
    plant, profile, shaping = _model(DESIGNED_SPEC)
    fr = d.frequency
    assert fr is not None and fr.T_fz_mag.shape == (fr.y_mm.size, fr.omega_rad_per_s.size)
    assert fr.y_mm[0] == d.y_domain_mm[0] and fr.y_mm[-1] == d.y_domain_mm[1]
    aug = build_augmented(plant, profile, shaping, fr.y_mm)
    hinf = hinf_norm_batch(*aug.closed_loop(d.K))
    peak = fr.T_fz_mag.max(axis=1)
    assert np.all(peak <= hinf * (1 + HINF_ABOVE_REL))
    assert np.all(peak >= hinf * (1 - PEAK_SAMPLING_REL))
    assert np.all(peak <= d.lam)  # the bound (24) the design certifies
    np.testing.assert_allclose(fr.stiffness_N_per_mm[:, 0], profile.k_star(fr.y_mm), rtol=STATIC_STIFFNESS_REL)
    np.testing.assert_allclose(fr.desired_stiffness_N_per_mm, 0.013)  # a linear spring at every frequency


def test_desired_stiffness_of_the_mass_spring_damper_is_closed_form():
    text = ("profile: {kind: msd, k_star_N_per_mm: 0.1, tau_s: 2.0, delta: 0.7}\n"
            "shaping: {omega_k_rad_per_s: 1.5}\ndesign: {y_min_mm: 1.0, y_max_mm: 4.0}\n")
    plant, profile, shaping = _model(text)
    K = np.array([20.0, 0.0, 0.0, -3.0, 0.05])  # any gain: the desired response does not depend on it
    fr = frozen_frequency_response(plant, profile, shaping, K, (1.0, 4.0))
    w = fr.omega_rad_per_s
    m, b, k = profile.m_star_N_s2_per_mm, profile.b_star_N_s_per_mm, profile.k_star_N_per_mm
    np.testing.assert_allclose(fr.desired_stiffness_N_per_mm, np.abs(k - m * w**2 + 1j * b * w)[None, :].repeat(5, 0),
                               rtol=1e-10)


@pytest.mark.parametrize("status_text", ["designed", "infeasible"])
def test_frequency_exists_exactly_when_there_is_a_gain(designed, infeasible, status_text):
    d = (designed if status_text == "designed" else infeasible)[1]
    assert (d.frequency is not None) == (d.gain is not None)
