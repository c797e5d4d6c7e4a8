"""Benchmark scene families with exact ground truth (issues 9 item 4 and 10 item 3).

Every scene is written as a folder in the ground-truth layout of ``../shared/data`` (Strecha's)::

    NAME/images/*.jpg
    NAME/gt/K.txt                       3x3 intrinsic matrix (pixels)
    NAME/gt/cameras/IMAGE.camera        9 lines: K (3), "k1 k2 0", R world_from_cam (3), centre C, "w h"
    NAME/gt/distortion.txt              "RADIAL k1 k2" (COLMAP's RADIAL, focal-normalised) or "NONE"
    NAME/gt/README.txt                  one paragraph: what the scene is, which failure family it represents

so :func:`colmap_screwcal.research.evaluation.read_strecha_ground_truth` reads them.

Families (one function each, parameters as keyword arguments):

- :func:`orbit` (``orbit``, ``orbit-barrel``, ``orbit-long``): boxes on a ground plane, cameras on a horizontal
  ring all looking at one point (every optical axis through that point: object photogrammetry's degenerate
  layout); a copy with barrel distortion; a long-focal ring.
- :func:`facade` (``facade``, ``facade-crop``, ``facade-barrel``, ``facade-barrel-crop``): one large wall with
  shallow relief seen from a line of cameras (plane-dominated scene); its top-left crop (principal point far
  off-centre); a copy with barrel distortion; the top-left crop of that copy (distortion centre off-centre).
- :func:`forward` (``forward``, ``forward-barrel``): forward motion along a street (KITTI-like wide images, one
  gentle turn); a copy through a lens with barrel distortion.
- :func:`courtyard` (``courtyard``, ``courtyard-crop``): four walls seen from inside with general motion.
- :func:`distorted_photos` (``NAME-barrel``, ``NAME-pincushion``, ``NAME-barrel-strong``): real photographs
  (Strecha, DTU) re-rendered with radial distortion; :func:`lens_range_photos` (``NAME-barrel-mild``,
  ``NAME-barrel-wide``): the same beyond that range, a barely visible lens and a wide angle.

Rendering (:func:`render_view`) is exact pinhole projection of textured planar rectangles: each rectangle is
warped into the (supersampled) image with its own homography ``K [R u, R v, R o + t]``, a per-pixel depth test
(depth of the ray/plane intersection) decides visibility, and the supersampled image is reduced with area
averaging. Pixel convention of the synthetic scenes: COLMAP's (the centre of pixel (col, row) is at
(col + 0.5, row + 0.5)). The distorted photographs keep the convention of their source K.txt (treated as
integer pixel centres, as :func:`evaluation.crop_K` does for its 2x downscale).

Distortion (:func:`distort_normalized` / :func:`undistort_normalized`): COLMAP's RADIAL model on
focal-normalised coordinates ``x_u = K^-1 [u, v, 1]``: ``x_d = x_u (1 + k1 r^2 + k2 r^4)``, ``r^2 = |x_u|^2``.
A distorted image samples, for each output pixel, the undistorted image at the undistorted position (radial
Newton inversion) with bicubic ``cv2.remap``.

Every random generator is seeded; output is deterministic for given parameters.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from ..errors import ScrewcalError

__all__ = [
    "Rect",
    "Camera",
    "look_at",
    "make_texture",
    "box_rects",
    "render_view",
    "distort_normalized",
    "undistort_normalized",
    "distort_pixels",
    "undistort_pixels",
    "distortion_maps",
    "distort_image",
    "SceneVariant",
    "write_scene",
    "orbit",
    "facade",
    "forward",
    "courtyard",
    "distorted_photos",
    "FAMILIES",
    "ALL_SCENES",
    "make_scene",
    "make_all",
    "DEFAULT_OUT",
]

DEFAULT_OUT = Path("/work/bench_scenes")

# ---------------------------------------------------------------------------------------------
# Geometry primitives
# ---------------------------------------------------------------------------------------------


@dataclass
class Rect:
    """A textured planar rectangle: points ``origin + s * axis_u + t * axis_v``, ``s, t`` in [0, 1].

    ``texture`` (H x W x 3 uint8, BGR): column index runs along ``axis_u``, row index along ``axis_v``; texel
    (a, b) covers the point at ``s = (a + 0.5) / W``, ``t = (b + 0.5) / H``. ``alpha`` (H x W uint8, optional):
    texels with alpha < 128 are holes.
    """

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    texture: np.ndarray
    alpha: Optional[np.ndarray] = None
    name: str = ""
    _mips: Dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, float)
        self.axis_u = np.asarray(self.axis_u, float)
        self.axis_v = np.asarray(self.axis_v, float)
        n = np.cross(self.axis_u, self.axis_v)
        if np.linalg.norm(n) < 1e-12:
            raise ScrewcalError(f"rectangle {self.name!r} is degenerate")
        if self.texture.ndim != 3 or self.texture.shape[2] != 3 or self.texture.dtype != np.uint8:
            raise ScrewcalError(f"rectangle {self.name!r}: texture must be H x W x 3 uint8")

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.axis_u, self.axis_v)
        return n / np.linalg.norm(n)

    @property
    def corners(self) -> np.ndarray:
        o, u, v = self.origin, self.axis_u, self.axis_v
        return np.stack([o, o + u, o + u + v, o + v])

    def point(self, s: float, t: float) -> np.ndarray:
        return self.origin + s * self.axis_u + t * self.axis_v

    def rgba(self, level: int) -> np.ndarray:
        """BGRA texture at mip level ``level`` (each level halves the size)."""
        if level not in self._mips:
            a = self.alpha if self.alpha is not None else np.full(self.texture.shape[:2], 255, np.uint8)
            img = np.dstack([self.texture, a])
            for _ in range(level):
                if min(img.shape[:2]) < 8:
                    break
                img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
            self._mips[level] = img
        return self._mips[level]


@dataclass
class Camera:
    """Pinhole camera: ``x ~ K (R X + t)`` with ``R`` = cam_from_world rotation, ``t = -R C``."""

    K: np.ndarray
    R: np.ndarray
    C: np.ndarray
    size: Tuple[int, int]

    @property
    def t(self) -> np.ndarray:
        return -self.R @ self.C

    @property
    def world_from_cam(self) -> np.ndarray:
        return self.R.T

    @property
    def axis(self) -> np.ndarray:
        """Optical axis direction in world coordinates."""
        return self.R[2]

    def project(self, X: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (n, 2) and depths (n,) of world points (n, 3) (COLMAP pixel convention)."""
        X = np.atleast_2d(np.asarray(X, float))
        Xc = X @ self.R.T + self.t
        x = Xc @ self.K.T
        return x[:, :2] / x[:, 2:3], Xc[:, 2]


