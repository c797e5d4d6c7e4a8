"""Helpers of scripts/bench_policy.py: scenes in the ground-truth layout, cached SIFT databases, the compared
methods (COLMAP baselines through pycolmap directly, the product through its CLI) and their evaluation.

The baselines use pycolmap only (not colmap_screwcal.mapping), so that a change of the product's code cannot
change them. Every method takes its own copy of one cached database per scene.

Ground-truth layout (as /work/shared/data): ``images/``, ``gt/K.txt`` (3x3, optionally followed by a line of
distortion coefficients k1 k2 ...), optional ``gt/distortion.txt`` (k1 k2 ...), ``gt/cameras/NAME.camera``
(9 lines: K, distortion line, R world_from_cam, C, w h). Distortion coefficients are COLMAP's RADIAL
convention (normalised image coordinates).
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
BASELINES = ("colmap_default", "colmap_pinhole_all", "viewgraph_global")
METHODS = BASELINES + ("oracle", "screwcal")


class BenchError(RuntimeError):
    pass


# ----------------------------------------------------------------------------------------------
# ground truth
# ----------------------------------------------------------------------------------------------


def _numbers(path: Path) -> List[List[float]]:
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    try:
        return [[float(v) for v in row] for row in rows]
    except ValueError:
        raise BenchError(f"{path} holds non-numeric values") from None


def _K3(rows: Sequence[Sequence[float]], what: str) -> np.ndarray:
    K = np.asarray(rows, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or abs(K[2, 2]) < 1e-12:
        raise BenchError(f"{what}: not a 3x3 intrinsic matrix")
    return K / K[2, 2]


def parse_distortion(text: str) -> Tuple[Optional[str], Optional[List[float]]]:
    """Distortion text: "k1 k2 ...", "RADIAL k1 k2", "NONE" or empty -> (model name or None, coefficients or
    None). Coefficients that are all zero count as none."""
    model, vals = None, []
    for tok in text.split():
        try:
            vals.append(float(tok))
        except ValueError:
            if vals:
                raise BenchError(f"distortion {text!r}: a name after the coefficients") from None
            model = tok.upper()
    if model == "NONE" or not vals or not any(abs(v) > 0 for v in vals):
        return model, None
    return model, vals


def read_K_file(path: Path) -> Tuple[np.ndarray, Optional[List[float]]]:
    """gt/K.txt -> (K, distortion or None). The first 9 numbers are K; what follows is a distortion line
    ("k1 k2", "RADIAL k1 k2" or "NONE"), unless it repeats K (Strecha's files hold K twice)."""
    text = path.read_text()
    vals: List[float] = []
    lines = [ln for ln in text.splitlines() if ln.strip()]
    rest_tokens: List[str] = []
    for ln in lines:
        for tok in ln.split():
            if len(vals) < 9 and not rest_tokens:
                try:
                    vals.append(float(tok))
                    continue
                except ValueError:
                    raise BenchError(f"{path}: non-numeric value {tok!r} in K") from None
            rest_tokens.append(tok)
    if len(vals) < 9:
        raise BenchError(f"{path}: fewer than 9 numbers")
    K = _K3(np.reshape(vals[:9], (3, 3)), str(path))
    try:
        rest = [float(t) for t in rest_tokens]
    except ValueError:
        rest = None
    if rest is not None and len(rest) >= 9 and abs(rest[8]) > 1e-12 and np.allclose(
            np.reshape(rest[:9], (3, 3)) / rest[8], K):
        rest_tokens = rest_tokens[9:]
    _, dist = parse_distortion(" ".join(rest_tokens))
    return K, dist


def read_camera_file(path: Path) -> Tuple[np.ndarray, List[float], np.ndarray, np.ndarray, Tuple[int, int]]:
    """NAME.camera -> (K, distortion line, R world_from_cam, C, (w, h))."""
    rows = _numbers(path)
    if len(rows) < 9 or len(rows[8]) < 2:
        raise BenchError(f"{path}: expected 9 lines (K, distortion, R, C, w h)")
    K = _K3(rows[0:3], str(path))
    dist = [float(v) for v in rows[3]]
    R = np.asarray(rows[4:7], dtype=float)
    C = np.asarray(rows[7], dtype=float)
    if R.shape != (3, 3) or C.shape != (3,):
        raise BenchError(f"{path}: bad R or C")
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise BenchError(f"{path}: rotation is not orthonormal")
    return K, dist, R, C, (int(rows[8][0]), int(rows[8][1]))


@dataclass
class Scene:
    name: str
    image_dir: Path
    K_gt: np.ndarray
    size: Tuple[int, int]
    gt: Dict[str, Tuple[np.ndarray, np.ndarray, Tuple[int, int]]]
    distortion: Optional[List[float]] = None  # k1 k2 ... (None: none stated, i.e. undistorted)
    source: str = ""
    kind: str = "folder"  # folder | crop
    notes: List[str] = field(default_factory=list)

    @property
    def k1_gt(self) -> float:
        return float(self.distortion[0]) if self.distortion else 0.0

    def to_json(self) -> dict:
        return {"name": self.name, "image_dir": str(self.image_dir), "K_gt": self.K_gt.tolist(),
                "size": list(self.size), "distortion": self.distortion, "source": self.source, "kind": self.kind,
                "num_images": len(list_images(self.image_dir)), "num_gt": len(self.gt), "notes": self.notes}


def list_images(image_dir: Path) -> List[str]:
    if not Path(image_dir).is_dir():
        return []
    return sorted(p.name for p in Path(image_dir).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS)


def read_scene(scene_dir: Path, name: Optional[str] = None) -> Scene:
    """A folder in the ground-truth layout -> Scene (distortion from K.txt's extra numbers,
    gt/distortion.txt, or the .camera files' distortion line, in that order)."""
    scene_dir = Path(scene_dir)
    gt_dir = scene_dir / "gt"
    if not (gt_dir / "K.txt").is_file():
        raise BenchError(f"no {gt_dir / 'K.txt'}")
    K, dist = read_K_file(gt_dir / "K.txt")
    notes = []
    if dist is not None:
        notes.append("distortion from gt/K.txt")
    if dist is None and (gt_dir / "distortion.txt").is_file():
        _, dist = parse_distortion((gt_dir / "distortion.txt").read_text())
        if dist is not None:
            notes.append("distortion from gt/distortion.txt")
    cams = sorted((gt_dir / "cameras").glob("*.camera")) if (gt_dir / "cameras").is_dir() else []
    if not cams:
        raise BenchError(f"no .camera files in {gt_dir / 'cameras'}")
    gt = {}
    cam_dists = []
    for p in cams:
        _, d, R, C, size = read_camera_file(p)
        gt[p.name[: -len(".camera")]] = (R, C, size)
        cam_dists.append(d)
    if dist is None and any(any(abs(v) > 0 for v in d) for d in cam_dists):
        dist = list(cam_dists[0])
        notes.append("distortion from the .camera files")
    images = list_images(scene_dir / "images")
    if not images:
        raise BenchError(f"no images in {scene_dir / 'images'}")
    missing = [n for n in images if n not in gt]
    if len(missing) == len(images):
        raise BenchError(f"{scene_dir}: no image has a .camera file")
    if missing:
        notes.append(f"{len(missing)} images without ground truth")
    counts = Counter(gt[n][2] for n in images if n in gt)
    size = max(counts, key=lambda wh: (wh[0] * wh[1], counts[wh]))  # K.txt is the largest camera's
    odd = [wh for wh in counts if wh != size and camera_of_size(K, size, wh) is None]
    if odd:
        raise BenchError(f"{scene_dir}: images do not share one size (or a turned or integer-downscaled one): "
                         f"{sorted(counts)}")
    for wh in counts:  # scenes.portrait_photo / mixed_sizes_photo: the oracle turns or scales K with them
        if wh != size:
            notes.append(f"{counts[wh]} image(s) at {wh[0]}x{wh[1]}")
    if dist is not None and not any(abs(v) > 0 for v in dist):
        dist = None
    return Scene(name or scene_dir.name, scene_dir / "images", K, size, gt, dist, str(scene_dir), "folder", notes)


def strecha_crop_scene(scene_dir: Path, crop: str, cache: Path, name: Optional[str] = None) -> Scene:
    """A crop (evaluation.CROP_KINDS) of a Strecha-layout scene, written under cache (JPEG q95).

    The source's radial distortion carries over unchanged: its coefficients act on focal-normalised
    coordinates about the principal point, which a crop (and a box downscale) maps along with K."""
    from .evaluation import crop_ground_truth, crop_strecha

    scene_dir = Path(scene_dir)
    name = name or f"{scene_dir.name}-{crop}"
    image_dir, Kc, size = crop_strecha(scene_dir, Path(cache) / "crops" / name / "images", crop)
    source = read_scene(scene_dir, scene_dir.name)
    return Scene(name, image_dir, np.asarray(Kc, float), tuple(size), crop_ground_truth(source.gt, crop),
                 source.distortion, f"{scene_dir} crop {crop}", "crop", list(source.notes))


def scene_age_s(scene_dir: Path) -> float:
    """Seconds since the newest file of a scene folder was modified (a scene being written is young)."""
    newest = 0.0
    for root, _, files in os.walk(scene_dir):
        for f in files:
            try:
                newest = max(newest, os.stat(os.path.join(root, f)).st_mtime)
            except OSError:
                pass
    return time.time() - newest


# ----------------------------------------------------------------------------------------------
# databases
# ----------------------------------------------------------------------------------------------


def image_fingerprint(image_dir: Path) -> str:
    h = hashlib.sha1()
    for n in list_images(image_dir):
        st = os.stat(Path(image_dir) / n)
        h.update(f"{n}:{st.st_size}\n".encode())
    return h.hexdigest()[:16]


class DatabaseBusy(BenchError):
    """Another process is building this database right now."""


BUILD_STALE_S = 300.0  # a foreign building file untouched for this long is abandoned


def file_sha1(path: Path) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _cached_meta(database_path: Path, fp: str, max_image_size: int) -> Optional[dict]:
    meta_path = database_path.with_suffix(".json")
    if database_path.is_file() and meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            return None
        if meta.get("fingerprint") == fp and meta.get("max_image_size") == max_image_size:
            meta["cached"] = True
            return meta
    return None


def _foreign_build_age(database_path: Path) -> Optional[float]:
    """Seconds since a building file of another process next to database_path was last written (None: none)."""
    ages = []
    for p in database_path.parent.glob(database_path.stem + ".building*"):
        if f".{os.getpid()}." in p.name:
            continue
        try:
            ages.append(time.time() - p.stat().st_mtime)
        except OSError:
            pass
    return min(ages) if ages else None


#: A scene folder's optional ``camera_mode.txt`` (one word): how its benchmark database is built.
#: "per_size" (default: one camera per image size) or "per_image" (COLMAP's default extraction, pycolmap's
#: CameraMode.AUTO: every image its own camera, identical where the images share a size and EXIF focal).
CAMERA_MODE_FILE = "camera_mode.txt"
BENCH_CAMERA_MODES = ("per_size", "per_image")


def scene_camera_mode(scene_dir: Path) -> str:
    """The camera mode a scene folder asks for (:data:`CAMERA_MODE_FILE`), "per_size" without the file."""
    f = Path(scene_dir) / CAMERA_MODE_FILE
    if not f.is_file():
        return "per_size"
    mode = f.read_text().strip()
    if mode not in BENCH_CAMERA_MODES:
        raise BenchError(f"{f}: unknown camera mode {mode!r}; expected one of {', '.join(BENCH_CAMERA_MODES)}")
    return mode


def build_database(image_dir: Path, database_path: Path, *, max_image_size: int = 1600, num_threads: int = 2,
                   wait: bool = True, log=print, camera_mode: str = "per_size") -> dict:
    """SIFT (SIMPLE_RADIAL; one camera per image size, or with camera_mode "per_image" COLMAP's default of a
    camera per image) + exhaustive matching into database_path, cached with its timings
    (database_path.with_suffix('.json')); rebuilt when the images changed (names and file sizes).

    Safe with concurrent builders of the same cache: an exclusive lock file, a per-process temporary name and
    an atomic rename. When another process is building it (a fresh building file), wait=False raises
    DatabaseBusy; wait=True polls until that build lands (or goes stale, then builds itself)."""
    import fcntl

    import pycolmap

    database_path = Path(database_path)
    database_path.parent.mkdir(parents=True, exist_ok=True)
    fp = image_fingerprint(image_dir)
    meta = _cached_meta(database_path, fp, max_image_size)
    if meta is not None:
        return meta
    while True:
        age = _foreign_build_age(database_path)
        if age is None or age > BUILD_STALE_S:
            break
        if not wait:
            raise DatabaseBusy(f"{database_path} is being built by another process")
        time.sleep(10)
        meta = _cached_meta(database_path, fp, max_image_size)
        if meta is not None:
            return meta
    lock = open(database_path.with_suffix(".lock"), "w")
    try:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise DatabaseBusy(f"{database_path} is being built by another process") from None
        meta = _cached_meta(database_path, fp, max_image_size)
        if meta is not None:
            return meta
        if database_path.is_file():
            log(f"  database {database_path} is stale (images changed): rebuilding")
        tmp = database_path.with_name(f"{database_path.stem}.building.{os.getpid()}.db")
        for p in database_path.parent.glob(tmp.name + "*"):
            p.unlink()
        eo = pycolmap.FeatureExtractionOptions()
        eo.max_image_size = max_image_size
        eo.num_threads = num_threads
        eo.use_gpu = False
        ro = pycolmap.ImageReaderOptions()
        ro.camera_model = "SIMPLE_RADIAL"
        t0 = time.perf_counter()
        from colmap_screwcal import features

        # one camera per image size, as screwcal-colmap builds a database (a turned photograph: its own camera;
        # CameraMode.SINGLE would skip it); one group, the images in one call, where all share one size
        if camera_mode == "per_image":  # COLMAP's default extraction: every image its own camera
            pycolmap.extract_features(tmp, image_dir, camera_mode=pycolmap.CameraMode.AUTO, reader_options=ro,
                                      extraction_options=eo, device=pycolmap.Device.cpu)
            groups = []
        elif camera_mode == "per_size":
            groups = list(features.image_size_groups(Path(image_dir), features.list_images(image_dir)).values())
        else:
            raise BenchError(f"unknown camera mode {camera_mode!r}")
        for names in groups:
            pycolmap.extract_features(tmp, image_dir, image_names=names if len(groups) > 1 else [],
                                      camera_mode=pycolmap.CameraMode.SINGLE, reader_options=ro,
                                      extraction_options=eo, device=pycolmap.Device.cpu)
        t1 = time.perf_counter()
        mo = pycolmap.FeatureMatchingOptions()
        mo.num_threads = num_threads
        mo.use_gpu = False
        pycolmap.match_exhaustive(tmp, matching_options=mo, device=pycolmap.Device.cpu)
        t2 = time.perf_counter()
        with pycolmap.Database.open(tmp) as db:
            stats = {"num_images": int(db.num_images()), "num_cameras": int(db.num_cameras()),
                     "num_keypoints": int(db.num_keypoints()),
                     "num_matched_pairs": int(db.num_matched_image_pairs()),
                     "num_verified_pairs": int(db.num_verified_image_pairs())}
        meta = {"features_s": t1 - t0, "matching_s": t2 - t1, "fingerprint": fp, "max_image_size": max_image_size,
                "camera_mode": camera_mode,
                "num_threads": num_threads, "image_dir": str(image_dir), "pycolmap": pycolmap.__version__,
                "built": time.strftime("%Y-%m-%dT%H:%M:%S"), "load_avg_1min": os.getloadavg()[0],
                "sha1": file_sha1(tmp), **stats}
        os.replace(tmp, database_path)
        mtmp = database_path.with_suffix(f".json.{os.getpid()}")
        mtmp.write_text(json.dumps(meta, indent=1))
        os.replace(mtmp, database_path.with_suffix(".json"))
    finally:
        lock.close()
    meta["cached"] = False
    return meta


def _read_cameras(db_path: Path) -> list:
    import pycolmap

    with pycolmap.Database.open(db_path) as db:
        return list(db.read_all_cameras())


def _set_cameras(db_path: Path, model: str, params_of) -> None:
    import pycolmap

    with pycolmap.Database.open(db_path) as db:
        for cam in db.read_all_cameras():
            params = params_of(cam)
            cam.model = getattr(pycolmap.CameraModelId, model)
            cam.params = [float(v) for v in params]
            cam.has_prior_focal_length = True
            db.update_camera(cam)


def camera_K(cam) -> np.ndarray:
    return np.asarray(cam.calibration_matrix(), dtype=float)


def camera_k1(cam) -> Optional[float]:
    """k1 of a camera model that has one (SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, ...), else None."""
    name = cam.model.name
    p = list(cam.params)
    if name in ("SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
        return float(p[3])
    if name in ("OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE", "THIN_PRISM_FISHEYE"):
        return float(p[4])
    return None


def _camera_json(cam) -> dict:
    return {"model": cam.model.name, "params": [float(v) for v in cam.params], "K": camera_K(cam).tolist(),
            "k1": camera_k1(cam)}


# ----------------------------------------------------------------------------------------------
# mapper options (pycolmap directly)
# ----------------------------------------------------------------------------------------------


def incremental_options(seed: int, num_threads: int = 2, *, focal: bool = True, pp: bool = False,
                        extra: bool = True, abs_pose_intrinsics: bool = True):
    import pycolmap

    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = num_threads
    o.random_seed = seed
    o.min_model_size = 3
    o.ba_refine_focal_length = focal
    o.ba_refine_principal_point = pp
    o.ba_refine_extra_params = extra
    if not abs_pose_intrinsics:
        o.mapper.abs_pose_refine_focal_length = False
        o.mapper.abs_pose_refine_extra_params = False
    o.mapper.num_threads = num_threads
    o.mapper.random_seed = seed
    o.triangulation.random_seed = seed
    return o


def global_options(seed: int, num_threads: int = 2):
    """COLMAP's default refinement in the global mapper: focal + extra params, principal point fixed."""
    import pycolmap

    o = pycolmap.GlobalPipelineOptions()
    o.num_threads = num_threads
    o.random_seed = seed
    o.min_model_size = 3
    m = o.mapper
    m.num_threads = num_threads
    m.random_seed = seed
    m.rotation_averaging.random_seed = seed
    m.global_positioning.random_seed = seed
    m.global_positioning.use_gpu = False
    m.retriangulation.random_seed = seed
    ba = m.bundle_adjustment
    ba.refine_focal_length = True
    ba.refine_principal_point = False
    ba.refine_extra_params = True
    ba.ceres.use_gpu = False
    ba.ceres.solver_options.num_threads = num_threads
    return o


def _largest(models) -> Any:
    models = {k: r for k, r in (models or {}).items() if r.num_reg_images() > 0}
    if not models:
        raise BenchError("no image registered")
    return max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))


