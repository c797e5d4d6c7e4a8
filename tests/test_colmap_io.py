"""colmap_io (reading F/E from a COLMAP database) and features.build_database; writing: test_database_write.py."""

from __future__ import annotations

import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from colmap_screwcal import colmap_io  # noqa: E402
from colmap_screwcal.colmap_io import (  # noqa: E402
    check_camera_model,
    database_fingerprint,
    read_database,
)
from colmap_screwcal.errors import ScrewcalError  # noqa: E402
from colmap_screwcal.features import build_database  # noqa: E402

C = pycolmap.TwoViewGeometryConfiguration


def _sign_free_dist(F, G):
    F = F / np.linalg.norm(F)
    G = G / np.linalg.norm(G)
    return min(np.linalg.norm(F - G), np.linalg.norm(F + G))


def _epipolar_distances(db_path, pair):
    """Point-to-epipolar-line distances (px) of the pair's stored inlier keypoints under pair.F."""
    with pycolmap.Database.open(str(db_path)) as db:
        g = db.read_two_view_geometry(pair.image_id1, pair.image_id2)
        m = np.asarray(g.inlier_matches)
        k1 = db.read_keypoints(pair.image_id1)[m[:, 0], :2].astype(float)
        k2 = db.read_keypoints(pair.image_id2)[m[:, 1], :2].astype(float)
    x1 = np.c_[k1, np.ones(len(k1))]
    x2 = np.c_[k2, np.ones(len(k2))]
    lines = x1 @ pair.F.T
    return np.abs(np.sum(x2 * lines, axis=1)) / np.linalg.norm(lines[:, :2], axis=1)


def _modify(db_path, fn):
    with pycolmap.Database.open(str(db_path)) as db:
        fn(db)


def _set_all_geometries(db, fn):
    pair_ids, geoms = db.read_two_view_geometries()
    for pid, g in zip(pair_ids, geoms):
        i1, i2 = pycolmap.pair_id_to_image_pair(pid)
        fn(i1, i2, g)
        db.update_two_view_geometry(i1, i2, g)


def _set_camera(db, camera_id, model, params):
    cam = db.read_camera(camera_id)
    cam.model = getattr(pycolmap.CameraModelId, model)
    cam.params = params
    db.update_camera(cam)


def _assert_one_line_error(excinfo, *fragments):
    msg = str(excinfo.value)
    assert isinstance(excinfo.value, ValueError)
    assert "\n" not in msg and msg.strip() == msg and msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


# ------------------------------------------------------------------------------------------ reading


def test_read_synthetic_single_camera(synthetic_database):
    s = synthetic_database
    result = read_database(s.database_path, reestimate=False)  # the stored F's
    cameras, pairs = result.cameras, result.pairs
    assert list(cameras) == [1] and list(pairs) == [1]
    cam = cameras[1]
    assert cam.model_name == "SIMPLE_RADIAL" and (cam.width, cam.height) == s.image_size
    np.testing.assert_allclose(cam.K, s.guess_K[1])
    assert cam.image_ids == sorted(s.camera_of_image)
    assert len(pairs[1]) == 15 and result.skipped == {}
    for p in pairs[1]:
        assert p.image_id1 < p.image_id2 and p.camera_id == 1
        assert p.source == "F" and p.config_name == "UNCALIBRATED" and p.num_inliers >= 30
        assert np.linalg.matrix_rank(p.F, tol=1e-9) == 2
        assert np.isclose(np.linalg.norm(p.F), 1.0)
        assert _epipolar_distances(s.database_path, p).max() < 1e-3
        assert _sign_free_dist(p.F, s.true_F(p.image_id1, p.image_id2)) < 1e-6


def test_read_multi_camera_groups_pairs_by_camera(synthetic_database_multi):
    s = synthetic_database_multi
    result = read_database(s.database_path, reestimate=False)
    cameras, pairs = result.cameras, result.pairs
    assert sorted(cameras) == [1, 2]
    assert not np.allclose(s.K[1], s.K[2])
    assert result.skipped == {"different_cameras": 25}
    for cid in (1, 2):
        assert len(pairs[cid]) == 10
        for p in pairs[cid]:
            assert s.camera_of_image[p.image_id1] == s.camera_of_image[p.image_id2] == cid
            assert _sign_free_dist(p.F, s.true_F(p.image_id1, p.image_id2)) < 1e-6
            assert _epipolar_distances(s.database_path, p).max() < 1e-3


