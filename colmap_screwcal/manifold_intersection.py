"""Self-calibration by intersecting screw-transform manifolds (paper §4), then a robust refinement.

Each fundamental matrix F_i defines a 3-D manifold M_i in the 5-D space of calibration matrices, parametrised by
the screw parameters (κ, θ, γ) of §3.1.  The true K lies on all of them.  :func:`calibrate` is a composition of
stages, each in its own function (and module) that can be read and tested alone:

1. Inputs: normalised image coordinates (pixels / max(w, h), origin at the image centre; image_coords) and the
   K-space coordinates v = (log fx, log(fy/fx), skew/fx, cx, cy) of kspace, where a voxel means the same
   relative accuracy everywhere.
2. Search space from the priors (priors.search_space): the first search volume V is the box of plausible
   cameras (``CalibrationOptions.search_box``), narrowed and cut down in dimension by the priors.
3. Voting and zoom (§4 steps 1–6, voting.vote_and_zoom): the manifolds are sketched by retraction
   (retraction.retract), vote in ``bins``⁵ voxels, and the volume is halved around the winner.
4. Hyperplane intersection (§4 linearisation, voting.initial_estimate).
5. Beyond the paper, robust refinement (refinement.robust_refinement): soft-L1-like (Cauchy) nonlinear least
   squares on every pair's Mendonça–Cipolla residual, outlier pairs rejected by their residual.
6. Uncertainty (refinement.uncertainty): the covariance of K from the Jacobian, in pixels.
7. Assessment (:func:`assess`): confidence, degeneracy (a near-null direction of the Jacobian, no manifold in
   the volume, too few pairs) and warnings, returned in the result (nothing is printed or warned).

Every tuned constant is a field of :class:`CalibrationOptions` (calibration_options).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import screw_transform as st
from .calibration_options import SEARCH_BOX, CalibrationOptions
from .errors import ScrewcalError
from .image_coords import check_image_size, normalising_transform
from .kspace import PARAM_NAMES, K_of_v, mc_residuals, v_of_K
from .priors import Prior, PriorContext, SearchSpace, search_space
from .refinement import Refinement, Uncertainty, no_refinement, robust_refinement, uncertainty
from .retraction import conic_frame, retract, select_parts
from .voting import Start, Voting, initial_estimate, vote_and_zoom, voting_subset

__all__ = ["Calibration", "ScrewcalWarning", "calibrate", "assess", "retract", "mc_residuals", "sketch_manifolds",
           "SEARCH_BOX"]

_TINY = 1e-300  # a guard against division by zero, not a tuned constant

NO_VOTES = "no manifold reached the search volume"
FEW_PAIRS = "fewer than {} usable pairs"
UNDETERMINED_DIRECTION = "a direction of K is not determined"


class ScrewcalWarning(UserWarning):
    """The data do not determine K well (degenerate layout, too few pairs, many outliers).

    :func:`calibrate` never warns itself: its messages are in ``Calibration.warnings``; callers that want
    Python warnings call :meth:`Calibration.emit_warnings`.
    """


@dataclass
class Calibration:
    """The result of :func:`calibrate`.  K is in pixels with K[2, 2] = 1; m is the number of pairs."""

    K: np.ndarray  # (3, 3)
    K_std: np.ndarray  # (3, 3) std of each entry of K, pixels
    covariance: np.ndarray  # (5, 5) over (fx, fy, skew, cx, cy), pixels²
    confidence: float  # in [0, 1]
    principal_point_determined: bool
    pairs_used: np.ndarray  # indices of the inlier pairs
    pairs_rejected: np.ndarray  # indices of the outlier pairs
    theta: np.ndarray  # (m,) radians (nan where the pair gave no screw)
    gamma: np.ndarray  # (m,) rise in units of the camera's distance to the axis
    axis_vanishing_point: np.ndarray  # (m, 3) homogeneous pixel coordinates of h3 (unit norm)
    residuals: np.ndarray  # (m,) the Mendonça–Cipolla residual (σ1 − σ2)/(σ1 + σ2) of Kᵀ F K at K
    diagnostics: dict  # levels, votes, region_half_width, voting_pairs, samples_per_level, K_voting, …
    warnings: list[str]
    f_rel_std: float = float("nan")  # relative std of fx
    degenerate: bool = False  # the data leave K (partly) undetermined
    degeneracy: str | None = None  # what is undetermined (NO_VOTES, FEW_PAIRS, UNDETERMINED_DIRECTION) or None
    covariance_clustered: np.ndarray | None = None  # (5, 5) cluster-robust covariance (calibrate's groups=)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def principal_point(self) -> tuple[float, float]:
        return float(self.K[0, 2]), float(self.K[1, 2])

    def emit_warnings(self, stacklevel: int = 2) -> None:
        """Emit every message of ``warnings`` as a :class:`ScrewcalWarning`."""
        import warnings

        for msg in self.warnings:
            warnings.warn(msg, ScrewcalWarning, stacklevel=stacklevel + 1)

    def summary(self) -> dict:
        """A JSON-ready summary."""
        return {
            "K": self.K.tolist(),
            "std": dict(zip(PARAM_NAMES, np.sqrt(np.diag(self.covariance)).tolist())),
            "confidence": self.confidence,
            "f_rel_std": self.f_rel_std,
            "degenerate": self.degenerate,
            "degeneracy": self.degeneracy,
            "principal_point_determined": self.principal_point_determined,
            "pairs_used": self.pairs_used.tolist(),
            "pairs_rejected": self.pairs_rejected.tolist(),
            "warnings": self.warnings,
            "time_s": self.diagnostics.get("time_s"),
        }


# ----------------------------------------------------------------------------------------------------------
# Inputs


@dataclass(frozen=True)
class _Data:
    """The checked inputs."""

    F: np.ndarray  # (m, 3, 3) pixels
    image_size: tuple[float, float]
    T: np.ndarray  # (3, 3) normalised → pixels
    parts: st.FundamentalParts  # the normalised F's decomposed, batch (m,)
    conic: tuple  # conic_frame(parts)
    weights: np.ndarray  # (m,) mean 1


def _check_inputs(fundamentals, image_size):
    """Validated F's (pixels), (w, h), the normalising transform T and the parts of the normalised F's."""
    w, h = check_image_size(image_size)
    if fundamentals is None or len(fundamentals) == 0:
        raise ScrewcalError("no fundamental matrices given")
    F = np.asarray(fundamentals, dtype=float)
    if F.ndim != 3 or F.shape[1:] != (3, 3):
        raise ScrewcalError(f"fundamental matrices must have shape (n, 3, 3), got {F.shape}")
    if len(F) < 2:
        raise ScrewcalError("calibration needs at least 2 fundamental matrices (3 or more without priors)")
    valid, reason = st._fundamental_validity(F)
    if not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        raise ScrewcalError(f"fundamental matrix {i} {st._REASONS[int(reason[i])]}")
    T = normalising_transform((w, h))
    return F, (w, h), T, st.decompose_fundamental(np.swapaxes(T, 0, 1)[None] @ F @ T[None])


def _prepare(fundamentals, image_size, weights) -> _Data:
    F, size, T, parts = _check_inputs(fundamentals, image_size)
    m = len(F)
    wts = np.ones(m) if weights is None else np.asarray(weights, float)
    if wts.shape != (m,) or not np.all(np.isfinite(wts)) or np.any(wts < 0):
        raise ScrewcalError(f"weights must be {m} non-negative finite numbers")
    return _Data(F=F, image_size=size, T=T, parts=parts, conic=conic_frame(parts),
                 weights=wts / max(wts.mean(), _TINY))


def _checked_options(options) -> CalibrationOptions:
    if options is None:
        options = CalibrationOptions()
    elif not isinstance(options, CalibrationOptions):
        raise ScrewcalError(f"options must be a CalibrationOptions, got {type(options).__name__}")
    options.check()
    return options


# ----------------------------------------------------------------------------------------------------------
# Assessment


@dataclass
class Assessment:
    """How far the result can be trusted."""

    confidence: float
    principal_point_determined: bool
    f_rel_std: float
    degenerate: bool
    degeneracy: str | None
    warnings: list[str] = field(default_factory=list)


def assess(K_pix: np.ndarray, unc: Uncertainty, fit: Refinement, start: Start, space: SearchSpace, n_pairs: int,
           width: float, options: CalibrationOptions) -> Assessment:
    """Confidence, degeneracy and warnings of a calibration.

    Args:
        K_pix: (3, 3) the estimate in pixels; unc: its uncertainty; fit: the refinement; start: the §4 estimate;
        space: the search space; n_pairs: m; width: image width in pixels; options: the tuned constants.
    Returns:
        Assessment: confidence = inlier fraction × exp(−f_rel_std / confidence_focal_scale), 0 when degenerate.
    """
    msgs = []
    if start.no_votes:  # e.g. pure turntable motion (γ = 0 for every pair) leaves the scale of h3 undetermined
        msgs.append("degenerate data: no screw-transform manifold reached the search volume (pure turntable "
                    "motion or inconsistent fundamental matrices); K is not determined")
    n_used = len(fit.used)
    std = unc.std
    f_rel = std[0] / K_pix[0, 0]
    inlier_frac = n_used / n_pairs
    confidence = inlier_frac * float(np.exp(-f_rel / options.confidence_focal_scale))
    few_pairs = n_used < options.min_pairs and not space.skew_and_aspect_fixed
    sv = unc.singular_values
    rank_deficient = sv is not None and bool(sv[-1] < options.degeneracy_ratio * sv[0])
    jacobian_degenerate = sv is not None and (rank_deficient or few_pairs)
    if few_pairs:
        msgs.append(f"only {n_used} usable pairs: K is not determined without priors")
        confidence = 0.0
    if start.no_votes:
        confidence = 0.0
    elif jacobian_degenerate:
        msgs.append("degenerate data: some direction of K is not determined by these fundamental "
                    "matrices (e.g. all optical axes through one point, or pure turntable motion)")
        confidence = 0.0
    elif f_rel > options.focal_warning_rel_std:
        msgs.append(f"focal length poorly determined (relative std {f_rel:.1%})")
    if inlier_frac < options.outlier_warning_fraction:
        msgs.append(f"{n_pairs - n_used} of {n_pairs} pairs rejected as outliers")
    limit = options.principal_point_determined_fraction * width
    pp_det = bool(std[3] < limit and std[4] < limit and not jacobian_degenerate)
    degeneracy = (NO_VOTES if start.no_votes else FEW_PAIRS.format(options.min_pairs) if few_pairs
                  else UNDETERMINED_DIRECTION if rank_deficient else None)
    return Assessment(confidence=float(confidence), principal_point_determined=pp_det, f_rel_std=float(f_rel),
                      degenerate=degeneracy is not None, degeneracy=degeneracy, warnings=msgs)


def _screw_parameters(data: _Data, space: SearchSpace, Kn: np.ndarray, options: CalibrationOptions):
    """Per-pair (θ, γ, h3 in pixels, unit norm) at the solution Kn (normalised units)."""
    _, ok, th, ga, h3 = retract(data.parts, Kn[None], theta_known=space.theta_known, conic=data.conic,
                                min_theta=options.min_rotation_angle)
    h3_pix = h3 @ data.T.T
    h3_pix = h3_pix / np.linalg.norm(h3_pix, axis=-1, keepdims=True)
    return np.where(ok, th, np.nan), np.where(ok, ga, np.nan), h3_pix


def _result(data: _Data, space: SearchSpace, voting: Voting, start: Start, fit: Refinement, unc: Uncertainty,
            options: CalibrationOptions, t0: float) -> Calibration:
    """The Calibration of the stages' outputs."""
    Kn = K_of_v(fit.v)
    K_pix = data.T @ Kn
    K_pix = K_pix / K_pix[2, 2]
    K_std = np.zeros((3, 3))
    K_std[0, 0], K_std[1, 1], K_std[0, 1], K_std[0, 2], K_std[1, 2] = unc.std
    theta, gamma, h3_pix = _screw_parameters(data, space, Kn, options)
    a = assess(K_pix, unc, fit, start, space, len(data.F), data.image_size[0], options)
    diagnostics = {
        "levels": voting.levels,
        "votes": [lv["winner_votes"] for lv in voting.levels],
        "region_half_width": [lv["half_width"] for lv in voting.levels],
        "voting_pairs": voting.vote_idx.tolist(),
        "samples_per_level": voting.n_samples,
        "K_voting": (data.T @ K_of_v(start.v)).tolist(),
        "hyperplane_manifolds": len(start.hyperplane_manifolds),
        "flatness": start.flatness.tolist(),
        "time_s": time.perf_counter() - t0,
        "normaliser": data.T.tolist(),
    }
    return Calibration(
        K=K_pix, K_std=K_std, covariance=unc.covariance, confidence=a.confidence,
        principal_point_determined=a.principal_point_determined, pairs_used=fit.used, pairs_rejected=fit.rejected,
        theta=theta, gamma=gamma, axis_vanishing_point=h3_pix, residuals=fit.per_pair, diagnostics=diagnostics,
        warnings=a.warnings, f_rel_std=a.f_rel_std, degenerate=a.degenerate, degeneracy=a.degeneracy,
        covariance_clustered=unc.clustered,
    )


