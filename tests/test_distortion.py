"""colmap_screwcal.distortion: the division model estimated from correspondences, its COLMAP equivalent, and
the F correction of a database camera that stores no distortion."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from colmap_screwcal.colmap_io import PairGeometry, database_fingerprint, read_database
from colmap_screwcal.distortion import (CORRECTED_SOURCE, DistortionOptions, DivisionModel, correct_pairs,
                                        distort_points, division_to_colmap, estimate_division_model,
                                        read_inlier_correspondences, undistort_points)
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.fundamental import fundamental_8point
from colmap_screwcal.manifold_intersection import calibrate
from colmap_screwcal.research.synthetic import add_noise, project, random_scene

from conftest import distort_keypoints, make_synthetic_database

SIZE = (1000, 750)
K_TRUE = np.array([[900.0, 0.0, 510.0], [0.0, 880.0, 370.0], [0.0, 0.0, 1.0]])
N_CAM = 6


def _focal_pp_error(K):
    f = max(abs(K[0, 0] / K_TRUE[0, 0] - 1), abs(K[1, 1] / K_TRUE[1, 1] - 1))
    pp = np.hypot(*(K[:2, 2] - K_TRUE[:2, 2])) / SIZE[0]
    return 100 * f, 100 * pp


def _poly_distort(x, k1, k2=0.0, K=K_TRUE):
    """COLMAP RADIAL: x_d = x_u (1 + k1 r² + k2 r⁴) on focal-normalised coordinates."""
    u = np.stack([(x[..., 0] - K[0, 2]) / K[0, 0], (x[..., 1] - K[1, 2]) / K[1, 1]], axis=-1)
    r2 = np.sum(u * u, axis=-1, keepdims=True)
    d = u * (1 + k1 * r2 + k2 * r2 ** 2)
    return np.stack([K[0, 2] + K[0, 0] * d[..., 0], K[1, 2] + K[1, 1] * d[..., 1]], axis=-1)


@pytest.fixture(scope="module")
def scene_points():
    rng = np.random.default_rng(1)  # a scene where the uncorrected F's bias the focal length by 1.6–3.6 %
    scene = random_scene(rng, 120, N_CAM, SIZE, K=K_TRUE)
    return project(scene)  # (n_cam, n_pts, 2), undistorted pixels


def _pairs(x):
    return [(x[i], x[j]) for i in range(len(x)) for j in range(i + 1, len(x))]


def _calib_error(corr, model=None):
    if model is not None:
        corr = [(undistort_points(a, model), undistort_points(b, model)) for a, b in corr]
    Fs = np.array([fundamental_8point(a, b) for a, b in corr])
    return _focal_pp_error(calibrate(Fs, SIZE).K), Fs


# ----------------------------------------------------------------------------------------------------
# the model


def test_undistort_distort_round_trip():
    rng = np.random.default_rng(0)
    xy = rng.uniform([0, 0], SIZE, size=(200, 2))
    for lam in (-0.3, -0.1, 0.0, 0.08):
        m = DivisionModel(lam, SIZE)
        back = undistort_points(distort_points(xy, m), m)
        assert np.allclose(back, xy, atol=1e-9)
    m = DivisionModel(-0.1, SIZE)
    assert np.allclose(undistort_points(m.centre[None], m), m.centre[None])
    # barrel (λ < 0): undistortion pushes points outwards
    corner = np.array([[0.0, 0.0]])
    assert np.linalg.norm(undistort_points(corner, m) - m.centre) > np.linalg.norm(corner - m.centre)


def test_two_parameter_round_trip_and_corner_shift():
    rng = np.random.default_rng(0)
    xy = rng.uniform([0, 0], SIZE, size=(200, 2))
    for lam, lam2 in ((-0.15, -0.06), (-0.1, 0.05), (0.08, 0.03), (0.0, -0.05)):
        m = DivisionModel(lam, SIZE, lam2=lam2)
        xd = distort_points(xy, m)
        assert np.all(np.isfinite(xd))
        assert np.allclose(undistort_points(xd, m), xy, atol=1e-9)
    from colmap_screwcal.distortion import corner_shift_fraction
    r2 = (0.5 * np.hypot(*SIZE) / max(SIZE)) ** 2
    D = 1 - 0.15 * r2 - 0.06 * r2 ** 2
    assert corner_shift_fraction(-0.15, SIZE, -0.06) == pytest.approx(abs((D - 1) / D), rel=1e-12)
    assert corner_shift_fraction(-0.15, SIZE) == pytest.approx(0.15 * r2 / (1 - 0.15 * r2), rel=1e-12)
    assert corner_shift_fraction(-2.0, SIZE, -20.0) == float("inf")  # folds before the corner


def test_division_to_colmap_reproduces_the_model():
    m = DivisionModel(-0.1, SIZE)
    for name, n in (("SIMPLE_RADIAL", 1), ("RADIAL", 2)):
        k = division_to_colmap(m, K_TRUE, SIZE, name)
        assert len(k) == n
        # first order: k1 ≈ λ (f / s)²
        assert k[0] == pytest.approx(-0.1 * (890 / 1000) ** 2, rel=0.25)
    # RADIAL reproduces the division model over the image to a fraction of a pixel
    k1, k2 = division_to_colmap(m, K_TRUE, SIZE, "RADIAL", grid=21)
    gx, gy = np.meshgrid(np.linspace(0, SIZE[0], 21), np.linspace(0, SIZE[1], 21))
    xd = np.c_[gx.ravel(), gy.ravel()]
    xu = undistort_points(xd, m)
    # (K_TRUE's principal point is 10 px off the division centre: a small model difference)
    assert np.max(np.linalg.norm(_poly_distort(xu, k1, k2) - xd, axis=1)) < 1.5
    assert division_to_colmap(DivisionModel(0.0, SIZE), K_TRUE, SIZE, "RADIAL") == [0.0, 0.0]
    assert m.corner_shift_px > 10


# ----------------------------------------------------------------------------------------------------
# estimation on synthetic scenes


def test_division_model_recovered_exactly(scene_points):
    lam_true = -0.1
    truth = DivisionModel(lam_true, SIZE)
    xd = np.stack([distort_points(x, truth) for x in scene_points])
    corr = _pairs(xd)
    m = estimate_division_model(corr, SIZE)
    assert m.present
    assert m.lam == pytest.approx(lam_true, abs=1e-6)
    # corrected F's satisfy the epipolar constraint on the undistorted points
    (f_c, pp_c), Fs = _calib_error(corr, m)
    for (i, j), F in zip([(i, j) for i in range(N_CAM) for j in range(i + 1, N_CAM)], Fs):
        h1 = np.c_[scene_points[i], np.ones(len(scene_points[i]))]
        h2 = np.c_[scene_points[j], np.ones(len(scene_points[j]))]
        l = h1 @ F.T
        d = np.abs(np.sum(h2 * l, axis=1)) / np.linalg.norm(l[:, :2], axis=1)
        assert d.max() < 1e-4
    assert f_c < 1e-3 and pp_c < 1e-3
    (f_raw, _), _ = _calib_error(corr)
    assert f_raw > 1.0  # the bias the correction removes


def test_two_parameter_model_recovered_exactly(scene_points):
    truth = DivisionModel(-0.15, SIZE, lam2=-0.06)
    xd = np.stack([distort_points(x, truth) for x in scene_points])
    corr = _pairs(xd)
    m = estimate_division_model(corr, SIZE)
    assert m.present and "two-parameter model" in m.reason
    assert m.lam == pytest.approx(-0.15, abs=1e-4) and m.lam2 == pytest.approx(-0.06, abs=3e-4)
    (f_c, pp_c), _ = _calib_error(corr, m)
    assert f_c < 0.01 and pp_c < 0.01
    one = estimate_division_model(corr, SIZE, options=DistortionOptions(second_term=False))
    assert one.lam2 == 0.0 and np.isnan(one.lam2_estimate)
    (f_1, _), _ = _calib_error(corr, one)
    assert f_1 > 10 * max(f_c, 1e-3)  # the one-parameter model cannot follow the r⁴ term


def test_off_centre_distortion_recovered_about_its_own_centre(scene_points):
    """A crop: the lens's distortion centre (its principal point) is far from the image centre. About the right
    centre the division model is recovered exactly; about the image centre it is not."""
    c = (330.0, 260.0)
    truth = DivisionModel(-0.12, SIZE, centre_px=c)
    assert np.allclose(truth.centre, c)
    xd = np.stack([distort_points(x, truth) for x in scene_points])
    corr = _pairs(xd)
    m = estimate_division_model(corr, SIZE, centre=c)
    assert m.present and m.lam == pytest.approx(-0.12, abs=1e-5) and np.allclose(m.centre, c)
    assert m.summary()["centre_source"] == "given"
    assert m.corner_shift_px == pytest.approx(truth.corner_shift_px, rel=1e-3)
    (f_c, pp_c), _ = _calib_error(corr, m)
    wrong = estimate_division_model(corr, SIZE)
    (f_w, pp_w), _ = _calib_error(corr, wrong)
    assert f_c < 0.01 and pp_c < 0.01 and max(f_w, pp_w) > 10 * max(f_c, pp_c, 1e-3)
    with pytest.raises(ScrewcalError, match="centre"):
        estimate_division_model(corr, SIZE, centre=(np.nan, 1.0))


def test_second_term_kept_only_where_the_data_tell_it_from_zero(scene_points):
    rng = np.random.default_rng(11)
    xd = add_noise(rng, np.stack([distort_points(x, DivisionModel(-0.12, SIZE)) for x in scene_points]), 0.5)
    m = estimate_division_model(_pairs(xd), SIZE)
    assert m.present and m.lam2 == 0.0 and "one-parameter model" in m.reason
    assert np.isfinite(m.lam2_std) and abs(m.lam2_estimate) <= 3 * m.lam2_std
    assert m.lam == m.lam_estimate


def test_pair_costs_do_not_depend_on_the_batch(scene_points):
    """Each pair's profile cost is its own: the same whether alone or zero-padded beside a larger pair."""
    from colmap_screwcal.distortion import _pair_costs, _prepare_pairs
    xd = np.stack([distort_points(x, DivisionModel(-0.1, SIZE)) for x in scene_points])
    rng = np.random.default_rng(3)
    noisy = add_noise(rng, xd, 0.5)
    short = (noisy[0][:40], noisy[1][:40])
    long = (noisy[2], noisy[3])
    opt = DistortionOptions()
    s = float(max(SIZE))
    for lam in (-0.12, 0.0, 0.05):
        both = _pair_costs(_prepare_pairs([short, long], SIZE, opt), lam, opt, s)
        alone = [_pair_costs(_prepare_pairs([p], SIZE, opt), lam, opt, s) for p in (short, long)]
        for k in range(2):
            assert both[0][k] == pytest.approx(alone[k][0][0], rel=1e-9)
            assert both[1][k] == pytest.approx(alone[k][1][0], rel=1e-9)
    # a λ that folds a point of one pair (1 + λ r² ≤ 0) makes only that pair infinite
    c = np.array(SIZE) / 2.0
    r2 = np.maximum(np.sum(((noisy[0] - c) / s) ** 2, axis=1), np.sum(((noisy[1] - c) / s) ** 2, axis=1))
    central = (noisy[0][r2 < 0.02], noisy[1][r2 < 0.02])
    assert len(central[0]) >= 15 and np.max(np.sum(((noisy[2] - c) / s) ** 2, axis=1)) > 0.06
    cost, _ = _pair_costs(_prepare_pairs([central, long], SIZE, opt), -20.0, opt, s)
    assert np.isfinite(cost[0]) and np.isinf(cost[1])


