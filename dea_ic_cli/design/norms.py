"""System norms and Gramians for verification, vectorised over many frozen systems (NumPy only).

Every function takes a batch of single-input single-output systems (axis 0 = system) because the
certificate evaluates the same loop at hundreds of grid points times the plant samples of the
uncertainty section.

- :func:`hinf_norm`: one continuous-time system, Boyd-Balakrishnan / Bruinsma-Steinbuch iteration.
- :func:`hinf_norm_batch`: the same iteration run on a batch at once.
- :func:`hinf_below_batch`: the one-eigenvalue test ``||G||_inf < gamma`` of the same Hamiltonian.
- :func:`hinf_lower_batch`: a cheap lower bound (|G| at the modal frequencies and a log sweep),
  used only to choose which systems get the exact iteration.
- :func:`bilinear_to_continuous`: a discrete-time system as the continuous one with the same
  H-infinity norm (the bilinear map takes the unit circle onto the imaginary axis).
- :func:`discrete_gramian_batch`: the solution of X = A X A^T + Q by squaring (Smith doubling).
- :func:`block_eigvals`: the eigenvalues of a batch that shares a reducible sparsity pattern, block
  by block.
"""

from __future__ import annotations

import numpy as np

HINF_REL_TOL = 1e-6
"""Relative accuracy of the H-infinity norm bisection."""

IMAG_AXIS_REL_TOL = 1e-8
"""A Hamiltonian eigenvalue is on the imaginary axis when |Re| < this x the largest |eigenvalue|
of its matrix (the test of the scalar iteration, kept identical in the batched one)."""

SWEEP_POINTS = 200
"""Log-spaced frequencies of the optional lower-bound sweep, in addition to the modal frequencies."""

GRAMIAN_MAX_SQUARINGS = 64
"""Smith doubling sums A^k Q A^kT for k < 2^s; 64 squarings reach any spectral radius that
double precision can tell from 1."""

GRAMIAN_REL_TOL = 1e-13
"""Doubling stops when the newest term is below this fraction of the sum (relative to its norm)."""


def hinf_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, rel_tol: float = HINF_REL_TOL) -> float:
    """H-infinity norm of a stable (A, B, C, D) by the Boyd-Balakrishnan / Bruinsma-Steinbuch
    Hamiltonian iteration.

    Parameters
    ----------
    A : (n, n), B : (n, m), C : (p, n), D : (p, m)

    Notes
    -----
    For gamma > sigma_max(D), gamma is below the norm iff the Hamiltonian
    H(gamma) has an eigenvalue on the imaginary axis; the frequencies of those eigenvalues bound
    the intervals where sigma_max(G(jw)) > gamma, and their midpoints give the next lower bound.
    Returns inf if A is not Hurwitz.
    """
    n = A.shape[0]
    if np.max(np.linalg.eigvals(A).real) >= 0:
        return float("inf")

    def sigma(w):
        G = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
        return float(np.linalg.svd(G, compute_uv=False)[0])

    ev = np.linalg.eigvals(A)
    cands = [0.0] + [abs(e) for e in ev] + [abs(e.imag) for e in ev]
    g_lb = max([float(np.linalg.svd(D, compute_uv=False)[0])] + [sigma(w) for w in cands])
    for _ in range(60):
        g = (1.0 + 2.0 * rel_tol) * g_lb
        R = g**2 * np.eye(D.shape[1]) - D.T @ D
        Ri = np.linalg.inv(R)
        Ah = A + B @ Ri @ D.T @ C
        H = np.block([[Ah, B @ Ri @ B.T],
                      [-C.T @ (np.eye(D.shape[0]) + D @ Ri @ D.T) @ C, -Ah.T]])
        lam = np.linalg.eigvals(H)
        scale = max(1.0, np.abs(lam).max())
        wi = np.sort(np.abs(lam[np.abs(lam.real) < IMAG_AXIS_REL_TOL * scale].imag))
        wi = np.unique(np.round(wi, 12))
        if wi.size < 2:
            return float(g)
        mids = 0.5 * (wi[:-1] + wi[1:])
        g_new = max(sigma(w) for w in mids)
        if g_new <= g_lb * (1 + rel_tol):
            return float(g)
        g_lb = g_new
    return float(g_lb)