# ----------------------------------------------------------------------------------------------------------
# The public entry point


def calibrate(
    fundamentals,
    image_size,
    *,
    pairs=None,
    weights=None,
    priors: Sequence[Prior] = (),
    options: CalibrationOptions | None = None,
    seed: int = 0,
    start_K=None,
    groups=None,
) -> Calibration:
    """The full K of one camera from fundamental matrices between pairs of its images.

    Args:
        fundamentals: (m, 3, 3) F with x_jᵀ F x_i = 0 (COLMAP's x2ᵀ F x1 = 0), pixel coordinates; m ≥ 2.
        image_size: (width, height) in pixels.
        pairs: optional (m, 2) image indices per F (to spread the voting subset over the images).
        weights: optional (m,) non-negative per-pair weights (e.g. inlier counts).
        priors: prior objects: ZeroSkew(), UnitAspect(), PrincipalPoint(cx, cy, sigma_px),
            RotationAngles({pair: θ}), FocalLength(f_px, sigma_px) (colmap_screwcal.priors).
        options: the tuned constants (default ``CalibrationOptions()``), checked first.
        seed: the random draws of the voting are seeded.
        start_K: (3, 3) K in pixels: skip the voting and refine from it (e.g. to re-calibrate under extra priors
            from an earlier result).
        groups: optional (m,) integer cluster of every pair (pairs whose errors may be correlated, e.g. pairs of
            one block of a sequence's images): ``Calibration.covariance_clustered`` is then the cluster-robust
            covariance too (refinement._clustered_v).
    Returns:
        Calibration; its ``warnings``, ``confidence``, ``degenerate`` and ``degeneracy`` say how far to trust it.
    Raises:
        ScrewcalError: bad input (one line naming the problem).
    """
    t0 = time.perf_counter()
    opts = _checked_options(options)
    data = _prepare(fundamentals, image_size, weights)
    m = len(data.F)
    space = search_space(priors, PriorContext(data.image_size, m, data.parts, data.conic, opts))
    rng = np.random.default_rng(seed)
    vote_idx = voting_subset(m, opts.max_voting_pairs, pairs, rng)
    voting = vote_and_zoom(data.parts, space, vote_idx, opts, rng, opts.max_levels if start_K is None else 0)
    start = initial_estimate(voting, space, data.T, start_K, opts)
    if opts.refine:  # started from the §4 estimate and from the zoom centres of levels 1 .. extra_starts
        starts = [start.v] + list(reversed(voting.centres[1:1 + opts.extra_starts]))
        fit = robust_refinement(data.parts.F, data.weights, space, starts, opts)
    else:
        fit = no_refinement(start.v, space, m)
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != (m,):
            raise ScrewcalError(f"groups must have one label per fundamental matrix ({m}), got shape {groups.shape}")
    unc = uncertainty(fit, space, data.T, opts, groups=groups)
    return _result(data, space, voting, start, fit, unc, opts, t0)


