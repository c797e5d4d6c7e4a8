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
import functools
import hashlib
import logging
import math
import multiprocessing
import os
import shutil
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
import pycolmap

from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.fundamental import fundamental_refined, median_rotation_deg, sampson_residuals
from colmap_screwcal.pair_selection import DEFAULT_MAX_PAIRS, pair_information, rotation_contents, select_pairs
from colmap_screwcal.screw_transform import _fundamental_validity

__all__ = [
    "BACKUP_SUFFIX",
    "DEFAULT_MAX_PAIRS",
    "CameraInfo",
    "DatabaseReadResult",
    "PairGeometry",
    "OFF_PLANE_SOURCE",
    "off_plane_support",
    "check_camera_model",
    "database_fingerprint",
    "default_num_workers",
    "max_corner_distortion",
    "read_database",
    "reestimate_fundamental",
    "undistortion_model",
]

log = logging.getLogger(__name__)

BACKUP_SUFFIX = ".screwcal-backup"

#: Former limit of check_camera_model on the radial displacement at the image corner (a fraction of the
#: corner radius).  Stored distortion is now undone on the keypoints instead (:func:`undistortion_model`);
#: the limit applies only when passed explicitly as ``max_distortion``.
MAX_CORNER_DISTORTION = 0.01

#: Upper bound of the default number of worker processes for the F re-estimation.
MAX_DEFAULT_WORKERS = 8
#: Fewer jobs than this are re-estimated in the calling process: forkserver workers import the package
#: (pycolmap, cv2, scipy) before their first job, measured ~3 s on the loaded 2-core machine, which 400
#: serial re-estimations (~2 s) do not repay (300 images, cap 200: serial 1.9 s, 2 workers 4.4 s).
MIN_PARALLEL_JOBS = 1000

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
#: Plane-dominated pairs: COLMAP keeps only the homography's inliers, but the pair's raw matches may hold
#: enough off-plane points (parallax) for an F (PANORAMIC, a pure rotation, has none).
_USE_PLANAR = {int(_Config.PLANAR.value), int(_Config.PLANAR_OR_PANORAMIC.value)}
#: PairGeometry.source of a plane-dominated pair's F (from its raw matches, with off-plane support).
OFF_PLANE_SOURCE = "reestimated_off_plane"
#: Sampson threshold (px) of an F inlier, as in :func:`reestimate_fundamental`.
F_INLIER_PX = 1.5


@dataclass
class PairGeometry:
    """One verified image pair whose two images share a camera.

    ``F`` satisfies ``x2ᵀ F x1 = 0`` (pixels, COLMAP convention, unit Frobenius norm, rank 2);
    ``source`` is ``"F"`` (the stored F), ``"E"`` (from the stored E and the stored intrinsics:
    F = K⁻ᵀ E K⁻¹), ``"reestimated"`` (from the pair's inlier matches and keypoints) or
    ``"reestimated_off_plane"`` (a plane-dominated pair: from its raw matches, with off-plane support).  For a camera
    whose keypoints were undistorted (``CameraInfo.undistorted_with``), F is that of the undistorted
    keypoints, i.e. of the camera's pinhole K.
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
    """A camera of the database: its stored model and parameters, the K they imply, and its images.

    ``undistorted_with``: the stored model whose distortion was undone on the keypoints before the F's
    were estimated (e.g. ``"RADIAL"``, ``"OPENCV_FISHEYE"``), None when the keypoints were used as stored
    (pinhole models, or distortion parameters all zero).  ``corner_distortion``: the stored distortion's
    radial displacement at the image corner, a fraction of the corner radius (:func:`max_corner_distortion`).
    ``median_rotation_deg``: the median rotation between its views over all its candidate pairs that are not
    plane-dominated, from their stored F's under COLMAP's guess (:func:`fundamental.median_rotation_deg`), before any selection: the
    motion test's statistic (camera_calibration); None where the database stores no usable F.
    """

    camera_id: int
    model_name: str
    width: int
    height: int
    params: np.ndarray
    K: np.ndarray
    image_ids: list[int] = field(default_factory=list)
    undistorted_with: str | None = None
    corner_distortion: float = 0.0
    median_rotation_deg: float | None = None  # over all its candidate pairs' stored F's (read_database)

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height)."""
        return (self.width, self.height)

    def pycolmap_camera(self) -> "pycolmap.Camera":
        """The stored camera as a ``pycolmap.Camera`` (its parameter layout: focal, principal point, extra)."""
        return pycolmap.Camera(model=self.model_name, width=int(self.width), height=int(self.height),
                               params=[float(v) for v in self.params])


