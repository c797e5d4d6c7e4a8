"""Radial distortion estimated from the correspondences themselves, so that it does not bias K.

A SIFT database whose camera is COLMAP's default guess (SIMPLE_RADIAL with k = 0) gives F's of the raw,
distorted keypoints; a lens with moderate barrel distortion then biases the self-calibrated focal length by
several percent (k1 = −0.08 on a real scene: +3.4 %).  This module estimates one radial distortion parameter
per camera from all its pairs' inlier matches and re-estimates the F's on undistorted keypoints.

Model: the one-parameter division model (Fitzgibbon, "Simultaneous linear estimation of multiple view
geometry and lens distortion", CVPR 2001)::

    x_u = c + (x_d − c) / (1 + λ r_d²),     r_d = |x_d − c| / s,

with the distortion centre c the image centre (w/2, h/2) in COLMAP pixels and s = max(w, h), so λ is
dimensionless and independent of the image resolution (λ < 0: barrel, λ > 0: pincushion).

Estimation (:func:`estimate_division_model`): every pair keeps its own F, all pairs share λ.  For a candidate
λ each pair's points are undistorted, F is fitted by the Hartley-normalised linear algorithm on the lifted
points (the rows of Fitzgibbon's A(λ) = A0 + λ A1 + λ² A2), refined by iteratively reweighted (Sampson)
least squares and made rank 2; the pair's cost is the robust (Cauchy) sum of the Sampson distances of the
DISTORTED keypoints (the epipolar constraint's gradient is taken through the undistortion).  The profile
cost C(λ) = Σ_pairs C_k(λ) is minimised by a coarse grid over [−bound, bound] and a bounded Brent search
(scipy ``minimize_scalar``) around the best grid point.

Decision: σ_λ is the larger of (i) the curvature estimate 2 σ̂² / C''(λ̂), σ̂² the residual variance of the
Sampson distances, and (ii) the jackknife over pairs (leave-one-pair-out minima by one Newton step on the
per-pair costs), which also covers model errors and inconsistent pairs.  Distortion counts as present when
|λ̂| > ``detection_sigmas`` · σ_λ (3); otherwise λ = 0 is kept and the pairs are returned unchanged, so that
undistorted images lose nothing.

COLMAP convention (:func:`division_to_colmap`): x_d = x_u (1 + k1 r_u² + k2 r_u⁴) on focal-normalised
coordinates K⁻¹ x; the coefficients are the least-squares fit of the division model over a grid on the image.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import scipy.optimize

from colmap_screwcal.colmap_io import (OFF_PLANE_SOURCE, CameraInfo, PairGeometry, _open_private_copy,
                                      reestimate_fundamental)
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.image_coords import check_image_size

__all__ = [
    "DistortionOptions",
    "DivisionModel",
    "estimate_division_model",
    "undistort_points",
    "distort_points",
    "division_to_colmap",
    "corner_shift_fraction",
    "read_inlier_correspondences",
    "estimation_pairs",
    "correct_pairs",
    "CORRECTED_SOURCE",
]

log = logging.getLogger(__name__)

CORRECTED_SOURCE = "reestimated-undistorted"
COLMAP_MODELS = ("SIMPLE_RADIAL", "RADIAL")


# ----------------------------------------------------------------------------------------------------
# options and result


@dataclass
class DistortionOptions:
    """Settings of the distortion estimation and correction (defaults documented at each field).

    lambda_bound: λ is searched in [−bound, bound] (1.0; k1 = ±0.15 on a 60° lens is |λ| ≈ 0.2, and at
        λ = −1 the corner of a 4:3 image still has 1 + λ r² ≥ 0.5).
    grid_points: points of the coarse λ grid before the Brent search (21: spacing 0.1 at bound 1; the profile
        cost was smooth and unimodal at that spacing in the tests and the benchmark).
    xtol: absolute tolerance on λ of the Brent search (1e-5; σ_λ is ~1e-3 on real databases).
    max_points_per_pair: at most this many inlier matches per pair enter the estimation (a seeded subset,
        400: the λ estimate's σ is dominated by the pair count and by model error, not by the points).
    min_points_per_pair: pairs with fewer finite matches are left out of the estimation (15).
    min_pairs: fewest usable pairs for an estimate (2); with fewer, λ = 0 is kept ("too few pairs").
    irls_iterations: Sampson-reweighted least-squares iterations of each pair's F per λ (3).
    robust_scale_px: scale τ of the Cauchy loss τ² log(1 + d²/τ²) on the Sampson distances d in pixels
        (1.0: COLMAP's inliers are within 4 px; a few mismatches survive).
    derivative_step: finite-difference step on λ for the cost's derivatives at the minimum (1e-3).
    detection_sigmas: distortion counts as present when |λ| > this many σ_λ (3).
    min_corner_shift_fraction: ... and when it moves the image corner by at least this fraction of its distance
        to the centre (0.005: an effect-size floor; the demo's undistorted renders gave a 3σ λ moving the corner
        by 0.27 %, whose correction cost 0.6 % in focal; the distortions worth modelling move it by 1–4 %).
        The same floor is the margin of the test of absence (DivisionModel.ruled_out): distortion is ruled
        out only where every λ within detection_sigmas·σ_λ of the estimate moves the corner by less.
    reestimate_threshold_px: MAGSAC threshold of the F re-estimation on undistorted keypoints (1.5, the value
        colmap_io.read_database uses).
    second_term: where distortion is present, also estimate λ₂ (the r⁴ term) jointly with λ and keep it when
        the data tell it from zero (|λ₂| > detection_sigmas·σ_λ₂, curvature and jackknife as for λ) (True).
        Why: the one-parameter model cannot follow a lens's r⁴ term, nor even the r⁴ term a pure COLMAP k1 has
        as a division model (−2k1²); measured on fountain-P11-barrel-strong (k1 −0.15, k2 +0.02), the F's
        undistorted with λ alone gave a focal 0.90–1.07 % off, undistorted with the true k1, k2 0.32 %.
    recentre_rounds: at most this many re-estimations of the distortion about the calibrated principal point,
        where distortion is present and that principal point is off the image centre beyond the χ² test of
        FusionOptions.alpha (stages.calibrate_database; not in forward motion, where the F's say nothing of
        radial distortion); stopped once the principal point moves less than its own σ (3; 0: the distortion
        centre stays the image centre). Why: COLMAP's radial models are centred at the principal point, and a
        crop moves it; measured on the Strecha barrel corner crops and the facade's barrel crop (principal
        point 275 px, 275 px and ~500 px off-centre), the principal point before mapping 32 → 5.6 px,
        38 → 11 px and 145 → 8 px off (with the true centre: 5.6, 10 and 6.9 px).
    seed: seed of the point subsets (0).
    """

    lambda_bound: float = 1.0
    grid_points: int = 21
    xtol: float = 1e-5
    max_points_per_pair: int = 400
    min_points_per_pair: int = 15
    min_pairs: int = 2
    irls_iterations: int = 3
    robust_scale_px: float = 1.0
    derivative_step: float = 1e-3
    detection_sigmas: float = 3.0
    min_corner_shift_fraction: float = 0.005
    reestimate_threshold_px: float = 1.5
    second_term: bool = True
    recentre_rounds: int = 3
    seed: int = 0

    def check(self) -> "DistortionOptions":
        """Return self, or raise ScrewcalError (one line) naming the first invalid field."""
        for name in ("lambda_bound", "xtol", "robust_scale_px", "derivative_step", "detection_sigmas",
                     "min_corner_shift_fraction", "reestimate_threshold_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ScrewcalError(f"DistortionOptions.{name} must be a positive number, got {v!r}")
        if self.lambda_bound > 2.0:
            raise ScrewcalError(f"DistortionOptions.lambda_bound must be at most 2, got {self.lambda_bound}")
        for name, low in (("grid_points", 3), ("max_points_per_pair", 8), ("min_points_per_pair", 8),
                          ("min_pairs", 1), ("irls_iterations", 0), ("recentre_rounds", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ScrewcalError(f"DistortionOptions.{name} must be an integer >= {low}, got {v!r}")
        if self.min_points_per_pair > self.max_points_per_pair:
            raise ScrewcalError("DistortionOptions.min_points_per_pair must not exceed max_points_per_pair")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ScrewcalError(f"DistortionOptions.seed must be an integer, got {self.seed!r}")
        if not isinstance(self.second_term, (bool, np.bool_)):
            raise ScrewcalError(f"DistortionOptions.second_term must be True or False, got {self.second_term!r}")
        return self


@dataclass
class DivisionModel:
    """A division model x_u = c + (x_d − c) / (1 + λ r_d² + λ₂ r_d⁴), r_d = |x_d − c| / scale (λ₂ = 0: the
    one-parameter model).

    lam: the λ to apply (0.0 when distortion was judged absent); lam_estimate / lam_std: the estimate and its
    standard error (curvature and jackknife, the larger); present: |lam_estimate| > detection_sigmas·lam_std.
    ruled_out: an equivalence test, not the lack of a detection: every λ within detection_sigmas·lam_std of
    the estimate moves the image corner by less than ``min_corner_shift_fraction`` (so a distortion worth
    modelling would have been seen). Neither present nor ruled out: the F's cannot tell (e.g. an orbit with a
    mild lens, forward motion), and the camera keeps a distortion term for bundle adjustment to decide.
    centre: c in pixels (the image centre); scale: max(w, h) in pixels.  num_pairs / num_points: what entered
    the estimate; sigma_px: RMS Sampson distance at λ̂; cost_at_zero / cost_at_estimate: the robust cost
    C(0) and C(λ̂).  reason: why the model is what it is (one line).  corner_shift_px: the displacement
    the model applies at the image corner.  num_failed: pairs whose corrected F could not be estimated (left
    out by :func:`correct_pairs`).
    lam2: the second term applied (0.0 unless it was tested in, see :func:`estimate_division_model`);
    lam2_estimate / lam2_std: its estimate and standard error (NaN where it was not estimated: no distortion
    present); with λ₂ applied, lam is the λ of the joint fit.
    """

    lam: float
    image_size: tuple[int, int]
    lam_estimate: float = 0.0
    lam_std: float = float("inf")
    present: bool = False
    num_pairs: int = 0
    num_points: int = 0
    sigma_px: float = float("nan")
    cost_at_zero: float = float("nan")
    cost_at_estimate: float = float("nan")
    reason: str = ""
    time_s: float = 0.0
    num_failed: int = 0
    lam_std_curvature: float = float("nan")
    lam_std_jackknife: float = float("nan")
    ruled_out: bool = False
    lam2: float = 0.0
    lam2_estimate: float = float("nan")
    lam2_std: float = float("nan")
    centre_px: tuple[float, float] | None = None

    @property
    def centre(self) -> np.ndarray:
        """Distortion centre (2,) in pixels: ``centre_px`` where given (e.g. the calibrated principal point of a
        cropped image, COLMAP's own centre of its radial models), else the image centre."""
        return _centre_of(self.image_size, self.centre_px)

    @property
    def scale(self) -> float:
        """max(w, h) in pixels: the unit of r."""
        return float(max(self.image_size))

    @property
    def corner_shift_px(self) -> float:
        """|x_u − x_d| at the image corner farthest from the centre (pixels)."""
        corners = _corners(self.image_size)
        far = corners[np.argmax(np.sum((corners - self.centre) ** 2, axis=1))][None]
        return float(np.linalg.norm(undistort_points(far, self)[0] - far[0]))

    def line(self) -> str:
        """One-line summary."""
        state = "present" if self.present else "not detected"
        second = f", λ₂ = {self.lam2:.4g} ± {self.lam2_std:.2g}" if self.lam2 else ""
        return (f"radial distortion {state}: λ = {self.lam_estimate:.4g} ± {self.lam_std:.2g}{second} "
                f"({self.num_pairs} pairs, {self.num_points} points; corner shift {self.corner_shift_px:.2f} px"
                f" applied); {self.reason}")

    def summary(self) -> dict:
        """JSON-friendly dict of the fields."""
        return {"lambda": self.lam, "lambda_estimate": self.lam_estimate, "lambda_std": self.lam_std,
                "lambda2": self.lam2, "lambda2_estimate": self.lam2_estimate, "lambda2_std": self.lam2_std,
                "lambda_std_curvature": self.lam_std_curvature, "lambda_std_jackknife": self.lam_std_jackknife,
                "present": self.present, "image_size": list(self.image_size), "centre": self.centre.tolist(),
                "centre_source": "given" if self.centre_px is not None else "image centre",
                "scale": self.scale, "num_pairs": self.num_pairs, "num_points": self.num_points,
                "sigma_px": self.sigma_px, "cost_at_zero": self.cost_at_zero,
                "cost_at_estimate": self.cost_at_estimate, "corner_shift_px": self.corner_shift_px,
                "ruled_out": self.ruled_out, "reason": self.reason, "num_failed": self.num_failed,
                "time_s": self.time_s}


def _centre_of(image_size, centre=None) -> np.ndarray:
    """(2,) the distortion centre: ``centre`` where given, else the image centre (w/2, h/2)."""
    w, h = image_size
    return np.array([w / 2.0, h / 2.0]) if centre is None else np.asarray(centre, dtype=float).reshape(2)


def _corners(image_size) -> np.ndarray:
    w, h = image_size
    return np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]], dtype=float)


