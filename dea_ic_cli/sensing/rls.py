"""Recursive least squares with exponential forgetting, the estimator of the self-sensing (34).

The update is a small pure function so that it can be tested on its own and called from the
numba simulation kernel (it is compiled with ``numba.njit`` and also callable from Python).
"""

from __future__ import annotations

import numpy as np

from ..compiled import jit


@jit()
def rls_update(theta, P, phi, z, forgetting):
    """One RLS step with exponential forgetting.

    Parameters
    ----------
    theta : (n,) float array
        Current parameter estimate.
    P : (n, n) float array
        Current covariance (symmetric positive definite).
    phi : (n,) float array
        Regressor of the model ``z = phi @ theta + noise``.
    z : float
        Measured output.
    forgetting : float
        Forgetting factor lambda in (0, 1]; the effective memory is about 1 / (1 - lambda) samples.

    Returns
    -------
    theta_new : (n,) float array
    P_new : (n, n) float array
        New arrays; the inputs are not modified.

    Notes
    -----
    Standard form (Ljung, Sec. 11.2) with forgetting lambda:

        k = P phi / (lambda + phi^T P phi)
        theta+ = theta + k (z - phi^T theta)
        P+ = (P - k phi^T P) / lambda

    P+ is symmetrised after the update so that rounding cannot make it drift from symmetry;
    in exact arithmetic P - P phi phi^T P / (lambda + phi^T P phi) stays positive definite
    (it is the inverse of P^-1 + phi phi^T / lambda times lambda).
    """
    n = theta.shape[0]
    Pphi = np.zeros(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * phi[j]
        Pphi[i] = s
    denom = forgetting
    err = z
    for i in range(n):
        denom += phi[i] * Pphi[i]
        err -= phi[i] * theta[i]
    theta_new = np.empty(n)
    for i in range(n):
        theta_new[i] = theta[i] + Pphi[i] / denom * err
    P_new = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            pij = 0.5 * (P[i, j] + P[j, i]) - Pphi[i] * Pphi[j] / denom
            pij /= forgetting
            P_new[i, j] = pij
            P_new[j, i] = pij
    return theta_new, P_new


@jit(inline="always")
def rls_update_2(theta0, theta1, P00, P01, P11, phi0, phi1, z, forgetting):
    """:func:`rls_update` for two parameters on scalars (no arrays, no allocation).

    Parameters
    ----------
    theta0, theta1 : float
        Current estimate.
    P00, P01, P11 : float
        Current covariance, symmetric (P10 = P01).
    phi0, phi1 : float
        Regressor.
    z : float
        Measured output.
    forgetting : float
        lambda in (0, 1].

    Returns
    -------
    theta0, theta1, P00, P01, P11 : float
        The update of :func:`rls_update`, with the same operations in the same order, so that the
        two agree to the last bit for a symmetric P (tested); this is the form the simulation
        kernel runs at the acquisition rate.  The symmetrisation 0.5 (P_ij + P_ji) of the general
        form is the identity here, because only one off-diagonal entry is stored.
    """
    Pphi0 = P00 * phi0 + P01 * phi1
    Pphi1 = P01 * phi0 + P11 * phi1
    denom = forgetting + phi0 * Pphi0 + phi1 * Pphi1
    err = z - phi0 * theta0 - phi1 * theta1
    t0 = theta0 + Pphi0 / denom * err
    t1 = theta1 + Pphi1 / denom * err
    q00 = (P00 - Pphi0 * Pphi0 / denom) / forgetting
    q01 = (P01 - Pphi0 * Pphi1 / denom) / forgetting
    q11 = (P11 - Pphi1 * Pphi1 / denom) / forgetting
    return t0, t1, q00, q01, q11
