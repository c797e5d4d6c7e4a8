"""Tests for the embedded demo scene: cameras, rendering, ground truth and plane fitting."""

import json

import cv2
import numpy as np
import pytest

from colmap_screwcal.demo_scene import (
    DemoScene,
    _render,
    demo_ground_truth,
    demo_intrinsics,
    fit_planes,
    load_point_cloud,
    make_textures,
    plane_angles,
    render_demo,
    render_view,
)
from colmap_screwcal.errors import ScrewcalError

SMALL = (320, 240)


@pytest.fixture(scope="module")
def textures():
    return make_textures(0)


@pytest.fixture(scope="module")
def scene():
    return demo_ground_truth(10, (1024, 768), 0)


def _axes_spread(scene: DemoScene) -> float:
    """RMS distance of the optical axes from their least-squares common point."""
    c = scene.camera_centers()
    d = scene.optical_axes()
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    x = np.linalg.solve(P.sum(0), np.einsum("nij,nj->i", P, c))
    r = np.einsum("nij,nj->ni", P, x - c)
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


# ------------------------------------------------------------------ ground truth / cameras


def test_intrinsics_anisotropic_off_centre(scene):
    K = scene.K
    w, h = scene.image_size
    assert np.allclose(np.tril(K, -1), 0) and K[2, 2] == 1
    assert K[0, 1] == 0
    assert abs(K[0, 0] - K[1, 1]) > 10
    assert abs(K[0, 2] - w / 2) > 50 and abs(K[1, 2] - h / 2) > 50
    assert np.allclose(demo_intrinsics((512, 384))[:2], K[:2] / 2)


def test_poses_are_rotations_and_cameras_face_all_planes(scene):
    R = scene.R
    assert R.shape == (10, 3, 3) and scene.t.shape == (10, 3)
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1)
    c = scene.camera_centers()
    for p in scene.planes:
        assert np.all(p.signed_distance(c) > 0.3)  # every camera sees every plane's front
    assert np.allclose(scene.corner, 0)
    n = np.stack([p.normal for p in scene.planes])
    assert np.allclose(n @ n.T, np.eye(3))


def test_optical_axes_do_not_meet(scene):
    assert _axes_spread(scene) > 0.1  # plane size is 1
    # rolls vary: the camera's x axis leaves the horizontal by different amounts
    tilt = np.degrees(np.arcsin(scene.R[:, 0, 2]))
    assert np.ptp(tilt) > 10 and np.all(np.abs(tilt) <= 15.5)


def test_relative_rotations_mostly_moderate(scene):
    A = scene.relative_rotation_angles()
    pairs = A[np.triu_indices(10, 1)]
    assert pairs.min() > 5
    assert np.mean((pairs >= 10) & (pairs <= 60)) > 0.8
    assert pairs.max() < 80


def test_ground_truth_is_seeded(scene):
    again = demo_ground_truth(10, (1024, 768), 0)
    assert np.array_equal(again.R, scene.R) and np.array_equal(again.t, scene.t)
    other = demo_ground_truth(10, (1024, 768), 1)
    assert not np.allclose(other.R, scene.R)
    assert scene.image_names[0] == "view_00.jpg" and scene.image_names[-1] == "view_09.jpg"


def test_json_round_trip(scene, tmp_path):
    data = json.loads(scene.to_json())
    assert data["image_size"] == [1024, 768]
    path = scene.save(tmp_path / "gt.json")
    back = DemoScene.load(path)
    assert np.allclose(back.K, scene.K) and np.allclose(back.R, scene.R) and np.allclose(back.t, scene.t)
    assert back.image_names == scene.image_names
    assert [p.name for p in back.planes] == [p.name for p in scene.planes]
    with pytest.raises(ScrewcalError):
        DemoScene.from_dict({"K": [[1]]})


# ------------------------------------------------------------------ rendering