@pytest.mark.parametrize("k1,k2", [(-0.08, 0.0), (-0.15, 0.02), (0.06, 0.01)])
def test_polynomial_distortion_approximated(scene_points, k1, k2):
    xd = _poly_distort(scene_points, k1, k2)
    corr = _pairs(xd)
    m = estimate_division_model(corr, SIZE)
    assert m.present
    # first order: λ ≈ k1 (s / f)²
    assert m.lam == pytest.approx(k1 * (1000 / 890) ** 2, rel=0.35)
    k_fit = division_to_colmap(m, K_TRUE, SIZE, "SIMPLE_RADIAL")[0]
    assert k_fit == pytest.approx(k1, abs=0.2 * abs(k1) + 0.01)
    (f_c, pp_c), _ = _calib_error(corr, m)
    (f_raw, pp_raw), _ = _calib_error(corr)
    assert f_c < 1.0 and pp_c < 1.0
    assert f_c < f_raw / 3
    assert f_raw > 1.0  # uncorrected: biased beyond the target


def test_no_distortion_judged_absent(scene_points):
    rng = np.random.default_rng(5)
    xn = add_noise(rng, scene_points, 0.5)
    m = estimate_division_model(_pairs(xn), SIZE)
    assert not m.present and m.lam == 0.0
    assert abs(m.lam_estimate) <= 3 * m.lam_std
    assert np.isfinite(m.lam_std) and m.lam_std < 0.05
    # noisy but distorted: detected
    xd = add_noise(rng, _poly_distort(scene_points, -0.15, 0.0), 0.5)
    assert estimate_division_model(_pairs(xd), SIZE).present


