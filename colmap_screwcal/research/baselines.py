"""Baseline self-calibration methods from fundamental matrices.

* Mendonça–Cipolla: for the right K, E = Kᵀ F K is an essential matrix, whose two non-zero singular values
  are equal. The cost per pair is (σ1 − σ2)/(σ1 + σ2), minimised over K by least squares.
* A focal-only baseline (Bougnoux's formula via poselib), principal point at the image centre.

Conventions: F satisfies x2ᵀ F x1 = 0 in pixels; K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]];
image_size = (width, height).
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from ..errors import ScrewcalError
from ..kspace import mc_residuals
from ..image_coords import check_image_size as _check_image_size, normalising_transform  # noqa: F401

__all__ = [
    "normalising_transform",
    "mendonca_cipolla_residuals",
    "calibrate_mendonca_cipolla",
    "focal_poselib",
]

_PARAM_NAMES = ("log_fx", "log_fy", "skew", "cx", "cy")


def _check_Fs(Fs) -> np.ndarray:
    try:
        F = np.asarray(Fs, dtype=float)
    except (TypeError, ValueError):
        raise ScrewcalError("Fs must be a list of 3x3 fundamental matrices") from None
    if F.ndim == 2:
        F = F[None]
    if F.ndim != 3 or F.shape[1:] != (3, 3) or F.shape[0] == 0:
        raise ScrewcalError(f"Fs must be a non-empty stack of 3x3 matrices, got shape {F.shape}")
    if not np.all(np.isfinite(F)):
        raise ScrewcalError("Fs contain NaN or infinite values")
    n = np.linalg.norm(F, axis=(1, 2))
    if np.any(n == 0):
        raise ScrewcalError("Fs contain a zero matrix")
    return F / n[:, None, None]


def _K_from_params(p) -> np.ndarray:
    """K (normalised units) from (log fx, log fy, skew, cx, cy)."""
    return np.array([[np.exp(p[0]), p[2], p[3]], [0.0, np.exp(p[1]), p[4]], [0.0, 0.0, 1.0]])


def _params_from_K(K) -> np.ndarray:
    K = np.asarray(K, float) / K[2, 2]
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ScrewcalError("K0 must have positive focal lengths")
    return np.array([np.log(K[0, 0]), np.log(K[1, 1]), K[0, 1], K[0, 2], K[1, 2]])


def mendonca_cipolla_residuals(params, Fs, weights=None) -> np.ndarray:
    """Mendonça–Cipolla residuals (σ1 − σ2)/(σ1 + σ2) of E = Kᵀ F K, one per F (vectorised).

    ``params`` = (log fx, log fy, skew, cx, cy) of K in the same coordinates as the Fs (use normalised image
    coordinates for conditioning: F_n = Tᵀ F T with T from :func:`normalising_transform`). ``weights``
    (one per F) multiply the residuals. The residuals are zero for the true K on noise-free Fs.
    """
    p = np.asarray(params, dtype=float)
    if p.shape != (5,):
        raise ScrewcalError(f"params must be (log fx, log fy, skew, cx, cy), got shape {p.shape}")
    F = np.asarray(Fs, dtype=float)
    if F.ndim == 2:
        F = F[None]
    # the residual calibrate() refines with, in its coordinates v = (log fx, log(fy/fx), skew/fx, cx, cy)
    v = np.array([p[0], p[1] - p[0], p[2] / np.exp(p[0]), p[3], p[4]])
    r, _ = mc_residuals(v, F)
    if weights is not None:
        r = r * np.asarray(weights, dtype=float)
    return r


def calibrate_mendonca_cipolla(
    Fs,
    image_size,
    K0=None,
    fix_principal_point: bool = False,
    zero_skew: bool = False,
    weights=None,
    loss: str = "linear",
) -> np.ndarray:
    """Self-calibrate one shared K from fundamental matrices with the Mendonça–Cipolla cost.

    Fs: list of 3×3 F (pixels, x2ᵀ F x1 = 0); image_size = (w, h). The cost is minimised by
    scipy.optimize.least_squares over (log fx, log fy, skew, cx, cy) in normalised image coordinates
    (pixels centred on the image and divided by max(w, h)). K0 (pixels) defaults to COLMAP's guess:
    f = 1.2·max(w, h), principal point at the centre, zero skew. ``fix_principal_point`` keeps the principal
    point of K0, ``zero_skew`` keeps the skew at 0; ``weights`` (one per F) multiply the residuals; ``loss``
    is passed to least_squares ("linear", "soft_l1", "huber", "cauchy", ...). Returns K in pixels.
    """
    F = _check_Fs(Fs)
    w, h = _check_image_size(image_size)
    T = normalising_transform((w, h))
    Tinv = np.linalg.inv(T)
    Fn = T.T[None] @ F @ T[None]
    Fn /= np.linalg.norm(Fn, axis=(1, 2))[:, None, None]
    if weights is not None:
        weights = np.asarray(weights, dtype=float).ravel()
        if weights.shape != (F.shape[0],) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ScrewcalError(f"weights must be {F.shape[0]} non-negative numbers, one per F")
    if K0 is None:
        f0 = 1.2 * max(w, h)
        K0 = np.array([[f0, 0.0, w / 2], [0.0, f0, h / 2], [0.0, 0.0, 1.0]])
    K0 = np.asarray(K0, dtype=float)
    if K0.shape != (3, 3) or not np.all(np.isfinite(K0)) or K0[2, 2] == 0:
        raise ScrewcalError(f"K0 must be a finite 3x3 matrix with K0[2, 2] != 0, got shape {K0.shape}")
    Kn0 = Tinv @ (K0 / K0[2, 2])
    Kn0 = Kn0 / Kn0[2, 2]
    p0 = _params_from_K(Kn0)
    if zero_skew:
        p0[2] = 0.0
    free = np.ones(5, dtype=bool)
    if zero_skew:
        free[2] = False
    if fix_principal_point:
        free[3:] = False
    n_free = int(free.sum())

    def full(q):
        p = p0.copy()
        p[free] = q
        return p

    def fun(q):
        return mendonca_cipolla_residuals(full(q), Fn, weights)

    method = "lm" if (loss == "linear" and F.shape[0] >= n_free) else "trf"
    try:
        res = scipy.optimize.least_squares(fun, p0[free], method=method, loss=loss,
                                           xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    except ValueError as exc:
        raise ScrewcalError(f"Mendonca-Cipolla optimisation failed: {exc}") from None
    Kn = _K_from_params(full(res.x))
    K = T @ Kn
    return K / K[2, 2]


def focal_poselib(Fs, image_size) -> np.ndarray:
    """Focal-only baseline: Bougnoux's focal (poselib.focals_from_fundamental) for every F, principal point
    at the image centre; returns K with the median of the real focal estimates, zero skew.

    Needs poselib (the optional 'bench' extra).
    """
    try:
        import poselib
    except ImportError:
        raise ScrewcalError("focal_poselib needs poselib: pip install 'colmap-screwcal[bench]'") from None
    F = _check_Fs(Fs)
    w, h = _check_image_size(image_size)
    pp = np.array([w / 2, h / 2])
    focals = []
    for Fi in F:
        c1, c2 = poselib.focals_from_fundamental(Fi, pp, pp)
        for c in (c1, c2):
            f = float(c.focal())
            if np.isfinite(f) and f > 0:
                focals.append(f)
    if not focals:
        raise ScrewcalError("poselib returned no real focal length for any F")
    f = float(np.median(focals))
    return np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