def test_render_deterministic_and_seed_dependent(tmp_path):
    a = render_demo(tmp_path / "a", n_views=3, image_size=SMALL, seed=3)
    b = render_demo(tmp_path / "b", n_views=3, image_size=SMALL, seed=3)
    assert b.image_names == a.image_names
    for name in a.image_names:
        ia = cv2.imread(str(tmp_path / "a" / name))
        ib = cv2.imread(str(tmp_path / "b" / name))
        assert ia.shape == (SMALL[1], SMALL[0], 3)
        assert np.array_equal(ia, ib)
    gt = DemoScene.load(tmp_path / "ground_truth.json")
    assert not (tmp_path / "a" / "ground_truth.json").exists()  # nothing but images in the images folder
    ref = demo_ground_truth(3, SMALL, 3)
    assert np.allclose(gt.R, ref.R) and np.allclose(gt.K, ref.K)
    s0 = demo_ground_truth(3, SMALL, 0)
    assert not np.array_equal(render_view(s0, 0), render_view(s0, 0, make_textures(1)))


def test_textures_coloured_and_rich(textures):
    assert len(textures) == 3
    for tex in textures:
        assert tex.dtype == np.uint8 and tex.shape == (1024, 1024, 3)
        grey = cv2.cvtColor(tex, cv2.COLOR_RGB2GRAY).astype(float)
        assert grey.std() > 25
        # chroma is present
        assert np.mean(np.abs(tex[..., 0].astype(float) - tex[..., 2])) > 10
        # no repetition: the autocorrelation away from zero shift is small
        f = np.fft.rfft2(grey - grey.mean())
        ac = np.fft.irfft2(f * np.conj(f), s=grey.shape)
        ac /= ac[0, 0]
        ac[:24, :24] = ac[-24:, -24:] = ac[:24, -24:] = ac[-24:, :24] = 0
        assert ac.max() < 0.3
    means = np.array([t.reshape(-1, 3).mean(0) for t in textures])
    assert np.ptp(means[:, 0]) > 10  # the planes have distinct tints


def test_projection_matches_rendered_planes(scene, textures):
    rng = np.random.default_rng(5)
    for view in (0, 4, 9):
        img, label = _render(scene, view, textures)
        h, w = label.shape
        assert (w, h) == scene.image_size
        # the corner: all three planes meet within a few pixels of its projection
        px, depth = scene.project(scene.corner[None], view)
        assert depth[0] > 0
        c, r = np.floor(px[0]).astype(int)
        patch = label[r - 4 : r + 5, c - 4 : c + 5]
        assert set(np.unique(patch)) == {0, 1, 2}
        for k, plane in enumerate(scene.planes):
            ab = rng.uniform(0.03, 0.97, (400, 2)) * plane.size
            X = plane.origin + ab[:, :1] * plane.axis_u + ab[:, 1:] * plane.axis_v
            px, _ = scene.project(X, view)
            inside = (px[:, 0] > 2) & (px[:, 0] < w - 2) & (px[:, 1] > 2) & (px[:, 1] < h - 2)
            cols = np.floor(px[inside]).astype(int)
            assert inside.sum() > 100
            assert np.mean(label[cols[:, 1], cols[:, 0]] == k) > 0.97
            # colours: the image at the projection equals the (blurred) texture at the plane point,
            # and a half-pixel shift of the sampling position matches worse (pixel convention)
            blur_img = cv2.GaussianBlur(img, (0, 0), 0.8).astype(np.float32)
            blur_tex = cv2.GaussianBlur(textures[k], (0, 0), 2.0).astype(np.float32)
            tex_px = (ab[inside] / plane.size * blur_tex.shape[0] - 0.5).astype(np.float32)
            tv = cv2.remap(blur_tex, tex_px[:, 0:1], tex_px[:, 1:2], cv2.INTER_LINEAR)[:, 0].ravel()
            corr = {}
            for shift in (-0.5, 0.0, 0.5):
                q = (px[inside] - 0.5 + shift).astype(np.float32)
                iv = cv2.remap(blur_img, q[:, 0:1], q[:, 1:2], cv2.INTER_LINEAR)[:, 0].ravel()
                corr[shift] = np.corrcoef(tv, iv)[0, 1]
            assert corr[0.0] > 0.95, (view, k, corr)
            assert corr[0.0] > max(corr[-0.5], corr[0.5]) + 0.005, (view, k, corr)
            # beyond the patch's far edges the plane is not drawn (background)
            ab_out = np.column_stack([rng.uniform(1.05, 1.3, 200), rng.uniform(0.1, 0.9, 200)]) * plane.size
            X = plane.origin + ab_out[:, :1] * plane.axis_u + ab_out[:, 1:] * plane.axis_v
            px, _ = scene.project(X, view)
            inside = (px[:, 0] > 0) & (px[:, 0] < w) & (px[:, 1] > 0) & (px[:, 1] < h)
            cols = np.floor(px[inside]).astype(int)
            assert np.all(label[cols[:, 1], cols[:, 0]] != k)


