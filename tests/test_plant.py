"""Plant (3)-(7): the quasi-LPV form against the physical right-hand side, statics, identified path."""

from __future__ import annotations

import numpy as np
import pytest

from dea_ic_cli.model import statics
from dea_ic_cli.model.plant import IdentifiedPlant, fit_identified

ROUNDING_REL = 1e-12
"""(3) with the secant coefficients is algebraically exact: only rounding separates the two."""

REFERENCE_TOL_MM = 0.01
"""reference-plant.md quotes its statics to 0.01 mm ('seen with an independent script')."""


def test_quasi_lpv_equals_nonlinear_rhs(plant, rng):
    n = 2000
    x = np.column_stack([rng.uniform(0.2, 6.0, n), rng.uniform(-500, 500, n), rng.uniform(-0.1, 0.6, n)])
    f = rng.uniform(-0.1, 0.2, n)
    u = rng.uniform(0, 6.25, n)
    lpv = plant.rhs(x, f, u)
    phys = plant.nonlinear_rhs(x, f, u)
    scale = np.abs(phys).max(axis=0)
    assert np.max(np.abs(lpv - phys) / scale) < ROUNDING_REL


def test_matrices_have_the_structure_of_4_to_7(plant):
    A = plant.A(np.array([1.0, 3.0]))
    assert A.shape == (2, 3, 3)
    assert np.all(A[:, 0] == [0, 1, 0]) and np.all(A[:, 2, 1] == 0)
    assert np.allclose(plant.B_f, [0, -1000 / 2.05e-3, 0])  # (5): -1/m in mm/s^2 per N
    assert np.all(plant.B_u(np.array([2.0]))[0, [0, 2]] == 0)
    assert np.all(plant.C == [1, 0, 0])


def test_statics_match_reference_plant_md(plant):
    eq = statics.equilibria(plant, 0.0, 0.0, (0.05, 6.0))
    assert [round(e.y_mm, 2) for e in eq] == pytest.approx([1.11, 2.50, 3.68], abs=REFERENCE_TOL_MM)
    assert [e.stable for e in eq] == [True, False, True]
    (band0,) = statics.unstable_band(plant, 0.0, (0.05, 6.0))
    (band25,) = statics.unstable_band(plant, 2.5, (0.05, 6.0))
    assert band0 == pytest.approx((1.66, 3.17), abs=REFERENCE_TOL_MM)
    assert band25 == pytest.approx((1.29, 3.59), abs=REFERENCE_TOL_MM)
    # bistable at f = 0 below ~1.27 kV, monostable above (reference-plant.md)
    assert len(statics.equilibria(plant, 0.0, 1.25, (0.05, 6.0))) == 3
    assert len(statics.equilibria(plant, 0.0, 1.30, (0.05, 6.0))) == 1


def test_capacitance_values(plant):
    # about 112 pF flat and 235 pF at 5 mm (reference-plant.md)
    assert plant.Ce_nF(np.array([0.0, 5.0])) * 1e3 == pytest.approx([111.7, 235.4], abs=0.1)
    # (u/2) dCe/dy equals beta(y) u: the electrostatic force of reference-plant.md
    y = np.linspace(0.5, 5, 10)
    assert np.allclose(0.5 * plant.dCe_dy(y), plant.beta(y), rtol=1e-7)


def test_static_curve_is_equation_1(plant):
    y = np.linspace(0.3, 5.5, 50)
    for v in (0.0, 1.0, 2.5):
        assert np.allclose(plant.f_eq(y, v), plant.F_b(y) - plant.F_el(y) + plant.beta(y) * v**2, rtol=1e-12, atol=1e-15)


def test_identified_plant_follows_the_same_path(plant):
    ident = fit_identified(plant, 0.5, 5.0, degree=10)
    assert isinstance(ident, IdentifiedPlant)
    y = np.linspace(0.6, 4.9, 40)
    # a degree-10 fit of the secant a21 ~ 1/y over 0.5-5 mm: static force within 1 mN
    # (2 % of the 0.05 N forces of the experiments; measured 0.51 mN)
    assert np.max(np.abs(ident.f_eq(y, 2.0) - plant.f_eq(y, 2.0))) < 1e-3
    assert ident.A(y).shape == plant.A(y).shape
