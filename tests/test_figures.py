"""Tests of colmap_screwcal.figures: the figure's cost is bounded (a fixed sample of pairs is drawn)."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from colmap_screwcal import figures, manifold_intersection  # noqa: E402
from colmap_screwcal.figures import MAX_FIGURE_PAIRS, figure_pair_sample, plot_calibration  # noqa: E402
from colmap_screwcal.manifold_intersection import calibrate  # noqa: E402

K = np.array([[900.0, 0.0, 331.0], [0.0, 870.0, 236.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)


def _rot(rng, deg):
    a = rng.normal(size=3)
    a *= np.radians(deg) / np.linalg.norm(a)
    t = np.linalg.norm(a)
    k = a / t
    S = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * S + (1 - np.cos(t)) * S @ S


def _fundamentals(m, seed=0):
    rng = np.random.default_rng(seed)
    Kinv = np.linalg.inv(K)
    Fs = []
    for _ in range(m):
        R = _rot(rng, rng.uniform(10, 30))
        t = rng.normal(size=3)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = Kinv.T @ tx @ R @ Kinv
        Fs.append(F / np.linalg.norm(F))
    return np.array(Fs)


@pytest.fixture(scope="module")
def calibrated():
    Fs = _fundamentals(80)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate(Fs, SIZE, seed=0)
    return cal, Fs


def test_sample_voting_pairs_first_and_bounded(calibrated):
    cal, Fs = calibrated
    sel = figure_pair_sample(cal, len(Fs), 30)
    assert len(sel) == 30 and np.all(np.diff(sel) > 0)
    voting = cal.diagnostics["voting_pairs"]
    assert set(voting) <= set(sel.tolist())  # 24 voting pairs ≤ 30
    np.testing.assert_array_equal(sel, figure_pair_sample(cal, len(Fs), 30))  # deterministic
    assert len(figure_pair_sample(cal, len(Fs), 10)) == 10
    np.testing.assert_array_equal(figure_pair_sample(cal, len(Fs), None), np.arange(len(Fs)))
    np.testing.assert_array_equal(figure_pair_sample(cal, 5, 24), np.arange(5))


def test_plot_draws_at_most_max_pairs(calibrated, tmp_path, monkeypatch):
    cal, Fs = calibrated
    seen = []
    real = manifold_intersection.sketch_manifolds

    def spy(F, *a, **k):
        seen.append(len(F))
        return real(F, *a, **k)

    monkeypatch.setattr(manifold_intersection, "sketch_manifolds", spy)
    path = plot_calibration(cal, Fs, SIZE, tmp_path / "cal.png", n=50)
    assert path.is_file() and path.stat().st_size > 10_000
    assert seen == [MAX_FIGURE_PAIRS]
    plot_calibration(cal, Fs, SIZE, tmp_path / "all.png", n=20, max_pairs=None)
    assert seen[-1] == len(Fs)


def test_figure_time_does_not_grow_with_pairs(calibrated, tmp_path):
    cal, _ = calibrated
    many = _fundamentals(1500, seed=1)
    t0 = time.perf_counter()
    figures.plot_calibration(cal, many, SIZE, tmp_path / "many.png")
    assert time.perf_counter() - t0 < 15.0  # drawing all 1500 pairs took ~16 s (~11 ms a pair)