def _map(db_path: Path, image_dir: Path, run_dir: Path, opts, mapper: str = "incremental"):
    import pycolmap

    work = run_dir / "_models"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    if mapper == "incremental":
        models = pycolmap.incremental_mapping(db_path, image_dir, work, options=opts)
    else:
        opts.image_path = str(image_dir)
        opts.mapper.image_path = str(image_dir)
        models = pycolmap.global_mapping(db_path, image_dir, work, options=opts)
    shutil.rmtree(work, ignore_errors=True)
    rec = _largest(models)
    sparse = run_dir / "sparse" / "0"
    shutil.rmtree(sparse, ignore_errors=True)
    sparse.mkdir(parents=True)
    rec.write(sparse)
    return rec


# ----------------------------------------------------------------------------------------------
# methods: (db copy, image dir, run dir, seed, ...) -> (reconstruction, info)
# info: K_before (3x3 list), camera_before, times {prepare_s, mapping_s, pipeline_s}, ...
# ----------------------------------------------------------------------------------------------


def method_colmap_default(db, image_dir, run_dir, seed, *, num_threads=2, **_):
    cam0 = _read_cameras(db)[0]
    t0 = time.perf_counter()
    rec = _map(db, image_dir, run_dir, incremental_options(seed, num_threads))
    t1 = time.perf_counter()
    return rec, {"K_before": camera_K(cam0).tolist(), "camera_before": _camera_json(cam0),
                 "times": {"prepare_s": 0.0, "mapping_s": t1 - t0, "pipeline_s": t1 - t0}}