def test_absence_is_ruled_out_only_where_the_test_could_have_seen_distortion(scene_points):
    # an equivalence test: ruled out when every λ within 3σ_λ moves the corner by < 0.5 %, not merely "not found"
    rng = np.random.default_rng(5)
    precise = estimate_division_model(_pairs(add_noise(rng, scene_points, 0.1)), SIZE)
    assert not precise.present and precise.ruled_out and "ruled out" in precise.reason
    vague = estimate_division_model(_pairs(add_noise(rng, scene_points, 2.0)), SIZE)
    assert not vague.present and not vague.ruled_out and "not ruled out" in vague.reason
    r2 = (0.5 * np.hypot(*SIZE) / max(SIZE)) ** 2
    bound = abs(vague.lam_estimate) + 3 * vague.lam_std
    assert bound * r2 / (1 - bound * r2) >= 0.005  # the corner may move by more than the floor: undecided
    distorted = estimate_division_model(_pairs(add_noise(rng, _poly_distort(scene_points, -0.15), 0.1)), SIZE)
    assert distorted.present and not distorted.ruled_out
    assert not estimate_division_model(_pairs(scene_points)[:1], SIZE).ruled_out  # too few pairs: undecided


def test_too_few_pairs_keeps_zero(scene_points):
    m = estimate_division_model(_pairs(scene_points)[:1], SIZE)
    assert not m.present and m.lam == 0.0 and "too few pairs" in m.reason


