"""One camera of a database: model selection, the principal-point and focal priors, and the trust decision.

:func:`calibrate_camera` is the public camera-level entry; the pipeline and Python users call the same
function. The steps:

1. The five-parameter calibration (fx, fy, skew, cx, cy) from the camera's fundamental matrices
   (:func:`manifold_intersection.calibrate`), with a Gaussian focal prior where the database holds one
   (``has_prior_focal_length``, from EXIF).
2. Model selection: where the skew is within ``model_selection_sigmas``·σ of 0, or the aspect fy/fx within as
   many σ of 1, the camera is re-calibrated with that constraint (the data cannot tell the difference).
3. COLMAP's assumption that the principal point is the image centre joins as a weak Gaussian prior where the
   data do not contradict it (a χ² test, :mod:`intrinsics_fusion`): on narrow fields of view the F's say
   little about the principal point and the centre is the better guess; on crops they contradict it.
4. Trust: the calibration is trusted when no degeneracy is detected and its stated focal accuracy
   ``trust_sigmas``·σ_f/f is within ``trust_max_focal_error`` (defaults 3 and 2 %: a trusted focal length is
   within 2 % at three standard deviations). Degenerate motions are named: fewer than 3 usable pairs, a
   direction of K the F's do not determine, rotation angles near zero (pure translation, e.g. forward
   driving), all rotation axes parallel (orbit and turntable captures), a plane-dominated scene.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from . import intrinsics_fusion as fusion
from .colmap_io import BACKUP_SUFFIX, CameraInfo, PairGeometry
from .database_write import read_cameras
from .errors import ScrewcalError
from .fundamental import median_rotation_deg, rotation_from_symmetry
from .manifold_intersection import Calibration, calibrate
from .priors import FocalLength, UnitAspect, ZeroSkew

__all__ = ["CameraCalibrationOptions", "CameraCalibration", "calibrate_camera", "stored_focal_prior",
           "WEIGHTS"]

WEIGHTS = ("inliers", "none")


@dataclass
class CameraCalibrationOptions:
    """Settings of :func:`calibrate_camera` (defaults documented at each field).

    weights: pair weights, "inliers" (the inlier count; measured better once F's are re-estimated) or "none".
    min_pairs: fewest usable pairs for a calibration without priors (3: five unknowns, two equations a pair).
    model_selection_sigmas: skew / aspect are constrained to 0 / 1 where the estimate is within this many σ
        (3).
    trust_max_focal_error, trust_sigmas: trusted when trust_sigmas·σ_f/f ≤ trust_max_focal_error (3, 0.02).
    exif_focal_sigma: relative σ of a focal prior stored in the database (0.05: EXIF focal lengths and
        sensor sizes are typically good to a few %).
    exif_contradiction_sigmas: the focal prior is contradicted, and the camera calibrated again without it, where
        the calibration with it lands more than this many of the prior's σ from it (3): the F's pulled the
        focal length where the prior says it cannot be (a crop keeps its uncropped photograph's EXIF, and COLMAP
        reads a focal about 2/3 of the true one from it: tests/test_camera_calibration.py). Not where the
        calibration without the prior names a critical configuration: those F's hold no focal length to
        contradict it with (measured on dtu-scan37's corner crop with its EXIF: 13σ from the prior, and 77 %
        from the true focal length without it).
    min_rotation_deg: the motion counts as pure translation when the median rotation angle of the used pairs
        is below this (1°; the screw constraint on K vanishes as θ → 0), under the calibrated K or under
        COLMAP's own guess (f = 1.2·max(w, h), centred principal point): a focal the F's do not determine
        can inflate every angle (kitti-seq1's corner crop: f 161 px for 707, median θ above 1°; at COLMAP's
        guess 0.36°, where every benchmark scene that is not a drive measures 5.6° or more).
    max_axis_spread_deg: the rotation axes count as parallel (orbit / turntable) when every pair's axis is
        within this angle of their mean direction (5°).
    planar_fraction: the scene counts as plane-dominated when at least this fraction of the verified pairs
        is PLANAR / PANORAMIC / PLANAR_OR_PANORAMIC (0.5).
    axes_meet_fraction: the optical axes count as meeting in one point (orbit and object captures, and forward
        motion, where the principal point is the epipole) when the principal point lies, in the median pair,
        within this fraction of max(w, h) of its own epipolar lines (0.005: measured 0.3 px on a synthetic
        orbit and 1.6 px on DTU's sphere capture against 60–210 px on the Strecha scenes and their crops and a
        synthetic facade); the F's then do not determine the focal length (Bougnoux; Sturm's critical
        motions).
    fusion: :class:`intrinsics_fusion.FusionOptions` (the centre prior's σ and the χ² level).
    cluster_groups: in forward motion, the principal point's covariance is also estimated cluster-robustly
        (the sandwich over this many contiguous blocks of images, a pair in the block of its first image: the
        infinitesimal jackknife over the blocks; 8; below 2: not at all), and the larger of it and the stated one
        (the stated one inflated in each direction where the clustered one is larger) is what the pipeline tests
        bundle adjustment's principal point against. A sequence's pairs share images, so their residuals are
        correlated, which the Jacobian's covariance ignores. Not the delete-a-group jackknife it replaces: where
        one block holds the turn a drive's principal point rests on, deleting it leaves that point undetermined
        and the re-solved estimate lands in another minimum (kitti-seq1-barrel-corner: two of eight blocks sent it
        ~300 px away, a jackknife σ of (343, 82) px against an error of (3, 13) px; clustered (7.0, 4.1) px).
        Measured (stated → clustered σ of cy, error of cy, seed 0): the synthetic street 1.06 → 1.25 px, 2.6 px;
        forward-barrel 1.0 → 2.2 px, 6.3 px; kitti-seq1 1.7 → 3.7 px, 12 px.
    seed: seed of the calibration's random draws (0).
    """

    weights: str = "inliers"
    min_pairs: int = 3
    model_selection_sigmas: float = 3.0
    trust_max_focal_error: float = 0.02
    trust_sigmas: float = 3.0
    exif_focal_sigma: float = 0.05
    exif_contradiction_sigmas: float = 3.0
    min_rotation_deg: float = 1.0
    max_axis_spread_deg: float = 5.0
    planar_fraction: float = 0.5
    axes_meet_fraction: float = 0.005
    fusion: fusion.FusionOptions = field(default_factory=fusion.FusionOptions)
    cluster_groups: int = 8
    seed: int = 0

    def check(self) -> "CameraCalibrationOptions":
        if self.weights not in WEIGHTS:
            raise ScrewcalError(f"unknown weights {self.weights!r}: use one of {', '.join(WEIGHTS)}")
        if int(self.min_pairs) < 2:
            raise ScrewcalError(f"min_pairs must be at least 2, got {self.min_pairs}")
        for name in ("model_selection_sigmas", "trust_max_focal_error", "trust_sigmas", "exif_focal_sigma",
                     "exif_contradiction_sigmas", "min_rotation_deg", "max_axis_spread_deg", "planar_fraction", "axes_meet_fraction"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ScrewcalError(f"CameraCalibrationOptions.{name} must be a positive number, got {v}")
        v = self.cluster_groups
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ScrewcalError(f"CameraCalibrationOptions.cluster_groups must be an integer >= 0, got {v!r}")
        self.fusion.check()
        return self


@dataclass
class CameraCalibration:
    """The calibration of one camera and the decision taken on it.

    K / K_std / covariance: the estimate (pixels), its standard deviations and 5×5 covariance over
    (fx, fy, skew, cx, cy). trusted: whether it may act as a calibration (written and used as the mapping's
    start); trust_reasons: why not (empty when trusted). degeneracies: named degenerate motions or scenes.
    """

    camera_id: int
    image_size: tuple[int, int]
    K: np.ndarray
    K_std: np.ndarray
    covariance: np.ndarray
    confidence: float
    trusted: bool
    trust_reasons: list[str]
    degeneracies: list[str]
    focal_rel_std: float
    principal_point_std: float
    principal_point_source: str  # "data", "data + centre prior"
    model_constraints: list[str]
    K_full: np.ndarray
    K_full_std: np.ndarray
    focal_prior: dict | None
    num_pairs: int
    pairs_used: int
    pairs_rejected: int
    calibration: Calibration
    fundamentals: np.ndarray
    image_pairs: list[tuple[int, int]]
    camera: CameraInfo
    warnings: list[str] = field(default_factory=list)
    time_s: float = 0.0
    distortion: object | None = None  # distortion.DivisionModel found and undone before calibrating, if any
    distortion_test: object | None = None  # the distortion.DivisionModel of the test, whatever its verdict
    distortion_absent: bool = False  # the distortion test ran on this camera and rules out a distortion worth
    # modelling (DivisionModel.ruled_out: an equivalence test, not merely |λ| ≤ 3σ)
    forward_motion: bool = False  # near-pure translation named (the pipeline's mapper "auto" may map it globally)
    principal_point_cov_clustered: np.ndarray | None = None  # (2, 2), forward motion only (cluster_groups)

    @property
    def critical(self) -> bool:
        """Whether a critical configuration was named (a ``"degenerate: …"`` trust reason): the F's cannot
        determine K there, so the calibration carries no information on what they leave open."""
        return any(r.startswith("degenerate") for r in self.trust_reasons)

    def principal_point_test_covariance(self) -> np.ndarray:
        """(2, 2) covariance of (cx, cy) to test another estimate against: the stated one S, inflated where the
        clustered one J is larger: the smallest M with M ⪰ S and M ⪰ J of the form S^½ U max(Λ, 1) Uᵀ S^½, where
        U Λ Uᵀ = S^-½ J S^-½ (so no direction is tested more strictly than either covariance says)."""
        S = np.asarray(self.covariance, float)[3:5, 3:5]
        J = self.principal_point_cov_clustered
        if J is None or not np.all(np.isfinite(J)) or not np.all(np.isfinite(S)):
            return S
        w, V = np.linalg.eigh(S)
        if np.min(w) <= 0:
            return S + np.asarray(J, float)
        root, inv_root = (V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T
        lam, U = np.linalg.eigh(inv_root @ np.asarray(J, float) @ inv_root)
        M = root @ (U * np.maximum(lam, 1.0)) @ U.T @ root
        return 0.5 * (M + M.T)

    def line(self) -> str:
        K = self.K
        state = "trusted" if self.trusted else "NOT trusted"
        return (f"camera {self.camera_id}: fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f} "
                f"(σ_f {100 * self.focal_rel_std:.2g} %) {state}; {self.pairs_used} pairs, "
                f"{self.pairs_rejected} rejected")

    def summary(self) -> dict:
        K, S = self.K, self.K_std
        return {
            "camera_id": self.camera_id, "image_size": list(self.image_size), "K": K.tolist(),
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "skew": float(K[0, 1]),
            "std": {"fx": float(S[0, 0]), "fy": float(S[1, 1]), "skew": float(S[0, 1]),
                    "cx": float(S[0, 2]), "cy": float(S[1, 2])},
            "covariance": self.covariance.tolist(),
            "confidence": self.confidence,
            "trusted": self.trusted, "trust_reasons": list(self.trust_reasons),
            "forward_motion": self.forward_motion,
            "principal_point_std_clustered_px": (None if self.principal_point_cov_clustered is None else
                                                 np.sqrt(np.diag(self.principal_point_cov_clustered)).tolist()),
            "degeneracies": list(self.degeneracies),
            "focal_rel_std": self.focal_rel_std, "principal_point_std_px": self.principal_point_std,
            "principal_point_source": self.principal_point_source,
            "model_constraints": list(self.model_constraints),
            "K_full": self.K_full.tolist(), "K_full_std": self.K_full_std.tolist(),
            "focal_prior": self.focal_prior,
            "num_pairs": self.num_pairs, "pairs_used": self.pairs_used, "pairs_rejected": self.pairs_rejected,
            "rejected_image_pairs": [list(self.image_pairs[i]) for i in self.calibration.pairs_rejected.tolist()],
            "K_stored": self.camera.K.tolist(), "model_stored": self.camera.model_name,
            "keypoints_undistorted_with": getattr(self.camera, "undistorted_with", None),
            "distortion_found": None if self.distortion is None else self.distortion.summary(),
            "distortion_test": None if self.distortion_test is None else self.distortion_test.summary(),
            "warnings": list(self.warnings), "time_s": self.time_s,
        }


def stored_focal_prior(database_path: str | Path, camera_id: int) -> float | None:
    """The focal length a database camera holds as a prior (``prior_focal_length`` set, e.g. from EXIF).

    Read with SQLite only (:func:`database_write.read_cameras`; pycolmap would migrate the file). Where screwcal's backup exists the
    camera is read from it: that is the camera as COLMAP made it, before screwcal wrote its own K.
    Returns None when the camera holds no prior.
    """
    path = Path(database_path)
    backup = Path(str(path) + BACKUP_SUFFIX)
    camera = read_cameras(backup if backup.is_file() else path).get(int(camera_id))
    if camera is None or not camera[4]:
        return None
    params = camera[1]
    return float(params[0]) if len(params) else None


def _run(Fs, size, ids, weights, priors, seed, start_K=None, groups=None) -> Calibration:
    return calibrate(Fs, size, pairs=ids, weights=weights, priors=tuple(priors), seed=seed, start_K=start_K,
                     groups=groups)


def image_blocks(ids, G: int) -> np.ndarray | None:
    """(m,) block of every pair: the camera's images (sorted by id, i.e. in capture order for a sequence) cut
    into G contiguous blocks, a pair in the block of its first image; None below 2 blocks or 2 images a block."""
    ids = np.asarray(ids).reshape(-1, 2)
    images = np.unique(ids)
    if G < 2 or len(images) < 2 * G:
        return None
    starts = np.array([b[0] for b in np.array_split(images, G)])
    return np.searchsorted(starts, ids.min(axis=1), side="right") - 1


def _select_model(full: Calibration, sigmas: float) -> dict[str, bool]:
    S = full.K_std
    return {"zero_skew": bool(abs(full.K[0, 1]) < sigmas * S[0, 1]),
            "unit_aspect": bool(abs(full.K[0, 0] - full.K[1, 1]) < sigmas * np.hypot(S[0, 0], S[1, 1]))}


#: The name of the forward-motion degeneracy. Under a pure translation F = K⁻ᵀ[t]ₓK⁻¹ = [e']ₓ (up to scale) holds
#: nothing of K but the epipole (CameraCalibration.forward_motion).
_PURE_TRANSLATION = "near-pure translation"


def _motion_degeneracies(cal: Calibration, K: np.ndarray, opt: CameraCalibrationOptions,
                         Fs: np.ndarray, size, all_pairs_rotation_deg: float | None = None) -> list[str]:
    used = np.asarray(cal.pairs_used, int)
    theta = np.asarray(cal.theta, float)[used]
    # the screw fit has no rotation angle for a pure translation (θ undefined): the symmetry of E measures it
    theta = np.array([th if np.isfinite(th) else rotation_from_symmetry(Fs[i], K) for th, i in zip(theta, used)])
    theta = theta[np.isfinite(theta)]
    med = np.degrees(np.median(theta)) if theta.size else np.inf
    # the same under COLMAP's guess, over every verified pair of the camera where the database gave them (the
    # pair selection prefers rotation), else over these: an undetermined focal can inflate the screw angles
    med_guess = all_pairs_rotation_deg
    if med_guess is None or not np.isfinite(med_guess):
        med_guess = median_rotation_deg(Fs, size)
    out = []
    if min(med, med_guess) < opt.min_rotation_deg:
        where = "" if med <= med_guess else f" under COLMAP's focal guess ({med:.2f}° under the calibrated K)"
        out.append(f"{_PURE_TRANSLATION}: median rotation between views {min(med, med_guess):.2f}°{where} "
                   "(forward motion is critical for self-calibration)")
    h = np.asarray(cal.axis_vanishing_point, float)[used]
    h = h[np.all(np.isfinite(h), axis=1)]
    if len(h) >= 3:
        d = (np.linalg.inv(K) @ h.T).T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d *= np.sign(d @ d[0])[:, None]  # an axis has no sign
        mean = d.mean(axis=0)
        mean /= np.linalg.norm(mean)
        spread = float(np.degrees(np.arccos(np.clip(np.abs(d @ mean), 0, 1))).max())
        if spread < opt.max_axis_spread_deg:
            out.append(f"rotation axes all parallel (within {spread:.1f}°): orbit or turntable capture, "
                       "the focal length is not determined by the fundamental matrices")
    return out


def _axes_meet(Fs: np.ndarray, K: np.ndarray, size, opt: CameraCalibrationOptions) -> list[str]:
    """Named when the principal point is (nearly) on its own epipolar lines: x2 = x1 = p satisfies pᵀ F p = 0
    exactly when the two optical axes meet (or the epipole is the principal point: forward motion)."""
    p = np.array([K[0, 2], K[1, 2], 1.0])
    l2, l1 = Fs @ p, np.swapaxes(Fs, 1, 2) @ p
    d = np.abs(l2 @ p) / np.sqrt(l2[:, 0] ** 2 + l2[:, 1] ** 2 + l1[:, 0] ** 2 + l1[:, 1] ** 2)  # Sampson, px
    med = float(np.median(d))
    if med < opt.axes_meet_fraction * max(size):
        return [f"optical axes meet in one point (the principal point is {med:.2g} px from its epipolar lines in "
                "the median pair: orbit or object capture, or forward motion): the focal length is at best weakly "
                "determined by the fundamental matrices (a near-critical configuration)"]
    return []


def _planar(skipped: dict[str, int], num_pairs: int, opt: CameraCalibrationOptions) -> list[str]:
    planar = sum(v for k, v in skipped.items() if k in ("config_PLANAR", "config_PANORAMIC",
                                                        "config_PLANAR_OR_PANORAMIC"))
    total = planar + num_pairs
    if total and planar / total >= opt.planar_fraction:
        return [f"plane-dominated scene: {planar} of {total} verified pairs are planar or panoramic"]
    return []


def _with_centre_prior(cal: Calibration, size, opt: CameraCalibrationOptions):
    """Fuse the calibration with COLMAP's principal-point-at-centre prior where the two agree (χ² test).

    Returns (K, covariance5, source)."""
    w, h = size
    scale = float(max(w, h))
    ref = fusion.screwcal_observation(cal.K, cal.covariance)
    centre = fusion.centre_observation(w, h, opt.fusion.centre_prior_sigma * scale)
    res = fusion.fuse(ref, [centre], scale=scale, options=opt.fusion)
    if "centre_prior" not in res.used:
        return cal.K, cal.covariance, "data"
    shift = np.abs(res.x[2:] - ref.z[2:]) / np.sqrt(np.clip(np.diag(ref.cov)[2:], 1e-300, None))
    if shift.max() < opt.fusion.min_change_sigma:  # the prior is consistent but changes nothing that matters
        return cal.K, cal.covariance, "data"
    K = cal.K.copy()
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = res.x
    cov = cal.covariance.copy()
    sel = [0, 1, 3, 4]
    cov[np.ix_(sel, sel)] = res.cov
    return K, cov, "data + centre prior"


def calibrate_camera(pairs: Sequence[PairGeometry], camera: CameraInfo, *, skipped: dict[str, int] | None = None,
                     focal_prior: float | None = None,
                     options: CameraCalibrationOptions | None = None) -> CameraCalibration:
    """Calibrate one camera from its verified pairs and decide whether the result can be trusted.

    Args:
        pairs: the camera's pair geometries (colmap_io.read_database), F in pixels.
        camera: the camera as stored in the database.
        skipped: the database read's skipped-pair counts (for the plane-dominated test).
        focal_prior: a focal length in pixels the database holds as a prior (EXIF), or None.
        options: :class:`CameraCalibrationOptions`.

    Returns:
        :class:`CameraCalibration`. Raises ScrewcalError for fewer than ``options.min_pairs`` pairs.
    """
    opt = (options or CameraCalibrationOptions()).check()
    t0 = time.perf_counter()
    cid = camera.camera_id
    if len(pairs) < opt.min_pairs:
        raise ScrewcalError(f"camera {cid}: only {len(pairs)} usable image pair(s), calibration needs at least "
                            f"{opt.min_pairs}")
    Fs = np.stack([p.F for p in pairs])
    ids = [(p.image_id1, p.image_id2) for p in pairs]
    wts = np.array([p.num_inliers for p in pairs], float) if opt.weights == "inliers" else None
    size = camera.image_size
    blocks = image_blocks(ids, int(opt.cluster_groups))

    def fit(base: list):  # the five-parameter calibration, then the model its σ's select
        full = _run(Fs, size, ids, wts, base, opt.seed, groups=blocks)
        square = _select_model(full, opt.model_selection_sigmas)
        constraints = [k for k, v in square.items() if v]
        cal = full
        if constraints:
            extra = ([ZeroSkew()] if square["zero_skew"] else []) + ([UnitAspect()] if square["unit_aspect"] else [])
            cal = _run(Fs, size, ids, wts, base + extra, opt.seed, start_K=full.K, groups=blocks)
            cal.diagnostics.update({k: full.diagnostics[k] for k in
                                    ("levels", "votes", "region_half_width", "K_voting", "voting_pairs")})
            cal.diagnostics["voting_of"] = "the five-parameter calibration (skew and aspect free)"
        return full, constraints, cal

    def degeneracies_of(cal):  # the named degeneracies of a calibration, its K, covariance and centre-prior source
        K, cov, pp_source = _with_centre_prior(cal, size, opt)
        found = []
        if getattr(cal, "degenerate", False):
            found.append(str(getattr(cal, "degeneracy", None) or "a direction of K is not determined"))
        motion = _motion_degeneracies(cal, K, opt, Fs, size, camera.median_rotation_deg)
        return found + motion + _axes_meet(Fs, K, size, opt), motion, K, cov, pp_source

    sigma_prior = opt.exif_focal_sigma * focal_prior if focal_prior else None
    full, constraints, cal = fit([FocalLength(focal_prior, sigma_prior)] if focal_prior else [])
    prior_off = abs(float(cal.K[0, 0]) - focal_prior) / sigma_prior if focal_prior else 0.0
    contradicted = bool(prior_off > opt.exif_contradiction_sigmas)
    checked = None
    if contradicted:  # unless the F's name a critical configuration: then they hold no focal length to contradict
        refit = fit([])
        checked = degeneracies_of(refit[2])
        if checked[0]:
            contradicted, checked = False, None
        else:
            full, constraints, cal = refit
    degeneracies, motion, K, cov, pp_source = checked or degeneracies_of(cal)
    msgs = list(dict.fromkeys(cal.warnings))  # the final calibration's (the five-parameter one's repeat them)
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    K_std = np.zeros((3, 3))
    K_std[0, 0], K_std[1, 1], K_std[0, 1], K_std[0, 2], K_std[1, 2] = std
    f_rel = float(std[0] / K[0, 0]) if np.isfinite(std[0]) else float("inf")

    named = list(degeneracies)
    forward = any(d.startswith(_PURE_TRANSLATION) for d in motion)
    if named:  # a critical configuration: the Jacobian's curvature is noise, not information on the focal
        std[:2] = np.inf
        K_std[0, 0] = K_std[1, 1] = np.inf
        f_rel = float("inf")
        if focal_prior:  # ... and the database's focal prior is what there is on it: K's focal length is the prior's,
            # its σ still unstated: nothing here checks the prior (a crop's EXIF is 1/3 short: dtu-scan37-exif-corner)
            K = K.copy()
            K[0, 0], K[1, 1] = focal_prior, focal_prior * float(K[1, 1] / K[0, 0])
    degeneracies += _planar(skipped or {}, len(pairs), opt)
    reasons = [f"degenerate: {d}" for d in named]
    if not named and not (opt.trust_sigmas * f_rel <= opt.trust_max_focal_error):
        reasons.append(f"focal length not determined to {100 * opt.trust_max_focal_error:.0f} % at "
                       f"{opt.trust_sigmas:.0f}σ (σ_f = {100 * f_rel:.2g} %)")
    prior_info = None
    if focal_prior:
        rests = bool(named or std[0] >= 0.5 * sigma_prior)
        prior_info = {"focal_px": float(focal_prior), "sigma_px": float(sigma_prior),
                      "posterior_sigma_px": float(std[0]), "rests_on_prior": rests,
                      "contradicted": contradicted, "prior_sigmas_off": float(prior_off),
                      "focal_is_prior": bool(named)}
        if contradicted:
            msgs.append(f"the database's focal prior ({focal_prior:.1f} px) is contradicted by the fundamental "
                        f"matrices (calibrated with it, the focal length lands {prior_off:.1f} of its σ away): "
                        "calibrated without it (a crop keeps its photograph's EXIF)")
        elif named:
            msgs.append(f"the focal length is the database's focal prior ({focal_prior:.1f} px), unchecked: the "
                        "fundamental matrices name a critical configuration and hold no focal length"
                        + (f" (fitted with the prior they pull it {prior_off:.1f} of its σ away: the bias of a "
                           "near-critical configuration)" if prior_off > opt.exif_contradiction_sigmas else ""))
        elif rests:
            msgs.append(f"the focal length rests on the database's focal prior ({focal_prior:.1f} px): "
                        "the fundamental matrices leave it open")
    for k in constraints:
        msgs.append(f"{k.replace('_', ' ')} assumed: the data do not tell it apart")
    if pp_source != "data":
        moved = float(np.hypot(*(K[:2, 2] - cal.K[:2, 2])))
        msgs.append(f"principal point drawn {moved:.2g} px towards the image centre: the data do not contradict "
                    "COLMAP's centred principal point (a weak prior)")
    pp_clustered = (np.asarray(cal.covariance_clustered, float)[3:5, 3:5]
                    if forward and cal.covariance_clustered is not None else None)
    return CameraCalibration(
        camera_id=cid, image_size=tuple(size), K=np.asarray(K, float), K_std=K_std, covariance=cov,
        confidence=float(cal.confidence), trusted=not reasons, trust_reasons=reasons, degeneracies=degeneracies,
        focal_rel_std=f_rel, principal_point_std=float(max(std[3], std[4])), principal_point_source=pp_source,
        model_constraints=constraints, K_full=np.asarray(full.K, float), K_full_std=np.asarray(full.K_std, float),
        focal_prior=prior_info, num_pairs=len(pairs), pairs_used=len(cal.pairs_used),
        pairs_rejected=len(cal.pairs_rejected), calibration=cal, fundamentals=Fs, image_pairs=ids, camera=camera,
        warnings=msgs, time_s=time.perf_counter() - t0, forward_motion=forward,
        principal_point_cov_clustered=pp_clustered)