@dataclass(frozen=True)
class DatabaseReadResult:
    """What :func:`read_database` returns (use the attributes; it does not unpack).

    ``cameras``: camera_id → :class:`CameraInfo` (cameras that have images).
    ``pairs``: camera_id → list[:class:`PairGeometry`], an entry for every camera, possibly empty: the
    selected pairs (database order) whose F is valid.
    ``skipped``: reason → number of pairs left out for it; reasons: ``"different_cameras"``,
    ``"config_<NAME>"`` e.g. ``"config_PLANAR"``, ``"too_few_inliers"``, ``"invalid_F"`` (a selected pair
    whose F could not be estimated; it is replaced by the next candidate when one is left).  Pairs beyond
    the cap are not "skipped": they are counted by ``total`` − ``selected``.
    ``total``: camera_id → number of usable candidate pairs (shared camera, usable configuration, enough
    inliers) before the cap.
    ``selected``: camera_id → number of pairs returned (``len(pairs[cid])``).
    ``reestimated``: camera_id → number of F re-estimations run (including failed ones).
    ``reestimate_time_s``: wall time of the F re-estimation (all cameras); ``read_time_s``: of the whole
    call; ``num_workers``: the worker processes used for the re-estimation (1: in the calling process).
    """

    cameras: dict[int, CameraInfo]
    pairs: dict[int, list[PairGeometry]]
    skipped: dict[str, int]
    total: dict[int, int] = field(default_factory=dict)
    selected: dict[int, int] = field(default_factory=dict)
    reestimated: dict[int, int] = field(default_factory=dict)
    reestimate_time_s: float = 0.0
    read_time_s: float = 0.0
    num_workers: int = 1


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
    """A 3×3, finite, non-zero matrix of rank 2: the check of :mod:`screw_transform` (one shared test)."""
    if F is None:
        return False
    F = np.asarray(F, dtype=float)
    if F.shape != (3, 3):
        return False
    valid, _ = _fundamental_validity(F)
    return bool(valid)


def _enforce_rank2(F: np.ndarray) -> np.ndarray:
    U, s, Vt = np.linalg.svd(F)
    s[2] = 0.0
    return U @ np.diag(s) @ Vt


def reestimate_fundamental(
    pts1: np.ndarray, pts2: np.ndarray, *, threshold: float = F_INLIER_PX, max_points: int = 1500, seed: int = 0
) -> np.ndarray | None:
    """F (x2ᵀ F x1 = 0, unit norm, rank 2) from matched points (N×2 each, any pixel convention).

    Robust MAGSAC++ (``cv2.USAC_MAGSAC``) for the inliers, then the Sampson-error minimisation of
    :func:`colmap_screwcal.fundamental.fundamental_refined` on at most ``max_points`` of them (a seeded
    subset, for speed); None when it fails (fewer than 8 points, degenerate configuration).  On the Strecha
    scenes this takes the focal error of K from the F's from ~1–3 % (COLMAP's stored F) to ≲ 1 %.
    Deterministic: the same points give the same F (in any process, in any order).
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
# parallel re-estimation


def default_num_workers() -> int:
    """os.cpu_count() (or the CPUs this process may use), at most MAX_DEFAULT_WORKERS."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(n, MAX_DEFAULT_WORKERS))


def _worker_init() -> None:
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)  # one process per core: no nested OpenCV or BLAS threads
    threadpool_limits(limits=1, user_api="blas")


def _reestimate_job(job: tuple[np.ndarray, np.ndarray]) -> np.ndarray | None:
    try:
        return reestimate_fundamental(job[0], job[1])
    except (IndexError, RuntimeError, ValueError):
        return None


