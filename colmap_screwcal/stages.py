"""The pipeline's stages (hloc style: plain functions over paths and results), composed by :mod:`pipeline`.

inputs → database (SIFT, when none exists) → calibration of each camera → decision and write-back →
mapping → fusion of all the evidence on K → PLY.

The policy (``refine="auto"``), meant never to cost accuracy against COLMAP's own self-calibration (docs/policy_bench.md
measures where it still does):

* a **trusted** calibration (:mod:`camera_calibration`) is written to the database and is the mapping's
  start; bundle adjustment refines fx, fy, cx, cy and the distortion;
* an **untrusted** one leaves the database exactly as COLMAP made it, and the mapping starts from COLMAP's
  view-graph focal on a private copy (PINHOLE where no distortion was found), bundle adjustment refining focal
  length, principal point and distortion (``untrusted_refine="default"``: COLMAP's default refinement); under
  near-pure translation from COLMAP's camera as stored (the view graph's focal comes from the same F's, which
  hold none there), with COLMAP's default refinement, holding the principal point, which the fusion frees
  only where bundle adjustment's and the F's agree (χ² test); ``mapper="auto"`` runs the global mapper too
  when the incremental one leaves images out;
* after mapping, bundle adjustment's own information on K (its covariance) is fused with screwcal's, admitted
  only where a χ² test says the matches do not contradict it (:mod:`intrinsics_fusion`); the fused K is held
  fixed in a last bundle adjustment; distortion terms the Bayesian information criterion does not keep are
  dropped; a camera the database keeps as COLMAP's whose selected model differs from the one the mapping
  refined (its terms dropped; its principal point held where the data reject the centre, or, in forward motion,
  where bundle adjustment and the F's agree on another place) is mapped again with the selected model
  (:func:`selected_model_starts`, ``remap_selected_model``);
* a camera nothing calibrated is mapped as an untrusted one (:func:`leave_to_colmap`).
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pycolmap

from . import camera_groups, colmap_io, database_write, distortion, features, intrinsics_fusion, mapping
from .camera_calibration import CameraCalibration, calibrate_camera, stored_focal_prior
from .errors import ScrewcalError
from .options import PipelineOptions

__all__ = ["Paths", "Calibrations", "resolve_paths", "build_database", "calibrate_database", "camera_parameters",
           "decide", "leave_to_colmap", "selected_model_starts",
           "write_back", "resolve_mapper", "fallback_mapper", "MappingPlan", "mapping_plans", "database_image_count",
           "map_database",
           "fuse_intrinsics", "export_ply"]

log = logging.getLogger(__name__)


@dataclass
class Paths:
    """Resolved inputs: the database (``build``: to be created from the images), images folder, output."""

    database: Path
    images: Path | None
    output: Path
    build: bool


def _check_output_dir(output: Path) -> None:
    """Output folder: usable as a directory and writable (checked before anything is created)."""
    probe = output
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ScrewcalError(f"output folder {output} cannot be created: {probe} is not a directory")
    if probe != output and not os.access(probe, os.W_OK | os.X_OK):
        raise ScrewcalError(f"output folder {output} cannot be created: {probe} is not writable")
    try:  # os.access is not enough (root, read-only mounts): try to create a file
        fd, name = tempfile.mkstemp(prefix=".screwcal-probe-", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise ScrewcalError(f"output folder {output} is not writable: {exc.strerror or exc}") from None


def resolve_paths(opts: PipelineOptions) -> Paths:
    """Validate every path before anything is touched; returns the resolved :class:`Paths`."""
    output = Path(opts.output)
    images = Path(opts.images) if opts.images is not None else None
    if images is not None and not images.exists():
        raise ScrewcalError(f"images folder not found: {images}")
    if images is not None and not images.is_dir():
        raise ScrewcalError(f"images path is not a folder: {images}")
    db = Path(opts.database) if opts.database is not None else output / "database.db"
    if db.exists() and not db.is_file():
        raise ScrewcalError(f"database path is not a file: {db}")
    build = not db.exists()
    if build and images is None:
        raise ScrewcalError(f"database not found: {db}")
    if build and opts.dry_run:
        raise ScrewcalError(f"database not found: {db} (--dry-run does not create one)")
    if build and not features.list_images(images):
        raise ScrewcalError(f"no images in {images}")
    if not opts.dry_run:
        _check_output_dir(output)
        if build:
            _check_output_dir(db.parent)
    return Paths(database=db, images=images, output=output, build=build)


def build_database(paths: Paths, opts: PipelineOptions) -> str:
    """SIFT features and exhaustive matching into a new database; returns a one-line description."""
    paths.output.mkdir(parents=True, exist_ok=True)
    paths.database.parent.mkdir(parents=True, exist_ok=True)
    features.build_database(paths.images, paths.database, camera_mode=opts.camera_mode,
                            max_num_features=opts.max_num_features, max_image_size=opts.max_image_size,
                            num_threads=opts.num_threads)
    with pycolmap.Database.open(str(paths.database)) as db:  # our own, freshly built database
        return (f"{db.num_images()} images, {db.num_cameras()} camera(s), {db.num_keypoints()} keypoints, "
                f"{db.num_verified_image_pairs()} verified pairs -> {paths.database}")


class Calibrations(dict):
    """camera_id → :class:`CameraCalibration`, and ``left_out``: camera_id → why a camera was not calibrated
    (too few pairs among its own images: its camera stays COLMAP's, :func:`leave_to_colmap`); ``groups``:
    {representative: camera ids} of the cameras calibrated as one lens (:mod:`camera_groups`): every id of a
    group maps to the same :class:`CameraCalibration` (or the same left-out reason)."""

    def __init__(self, *args, left_out: dict[int, str] | None = None,
                 groups: dict[int, list[int]] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.left_out: dict[int, str] = dict(left_out or {})
        self.groups: dict[int, list[int]] = dict(groups or {})

    def members(self, cid: int) -> list[int]:
        """The camera ids calibrated together with ``cid`` (``[cid]`` for a camera on its own)."""
        for ids in self.groups.values():
            if cid in ids:
                return [m for m in ids if m in self or m in self.left_out]
        return [cid]

    def unique(self) -> list[tuple[list[int], "CameraCalibration"]]:
        """(camera ids, calibration) once per calibrated lens, in camera-id order."""
        seen, out = set(), []
        for cid in sorted(self):
            cc = self[cid]
            if id(cc) not in seen:
                seen.add(id(cc))
                out.append(([m for m in sorted(self) if self[m] is cc], cc))
        return out


def calibrate_database(database: str | Path, opts: PipelineOptions) -> Calibrations:
    """Calibrate every camera of a database (or only ``opts.camera_id``); writes nothing.

    With ``opts.camera_grouping`` "identical" (default), cameras whose stored rows are identical are one lens
    (:mod:`camera_groups`: COLMAP's default feature extraction gives every image its own camera): they are
    calibrated together, from a private copy of the database in which their images refer to the group's
    smallest camera id, and every camera of the group (with ``opts.camera_id``: that camera only) gets the
    result. Otherwise see :func:`_calibrate_cameras`.
    """
    import dataclasses

    groups = camera_groups.lens_groups(database) if opts.camera_grouping != "stored" else {}
    if opts.camera_id is not None:
        groups = {r: ids for r, ids in groups.items() if int(opts.camera_id) in ids}
    if not groups:
        return _calibrate_cameras(database, opts)
    with tempfile.TemporaryDirectory(prefix="screwcal-groups-") as tmp:
        merged = camera_groups.merged_copy(database, groups, Path(tmp) / "database.db")
        # with camera_id: groups holds its lens only, calibrated under the lens's representative id
        sub = opts if opts.camera_id is None else dataclasses.replace(opts, camera_id=next(iter(groups)))
        res = _calibrate_cameras(merged, sub)

    def spread(per_rep: dict) -> dict:  # the representative's result for every camera of its group
        return {m: v for cid, v in per_rep.items() for m in groups.get(cid, [cid])
                if opts.camera_id is None or m == int(opts.camera_id)}

    log.info("calibrated as one lens (identical stored cameras): %s",
             "; ".join(camera_groups.describe(ids) for ids in groups.values()))
    return Calibrations(sorted(spread(res).items()), left_out=dict(sorted(spread(res.left_out).items())),
                        groups=groups)


def _calibrate_cameras(database: str | Path, opts: PipelineOptions) -> Calibrations:
    """Calibrate every camera of a database (or only ``opts.camera_id``) as stored; writes nothing.

    Every camera is checked (enough usable pairs) before any is calibrated, so errors come early. A camera with
    too few pairs among its own images (a portrait photograph among landscape ones, a camera per image) is
    left out (``left_out``) when another camera can be calibrated, or when a mapping follows (:func:`maps`):
    then every camera may be left out, and the mapping is COLMAP's own (a flat field seen from straight above
    leaves only plane-dominated pairs; COLMAP maps it). The requested ``opts.camera_id``, or every camera when
    no mapping follows (calibration only: nothing to do), lacking them is an error.
    """
    path = Path(database)
    read = colmap_io.read_database(path, min_inliers=opts.min_inliers, reestimate=True,
                                   max_pairs_per_camera=int(opts.max_pairs) or None,
                                   num_workers=max(int(opts.num_threads), 1), planar=bool(opts.planar_pairs),
                                   min_rotation_deg=opts.calibration.min_rotation_deg)
    cameras, pairs = read.cameras, read.pairs
    if opts.camera_id is not None:
        if int(opts.camera_id) not in cameras:
            known = ", ".join(map(str, sorted(cameras))) or "none"
            raise ScrewcalError(f"database {path} has no camera {opts.camera_id} with images (cameras: {known})")
        todo = [int(opts.camera_id)]
    else:
        todo = sorted(cameras)
    need = opts.calibration.min_pairs
    # nothing calibrated is an error where the camera was asked for or nothing else follows (no mapping)
    must_calibrate = opts.camera_id is not None or not maps(opts)
    short = {cid: len(pairs.get(cid, [])) for cid in todo if len(pairs.get(cid, [])) < need}
    left_out = {cid: f"only {n} usable image pair(s) among its {len(cameras[cid].image_ids)} image(s), "
                     f"calibration needs at least {need}" for cid, n in short.items()}
    if len(short) == len(todo) and must_calibrate:
        cid = todo[0]
        skipped = ", ".join(f"{k}: {v}" for k, v in read.skipped.items()) or "none"
        hint = ("; every camera has a single image (and no two are stored identically, which would make them one "
                "lens: --camera-grouping identical): screwcal calibrates a camera from pairs of its own images "
                "(extract features with one camera for one lens, COLMAP's --ImageReader.single_camera 1)"
                if len(todo) > 1 and all(len(cameras[c].image_ids) <= 1 for c in todo) else "")
        raise ScrewcalError(f"camera {cid}: only {short[cid]} usable image pair(s) with its images, calibration "
                            f"needs at least {need} (skipped pairs: {skipped}){hint}")
    todo = [cid for cid in todo if cid not in short]
    out = Calibrations(left_out=left_out)
    for cid in todo:
        cam_pairs, model = pairs[cid], None
        if opts.estimate_distortion:  # a camera stored without distortion: is there some? (issue 10)
            # undone in forward motion too: measured (17th session) on the synthetic street through a lens
            # (λ −0.30), the F's of the distorted keypoints put the principal point 26 px off bundle adjustment's,
            # the forward-motion test then refused to free it, and the gain over COLMAP's default was lost
            cam_pairs, model = distortion.correct_pairs(pairs[cid], cameras, path, opts.distortion)
            if len(cam_pairs) < need:
                out.left_out[cid] = (f"only {len(cam_pairs)} usable image pair(s) after undoing the lens "
                                     f"distortion, calibration needs at least {need}")
                continue
        cc = calibrate_camera(cam_pairs, cameras[cid], skipped=read.skipped,
                              focal_prior=stored_focal_prior(path, cid), options=opts.calibration)
        if model is not None and model.present:
            cc, model = recentre_distortion(cc, model, pairs[cid], cameras, path, read.skipped, opts)
        # PINHOLE where the test rules distortion out. In forward motion the test has no power either way (the
        # epipolar lines run radially from the focus of expansion, so radial distortion moves points along
        # them: kitti-seq1's rectified images "found" λ = 0.19), and a free k there made the incremental mapper
        # lose images from an untrusted focal (COLMAP's default on the synthetic street: 26 of 40; screwcal with
        # k free: seed 0 left images out, 0.0146° against 0.0069° as PINHOLE): the detection decides there.
        cc.distortion_absent = model is not None and (model.ruled_out or (cc.forward_motion and not model.present))
        cc.distortion_test = model
        if model is not None and model.present:
            cc.distortion = model
            cc.warnings.append(f"lens distortion found and undone before the calibration: {model.line()}")
        out[cid] = cc
    if not out and must_calibrate:
        cid = min(out.left_out)
        raise ScrewcalError(f"camera {cid}: {out.left_out[cid]}")
    return out


def maps(opts: PipelineOptions) -> bool:
    """Whether a mapping follows the calibration (images given, mapping asked for, not a dry run)."""
    return opts.images is not None and bool(opts.mapping) and not opts.dry_run


def _principal_point_chi2(cc: CameraCalibration, reference) -> float | None:
    """χ² of the calibrated principal point against ``reference`` (2,), under its stated covariance; None where
    that covariance is not finite or singular."""
    d = np.asarray(cc.K[:2, 2], float) - np.asarray(reference, float)
    S = np.asarray(cc.covariance, float)[3:5, 3:5]
    if not np.all(np.isfinite(S)):
        return None
    try:
        return float(d @ np.linalg.solve(S, d))
    except np.linalg.LinAlgError:
        return None


def recentre_distortion(cc: CameraCalibration, model, pairs, cameras, path: Path, skipped, opts: PipelineOptions):
    """Re-estimate a found distortion about the calibrated principal point where that point is off the image
    centre (χ² beyond FusionOptions.alpha's quantile), and re-calibrate, until the principal point moves less
    than its own σ or DistortionOptions.recentre_rounds rounds; a round whose distortion is not present ends it
    with the previous round's result. Not in forward motion (the F's say nothing of radial distortion there).

    Returns:
        (calibration, model) of the last accepted round (the inputs where nothing was re-centred).
    """
    from scipy.special import chdtri

    rounds = int(opts.distortion.recentre_rounds)
    limit = float(chdtri(2, opts.calibration.fusion.alpha))
    first_chi2 = _principal_point_chi2(cc, np.asarray(cc.image_size, float) / 2.0) or 0.0
    if rounds < 1 or cc.forward_motion or first_chi2 <= limit:
        return cc, model
    # what every round re-uses: the estimation pairs' inlier matches (one read of the database) and its focal prior
    general = distortion.estimation_pairs(pairs)
    corr = distortion.read_inlier_correspondences(path, cc.camera_id, [(p.image_id1, p.image_id2) for p in general])
    focal_prior = stored_focal_prior(path, cc.camera_id)
    for k in range(rounds):
        pp = np.asarray(cc.K[:2, 2], float)
        new_pairs, new_model = distortion.correct_pairs(pairs, cameras, path, opts.distortion, centre=pp,
                                                        correspondences=corr)
        if not new_model.present or len(new_pairs) < opts.calibration.min_pairs:
            break
        try:  # a round that cannot be calibrated leaves the previous one standing
            new_cc = calibrate_camera(new_pairs, cameras[cc.camera_id], skipped=skipped, focal_prior=focal_prior,
                                      options=opts.calibration)
        except ScrewcalError:
            break
        if new_cc.forward_motion:
            break
        chi2 = _principal_point_chi2(new_cc, pp)
        moved = np.inf if chi2 is None else float(np.sqrt(chi2))
        cc, model = new_cc, new_model
        model.reason += (f"; centred at the calibrated principal point ({pp[0]:.1f}, {pp[1]:.1f}), round {k + 1}: "
                         f"it is off the image centre at χ² {first_chi2:.3g} > {limit:.3g}")
        if moved < 1.0:
            break
    return cc, model


# ----------------------------------------------------------------------------------------------------------
# decision and write-back

#: The two-focal model of each single-focal family (fx ≠ fy resolved): radial terms carried over, others 0.
_TWO_FOCAL = {"SIMPLE_PINHOLE": "PINHOLE", "SIMPLE_RADIAL": "OPENCV", "RADIAL": "OPENCV",
              "SIMPLE_RADIAL_FISHEYE": "OPENCV_FISHEYE", "RADIAL_FISHEYE": "OPENCV_FISHEYE"}


def _with_pinhole(model: str, size: tuple[int, int], extra: list[float], K: np.ndarray) -> list[float]:
    """Parameters of ``model`` with the pinhole part of K and the leading distortion terms ``extra``."""
    cam = pycolmap.Camera.create_from_model_name(1, model, float(K[0, 0]), int(size[0]), int(size[1]))
    x_idx = list(cam.extra_params_idxs())
    cam.params = np.zeros(len(cam.params))
    params = intrinsics_fusion.with_pinhole(cam, (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    n = min(len(x_idx), len(extra))
    params[x_idx[:n]] = extra[:n]
    return [float(v) for v in params]


def _extra_params(camera) -> list[float]:
    """The distortion parameters a database camera stores."""
    cam = camera.pycolmap_camera()
    return [float(cam.params[i]) for i in cam.extra_params_idxs()]


def camera_parameters(cc: CameraCalibration, requested: str = "auto") -> tuple[str, list[float]]:
    """The COLMAP model and parameters that store a calibration.

    "auto" keeps the stored model — its distortion terms too (the keypoints were undistorted with them
    before the F's were estimated, so the calibrated K belongs with them) — and moves a single-focal model to
    its family's two-focal one (:data:`_TWO_FOCAL`, e.g. SIMPLE_RADIAL → OPENCV) where fx ≠ fy was resolved;
    a camera that stores no distortion and in which the distortion test rules it out gets SIMPLE_PINHOLE /
    PINHOLE; distortion the test found is written as RADIAL (OPENCV where fx ≠ fy).
    A model name writes that model with the stored radial terms carried over where it has room for them.
    """
    stored = cc.camera.model_name
    size = cc.image_size
    extra = _extra_params(cc.camera)
    if cc.distortion is not None:  # found by the calibration (the camera stored none): COLMAP's radial terms
        extra = distortion.division_to_colmap(cc.distortion, cc.K, size, "RADIAL")
        stored = "RADIAL" if stored == "SIMPLE_RADIAL" and requested == "auto" and \
            "unit_aspect" in cc.model_constraints else stored
    model = requested
    square = "unit_aspect" in cc.model_constraints
    if requested == "auto" and cc.distortion_absent and not any(extra):
        # the distortion test rules distortion out and the camera stores none: no distortion terms, as no skew
        # or aspect terms where the data do not ask for them (measured: k free costs accuracy on undistorted
        # images). Not merely "not detected": where the F's cannot tell, the stored model's k stays for bundle
        # adjustment (orbit-barrel: 1.37° as PINHOLE, the F's test 5σ but under the effect-size floor)
        model = "SIMPLE_PINHOLE" if square else "PINHOLE"
    elif requested == "auto":
        single = stored in _TWO_FOCAL
        model = _TWO_FOCAL.get(stored, stored) if single and not square else stored
    if stored in ("SIMPLE_RADIAL", "SIMPLE_RADIAL_FISHEYE") and model in ("RADIAL", "OPENCV", "OPENCV_FISHEYE",
                                                                          "RADIAL_FISHEYE"):
        extra = extra + [0.0]  # k → k1, k2 = 0
    return model, _with_pinhole(model, size, extra if model not in ("PINHOLE", "SIMPLE_PINHOLE") else [], cc.K)


@dataclass
class Decision:
    """What is done with one camera's calibration: written or not, and the mapping's refinement."""

    camera_id: int
    write: bool
    model: str | None
    params: list[float] | None
    mapping_refine: str
    reason: str
    action: str = ""  # what is done instead, for the console's one-line warning
    start: str = "screwcal"  # the mapping's start: "screwcal", "view_graph" or "colmap" (the stored camera)
    pinhole_start: bool = False  # untrusted: the stored camera has no distortion and the test rules it out
    distortion_start: object | None = None  # untrusted: the distortion.DivisionModel found, the mapping's start k
    forward_motion: bool = False  # untrusted, motion near-pure translation: mapper "auto" may fall back to global
    pinhole_model: str = "PINHOLE"  # the model of a pinhole_start: SIMPLE_PINHOLE in forward motion from one focal
    start_camera: tuple | None = None  # not written: (model, params) the mapping copy starts it from (a re-mapping)

    def summary(self) -> dict:
        return {"written": self.write, "model_written": self.model, "params_written": self.params,
                "mapping_start": self.start, "mapping_refine": self.mapping_refine, "reason": self.reason,
                "mapping_start_model": (self.start_camera[0] if self.start_camera else
                                        self.pinhole_model if self.pinhole_start else
                                        "RADIAL" if self.distortion_start is not None else None)}


def _one_focal(camera) -> bool:
    """Whether a stored camera (colmap_io.CameraInfo) has a single focal length (SIMPLE_* models)."""
    return len(list(camera.pycolmap_camera().focal_length_idxs())) == 1


def decide(calibrations: dict[int, CameraCalibration], opts: PipelineOptions) -> dict[int, Decision]:
    """The policy: which calibrations are written and what bundle adjustment refines during mapping."""
    out = {}
    for cid, cc in calibrations.items():
        if opts.refine != "auto":
            model, params = camera_parameters(cc, opts.camera_model)
            out[cid] = Decision(cid, True, model, params, opts.refine, f"refine={opts.refine} requested")
        elif cc.trusted:
            model, params = camera_parameters(cc, opts.camera_model)
            out[cid] = Decision(cid, True, model, params, opts.trusted_refine,
                                "trusted: the mapping starts from it"
                                + {"none": ", held", "default": ", principal point held"}.get(opts.trusted_refine, ""))
        else:
            # forward motion: the view graph's focal comes from the same F's, which hold none (COLMAP's own
            # calibrate_view_graph left kitti-seq1's guess within 0.4 %), and stored as a focal prior it changes
            # COLMAP's incremental mapping (measured on kitti-seq1, seed 2: 291 s and 12 521 points against 106 s
            # and 14 051 from the same focal without the prior flag): the mapping starts from the stored camera
            start_from = "colmap" if cc.forward_motion else opts.untrusted_start
            start = "COLMAP's view-graph focal" if start_from == "view_graph" else "COLMAP's camera"
            refine = "default" if cc.forward_motion else opts.untrusted_refine
            what = ("bundle adjustment refining focal length, principal point and distortion" if refine == "all"
                    else "COLMAP's default refinement")
            if cc.forward_motion:
                what += (" (forward motion: the principal point held while mapping, freed afterwards only where "
                         "the fundamental matrices agree)")
            pinhole = cc.distortion_absent and not np.any(_extra_params(cc.camera))
            # not in forward motion: the epipolar lines run radially from the focus of expansion, near the
            # distortion centre, so radial distortion moves points along them and the F's cannot see it
            # (measured on kitti-seq1, rectified images: λ = 0.19 "found" at 10 σ_λ)
            radial = (cc.distortion is not None and not cc.forward_motion
                      and cc.camera.model_name in _RADIAL_START_FROM)
            # forward motion maps with COLMAP's default refinement: one focal length where the stored camera has
            # one (SIMPLE_PINHOLE, see _start_models)
            pinhole_model = ("SIMPLE_PINHOLE" if cc.forward_motion and _one_focal(cc.camera) else "PINHOLE")
            start += f" ({pinhole_model}: distortion ruled out)" if pinhole else ""
            start += " (RADIAL: the distortion found, k1 and k2 at that focal)" if radial else ""
            action = f"the database keeps COLMAP's camera; the mapping starts from {start} with {what}"
            out[cid] = Decision(cid, False, None, None, refine,
                                "not trusted (" + "; ".join(cc.trust_reasons) + "): " + action, action=action,
                                start=start_from,
                                pinhole_start=pinhole, pinhole_model=pinhole_model, forward_motion=cc.forward_motion,
                                distortion_start=cc.distortion if radial else None)
    for cid, why in getattr(calibrations, "left_out", {}).items():
        out[cid] = leave_to_colmap(cid, why, opts)
    return out


def selected_model_starts(decisions: dict[int, Decision], info: dict, groups: dict[int, list[int]],
                          cameras: dict[int, tuple], mapping_refine: str
                          ) -> tuple[dict[int, Decision], dict[int, list[str]]]:
    """The decisions for a mapping with the camera model the fusion selected after mapping, where it differs from
    the model the mapping refined: the distortion terms BIC dropped, or a principal point the mapping held that
    the data put elsewhere.

    A free k during an incremental mapping shapes the structure it leaves, and so does a principal point held
    where the data reject it (the focal length and the depths absorb the offset; a last adjustment with it free
    does not undo all of it): the next mapping refines the model the data selected.

    Args:
        decisions: the mapping's decisions. info: the fusion's per-camera info of the model's cameras
            (``"distortion_dropped"``, ``"centre_test"``, ``"principal_point_test"``). groups: the lenses mapped
            as one camera ({representative: member ids}). cameras: {model camera id: (its model, its parameters)
            after the fusion} (SIMPLE_PINHOLE or PINHOLE where the distortion was dropped:
            :data:`intrinsics_fusion.NO_DISTORTION`).
        mapping_refine: what the mapping's bundle adjustment refined (:func:`_mapping_refine`; its switches are
            global).

    Returns:
        (the decisions, the changes {camera id: what changed}; both empty where nothing changes). Only cameras
        the database keeps as COLMAP's (not written) change:

        * ``"distortion dropped"`` (not in forward motion): the camera starts as its model camera's pinhole model
          (``pinhole_start``, ``pinhole_model``; the focal length and principal point its start had);
        * ``"principal point freed"`` (not in forward motion): the mapping held the principal point
          (``mapping_refine`` not "all") and the centre test rejected the image centre
          (:func:`intrinsics_fusion.centre_test`): the camera's mapping refines all its intrinsics; only where
          the mapping then refines them all (no other camera holds them);
        * ``"principal point moved"`` (forward motion, whose mapping holds the principal point: refining it there
          diverges): bundle adjustment's principal point and the F's agree and reject the held one
          (:func:`intrinsics_fusion.principal_point_test`, ``supports_move``): the camera starts from the fused
          camera (``start_camera``), its principal point held there.
    """
    out = dict(decisions)
    changes: dict[int, list[str]] = {}
    freed = []
    for rep, i in info.items():
        model, params = cameras.get(int(rep), (None, None))
        dropped = bool(i.get("distortion_dropped")) and model in intrinsics_fusion.NO_DISTORTION.values()
        centre = i.get("centre_test")
        off_centre = mapping_refine != "all" and centre is not None and not centre.get("held", True)
        moved = (mapping_refine != "all" and model is not None
                 and bool((i.get("principal_point_test") or {}).get("supports_move")))
        for cid in groups.get(int(rep), [int(rep)]):
            d = decisions.get(cid)
            if d is None or d.write:
                continue
            if d.forward_motion:
                if moved:
                    out[cid] = replace(d, start_camera=(model, [float(v) for v in params]))
                    changes.setdefault(cid, []).append("principal point moved")
                continue
            if dropped and not (d.pinhole_start and d.pinhole_model == model):
                out[cid] = replace(out[cid], pinhole_start=True, pinhole_model=model, distortion_start=None)
                changes.setdefault(cid, []).append("distortion dropped")
            if off_centre and d.mapping_refine != "all":
                out[cid] = replace(out[cid], mapping_refine="all")
                freed.append(cid)
    if freed and _mapping_refine(out) == "all":
        for cid in freed:
            changes.setdefault(cid, []).append("principal point freed")
    else:
        for cid in freed:
            out[cid] = replace(out[cid], mapping_refine=decisions[cid].mapping_refine)
    changes = {cid: changes[cid] for cid in sorted(changes)}
    return (out if changes else {}), changes


def leave_to_colmap(camera_id: int, why: str, opts: PipelineOptions) -> Decision:
    """The decision for a camera that was not calibrated (``why``): the database keeps COLMAP's camera and the
    mapping refines it as an untrusted camera's (under ``refine="auto"``: ``opts.untrusted_refine``; else the
    requested refinement).

    A camera nothing calibrated is an untrusted one with no calibration at all. Until the 20th session it was
    mapped with COLMAP's default refinement, the principal point held at the centre; measured on the drone survey's
    corner crop (nadir-flat-corner, principal point 274 px off-centre, no pair usable: every one plane-dominated),
    the fusion's information bundle adjustment then took 322 s to free the principal point (the whole run 388–486
    s) before the model was mapped again with it free (:func:`selected_model_starts`); refined from the first
    mapping, the run takes 69 s, and the final focal length lies within one of bundle adjustment's σ_f of the slower
    path's (0.32 % against 0.18 % off; centres 1.37× against 0.81× PINHOLE refine-all: the flat field turns that σ
    into 1.7×; docs/raw/selected_model_s20.md)."""
    auto = opts.refine == "auto"
    start = ("COLMAP's view-graph focal" if auto and opts.untrusted_start == "view_graph" else "COLMAP's camera")
    refine = opts.untrusted_refine if auto else opts.refine
    what = {"all": "bundle adjustment refining focal length, principal point and distortion",
            "default": "COLMAP's default refinement"}
    action = (f"the database keeps COLMAP's camera; the mapping starts from {start} with "
              + (what.get(refine, f"refine={refine}") if auto else f"refine={opts.refine}"))
    return Decision(camera_id, False, None, None, refine, f"not calibrated ({why}): {action}", action=action,
                    start=opts.untrusted_start if auto else "colmap")


def write_back(database: Path, decisions: dict[int, Decision]) -> Path | None:
    """Write the decided cameras into the database (one transaction, with a backup); returns the backup."""
    todo = {cid: (d.model, d.params) for cid, d in decisions.items() if d.write}
    if not todo:
        return None
    return database_write.write_cameras(database, todo, backup=True)


# ----------------------------------------------------------------------------------------------------------
# mapping and fusion


def _mapping_refine(decisions: dict[int, Decision]) -> str:
    """One refinement for the mapper (its switches are global): the most cautious of the cameras' that refine
    at all; "none" only where every camera asks to be held (a trusted K held must not hold an untrusted or
    left-out camera at COLMAP's guess: measured with ``trusted_refine="none"`` on herzjesu-P8-portrait, the
    turned photograph's camera held 33 % off, 1.95× the best mode's centre error)."""
    order = ("none", "focal", "default", "all")
    asked = [d.mapping_refine for d in decisions.values()]
    refining = [r for r in asked if r != "none"]
    return min(refining, key=order.index) if refining else "none"


def resolve_mapper(decisions: dict[int, Decision], opts: PipelineOptions) -> str:
    """The mapper to run first: ``opts.mapper``, with "auto" resolved (:data:`options.MAPPERS`): the incremental
    one (:func:`fallback_mapper` says what follows it when it leaves images out)."""
    return "incremental" if opts.mapper == "auto" else opts.mapper


def fallback_mapper(decisions: dict[int, Decision], opts: PipelineOptions) -> str | None:
    """The mapper run when the first one registers only part of the images (or none): with "auto", the global
    mapper where an untrusted camera moves in near-pure translation (incremental registration from an unknown
    focal is fragile there: kitti-seq1 registered 3 of 51 images in one of three seeds, docs/forward_mapper.md);
    else None."""
    if opts.mapper != "auto":
        return None
    return "global" if any(d.forward_motion and not d.write for d in decisions.values()) else None


def database_image_count(path: Path) -> int:
    """The number of images a COLMAP database holds (read-only SQLite; a reconstruction's ``images`` are only
    the ones it registered)."""
    import sqlite3

    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            return int(con.execute("SELECT COUNT(*) FROM images").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise ScrewcalError(f"cannot count the images of {path}: {exc}") from None


def _mapping_copy(paths: Paths, copy: Path, decisions: dict[int, Decision], opts: PipelineOptions,
                  mapper: str, *, stored: bool = False, groups: dict[int, list[int]] | None = None) -> None:
    """The private database the mapper reads: an SQLite backup-API copy with the start the decisions ask for
    (``stored``: the cameras as the database holds them).

    ``groups`` (lenses to map as one camera, :func:`mapping_groups`): each group whose cameras all have a
    decision is made one camera in the copy, so that bundle adjustment refines one set of intrinsics for the
    lens instead of one per image."""
    import sqlite3

    src = sqlite3.connect(f"file:{paths.database}?mode=ro", uri=True)
    dst = sqlite3.connect(str(copy))
    try:
        src.backup(dst)
    finally:
        dst.close()
        src.close()
    if stored:
        return
    if groups:
        merged = camera_groups.merge_cameras(copy, {r: ids for r, ids in groups.items()
                                                    if all(m in decisions for m in ids)})
        gone = {m for r, ids in merged.items() for m in ids if m != r}
        decisions = {c: d for c, d in decisions.items() if c not in gone}
    # the global mapper consumes what calibrate_view_graph makes of the pairs (as COLMAP's own global mode):
    # every untrusted camera; the incremental mapper only the focal of those that start from the view graph
    from_view_graph = {c: d for c, d in decisions.items() if d.write or mapper == "global" or d.start == "view_graph"}
    if (opts.refine == "auto" and opts.untrusted_start == "view_graph"
            and any(not d.write for d in from_view_graph.values())):
        _view_graph_start(copy, from_view_graph, opts, focal_only=mapper != "global")
    if opts.refine == "auto":
        _start_models(copy, decisions)


def mapping_groups(calibrations: Calibrations) -> dict[int, list[int]]:
    """The lenses calibrated from several identical cameras (``calibrations.groups``) that the mapping makes one
    camera: those whose calibration is trusted (the F's of all its images agree on one K) or names a critical
    configuration (the F's cannot tell one K from several, and COLMAP's identical cameras are the evidence left).
    A group whose calibration is untrusted in general motion (the F's do not agree on one K: it may be a zoom
    lens without EXIF, whose images COLMAP stores identically) is mapped as stored, one camera per image.

    Measured with a camera per image (docs/raw/percam_s10.md, 3 seeds): mapped as stored after a critical
    configuration, each camera refining its own focal length, principal point and distortion from one image's
    tracks, dtu-scan37 came out at 1.95-3.3 mm / 0.71-1.16° (1.96× COLMAP's default in rotation) and kitti-seq1
    registered 2 of 51 images in two seeds, against 0.669 mm / 0.158° and 51 of 51 as one camera; and fountain-P11
    zoomed 1/0.85 in 5 of its 11 images (docs/raw/zoom_percam_s10.md), its calibration untrusted (σ_f 17 %), mapped as
    one camera 0.278 m / 3.85° (43× COLMAP's default), as stored 0.0102 m / 0.159°."""
    out = {}
    for rep, ids in calibrations.groups.items():
        cc = calibrations.get(rep)
        if cc is None:
            continue
        if cc.trusted or cc.critical:
            out[rep] = list(ids)
    return out


def lens_clusters(rec: "pycolmap.Reconstruction", fusion: dict, calibrations: Calibrations,
                  mapped_groups: dict[int, list[int]], alpha: float = 0.01,
                  found: dict[int, list[int]] | None = None) -> dict[int, list[int]]:
    """The lenses among the cameras of a calibration group that the mapping kept one per image (not in
    ``mapped_groups``: its calibration untrusted in general motion), from bundle adjustment's focal lengths:
    :func:`camera_groups.focal_clusters` on each registered camera's (fx + fy)/2 with σ = ½√(σ_fx² + σ_fy²) from
    the fusion's information bundle adjustment (the smaller side of its range for correlated fx, fy: one lens is
    rather split, mapped as stored, than two lenses made one).

    The F's of a zoom lens's images cannot agree on one K, but after mapping each image's focal length is
    determined by its own tracks (measured on fountain-P11 zoomed 1/0.85 in 5 of its 11 images: 2751-2761 px,
    σ 9-10, and 3237-3247, σ 12-14, for the true 2759.5 and 3246.5), so the lenses show. A mapping with a camera
    per image can be far off, though, and its σ's do not say so (fountain-P11-mixed-percam, one lens: 2261-2408 px
    for the true 2759.5, σ 5-6 px): the lenses found are then parts of one, and mapped with those parts the next
    round's estimates join them. ``found``: the lenses of the previous round ({representative in ``rec``: camera
    ids}); its lenses are clustered as units and only merge.

    Returns:
        {smallest camera id: camera ids} for every lens of two or more cameras (``found``'s included); {} when none.
    """
    registered = {int(rec.image(i).camera_id) for i in rec.reg_image_ids()}
    found = found or {}
    out: dict[int, list[int]] = {}
    for rep, ids in calibrations.groups.items():
        if rep in mapped_groups:
            continue
        units = {r: m for r, m in found.items() if set(m) <= set(ids)}
        units.update({c: [c] for c in ids if not any(c in m for m in units.values())})
        reps = [r for r in sorted(units) if r in registered and "std_bundle_adjustment" in (fusion.get(r) or {})]
        K = [fusion[r]["K_bundle_adjustment"] for r in reps]
        sd = [fusion[r]["std_bundle_adjustment"] for r in reps]
        f = [0.5 * (k["fx"] + k["fy"]) for k in K]
        sf = [0.5 * float(np.hypot(d["fx"], d["fy"])) for d in sd]
        clusters = ([[i] for i in range(len(reps))] if len(reps) < 2 or not all(np.isfinite(v) and v > 0 for v in sf)
                    else camera_groups.focal_clusters(f, sf, alpha))
        for cl in clusters:
            members = sorted(m for i in cl for m in units[reps[i]])
            if len(members) >= 2:
                out[members[0]] = members
    return out


@dataclass(frozen=True)
class MappingPlan:
    """One mapping to try: the mapper, the refinement, and whether the cameras start as the decisions ask
    (``policy``: screwcal's K, the view-graph focal, the distortion found) or as the database holds them after
    the write-back (``stored``: COLMAP's camera for an untrusted one, COLMAP's default mode)."""

    mapper: str
    refine: str
    start: str = "policy"

    def describe(self) -> str:
        return (f"{self.mapper} mapper" if self.start == "policy"
                else f"{self.mapper} mapper with COLMAP's default refinement from the stored cameras")


def mapping_plans(decisions: dict[int, Decision], opts: PipelineOptions, mapper: str | None = None
                  ) -> list[MappingPlan]:
    """The mappings :func:`map_database` tries, in order, each only while images are left out: the policy's
    (:func:`resolve_mapper`, :func:`_mapping_refine`); with mapper "auto" the :func:`fallback_mapper` (forward
    motion: the global mapper); and, with refine and mapper "auto", COLMAP's own default mode (incremental,
    principal point held, the cameras as stored) where the policy's refinement is another: the model that
    registers more images is kept, so that no image COLMAP's default would register is lost to the policy
    (measured on an intermediate version whose motion test missed a drive: kitti-seq1's corner crop, mapped
    with refine-all from the view-graph focal, registered 3 of 51 images where COLMAP's default registered 51)."""
    refine = _mapping_refine(decisions)
    plans = [MappingPlan(mapper or resolve_mapper(decisions, opts), refine)]
    fallback = fallback_mapper(decisions, opts) if mapper is None else None
    if fallback is not None:
        plans.append(MappingPlan(fallback, refine))
    if mapper is None and opts.mapper == "auto" and opts.refine == "auto" and refine != "default":
        plans.append(MappingPlan("incremental", "default", "stored"))
    return plans


def map_database(paths: Paths, decisions: dict[int, Decision], opts: PipelineOptions,
                 mapper: str | None = None, groups: dict[int, list[int]] | None = None,
                 starts: dict | None = None, first_plan_only: bool = False,
                 placed: dict | None = None) -> tuple["pycolmap.Reconstruction", str, str]:
    """pycolmap's mapper with the refinement the decisions ask for, on a private copy of the database; while
    images are left out, the next of :func:`mapping_plans` too, and the model that registers the most images is
    kept (the earlier one on a tie). An image a model places against most of its matches counts as left out
    (:func:`mapping.misplaced_images`, ``opts.misplaced_share_factor``).

    pycolmap migrates a database it opens to its own schema (a COLMAP 3.x file would become unreadable to
    COLMAP 3.x): the mapper reads an SQLite backup-API copy in the output folder, removed afterwards. ``groups``:
    the lenses to map as one camera (:func:`mapping_groups`; the model then holds the group's smallest camera id
    for all its images). ``starts``: filled with {camera id: {"model", "params"}} of the cameras the kept model's
    mapping started from (screwcal's K, the view-graph focal, the distortion found, or the camera as stored).
    ``first_plan_only``: only the first plan runs (a re-mapping: the model it refines exists, so a plan that
    leaves images out is not rescued by the others, each a whole mapping). ``placed``: filled with
    {"registered", "placed"} of the kept model (placed: registered less the images it places against their
    matches).

    Returns:
        (the largest model, also written to ``output/sparse/0``; the name of the mapper that made it, with
        " (COLMAP default)" for COLMAP's default mode; the refinement it mapped with).
    """
    import sqlite3

    work = paths.output / "_mapping_db"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    plans = mapping_plans(decisions, opts, mapper)[:1 if first_plan_only else None]
    best, best_plan, total, best_good = None, plans[0], None, 0
    try:
        for k, plan in enumerate(plans):
            if k:
                log.info("the %s registered %s of %d images: trying the %s", plans[k - 1].describe(),
                         0 if best is None else best.num_reg_images(), total, plan.describe())
            copy = work / f"database{k}.db"
            _mapping_copy(paths, copy, decisions, opts, plan.mapper, stored=plan.start == "stored", groups=groups)
            start = database_write.read_cameras(copy) if starts is not None else {}
            total = database_image_count(copy) if total is None else total
            try:
                rec = mapping.run_mapping(copy, paths.images, paths.output if k == 0 else work / f"run{k}",
                                          mapper=plan.mapper, refine=plan.refine, num_threads=opts.num_threads,
                                          seed=opts.seed)
            except ScrewcalError:
                if k == len(plans) - 1 and best is None:
                    raise
                rec = None
            good = None if rec is None else _placed_images(rec, copy, opts, plan)
            if rec is not None and (best is None or good > best_good):
                if k:
                    mapping.write_sparse(rec, paths.output)
                best, best_plan, best_good = rec, plan, good
                if starts is not None:
                    starts.clear()
                    starts.update({int(c): {"model": v[0], "params": [float(x) for x in v[1]]}
                                   for c, v in start.items()})
            if best is not None and best_good >= total:
                break
        name = best_plan.mapper + ("" if best_plan.start == "policy" else " (COLMAP default)")
        if placed is not None:
            placed.update(registered=int(best.num_reg_images()), placed=int(best_good))
        return best, name, best_plan.refine
    except sqlite3.Error as exc:
        raise ScrewcalError(f"cannot copy {paths.database} for mapping: {exc}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _placed_images(rec: "pycolmap.Reconstruction", copy: Path, opts: PipelineOptions, plan: "MappingPlan") -> int:
    """The registered images of a plan's model less those :func:`mapping.misplaced_images` names (``copy``: the
    database it was mapped from): a model that registers every image but places one against its matches is not
    complete, and the next plan runs (measured on the synthetic straight drive: its first frame 45 steps behind
    the drive in two incremental mappings of three, the model's centre error 2.46 m against 0.0019 m)."""
    n = rec.num_reg_images()
    if not opts.misplaced_share_factor:
        return n
    bad = mapping.misplaced_images(rec, copy, float(opts.misplaced_share_factor))
    if bad:
        log.info("the %s placed %d image(s) against most of their matches (%s): counted as not registered",
                 plan.describe(), len(bad), ", ".join(rec.image(i).name for i in bad))
    return n - len(bad)


def _view_graph_start(copy: Path, decisions: dict[int, Decision], opts: PipelineOptions, *,
                      focal_only: bool = False) -> bool:
    """COLMAP's own focal estimate from the view graph (``pycolmap.calibrate_view_graph``) as the mapping's
    start for the untrusted cameras, in the private mapping copy only; the trusted cameras keep screwcal's
    K. Returns whether pycolmap calibrated the view graph (else COLMAP's guess stays).

    ``calibrate_view_graph`` also re-estimates every pair's relative pose with its focal and turns the pairs
    it cannot explain DEGENERATE: what the global mapper consumes, but where the focal is wrong it takes the
    pairs away from the incremental mapper, which estimates its own two-view geometry (measured on the
    synthetic orbit-long, f = 5·w: view-graph focal 66 % off, 27 of 32 verified pairs made DEGENERATE, 11 of 16
    images registered against COLMAP's 16). With ``focal_only`` (for the incremental mapper) it runs on a
    scratch copy and only the cameras it calibrated are carried into ``copy``; the verified pairs stay COLMAP's.
    """
    vg = pycolmap.ViewGraphCalibrationOptions()
    vg.random_seed = int(opts.seed)
    target = copy.with_name("view_graph.db") if focal_only else copy
    if focal_only:
        shutil.copyfile(copy, target)
    ok = bool(pycolmap.calibrate_view_graph(str(target), vg))
    todo = {cid: (d.model, d.params) for cid, d in decisions.items() if d.write}
    if focal_only:
        calibrated = database_write.read_cameras(target)
        todo.update({cid: tuple(calibrated[cid][:2]) for cid, d in decisions.items()
                     if not d.write and cid in calibrated})
        target.unlink(missing_ok=True)
    if todo:
        database_write.write_cameras(copy, todo, backup=False)
    return ok


#: Stored models an untrusted camera's found distortion may replace in the mapping copy (COLMAP's guesses: a
#: single focal length and at most one radial term, all of them zero where the distortion test ran).
_RADIAL_START_FROM = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL")


def _start_models(copy: Path, decisions: dict[int, Decision]) -> None:
    """The camera model an untrusted camera starts the mapping with, in the private mapping copy (one read,
    a write per prior flag: each camera keeps the flag the copy stores, so that COLMAP's guess is not made a
    focal prior), from the stored (or view-graph) focal and principal point:

    * ``start_camera`` (a re-mapping, :func:`selected_model_starts`): that model and those parameters.

    * ``pinhole_start`` (stored no distortion, the test rules it out): PINHOLE. The distortion term COLMAP's
      SIMPLE_RADIAL adds is a parameter the data do not ask for (measured: it costs accuracy on undistorted
      images, and let forward motion drift); PINHOLE rather than SIMPLE_PINHOLE even where the calibration kept
      fx = fy: measured on the synthetic orbit, SIMPLE_PINHOLE's start ended at 0.197° rotation error against
      PINHOLE's 0.035°. In forward motion, where the mapping refines as COLMAP's default does, SIMPLE_PINHOLE
      where the stored camera has one focal length: COLMAP's default refinement without the distortion term,
      not with a second focal length the F's cannot determine there (measured on kitti-seq1's corner crop:
      PINHOLE drifted to fx 806, fy 969 px for 707).
    * ``distortion_start`` (the test found distortion): RADIAL. The focal length is not trusted, the
      distortion is (|λ| > 3σ_λ from every pair's matches, a test of its own); k1, k2 are the division model's at
      the start focal and principal point, and bundle adjustment refines them as it refines COLMAP's k (measured
      on herzjesu-P8-pincushion, k1 = 0.06, k2 = 0.01, untrusted at σ_f 0.68 %: COLMAP's SIMPLE_RADIAL has no k2
      and ends at 1.8× the rotation error of a re-adjustment with the four radial terms free).
    """
    stored = database_write.read_cameras(copy)
    todo = {}
    for cid, d in decisions.items():
        if d.write or cid not in stored or not (d.pinhole_start or d.distortion_start is not None or d.start_camera):
            continue
        if d.start_camera:
            todo[cid] = (str(d.start_camera[0]), [float(v) for v in d.start_camera[1]])
            continue
        model, params, width, height, _ = stored[cid]
        cam = pycolmap.Camera(model=model, width=width, height=height, params=params)
        f = [float(cam.params[i]) for i in cam.focal_length_idxs()]
        cx, cy = (float(cam.params[i]) for i in cam.principal_point_idxs())
        if d.pinhole_start and d.pinhole_model == "SIMPLE_PINHOLE" and len(f) == 1:
            todo[cid] = ("SIMPLE_PINHOLE", [f[0], cx, cy])
        elif d.pinhole_start:
            todo[cid] = ("PINHOLE", [f[0], f[-1], cx, cy])
        else:
            f_mean = float(np.mean(f))
            K = np.array([[f_mean, 0.0, cx], [0.0, f_mean, cy], [0.0, 0.0, 1.0]])
            k1, k2 = distortion.division_to_colmap(d.distortion_start, K, (width, height), "RADIAL")
            todo[cid] = ("RADIAL", [f_mean, cx, cy, float(k1), float(k2)])
    for flag in (True, False):  # each camera keeps its stored prior flag (COLMAP's guess: none)
        some = {cid: v for cid, v in todo.items() if bool(stored[cid][4]) == flag}
        if some:
            database_write.write_cameras(copy, some, prior_focal_length=flag, backup=False)


def fuse_intrinsics(rec: "pycolmap.Reconstruction", calibrations: dict[int, CameraCalibration],
                    opts: PipelineOptions, mapper: str = "incremental"):
    """The fusion of all the evidence on K (refine="auto" only); returns (reconstruction, per-camera info)."""
    screwcal = {}
    for cid, cc in calibrations.items():
        ok = np.all(np.isfinite(cc.covariance)) and cc.focal_rel_std > 0
        screwcal[cid] = None if cc.critical or not ok else intrinsics_fusion.screwcal_observation(cc.K, cc.covariance)
    # The fusion's adjustments leave out the two-view tracks (FusionOptions.min_track_length) of the cameras whose
    # calibration is an observation of K, not of the others: in a critical configuration (or with nothing
    # calibrated) bundle adjustment's K rests on a handful of observations, and leaving some out redraws the
    # estimate within its σ rather than improving it. Measured on the synthetic orbit (optical axes through one
    # point, cy's σ 12 px): one two-view point with a 6σ residual holds cy 8.5 px (0.7σ) from where the other
    # 3 458 points put it, and the rotations follow (0.148° with it, 0.300° without; 9 random points of the
    # longer tracks left out instead: 0.128-0.214°); orbit-long 0.034-0.062° → 0.069°. Where screwcal's K is an
    # observation the short tracks' contamination is what moves the poses (docs/raw/short_tracks_s21.md).
    # after the global mapper (its final bundle adjustment has a robust loss; pycolmap's default has none) an
    # unchanged K keeps the mapper's reconstruction: measured, re-adjusting raised the median centre error by
    # 19 % on the synthetic street and 13 % on kitti-seq1 (−7 % in a third run); after the incremental mapper,
    # whose own bundle adjustment it is, the re-adjusted one stays (on dtu-scan37 the two are identical); and
    # under forward motion it is the information bundle adjustment that frees the principal point the mapping held;
    # nor is fx ≠ fy tested there (intrinsics_fusion.aspect_test): in near-pure translation the aspect is nearly
    # a free direction of bundle adjustment (measured on kitti-seq1-corner: fy/fx 0.965 for the true 1.000 at a
    # likelihood ratio of 3.1, below the test's 6.6 but not by much)
    forward = any(cc.forward_motion for cc in calibrations.values())
    # forward motion: bundle adjustment's principal point (freed after a mapping that held it) is tested
    # against the F's; where they contradict each other the mapping's reconstruction stands, for every camera
    # (pycolmap's refinement switch is global). In forward motion a principal-point shift is nearly a rotation
    # of every camera, so bundle adjustment can drift it while stating a small σ (measured on kitti-seq1:
    # 50-65 px off with σ ~5 px, while the F's say 13 px with σ 3 px); on the synthetic street the two agree
    # within 3 px and the principal point moves (0.4 px from the truth, against COLMAP's 6.7 px; χ² 6.7-8.0
    # against 9.2). The F's stated principal-point σ is optimistic in forward
    # motion (errors of 2.4σ on the street, 6σ on forward-barrel, 4.5σ on kitti-seq1): the test is conservative.
    # And the move needs evidence: the F's must also reject the principal point the mapping held. Measured on
    # kitti-seq1-barrel (a real drive through a lens): the F's pp, σ (960, 49) px, "agreed" with bundle
    # adjustment's (χ² 0.02), which was 18 px off where the held one was 2 px off in cy: 2.0× the best mode's
    # centre error, from an agreement a test that vague cannot refuse.
    checks = {cid: (cc.K[:2, 2], cc.principal_point_test_covariance())
              for cid, cc in calibrations.items() if cc.forward_motion}
    final, info = intrinsics_fusion.fuse_reconstruction(rec, screwcal, options=opts.calibration.fusion,
                                                        num_threads=opts.num_threads,
                                                        keep_unchanged=mapper == "global" and not forward,
                                                        principal_point_checks=checks,
                                                        aspect_cameras=[] if forward else None,
                                                        short_track_cameras=[c for c, o in screwcal.items()
                                                                             if o is not None])
    # Where the principal point moves, it moves to the information-weighted mean of bundle adjustment's and the
    # F's (principal_point_test's "fused"), held there while focal length and distortion are re-adjusted: both
    # are independent estimates, and either alone throws the other's information away. Measured (6 drives, 3
    # seeds; error of the final principal point): kitti-seq1-corner 8.8 / 24 / 29 px (bundle adjustment's) →
    # 10 / 17 / 12 px, kitti-seq1-barrel-corner 16–24 → 11–13 px, forward-barrel's Birge-case seed 7.0 px (the
    # F's) → 1.1 px (the street's bundle adjustment is ~5× sharper than its F's, the crops' about as sharp);
    # rotation error 0.115° → 0.057°, 0.198° → 0.056°, 0.039° → 0.012° (docs/policy_bench.md).
    tested, to_fs = [], {}
    for cid in checks:
        test = info.get(cid, {}).get("principal_point_test")
        if test is None:
            continue
        tested.append(cid)
        if test["supports_move"] or (not test["consistent"] and _held_rejected_beyond_disagreement(test)):
            to_fs[cid] = np.asarray(test["fused"], float)
            why = ("agrees with the fundamental matrices', which reject the held one" if test["supports_move"] else
                   "contradicts the fundamental matrices', which reject the held one even with their covariance "
                   "scaled until the two agree")
            info[cid]["status"] = (
                f"bundle adjustment's principal point {why} (forward motion): the principal point held at the "
                "information-weighted mean of the two, focal length and distortion re-adjusted")
            continue
        info[cid]["status"] = (
            "bundle adjustment's principal point contradicts the fundamental matrices' (forward motion): the "
            "mapping's reconstruction stands, principal point as stored" if not test["consistent"] else
            "the fundamental matrices do not reject the principal point the mapping held (forward motion): no "
            "evidence for bundle adjustment's move, the mapping's reconstruction stands, principal point as stored")
    if not tested:
        return final, info
    out = pycolmap.Reconstruction(rec)
    if to_fs:
        for cid, pp in to_fs.items():
            K = mapping.camera_K(out.cameras[cid])
            out.cameras[cid].params = intrinsics_fusion.with_pinhole(out.cameras[cid], [K[0, 0], K[1, 1], *pp])
        intrinsics_fusion.bundle_adjust(out, refine_focal=True, refine_principal_point=False, refine_extra=True,
                                        num_threads=opts.num_threads,
                                        stop_within_sigma=opts.calibration.fusion.stop_within_sigma)
        for cid in to_fs:
            info[cid]["K_after_principal_point_rule"] = mapping.camera_K(out.cameras[cid]).tolist()
    return out, info


def _held_rejected_beyond_disagreement(test: dict) -> bool:
    """Whether the F's reject the principal point the mapping held even with their covariance scaled by the
    Birge ratio of their disagreement with bundle adjustment's (χ²/dof of that test, at least 1): the standard
    inflation that makes two inconsistent estimates just consistent, all of it charged to the F's (the
    conservative side: a larger σ rejects less). Measured: kitti-seq1, the F's reject the held centre at χ² 29
    but disagree with bundle adjustment at χ² 54 (ratio 27): 29/27 does not reject, the held one stands (it is
    11 px off, the F's 13 px); kitti-seq1's corner crop, held χ² 1659 against a disagreement of 9.8 (ratio 4.9):
    rejected, and the F's principal point (15 px off) replaces the held image centre (198 px off)."""
    held = test.get("held_test") or {}
    if "chi2" not in held:
        return False
    birge = max(float(test["chi2"]) / max(int(test.get("dof", 2)), 1), 1.0)
    return float(held["chi2"]) / birge > float(held["threshold"])


def export_ply(rec: "pycolmap.Reconstruction", output: Path) -> Path:
    """The sparse model to ``output/sparse/0`` and its coloured points to ``output/points.ply``."""
    mapping.write_sparse(rec, output)
    return mapping.export_ply(rec, output / "points.ply")
