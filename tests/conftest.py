"""Shared fixtures: the real photographs of ../shared/data and small synthetic COLMAP databases.

Synthetic databases come from ``pycolmap.synthesize_dataset``. Its cameras all look at the scene centre,
a layout for which F does not determine the focal length (see ../shared/paper/NOTES.md), so every image
is re-rendered with its camera rotated about its own centre by a random 5–15° rotation Rᵢ, and with the
true K of its camera: keypoints are warped by Hᵢ = K_true Rᵢ K_syn⁻¹ and the stored two-view geometries
by F' = H2⁻ᵀ F H1⁻¹ (E' = R2 E R1ᵀ). The stored intrinsics are then replaced by COLMAP's default guess
(SIMPLE_RADIAL, f = 1.2·max(w, h), principal point at the image centre, k = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

import numpy as np  # noqa: E402
import pytest  # noqa: E402

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"

#: The synthesizer's own intrinsics (before re-rendering with the true K).
_K_SYN = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])

DEFAULT_TRUE_K = {
    1: np.array([[900.0, 0.0, 331.0], [0.0, 870.0, 236.0], [0.0, 0.0, 1.0]]),
    2: np.array([[620.0, 0.0, 305.0], [0.0, 640.0, 251.0], [0.0, 0.0, 1.0]]),
}


@dataclass
class SyntheticDatabase:
    """A synthetic COLMAP database and its ground truth.

    ``K`` (camera_id → true 3×3 K, pixels, COLMAP convention), ``image_size`` (width, height, the same for
    all cameras), ``cam_from_world`` (image_id → 3×4 [R | t] of the rotated true pose),
    ``camera_of_image`` (image_id → camera_id), ``rotations`` (image_id → the Rᵢ applied),
    ``reconstruction`` (pycolmap.Reconstruction with the rotated true poses, PINHOLE cameras with the
    true fx, fy, cx, cy, and the warped 2D points). The database's cameras hold COLMAP's default guess.
    """

    database_path: Path
    K: dict[int, np.ndarray]
    image_size: tuple[int, int]
    cam_from_world: dict[int, np.ndarray]
    camera_of_image: dict[int, int]
    rotations: dict[int, np.ndarray]
    reconstruction: pycolmap.Reconstruction
    guess_K: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def camera_ids(self) -> list[int]:
        return sorted(self.K)

    def true_F(self, image_id1: int, image_id2: int) -> np.ndarray:
        """F with x2ᵀ F x1 = 0 from the true K and poses, unit Frobenius norm."""
        P1, P2 = self.cam_from_world[image_id1], self.cam_from_world[image_id2]
        R1, t1, R2, t2 = P1[:, :3], P1[:, 3], P2[:, :3], P2[:, 3]
        R = R2 @ R1.T
        t = t2 - R @ t1
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        K1 = self.K[self.camera_of_image[image_id1]]
        K2 = self.K[self.camera_of_image[image_id2]]
        F = np.linalg.inv(K2).T @ tx @ R @ np.linalg.inv(K1)
        return F / np.linalg.norm(F)


def _random_rotation(rng: np.random.Generator, min_deg: float, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(min_deg, max_deg))
    ax = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * ax + (1 - np.cos(angle)) * ax @ ax


def _warp_points(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.c_[xy, np.ones(len(xy))] @ H.T
    return p[:, :2] / p[:, 2:3]


def _warp_keypoints(H: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """Warp COLMAP keypoints (x, y[, a11, a12, a21, a22]) by H, the affine shape by H's local Jacobian."""
    kp = np.asarray(kp, dtype=np.float64)
    out = kp.copy()
    xy = kp[:, :2]
    out[:, :2] = _warp_points(H, xy)
    if kp.shape[1] >= 6:
        p = np.c_[xy, np.ones(len(xy))] @ H.T  # (u, v, w)
        w = p[:, 2]
        # d(u/w)/dx = (H00 w - u H20) / w², etc.
        J = np.empty((len(xy), 2, 2))
        for r in range(2):
            for c in range(2):
                J[:, r, c] = (H[r, c] * w - p[:, r] * H[2, c]) / w**2
        A = kp[:, 2:6].reshape(-1, 2, 2)
        out[:, 2:6] = (J @ A).reshape(-1, 4)
    return out.astype(np.float32)