def _sigma(A, B, C, D, w):
    """Largest singular value of G(j w) = C (j w I - A)^-1 B + D for batches A (M, n, n),
    B (M, n, m), C (M, p, n), D (M, p, m) at frequencies w (M, K); NaN w -> NaN.

    Only the finite entries of ``w`` are evaluated (the Hamiltonian iteration pads its frequency
    lists with NaN, most of them), each by one complex solve of its own point's system."""
    n = A.shape[1]
    out = np.full(w.shape, np.nan)
    pt, col = np.nonzero(np.isfinite(w))
    if pt.size == 0:
        return out
    S = 1j * w[pt, col][:, None, None] * np.eye(n) - A[pt]
    X = np.linalg.solve(S, B[pt].astype(complex))
    G = C[pt] @ X + D[pt]
    out[pt, col] = np.linalg.svd(G, compute_uv=False)[:, 0] if min(G.shape[-2:]) > 1 else np.abs(G[:, 0, 0])
    return out


def _sigma_D(D):
    return np.linalg.svd(D, compute_uv=False)[:, 0] if min(D.shape[1:]) > 1 else np.abs(D[:, 0, 0])


def _hamiltonian(A, B, C, D, g):
    """H(gamma) of (A, B, C, D) for gamma (M,) > sigma_max(D) (batched)."""
    m, p = B.shape[2], C.shape[1]
    Dt = np.swapaxes(D, 1, 2)
    Ri = np.linalg.inv(g[:, None, None] ** 2 * np.eye(m) - Dt @ D)
    Ah = A + B @ Ri @ Dt @ C
    top = np.concatenate([Ah, B @ Ri @ np.swapaxes(B, 1, 2)], axis=2)
    bot = np.concatenate([-np.swapaxes(C, 1, 2) @ (np.eye(p) + D @ Ri @ Dt) @ C, -np.swapaxes(Ah, 1, 2)], axis=2)
    return np.concatenate([top, bot], axis=1)


def _imag_frequencies(H):
    """Sorted distinct |Im| of the imaginary-axis eigenvalues of each H (M, 2n, 2n); NaN padded."""
    lam = np.linalg.eigvals(H)
    scale = np.maximum(1.0, np.abs(lam).max(axis=1, keepdims=True))
    on_axis = np.abs(lam.real) < IMAG_AXIS_REL_TOL * scale
    w = np.sort(np.where(on_axis, np.abs(lam.imag), np.nan), axis=1)
    dup = np.zeros_like(on_axis)
    dup[:, 1:] = np.isclose(w[:, 1:], w[:, :-1], rtol=1e-10, atol=1e-12)
    return np.sort(np.where(dup, np.nan, w), axis=1)


