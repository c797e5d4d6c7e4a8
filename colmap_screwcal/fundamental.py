"""Estimators of the fundamental matrix from correspondences (x2ᵀ F x1 = 0, pixels).

The normalised 8-point algorithm (Hartley) and its Sampson-error refinement over a rank-2 parametrisation:
the §5 protocol uses the first; re-estimating the F's of a COLMAP database from its inlier matches uses the
second, which measurably improves K on real photographs (README, Strecha table).
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from .errors import ScrewcalError

__all__ = ["fundamental_8point", "fundamental_refined", "median_rotation_deg", "rotation_content",
           "rotation_from_symmetry", "sampson_residuals", "symmetry_parts"]


def _check_correspondences(x1, x2) -> tuple[np.ndarray, np.ndarray]:
    x1 = np.asarray(x1, dtype=float)
    x2 = np.asarray(x2, dtype=float)
    if x1.ndim != 2 or x1.shape[1] != 2 or x2.shape != x1.shape:
        raise ScrewcalError(f"x1 and x2 must both be (n, 2) arrays, got {x1.shape} and {x2.shape}")
    if x1.shape[0] < 8:
        raise ScrewcalError(f"the 8-point algorithm needs at least 8 correspondences, got {x1.shape[0]}")
    if not (np.all(np.isfinite(x1)) and np.all(np.isfinite(x2))):
        raise ScrewcalError("correspondences contain NaN or infinite values")
    return x1, x2


def _hartley(x):
    c = x.mean(axis=0)
    d = np.sqrt(((x - c) ** 2).sum(axis=1)).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def _homog(x):
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)


def fundamental_8point(x1, x2) -> np.ndarray:
    """Hartley's normalised 8-point F (x2ᵀ F x1 = 0) from (n, 2) pixel arrays, rank 2, unit Frobenius norm."""
    x1, x2 = _check_correspondences(x1, x2)
    T1, T2 = _hartley(x1), _hartley(x2)
    p1 = _homog(x1) @ T1.T
    p2 = _homog(x2) @ T2.T
    A = (p2[:, :, None] * p1[:, None, :]).reshape(-1, 9)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    if sv.size >= 8 and sv[7] <= 1e-12 * sv[0]:
        raise ScrewcalError("correspondences are degenerate: the 8-point system has rank below 8")
    Fn = Vt[-1].reshape(3, 3)
    U, S, Vt = np.linalg.svd(Fn)
    Fn = U @ np.diag([S[0], S[1], 0.0]) @ Vt
    F = T2.T @ Fn @ T1
    return F / np.linalg.norm(F)


def sampson_residuals(F, x1, x2) -> np.ndarray:
    """Signed Sampson distances (pixels) of the correspondences for F (vectorised)."""
    p1, p2 = _homog(np.asarray(x1, float)), _homog(np.asarray(x2, float))
    Fx1 = p1 @ F.T
    Ftx2 = p2 @ F
    num = np.einsum("ni,ni->n", p2, Fx1)
    den = np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    return num / np.maximum(den, 1e-300)


