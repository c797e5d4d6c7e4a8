"""Specification of the screw-transform equations (§2, §3, Appendix A) on noise-free pairs."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from colmap_screwcal import screw_transform as st
from colmap_screwcal.errors import ScrewcalError

N = 1000


def random_K(rng, n):
    """K in normalised image coordinates (pixels / max(w, h), origin at the image centre), as calibrate() uses
    them internally: f ∈ [0.3, 3], aspect ∈ [0.9, 1.1], skew ≤ 2% of f, principal point within ±0.3."""
    f = rng.uniform(0.3, 3.0, n)
    K = np.zeros((n, 3, 3))
    K[:, 0, 0] = f
    K[:, 1, 1] = f * rng.uniform(0.9, 1.1, n)
    K[:, 0, 1] = f * rng.uniform(-0.02, 0.02, n)
    K[:, 0, 2] = rng.uniform(-0.3, 0.3, n)
    K[:, 1, 2] = rng.uniform(-0.3, 0.3, n)
    K[:, 2, 2] = 1
    return K


def random_pairs(seed, n=N):
    """n random (K, pose1, pose2) with general screw motions (θ ∈ [0.1, 1.5], |γ| ≳ 0.05)."""
    rng = np.random.default_rng(seed)
    K = random_K(rng, n)
    R1 = Rotation.random(n, random_state=seed).as_matrix()
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(axis * rng.uniform(0.1, 1.5, n)[:, None]).as_matrix()
    R2 = dR @ R1
    t1 = rng.normal(size=(n, 3))
    t2 = rng.normal(size=(n, 3))
    return K, R1, t1, R2, t2


def fundamental(K, R1, t1, R2, t2):
    R = R2 @ np.swapaxes(R1, -1, -2)
    t = t2 - np.einsum("...ij,...j->...i", R, t1)
    E = st.skew(t) @ R
    Kinv = np.linalg.inv(K)
    return np.swapaxes(Kinv, -1, -2) @ E @ Kinv


def test_decomposition_eq1_3_equals_eq4_5():
    rng = np.random.default_rng(0)
    K = random_K(rng, N)
    R = Rotation.random(N, random_state=0).as_matrix()
    H = K @ R
    theta = rng.uniform(0.01, np.pi - 0.01, N)
    gamma = rng.normal(0, 1, N)
    F45 = st.fundamental_from_screw(H, theta, gamma)
    F13, Fm, Fp = st.fundamental_decomposition(H, theta, gamma)
    rel = np.linalg.norm(F45 - F13, axis=(1, 2)) / np.linalg.norm(F45, axis=(1, 2))
    assert rel.max() < 1e-10
    # Eq. 11 splits F exactly into these parts
    np.testing.assert_allclose(0.5 * (F45 - np.swapaxes(F45, 1, 2)), Fm, atol=1e-10 * np.abs(F45).max())


def test_screw_frame_of_poses_reproduces_the_pair():
    """§2 frame: camera A at (1,0,0), screw axis = z, camera B = S(γ, θ) applied to camera A."""
    K, R1, t1, R2, t2 = random_pairs(1, 50)
    for i in range(50):
        sm = st.screw_from_poses(R1[i], t1[i], R2[i], t2[i])
        C1, C2 = -R1[i].T @ t1[i], -R2[i].T @ t2[i]
        to_frame = lambda X: sm.W @ (X - sm.point) / sm.radius  # noqa: E731
        np.testing.assert_allclose(to_frame(C1), [1, 0, 0], atol=1e-9)
        c, s = np.cos(sm.theta), np.sin(sm.theta)
        np.testing.assert_allclose(to_frame(C2), [c, s, sm.gamma], atol=1e-8)
        assert 0 < sm.theta < np.pi
        F_true = fundamental(K[i], R1[i], t1[i], R2[i], t2[i])
        F_screw = st.fundamental_from_screw(K[i] @ sm.R_A, sm.theta, sm.gamma)
        a = F_true / np.linalg.norm(F_true)
        b = F_screw / np.linalg.norm(F_screw)
        assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-9


@pytest.mark.parametrize("use_conic", [False, True])
def test_round_trip_recovers_K(use_conic):
    """random K, poses → F · (random non-zero scale, either sign) → true (κ or t, θ, γ) → K."""
    K, R1, t1, R2, t2 = random_pairs(2)
    rng = np.random.default_rng(3)
    F = fundamental(K, R1, t1, R2, t2)
    F = F * (rng.uniform(0.01, 100, N) * rng.choice([-1, 1], N))[:, None, None]
    params = [st.true_screw_parameters(F[i], K[i], R1[i], t1[i], R2[i], t2[i]) for i in range(N)]
    theta = np.array([p["theta"] for p in params])
    gamma = np.array([p["gamma"] for p in params])
    if use_conic:
        Kr, valid = st.K_from_conic(F, np.array([p["t"] for p in params]), theta, gamma)
    else:
        Kr, valid = st.K_from_screw(F, np.array([p["kappa"] for p in params]), theta, gamma)
    assert valid.all()
    rel = np.linalg.norm(Kr - K, axis=(1, 2)) / np.linalg.norm(K, axis=(1, 2))
    assert np.median(rel) < 1e-12
    assert rel.max() < 1e-8


def test_conic_parametrisation_is_bounded_and_on_the_conic():
    K, R1, t1, R2, t2 = random_pairs(4, 100)
    F = fundamental(K, R1, t1, R2, t2)
    parts = st.decompose_fundamental(F)
    B, ok = st.conic_basis(parts)
    assert ok.all()
    t = np.linspace(0, 2 * np.pi, 37)
    x = st.h3_from_conic(B[:, None], t[None, :])
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    resid = np.einsum("nti,nij,ntj->nt", x, parts.F, x)
    assert np.abs(resid).max() < 1e-12
    # the angle of a point is recovered
    t_back = st.conic_angle_from_h3(B[:, None], st.h3_from_conic(B[:, None], t[None, :-1]))
    dt = np.angle(np.exp(1j * (t_back - t[None, :-1])))
    assert np.abs(dt).max() < 1e-9


def test_theta_from_eq19_and_Hinf_from_section_3_2():
    K, R1, t1, R2, t2 = random_pairs(5, 200)
    F = fundamental(K, R1, t1, R2, t2)
    Hinf_true = K @ (R2 @ np.swapaxes(R1, 1, 2)) @ np.linalg.inv(K)
    for i in range(200):
        p = st.true_screw_parameters(F[i], K[i], R1[i], t1[i], R2[i], t2[i])
        # Appendix A, any scale and sign of H∞
        assert abs(st.rotation_angle_from_homography(-2.5 * Hinf_true[i]) - p["theta"]) < 1e-9
        G, xi, valid = st.infinite_homography_from_screw(F[i], p["kappa"], p["theta"])
        assert valid
        Ht = Hinf_true[i] / np.cbrt(np.linalg.det(Hinf_true[i]))
        assert np.abs(G - Ht).max() < 1e-7 * np.abs(Ht).max()


def test_pure_turntable_has_zero_xi():
    rng = np.random.default_rng(6)
    K = random_K(rng, 1)[0]
    R = Rotation.random(random_state=6).as_matrix()
    H = K @ R
    F_gen = st.fundamental_from_screw(H, 0.5, 0.4)
    F_tt = st.fundamental_from_screw(H, 0.5, 0.0)

    def xi_of(F, gamma):
        parts = st.decompose_fundamental(F)
        kappa = st.kappa_from_h3(parts, H[:, 2])
        return abs(st.infinite_homography_from_screw(F, kappa, 0.5)[1])

    assert xi_of(F_tt, 0.0) < 1e-12
    assert xi_of(F_gen, 0.4) > 1e-6


@pytest.mark.parametrize(
    "F, words",
    [
        (np.eye(3), "rank 3"),
        (np.outer([1.0, 2, 3], [4.0, 5, 6]), "rank 1"),
        (np.full((3, 3), np.nan), "NaN"),
        (np.zeros((3, 3)), "all zeros"),
        (np.zeros((2, 3)), "shape"),
    ],
)
def test_bad_fundamental_raises(F, words):
    with pytest.raises(ScrewcalError, match=words):
        st.K_from_screw(F, 1.0, 0.5, 0.3)
    with pytest.raises(ValueError, match=words):
        st.check_fundamental(F)


def test_bad_screw_parameters_raise_and_are_marked_invalid():
    K, R1, t1, R2, t2 = random_pairs(7, 1)
    F = fundamental(K, R1, t1, R2, t2)[0]
    with pytest.raises(ScrewcalError, match="γ"):
        st.check_screw(0.5, 0.0)
    with pytest.raises(ScrewcalError, match="θ"):
        st.check_screw(0.0, 0.3)
    _, valid = st.K_from_screw(F, np.ones(4), np.array([0.5, 0.0, 0.5, np.pi]), np.array([0.0, 0.3, np.nan, 0.3]))
    assert not valid.any()


def test_vectorised_calls_mark_bad_F_invalid():
    K, R1, t1, R2, t2 = random_pairs(8, 5)
    F = fundamental(K, R1, t1, R2, t2)
    F[1] = np.eye(3)
    F[2] = np.nan
    F[3] = 0
    params = [st.true_screw_parameters(F[i], K[i], R1[i], t1[i], R2[i], t2[i]) for i in (0, 4)]
    kappa = np.array([params[0]["kappa"], 0, 0, 0, params[1]["kappa"]])
    theta = np.array([params[0]["theta"], 0.5, 0.5, 0.5, params[1]["theta"]])
    gamma = np.array([params[0]["gamma"], 0.3, 0.3, 0.3, params[1]["gamma"]])
    Kr, valid = st.K_from_screw(F, kappa, theta, gamma)
    assert valid.tolist() == [True, False, False, False, True]
    np.testing.assert_allclose(Kr[[0, 4]], K[[0, 4]], rtol=1e-8, atol=1e-8)


def test_non_positive_definite_omega_is_rejected():
    _, valid = st.K_from_omega(np.diag([1.0, -1.0, 1.0]))
    assert not valid
    K, valid = st.K_from_omega(np.array([[2.0, 0.5, 0.3], [0.5, 1.5, 0.2], [0.3, 0.2, 1.0]]))
    assert valid
    np.testing.assert_allclose(K @ K.T, [[2.0, 0.5, 0.3], [0.5, 1.5, 0.2], [0.3, 0.2, 1.0]], atol=1e-14)
    assert K[1, 0] == K[2, 0] == K[2, 1] == 0
