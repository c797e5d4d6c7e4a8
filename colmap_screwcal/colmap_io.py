"""Reading fundamental matrices and cameras from a COLMAP database (writing: :mod:`database_write`).

Conventions
-----------
* Every F returned here satisfies ``x2ᵀ F x1 = 0`` for a pair (image1, image2) in COLMAP's pixel
  coordinates (the coordinates of COLMAP's keypoints and of its camera parameters: the centre of the
  top-left pixel is at (0.5, 0.5)). F is scaled to unit Frobenius norm; its sign is arbitrary.
* K is 3×3 upper triangular ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in the same pixel coordinates.
* The original database file is never modified by :func:`read_database` (pycolmap rewrites bytes of a
  database file merely by opening it, so reading happens on a private temporary copy), and
  :func:`database_write.write_intrinsics` replaces it atomically.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import os
import shutil
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from colmap_screwcal.errors import ScrewcalError  # noqa: E402
from colmap_screwcal.fundamental import fundamental_refined  # noqa: E402

__all__ = [
    "BACKUP_SUFFIX",
    "CameraInfo",
    "DatabaseReadResult",
    "PairGeometry",
    "check_camera_model",
    "database_fingerprint",
    "max_corner_distortion",
    "read_database",
    "reestimate_fundamental",
]

log = logging.getLogger(__name__)

BACKUP_SUFFIX = ".screwcal-backup"

#: Maximum radial displacement at the image corner, as a fraction of the corner's distance to the
#: principal point, that :func:`check_camera_model` accepts.
MAX_CORNER_DISTORTION = 0.01

FISHEYE_MODELS = frozenset(
    {
        "SIMPLE_RADIAL_FISHEYE",
        "RADIAL_FISHEYE",
        "OPENCV_FISHEYE",
        "FOV",
        "THIN_PRISM_FISHEYE",
        "RAD_TAN_THIN_PRISM_FISHEYE",
        "SIMPLE_FISHEYE",
        "FISHEYE",
        "EUCM",
    }
)
NON_PERSPECTIVE_MODELS = frozenset({"EQUIRECTANGULAR"})

_Config = pycolmap.TwoViewGeometryConfiguration
_USE_F = {int(_Config.UNCALIBRATED.value)}
_USE_E = {int(_Config.CALIBRATED.value), int(_Config.CALIBRATED_RIG.value)}


@dataclass
class PairGeometry:
    """One verified image pair whose two images share a camera.

    ``F`` satisfies ``x2ᵀ F x1 = 0`` (pixels, COLMAP convention, unit Frobenius norm, rank 2);
    ``source`` is ``"F"`` (the stored F), ``"E"`` (from the stored E and the stored intrinsics:
    F = K⁻ᵀ E K⁻¹) or ``"reestimated"`` (from the pair's inlier matches and keypoints).
    """

    image_id1: int
    image_id2: int
    camera_id: int
    F: np.ndarray
    num_inliers: int
    config_name: str
    source: str


@dataclass
class CameraInfo:
    """A camera of the database: its stored model and parameters, the K they imply, and its images."""

    camera_id: int
    model_name: str
    width: int
    height: int
    params: np.ndarray
    K: np.ndarray
    image_ids: list[int] = field(default_factory=list)

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height)."""
        return (self.width, self.height)


class DatabaseReadResult(tuple):
    """What :func:`read_database` returns: unpacks as ``cameras, pairs = result``.

    Attributes: ``cameras`` (camera_id → CameraInfo), ``pairs`` (camera_id → list[PairGeometry], an
    entry for every camera, possibly empty) and ``skipped`` (reason → number of pairs skipped for it;
    reasons: ``"different_cameras"``, ``"config_<NAME>"`` e.g. ``"config_PLANAR"``,
    ``"too_few_inliers"``, ``"invalid_F"``).
    """

    cameras: dict[int, CameraInfo]
    pairs: dict[int, list[PairGeometry]]
    skipped: dict[str, int]

    def __new__(cls, cameras, pairs, skipped):
        obj = super().__new__(cls, (cameras, pairs))
        obj.cameras = cameras
        obj.pairs = pairs
        obj.skipped = skipped
        return obj

    def __getnewargs__(self):
        return (self.cameras, self.pairs, self.skipped)


# ----------------------------------------------------------------------------------------------------
# helpers


def database_fingerprint(path: str | os.PathLike) -> str:
    """sha256 (hex) of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_exists(path: Path) -> None:
    if not path.exists():
        raise ScrewcalError(f"database not found: {path}")
    if not path.is_file():
        raise ScrewcalError(f"not a readable COLMAP database: {path} (not a regular file)")


@contextlib.contextmanager
def _open_private_copy(path: Path) -> Iterator[pycolmap.Database]:
    """Open a temporary copy of the database (with its -wal file if any), so the original stays intact."""
    with tempfile.TemporaryDirectory(prefix="screwcal-") as tmp:
        copy = Path(tmp) / "database.db"
        try:
            shutil.copyfile(path, copy)
            wal = Path(str(path) + "-wal")
            if wal.is_file():
                shutil.copyfile(wal, str(copy) + "-wal")
        except OSError as exc:
            raise ScrewcalError(f"not a readable COLMAP database: {path} ({_one_line(exc)})") from None
        try:
            db = pycolmap.Database.open(str(copy))
        except Exception as exc:  # pycolmap raises RuntimeError for non-SQLite / corrupt files
            raise ScrewcalError(f"not a readable COLMAP database: {path} ({_one_line(exc)})") from None
        try:
            yield db
        finally:
            db.close()


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _read_all(db: pycolmap.Database, path: Path, what: str):
    try:
        return getattr(db, what)()
    except Exception as exc:
        raise ScrewcalError(f"not a readable COLMAP database: {path} ({_one_line(exc)})") from None


def _unit(F: np.ndarray) -> np.ndarray:
    return F / np.linalg.norm(F)


def _valid_rank2(F) -> bool:
    """Finite, non-zero and of rank 2 (relative tolerance on the singular values)."""
    if F is None:
        return False
    F = np.asarray(F, dtype=float)
    if F.shape != (3, 3) or not np.all(np.isfinite(F)):
        return False
    s = np.linalg.svd(F, compute_uv=False)
    if s[0] <= 0 or not np.isfinite(s[0]):
        return False
    return s[1] / s[0] > 1e-9 and s[2] / s[0] < 1e-6


def _enforce_rank2(F: np.ndarray) -> np.ndarray:
    U, s, Vt = np.linalg.svd(F)
    s[2] = 0.0
    return U @ np.diag(s) @ Vt


def reestimate_fundamental(
    pts1: np.ndarray, pts2: np.ndarray, *, threshold: float = 1.5, max_points: int = 1500, seed: int = 0
) -> np.ndarray | None:
    """F (x2ᵀ F x1 = 0, unit norm, rank 2) from matched points (N×2 each, any pixel convention).

    Robust MAGSAC++ (``cv2.USAC_MAGSAC``) for the inliers, then the Sampson-error minimisation of
    :func:`colmap_screwcal.fundamental.fundamental_refined` on at most ``max_points`` of them (a seeded
    subset, for speed); None when it fails (fewer than 8 points, degenerate configuration).  On the Strecha
    scenes this takes the focal error of K from the F's from ~1–3 % (COLMAP's stored F) to ≲ 1 %.
    """
    pts1 = np.ascontiguousarray(pts1, dtype=np.float64).reshape(-1, 2)
    pts2 = np.ascontiguousarray(pts2, dtype=np.float64).reshape(-1, 2)
    if len(pts1) < 8 or len(pts1) != len(pts2):
        return None
    try:
        F, mask = cv2.findFundamentalMat(pts1, pts2, cv2.USAC_MAGSAC, threshold, 0.9999, 10000)
    except cv2.error:
        return None
    if F is None or F.shape[0] < 3 or mask is None:
        return None
    inl = mask.ravel().astype(bool)
    if inl.sum() < 8:
        return None
    p1, p2 = pts1[inl], pts2[inl]
    if len(p1) > max_points:
        sel = np.random.default_rng(seed).choice(len(p1), max_points, replace=False)
        p1, p2 = p1[sel], p2[sel]
    try:
        F = fundamental_refined(p1, p2)
    except ScrewcalError:
        return None
    if not np.all(np.isfinite(F)) or np.linalg.norm(F) == 0:
        return None
    F = _enforce_rank2(_unit(F))
    return _unit(F) if _valid_rank2(F) else None


# ----------------------------------------------------------------------------------------------------
# camera checks


def max_corner_distortion(camera: pycolmap.Camera) -> float:
    """Largest radial displacement over the four image corners, as a fraction of the corner radius.

    Each corner is taken as an ideal (undistorted) pinhole projection with the camera's K; the stored
    distortion moves it to ``img_from_cam(K⁻¹ corner)``; the displacement is compared with the
    corner's distance to the principal point.
    """
    K = np.asarray(camera.calibration_matrix(), dtype=float)
    w, h = float(camera.width), float(camera.height)
    corners = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
    rays = np.linalg.solve(K, np.c_[corners, np.ones(4)].T).T
    rays = rays / rays[:, 2:3]
    distorted = np.asarray(camera.img_from_cam(rays, False), dtype=float)
    radius = np.linalg.norm(corners - K[:2, 2], axis=1)
    disp = np.linalg.norm(distorted - corners, axis=1)
    if not np.all(np.isfinite(disp)):
        return math.inf
    ok = radius > 0
    return float(np.max(disp[ok] / radius[ok])) if ok.any() else 0.0


def check_camera_model(camera: pycolmap.Camera, *, max_distortion: float = MAX_CORNER_DISTORTION) -> None:
    """Raise ScrewcalError unless the camera has a pinhole core and at most weak distortion.

    Fisheye models and non-perspective models are refused; so are distortion parameters whose radial
    displacement at an image corner exceeds ``max_distortion`` (a fraction of the corner radius).
    """
    name = camera.model_name
    cid = camera.camera_id
    if name in FISHEYE_MODELS or (hasattr(camera, "is_perspective_fisheye") and camera.is_perspective_fisheye()):
        raise ScrewcalError(f"camera {cid} uses fisheye model {name}: screwcal needs a pinhole camera")
    if name in NON_PERSPECTIVE_MODELS or not camera.is_perspective():
        raise ScrewcalError(f"camera {cid} uses non-perspective model {name}: screwcal needs a pinhole camera")
    if camera.width <= 0 or camera.height <= 0:
        raise ScrewcalError(f"camera {cid} has invalid image size {camera.width}x{camera.height}")
    params = np.asarray(camera.params, dtype=float)
    if not np.all(np.isfinite(params)):
        raise ScrewcalError(f"camera {cid} ({name}) has non-finite parameters")
    K = np.asarray(camera.calibration_matrix(), dtype=float)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ScrewcalError(f"camera {cid} ({name}) has a non-positive focal length")
    d = max_corner_distortion(camera)
    if d > max_distortion:
        raise ScrewcalError(
            f"camera {cid} ({name}) has strong lens distortion: {100 * d:.3g}% radial displacement at the "
            f"image corner (limit {100 * max_distortion:.3g}%): undistort the images first"
        )


# ----------------------------------------------------------------------------------------------------
# reading


def read_database(
    database_path: str | os.PathLike, *, min_inliers: int = 30, reestimate: bool = False
) -> DatabaseReadResult:
    """Cameras and same-camera pair geometries of a COLMAP database.

    Returns a :class:`DatabaseReadResult`, which unpacks as ``cameras, pairs``: ``cameras`` maps
    camera_id → :class:`CameraInfo` (cameras that have images), ``pairs`` maps camera_id →
    list[:class:`PairGeometry`] (pairs whose two images share that camera). ``result.skipped`` counts
    the pairs left out by reason (also logged at INFO level).

    UNCALIBRATED pairs use the stored F; CALIBRATED ones (COLMAP stores E when a focal prior existed)
    use F = K⁻ᵀ E K⁻¹ with the stored intrinsics; other configurations (DEGENERATE, PLANAR, PANORAMIC,
    PLANAR_OR_PANORAMIC, WATERMARK, MULTIPLE, UNDEFINED) are skipped, and so are pairs with fewer than
    ``min_inliers`` inlier matches. With ``reestimate=True``, or when the stored matrix is missing or not
    a finite rank-2 matrix, F is re-estimated from the inlier matches (:func:`reestimate_fundamental`).

    Raises ScrewcalError for a missing or unreadable file, a database without images or without two-view
    geometries, and for cameras that fail :func:`check_camera_model`. The file is never modified.
    """
    path = Path(database_path)
    _check_exists(path)
    skipped: Counter[str] = Counter()
    with _open_private_copy(path) as db:
        cams = _read_all(db, path, "read_all_cameras")
        images = _read_all(db, path, "read_all_images")
        if not images:
            raise ScrewcalError(f"database {path} has no images: run feature extraction first")
        pair_ids, geometries = _read_all(db, path, "read_two_view_geometries")
        if len(pair_ids) == 0:
            raise ScrewcalError(f"database {path} has no two-view geometries: run matching first")

        cam_by_id = {int(c.camera_id): c for c in cams}
        image_cam = {int(im.image_id): int(im.camera_id) for im in images}
        cameras: dict[int, CameraInfo] = {}
        for image_id in sorted(image_cam):
            cid = image_cam[image_id]
            if cid not in cam_by_id:
                raise ScrewcalError(f"database {path}: image {image_id} refers to missing camera {cid}")
            if cid not in cameras:
                cam = cam_by_id[cid]
                check_camera_model(cam)
                cameras[cid] = CameraInfo(
                    camera_id=cid,
                    model_name=cam.model_name,
                    width=int(cam.width),
                    height=int(cam.height),
                    params=np.array(cam.params, dtype=float),
                    K=np.array(cam.calibration_matrix(), dtype=float),
                    image_ids=[],
                )
            cameras[cid].image_ids.append(image_id)

        pairs: dict[int, list[PairGeometry]] = {cid: [] for cid in cameras}
        keypoints: dict[int, np.ndarray] = {}

        def kp(image_id: int) -> np.ndarray:
            if image_id not in keypoints:
                keypoints[image_id] = np.asarray(db.read_keypoints(image_id), dtype=float)[:, :2]
            return keypoints[image_id]

        for pair_id, g in zip(pair_ids, geometries):
            i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(pair_id))
            c1, c2 = image_cam.get(i1), image_cam.get(i2)
            if c1 is None or c2 is None or c1 != c2:
                skipped["different_cameras"] += 1
                continue
            config = int(g.config)
            try:
                config_name = _Config(config).name
            except Exception:
                config_name = f"CONFIG_{config}"
            if config not in _USE_F and config not in _USE_E:
                skipped[f"config_{config_name}"] += 1
                continue
            matches = np.asarray(g.inlier_matches).reshape(-1, 2)
            n = len(matches)
            if n < min_inliers:
                skipped["too_few_inliers"] += 1
                continue
            F = None
            source = "reestimated"
            if not reestimate:
                if config in _USE_F and _valid_rank2(g.F):
                    F, source = np.asarray(g.F, dtype=float), "F"
                elif config in _USE_E and g.E is not None and np.all(np.isfinite(g.E)):
                    K = cameras[c1].K
                    Kinv = np.linalg.inv(K)
                    F_e = Kinv.T @ np.asarray(g.E, dtype=float) @ Kinv
                    if _valid_rank2(F_e):
                        F, source = F_e, "E"
            if F is None:
                source = "reestimated"
                try:
                    k1, k2 = kp(i1), kp(i2)
                    F = reestimate_fundamental(k1[matches[:, 0]], k2[matches[:, 1]])
                except (IndexError, RuntimeError, ValueError):
                    F = None
            if F is None or not _valid_rank2(F):
                skipped["invalid_F"] += 1
                continue
            pairs[c1].append(
                PairGeometry(
                    image_id1=i1,
                    image_id2=i2,
                    camera_id=c1,
                    F=_unit(np.asarray(F, dtype=float)),
                    num_inliers=n,
                    config_name=config_name,
                    source=source,
                )
            )
    skipped_dict = dict(sorted(skipped.items()))
    log.info(
        "%s: %d usable pairs over %d cameras; skipped %s",
        path,
        sum(len(v) for v in pairs.values()),
        len(cameras),
        skipped_dict or "none",
    )
    return DatabaseReadResult(cameras, pairs, skipped_dict)
