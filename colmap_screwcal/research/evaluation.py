"""Accuracy evaluation against ground truth: Strecha benchmark reader, crops, pose and intrinsics errors.

Conventions: K is 3x3 upper triangular [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; estimated poses are COLMAP
world-to-camera; ground-truth poses are stored as (R_world_from_cam, C) exactly as Strecha's ``.camera``
files give them; image_size = (width, height).

Pixel convention: Strecha's K.txt is taken as it is written. Crops shift the principal point by whole
pixels, so the pixel-centre convention does not matter for them. For the 2x downscale (box filter, as
cv2.INTER_AREA does at exactly 2x) the new pixel i covers old pixels 2i and 2i+1, so with pixel centres at
integer coordinates x_new = (x_old - 0.5) / 2, i.e. K' = S K with S = [[.5, 0, -.25], [0, .5, -.25], [0, 0, 1]].
(In COLMAP's convention, pixel centres at +0.5, the same resize is a plain halving.) Whether K.txt uses
integer or half-integer pixel centres is not documented; the ambiguity is 0.5 px in the principal point.
"""

from __future__ import annotations

import itertools
import os
import shutil
from pathlib import Path
from typing import Any, Dict, Mapping, Sequence, Tuple

import numpy as np

from ..errors import ScrewcalError

CROP_KINDS = ("full", "topleft", "corner", "zoom", "half", "bottomright", "strip", "right")
_IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".JPG", ".JPEG", ".PNG")

GroundTruth = Dict[str, Tuple[np.ndarray, np.ndarray, Tuple[int, int]]]


def _as_K(K: Any, what: str = "K") -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ScrewcalError(f"{what} must be a finite 3x3 matrix, got shape {K.shape}")
    if abs(K[2, 2]) < 1e-12 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise ScrewcalError(f"{what} must be upper triangular with K[2,2] != 0")
    K = K / K[2, 2]
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ScrewcalError(f"{what} must have positive focal lengths, got fx={K[0, 0]:g} fy={K[1, 1]:g}")
    return K