def corner_shift_fraction(lam: float, image_size, lam2: float = 0.0, centre=None) -> float:
    """How far the division model with ``lam`` (and ``lam2``) moves the image corner farthest from its centre
    (default the image centre), as a fraction of its distance to the centre: |(D − 1)/D| there,
    D = 1 + λ r² + λ₂ r⁴ (inf where D ≤ 0 at the corner or halfway to it: the model folds before the corner)."""
    w, h = image_size
    c = _centre_of(image_size, centre)
    r2 = float(np.max(np.sum((_corners(image_size) - c) ** 2, axis=1))) / float(max(w, h)) ** 2  # units of r
    D = 1 + lam * r2 + lam2 * r2 ** 2
    if D <= 0 or 1 + lam * r2 / 4 + lam2 * r2 ** 2 / 16 <= 0:
        return float("inf")
    return float(abs((D - 1) / D))


def _size(image_size) -> tuple[int, int]:
    w, h = check_image_size(image_size)
    return (int(round(w)), int(round(h))) if float(w).is_integer() and float(h).is_integer() else (w, h)


# ----------------------------------------------------------------------------------------------------
# the model


def _check_xy(xy, what: str = "xy") -> np.ndarray:
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ScrewcalError(f"{what} must be an (n, 2) array of pixels, got shape {xy.shape}")
    return xy


