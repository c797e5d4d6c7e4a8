"""The post-mapping fusion: known answers of the Gaussian fusion, the χ² gate, and a real bundle adjustment."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest
from scipy.special import chdtrc, log_ndtr

from colmap_screwcal import intrinsics_fusion as fz
from colmap_screwcal.errors import ScrewcalError
from conftest import with_two_view_tracks


def _obs(name, z, cov, H=None):
    z = np.asarray(z, float)
    return fz.GaussianObservation(name, z, np.eye(4) if H is None else np.asarray(H, float), np.asarray(cov, float))


def _add_keypoint_noise(rec, sigma_px: float, seed: int) -> None:
    """Gaussian noise of ``sigma_px`` on every keypoint of ``rec`` (in place), seeded."""
    rng = np.random.default_rng(seed)
    for image_id in rec.reg_image_ids():
        for p in rec.image(image_id).points2D:
            p.xy = np.asarray(p.xy) + rng.normal(0.0, sigma_px, 2)


def _distort_keypoints_radially(rec, K, k1: float, k2: float = 0.0) -> None:
    """Every keypoint of ``rec`` moved by radial distortion k1, k2 on K's focal-normalised coordinates (in
    place)."""
    f = np.array([K[0, 0], K[1, 1]])
    for image_id in rec.reg_image_ids():
        for p in rec.image(image_id).points2D:
            x = (np.asarray(p.xy) - K[:2, 2]) / f
            r2 = x @ x
            p.xy = K[:2, 2] + f * x * (1 + k1 * r2 + k2 * r2 * r2)


def _noisy_off_focal_copy(s):
    """A copy of the synthetic reconstruction with 0.5 px keypoint noise (seeded) and its focal length 0.5 % off."""
    rec = pycolmap.Reconstruction(s.reconstruction)
    cid = s.camera_ids[0]
    _add_keypoint_noise(rec, 0.5, 7)
    cam = rec.cameras[cid]
    params = np.asarray(cam.params, float)
    params[list(cam.focal_length_idxs())] *= 1.005
    cam.params = params
    return rec, cid


def test_two_consistent_sources_give_the_information_weighted_mean():
    a = _obs("bundle_adjustment", [1000, 1010, 500, 400], np.diag([4.0, 4, 1, 1]))
    b = _obs("screwcal", [1002, 1012, 501, 399], np.diag([4.0, 4, 9, 9]))
    res = fz.fuse(a, [b], scale=1000.0, options=fz.FusionOptions(regulariser_sigma=1e6))
    assert res.used == ["bundle_adjustment", "screwcal"] and not res.rejected
    np.testing.assert_allclose(res.x, [1001, 1011, 500.1, 399.9], atol=1e-6)
    np.testing.assert_allclose(np.diag(res.cov), [2, 2, 0.9, 0.9], rtol=1e-6)


def test_a_contradicted_source_is_left_out():
    a = _obs("bundle_adjustment", [1000, 1000, 500, 400], np.eye(4))
    wrong = _obs("screwcal", [1050, 1050, 500, 400], np.eye(4))  # 50σ off
    res = fz.fuse(a, [wrong], scale=1000.0)
    assert res.used == ["bundle_adjustment"] and "screwcal" in res.rejected
    stat, threshold, dof = res.tests["screwcal"]
    assert dof == 4 and stat > threshold
    np.testing.assert_allclose(res.x, a.z, atol=1e-3)


def test_single_focal_and_missing_principal_point_observations():
    # bundle adjustment of a single-focal model observes (fx + fy) / 2 only and here nothing of the principal
    # point: the screwcal source supplies the rest, the centre prior is tested on what it observes
    H = np.array([[0.5, 0.5, 0, 0]])
    a = fz.GaussianObservation("bundle_adjustment", np.array([1000.0]), H, np.array([[1.0]]))
    sc = _obs("screwcal", [990, 1010, 520, 380], np.diag([25.0, 25, 4, 4]))
    centre = fz.centre_observation(1024, 768, 51.2)
    res = fz.fuse(a, [sc, centre], scale=1024.0)
    assert res.used == ["bundle_adjustment", "screwcal", "centre_prior"]
    assert abs(0.5 * (res.x[0] + res.x[1]) - 1000) < 0.5
    assert abs(res.x[1] - res.x[0] - 20) < 1.0  # the aspect comes from screwcal alone
    assert abs(res.x[2] - 520) < 1 and abs(res.x[3] - 380) < 1


def test_a_sharp_single_focal_reference_fuses_to_itself_to_the_last_digits():
    # noise-free bundle adjustment: σ ~ 1e-5 px on (fx + fy)/2 and the principal point, fx − fy open (only the
    # regulariser's σ = 640 px): an information ratio of ~10¹⁵, where inv(I)·b lost the focal by 22 px
    H = np.array([[0.5, 0.5, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    ref = _obs("bundle_adjustment", [630.0, 305.0, 251.0], np.diag([1.5e-10, 3.5e-10, 3.0e-10]), H)
    res = fz.fuse(ref, [], scale=640.0)
    np.testing.assert_allclose(res.x, [630.0, 630.0, 305.0, 251.0], rtol=1e-9)


def test_unit_aspect_constraint_is_a_strong_finite_observation():
    cov = np.full((4, 4), 0.0)
    cov[:2, :2] = 4.0  # fx and fy perfectly correlated: fy = fx
    cov[2:, 2:] = np.eye(2)
    info, _ = _obs("screwcal", [1000, 1000, 500, 400], cov).information()
    assert np.all(np.isfinite(info))
    d = np.array([1.0, -1.0, 0, 0]) / np.sqrt(2)
    assert d @ info @ d > 1e6 * (np.array([1.0, 1, 0, 0]) / np.sqrt(2)) @ info @ (np.array([1.0, 1, 0, 0]) / np.sqrt(2))


@pytest.mark.parametrize("field,value", [("alpha", 0.0), ("alpha", 1.5), ("centre_prior_sigma", -1.0),
                                         ("regulariser_sigma", float("nan")), ("min_change_sigma", 0.0)])
def test_options_check(field, value):
    with pytest.raises(ScrewcalError, match=field):
        fz.FusionOptions(**{field: value}).check()


def test_bundle_adjustment_information_and_fusion_on_a_real_reconstruction(synthetic_database):
    s = synthetic_database
    rec = pycolmap.Reconstruction(s.reconstruction)
    cid = s.camera_ids[0]
    # bundle adjustment's own information: the true K (noise-free keypoints) within a few of its σ
    work, sigma2, obs = fz.information_bundle_adjustment(rec)
    o = obs[cid]
    K = s.K[cid]
    x_true = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    sd = np.sqrt(np.diag(o.cov))
    assert o.H.shape == (4, 4) and np.all(sd > 0) and np.all(np.isfinite(sd))
    assert np.all(np.abs(o.z - x_true) < np.maximum(5 * sd, 0.05)), (o.z, x_true, sd)
    # a correct screwcal K joins, a confidently wrong one is rejected and changes nothing
    good = fz.screwcal_observation(K, np.diag([1.0, 1, 0, 1, 1]))
    final, info = fz.fuse_reconstruction(rec, {cid: good})
    assert "screwcal" in info[cid]["used"]
    bad_K = K.copy()
    bad_K[:2, :2] *= 1.05
    bad = fz.screwcal_observation(bad_K, np.diag([0.25, 0.25, 0, 0.25, 0.25]))
    final, info = fz.fuse_reconstruction(rec, {cid: bad})
    assert "screwcal" in info[cid]["rejected"]
    Kf = np.asarray(final.cameras[cid].calibration_matrix())
    assert abs(Kf[0, 0] / K[0, 0] - 1) < 0.005
    assert rec.cameras[cid].params.tolist() == s.reconstruction.cameras[cid].params.tolist()  # input untouched


def test_stopping_within_a_tenth_of_sigma_of_the_optimum(synthetic_database):
    """The fusion's early stop (FusionOptions.stop_within_sigma) leaves K within ~0.1σ of the converged one."""
    rec, cid = _noisy_off_focal_copy(synthetic_database)
    _, _, full = fz.information_bundle_adjustment(rec, stop_within_sigma=0.0)
    _, _, early = fz.information_bundle_adjustment(rec, stop_within_sigma=0.1)
    sd = np.sqrt(np.diag(full[cid].cov))
    assert np.all(np.abs(early[cid].z - full[cid].z) <= 0.2 * sd), ((early[cid].z - full[cid].z) / sd)
    np.testing.assert_allclose(np.sqrt(np.diag(early[cid].cov)), sd, rtol=0.02)
    with pytest.raises(ScrewcalError, match="stop_within_sigma"):
        fz.FusionOptions(stop_within_sigma=-1.0).check()