def make_synthetic_database(
    database_path: str | Path,
    *,
    num_cameras: int = 1,
    num_images_per_camera: int = 6,
    num_points3D: int = 150,
    true_K: dict[int, np.ndarray] | None = None,
    image_size: tuple[int, int] = (640, 480),
    rotation_deg: tuple[float, float] = (5.0, 15.0),
    seed: int = 0,
) -> SyntheticDatabase:
    """Build a synthetic database at ``database_path`` (must not exist); see the module docstring.

    Cameras get ids 1..num_cameras (one rig per camera); ``true_K`` defaults to DEFAULT_TRUE_K.
    All pairs (also across cameras) are UNCALIBRATED, with every shared point as an inlier match.
    """
    database_path = Path(database_path)
    if database_path.exists():
        raise FileExistsError(database_path)
    w, h = image_size
    rng = np.random.default_rng(seed)
    pycolmap.set_random_seed(seed)
    if true_K is None:
        true_K = {c: DEFAULT_TRUE_K[c] for c in range(1, num_cameras + 1)}
    ks = np.array(_K_SYN)
    ks[0, 2], ks[1, 2] = w / 2.0, h / 2.0
    options = pycolmap.SyntheticDatasetOptions(
        num_rigs=num_cameras,
        num_cameras_per_rig=1,
        num_frames_per_rig=num_images_per_camera,
        num_points3D=num_points3D,
        num_points2D_without_point3D=0,
        camera_model_id=pycolmap.CameraModelId.PINHOLE,
        camera_params=[ks[0, 0], ks[1, 1], ks[0, 2], ks[1, 2]],
        camera_width=w,
        camera_height=h,
        camera_has_prior_focal_length=False,
        match_config=pycolmap.SyntheticDatasetMatchConfig.EXHAUSTIVE,
        sensor_from_rig_rotation_stddev=0.0,
        sensor_from_rig_translation_stddev=0.0,
    )
    ks_inv = np.linalg.inv(ks)
    with pycolmap.Database.open(str(database_path)) as db:
        rec = pycolmap.synthesize_dataset(options, db)
        images = {int(im.image_id): im for im in db.read_all_images()}
        camera_of_image = {i: int(im.camera_id) for i, im in images.items()}
        if sorted(set(camera_of_image.values())) != sorted(true_K):
            raise AssertionError(f"synthesized cameras {sorted(set(camera_of_image.values()))} != {sorted(true_K)}")
        rotations = {i: _random_rotation(rng, *rotation_deg) for i in sorted(images)}
        Hs = {i: true_K[camera_of_image[i]] @ rotations[i] @ ks_inv for i in images}
        with pycolmap.DatabaseTransaction(db):
            for i in images:
                db.update_keypoints(i, _warp_keypoints(Hs[i], db.read_keypoints(i)))
            pair_ids, geoms = db.read_two_view_geometries()
            for pid, g in zip(pair_ids, geoms):
                i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(pid))
                H1, H2 = Hs[i1], Hs[i2]
                if g.F is not None:
                    g.F = np.linalg.inv(H2).T @ np.asarray(g.F) @ np.linalg.inv(H1)
                if g.E is not None:
                    g.E = rotations[i2] @ np.asarray(g.E) @ rotations[i1].T
                if g.H is not None:
                    g.H = H2 @ np.asarray(g.H) @ np.linalg.inv(H1)
                g.cam2_from_cam1 = None
                db.update_two_view_geometry(i1, i2, g)
            guess_K = {}
            for cam in db.read_all_cameras():
                f = 1.2 * max(w, h)
                cam.model = pycolmap.CameraModelId.SIMPLE_RADIAL
                cam.params = [f, w / 2.0, h / 2.0, 0.0]
                cam.has_prior_focal_length = False
                db.update_camera(cam)
                guess_K[int(cam.camera_id)] = np.array(cam.calibration_matrix())

    # Ground truth: rotate each camera about its centre, true PINHOLE intrinsics, warped 2D points.
    cam_from_world = {}
    for cid, cam in rec.cameras.items():
        K = true_K[int(cid)]
        cam.params = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    for i, im in rec.images.items():
        P = np.asarray(im.cam_from_world().matrix())
        R = rotations[int(i)]
        new = R @ P
        cam_from_world[int(i)] = new
        frame = rec.frames[im.frame_id]
        rig_from_world = np.asarray(frame.rig_from_world.matrix())  # sensor_from_rig is identity here
        frame.rig_from_world = pycolmap.Rigid3d(R @ rig_from_world)
        if im.num_points2D() > 0:
            H = Hs[int(i)]
            for p2d in im.points2D:
                p2d.xy = _warp_points(H, np.asarray(p2d.xy, dtype=float).reshape(1, 2))[0]
    return SyntheticDatabase(
        database_path=database_path,
        K={c: np.array(k, dtype=float) for c, k in true_K.items()},
        image_size=(w, h),
        cam_from_world=cam_from_world,
        camera_of_image=camera_of_image,
        rotations=rotations,
        reconstruction=rec,
        guess_K=guess_K,
    )


