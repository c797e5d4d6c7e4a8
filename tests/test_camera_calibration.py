"""calibrate_camera: exact recovery and trust on general motion, named degeneracies on orbit and translation,
the focal prior, the write-back model, bad inputs."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest

from colmap_screwcal.camera_calibration import CameraCalibrationOptions, calibrate_camera, image_blocks
from colmap_screwcal.colmap_io import CameraInfo, PairGeometry
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.research.synthetic import random_scene, true_fundamental
from colmap_screwcal.stages import camera_parameters

SIZE = (640, 480)
K_TRUE = np.array([[700.0, 0.0, 331.0], [0.0, 720.0, 236.0], [0.0, 0.0, 1.0]])


def _camera(model="SIMPLE_RADIAL", params=(768.0, 320.0, 240.0, 0.0)):
    K = np.array([[params[0], 0, params[1]], [0, params[0], params[2]], [0, 0, 1.0]])
    return CameraInfo(camera_id=1, model_name=model, width=SIZE[0], height=SIZE[1], params=np.array(params),
                      K=K, image_ids=list(range(1, 9)))


def _pairs(R, t, K=K_TRUE):
    out = []
    for i, j in combinations(range(len(R)), 2):
        F = true_fundamental(K, R[i], t[i], R[j], t[j])
        out.append(PairGeometry(image_id1=i + 1, image_id2=j + 1, camera_id=1, F=F, num_inliers=200,
                                config_name="UNCALIBRATED", source="F"))
    return out


def _look_at(centre, target, up=np.array([0.0, 0.0, 1.0])):
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ centre


def test_general_motion_is_recovered_exactly_and_trusted():
    scene = random_scene(np.random.default_rng(3), 50, 7, image_size=SIZE, K=K_TRUE)
    cc = calibrate_camera(_pairs(scene.R, scene.t), _camera())
    np.testing.assert_allclose(cc.K, K_TRUE, rtol=1e-6, atol=1e-4)
    assert cc.trusted and not cc.trust_reasons and not cc.degeneracies
    assert cc.focal_rel_std < 1e-4
    assert "zero_skew" in cc.model_constraints and "unit_aspect" not in cc.model_constraints
    assert cc.summary()["trusted"] is True
    assert not cc.forward_motion


def test_orbit_is_named_and_not_trusted():
    # a planar ring of cameras all looking at the centre (a turntable): every rotation axis is the ring's axis
    R, t = zip(*[_look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 0.0]), np.zeros(3))
                 for a in np.linspace(0, 2 * np.pi, 9)[:-1]])
    cc = calibrate_camera(_pairs(np.array(R), np.array(t)), _camera())
    assert not cc.trusted
    assert cc.trust_reasons
    assert cc.degeneracies and any(r.startswith("degenerate") for r in cc.trust_reasons), cc.degeneracies


def test_pure_translation_is_named_and_not_trusted():
    rng = np.random.default_rng(0)
    R = np.repeat(np.eye(3)[None], 6, axis=0)
    C = np.cumsum(rng.normal(size=(6, 3)) * [0.1, 0.1, 1.0], axis=0)
    t = -np.einsum("nij,nj->ni", R, C)
    with np.errstate(all="ignore"):
        cc = calibrate_camera(_pairs(R, t), _camera())
    assert not cc.trusted and cc.trust_reasons
    # named as forward motion (the pipeline's mapper "auto" maps it with the global mapper)
    assert cc.forward_motion and cc.summary()["forward_motion"] is True


def test_forward_motion_principal_point_clustered_covariance():
    """Forward motion with small turns: the principal point's test covariance is the stated one or the
    cluster-robust one over blocks of images, whichever is larger; exact F's give a clustered covariance of ~0."""
    import dataclasses

    rng = np.random.default_rng(4)
    n = 10
    yaw = np.radians(np.linspace(0.0, 0.8, n) + rng.uniform(-0.3, 0.3, n))
    R = np.array([[[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]] for a in yaw])
    C = np.c_[rng.uniform(-0.05, 0.05, n), rng.uniform(-0.05, 0.05, n), np.arange(n) * 1.0]
    t = -np.einsum("nij,nj->ni", R, C)
    camera = dataclasses.replace(_camera(), image_ids=list(range(1, n + 1)))
    with np.errstate(all="ignore"):
        cc = calibrate_camera(_pairs(R, t), camera, options=CameraCalibrationOptions(cluster_groups=5))
    assert cc.forward_motion
    J = cc.principal_point_cov_clustered
    assert J is not None and J.shape == (2, 2) and np.all(np.linalg.eigvalsh(J) >= -1e-9)
    assert np.sqrt(np.trace(J)) < 1e-4  # exact F's: zero residuals (to the fit's tolerance), px
    stated = np.asarray(cc.covariance)[3:5, 3:5]
    M = cc.principal_point_test_covariance()
    tiny = 1e-9 * np.trace(M)
    assert np.all(np.linalg.eigvalsh(M - stated) >= -tiny) and np.all(np.linalg.eigvalsh(M - J) >= -tiny)
    assert cc.summary()["principal_point_std_clustered_px"] is not None
    # a clustered covariance larger in one direction only: that direction inflated to it, the other kept,
    # M ⪰ S and M ⪰ J
    S = np.array([[4.0, 1.0], [1.0, 2.0]])
    J = np.array([[1.0, 0.0], [0.0, 9.0]])
    known = dataclasses.replace(cc, covariance=np.pad(S, ((3, 0), (3, 0))), principal_point_cov_clustered=J)
    M = known.principal_point_test_covariance()
    assert np.all(np.linalg.eigvalsh(M - S) >= -1e-9) and np.all(np.linalg.eigvalsh(M - J) >= -1e-9)
    assert M[1, 1] >= 9.0 - 1e-9 and abs(M[0, 0] - 4.0) < 2.0
    # scaled copies: the larger one exactly
    big = dataclasses.replace(cc, covariance=np.pad(S, ((3, 0), (3, 0))), principal_point_cov_clustered=3 * S)
    np.testing.assert_allclose(big.principal_point_test_covariance(), 3 * S)
    # fewer than 2 images a block, or disabled: none
    with np.errstate(all="ignore"):
        none = calibrate_camera(_pairs(R, t), camera, options=CameraCalibrationOptions(cluster_groups=0))
    assert none.principal_point_cov_clustered is None
    with pytest.raises(ScrewcalError, match="cluster_groups"):
        CameraCalibrationOptions(cluster_groups=-1).check()