def sketch_manifolds(fundamentals, image_size, K, *, relative_half_width: float = 0.1, n: int = 400,
                     seed: int = 0) -> np.ndarray:
    """Points of each F's manifold near K, for figures.

    The volume is K ± relative_half_width in the coordinates v (relative in focal and aspect, a fraction of
    max(w, h) in the principal point).

    Args:
        fundamentals: (m, 3, 3) F in pixels; image_size: (width, height); K: (3, 3) in pixels.
    Returns:
        (m, n, 5) array of (fx, fy, skew, cx, cy) in pixels (NaN where a draw did not land within the volume).
    """
    F_pix, _, T, parts = _check_inputs(fundamentals, image_size)
    parts = select_parts(parts, slice(None), add_axis=True)
    Kn = np.linalg.inv(T) @ np.asarray(K, float)
    centre = v_of_K(Kn / Kn[2, 2])
    half = np.full(5, relative_half_width)
    rng = np.random.default_rng(seed)
    v_s = centre + rng.uniform(-1, 1, size=(len(F_pix), n, 5)) * half
    Kp, ok, _, _, _ = retract(parts, K_of_v(v_s))
    vp = v_of_K(Kp)
    ok &= np.all(np.abs(vp - centre) <= 2 * half, axis=-1)
    Kpix = T @ K_of_v(vp)
    out = np.stack([Kpix[..., 0, 0], Kpix[..., 1, 1], Kpix[..., 0, 1], Kpix[..., 0, 2], Kpix[..., 1, 2]], axis=-1)
    out[~ok] = np.nan
    return out
