"""The pipeline's settings: one :class:`PipelineOptions`, built by the CLI or by Python users, and the one home
of the names the pipeline accepts (refine modes, camera models; mapper names live in :mod:`mapping`, camera
modes in :mod:`features`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from . import colmap_io, features, mapping
from .camera_calibration import CameraCalibrationOptions
from .camera_groups import CAMERA_GROUPINGS
from .distortion import DistortionOptions
from .errors import ScrewcalError

__all__ = ["PipelineOptions", "REFINES", "CAMERA_MODELS", "DEFAULT_MAX_PAIRS"]

#: What bundle adjustment refines. "auto" (default): the policy of :mod:`stages` — a trusted calibration is
#: the mapping's start and bundle adjustment refines fx, fy, cx, cy and distortion; an untrusted one leaves
#: the database as COLMAP made it and the mapping starts from COLMAP's camera (``untrusted_refine``);
#: afterwards all the evidence on K is fused (:mod:`intrinsics_fusion`). The other names are
#: :data:`mapping.MAPPING_REFINES`, applied as given with the calibrated K written whatever its trust (no fusion).
REFINES = ("auto",) + tuple(mapping.MAPPING_REFINES)

#: Mapper names. "auto" (default): COLMAP's incremental mapper; for a camera whose calibration is not trusted and
#: whose motion is near-pure translation, the global mapper too when the incremental one leaves images out (the
#: model registering more images is kept). Measured (docs/forward_mapper.md, 3 seeds): on the synthetic street the
#: incremental mapper registered 40 of 40 with 0.91x / 0.98x the best COLMAP mode's centre / rotation error where
#: the global mapper gave 1.14x / 1.40x; on kitti-seq1 it registered 51 of 51 in two seeds and 3 of 51 in the
#: third, which the global mapper (51 of 51 in 3 of 3) replaces.
MAPPERS = ("auto",) + tuple(mapping.MAPPERS)

#: What bundle adjustment refines while mapping a trusted camera under refine="auto" (PipelineOptions.trusted_refine).
TRUSTED_REFINES = ("all", "default", "none")

#: Camera models written back. "auto": keep the database's distortion family (SIMPLE_RADIAL / RADIAL where
#: fx = fy, OPENCV where the aspect is not 1; PINHOLE where the stored model has no distortion).
CAMERA_MODELS = ("auto", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")

#: Pairs per camera re-estimated and used by the calibration (0: all); chosen by measurement in colmap_io.
DEFAULT_MAX_PAIRS = colmap_io.DEFAULT_MAX_PAIRS


@dataclass
class PipelineOptions:
    """Every setting of :func:`pipeline.run` with its default.

    database: COLMAP database (created from ``images`` when it does not exist; default with images:
        ``output/database.db``). images: folder of the images (mapping and database creation need it).
    output: output folder ("screwcal-out"). mapper: "auto" (default) or one of :data:`mapping.MAPPERS`; "auto"
        is "incremental" unless a camera's motion is near-pure translation (a street drive) and its calibration
        is not trusted, then "global" (:data:`MAPPERS`).
    refine: one of :data:`REFINES` ("auto"). camera_id: calibrate only this camera (None: all).
    camera_model: one of :data:`CAMERA_MODELS` ("auto"). dry_run: calibrate and print, write nothing.
    mapping: map after the calibration (True; False: calibration and write-back only, for COLMAP CLI users).
    strict: exit with an error, database untouched, when a calibration is not trusted (False).
    trusted_refine: with refine="auto", what bundle adjustment refines while mapping a camera whose calibration
        is trusted (the fusion frees all intrinsics afterwards): "all" (default), "default" (COLMAP's default
        refinement: focal length(s) and distortion, the principal point held at screwcal's) or "none" (held at
        screwcal's K).
    untrusted_refine: with refine="auto", what bundle adjustment refines while mapping a camera whose
        calibration is not trusted, starting from COLMAP's own camera: "all" (focal length(s), principal point,
        distortion; default, chosen by docs/policy_bench.md: better than COLMAP's default refinement on every
        scene family measured) or "default" (COLMAP's: principal point held at the centre).
    untrusted_start: the start of an untrusted camera in the mapping: "view_graph" (default: COLMAP's own
        focal estimate from the view graph, ``pycolmap.calibrate_view_graph``, on the mapping's private
        copy) or "colmap" (the camera as stored, e.g. COLMAP's guess f = 1.2·max(w, h)). A camera in forward
        motion starts the incremental mapping as stored either way (the view graph's focal comes from the same
        F's, which hold none there; :func:`stages.decide`).
    figure: write ``calibration.png`` (True). max_pairs: pairs per camera used (:data:`DEFAULT_MAX_PAIRS`).
    planar_pairs: use plane-dominated pairs (COLMAP's PLANAR / PLANAR_OR_PANORAMIC) whose raw matches give an
        F with enough off-plane support (:func:`colmap_io.off_plane_support`; True).
    camera_grouping: "identical" (default): single-image cameras whose stored rows are identical (model, size,
        parameters, prior flag; COLMAP's default feature extraction gives every image its own such camera) are
        calibrated as one lens, each gets the result, and the mapping refines one camera for them
        unless their F's disagree with one K (:func:`stages.mapping_groups`); "calibrate": the same calibration, the mapping refines each camera as stored; "stored": every
        camera on its own (:mod:`camera_groups`).
    lens_rounds: with "identical" and refine "auto", where the F's of such a group disagreed with one K (a zoom
        lens without EXIF) and its cameras were mapped one per image, at most this many re-mappings with the
        lenses bundle adjustment's focal lengths show made one camera each (:func:`stages.lens_clusters`; 3:
        measured on fountain-P11-mixed-percam, one lens at each of two sizes, the first round found it in one
        seed of three, the others after a second round; 0: none).
    remap_selected_model: with refine "auto", where the model the fusion selects for a camera the database keeps
        as COLMAP's differs from the one its mapping refined, map once more with the selected model
        (:func:`stages.selected_model_starts`): distortion terms BIC dropped (:func:`intrinsics_fusion.distortion_test`:
        the camera starts as SIMPLE_PINHOLE or PINHOLE); a principal point the mapping held that the centre test
        rejects (:func:`intrinsics_fusion.centre_test`: bundle adjustment refines it); in forward motion, whose
        mapping holds the principal point, one that bundle adjustment and the F's put elsewhere
        (:func:`intrinsics_fusion.principal_point_test`: the camera starts from the fused one). A free k during an
        incremental mapping shapes the structure it leaves (the "doming" of nadir surveys), and so does a principal
        point held off its place. The re-mapped model is kept unless it registers fewer images (True). Measured
        (docs/raw/remap_s19.md, docs/raw/selected_model_s20.md): fountain-P11-zoom 1.84× → 1.46× the best COLMAP
        mode in centres, herzjesu-P8-portrait 0.98× / 1.03× → 0.86× / 0.99×, nadir's rotations 0.63× → 0.53×,
        kitti-seq1-corner 1.95× / 0.62× → 1.75× / 0.55×, the synthetic street 0.95× / 0.88× → 1.04× / 0.91× (its
        re-mapping kept in one seed of three: the others misplaced a frame); nadir-flat 1.18× / 2.27× → 1.34× /
        2.64×. A re-mapping runs its first mapping plan only and is kept only if it places every image it
        registers; the mapping time doubles where it runs (the street: 2.97× COLMAP's default).
    misplaced_share_factor: a registered image whose model explains less than this fraction of the model's median
        share of matched keypoints counts as not registered when the mapping plans are compared, so that the next
        plan runs (:func:`mapping.misplaced_images`, :func:`stages.map_database`; 1/3. Measured on the cached models
        of the 63 benchmark scenes: a frame of the synthetic straight drive placed 45 steps behind the drive at
        0.13×, courtyard's worst-placed image at 0.18×, every other image at 0.42× or more; 0 switches it off).
    camera_mode: cameras when creating a database (:data:`features.CAMERA_MODES`, "per_image_size": one camera
        per image size; "single" makes pycolmap skip every image of another size, e.g. a photograph turned to portrait).
    min_inliers: fewest inlier matches of a usable pair (30). max_num_features / max_image_size: SIFT settings
    when creating a database (8192, 3200). num_threads: threads of pycolmap (2). seed: random seed of the
    calibration and the mapper (0). verbosity: 0 quiet, 1 normal, 2 verbose. calibration: the camera-level
    settings (:class:`camera_calibration.CameraCalibrationOptions`). estimate_distortion: for a camera stored
    without distortion, estimate a one-parameter division model from the inlier matches, and where it is
    significant (|λ| > 3σ) undo it before the F's are estimated and write it back as radial terms (True);
    distortion: its settings (:class:`distortion.DistortionOptions`).
    """

    database: str | Path | None = None
    images: str | Path | None = None
    output: str | Path = "screwcal-out"
    mapper: str = "auto"
    refine: str = "auto"
    camera_id: int | None = None
    camera_model: str = "auto"
    dry_run: bool = False
    mapping: bool = True
    strict: bool = False
    trusted_refine: str = "all"
    untrusted_refine: str = "all"
    untrusted_start: str = "view_graph"
    figure: bool = True
    max_pairs: int = DEFAULT_MAX_PAIRS
    planar_pairs: bool = True
    camera_grouping: str = "identical"
    lens_rounds: int = 3
    remap_selected_model: bool = True
    misplaced_share_factor: float = 1.0 / 3.0
    camera_mode: str = "per_image_size"
    min_inliers: int = 30
    max_num_features: int = 8192
    max_image_size: int = 3200
    num_threads: int = 2
    seed: int = 0
    verbosity: int = 1
    calibration: CameraCalibrationOptions = field(default_factory=CameraCalibrationOptions)
    estimate_distortion: bool = True
    distortion: DistortionOptions = field(default_factory=DistortionOptions)

    def check(self) -> "PipelineOptions":
        """Validate the names and numbers (the paths are checked by the pipeline); returns self."""
        for name, value, allowed in (("mapper", self.mapper, MAPPERS), ("refine", self.refine, REFINES),
                                     ("camera mode", self.camera_mode, features.CAMERA_MODES),
                                     ("camera grouping", self.camera_grouping, CAMERA_GROUPINGS),
                                     ("camera model", self.camera_model, CAMERA_MODELS),
                                     ("trusted refine", self.trusted_refine, TRUSTED_REFINES),
                                     ("untrusted refine", self.untrusted_refine, ("all", "default")),
                                     ("untrusted start", self.untrusted_start, ("view_graph", "colmap"))):
            if value not in allowed:
                raise ScrewcalError(f"unknown {name} {value!r}: use one of {', '.join(allowed)}")
        for name in ("min_inliers", "max_num_features", "max_image_size"):
            if int(getattr(self, name)) < 1:
                raise ScrewcalError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if isinstance(self.lens_rounds, bool) or not isinstance(self.lens_rounds, int) or self.lens_rounds < 0:
            raise ScrewcalError(f"lens_rounds must be a whole number >= 0, got {self.lens_rounds!r}")
        if not isinstance(self.remap_selected_model, bool):
            raise ScrewcalError(f"remap_selected_model must be True or False, got {self.remap_selected_model!r}")
        v = self.misplaced_share_factor
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 <= v < 1):
            raise ScrewcalError(f"misplaced_share_factor must lie in [0, 1) (0: off), got {v!r}")
        if int(self.max_pairs) < 0:
            raise ScrewcalError(f"max_pairs must be 0 (all) or a positive integer, got {self.max_pairs}")
        if int(self.num_threads) == 0 or int(self.num_threads) < -1:
            raise ScrewcalError(f"num_threads must be a positive integer or -1, got {self.num_threads}")
        if self.camera_id is not None and int(self.camera_id) < 1:
            raise ScrewcalError(f"camera id must be a positive integer, got {self.camera_id}")
        if self.database is None and self.images is None:
            raise ScrewcalError("give --database, --images or both")
        self.calibration.seed = int(self.seed)
        self.calibration.check()
        self.distortion.check()
        return self