def test_calibrated_pairs_converted_from_E(synthetic_database):
    s = synthetic_database
    K = s.K[1]

    def to_calibrated(db):
        _set_camera(db, 1, "PINHOLE", [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])

        def fn(i1, i2, g):
            P1, P2 = s.cam_from_world[i1], s.cam_from_world[i2]
            R = P2[:, :3] @ P1[:, :3].T
            t = P2[:, 3] - R @ P1[:, 3]
            tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
            g.config = C.CALIBRATED.value
            g.E = tx @ R
            g.F = np.random.default_rng(0).normal(size=(3, 3))  # must be ignored: E is authoritative

        _set_all_geometries(db, fn)

    _modify(s.database_path, to_calibrated)
    pairs = read_database(s.database_path, reestimate=False).pairs
    assert len(pairs[1]) == 15
    for p in pairs[1]:
        assert p.source == "E" and p.config_name == "CALIBRATED"
        assert _sign_free_dist(p.F, s.true_F(p.image_id1, p.image_id2)) < 1e-6
        assert _epipolar_distances(s.database_path, p).max() < 1e-3
    pairs = read_database(s.database_path, reestimate=True).pairs
    for p in pairs[1]:
        assert p.source == "reestimated" and p.config_name == "CALIBRATED"
        assert _sign_free_dist(p.F, s.true_F(p.image_id1, p.image_id2)) < 1e-4


def test_reestimate_from_inlier_keypoints(synthetic_database):
    s = synthetic_database
    pairs = read_database(s.database_path, reestimate=True).pairs
    assert len(pairs[1]) == 15
    for p in pairs[1]:
        assert p.source == "reestimated"
        assert np.linalg.matrix_rank(p.F, tol=1e-9) == 2
        assert _sign_free_dist(p.F, s.true_F(p.image_id1, p.image_id2)) < 1e-4
        assert _epipolar_distances(s.database_path, p).max() < 0.01


def test_skipped_configurations_and_inlier_threshold(synthetic_database):
    s = synthetic_database
    bad = [C.DEGENERATE, C.PLANAR, C.PANORAMIC, C.PLANAR_OR_PANORAMIC, C.WATERMARK, C.MULTIPLE, C.UNDEFINED]
    counter = iter(range(100))

    def fn(i1, i2, g):
        k = next(counter)
        if k < len(bad):
            g.config = bad[k].value

    _modify(s.database_path, lambda db: _set_all_geometries(db, fn))
    result = read_database(s.database_path)
    assert len(result.pairs[1]) == 15 - len(bad)
    assert result.skipped == {f"config_{c.name}": 1 for c in bad}
    result = read_database(s.database_path, min_inliers=10_000)
    assert result.pairs[1] == []
    assert result.skipped["too_few_inliers"] == 15 - len(bad)


def test_off_plane_support_counts_the_parallax_an_F_explains():
    rng = np.random.default_rng(7)
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.02, -0.15, 0.03]))[0]
    t = np.array([1.0, 0.1, 0.05])
    plane = np.c_[rng.uniform(-2, 2, (200, 2)), np.full(200, 6.0)]  # the plane Z = 6
    relief = np.c_[rng.uniform(-2, 2, (40, 2)), rng.uniform(3.0, 4.0, 40)]  # well off it
    X = np.r_[plane, relief]
    x1 = (K @ X.T).T
    x2 = (K @ (X @ R.T + t).T).T
    p1, p2 = x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]
    n = np.array([0, 0, 1.0])
    H = K @ (R + np.outer(t, n) / 6.0) @ np.linalg.inv(K)
    F = np.linalg.inv(K).T @ np.cross(np.eye(3), t) @ R @ np.linalg.inv(K)  # [t]x R, x2ᵀ F x1 = 0
    assert colmap_io.off_plane_support(F, H, p1, p2) == 40
    assert colmap_io.off_plane_support(F, H, p1[:200], p2[:200]) == 0  # the plane alone: no support
    F_wrong = np.cross(np.eye(3), [900.0, -300.0, 1.0]) @ H  # [e']x H: an F of the plane, not of the relief
    assert colmap_io.off_plane_support(F_wrong, H, p1, p2) < 10