def test_an_unchanged_K_keeps_the_input_reconstruction_on_request(synthetic_database):
    s = synthetic_database
    rec = pycolmap.Reconstruction(s.reconstruction)
    cid = s.camera_ids[0]
    final, info = fz.fuse_reconstruction(rec, {cid: None}, keep_unchanged=True)  # nothing joins: rec stands
    np.testing.assert_allclose(final.cameras[cid].params, rec.cameras[cid].params, atol=1e-6)
    assert info[cid]["used"] == ["bundle_adjustment"]


def test_consistency_test_known_answers():
    ok = fz.consistency_test(np.array([1.0, 0.0]), np.eye(2), np.array([0.0, 0.0]), np.eye(2), 0.01)
    assert ok["consistent"] and ok["chi2"] == pytest.approx(0.5) and ok["dof"] == 2
    assert ok["threshold"] == pytest.approx(9.2103, rel=1e-4)  # χ²(2) 99 % quantile
    bad = fz.consistency_test(np.array([10.0, 0.0]), np.eye(2), np.array([0.0, 0.0]), np.eye(2), 0.01)
    assert not bad["consistent"] and bad["chi2"] == pytest.approx(50.0)



def test_principal_point_test_uses_the_full_covariance():
    # a single-focal model: z = (f, cx, cy); cx and cy strongly correlated in bundle adjustment
    cov = np.array([[4.0, 0.0, 0.0], [0.0, 25.0, 20.0], [0.0, 20.0, 25.0]])
    ref = fz.GaussianObservation("bundle_adjustment", np.array([1000.0, 510.0, 390.0]),
                                 np.array([[0.5, 0.5, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]), cov)
    other, other_cov = np.array([500.0, 400.0]), np.eye(2)
    t = fz.principal_point_test(ref, other, other_cov, 0.01)
    d = np.array([10.0, -10.0])  # against the correlation: far less likely than its diagonal says
    S = cov[1:, 1:] + other_cov
    assert t["chi2"] == pytest.approx(float(d @ np.linalg.solve(S, d)))
    assert t["chi2"] > float(d @ (d / np.diag(S))) * 4
    assert t["bundle_adjustment"] == [510.0, 390.0] and t["other"] == [500.0, 400.0]
    assert t["dof"] == 2 and t["consistent"] is False
    same = fz.principal_point_test(ref, np.array([510.0, 390.0]), other_cov, 0.01)
    assert same["chi2"] == pytest.approx(0.0) and same["consistent"] is True


def test_the_broad_regulariser_does_not_move_a_weakly_observed_reference():
    # a long focal length on a small image (orbit-long: f = 5·w), bundle adjustment's σ_f 50 px: alone in the
    # fusion, its estimate must come out unchanged (a regulariser centred at 0 pulled f by f·σ²/(σ_reg·scale)²)
    H = np.array([[0.5, 0.5, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    ref = fz.GaussianObservation("bundle_adjustment", np.array([3200.0, 332.0, 231.0]), H,
                                 np.diag([50.0, 10.0, 10.0]) ** 2)
    res = fz.fuse(ref, [], scale=640.0)
    np.testing.assert_allclose(res.x, [3200.0, 3200.0, 332.0, 231.0], atol=1e-6)
    assert res.used == ["bundle_adjustment"]


def _single_focal_copy(s, noise_px: float, seed: int):
    """s.reconstruction with its camera as SIMPLE_PINHOLE (f the mean of the true fx, fy) and Gaussian noise on
    every keypoint."""
    rec = pycolmap.Reconstruction(s.reconstruction)
    cid = s.camera_ids[0]
    _add_keypoint_noise(rec, noise_px, seed)
    cam = rec.cameras[cid]
    fx, fy, cx, cy = (float(v) for v in cam.params)
    rec.cameras[cid] = pycolmap.Camera(camera_id=cid, model="SIMPLE_PINHOLE", width=cam.width, height=cam.height,
                                       params=[0.5 * (fx + fy), cx, cy])
    return rec, cid


def test_the_aspect_test_frees_fx_fy_where_the_data_ask_and_only_there(synthetic_database_factory):
    # true fy/fx = 870/900: bundle adjustment with one focal length cannot fit it, the test frees it and the
    # PINHOLE reconstruction recovers both focal lengths
    s = synthetic_database_factory(seed=1)
    rec, cid = _single_focal_copy(s, 0.5, 3)
    final, info = fz.fuse_reconstruction(rec, {cid: None})
    test = info[cid]["aspect_test"]
    assert test["freed"] and test["chi2"] > test["threshold"] and test["dof"] == 1
    assert final.cameras[cid].model.name == "PINHOLE"
    fx, fy = (float(v) for v in final.cameras[cid].params[:2])
    assert abs(fx / 900.0 - 1) < 0.005 and abs(fy / 870.0 - 1) < 0.005, (fx, fy)
    assert "freed" in info[cid]["status"]
    # true fx = fy: the test keeps the model as mapped
    K = np.array([[900.0, 0.0, 331.0], [0.0, 900.0, 236.0], [0.0, 0.0, 1.0]])
    s1 = synthetic_database_factory(seed=1, true_K={1: K})
    rec1, cid1 = _single_focal_copy(s1, 0.5, 3)
    final1, info1 = fz.fuse_reconstruction(rec1, {cid1: None})
    assert not info1[cid1]["aspect_test"]["freed"] and final1.cameras[cid1].model.name == "SIMPLE_PINHOLE"
    # switched off, or the camera not among those that may be tested: no test, the model as mapped
    for kwargs in ({"options": fz.FusionOptions(test_aspect=False)}, {"aspect_cameras": []}):
        final2, info2 = fz.fuse_reconstruction(rec, {cid: None}, **kwargs)
        assert "aspect_test" not in info2[cid] and final2.cameras[cid].model.name == "SIMPLE_PINHOLE"


def test_the_aspect_test_keeps_fx_fy_equal_where_radial_distortion_explains_the_misfit(synthetic_database_factory):
    # true fx = fy, but every keypoint radially distorted (k1 = 0.05) and the camera mapped without distortion: fx ≠ fy
    # lowers the cost beyond the aspect's threshold, radial terms lower it far more: the aspect is not freed
    K = np.array([[900.0, 0.0, 331.0], [0.0, 900.0, 236.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(seed=1, true_K={1: K})
    rec, cid = _single_focal_copy(s, 0.5, 3)
    _distort_keypoints_radially(rec, K, 0.05)
    final, info = fz.fuse_reconstruction(rec, {cid: None})
    test = info[cid]["aspect_test"]
    assert test["chi2"] > test["threshold"]  # the aspect's likelihood ratio alone would free fx, fy
    assert test["radial"]["chi2"] > 10 * test["chi2"] and test["radial"]["dof"] == 2
    assert abs(test["radial"]["k"][cid][0] - 0.05) < 0.01
    assert test["radial_explains_more"] and not test["freed"]
    assert final.cameras[cid].model.name == "SIMPLE_PINHOLE" and "radial distortion" in info[cid]["aspect_status"]
    # a true aspect (fy/fx = 0.967): the radial terms lower the cost too, but far less: freed as before
    s2 = synthetic_database_factory(seed=1)
    rec2, cid2 = _single_focal_copy(s2, 0.5, 3)
    final2, info2 = fz.fuse_reconstruction(rec2, {cid2: None})
    t2 = info2[cid2]["aspect_test"]
    assert t2["freed"] and not t2["radial_explains_more"] and t2["radial"]["chi2"] < t2["chi2"]
    assert final2.cameras[cid2].model.name == "PINHOLE"


def test_the_aspect_tests_score_statistic_agrees_with_its_likelihood_ratio(synthetic_database_factory):
    # Rao's score statistic (FusionOptions.aspect_test_steps = 3) against the likelihood ratio (0). A small true
    # aspect (fy/fx = 0.998, near the threshold where the decision is taken): the two statistics within 5 %. A large
    # one (0.967): the score's σ̂² is the single-focal model's, inflated by the misfit, so its statistic is the
    # smaller, both free the aspect, and the freed model is run to convergence either way (the same focal lengths).
    # A true fx = fy: kept by both.
    def both(rec, cid):
        runs = {n: fz.fuse_reconstruction(rec, {cid: None}, options=fz.FusionOptions(aspect_test_steps=n))
                for n in (0, 3)}
        lr, score = runs[0][1][cid]["aspect_test"], runs[3][1][cid]["aspect_test"]
        assert lr["statistic"] == "likelihood ratio" and score["statistic"] == "score"
        return runs, lr, score

    K = np.array([[900.0, 0.0, 331.0], [0.0, 898.2, 236.0], [0.0, 0.0, 1.0]])
    rec, cid = _single_focal_copy(synthetic_database_factory(seed=1, true_K={1: K}), 0.5, 3)
    _, lr, score = both(rec, cid)
    assert lr["freed"] == score["freed"] and score["chi2"] == pytest.approx(lr["chi2"], rel=0.05)
    rec, cid = _single_focal_copy(synthetic_database_factory(seed=1), 0.5, 3)
    runs, lr, score = both(rec, cid)
    assert lr["freed"] and score["freed"] and lr["threshold"] < score["chi2"] < lr["chi2"]
    assert score["likelihood_ratio"] == pytest.approx(lr["chi2"], rel=1e-3)
    np.testing.assert_allclose(runs[3][0].cameras[cid].params, runs[0][0].cameras[cid].params, rtol=1e-6)
    K = np.array([[900.0, 0.0, 331.0], [0.0, 900.0, 236.0], [0.0, 0.0, 1.0]])
    rec1, cid1 = _single_focal_copy(synthetic_database_factory(seed=1, true_K={1: K}), 0.5, 3)
    for n in (0, 3):
        final, info = fz.fuse_reconstruction(rec1, {cid1: None}, options=fz.FusionOptions(aspect_test_steps=n))
        assert not info[cid1]["aspect_test"]["freed"] and final.cameras[cid1].model.name == "SIMPLE_PINHOLE"


@pytest.mark.parametrize("value", [-1, 1.5, True])
def test_the_aspect_tests_steps_are_an_integer_of_at_least_zero(value):
    with pytest.raises(ScrewcalError, match="aspect_test_steps"):
        fz.FusionOptions(aspect_test_steps=value).check()


@pytest.mark.parametrize("x,k", [(3.0, 1), (50.0, 2), (900.0, 3), (1500.0, 1), (5702.0, 2), (1e6, 2), (3e4, 1)])
def test_the_chi2_tail_is_compared_as_a_logarithm_beyond_the_underflow(x, k):
    # exact forms: k = 2, P = exp(−x/2); k = 1, P = erfc(√(x/2)) = 2 Φ(−√x)
    exact = -x / 2 if k == 2 else float(np.log(2.0) + log_ndtr(-np.sqrt(x))) if k == 1 else float(np.log(chdtrc(k, x)))
    assert fz.log_chi2_tail(x, k) == pytest.approx(exact, rel=1e-3)
    # the aspect test's case: a radial χ² of 10⁶ on 2 dof is the smaller tail than an aspect χ² of 5702 on 1
    assert fz.log_chi2_tail(1e6, 2) < fz.log_chi2_tail(5702.0, 1)


def test_the_aspect_test_skips_cameras_with_distortion(synthetic_database):
    s = synthetic_database
    rec = pycolmap.Reconstruction(s.reconstruction)
    cid = s.camera_ids[0]
    cam = rec.cameras[cid]
    fx, fy, cx, cy = (float(v) for v in cam.params)
    rec.cameras[cid] = pycolmap.Camera(camera_id=cid, model="SIMPLE_RADIAL", width=cam.width, height=cam.height,
                                       params=[0.5 * (fx + fy), cx, cy, 0.0])
    final, info = fz.fuse_reconstruction(rec, {cid: None}, options=fz.FusionOptions(test_distortion=False))
    assert "aspect_test" not in info[cid] and final.cameras[cid].model.name == "SIMPLE_RADIAL"


def test_the_distortion_test_is_the_bayesian_information_criterion_on_the_wald_statistic():
    # one term 1σ from 0 over 1000 residuals: χ² 1 against ln 1000 = 6.9, dropped; 5σ: χ² 25, kept
    weak = fz.distortion_test([0.01], [[1e-4]], 1000)
    assert weak["chi2"] == pytest.approx(1.0) and weak["threshold"] == pytest.approx(np.log(1000)) and weak["dropped"]
    strong = fz.distortion_test([0.05], [[1e-4]], 1000)
    assert strong["chi2"] == pytest.approx(25.0) and not strong["dropped"] and strong["criterion"] == "BIC"
    # the penalty grows with the residuals (a fixed-level test's threshold would not): χ² 9 is kept over 1000
    # residuals (6.9), dropped over 100 000 (11.5)
    assert not fz.distortion_test([0.03], [[1e-4]], 1000)["dropped"]
    assert fz.distortion_test([0.03], [[1e-4]], 100_000)["dropped"]
    # two terms, correlated: eᵀ Σ⁻¹ e on 2 dof against 2 ln n
    S = np.array([[4.0, 1.0], [1.0, 2.0]]) * 1e-4
    e = np.array([0.02, -0.01])
    two = fz.distortion_test(e, S, 500)
    assert two["chi2"] == pytest.approx(float(e @ np.linalg.solve(S, e))) and two["dof"] == 2
    assert two["threshold"] == pytest.approx(2 * np.log(500))
    # a covariance that is not finite keeps the terms; nothing to test is an error
    assert not fz.distortion_test([0.0], [[np.inf]], 1000)["dropped"]
    with pytest.raises(ScrewcalError, match="at least one parameter"):
        fz.distortion_test([], np.zeros((0, 0)), 1000)


def test_a_camera_without_distortion_is_its_models_pinhole_special_case():
    radial = pycolmap.Camera(camera_id=3, model="RADIAL", width=640, height=480, params=[900.0, 331.0, 236.0, 0.1, 0.01])
    bare = fz.without_distortion(radial)
    assert bare.model.name == "SIMPLE_PINHOLE" and bare.camera_id == 3 and (bare.width, bare.height) == (640, 480)
    np.testing.assert_array_equal(bare.params, [900.0, 331.0, 236.0])
    opencv = pycolmap.Camera(camera_id=1, model="OPENCV", width=640, height=480,
                             params=[900.0, 870.0, 331.0, 236.0, 0.1, 0.01, 0.001, 0.002])
    np.testing.assert_array_equal(fz.without_distortion(opencv).params, [900.0, 870.0, 331.0, 236.0])
    assert fz.without_distortion(opencv).model.name == "PINHOLE"
    for model, params in (("PINHOLE", [900.0, 900.0, 320.0, 240.0]), ("OPENCV_FISHEYE", [900.0, 900.0, 320.0, 240.0, 0, 0, 0, 0])):
        with pytest.raises(ScrewcalError, match="no distortion-free pinhole special case"):
            fz.without_distortion(pycolmap.Camera(camera_id=1, model=model, width=640, height=480, params=params))


def _radial_copy(s, K, noise_px: float, seed: int, k1: float = 0.0, k2: float = 0.0):
    """s.reconstruction seen through K (fx = fy) with its keypoints radially distorted by k1, k2 and Gaussian
    noise, its camera SIMPLE_RADIAL at the true values but k = 0 (COLMAP's default start)."""
    rec = pycolmap.Reconstruction(s.reconstruction)
    cid = s.camera_ids[0]
    if k1 or k2:
        _distort_keypoints_radially(rec, K, k1, k2)
    _add_keypoint_noise(rec, noise_px, seed)
    cam = rec.cameras[cid]
    rec.cameras[cid] = pycolmap.Camera(camera_id=cid, model="SIMPLE_RADIAL", width=cam.width, height=cam.height,
                                       params=[K[0, 0], K[0, 2], K[1, 2], 0.0])
    return rec, cid


def test_a_distortion_the_data_cannot_tell_from_zero_is_dropped_and_a_real_one_kept(synthetic_database_factory):
    K = np.array([[900.0, 0.0, 331.0], [0.0, 900.0, 236.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(seed=1, true_K={1: K})
    # a pinhole camera mapped as SIMPLE_RADIAL: its k is noise, BIC drops it, the focal length is re-adjusted
    rec, cid = _radial_copy(s, K, 0.5, 3)
    final, info = fz.fuse_reconstruction(rec, {cid: None})
    test = info[cid]["distortion_test"]
    assert test["dropped"] and test["chi2"] <= test["threshold"] and test["dof"] == 1
    assert test["residuals"] == fz.camera_residuals(rec, cid) > 1000
    assert final.cameras[cid].model.name == "SIMPLE_PINHOLE" and info[cid]["distortion_dropped"]
    assert abs(final.cameras[cid].params[0] / 900.0 - 1) < 2e-3 and "distortion dropped" in info[cid]["distortion_status"]
    # the same camera through a lens (k1 = 0.05): kept, and estimated
    rec1, cid1 = _radial_copy(s, K, 0.5, 3, k1=0.05)
    final1, info1 = fz.fuse_reconstruction(rec1, {cid1: None})
    assert not info1[cid1]["distortion_test"]["dropped"] and final1.cameras[cid1].model.name == "SIMPLE_RADIAL"
    assert abs(float(final1.cameras[cid1].params[3]) - 0.05) < 0.01  # as the aspect test's radial fit
    # switched off: the model as mapped
    final2, info2 = fz.fuse_reconstruction(rec, {cid: None}, options=fz.FusionOptions(test_distortion=False))
    assert "distortion_test" not in info2[cid] and final2.cameras[cid].model.name == "SIMPLE_RADIAL"


def test_a_second_radial_term_is_added_where_the_lens_has_one_and_only_there(synthetic_database_factory):
    K = np.array([[900.0, 0.0, 331.0], [0.0, 900.0, 236.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(seed=1, true_K={1: K})
    # a lens with k1 alone: BIC keeps k1, the k2 it is offered does not beat ln n
    rec, cid = _radial_copy(s, K, 0.5, 3, k1=0.05)
    final, info = fz.fuse_reconstruction(rec, {cid: None})
    test = info[cid]["radial_term_test"]
    assert not test["added"] and test["chi2"] <= test["threshold"] == pytest.approx(np.log(test["residuals"]))
    assert test["dof"] == 1 and test["cameras"] == [cid] and test["criterion"] == "BIC"
    assert final.cameras[cid].model.name == "SIMPLE_RADIAL"
    # a lens with k1 and k2 of opposite signs (the photographs' kind): k2 added, both estimated
    rec2, cid2 = _radial_copy(s, K, 0.5, 3, k1=-0.05, k2=0.3)
    final2, info2 = fz.fuse_reconstruction(rec2, {cid2: None})
    test2 = info2[cid2]["radial_term_test"]
    assert test2["added"] and test2["chi2"] > test2["threshold"] and info2[cid2]["radial_term_added"]
    cam = final2.cameras[cid2]
    assert cam.model.name == "RADIAL" and "k2 added" in info2[cid2]["radial_term_status"]
    assert abs(cam.params[3] + 0.05) < 0.01 and abs(cam.params[4] - 0.3) < 0.06
    assert abs(cam.params[0] / 900.0 - 1) < 2e-3
    # a pinhole camera: k1 dropped, no second term offered; and the test switched off: as mapped
    rec3, cid3 = _radial_copy(s, K, 0.5, 3)
    _, info3 = fz.fuse_reconstruction(rec3, {cid3: None})
    assert info3[cid3]["distortion_test"]["dropped"] and "radial_term_test" not in info3[cid3]
    final4, info4 = fz.fuse_reconstruction(rec2, {cid2: None}, options=fz.FusionOptions(test_radial_term=False))
    assert "radial_term_test" not in info4[cid2] and final4.cameras[cid2].model.name == "SIMPLE_RADIAL"
    with pytest.raises(ScrewcalError, match="no radial term to add"):
        fz.radial_term_test(final2, {"cost": 1.0}, [cid2])
    with pytest.raises(ScrewcalError, match="at least one camera"):
        fz.radial_term_test(rec2, {"cost": 1.0}, [])


def test_the_radial_term_test_adjusts_every_camera_it_tests_in_one_adjustment(synthetic_database_factory):
    K = np.array([[900.0, 0.0, 331.0], [0.0, 900.0, 236.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(seed=2, num_cameras=2, true_K={1: K, 2: K})
    rec = pycolmap.Reconstruction(s.reconstruction)
    _distort_keypoints_radially(rec, K, 0.05, 0.3)  # same signs: k1 alone is kept on these 1800 residuals
    _add_keypoint_noise(rec, 0.5, 4)
    for cid in s.camera_ids:
        cam = rec.cameras[cid]
        rec.cameras[cid] = pycolmap.Camera(camera_id=cid, model="SIMPLE_RADIAL", width=cam.width,
                                           height=cam.height, params=[900.0, 331.0, 236.0, 0.0])
    same: dict = {}
    fz.bundle_adjust(rec, refine_focal=True, refine_principal_point=True, refine_extra=True, stats=same)
    alt, test = fz.radial_term_test(rec, same, s.camera_ids)
    n = [fz.camera_residuals(rec, c) for c in s.camera_ids]
    assert test["cameras"] == sorted(s.camera_ids) and test["dof"] == 2 and test["residuals"] == sum(n)
    assert test["threshold"] == pytest.approx(sum(np.log(v) for v in n)) and test["added"]
    for cid in s.camera_ids:
        assert alt.cameras[cid].model.name == "RADIAL" and abs(test["k"][cid][1] - 0.3) < 0.06
    final, info = fz.fuse_reconstruction(rec, {c: None for c in s.camera_ids})
    assert all(final.cameras[c].model.name == "RADIAL" and info[c]["radial_term_added"] for c in s.camera_ids)


def test_the_step_tolerance_reaches_the_same_optimum_as_colmaps_zero_tolerance(synthetic_database):
    """STEP_TOLERANCE only cuts the steps tried at the optimum (timed in its comment): from a start off the
    optimum it reaches the cost and intrinsics of COLMAP's tolerance 0."""
    rec, cid = _noisy_off_focal_copy(synthetic_database)
    runs = {}
    for tol in (0.0, fz.STEP_TOLERANCE):
        work, st = pycolmap.Reconstruction(rec), {}
        fz.bundle_adjust(work, refine_focal=True, refine_principal_point=True, refine_extra=True, stats=st,
                         step_tolerance=tol)
        again = {}
        fz.bundle_adjust(pycolmap.Reconstruction(work), refine_focal=True, refine_principal_point=True,
                         refine_extra=True, stats=again, step_tolerance=tol)
        runs[tol] = (work, st, again)
    (w0, s0, _), (w1, s1, a1) = runs[0.0], runs[fz.STEP_TOLERANCE]
    sigma2 = 2 * s0["cost"] / s0["dof"]
    assert abs(s1["cost"] - s0["cost"]) < 1e-6 * sigma2
    np.testing.assert_allclose(np.asarray(w1.cameras[cid].params), np.asarray(w0.cameras[cid].params), atol=1e-4)
    assert abs(a1["cost"] - s1["cost"]) < 1e-6 * sigma2  # and from its own optimum it stays there
    with pytest.raises(ScrewcalError, match="step_tolerance"):
        fz.bundle_adjust(pycolmap.Reconstruction(rec), refine_focal=True, refine_principal_point=True,
                         refine_extra=True, step_tolerance=-1.0)


def test_the_information_bundle_adjustment_reaches_the_unconstrained_optimum(synthetic_database):
    """Fixing the gauge for the covariance must not constrain the fit: a further adjustment without any gauge
    (the similarity free) lowers neither the cost nor moves the intrinsics."""
    rec, cid = _noisy_off_focal_copy(synthetic_database)
    same: dict = {}
    work, sigma2, obs = fz.information_bundle_adjustment(rec, stats=same)
    again = pycolmap.Reconstruction(work)
    free: dict = {}
    fz.bundle_adjust(again, refine_focal=True, refine_principal_point=True, refine_extra=True, stats=free)
    assert 2 * (same["cost"] - free["cost"]) / sigma2 < 1e-3, (same, free)
    sd = np.sqrt(np.diag(obs[cid].cov))
    np.testing.assert_allclose(np.asarray(again.cameras[cid].params), np.asarray(work.cameras[cid].params),
                               atol=1e-3 * float(sd.min()))


def test_the_fusions_adjustments_run_to_convergence_and_say_where_a_cap_stopped_them(synthetic_database, monkeypatch):
    """An adjustment stopped by its iteration cap is not the optimum its covariance describes (kitti-seq1-corner:
    COLMAP's cap of 100 stopped the information bundle adjustment 110 px from the optimum it reached after 163):
    the fusion's cap is far above what converging adjustments take, and the stats say whether Ceres converged."""
    assert fz.MAX_ITERATIONS >= 1000
    rec, cid = _noisy_off_focal_copy(synthetic_database)
    cam = rec.cameras[cid]
    K = np.asarray(cam.calibration_matrix(), float)
    cam.params = fz.with_pinhole(cam, [K[0, 0], K[1, 1], K[0, 2] + 25.0, K[1, 2] - 15.0])  # the mapping held it off
    fz.bundle_adjust(rec, refine_focal=True, refine_principal_point=False, refine_extra=True)
    full: dict = {}
    work, _, obs = fz.information_bundle_adjustment(rec, stats=full)
    assert full["converged"] and full["iterations"] < fz.MAX_ITERATIONS
    truth = np.asarray(synthetic_database.reconstruction.cameras[cid].calibration_matrix(), float)
    pp = np.asarray(work.cameras[cid].calibration_matrix(), float)[:2, 2]
    assert np.all(np.abs(pp - truth[:2, 2]) < 5.0), pp  # back from 25 / 15 px off
    monkeypatch.setattr(fz, "MAX_ITERATIONS", 1)
    capped: dict = {}
    fz.information_bundle_adjustment(rec, stats=capped)
    assert not capped["converged"] and capped["iterations"] <= 2 and capped["cost"] > full["cost"]  # Ceres counts step 0


def test_the_centre_test_is_a_chi2_test_of_the_principal_point_against_the_image_centre():
    x = np.array([800.0, 800.0, 330.0, 250.0])  # 10 px right of and below the centre of 640×480
    sharp = fz.centre_test(x, np.diag([1.0, 1.0, 4.0, 9.0]), 640, 480, alpha=0.01)
    assert sharp["chi2"] == pytest.approx(100 / 4 + 100 / 9) and not sharp["held"]
    vague = fz.centre_test(x, np.diag([1.0, 1.0, 100.0, 100.0]), 640, 480, alpha=0.01)
    assert vague["chi2"] == pytest.approx(2.0) and vague["held"] and vague["centre"] == [320.0, 240.0]
    assert vague["threshold"] == pytest.approx(-2 * np.log(0.01))  # χ²(2) quantile: −2 ln α


def _shift_keypoints(rec, shift) -> None:
    """Every keypoint of ``rec`` moved by ``shift`` pixels (in place): the same scene seen by a camera whose
    principal point is moved by ``shift``."""
    for image_id in rec.reg_image_ids():
        for p in rec.image(image_id).points2D:
            p.xy = np.asarray(p.xy) + shift


@pytest.mark.parametrize("at_centre", [True, False])
def test_a_principal_point_the_data_do_not_move_off_the_centre_is_held_there(synthetic_database, at_centre):
    """True principal point at the image centre: the test does not reject it, the principal point ends exactly
    there and the focal length is re-adjusted to the truth; 11 px off (the synthetic camera's own): rejected, and
    the fused principal point stands."""
    s = synthetic_database
    rec, cid = _noisy_off_focal_copy(s)
    cam = rec.cameras[cid]
    centre = np.array([cam.width / 2.0, cam.height / 2.0])
    true_pp = centre if at_centre else s.K[cid][:2, 2]
    if at_centre:
        _shift_keypoints(rec, centre - s.K[cid][:2, 2])
        params = np.asarray(cam.params, float)
        params[list(cam.principal_point_idxs())] = centre
        cam.params = params
    final, info = fz.fuse_reconstruction(rec, {cid: None})
    test = info[cid]["centre_test"]
    K = final.cameras[cid].calibration_matrix()
    assert test["held"] is at_centre and info[cid].get("centre_held", False) is at_centre
    if at_centre:
        np.testing.assert_array_equal(K[:2, 2], centre)
        np.testing.assert_allclose([K[0, 0], K[1, 1]], [s.K[cid][0, 0], s.K[cid][1, 1]], rtol=2e-3)
    else:
        assert test["chi2"] > 10 * test["threshold"]
        np.testing.assert_allclose(K[:2, 2], true_pp, atol=2.0)  # 0.5 px keypoint noise
        np.testing.assert_allclose(K[:2, 2], [info[cid]["K_fused"]["cx"], info[cid]["K_fused"]["cy"]], atol=1e-6)


def test_short_tracks_are_held_out_of_a_copy_and_counted(synthetic_database):
    rec, pids = with_two_view_tracks(synthetic_database, 20)
    work, held, stats = fz.hold_out_short_tracks(rec, 3)
    assert stats == {"min_track_length": 3, "held_out": 20, "points": 150}
    assert work.num_points3D() == 130 and not set(pids) & set(work.points3D)
    assert rec.num_points3D() == 150  # the input keeps them
    assert sorted(len(t.elements) for _, t, _ in held) == [2] * 20
    work2, held2, stats2 = fz.hold_out_short_tracks(rec, 2)  # 2: every point stays
    assert work2.num_points3D() == 150 and held2 == [] and stats2["held_out"] == 0
    cid = synthetic_database.camera_ids[0]
    assert len(fz.hold_out_short_tracks(rec, 3, cameras=[cid])[1]) == 20
    assert fz.hold_out_short_tracks(rec, 3, cameras=[])[1] == []  # a camera not listed keeps its short tracks


def test_nothing_is_held_out_where_an_image_rests_on_its_short_tracks(synthetic_database):
    rec = pycolmap.Reconstruction(synthetic_database.reconstruction)
    first = min(rec.reg_image_ids())
    # every point keeps the first image and one other: the first image's pose rests on two-view tracks only
    for pid in sorted(rec.points3D)[:100]:
        els = [(int(e.image_id), int(e.point2D_idx)) for e in rec.points3D[pid].track.elements]
        for image_id, idx in [e for e in els if e[0] != first][1:]:
            rec.delete_observation(image_id, idx)
    work, held, stats = fz.hold_out_short_tracks(rec, 3)
    assert held == [] and work.num_points3D() == 150
    assert f"image {first}" in stats["reason"]


def test_two_view_mismatches_do_not_bend_the_fusion_and_their_points_come_back(synthetic_database):
    """Noise-free keypoints but for 25 two-view points whose second keypoint is 4 px off: with the two-view
    tracks in its adjustments the fusion's focal length moves off the truth; held out (the default), it is
    exact, and the held-out points are back in the result, re-triangulated under its cameras."""
    s = synthetic_database
    cid = s.camera_ids[0]
    K_true = np.asarray(s.K[cid], float)
    rec, pids = with_two_view_tracks(s, 25, shift_px=4.0)
    every, _ = fz.fuse_reconstruction(rec, {cid: None}, options=fz.FusionOptions(min_track_length=2))
    final, info = fz.fuse_reconstruction(rec, {cid: None})
    err_every = np.abs(np.asarray(every.cameras[cid].calibration_matrix()) - K_true).max()
    err_final = np.abs(np.asarray(final.cameras[cid].calibration_matrix()) - K_true).max()
    assert err_final < 1e-4 * K_true[0, 0] and err_every > 10 * err_final, (err_every, err_final)
    assert info[cid]["short_tracks"] == {"min_track_length": 3, "held_out": 25, "points": 150}
    assert final.num_points3D() == 150
    lengths = sorted(p.track.length() for p in final.points3D.values())
    assert lengths == [2] * 25 + [6] * 125


def test_a_restored_point_is_triangulated_anew_under_the_final_cameras(synthetic_database):
    s = synthetic_database
    rec, pids = with_two_view_tracks(s, 10)
    truth = {tuple(sorted((int(e.image_id), int(e.point2D_idx)) for e in rec.points3D[p].track.elements)):
             np.array(rec.points3D[p].xyz) for p in pids}
    work, held, _ = fz.hold_out_short_tracks(rec, 3)
    held = [(xyz + 0.05, track, color) for xyz, track, color in held]  # stale positions
    poses = {i: np.array(work.images[i].cam_from_world().matrix()) for i in work.reg_image_ids()}
    cams = {c: np.array(cam.params) for c, cam in work.cameras.items()}
    assert fz.restore_short_tracks(work, held) == 10
    for i, P in poses.items():  # cameras and poses held
        np.testing.assert_array_equal(np.array(work.images[i].cam_from_world().matrix()), P)
    for c, params in cams.items():
        np.testing.assert_array_equal(np.array(work.cameras[c].params), params)
    for p in work.points3D.values():
        key = tuple(sorted((int(e.image_id), int(e.point2D_idx)) for e in p.track.elements))
        if key in truth:
            np.testing.assert_allclose(p.xyz, truth.pop(key), atol=1e-6)
    assert not truth  # every restored point was found with its track


@pytest.mark.parametrize("value", [1, 2.5, True, "3"])
def test_the_minimum_track_length_is_an_integer_of_at_least_two(value):
    with pytest.raises(ScrewcalError, match="min_track_length"):
        fz.FusionOptions(min_track_length=value).check()
