"""Coordinates sigma <-> zeta (Eq. 23), weights r and the dilation D_r (Eq. 28)."""

from __future__ import annotations

import math

import numpy as np

#: Homogeneity weights r_i in sigma order (Eq. 28): D_r(lam) = diag(lam**r_i).
WEIGHTS = np.array([4, 4, 3, 3, 2, 2, 2, 2, 1, 1, 1, 1], dtype=float)
#: H = diag(r) (Section 5), the generator of the dilation.
H = np.diag(WEIGHTS)


def dilation(lam: float, weights: np.ndarray = WEIGHTS) -> np.ndarray:
    """D_r(lam) = diag(lam**r_i), Eq. (28); shape (n, n)."""
    return np.diag(np.power(float(lam), weights))


def rotation(psi: float) -> np.ndarray:
    """R(psi) = [[sin psi, cos psi], [-cos psi, sin psi]] (Section 4); shape (2, 2)."""
    s, c = np.sin(psi), np.cos(psi)
    return np.array([[s, c], [-c, s]])


def sigma_to_zeta(sigma: np.ndarray) -> np.ndarray:
    """zeta = T(psi) sigma (Eq. 23) with psi = sigma[7]; shape (12,) or (N, 12).

    T = blkdiag(R^-1, R^-1, I, I, I, I) and R^-1 = R^T rotates the horizontal
    position and velocity into the yaw-aligned frame.
    """
    sigma = np.asarray(sigma, dtype=float)
    zeta = sigma.copy()
    psi = sigma[..., 7]
    s, c = np.sin(psi), np.cos(psi)
    for i in (0, 2):
        a, b = sigma[..., i], sigma[..., i + 1]
        zeta[..., i] = s * a - c * b        # R^T = [[s, -c], [c, s]]
        zeta[..., i + 1] = c * a + s * b
    return zeta


def zeta_to_sigma(zeta: np.ndarray) -> np.ndarray:
    """sigma = T(psi)^-1 zeta; psi = zeta[7] is left unchanged by T."""
    zeta = np.asarray(zeta, dtype=float)
    return from_zeta_frame(zeta, zeta[..., 7])


def from_zeta_frame(v: np.ndarray, psi: float | np.ndarray) -> np.ndarray:
    """T(psi)^-1 v for any vector v in zeta coordinates (e.g. a perturbation of Eq. 42)."""
    zeta = np.asarray(v, dtype=float)
    sigma = zeta.copy()
    s, c = np.sin(psi), np.cos(psi)
    for i in (0, 2):
        a, b = zeta[..., i], zeta[..., i + 1]
        sigma[..., i] = s * a + c * b       # R = [[s, c], [-c, s]]
        sigma[..., i + 1] = -c * a + s * b
    return sigma


def transform(psi: float) -> np.ndarray:
    """T(psi) of Eq. (23), shape (12, 12)."""
    T = np.eye(12)
    s, c = math.sin(psi), math.cos(psi)  # (floats: cheaper than rotation(psi).T)
    T[0, 0] = T[1, 1] = T[2, 2] = T[3, 3] = s    # R^T = [[s, -c], [c, s]]
    T[0, 1] = T[2, 3] = -c
    T[1, 0] = T[3, 2] = c
    return T
