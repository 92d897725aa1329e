"""The loop certificate: sampled-data and rig loop models against closed forms, the batched norms
against their scalar references, and the checks against the emulation they certify."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import expm, solve_discrete_lyapunov

from dea_ic_cli.design import norms
from dea_ic_cli.design.checks import Kind, Scope, find
from dea_ic_cli.design.loop import RIG, SAMPLED, LoopSettings, build_loop, decay_rates, expm_batch
from dea_ic_cli.design.synthesis import design_from_spec, model_from_spec
from dea_ic_cli.model.plant import IdentifiedPlant
from dea_ic_cli.model.profiles import Profile
from dea_ic_cli.model.shaping import ShapingFilter
from dea_ic_cli.sim.runner import compute_metrics, simulate
from dea_ic_cli.spec import load_spec, parse_spec

SPECS = Path(__file__).resolve().parents[1] / "specs"

POLE_TOL = 1e-9
"""The lifted loop composes exact ZOH maps (Taylor series to 2e-23 after scaling) over 4 ticks:
its eigenvalues agree with the hand-derived ones to rounding."""

NORM_REL_TOL = 1e-5
"""The Hamiltonian iterations stop at 1e-6 relative; 1e-5 leaves room for the references' own."""


def _spec(base: str, **sections) -> object:
    """A shipped spec with some sections updated (mapping merge, one level deep)."""
    data = yaml.safe_load((SPECS / f"{base}.yaml").read_text())
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return parse_spec(yaml.safe_dump(data, sort_keys=False))


# ---------------------------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------------------------
def _scalar_plant(a_per_s: float, b: float) -> IdentifiedPlant:
    """dx2/dt = a x2 + b u, x1' = x2, x3' = -x3 (decoupled): the x2 loop is scalar."""
    return IdentifiedPlant(m_g=2.0, a21_coef=(0.0,), a22_coef=(a_per_s,), a23_coef=(0.0,), a31_coef=(0.0,),
                           a33_coef=(-1.0,), b21_coef=(b,), Ce_nF_coef=(0.1,), Re_kohm_coef=(20.0,))


@pytest.mark.parametrize("delay", [0, 1])
def test_scalar_loop_has_its_closed_form_discrete_pole(delay):
    """u = -k x2 at the control period Tc with ZOH: x2+ = e x2 + g u, e = exp(a Tc), g = b (e - 1)/a.
    Without delay the pole is e - g k; with one period of delay z^2 - e z + g k = 0.  The
    integrators x_s, x1 stay at z = 1 and x3 at exp(-Tc); the held u, rewritten every period, adds
    z = 0."""
    a, b, k = -40.0, 2000.0, 0.3
    settings = LoopSettings.from_spec(parse_spec(f"simulation: {{control_delay_samples: {delay}}}").spec)
    Tc = settings.Tc_s
    lm = build_loop(_scalar_plant(a, b), _scalar_plant(a, b), Profile("linear", 0.05, 2.9), ShapingFilter(15.0, 2.0),
                    np.array([0.0, 0.0, k]), np.array([2.0]), settings, loop=SAMPLED, amplifier=False)
    e = math.exp(a * Tc)
    g = b * (e - 1.0) / a
    loop_poles = [e - g * k] if delay == 0 else list(np.roots([1.0, -e, g * k]))
    expected = np.sort_complex(np.array(loop_poles + [1.0, 1.0, math.exp(-Tc), 0.0], dtype=complex))
    got = np.sort_complex(np.linalg.eigvals(lm.A[0]))
    assert got.size == expected.size
    np.testing.assert_allclose(got, expected, atol=POLE_TOL)
    # the certificate's decay rate is ln|z| / Tc of the slowest mode: here the integrators (z = 1)
    dec, rad = decay_rates(lm)
    assert rad[0] == pytest.approx(1.0, abs=POLE_TOL) and abs(dec[0]) < 1e-5