def method_colmap_pinhole_all(db, image_dir, run_dir, seed, *, num_threads=2, **_):
    t0 = time.perf_counter()
    _set_cameras(db, "PINHOLE", lambda c: [c.params[0], c.params[0], c.params[1], c.params[2]])
    cam0 = _read_cameras(db)[0]
    t1 = time.perf_counter()
    rec = _map(db, image_dir, run_dir, incremental_options(seed, num_threads, focal=True, pp=True, extra=True))
    t2 = time.perf_counter()
    return rec, {"K_before": camera_K(cam0).tolist(), "camera_before": _camera_json(cam0),
                 "times": {"prepare_s": t1 - t0, "mapping_s": t2 - t1, "pipeline_s": t2 - t0}}


def method_viewgraph_global(db, image_dir, run_dir, seed, *, num_threads=2, **_):
    import pycolmap

    t0 = time.perf_counter()
    vo = pycolmap.ViewGraphCalibrationOptions()
    vo.random_seed = seed
    ok = bool(pycolmap.calibrate_view_graph(db, vo))
    cam0 = _read_cameras(db)[0]
    t1 = time.perf_counter()
    rec = _map(db, image_dir, run_dir, global_options(seed, num_threads), mapper="global")
    t2 = time.perf_counter()
    return rec, {"K_before": camera_K(cam0).tolist(), "camera_before": _camera_json(cam0),
                 "calibration_ok": ok,
                 "times": {"prepare_s": t1 - t0, "mapping_s": t2 - t1, "pipeline_s": t2 - t0}}