def _as_mimo(A, B, C, D):
    """Batches as float arrays with B (M, n, m), C (M, p, n), D (M, p, m) (SISO given as (M, n), (M,))."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    if B.ndim == 2:
        B = B[:, :, None]
    if C.ndim == 2:
        C = C[:, None, :]
    if D.ndim == 1:
        D = D[:, None, None]
    return A, B, C, D


def hinf_lower_batch(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                     poles: np.ndarray | None = None, sweep: bool = False) -> np.ndarray:
    """Lower bound of ||G||_inf: max of sigma_max(D), sigma_max(G) at 0, at every pole's modulus
    and imaginary part (the start of the scalar iteration) and, with ``sweep``, on a log sweep
    spanning the poles (inf where A is not Hurwitz).

    Parameters
    ----------
    A : (M, n, n); B : (M, n, m) or (M, n); C : (M, p, n) or (M, n); D : (M, p, m) or (M,)
    poles : (M, n) complex, optional
        Eigenvalues of A if already computed.
    """
    A, B, C, D = _as_mimo(A, B, C, D)
    ev = np.linalg.eigvals(A) if poles is None else poles
    out = np.full(A.shape[0], np.inf)
    st = ev.real.max(axis=1) < 0
    if not st.any():
        return out
    a = np.abs(ev[st])
    w = np.concatenate([np.zeros((a.shape[0], 1)), a, np.abs(ev[st].imag)], axis=1)
    if sweep:
        lo = np.maximum(a.min(axis=1), 1e-6) / 10.0
        hi = a.max(axis=1) * 10.0
        w = np.concatenate([w, np.exp(np.linspace(np.log(lo), np.log(hi), SWEEP_POINTS, axis=1))], axis=1)
    w = np.sort(w, axis=1)
    w[:, 1:][w[:, 1:] == w[:, :-1]] = np.nan  # a frequency listed twice (conjugate poles, real poles at 0) once
    g = _sigma(A[st], B[st], C[st], D[st], w)
    out[st] = np.maximum(_sigma_D(D[st]), np.nanmax(g, axis=1))
    return out


GOLDEN_STEPS = 16
"""Golden-section steps of :func:`_golden_peak`: they shrink the bracket to 0.618^16 = 5e-4 of its
width.  Near a peak sigma falls quadratically, so a bracket whose ends lie a few per cent below
the peak (where the Hamiltonian iteration's first crossings are) locates the peak to well within
HINF_REL_TOL, and the next Hamiltonian test usually confirms the bound at once."""

GOLDEN_RATIO_STEP = (np.sqrt(5.0) - 1.0) / 2.0
"""0.618...: each golden-section step keeps this fraction of the bracket."""


def _golden_peak(A, B, C, D, lo, hi, steps: int = GOLDEN_STEPS) -> np.ndarray:
    """Largest sigma_max(G(j w)) found by a golden-section search of each bracket [lo, hi] (M,).

    Every value returned is sigma_max at a frequency of the bracket, so it is a lower bound of
    ||G||_inf whatever the shape of sigma there; for a single peak in the bracket it converges to
    the peak."""
    r = GOLDEN_RATIO_STEP
    c, d = hi - r * (hi - lo), lo + r * (hi - lo)
    fc, fd = (_sigma(A, B, C, D, x[:, None])[:, 0] for x in (c, d))
    best = np.maximum(fc, fd)
    for _ in range(steps):
        left = fc > fd  # the peak lies in [lo, d]: drop (d, hi]
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        c, d, fc, fd = (np.where(left, hi - r * (hi - lo), d), np.where(left, c, lo + r * (hi - lo)),
                        np.where(left, np.nan, fd), np.where(left, fc, np.nan))
        x = np.where(left, c, d)
        fx = _sigma(A, B, C, D, x[:, None])[:, 0]
        fc, fd = np.where(left, fx, fc), np.where(left, fd, fx)
        best = np.maximum(best, fx)
    return best


def hinf_norm_batch(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                    rel_tol: float = HINF_REL_TOL, max_iter: int = 60, poles: np.ndarray | None = None) -> np.ndarray:
    """:func:`hinf_norm` for a batch of systems (axis 0) at once (inf where A is not Hurwitz).

    Parameters
    ----------
    A : (M, n, n); B : (M, n, m) or (M, n); C : (M, p, n) or (M, n); D : (M, p, m) or (M,)
    poles : (M, n) complex, optional
        Eigenvalues of A if already computed (:func:`hinf_lower_batch`).
    """
    A, B, C, D = _as_mimo(A, B, C, D)
    out = hinf_lower_batch(A, B, C, D, poles=poles)
    act = np.flatnonzero(np.isfinite(out))
    g_lb = out[act].copy()
    for _ in range(max_iter):
        if act.size == 0:
            break
        g = (1.0 + 2.0 * rel_tol) * g_lb
        w = _imag_frequencies(_hamiltonian(A[act], B[act], C[act], D[act], g))
        n_w = np.sum(np.isfinite(w), axis=1)
        mids = 0.5 * (w[:, :-1] + w[:, 1:])
        if mids.shape[1]:
            s = np.where(np.isfinite(s := _sigma(A[act], B[act], C[act], D[act], mids)), s, -np.inf)
            g_new = np.max(s, axis=1)
            k = np.argmax(s, axis=1)
            rows = np.arange(act.size)
            lo, hi = w[rows, k], w[rows, np.minimum(k + 1, w.shape[1] - 1)]
            sel = np.flatnonzero((n_w >= 2) & np.isfinite(lo) & np.isfinite(hi) & (hi > lo))
            if sel.size:
                j = act[sel]
                g_new[sel] = np.maximum(g_new[sel], _golden_peak(A[j], B[j], C[j], D[j], lo[sel], hi[sel]))
        else:
            g_new = np.full(act.size, -np.inf)
        done = (n_w < 2) | (g_new <= g_lb * (1.0 + rel_tol))
        out[act[done]] = g[done]
        keep = ~done
        act, g_lb = act[keep], g_new[keep]
    out[act] = g_lb
    return out


def hinf_below_batch(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float) -> np.ndarray:
    """True where ||G||_inf < gamma: A Hurwitz, sigma_max(D) < gamma and H(gamma) has no
    eigenvalue on the imaginary axis (one batched eigenvalue problem; the decision that
    :func:`hinf_norm` makes at gamma)."""
    A, B, C, D = _as_mimo(A, B, C, D)
    ok = (np.linalg.eigvals(A).real.max(axis=1) < 0) & (_sigma_D(D) < gamma)
    idx = np.flatnonzero(ok)
    if idx.size:
        w = _imag_frequencies(_hamiltonian(A[idx], B[idx], C[idx], D[idx], np.full(idx.size, float(gamma))))
        ok[idx] = ~np.isfinite(w).any(axis=1)
    return ok


def bilinear_to_continuous(Ad: np.ndarray, Bd: np.ndarray, Cd: np.ndarray, Dd: np.ndarray, T_s: float):
    """Continuous (A, B, C, D) with G_c(s) = G_d((1 + s T/2) / (1 - s T/2)) for batches.

    The bilinear map takes the unit circle onto the imaginary axis and the unit disk onto the open
    left half plane, so ||G_c||_inf = ||G_d||_inf and A is Hurwitz iff Ad is Schur.  With
    alpha = 2 / T and E = (Ad + I)^-1:
    A = alpha E (Ad - I), B = sqrt(2 alpha) E Bd, C = sqrt(2 alpha) Cd E, D = Dd - Cd E Bd.
    Requires -1 not an eigenvalue of Ad (callers check the spectral radius first).  Shapes as
    :func:`hinf_norm_batch` (returned in the MIMO form).
    """
    Ad, Bd, Cd, Dd = _as_mimo(Ad, Bd, Cd, Dd)
    n = Ad.shape[1]
    alpha = 2.0 / T_s
    eye = np.eye(n)
    E = np.linalg.inv(Ad + eye)
    return (alpha * E @ (Ad - eye), np.sqrt(2.0 * alpha) * E @ Bd, np.sqrt(2.0 * alpha) * Cd @ E, Dd - Cd @ E @ Bd)


def discrete_gramian_batch(A: np.ndarray, Q: np.ndarray, stable: np.ndarray | None = None) -> np.ndarray:
    """X = sum_k A^k Q (A^k)^T, the solution of X = A X A^T + Q, for a batch of Schur-stable A.

    Parameters
    ----------
    A, Q : (M, n, n)
    stable : (M,) bool, optional
        Where A is Schur stable, if already known (else computed).

    Notes
    -----
    Smith doubling: X_{s+1} = X_s + A_s X_s A_s^T, A_{s+1} = A_s^2, which sums 2^s terms after s
    squarings, so a mode with |z| = 1 - 1e-4 (a slow integrator at 5 kHz) needs about 20.
    Returns NaN for systems that are not Schur stable.
    """
    X = np.array(Q, dtype=float, copy=True)
    if stable is None:
        stable = np.abs(np.linalg.eigvals(A)).max(axis=1) < 1.0
    act = np.flatnonzero(stable)
    a, x = np.array(A, dtype=float)[act], X[act]  # the systems still summing, compacted
    for _ in range(GRAMIAN_MAX_SQUARINGS):
        if act.size == 0:
            break
        term = a @ x @ np.swapaxes(a, 1, 2)
        x += term
        small = np.abs(term).max(axis=(1, 2)) <= GRAMIAN_REL_TOL * np.abs(x).max(axis=(1, 2))
        if small.any():
            X[act[small]] = x[small]
            keep = ~small
            act, a, x = act[keep], a[keep], x[keep]
        a = a @ a
    X[act] = x
    X[~stable] = np.nan
    return X


def block_eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a batch of matrices (M, n, n) that share one sparsity pattern, found block by block.

    Returns
    -------
    (M, n) complex
        The eigenvalues of each matrix, in an order of their own (grouped by block): the same set
        as ``np.linalg.eigvals(A)``.

    Notes
    -----
    Let S be the union over the batch of the nonzero pattern.  The strongly connected components
    of the directed graph with an edge j -> i where S[i, j] is set, taken in a topological order,
    permute every matrix of the batch into a block-triangular form, and the eigenvalues of a
    block-triangular matrix are those of its diagonal blocks.  A component of one state contributes
    its diagonal entry.  A lifted loop whose controller does not read part of the state (the
    sensing chain of the rig loop fed the true displacement) or whose period overwrites some
    states (held values, delay cells) splits so, and the blocks cost far less than the whole.
    """
    from scipy.sparse.csgraph import connected_components

    A = np.asarray(A)
    M, n, _ = A.shape
    if M == 0 or n == 0:
        return np.zeros((M, n), dtype=complex)
    k, label = connected_components(np.any(A != 0, axis=0), directed=True, connection="strong")
    if k == 1:
        return np.linalg.eigvals(A).astype(complex)
    out = np.empty((M, n), dtype=complex)
    j = 0
    for c in range(k):
        idx = np.flatnonzero(label == c)
        if idx.size == 1:
            out[:, j] = A[:, idx[0], idx[0]]
        else:
            out[:, j:j + idx.size] = np.linalg.eigvals(A[:, idx][:, :, idx])
        j += idx.size
    return out