def test_plane_dominated_pairs_used_through_their_off_plane_matches(synthetic_database):
    s = synthetic_database
    state = {}

    def fn(i1, i2, g):  # one pair labelled plane-dominated, COLMAP keeping only 25 "homography inliers"
        if not state:
            state["pair"] = (int(i1), int(i2))
            g.config = C.PLANAR_OR_PANORAMIC.value
            g.inlier_matches = np.asarray(g.inlier_matches)[:25]

    _modify(s.database_path, lambda db: _set_all_geometries(db, fn))
    result = read_database(s.database_path)
    used = {(p.image_id1, p.image_id2): p for p in result.pairs[1]}
    assert len(used) == 15 and state["pair"] in used
    p = used[state["pair"]]
    assert p.source == colmap_io.OFF_PLANE_SOURCE and p.config_name == "PLANAR_OR_PANORAMIC"
    assert _sign_free_dist(p.F, s.true_F(*state["pair"])) < 1e-4
    result = read_database(s.database_path, planar=False)
    assert len(result.pairs[1]) == 14 and result.skipped == {"config_PLANAR_OR_PANORAMIC": 1}
    result = read_database(s.database_path, min_inliers=10_000)  # too little off-plane support: skipped as such
    assert result.skipped.get("config_PLANAR_OR_PANORAMIC") == 1


def test_invalid_stored_F_is_reestimated_or_skipped(synthetic_database, monkeypatch):
    s = synthetic_database
    counter = iter(range(100))

    def fn(i1, i2, g):
        k = next(counter)
        if k == 0:
            g.F = np.full((3, 3), np.nan)
        elif k == 1:
            g.F = np.diag([1.0, 2.0, 3.0])  # rank 3
        elif k == 2:
            g.F = np.full((3, 3), np.inf)

    _modify(s.database_path, lambda db: _set_all_geometries(db, fn))
    result = read_database(s.database_path, reestimate=False)
    assert len(result.pairs[1]) == 15
    sources = sorted(p.source for p in result.pairs[1])
    assert sources.count("reestimated") == 3 and sources.count("F") == 12
    for p in result.pairs[1]:
        assert _sign_free_dist(p.F, s.true_F(p.image_id1, p.image_id2)) < 1e-4
    monkeypatch.setattr(colmap_io, "reestimate_fundamental", lambda *a, **k: None)
    result = read_database(s.database_path, reestimate=False)
    assert len(result.pairs[1]) == 12
    assert result.skipped == {"invalid_F": 3}


def test_reading_leaves_database_byte_identical(synthetic_database):
    before = database_fingerprint(synthetic_database.database_path)
    read_database(synthetic_database.database_path)
    read_database(synthetic_database.database_path, reestimate=True)
    assert database_fingerprint(synthetic_database.database_path) == before


# ------------------------------------------------------------------------------------------ bad input


def test_missing_database(tmp_path):
    path = tmp_path / "nope.db"
    with pytest.raises(ScrewcalError) as excinfo:
        read_database(path)
    _assert_one_line_error(excinfo, "database not found", str(path))
    assert not path.exists()  # pycolmap would create it: we must not


