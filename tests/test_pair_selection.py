"""Tests of colmap_screwcal.pair_selection and of how colmap_io.read_database applies it (the cap, the
parallel re-estimation, the undistortion of keypoints of cameras that store distortion)."""

from __future__ import annotations

import importlib.util
import itertools
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from colmap_screwcal import colmap_io
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.pair_selection import select_pairs

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    """scripts/bench_scale.py as a module (its fast database generator)."""
    spec = importlib.util.spec_from_file_location("bench_scale", ROOT / "scripts" / "bench_scale.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _components(P: np.ndarray) -> int:
    nodes = sorted(set(P.ravel().tolist()))
    parent = {v: v for v in nodes}

    def find(v):
        while parent[v] != v:
            v = parent[v]
        return v

    for a, b in P:
        parent[find(a)] = find(b)
    return len({find(v) for v in nodes})


def _sign_free(F, G):
    F, G = F / np.linalg.norm(F), G / np.linalg.norm(G)
    return min(np.linalg.norm(F - G), np.linalg.norm(F + G))


# ------------------------------------------------------------------------------------------ select_pairs


def test_all_pairs_when_under_the_cap_or_uncapped():
    P = list(itertools.combinations(range(6), 2))
    q = np.arange(len(P)) + 30
    for cap in (None, 0, len(P), 1000):
        np.testing.assert_array_equal(select_pairs(P, q, cap), np.arange(len(P)))
    assert len(select_pairs([], [], 10)) == 0


def test_cap_coverage_connectivity_and_spread():
    rng = np.random.default_rng(3)
    n = 40
    P = np.array(list(itertools.combinations(range(100, 100 + n), 2)))  # any image ids
    q = rng.integers(30, 1000, len(P))
    sel = select_pairs(P, q, 90, min_pairs_per_image=3)
    assert len(sel) == 90 and np.all(np.diff(sel) > 0)
    deg = np.bincount(P[sel].ravel() - 100, minlength=n)
    assert deg.min() >= 3  # 3·40/2 = 60 ≤ 90: full coverage
    assert deg.max() <= 6  # the rest spread over the least-used images
    assert _components(P[sel]) == 1
    # among the equally spread choices the strong pairs win: far above a random choice of 90
    assert np.median(q[sel]) > np.median(q) + 150
    np.testing.assert_array_equal(sel, select_pairs(P, q, 90, min_pairs_per_image=3))  # deterministic


def test_strong_pairs_preferred_within_coverage():
    # a chain of weak pairs plus strong chords: the chords are taken wherever coverage allows
    n = 10
    P = np.array(list(itertools.combinations(range(n), 2)))
    q = np.where(np.abs(P[:, 0] - P[:, 1]) == 1, 40, 500)
    sel = select_pairs(P, q, 10, min_pairs_per_image=1)
    # coverage comes first: one weak pair may cover the last two images, all else is strong
    assert (q[sel] == 40).sum() <= 1
    assert np.bincount(P[sel].ravel(), minlength=n).min() >= 1


def test_partial_coverage_when_the_cap_is_small_and_connected_components():
    n = 30
    P = np.array(list(itertools.combinations(range(n), 2)))
    sel = select_pairs(P, np.full(len(P), 100), 15, min_pairs_per_image=3)
    assert len(sel) == 15
    assert np.bincount(P[sel].ravel(), minlength=n).min() == 1  # 15 pairs cover all 30 images once
    # two disconnected groups: the selection covers both
    A = list(itertools.combinations(range(10), 2))
    B = list(itertools.combinations(range(10, 20), 2))
    P2 = np.array(A + B)
    q2 = np.r_[np.full(len(A), 900), np.full(len(B), 40)]
    sel2 = select_pairs(P2, q2, 20, min_pairs_per_image=2)
    assert set(P2[sel2].ravel().tolist()) == set(range(20))


def test_preselected_count_first():
    P = np.array(list(itertools.combinations(range(8), 2)))
    q = np.full(len(P), 100)
    pre = [0, 5, 9]
    sel = select_pairs(P, q, 6, preselected=pre)
    assert set(pre) <= set(sel.tolist()) and len(sel) == 6
    np.testing.assert_array_equal(select_pairs(P, q, 2, preselected=pre), pre)


def test_bad_inputs():
    P = [(1, 2), (2, 3)]
    with pytest.raises(ScrewcalError):
        select_pairs(P, [1], 1)
    with pytest.raises(ScrewcalError):
        select_pairs(P, [1, np.nan], 1)
    with pytest.raises(ScrewcalError):
        select_pairs(P, [1, 2], -1)
    with pytest.raises(ScrewcalError):
        select_pairs(P, [1, 2], 1, preselected=[5])


# ------------------------------------------------------------------------------------------ read_database


def test_read_database_cap_reestimates_only_selected(synthetic_database):
    s = synthetic_database
    full = colmap_io.read_database(s.database_path, num_workers=1)
    assert full.total == {1: 15} and full.selected == {1: 15} and full.reestimated == {1: 15}
    capped = colmap_io.read_database(s.database_path, max_pairs_per_camera=7, num_workers=1)
    assert capped.total == {1: 15} and capped.selected == {1: 7} and capped.reestimated == {1: 7}
    assert len(capped.pairs[1]) == 7 and capped.skipped == {}
    assert capped.reestimate_time_s > 0 and capped.read_time_s >= capped.reestimate_time_s
    covered = {i for p in capped.pairs[1] for i in (p.image_id1, p.image_id2)}
    assert covered == set(s.camera_of_image)  # 7 pairs cover all 6 images
    by_ids = {(p.image_id1, p.image_id2): p.F for p in full.pairs[1]}
    for p in capped.pairs[1]:
        assert p.source == "reestimated"
        np.testing.assert_array_equal(p.F, by_ids[(p.image_id1, p.image_id2)])
    stored = colmap_io.read_database(s.database_path, reestimate=False, max_pairs_per_camera=7)
    assert stored.reestimated == {1: 0} and {p.source for p in stored.pairs[1]} == {"F"}
    with pytest.raises(ScrewcalError):
        colmap_io.read_database(s.database_path, max_pairs_per_camera=-3)
    with pytest.raises(ScrewcalError):
        colmap_io.read_database(s.database_path, num_workers=0)


def test_failed_pairs_are_replaced(synthetic_database, monkeypatch):
    s = synthetic_database
    real = colmap_io.reestimate_fundamental
    calls = []

    def flaky(p1, p2, **kw):
        calls.append(1)
        return None if len(calls) <= 2 else real(p1, p2, **kw)  # the first two fail

    monkeypatch.setattr(colmap_io, "reestimate_fundamental", flaky)
    r = colmap_io.read_database(s.database_path, max_pairs_per_camera=5, num_workers=1)
    assert r.selected == {1: 5} and r.reestimated == {1: 7} and r.skipped == {"invalid_F": 2}


def test_parallel_reestimation_identical_to_serial(synthetic_database, monkeypatch):
    monkeypatch.setattr(colmap_io, "MIN_PARALLEL_JOBS", 1)
    path = synthetic_database.database_path
    serial = colmap_io.read_database(path, num_workers=1)
    parallel = colmap_io.read_database(path, num_workers=2)
    assert serial.num_workers == 1 and parallel.num_workers == 2
    assert [(p.image_id1, p.image_id2) for p in serial.pairs[1]] == [(p.image_id1, p.image_id2) for p in parallel.pairs[1]]
    for a, b in zip(serial.pairs[1], parallel.pairs[1]):
        np.testing.assert_array_equal(a.F, b.F)


def test_result_is_a_frozen_dataclass(synthetic_database):
    r = colmap_io.read_database(synthetic_database.database_path, reestimate=False)
    with pytest.raises(Exception):
        r.cameras = {}
    with pytest.raises(TypeError):
        cameras, pairs = r  # noqa: F841  (attributes, not unpacking)


# ------------------------------------------------------------------------------------------ stored distortion


def _distorted_database(tmp_path, model, params, K, num_images=8):
    bench = _bench()
    cam = pycolmap.Camera.create_from_model_name(1, model, float(K[0, 0]), 1024, 768)
    cam.params = params
    np.testing.assert_allclose(cam.calibration_matrix(), K)
    db = tmp_path / f"{model}.db"
    gt = bench.make_scale_database(db, num_images, K=K, seed=5, stored_model=model, stored_params=params,
                                   distortion_camera=cam, outlier_fraction=0.0)
    return db, gt, cam, bench


def _true_F(gt, i1, i2):
    P1, P2 = gt["cam_from_world"][i1], gt["cam_from_world"][i2]
    R = P2[:, :3] @ P1[:, :3].T
    t = P2[:, 3] - R @ P1[:, 3]
    Kinv = np.linalg.inv(gt["K"])
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return Kinv.T @ tx @ R @ Kinv


def test_radial_distortion_undone_before_estimating_F(tmp_path):
    K = np.array([[950.0, 0, 530.0], [0, 950.0, 372.0], [0, 0, 1]])
    params = [950.0, 530.0, 372.0, -0.12, 0.03]  # RADIAL: ~8 % displacement at the corner
    db, gt, cam, _ = _distorted_database(tmp_path, "RADIAL", params, K)
    r = colmap_io.read_database(db, reestimate=False, num_workers=1)  # stored F's are never used here
    info = r.cameras[1]
    assert info.undistorted_with == "RADIAL" and info.corner_distortion > 0.05
    np.testing.assert_allclose(info.K, K)
    assert len(r.pairs[1]) == 28 and {p.source for p in r.pairs[1]} == {"reestimated"}
    with pycolmap.Database.open(str(db)) as d:
        for p in r.pairs[1]:
            assert _sign_free(p.F, _true_F(gt, p.image_id1, p.image_id2)) < 2e-2
            m = np.asarray(d.read_two_view_geometry(p.image_id1, p.image_id2).inlier_matches)
            x1 = colmap_io._undistort_pixels(cam, np.asarray(d.read_keypoints(p.image_id1))[m[:, 0], :2], K)
            x2 = colmap_io._undistort_pixels(cam, np.asarray(d.read_keypoints(p.image_id2))[m[:, 1], :2], K)
            res = np.einsum("ni,ij,nj->n", np.c_[x2, np.ones(len(x2))], p.F, np.c_[x1, np.ones(len(x1))])
            l1 = p.F @ np.c_[x1, np.ones(len(x1))].T
            assert np.median(np.abs(res) / np.hypot(l1[0], l1[1])) < 1.0  # point-line distance, px
    # the same keypoints read as if pinhole: the F's are off (the distortion matters)
    bench = _bench()
    db2 = tmp_path / "as_pinhole.db"
    bench.make_scale_database(db2, 8, K=K, seed=5, stored_model="SIMPLE_PINHOLE", stored_params=[950.0, 530.0, 372.0],
                              distortion_camera=cam, outlier_fraction=0.0)
    r2 = colmap_io.read_database(db2, num_workers=1)
    assert r2.cameras[1].undistorted_with is None
    err_pinhole = np.median([_sign_free(p.F, _true_F(gt, p.image_id1, p.image_id2)) for p in r2.pairs[1]])
    err_undist = np.median([_sign_free(p.F, _true_F(gt, p.image_id1, p.image_id2)) for p in r.pairs[1]])
    assert err_undist < 0.5 * err_pinhole


def test_fisheye_keypoints_undistorted(tmp_path):
    K = np.array([[900.0, 0, 512.0], [0, 905.0, 384.0], [0, 0, 1]])
    params = [900.0, 905.0, 512.0, 384.0, 0.02, -0.01, 0.0, 0.0]
    db, gt, cam, _ = _distorted_database(tmp_path, "OPENCV_FISHEYE", params, K, num_images=6)
    r = colmap_io.read_database(db, num_workers=1)
    assert r.cameras[1].undistorted_with == "OPENCV_FISHEYE"
    assert len(r.pairs[1]) == 15
    assert np.median([_sign_free(p.F, _true_F(gt, p.image_id1, p.image_id2)) for p in r.pairs[1]]) < 2e-2


def test_zero_distortion_and_refused_models():
    cam = pycolmap.Camera.create_from_model_name(3, "SIMPLE_RADIAL", 800.0, 640, 480)
    assert colmap_io.undistortion_model(cam) is None  # COLMAP's default guess, k = 0
    cam.params = [800.0, 320.0, 240.0, 0.2]
    colmap_io.check_camera_model(cam)  # strong distortion is undone, not refused
    assert colmap_io.undistortion_model(cam) == "SIMPLE_RADIAL"
    with pytest.raises(ScrewcalError, match="distortion"):
        colmap_io.check_camera_model(cam, max_distortion=colmap_io.MAX_CORNER_DISTORTION)
    eq = pycolmap.Camera.create_from_model_name(4, "EQUIRECTANGULAR", 800.0, 640, 320)
    with pytest.raises(ScrewcalError, match="non-perspective model EQUIRECTANGULAR"):
        colmap_io.check_camera_model(eq)


def test_pair_information_prefers_rotation_and_fills_missing_with_the_median():
    from colmap_screwcal.pair_selection import pair_information, rotation_contents

    K = np.array([[768.0, 0.0, 320.0], [0.0, 768.0, 240.0], [0.0, 0.0, 1.0]])
    yaw = lambda a: np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([0.1, 0.0, 1.0])
    Fs = [np.linalg.inv(K).T @ np.cross(np.eye(3), t) @ yaw(np.radians(a)) @ np.linalg.inv(K) for a in (0.0, 2.0, 8.0)]
    rot = rotation_contents(Fs + [None], (640, 480))
    assert rot[0] < 1e-12 < rot[1] < rot[2] and np.isnan(rot[3])
    info = pair_information(rot, [900, 300, 100, 400])
    assert info[0] < 1e-20  # a pure translation tells nothing of K, however well matched
    assert info[2] > info[1] > 0.0
    np.testing.assert_allclose(info[3], 400 * np.median(rot[:3]) ** 2)
    with pytest.raises(ScrewcalError):
        pair_information(rot, [1, 2])
    # in the selection it replaces the inlier counts: of two otherwise equal pairs the rotating one is taken
    P = [(1, 2), (1, 2)]
    assert select_pairs(P, [900, 100], 1, min_pairs_per_image=0).tolist() == [0]
    assert select_pairs(P, [900, 100], 1, min_pairs_per_image=0, information=[0.0, 1.0]).tolist() == [1]
    with pytest.raises(ScrewcalError, match="information"):
        select_pairs(P, [900, 100], 1, information=[-1.0, 1.0])


def test_read_database_ranks_by_information_except_in_near_pure_translation(synthetic_database):
    # the camera's median rotation over all its pairs is read before any selection; a camera below
    # min_rotation_deg (a street drive) keeps the inlier ranking, any other the information ranking
    from colmap_screwcal.pair_selection import pair_information, rotation_contents

    s = synthetic_database
    full = colmap_io.read_database(s.database_path, reestimate=False, num_workers=1)
    rot = full.cameras[1].median_rotation_deg
    assert rot is not None and rot > 1.0  # large rotations (a first-order measure: not an angle there)
    ids = [(p.image_id1, p.image_id2) for p in full.pairs[1]]
    inl = [p.num_inliers for p in full.pairs[1]]
    info = pair_information(rotation_contents([p.F for p in full.pairs[1]], full.cameras[1].image_size), inl)
    by_info = {ids[k] for k in select_pairs(ids, inl, 7, information=info)}
    by_inliers = {ids[k] for k in select_pairs(ids, inl, 7)}
    assert by_info != by_inliers  # the two rankings differ on this database, so the test below can fail
    got = lambda **kw: {(p.image_id1, p.image_id2) for p in colmap_io.read_database(
        s.database_path, reestimate=False, max_pairs_per_camera=7, num_workers=1, **kw).pairs[1]}
    assert got() == by_info
    assert got(min_rotation_deg=rot + 1.0) == by_inliers


def test_rotation_contents_are_the_bounded_share_of_f_a_translation_cannot_explain():
    from colmap_screwcal.fundamental import median_rotation_deg, rotation_from_symmetry
    from colmap_screwcal.image_coords import colmap_guess_K, normalising_transform
    from colmap_screwcal.pair_selection import rotation_contents

    rng = np.random.default_rng(11)
    Fs = [rng.normal(size=(3, 3)) for _ in range(5)] + [None, np.zeros((3, 3))]
    got = rotation_contents(Fs, (640, 480))
    T = normalising_transform((640, 480))
    for F, g in zip(Fs[:5], got):
        Fn = T.T @ F @ T
        np.testing.assert_allclose(g, np.linalg.norm(Fn + Fn.T) / (2 * np.linalg.norm(Fn)), rtol=1e-12)
        assert 0.0 <= g <= 1.0
    assert np.isnan(got[5]) and np.isnan(got[6])
    # the motion statistic: the median first-order angle under COLMAP's guess, the same core
    want = np.degrees(np.median([rotation_from_symmetry(F, colmap_guess_K((640, 480))) for F in Fs[:5]]))
    np.testing.assert_allclose(median_rotation_deg(np.stack(Fs[:5]), (640, 480)), want, rtol=1e-12)