def look_at(C: Sequence[float], target: Sequence[float], roll_deg: float = 0.0,
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """cam_from_world rotation of a camera at ``C`` whose optical axis passes through ``target``.

    Camera axes: x right, y down, z forward (``up`` is world up); ``roll_deg`` rotates about the optical axis,
    which keeps the axis through ``target``.
    """
    C, target, up = (np.asarray(v, float) for v in (C, target, up))
    f = target - C
    f /= np.linalg.norm(f)
    right = np.cross(f, up)
    if np.linalg.norm(right) < 1e-9:
        raise ScrewcalError("look_at: viewing direction parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    R = np.stack([right, down, f])
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R


def _rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _intrinsics(size: Tuple[int, int], focal: float, pp_offset: Sequence[float]) -> np.ndarray:
    w, h = size
    return np.array([[focal, 0.0, w / 2.0 + pp_offset[0]], [0.0, focal, h / 2.0 + pp_offset[1]], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Textures
# ---------------------------------------------------------------------------------------------


def make_texture(width: int, height: int, seed: int | Sequence[int], tint: Sequence[float] = (1.0, 1.0, 1.0),
                 contrast: float = 1.0) -> np.ndarray:
    """Rich non-repeating texture (BGR uint8, height x width), the recipe of ``demo_scene``'s textures.

    Multi-scale coloured noise plus random discs, triangles and small dark/bright dots (densities per texel
    area as in ``demo_scene``), tinted by ``tint``. Deterministic for ``seed``.
    """
    width, height = int(width), int(height)
    if width < 4 or height < 4:
        raise ScrewcalError(f"texture size must be at least 4x4, got {width}x{height}")
    rng = np.random.default_rng(seed)
    tint = np.asarray(tint, np.float32)
    img = np.zeros((height, width, 3), np.float32)
    for cell, weight in ((3, 0.35), (8, 0.6), (20, 0.8), (48, 0.9), (128, 0.7)):
        nx, ny = max(2, width // cell + 3), max(2, height // cell + 3)
        layer = rng.standard_normal((ny, nx, 1)).astype(np.float32) + 0.45 * rng.standard_normal((ny, nx, 3)).astype(np.float32)
        big = cv2.resize(layer, (nx * cell, ny * cell), interpolation=cv2.INTER_CUBIC)
        img += weight * big[cell: cell + height, cell: cell + width]
    img = 128.0 + 32.0 * contrast * img / max(float(img.std()), 1e-6)
    img = np.ascontiguousarray(np.clip(img * tint[None, None, :], 0, 255).astype(np.uint8))
    area = width * height / 1024.0**2
    n_discs = int(round(420 * area))
    radii = np.exp(rng.uniform(np.log(3.0), np.log(40.0), n_discs))
    centres = rng.uniform(0, 1, (n_discs, 2)) * (width, height)
    grey = rng.uniform(15, 240, (n_discs, 1)) * tint[None, :]
    colours = np.clip(0.55 * grey + 0.45 * rng.integers(0, 256, (n_discs, 3)), 0, 255)
    for i in np.argsort(-radii):
        cv2.circle(img, (int(centres[i, 0] * 16), int(centres[i, 1] * 16)), int(radii[i] * 16),
                   tuple(int(v) for v in colours[i]), -1, cv2.LINE_AA, 4)
    n_tri = int(round(120 * area))
    c0 = rng.uniform(0, 1, (n_tri, 2)) * (width, height)
    offs = rng.uniform(-30, 30, (n_tri, 3, 2))
    tri_grey = rng.uniform(15, 240, n_tri)
    tri_col = rng.integers(0, 256, (n_tri, 3))
    for i in range(n_tri):
        pts = ((c0[i] + offs[i]) * 16).astype(np.int32).reshape(-1, 1, 2)
        c = np.clip(0.6 * tri_grey[i] * tint + 0.4 * tri_col[i], 0, 255)
        cv2.fillPoly(img, [pts], tuple(int(v) for v in c), cv2.LINE_AA, 4)
    n_dots = int(round(1500 * area))
    dots = rng.uniform(0, 1, (n_dots, 2)) * (width, height)
    dark = rng.random(n_dots) < 0.5
    rad = rng.uniform(1.2, 2.5, n_dots)
    for (x, y), dk, r in zip(dots, dark, rad):
        v = (20, 20, 20) if dk else (235, 235, 235)
        cv2.circle(img, (int(x * 16), int(y * 16)), int(r * 16), v, -1, cv2.LINE_AA, 4)
    return img


class _TextureFactory:
    """Textures at a fixed density (texels per metre), each with its own seed."""

    def __init__(self, seed: int, px_per_m: float, max_side: int = 8192):
        self.seed, self.px_per_m, self.max_side, self.count = int(seed), float(px_per_m), max_side, 0

    def __call__(self, w_m: float, h_m: float, tint: Sequence[float], contrast: float = 1.0) -> np.ndarray:
        self.count += 1
        tw = int(np.clip(round(w_m * self.px_per_m), 4, self.max_side))
        th = int(np.clip(round(h_m * self.px_per_m), 4, self.max_side))
        return make_texture(tw, th, (self.seed, 104729, self.count), tint, contrast)


def box_rects(lo: Sequence[float], hi: Sequence[float], tex: Callable, tints: Sequence[Sequence[float]],
              yaw_deg: float = 0.0, faces: str = "xXyYZ", name: str = "box") -> List[Rect]:
    """Faces of an axis-aligned box [lo, hi] (rotated by ``yaw_deg`` about its vertical centre line).

    ``faces``: any of x (-x face), X (+x), y, Y, z (bottom), Z (top). ``tex(w_m, h_m, tint)`` makes textures.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = (lo + hi) / 2.0
    Rz = _rot_z(yaw_deg)
    d = hi - lo
    ex, ey, ez = np.eye(3)
    specs = {
        "x": (np.array([lo[0], hi[1], lo[2]]), -d[1] * ey, d[2] * ez),
        "X": (np.array([hi[0], lo[1], lo[2]]), d[1] * ey, d[2] * ez),
        "y": (np.array([lo[0], lo[1], lo[2]]), d[0] * ex, d[2] * ez),
        "Y": (np.array([hi[0], hi[1], lo[2]]), -d[0] * ex, d[2] * ez),
        "z": (np.array([lo[0], lo[1], lo[2]]), d[1] * ey, d[0] * ex),
        "Z": (np.array([lo[0], lo[1], hi[2]]), d[0] * ex, d[1] * ey),
    }
    out = []
    for k, f in enumerate(faces):
        o, u, v = specs[f]
        o = c + Rz @ (o - c)
        u, v = Rz @ u, Rz @ v
        out.append(Rect(o, u, v, tex(np.linalg.norm(u), np.linalg.norm(v), tints[k % len(tints)]), name=f"{name}.{f}"))
    return out


# ---------------------------------------------------------------------------------------------
# Renderer
# ---------------------------------------------------------------------------------------------


def _background(w: int, h: int, top=(205, 180, 150), bottom=(150, 150, 150)) -> np.ndarray:
    y = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None]
    img = (1 - y) * np.asarray(top, np.float32) + y * np.asarray(bottom, np.float32)
    return np.ascontiguousarray(np.broadcast_to(img, (h, w, 3)).astype(np.uint8))


def _clip_near(P: np.ndarray, znear: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a polygon (n, 3) in camera coordinates against z >= znear."""
    out = []
    n = len(P)
    for i in range(n):
        a, b = P[i], P[(i + 1) % n]
        ina, inb = a[2] >= znear, b[2] >= znear
        if ina:
            out.append(a)
        if ina != inb:
            s = (znear - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def render_view(rects: Sequence[Rect], cam: Camera, supersample: int = 2, background: np.ndarray | None = None,
                return_coverage: bool = False):
    """Render ``rects`` seen by ``cam`` (BGR uint8 image of ``cam.size``), COLMAP pixel convention.

    With ``return_coverage`` also returns the boolean mask (image size, pixel centres) of pixels that show no
    rectangle (background).
    """
    ss = int(supersample)
    w, h = cam.size
    W, H = w * ss, h * ss
    K, R, t = cam.K, cam.R, cam.t
    Kinv = np.linalg.inv(K)
    # COLMAP pixel coordinate u -> supersampled array coordinate ss * u - 0.5
    to_array = np.array([[ss, 0.0, -0.5], [0.0, ss, -0.5], [0.0, 0.0, 1.0]])
    if background is None:
        out = _background(W, H)
    else:
        out = cv2.resize(background, (W, H), interpolation=cv2.INTER_LINEAR)
    best = np.full((H, W), np.inf, np.float32)
    us = ((np.arange(W, dtype=np.float64) + 0.5) / ss)
    vs = ((np.arange(H, dtype=np.float64) + 0.5) / ss)
    znear = 1e-3
    for rect in rects:
        Pc = rect.corners @ R.T + t
        poly = _clip_near(Pc, znear)
        if len(poly) < 3:
            continue
        q = poly @ (to_array @ K).T
        q = q[:, :2] / q[:, 2:3]
        x0, y0 = np.floor(q.min(axis=0)).astype(np.int64) - 2
        x1, y1 = np.ceil(q.max(axis=0)).astype(np.int64) + 3
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 <= x0 or y1 <= y0:
            continue
        # mip level: texels per array pixel (area ratio over the near-clipped projected polygon)
        area = 0.5 * abs(np.dot(q[:, 0], np.roll(q[:, 1], -1)) - np.dot(q[:, 1], np.roll(q[:, 0], -1)))
        th, tw = rect.texture.shape[:2]
        ratio = th * tw / max(area, 1e-9)
        level = int(max(0, np.floor(0.5 * np.log2(max(ratio, 1e-12))) - 1)) if ratio > 16 else 0
        level = min(level, 10)
        tex = rect.rgba(level)
        th, tw = tex.shape[:2]
        o = rect.origin + 0.5 * rect.axis_u / tw + 0.5 * rect.axis_v / th
        M = np.column_stack([R @ rect.axis_u / tw, R @ rect.axis_v / th, R @ o + t])
        Hm = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ to_array @ K @ M
        warped = cv2.warpPerspective(tex, Hm, (int(x1 - x0), int(y1 - y0)), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
        n_c = R @ rect.normal
        d_c = -rect.normal @ rect.origin - n_c @ t
        a, b, c = n_c @ Kinv
        denom = (a * us[None, x0:x1] + b * vs[y0:y1, None] + c).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.float32(-d_c) / denom
        sub_best = best[y0:y1, x0:x1]
        vis = (warped[..., 3] >= 128) & (depth > 0) & (depth < sub_best)
        sub_best[vis] = depth[vis]
        out[y0:y1, x0:x1][vis] = warped[..., :3][vis]
    image = cv2.resize(out, (w, h), interpolation=cv2.INTER_AREA) if ss > 1 else out
    if return_coverage:
        return image, ~np.isfinite(best[ss // 2:: ss, ss // 2:: ss])
    return image


# ---------------------------------------------------------------------------------------------
# Radial distortion (COLMAP RADIAL on focal-normalised coordinates)
# ---------------------------------------------------------------------------------------------


def distort_normalized(xu: np.ndarray, k1: float, k2: float = 0.0) -> np.ndarray:
    """``x_d = x_u (1 + k1 r^2 + k2 r^4)``, ``r^2 = |x_u|^2``; ``xu`` is (..., 2)."""
    xu = np.asarray(xu, float)
    r2 = np.sum(xu * xu, axis=-1, keepdims=True)
    return xu * (1.0 + k1 * r2 + k2 * r2 * r2)


def undistort_normalized(xd: np.ndarray, k1: float, k2: float = 0.0, iterations: int = 30) -> np.ndarray:
    """Inverse of :func:`distort_normalized` by Newton's method on the radius (exact to ~1e-15).

    Raises if the distortion is not monotonic (``d r_d / d r_u <= 0``) at a solution.
    """
    xd = np.asarray(xd, float)
    rd = np.sqrt(np.sum(xd * xd, axis=-1, keepdims=True))
    ru = rd.copy()
    for _ in range(int(iterations)):
        r2 = ru * ru
        f = ru * (1.0 + k1 * r2 + k2 * r2 * r2) - rd
        df = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        if np.any(df <= 0):
            raise ScrewcalError("radial distortion is not invertible over this image (d r_d / d r_u <= 0)")
        step = f / df
        ru = ru - step
        if np.max(np.abs(step)) < 1e-15:
            break
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(rd > 0, ru / rd, 1.0)
    return xd * scale


def _to_norm(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    uv = np.asarray(uv, float)
    h = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
    x = h @ np.linalg.inv(K).T
    return x[..., :2] / x[..., 2:3]


def _to_pix(x: np.ndarray, K: np.ndarray) -> np.ndarray:
    h = np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1) @ np.asarray(K, float).T
    return h[..., :2] / h[..., 2:3]


def distort_pixels(uv: np.ndarray, K: np.ndarray, k1: float, k2: float = 0.0) -> np.ndarray:
    """Undistorted pixel coordinates (..., 2) -> distorted pixel coordinates (same K)."""
    return _to_pix(distort_normalized(_to_norm(uv, K), k1, k2), K)


def undistort_pixels(uv: np.ndarray, K: np.ndarray, k1: float, k2: float = 0.0) -> np.ndarray:
    """Distorted pixel coordinates (..., 2) -> undistorted pixel coordinates (same K)."""
    return _to_pix(undistort_normalized(_to_norm(uv, K), k1, k2), K)


def distortion_maps(K: np.ndarray, size: Tuple[int, int], k1: float, k2: float = 0.0, pixel_offset: float = 0.5,
                    src_offset: Tuple[float, float] = (0.0, 0.0)) -> Tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps: for each output (distorted) pixel, the source (undistorted image) array position.

    ``pixel_offset``: pixel coordinate of array index 0 (0.5 for COLMAP's convention, 0 for integer pixel
    centres). ``src_offset``: array position of pixel (0, 0)'s origin in the source image (for a source
    rendered with a margin).
    """
    w, h = size
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([cols + pixel_offset, rows + pixel_offset], axis=-1)
    uu = undistort_pixels(uv, K, k1, k2)
    mx = (uu[..., 0] - pixel_offset + src_offset[0]).astype(np.float32)
    my = (uu[..., 1] - pixel_offset + src_offset[1]).astype(np.float32)
    return mx, my


def distort_image(img: np.ndarray, K: np.ndarray, k1: float, k2: float = 0.0, pixel_offset: float = 0.5,
                  src_offset: Tuple[float, float] = (0.0, 0.0), out_size: Tuple[int, int] | None = None,
                  maps: Tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Re-render an undistorted image with RADIAL distortion (k1, k2): bicubic remap, black outside."""
    if out_size is None:
        out_size = (img.shape[1], img.shape[0])
    if maps is None:
        maps = distortion_maps(K, out_size, k1, k2, pixel_offset, src_offset)
    return cv2.remap(img, maps[0], maps[1], interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(0, 0, 0))


def _margin_for(K: np.ndarray, size: Tuple[int, int], k1: float, k2: float) -> Tuple[int, int]:
    """Pixels the undistorted source must extend beyond the image on each side to fill a distorted image."""
    w, h = size
    border = np.concatenate([
        np.stack([np.linspace(0, w, 200), np.zeros(200)], 1), np.stack([np.linspace(0, w, 200), np.full(200, h)], 1),
        np.stack([np.zeros(200), np.linspace(0, h, 200)], 1), np.stack([np.full(200, w), np.linspace(0, h, 200)], 1)])
    uu = undistort_pixels(border, K, k1, k2)
    mx = max(0.0, -uu[:, 0].min(), uu[:, 0].max() - w)
    my = max(0.0, -uu[:, 1].min(), uu[:, 1].max() - h)
    return int(np.ceil(mx)) + 4, int(np.ceil(my)) + 4


# ---------------------------------------------------------------------------------------------
# Writing scenes
# ---------------------------------------------------------------------------------------------


def _fmt(v: float) -> str:
    return f"{float(v):.12g}"


def _camera_text(K: np.ndarray, R_world_from_cam: np.ndarray, C: np.ndarray, size: Tuple[int, int],
                 dist: Tuple[float, float] | None) -> str:
    k1, k2 = dist if dist is not None else (0.0, 0.0)
    lines = [" ".join(_fmt(v) for v in row) for row in K]
    lines.append(f"{_fmt(k1)} {_fmt(k2)} 0")
    lines += [" ".join(_fmt(v) for v in row) for row in R_world_from_cam]
    lines.append(" ".join(_fmt(v) for v in C))
    lines.append(f"{int(size[0])} {int(size[1])}")
    return "\n".join(lines) + "\n"


class _SceneWriter:
    """Writes one scene folder incrementally (images + gt)."""

    def __init__(self, root: Path, name: str, K: np.ndarray, size: Tuple[int, int],
                 dist: Tuple[float, float] | None, readme: str, jpeg_quality: int = 95):
        self.dir = Path(root) / name
        if self.dir.exists():
            shutil.rmtree(self.dir)
        (self.dir / "images").mkdir(parents=True)
        (self.dir / "gt" / "cameras").mkdir(parents=True)
        self.name, self.K, self.size, self.dist, self.q = name, np.asarray(K, float), tuple(size), dist, jpeg_quality
        (self.dir / "gt" / "K.txt").write_text("\n".join(" ".join(_fmt(v) for v in row) for row in self.K) + "\n")
        if dist is None or (dist[0] == 0 and dist[1] == 0):
            (self.dir / "gt" / "distortion.txt").write_text("NONE\n")
        else:
            (self.dir / "gt" / "distortion.txt").write_text(f"RADIAL {_fmt(dist[0])} {_fmt(dist[1])}\n")
        (self.dir / "gt" / "README.txt").write_text(" ".join(readme.split()) + "\n")
        self.n = 0
        self.t0 = time.perf_counter()

    def add(self, image_name: str, image: np.ndarray, R_world_from_cam: np.ndarray, C: np.ndarray) -> None:
        if (image.shape[1], image.shape[0]) != self.size:
            raise ScrewcalError(f"{self.name}/{image_name}: image {image.shape[1]}x{image.shape[0]} != {self.size}")
        path = self.dir / "images" / image_name
        params = [cv2.IMWRITE_JPEG_QUALITY, self.q] if path.suffix.lower() in (".jpg", ".jpeg") else []
        if not cv2.imwrite(str(path), image, params):
            raise ScrewcalError(f"cannot write {path}")
        (self.dir / "gt" / "cameras" / f"{image_name}.camera").write_text(
            _camera_text(self.K, R_world_from_cam, C, self.size, self.dist))
        self.n += 1

    def info(self, extra_seconds: float = 0.0) -> dict:
        K = self.K
        return {
            "name": self.name, "dir": str(self.dir), "images": self.n, "size": self.size,
            "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
            "distortion": "NONE" if not self.dist or self.dist == (0.0, 0.0) else f"RADIAL {self.dist[0]:g} {self.dist[1]:g}",
        }


@dataclass
class SceneVariant:
    """An output scene derived from the rendering of a synthetic scene."""

    name: str
    readme: str
    crop: Tuple[int, int] | None = None  # top-left crop (w, h)
    dist: Tuple[float, float] | None = None


def write_scene(out_root: str | os.PathLike, rects: Sequence[Rect], cameras: Sequence[Camera], variants: Sequence[SceneVariant],
                supersample: int = 2, image_names: Sequence[str] | None = None, ext: str = ".jpg",
                jpeg_quality: int = 95, verbose: bool = False) -> List[dict]:
    """Render every camera once (with a margin when a distorted variant needs one) and write each variant."""
    root = Path(out_root)
    root.mkdir(parents=True, exist_ok=True)
    K = cameras[0].K
    size = cameras[0].size
    for cam in cameras:
        if not np.allclose(cam.K, K) or tuple(cam.size) != tuple(size):
            raise ScrewcalError("write_scene: all cameras must share K and size")
    w, h = size
    mx = my = 0
    for v in variants:
        if v.dist is not None:
            a, b = _margin_for(K, size, *v.dist)
            mx, my = max(mx, a), max(my, b)
    K_big = K.copy()
    K_big[0, 2] += mx
    K_big[1, 2] += my
    names = list(image_names) if image_names is not None else [f"{i:04d}{ext}" for i in range(len(cameras))]
    writers = []
    for v in variants:
        vsize = v.crop if v.crop is not None else size
        writers.append(_SceneWriter(root, v.name, K, vsize, v.dist, v.readme, jpeg_quality))
    maps = {}
    t_render = 0.0
    uncovered = []
    t0 = time.perf_counter()
    for i, cam in enumerate(cameras):
        tr = time.perf_counter()
        big_cam = Camera(K_big, cam.R, cam.C, (w + 2 * mx, h + 2 * my))
        big, unc = render_view(rects, big_cam, supersample, return_coverage=True)
        t_render += time.perf_counter() - tr
        full = big[my: my + h, mx: mx + w]
        unc = float(np.mean(unc[my: my + h, mx: mx + w]))
        uncovered.append(unc)
        for v, wr in zip(variants, writers):
            if v.dist is not None:
                if v.name not in maps:
                    maps[v.name] = distortion_maps(K, size, v.dist[0], v.dist[1], 0.5, (mx, my))
                img = distort_image(big, K, *v.dist, maps=maps[v.name])
            else:
                img = full
            if v.crop is not None:
                img = img[: v.crop[1], : v.crop[0]]
            wr.add(names[i], np.ascontiguousarray(img), cam.R.T, cam.C)
        if verbose:
            print(f"  view {i + 1}/{len(cameras)} rendered in {time.perf_counter() - tr:.1f}s "
                  f"(background {100 * unc:.1f}% of the image)", flush=True)
    total = time.perf_counter() - t0
    infos = []
    for wr in writers:
        d = wr.info()
        d["seconds"] = total
        d["background_fraction_max"] = max(uncovered)
        infos.append(d)
    return infos


def _plain_and_barrel(name: str, readme: str, barrel_k1: float | None, what: str, families: str) -> List[SceneVariant]:
    """The scene ``name`` as rendered, and with ``barrel_k1`` its ``NAME-barrel`` variant (:func:`_barrel_variant`)."""
    variants = [SceneVariant(name, readme)]
    if barrel_k1 is not None:
        variants.append(_barrel_variant(f"{name}-barrel", what, barrel_k1, families, readme))
    return variants


def _barrel_variant(name: str, what: str, k1: float, families: str, readme: str) -> SceneVariant:
    """The ``NAME-barrel`` variant of a synthetic scene: RADIAL k1, k2 = 0, resampled from a margin render."""
    return SceneVariant(name, (
        f"{what} rendered with barrel distortion, COLMAP RADIAL k1 = {k1:g}, k2 = 0 on focal-normalised coordinates "
        f"(x_d = x_u (1 + k1 r^2 + k2 r^4)), resampled as facade-barrel. Failure families {families}. " + readme),
        dist=(float(k1), 0.0))


# ---------------------------------------------------------------------------------------------
# Families
# ---------------------------------------------------------------------------------------------


def orbit(out_root: str | os.PathLike = DEFAULT_OUT, *, name: str = "orbit", n_views: int = 16,
          image_size: Tuple[int, int] = (640, 480), focal_factor: float = 2.4,
          pp_offset: Tuple[float, float] = (12.0, -9.0), elevation_deg: float = 25.0,
          elevation_jitter_deg: float = 1.5, azimuth_jitter_deg: float = 2.0, distance_jitter: float = 0.03,
          roll_jitter_deg: float = 3.0, object_fill: float = 0.6, barrel_k1: float | None = -0.08, seed: int = 0,
          supersample: int = 2, texture_px_per_m: float | None = None, verbose: bool = False) -> List[dict]:
    """Boxes on a textured ground; ``n_views`` cameras on a horizontal ring, every optical axis through one point.

    The ring radius makes the object (~1.9 m across) fill ``object_fill`` of the image width at focal length
    ``focal_factor * w``. Azimuths are evenly spaced (jittered), elevations ``elevation_deg`` +- jitter. With
    ``barrel_k1``, also ``NAME-barrel`` (COLMAP RADIAL k1, k2 = 0: an object capture through a distorting lens,
    the everyday case of turntable and ring photogrammetry with a consumer camera).
    """
    w, h = image_size
    f = focal_factor * w
    K = _intrinsics(image_size, f, pp_offset)
    rng = np.random.default_rng([seed, 1])
    dens = texture_px_per_m or 1.2 * object_fill * w / 1.9  # ~1.2x the image density at the object
    tex = _TextureFactory(seed * 1000 + 11, dens)
    tex_ground = _TextureFactory(seed * 1000 + 12, dens * 0.8, max_side=4096)
    rects: List[Rect] = []
    g = 20.0
    n_tiles = 5
    step = g / n_tiles
    for i in range(n_tiles):
        for j in range(n_tiles):
            x0, y0 = -g / 2 + i * step, -g / 2 + j * step
            rects.append(Rect([x0, y0, 0.0], [step, 0, 0], [0, step, 0],
                              tex_ground(step, step, (0.75, 0.95, 1.05)), name=f"ground{i}{j}"))
    rects += box_rects([-0.6, -0.4, 0.0], [0.6, 0.4, 1.1], tex, [(1.0, 0.8, 0.6), (0.6, 0.85, 1.0), (0.7, 1.0, 0.7),
                       (1.0, 0.7, 0.9), (0.9, 0.9, 0.9)], yaw_deg=0.0, faces="xXyYZ", name="main")
    rects += box_rects([0.75, 0.25, 0.0], [1.25, 0.75, 0.6], tex, [(0.6, 0.7, 1.0), (1.0, 0.95, 0.6)],
                       yaw_deg=25.0, faces="xXyYZ", name="small1")
    rects += box_rects([-1.1, -0.95, 0.0], [-0.6, -0.45, 0.45], tex, [(0.8, 1.0, 0.8), (1.0, 0.75, 0.75)],
                       yaw_deg=-15.0, faces="xXyYZ", name="small2")
    target = np.array([0.05, 0.0, 0.5])
    radius = f * 1.9 / (object_fill * w)
    az = np.radians(np.arange(n_views) * 360.0 / n_views + rng.uniform(-azimuth_jitter_deg, azimuth_jitter_deg, n_views))
    el = np.radians(elevation_deg + rng.uniform(-elevation_jitter_deg, elevation_jitter_deg, n_views))
    dist = radius * (1.0 + rng.uniform(-distance_jitter, distance_jitter, n_views))
    roll = rng.uniform(-roll_jitter_deg, roll_jitter_deg, n_views)
    cams = []
    for i in range(n_views):
        C = target + dist[i] * np.array([np.cos(el[i]) * np.cos(az[i]), np.cos(el[i]) * np.sin(az[i]), np.sin(el[i])])
        cams.append(Camera(K, look_at(C, target, roll[i]), C, image_size))
    readme = (f"Synthetic object capture '{name}': three textured boxes (the largest 1.2 x 0.8 x 1.1 m) on a textured "
              f"20 x 20 m ground plane, {n_views} views {w}x{h} on a horizontal ring of radius ~{radius:.1f} m "
              f"(elevation {elevation_deg:g} +- {elevation_jitter_deg:g} deg, azimuths evenly spaced) all looking at "
              f"the point {tuple(float(v) for v in target)}: every optical axis passes through that one point, the "
              f"degenerate layout of object photogrammetry (the focal length is not determined by the fundamental "
              f"matrices; failure family 'orbit / common optical-axis point'). Pinhole, fx = fy = {f:g} px "
              f"({focal_factor:g} w), principal point offset {pp_offset} px from the image centre, no skew, no "
              f"distortion. Exact rendering of textured planes (per-plane homographies, depth test, "
              f"{supersample}x supersampling); COLMAP pixel convention (pixel centres at +0.5); world units metres; "
              f"seed {seed}. Generated by colmap_screwcal.research.scenes.orbit.")
    variants = _plain_and_barrel(name, readme, barrel_k1, f"The synthetic ring capture '{name}'",
                                 "'orbit / common optical-axis point' and 'lens distortion' together (the focal "
                                 "length is not determined by the F's, the distortion is)")
    return write_scene(out_root, rects, cams, variants, supersample, verbose=verbose)


def facade(out_root: str | os.PathLike = DEFAULT_OUT, *, name: str = "facade", n_views: int = 10,
           image_size: Tuple[int, int] = (3072, 2048), focal_factor: float = 1.1,
           pp_offset: Tuple[float, float] = (9.0, -6.0), distance_range: Tuple[float, float] = (15.0, 21.0),
           x_range: Tuple[float, float] = (-8.0, 8.0), yaw_max_deg: float = 12.0, pitch_max_deg: float = 6.0,
           roll_max_deg: float = 4.0, relief_depth: float = 0.45, crop: bool = True,
           barrel_k1: float | None = -0.08, seed: int = 0, supersample: int = 2,
           texture_px_per_m: float | None = None, verbose: bool = False) -> List[dict]:
    """A 50 x 18 m wall with shallow relief (pilasters, window recesses, cornice) and a ground plane.

    Cameras on the line y = -d, x in ``x_range``, at distances in ``distance_range`` (varying), height ~6 m,
    each turned by up to ``yaw_max_deg`` / ``pitch_max_deg`` / ``roll_max_deg``. Relief depth
    ``relief_depth`` m (~2-3 % of the viewing distance). Also writes ``NAME-crop`` (top-left 2/3 w x 3/4 h,
    same K) and ``NAME-barrel`` (RADIAL k1 = ``barrel_k1``) when asked, and with both ``NAME-barrel-crop``
    (the top-left crop of the distorted images: the distortion centre far off the image centre).
    """
    w, h = image_size
    f = focal_factor * w
    K = _intrinsics(image_size, f, pp_offset)
    rng = np.random.default_rng([seed, 2])
    # texture density ~ image density at the nearest distance at COLMAP's max_image_size 1600
    dens = texture_px_per_m or min(w, 1600) * focal_factor / distance_range[0] * 1.1
    tex = _TextureFactory(seed * 1000 + 21, dens)
    W, Hh = 50.0, 18.0
    x_lo = -W / 2
    # window recesses: 3 rows x 10 columns, 1.4 x 2.0 m, recess depth relief_depth * 0.8
    win_w, win_h, rec = 1.4, 2.0, relief_depth * 0.8
    wall_tex = tex(W, Hh, (0.85, 0.95, 1.05))
    th, tw = wall_tex.shape[:2]
    alpha = np.full((th, tw), 255, np.uint8)
    rects: List[Rect] = []
    tex_small = _TextureFactory(seed * 1000 + 22, dens)
    cols = [x_lo + 4.0 + 4.6 * k for k in range(10)]
    rows = [2.5, 7.0, 11.5]
    for zi, z0 in enumerate(rows):
        for xi, xw in enumerate(cols):
            xw += rng.uniform(-0.2, 0.2)
            # hole in the wall texture (texel columns along +x, rows along +z)
            a0, a1 = int(round((xw - x_lo) / W * tw)), int(round((xw + win_w - x_lo) / W * tw))
            b0, b1 = int(round(z0 / Hh * th)), int(round((z0 + win_h) / Hh * th))
            alpha[b0:b1, a0:a1] = 0
            xa, xb = x_lo + a0 / tw * W, x_lo + a1 / tw * W
            za, zb = b0 / th * Hh, b1 / th * Hh
            # back panel at y = +rec and the four reveals
            rects.append(Rect([xa, rec, za], [xb - xa, 0, 0], [0, 0, zb - za],
                              tex_small(xb - xa, zb - za, (1.1, 0.8, 0.6)), name=f"win{zi}{xi}"))
            rects.append(Rect([xa, 0, za], [0, rec, 0], [0, 0, zb - za], tex_small(rec, zb - za, (0.9, 0.9, 0.9)), name="rev"))
            rects.append(Rect([xb, 0, za], [0, rec, 0], [0, 0, zb - za], tex_small(rec, zb - za, (0.9, 0.9, 0.9)), name="rev"))
            rects.append(Rect([xa, 0, za], [xb - xa, 0, 0], [0, rec, 0], tex_small(xb - xa, rec, (0.8, 0.8, 0.9)), name="rev"))
            rects.append(Rect([xa, 0, zb], [xb - xa, 0, 0], [0, rec, 0], tex_small(xb - xa, rec, (0.8, 0.8, 0.9)), name="rev"))
    rects.append(Rect([x_lo, 0, 0], [W, 0, 0], [0, 0, Hh], wall_tex, alpha=alpha, name="wall"))
    # pilasters: boxes in front of the wall between window columns
    for k in range(11):
        xp = x_lo + 2.4 + 4.6 * k + rng.uniform(-0.1, 0.1)
        rects += box_rects([xp, -relief_depth, 0.0], [xp + 0.8, 0.0, 15.0], tex_small,
                           [(1.0, 0.9, 0.8), (0.85, 0.85, 0.95)], faces="xXyZ", name=f"pil{k}")
    # cornice
    rects += box_rects([x_lo, -relief_depth * 1.3, 15.0], [x_lo + W, 0.0, 16.0], tex_small,
                       [(0.8, 0.9, 1.0), (0.9, 0.8, 0.7), (1.0, 1.0, 0.9)], faces="yzZ", name="cornice")
    # ground in front of the facade
    tex_g = _TextureFactory(seed * 1000 + 23, dens * 0.5, max_side=8192)
    for k in range(4):
        rects.append(Rect([-35.0 + 17.5 * k, -40.0, 0.0], [17.5, 0, 0], [0, 40.0, 0],
                          tex_g(17.5, 40.0, (0.7, 0.8, 0.9)), name=f"ground{k}"))
    xs = np.linspace(x_range[0], x_range[1], n_views) + rng.uniform(-0.5, 0.5, n_views)
    ds = rng.uniform(distance_range[0], distance_range[1], n_views)
    ds[0], ds[-1] = distance_range[0], distance_range[1]
    rng.shuffle(ds)
    zs = 6.0 + rng.uniform(-1.0, 1.0, n_views)
    yaw = rng.uniform(-yaw_max_deg, yaw_max_deg, n_views)
    pitch = rng.uniform(-pitch_max_deg, pitch_max_deg, n_views) + 2.0
    roll = rng.uniform(-roll_max_deg, roll_max_deg, n_views)
    cams = []
    for i in range(n_views):
        C = np.array([xs[i], -ds[i], zs[i]])
        dirn = _rot_z(yaw[i]) @ np.array([0.0, np.cos(np.radians(pitch[i])), np.sin(np.radians(pitch[i]))])
        cams.append(Camera(K, look_at(C, C + dirn, roll[i]), C, image_size))
    common = (f"Pinhole, fx = fy = {f:g} px ({focal_factor:g} w), no skew; COLMAP pixel convention (pixel centres at "
              f"+0.5); world units metres; exact rendering of textured planes (per-plane homographies, depth test, "
              f"{supersample}x supersampling), seed {seed}; generated by colmap_screwcal.research.scenes.facade.")
    scene = (f"a 50 x 18 m textured wall with shallow relief (11 pilasters and a cornice {relief_depth:g} m proud of the "
             f"wall, 30 window recesses {rec:g} m deep, i.e. 2-3 % of the {distance_range[0]:g}-{distance_range[1]:g} m "
             f"viewing distance) above a textured ground, {n_views} views on a line parallel to the facade "
             f"(x {x_range[0]:g}..{x_range[1]:g} m) at varying distance, yaw up to {yaw_max_deg:g} deg, pitch up to "
             f"{pitch_max_deg:g}+2 deg, roll up to {roll_max_deg:g} deg")
    variants = [SceneVariant(name, (
        f"Synthetic plane-dominated scene '{name}': {scene}, images {w}x{h}, principal point {pp_offset} px from "
        f"the centre. Failure family 'planar / plane-dominated scene' (near-homography views: F is close to "
        f"degenerate and a plane-induced homography explains most matches). No distortion. " + common))]
    if crop:
        cw, ch = int(round(2 * w / 3)), int(round(3 * h / 4))
        variants.append(SceneVariant(f"{name}-crop", (
            f"Top-left crop ({cw}x{ch}, starting at pixel 0,0) of every image of the synthetic facade scene "
            f"'{name}': {scene}. The crop keeps K unchanged in pixels (cx = {K[0, 2]:g}, cy = {K[1, 2]:g}), so the "
            f"principal point is {K[0, 2] - cw / 2:+.0f}, {K[1, 2] - ch / 2:+.0f} px off the crop centre: failure "
            f"family 'plane-dominated scene + principal point far off-centre' (methods that fix the principal point "
            f"at the image centre fail). No distortion. " + common), crop=(cw, ch)))
    if barrel_k1 is not None:
        variants.append(SceneVariant(f"{name}-barrel", (
            f"The synthetic facade scene '{name}' ({scene}) rendered with barrel distortion, COLMAP RADIAL k1 = "
            f"{barrel_k1:g}, k2 = 0 on focal-normalised coordinates (x_d = x_u (1 + k1 r^2 + k2 r^4)); each image "
            f"was rendered undistorted on a canvas with a margin, then resampled (bicubic remap, radial Newton "
            f"inversion) so no border is black. Failure family 'lens distortion' (pinhole self-calibration biased "
            f"by radial distortion). " + common), dist=(float(barrel_k1), 0.0)))
        if crop:
            variants.append(SceneVariant(f"{name}-barrel-crop", (
                f"Top-left crop ({cw}x{ch}, starting at pixel 0,0) of every image of '{name}-barrel' (the synthetic "
                f"facade scene '{name}', {scene}, with barrel distortion, COLMAP RADIAL k1 = {barrel_k1:g}, k2 = 0 on "
                f"focal-normalised coordinates about the principal point). K is unchanged in pixels, so the principal "
                f"point, the centre of the distortion, is {K[0, 2] - cw / 2:+.0f}, {K[1, 2] - ch / 2:+.0f} px off the "
                f"crop centre: failure families 'lens distortion' and 'principal point far off-centre' together "
                f"(a distortion model centred at the image centre is the wrong model). " + common),
                crop=(cw, ch), dist=(float(barrel_k1), 0.0)))
    return write_scene(out_root, rects, cams, variants, supersample, verbose=verbose)


def forward(out_root: str | os.PathLike = DEFAULT_OUT, *, name: str = "forward", n_frames: int = 40,
            image_size: Tuple[int, int] = (1226, 370), focal_factor: float = 0.58,
            pp_offset: Tuple[float, float] = (-6.0, 3.0), step_m: float = 0.8, street_width: float = 12.0,
            turn_deg: float = 12.0, turn_frames: Tuple[int, int] | None = None, jitter_deg: float = 0.3,
            camera_height: float = 1.65, seed: int = 0, supersample: int = 3,
            texture_px_per_m: float = 100.0, barrel_k1: float | None = -0.08, only_barrel: bool = False,
            verbose: bool = False) -> List[dict]:
    """Forward motion along a street (two textured facades, textured road, end wall), one gentle turn.

    ``n_frames`` frames ``step_m`` apart along the heading; the heading turns by ``turn_deg`` (left) smoothly
    over ``turn_frames`` (default: the middle third). Small yaw/pitch/roll jitter (``jitter_deg``). With
    ``barrel_k1``, also ``NAME-barrel`` (COLMAP RADIAL k1, k2 = 0: a street drive through a distorting lens, e.g.
    a dash camera); ``only_barrel`` writes that variant alone.
    """
    w, h = image_size
    f = focal_factor * w
    K = _intrinsics(image_size, f, pp_offset)
    rng = np.random.default_rng([seed, 3])
    dens = texture_px_per_m * (w / 1226.0 if w < 1226 else 1.0)
    tex = _TextureFactory(seed * 1000 + 31, dens, max_side=4096)
    half = street_width / 2
    y_lo, y_hi, tile, wall_h = -10.0, 40.0 + n_frames * step_m * 1.5 + 30.0, 10.0, 16.0
    n_t = int(np.ceil((y_hi - y_lo) / tile))
    rects: List[Rect] = []
    tints_l = [(0.7, 0.9, 1.1), (0.9, 1.0, 0.8), (1.05, 0.85, 0.7)]
    for k in range(n_t):
        y0 = y_lo + k * tile
        rects.append(Rect([-half, y0 + tile, 0], [0, -tile, 0], [0, 0, wall_h], tex(tile, wall_h, tints_l[k % 3]), name=f"L{k}"))
        rects.append(Rect([half, y0, 0], [0, tile, 0], [0, 0, wall_h], tex(tile, wall_h, tints_l[(k + 1) % 3]), name=f"R{k}"))
        rects.append(Rect([-half, y0, 0], [street_width, 0, 0], [0, tile, 0],
                          tex(street_width, tile, (0.8, 0.8, 0.85), 0.8), name=f"road{k}"))
    y_end = y_lo + n_t * tile
    rects.append(Rect([-half, y_end, 0], [street_width, 0, 0], [0, 0, wall_h], tex(street_width, wall_h, (1.0, 0.9, 0.9)), name="end"))
    if turn_frames is None:
        turn_frames = (n_frames // 3, 2 * n_frames // 3)
    a, b = turn_frames
    s = np.clip((np.arange(n_frames) - a) / max(b - a, 1), 0, 1)
    heading = turn_deg * (0.5 - 0.5 * np.cos(np.pi * s))  # degrees, left (counter-clockwise about z)
    pos = np.zeros((n_frames, 3))
    pos[0] = [1.5 + rng.uniform(-0.1, 0.1), 0.0, camera_height]
    for i in range(1, n_frames):
        hd = np.radians(0.5 * (heading[i] + heading[i - 1]))
        pos[i] = pos[i - 1] + step_m * np.array([-np.sin(hd), np.cos(hd), 0.0])
    pos[:, 2] = camera_height + rng.uniform(-0.02, 0.02, n_frames)
    jy, jp, jr = (rng.uniform(-jitter_deg, jitter_deg, n_frames) for _ in range(3))
    cams = []
    for i in range(n_frames):
        yaw = np.radians(heading[i] + jy[i])
        pit = np.radians(jp[i])
        dirn = np.array([-np.sin(yaw) * np.cos(pit), np.cos(yaw) * np.cos(pit), np.sin(pit)])
        cams.append(Camera(K, look_at(pos[i], pos[i] + dirn, jr[i]), pos[i].copy(), image_size))
    readme = (f"Synthetic street '{name}' (KITTI-like): a {street_width:g} m wide street between two textured "
              f"{wall_h:g} m facades with a textured road and a textured end wall, {n_frames} frames {w}x{h} moving "
              f"forward {step_m:g} m per frame along the heading at {camera_height:g} m height, with one gentle "
              f"{turn_deg:g} deg left turn between frames {a} and {b} and +-{jitter_deg:g} deg orientation jitter. "
              f"Failure family 'forward motion' (translation along the optical axis: a critical motion for "
              f"self-calibration; epipoles near the principal point). Pinhole, fx = fy = {f:g} px ({focal_factor:g} w, "
              f"KITTI-like), principal point offset {pp_offset} px from the centre, no skew, no distortion. Exact "
              f"rendering of textured planes (per-plane homographies, depth test, {supersample}x supersampling); COLMAP "
              f"pixel convention; world units metres; seed {seed}; generated by colmap_screwcal.research.scenes.forward.")
    variants = [] if only_barrel else [SceneVariant(name, readme)]
    if barrel_k1 is not None:
        variants.append(_barrel_variant(f"{name}-barrel", f"The synthetic street '{name}'", barrel_k1,
                                        "'forward motion' and 'lens distortion' at once (radial distortion moves "
                                        "points along the epipolar lines, which run radially from the focus of "
                                        "expansion)", readme))
    if not variants:
        raise ScrewcalError("forward: only_barrel needs barrel_k1")
    return write_scene(out_root, rects, cams, variants, supersample, verbose=verbose)


def nadir(out_root: str | os.PathLike = DEFAULT_OUT, *, name: str = "nadir", strips: int = 2,
          per_strip: int = 7, image_size: Tuple[int, int] = (1600, 1200), focal_factor: float = 0.7,
          pp_offset: Tuple[float, float] = (7.0, -5.0), altitude: float = 60.0, spacing_m: float = 16.0,
          strip_spacing_m: float = 30.0, attitude_jitter_deg: float = 2.0, yaw_jitter_deg: float = 3.0,
          n_buildings: int = 14, building_height: Tuple[float, float] = (2.0, 8.0), seed: int = 0,
          supersample: int = 2, barrel_k1: float | None = -0.08, verbose: bool = False) -> List[dict]:
    """A drone survey: nadir views on a lawnmower grid over flat ground with low buildings.

    ``strips`` flight lines ``strip_spacing_m`` apart (alternate lines flown the opposite way, the camera turned
    with the aircraft), ``per_strip`` views ``spacing_m`` apart at ``altitude`` (± 1 m), every optical axis
    within ``attitude_jitter_deg`` of straight down and the heading within ``yaw_jitter_deg`` of the line's.
    The ground is flat and textured, with ``n_buildings`` boxes of ``building_height`` m (a few % of the
    altitude: the views are nearly related by homographies). Parallel optical axes and a translation in the
    image plane are a critical motion for self-calibration (the focal length is not determined by the F's).
    With ``barrel_k1`` also ``NAME-barrel`` (COLMAP RADIAL k1, k2 = 0: drone cameras are rarely undistorted).
    """
    w, h = image_size
    f = focal_factor * w
    K = _intrinsics(image_size, f, pp_offset)
    rng = np.random.default_rng([seed, 6])
    dens = f / altitude * 1.1  # texels per metre ~ the ground sampling of the images
    tex = _TextureFactory(seed * 1000 + 61, dens, max_side=4096)
    tex_b = _TextureFactory(seed * 1000 + 62, dens)
    half_x = (per_strip - 1) * spacing_m / 2 + w / f * altitude / 2 + 10.0
    half_y = (strips - 1) * strip_spacing_m / 2 + h / f * altitude / 2 + 10.0
    tile = 20.0
    nx, ny = int(np.ceil(2 * half_x / tile)), int(np.ceil(2 * half_y / tile))
    rects: List[Rect] = []
    tints = [(0.75, 0.95, 0.7), (0.9, 0.85, 0.7), (0.8, 0.8, 0.85), (0.7, 0.9, 0.8)]
    for i in range(nx):
        for j in range(ny):
            x0, y0 = -half_x + i * tile, -half_y + j * tile
            rects.append(Rect([x0, y0, 0.0], [tile, 0, 0], [0, tile, 0], tex(tile, tile, tints[(i + 2 * j) % 4]),
                              name=f"ground{i}_{j}"))
    for k in range(n_buildings):
        bw, bd = rng.uniform(6.0, 16.0), rng.uniform(6.0, 12.0)
        cx, cy = rng.uniform(-half_x + 15, half_x - 15), rng.uniform(-half_y + 12, half_y - 12)
        bh = rng.uniform(*building_height)
        rects += box_rects([cx - bw / 2, cy - bd / 2, 0.0], [cx + bw / 2, cy + bd / 2, bh], tex_b,
                           [(1.1, 0.8, 0.7), (0.9, 0.9, 0.9), (0.8, 0.85, 1.0), (1.0, 0.95, 0.8), (0.7, 0.6, 0.6)],
                           yaw_deg=rng.uniform(0, 90), faces="xXyYZ", name=f"house{k}")
    cams = []
    for s_ in range(strips):
        y = -(strips - 1) * strip_spacing_m / 2 + s_ * strip_spacing_m
        sign = 1.0 if s_ % 2 == 0 else -1.0
        for k in range(per_strip):
            x = sign * (-(per_strip - 1) * spacing_m / 2 + k * spacing_m)
            C = np.array([x + rng.uniform(-0.5, 0.5), y + rng.uniform(-0.5, 0.5), altitude + rng.uniform(-1, 1)])
            tx, ty = np.tan(np.radians(rng.uniform(-attitude_jitter_deg, attitude_jitter_deg, 2)))
            dirn = np.array([tx, ty, -1.0])
            cams.append(Camera(K, look_at(C, C + dirn, rng.uniform(-yaw_jitter_deg, yaw_jitter_deg),
                                          up=(sign, 0.0, 0.0)), C, image_size))
    readme = (f"Synthetic drone survey '{name}': {strips} flight lines {strip_spacing_m:g} m apart (alternate lines "
              f"flown the opposite way), {per_strip} nadir views {spacing_m:g} m apart per line at {altitude:g} m "
              f"(+-1 m), optical axes within {attitude_jitter_deg:g} deg of straight down, heading within "
              f"+-{yaw_jitter_deg:g} deg, over flat textured ground with {n_buildings} boxes {building_height[0]:g}-"
              f"{building_height[1]:g} m tall; images {w}x{h}. Failure families 'parallel optical axes / translation "
              f"in the image plane' (critical for self-calibration) and 'plane-dominated scene'. Pinhole, fx = fy = "
              f"{f:g} px ({focal_factor:g} w), principal point offset {pp_offset} px from the centre, no skew, no "
              f"distortion. Exact rendering of textured planes ({supersample}x supersampling); COLMAP pixel "
              f"convention; world units metres; seed {seed}; generated by colmap_screwcal.research.scenes.nadir.")
    variants = _plain_and_barrel(name, readme, barrel_k1, f"The synthetic drone survey '{name}'",
                                 "'parallel optical axes' and 'lens distortion' at once")
    return write_scene(out_root, rects, cams, variants, supersample, verbose=verbose)


def courtyard(out_root: str | os.PathLike = DEFAULT_OUT, *, name: str = "courtyard", n_views: int = 24,
              image_size: Tuple[int, int] = (1600, 1200), focal_factor: float = 0.85,
              pp_offset: Tuple[float, float] = (20.0, -15.0), size_m: float = 24.0, wall_h: float = 12.0,
              path_radius: float = 5.0, crop: bool = True, seed: int = 0, supersample: int = 2,
              texture_px_per_m: float | None = None, verbose: bool = False) -> List[dict]:
    """Four textured walls of a square courtyard (and its ground), seen from inside with general motion.

    Cameras walk around a loop of radius ~``path_radius`` at varying height (1.5-4 m), each looking outward at
    a wall point that sweeps round the courtyard faster than the camera (so the views rotate and translate in
    a general way, no common axis point). Also writes ``NAME-crop`` (top-left 2/3 w x 3/4 h, same K).
    """
    w, h = image_size
    f = focal_factor * w
    K = _intrinsics(image_size, f, pp_offset)
    rng = np.random.default_rng([seed, 4])
    dens = texture_px_per_m or min(w, 1600) * focal_factor / 7.0
    tex = _TextureFactory(seed * 1000 + 41, dens, max_side=8192)
    s = size_m / 2
    tints = [(0.7, 0.9, 1.1), (0.9, 1.05, 0.8), (1.05, 0.85, 0.7), (0.95, 0.8, 1.0)]
    rects = [
        Rect([-s, s, 0], [0, -size_m, 0], [0, 0, wall_h], tex(size_m, wall_h, tints[0]), name="west"),
        Rect([s, -s, 0], [0, size_m, 0], [0, 0, wall_h], tex(size_m, wall_h, tints[1]), name="east"),
        Rect([-s, -s, 0], [size_m, 0, 0], [0, 0, wall_h], tex(size_m, wall_h, tints[2]), name="south"),
        Rect([s, s, 0], [-size_m, 0, 0], [0, 0, wall_h], tex(size_m, wall_h, tints[3]), name="north"),
    ]
    half_g = _TextureFactory(seed * 1000 + 42, dens * 0.6, max_side=8192)
    for i in range(2):
        for j in range(2):
            rects.append(Rect([-s + i * s, -s + j * s, 0], [s, 0, 0], [0, s, 0], half_g(s, s, (0.8, 0.85, 0.9)), name="ground"))
    # a few boxes (benches, planters) for depth variety
    rects += box_rects([-3.0, 6.0, 0.0], [1.0, 7.5, 1.0], tex, [(1.0, 0.9, 0.7)], faces="xXyYZ", name="planter")
    rects += box_rects([6.5, -4.0, 0.0], [8.0, 2.0, 1.6], tex, [(0.8, 1.0, 0.9)], yaw_deg=10, faces="xXyYZ", name="kiosk")
    phi = np.linspace(0, 2 * np.pi * (n_views - 1) / n_views, n_views) + rng.uniform(-0.08, 0.08, n_views)
    rad = path_radius * (1 + rng.uniform(-0.25, 0.25, n_views))
    z = rng.uniform(1.5, 4.0, n_views)
    cams = []
    for i in range(n_views):
        C = np.array([rad[i] * np.cos(phi[i]), rad[i] * np.sin(phi[i]), z[i]])
        psi = phi[i] + 0.9 + 0.35 * np.sin(3 * phi[i]) + rng.uniform(-0.1, 0.1)  # look ahead-outward
        tgt = np.array([s * 1.0 * np.cos(psi), s * 1.0 * np.sin(psi), rng.uniform(2.0, 7.0)])
        cams.append(Camera(K, look_at(C, tgt, rng.uniform(-6, 6)), C, image_size))
    common = (f"Pinhole, fx = fy = {f:g} px ({focal_factor:g} w), no skew, no distortion; COLMAP pixel convention; "
              f"world units metres; exact rendering of textured planes (depth test, {supersample}x supersampling), seed "
              f"{seed}; generated by colmap_screwcal.research.scenes.courtyard.")
    scene = (f"a {size_m:g} x {size_m:g} m courtyard of four textured {wall_h:g} m walls with a textured ground and two "
             f"boxes, {n_views} views {w}x{h} from inside along a loop of radius ~{path_radius:g} m at 1.5-4 m height, "
             f"looking outward at varying wall points (general motion: rotations about varying axes, no common "
             f"optical-axis point); the courtyard is open, so some views show up to ~12 % plain sky above the walls")
    variants = [SceneVariant(name, f"Synthetic scene '{name}': {scene}; principal point {pp_offset} px from the centre. "
                               f"The well-conditioned control family (general motion, several non-parallel planes). " + common)]
    if crop:
        cw, ch = int(round(2 * w / 3)), int(round(3 * h / 4))
        variants.append(SceneVariant(f"{name}-crop", (
            f"Top-left crop ({cw}x{ch}, from pixel 0,0) of every image of '{name}': {scene}. K unchanged in pixels "
            f"(cx = {K[0, 2]:g}, cy = {K[1, 2]:g}), i.e. the principal point is {K[0, 2] - cw / 2:+.0f}, "
            f"{K[1, 2] - ch / 2:+.0f} px off the crop centre: failure family 'principal point far off-centre' under "
            f"otherwise general motion. " + common), crop=(cw, ch)))
    return write_scene(out_root, rects, cams, variants, supersample, verbose=verbose)


# ---------------------------------------------------------------------------------------------
# Distorted copies of real photographs
# ---------------------------------------------------------------------------------------------

DISTORTION_VARIANTS: Dict[str, Tuple[float, float]] = {
    "barrel": (-0.08, 0.0),
    "pincushion": (0.06, 0.01),
    "barrel-strong": (-0.15, 0.02),
}

#: Lenses outside DISTORTION_VARIANTS' ordinary range, written by the "lens-range" family
#: (:func:`lens_range_photos`): a mild barrel (k1 −0.02, ~4 px at a 1536×1024 corner: the lens nobody thinks of)
#: and a wide angle (k1 −0.25, k2 +0.06, ~10 % radial displacement at the corner).
LENS_RANGE_VARIANTS: Dict[str, Tuple[float, float]] = {
    "barrel-mild": (-0.02, 0.0),
    "barrel-wide": (-0.25, 0.06),
}

_PHOTO_SOURCES = {
    "fountain-P11": "Strecha's fountain-P11 (11 photographs of a fountain and a building wall, EPFL 2008)",
    "herzjesu-P8": "Strecha's herzjesu-P8 (8 photographs of the Herz-Jesu church facade, EPFL 2008)",
    "dtu-scan37": "DTU MVS scan37 (25 views of one object from a sphere section, Aanaes et al. 2016)",
    "kitti-seq1": "KITTI odometry (51 rectified frames of a street drive, forward motion, Geiger et al. 2012)",
}


def _shared_data() -> Path:
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def distorted_photos(out_root: str | os.PathLike = DEFAULT_OUT, *, source: str = "fountain-P11",
                     source_root: str | os.PathLike | None = None,
                     variants: Dict[str, Tuple[float, float]] | None = None,
                     downscale_to: Tuple[int, int] | None = (1536, 1024), max_images: int | None = None,
                     jpeg_quality: int = 95, verbose: bool = False) -> List[dict]:
    """Copies of a ground-truth photo folder whose images are re-rendered with RADIAL distortion.

    Images are first downscaled by an integer factor to ``downscale_to`` when they are an integer multiple of it (box filter; K by
    :func:`evaluation.crop_K`'s convention for a 2x downscale, integer pixel centres; ``None`` keeps the size),
    then distorted for each variant ``NAME-VARIANT`` (k1, k2). Poses are copied from the source ``.camera``
    files; K is scaled and the distortion line filled. Pixels whose undistorted position falls outside the
    source photograph are black (barrel: corners).
    """
    src_dir, K0, gt, names = _photo_source(source, source_root, max_images)
    variants = dict(DISTORTION_VARIANTS if variants is None else variants)
    sizes = {gt[n][2] for n in names}
    if len(sizes) != 1:
        raise ScrewcalError(f"{source}: images do not share one size")
    W0, H0 = sizes.pop()
    factor = 1
    if downscale_to is not None and W0 > downscale_to[0]:
        f_ = W0 // downscale_to[0]
        if W0 % f_ == 0 and H0 % f_ == 0 and (W0 // f_, H0 // f_) == tuple(downscale_to):
            factor = f_  # otherwise (not an integer multiple, e.g. DTU's 1600x1200) the native size is kept
    size = (W0 // factor, H0 // factor)
    K = downscale_K(K0, factor)
    desc = _PHOTO_SOURCES.get(source, source)
    t0 = time.perf_counter()
    writers = {}
    maps = {}
    for vname, (k1, k2) in variants.items():
        kind = "barrel" if k1 < 0 else "pincushion" if k1 > 0 else "no (k = 0: the same resampling, the control)"
        readme = (f"Real photographs with synthetic lens distortion: {desc}, {len(names)} images"
                  + (f" downscaled {factor}x to {size[0]}x{size[1]} (box filter; K scaled as x' = (x + 0.5)/{factor} - 0.5)"
                     if factor > 1 else f" at {size[0]}x{size[1]}")
                  + f", then re-rendered with {kind} radial distortion in COLMAP's RADIAL convention, k1 = {k1:g}, "
                  f"k2 = {k2:g}, on focal-normalised coordinates of the ground-truth K (x_d = x_u (1 + k1 r^2 + k2 r^4)): "
                  f"each output pixel samples the photograph at its undistorted position (radial Newton inversion, "
                  f"bicubic cv2.remap); pixels whose source falls outside the photograph are black"
                  + (" (the corners, for barrel distortion)." if k1 < 0 else ".")
                  + " Ground-truth poses are the original ones (copied .camera files, K scaled, distortion line "
                  "filled). Pixel convention as the source K.txt (taken as integer pixel centres). Failure family "
                  "'lens distortion' on real images (pinhole self-calibration is biased by unmodelled radial "
                  "distortion). For benchmarks only; not to be copied into the project. Generated by "
                  "colmap_screwcal.research.scenes.distorted_photos.")
        writers[vname] = _SceneWriter(Path(out_root), f"{source}-{vname}", K, size, (float(k1), float(k2)), readme, jpeg_quality)
        maps[vname] = distortion_maps(K, size, k1, k2, pixel_offset=0.0)
    for n in names:
        img, _, R, C, _ = _read_photo(src_dir, n)
        if factor > 1:
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        out_name = Path(n).stem + ".jpg"
        for vname, (k1, k2) in variants.items():
            writers[vname].add(out_name, distort_image(img, K, k1, k2, maps=maps[vname]), R, C)
        if verbose:
            print(f"  {source}/{n} done", flush=True)
    total = time.perf_counter() - t0
    infos = []
    for vname, wr in writers.items():
        d = wr.info()
        d["seconds"] = total
        infos.append(d)
    return infos


def lens_range_photos(out_root: str | os.PathLike = DEFAULT_OUT, *,
                      sources: Sequence[str] = ("fountain-P11", "herzjesu-P8"), **kw) -> List[dict]:
    """:func:`distorted_photos` of each source with :data:`LENS_RANGE_VARIANTS` (``SOURCE-barrel-mild``,
    ``SOURCE-barrel-wide``); other keyword arguments go to it."""
    infos: List[dict] = []
    for source in sources:
        infos += distorted_photos(out_root, source=source, variants=LENS_RANGE_VARIANTS, **kw)
    return infos


def downscale_K(K: np.ndarray, factor: int) -> np.ndarray:
    """The intrinsics of an image box-downscaled by an integer ``factor`` (integer pixel centres:
    x' = (x + 0.5) / factor - 0.5).

    Args:
        K: (3, 3) intrinsics of the full-size image; factor: the integer downscale (1: unchanged).
    Returns:
        (3, 3) intrinsics of the downscaled image.
    """
    if int(factor) != factor or factor < 1:
        raise ScrewcalError(f"downscale factor must be a positive integer, got {factor!r}")
    S = np.array([[1 / factor, 0, 0.5 / factor - 0.5], [0, 1 / factor, 0.5 / factor - 0.5], [0, 0, 1]])
    return S @ np.asarray(K, float)


def rotate_camera_90(K: np.ndarray, R_world_from_cam: np.ndarray, size: Tuple[int, int]
                     ) -> Tuple[np.ndarray, np.ndarray, Tuple[int, int]]:
    """The camera of an image turned 90° clockwise (``cv2.ROTATE_90_CLOCKWISE``, integer pixel centres).

    A pixel (u, v) of the W×H image lands at (u', v') = (H − 1 − v, u): x' = −y, y' = x in camera coordinates.

    Args:
        K: (3, 3) intrinsics of the upright image; R_world_from_cam: (3, 3); size: (W, H).
    Returns:
        (K' (3, 3), R'_world_from_cam (3, 3), (H, W)).
    """
    W, H = (int(v) for v in size)
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # cam' from cam
    Kr = np.array([[K[1, 1], -K[1, 0], H - 1 - K[1, 2]], [K[0, 1], K[0, 0], K[0, 2]], [0.0, 0.0, 1.0]])
    return Kr, np.asarray(R_world_from_cam, float) @ Rz.T, (H, W)


def _new_photo_copy(src: Path, out: Path, source: str, what: str, family: str, generator: str) -> Path:
    """An empty scene folder ``out`` (replaced if it exists) for a copy of the photo folder ``src``: images/,
    gt/cameras/, gt/K.txt and gt/distortion.txt copied ("NONE" where there is none), gt/README.txt saying what
    the copy is (the source's description, ``what`` was done, the failure ``family``, the ``generator``)."""
    readme = (f"{_PHOTO_SOURCES.get(source, source)}, {what}. Failure family '{family}'. For benchmarks only; not "
              f"to be copied into the project. Generated by colmap_screwcal.research.scenes.{generator}.\n")
    if out.exists():
        shutil.rmtree(out)
    (out / "images").mkdir(parents=True)
    (out / "gt" / "cameras").mkdir(parents=True)
    for name in ("K.txt", "distortion.txt"):
        if (src / "gt" / name).is_file():
            shutil.copyfile(src / "gt" / name, out / "gt" / name)
    if not (out / "gt" / "distortion.txt").is_file():
        (out / "gt" / "distortion.txt").write_text("NONE\n")
    (out / "gt" / "README.txt").write_text(readme)
    return out


def _photo_source(source: str, source_root, max_images: int | None):
    """(folder, K, ground truth, the first ``max_images`` image names) of a ground-truth photo folder."""
    from .evaluation import read_strecha_ground_truth

    src = (Path(source_root) if source_root is not None else _shared_data()) / source
    if not (src / "gt" / "K.txt").is_file():
        raise ScrewcalError(f"no ground-truth photo folder at {src}")
    K, gt = read_strecha_ground_truth(src)
    return src, K, gt, sorted(gt)[: None if max_images is None else int(max_images)]


def _copy_photo(src: Path, out: Path, name: str) -> None:
    """Photograph ``name`` and its .camera file copied byte for byte from ``src`` to ``out``."""
    shutil.copyfile(src / "images" / name, out / "images" / name)
    shutil.copyfile(src / "gt" / "cameras" / f"{name}.camera", out / "gt" / "cameras" / f"{name}.camera")


def _source_distortion(src: Path) -> Tuple[str, Optional[List[float]]]:
    """(gt/distortion.txt's text, "NONE" without the file; its coefficients, None where there are none or all
    are zero: :func:`bench_methods.parse_distortion`) of the photo folder ``src``."""
    from .bench_methods import parse_distortion

    f = src / "gt" / "distortion.txt"
    text = f.read_text().strip() if f.is_file() else "NONE"
    return text, parse_distortion(text)[1]


def _read_photo(src: Path, name: str):
    """(BGR image, K, R_world_from_cam, C, (w, h)) of photograph ``name`` of the photo folder ``src``."""
    from .evaluation import read_strecha_camera

    img = cv2.imread(str(src / "images" / name), cv2.IMREAD_COLOR)
    if img is None:
        raise ScrewcalError(f"cannot read {src / 'images' / name}")
    return (img, *read_strecha_camera(src / "gt" / "cameras" / f"{name}.camera"))


def portrait_photo(out_root: str | os.PathLike = DEFAULT_OUT, *, source: str = "herzjesu-P8",
                   source_root: str | os.PathLike | None = None, image_index: int | None = None,
                   max_images: int | None = None, verbose: bool = False) -> List[dict]:
    """A copy of a ground-truth photo folder with one photograph turned to portrait (90° clockwise).

    What a hand-held capture often holds: COLMAP gives the turned photograph a camera of its own (another image
    size), which has no pairs among its own images. The others are copied byte for byte; the turned one is
    re-encoded (JPEG quality 95) and its ``.camera`` file carries the turned K and rotation
    (:func:`rotate_camera_90`). ``image_index``: which photograph (default: the middle one). Writes
    ``SOURCE-portrait``.
    """

    src, K, gt, names = _photo_source(source, source_root, max_images)
    turned = names[len(names) // 2 if image_index is None else int(image_index)]
    out = _new_photo_copy(src, Path(out_root) / f"{source}-portrait", source,
        f"{len(names)} images; {turned} turned 90 degrees clockwise (portrait), its .camera file with the turned K "
        "and rotation; K.txt is the upright camera's",
        "a camera with no pairs of its own (COLMAP makes a camera per image size)", "portrait_photo")
    for n in names:
        if n != turned:
            _copy_photo(src, out, n)
            continue
        img, Kn, R, C, size = _read_photo(src, n)
        Kr, Rr, size_r = rotate_camera_90(Kn, R, size)
        if not cv2.imwrite(str(out / "images" / n), cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE),
                           [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise ScrewcalError(f"cannot write {out / 'images' / n}")
        (out / "gt" / "cameras" / f"{n}.camera").write_text(_camera_text(Kr, Rr, C, size_r, None))
        if verbose:
            print(f"  {source}/{n} turned", flush=True)
    return [{"name": out.name, "dir": str(out), "images": len(names), "size": tuple(gt[names[0]][2]),
             "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "distortion": "NONE"}]


def mixed_sizes_photo(out_root: str | os.PathLike = DEFAULT_OUT, *, source: str = "fountain-P11",
                      source_root: str | os.PathLike | None = None, factor: int = 2, every: int = 2,
                      max_images: int | None = None, verbose: bool = False) -> List[dict]:
    """A copy of a ground-truth photo folder in which every ``every``-th photograph (from the second on) is
    box-downscaled by ``factor``: two cameras of different image size and K, each with pairs of its own.

    What a capture with two cameras (or a phone's two resolutions) holds: COLMAP makes one camera per image size,
    each must be calibrated from its own pairs only (the pairs between the two constrain neither K alone). The
    full-size photographs are copied byte for byte; the downscaled ones are re-encoded (JPEG quality 95) and
    their ``.camera`` files carry K scaled by :func:`downscale_K`. Writes ``SOURCE-mixed``.
    """

    if int(every) != every or every < 2:
        raise ScrewcalError(f"every must be an integer of at least 2, got {every!r}")
    src, K, gt, names = _photo_source(source, source_root, max_images)
    small = set(names[1::int(every)])
    out = _new_photo_copy(src, Path(out_root) / f"{source}-mixed", source,
        f"{len(names)} images; {len(small)} of them ({', '.join(sorted(small))}) box-downscaled {factor}x (a second "
        f"camera, its .camera files with K scaled as x' = (x + 0.5)/{factor} - 0.5); K.txt is the full-size camera's",
        "two cameras in one database", "mixed_sizes_photo")
    for n in names:
        if n not in small:
            _copy_photo(src, out, n)
            continue
        img, Kn, R, C, (w, h) = _read_photo(src, n)
        if w % factor or h % factor:
            raise ScrewcalError(f"{n}: {w}x{h} is not a multiple of {factor}")
        size_s = (w // factor, h // factor)
        if not cv2.imwrite(str(out / "images" / n), cv2.resize(img, size_s, interpolation=cv2.INTER_AREA),
                           [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise ScrewcalError(f"cannot write {out / 'images' / n}")
        (out / "gt" / "cameras" / f"{n}.camera").write_text(_camera_text(downscale_K(Kn, factor), R, C, size_s, None))
        if verbose:
            print(f"  {source}/{n} downscaled", flush=True)
    return [{"name": out.name, "dir": str(out), "images": len(names), "size": tuple(gt[names[0]][2]),
             "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "distortion": "NONE"}]


#: The diagonal of the 35 mm film frame (36 × 24 mm) as COLMAP takes it: it turns EXIF's FocalLengthIn35mmFilm into
#: pixels as ``mm / 43.27 · √(w² + h²)`` (checked with pycolmap 4.2.1's ``Bitmap.exif_focal_length`` on 3072×2048
#: and 2048×1536 images).
FILM_DIAGONAL_MM = 43.27


def exif_prior_px(focal_35mm: float, size: Tuple[int, int]) -> float:
    """The focal prior in pixels COLMAP reads from EXIF ``FocalLengthIn35mmFilm`` = ``focal_35mm`` for an image
    of ``size`` (w, h)."""
    return float(focal_35mm) / FILM_DIAGONAL_MM * float(np.hypot(*size))


def exif_35mm_focal(focal_px: float, size: Tuple[int, int]) -> int:
    """The EXIF ``FocalLengthIn35mmFilm`` (tag 0xA405, whole millimetres) a camera of focal ``focal_px`` pixels
    writes for an image of ``size``: the inverse of :func:`exif_prior_px`, rounded to a whole millimetre (the
    rounding is the prior's error: 1.0 % for fountain-P11's 32 mm)."""
    return int(round(float(focal_px) * FILM_DIAGONAL_MM / float(np.hypot(*size))))


def with_exif_focal(jpeg: bytes, focal_35mm: int) -> bytes:
    """``jpeg`` with an APP1 EXIF segment (Make, Model and FocalLengthIn35mmFilm) inserted after its SOI marker;
    the image data stay byte for byte (no re-encoding). Raises ScrewcalError if ``jpeg`` is not a JPEG."""
    from PIL import Image

    if jpeg[:2] != b"\xff\xd8":
        raise ScrewcalError("not a JPEG stream (no SOI marker)")
    ex = Image.Exif()
    ex[0x010F], ex[0x0110] = "screwcal-bench", "exif-copy"
    ex.get_ifd(0x8769)[0xA405] = int(focal_35mm)
    payload = ex.tobytes()  # b"Exif\0\0" + TIFF
    if not payload.startswith(b"Exif"):
        payload = b"Exif\x00\x00" + payload
    return jpeg[:2] + b"\xff\xe1" + (len(payload) + 2).to_bytes(2, "big") + payload + jpeg[2:]


def exif_photos(out_root: str | os.PathLike = DEFAULT_OUT, *, source: str = "fountain-P11",
                source_root: str | os.PathLike | None = None, max_images: int | None = None,
                focal_35mm: int | None = None, corner: bool = True, verbose: bool = False) -> List[dict]:
    """Copies of a ground-truth photo folder whose photographs carry the focal length in EXIF, as a real camera's
    do (COLMAP then stores it as a focal prior, ``prior_focal_length = 1``): ``SOURCE-exif``, the photographs byte
    for byte with the EXIF segment inserted, and with ``corner`` also ``SOURCE-exif-corner``, the top-left
    2/3 w × 3/4 h crop (JPEG quality 95) keeping the uncropped photograph's EXIF, as an editor that keeps EXIF
    leaves it: COLMAP's prior is then about 2/3 of the true focal length (the crop's diagonal is shorter), a
    wrong prior. ``focal_35mm``: the tag's value (default :func:`exif_35mm_focal` of the true focal, off by the
    rounding to a whole millimetre; the benchmark's dtu-scan37-exif was written with 65, a prior 3.9 % high, as
    a camera's approximate 35 mm equivalent is). The source may be a distorted copy (``source_root`` the
    benchmark's scene folder, e.g. fountain-P11-barrel): its gt/distortion.txt is copied, and a crop maps the
    distortion along with K.
    """
    from .evaluation import crop_window

    src, K, gt, names = _photo_source(source, source_root, max_images)
    if any(Path(n).suffix.lower() not in (".jpg", ".jpeg") for n in names):
        raise ScrewcalError(f"{source}: EXIF copies need JPEG photographs")
    size = tuple(gt[names[0]][2])
    dist, _ = _source_distortion(src)
    mm = int(focal_35mm) if focal_35mm is not None else exif_35mm_focal(K[0, 0], size)
    infos = []
    out = _new_photo_copy(src, Path(out_root) / f"{source}-exif", source,
        f"{len(names)} images, each with EXIF FocalLengthIn35mmFilm = {mm} mm inserted (COLMAP's prior "
        f"{exif_prior_px(mm, size):.1f} px against the true {K[0, 0]:.1f}); image data byte for byte",
        "a focal prior from EXIF", "exif_photos")
    for n in names:
        (out / "images" / n).write_bytes(with_exif_focal((src / "images" / n).read_bytes(), mm))
        shutil.copyfile(src / "gt" / "cameras" / f"{n}.camera", out / "gt" / "cameras" / f"{n}.camera")
    infos.append({"name": out.name, "dir": str(out), "images": len(names), "size": size,
                  "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "distortion": dist,
                  "exif_35mm": mm})
    if corner:
        x0, y0, w, h, _ = crop_window("corner", size)
        out = _new_photo_copy(src, Path(out_root) / f"{source}-exif-corner", source,
            f"{len(names)} images cropped to their top-left {w}x{h} (JPEG quality 95), keeping the uncropped "
            f"photographs' EXIF FocalLengthIn35mmFilm = {mm} mm: COLMAP's prior is then "
            f"{exif_prior_px(mm, (w, h)):.1f} px against the true {K[0, 0]:.1f} (a wrong prior)",
            "a crop with the original's EXIF", "exif_photos")
        T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        (out / "gt" / "K.txt").write_text("\n".join(" ".join(_fmt(v) for v in row) for row in T @ K) + "\n")
        for n in names:
            img, Kn, R, C, _ = _read_photo(src, n)
            ok, buf = cv2.imencode(".jpg", img[y0:y0 + h, x0:x0 + w], [cv2.IMWRITE_JPEG_QUALITY, 95])
            if not ok:
                raise ScrewcalError(f"cannot encode the crop of {n}")
            (out / "images" / n).write_bytes(with_exif_focal(buf.tobytes(), mm))
            (out / "gt" / "cameras" / f"{n}.camera").write_text(_camera_text(T @ Kn, R, C, (w, h), None))
            if verbose:
                print(f"  {source}/{n} cropped", flush=True)
        Kc = T @ K
        infos.append({"name": out.name, "dir": str(out), "images": len(names), "size": (w, h),
                      "fx": Kc[0, 0], "fy": Kc[1, 1], "cx": Kc[0, 2], "cy": Kc[1, 2], "distortion": dist,
                      "exif_35mm": mm})
    return infos


def zoom_photos(out_root: str | os.PathLike = DEFAULT_OUT, *, source: str = "fountain-P11",
                source_root: str | os.PathLike | None = None, zoomed: Tuple[int, int] = (6, 11),
                magnification: float = 1 / 0.85, max_images: int | None = None, verbose: bool = False) -> List[dict]:
    """A zoom lens without EXIF: a copy of a photo folder in which the photographs ``names[zoomed[0]:zoomed[1]]``
    are magnified by ``magnification`` (bilinear, JPEG quality 95), written as ``SOURCE-zoom-percam`` with
    ``camera_mode.txt`` = per_image (the benchmark builds its database as COLMAP's default extraction does: a
    camera per image, all stored identically, as a zoom lens without EXIF gets).

    The magnification is about the image centre ((w − 1)/2, (h − 1)/2; K′ = S K), or, where the source has lens
    distortion, about each photograph's principal point, so that the distortion's coefficients on
    focal-normalised coordinates stay the source's. The benchmark's fountain-P11-zoom-percam (10th session) was
    written ad hoc with this geometry: its .camera files hold this function's K to 6 significant digits, its images
    differ from this function's by 0.6 of 255 on average (interpolation and JPEG).
    """

    if not (np.isfinite(magnification) and magnification > 0):
        raise ScrewcalError(f"magnification must be a positive number, got {magnification!r}")
    src, K, gt, names = _photo_source(source, source_root, max_images)
    from .bench_methods import CAMERA_MODE_FILE

    dist, k = _source_distortion(src)
    distorted = k is not None
    chosen = names[int(zoomed[0]):int(zoomed[1])]
    out = _new_photo_copy(src, Path(out_root) / f"{source}-zoom-percam", source,
        f"{len(names)} images; {', '.join(chosen)} magnified {magnification:.4g}x about the "
        f"{'principal point' if distorted else 'image centre'} (focal x{magnification:.4g}; their .camera files "
        "hold that K, gt/K.txt the others'), a camera per image as COLMAP's default extraction makes it (all "
        "stored identically: camera_mode.txt)", "a zoom lens without EXIF", "zoom_photos")
    (out / CAMERA_MODE_FILE).write_text("per_image\n")
    for n in names:
        if n not in chosen:
            _copy_photo(src, out, n)
            continue
        img, Kn, R, C, (w, h) = _read_photo(src, n)
        c = np.array([Kn[0, 2], Kn[1, 2]]) if distorted else np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        S = np.array([[magnification, 0.0, (1 - magnification) * c[0]],
                      [0.0, magnification, (1 - magnification) * c[1]], [0.0, 0.0, 1.0]])
        zoomed_img = cv2.warpAffine(img, S[:2], (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if not cv2.imwrite(str(out / "images" / n), zoomed_img, [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise ScrewcalError(f"cannot write {out / 'images' / n}")
        (out / "gt" / "cameras" / f"{n}.camera").write_text(
            _camera_text(S @ Kn, R, C, (w, h), (k[0], k[1] if len(k) > 1 else 0.0) if distorted else None))
        if verbose:
            print(f"  {source}/{n} magnified", flush=True)
    return [{"name": out.name, "dir": str(out), "images": len(names), "size": tuple(gt[names[0]][2]),
             "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "distortion": dist}]


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------

_REDUCED: Dict[str, dict] = {
    "orbit": dict(n_views=4, image_size=(160, 120), supersample=2),
    "orbit-long": dict(n_views=4, image_size=(160, 120), supersample=2),
    "facade": dict(n_views=3, image_size=(384, 256), supersample=1),
    "forward": dict(n_frames=4, image_size=(306, 92), supersample=2, turn_frames=(1, 3)),
    "forward-straight": dict(n_frames=4, image_size=(306, 92), supersample=2),
    "courtyard": dict(n_views=3, image_size=(200, 150), supersample=1),
    "nadir": dict(strips=1, per_strip=3, image_size=(160, 120), supersample=1, n_buildings=4),
    "nadir-flat": dict(strips=1, per_strip=3, image_size=(160, 120), supersample=1),
    "photos": dict(max_images=2, downscale_to=None),
    "portrait": dict(max_images=3),
    "mixed": dict(max_images=4),
    "exif": dict(max_images=3),
    "zoom": dict(max_images=3, zoomed=(2, 3)),
    "lens-range": dict(max_images=2, downscale_to=(384, 256)),
}


def _nadir_flat(out_root=DEFAULT_OUT, **kw):
    kw.setdefault("name", "nadir-flat")
    kw.setdefault("n_buildings", 0)  # a flat field: parallel axes over a plane, the focal length and the altitude trade
    kw.setdefault("barrel_k1", None)
    return nadir(out_root, **kw)


def _orbit_long(out_root=DEFAULT_OUT, **kw):
    kw.setdefault("name", "orbit-long")
    kw.setdefault("focal_factor", 5.0)
    kw.setdefault("barrel_k1", None)  # at f = 5 w the corner displacement of k1 = -0.08 is ~0.3 px: nothing to see
    return orbit(out_root, **kw)


def _forward_straight(out_root=DEFAULT_OUT, **kw):
    kw.setdefault("name", "forward-straight")
    kw.setdefault("turn_deg", 0.0)  # no turn: the drive's rotation is its jitter alone (pure translation, nearly)
    kw.setdefault("barrel_k1", None)
    return forward(out_root, **kw)


FAMILIES: Dict[str, Callable[..., List[dict]]] = {
    "orbit": orbit,  # also orbit-barrel
    "orbit-long": _orbit_long,
    "facade": facade,  # also facade-crop, facade-barrel, facade-barrel-crop
    "forward": forward,  # also forward-barrel
    "forward-straight": _forward_straight,  # the same street without the turn
    "courtyard": courtyard,  # also courtyard-crop
    "nadir": nadir,  # also nadir-barrel: a drone survey
    "nadir-flat": _nadir_flat,  # the survey over flat ground: no building, every pair a homography
    "fountain-P11": lambda out_root=DEFAULT_OUT, **kw: distorted_photos(out_root, source="fountain-P11", **kw),
    "herzjesu-P8": lambda out_root=DEFAULT_OUT, **kw: distorted_photos(out_root, source="herzjesu-P8", **kw),
    "dtu-scan37": lambda out_root=DEFAULT_OUT, **kw: distorted_photos(out_root, source="dtu-scan37", **kw),
    "kitti-seq1": lambda out_root=DEFAULT_OUT, **kw: distorted_photos(out_root, source="kitti-seq1", **kw),
    "portrait": portrait_photo,  # SOURCE-portrait: one photograph of a real capture turned (its own camera)
    "mixed": mixed_sizes_photo,  # SOURCE-mixed: every second photograph downscaled 2x (a second camera)
    "exif": exif_photos,  # SOURCE-exif (a focal prior from EXIF) and SOURCE-exif-corner (a crop keeping it)
    "zoom": zoom_photos,  # SOURCE-zoom-percam: five photographs magnified, a camera per image (a zoom lens without EXIF)
    "lens-range": lens_range_photos,  # SOURCE-barrel-mild, SOURCE-barrel-wide of the two Strecha scenes
}
"""Family name -> generator; the photo families write NAME-barrel, NAME-pincushion, NAME-barrel-strong."""

ALL_SCENES = ["orbit", "orbit-barrel", "orbit-long", "facade", "facade-crop", "facade-barrel", "facade-barrel-crop",
              "forward", "forward-barrel", "courtyard", "courtyard-crop", "nadir", "nadir-barrel", "nadir-flat"] + [f"{s}-{v}" for s in _PHOTO_SOURCES for v in DISTORTION_VARIANTS]


def make_scene(family: str, out_dir: str | os.PathLike = DEFAULT_OUT, reduced: bool = False, **kwargs) -> List[dict]:
    """Write family ``family`` under ``out_dir``; ``reduced=True``: few small views (a few seconds, for tests).

    Returns one info dict per scene folder written (name, dir, images, size, fx, fy, cx, cy, distortion,
    seconds). Extra keyword arguments go to the family function.
    """
    if family not in FAMILIES:
        raise ScrewcalError(f"unknown scene family {family!r}; expected one of {', '.join(FAMILIES)}")
    kw = {}
    if reduced:
        if family in _PHOTO_SOURCES:
            kw.update(_REDUCED["photos"])
            kw["downscale_to"] = (400, 300) if family == "dtu-scan37" else (384, 256)
        else:
            kw.update(_REDUCED[family])
    kw.update(kwargs)
    t0 = time.perf_counter()
    infos = FAMILIES[family](out_dir, **kw)
    for d in infos:
        d.setdefault("seconds", time.perf_counter() - t0)
    return infos


def make_all(out_dir: str | os.PathLike = DEFAULT_OUT, families: Iterable[str] | None = None, reduced: bool = False,
             verbose: bool = False, skip_missing_photos: bool = True) -> List[dict]:
    """Write every family (or ``families``) under ``out_dir``; returns the info dicts of all scene folders."""
    infos = []
    for fam in (list(FAMILIES) if families is None else list(families)):
        needs = [fam] if fam in _PHOTO_SOURCES else ["fountain-P11", "herzjesu-P8"] if fam == "lens-range" else []
        missing = [n for n in needs if not (_shared_data() / n / "gt" / "K.txt").is_file()]
        if missing and skip_missing_photos:
            print(f"skipping {fam}: no photographs at {_shared_data() / missing[0]}")
            continue
        kw = {"verbose": verbose}
        infos += make_scene(fam, out_dir, reduced=reduced, **kw)
    return infos