# ----------------------------------------------------------------------------------------------------
# database


def _distort_database(path, lam):
    with pycolmap.Database.open(str(path)) as db:
        cam = db.read_camera(1)
    distort_keypoints(path, DivisionModel(lam, (int(cam.width), int(cam.height))))


def test_correct_pairs_on_a_database(tmp_path):
    s = make_synthetic_database(tmp_path / "d.db", num_images_per_camera=6, seed=1)
    _distort_database(s.database_path, -0.12)
    res = read_database(s.database_path, num_workers=1)
    pairs = res.pairs[1]
    before = database_fingerprint(s.database_path)
    corr = read_inlier_correspondences(s.database_path, 1, [(p.image_id2, p.image_id1) for p in pairs[:2]])
    assert len(corr) == 2 and corr[0][0].shape[1] == 2
    new, m = correct_pairs(pairs, res.cameras, s.database_path)
    assert database_fingerprint(s.database_path) == before
    assert m.present and m.lam == pytest.approx(-0.12, abs=2e-3)
    assert len(new) == len(pairs) and all(p.source == CORRECTED_SOURCE for p in new)
    for p in new:  # the corrected F's match the true (undistorted) geometry
        F = s.true_F(p.image_id1, p.image_id2)
        assert min(np.linalg.norm(p.F - F), np.linalg.norm(p.F + F)) < 1e-3


