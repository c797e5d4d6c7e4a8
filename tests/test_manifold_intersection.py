"""Specification of calibrate(): the manifold intersection of §4 with its refinement."""

import warnings

import numpy as np
import pytest

from colmap_screwcal import (CalibrationOptions, PrincipalPoint, RotationAngles, ScrewcalError, ScrewcalWarning,
                             UnitAspect, ZeroSkew, calibrate)
from colmap_screwcal.research import synthetic as sy
from colmap_screwcal.manifold_intersection import retract, sketch_manifolds
from colmap_screwcal import screw_transform as st

SIZE = (500, 500)


def scene_fs(seed, n_cameras=6, n_points=60, noise=0.0, K=None, **kw):
    rng = np.random.default_rng(seed)
    sc = sy.random_scene(rng, n_points, n_cameras, K=K, **kw)
    x = sy.project(sc)
    if noise:
        x = sy.add_noise(rng, x, noise)
        Fs, pairs = sy.pair_fundamentals(x, "8point")
    else:
        Fs = [sy.true_fundamental(sc.K, sc.R[i], sc.t[i], sc.R[j], sc.t[j])
              for i in range(n_cameras) for j in range(i + 1, n_cameras)]
        pairs = [(i, j) for i in range(n_cameras) for j in range(i + 1, n_cameras)]
    return sc, np.array(Fs), pairs


def rel_err(K, K_true):
    return np.abs(K - K_true).max() / K_true[0, 0]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noise_free_fundamentals_give_K_exactly(seed):
    sc, Fs, pairs = scene_fs(seed)
    cal = calibrate(list(Fs), image_size=SIZE, seed=0)
    assert rel_err(cal.K, sc.K) < 1e-6
    assert cal.K[2, 2] == 1 and cal.K[1, 0] == cal.K[2, 0] == cal.K[2, 1] == 0
    assert cal.pairs_rejected.size == 0 and cal.pairs_used.size == len(Fs)
    assert cal.confidence > 0.9
    assert cal.principal_point_determined
    assert not cal.warnings


def test_per_pair_screw_parameters_match_the_truth():
    sc, Fs, pairs = scene_fs(4)
    cal = calibrate(Fs, SIZE, pairs=pairs)
    for k, (i, j) in enumerate(pairs):
        sm = st.screw_from_poses(sc.R[i], sc.t[i], sc.R[j], sc.t[j])
        assert cal.theta[k] == pytest.approx(sm.theta, abs=1e-6)
        assert abs(cal.gamma[k]) == pytest.approx(abs(sm.gamma), rel=1e-5)
        h3 = sc.K @ sm.R_A[:, 2]
        h3 /= np.linalg.norm(h3)
        assert min(np.linalg.norm(cal.axis_vanishing_point[k] - h3), np.linalg.norm(cal.axis_vanishing_point[k] + h3)) < 1e-6


def test_retraction_is_the_identity_on_the_manifold():
    sc, Fs, _ = scene_fs(5)
    T = np.array([[500, 0, 250], [0, 500, 250], [0, 0, 1.0]])
    parts = st.decompose_fundamental(T.T[None] @ Fs @ T[None])
    Kn = np.linalg.inv(T) @ sc.K
    Kp, ok, *_ = retract(parts, Kn[None])
    assert ok.all()
    assert np.abs(Kp - Kn).max() < 1e-10


def test_voting_alone_lands_near_the_truth():
    sc, Fs, _ = scene_fs(6)
    cal = calibrate(Fs, SIZE, options=CalibrationOptions(refine=False))
    assert sy.calibration_error(sc.K, cal.K) < 0.02
    votes = cal.diagnostics["votes"]
    assert votes[0] >= 0.8 * len(Fs)  # nearly every manifold passes through the first winning voxel


def test_noisy_fundamentals_give_a_close_K_with_its_uncertainty():
    errs, z = [], []
    for seed in range(6):
        sc, Fs, _ = scene_fs(seed, n_points=100, noise=0.5)
        cal = calibrate(Fs, SIZE)
        errs.append(sy.calibration_error(sc.K, cal.K))
        z.append(abs(cal.K[0, 0] - sc.K[0, 0]) / cal.K_std[0, 0])
    assert np.median(errs) < 0.01
    assert np.median(z) < 3  # the reported std is of the right size


