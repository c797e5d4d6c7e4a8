"""Run COLMAP's incremental, global (GLOMAP) or hierarchical mapper on a database with a chosen intrinsics
refinement.

This module is the one home of the mapper names (:data:`MAPPERS`, described in :data:`MAPPER_DOCS`) and of
the refine names (:data:`REFINES`, described in :data:`REFINE_DOCS`); the CLI and the pipeline import them.
Every mapper honours the same refine flags (bundle adjustment and, where the mapper has it, absolute-pose
registration): with "none" the calibrated K written to the database stays exactly as it is.

pycolmap's logging is not configured here: the entry points (CLI, scripts) do it once.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any, Dict

import numpy as np
import pycolmap

from .errors import ScrewcalError

#: Mapper name → what it runs (one line each, for --help texts).
MAPPER_DOCS: Dict[str, str] = {
    "incremental": "COLMAP's incremental mapper (pycolmap.incremental_mapping): register images one by one, "
                   "bundle adjustment as it grows; the reference, slowest on large databases",
    "global": "GLOMAP's global mapper (pycolmap.global_mapping): rotation averaging and global positioning, then "
              "one bundle adjustment; fast, less robust to bad pairs",
    "hierarchical": "COLMAP's hierarchical mapper (pycolmap.hierarchical_mapping): partition the view graph into "
                    "overlapping clusters, map each incrementally (in parallel), merge; for large databases",
}
#: The mapper names run_mapping accepts (the keys of MAPPER_DOCS).
MAPPERS = tuple(MAPPER_DOCS)

#: Refine name → what bundle adjustment may change of the cameras (one line each, for --help texts).
REFINE_DOCS: Dict[str, str] = {
    "auto": "the pipeline's policy (stages.decide): all for a trusted calibration, options.untrusted_refine "
            "otherwise, then the post-mapping fusion; run_mapping itself needs one of the others",
    "none": "intrinsics stay exactly as stored in the database (bundle adjustment and absolute-pose "
            "registration refine nothing of the camera)",
    "focal": "bundle adjustment refines the focal length(s) only",
    "all": "focal length(s), principal point and extra (distortion) parameters",
    "default": "COLMAP's own default: focal length(s) and extra parameters, principal point fixed",
}
#: All refine names (the CLI's choices), "auto" first.
REFINES = tuple(REFINE_DOCS)
#: The refine names run_mapping / mapper_options accept directly ("auto" resolved beforehand).
MAPPING_REFINES = tuple(r for r in REFINES if r != "auto")
_REFINE_FLAGS = {  # (focal, principal point, extra params)
    "none": (False, False, False),
    "focal": (True, False, False),
    "all": (True, True, True),
    "default": (True, False, True),
}


def _incremental_options(refine: str, num_threads: int, seed: int) -> "pycolmap.IncrementalPipelineOptions":
    focal, pp, extra = _REFINE_FLAGS[refine]
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = num_threads
    opts.random_seed = seed
    opts.min_model_size = 3
    opts.ba_refine_focal_length = focal
    opts.ba_refine_principal_point = pp
    opts.ba_refine_extra_params = extra
    # Registration of new images (absolute pose) has its own intrinsics refinement switches.
    opts.mapper.abs_pose_refine_focal_length = focal
    opts.mapper.abs_pose_refine_extra_params = extra
    opts.mapper.num_threads = num_threads
    opts.mapper.random_seed = seed
    opts.triangulation.random_seed = seed
    return opts


def _global_options(refine: str, num_threads: int, seed: int) -> "pycolmap.GlobalPipelineOptions":
    focal, pp, extra = _REFINE_FLAGS[refine]
    opts = pycolmap.GlobalPipelineOptions()
    opts.num_threads = num_threads
    opts.random_seed = seed
    opts.min_model_size = 3
    m = opts.mapper
    m.num_threads = num_threads
    m.random_seed = seed
    m.rotation_averaging.random_seed = seed
    m.global_positioning.random_seed = seed
    m.global_positioning.use_gpu = False
    m.retriangulation.random_seed = seed
    ba = m.bundle_adjustment
    ba.refine_focal_length = focal
    ba.refine_principal_point = pp
    ba.refine_extra_params = extra
    ba.ceres.use_gpu = False
    ba.ceres.solver_options.num_threads = num_threads
    return opts


def _hierarchical_options(refine: str, num_threads: int, seed: int) -> "pycolmap.HierarchicalPipelineOptions":
    """Hierarchical mapper: the incremental options (same refine flags) for every cluster; clustering as
    COLMAP's defaults (leaf clusters of at most 500 images, 50 images of overlap)."""
    opts = pycolmap.HierarchicalPipelineOptions()
    opts.num_threads = num_threads
    # clusters mapped concurrently; each cluster's mapper gets the threads too (as COLMAP's own default -1)
    opts.num_workers = num_threads if num_threads > 0 else -1
    opts.incremental_options = _incremental_options(refine, num_threads, seed)
    return opts