def test_correct_pairs_without_distortion_and_with_stored_distortion(tmp_path):
    s = make_synthetic_database(tmp_path / "u.db", num_images_per_camera=6, seed=2)
    res = read_database(s.database_path, num_workers=1)
    pairs = res.pairs[1]
    new, m = correct_pairs(pairs, res.cameras, s.database_path)
    assert not m.present and m.lam == 0.0
    assert [p.source for p in new] == [p.source for p in pairs]
    assert all(np.array_equal(a.F, b.F) for a, b in zip(new, pairs))
    # a camera that stores distortion: skipped (its keypoints were undistorted by read_database)
    cam = res.cameras[1]
    cam.undistorted_with = "SIMPLE_RADIAL"
    new, m = correct_pairs(pairs, cam, s.database_path)
    assert not m.present and "stores its distortion" in m.reason
    assert all(np.array_equal(a.F, b.F) for a, b in zip(new, pairs))


# ----------------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("field,value", [("lambda_bound", 0.0), ("lambda_bound", 5.0), ("grid_points", 2),
                                         ("detection_sigmas", -1.0), ("max_points_per_pair", 3),
                                         ("robust_scale_px", float("nan")), ("seed", 1.5),
                                         ("min_points_per_pair", 10_000), ("second_term", 1),
                                         ("recentre_rounds", -1), ("recentre_rounds", 2.5)])
def test_bad_options(field, value):
    with pytest.raises(ScrewcalError, match=field) as exc:
        DistortionOptions(**{field: value}).check()
    assert "\n" not in str(exc.value)


def test_bad_inputs(tmp_path, scene_points):
    with pytest.raises(ScrewcalError):
        estimate_division_model([(np.zeros((20, 3)), np.zeros((20, 3)))], SIZE)
    with pytest.raises(ScrewcalError):
        estimate_division_model([(np.zeros((20, 2)), np.zeros((21, 2)))], SIZE)
    with pytest.raises(ScrewcalError):
        estimate_division_model(_pairs(scene_points), (0, 100))
    with pytest.raises(ScrewcalError):
        estimate_division_model([1, 2], SIZE)
    with pytest.raises(ScrewcalError):
        undistort_points(np.zeros(4), DivisionModel(0.1, SIZE))
    with pytest.raises(ScrewcalError, match="colmap_model"):
        division_to_colmap(DivisionModel(0.1, SIZE), K_TRUE, SIZE, "OPENCV")
    with pytest.raises(ScrewcalError):
        division_to_colmap(DivisionModel(0.1, SIZE), np.eye(2), SIZE)
    with pytest.raises(ScrewcalError, match="not found"):
        read_inlier_correspondences(tmp_path / "missing.db", 1, [(1, 2)])
    s = make_synthetic_database(tmp_path / "b.db", num_images_per_camera=4, seed=3)
    res = read_database(s.database_path, num_workers=1)
    with pytest.raises(ScrewcalError, match="camera"):
        read_inlier_correspondences(s.database_path, 7, [(1, 2)])
    with pytest.raises(ScrewcalError, match="no image"):
        read_inlier_correspondences(s.database_path, 1, [(1, 99)])
    p = res.pairs[1]
    other = PairGeometry(**{**p[0].__dict__, "camera_id": 2})
    with pytest.raises(ScrewcalError, match="one camera"):
        correct_pairs([p[0], other], res.cameras, s.database_path)
    with pytest.raises(ScrewcalError, match="at least one pair"):
        correct_pairs([], res.cameras, s.database_path)
    with pytest.raises(ScrewcalError, match="not among"):
        correct_pairs([other], res.cameras, s.database_path)
