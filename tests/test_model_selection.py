"""research.model_selection: the robust epipolar cost of a reconstruction over the database's verified matches."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.research.model_selection import EpipolarCost, epipolar_cost, read_verified_matches


def _rotated(rec: pycolmap.Reconstruction, image_name: str, deg: float) -> pycolmap.Reconstruction:
    """A copy of ``rec`` whose image ``image_name`` is turned by ``deg`` about its own x axis."""
    out = pycolmap.Reconstruction(rec)
    im = next(i for i in out.images.values() if i.name == image_name)
    a = np.radians(deg)
    turn = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    frame = out.frames[im.frame_id]
    P = np.asarray(frame.rig_from_world.matrix())
    frame.rig_from_world = pycolmap.Rigid3d(np.c_[turn @ P[:, :3], turn @ P[:, 3]])
    return out


def test_true_model_explains_noise_free_matches_exactly(synthetic_database):
    s = synthetic_database
    matches = read_verified_matches(s.database_path)
    assert len(matches) == 15  # 6 images, every pair verified
    c = epipolar_cost(s.reconstruction, matches)
    assert isinstance(c, EpipolarCost) and c.num_pairs == 15 and c.num_matches > 15 * 50
    assert c.cost / c.num_matches < 1e-6  # px²: the true poses and K explain every match


def test_a_wrong_pose_costs_more(synthetic_database):
    s = synthetic_database
    name = sorted(im.name for im in s.reconstruction.images.values())[2]
    wrong = _rotated(s.reconstruction, name, 0.2)
    matches = read_verified_matches(s.database_path)
    c_true, c_wrong = epipolar_cost(s.reconstruction, matches), epipolar_cost(wrong, matches)
    assert c_wrong.cost > 100 * max(c_true.cost, 1e-9) and c_wrong.num_matches == c_true.num_matches
    # only the pairs without the turned image: the two models are the same there
    others = {im.name for im in s.reconstruction.images.values()} - {name}
    c = epipolar_cost(wrong, matches, images=others)
    assert c.num_pairs == 10 and c.cost == pytest.approx(epipolar_cost(s.reconstruction, matches, images=others).cost)


def test_only_registered_images_count(synthetic_database):
    s = synthetic_database
    partial = pycolmap.Reconstruction(s.reconstruction)
    gone = sorted(partial.images)[0]
    partial.deregister_frame(partial.images[gone].frame_id)
    matches = read_verified_matches(s.database_path)
    both = {im.name for im in partial.images.values() if im.has_pose}
    assert epipolar_cost(partial, matches).num_pairs == 10  # an unregistered image's pairs do not count
    assert epipolar_cost(s.reconstruction, matches, images=both).num_pairs == 10  # the 5 images both registered


def test_bad_inputs(synthetic_database, tmp_path):
    with pytest.raises(ScrewcalError, match="database not found"):
        read_verified_matches(tmp_path / "missing.db")
    with pytest.raises(ScrewcalError, match="tau_px"):
        epipolar_cost(synthetic_database.reconstruction, {}, tau_px=0.0)