def symmetry_parts(Fs, M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Norms of the symmetric and skew parts of E = Mᵀ F M over a stack of F's (the core of
    :func:`rotation_from_symmetry` and :func:`rotation_content`).

    A camera that only translates has F = K⁻ᵀ[t]ₓK⁻¹, skew-symmetric, and every congruence MᵀFM of a
    skew-symmetric matrix is skew-symmetric: whatever M, a pure translation has no symmetric part. A small
    rotation R = exp([ω]ₓ) adds, in calibrated coordinates, the symmetric part (ωtᵀ + tωᵀ)/2 − (t·ω)I.

    Args:
        Fs: (n, 3, 3) fundamental matrices in pixels; M: (3, 3) the coordinates to measure in (a K).
    Returns:
        (‖E + Eᵀ‖, ‖E − Eᵀ‖, ‖E‖), each (n,), Frobenius norms.
    """
    Fs = np.asarray(Fs, dtype=float).reshape(-1, 3, 3)
    M = np.asarray(M, dtype=float)
    E = np.einsum("ji,njk,kl->nil", M, Fs, M)
    Et = np.swapaxes(E, 1, 2)
    flat = lambda A: A.reshape(len(A), -1)
    return (np.linalg.norm(flat(E + Et), axis=1), np.linalg.norm(flat(E - Et), axis=1),
            np.linalg.norm(flat(E), axis=1))


def rotation_from_symmetry(F, K) -> float:
    """A size of a pair's rotation from its F alone: ‖sym E‖ / ‖skew E‖ with E = Kᵀ F K, which lies between θ/2
    and θ for a small rotation θ under the true K (the factor set by the angle between the rotation axis and t)
    and is 0 for a pure translation whatever K (:func:`symmetry_parts`). With a wrong K it is biased, not blind.
    Unbounded for large rotations: a first-order angle, for the motion test's threshold.

    Args:
        F: (3, 3) fundamental matrix in pixels (x2ᵀ F x1 = 0); K: (3, 3) the intrinsics to measure under.
    Returns:
        the measure (radians, to first order); NaN for a zero or non-finite F.
    """
    return float(_first_order_angles(F, K)[0])


def _first_order_angles(Fs, K) -> np.ndarray:
    """:func:`rotation_from_symmetry` over a stack of F's: (n,) ‖sym E‖ / ‖skew E‖, NaN where E has no skew part."""
    sym, skew, _ = symmetry_parts(Fs, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(np.isfinite(skew) & (skew > 0), sym / skew, np.nan)


def rotation_content(Fs, image_size) -> np.ndarray:
    """The share of each F that a pure translation cannot explain: ‖sym F_n‖ / ‖F_n‖ (sym = (F + Fᵀ)/2) in the
    normalised coordinates of :func:`image_coords.normalising_transform` (F_n = Tᵀ F T). Bounded (0 … 1) and
    saturating for large rotations as the information of a pair on K does: the pair selection's measure.
    Measured on the synthetic street drive (655 pairs): correlation 0.9997 with the true rotation angle.

    Args:
        Fs: (n, 3, 3) fundamental matrices in pixels; image_size: (w, h).
    Returns:
        (n,) contents; NaN for a zero or non-finite F.
    """
    from .image_coords import normalising_transform

    sym, _, norm = symmetry_parts(Fs, normalising_transform(image_size))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(np.isfinite(norm) & (norm > 0), sym / (2.0 * norm), np.nan)


def median_rotation_deg(Fs, image_size) -> float:
    """The motion test's statistic: the median over the F's of :func:`rotation_from_symmetry` under COLMAP's
    guess of K (:func:`image_coords.colmap_guess_K`), in degrees; inf without a finite one. It needs no
    calibration, so an undetermined focal cannot inflate it.

    Args:
        Fs: (n, 3, 3) fundamental matrices in pixels (n may be 0); image_size: (w, h).
    """
    from .image_coords import colmap_guess_K

    Fs = np.asarray(Fs, dtype=float).reshape(-1, 3, 3)
    if not len(Fs):
        return float("inf")
    th = _first_order_angles(Fs, colmap_guess_K(image_size))
    th = th[np.isfinite(th)]
    return float(np.degrees(np.median(th))) if th.size else float("inf")


def _rodrigues(r: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([r]ₓ) (plain numpy: scipy's Rotation costs ~30 µs a call here)."""
    t = float(np.sqrt(r @ r))
    if t < 1e-12:
        return np.eye(3) + np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    k = r / t
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(t) * K + (1.0 - np.cos(t)) * (K @ K)


def fundamental_refined(x1, x2) -> np.ndarray:
    """F (x2ᵀ F x1 = 0) minimising the Sampson error, started from the normalised 8-point estimate.

    F is parametrised with rank 2 as T2ᵀ U diag(1, s, 0) Vᵀ T1 (T1, T2 the Hartley normalisations,
    U = exp([a]ₓ) U0, V = exp([b]ₓ) V0): 7 parameters, minimised by scipy.optimize.least_squares ('lm').
    The residuals are evaluated on the normalised points (the Sampson distance scales by the normalisation's
    factors, which only rescales the cost), then the minimiser is checked against the start in pixels.
    ~1 ms for a few hundred points: this is the per-pair cost of re-estimating a database's F's.
    """
    x1, x2 = _check_correspondences(x1, x2)
    F0 = fundamental_8point(x1, x2)
    T1, T2 = _hartley(x1), _hartley(x2)
    p1 = _homog(x1)
    p2 = _homog(x2)
    Fn0 = np.linalg.inv(T2).T @ F0 @ np.linalg.inv(T1)
    U0, S0, V0t = np.linalg.svd(Fn0)
    s0 = S0[1] / S0[0]
    P1 = p1 @ T1.T  # the residuals use pixels: precompute the homogeneous points once
    P2 = p2 @ T2.T
    sx1, sx2 = T1[0, 0], T2[0, 0]

    def build_n(p):
        U = _rodrigues(p[0:3]) @ U0
        Vt = V0t @ _rodrigues(p[3:6]).T
        return (U * np.array([1.0, p[6], 0.0])) @ Vt

    def residuals(Fns):
        # Sampson distances in pixels from normalised F's (T2ᵀ Fn T1), (k, 3, 3) -> (k, n): the pixel gradients
        # are the normalised ones times the isotropic scales of T1, T2.
        Fx1 = P1 @ np.swapaxes(Fns, -1, -2)  # (k, n, 3): F x1 (matmul, not einsum: ~5x faster here)
        Ftx2 = P2 @ Fns  # (k, n, 3): Fᵀ x2
        num = np.sum(P2 * Fx1, axis=-1)
        den = np.sqrt((sx2 * Fx1[..., 0]) ** 2 + (sx2 * Fx1[..., 1]) ** 2
                      + (sx1 * Ftx2[..., 0]) ** 2 + (sx1 * Ftx2[..., 1]) ** 2)
        return num / np.maximum(den, 1e-300)

    def fun(p):
        return residuals(build_n(p)[None])[0]

    def jac(p):
        # forward differences with scipy's '2-point' steps, the 7 shifted F's in one vectorised evaluation
        h = np.sqrt(np.finfo(float).eps) * np.where(p >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(p))
        shifted = p[None, :] + np.diag(h)
        dx = np.diag(shifted) - p
        r = residuals(np.stack([build_n(q) for q in np.vstack([p[None], shifted])]))
        return ((r[1:] - r[0]) / dx[:, None]).T

    p0 = np.concatenate([np.zeros(6), [s0]])
    res = scipy.optimize.least_squares(fun, p0, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    p = res.x if res.cost <= 0.5 * np.sum(fun(p0) ** 2) else p0
    F = T2.T @ build_n(p) @ T1
    return F / np.linalg.norm(F)