def camera_of_size(K: np.ndarray, size: Tuple[int, int], other: Tuple[int, int]) -> Optional[np.ndarray]:
    """The ground-truth K of a scene's images of size ``other`` (W, H) when the scene's K is for ``size``: the
    same (equal sizes), turned 90° clockwise (transposed size: scenes.portrait_photo) or box-downscaled by an
    integer factor (scenes.mixed_sizes_photo); None for any other size."""
    from .scenes import downscale_K, rotate_camera_90

    (W, H), (w, h) = (int(v) for v in size), (int(v) for v in other)
    if (w, h) == (W, H):
        return np.asarray(K, float)
    if (w, h) == (H, W):
        return rotate_camera_90(K, np.eye(3), (W, H))[0]
    if w and W % w == 0 and h * (W // w) == H and W // w > 1:
        return downscale_K(K, W // w)
    return None


def method_oracle(db, image_dir, run_dir, seed, *, num_threads=2, K_gt=None, size=None, distortion=None, **_):
    """Ground-truth camera held fixed: PINHOLE with K_gt, or OPENCV (fx, fy, cx, cy, k1, k2, p1 = p2 = 0) with
    the ground-truth radial distortion when the scene states one (same polynomial as COLMAP's RADIAL). A camera
    of turned images (``size`` swapped: scenes.portrait_photo) gets the turned K."""
    K = np.asarray(K_gt, float)
    t0 = time.perf_counter()

    def K_of(c):
        if size is None:
            return K
        Kc = camera_of_size(K, size, (int(c.width), int(c.height)))
        return K if Kc is None else Kc

    if distortion:
        k = list(distortion) + [0.0, 0.0]
        _set_cameras(db, "OPENCV", lambda c: [*(K_of(c)[[0, 1, 0, 1], [0, 1, 2, 2]]), k[0], k[1], 0.0, 0.0])
    else:
        _set_cameras(db, "PINHOLE", lambda c: list(K_of(c)[[0, 1, 0, 1], [0, 1, 2, 2]]))
    cam0 = _read_cameras(db)[0]
    t1 = time.perf_counter()
    rec = _map(db, image_dir, run_dir, incremental_options(seed, num_threads, focal=False, pp=False, extra=False,
                                                           abs_pose_intrinsics=False))
    t2 = time.perf_counter()
    return rec, {"K_before": camera_K(cam0).tolist(), "camera_before": _camera_json(cam0),
                 "times": {"prepare_s": t1 - t0, "mapping_s": t2 - t1, "pipeline_s": t2 - t0}}


def _find_key(obj, names):
    """First value of any key in names found depth-first in a nested dict (for report fields whose place may
    change while the product evolves)."""
    if isinstance(obj, dict):
        for k in names:
            if k in obj:
                return obj[k]
        for v in obj.values():
            r = _find_key(v, names)
            if r is not None:
                return r
    return None


TRUST_KEYS = ("trusted", "trust", "trust_status", "calibration_trusted")


def trust_of(report: dict) -> Any:
    """The trust status a screwcal report states, if any (bool or string), else None."""
    for cam in (report.get("cameras") or {}).values():
        v = _find_key(cam, TRUST_KEYS)
        if v is not None:
            return v
    return _find_key({k: v for k, v in report.items() if k != "cameras"}, TRUST_KEYS)


def is_trusted(status: Any) -> Optional[bool]:
    if status is None:
        return None
    if isinstance(status, bool):
        return status
    if isinstance(status, dict):
        for k in ("trusted", "ok", "value", "status"):
            if k in status:
                return is_trusted(status[k])
        return None
    s = str(status).lower()
    if s in ("trusted", "true", "ok", "yes", "accepted", "used", "trust"):
        return True
    if s in ("untrusted", "false", "no", "rejected", "not trusted", "fallback", "distrusted"):
        return False
    return None


def method_screwcal(db, image_dir, run_dir, seed, *, num_threads=2, extra_args="", timeout_s=None, **_):
    cmd = [shutil.which("screwcal-colmap") or "screwcal-colmap", "--database", str(db), "--images", str(image_dir),
           "--output", str(run_dir / "out"), "--seed", str(seed), "-q"] + shlex.split(extra_args or "")
    cam0 = _read_cameras(db)[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    t1 = time.perf_counter()
    (run_dir / "cli_stdout.txt").write_text(proc.stdout)
    (run_dir / "cli_stderr.txt").write_text(proc.stderr)
    info: dict = {"command": " ".join(shlex.quote(c) for c in cmd), "returncode": proc.returncode,
                  "stderr_tail": proc.stderr[-2000:], "camera_stored": _camera_json(cam0),
                  "times": {"pipeline_s": t1 - t0}}
    rpath = run_dir / "out" / "report.json"
    report = json.loads(rpath.read_text()) if rpath.is_file() else None
    if report is not None:
        info["report"] = _slim_report(report)
        cams = report.get("cameras") or {}
        if cams:
            cam = cams[sorted(cams)[0]]
            cal = cam.get("calibration") or {}
            Kb = cam.get("K_before_mapping") or cal.get("K")
            info["K_before"] = Kb
            info["std"] = cal.get("std") if isinstance(cal.get("std"), dict) else _find_key(cam, ("std", "K_std_dict"))
            info["trust_reasons"] = _find_key(cam, ("trust_reasons",))
            info["degeneracies"] = _find_key(cam, ("degeneracies",))
            info["model_after_mapping"] = cam.get("model_after_mapping")
            info["decision"] = cam.get("decision")
            info["focal_rel_std"] = cal.get("focal_rel_std")
            info["confidence"] = cal.get("confidence")
            info["principal_point_determined"] = cal.get("principal_point_determined")
        info["refine_used"] = report.get("refine_used") or _find_key(report.get("cameras") or {}, ("mapping_refine",))
        info["trust"] = trust_of(report)
        info["trusted"] = is_trusted(info["trust"])
        tm = report.get("timings") or {}
        info["times"]["stages"] = tm
        m = tm.get("mapping")
        if isinstance(m, dict):
            m = m.get("time_s") or m.get("seconds")
        info["times"]["mapping_s"] = float(m) if isinstance(m, (int, float)) else None
        info["times"]["report_total_s"] = report.get("total_time_s")
    if proc.returncode != 0:
        tail = " ".join(proc.stderr.strip().splitlines()[-3:]) if proc.stderr.strip() else ""
        raise MethodFailed(f"screwcal-colmap exited with {proc.returncode}: {tail[-500:]}", info)
    sparse = run_dir / "out" / "sparse" / "0"
    if not sparse.is_dir():
        raise MethodFailed("screwcal-colmap wrote no sparse/0", info)
    import pycolmap

    rec = pycolmap.Reconstruction(str(sparse))
    return rec, info


def _slim_report(report: dict) -> dict:
    """The report without bulky per-pair lists."""
    out = json.loads(json.dumps(report))
    for cam in (out.get("cameras") or {}).values():
        cal = cam.get("calibration") if isinstance(cam, dict) else None
        if isinstance(cal, dict):
            for k in ("rejected_image_pairs",):
                if isinstance(cal.get(k), list) and len(cal[k]) > 20:
                    cal[k] = f"{len(cal[k])} pairs"
    return out


class MethodFailed(BenchError):
    def __init__(self, msg, info=None):
        super().__init__(msg)
        self.info = info or {}


METHOD_FUNCS = {
    "colmap_default": method_colmap_default,
    "colmap_pinhole_all": method_colmap_pinhole_all,
    "viewgraph_global": method_viewgraph_global,
    "oracle": method_oracle,
    "screwcal": method_screwcal,
}


# ----------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------


def k_error_fields(K, K_gt, size) -> dict:
    K = np.asarray(K, float)
    K_gt = np.asarray(K_gt, float)
    fx = (K[0, 0] - K_gt[0, 0]) / K_gt[0, 0]
    fy = (K[1, 1] - K_gt[1, 1]) / K_gt[1, 1]
    return {"f_err_pct": 100 * float(max(abs(fx), abs(fy))), "fx_err_pct": 100 * float(fx),
            "fy_err_pct": 100 * float(fy),
            "pp_err_px": float(np.hypot(K[0, 2] - K_gt[0, 2], K[1, 2] - K_gt[1, 2])),
            "cx_err_px": float(K[0, 2] - K_gt[0, 2]), "cy_err_px": float(K[1, 2] - K_gt[1, 2])}


def covered_3sigma(K_before, std: Optional[dict], K_gt) -> Optional[bool]:
    """|fx - fx_gt| <= 3 std_fx and |fy - fy_gt| <= 3 std_fy (None without a std)."""
    if K_before is None or not std:
        return None
    K = np.asarray(K_before, float)
    K_gt = np.asarray(K_gt, float)
    sx, sy = std.get("fx"), std.get("fy", std.get("fx"))
    if sx is None or not np.isfinite(sx):
        return None
    ok = abs(K[0, 0] - K_gt[0, 0]) <= 3 * float(sx)
    if sy is not None and np.isfinite(sy):
        ok = ok and abs(K[1, 1] - K_gt[1, 1]) <= 3 * float(sy)
    return bool(ok)


def evaluate(rec, scene_json: dict, gt) -> dict:
    from .evaluation import pose_errors

    K_gt = np.asarray(scene_json["K_gt"], float)
    pe = pose_errors(rec, gt)
    regs = [rec.image(i) for i in rec.reg_image_ids()]
    cam_ids = [int(im.camera_id) for im in regs]
    cid = max(set(cam_ids), key=cam_ids.count)
    cam = rec.cameras[cid]
    row = {
        "registered": int(rec.num_reg_images()),
        "num_images": int(scene_json.get("num_images") or len(gt)),
        "num_points3D": int(rec.num_points3D()),
        "mean_reprojection_error": float(rec.compute_mean_reprojection_error()),
        "camera_after": _camera_json(cam),
        "center_err": pe["median_center_error"],
        "center_err_rel": pe["median_center_error_rel"],
        "rot_err_deg": pe["median_rotation_error_deg"],
        "max_center_err": pe["max_center_error"],
        "max_rot_err_deg": pe["max_rotation_error_deg"],
        "num_evaluated": pe["num_evaluated"],
        **k_error_fields(camera_K(cam), K_gt, scene_json["size"]),
    }
    k1 = camera_k1(cam)
    if k1 is not None:
        dist = scene_json.get("distortion")
        row["k1"] = k1
        row["k1_err"] = k1 - (float(dist[0]) if dist else 0.0)
    return row


def gt_from_json(d: dict) -> dict:
    return {n: (np.asarray(v[0], float), np.asarray(v[1], float), tuple(v[2])) for n, v in d.items()}


def cached_model(caches, scene: str, method: str, seed: int) -> tuple[Path, Path] | None:
    """(the method's run folder, the model folder of the seed's run) in the first of ``caches`` (bench_policy.py
    caches) that has it: ``runs/SCENE/METHOD/seedN/out/sparse/0`` (screwcal-colmap's) or ``.../sparse/0``
    (COLMAP's modes); None where none has it."""
    for c in caches:
        run = Path(c) / "runs" / scene / method
        for sub in ("out/sparse/0", "sparse/0"):
            if (run / f"seed{seed}" / sub).is_dir():
                return run, run / f"seed{seed}" / sub
    return None


def gt_to_json(gt: dict) -> dict:
    return {n: [np.asarray(R).tolist(), np.asarray(C).tolist(), list(s)] for n, (R, C, s) in gt.items()}


def run_method(spec: dict) -> dict:
    """One (scene, method, seed) run as described by spec; returns the result row (never raises)."""
    run_dir = Path(spec["run_dir"])
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    db = run_dir / "database.db"
    shutil.copyfile(spec["database"], db)
    db_sha1 = file_sha1(db)
    scene = spec["scene"]
    func = METHOD_FUNCS[spec["method"]]
    row: dict = {"ok": False, "database_sha1": db_sha1}
    t0 = time.perf_counter()
    try:
        rec, info = func(db, Path(scene["image_dir"]), run_dir, int(spec["seed"]),
                         num_threads=int(spec.get("num_threads", 2)), K_gt=scene["K_gt"],
                         size=tuple(scene["size"]), distortion=scene.get("distortion"),
                         extra_args=spec.get("extra_args", ""), timeout_s=spec.get("timeout_s"))
    except MethodFailed as e:
        row.update(e.info)
        row["error"] = str(e)
        row["wall_s"] = time.perf_counter() - t0
        return row
    except Exception as e:  # noqa: BLE001 - recorded as a failure row
        row["error"] = f"{type(e).__name__}: {' '.join(str(e).split())}"[:1000]
        row["traceback"] = traceback.format_exc()[-3000:]
        row["wall_s"] = time.perf_counter() - t0
        return row
    row.update(info)
    row["wall_s"] = time.perf_counter() - t0
    try:
        row.update(evaluate(rec, scene, gt_from_json(spec["gt"])))
        if row.get("K_before") is not None:
            kb = k_error_fields(row["K_before"], scene["K_gt"], scene["size"])
            row["before_f_err_pct"] = kb["f_err_pct"]
            row["before_pp_err_px"] = kb["pp_err_px"]
            row["before_fx_err_pct"] = kb["fx_err_pct"]
            row["before_fy_err_pct"] = kb["fy_err_pct"]
        row["covered_3sigma"] = covered_3sigma(row.get("K_before"), row.get("std"), scene["K_gt"])
        row["ok"] = row["registered"] > 0
    except Exception as e:  # noqa: BLE001
        row["error"] = f"evaluation failed: {type(e).__name__}: {e}"
        row["traceback"] = traceback.format_exc()[-3000:]
    return row


def main(argv=None) -> int:
    """Worker: python -m colmap_screwcal.research.bench_methods SPEC.json OUT.json"""
    import pycolmap

    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    argv = sys.argv[1:] if argv is None else argv
    spec = json.loads(Path(argv[0]).read_text())
    row = run_method(spec)
    tmp = Path(argv[1]).with_suffix(".tmp")
    tmp.write_text(json.dumps(row, default=_json_default))
    os.replace(tmp, argv[1])
    return 0


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