class _Reestimator:
    """Runs re-estimation jobs serially or in a process pool (created on first need, reused across rounds).

    Processes, not threads: the Sampson refinement is Python-level least squares that holds the GIL (the
    MAGSAC++ part, ~0.9 ms a pair, is the only part in C++).  Measured on the shared 2-core machine (400
    pairs, load 2–3 from other jobs): serial 4.5–5.9 ms a pair, 2 threads 4.1–5.3, 2 forked processes
    3.9–4.2 — a modest gain there, up to ~2× when the cores are free.  Results equal the serial ones
    exactly (each job is deterministic; ``map`` keeps the order; tests/test_pair_selection.py).
    """

    def __init__(self, num_workers: int):
        self.num_workers = num_workers
        self.used_workers = 1
        self._pool: ProcessPoolExecutor | None = None

    def run(self, jobs: list) -> list:
        if self.num_workers <= 1 or len(jobs) < MIN_PARALLEL_JOBS:
            return [_reestimate_job(j) for j in jobs]
        if self._pool is None:
            # not "fork": the parent holds pycolmap's / OpenMP's threads, and a forked child can inherit one of
            # their locks held and hang (seen here after feature extraction); forkserver workers start clean
            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
            try:
                self._pool = ProcessPoolExecutor(self.num_workers, mp_context=ctx, initializer=_worker_init)
            except (OSError, ValueError, AssertionError):  # e.g. inside a daemon process
                self.num_workers = 1
                return [_reestimate_job(j) for j in jobs]
        self.used_workers = self.num_workers
        chunk = max(1, min(32, len(jobs) // (4 * self.num_workers)))
        return list(self._pool.map(_reestimate_job, jobs, chunksize=chunk))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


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


def undistortion_model(camera: pycolmap.Camera) -> str | None:
    """The model name when the camera's keypoints must be undistorted before estimating F, else None.

    Fisheye models always (even with zero parameters their projection is not a pinhole one); other
    models when any of their extra (distortion) parameters is non-zero (SIMPLE_RADIAL, RADIAL, OPENCV,
    FULL_OPENCV, DIVISION, ...); pinhole models never.
    """
    name = camera.model_name
    if name in FISHEYE_MODELS or (hasattr(camera, "is_perspective_fisheye") and camera.is_perspective_fisheye()):
        return name
    params = np.asarray(camera.params, dtype=float)
    extra = [int(i) for i in camera.extra_params_idxs()]
    if extra and np.any(params[extra] != 0.0):
        return name
    return None


def _undistort_pixels(camera: pycolmap.Camera, xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Keypoints (N×2, COLMAP pixels) undistorted with the camera's model and mapped back to pixels with its
    pinhole K: ``K · cam_from_img(x)``.  Points the model cannot undistort (NaN, or no round trip within
    0.01 px, e.g. fisheye rays beyond 90°) become NaN."""
    xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) == 0:
        return xy.copy()
    n = np.asarray(camera.cam_from_img(xy), dtype=float)
    ok = np.isfinite(n).all(axis=1)
    back = np.full_like(xy, np.nan)
    if ok.any():
        back[ok] = np.asarray(camera.img_from_cam(np.c_[n[ok], np.ones(int(ok.sum()))]), dtype=float)
    ok &= np.isfinite(back).all(axis=1) & (np.linalg.norm(back - xy, axis=1) < 1e-2)
    out = n @ K[:2, :2].T + K[:2, 2]
    out[~ok] = np.nan
    return out


def check_camera_model(camera: pycolmap.Camera, *, max_distortion: float | None = None) -> None:
    """Raise ScrewcalError unless the camera has a perspective model whose keypoints can be undistorted.

    Non-perspective models (EQUIRECTANGULAR) are refused, and so are fisheye models whose keypoints
    pycolmap cannot undistort (``cam_from_img`` round trip over a grid of the central image region);
    stored distortion of any strength is otherwise accepted: :func:`read_database` undoes it on the
    keypoints (:func:`undistortion_model`).  ``max_distortion`` (a fraction of the corner radius, e.g.
    MAX_CORNER_DISTORTION) restores the former limit on the corner displacement when given.
    """
    name = camera.model_name
    cid = camera.camera_id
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
    if undistortion_model(camera) is not None:
        w, h = float(camera.width), float(camera.height)
        gx, gy = np.meshgrid(np.linspace(0.25 * w, 0.75 * w, 5), np.linspace(0.25 * h, 0.75 * h, 5))
        grid = np.c_[gx.ravel(), gy.ravel()]
        try:
            und = _undistort_pixels(camera, grid, K)
        except Exception:
            und = np.full_like(grid, np.nan)
        if not np.isfinite(und).all():
            kind = "fisheye model" if name in FISHEYE_MODELS else "model"
            raise ScrewcalError(
                f"camera {cid} uses {kind} {name} whose keypoints cannot be undistorted: screwcal needs a "
                "pinhole camera (undistort the images first)")
    if max_distortion is not None:
        d = max_corner_distortion(camera)
        if d > max_distortion:
            raise ScrewcalError(
                f"camera {cid} ({name}) has strong lens distortion: {100 * d:.3g}% radial displacement at the "
                f"image corner (limit {100 * max_distortion:.3g}%): undistort the images first"
            )


# ----------------------------------------------------------------------------------------------------
# reading


@dataclass
class _Candidate:
    image_id1: int
    image_id2: int
    camera_id: int
    config: int
    config_name: str
    num_inliers: int
    geometry: object
    planar: bool = False  # a plane-dominated pair: F from its raw matches, kept only with off-plane support


def _homography_of(g, p1: np.ndarray, p2: np.ndarray, max_error: float) -> np.ndarray | None:
    """The pair's stored plane homography (x2 ~ H x1), or one fitted to the matches when none is stored."""
    H = np.asarray(g.H, float) if g.H is not None else np.zeros((3, 3))
    if H.shape == (3, 3) and np.all(np.isfinite(H)) and abs(np.linalg.det(H)) > 1e-12 * np.abs(H).max() ** 3:
        return H
    if len(p1) < 4:
        return None
    H, _ = cv2.findHomography(p1, p2, cv2.RANSAC, max_error)
    return None if H is None else np.asarray(H, float)


def off_plane_support(F: np.ndarray, H: np.ndarray, p1: np.ndarray, p2: np.ndarray, *,
                      f_threshold: float = F_INLIER_PX, h_threshold: float = 4.0) -> int:
    """The number of matches an F explains and a plane homography does not: its off-plane support.

    Args:
        F: (3, 3) with x2ᵀ F x1 = 0. H: (3, 3) with x2 ~ H x1. p1, p2: (N, 2) matched pixels.
        f_threshold: Sampson distance (px) of an F inlier. h_threshold: symmetric transfer error (px) beyond
            which a match is off the plane (COLMAP's homography threshold, ``TwoViewGeometryOptions.ransac.max_error``).

    Returns:
        The count of F inliers off the plane: an F resting on fewer than its 7 degrees of freedom beyond the
        plane's 8 is not determined by the pair.
    """
    p1, p2 = np.asarray(p1, float), np.asarray(p2, float)
    if len(p1) == 0:
        return 0
    x1 = np.c_[p1, np.ones(len(p1))]
    x2 = np.c_[p2, np.ones(len(p2))]
    with np.errstate(all="ignore"):
        f = x1 @ H.T
        b = x2 @ np.linalg.inv(H).T
        e = (np.linalg.norm(f[:, :2] / f[:, 2:] - p2, axis=1) + np.linalg.norm(b[:, :2] / b[:, 2:] - p1, axis=1)) / 2
    off = ~(e <= h_threshold)  # NaN (a point mapped to infinity) is off the plane
    on_F = np.abs(sampson_residuals(F, p1, p2)) <= f_threshold
    return int(np.count_nonzero(off & on_F))


def _F_of_stored_E(c: _Candidate, cam: CameraInfo) -> np.ndarray | None:
    """F = K⁻ᵀ E K⁻¹ of a calibrated candidate's stored E (the camera's stored K), None without a finite E."""
    g = c.geometry
    if c.config not in _USE_E or g.E is None or not np.all(np.isfinite(g.E)):
        return None
    Kinv = np.linalg.inv(cam.K)
    return Kinv.T @ np.asarray(g.E, dtype=float) @ Kinv


def _stored_F(c: _Candidate, cam: CameraInfo) -> tuple[np.ndarray | None, str]:
    g = c.geometry
    if c.config in _USE_F and _valid_rank2(g.F):
        return np.asarray(g.F, dtype=float), "F"
    F_e = _F_of_stored_E(c, cam)
    if F_e is not None and _valid_rank2(F_e):
        return F_e, "E"
    return None, "reestimated"


def _stored_F_for_selection(c: _Candidate, cam: CameraInfo) -> np.ndarray | None:
    """The candidate's stored F (or the F of its stored E), whatever its configuration; None if there is none.
    Only finite and non-zero is checked (a rank test costs ~20 µs a pair, ~1 s for 300 images' 44 600 pairs, and
    the rotation measure needs none)."""
    g = c.geometry
    F = None if g.F is None else np.asarray(g.F, dtype=float)
    if F is not None and F.shape == (3, 3) and np.all(np.isfinite(F)) and np.any(F):
        return F
    return _F_of_stored_E(c, cam)


def _has_parallax(c: _Candidate, F: np.ndarray, job, min_inliers: int, max_error: float) -> bool:
    """Whether a plane-dominated pair's F rests on at least ``min_inliers`` matches off its plane (transfer
    error above ``max_error`` px, COLMAP's homography threshold)."""
    p1, p2 = job
    H = _homography_of(c.geometry, p1, p2, max_error)
    return H is not None and off_plane_support(F, H, p1, p2, h_threshold=max_error) >= min_inliers


def read_database(
    database_path: str | os.PathLike,
    *,
    min_inliers: int = 30,
    reestimate: bool = True,
    max_pairs_per_camera: int | None = DEFAULT_MAX_PAIRS,
    num_workers: int | None = None,
    planar: bool = True,
    min_rotation_deg: float = 1.0,
) -> DatabaseReadResult:
    """Cameras and same-camera pair geometries of a COLMAP database (a :class:`DatabaseReadResult`).

    Candidates: the pairs whose two images share a camera, with a usable configuration (UNCALIBRATED:
    stored F; CALIBRATED, CALIBRATED_RIG, stored when a focal prior existed: F = K⁻ᵀ E K⁻¹ with the stored
    intrinsics; other configurations — DEGENERATE, PLANAR, PANORAMIC, PLANAR_OR_PANORAMIC, WATERMARK,
    MULTIPLE, UNDEFINED — are skipped) and at least ``min_inliers`` inlier matches. With ``planar`` (default),
    plane-dominated pairs (PLANAR, PLANAR_OR_PANORAMIC) are candidates too: COLMAP kept only their
    homography's inliers, so F is estimated from their raw matches and the pair is kept only when at least
    ``min_inliers`` of F's inliers lie off the plane (:func:`off_plane_support`); otherwise it counts as skipped
    for its configuration. Their selection weight is that off-plane bound (raw matches − homography inliers).

    Per camera at most ``max_pairs_per_camera`` candidates are kept (0 or None: all), chosen by
    :func:`colmap_screwcal.pair_selection.select_pairs` from the view graph and each pair's information on K
    (inliers × rotation content² from the stored F: :func:`pair_selection.pair_information`; by inlier count alone
    for a camera whose ``median_rotation_deg`` is below ``min_rotation_deg``, a near-pure translation, where no
    pair carries information on the focal and the best-matched F's serve what the F's do tell, the epipoles
    and the distortion: measured, the rotation ranking there flipped kitti-seq1's distortion test and cost
    1.5× in centre error) BEFORE any F is estimated; only these are re-estimated, and keypoints are read only for their images.
    With ``reestimate=True`` (default), or when the stored matrix is missing or not a finite rank-2 matrix,
    or when the camera stores distortion (:func:`undistortion_model`: its keypoints are undistorted first,
    so F is that of its pinhole K), F is re-estimated from the inlier matches
    (:func:`reestimate_fundamental`), in ``num_workers`` processes (None: :func:`default_num_workers`;
    1: in this process; the result is the same).  A selected pair whose F fails is replaced by the next
    selection among the remaining candidates.

    Raises ScrewcalError for a missing or unreadable file, a database without images or without two-view
    geometries, and for cameras that fail :func:`check_camera_model`. The file is never modified.
    """
    t_start = time.perf_counter()
    path = Path(database_path)
    _check_exists(path)
    if max_pairs_per_camera is not None and (int(max_pairs_per_camera) != max_pairs_per_camera
                                             or max_pairs_per_camera < 0):
        raise ScrewcalError(f"max_pairs_per_camera must be a non-negative integer or None, got {max_pairs_per_camera!r}")
    if num_workers is None:
        num_workers = default_num_workers()
    if int(num_workers) != num_workers or num_workers < 1:
        raise ScrewcalError(f"num_workers must be a positive integer or None, got {num_workers!r}")
    skipped: Counter[str] = Counter()
    reestimator = _Reestimator(int(num_workers))
    t_re = 0.0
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
                und = undistortion_model(cam)
                cameras[cid] = CameraInfo(
                    camera_id=cid,
                    model_name=cam.model_name,
                    width=int(cam.width),
                    height=int(cam.height),
                    params=np.array(cam.params, dtype=float),
                    K=np.array(cam.calibration_matrix(), dtype=float),
                    image_ids=[],
                    undistorted_with=und,
                    corner_distortion=float(max_corner_distortion(cam)) if und else 0.0,
                )
                if und:
                    log.info("camera %d: keypoints undistorted with its stored %s model before estimating F",
                             cid, und)
            cameras[cid].image_ids.append(image_id)

        # --- candidates (cheap: nothing estimated yet)
        @functools.cache
        def num_raw() -> dict[int, int]:  # raw match counts, read once and only if a planar pair needs them
            ids, counts = db.read_num_matches()
            return dict(zip((int(i) for i in ids), (int(c) for c in counts)))

        candidates: dict[int, list[_Candidate]] = {cid: [] for cid in cameras}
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
            is_planar = planar and config in _USE_PLANAR
            if config not in _USE_F and config not in _USE_E and not is_planar:
                skipped[f"config_{config_name}"] += 1
                continue
            n = len(np.asarray(g.inlier_matches).reshape(-1, 2))
            if is_planar:  # the off-plane matches COLMAP did not keep: an upper bound on the F's support
                n = num_raw().get(int(pair_id), 0) - n
                if n < min_inliers:
                    skipped[f"config_{config_name}"] += 1
                    continue
            elif n < min_inliers:
                skipped["too_few_inliers"] += 1
                continue
            candidates[c1].append(_Candidate(i1, i2, c1, config, config_name, n, g, planar=is_planar))

        # --- keypoints, read (and undistorted) only for the images of pairs being re-estimated
        keypoints: dict[int, np.ndarray] = {}

        def kp(image_id: int) -> np.ndarray:
            if image_id not in keypoints:
                xy = np.asarray(db.read_keypoints(image_id), dtype=float)[:, :2]
                info = cameras[image_cam[image_id]]
                if info.undistorted_with:
                    xy = _undistort_pixels(cam_by_id[info.camera_id], xy, info.K)
                keypoints[image_id] = xy
            return keypoints[image_id]

        def job_of(c: _Candidate):
            try:
                matches = np.asarray(db.read_matches(c.image_id1, c.image_id2) if c.planar
                                     else c.geometry.inlier_matches).reshape(-1, 2)
                p1, p2 = kp(c.image_id1)[matches[:, 0]], kp(c.image_id2)[matches[:, 1]]
            except (IndexError, RuntimeError, ValueError):
                return None
            ok = np.isfinite(p1).all(axis=1) & np.isfinite(p2).all(axis=1)
            return (p1[ok], p2[ok]) if not ok.all() else (p1, p2)

        # --- selection and re-estimation, in rounds: failed pairs are replaced by the next selection
        result_F: dict[int, dict[int, tuple[np.ndarray, str]]] = {cid: {} for cid in cameras}
        failed: dict[int, set[int]] = {cid: set() for cid in cameras}
        n_reest: Counter[int] = Counter()
        cap = int(max_pairs_per_camera or 0)
        # per camera, from the stored F's: the motion statistic, and where the candidates exceed the cap and the
        # camera is not in near-pure translation, each candidate's information on K for the selection
        information: dict[int, np.ndarray] = {}
        for cid, cands in candidates.items():
            info = cameras[cid]
            stored = [_stored_F_for_selection(c, info) for c in cands]
            motion = [F for F, c in zip(stored, cands) if F is not None and not c.planar]  # a plane's F: no motion
            med = median_rotation_deg(motion, info.image_size)
            info.median_rotation_deg = med if np.isfinite(med) else None
            if cap and len(cands) > cap and not med < min_rotation_deg:
                information[cid] = pair_information(rotation_contents(stored, info.image_size),
                                                    [c.num_inliers for c in cands])
        h_max_error = float(pycolmap.TwoViewGeometryOptions().ransac.max_error)  # COLMAP's homography threshold
        try:
            while True:
                todo: list[tuple[int, int]] = []  # (camera, candidate index) to re-estimate this round
                for cid, cands in candidates.items():
                    done = result_F[cid]
                    pool = [j for j in range(len(cands)) if j not in failed[cid]]
                    pos = {j: k for k, j in enumerate(pool)}
                    sel = select_pairs([(cands[j].image_id1, cands[j].image_id2) for j in pool],
                                       [cands[j].num_inliers for j in pool], cap,
                                       preselected=[pos[j] for j in done],
                                       information=(information[cid][pool] if cid in information else None))
                    new = [pool[k] for k in sel if pool[k] not in done]
                    for j in new:
                        c = cands[j]
                        if not reestimate and not cameras[cid].undistorted_with and not c.planar:
                            F, source = _stored_F(c, cameras[cid])
                            if F is not None:
                                done[j] = (F, source)
                                continue
                        todo.append((cid, j))
                if not todo:
                    break
                jobs = [job_of(candidates[cid][j]) for cid, j in todo]
                t0 = time.perf_counter()
                runnable = [k for k, jb in enumerate(jobs) if jb is not None]
                out = reestimator.run([jobs[k] for k in runnable])
                t_re += time.perf_counter() - t0
                Fs: list = [None] * len(jobs)
                for k, F in zip(runnable, out):
                    Fs[k] = F
                for (cid, j), F, job in zip(todo, Fs, jobs):
                    n_reest[cid] += 1
                    c = candidates[cid][j]
                    if c.planar and F is not None and _valid_rank2(F) and not _has_parallax(c, F, job, min_inliers,
                                                                                           h_max_error):
                        skipped[f"config_{c.config_name}"] += 1
                        failed[cid].add(j)
                    elif F is None or not _valid_rank2(F):
                        skipped[f"config_{c.config_name}" if c.planar else "invalid_F"] += 1
                        failed[cid].add(j)
                    else:
                        result_F[cid][j] = (F, OFF_PLANE_SOURCE if c.planar else "reestimated")
        finally:
            reestimator.close()

    pairs: dict[int, list[PairGeometry]] = {}
    for cid, cands in candidates.items():
        pairs[cid] = [
            PairGeometry(
                image_id1=cands[j].image_id1,
                image_id2=cands[j].image_id2,
                camera_id=cid,
                F=_unit(np.asarray(F, dtype=float)),
                num_inliers=cands[j].num_inliers,
                config_name=cands[j].config_name,
                source=source,
            )
            for j, (F, source) in sorted(result_F[cid].items())
        ]
    skipped_dict = dict(sorted(skipped.items()))
    total = {cid: len(c) for cid, c in candidates.items()}
    selected = {cid: len(p) for cid, p in pairs.items()}
    log.info(
        "%s: %d usable pairs over %d cameras (selected %s of %s candidates per camera; %d F re-estimations in "
        "%.2f s, %d worker(s)); skipped %s",
        path, sum(selected.values()), len(cameras), selected, total, sum(n_reest.values()), t_re,
        reestimator.used_workers, skipped_dict or "none",
    )
    return DatabaseReadResult(
        cameras=cameras,
        pairs=pairs,
        skipped=skipped_dict,
        total=total,
        selected=selected,
        reestimated={cid: int(n_reest[cid]) for cid in cameras},
        reestimate_time_s=float(t_re),
        read_time_s=float(time.perf_counter() - t_start),
        num_workers=int(reestimator.used_workers),
    )
