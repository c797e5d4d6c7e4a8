"""Embedded demo scene: three mutually perpendicular textured planes rendered from several views.

The scene imitates the calibration object of the paper: the inside corner of a room, i.e. a
floor (``z = 0``) and two walls (``x = 0`` and ``y = 0``), each a ``plane_size`` square that
starts at the corner (the origin) and extends into the positive octant.  Every plane carries a
deterministic, colourful, multi-scale random texture (noise plus random discs and triangles)
that SIFT matches well and that contains no repeating pattern.

The views are rendered exactly with the pinhole projection ``x ≅ K (R X + t)``: every plane is
warped with its own homography ``K [R e1, R e2, R o + t]`` (``o`` its origin, ``e1``, ``e2`` its
in-plane axes), a per-pixel depth test decides which plane is visible, and the image is
supersampled 2x and reduced with area averaging (anti-aliasing).  Pixel convention is COLMAP's:
the top-left image corner is ``(0, 0)``, so the centre of pixel ``(col, row)`` is at
``(col + 0.5, row + 0.5)``.  The camera has ``fx != fy``, zero skew, no distortion and a
principal point well off the image centre; camera centres, look-at points and rolls are varied
so that the optical axes do not pass through a common point (which would make the focal length
unrecoverable from fundamental matrices).

Also here: :func:`fit_planes`, a seeded numpy RANSAC that finds the dominant planes of a point
cloud (for example the PLY of a COLMAP reconstruction of the demo), and :func:`plane_angles`,
which reports their pairwise angles (90 degrees each when the reconstruction is metric).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from colmap_screwcal.errors import ScrewcalError

__all__ = [
    "DEFAULT_IMAGE_SIZE",
    "Plane",
    "DemoScene",
    "PlaneFit",
    "demo_intrinsics",
    "demo_ground_truth",
    "make_textures",
    "render_view",
    "render_demo",
    "fit_planes",
    "plane_angles",
    "load_point_cloud",
]

DEFAULT_IMAGE_SIZE: tuple[int, int] = (1024, 768)
"""Default (width, height) of the demo images."""

_REF_WIDTH = 1024.0
_REF_HEIGHT = 768.0
# Intrinsics at the reference size 1024x768; they scale with the image size.
_REF_FX = 820.0
_REF_FY = 800.0
_REF_CX_OFFSET = 70.0  # principal point = image centre + (70, -62) px at 1024x768
_REF_CY_OFFSET = -62.0

_TEXTURE_SIZE = 1024
_SUPERSAMPLE = 2

# Camera layout (degrees / multiples of the plane size).
_AZIMUTH_RANGE = (18.0, 72.0)  # around the world z axis, measured from +x
_ELEVATION_LEVELS = (22.0, 56.0, 39.0)  # above the floor, cycled over the views
_ROLL_MAX = 15.0
_DISTANCE = 1.75
_SCENE_CENTRE = (0.36, 0.36, 0.30)
_AIM_OFFSET = 0.2  # look-at points leave the scene centre sideways by ~this much


# --------------------------------------------------------------------------------------------
# Scene description
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Plane:
    """An oriented plane ``normal · X + offset = 0`` with a square textured patch on it.

    ``origin``, ``axis_u`` and ``axis_v`` describe the patch: the points
    ``origin + a * axis_u + b * axis_v`` for ``a, b`` in ``[0, size]``.  ``normal`` is a unit
    vector pointing to the side the cameras look from.
    """

    name: str
    normal: np.ndarray
    offset: float
    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    size: float

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances of ``points`` (``(n, 3)``) to the plane."""
        return np.asarray(points, dtype=float) @ self.normal + self.offset

    def to_dict(self) -> dict:
        """JSON-serialisable description."""
        return {
            "name": self.name,
            "normal": self.normal.tolist(),
            "offset": float(self.offset),
            "origin": self.origin.tolist(),
            "axis_u": self.axis_u.tolist(),
            "axis_v": self.axis_v.tolist(),
            "size": float(self.size),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "Plane":
        """Inverse of :meth:`to_dict`."""
        return cls(
            name=str(data["name"]),
            normal=np.asarray(data["normal"], dtype=float),
            offset=float(data["offset"]),
            origin=np.asarray(data["origin"], dtype=float),
            axis_u=np.asarray(data["axis_u"], dtype=float),
            axis_v=np.asarray(data["axis_v"], dtype=float),
            size=float(data["size"]),
        )


def _corner_planes(size: float = 1.0) -> tuple[Plane, Plane, Plane]:
    """The floor and the two walls of a room corner at the origin."""
    e = np.eye(3)
    o = np.zeros(3)
    return (
        Plane("floor", e[2].copy(), 0.0, o.copy(), e[0].copy(), e[1].copy(), size),
        Plane("wall_x", e[0].copy(), 0.0, o.copy(), e[1].copy(), e[2].copy(), size),
        Plane("wall_y", e[1].copy(), 0.0, o.copy(), e[0].copy(), e[2].copy(), size),
    )


@dataclass
class DemoScene:
    """Ground truth of the demo: shared intrinsics, per-view world-to-camera poses, the planes.

    ``K`` is ``3x3`` upper triangular, ``R`` is ``(n, 3, 3)`` and ``t`` is ``(n, 3)`` with
    ``x ≅ K (R[i] X + t[i])``; ``image_size`` is ``(width, height)``.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int]
    image_names: list[str]
    planes: tuple[Plane, ...]
    seed: int = 0
    output_dir: Path | None = field(default=None, compare=False)

    @property
    def n_views(self) -> int:
        """Number of views."""
        return int(self.R.shape[0])

    @property
    def corner(self) -> np.ndarray:
        """The 3-D point where the three planes meet."""
        n = np.stack([p.normal for p in self.planes])
        d = np.array([p.offset for p in self.planes])
        return np.linalg.solve(n, -d)

    def camera_centers(self) -> np.ndarray:
        """Camera centres ``C = -R^T t``, shape ``(n, 3)``."""
        return -np.einsum("nji,nj->ni", self.R, self.t)

    def optical_axes(self) -> np.ndarray:
        """Unit viewing directions in world coordinates (third rows of ``R``), ``(n, 3)``."""
        return self.R[:, 2, :].copy()

    def project(self, points: np.ndarray, view: int) -> tuple[np.ndarray, np.ndarray]:
        """Project world points ``(m, 3)`` into ``view``; returns pixels ``(m, 2)`` and depths."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        cam = pts @ self.R[view].T + self.t[view]
        depth = cam[:, 2]
        h = cam @ self.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            px = h[:, :2] / h[:, 2:3]
        return px, depth

    def relative_rotation_angles(self) -> np.ndarray:
        """Rotation angle in degrees between every pair of views, ``(n, n)``."""
        rel = np.einsum("aij,bkj->abik", self.R, self.R)
        tr = np.clip((np.trace(rel, axis1=2, axis2=3) - 1.0) / 2.0, -1.0, 1.0)
        return np.degrees(np.arccos(tr))

    def to_dict(self) -> dict:
        """JSON-serialisable ground truth."""
        return {
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "image_size": [int(v) for v in self.image_size],
            "image_names": list(self.image_names),
            "planes": [p.to_dict() for p in self.planes],
            "corner": self.corner.tolist(),
            "seed": int(self.seed),
            "convention": "world-to-camera, x ~ K (R X + t), pixel (0,0) is the top-left image corner",
        }

    def to_json(self, indent: int | None = 2) -> str:
        """Ground truth as a JSON string."""
        return json.dumps(self.to_dict(), indent=indent)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the ground truth JSON to ``path`` and return it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_json() + "\n")
        return path

    @classmethod
    def from_dict(cls, data: dict) -> "DemoScene":
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(
                K=np.asarray(data["K"], dtype=float),
                R=np.asarray(data["R"], dtype=float),
                t=np.asarray(data["t"], dtype=float),
                image_size=(int(data["image_size"][0]), int(data["image_size"][1])),
                image_names=[str(n) for n in data["image_names"]],
                planes=tuple(Plane.from_dict(p) for p in data["planes"]),
                seed=int(data.get("seed", 0)),
            )
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            raise ScrewcalError(f"invalid demo ground truth: {exc}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DemoScene":
        """Read a ground truth JSON written by :meth:`save`."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ScrewcalError(f"cannot read demo ground truth {path}: {exc}") from None
        scene = cls.from_dict(data)
        scene.output_dir = Path(path).parent
        return scene


# --------------------------------------------------------------------------------------------
# Cameras
# --------------------------------------------------------------------------------------------


def _check_args(n_views: object, image_size: object, seed: object) -> tuple[int, tuple[int, int], int]:
    """Validate the common arguments; raise :class:`ScrewcalError` on bad input."""
    if isinstance(n_views, bool) or not isinstance(n_views, (int, np.integer)):
        raise ScrewcalError(f"n_views must be an integer, got {n_views!r}")
    if n_views < 3:
        raise ScrewcalError(f"n_views must be at least 3, got {n_views}")
    if n_views > 100:
        raise ScrewcalError(f"n_views must be at most 100, got {n_views}")
    try:
        w, h = image_size  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ScrewcalError(f"image_size must be (width, height), got {image_size!r}") from None
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ScrewcalError(f"image_size must hold two integers, got {image_size!r}")
    if w <= 0 or h <= 0:
        raise ScrewcalError(f"image_size must be positive, got {(w, h)}")
    if w < 64 or h < 48 or w > 8192 or h > 8192:
        raise ScrewcalError(f"image_size must be between 64x48 and 8192x8192, got {w}x{h}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScrewcalError(f"seed must be a non-negative integer, got {seed!r}")
    return int(n_views), (int(w), int(h)), int(seed)


def demo_intrinsics(image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE) -> np.ndarray:
    """Demo calibration matrix for ``image_size``.

    At 1024x768 it is ``fx = 820``, ``fy = 800``, ``cx = 582`` (centre + 70),
    ``cy = 322`` (centre - 62), zero skew; other sizes scale these values.
    """
    _, (w, h), _ = _check_args(3, image_size, 0)
    sx = w / _REF_WIDTH
    sy = h / _REF_HEIGHT
    return np.array(
        [
            [_REF_FX * sx, 0.0, w / 2.0 + _REF_CX_OFFSET * sx],
            [0.0, _REF_FY * sx, h / 2.0 + _REF_CY_OFFSET * sy],
            [0.0, 0.0, 1.0],
        ]
    )


def _look_at_rotation(
    center: np.ndarray, target: np.ndarray, roll_deg: float, aim: np.ndarray | None = None
) -> np.ndarray:
    """World-to-camera rotation of a camera at ``center`` looking at ``target`` (z up, then roll).

    With ``aim`` (a camera-frame direction), the camera is turned so that ``target`` is seen
    along ``aim`` instead of along the optical axis (used to frame the target at the image
    centre rather than at the principal point).
    """
    f = target - center
    f = f / np.linalg.norm(f)
    right = np.cross(f, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    R = np.stack([right, down, f])
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R = roll @ R
    if aim is not None:
        m = np.asarray(aim, dtype=float) / np.linalg.norm(aim)
        axis = np.cross([0.0, 0.0, 1.0], m)
        sin_a, cos_a = np.linalg.norm(axis), m[2]
        if sin_a > 1e-12:
            k = axis / sin_a
            kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
            R = (np.eye(3) + sin_a * kx + (1.0 - cos_a) * kx @ kx) @ R
    return R


def demo_ground_truth(
    n_views: int = 10, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE, seed: int = 0
) -> DemoScene:
    """The demo's ground truth (same cameras as :func:`render_demo`) without rendering anything.

    Camera ``i`` sits at azimuth ``linspace(18, 72)[i]`` degrees (around the vertical, from the
    ``x`` wall towards the ``y`` wall) and an elevation cycling through 22, 56, 39 degrees, all
    jittered by a few degrees, at distance ~1.75 plane sizes from the scene centre
    ``(0.36, 0.36, 0.30)``.  Each camera looks at its own point, offset ~0.2 plane sizes from the
    centre perpendicular to its viewing direction in a golden-angle pattern, and frames that
    point at the image centre (not at the principal point); the roll is uniform in +-15 degrees.
    So the optical axes are pairwise skew and have no common point.  The RNG is
    ``numpy.random.default_rng(seed)``.
    """
    n_views, image_size, seed = _check_args(n_views, image_size, seed)
    rng = np.random.default_rng(seed)
    planes = _corner_planes(1.0)
    K = demo_intrinsics(image_size)

    az = np.linspace(*_AZIMUTH_RANGE, n_views) + rng.uniform(-3.0, 3.0, n_views)
    el = np.array([_ELEVATION_LEVELS[i % 3] for i in range(n_views)]) + rng.uniform(-4.0, 4.0, n_views)
    dist = _DISTANCE * (1.0 + rng.uniform(-0.08, 0.08, n_views))
    phase = np.radians(137.50776 * np.arange(n_views) + rng.uniform(-20.0, 20.0, n_views))
    radius = _AIM_OFFSET * (1.0 + rng.uniform(-0.15, 0.15, n_views))
    roll = rng.uniform(-_ROLL_MAX, _ROLL_MAX, n_views)

    a, e = np.radians(az), np.radians(el)
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)
    # Two unit vectors perpendicular to each viewing direction (horizontal and "up").
    side = np.stack([-np.sin(a), np.cos(a), np.zeros(n_views)], axis=1)
    up = np.cross(dirs, side)
    centre = np.asarray(_SCENE_CENTRE)
    centers = centre + dist[:, None] * dirs
    look = centre + radius[:, None] * (np.cos(phase)[:, None] * side + np.sin(phase)[:, None] * up)
    aim = np.linalg.solve(K, [image_size[0] / 2.0, image_size[1] / 2.0, 1.0])
    R = np.stack([_look_at_rotation(centers[i], look[i], roll[i], aim) for i in range(n_views)])
    t = -np.einsum("nij,nj->ni", R, centers)
    names = [f"view_{i:02d}.jpg" for i in range(n_views)]
    return DemoScene(K=K, R=R, t=t, image_size=image_size, image_names=names, planes=planes, seed=seed)


# --------------------------------------------------------------------------------------------
# Texture and rendering
# --------------------------------------------------------------------------------------------

_PLANE_TINTS = (
    np.array([1.00, 0.82, 0.62]),  # floor: warm
    np.array([0.62, 0.86, 1.00]),  # wall x: blue
    np.array([0.72, 1.00, 0.70]),  # wall y: green
)


def _texture(rng: np.random.Generator, size: int, tint: np.ndarray) -> np.ndarray:
    """One RGB uint8 texture: multi-scale coloured noise, random discs, triangles and dots."""
    img = np.zeros((size, size, 3), np.float32)
    for cell, weight in ((3, 0.35), (8, 0.6), (20, 0.8), (48, 0.9), (128, 0.7)):
        n = max(2, size // cell + 3)
        lum = rng.standard_normal((n, n)).astype(np.float32)
        col = rng.standard_normal((n, n, 3)).astype(np.float32) * 0.45
        layer = lum[..., None] + col
        img += weight * cv2.resize(layer, (size + 3 * cell, size + 3 * cell), interpolation=cv2.INTER_CUBIC)[
            cell : cell + size, cell : cell + size
        ]
    img = 128.0 + 32.0 * img / max(float(img.std()), 1e-6)
    img = np.clip(img * tint[None, None, :].astype(np.float32), 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(img)

    area = size * size
    n_discs = int(420 * area / 1024**2)
    radii = np.exp(rng.uniform(np.log(3.0), np.log(40.0), n_discs))
    centres = rng.uniform(0, size, (n_discs, 2))
    # Colours: a random brightness in the plane's tint mixed with a random hue.
    grey = rng.uniform(15, 240, (n_discs, 1)) * tint[None, :]
    colours = np.clip(0.55 * grey + 0.45 * rng.integers(0, 256, (n_discs, 3)), 0, 255)
    # Big discs first so small ones stay visible on top.
    for i in np.argsort(-radii):
        c = tuple(int(v) for v in colours[i])
        cv2.circle(img, (int(centres[i, 0] * 16), int(centres[i, 1] * 16)), int(radii[i] * 16), c, -1, cv2.LINE_AA, 4)
    n_tri = int(120 * area / 1024**2)
    for _ in range(n_tri):
        c0 = rng.uniform(0, size, 2)
        pts = (c0 + rng.uniform(-30, 30, (3, 2))) * 16
        c = tuple(int(v) for v in np.clip(0.6 * rng.uniform(15, 240) * tint + 0.4 * rng.integers(0, 256, 3), 0, 255))
        cv2.fillPoly(img, [pts.astype(np.int32).reshape(-1, 1, 2)], c, cv2.LINE_AA, 4)
    n_dots = int(1500 * area / 1024**2)
    dots = rng.uniform(0, size, (n_dots, 2))
    dark = rng.random(n_dots) < 0.5
    for (x, y), dk in zip(dots, dark):
        v = (20, 20, 20) if dk else (235, 235, 235)
        cv2.circle(img, (int(x * 16), int(y * 16)), int(rng.uniform(1.2, 2.5) * 16), v, -1, cv2.LINE_AA, 4)
    return img


def make_textures(seed: int = 0, size: int = _TEXTURE_SIZE) -> list[np.ndarray]:
    """The three plane textures (RGB uint8, ``size x size``) for ``seed``; deterministic."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 64 <= size <= 8192:
        raise ScrewcalError(f"texture size must be an integer in [64, 8192], got {size!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScrewcalError(f"seed must be a non-negative integer, got {seed!r}")
    return [_texture(np.random.default_rng([int(seed), 7919, k]), int(size), _PLANE_TINTS[k]) for k in range(3)]


def _background(width: int, height: int) -> np.ndarray:
    """Smooth grey gradient (RGB uint8)."""
    y = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
    x = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :]
    g = 150.0 - 50.0 * y + 12.0 * x
    return np.repeat(np.clip(g, 0, 255)[..., None], 3, axis=2).astype(np.uint8)


def _plane_homography(scene: DemoScene, view: int, plane: Plane, tex_size: int, ss: int) -> np.ndarray:
    """Homography from texture array coordinates to supersampled image array coordinates."""
    R, t = scene.R[view], scene.t[view]
    s = plane.size / tex_size
    # texture array index a -> plane coordinate (a + 0.5) * s
    tex_to_plane = np.array([[s, 0.0, 0.5 * s], [0.0, s, 0.5 * s], [0.0, 0.0, 1.0]])
    plane_to_cam = np.column_stack([R @ plane.axis_u, R @ plane.axis_v, R @ plane.origin + t])
    # COLMAP pixel coordinate u -> supersampled array coordinate ss * u - 0.5
    to_array = np.array([[ss, 0.0, -0.5], [0.0, ss, -0.5], [0.0, 0.0, 1.0]])
    return to_array @ scene.K @ plane_to_cam @ tex_to_plane


def _render(
    scene: DemoScene, view: int, textures: Sequence[np.ndarray], ss: int = _SUPERSAMPLE
) -> tuple[np.ndarray, np.ndarray]:
    """Render ``view``; returns the RGB image and the per-pixel plane label (-1 = background).

    The label map has the final resolution and reports the plane seen at each pixel centre.
    """
    w, h = scene.image_size
    W, H = w * ss, h * ss
    # Rays through the supersampled pixel centres, in camera coordinates.
    Kinv = np.linalg.inv(scene.K)
    us = (np.arange(W, dtype=np.float64) + 0.5) / ss
    vs = (np.arange(H, dtype=np.float64) + 0.5) / ss
    best = np.full((H, W), np.inf, dtype=np.float32)
    label = np.full((H, W), -1, dtype=np.int8)
    out = np.repeat(np.repeat(_background(w, h), ss, axis=0), ss, axis=1)
    R, t = scene.R[view], scene.t[view]
    for k, (plane, tex) in enumerate(zip(scene.planes, textures)):
        n_c = R @ plane.normal
        d_c = plane.offset - n_c @ t
        # n_c . (z * Kinv [u v 1]) + d_c = 0  ->  z = -d_c / (a u + b v + c)
        a, b, c = n_c @ Kinv
        denom = (a * us[None, :] + b * vs[:, None] + c).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.float32(-d_c) / denom
        Hm = _plane_homography(scene, view, plane, tex.shape[0], ss)
        rgba = np.dstack([tex, np.full(tex.shape[:2], 255, np.uint8)])
        warped = cv2.warpPerspective(
            rgba, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0)
        )
        visible = (warped[..., 3] >= 128) & (depth > 0) & (depth < best)
        best[visible] = depth[visible]
        label[visible] = k
        out[visible] = warped[..., :3][visible]
    image = cv2.resize(out, (w, h), interpolation=cv2.INTER_AREA) if ss > 1 else out
    centre_label = label[ss // 2 :: ss, ss // 2 :: ss] if ss > 1 else label
    return image, centre_label


def render_view(scene: DemoScene, view: int, textures: Sequence[np.ndarray] | None = None) -> np.ndarray:
    """Render one view of ``scene`` as an RGB uint8 image of ``scene.image_size``."""
    if not 0 <= int(view) < scene.n_views:
        raise ScrewcalError(f"view must be in [0, {scene.n_views}), got {view}")
    if textures is None:
        textures = make_textures(scene.seed)
    if len(textures) != len(scene.planes):
        raise ScrewcalError(f"need {len(scene.planes)} textures, got {len(textures)}")
    return _render(scene, int(view), textures)[0]


def render_demo(
    output_dir: str | os.PathLike,
    n_views: int = 10,
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
    seed: int = 0,
    jpeg_quality: int = 90,
    ground_truth_path: str | os.PathLike | None = None,
) -> DemoScene:
    """Render the demo views into ``output_dir`` (``view_00.jpg`` ...) and the ground truth to
    ``ground_truth_path`` (default ``output_dir/../ground_truth.json``: beside the images folder, never inside
    it, so that COLMAP's feature extractor sees images only).

    Returns the :class:`DemoScene` ground truth (identical to :func:`demo_ground_truth` with the
    same arguments, with ``output_dir`` set).  Deterministic for a given seed.
    """
    scene = demo_ground_truth(n_views, image_size, seed)
    if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, (int, np.integer)) or not 1 <= jpeg_quality <= 100:
        raise ScrewcalError(f"jpeg_quality must be an integer in [1, 100], got {jpeg_quality!r}")
    out = Path(output_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScrewcalError(f"cannot create output directory {out}: {exc}") from None
    textures = make_textures(seed)
    for i, name in enumerate(scene.image_names):
        image = _render(scene, i, textures)[0]
        if not cv2.imwrite(str(out / name), image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]):
            raise ScrewcalError(f"cannot write image {out / name}")
    scene.output_dir = out
    scene.save(Path(ground_truth_path) if ground_truth_path is not None else out.parent / "ground_truth.json")
    return scene


