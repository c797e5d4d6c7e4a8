"""Synthetic scenes and estimators for the paper's §5 simulation protocol.

Protocol (Manning & Dyer, §5, with the choices the paper leaves open stated here):

* points uniform inside the unit sphere (10 to 100 of them);
* 6 or 7 cameras with one shared K, every point visible in (and in front of) every camera;
* 500×500 images; noise of magnitude uniform in [0, 2·mean] pixels in a uniform random direction;
* error(K, M) = frob(K/frob(K) − M/frob(M)).

Choices of this module (not in the paper): the K ranges of :func:`random_intrinsics`; the camera layout of
:func:`random_scene` (random positions at a distance chosen so that the sphere covers 50–90 % of the image,
each camera looking at its own random target near the centre with a random roll, so that the optical axes do
not all meet in one point, a layout that is degenerate for self-calibration); fundamental matrices from the
normalised 8-point algorithm (or its Sampson-refined version).

Conventions: F satisfies x2ᵀ F x1 = 0 in pixels; K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; poses are
world-to-camera, x ≅ K (R X + t); image_size = (width, height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.sparse
from scipy.spatial.transform import Rotation

from ..errors import ScrewcalError
from ..image_coords import check_image_size as _check_image_size
from ..fundamental import fundamental_8point, fundamental_refined
from ..screw_transform import skew

__all__ = [
    "Scene",
    "random_intrinsics",
    "random_scene",
    "project",
    "add_noise",
    "retinal_scene_size",
    "true_fundamental",
    "fundamental_8point",
    "fundamental_refined",
    "pair_fundamentals",
    "calibration_error",
    "ml_floor",
]


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ScrewcalError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
    if abs(K[1, 0]) > 0 or abs(K[2, 0]) > 0 or abs(K[2, 1]) > 0 or K[2, 2] == 0:
        raise ScrewcalError("K must be upper triangular with K[2, 2] != 0")
    return K / K[2, 2]


def random_intrinsics(rng: np.random.Generator, image_size=(500, 500)) -> np.ndarray:
    """Draw a random calibration matrix in "realistic ranges".

    fx is uniform in [500, 1200] px (for a 500-px image; the range scales with max(w, h)/500), fy = fx·u with
    u uniform in [0.9, 1.1], skew uniform in [-0.01, 0.01]·fx, and the principal point is the image centre
    plus a uniform offset in [-40, 40] px on each axis (also scaled with max(w, h)/500).

    Returns the 3×3 upper-triangular K in pixels.
    """
    w, h = _check_image_size(image_size)
    scale = max(w, h) / 500.0
    fx = rng.uniform(500.0, 1200.0) * scale
    fy = fx * rng.uniform(0.9, 1.1)
    skew = rng.uniform(-0.01, 0.01) * fx
    cx = w / 2 + rng.uniform(-40.0, 40.0) * scale
    cy = h / 2 + rng.uniform(-40.0, 40.0) * scale
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@dataclass
class Scene:
    """A synthetic scene: shared K, world-to-camera poses R (n, 3, 3), t (n, 3), points (m, 3)."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    points: np.ndarray
    image_size: tuple[float, float]

    @property
    def n_cameras(self) -> int:
        return int(self.R.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def centers(self) -> np.ndarray:
        """Camera centres in world coordinates, (n, 3)."""
        return -np.einsum("nji,nj->ni", self.R, self.t)


def _unit(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    v = rng.normal(size=(3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _look_at(center: np.ndarray, target: np.ndarray, roll: float, rng: np.random.Generator):
    z = target - center
    z = z / np.linalg.norm(z)
    while True:
        up = _unit(rng)
        x = np.cross(up, z)
        if np.linalg.norm(x) > 0.1:
            break
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])
    return R, -R @ center


def _project_points(K, R, t, X):
    """Pixels (m, 2) and depths (m,) of points X (m, 3) in one camera."""
    Xc = X @ R.T + t
    x = Xc @ K.T
    return x[:, :2] / x[:, 2:3], Xc[:, 2]


def random_scene(
    rng: np.random.Generator,
    n_points: int,
    n_cameras: int,
    image_size=(500, 500),
    K=None,
    fill=(0.5, 0.9),
    target_radius: float = 0.3,
    max_tries: int = 10000,
) -> Scene:
    """Draw a §5 scene: ``n_points`` uniform in the unit sphere, ``n_cameras`` that all see every point.

    Each camera sits in a uniformly random direction from the origin at a distance chosen so that the
    sphere's image covers a fraction, uniform in ``fill``, of min(w, h) (from the focal length of K); it looks
    at its own random target inside a ball of radius ``target_radius`` and has a uniformly random roll, so
    the optical axes do not all meet in one point. A camera is drawn again until every point projects
    inside the image and lies in front of it.

    K defaults to :func:`random_intrinsics`. ``fill`` is a (low, high) range, or one number.
    """
    w, h = _check_image_size(image_size)
    if int(n_points) != n_points or n_points < 1:
        raise ScrewcalError(f"n_points must be a positive integer, got {n_points!r}")
    if int(n_cameras) != n_cameras or n_cameras < 2:
        raise ScrewcalError(f"n_cameras must be an integer >= 2, got {n_cameras!r}")
    fill = np.broadcast_to(np.asarray(fill, dtype=float), (2,))
    if not (0 < fill[0] <= fill[1] <= 1.5):
        raise ScrewcalError(f"fill must lie in (0, 1.5], got {tuple(fill)}")
    K = random_intrinsics(rng, image_size) if K is None else _check_K(K)
    f = 0.5 * (K[0, 0] + K[1, 1])

    # uniform in the unit ball
    points = _unit(rng, int(n_points)) * rng.uniform(0.0, 1.0, size=(int(n_points), 1)) ** (1 / 3)

    Rs, ts = [], []
    for _ in range(int(n_cameras)):
        for _try in range(max_tries):
            s = rng.uniform(fill[0], fill[1])
            # sphere of radius 1 at distance d has image radius f / sqrt(d^2 - 1)
            d = np.sqrt(1.0 + (2.0 * f / (s * min(w, h))) ** 2)
            center = _unit(rng) * d
            target = _unit(rng) * target_radius * rng.uniform(0.0, 1.0) ** (1 / 3)
            R, t = _look_at(center, target, rng.uniform(-np.pi, np.pi), rng)
            x, depth = _project_points(K, R, t, points)
            if (
                np.all(depth > 1e-6)
                and np.all(x[:, 0] >= 0)
                and np.all(x[:, 0] <= w)
                and np.all(x[:, 1] >= 0)
                and np.all(x[:, 1] <= h)
            ):
                break
        else:  # pragma: no cover - only with absurd fill / K
            raise ScrewcalError(f"could not place a camera seeing every point in {max_tries} tries")
        Rs.append(R)
        ts.append(t)
    return Scene(K=K, R=np.array(Rs), t=np.array(ts), points=points, image_size=(w, h))


def project(scene: Scene) -> np.ndarray:
    """Noise-free pixel observations of every point in every camera, (n_cam, n_pts, 2)."""
    Xc = np.einsum("nij,mj->nmi", scene.R, scene.points) + scene.t[:, None, :]
    x = Xc @ np.asarray(scene.K).T
    return x[..., :2] / x[..., 2:3]


def add_noise(rng: np.random.Generator, x, mean_px: float) -> np.ndarray:
    """Move each observation by a magnitude uniform in [0, 2·mean_px] in a uniform random direction."""
    x = np.asarray(x, dtype=float)
    if x.ndim < 1 or x.shape[-1] != 2:
        raise ScrewcalError(f"observations must have a last axis of size 2, got shape {x.shape}")
    if not (np.isfinite(mean_px) and mean_px >= 0):
        raise ScrewcalError(f"mean_px must be a non-negative number, got {mean_px!r}")
    shape = x.shape[:-1]
    r = rng.uniform(0.0, 2.0 * mean_px, size=shape)
    a = rng.uniform(0.0, 2.0 * np.pi, size=shape)
    return x + np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def retinal_scene_size(x, image_size) -> float:
    """Smallest retinal scene size over the views: min over cameras of the points' bounding-box diagonal
    divided by the image diagonal (x is (n_cam, n_pts, 2))."""
    w, h = _check_image_size(image_size)
    x = np.asarray(x, dtype=float)
    ext = x.max(axis=1) - x.min(axis=1)
    return float(np.min(np.linalg.norm(ext, axis=-1)) / np.hypot(w, h))


def true_fundamental(K, R1, t1, R2, t2) -> np.ndarray:
    """F with x2ᵀ F x1 = 0 for world-to-camera poses (R1, t1), (R2, t2) sharing K; unit Frobenius norm."""
    K = _check_K(K)
    R1, R2 = np.asarray(R1, float), np.asarray(R2, float)
    t1, t2 = np.asarray(t1, float).reshape(3), np.asarray(t2, float).reshape(3)
    R = R2 @ R1.T
    t = t2 - R @ t1
    Kinv = np.linalg.inv(K)
    F = Kinv.T @ skew(t) @ R @ Kinv
    n = np.linalg.norm(F)
    if n == 0:
        raise ScrewcalError("the two cameras have the same centre: F is undefined")
    return F / n


def pair_fundamentals(x, method: str = "8point"):
    """Fundamental matrices of every pair i < j of the observations x (n_cam, n_pts, 2).

    Returns (Fs, pairs): Fs[k] maps image i to image j of pairs[k] = (i, j), i.e. x_jᵀ F x_i = 0.
    ``method`` is "8point" (normalised 8-point) or "refined" (Sampson-refined).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 3 or x.shape[2] != 2 or x.shape[0] < 2:
        raise ScrewcalError(f"observations must be (n_cam >= 2, n_pts, 2), got shape {x.shape}")
    est = {"8point": fundamental_8point, "refined": fundamental_refined}.get(method)
    if est is None:
        raise ScrewcalError(f"unknown F estimator {method!r}: use '8point' or 'refined'")
    Fs, pairs = [], []
    for i in range(x.shape[0]):
        for j in range(i + 1, x.shape[0]):
            Fs.append(est(x[i], x[j]))
            pairs.append((i, j))
    return Fs, pairs


def calibration_error(K, M) -> float:
    """The paper's error: frob(K/frob(K) − M/frob(M))."""
    K = np.asarray(K, dtype=float)
    M = np.asarray(M, dtype=float)
    if K.shape != (3, 3) or M.shape != (3, 3):
        raise ScrewcalError(f"K and M must be 3x3, got {K.shape} and {M.shape}")
    nk, nm = np.linalg.norm(K), np.linalg.norm(M)
    if not (np.isfinite(nk) and np.isfinite(nm)) or nk == 0 or nm == 0:
        raise ScrewcalError("K and M must be finite and non-zero")
    return float(np.linalg.norm(K / nk - M / nm))


def _tangent_basis(u):
    a = np.eye(3)[np.argmin(np.abs(u))]
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(u, b1)
    return np.stack([b1, b2], axis=1)


def ml_floor(scene: Scene, observations, K0=None, max_nfev: int = 200) -> np.ndarray:
    """ML floor: bundle adjustment of all points, poses and ONE shared 5-parameter K, started at the truth.

    Minimises the reprojection error of ``observations`` (n_cam, n_pts, 2) over (fx, fy, skew, cx, cy),
    the rotations (rotation-vector increments) and centres of cameras 1..n-1 and all 3-D points, with
    scipy.optimize.least_squares (trf, sparse Jacobian pattern, x_scale='jac'). Gauge: camera 0 is fixed
    and camera 1's centre stays at its initial distance from camera 0 (its direction has 2 parameters).
    Started at the scene's true structure and at K0 (default: the true K). Returns the refined K (pixels).
    """
    obs = np.asarray(observations, dtype=float)
    n, m = scene.n_cameras, scene.n_points
    if obs.shape != (n, m, 2):
        raise ScrewcalError(f"observations must have shape {(n, m, 2)}, got {obs.shape}")
    if not np.all(np.isfinite(obs)):
        raise ScrewcalError("observations contain NaN or infinite values")
    K0 = _check_K(scene.K if K0 is None else K0)
    k0 = np.array([K0[0, 0], K0[1, 1], K0[0, 1], K0[0, 2], K0[1, 2]])
    R0 = np.asarray(scene.R, float)
    C0 = scene.centers
    base = C0[1] - C0[0]
    dist = np.linalg.norm(base)
    u0 = base / dist
    B = _tangent_basis(u0)

    # parameter layout: [k (5) | rotvec 1..n-1 (3 each) | cam1 dir (2) | centres 2..n-1 (3 each) | points]
    i_rot = 5
    i_dir = i_rot + 3 * (n - 1)
    i_cen = i_dir + 2
    i_pts = i_cen + 3 * (n - 2)
    n_par = i_pts + 3 * m

    def unpack(p):
        k = p[:5]
        K = np.array([[k[0], k[2], k[3]], [0.0, k[1], k[4]], [0.0, 0.0, 1.0]])
        dR = Rotation.from_rotvec(p[i_rot:i_dir].reshape(n - 1, 3)).as_matrix()
        R = np.concatenate([R0[:1], dR @ R0[1:]])
        v = u0 + B @ p[i_dir:i_cen]
        C = np.concatenate([C0[:1], (C0[0] + dist * v / np.linalg.norm(v))[None],
                            p[i_cen:i_pts].reshape(n - 2, 3)])
        X = p[i_pts:].reshape(m, 3)
        return K, R, C, X

    def fun(p):
        K, R, C, X = unpack(p)
        Xc = np.einsum("nij,nmj->nmi", R, X[None, :, :] - C[:, None, :])
        x = Xc @ K.T
        return (x[..., :2] / x[..., 2:3] - obs).ravel()

    # Jacobian sparsity: residual rows (cam c, point q, coord) depend on k, cam c's pose, point q
    rows = np.arange(2 * n * m).reshape(n, m, 2)
    cam = np.broadcast_to(np.arange(n)[:, None, None], rows.shape).ravel()
    pt = np.broadcast_to(np.arange(m)[None, :, None], rows.shape).ravel()
    r = rows.ravel()
    ri, ci = [np.repeat(r, 5)], [np.tile(np.arange(5), r.size)]
    for c in range(1, n):
        sel = r[cam == c]
        cols = [i_rot + 3 * (c - 1) + np.arange(3)]
        cols.append(i_dir + np.arange(2) if c == 1 else i_cen + 3 * (c - 2) + np.arange(3))
        cols = np.concatenate(cols)
        ri.append(np.repeat(sel, cols.size))
        ci.append(np.tile(cols, sel.size))
    ri.append(np.repeat(r, 3))
    ci.append((i_pts + 3 * pt[:, None] + np.arange(3)).ravel())
    ri, ci = np.concatenate(ri), np.concatenate(ci)
    sparsity = scipy.sparse.coo_matrix((np.ones(ri.size), (ri, ci)), shape=(2 * n * m, n_par)).tocsr()
    sparsity.data[:] = 1

    p0 = np.concatenate([k0, np.zeros(3 * (n - 1)), np.zeros(2), C0[2:].ravel(),
                         np.asarray(scene.points, float).ravel()])
    res = scipy.optimize.least_squares(fun, p0, jac_sparsity=sparsity, x_scale="jac", method="trf",
                                       tr_solver="lsmr", tr_options={"atol": 1e-14, "btol": 1e-14, "maxiter": 4 * n_par},
                                       xtol=1e-10, ftol=1e-10, max_nfev=max_nfev)
    K, *_ = unpack(res.x)
    return K