def test_image_blocks_cut_the_images_into_contiguous_blocks():
    """Pairs are clustered by the block of their first image; blocks of at least 2 images, else none."""
    ids = [(1, 2), (2, 3), (3, 5), (5, 6), (6, 1), (4, 6)]  # six images; a pair may be stored either way round
    np.testing.assert_array_equal(image_blocks(ids, 3), [0, 0, 1, 2, 0, 1])  # blocks {1,2} {3,4} {5,6}
    assert image_blocks(ids, 4) is None  # fewer than 2 images a block
    assert image_blocks(ids, 1) is None and image_blocks(ids, 0) is None


def test_focal_prior_constrains_what_the_orbit_leaves_open():
    R, t = zip(*[_look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 0.0]), np.zeros(3))
                 for a in np.linspace(0, 2 * np.pi, 9)[:-1]])
    prior = 0.5 * (K_TRUE[0, 0] + K_TRUE[1, 1])
    cc = calibrate_camera(_pairs(np.array(R), np.array(t)), _camera(), focal_prior=prior)
    assert cc.focal_prior is not None and cc.focal_prior["focal_px"] == prior
    # a critical configuration: the F's hold no focal length, the prior's is K's, its σ unstated (nothing checks it)
    assert not cc.trusted and cc.critical and cc.focal_prior["focal_is_prior"] and cc.focal_prior["rests_on_prior"]
    assert cc.K[0, 0] == prior and cc.K_std[0, 0] == np.inf and cc.focal_rel_std == np.inf
    assert any("focal prior" in w and "unchecked" in w for w in cc.warnings)


def test_too_few_pairs_and_bad_options():
    scene = random_scene(np.random.default_rng(1), 50, 3, image_size=SIZE, K=K_TRUE)
    pairs = _pairs(scene.R, scene.t)
    with pytest.raises(ScrewcalError, match="only 2 usable"):
        calibrate_camera(pairs[:2], _camera())
    with pytest.raises(ScrewcalError, match="weights"):
        calibrate_camera(pairs, _camera(), options=CameraCalibrationOptions(weights="squared"))
    with pytest.raises(ScrewcalError, match="trust_sigmas"):
        CameraCalibrationOptions(trust_sigmas=-1).check()


def test_write_back_model_keeps_the_distortion_family():
    scene = random_scene(np.random.default_rng(3), 50, 7, image_size=SIZE, K=K_TRUE)
    pairs = _pairs(scene.R, scene.t)
    cc = calibrate_camera(pairs, _camera("SIMPLE_RADIAL", (768.0, 320.0, 240.0, -0.02)))
    model, params = camera_parameters(cc)
    assert model == "OPENCV"  # fx ≠ fy is resolved: SIMPLE_RADIAL cannot hold it
    np.testing.assert_allclose(params[:4], [700, 720, 331, 236], rtol=1e-5)
    assert params[4] == -0.02 and params[5:] == [0.0, 0.0, 0.0]
    cc_pin = calibrate_camera(pairs, _camera("PINHOLE", (768.0, 768.0, 320.0, 240.0)))
    assert camera_parameters(cc_pin)[0] == "PINHOLE"
    assert camera_parameters(cc, "PINHOLE")[0] == "PINHOLE"
    square = K_TRUE.copy()
    square[1, 1] = square[0, 0]
    cc_sq = calibrate_camera(_pairs(scene.R, scene.t, square), _camera())
    assert "unit_aspect" in cc_sq.model_constraints
    model, params = camera_parameters(cc_sq)
    assert model == "SIMPLE_RADIAL" and len(params) == 4