# --------------------------------------------------------------------------------------------
# Plane fitting
# --------------------------------------------------------------------------------------------


@dataclass
class PlaneFit:
    """A plane found by :func:`fit_planes`: ``normal · X + offset = 0`` and its inlier points."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray  # indices into the input points
    rms: float  # root-mean-square inlier distance
    mean_color: np.ndarray | None = None  # mean inlier colour when colours were given


def _as_points(points: object) -> np.ndarray:
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ScrewcalError("points must be a numeric (n, 3) array") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ScrewcalError(f"points must have shape (n, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ScrewcalError("points contain NaN or infinite values")
    return pts


def _refine_plane(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through ``pts`` (total least squares via SVD)."""
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[-1]
    return n, float(-n @ c)


def fit_planes(
    points: np.ndarray,
    colors: np.ndarray | None = None,
    n_planes: int = 3,
    seed: int = 0,
    threshold: float | None = None,
    n_iterations: int = 2000,
    min_inliers: int = 10,
) -> list[PlaneFit]:
    """Find the ``n_planes`` dominant planes of a point cloud by sequential RANSAC.

    Each round draws ``n_iterations`` random point triplets (vectorised, ``default_rng(seed)``),
    keeps the plane with most points within ``threshold``, refines it by total least squares on
    its inliers (twice), and removes those inliers before the next round.  ``threshold`` defaults
    to 1% of the cloud's robust extent (median distance to the median point), which suits SfM
    point clouds of arbitrary scale.  ``colors`` (``(n, 3)``, optional) only feeds
    ``PlaneFit.mean_color``.  Planes are returned largest first; normals are unit vectors.
    """
    pts = _as_points(points)
    if isinstance(n_planes, bool) or not isinstance(n_planes, (int, np.integer)) or n_planes < 1:
        raise ScrewcalError(f"n_planes must be a positive integer, got {n_planes!r}")
    if isinstance(n_iterations, bool) or not isinstance(n_iterations, (int, np.integer)) or n_iterations < 1:
        raise ScrewcalError(f"n_iterations must be a positive integer, got {n_iterations!r}")
    cols = None
    if colors is not None:
        cols = np.asarray(colors, dtype=float)
        if cols.ndim != 2 or cols.shape[0] != pts.shape[0]:
            raise ScrewcalError(f"colors must have shape ({pts.shape[0]}, k), got {cols.shape}")
    min_inliers = max(3, int(min_inliers))
    if pts.shape[0] < 3 * n_planes:
        raise ScrewcalError(f"need at least {3 * n_planes} points to fit {n_planes} planes, got {pts.shape[0]}")
    if threshold is None:
        scale = float(np.median(np.linalg.norm(pts - np.median(pts, axis=0), axis=1)))
        if scale <= 0:
            raise ScrewcalError("points are all identical; cannot fit planes")
        threshold = 0.01 * scale
    elif not np.isfinite(threshold) or threshold <= 0:
        raise ScrewcalError(f"threshold must be positive, got {threshold!r}")

    rng = np.random.default_rng(seed)
    remaining = np.arange(pts.shape[0])
    fits: list[PlaneFit] = []
    for _ in range(n_planes):
        m = remaining.size
        if m < max(3, min_inliers):
            raise ScrewcalError(f"only {m} points left after {len(fits)} planes; cannot fit {n_planes} planes")
        sub = pts[remaining]
        idx = rng.integers(0, m, (n_iterations, 3))
        p0, p1, p2 = sub[idx[:, 0]], sub[idx[:, 1]], sub[idx[:, 2]]
        normals = np.cross(p1 - p0, p2 - p0)
        norm = np.linalg.norm(normals, axis=1)
        ok = norm > 1e-12
        normals = normals[ok] / norm[ok, None]
        offsets = -np.einsum("ij,ij->i", normals, p0[ok])
        if normals.shape[0] == 0:
            raise ScrewcalError("all sampled point triplets are degenerate; cannot fit planes")
        counts = np.zeros(normals.shape[0], dtype=np.int64)
        chunk = max(1, 4_000_000 // max(m, 1))
        for s in range(0, normals.shape[0], chunk):
            dist = np.abs(sub @ normals[s : s + chunk].T + offsets[s : s + chunk])
            counts[s : s + chunk] = (dist < threshold).sum(axis=0)
        best = int(np.argmax(counts))
        n, d = normals[best], offsets[best]
        inl = np.abs(sub @ n + d) < threshold
        for _ in range(2):
            if inl.sum() < 3:
                break
            n, d = _refine_plane(sub[inl])
            inl = np.abs(sub @ n + d) < threshold
        if inl.sum() < min_inliers:
            raise ScrewcalError(f"plane {len(fits) + 1} has only {int(inl.sum())} inliers; cannot fit {n_planes} planes")
        n, d = _refine_plane(sub[inl])
        chosen = remaining[inl]
        rms = float(np.sqrt(np.mean((pts[chosen] @ n + d) ** 2)))
        mean_color = cols[chosen].mean(axis=0) if cols is not None else None
        fits.append(PlaneFit(normal=n, offset=d, inliers=chosen, rms=rms, mean_color=mean_color))
        remaining = remaining[~inl]
    return fits


def plane_angles(normals: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
    """Pairwise angles in degrees between plane normals, folded to ``[0, 90]``.

    For three normals the order is ``(0,1), (0,2), (1,2)``; in general it is
    ``itertools.combinations(range(k), 2)``.  Accepts ``PlaneFit``/``Plane`` objects too.
    """
    vecs = [getattr(v, "normal", v) for v in normals]
    try:
        n = np.asarray(vecs, dtype=float)
    except (TypeError, ValueError):
        raise ScrewcalError("normals must be a numeric (k, 3) array") from None
    if n.ndim != 2 or n.shape[1] != 3 or n.shape[0] < 2:
        raise ScrewcalError(f"normals must have shape (k>=2, 3), got {n.shape}")
    lengths = np.linalg.norm(n, axis=1)
    if not np.all(np.isfinite(lengths)) or np.any(lengths < 1e-12):
        raise ScrewcalError("normals must be finite and non-zero")
    n = n / lengths[:, None]
    i, j = np.array(list(combinations(range(n.shape[0]), 2))).T
    cosines = np.clip(np.abs(np.einsum("ij,ij->i", n[i], n[j])), 0.0, 1.0)
    return np.degrees(np.arccos(cosines))


def load_point_cloud(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PLY (or any trimesh-readable point cloud/mesh); returns points and RGB colours or None."""
    import trimesh

    try:
        geom = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises many types
        raise ScrewcalError(f"cannot read point cloud {path}: {exc}") from None
    if isinstance(geom, trimesh.Scene):
        geoms = list(geom.geometry.values())
        if not geoms:
            raise ScrewcalError(f"point cloud {path} is empty")
        geom = geoms[0]
    pts = np.asarray(getattr(geom, "vertices", np.empty((0, 3))), dtype=float)
    if pts.shape[0] == 0:
        raise ScrewcalError(f"point cloud {path} has no points")
    colors = None
    if isinstance(geom, trimesh.PointCloud):
        c = getattr(geom, "colors", None)
        if c is not None and len(c) == len(pts):
            colors = np.asarray(c)[:, :3].astype(np.uint8)
    else:
        vc = getattr(getattr(geom, "visual", None), "vertex_colors", None)
        if vc is not None and len(vc) == len(pts):
            colors = np.asarray(vc)[:, :3].astype(np.uint8)
    return pts, colors