@pytest.mark.parametrize("content", [b"random", b"text", b"header"])
def test_corrupt_database(tmp_path, content):
    path = tmp_path / "corrupt.db"
    rng = np.random.default_rng(len(content))
    if content == b"random":
        data = rng.integers(0, 256, 8192, dtype=np.uint8).tobytes()
    elif content == b"text":
        data = b"this is not a database\n" * 50
    else:  # SQLite magic followed by garbage
        data = b"SQLite format 3\x00" + rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    path.write_bytes(data)
    before = database_fingerprint(path)
    with pytest.raises(ScrewcalError) as excinfo:
        read_database(path)
    _assert_one_line_error(excinfo, "not a readable COLMAP database", str(path))
    assert database_fingerprint(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corrupt.db"]


def test_empty_database(tmp_path):
    path = tmp_path / "empty.db"
    pycolmap.Database.open(str(path)).close()
    before = database_fingerprint(path)
    with pytest.raises(ScrewcalError) as excinfo:
        read_database(path)
    _assert_one_line_error(excinfo, "no images")
    assert database_fingerprint(path) == before


def test_database_without_two_view_geometries(synthetic_database):
    path = synthetic_database.database_path
    _modify(path, lambda db: db.clear_two_view_geometries())
    before = database_fingerprint(path)
    with pytest.raises(ScrewcalError) as excinfo:
        read_database(path)
    _assert_one_line_error(excinfo, "has no two-view geometries: run matching first")
    assert database_fingerprint(path) == before


@pytest.mark.parametrize(
    "model", ["OPENCV_FISHEYE", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "FOV", "THIN_PRISM_FISHEYE"]
)
def test_fisheye_camera_keypoints_undistorted_with_its_model(synthetic_database, model):
    # issue 10: a fisheye model that pycolmap can undo is applied to the keypoints before the F's, and named
    path = synthetic_database.database_path

    def fn(db):
        cam = pycolmap.Camera.create_from_model_name(1, model, 768.0, 640, 480)
        db.update_camera(cam)

    _modify(path, fn)
    before = database_fingerprint(path)
    result = read_database(path)
    assert result.cameras[1].undistorted_with == model
    assert all(p.source == "reestimated" for p in result.pairs[1])
    assert database_fingerprint(path) == before


def test_strong_distortion_undone_on_the_keypoints(synthetic_database):
    path = synthetic_database.database_path
    _modify(path, lambda db: _set_camera(db, 1, "SIMPLE_RADIAL", [768.0, 320.0, 240.0, 0.2]))
    before = database_fingerprint(path)
    result = read_database(path)
    assert result.cameras[1].undistorted_with == "SIMPLE_RADIAL"
    assert result.cameras[1].corner_distortion > 0.01
    assert database_fingerprint(path) == before


@pytest.mark.parametrize(
    "model,params",
    [
        ("SIMPLE_PINHOLE", [768.0, 320.0, 240.0]),
        ("PINHOLE", [768.0, 760.0, 320.0, 240.0]),
        ("SIMPLE_RADIAL", [768.0, 320.0, 240.0, 0.005]),
        ("RADIAL", [768.0, 320.0, 240.0, 0.005, 0.0]),
        ("OPENCV", [768.0, 760.0, 320.0, 240.0, -0.005, 0.0, 0.0, 0.0]),
        ("FULL_OPENCV", [768.0, 760.0, 320.0, 240.0] + [0.0] * 8),
    ],
)
def test_pinhole_like_models_accepted(model, params):
    cam = pycolmap.Camera.create_from_model_name(7, model, 768.0, 640, 480)
    cam.params = params
    check_camera_model(cam)


def test_distortion_message_names_value():
    cam = pycolmap.Camera.create_from_model_name(4, "OPENCV", 768.0, 640, 480)
    cam.params = [768.0, 768.0, 320.0, 240.0, -0.3, 0.0, 0.0, 0.0]
    with pytest.raises(ScrewcalError) as excinfo:
        check_camera_model(cam, max_distortion=colmap_io.MAX_CORNER_DISTORTION)
    _assert_one_line_error(excinfo, "camera 4 (OPENCV)", "limit 1%")
    value = 100 * colmap_io.max_corner_distortion(cam)
    assert f"{value:.3g}%" in str(excinfo.value)


# ------------------------------------------------------------------------------------------ features


def test_build_database_bad_input(tmp_path):
    with pytest.raises(ScrewcalError) as excinfo:
        build_database(tmp_path / "missing", tmp_path / "a.db")
    _assert_one_line_error(excinfo, "image folder not found")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("no images here")
    with pytest.raises(ScrewcalError) as excinfo:
        build_database(tmp_path / "empty", tmp_path / "a.db")
    _assert_one_line_error(excinfo, "no images in")
    with pytest.raises(ScrewcalError) as excinfo:
        build_database(tmp_path / "empty", tmp_path / "a.db", camera_mode="bogus")
    _assert_one_line_error(excinfo, "unknown camera_mode")
    assert not (tmp_path / "a.db").exists()


@pytest.mark.slow
def test_build_database_per_image_size(shared_data, tmp_path):
    import cv2

    src = shared_data / "fountain-P11" / "images"
    for sub, size in (("a", (480, 320)), ("b", (420, 280))):
        (tmp_path / "images" / sub).mkdir(parents=True)
        for name in ("0004.jpg", "0005.jpg", "0006.jpg"):
            im = cv2.imread(str(src / name))
            cv2.imwrite(str(tmp_path / "images" / sub / name), cv2.resize(im, size, interpolation=cv2.INTER_AREA))
    db = build_database(tmp_path / "images", tmp_path / "db.db", camera_mode="per_image_size", max_num_features=1500)
    result = read_database(db, min_inliers=15)
    cameras, pairs = result.cameras, result.pairs
    assert sorted((c.width, c.height) for c in cameras.values()) == [(420, 280), (480, 320)]
    for c in cameras.values():
        assert c.model_name == "SIMPLE_RADIAL" and len(c.image_ids) == 3
        np.testing.assert_allclose(c.params, [1.2 * c.width, c.width / 2, c.height / 2, 0.0])
        assert len(pairs[c.camera_id]) >= 2
    with pytest.raises(ScrewcalError) as excinfo:
        build_database(tmp_path / "images", db)
    _assert_one_line_error(excinfo, "database already exists")