def mapper_options(mapper: str = "incremental", refine: str = "focal", *, num_threads: int = 2, seed: int = 0) -> Any:
    """The pycolmap pipeline options run_mapping uses (IncrementalPipelineOptions, GlobalPipelineOptions or
    HierarchicalPipelineOptions)."""
    if mapper not in MAPPERS:
        raise ScrewcalError(f"unknown mapper {mapper!r}; expected one of {', '.join(MAPPERS)}")
    if refine == "auto":
        raise ScrewcalError("refine 'auto' is chosen from the calibration (pipeline.choose_refine) before "
                            f"mapping: run_mapping needs one of {', '.join(MAPPING_REFINES)}")
    if refine not in MAPPING_REFINES:
        raise ScrewcalError(f"unknown refine {refine!r}; expected one of {', '.join(MAPPING_REFINES)}")
    if not isinstance(num_threads, (int, np.integer)) or num_threads == 0 or num_threads < -1:
        raise ScrewcalError(f"num_threads must be a positive integer or -1, got {num_threads!r}")
    if not isinstance(seed, (int, np.integer)) or seed < -1:
        raise ScrewcalError(f"seed must be a non-negative integer (or -1 for random), got {seed!r}")
    if mapper == "incremental":
        return _incremental_options(refine, int(num_threads), int(seed))
    if mapper == "hierarchical":
        return _hierarchical_options(refine, int(num_threads), int(seed))
    return _global_options(refine, int(num_threads), int(seed))


def run_mapping(
    database_path: str | os.PathLike,
    image_dir: str | os.PathLike,
    output_dir: str | os.PathLike,
    *,
    mapper: str = "incremental",
    refine: str = "focal",
    num_threads: int = 2,
    seed: int = 0,
) -> "pycolmap.Reconstruction":
    """Map a database and return the largest model, also written to ``output_dir/sparse/0``.

    ``mapper``: one of :data:`MAPPERS`; intrinsics start from the cameras stored in the database; ``refine``
    (one of :data:`MAPPING_REFINES`) chooses what bundle adjustment may change, the same for every mapper
    (:data:`REFINE_DOCS`). Raises ScrewcalError when no image registers.
    """
    database_path = Path(database_path)
    if not database_path.is_file():
        raise ScrewcalError(f"database {database_path} does not exist")
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise ScrewcalError(f"image directory {image_dir} does not exist")
    opts = mapper_options(mapper, refine, num_threads=num_threads, seed=seed)
    output_dir = Path(output_dir)
    work = output_dir / "_models"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    if mapper == "incremental":
        models = pycolmap.incremental_mapping(database_path, image_dir, work, options=opts)
    elif mapper == "hierarchical":
        opts.image_path = str(image_dir)
        opts.incremental_options.image_path = str(image_dir)
        models = pycolmap.hierarchical_mapping(database_path, image_dir, work, options=opts)
    else:
        opts.image_path = str(image_dir)
        opts.mapper.image_path = str(image_dir)
        models = pycolmap.global_mapping(database_path, image_dir, work, options=opts)
    shutil.rmtree(work, ignore_errors=True)
    models = {k: r for k, r in (models or {}).items() if r.num_reg_images() > 0}
    if not models:
        raise ScrewcalError(f"no image registered when mapping {database_path.name} ({mapper} mapper)")
    best = max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
    write_sparse(best, output_dir)
    return best


def image_match_shares(reconstruction: "pycolmap.Reconstruction", database_path: str | os.PathLike
                       ) -> dict[int, tuple[int, int, float]]:
    """{image id: (observations, matched keypoints, share)} of every registered image of a model: its points2D with
    a 3D point, its keypoints in a verified inlier match (``two_view_geometries``) with another registered image,
    and the first over the second. ``database_path``: the database the model was mapped from (read-only)."""
    import sqlite3

    reg = {int(i) for i in reconstruction.reg_image_ids()}
    marks = {i: np.zeros(reconstruction.image(i).num_points2D(), bool) for i in reg}
    con = sqlite3.connect(f"file:{Path(database_path)}?mode=ro", uri=True)
    try:
        for pair_id, data in con.execute("SELECT pair_id, data FROM two_view_geometries WHERE rows > 0"):
            i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(int(pair_id)))
            if i1 not in reg or i2 not in reg or data is None:
                continue
            m = np.frombuffer(data, dtype=np.uint32).reshape(-1, 2)
            for i, col in ((i1, 0), (i2, 1)):
                idx = m[:, col]
                marks[i][idx[idx < len(marks[i])]] = True
    finally:
        con.close()
    out = {}
    for i in reg:
        obs = int(reconstruction.image(i).num_points3D)
        matched = int(marks[i].sum())
        out[i] = (obs, matched, obs / matched if matched else float("nan"))
    return out