def undistort_points(xy, model: DivisionModel) -> np.ndarray:
    """Undistort pixels with a division model: x_u = c + (x_d − c) / (1 + λ r_d² + λ₂ r_d⁴).

    Args:
        xy: (n, 2) distorted pixels (COLMAP convention).
        model: the :class:`DivisionModel` (its ``lam``, ``lam2``; 0 gives the points back).
    Returns:
        (n, 2) undistorted pixels; NaN where 1 + λ r² + λ₂ r⁴ ≤ 0 (beyond the model's valid radius).
    """
    xy = _check_xy(xy)
    c, s = model.centre, model.scale
    p = (xy - c) / s
    r2 = np.sum(p * p, axis=1)
    D = 1.0 + model.lam * r2 + model.lam2 * r2 ** 2
    out = c + s * p / np.where(D > 0, D, np.nan)[:, None]
    return out


def distort_points(xy_u, model: DivisionModel) -> np.ndarray:
    """The inverse of :func:`undistort_points` (λ₂ = 0: closed form r_d = (1 − √(1 − 4 λ r_u²)) / (2 λ r_u);
    else Newton's method on r_d = r_u (1 + λ r_d² + λ₂ r_d⁴), started from the closed form's root).

    Args:
        xy_u: (n, 2) undistorted pixels.
        model: the :class:`DivisionModel`.
    Returns:
        (n, 2) distorted pixels; NaN where the radius has no preimage on the branch through the centre.
    """
    xy_u = _check_xy(xy_u, "xy_u")
    c, s, lam, lam2 = model.centre, model.scale, model.lam, model.lam2
    u = (xy_u - c) / s
    ru = np.linalg.norm(u, axis=1)
    if lam == 0 and lam2 == 0:
        return xy_u.copy()
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if lam != 0:
            disc = 1.0 - 4.0 * lam * ru ** 2
            rd = np.where(ru > 0, (1.0 - np.sqrt(np.where(disc >= 0, disc, np.nan)))
                          / (2.0 * lam * np.where(ru > 0, ru, 1.0)), 0.0)
        else:
            rd = ru.copy()
        if lam2 != 0:
            rd = np.where(np.isfinite(rd), rd, ru)
            for _ in range(50):  # g(r) = r − r_u (1 + λ r² + λ₂ r⁴) = 0, on the branch where g' > 0
                g = rd - ru * (1.0 + lam * rd ** 2 + lam2 * rd ** 4)
                dg = 1.0 - ru * (2.0 * lam * rd + 4.0 * lam2 * rd ** 3)
                step = g / np.where(dg > 0, dg, np.nan)
                rd = rd - step
                if np.all(~np.isfinite(step) | (np.abs(step) < 1e-15)):
                    break
            D = 1.0 + lam * rd ** 2 + lam2 * rd ** 4
            ok = (D > 0) & (1.0 - ru * (2.0 * lam * rd + 4.0 * lam2 * rd ** 3) > 0)
            rd = np.where(ok & (np.abs(rd - ru * D) < 1e-12), rd, np.nan)
        factor = np.where(ru > 0, rd / np.where(ru > 0, ru, 1.0), 1.0)
    return c + s * u * factor[:, None]