def test_every_view_sees_most_of_the_scene(scene, textures):
    for view in range(scene.n_views):
        _, label = _render(scene, view, textures)
        frac = np.array([(label == k).mean() for k in range(3)])
        assert np.all(frac > 0.08), (view, frac)
        assert (label == -1).mean() < 0.6


def test_background_is_smooth(scene, textures):
    img, label = _render(scene, 0, textures)
    bg = (label == -1)
    bg = cv2.erode(bg.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    lap = np.abs(cv2.Laplacian(img[..., 1].astype(np.float32), cv2.CV_32F))
    assert bg.sum() > 1000 and lap[bg].max() < 8


# ------------------------------------------------------------------ plane fitting


def _synthetic_cloud(seed: int, noise: float, n_per_plane: int = 800, n_out: int = 150, scale: float = 7.3):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    pts, labels = [], []
    for k in range(3):
        p = rng.uniform(0, 1, (n_per_plane, 3))
        p[:, k] = 0
        pts.append(p)
        labels += [k] * n_per_plane
    pts = np.vstack(pts) + rng.normal(0, noise, (3 * n_per_plane, 3))
    pts = np.vstack([pts, rng.uniform(0, 1, (n_out, 3))])
    offset = np.array([3.0, -1.0, 2.0])
    cloud = scale * pts @ q.T + offset
    colors = rng.integers(0, 256, (cloud.shape[0], 3))
    normals = q.T  # rows: rotated coordinate axes
    return cloud, colors, normals, q, offset, scale


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_planes_recovers_corner(seed):
    cloud, colors, normals, q, offset, scale = _synthetic_cloud(seed, noise=0.004)
    fits = fit_planes(cloud, colors, n_planes=3, seed=0)
    assert len(fits) == 3
    found = np.stack([f.normal for f in fits])
    assert np.allclose(np.linalg.norm(found, axis=1), 1)
    # each true normal is matched by one found normal (up to sign)
    match = np.abs(found @ q)
    assert np.all(match.max(axis=0) > np.cos(np.radians(0.5)))
    assert sorted(np.argmax(match, axis=1).tolist()) == [0, 1, 2]
    angles = plane_angles(found)
    assert angles.shape == (3,)
    assert np.all(np.abs(angles - 90) < 0.5)
    for f in fits:
        assert 600 < len(f.inliers) < 1000
        assert f.mean_color is not None and f.mean_color.shape == (3,)
        assert f.rms < 0.02 * scale
        # the plane passes through the corner (the offset point)
        assert abs(f.normal @ offset + f.offset) < 0.02 * scale


def test_fit_planes_seeded():
    cloud, _, _, _, _, _ = _synthetic_cloud(4, noise=0.004)
    a = fit_planes(cloud, seed=3)
    b = fit_planes(cloud, seed=3)
    for fa, fb in zip(a, b):
        assert np.array_equal(fa.normal, fb.normal) and np.array_equal(fa.inliers, fb.inliers)
        assert fa.mean_color is None


def test_plane_angles():
    n = np.array([[1, 0, 0], [0, 2, 0], [1, 1, 0]], float)
    assert np.allclose(plane_angles(n), [90, 45, 45])
    assert np.allclose(plane_angles([[0, 0, 1], [0, 0, -1]]), [0])
    assert np.all(plane_angles(np.random.default_rng(0).standard_normal((5, 3))) <= 90)


def test_load_point_cloud_ply(tmp_path):
    import trimesh

    pts = np.random.default_rng(0).uniform(size=(50, 3))
    cols = np.full((50, 4), [10, 20, 30, 255], np.uint8)
    trimesh.PointCloud(pts, colors=cols).export(tmp_path / "p.ply")
    p, c = load_point_cloud(tmp_path / "p.ply")
    assert np.allclose(p, pts) and c.shape == (50, 3) and np.all(c[0] == [10, 20, 30])
    with pytest.raises(ScrewcalError):
        load_point_cloud(tmp_path / "missing.ply")


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize("n_views", [2, 0, -1, 2.5, "10", True])
def test_bad_n_views(n_views, tmp_path):
    with pytest.raises(ScrewcalError):
        demo_ground_truth(n_views)
    with pytest.raises(ScrewcalError):
        render_demo(tmp_path, n_views=n_views)


@pytest.mark.parametrize("size", [(0, 768), (1024, 0), (-1, 10), (1024,), "big", (10.5, 20), None])
def test_bad_image_size(size, tmp_path):
    with pytest.raises(ScrewcalError):
        demo_ground_truth(10, size)
    with pytest.raises(ScrewcalError):
        render_demo(tmp_path, image_size=size)
    assert not list(tmp_path.glob("*.jpg"))


def test_bad_fit_inputs():
    with pytest.raises(ScrewcalError):
        fit_planes(np.zeros((10, 2)))
    with pytest.raises(ScrewcalError):
        fit_planes(np.full((20, 3), np.nan))
    with pytest.raises(ScrewcalError):
        fit_planes(np.zeros((5, 3)))
    with pytest.raises(ScrewcalError):
        fit_planes(np.random.default_rng(0).uniform(size=(30, 3)), n_planes=0)
    with pytest.raises(ScrewcalError):
        fit_planes(np.random.default_rng(0).uniform(size=(30, 3)), colors=np.zeros((3, 3)))
    with pytest.raises(ScrewcalError):
        plane_angles([[1, 0, 0]])
    with pytest.raises(ScrewcalError):
        plane_angles([[1, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError):  # ScrewcalError is a ValueError
        demo_ground_truth(1)


# ------------------------------------------------------------------ real COLMAP


@pytest.mark.slow
def test_colmap_reconstructs_right_angles(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    pycolmap.logging.minloglevel = 2
    pycolmap.logging.logtostderr = True
    scene = render_demo(tmp_path / "images", 10, (512, 384), seed=0)
    K = scene.K
    db = tmp_path / "db.db"
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = 2
    ext.sift.max_num_features = 1500
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    pycolmap.extract_features(
        db, tmp_path / "images", camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu,
    )
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = 2
    pycolmap.match_exhaustive(db, matching_options=mo, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = 2
    opts.random_seed = 0
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    recs = pycolmap.incremental_mapping(db, tmp_path / "images", tmp_path / "sparse", opts)
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    assert rec.num_reg_images() == 10
    pts = np.array([p.xyz for p in rec.points3D.values()])
    fits = fit_planes(pts, n_planes=3, seed=0)
    assert sum(len(f.inliers) for f in fits) > 0.9 * len(pts)
    assert np.all(np.abs(plane_angles(fits) - 90) < 1.0)