def test_a_very_fast_amplifier_is_almost_no_amplifier():
    """The amplifier lag enters through the kernel's mean of v^2 over linearly interpolated
    substeps; at 1e8 Hz only that interpolation is left (the old voltage for half a substep,
    tau = T / (2 plant_substeps) = 6.25 us, 3 % of the control period), which moves the poles with
    |z| > 0.5 by 1.1e-4 on this spec (measured); 1e-3 flags a change of the model ten times that."""
    loaded = _spec("fig8c")
    plant, profile, shaping = model_from_spec(loaded)
    K = np.array([238.0, 10.3, 0.055])
    y = np.linspace(2.2, 3.2, 5)
    st = LoopSettings.from_spec(loaded.spec)
    ideal = build_loop(plant, plant, profile, shaping, K, y, st, loop=SAMPLED, amplifier=False)
    fast = build_loop(plant, plant, profile, shaping, K, y, dataclasses.replace(st, amplifier_bandwidth_hz=1e8),
                      loop=SAMPLED, amplifier=True)
    ev_i = np.sort_complex(np.linalg.eigvals(ideal.A))
    ev_f = np.sort_complex(np.linalg.eigvals(fast.A))
    slow_i = [e[np.abs(e) > 0.5] for e in ev_i]
    slow_f = [e[np.abs(e) > 0.5] for e in ev_f]
    for a, b in zip(slow_f, slow_i):
        np.testing.assert_allclose(a, b, atol=1e-3)
    real = build_loop(plant, plant, profile, shaping, K, y, st, loop=SAMPLED, amplifier=True)  # 1 kHz
    assert np.abs(np.abs(np.linalg.eigvals(real.A)).max(axis=1) - np.abs(ev_i).max(axis=1)).max() < 1e-4


def test_loop_settings_read_the_keys_the_emulation_reads():
    s = parse_spec("simulation: {control_rate_hz: 2500, control_delay_samples: 3, plant_substeps: 8}\n"
                   "rig: {amplifier_bandwidth_hz: 700, force_kp: 2}\nsensing: {forgetting: 0.99, observer_hz: 30}").spec
    st = LoopSettings.from_spec(s)
    assert (st.ctrl_div, st.control_delay_samples, st.plant_substeps) == (8, 3, 8)
    assert (st.amplifier_bandwidth_hz, st.force_kp, st.forgetting, st.observer_hz) == (700.0, 2.0, 0.99, 30.0)
    from dea_ic_cli.sim import setup

    assert st.observer_damping == setup.OBSERVER_DAMPING
    assert st.load_cell_damping_ratio == setup.LOAD_CELL_DAMPING_RATIO
    assert st.period_ticks(RIG) == math.lcm(8, 10) and st.period_ticks(SAMPLED) == 8


# ---------------------------------------------------------------------------------------------
# Batched norms and matrix functions against their references
# ---------------------------------------------------------------------------------------------
def test_batched_hinf_matches_the_scalar_iteration(rng):
    M, n = 25, 6
    A = rng.normal(size=(M, n, n)) - 4.0 * np.eye(n)
    B, C, D = rng.normal(size=(M, n, 2)), rng.normal(size=(M, 3, n)), 0.1 * rng.normal(size=(M, 3, 2))
    batch = norms.hinf_norm_batch(A, B, C, D)
    ref = np.array([norms.hinf_norm(A[j], B[j], C[j], D[j]) for j in range(M)])
    np.testing.assert_array_equal(np.isfinite(batch), np.isfinite(ref))
    ok = np.isfinite(ref)
    np.testing.assert_allclose(batch[ok], ref[ok], rtol=NORM_REL_TOL)
    for j in np.flatnonzero(ok)[:5]:  # the one-eigenvalue test decides at the norm
        sl = slice(j, j + 1)
        assert norms.hinf_below_batch(A[sl], B[sl], C[sl], D[sl], ref[j] * (1 + 1e-4))[0]
        assert not norms.hinf_below_batch(A[sl], B[sl], C[sl], D[sl], ref[j] * (1 - 1e-4))[0]