def test_clustered_covariance_counts_a_cluster_as_one_observation():
    """The cluster-robust covariance (calibrate's groups=): every pair given twice, each with its copy in one
    cluster, gives exactly the clustered covariance of the pairs once, each its own cluster, while the stated
    covariance, which takes the copies for independent pairs, shrinks about by half; with iid pairs the clustered
    and stated covariances agree in size."""
    sc, Fs, _ = scene_fs(2, n_points=100, noise=0.5)
    m = len(Fs)
    start = calibrate(Fs, SIZE).K  # one start for both (the voting draws its subset from m or 2m pairs)
    once = calibrate(Fs, SIZE, start_K=start, groups=np.arange(m))
    twice = calibrate(np.concatenate([Fs, Fs]), SIZE, start_K=start, groups=np.r_[np.arange(m), np.arange(m)])
    np.testing.assert_allclose(twice.K, once.K, rtol=1e-6)
    # s² (JᵀJ)⁻¹ with s² = |r|²/(rows − 5): the copies double JᵀJ and |r|², and add m rows
    np.testing.assert_allclose(twice.covariance[0, 0], (m - 5) / (2 * m - 5) * once.covariance[0, 0], rtol=1e-3)
    np.testing.assert_allclose(twice.covariance_clustered, once.covariance_clustered, rtol=1e-3,
                               atol=1e-6 * np.abs(once.covariance_clustered).max())
    ratio = np.diag(once.covariance_clustered)[[0, 3, 4]] / np.diag(once.covariance)[[0, 3, 4]]
    assert np.all((ratio > 0.2) & (ratio < 5)), ratio
    assert calibrate(Fs, SIZE).covariance_clustered is None  # no groups, none computed
    assert calibrate(Fs, SIZE, groups=np.zeros(m, int)).covariance_clustered is None  # one cluster: none
    with pytest.raises(ScrewcalError, match="groups"):
        calibrate(Fs, SIZE, groups=np.arange(m - 1))


def test_zero_skew_and_unit_aspect_priors():
    K = np.array([[900.0, 0, 260], [0, 900.0, 235], [0, 0, 1]])
    sc, Fs, _ = scene_fs(7, K=K)
    cal = calibrate(Fs, SIZE, priors=[ZeroSkew(), UnitAspect()])
    assert cal.K[0, 1] == 0 and cal.K[0, 0] == pytest.approx(cal.K[1, 1], rel=1e-12)
    assert rel_err(cal.K, K) < 1e-6
    # with the priors three pairs suffice
    cal3 = calibrate(Fs[:3], SIZE, priors=[ZeroSkew(), UnitAspect()])
    assert rel_err(cal3.K, K) < 1e-5


def test_principal_point_prior_pulls_an_undetermined_principal_point():
    sc, Fs, _ = scene_fs(8, n_points=30, noise=2.0)
    free = calibrate(Fs, SIZE)
    pp = (sc.K[0, 2], sc.K[1, 2])
    cal = calibrate(Fs, SIZE, priors=[PrincipalPoint(*pp, sigma_px=1.0)])
    assert np.hypot(cal.K[0, 2] - pp[0], cal.K[1, 2] - pp[1]) < 2.0
    assert np.hypot(cal.K[0, 2] - pp[0], cal.K[1, 2] - pp[1]) <= np.hypot(free.K[0, 2] - pp[0], free.K[1, 2] - pp[1]) + 1e-9


def test_known_rotation_angle_prior():
    sc, Fs, pairs = scene_fs(9)
    i, j = pairs[0]
    theta = st.screw_from_poses(sc.R[i], sc.t[i], sc.R[j], sc.t[j]).theta
    cal = calibrate(Fs, SIZE, priors=[RotationAngles({0: theta})])
    assert rel_err(cal.K, sc.K) < 1e-6
    assert cal.theta[0] == pytest.approx(theta, abs=1e-9)
    with pytest.raises(ValueError, match="rotation-angle prior"):
        calibrate(Fs, SIZE, priors=[RotationAngles({99: 0.3})])
    with pytest.raises(ValueError, match="rotation-angle prior"):
        RotationAngles({0: 4.0})


