"""The priors of calibrate() as objects: each one's contributions alone, and the new FocalLength prior end to end."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from colmap_screwcal import (CalibrationOptions, FocalLength, PrincipalPoint, Prior, RotationAngles, UnitAspect,
                             ZeroSkew, calibrate)
from colmap_screwcal import screw_transform as st
from colmap_screwcal.priors import PriorContext, search_space
from colmap_screwcal.research import synthetic as sy
from colmap_screwcal.retraction import conic_frame

SIZE = (500, 500)
K_SQUARE = np.array([[700.0, 0, 240], [0, 700, 260], [0, 0, 1]])


def roll_fs(K, seed, n=6):
    """Noise-free F's of cameras that only roll about their optical axes (all rotation axes parallel to it) and
    translate in 3-D: a critical motion for the focal length (K R K⁻¹ does not depend on f), though every pair
    is a proper screw (γ ≠ 0)."""
    rng = np.random.default_rng(seed)
    Rs, ts = [], []
    for _ in range(n):
        R = Rotation.from_euler("z", rng.uniform(-60, 60), degrees=True).as_matrix()
        Rs.append(R)
        ts.append(-R @ rng.uniform(-0.5, 0.5, 3))
    return np.array([sy.true_fundamental(K, Rs[i], ts[i], Rs[j], ts[j]) for i in range(n) for j in range(i + 1, n)])


def params(K):
    return np.array([K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]])


def context(m=15, size=SIZE, options=None):
    Fs = roll_fs(K_SQUARE, 0)[:m]
    T = np.array([[500, 0, 250], [0, 500, 250], [0, 0, 1.0]])
    parts = st.decompose_fundamental(T.T[None] @ Fs @ T[None])
    return PriorContext(size, len(Fs), parts, conic_frame(parts), options or CalibrationOptions())


# ----------------------------------------------------------------------------------------------------------
# FocalLength: the focal from the prior where the F's leave it undetermined


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_focal_undetermined_without_the_prior_is_flagged(seed):
    cal = calibrate(roll_fs(K_SQUARE, seed), SIZE, priors=[ZeroSkew(), UnitAspect()])
    assert cal.degenerate and cal.degeneracy == "a direction of K is not determined"
    assert cal.confidence == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("square", [True, False])
def test_focal_prior_recovers_the_focal_to_its_precision_and_the_rest_exactly(seed, square):
    f, sigma = K_SQUARE[0, 0], 7.0
    Fs = roll_fs(K_SQUARE, seed)
    square_priors = [ZeroSkew(), UnitAspect()] if square else []
    # the prior 2σ off: the data say nothing about f, so the estimate is the prior's mean
    cal = calibrate(Fs, SIZE, priors=square_priors + [FocalLength(f + 2 * sigma, sigma)])
    assert not cal.degenerate and cal.degeneracy is None
    assert abs(cal.K[0, 0] - f) <= 2 * sigma + 1e-3
    assert cal.K[0, 0] == pytest.approx(f + 2 * sigma, abs=1e-3)
    assert cal.K[1, 1] == pytest.approx(cal.K[0, 0], rel=1e-6)  # fy through the aspect
    assert np.abs(params(cal.K)[2:] - params(K_SQUARE)[2:]).max() < 1e-4  # skew and principal point exact
    # the prior at the truth: K exactly
    exact = calibrate(Fs, SIZE, priors=square_priors + [FocalLength(f, sigma)])
    assert np.abs(exact.K - K_SQUARE).max() / f < 1e-6


def test_focal_prior_does_not_move_a_determined_focal():
    rng = np.random.default_rng(4)
    sc = sy.random_scene(rng, 60, 6)
    Fs = [sy.true_fundamental(sc.K, sc.R[i], sc.t[i], sc.R[j], sc.t[j]) for i in range(6) for j in range(i + 1, 6)]
    cal = calibrate(Fs, SIZE, priors=[FocalLength(sc.K[0, 0] * 1.01, sc.K[0, 0] * 0.05)])
    assert np.abs(cal.K - sc.K).max() / sc.K[0, 0] < 1e-3


def test_focal_prior_jacobian_is_exact():
    ctx = context()
    p = FocalLength(650.0, 12.0)
    v = np.array([np.log(1.3), 0.02, 0.01, -0.03, 0.04])
    J = p.jacobian(v, ctx, 0.3)
    d = np.zeros(5)
    d[0] = 1e-7
    num = (p.residuals(v + d, ctx, 0.3) - p.residuals(v - d, ctx, 0.3)) / 2e-7
    assert J.shape == (1, 5) and J[0, 0] == pytest.approx(num[0], rel=1e-7) and not J[0, 1:].any()


def test_focal_prior_narrows_the_search_box():
    ctx = context()
    box = ctx.options.search_box
    b = FocalLength(700.0, 10.0).restrict(box, ctx)
    assert np.allclose(np.exp(b[0]) * 500, [670.0, 730.0])
    assert np.array_equal(b[1:], box[1:])
    # a prior wider than its mean keeps the plausible lower bound
    assert FocalLength(700.0, 400.0).restrict(box, ctx)[0, 0] == box[0, 0]


# ----------------------------------------------------------------------------------------------------------
# The other priors' contributions


def test_fixed_coordinates_and_known_angles():
    ctx = context()
    space = search_space([ZeroSkew(), UnitAspect(), RotationAngles({3: 0.2, 1: 0.4})], ctx)
    assert space.free.tolist() == [True, False, False, True, True]
    assert space.skew_and_aspect_fixed
    assert np.isnan(space.theta_known[[0, 2, 4]]).all() and space.theta_known[[1, 3]].tolist() == [0.4, 0.2]
    assert space.lower[1] == space.upper[1] == 0.0


def test_principal_point_prior_box_and_rows():
    ctx = context(size=(600, 400))
    p = PrincipalPoint(330.0, 190.0, sigma_px=6.0)
    b = p.restrict(ctx.options.search_box, ctx)
    c = np.array([30.0, -10.0]) / 600
    assert np.allclose(b[3:5], np.stack([c - 18 / 600, c + 18 / 600], 1))
    v = np.array([0.0, 0, 0, c[0] + 12 / 600, c[1]])
    assert np.allclose(p.residuals(v, ctx, 0.5), [2 * 0.5, 0.0])  # 2σ off, in units of the data residuals
    # without sigma_px: CalibrationOptions.principal_point_sigma × max(w, h)
    assert np.allclose(PrincipalPoint(330.0, 190.0).residuals(v, ctx, 1.0), [12 / 12, 0.0])
    # a prior outside the plausible box is trusted over the box
    far = PrincipalPoint(1000.0, 190.0, 5.0).restrict(ctx.options.search_box, ctx)
    assert far[3, 0] < far[3, 1] and far[3, 0] > 0.5


def test_rotation_angle_rows_vanish_at_the_truth():
    ctx = context()
    T = np.array([[500, 0, 250], [0, 500, 250], [0, 0, 1.0]])
    v = np.log(K_SQUARE[0, 0] / 500), 0.0, 0.0, (K_SQUARE[0, 2] - 250) / 500, (K_SQUARE[1, 2] - 250) / 500
    from colmap_screwcal.retraction import retract
    _, _, theta, _, _ = retract(ctx.parts, (np.linalg.inv(T) @ K_SQUARE)[None], conic=ctx.conic)
    p = RotationAngles({2: float(theta[2]), 0: float(theta[0])})
    assert list(p.angles) == [0, 2]
    assert np.abs(p.residuals(np.array(v), ctx, 1.0)).max() < 1e-9


@pytest.mark.parametrize("make, words", [
    (lambda: PrincipalPoint(100, 100, sigma_px=0), "sigma_px"),
    (lambda: PrincipalPoint(np.nan, 100), "cx"),
    (lambda: FocalLength(-5, 1), "f_px"),
    (lambda: FocalLength(500, np.inf), "sigma_px"),
    (lambda: RotationAngles({0: 0.0}), "rotation-angle prior"),
    (lambda: RotationAngles({"a": 0.3}), "rotation-angle prior"),
    (lambda: RotationAngles([0.3]), "mapping"),
])
def test_bad_prior_values_raise_at_construction(make, words):
    with pytest.raises(ValueError, match=words):
        make()


def test_bad_prior_combinations():
    ctx = context()
    with pytest.raises(ValueError, match="rotation-angle prior 20"):
        search_space([RotationAngles({20: 0.3})], ctx)
    with pytest.raises(ValueError, match="given twice"):
        search_space([RotationAngles({1: 0.3}), RotationAngles({1: 0.4})], ctx)
    with pytest.raises(ValueError, match="sequence of prior objects"):
        search_space(ZeroSkew(), ctx)


class PrincipalPointAtCentre(Prior):
    """A prior written outside the package: cx = cy = 0 (the image centre) fixed, as COLMAP assumes."""

    def fixed(self):
        return {3: 0.0, 4: 0.0}


def test_a_new_prior_is_one_class():
    K = np.array([[700.0, 0, 250], [0, 720, 250], [0, 0, 1]])
    rng = np.random.default_rng(5)
    sc = sy.random_scene(rng, 60, 6, K=K)
    Fs = [sy.true_fundamental(K, sc.R[i], sc.t[i], sc.R[j], sc.t[j]) for i in range(6) for j in range(i + 1, 6)]
    cal = calibrate(Fs, SIZE, priors=[PrincipalPointAtCentre()])
    assert cal.K[0, 2] == 250 and cal.K[1, 2] == 250
    assert np.abs(cal.K - K).max() / 700 < 1e-6
    assert cal.K_std[0, 2] == 0 and cal.K_std[1, 2] == 0