def test_batched_hinf_of_resonances_brackets_the_closed_form_peak():
    """w0^2 / (s^2 + 2 zeta w0 s + w0^2) peaks at 1 / (2 zeta sqrt(1 - zeta^2)) (zeta < 1/sqrt 2):
    the norm is an upper bound within 2 HINF_REL_TOL of it, and the golden-section search of the
    crossing interval (its lower bounds) never exceeds it."""
    zeta = np.array([0.002, 0.01, 0.05, 0.2, 0.5, 0.7])
    w0 = np.array([3.0, 40.0, 1e3, 0.5, 7.0, 2e4])
    M = zeta.size
    A = np.zeros((M, 2, 2))
    A[:, 0, 1] = 1.0
    A[:, 1, 0], A[:, 1, 1] = -w0**2, -2.0 * zeta * w0
    B = np.zeros((M, 2))
    B[:, 1] = w0**2
    C = np.zeros((M, 2))
    C[:, 0] = 1.0
    peak = 1.0 / (2.0 * zeta * np.sqrt(1.0 - zeta**2))
    h = norms.hinf_norm_batch(A, B, C, np.zeros(M))
    assert np.all(h >= peak * (1.0 - 1e-12))
    assert np.all(h <= peak * (1.0 + 2.0 * norms.HINF_REL_TOL + 1e-12))
    Am, Bm, Cm, Dm = norms._as_mimo(A, B, C, np.zeros(M))
    lb = norms._golden_peak(Am, Bm, Cm, Dm, 0.5 * w0, 1.5 * w0)
    assert np.all(lb <= peak * (1.0 + 1e-12))
    np.testing.assert_allclose(lb, peak, rtol=0.05)  # a bracket of +-50 % around the resonance


def test_discrete_hinf_through_the_bilinear_map_matches_a_unit_circle_sweep(rng):
    M, n, T = 10, 5, 1e-3
    Ad = rng.normal(size=(M, n, n))
    Ad /= 1.05 * np.abs(np.linalg.eigvals(Ad)).max(axis=1)[:, None, None]
    Bd, Cd, Dd = rng.normal(size=(M, n)), rng.normal(size=(M, n)), 0.1 * rng.normal(size=M)
    h = norms.hinf_norm_batch(*norms.bilinear_to_continuous(Ad, Bd, Cd, Dd, T))
    z = np.exp(1j * np.linspace(0.0, np.pi, 100001))
    for j in range(M):
        G = np.array([Cd[j] @ np.linalg.solve(zz * np.eye(n) - Ad[j], Bd[j]) + Dd[j] for zz in z[::50]])
        sweep = np.abs(G).max()
        assert h[j] >= sweep * (1 - NORM_REL_TOL)
        assert h[j] == pytest.approx(sweep, rel=2e-3)  # 2001 points on the half circle


