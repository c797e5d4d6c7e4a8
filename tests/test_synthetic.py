"""Tests of the §5 synthetic protocol: scenes, projections, noise, F estimators, error, ML floor."""

import numpy as np
import pytest

from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.research.synthetic import (
    add_noise,
    calibration_error,
    fundamental_8point,
    fundamental_refined,
    ml_floor,
    pair_fundamentals,
    project,
    random_intrinsics,
    random_scene,
    retinal_scene_size,
    true_fundamental,
)


def _same_up_to_scale(A, B):
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.linalg.norm(A - B), np.linalg.norm(A + B))


def _homog(x):
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)


@pytest.fixture(scope="module")
def scene():
    return random_scene(np.random.default_rng(7), 60, 6)


def test_random_intrinsics_ranges():
    rng = np.random.default_rng(0)
    for _ in range(200):
        K = random_intrinsics(rng)
        fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
        assert 500 <= fx <= 1200
        assert 0.9 <= fy / fx <= 1.1
        assert abs(s) <= 0.01 * fx
        assert abs(cx - 250) <= 40 and abs(cy - 250) <= 40
        assert K[1, 0] == K[2, 0] == K[2, 1] == 0 and K[2, 2] == 1


def test_points_in_sphere_visible_in_front(scene):
    assert np.all(np.linalg.norm(scene.points, axis=1) <= 1.0)
    x = project(scene)
    assert x.shape == (6, 60, 2)
    w, h = scene.image_size
    assert np.all((x[..., 0] >= 0) & (x[..., 0] <= w) & (x[..., 1] >= 0) & (x[..., 1] <= h))
    depth = np.einsum("nij,mj->nmi", scene.R, scene.points)[..., 2] + scene.t[:, None, 2]
    assert np.all(depth > 0)
    # rotations are proper
    assert np.allclose(scene.R @ np.transpose(scene.R, (0, 2, 1)), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(scene.R), 1.0)
    assert 0.3 < retinal_scene_size(x, scene.image_size) < 1.0


def test_optical_axes_do_not_meet_in_one_point(scene):
    # distance of each optical axis to the least-squares common point must not all be ~0
    C = scene.centers
    d = scene.R[:, 2, :]
    A = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    p = np.linalg.solve(A.sum(0), np.einsum("nij,nj->i", A, C))
    dist = np.linalg.norm(np.einsum("nij,nj->ni", A, p - C), axis=1)
    assert dist.max() > 0.05


def test_true_fundamental_epipolar(scene):
    x = project(scene)
    for i in range(scene.n_cameras):
        for j in range(i + 1, scene.n_cameras):
            F = true_fundamental(scene.K, scene.R[i], scene.t[i], scene.R[j], scene.t[j])
            r = np.einsum("ni,ij,nj->n", _homog(x[j]), F, _homog(x[i]))
            assert np.max(np.abs(r)) < 1e-10
            assert abs(np.linalg.det(F)) < 1e-12


def test_estimators_noise_free_equal_truth(scene):
    x = project(scene)
    F = true_fundamental(scene.K, scene.R[0], scene.t[0], scene.R[2], scene.t[2])
    assert _same_up_to_scale(fundamental_8point(x[0], x[2]), F) < 1e-8
    assert _same_up_to_scale(fundamental_refined(x[0], x[2]), F) < 1e-8
    Fs, pairs = pair_fundamentals(x, method="refined")
    assert len(Fs) == 15 and pairs[0] == (0, 1) and pairs[-1] == (4, 5)
    for Fk, (i, j) in zip(Fs, pairs):
        Ft = true_fundamental(scene.K, scene.R[i], scene.t[i], scene.R[j], scene.t[j])
        assert _same_up_to_scale(Fk, Ft) < 1e-8
        assert np.linalg.matrix_rank(Fk, tol=1e-10) == 2


def test_refined_not_worse_than_8point_on_noise(scene):
    rng = np.random.default_rng(3)
    x = add_noise(rng, project(scene), 2.0)
    from colmap_screwcal.fundamental import sampson_residuals

    F8 = fundamental_8point(x[1], x[4])
    Fr = fundamental_refined(x[1], x[4])
    assert np.sum(sampson_residuals(Fr, x[1], x[4]) ** 2) <= np.sum(sampson_residuals(F8, x[1], x[4]) ** 2)


