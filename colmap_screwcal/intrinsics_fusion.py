"""After mapping: let all the evidence on K decide, by Gaussian fusion tested for consistency.

Three sources of information on the pinhole part x = (fx, fy, cx, cy) of a camera, each a linear Gaussian
observation z = H x + e, e ~ N(0, Σ):

* **bundle adjustment** of the mapped reconstruction with the focal length(s), principal point and distortion
  free (:func:`information_bundle_adjustment`): its estimate and covariance (``pycolmap.estimate_ba_covariance``
  on the camera block, scaled by the residual variance σ̂² = 2·cost / (residuals − effective parameters));
  single-focal models observe the mean focal (fx + fy)/2 only;
* **screwcal's calibration** from the fundamental matrices (its 5×5 covariance, skew dropped);
* **COLMAP's assumption** that the principal point is the image centre, as a weak prior
  (σ = ``FusionOptions.centre_prior_sigma`` · max(w, h)); used before mapping (camera_calibration) and after it
  only with ``FusionOptions.centre_prior_after_mapping``.

Bundle adjustment sees every match, so it is the reference: each other source joins the fusion only if its
innovation against bundle adjustment passes a χ² test at level ``FusionOptions.alpha`` (a source the data
contradict is left out and the report says so). The fused K is the information-weighted mean (the MAP
estimate under the linearised model); a last bundle adjustment then holds it fixed (distortion still free).
Where nothing joins, bundle adjustment's own K stands.

A camera mapped with one focal length (SIMPLE_PINHOLE) is then tested for an aspect ratio
(:func:`aspect_test`): bundle adjustment with fx and fy apart (PINHOLE) against the model as mapped, a likelihood
ratio on one degree of freedom per camera at level ``FusionOptions.alpha``; where the data ask for it, that
bundle adjustment's reconstruction is the result (``FusionOptions.test_aspect``). Last, the fused principal point
is tested against the image centre (:func:`centre_test`, χ², 2 dof): where the data do not reject COLMAP's model,
the principal point is held there and the focal length and distortion re-adjusted (``FusionOptions.test_centre``).
And a camera's distortion terms are selected by the Bayesian information criterion (:func:`distortion_test`): where
bundle adjustment's estimate of them does not beat their BIC penalty, the camera is re-adjusted without them
(``FusionOptions.test_distortion``); where it keeps a SIMPLE_RADIAL camera's k1, the next term, k2, is put to the
same criterion (:func:`radial_term_test`, ``FusionOptions.test_radial_term``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pycolmap
# χ²(k) survival function and (1 − α) quantile, without scipy.stats' 0.3 s import
from scipy.special import chdtrc, chdtri, gammaln

from .errors import ScrewcalError

__all__ = ["FusionOptions", "GaussianObservation", "FusionResult", "fuse", "information_bundle_adjustment",
           "consistency_test", "principal_point_test", "aspect_test", "centre_test", "distortion_test",
           "without_distortion", "radial_term_test", "camera_residuals", "bundle_adjust", "pinhole_of_params",
           "with_pinhole"]

_X_NAMES = ("fx", "fy", "cx", "cy")


@dataclass
class FusionOptions:
    """Settings of the post-mapping fusion.

    alpha: significance level of the χ² consistency test of each source against bundle adjustment
        (default 0.01: a source is rejected when its innovation is beyond the 99 % quantile).
    centre_prior_sigma: σ of COLMAP's principal-point-at-the-centre assumption, as a fraction of max(w, h)
        (default 0.05: real, uncropped cameras have their principal point within a few % of the centre).
    regulariser_sigma: σ, as a fraction of max(w, h), of the very broad prior that keeps directions no source
        observes finite in the consistency tests (default 1.0; centred on bundle adjustment's own estimate, it
        does not move it).
    min_track_length: the fusion's bundle adjustments use the points seen in at least this many images (default
        3, as COLMAP's global mapper, ``track_min_num_views_per_track``); the shorter tracks are held out of them and
        re-solved afterwards with the result's cameras and poses held (:func:`hold_out_short_tracks`; which cameras:
        ``fuse_reconstruction(short_track_cameras=…)``). A two-view point has one degree of redundancy, the
        distance of its match from the epipolar line: a mismatch along the line is invisible, one across it
        within the verification's threshold pulls the two poses, and no third view can expose it. Measured
        (21st session, scripts/probe_short_tracks.py): the two-view points' residual variance per dof is 1.4-179×
        the longer tracks' (median 8×) on 19 of the 21 benchmark models that have any (F test, p ≤ 2e-6); leaving
        them out, fountain-P11-zoom 1.68 / 1.34 → 0.96 / 1.13 and herzjesu-P8-zoom 1.78 / 2.77 → 0.82 / 0.95 the
        best COLMAP mode, the facade 1.08 / 1.10 → 1.05 / 1.09 (docs/raw/short_tracks_s21.md). 2 keeps every
        point (the fusion before the 21st session).
    min_change_sigma: the last bundle adjustment is skipped when the fused K is within this many of bundle
        adjustment's standard deviations of its own K in every entry (default 0.05).
    stop_within_sigma: t > 0 stops the fusion's bundle adjustments once a step lowers the cost by less than t²/dof
        of it (default 0: they run to Ceres' gradient tolerance, as COLMAP's own). The premise — with C = ½Σr² and
        σ² = 2C/dof, an estimate m standard deviations from the optimum still has ½ m² σ² to lose, so the step
        that loses less is within ~t σ — holds for a Gauss–Newton step that reaches the quadratic optimum, not for
        the short damped steps along a nearly flat direction: measured in the 14th session on the synthetic orbit
        (optical axes through one point, the principal point nearly free), t = 0.1 left the rotations at 0.323°
        where the converged adjustment of the same model reaches 0.152° (COLMAP's PINHOLE refine-all 0.150°), and
        on orbit-long 0.159° against 0.081°. On fountain-P11 t = 0.1 saved 12 of 13 iterations, the intrinsics
        0.05–0.09 σ from the converged ones: the time it saves is real, the accuracy it costs is where the data
        leave a direction open.
    centre_prior_after_mapping: whether the centre prior also joins the post-mapping fusion (default False:
        measured on the synthetic orbit, whose principal point is 9 px off-centre, it moved cy 1 px the wrong way
        and doubled the rotation error, 0.040° → 0.093°; before mapping it still draws a principal point the F's
        leave open towards the centre).
    test_aspect: whether a camera mapped with one focal length (SIMPLE_PINHOLE) is tested for fx ≠ fy after the
        fusion (:func:`aspect_test`, default True). The F's cannot tell an aspect of 1.002 from 1 (their σ is
        ~1 % on the Strecha scenes), bundle adjustment can: measured on herzjesu-P8-four (4 photographs, true
        fy/fx 1.0017), holding fx = fy tripled the rotation error against COLMAP's PINHOLE refine-all
        (0.056° against 0.0185°); with the aspect freed 0.0185°.
    aspect_test_steps: at most this many Gauss–Newton steps the aspect test's alternative models (PINHOLE, and
        RADIAL where the aspect passes) take from the mapped model's optimum, until one changes the statistic
        2 ΔC / σ̂² by less than 1 (default 3; 0: each runs to convergence, the likelihood ratio). Rao's score
        statistic is the first step's cost drop on the linearised problem, ½ gᵀ(JᵀJ)⁻¹g: it needs no second
        optimum. Where a step is refused (the linearisation fails along a nearly free direction) or the steps still
        change the statistic, the likelihood ratio decides; a model the test frees is run to convergence either
        way, its reconstruction the result. Measured (22nd session, scripts/probe_aspect_score.py, 31 benchmark
        models, docs/raw/aspect_score_s22.md): the same decisions as the likelihood ratio, in a fraction of its time.
    test_centre: whether the fused principal point is tested against COLMAP's model, the image centre
        (:func:`centre_test`, default True): where the χ² test at level ``alpha`` (2 dof, the fused covariance)
        does not reject the centre, the principal point is held there and the focal length and distortion
        re-adjusted. The nested model the data do not reject is the one estimated: a principal point freed where
        the data leave it open adds its variance to every pose (measured on fountain-P11-zoom, a 1024×768
        centre crop of a 3072×2048 image, field of view 21°: bundle adjustment's principal point 42 and 34 px
        off with a stated σ of 7 / 13 px, the rotations 1.6× COLMAP's default, which holds the centre 23 px
        off). On the 16 other scenes of the 16th session's benchmark the centre is rejected at χ² ≥ 57
        (orbit-long; the facade, 10.8 px off-centre, at 5 423) or the camera is outside the test; the two zoom
        crops give 1.2–3.8 (README, "The 16th session").
    test_distortion: whether each camera's distortion terms are kept only where the Bayesian information criterion
        asks for them (:func:`distortion_test`, default True): whether a lens distorts is a question of which model,
        not of a parameter's value, and a test at a fixed level keeps a term whenever it lowers the cost beyond a
        fixed quantile, however many residuals carry it (BIC's penalty, ln n per parameter, grows with them: the
        criterion is consistent, a fixed-level test keeps a spurious term with probability α at any n). A k the data
        cannot tell from 0 still moves the poses where the geometry leaves it nearly free: measured on the
        flat-field drone survey (nadir-flat: parallel optical axes over a plane, the "doming" of nadir surveys),
        k1 = −0.00022 ± 0.00016 (χ² 1.75 against ln n = 12.3), rotation error 0.0176°, without it 0.00494°
        (COLMAP's PINHOLE refine-all 0.00218°). Every lens copy of the benchmark keeps its terms (χ² 155 to 10⁶);
        dropped elsewhere: nadir (χ² 0.016; rotations +13 %), a portrait camera of herzjesu-P8 (1.32; centres +7 %),
        fountain-P11-zoom (3.4–5.8 against 9.8; centres +10 %); herzjesu-P8-zoom keeps its k at 8.9–10.4 against
        8.8 (docs/raw/bic_distortion_s19.md).
    test_radial_term: whether a SIMPLE_RADIAL camera whose k1 BIC kept is tested for the next radial term, k2
        (:func:`radial_term_test`, default True: the same criterion one model up, SIMPLE_PINHOLE ⊂ SIMPLE_RADIAL ⊂
        RADIAL; the cameras so tested in one adjustment, against Σ ln n); where the likelihood ratio beats it the
        fusion runs again with the cameras as RADIAL (its information bundle adjustment, screwcal's K, the tests).
        Such cameras are the ones the database keeps as COLMAP's (untrusted, mapped from its SIMPLE_RADIAL) and
        lenses whose F's found one term.
    """

    alpha: float = 0.01
    min_track_length: int = 3
    centre_prior_sigma: float = 0.05
    regulariser_sigma: float = 1.0
    min_change_sigma: float = 0.05
    stop_within_sigma: float = 0.0
    centre_prior_after_mapping: bool = False
    test_aspect: bool = True
    aspect_test_steps: int = 3
    test_centre: bool = True
    test_distortion: bool = True
    test_radial_term: bool = True

    def check(self) -> "FusionOptions":
        if not 0 < self.alpha < 1:
            raise ScrewcalError(f"FusionOptions.alpha must lie in (0, 1), got {self.alpha}")
        for name, low in (("min_track_length", 2), ("aspect_test_steps", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ScrewcalError(f"FusionOptions.{name} must be an integer >= {low}, got {v!r}")
        for name in ("centre_prior_sigma", "regulariser_sigma", "min_change_sigma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ScrewcalError(f"FusionOptions.{name} must be a positive number, got {v}")
        v = self.stop_within_sigma
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v >= 0):
            raise ScrewcalError(f"FusionOptions.stop_within_sigma must be a number >= 0, got {v!r}")
        return self


@dataclass
class GaussianObservation:
    """z = H x + e, e ~ N(0, cov), over x = (fx, fy, cx, cy) in pixels.

    Attributes:
        name: the source ("bundle_adjustment", "screwcal", "centre_prior").
        z: (k,) observed values.
        H: (k, 4) observation matrix.
        cov: (k, k) covariance, pixels².
    """

    name: str
    z: np.ndarray
    H: np.ndarray
    cov: np.ndarray

    def least_squares(self) -> np.ndarray:
        """(4,) the x minimising |H x − z| (minimum norm where H leaves a direction open, e.g. fx − fy)."""
        return np.linalg.lstsq(self.H, self.z, rcond=None)[0]

    def information(self) -> tuple[np.ndarray, np.ndarray]:
        """(Hᵀ Σ⁻¹ H, Hᵀ Σ⁻¹ z), with Σ's eigenvalues floored at 1e-12 of its largest (a constraint such as
        fx = fy gives a singular Σ: the floor turns it into a very strong, finite observation)."""
        w, V = np.linalg.eigh(0.5 * (self.cov + self.cov.T))
        w = np.maximum(w, max(float(w.max()), 1e-300) * 1e-12)
        Si = (V / w) @ V.T
        return self.H.T @ Si @ self.H, self.H.T @ Si @ self.z


@dataclass
class FusionResult:
    """The fused pinhole parameters and how each source fared.

    Attributes:
        x: (4,) fused (fx, fy, cx, cy).
        cov: (4, 4) its covariance.
        used: names of the sources in the fusion.
        rejected: {name: "χ² = … > …"} for the sources the consistency test left out.
        tests: {name: (statistic, threshold, dof)} for every tested source.
    """

    x: np.ndarray
    cov: np.ndarray
    used: list[str]
    rejected: dict[str, str] = field(default_factory=dict)
    tests: dict[str, tuple[float, float, int]] = field(default_factory=dict)


def _regulariser(reference: GaussianObservation, scale: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A very broad prior N(x₀, (sigma·scale)² I), centred on the reference's own least-squares x₀ (minimum
    norm where it leaves a direction open, e.g. fx − fy for a single focal length), so that it makes the
    information finite without moving the estimate: centred at 0, as it was, it pulled a weakly observed
    focal length towards 0 (measured on the synthetic orbit-long, f = 5·w: by ~0.02 % of f, enough to
    trigger the held-K bundle adjustment, which moved the principal point 5.4 → 9.2 px)."""
    I_reg = np.eye(4) / (sigma * scale) ** 2
    return I_reg, I_reg @ reference.least_squares()


def fuse(reference: GaussianObservation, others: list[GaussianObservation], *, scale: float,
         options: FusionOptions | None = None) -> FusionResult:
    """Fuse the reference observation with each other one that is consistent with it.

    Args:
        reference: bundle adjustment's observation (always used).
        others: candidate sources, each tested on its own against the reference (innovation χ² with as many
            degrees of freedom as the source has rows).
        scale: max(w, h) in pixels (units of the broad regulariser).
        options: :class:`FusionOptions`.

    Returns:
        :class:`FusionResult`.
    """
    opt = (options or FusionOptions()).check()
    I_reg, b_reg = _regulariser(reference, scale, opt.regulariser_sigma)
    I_ref, b_ref = reference.information()
    I_ref = I_ref + I_reg
    cov_ref = np.linalg.inv(I_ref)
    # solved about the reference's own x₀: bundle adjustment's information on a sharp direction and the
    # regulariser's on an open one (fx − fy of a single focal length) can differ by 10¹⁵ on noise-free data, and
    # inv(I)·b with b ~ I·x₀ then loses every digit (measured: a focal of 630 px fused to 608); x₀ + I⁻¹(b − I x₀)
    # keeps them, the bracket being the sources' innovations
    x0 = reference.least_squares()
    x_ref = x0 + np.linalg.solve(I_ref, b_ref + b_reg - I_ref @ x0)
    I_sum, b_sum = I_ref.copy(), b_ref + b_reg
    used, rejected, tests = [reference.name], {}, {}
    for obs in others:
        innovation = obs.z - obs.H @ x_ref
        S = obs.cov + obs.H @ cov_ref @ obs.H.T
        stat = float(innovation @ np.linalg.pinv(S) @ innovation)
        dof = len(obs.z)
        threshold = float(chdtri(dof, opt.alpha))
        tests[obs.name] = (stat, threshold, dof)
        if stat <= threshold:
            I_o, b_o = obs.information()
            I_sum, b_sum = I_sum + I_o, b_sum + b_o
            used.append(obs.name)
        else:
            rejected[obs.name] = f"chi2 = {stat:.3g} > {threshold:.3g} ({dof} dof)"
    cov = np.linalg.inv(I_sum)
    return FusionResult(x=x0 + np.linalg.solve(I_sum, b_sum - I_sum @ x0), cov=cov, used=used, rejected=rejected,
                        tests=tests)


# ----------------------------------------------------------------------------------------------------------
# pycolmap side


def pinhole_of_params(camera: "pycolmap.Camera") -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The pinhole part of a camera's parameters as an observation matrix.

    Returns:
        (z, H, idx): z the focal and principal-point parameters in the model's order, H (k, 4) mapping
        x = (fx, fy, cx, cy) onto them (a single focal length observes (fx + fy)/2), idx their indices in
        ``camera.params``.
    """
    f_idx, pp_idx = list(camera.focal_length_idxs()), list(camera.principal_point_idxs())
    rows = []
    if len(f_idx) == 1:
        rows.append([0.5, 0.5, 0, 0])
    else:
        rows += [[1, 0, 0, 0], [0, 1, 0, 0]]
    rows += [[0, 0, 1, 0], [0, 0, 0, 1]]
    idx = f_idx + pp_idx
    return np.asarray(camera.params, float)[idx], np.asarray(rows, float), idx


def _ba_config(rec: "pycolmap.Reconstruction") -> "pycolmap.BundleAdjustmentConfig":
    cfg = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        cfg.add_image(image_id)
    return cfg


#: Ceres' parameter tolerance in the fusion's bundle adjustments (Ceres' own default, which COLMAP sets to 0):
#: the solver stops once the step it tries is below this fraction of the parameters' norm. With 0 it ends only on
#: an exactly zero step or on the gradient tolerance, and at the optimum Levenberg–Marquardt goes on shrinking its
#: trust region through failed steps. Measured on mapped reconstructions (the information bundle adjustment,
#: covariance included): fountain-P11 16 iterations, 3.1 s → 2 iterations, 1.4 s (1–2 iterations in 6 of 7
#: solves, with and without the covariance; 16 in one: the threads' rounding); herzjesu-P8 10 → 6 iterations, 1.0 → 0.55 s; the final cost equal to 1e-6 and
#: the intrinsics within 1.3e-5 px of the adjustment with tolerance 0, there and on the synthetic orbit and
#: fountain-P11-zoom. A step of 1e-8 of the parameters' norm (~3e-5 px of a 3000 px focal) moves nothing a σ
#: can see (unlike a function tolerance, which stops the short steps along a nearly flat direction:
#: FusionOptions.stop_within_sigma).
STEP_TOLERANCE = 1e-8
#: Ceres' iteration cap in the fusion's bundle adjustments (COLMAP's is 100). An adjustment stopped by its cap is
#: not the optimum its covariance describes: measured on kitti-seq1-corner (18th session's database, seed 0), the
#: information bundle adjustment, freeing the principal point a forward-motion mapping had held 198 px off,
#: reached the cap of 100 with bundle adjustment's principal point (494, 150) 110 px from the truth and the F's
#: (601, 173) rejecting it at χ² 119; run on, it converged after 163 iterations at (601, 176), cost 8271 (5× lower
#: than the held model's), in agreement with the F's (χ² 0.07): final 0.0291 m / 0.049° against 0.0813 m / 0.066°.
#: Adjustments that converge within 100 iterations (every measured one but that: 2-16 on the Strecha scenes,
#: 71-74 on kitti-seq1) are unchanged by a higher cap.
MAX_ITERATIONS = 2000


def bundle_adjust(rec: "pycolmap.Reconstruction", *, refine_focal: bool, refine_principal_point: bool,
                  refine_extra: bool, num_threads: int = 2, covariance: bool = False,
                  stop_within_sigma: float = 0.0, stats: dict | None = None,
                  step_tolerance: float = STEP_TOLERANCE, constant_cameras=(), max_iterations: int | None = None,
                  gauss_newton: bool = False):
    """One global bundle adjustment of ``rec`` in place (pycolmap's Ceres adjuster, COLMAP's defaults but the
    parameter tolerance ``step_tolerance``, :data:`STEP_TOLERANCE`; with ``stop_within_sigma`` t > 0, Ceres'
    function tolerance t²/dof: see FusionOptions.stop_within_sigma). ``constant_cameras``: camera ids whose
    intrinsics are all held, whatever the refine switches say. ``max_iterations``: the solver's cap (None:
    :data:`MAX_ITERATIONS`). ``gauss_newton``: undamped steps (the gauge fixed as for the covariance, and
    Levenberg–Marquardt's trust region started at its maximum, 1e16, so that its damping vanishes): one step
    reaches the optimum of the linearised problem.

    Returns:
        (sigma2, covariances): the residual variance per coordinate, px², and with ``covariance`` the
        {camera_id: (cov, variable_indices)} of each camera's variable parameters, scaled by sigma2
        (empty when pycolmap cannot estimate it). ``stats``, when given, receives the final "cost" (½Σr²), the
        "dof" (residuals − effective parameters) and the solver's "iterations".
    """
    if not (np.isfinite(step_tolerance) and step_tolerance >= 0):
        raise ScrewcalError(f"step_tolerance must be a number >= 0, got {step_tolerance}")
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = bool(refine_focal)
    opts.refine_principal_point = bool(refine_principal_point)
    opts.refine_extra_params = bool(refine_extra)
    opts.ceres.solver_options.num_threads = int(num_threads)
    opts.ceres.solver_options.parameter_tolerance = float(step_tolerance)
    if max_iterations is None:
        max_iterations = MAX_ITERATIONS
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise ScrewcalError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    opts.ceres.solver_options.max_num_iterations = int(max_iterations)
    if gauss_newton:
        opts.ceres.solver_options.initial_trust_region_radius = opts.ceres.solver_options.max_trust_region_radius
    if stop_within_sigma > 0:
        obs = sum(p.track.length() for p in rec.points3D.values())
        dof = 2 * obs - 3 * rec.num_points3D() - 6 * rec.num_reg_images()
        opts.ceres.solver_options.function_tolerance = float(stop_within_sigma) ** 2 / max(dof, 1)
    config = _ba_config(rec)
    for cid in constant_cameras:
        config.set_constant_cam_intrinsics(int(cid))
    if covariance or gauss_newton:
        # the intrinsics' covariance is gauge-invariant; a fixed gauge makes the Schur system regular. The gauge
        # must fix the 7 similarity dof and no more: TWO_CAMS_FROM_WORLD (one pose, one translation coordinate of a
        # second; COLMAP's mapper's gauge) does. THREE_POINTS holds 9 point coordinates, 2 constraints too many:
        # measured on the tests' synthetic database (scripts/probe_aspect_synthetic.py), its optimum's cost lay
        # 2ΔC/σ̂² = 0.1-4.2 above the free one (0 with this gauge), an excess that entered the aspect test's
        # likelihood ratio.
        config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(opts, config, rec)
    summary = adjuster.solve()
    cs = summary.ceres_summary
    dof = max(int(cs.num_residuals) - int(cs.num_effective_parameters), 1)
    sigma2 = 2.0 * float(cs.final_cost) / dof
    if stats is not None:
        stats.update(cost=float(cs.final_cost), dof=dof,
                     iterations=int(cs.num_successful_steps) + int(cs.num_unsuccessful_steps),
                     successful_steps=int(cs.num_successful_steps),
                     converged=cs.termination_type.name == "CONVERGENCE")
    covs: dict[int, tuple[np.ndarray, list[int]]] = {}
    if covariance:
        ba_cov = pycolmap.estimate_ba_covariance(pycolmap.BACovarianceOptions(), rec, adjuster)
        for cid, cam in rec.cameras.items():
            c = None if ba_cov is None else ba_cov.get_other_params_cov(cam.params)
            if c is None:
                continue
            var = []
            if refine_focal:
                var += list(cam.focal_length_idxs())
            if refine_principal_point:
                var += list(cam.principal_point_idxs())
            if refine_extra:
                var += list(cam.extra_params_idxs())
            var = sorted(var)
            if np.asarray(c).shape == (len(var), len(var)):
                covs[int(cid)] = (np.asarray(c, float) * sigma2, var)
    return sigma2, covs


def information_bundle_adjustment(rec: "pycolmap.Reconstruction", *, num_threads: int = 2,
                                  stop_within_sigma: float = 0.0, stats: dict | None = None,
                                  distortion: dict | None = None):
    """Bundle adjustment of a copy of ``rec`` with focal length(s), principal point and distortion free.

    Returns:
        (adjusted copy, sigma2, {camera_id: GaussianObservation of its pinhole part}); ``stats`` as
        :func:`bundle_adjust`'s. ``distortion``, when given, receives {camera_id: (extra parameters (d,), their
        covariance (d, d))} of each camera with distortion terms.
    """
    work = pycolmap.Reconstruction(rec)
    sigma2, covs = bundle_adjust(work, refine_focal=True, refine_principal_point=True, refine_extra=True,
                                 num_threads=num_threads, covariance=True, stop_within_sigma=stop_within_sigma,
                                 stats=stats)
    obs = {}
    for cid, (cov, var) in covs.items():
        cam = work.cameras[cid]
        z, H, idx = pinhole_of_params(cam)
        pos = [var.index(i) for i in idx]
        obs[cid] = GaussianObservation("bundle_adjustment", z, H, cov[np.ix_(pos, pos)])
        extra = list(cam.extra_params_idxs())
        if distortion is not None and extra:
            pos = [var.index(i) for i in extra]
            distortion[cid] = (np.asarray(cam.params, float)[extra], cov[np.ix_(pos, pos)])
    return work, sigma2, obs


def screwcal_observation(K: np.ndarray, covariance5: np.ndarray) -> GaussianObservation:
    """screwcal's calibration as an observation of x (its 5×5 covariance over fx, fy, skew, cx, cy)."""
    sel = [0, 1, 3, 4]
    K = np.asarray(K, float)
    z = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    return GaussianObservation("screwcal", z, np.eye(4), np.asarray(covariance5, float)[np.ix_(sel, sel)])