def division_to_colmap(model: DivisionModel, K, image_size, colmap_model: str = "SIMPLE_RADIAL",
                       grid: int = 41) -> list[float]:
    """COLMAP polynomial coefficients that best reproduce a division model over the image.

    COLMAP: x_d = x_u (1 + k1 r_u² + k2 r_u⁴) on focal-normalised coordinates (K⁻¹ x, centred at K's
    principal point).  The division model's (x_d, x_u) pairs on a grid×grid lattice over the distorted image
    are mapped through K⁻¹ and k is the linear least-squares fit of d − u = u (k1 |u|² + k2 |u|⁴).

    Args:
        model: the :class:`DivisionModel` (λ = 0 gives zeros).
        K: (3, 3) pinhole K (pixels) of the undistorted keypoints, e.g. the calibration on corrected F's.
        image_size: (width, height) in pixels.
        colmap_model: "SIMPLE_RADIAL" (returns [k]) or "RADIAL" (returns [k1, k2]).
        grid: lattice points per side (41).
    Returns:
        list of 1 (SIMPLE_RADIAL) or 2 (RADIAL) floats.
    Raises:
        ScrewcalError: an unknown model, a bad K or image size.
    """
    if colmap_model not in COLMAP_MODELS:
        raise ScrewcalError(f"colmap_model must be one of {', '.join(COLMAP_MODELS)}, got {colmap_model!r}")
    w, h = check_image_size(image_size)
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ScrewcalError(f"K must be a finite 3x3 matrix with positive focal lengths, got shape {K.shape}")
    if int(grid) != grid or grid < 3:
        raise ScrewcalError(f"grid must be an integer >= 3, got {grid!r}")
    n_k = 1 if colmap_model == "SIMPLE_RADIAL" else 2
    if model.lam == 0:
        return [0.0] * n_k
    gx, gy = np.meshgrid(np.linspace(0.0, w, int(grid)), np.linspace(0.0, h, int(grid)))
    xd = np.c_[gx.ravel(), gy.ravel()]
    xu = undistort_points(xd, model)
    ok = np.isfinite(xu).all(axis=1)
    Kinv = np.linalg.inv(K / K[2, 2])
    d = (np.c_[xd[ok], np.ones(ok.sum())] @ Kinv.T)[:, :2]
    u = (np.c_[xu[ok], np.ones(ok.sum())] @ Kinv.T)[:, :2]
    r2 = np.sum(u * u, axis=1)
    cols = [u * r2[:, None]] + ([u * (r2 ** 2)[:, None]] if n_k == 2 else [])
    A = np.stack([c.ravel() for c in cols], axis=1)
    b = (d - u).ravel()
    k, *_ = np.linalg.lstsq(A, b, rcond=None)
    return [float(v) for v in k]


# ----------------------------------------------------------------------------------------------------
# estimation


@dataclass
class _PairBatch:
    """The pairs of one camera stacked for a vectorised cost: zero-padded to the largest pair, with a mask."""

    p1: np.ndarray  # (P, N, 2) normalised distorted coordinates (x − c) / s, zero rows past each pair's n
    p2: np.ndarray
    r1: np.ndarray  # (P, N) r²
    r2: np.ndarray
    mask: np.ndarray  # (P, N) 1.0 for a real match, 0.0 for padding
    n: np.ndarray  # (P,) matches per pair

    def __len__(self) -> int:
        return len(self.n)