def test_noise_magnitude_mean():
    rng = np.random.default_rng(1)
    x = np.zeros((10, 5000, 2))
    xn = add_noise(rng, x, 2.5)
    mag = np.linalg.norm(xn - x, axis=-1)
    assert abs(mag.mean() - 2.5) < 0.03
    assert mag.max() <= 5.0
    ang = np.arctan2(xn[..., 1], xn[..., 0])
    assert abs(np.mean(np.cos(ang))) < 0.02 and abs(np.mean(np.sin(ang))) < 0.02


def test_calibration_error():
    K = random_intrinsics(np.random.default_rng(2))
    assert calibration_error(K, 3 * K) == pytest.approx(0.0, abs=1e-15)
    M = K.copy()
    M[0, 2] += 10
    assert calibration_error(K, M) > 0


def test_ml_floor_noise_free_and_noisy(scene):
    x = project(scene)
    K = ml_floor(scene, x)
    assert np.max(np.abs(K - scene.K) / np.abs(scene.K).max()) < 1e-6
    rng = np.random.default_rng(5)
    xn = add_noise(rng, x, 1.0)
    Kn = ml_floor(scene, xn)
    assert calibration_error(scene.K, Kn) < 0.02
    # started from a perturbed K, noise-free data still give the truth
    K0 = scene.K.copy()
    K0[0, 0] *= 1.02
    K0[1, 2] += 3
    K1 = ml_floor(scene, x, K0=K0)
    assert np.max(np.abs(K1 - scene.K) / np.abs(scene.K).max()) < 1e-6


def test_determinism():
    a = random_scene(np.random.default_rng(11), 20, 6)
    b = random_scene(np.random.default_rng(11), 20, 6)
    for f in ("K", "R", "t", "points"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    xa = add_noise(np.random.default_rng(4), project(a), 1.0)
    xb = add_noise(np.random.default_rng(4), project(b), 1.0)
    assert np.array_equal(xa, xb)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 500, size=(7, 2))
    with pytest.raises(ScrewcalError, match="8"):
        fundamental_8point(x, x)
    with pytest.raises(ScrewcalError):
        fundamental_refined(x, x)
    with pytest.raises(ScrewcalError):
        fundamental_8point(rng.uniform(size=(10, 3)), rng.uniform(size=(10, 3)))
    with pytest.raises(ScrewcalError):
        fundamental_8point(rng.uniform(size=(10, 2)), rng.uniform(size=(11, 2)))
    with pytest.raises(ScrewcalError):
        pair_fundamentals(rng.uniform(size=(10, 2)))
    with pytest.raises(ScrewcalError):
        pair_fundamentals(rng.uniform(size=(3, 10, 2)), method="7point")
    with pytest.raises(ScrewcalError):
        random_scene(rng, 0, 6)
    with pytest.raises(ScrewcalError):
        random_scene(rng, 10, 1)
    with pytest.raises(ScrewcalError):
        random_intrinsics(rng, image_size=(500,))
    with pytest.raises(ScrewcalError):
        calibration_error(np.eye(3), np.zeros((3, 3)))
    with pytest.raises(ScrewcalError):
        add_noise(rng, np.zeros((4, 3)), 1.0)
    sc = random_scene(rng, 10, 3)
    with pytest.raises(ScrewcalError):
        ml_floor(sc, np.zeros((3, 9, 2)))
    assert issubclass(ScrewcalError, ValueError)


def test_bench_script_smoke(tmp_path, capsys):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_synthetic.py"
    spec = importlib.util.spec_from_file_location("bench_synthetic", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "b.json"
    md = tmp_path / "b.md"
    rc = mod.main(["--methods", "mc,ml", "--trials", "2", "--points", "100", "--noise", "1",
                   "--no-fig4", "--workers", "1", "--json", str(out), "--markdown", str(md)])
    assert rc == 0
    data = json.loads(out.read_text())
    row = data["fig3"][0]
    assert row["points"] == 100 and row["paper"] == 0.0172
    assert 0 < row["methods"]["ml"]["median_error"] < 0.05
    assert "| 100 | 1 |" in md.read_text()