def _as_size(image_size: Any) -> Tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ScrewcalError(f"image_size must be (width, height), got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise ScrewcalError(f"image_size must be positive, got {(w, h)}")
    return w, h


# ----------------------------------------------------------------------------------------------
# Strecha ground truth
# ----------------------------------------------------------------------------------------------


def _read_numbers(path: Path) -> list:
    try:
        text = path.read_text()
    except OSError as e:
        raise ScrewcalError(f"cannot read {path}: {e.strerror}") from None
    rows = [line.split() for line in text.splitlines() if line.strip()]
    try:
        return [[float(v) for v in row] for row in rows]
    except ValueError:
        raise ScrewcalError(f"{path} holds non-numeric values") from None


def read_strecha_camera(path: str | os.PathLike) -> Tuple[np.ndarray, np.ndarray, np.ndarray, Tuple[int, int]]:
    """One ``.camera`` file -> (K, R_world_from_cam, C, (w, h))."""
    path = Path(path)
    rows = _read_numbers(path)
    if len(rows) != 9 or any(len(r) != 3 for r in rows[:8]) or len(rows[8]) != 2:
        raise ScrewcalError(f"{path} is not a Strecha .camera file (9 lines: K, distortion, R, C, w h)")
    K = _as_K(rows[0:3], f"K in {path.name}")
    R = np.array(rows[4:7], dtype=float)
    C = np.array(rows[7], dtype=float)
    w, h = int(rows[8][0]), int(rows[8][1])
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise ScrewcalError(f"{path} has a rotation that is not orthonormal")
    return K, R, C, (w, h)


def read_strecha_ground_truth(scene_dir: str | os.PathLike) -> Tuple[np.ndarray, GroundTruth]:
    """Read ``scene_dir/gt/K.txt`` and ``scene_dir/gt/cameras/*.camera``.

    Returns (K, {image_name: (R_world_from_cam, C, (w, h))}), image_name being the file name the
    ``.camera`` file belongs to (``0000.jpg.camera`` -> ``0000.jpg``).
    """
    scene_dir = Path(scene_dir)
    gt_dir = scene_dir / "gt"
    if not (gt_dir / "K.txt").is_file():
        raise ScrewcalError(f"no ground truth at {gt_dir / 'K.txt'}")
    K = _as_K(_read_numbers(gt_dir / "K.txt"), "gt/K.txt")
    cams = sorted((gt_dir / "cameras").glob("*.camera")) if (gt_dir / "cameras").is_dir() else []
    if not cams:
        raise ScrewcalError(f"no .camera files in {gt_dir / 'cameras'}")
    gt: GroundTruth = {}
    for p in cams:
        _, R, C, size = read_strecha_camera(p)
        gt[p.name[: -len(".camera")]] = (R, C, size)
    return K, gt


# ----------------------------------------------------------------------------------------------
# Crops
# ----------------------------------------------------------------------------------------------


def crop_window(kind: str, image_size: Sequence[int]) -> Tuple[int, int, int, int, float]:
    """(x0, y0, w, h, scale) of a crop kind for an image of image_size (scale applies after cropping)."""
    W, H = _as_size(image_size)
    if kind == "full":
        return 0, 0, W, H, 1.0
    if kind == "topleft":
        w, h = 2048, 1536
        if W < w or H < h:
            raise ScrewcalError(f"image {W}x{H} is smaller than the {w}x{h} top-left crop")
        return 0, 0, w, h, 1.0
    if kind == "corner":  # the top-left 2/3 w x 3/4 h at any size (3072x2048: the same window as "topleft")
        return 0, 0, int(round(2 * W / 3)), int(round(3 * H / 4)), 1.0
    if kind == "zoom":
        w, h = 1024, 768
        if W < w or H < h:
            raise ScrewcalError(f"image {W}x{H} is smaller than the {w}x{h} zoom crop")
        return (W - w) // 2, (H - h) // 2, w, h, 1.0
    if kind == "bottomright":  # the bottom-right 2/3 w x 3/4 h: "corner" mirrored, principal point off the other way
        w, h = int(round(2 * W / 3)), int(round(3 * H / 4))
        return W - w, H - h, w, h, 1.0
    if kind == "strip":  # a full-width band of 2/5 of the height centred 11/20 down: a banner (3.75:1 for 3:2)
        h = int(round(2 * H / 5))
        return 0, int(round(11 * H / 20)) - h // 2, W, h, 1.0
    if kind == "right":  # the right 3/5 at full height: a near-square frame, principal point 1/5 of W off-centre
        w = int(round(3 * W / 5))
        return W - w, 0, w, H, 1.0
    if kind == "half":
        if W % 2 or H % 2:
            raise ScrewcalError(f"the half crop needs even image sizes, got {W}x{H}")
        return 0, 0, W, H, 0.5
    raise ScrewcalError(f"unknown crop kind {kind!r}; expected one of {', '.join(CROP_KINDS)}")


def crop_K(K: Any, kind: str, image_size: Sequence[int]) -> Tuple[np.ndarray, Tuple[int, int]]:
    """Ground-truth K and image size after applying crop `kind` to an image of image_size."""
    K = _as_K(K)
    x0, y0, w, h, scale = crop_window(kind, image_size)
    T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    Kc = T @ K
    if scale != 1.0:
        # box-filter downscale by 1/scale with pixel centres at integers: x' = scale * (x + 0.5) - 0.5
        off = 0.5 * scale - 0.5
        S = np.array([[scale, 0.0, off], [0.0, scale, off], [0.0, 0.0, 1.0]])
        Kc = S @ Kc
        w, h = int(round(w * scale)), int(round(h * scale))
    return Kc, (w, h)


def crop_strecha(
    scene_dir: str | os.PathLike, out_dir: str | os.PathLike, kind: str, *, quality: int = 95
) -> Tuple[Path, np.ndarray, Tuple[int, int]]:
    """Write crop `kind` of every image of a Strecha scene to ``out_dir`` (JPEG, given quality).

    Images already present in out_dir with the right size are reused (a cache). Returns
    (image_dir, K_gt of the crop, (w, h) of the crop). `out_dir` should be outside the repository.
    """
    import cv2

    scene_dir, out_dir = Path(scene_dir), Path(out_dir)
    img_dir = scene_dir / "images"
    K, gt = read_strecha_ground_truth(scene_dir)
    names = sorted(p.name for p in img_dir.iterdir() if p.suffix in _IMAGE_EXTS) if img_dir.is_dir() else []
    if not names:
        raise ScrewcalError(f"no images in {img_dir}")
    sizes = {gt[n][2] for n in names if n in gt}
    if len(sizes) != 1:
        raise ScrewcalError(f"images of {scene_dir.name} do not share one ground-truth size: {sorted(sizes)}")
    full_size = sizes.pop()
    Kc, size = crop_K(K, kind, full_size)
    x0, y0, w, h, scale = crop_window(kind, full_size)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        dst = out_dir / (Path(name).stem + ".jpg")
        if dst.is_file():
            im = cv2.imread(str(dst), cv2.IMREAD_UNCHANGED)
            if im is not None and (im.shape[1], im.shape[0]) == size:
                continue
        if kind == "full" and Path(name).suffix.lower() in (".jpg", ".jpeg"):
            shutil.copyfile(img_dir / name, dst)  # no re-encoding of the originals
            continue
        im = cv2.imread(str(img_dir / name), cv2.IMREAD_COLOR)
        if im is None:
            raise ScrewcalError(f"cannot read image {img_dir / name}")
        if (im.shape[1], im.shape[0]) != full_size:
            raise ScrewcalError(f"{name} is {im.shape[1]}x{im.shape[0]}, ground truth says {full_size}")
        im = im[y0 : y0 + h, x0 : x0 + w]
        if scale != 1.0:
            im = cv2.resize(im, size, interpolation=cv2.INTER_AREA)
        tmp = dst.with_suffix(".tmp.jpg")
        if not cv2.imwrite(str(tmp), im, [cv2.IMWRITE_JPEG_QUALITY, int(quality)]):
            raise ScrewcalError(f"cannot write {tmp}")
        os.replace(tmp, dst)
    return out_dir, Kc, size


def crop_ground_truth(gt: GroundTruth, kind: str) -> GroundTruth:
    """Ground-truth poses keyed by the crop's image names (``.jpg``); poses are unchanged by crops."""
    out: GroundTruth = {}
    for name, (R, C, size) in gt.items():
        out[Path(name).stem + ".jpg"] = (R, C, crop_K(np.eye(3), kind, size)[1])
    return out


# ----------------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------------


def umeyama(src: np.ndarray, dst: np.ndarray) -> Tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising sum ||dst - (s R src + t)||^2 (Umeyama 1991). src, dst: (n, 3)."""
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 3:
        raise ScrewcalError(f"similarity alignment needs two (n>=3, 3) point sets, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum() / len(src)
    if var_s < 1e-18:
        raise ScrewcalError("similarity alignment needs camera centres that are not all identical")
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_s)
    t = mu_d - s * R @ mu_s
    return s, R, t


def _rotation_angle_deg(R: np.ndarray) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _estimated_poses(rec: Any) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """name -> (R_cam_from_world, C) of every registered image of a pycolmap.Reconstruction."""
    out = {}
    for image_id in rec.reg_image_ids():
        im = rec.image(image_id)
        pose = im.cam_from_world()
        R = np.asarray(pose.rotation.matrix(), dtype=float)
        out[im.name] = (R, np.asarray(im.projection_center(), dtype=float))
    return out


def pose_errors(rec: Any, gt: Mapping[str, Tuple[np.ndarray, np.ndarray, Any]]) -> Dict[str, Any]:
    """Camera pose accuracy of a reconstruction against ground truth.

    `rec`: a pycolmap.Reconstruction, or a dict name -> (R_cam_from_world, C) of estimated poses.
    `gt`: name -> (R_world_from_cam, C[, ...]) as read_strecha_ground_truth returns.

    Estimated centres are aligned to the GT centres with a similarity (Umeyama); centre errors are in
    GT units (metres for Strecha) and relative to the GT camera spread (median distance of the GT centres
    of the registered images to their centroid). Rotation errors are the angles between estimated and GT
    relative rotations R_i R_j^T over all registered pairs (independent of the alignment).
    """
    est = rec if isinstance(rec, Mapping) else _estimated_poses(rec)
    common = sorted(set(est) & set(gt))
    result: Dict[str, Any] = {
        "num_registered": len(est),
        "num_evaluated": len(common),
        "num_gt": len(gt),
        "median_center_error": float("nan"),
        "mean_center_error": float("nan"),
        "max_center_error": float("nan"),
        "median_center_error_rel": float("nan"),
        "camera_spread": float("nan"),
        "median_rotation_error_deg": float("nan"),
        "max_rotation_error_deg": float("nan"),
        "scale": float("nan"),
        "per_image_center_error": {},
    }
    if len(common) < 3:
        return result
    C_est = np.array([est[n][1] for n in common])
    C_gt = np.array([np.asarray(gt[n][1], dtype=float) for n in common])
    s, R, t = umeyama(C_est, C_gt)
    err = np.linalg.norm((s * (R @ C_est.T)).T + t - C_gt, axis=1)
    spread = float(np.median(np.linalg.norm(C_gt - C_gt.mean(0), axis=1)))
    R_est = {n: np.asarray(est[n][0], dtype=float) for n in common}
    R_gt = {n: np.asarray(gt[n][0], dtype=float).T for n in common}  # -> cam_from_world
    rot = []
    for a, b in itertools.combinations(common, 2):
        rel_e = R_est[a] @ R_est[b].T
        rel_g = R_gt[a] @ R_gt[b].T
        rot.append(_rotation_angle_deg(rel_e.T @ rel_g))
    result.update(
        median_center_error=float(np.median(err)),
        mean_center_error=float(np.mean(err)),
        max_center_error=float(np.max(err)),
        camera_spread=spread,
        median_center_error_rel=float(np.median(err) / spread) if spread > 0 else float("nan"),
        median_rotation_error_deg=float(np.median(rot)),
        max_rotation_error_deg=float(np.max(rot)),
        scale=s,
        per_image_center_error={n: float(e) for n, e in zip(common, err)},
    )
    return result


def k_errors(K: Any, K_gt: Any, image_size: Sequence[int]) -> Dict[str, float]:
    """Intrinsics error of K against K_gt for an image of image_size = (w, h).

    fx_rel / fy_rel: signed relative focal errors (fx - fx_gt) / fx_gt; focal_rel: the larger magnitude;
    pp_px: principal point distance in pixels and pp_rel that distance / image width; skew: K[0,1]
    (and skew_gt).
    """
    K = _as_K(K)
    K_gt = _as_K(K_gt, "K_gt")
    w, _ = _as_size(image_size)
    fx_rel = (K[0, 0] - K_gt[0, 0]) / K_gt[0, 0]
    fy_rel = (K[1, 1] - K_gt[1, 1]) / K_gt[1, 1]
    pp = float(np.hypot(K[0, 2] - K_gt[0, 2], K[1, 2] - K_gt[1, 2]))
    return {
        "fx_rel": float(fx_rel),
        "fy_rel": float(fy_rel),
        "focal_rel": float(max(abs(fx_rel), abs(fy_rel))),
        "cx_px": float(K[0, 2] - K_gt[0, 2]),
        "cy_px": float(K[1, 2] - K_gt[1, 2]),
        "pp_px": pp,
        "pp_rel": pp / w,
        "skew": float(K[0, 1]),
        "skew_gt": float(K_gt[0, 1]),
    }
