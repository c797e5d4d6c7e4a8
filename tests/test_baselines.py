"""Tests of the Mendonça–Cipolla and poselib focal-only baselines."""

import numpy as np
import pytest

from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.research.baselines import (
    _params_from_K,
    calibrate_mendonca_cipolla,
    focal_poselib,
    mendonca_cipolla_residuals,
    normalising_transform,
)
from colmap_screwcal.research.synthetic import random_scene, true_fundamental


def _true_Fs(scene):
    n = scene.n_cameras
    return [true_fundamental(scene.K, scene.R[i], scene.t[i], scene.R[j], scene.t[j])
            for i in range(n) for j in range(i + 1, n)]


@pytest.fixture(scope="module")
def scene():
    return random_scene(np.random.default_rng(21), 40, 6)


def test_residuals_zero_at_truth(scene):
    Fs = _true_Fs(scene)
    T = normalising_transform(scene.image_size)
    Fn = np.array([T.T @ F @ T for F in Fs])
    p = _params_from_K(np.linalg.inv(T) @ scene.K)
    r = mendonca_cipolla_residuals(p, Fn)
    assert r.shape == (15,)
    assert np.max(np.abs(r)) < 1e-12
    # a wrong K gives non-zero residuals
    q = p.copy()
    q[0] += 0.1
    q[3] += 0.05
    assert np.max(np.abs(mendonca_cipolla_residuals(q, Fn))) > 1e-3


def test_recovers_K_from_perturbed_start(scene):
    Fs = _true_Fs(scene)
    K0 = scene.K.copy()
    K0[0, 0] *= 1.1
    K0[1, 1] *= 0.92
    K0[0, 1] += 4.0
    K0[0, 2] += 25.0
    K0[1, 2] -= 20.0
    K = calibrate_mendonca_cipolla(Fs, scene.image_size, K0=K0)
    for a, b in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert abs(K[a, b] - scene.K[a, b]) / abs(scene.K[a, b]) < 1e-6
    assert np.max(np.abs(K - scene.K)) / np.linalg.norm(scene.K) < 1e-6
    # sign and scale of F do not matter
    K2 = calibrate_mendonca_cipolla([-3 * F for F in Fs], scene.image_size, K0=K0)
    assert np.max(np.abs(K2 - scene.K)) / np.linalg.norm(scene.K) < 1e-6


def test_constrained_variants():
    rng = np.random.default_rng(5)
    K = np.array([[900.0, 0.0, 250.0], [0.0, 870.0, 250.0], [0.0, 0.0, 1.0]])
    sc = random_scene(rng, 30, 6, K=K)
    Fs = _true_Fs(sc)
    Kf = calibrate_mendonca_cipolla(Fs, sc.image_size, fix_principal_point=True, zero_skew=True)
    assert Kf[0, 1] == 0.0 and Kf[0, 2] == 250.0 and Kf[1, 2] == 250.0
    assert np.max(np.abs(Kf - K)) < 1e-4
    Kw = calibrate_mendonca_cipolla(Fs, sc.image_size, weights=np.ones(15), loss="soft_l1")
    assert np.max(np.abs(Kw - K)) < 1e-3


def test_bad_inputs(scene):
    with pytest.raises(ScrewcalError):
        calibrate_mendonca_cipolla([np.eye(2)], (500, 500))
    with pytest.raises(ScrewcalError):
        calibrate_mendonca_cipolla([], (500, 500))
    with pytest.raises(ScrewcalError):
        calibrate_mendonca_cipolla(_true_Fs(scene), (500,))
    with pytest.raises(ScrewcalError):
        calibrate_mendonca_cipolla(_true_Fs(scene), (500, 500), weights=[1.0, 2.0])
    with pytest.raises(ScrewcalError):
        mendonca_cipolla_residuals(np.zeros(4), _true_Fs(scene))


def test_poselib_focal_noise_free():
    pytest.importorskip("poselib")
    rng = np.random.default_rng(9)
    K = np.array([[750.0, 0.0, 250.0], [0.0, 750.0, 250.0], [0.0, 0.0, 1.0]])
    sc = random_scene(rng, 30, 6, K=K)
    Kp = focal_poselib(_true_Fs(sc), sc.image_size)
    assert abs(Kp[0, 0] - 750.0) / 750.0 < 1e-3
    assert Kp[0, 0] == Kp[1, 1] and Kp[0, 1] == 0.0
    assert Kp[0, 2] == 250.0 and Kp[1, 2] == 250.0