def test_gramian_and_expm_match_scipy(rng):
    M, n = 8, 7
    A = rng.normal(size=(M, n, n))
    A /= 1.02 * np.abs(np.linalg.eigvals(A)).max(axis=1)[:, None, None]
    B = rng.normal(size=(M, n, 2))
    Q = B @ np.swapaxes(B, 1, 2)
    X = norms.discrete_gramian_batch(A, Q)
    for j in range(M):
        ref = solve_discrete_lyapunov(A[j], Q[j])
        np.testing.assert_allclose(X[j], ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    S = rng.normal(size=(M, n, n)) * np.array([1e-3, 1.0, 30.0, 0.1, 5.0, 2.0, 1.0, 0.5])[:, None, None]
    E, R = expm_batch(S), expm(S)
    assert np.max(np.abs(E - R) / np.abs(R).max(axis=(1, 2), keepdims=True)) < 1e-11


CHUNK_REL_TOL = 1e-9
"""The loops of a chunk are those of the whole grid point by point; only the batched matrix
exponential's scaling (chosen per batch) may differ, which changes rounding (1e-15 relative),
amplified to about 1e-11 in ln|z| / T near |z| = 1."""


def _nearest_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from an entry of a to the nearest entry of b, and back (set distance)."""
    d = np.abs(a[:, None] - b[None, :])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def test_gramian_of_a_batch_with_slow_fast_and_unstable_systems(rng):
    """Systems that stop summing at different squarings (spectral radii 0.2 to 0.999) keep their own
    sums; unstable ones are NaN."""
    M, n = 12, 5
    A = rng.normal(size=(M, n, n))
    radius = np.array([0.2, 0.5, 0.9, 0.99, 0.999, 1.2, 0.3, 0.95, 1.01, 0.6, 0.999, 0.1])
    A *= (radius / np.abs(np.linalg.eigvals(A)).max(axis=1))[:, None, None]
    B = rng.normal(size=(M, n, 3))
    Q = B @ np.swapaxes(B, 1, 2)
    X = norms.discrete_gramian_batch(A, Q)
    for j in range(M):
        if radius[j] >= 1.0:
            assert np.isnan(X[j]).all()
        else:
            ref = solve_discrete_lyapunov(A[j], Q[j])
            np.testing.assert_allclose(X[j], ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())


def test_block_eigenvalues_are_the_eigenvalues_of_the_whole_matrix(rng):
    M, n = 20, 11
    A = rng.normal(size=(M, n, n))
    A[:, :4, 4:] = 0.0  # a block of 4 that the others do not feed
    A[:, 4:8, 8:] = 0.0
    A[:, 6, :] = 0.0  # a state the period overwrites with nothing: its own block, eigenvalue A[6, 6] = 0
    A[:, 9, :] = 0.0
    A[:, 9, 9] = rng.normal(size=M)  # a state that only keeps itself
    perm = rng.permutation(n)
    A = A[:, perm][:, :, perm]
    blocks, ref = norms.block_eigvals(A), np.linalg.eigvals(A)
    assert blocks.shape == (M, n)
    for j in range(M):
        assert _nearest_gap(blocks[j], ref[j]) < 1e-10 * max(1.0, np.abs(ref[j]).max())
    dense = rng.normal(size=(M, n, n))  # irreducible: one block, the plain eigenvalues
    np.testing.assert_array_equal(norms.block_eigvals(dense), np.linalg.eigvals(dense))


def test_sigma_evaluates_the_finite_frequencies_and_keeps_nan_elsewhere(rng):
    M, n = 6, 5
    A = rng.normal(size=(M, n, n)) - 3.0 * np.eye(n)
    B, C, D = rng.normal(size=(M, n, 2)), rng.normal(size=(M, 3, n)), rng.normal(size=(M, 3, 2))
    w = np.abs(rng.normal(size=(M, 4))) * 10.0
    w[rng.random(size=w.shape) < 0.4] = np.nan
    s = norms._sigma(A, B, C, D, w)
    for j, k in np.ndindex(*w.shape):
        if np.isnan(w[j, k]):
            assert np.isnan(s[j, k])
        else:
            G = C[j] @ np.linalg.solve(1j * w[j, k] * np.eye(n) - A[j], B[j]) + D[j]
            assert s[j, k] == pytest.approx(np.linalg.svd(G, compute_uv=False)[0], rel=1e-12)


def test_program_updates_equal_the_dense_products(rng):
    """The sparse row combinations of the composed map against the plain batched products."""
    from dea_ic_cli.design.loop import _Program

    M, n, m = 5, 7, 4
    prog = _Program(M, n, m)
    prog.H[:] = rng.normal(size=prog.H.shape)
    F0, G0 = prog.F.copy(), prog.G.copy()
    rows, a_all, b_all = {}, np.zeros((M, n, n)), np.zeros((M, n, m))
    for r, cols in ((1, [0]), (2, [1]), (4, [0, 2, 4, 6]), (0, [1, 2, 3])):  # a shift, a self-read, general
        a, b = prog.rows()
        a[:, cols] = rng.normal(size=(M, len(cols)))
        a[0, cols[0]] = 0.0  # a coefficient zero at one point only
        if r == 4:
            b[:, 1] = rng.normal(size=M)
        rows[r] = (a, b)
        a_all[:, r], b_all[:, r] = a, b
    keep = [r for r in range(n) if r not in rows]
    a_all[:, keep, keep] = 1.0
    c = rng.normal(size=(M, n))
    C0, D0 = prog.output(c)
    np.testing.assert_allclose(C0, np.einsum("mn,mnk->mk", c, F0), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(D0, np.einsum("mn,mnk->mk", c, G0), rtol=1e-13, atol=1e-13)
    prog.update(rows)
    np.testing.assert_allclose(prog.F, a_all @ F0, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(prog.G, a_all @ G0 + b_all, rtol=1e-13, atol=1e-13)


def test_a_transition_only_loop_has_the_transition_of_the_full_one(designed):
    ls, d, _ = designed
    s = ls.spec
    plant, profile, shaping = model_from_spec(ls)
    st = LoopSettings.from_spec(s)
    y = np.linspace(d.y_grid_mm[0], d.y_grid_mm[-1], 9)
    for sensed in (True, False):
        full = build_loop(plant, plant, profile, shaping, d.K, y, st, loop=RIG, sensed=sensed)
        bare = build_loop(plant, plant, profile, shaping, d.K, y, st, loop=RIG, sensed=sensed, transition_only=True)
        np.testing.assert_array_equal(bare.A, full.A)
        assert bare.B.shape == (y.size, full.n, 0) and bare.C_u.shape == (y.size, 0, full.n)
        np.testing.assert_array_equal(decay_rates(bare)[0], decay_rates(full)[0])


def test_the_loop_metrics_do_not_depend_on_how_the_grid_is_chunked(designed, monkeypatch):
    from dea_ic_cli.design import verify as V

    ls, d, _ = designed
    spec = ls.spec
    plant, profile, shaping = model_from_spec(ls)
    y = d.y_grid_mm
    yd = np.linspace(y[0], y[-1], 37)
    setup = V.VerificationSetup.from_spec(spec, plant, profile, shaping, y, yd)
    truth = dataclasses.replace(plant, C10_MPa=plant.C10_MPa * 1.05)  # a calibration error as well
    for tr in (None, truth):
        whole = V.loop_metrics(setup, d.K, yd, truth=tr)
        monkeypatch.setattr(V, "CHUNK_POINTS", 8)
        assert len(V.point_chunks(yd.size)) == 5
        chunked = V.loop_metrics(setup, d.K, yd, truth=tr)
        monkeypatch.undo()
        for f in dataclasses.fields(whole):
            np.testing.assert_allclose(getattr(chunked, f.name), getattr(whole, f.name), rtol=CHUNK_REL_TOL,
                                       err_msg=f.name)


# ---------------------------------------------------------------------------------------------
# The checks against the emulation
# ---------------------------------------------------------------------------------------------
def _run(loaded, gain, mode):
    s = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    dom = (s.design.y_min_mm, s.design.y_max_mm)
    tr = simulate(plant, profile, shaping, gain, s.v_max_kV, s.force, s.simulation, s.sensing, s.rig, mode, dom)
    noise = s.rig.load_cell_noise_mN * 1e-3 if mode == "rig" else 0.0
    return tr, compute_metrics(tr, profile, dom, s.simulation.warmup_s, noise)


def _check(design, kind):
    return find(design.verification.checks, kind)


@pytest.mark.slow
def test_a_loop_too_slow_for_its_sampling_fails_the_sampled_check_and_leaves_the_domain():
    """fig8d's controller sampled at 400 Hz: the sampled-data check fails (ideal feedback) while the
    rig loop, damped by Linear Actuator 2 through the load cell, passes; the emulation agrees on
    both: the ideal run leaves the domain, the rig run completes.  At the shipped 5 kHz both pass
    and both runs complete.  (The continuous formulation: what is tested is the check; the
    re-design that formulation auto adds is tested in tests/test_synthesis_aware.py.)"""
    slow = _spec("fig8d", design={"formulation": "continuous"}, simulation={"control_rate_hz": 400, "duration_s": 6})
    d = design_from_spec(slow)
    assert d.status == "verification_failed" and d.K is None and d.K_candidate is not None
    assert not _check(d, Kind.SAMPLED_DECAY).passed
    assert _check(d, Kind.RIG_DECAY).passed
    assert "too fast for control at 400 Hz" in d.advice and "simulation.control_rate_hz" in d.advice
    tr, _ = _run(slow, d.K_candidate, "ideal")
    assert tr.status in ("left_domain", "diverged")
    tr, m = _run(slow, d.K_candidate, "rig")
    assert tr.status == "completed" and m.in_domain

    fast = _spec("fig8d", simulation={"duration_s": 6})
    d = design_from_spec(fast)
    assert d.status == "designed", d.advice
    for mode in ("ideal", "rig"):
        tr, m = _run(fast, d.K, mode)
        assert tr.status == "completed" and m.in_domain and np.all(np.isfinite(m.settling_times_s))


@pytest.mark.slow
def test_the_former_msd_domain_is_too_fast_for_its_sensing_with_one_period_of_delay():
    """fig10a on its former 0.7-4.5 mm domain: with the default delay its rig loop is unstable (the
    certificate fails, naming the sensing) and the emulated rig degrades (self-sensing error about
    three times that without delay, the force steps never settle); the shipped fig10a passes and
    its runs settle."""
    old = _spec("fig10a", design={"y_min_mm": 0.7, "y_max_mm": 4.5}, simulation={"control_delay_samples": 1})
    d = design_from_spec(old)
    assert d.status == "verification_failed"
    assert _check(d, Kind.SAMPLED_DECAY).passed
    c = _check(d, Kind.RIG_DECAY)
    assert not c.passed and c.value > 0
    assert "the self-sensing breaks the loop" in d.advice and "too fast for its sensing" in d.advice
    _, bad = _run(old, d.K_candidate, "rig")
    no_delay = dataclasses.replace(old, spec=dataclasses.replace(
        old.spec, simulation=dataclasses.replace(old.spec.simulation, control_delay_samples=0)))
    _, ref = _run(no_delay, d.K_candidate, "rig")
    assert bad.sensing_rms_mm > 2.0 * ref.sensing_rms_mm
    assert not np.all(np.isfinite(bad.settling_times_s))

    shipped = load_spec(SPECS / "fig10a.yaml")
    assert shipped.spec.simulation.control_delay_samples == 1
    d = design_from_spec(shipped)
    assert d.status == "designed", d.advice
    tr, m = _run(shipped, d.K, "rig")
    assert tr.status == "completed" and np.all(np.isfinite(m.settling_times_s))


@pytest.mark.slow
def test_an_own_actuator_with_a_fast_loop_is_caught():
    """The reported case: z0 = 50 um, k_s = 55 N/m, m = 3 g, y_n = 3.1 mm with fig8b's profile and
    forces on the default domain: K ~ 50x fig8b's, a sampled-data pole outside the unit circle."""
    loaded = _spec("fig8b", plant={"reference": {"z0_um": 50, "k_s_N_per_m": 55, "m_g": 3, "y_n_mm": 3.1}},
                   design={"y_min_mm": 0.5, "y_max_mm": 5.0, "formulation": "continuous"})
    d = design_from_spec(loaded)  # (formulation auto on this case: tests/test_synthesis_aware.py)
    assert d.status == "verification_failed" and d.K is None
    c = _check(d, Kind.SAMPLED_DECAY)
    assert not c.passed and math.exp(c.value / loaded.spec.simulation.control_rate_hz) > 1.0  # |z| > 1
    assert float(np.abs(d.verification.poles_dense).max()) > 2e3  # rad/s
    fig8b = design_from_spec(load_spec(SPECS / "fig8b.yaml"))
    assert d.K_candidate[1] > 20 * fig8b.K[1]


@pytest.mark.slow
def test_uncertainty_finds_the_destabilising_corner():
    """F_n (the bistable spring) down to 0.5 N destabilises fig8a's frozen loop (found by a direct
    scan: spectral abscissa +141 1/s at F_n = 0.5 N); C10 +-5 % does not.  The sample holds the
    vertices, so the worst case is found, at F_n = 0.5, and the rank correlation names F_n."""
    loaded = _spec("fig8a", design={"grid_points": 20},
                   uncertainty={"parameters": {"F_n_N": [0.5, 0.8], "C10_MPa": "5%"}, "samples": 4, "seed": 1,
                                "design": "nominal"})
    d = design_from_spec(loaded)
    v = d.verification
    assert d.status == "verification_failed" and d.K is None
    assert d.weight_search is None  # a frozen loop unstable at a sampled plant: not the weight search's case
    unc = [c for c in v.checks if c.scope is Scope.BOX_SAMPLES]
    assert len(unc) == 9 and {c.count for c in unc} == {8}  # six frozen-point loop checks, three operating-point
    abscissa = find(unc, Kind.SPECTRAL_ABSCISSA)
    assert not abscissa.passed and abscissa.value > 0
    assert v.uncertain_parameter_names == ("F_n_N", "C10_MPa")
    worst = v.uncertain_samples[v.worst_sample]
    assert worst[0] == pytest.approx(0.5)
    i = v.uncertain_metric_names.index("spectral_abscissa")
    assert abs(v.uncertain_drivers[i, 0]) > abs(v.uncertain_drivers[i, 1])
    assert "worst-case plant: sample" in d.advice and "F_n_N = 0.5" in d.advice
    assert d.worst_statics is not None and "F_n_N = 0.5" in d.worst_plant_label
    # the nominal checks still pass: it is the plant sample that fails
    assert all(c.passed for c in v.checks if c.scope is not Scope.BOX_SAMPLES)