def test_outliers_are_rejected_and_do_not_move_K():
    rng = np.random.default_rng(10)
    sc, Fs, _ = scene_fs(10, n_cameras=7, n_points=100, noise=0.5)
    clean = calibrate(Fs, SIZE)
    bad = rng.choice(len(Fs), len(Fs) // 5, replace=False)
    Fo = Fs.copy()
    for k in bad:  # random rank-2 matrices
        U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
        Fo[k] = U @ np.diag([1.0, rng.uniform(0.1, 1), 0]) @ Vt
    cal = calibrate(Fo, SIZE)
    assert np.isin(bad, cal.pairs_rejected).mean() >= 0.9
    assert sy.calibration_error(sc.K, cal.K) <= 1.5 * sy.calibration_error(sc.K, clean.K) + 1e-3


def turntable_fs(K):
    """Six views of pure turntable motion: every pair is a screw with γ = 0 about one fixed axis."""
    from scipy.spatial.transform import Rotation

    R0 = Rotation.from_euler("xyz", [-110, 5, 80], degrees=True).as_matrix()
    C0 = np.array([3.0, 0.5, 1.5])
    Rs, ts = [], []
    for phi in np.deg2rad([0, 12, 25, 33, 47, 60]):
        Rz = Rotation.from_euler("z", phi).as_matrix()
        Rs.append(R0 @ Rz.T)
        ts.append(-Rs[-1] @ Rz @ C0)
    return [sy.true_fundamental(K, Rs[i], ts[i], Rs[j], ts[j]) for i in range(6) for j in range(i + 1, 6)]


def test_pure_turntable_motion_is_flagged_not_answered():
    K = np.array([[700.0, 0, 240], [0, 720, 260], [0, 0, 1]])
    cal = calibrate(turntable_fs(K), SIZE)
    assert any("degenerate" in w for w in cal.warnings)
    assert cal.confidence == 0.0
    assert cal.degenerate and cal.degeneracy == "no manifold reached the search volume"


def test_axes_through_one_point_never_give_a_confident_wrong_K():
    """Cameras all looking at one point (pycolmap.synthesize_dataset's layout, NOTES.md): with noise the
    estimate may be poor, but then its confidence must say so."""
    for seed in range(4):
        sc, Fs, _ = scene_fs(20 + seed, n_points=60, noise=1.0, target_radius=0.0)
        cal = calibrate(Fs, SIZE)
        if cal.confidence > 0.5:
            assert abs(cal.K[0, 0] / sc.K[0, 0] - 1) < 0.05


def test_two_pairs_without_priors_warn_and_have_no_confidence():
    sc, Fs, _ = scene_fs(12)
    cal = calibrate(Fs[:2], SIZE)
    assert any("usable pairs" in w for w in cal.warnings)
    assert cal.confidence == 0.0
    assert cal.degenerate and cal.degeneracy == "fewer than 3 usable pairs"


def test_deterministic_for_a_seed():
    sc, Fs, _ = scene_fs(13, noise=1.0)
    a, b = calibrate(Fs, SIZE, seed=3), calibrate(Fs, SIZE, seed=3)
    np.testing.assert_array_equal(a.K, b.K)
    assert a.diagnostics["votes"] == b.diagnostics["votes"]


def test_invariant_to_scale_and_sign_of_each_F():
    sc, Fs, _ = scene_fs(14)
    rng = np.random.default_rng(0)
    scaled = Fs * (rng.uniform(1e-3, 1e3, len(Fs)) * rng.choice([-1, 1], len(Fs)))[:, None, None]
    assert rel_err(calibrate(scaled, SIZE).K, sc.K) < 1e-6


def test_sketch_manifolds_passes_through_K():
    sc, Fs, _ = scene_fs(15)
    pts = sketch_manifolds(Fs, SIZE, sc.K, relative_half_width=0.05, n=300)
    assert pts.shape == (len(Fs), 300, 5)
    assert np.isfinite(pts[..., 0]).mean() > 0.3


@pytest.mark.parametrize(
    "Fs, size, words",
    [
        ([], SIZE, "no fundamental"),
        ([np.eye(3)[[0, 1, 1]]], SIZE, "at least 2"),
        ([np.zeros((3, 4)), np.zeros((3, 4))], SIZE, "shape"),
        ([np.full((3, 3), np.nan)] * 3, SIZE, "NaN"),
        ([np.eye(3)] * 3, SIZE, "rank 3"),
        ("valid", (0, 500), "image_size"),
        ("valid", (500, -1), "image_size"),
        ("valid", (500,), "image_size"),
    ],
)
def test_bad_inputs_raise_value_errors_naming_the_problem(Fs, size, words):
    if isinstance(Fs, str):
        Fs = scene_fs(0)[1]
    with pytest.raises(ValueError, match=words):
        calibrate(Fs, image_size=size)


def test_many_pairs_vote_with_a_subset_spread_over_all_images():
    sc, Fs, pairs = scene_fs(16, n_cameras=12, n_points=40, noise=0.5)
    cal = calibrate(Fs, SIZE, pairs=pairs, options=CalibrationOptions(max_voting_pairs=10))
    voters = np.asarray(pairs)[cal.diagnostics["voting_pairs"]]
    assert len(voters) == 10 and len(np.unique(voters)) >= 10
    assert sy.calibration_error(sc.K, cal.K) < 0.02


def test_bad_weights_pairs_and_priors():
    Fs = scene_fs(0)[1]
    with pytest.raises(ValueError, match="pairs"):
        calibrate(Fs, SIZE, pairs=[(0, 1)])
    with pytest.raises(ValueError, match="weights"):
        calibrate(Fs, SIZE, weights=[1.0])
    with pytest.raises(ValueError, match="priors must be a sequence of prior objects"):
        calibrate(Fs, SIZE, priors={"focal": 3})
    with pytest.raises(ValueError, match="unknown prior"):
        calibrate(Fs, SIZE, priors=["zero_skew"])
    with pytest.raises(ValueError, match="options must be a CalibrationOptions"):
        calibrate(Fs, SIZE, options={"bins": 5})
    with pytest.raises(ValueError, match="start_K"):
        calibrate(Fs, SIZE, start_K=np.eye(2))


def test_calibrate_warns_nothing_and_prints_nothing(capsys):
    """Side effects: the messages are returned in Calibration.warnings only; emit_warnings() emits them."""
    K = np.array([[700.0, 0, 240], [0, 720, 260], [0, 0, 1]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cal = calibrate(turntable_fs(K), SIZE)
    assert cal.warnings
    assert capsys.readouterr() == ("", "")
    with pytest.warns(ScrewcalWarning, match="degenerate"):
        cal.emit_warnings()


def test_assessment_fields():
    sc, Fs, _ = scene_fs(0)
    cal = calibrate(Fs, SIZE)
    assert not cal.degenerate and cal.degeneracy is None
    assert cal.f_rel_std == pytest.approx(cal.K_std[0, 0] / cal.K[0, 0])
    s = cal.summary()
    assert {"degenerate", "degeneracy", "f_rel_std", "confidence"} <= set(s)
    for key in ("levels", "votes", "region_half_width", "voting_pairs", "samples_per_level", "K_voting",
                "hyperplane_manifolds", "flatness", "time_s", "normaliser"):
        assert key in cal.diagnostics


def test_start_K_skips_the_voting():
    sc, Fs, _ = scene_fs(3)
    K0 = sc.K * np.array([[1.05, 1, 1], [1, 0.97, 1], [1, 1, 1]])
    cal = calibrate(Fs, SIZE, start_K=K0)
    assert cal.diagnostics["votes"] == [] and not cal.degenerate
    assert rel_err(cal.K, sc.K) < 1e-6
