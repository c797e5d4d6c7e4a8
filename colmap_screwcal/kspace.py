"""The K-space coordinates the calibration works in, and the Mendonça–Cipolla residual in them.

A calibration matrix in normalised image units (pixels / max(w, h), origin at the image centre; see
image_coords) is written v = (log fx, log(fy/fx), skew/fx, cx, cy), so that a voxel of the search (§4) means
the same relative accuracy everywhere.  This module is the one home of the map v ↔ K and its derivatives.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PARAM_NAMES", "K_of_v", "v_of_K", "dK_dv", "mc_residuals", "pixel_params", "pixel_jacobian"]

#: The five parameters of K in pixels, in the order of covariances and standard deviations.
PARAM_NAMES = ("fx", "fy", "skew", "cx", "cy")

_TINY = 1e-300  # a guard against division by zero, not a tuned constant


def K_of_v(v: np.ndarray) -> np.ndarray:
    """K of the coordinates v.

    Args:
        v: (..., 5) coordinates (log fx, log(fy/fx), skew/fx, cx, cy).
    Returns:
        (..., 3, 3) upper-triangular K with K[2, 2] = 1, in the units of v (normalised image units).
    """
    v = np.asarray(v, float)
    fx = np.exp(v[..., 0])
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 0] = fx
    K[..., 1, 1] = fx * np.exp(v[..., 1])
    K[..., 0, 1] = fx * v[..., 2]
    K[..., 0, 2] = v[..., 3]
    K[..., 1, 2] = v[..., 4]
    K[..., 2, 2] = 1.0
    return K


def v_of_K(K: np.ndarray) -> np.ndarray:
    """The coordinates v of K (the inverse of :func:`K_of_v`; NaN where fx or fy is not positive).

    Args:
        K: (..., 3, 3) upper-triangular with K[2, 2] = 1.
    Returns:
        (..., 5) coordinates (log fx, log(fy/fx), skew/fx, cx, cy).
    """
    K = np.asarray(K, float)
    with np.errstate(all="ignore"):
        fx, fy = K[..., 0, 0], K[..., 1, 1]
        return np.stack([np.log(fx), np.log(fy / fx), K[..., 0, 1] / fx, K[..., 0, 2], K[..., 1, 2]], axis=-1)


def dK_dv(v: np.ndarray) -> np.ndarray:
    """∂K/∂v_k for the five coordinates v of K.

    Args:
        v: (5,) coordinates.
    Returns:
        (5, 3, 3): entry k is ∂K/∂v_k.
    """
    fx = np.exp(v[0])
    fy = fx * np.exp(v[1])
    D = np.zeros((5, 3, 3))
    D[0, 0, 0], D[0, 0, 1], D[0, 1, 1] = fx, fx * v[2], fy
    D[1, 1, 1] = fy
    D[2, 0, 1] = fx
    D[3, 0, 2] = 1.0
    D[4, 1, 2] = 1.0
    return D


def mc_residuals(v: np.ndarray, F: np.ndarray, jac: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Mendonça–Cipolla residuals r = (σ1 − σ2)/(σ1 + σ2) of E = Kᵀ F K for K = K(v), one per F.

    The exact Jacobian follows from dσᵢ = uᵢᵀ dE vᵢ, dE = dKᵀ F K + Kᵀ F dK.

    Args:
        v: (5,) coordinates of K.
        F: (m, 3, 3) fundamental matrices in the units of v.
        jac: also return ∂r/∂v.
    Returns:
        (r, J): r (m,), J (m, 5) or None.
    """
    K = K_of_v(v)
    E = K.T[None] @ F @ K[None]
    if not jac:
        s = np.linalg.svd(E, compute_uv=False)
        return (s[:, 0] - s[:, 1]) / np.maximum(s[:, 0] + s[:, 1], _TINY), None
    U, s, Vt = np.linalg.svd(E)
    s1, s2 = s[:, 0], s[:, 1]
    den = np.maximum(s1 + s2, _TINY)
    r = (s1 - s2) / den
    D = dK_dv(v)  # (5, 3, 3)
    FK = F @ K[None]  # (m, 3, 3)
    KtF = K.T[None] @ F
    # dE_k = D_kᵀ F K + Kᵀ F D_k, shape (m, 5, 3, 3)
    dE = np.swapaxes(D, -1, -2)[None] @ FK[:, None] + KtF[:, None] @ D[None]
    u1, u2, w1, w2 = U[:, :, 0], U[:, :, 1], Vt[:, 0, :], Vt[:, 1, :]
    ds1 = np.einsum("mi,mkij,mj->mk", u1, dE, w1)
    ds2 = np.einsum("mi,mkij,mj->mk", u2, dE, w2)
    J = 2 * (s2[:, None] * ds1 - s1[:, None] * ds2) / den[:, None] ** 2
    return r, J


def pixel_params(v: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(fx, fy, skew, cx, cy) in pixels of the K with coordinates v (5,); T (3, 3) maps normalised to pixels."""
    K = T @ K_of_v(v)
    return np.array([K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]])


def pixel_jacobian(v: np.ndarray, T: np.ndarray, step: float) -> np.ndarray:
    """d(fx, fy, skew, cx, cy in pixels)/dv (5, 5) by central differences of the given step."""
    G = np.zeros((5, 5))
    for j in range(5):
        d = np.zeros(5)
        d[j] = step
        G[:, j] = (pixel_params(v + d, T) - pixel_params(v - d, T)) / (2 * step)
    return G