def test_optical_axes_through_one_point_are_named_and_the_focal_std_is_unbounded():
    # cameras on a wobbling ring, every optical axis through the origin (object capture)
    R, t = zip(*[_look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 0.3 * np.sin(3 * a)]), np.zeros(3))
                 for a in np.linspace(0, 2 * np.pi, 9)[:-1]])
    cc = calibrate_camera(_pairs(np.array(R), np.array(t)), _camera())
    assert any("optical axes meet" in d for d in cc.degeneracies), cc.degeneracies
    assert not cc.trusted and np.isinf(cc.focal_rel_std) and np.isinf(cc.K_std[0, 0])


def _yaw(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_rotation_from_symmetry_zero_for_translation_bounded_for_rotation():
    from colmap_screwcal.fundamental import rotation_from_symmetry

    rng = np.random.default_rng(7)
    wrong = np.array([[150.0, 0.0, 300.0], [0.0, 150.0, 250.0], [0.0, 0.0, 1.0]])
    for _ in range(5):
        t = rng.normal(size=3)
        F = true_fundamental(K_TRUE, np.eye(3), np.zeros(3), np.eye(3), t)
        assert rotation_from_symmetry(F, K_TRUE) < 1e-12 and rotation_from_symmetry(F, wrong) < 1e-12  # any K
        theta = np.radians(rng.uniform(0.5, 3.0))
        F = true_fundamental(K_TRUE, np.eye(3), np.zeros(3), _yaw(theta), t)
        assert theta / 2 * 0.99 <= rotation_from_symmetry(F, K_TRUE) <= theta * 1.01  # θ/2 … θ under the true K
    assert np.isnan(rotation_from_symmetry(np.zeros((3, 3)), K_TRUE))


def test_forward_motion_is_named_whatever_the_calibrated_focal():
    # the motion test's statistic needs no calibration: a drive measures below 1° under COLMAP's guess, however
    # wrong the F's focal (kitti-seq1's corner crop: 161 px for 707, screw angles above 1° under it)
    from colmap_screwcal.camera_calibration import median_rotation_deg

    rng = np.random.default_rng(5)
    n = 8
    R = np.array([_yaw(a) for a in np.radians(rng.uniform(-0.2, 0.2, n))])
    C = np.c_[rng.uniform(-0.05, 0.05, n), rng.uniform(-0.05, 0.05, n), np.arange(n) * 1.0]
    t = -np.einsum("nij,nj->ni", R, C)
    Fs = [p.F for p in _pairs(R, t)]
    assert median_rotation_deg(Fs, SIZE) < 0.4
    # an orbit measures far above it
    Ro, to = zip(*[_look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 0.5]), np.zeros(3))
                   for a in np.linspace(0, 2 * np.pi, 9)[:-1]])
    assert median_rotation_deg([p.F for p in _pairs(np.array(Ro), np.array(to))], SIZE) > 10.0
    assert median_rotation_deg([], SIZE) == np.inf
    # the camera's statistic over all its pairs (colmap_io) decides where given, whatever the used pairs say
    import dataclasses

    camera = dataclasses.replace(_camera(), median_rotation_deg=0.3)
    scene = random_scene(np.random.default_rng(3), 50, 7, image_size=SIZE, K=K_TRUE)
    cc = calibrate_camera(_pairs(scene.R, scene.t), camera)
    assert cc.forward_motion and not cc.trusted
    assert any("under COLMAP's focal guess" in d for d in cc.degeneracies), cc.degeneracies


def test_a_focal_prior_the_fundamental_matrices_contradict_is_not_used():
    # a crop keeps its photograph's EXIF: COLMAP's prior is ~2/3 of the true focal length; general motion
    # determines the focal, so the prior is contradicted and the camera calibrated without it
    scene = random_scene(np.random.default_rng(0), 200, 8, image_size=SIZE, K=K_TRUE)
    pairs = _pairs(scene.R, scene.t)
    free = calibrate_camera(pairs, _camera())
    wrong = calibrate_camera(pairs, _camera(), focal_prior=0.68 * K_TRUE[0, 0])
    assert wrong.focal_prior["contradicted"] and wrong.focal_prior["prior_sigmas_off"] > 3
    assert not wrong.focal_prior["rests_on_prior"]
    np.testing.assert_allclose(wrong.K, free.K, rtol=1e-9)
    assert wrong.trusted and any("contradicted" in w for w in wrong.warnings)
    right = calibrate_camera(pairs, _camera(), focal_prior=1.01 * K_TRUE[0, 0])
    assert not right.focal_prior["contradicted"] and right.focal_prior["prior_sigmas_off"] < 1
    assert abs(right.K[0, 0] / K_TRUE[0, 0] - 1) < 1e-3
    with pytest.raises(ScrewcalError, match="exif_contradiction_sigmas"):
        CameraCalibrationOptions(exif_contradiction_sigmas=0).check()