def _hartley(u: np.ndarray, mask: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(P, 3, 3) Hartley normalisations of the masked point sets u (P, N, 2)."""
    c = np.einsum("pni,pn->pi", u, mask) / n[:, None]
    d = np.einsum("pn,pn->p", np.sqrt(np.sum((u - c[:, None, :]) ** 2, axis=2)), mask) / n
    s = np.where(d > 0, np.sqrt(2.0) / np.where(d > 0, d, 1.0), 1.0)
    T = np.zeros((len(n), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, 0, 2] = -s * c[:, 0]
    T[:, 1, 2] = -s * c[:, 1]
    T[:, 2, 2] = 1.0
    return T


def _rank2(F: np.ndarray) -> np.ndarray:
    """Nearest rank-2 matrices of a stack (P, 3, 3) in the Frobenius norm."""
    U, sv, Vt = np.linalg.svd(F)
    sv[:, 2] = 0.0
    return (U * sv[:, None, :]) @ Vt


def _pair_costs(pb: _PairBatch, lam: float, opt: DistortionOptions, scale: float,
                lam2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per pair at (λ, λ₂), its F profiled out: (robust cost, sum of squared Sampson distances in px²), each (P,).

    A pair whose undistortion 1 + λ r² + λ₂ r⁴ is not positive at one of its points costs inf.
    """
    m = pb.mask
    valid = m > 0
    D1 = 1.0 + lam * pb.r1 + lam2 * pb.r1 ** 2
    D2 = 1.0 + lam * pb.r2 + lam2 * pb.r2 ** 2
    G1 = 2.0 * (lam + 2.0 * lam2 * pb.r1)  # ∂D/∂p = G p
    G2 = 2.0 * (lam + 2.0 * lam2 * pb.r2)
    bad = np.any(valid & ((D1 <= 0) | (D2 <= 0)), axis=1)
    D1 = np.where(D1 > 0, D1, 1.0)
    D2 = np.where(D2 > 0, D2, 1.0)
    u1 = pb.p1 / D1[..., None]
    u2 = pb.p2 / D2[..., None]
    T1, T2 = _hartley(u1, m, pb.n), _hartley(u2, m, pb.n)
    one = np.ones(m.shape + (1,))
    h1 = np.concatenate([u1, one], axis=2)
    h2 = np.concatenate([u2, one], axis=2)
    n1 = h1 @ np.transpose(T1, (0, 2, 1))
    n2 = h2 @ np.transpose(T2, (0, 2, 1))
    P, N = m.shape
    A = (n2[:, :, :, None] * n1[:, :, None, :]).reshape(P, N, 9)  # rows of Fitzgibbon's A(λ), normalised
    tau2 = (opt.robust_scale_px / scale) ** 2

    def dot(a, b):  # row-wise dot products over the last axis (faster than np.sum on an axis of 2 or 3)
        out = a[..., 0] * b[..., 0]
        for i in range(1, a.shape[-1]):
            out = out + a[..., i] * b[..., i]
        return out

    def sampson(F):
        Fu1 = h1 @ np.transpose(F, (0, 2, 1))  # F u1
        Ftu2 = h2 @ F  # Fᵀ u2
        g = dot(h2, Fu1)
        a1, a2 = Ftu2[..., :2], Fu1[..., :2]
        # Jacobians of the undistortion u = p / D, D = 1 + λ|p|² + λ₂|p|⁴, ∂D/∂p = G p with G = 2(λ + 2λ₂|p|²):
        # J = I/D − G p pᵀ / D²; Jᵀ a = a / D − G p (p·a) / D²
        j1 = a1 / D1[..., None] - (G1 * dot(pb.p1, a1) / D1 ** 2)[..., None] * pb.p1
        j2 = a2 / D2[..., None] - (G2 * dot(pb.p2, a2) / D2 ** 2)[..., None] * pb.p2
        den = np.maximum(dot(j1, j1) + dot(j2, j2), 1e-300)
        d2 = np.where(valid, g * g / den, 0.0)
        return d2, den

    w = m.copy()
    F = None
    for _ in range(int(opt.irls_iterations) + 1):
        # smallest eigenvector of each 9×9 weighted normal matrix (Hartley-normalised: well conditioned)
        _, V = np.linalg.eigh(np.transpose(A * w[..., None], (0, 2, 1)) @ A)
        Fn = _rank2(V[:, :, 0].reshape(P, 3, 3))
        F = np.transpose(T2, (0, 2, 1)) @ Fn @ T1
        d2, den = sampson(F)
        # weight of the algebraic residual: 1/|∇g|² (Sampson) × Cauchy weight 1/(1 + d²/τ²); in the
        # normalised coordinates the algebraic residual of a row is g / (‖T2‖‖T1‖) up to a constant factor
        w = m / (den * (1.0 + d2 / tau2))
        w = w / np.max(w, axis=1, keepdims=True)
    d2, _ = sampson(F)
    d2_px = d2 * scale ** 2
    tau2_px = opt.robust_scale_px ** 2
    cost = np.sum(tau2_px * np.log1p(d2_px / tau2_px), axis=1)
    ssq = np.sum(d2_px, axis=1)
    cost[bad] = np.inf
    ssq[bad] = np.inf
    return cost, ssq


def _prepare_pairs(correspondences, size, opt: DistortionOptions, centre=None) -> _PairBatch:
    w, h = size
    c = _centre_of(size, centre)
    s = float(max(w, h))
    rng = np.random.default_rng(int(opt.seed))
    out = []
    try:
        items = list(correspondences)
    except TypeError:
        raise ScrewcalError("correspondences must be a sequence of (x1, x2) pairs of (n, 2) arrays") from None
    for k, item in enumerate(items):
        try:
            x1, x2 = item
        except (TypeError, ValueError):
            raise ScrewcalError(f"correspondences[{k}] must be a pair (x1, x2) of (n, 2) arrays") from None
        x1 = np.asarray(x1, dtype=float)
        x2 = np.asarray(x2, dtype=float)
        if x1.ndim != 2 or x1.shape[1:] != (2,) or x2.shape != x1.shape:
            raise ScrewcalError(f"correspondences[{k}]: x1 and x2 must be (n, 2) arrays of one shape, got "
                                f"{x1.shape} and {x2.shape}")
        ok = np.isfinite(x1).all(axis=1) & np.isfinite(x2).all(axis=1)
        x1, x2 = x1[ok], x2[ok]
        if len(x1) < opt.min_points_per_pair:
            continue
        if len(x1) > opt.max_points_per_pair:
            sel = np.sort(rng.choice(len(x1), opt.max_points_per_pair, replace=False))
            x1, x2 = x1[sel], x2[sel]
        out.append(((x1 - c) / s, (x2 - c) / s))
    n = np.array([len(p1) for p1, _ in out], dtype=int)
    N = int(n.max()) if len(out) else 0
    p1s, p2s, mask = np.zeros((len(out), N, 2)), np.zeros((len(out), N, 2)), np.zeros((len(out), N))
    for k, (p1, p2) in enumerate(out):
        p1s[k, :len(p1)], p2s[k, :len(p2)], mask[k, :len(p1)] = p1, p2, 1.0
    return _PairBatch(p1s, p2s, np.sum(p1s ** 2, axis=2), np.sum(p2s ** 2, axis=2), mask, n)


def _derivatives2(per_pair, theta: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pair gradients (P, 2) and Hessians (P, 2, 2) of the profile costs at θ = (λ, λ₂), by central
    differences on a 3×3 stencil of steps h (2,)."""
    f = {}
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            f[i, j] = per_pair(theta[0] + i * h[0], theta[1] + j * h[1])
    g = np.stack([(f[1, 0] - f[-1, 0]) / (2 * h[0]), (f[0, 1] - f[0, -1]) / (2 * h[1])], axis=1)
    H11 = (f[1, 0] - 2 * f[0, 0] + f[-1, 0]) / h[0] ** 2
    H22 = (f[0, 1] - 2 * f[0, 0] + f[0, -1]) / h[1] ** 2
    H12 = (f[1, 1] - f[1, -1] - f[-1, 1] + f[-1, -1]) / (4 * h[0] * h[1])
    H = np.stack([np.stack([H11, H12], axis=1), np.stack([H12, H22], axis=1)], axis=1)
    return g, H


def _joint_fit(per_pair, lam_hat: float, sigma2: float, opt: DistortionOptions) -> dict | None:
    """(λ, λ₂) minimising the summed profile cost, by Newton steps from (λ̂, 0) on finite-difference derivatives
    (halved while the cost does not drop), with the covariance of the estimate: the curvature's 2σ̂² H⁻¹ and
    the jackknife over pairs (leave-one-pair-out minima by one Newton step, θ₋ₖ = θ − (H − Hₖ)⁻¹ (g − gₖ)).
    None where the Hessian is not positive definite or a cost is not finite."""
    h = np.array([opt.derivative_step, 2.0 * opt.derivative_step])  # r⁴ ≤ r² / 2 over a 3:2 image
    total = lambda t: float(np.sum(per_pair(t[0], t[1])))  # noqa: E731
    convex = lambda A: bool(np.all(np.isfinite(A)) and np.all(np.linalg.eigvalsh(A) > 0))  # noqa: E731
    theta = np.array([lam_hat, 0.0])
    for _ in range(6):
        g, H = _derivatives2(per_pair, theta, h)
        G, Hs = g.sum(axis=0), H.sum(axis=0)
        if not convex(Hs):
            return None
        step = -np.linalg.solve(Hs, G)
        c0 = total(theta)
        for _ in range(6):
            if total(theta + step) <= c0:
                break
            step = step / 2
        else:
            break
        theta = theta + step
        if float(step @ Hs @ step) < 1e-4 * 2 * sigma2:  # within 0.01 σ of the optimum (Mahalanobis)
            break
    g, H = _derivatives2(per_pair, theta, h)
    G, Hs = g.sum(axis=0), H.sum(axis=0)
    if not convex(Hs):
        return None
    cov_curv = 2.0 * sigma2 * np.linalg.inv(Hs)
    K = len(g)
    cov_jack = np.full((2, 2), np.nan)
    if K >= 4:
        try:
            loo = np.stack([theta - np.linalg.solve(Hs - H[k], G - g[k]) for k in range(K)])
            d = loo - loo.mean(axis=0)
            cov_jack = (K - 1) / K * d.T @ d
        except np.linalg.LinAlgError:
            cov_jack = np.full((2, 2), np.inf)
    std2 = float(np.nanmax([np.sqrt(cov_curv[1, 1]), np.sqrt(cov_jack[1, 1])]))
    return {"theta": theta, "cost": total(theta), "std2": std2}


def estimate_division_model(correspondences: Sequence[tuple[np.ndarray, np.ndarray]], image_size,
                            *, options: DistortionOptions | None = None, centre=None) -> DivisionModel:
    """One division-model λ for a camera from the correspondences of all its pairs (each pair its own F).

    Args:
        correspondences: per pair, (x1, x2): two (n, 2) arrays of matching DISTORTED pixels (COLMAP
            convention, x2ᵀ F x1 = 0), e.g. the inlier matches of :func:`read_inlier_correspondences`.
            Rows with NaN are dropped; pairs with fewer than ``min_points_per_pair`` rows are left out.
        image_size: (width, height) in pixels.
        options: :class:`DistortionOptions`.
        centre: (2,) distortion centre in pixels (default None: the image centre).
    Returns:
        :class:`DivisionModel` with ``lam`` = the estimate when distortion is present
        (|λ̂| > detection_sigmas·σ_λ), else 0.0 (``lam_estimate`` and ``lam_std`` are reported either way).
    Raises:
        ScrewcalError: bad options, image size or correspondence arrays.
    """
    t0 = time.perf_counter()
    opt = (options or DistortionOptions()).check()
    size = _size(image_size)
    if centre is not None:
        centre = np.asarray(centre, dtype=float)
        if centre.shape != (2,) or not np.all(np.isfinite(centre)):
            raise ScrewcalError(f"centre must be a finite (x, y) pixel position, got {centre!r}")
        centre_px = (float(centre[0]), float(centre[1]))
    else:
        centre_px = None
    pairs = _prepare_pairs(correspondences, size, opt, centre)
    s = float(max(size))
    n_pts = int(pairs.n.sum())
    if len(pairs) < opt.min_pairs:
        return DivisionModel(0.0, size, num_pairs=len(pairs), num_points=n_pts, centre_px=centre_px,
                             reason=f"too few pairs with {opt.min_points_per_pair}+ matches ({len(pairs)} < "
                                    f"{opt.min_pairs}): λ = 0 kept", time_s=time.perf_counter() - t0)

    evaluated: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}  # (λ, λ₂) -> per-pair (cost, ssq)

    def evaluate(lam: float, lam2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        key = (float(lam), float(lam2))
        if key not in evaluated:
            evaluated[key] = _pair_costs(pairs, key[0], opt, s, lam2=key[1])
        return evaluated[key]

    def per_pair(lam: float) -> np.ndarray:
        return evaluate(lam)[0]

    def total(lam: float) -> float:
        v = float(np.sum(per_pair(lam)))
        return v if np.isfinite(v) else 1e300

    b = float(opt.lambda_bound)
    grid = np.linspace(-b, b, int(opt.grid_points))
    costs = np.array([total(g) for g in grid])
    i = int(np.argmin(costs))
    step = grid[1] - grid[0]
    lo, hi = max(-b, grid[i] - step), min(b, grid[i] + step)
    res = scipy.optimize.minimize_scalar(total, bounds=(lo, hi), method="bounded",
                                         options={"xatol": float(opt.xtol)})
    lam_hat = float(res.x)
    if total(lam_hat) > costs[i]:
        lam_hat = float(grid[i])
    # derivatives of the per-pair profile costs at λ̂ (central differences, inside the search range)
    hstep = float(opt.derivative_step)
    lam_c = float(np.clip(lam_hat, -b + hstep, b - hstep))
    cm, c0, cp = per_pair(lam_c - hstep), per_pair(lam_c), per_pair(lam_c + hstep)
    d1 = (cp - cm) / (2 * hstep)
    d2 = (cp - 2 * c0 + cm) / hstep ** 2
    D1, D2 = float(d1.sum()), float(d2.sum())
    cost_hat, ssq_hat = evaluate(lam_hat)
    ssq = float(ssq_hat.sum())
    dof = max(1, n_pts - 1 - 7 * len(pairs))
    sigma2 = float(cost_hat.sum()) / dof  # robust residual variance (px², ≈ Σd²/dof for small d)
    std_curv = float(np.sqrt(2.0 * sigma2 / D2)) if D2 > 0 else float("inf")
    std_jack = float("nan")
    K = len(pairs)
    if K >= 3 and D2 > 0:
        den = D2 - d2
        with np.errstate(divide="ignore", invalid="ignore"):
            loo = lam_hat - (D1 - d1) / den
        if np.all(den > 0) and np.all(np.isfinite(loo)):
            std_jack = float(np.sqrt((K - 1) / K * np.sum((loo - loo.mean()) ** 2)))
        else:
            std_jack = float("inf")
    lam_std = float(np.nanmax([std_curv, std_jack]))
    present = bool(np.isfinite(lam_std) and abs(lam_hat) > opt.detection_sigmas * lam_std)
    edge = abs(abs(lam_hat) - b) < 2 * hstep
    corner_fraction = corner_shift_fraction(lam_hat, size, centre=centre)
    half = opt.detection_sigmas * lam_std
    ruled_out = bool(np.isfinite(half) and max(corner_shift_fraction(lam_hat - half, size, centre=centre),
                                               corner_shift_fraction(lam_hat + half, size, centre=centre))
                     < opt.min_corner_shift_fraction)
    if present and edge:
        present = False
        reason = f"λ at the search bound ±{b:g}: not a moderate radial distortion, λ = 0 kept"
    elif present and corner_fraction < opt.min_corner_shift_fraction:
        present = False
        reason = (f"|λ| = {abs(lam_hat):.3g} > {opt.detection_sigmas:g} σ_λ but it moves the corner by only "
                  f"{100 * corner_fraction:.2g} % (< {100 * opt.min_corner_shift_fraction:g} %): λ = 0 kept")
    elif present:
        reason = f"|λ| = {abs(lam_hat):.3g} > {opt.detection_sigmas:g} σ_λ ({lam_std:.2g})"
    else:
        reason = f"|λ| = {abs(lam_hat):.3g} ≤ {opt.detection_sigmas:g} σ_λ ({lam_std:.2g}): λ = 0 kept"
    if not present:
        reason += ("; ruled out (within ±{0:g} σ_λ the corner moves < {1:g} %)" if ruled_out else
                   "; not ruled out (within ±{0:g} σ_λ the corner may move ≥ {1:g} %)").format(
                       opt.detection_sigmas, 100 * opt.min_corner_shift_fraction)
    lam_apply, lam2, lam2_est, lam2_std, cost_est = (lam_hat if present else 0.0), 0.0, float("nan"), \
        float("nan"), total(lam_hat)
    if present and opt.second_term:
        fit = _joint_fit(lambda a, b: evaluate(a, b)[0], lam_hat, sigma2, opt)
        if fit is None:
            reason += "; λ₂ not estimable (the joint cost is not convex there): one-parameter model"
        else:
            lam2_est, lam2_std = float(fit["theta"][1]), fit["std2"]
            folds = not np.isfinite(corner_shift_fraction(fit["theta"][0], size, fit["theta"][1], centre))
            if np.isfinite(lam2_std) and abs(lam2_est) > opt.detection_sigmas * lam2_std and not folds \
                    and fit["cost"] < cost_est:
                lam_apply, lam2, cost_est = float(fit["theta"][0]), lam2_est, fit["cost"]
                reason += (f"; |λ₂| = {abs(lam2_est):.3g} > {opt.detection_sigmas:g} σ_λ₂ ({lam2_std:.2g}): "
                           f"two-parameter model, λ = {lam_apply:.4g}")
            else:
                reason += (f"; λ₂ = {lam2_est:.3g} ± {lam2_std:.2g} not told from 0"
                           f"{' (or the model folds before the corner)' if folds else ''}: one-parameter model")
    model = DivisionModel(
        lam=lam_apply, image_size=size, lam_estimate=lam_hat, lam_std=lam_std,
        present=present, num_pairs=K, num_points=n_pts, sigma_px=float(np.sqrt(ssq / max(1, n_pts))),
        cost_at_zero=total(0.0), cost_at_estimate=cost_est, reason=reason,
        time_s=time.perf_counter() - t0, lam_std_curvature=std_curv, lam_std_jackknife=std_jack,
        ruled_out=ruled_out and not present, lam2=lam2, lam2_estimate=lam2_est, lam2_std=lam2_std,
        centre_px=centre_px)
    log.info("%s", model.line())
    return model


# ----------------------------------------------------------------------------------------------------
# database


def read_inlier_correspondences(database_path: str | os.PathLike, camera_id: int,
                                pairs: Sequence[tuple[int, int]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The inlier matches of image pairs as pixel correspondences, read from a private copy of the database.

    Args:
        database_path: a COLMAP database (never modified: pycolmap opens a temporary copy).
        camera_id: the camera both images of every pair must have.
        pairs: (image_id1, image_id2) per pair, in either order.
    Returns:
        per pair, (x1, x2): (n, 2) float64 keypoint pixels (as stored, i.e. distorted) of image_id1 and
        image_id2 in that order, one row per two-view-geometry inlier match.
    Raises:
        ScrewcalError: unreadable database, an image that is missing or of another camera, a pair without a
        two-view geometry.
    """
    path = Path(database_path)
    if not path.is_file():
        raise ScrewcalError(f"database not found: {path}")
    try:
        pairs = [(int(a), int(b)) for a, b in pairs]
    except (TypeError, ValueError):
        raise ScrewcalError("pairs must be (image_id1, image_id2) integer tuples") from None
    out: list[tuple[np.ndarray, np.ndarray]] = []
    with _open_private_copy(path) as db:
        try:
            images = {int(im.image_id): int(im.camera_id) for im in db.read_all_images()}
        except Exception as exc:
            raise ScrewcalError(f"not a readable COLMAP database: {path} ({' '.join(str(exc).split())})") from None
        kps: dict[int, np.ndarray] = {}

        def kp(i: int) -> np.ndarray:
            if i not in kps:
                kps[i] = np.asarray(db.read_keypoints(i), dtype=float)[:, :2]
            return kps[i]

        for a, b in pairs:
            for i in (a, b):
                if i not in images:
                    raise ScrewcalError(f"database {path}: no image {i}")
                if images[i] != int(camera_id):
                    raise ScrewcalError(f"database {path}: image {i} belongs to camera {images[i]}, not "
                                        f"{camera_id}")
            if a == b:
                raise ScrewcalError(f"pair ({a}, {b}) pairs an image with itself")
            lo, hi = min(a, b), max(a, b)
            if not db.exists_two_view_geometry(lo, hi):
                raise ScrewcalError(f"database {path}: no two-view geometry for images ({a}, {b})")
            g = db.read_two_view_geometry(lo, hi)
            m = np.asarray(g.inlier_matches).reshape(-1, 2).astype(np.int64)
            if len(m) and (m.min() < 0 or m[:, 0].max() >= len(kp(lo)) or m[:, 1].max() >= len(kp(hi))):
                raise ScrewcalError(f"database {path}: inlier matches of ({lo}, {hi}) index missing keypoints")
            x_lo, x_hi = kp(lo)[m[:, 0]], kp(hi)[m[:, 1]]
            out.append((x_lo, x_hi) if a == lo else (x_hi, x_lo))
    return out


def _camera_of(pairs: Sequence[PairGeometry], cameras) -> CameraInfo:
    ids = {int(p.camera_id) for p in pairs}
    if len(ids) != 1:
        raise ScrewcalError(f"correct_pairs needs the pairs of one camera, got camera ids {sorted(ids)}")
    cid = ids.pop()
    if isinstance(cameras, CameraInfo):
        cam = cameras
    elif isinstance(cameras, Mapping):
        if cid not in cameras:
            raise ScrewcalError(f"camera {cid} of the pairs is not among the cameras given")
        cam = cameras[cid]
    else:
        raise ScrewcalError("cameras must be a CameraInfo or a mapping camera_id -> CameraInfo")
    if int(cam.camera_id) != cid:
        raise ScrewcalError(f"the pairs are of camera {cid}, the camera given is {cam.camera_id}")
    return cam


def _stores_distortion(cam: CameraInfo) -> bool:
    if cam.undistorted_with:
        return True
    try:
        extra = [int(i) for i in cam.pycolmap_camera().extra_params_idxs()]
    except Exception:  # an unknown model: be safe, treat it as storing distortion
        return True
    return bool(extra) and bool(np.any(np.asarray(cam.params, float)[extra] != 0.0))


def estimation_pairs(pairs: Sequence[PairGeometry]) -> list[PairGeometry]:
    """The pairs the distortion is estimated from: all but the plane-dominated ones (an F from their raw
    matches, whose inlier matches are the plane's)."""
    return [p for p in pairs if p.source != OFF_PLANE_SOURCE]


def correct_pairs(pairs: Sequence[PairGeometry], cameras: Mapping[int, CameraInfo] | CameraInfo,
                  database_path: str | os.PathLike,
                  options: DistortionOptions | None = None, *,
                  centre=None, correspondences=None) -> tuple[list[PairGeometry], DivisionModel]:
    """Estimate one camera's radial distortion from its pairs and, if present, re-estimate their F's.

    Args:
        pairs: the :class:`PairGeometry` list of ONE camera (``read_database(...).pairs[camera_id]``).
        cameras: ``read_database(...).cameras`` (or the camera's :class:`CameraInfo`).
        database_path: the database the pairs were read from (read on a private copy; never modified).
        options: :class:`DistortionOptions`.
        centre: (2,) distortion centre in pixels (default None: the image centre; see
            :func:`estimate_division_model`).
        correspondences: the inlier correspondences of :func:`estimation_pairs` (``pairs``), as
            :func:`read_inlier_correspondences` gives them, where already read (default None: read here).
    Returns:
        (new_pairs, model).  When the camera stores distortion (any non-zero extra parameter: its keypoints
        were already undistorted by read_database) or has fewer than ``min_pairs`` pairs, or when the
        distortion is judged absent, new_pairs is a copy of ``pairs`` (same F's) and ``model.lam`` = 0.
        Otherwise every pair's F is re-estimated (:func:`colmap_io.reestimate_fundamental`) on the
        division-undistorted inlier keypoints, with source ``"reestimated-undistorted"``; pairs whose F fails
        are left out (``model.num_failed``), and so are plane-dominated pairs (source
        ``"reestimated_off_plane"``: they never enter the distortion estimate).  Those F's are of the undistorted pixels x_u: the K calibrated
        from them is the pinhole K of COLMAP's undistorted coordinates (see :func:`division_to_colmap`).
    Raises:
        ScrewcalError: bad options, pairs of several cameras, a camera missing, an unreadable database.
    """
    t0 = time.perf_counter()
    opt = (options or DistortionOptions()).check()
    pairs = list(pairs)
    if not pairs:
        raise ScrewcalError("correct_pairs needs at least one pair")
    for p in pairs:
        if not isinstance(p, PairGeometry):
            raise ScrewcalError(f"pairs must be colmap_io.PairGeometry objects, got {type(p).__name__}")
    cam = _camera_of(pairs, cameras)
    size = (int(cam.width), int(cam.height))
    unchanged = [PairGeometry(**{**p.__dict__, "F": np.array(p.F, dtype=float)}) for p in pairs]
    if _stores_distortion(cam):
        return unchanged, DivisionModel(0.0, size, reason=f"camera {cam.camera_id} stores its distortion "
                                        f"({cam.model_name}): keypoints already undistorted, nothing to do",
                                        time_s=time.perf_counter() - t0)
    general = estimation_pairs(pairs)
    if not general:
        return unchanged, DivisionModel(0.0, size, reason="only plane-dominated pairs: distortion not estimated",
                                        time_s=time.perf_counter() - t0)
    if correspondences is None:
        corr = read_inlier_correspondences(database_path, cam.camera_id,
                                           [(p.image_id1, p.image_id2) for p in general])
    elif len(correspondences) != len(general):
        raise ScrewcalError(f"correspondences must have one entry per estimation pair ({len(general)}), got "
                            f"{len(correspondences)}")
    else:
        corr = list(correspondences)
    model = estimate_division_model(corr, size, options=opt, centre=centre)
    if not model.present:
        model.time_s = time.perf_counter() - t0
        return unchanged, model
    new: list[PairGeometry] = []
    failed = 0
    for p, (x1, x2) in zip(general, corr):
        u1, u2 = undistort_points(x1, model), undistort_points(x2, model)
        ok = np.isfinite(u1).all(axis=1) & np.isfinite(u2).all(axis=1)
        F = reestimate_fundamental(u1[ok], u2[ok], threshold=opt.reestimate_threshold_px)
        if F is None:
            failed += 1
            continue
        new.append(PairGeometry(image_id1=p.image_id1, image_id2=p.image_id2, camera_id=p.camera_id,
                                F=np.asarray(F, dtype=float), num_inliers=p.num_inliers,
                                config_name=p.config_name, source=CORRECTED_SOURCE))
    model.num_failed = failed
    model.time_s = time.perf_counter() - t0
    log.info("camera %d: %d F's re-estimated on undistorted keypoints (%d failed) in %.1f s", cam.camera_id,
             len(new), failed, model.time_s)
    return new, model
