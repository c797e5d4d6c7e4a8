"""End-to-end: the demo scene through run_demo(), synthetic databases through calibrate_database()/run(), and
fountain-P11 (real photographs) from images to a mapped model."""

from __future__ import annotations

import json
import time
import warnings

import numpy as np
import pytest

from colmap_screwcal import colmap_io, features, pipeline
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.research.evaluation import read_strecha_ground_truth


def _rel(K, Kt, width):
    """Relative errors of fx, fy and principal-point errors as fractions of the image width."""
    K, Kt = np.asarray(K, float), np.asarray(Kt, float)
    return np.array([(K[0, 0] - Kt[0, 0]) / Kt[0, 0], (K[1, 1] - Kt[1, 1]) / Kt[1, 1],
                     (K[0, 2] - Kt[0, 2]) / width, (K[1, 2] - Kt[1, 2]) / width])


@pytest.fixture(scope="module")
def demo_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    t0 = time.perf_counter()
    report = pipeline.run_demo(out, image_size=(640, 480), max_num_features=2500, verbosity=0)
    report["_wall_s"] = time.perf_counter() - t0
    report["_out"] = out
    return report


def test_demo_end_to_end(demo_report):
    import trimesh

    out = demo_report["_out"]
    demo = demo_report["demo"]
    assert demo_report["registered_images"] == demo["n_views"] == 10
    w = demo["image_size"][0]
    err = _rel(demo["K_after_mapping"], demo["K_true"], w)
    assert np.all(np.abs(err) < 0.02), f"K after mapping off by {np.round(100 * err, 2)} % (fx, fy, cx/w, cy/w)"
    # the self-calibration alone: focal lengths within a few %
    err0 = _rel(demo["K_estimated"], demo["K_true"], w)
    assert np.all(np.abs(err0[:2]) < 0.03), f"calibrated focal lengths off by {np.round(100 * err0[:2], 2)} %"
    angles = np.asarray(demo["plane_angles_deg"])
    print(f"demo 640x480: calibration {np.round(100 * err0, 2)} %, after mapping {np.round(100 * err, 2)} % "
          f"(fx, fy, cx/w, cy/w), angles {np.round(angles, 2)}, {demo_report['_wall_s']:.0f} s")
    assert angles.shape == (3,) and np.all(np.abs(angles - 90) < 1.5), angles
    assert (out / "sparse" / "0").is_dir() and (out / "calibration.png").stat().st_size > 10_000
    cloud = trimesh.load(str(out / "points.ply"), process=False)
    assert len(cloud.vertices) > 1000 and len(cloud.colors) == len(cloud.vertices)
    assert np.ptp(np.asarray(cloud.colors)[:, :3]) > 50  # really coloured
    saved = json.loads((out / "report.json").read_text())
    cam = saved["cameras"]["1"]
    for key in ("K_before_mapping", "K_after_mapping", "registered_images"):
        assert key in cam
    for key in ("confidence", "std", "pairs_used", "pairs_rejected"):
        assert key in cam["calibration"]
    assert saved["mean_reprojection_error"] < 1.0
    assert {"features", "calibrate", "mapping"} <= set(saved["timings"])
    assert {"pycolmap", "numpy", "colmap_screwcal"} <= set(saved["versions"])


def test_synthetic_database_K_and_mapping(synthetic_database, tmp_path):
    s = synthetic_database
    w = s.image_size[0]
    res = pipeline.calibrate_database(s.database_path, dry_run=True)
    assert set(res) == {1}
    r = res[1]
    assert np.all(np.abs(_rel(r.K, s.K[1], w)) < 0.01), r.K
    assert r.pairs_used == 15 and r.pairs_rejected == 0 and 0 < r.confidence <= 1
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(s.database_path, images, tmp_path / "out", verbosity=0)
    assert report["registered_images"] == len(s.camera_of_image)
    cam = report["cameras"]["1"]
    assert cam["registered_images"] == len(s.camera_of_image)
    assert np.all(np.abs(_rel(cam["K_before_mapping"], s.K[1], w)) < 0.01)
    assert np.all(np.abs(_rel(cam["K_after_mapping"], s.K[1], w)) < 0.01)
    cams, _ = colmap_io.read_database(s.database_path)
    assert cams[1].model_name == "PINHOLE"


def test_multi_camera_database(synthetic_database_multi):
    s = synthetic_database_multi
    res = pipeline.calibrate_database(s.database_path)
    assert set(res) == {1, 2}
    cams, _ = colmap_io.read_database(s.database_path)
    for cid in (1, 2):
        assert np.all(np.abs(_rel(res[cid].K, s.K[cid], s.image_size[0])) < 0.01), (cid, res[cid].K)
        stored = cams[cid].K
        np.testing.assert_allclose(stored[[0, 1, 0, 1], [0, 1, 2, 2]], res[cid].K[[0, 1, 0, 1], [0, 1, 2, 2]])
        assert cams[cid].model_name == "PINHOLE"
    # one camera only
    only = pipeline.calibrate_database(s.database_path, camera_id=2, dry_run=True)
    assert set(only) == {2}


def test_calibrate_database_bad_arguments(synthetic_database):
    with pytest.raises(ScrewcalError, match="weights"):
        pipeline.calibrate_database(synthetic_database.database_path, weights="squared")
    with pytest.raises(ScrewcalError, match="camera 9"):
        pipeline.calibrate_database(synthetic_database.database_path, camera_id=9)
    with pytest.raises(ScrewcalError, match="refine"):
        pipeline.run(synthetic_database.database_path, None, refine="everything")


@pytest.mark.slow
def test_fountain_p11(shared_data, tmp_path):
    scene = shared_data / "fountain-P11"
    K_gt, _ = read_strecha_ground_truth(scene)
    db = tmp_path / "fountain.db"
    t0 = time.perf_counter()
    # SIFT on images downscaled to 1200 px; COLMAP scales the keypoints back, so the camera and the F's are in
    # full-resolution pixels (3072×2048) and gt/K.txt applies unchanged.
    features.build_database(scene / "images", db, max_num_features=4000, max_image_size=1200)
    t_feat = time.perf_counter() - t0
    cams, _ = colmap_io.read_database(db)
    assert cams[1].image_size == (3072, 2048)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = pipeline.run(db, scene / "images", tmp_path / "out", verbosity=0)
    cam = report["cameras"]["1"]
    before, after = np.array(cam["K_before_mapping"]), np.array(cam["K_after_mapping"])
    e0, e1 = _rel(before, K_gt, 3072), _rel(after, K_gt, 3072)
    msg = (f"before {np.round(100 * e0, 2)} %, after {np.round(100 * e1, 2)} % (fx, fy, cx/w, cy/w); "
           f"features {t_feat:.0f} s, run {report['total_time_s']:.0f} s")
    print("fountain-P11:", msg)
    assert np.all(np.abs(e0[:2]) < 0.05), msg
    assert report["registered_images"] == 11, msg
    assert np.all(np.abs(e1[:2]) < 0.01), msg
    assert np.all(np.abs(e1[2:]) < 0.01), msg


def test_synthetic_database_global_mapper(synthetic_database, tmp_path):
    s = synthetic_database
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(s.database_path, images, tmp_path / "out", mapper="global", verbosity=0, figure=False)
    assert report["registered_images"] == len(s.camera_of_image)
    assert np.all(np.abs(_rel(report["cameras"]["1"]["K_after_mapping"], s.K[1], s.image_size[0])) < 0.01)