def misplaced_images(reconstruction: "pycolmap.Reconstruction", database_path: str | os.PathLike,
                     share_factor: float) -> list[int]:
    """The registered images whose share of matched keypoints the model explains (:func:`image_match_shares`) is
    below ``share_factor`` times the model's median image's: a pose the mapper accepted from a few of its matches,
    which the rest of them contradict. Measured (PipelineOptions.misplaced_share_factor): the synthetic straight
    drive's first frame placed 45 steps behind the drive, 520 of 4759 matched keypoints explained, 0.13× its
    model's median (the same frame placed right: 0.89×); courtyard's worst-placed image (7× its model's median
    centre error) 0.18× and its next 0016 below a third too; every image of the other 61 benchmark scenes' cached
    models 0.42× or more."""
    shares = image_match_shares(reconstruction, database_path)
    values = np.array([s for _, _, s in shares.values()], float)
    if values.size < 3 or not np.any(np.isfinite(values)):
        return []
    limit = share_factor * float(np.nanmedian(values))
    return sorted(i for i, (_, _, s) in shares.items() if np.isfinite(s) and s < limit)


def write_sparse(reconstruction: "pycolmap.Reconstruction", output_dir: str | os.PathLike) -> Path:
    """Write a reconstruction as ``output_dir/sparse/0`` (COLMAP's binary model), replacing what was there."""
    sparse = Path(output_dir) / "sparse" / "0"
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    reconstruction.write(sparse)
    return sparse


def _colors_ok(path: Path) -> bool:
    try:
        import trimesh

        cloud = trimesh.load(str(path), process=False)
        colors = getattr(getattr(cloud, "visual", None), "vertex_colors", None)
        if colors is None:
            colors = getattr(cloud, "colors", None)
        return colors is not None and len(colors) == len(cloud.vertices) and len(cloud.vertices) > 0
    except Exception:
        return False


def export_ply(reconstruction: "pycolmap.Reconstruction", path: str | os.PathLike) -> Path:
    """Write the 3D points of a reconstruction as a coloured PLY point cloud; returns the path."""
    if not isinstance(reconstruction, pycolmap.Reconstruction):
        raise ScrewcalError(f"export_ply needs a pycolmap.Reconstruction, got {type(reconstruction).__name__}")
    if reconstruction.num_points3D() == 0:
        raise ScrewcalError("the reconstruction has no 3D points to export")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    reconstruction.export_PLY(str(path))
    if not _colors_ok(path):  # fall back to trimesh
        import trimesh

        pts = reconstruction.points3D
        xyz = np.array([p.xyz for p in pts.values()], dtype=float)
        rgb = np.array([p.color for p in pts.values()], dtype=np.uint8)
        rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
        trimesh.PointCloud(xyz, colors=rgba).export(str(path))
    return path


def camera_K(camera: "pycolmap.Camera") -> np.ndarray:
    """3x3 K of a pycolmap camera (pinhole part; distortion parameters are not part of K)."""
    return np.asarray(camera.calibration_matrix(), dtype=float)


def reconstruction_summary(rec: "pycolmap.Reconstruction") -> Dict[str, Any]:
    """Registered images, 3D points, mean reprojection error and per-camera K/model of a reconstruction."""
    if not isinstance(rec, pycolmap.Reconstruction):
        raise ScrewcalError(f"reconstruction_summary needs a pycolmap.Reconstruction, got {type(rec).__name__}")
    cams = {}
    for cam_id, cam in rec.cameras.items():
        cams[int(cam_id)] = {
            "model": cam.model.name,
            "width": int(cam.width),
            "height": int(cam.height),
            "params": [float(v) for v in cam.params],
            "K": camera_K(cam).tolist(),
        }
    return {
        "num_images": int(rec.num_images()),
        "num_registered_images": int(rec.num_reg_images()),
        "num_points3D": int(rec.num_points3D()),
        "mean_reprojection_error": float(rec.compute_mean_reprojection_error()),
        "mean_track_length": float(rec.compute_mean_track_length()) if rec.num_points3D() else 0.0,
        "cameras": cams,
    }