def centre_observation(width: int, height: int, sigma_px: float) -> GaussianObservation:
    """COLMAP's assumption: the principal point is the image centre, with σ = sigma_px."""
    H = np.array([[0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    return GaussianObservation("centre_prior", np.array([width / 2.0, height / 2.0]), H,
                               np.eye(2) * float(sigma_px) ** 2)


def with_pinhole(camera: "pycolmap.Camera", x) -> np.ndarray:
    """``camera.params`` with the pinhole part set to x = (fx, fy, cx, cy) (a single focal length gets
    (fx + fy)/2); the other parameters kept."""
    params = np.asarray(camera.params, float).copy()
    fx, fy, cx, cy = (float(v) for v in x)
    f_idx, pp_idx = list(camera.focal_length_idxs()), list(camera.principal_point_idxs())
    if len(f_idx) == 1:
        params[f_idx[0]] = 0.5 * (fx + fy)
    else:
        params[f_idx[0]], params[f_idx[1]] = fx, fy
    params[pp_idx[0]], params[pp_idx[1]] = cx, cy
    return params


def hold_out_short_tracks(rec: "pycolmap.Reconstruction", min_track_length: int, cameras=None
                          ) -> tuple["pycolmap.Reconstruction", list, dict]:
    """A copy of ``rec`` without the points seen in fewer than ``min_track_length`` images
    (FusionOptions.min_track_length); with ``cameras`` (camera ids), only the points seen by those cameras alone.

    Nothing is held out where that would leave a registered image with fewer observations than it loses, or with
    none: such an image's pose rests on its short tracks (the ends of a sequence, a view that overlaps one other),
    and the adjustment without them would be its extrapolation, not a better estimate.

    Returns:
        (work, held, stats): work the copy (``rec`` itself is not modified), held the [(xyz (3,), track,
        color)] of the points held out, stats {"min_track_length", "held_out", "points", "reason"?}.
    """
    work = pycolmap.Reconstruction(rec)
    allowed = None if cameras is None else {int(c) for c in cameras}
    short = [pid for pid, p in rec.points3D.items() if p.track.length() < int(min_track_length)
             and (allowed is None or all(int(rec.images[e.image_id].camera_id) in allowed
                                         for e in p.track.elements))]
    stats = {"min_track_length": int(min_track_length), "held_out": 0, "points": int(rec.num_points3D())}
    if not short:
        return work, [], stats
    lost: dict[int, int] = {}
    for pid in short:
        for el in rec.points3D[pid].track.elements:
            lost[int(el.image_id)] = lost.get(int(el.image_id), 0) + 1
    for image_id, n in lost.items():
        kept = int(rec.images[image_id].num_points3D) - n
        if kept < max(n, 1):
            stats["reason"] = (f"kept: image {image_id} would keep {kept} observations and lose {n} "
                               f"(tracks shorter than {min_track_length})")
            return work, [], stats
    held = []
    for pid in short:
        p = rec.points3D[pid]
        track = pycolmap.Track([pycolmap.TrackElement(int(e.image_id), int(e.point2D_idx))
                                for e in p.track.elements])
        held.append((np.array(p.xyz, float), track, np.array(p.color)))
        work.delete_point3D(pid)
    stats["held_out"] = len(held)
    return work, held, stats


def restore_short_tracks(final: "pycolmap.Reconstruction", held: list, *, num_threads: int = 2) -> int:
    """Put the points :func:`hold_out_short_tracks` held out back into ``final`` (in place) and re-solve them
    with every camera and pose held (a points-only bundle adjustment: each point is triangulated anew by least
    squares from its observations under the final cameras). Returns the number of points restored."""
    if not held:
        return 0
    config = pycolmap.BundleAdjustmentConfig()
    for xyz, track, color in held:  # variable points only: the images they are seen in enter with poses held
        config.add_variable_point(final.add_point3D(xyz, track, color))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_principal_point = opts.refine_extra_params = False
    opts.refine_rig_from_world = False
    opts.refine_sensor_from_rig = False
    opts.ceres.solver_options.num_threads = int(num_threads)
    opts.ceres.solver_options.parameter_tolerance = STEP_TOLERANCE
    pycolmap.create_default_ceres_bundle_adjuster(opts, config, final).solve()
    return len(held)


def fuse_reconstruction(rec: "pycolmap.Reconstruction", screwcal: dict, *, options: FusionOptions | None = None,
                        num_threads: int = 2, keep_unchanged: bool = False,
                        principal_point_checks: dict | None = None, aspect_cameras=None,
                        short_track_cameras=None):
    """All the evidence on each camera's K, after mapping.

    Args:
        rec: the mapped reconstruction (not modified).
        screwcal: {camera_id: GaussianObservation from :func:`screwcal_observation`, or None where the
            calibration is degenerate and carries no information}.
        options: :class:`FusionOptions`.
        num_threads: Ceres threads.
        keep_unchanged: where the fusion changes nothing, return ``rec`` itself rather than the information
            bundle adjustment's result (for a mapper whose final bundle adjustment is not pycolmap's default).
        principal_point_checks: {camera_id: (pp (2,), its covariance (2, 2))}, another estimate of the principal
            point to test bundle adjustment's, and the principal point ``rec`` holds, against
            (:func:`principal_point_test`; the result goes to the camera's info as "principal_point_test"; it does
            not change the fusion).
        aspect_cameras: the cameras :func:`aspect_test` may free (None: all; with
            ``FusionOptions.test_aspect`` False, none); the result goes to their info as "aspect_test".
        short_track_cameras: the cameras whose short tracks the adjustments leave out
            (:func:`hold_out_short_tracks`; None: all).

    Returns:
        (final reconstruction, {camera_id: dict with the bundle-adjustment K, the tests, the sources used and
        rejected and the fused K}). Where the fusion changes nothing, the information bundle adjustment's
        result (intrinsics free), or with ``keep_unchanged`` a copy of ``rec``; else a last bundle adjustment of the
        information bundle adjustment's result with the fused pinhole parameters held fixed and the distortion
        free; where :func:`aspect_test` frees fx ≠ fy, its bundle adjustment's reconstruction instead; where
        :func:`centre_test` holds a principal point at the centre (every camera but those of
        ``principal_point_checks`` is tested, with ``FusionOptions.test_centre``; the result goes to the camera's
        info as "centre_test"), a last bundle adjustment with those cameras' focal length and distortion free and
        every other camera held; where :func:`distortion_test` drops a camera's distortion terms (with
        ``FusionOptions.test_distortion``, not for the cameras of ``principal_point_checks``; the result goes to
        the camera's info as "distortion_test", and "distortion_dropped"), that camera as its pinhole special case
        (:func:`without_distortion`) in the same last bundle adjustment, its focal length free; where
        :func:`radial_term_test` adds k2 to a SIMPLE_RADIAL camera whose k1 was kept (with
        ``FusionOptions.test_radial_term``; "radial_term_test", "radial_term_added" in its info), all of this
        again with that camera as RADIAL. Every adjustment
        runs without the tracks shorter than ``FusionOptions.min_track_length`` (:func:`hold_out_short_tracks`);
        they are re-solved in the result with its cameras and poses held (:func:`restore_short_tracks`), and
        each camera's info gets "short_tracks" (how many were held out, of how many points).
    """
    opt = (options or FusionOptions()).check()
    work, held_out, track_stats = hold_out_short_tracks(rec, opt.min_track_length, short_track_cameras)
    final, info = _fuse(work, screwcal, opt, num_threads, keep_unchanged, principal_point_checks, aspect_cameras)
    if final is None:  # keep_unchanged and nothing changed: the mapping's own reconstruction, every point in it
        final = pycolmap.Reconstruction(rec)
    else:
        restore_short_tracks(final, held_out, num_threads=num_threads)
    for cid in info:
        info[cid]["short_tracks"] = dict(track_stats)
    return final, info


def _fuse(work, screwcal, opt, num_threads, keep_unchanged, principal_point_checks, aspect_cameras,
          offer_radial_term: bool = True):
    """fuse_reconstruction on ``work`` (the mapped reconstruction without its short tracks, its cameras as
    mapped); (None, info) where ``keep_unchanged`` and nothing changes. Where :func:`radial_term_test` adds k2 to
    a camera (``offer_radial_term``), the result of the same on the reconstruction with that camera as RADIAL."""
    same: dict = {}
    extras: dict = {}
    adjusted, sigma2, ba_obs = information_bundle_adjustment(work, num_threads=num_threads,
                                                             stop_within_sigma=opt.stop_within_sigma, stats=same,
                                                             distortion=extras)
    info: dict[int, dict] = {}
    new_params: dict[int, np.ndarray] = {}
    fused: dict[int, FusionResult] = {}
    for cid, cam in adjusted.cameras.items():
        cid = int(cid)
        if cid not in ba_obs:
            info[cid] = {"status": "no bundle-adjustment covariance: intrinsics as bundle adjustment left them"}
            continue
        w, h = int(cam.width), int(cam.height)
        scale = float(max(w, h))
        others = [o for o in (screwcal.get(cid),) if o is not None]
        if opt.centre_prior_after_mapping:
            others.append(centre_observation(w, h, opt.centre_prior_sigma * scale))
        res = fuse(ba_obs[cid], others, scale=scale, options=opt)
        fused[cid] = res
        ref = ba_obs[cid]
        x_ba = ref.least_squares()
        sd_ba = np.sqrt(np.clip(np.diag(ref.H.T @ ref.cov @ ref.H), 1e-300, None))
        change = np.abs(ref.H @ res.x - ref.z) / np.sqrt(np.clip(np.diag(ref.cov), 1e-300, None))
        info[cid] = {"sigma2_px2": sigma2, "K_bundle_adjustment": dict(zip(_X_NAMES, x_ba.tolist())),
                     "std_bundle_adjustment": dict(zip(_X_NAMES, sd_ba.tolist())),
                     "used": res.used, "rejected": res.rejected,
                     "tests": {k: {"chi2": v[0], "threshold": v[1], "dof": v[2]} for k, v in res.tests.items()},
                     "K_fused": dict(zip(_X_NAMES, res.x.tolist())),
                     "std_fused": dict(zip(_X_NAMES, np.sqrt(np.diag(res.cov)).tolist())),
                     "bundle_adjustment_solver": {"iterations": same["iterations"], "converged": same["converged"]}}
        if principal_point_checks and cid in principal_point_checks:
            pp, pp_cov = principal_point_checks[cid]
            held = [float(work.cameras[cid].params[i]) for i in work.cameras[cid].principal_point_idxs()]
            info[cid]["principal_point_test"] = principal_point_test(ref, pp, pp_cov, opt.alpha, held=held)
        if float(change.max()) > opt.min_change_sigma:
            new_params[cid] = with_pinhole(cam, res.x)
    ids = list(adjusted.cameras if aspect_cameras is None else aspect_cameras) if opt.test_aspect else []
    free, test = aspect_test(adjusted, same, ids, alpha=opt.alpha, num_threads=num_threads,
                             stop_within_sigma=opt.stop_within_sigma, steps=opt.aspect_test_steps)
    for cid in (test or {}).get("cameras", []):
        info.setdefault(cid, {})["aspect_test"] = test
        if free is not None:
            info[cid]["status"] = (f"fx and fy freed: bundle adjustment asks for fy/fx = "
                                   f"{test['fy_over_fx'][cid]:.5f} (chi2 = {test['chi2']:.3g} > "
                                   f"{test['threshold']:.3g}, {test['dof']} dof); its reconstruction is the result")
        elif test.get("radial_explains_more"):
            info[cid]["aspect_status"] = (
                f"fx = fy kept: fy/fx = {test['fy_over_fx'][cid]:.5f} lowers the cost (chi2 = {test['chi2']:.3g}, "
                f"{test['dof']} dof), but radial distortion lowers it more significantly (chi2 = "
                f"{test['radial']['chi2']:.3g}, {test['radial']['dof']} dof): the misfit is not the aspect's")
    if free is not None:
        return free, info
    centred = {}
    for cid, res in fused.items() if opt.test_centre else ():
        if principal_point_checks and cid in principal_point_checks:
            continue  # forward motion: principal_point_test's rules
        cam = adjusted.cameras[cid]
        test = centre_test(res.x, res.cov, int(cam.width), int(cam.height), opt.alpha)
        info[cid]["centre_test"] = test
        if test["held"]:
            centred[cid] = with_pinhole(cam, [res.x[0], res.x[1], *test["centre"]])
            info[cid]["status"] = (f"principal point held at the image centre: the data do not reject it "
                                   f"(chi2 = {test['chi2']:.3g} <= {test['threshold']:.3g}, 2 dof); focal length "
                                   "and distortion re-adjusted")
    dropped = []
    for cid in fused if opt.test_distortion else ():
        if (principal_point_checks and cid in principal_point_checks) or cid not in extras \
                or adjusted.cameras[cid].model.name not in NO_DISTORTION:
            continue  # forward motion: principal_point_test's rules (the mapping's reconstruction may stand)
        test = distortion_test(*extras[cid], camera_residuals(adjusted, cid))
        info[cid]["distortion_test"] = test
        if test["dropped"]:
            dropped.append(cid)
            cam = adjusted.cameras[cid]
            info[cid]["distortion_status"] = (
                f"distortion dropped: bundle adjustment's {cam.model.name} terms "
                f"{np.round(extras[cid][0], 5).tolist()} do not beat BIC's penalty (Wald chi2 = {test['chi2']:.3g} "
                f"<= {test['dof']} ln {test['residuals']} = {test['threshold']:.3g}): camera as "
                f"{NO_DISTORTION[cam.model.name]}, focal length re-adjusted")
    eligible = [cid for cid in fused if opt.test_radial_term and offer_radial_term and cid not in dropped
                and "distortion_test" in info[cid] and adjusted.cameras[cid].model.name in MORE_RADIAL]
    # tested only where BIC kept the first term (not in forward motion, as distortion_test), all in one adjustment
    if eligible:
        alt, test = radial_term_test(adjusted, same, eligible, num_threads=num_threads,
                                     stop_within_sigma=opt.stop_within_sigma)
        for cid in eligible:
            info[cid]["radial_term_test"] = test
        if test["added"]:
            # the selected model is the one fused: the information bundle adjustment, screwcal's K and the tests
            # run again with these cameras as RADIAL, from the alternative's optimum
            final, info_again = _fuse(alt, screwcal, opt, num_threads, False, principal_point_checks,
                                      aspect_cameras, offer_radial_term=False)
            for cid in eligible:
                info_again.setdefault(cid, {}).update(
                    radial_term_test=test, radial_term_added=True, radial_term_status=(
                        f"k2 added: RADIAL's k = {np.round(test['k'][cid], 5).tolist()} beat BIC's penalty for "
                        f"the second term (likelihood ratio {test['chi2']:.3g} > {test['threshold']:.3g}, "
                        f"{test['dof']} camera(s)): camera as RADIAL, the fusion run again on it"))
            return final, info_again
    readjust = set(centred) | set(dropped)
    if not new_params and not readjust:
        return (None if keep_unchanged else adjusted), info
    final = pycolmap.Reconstruction(adjusted)
    for cid, params in {**new_params, **centred}.items():
        final.cameras[cid].params = params
        info[cid]["centre_held" if cid in centred else "held_fixed"] = True
    for cid in dropped:
        final.cameras[cid] = without_distortion(final.cameras[cid])
        info[cid]["distortion_dropped"] = True
    # the fused pinhole parameters held, distortion free; where a camera's principal point is held at the centre
    # or its distortion dropped, its focal length (and distortion) are re-adjusted and every other camera is held
    # as the fusion left it
    bundle_adjust(final, refine_focal=bool(readjust), refine_principal_point=False, refine_extra=True,
                  num_threads=num_threads, stop_within_sigma=opt.stop_within_sigma,
                  constant_cameras=[int(c) for c in final.cameras if readjust and int(c) not in readjust])
    return final, info


def log_chi2_tail(x: float, k: int) -> float:
    """ln P(χ²(k) > x): the tail probability as a logarithm, so that two far tails still compare (the probability
    itself underflows to 0 beyond x ≈ 1400; there, the asymptotic
    Q(a, y) ≈ y^(a−1) e^(−y) / Γ(a) · (1 + (a−1)/y) with a = k/2, y = x/2)."""
    x = max(float(x), 0.0)
    p = float(chdtrc(k, x))
    if p > 1e-280:
        return float(np.log(p))
    a, y = 0.5 * k, 0.5 * x
    return float((a - 1.0) * np.log(y) - y - gammaln(a) + np.log1p((a - 1.0) / y))


def aspect_test(adjusted: "pycolmap.Reconstruction", same: dict, camera_ids, *, alpha: float,
                num_threads: int = 2, stop_within_sigma: float = 0.0, steps: int = 3):
    """Whether bundle adjustment asks for fx ≠ fy in cameras mapped with one focal length (SIMPLE_PINHOLE).

    The cost of ``adjusted`` (bundle-adjusted with every intrinsic free; ``same`` its :func:`bundle_adjust`
    stats) against that of a bundle adjustment with those cameras as PINHOLE (fx, fy apart, started at fx = fy):
    2 ΔC / σ̂² on one degree of freedom per camera against the χ² (1 − alpha) quantile. With ``steps`` ≥ 1 the
    alternative takes up to that many Gauss–Newton steps (:func:`bundle_adjust`'s ``gauss_newton``), until one
    changes the statistic by less than 1, and σ̂² is ``adjusted``'s residual variance: Rao's score statistic (the
    first step's drop on the linearised problem, ½ gᵀ(JᵀJ)⁻¹g, g the gradient at the mapped model's optimum),
    which needs no second optimum. Where a step is refused, or the steps still change the statistic, that
    alternative runs to convergence and σ̂² is the freer model's: the likelihood ratio, as with ``steps`` = 0 (the
    radial alternative then too, so that the two statistics compare). Where the score frees the aspect, the
    PINHOLE model is run to convergence for the result and its likelihood ratio reported ("likelihood_ratio").
    The two tests are asymptotically the same. COLMAP has no radial model with two focal lengths but
    OPENCV, which adds tangential terms too, so a camera with distortion is not tested (measured, converting
    SIMPLE_RADIAL / RADIAL to OPENCV where the test fired: dtu-scan37's rotation error 0.157° → 0.249°,
    kitti-seq1's 0.037° → 0.055°).

    Where the aspect's ratio passes, the misfit it explains may have another cause: a likelihood ratio assumes the
    rest of the model right, and an unmodelled radial distortion of the pixels also lowers the cost with fx ≠ fy
    (on 3:2 images the two are correlated). So the other alternative is fitted too, the cameras as RADIAL (one
    focal length, k1, k2: 2 dof per camera), and the aspect is freed only if its ratio is the more significant of
    the two (the smaller χ² tail probability). Measured on synthetic data (scripts/probe_aspect_synthetic.py, the
    tests' database): a true fy/fx of 0.967 / 0.994 / 0.998 gives ratios 9899 / 336 / 42 for the aspect and
    109 / 37 / 13 for the radial terms (both beyond their thresholds: the radial terms alone would be
    "significant"); true fx = fy with the keypoints distorted by k1 = ±0.05, 8.6 / 12.7 for the aspect (beyond its
    threshold) and 170 / 269 for the radial terms; on herzjesu-P8's photographs, whose "undistorted" pixels carry
    k1 ≈ −0.004, k2 ≈ +0.007 (12σ, 10σ), 22 for the aspect and 147 for the radial terms. The model then stays as mapped (the F's saw no distortion, and the distortion a
    likelihood finds after mapping was measured to cost accuracy where the field of view is narrow or the
    optical axes meet: fountain-P11-zoom, the orbits).

    Args:
        adjusted: the information bundle adjustment's reconstruction (not modified).
        same: its :func:`bundle_adjust` stats ({"cost", "dof"}).
        camera_ids: the cameras that may be tested; those not SIMPLE_PINHOLE are skipped.
        alpha: the test's level. num_threads, stop_within_sigma: as :func:`bundle_adjust`'s.
        steps: at most this many Gauss–Newton steps of the alternatives (FusionOptions.aspect_test_steps; 0: to
            convergence).

    Returns:
        (the PINHOLE reconstruction where the test frees the aspect, else None; the test as {"cameras",
        "chi2", "threshold", "dof", "statistic" ("score" or "likelihood ratio"), "freed",
        "fy_over_fx": {camera_id: ratio} (after the alternative's steps, or at convergence where freed), and
        where the aspect's ratio passed, "radial": {"chi2", "dof", "statistic", "k": {camera_id: [k1, k2]}} and
        "radial_explains_more"; where the score freed it, "likelihood_ratio"}, or None where no camera is tested).
    """
    ids = sorted(int(c) for c in camera_ids if int(c) in adjusted.cameras
                 and adjusted.cameras[int(c)].model.name == "SIMPLE_PINHOLE")
    if not ids or "cost" not in same:
        return None, None
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ScrewcalError(f"aspect_test steps must be an integer >= 0, got {steps!r}")
    sigma2_mapped = 2.0 * same["cost"] / max(same.get("dof", 1), 1)

    def likelihood_ratio(rec, stats: dict) -> float:  # the alternative adjusted to convergence, in place
        sigma2, _ = bundle_adjust(rec, refine_focal=True, refine_principal_point=True, refine_extra=True,
                                  num_threads=num_threads, stop_within_sigma=stop_within_sigma, stats=stats)
        return 2.0 * (same["cost"] - stats["cost"]) / max(sigma2, 1e-300)

    def alternative(model: str, params_of, n_steps: int):
        rec = pycolmap.Reconstruction(adjusted)
        for cid in ids:
            cam = rec.cameras[cid]
            rec.cameras[cid] = pycolmap.Camera(camera_id=cid, model=model, width=cam.width, height=cam.height,
                                               params=params_of(*(float(v) for v in cam.params)))
        stats: dict = {}
        if n_steps:
            # Ceres ends once a step would lower the cost by less than cost/dof = σ̂²/2 (the statistic by < 1), that
            # step not taken; no step tolerance, which would end before a step as short as a fitting model's score
            kw = dict(refine_focal=True, refine_principal_point=True, refine_extra=True, num_threads=num_threads,
                      stats=stats, gauss_newton=True, step_tolerance=0.0)
            bundle_adjust(rec, max_iterations=n_steps, stop_within_sigma=1.0, **kw)
            settled = stats["converged"] and stats["iterations"] == stats["successful_steps"]  # none refused
            if settled and stats["successful_steps"] == 1:  # Ceres counts its start: the first step not taken
                bundle_adjust(rec, max_iterations=1, **kw)  # ... so take it alone: the statistic, below ~1
                settled = stats["successful_steps"] == 2
            if settled:
                return rec, 2.0 * (same["cost"] - stats["cost"]) / max(sigma2_mapped, 1e-300), "score"
        # a refused step (the linearisation fails along a nearly free direction: measured, the principal point of
        # the narrow crops, the orbits, herzjesu-P8-topleft) or steps that still change the statistic: the
        # likelihood ratio decides, from where the steps left the model
        return rec, likelihood_ratio(rec, stats), "likelihood ratio"

    free, stat, kind = alternative("PINHOLE", lambda f, cx, cy: [f, f, cx, cy], int(steps))
    threshold = float(chdtri(len(ids), alpha))
    test = {"cameras": ids, "chi2": float(stat), "threshold": threshold, "dof": len(ids),
            "statistic": kind, "freed": bool(stat > threshold)}
    if test["freed"]:
        # the same statistic for both alternatives, so that their tails compare
        radial, rstat, rkind = alternative("RADIAL", lambda f, cx, cy: [f, cx, cy, 0.0, 0.0],
                                           int(steps) if kind == "score" else 0)
        rdof = 2 * len(ids)
        more = bool(log_chi2_tail(rstat, rdof) < log_chi2_tail(stat, len(ids)))
        test["radial"] = {"chi2": float(rstat), "dof": rdof, "statistic": rkind,
                          "k": {cid: [float(v) for v in radial.cameras[cid].params[3:5]] for cid in ids}}
        test["radial_explains_more"] = more
        test["freed"] = not more
    if test["freed"] and kind == "score":  # the result: the freed model at its optimum
        test["likelihood_ratio"] = float(likelihood_ratio(free, {}))
    test["fy_over_fx"] = {cid: float(free.cameras[cid].params[1] / free.cameras[cid].params[0]) for cid in ids}
    return (free if test["freed"] else None), test


#: The model with one more radial term (SIMPLE_RADIAL's k1 → RADIAL's k1, k2), where COLMAP has one with the same
#: focal length and principal point.
MORE_RADIAL = {"SIMPLE_RADIAL": "RADIAL"}


def radial_term_test(adjusted: "pycolmap.Reconstruction", same: dict, camera_ids, *, num_threads: int = 2,
                     stop_within_sigma: float = 0.0):
    """Whether cameras whose k1 BIC kept ask for the next radial term k2: the same criterion, one term up.

    The model selection is nested, SIMPLE_PINHOLE ⊂ SIMPLE_RADIAL ⊂ RADIAL; :func:`distortion_test` decides the
    first step, this the second. The cameras as RADIAL (k2 = 0 to start) are bundle-adjusted to convergence in one
    adjustment, every intrinsic free, every other camera as mapped, and −2 ln L's drop, the likelihood ratio
    2 ΔC / σ̂² (σ̂² the freer model's residual variance), is compared with BIC's penalty for one term per camera,
    Σ ln n (n: a camera's residuals): one adjustment however many cameras are tested (as :func:`aspect_test`), and
    for one camera exactly its own test. A k1 alone fitted to a lens that has k2 too is biased (the two terms have
    opposite signs over most of the image on the Strecha photographs, "undistorted" but carrying k1 ≈ −0.005,
    k2 ≈ +0.007, and on DTU's, k1 ≈ −0.02, k2 ≈ +0.48), and so are the poses it leaves (measured: herzjesu-P8's
    bottom-right crop, rotation error 0.120° with k1 alone, 0.098° with k1 and k2, 0.088° without either;
    docs/raw/radial_term_s24.md).

    Args:
        adjusted: the information bundle adjustment's reconstruction (not modified); ``camera_ids`` SIMPLE_RADIAL.
        same: its :func:`bundle_adjust` stats ({"cost", "dof"}).
        num_threads, stop_within_sigma: as :func:`bundle_adjust`'s.

    Returns:
        (the alternative's reconstruction, {"cameras", "chi2", "threshold" (Σ ln n), "dof" (one per camera),
        "residuals" (Σ n), "criterion": "BIC", "k": {camera_id: [k1, k2]} (the alternative's), "added"}).

    Raises:
        ScrewcalError: no camera, or one whose model has no radial successor (:data:`MORE_RADIAL`).
    """
    ids = sorted(int(c) for c in camera_ids)
    if not ids or "cost" not in same:
        raise ScrewcalError("radial_term_test needs at least one camera and the mapped model's cost")
    alt = pycolmap.Reconstruction(adjusted)
    for cid in ids:
        cam = adjusted.cameras[cid]
        if cam.model.name not in MORE_RADIAL:
            raise ScrewcalError(f"camera {cid}: model {cam.model.name} has no radial term to add")
        alt.cameras[cid] = pycolmap.Camera(camera_id=cid, model=MORE_RADIAL[cam.model.name], width=cam.width,
                                           height=cam.height, params=[float(v) for v in cam.params] + [0.0])
    stats: dict = {}
    sigma2, _ = bundle_adjust(alt, refine_focal=True, refine_principal_point=True, refine_extra=True,
                              num_threads=num_threads, stop_within_sigma=stop_within_sigma, stats=stats)
    n = [camera_residuals(adjusted, cid) for cid in ids]
    stat = 2.0 * (same["cost"] - stats["cost"]) / max(sigma2, 1e-300)
    threshold = float(sum(np.log(max(v, 2)) for v in n))
    k = {cid: [float(v) for v in alt.cameras[cid].params[3:5]] for cid in ids}
    return alt, {"cameras": ids, "chi2": float(stat), "threshold": threshold, "dof": len(ids),
                 "residuals": int(sum(n)), "criterion": "BIC", "k": k,
                 "added": bool(np.isfinite(stat) and stat > threshold)}


#: The model a camera has without its distortion terms (COLMAP's models whose distortion-free special case is a
#: pinhole; the fisheye models' is not, and they are not tested).
NO_DISTORTION = {"SIMPLE_RADIAL": "SIMPLE_PINHOLE", "RADIAL": "SIMPLE_PINHOLE", "OPENCV": "PINHOLE",
                 "FULL_OPENCV": "PINHOLE"}


def distortion_test(extra: np.ndarray, cov: np.ndarray, num_residuals: int) -> dict:
    """Whether a camera's distortion terms earn their place: the Bayesian information criterion.

    BIC prefers the model with the terms where they lower −2 ln L by more than d·ln n (d terms, n residuals);
    −2 ln L's drop is measured by the Wald statistic of "every term is 0", eᵀ Σ⁻¹ e (the likelihood ratio's
    quadratic approximation, from the covariance bundle adjustment already has: no second adjustment).

    Args:
        extra: (d,) the distortion parameters bundle adjustment estimated. cov: (d, d) their covariance (scaled by
            the residual variance). num_residuals: n, the residuals of the camera's observations (2 per
            observation).

    Returns:
        {"chi2", "threshold" (d·ln n), "dof" (d), "residuals" (n), "criterion": "BIC", "dropped"} ("dropped": the
        terms do not beat the penalty; a covariance that is not finite keeps them).
    """
    e = np.asarray(extra, float).ravel()
    S = np.asarray(cov, float).reshape(e.size, e.size)
    n = int(num_residuals)
    if e.size == 0 or n < 2:
        raise ScrewcalError(f"distortion_test needs at least one parameter and two residuals, got {e.size}, {n}")
    threshold = e.size * float(np.log(n))
    if not np.all(np.isfinite(S)) or not np.all(np.isfinite(e)):
        return {"chi2": float("inf"), "threshold": threshold, "dof": int(e.size), "residuals": n,
                "criterion": "BIC", "dropped": False}
    stat = float(e @ np.linalg.pinv(S) @ e)
    return {"chi2": stat, "threshold": threshold, "dof": int(e.size), "residuals": n, "criterion": "BIC",
            "dropped": bool(stat <= threshold)}


def without_distortion(camera: "pycolmap.Camera") -> "pycolmap.Camera":
    """The camera as its model's distortion-free special case (:data:`NO_DISTORTION`), pinhole part kept.

    Raises:
        ScrewcalError: for a model without a pinhole special case (the fisheye models, or one already a pinhole).
    """
    name = camera.model.name
    if name not in NO_DISTORTION:
        raise ScrewcalError(f"camera {camera.camera_id}: model {name} has no distortion-free pinhole special case")
    p = np.asarray(camera.params, float)
    f_idx, pp_idx = list(camera.focal_length_idxs()), list(camera.principal_point_idxs())
    focal = [float(p[i]) for i in f_idx]
    model = NO_DISTORTION[name]
    params = (focal if model == "PINHOLE" else [float(np.mean(focal))]) + [float(p[i]) for i in pp_idx]
    return pycolmap.Camera(camera_id=camera.camera_id, model=model, width=camera.width, height=camera.height,
                           params=params)


def camera_residuals(rec: "pycolmap.Reconstruction", camera_id: int) -> int:
    """The residuals (2 per observation of a 3-D point) of the registered images of one camera."""
    return 2 * sum(int(img.num_points3D) for img in rec.images.values()
                   if img.has_pose and int(img.camera_id) == int(camera_id))


def centre_test(x: np.ndarray, cov: np.ndarray, width: int, height: int, alpha: float) -> dict:
    """Whether a principal point estimate rejects COLMAP's model, the image centre.

    Args:
        x: (4,) the estimate (fx, fy, cx, cy). cov: (4, 4) its covariance. width, height: the image size.
        alpha: the test's level.

    Returns:
        :func:`consistency_test` of (cx, cy) against the exact centre (w/2, h/2), plus "centre": [w/2, h/2] and
        "held" (the centre is not rejected: the principal point is held there).
    """
    centre = np.array([width / 2.0, height / 2.0])
    test = consistency_test(np.asarray(x, float)[2:], np.asarray(cov, float)[2:, 2:], centre, np.zeros((2, 2)),
                            alpha)
    return {**test, "centre": centre.tolist(), "held": bool(test["consistent"])}


def consistency_test(a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray, alpha: float) -> dict:
    """χ² test that two independent Gaussian estimates of one quantity agree.

    Args:
        a, b: (k,) the estimates. cov_a, cov_b: (k, k) their covariances. alpha: the test's level.

    Returns:
        {"chi2", "threshold", "dof", "consistent"}: dᵀ (Σa + Σb)⁻¹ d for d = a − b against the (1 − α) quantile.
    """
    d = np.asarray(a, float) - np.asarray(b, float)
    S = np.asarray(cov_a, float) + np.asarray(cov_b, float)
    if not np.all(np.isfinite(S)):
        return {"chi2": 0.0, "threshold": float("inf"), "dof": int(d.size), "consistent": True}
    stat = float(d @ np.linalg.pinv(S) @ d)
    thr = float(chdtri(d.size, alpha))
    return {"chi2": stat, "threshold": thr, "dof": int(d.size), "consistent": bool(stat <= thr)}


def principal_point_test(reference: GaussianObservation, pp: np.ndarray, pp_cov: np.ndarray, alpha: float,
                         held: np.ndarray | None = None) -> dict:
    """Whether another, independent estimate of the principal point supports moving it to bundle adjustment's.

    Two χ² tests (2 dof) at level ``alpha``: bundle adjustment's principal point agrees with the other estimate
    (``consistent``), and, given the principal point the mapping ``held``, the other estimate rejects the held
    one ((pp − held)ᵀ pp_cov⁻¹ (pp − held) above the threshold: ``held_test["consistent"]`` False). A principal
    point moves only on evidence against the held one: an estimate too vague to reject it cannot confirm a move
    either (``supports_move`` = consistent and the held one rejected; without ``held``, consistent).

    Args:
        reference: bundle adjustment's observation (:func:`information_bundle_adjustment`); its principal-point
            rows and their full 2×2 covariance are used.
        pp: (2,) the other estimate (cx, cy), pixels. pp_cov: (2, 2) its covariance. alpha: the tests' level.
        held: (2,) the principal point the mapping held, or None.

    Returns:
        :func:`consistency_test`'s dict, plus "bundle_adjustment" (its cx, cy), "other" (pp), "supports_move",
        "fused" (the information-weighted mean of the two, (Σb⁻¹ + Σo⁻¹)⁻¹ (Σb⁻¹ b + Σo⁻¹ o): the minimum-variance
        combination of two independent estimates, which uses both) and, with ``held``, "held" and "held_test"
        (:func:`consistency_test` of pp against the exact held value, its "consistent" False where the held one
        is rejected).
    """
    H = np.asarray(reference.H, float)
    rows = [int(np.flatnonzero(np.all(H == e, axis=1))[0]) for e in np.eye(4)[2:]]
    z = np.asarray(reference.z, float)[rows]
    cov = np.asarray(reference.cov, float)[np.ix_(rows, rows)]
    pp, pp_cov = np.asarray(pp, float), np.asarray(pp_cov, float)
    test = consistency_test(z, cov, pp, pp_cov, alpha)
    fused = z
    if np.all(np.isfinite(pp_cov)) and np.all(np.isfinite(cov)):
        info_b, info_o = np.linalg.pinv(cov), np.linalg.pinv(pp_cov)
        fused = np.linalg.pinv(info_b + info_o) @ (info_b @ z + info_o @ pp)
    out = {**test, "bundle_adjustment": z.tolist(), "other": pp.tolist(), "fused": np.asarray(fused).tolist(),
           "supports_move": test["consistent"]}
    if held is not None:
        held = np.asarray(held, float)
        against = consistency_test(pp, pp_cov, held, np.zeros((2, 2)), alpha)
        out.update(held=held.tolist(), held_test=against,
                   supports_move=bool(test["consistent"] and not against["consistent"]))
    return out