@pytest.fixture
def shared_data() -> Path:
    """Path to ../shared/data (the Strecha photographs); skips when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test photographs not available: {SHARED_DATA} does not exist")
    return SHARED_DATA


def distort_keypoints(database_path, model) -> None:
    """Distort every keypoint of a database in place with a distortion.DivisionModel (its distort_points): the
    images as a lens with that distortion would have given them."""
    from colmap_screwcal.distortion import distort_points

    with pycolmap.Database.open(str(database_path)) as db:
        with pycolmap.DatabaseTransaction(db):
            for im in db.read_all_images():
                kp = np.array(db.read_keypoints(im.image_id), dtype=np.float64)
                kp[:, :2] = distort_points(kp[:, :2], model)
                db.update_keypoints(im.image_id, kp.astype(np.float32))


def with_two_view_tracks(s, n: int, shift_px: float = 0.0, seed: int = 3):
    """A copy of a SyntheticDatabase's reconstruction whose first ``n`` points keep their first two observations
    only; with ``shift_px`` the second one's keypoint moves that far (a random direction, seeded): a mismatch no
    third view can expose. Returns (rec, the shortened point ids)."""
    rec = pycolmap.Reconstruction(s.reconstruction)
    rng = np.random.default_rng(seed)
    pids = sorted(rec.points3D)[:n]
    for pid in pids:
        els = [(int(e.image_id), int(e.point2D_idx)) for e in rec.points3D[pid].track.elements]
        for image_id, idx in els[2:]:
            rec.delete_observation(image_id, idx)
        if shift_px:
            image_id, idx = els[1]
            p2d = rec.image(image_id).points2D[idx]
            a = rng.uniform(0, 2 * np.pi)
            p2d.xy = np.asarray(p2d.xy) + shift_px * np.array([np.cos(a), np.sin(a)])
    return rec, pids


@pytest.fixture
def synthetic_database(tmp_path) -> SyntheticDatabase:
    """One camera (true K = DEFAULT_TRUE_K[1]), 6 images, 640×480, 150 points; stored K = default guess."""
    return make_synthetic_database(tmp_path / "synthetic.db", num_cameras=1, num_images_per_camera=6, seed=1)


@pytest.fixture
def synthetic_database_multi(tmp_path) -> SyntheticDatabase:
    """Two cameras with different true K (DEFAULT_TRUE_K[1], [2]), 5 images each; cross-camera pairs exist."""
    return make_synthetic_database(tmp_path / "synthetic_multi.db", num_cameras=2, num_images_per_camera=5, seed=2)


@pytest.fixture
def synthetic_database_factory(tmp_path):
    """Call with make_synthetic_database's keyword arguments; each call makes a new database in tmp_path."""
    counter = iter(range(1_000_000))

    def make(**kwargs) -> SyntheticDatabase:
        return make_synthetic_database(tmp_path / f"synthetic_{next(counter)}.db", **kwargs)

    return make
