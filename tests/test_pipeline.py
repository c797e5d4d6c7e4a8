"""End-to-end: the demo scene through run_demo(), synthetic databases through the stages and run(), the
untrusted path (a database whose cameras all look at one point), and fountain-P11 from images to a model."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from colmap_screwcal import colmap_io, database_write, features, mapping, pipeline, stages
from colmap_screwcal.cli import main
from colmap_screwcal.colmap_io import database_fingerprint
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.options import PipelineOptions
from colmap_screwcal.research.evaluation import read_strecha_ground_truth

from conftest import DEFAULT_TRUE_K, distort_keypoints, with_two_view_tracks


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
    err0 = _rel(demo["K_estimated"], demo["K_true"], w)
    assert np.all(np.abs(err0[:2]) < 0.03), f"calibrated focal lengths off by {np.round(100 * err0[:2], 2)} %"
    angles = np.asarray(demo["plane_angles_deg"])
    print(f"demo 640x480: calibration {np.round(100 * err0, 2)} %, after mapping {np.round(100 * err, 2)} % "
          f"(fx, fy, cx/w, cy/w), angles {np.round(angles, 2)}, {demo_report['_wall_s']:.0f} s")
    assert angles.shape == (3,) and np.all(np.abs(angles - 90) < 1.5), angles
    assert (out / "sparse" / "0").is_dir() and (out / "calibration.png").stat().st_size > 10_000
    assert (out / "ground_truth.json").is_file() and not (out / "images" / "ground_truth.json").exists()
    cloud = trimesh.load(str(out / "points.ply"), process=False)
    assert len(cloud.vertices) > 1000 and len(cloud.colors) == len(cloud.vertices)
    assert np.ptp(np.asarray(cloud.colors)[:, :3]) > 50  # really coloured
    saved = json.loads((out / "report.json").read_text())
    cam = saved["cameras"]["1"]
    for key in ("K_before_mapping", "K_after_mapping", "registered_images", "decision", "fusion"):
        assert key in cam
    for key in ("confidence", "std", "pairs_used", "pairs_rejected", "trusted", "trust_reasons", "degeneracies"):
        assert key in cam["calibration"]
    assert cam["calibration"]["trusted"] is True and cam["decision"]["written"] is True
    assert saved["mean_reprojection_error"] < 1.0
    assert {"features", "calibrate", "mapping", "fusion"} <= set(saved["timings"])
    assert {"pycolmap", "numpy", "colmap_screwcal"} <= set(saved["versions"])


def test_synthetic_database_K_and_mapping(synthetic_database, tmp_path):
    s = synthetic_database
    w = s.image_size[0]
    res = stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path).check())
    assert set(res) == {1}
    r = res[1]
    assert np.all(np.abs(_rel(r.K, s.K[1], w)) < 0.01), r.K
    assert r.trusted and r.pairs_used == 15 and r.pairs_rejected == 0
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(PipelineOptions(database=s.database_path, images=images, output=tmp_path / "out",
                                          verbosity=0))
    assert report["registered_images"] == len(s.camera_of_image)
    cam = report["cameras"]["1"]
    assert cam["registered_images"] == len(s.camera_of_image)
    assert np.all(np.abs(_rel(cam["K_before_mapping"], s.K[1], w)) < 0.01)
    assert np.all(np.abs(_rel(cam["K_after_mapping"], s.K[1], w)) < 0.01)
    cams = colmap_io.read_database(s.database_path).cameras
    assert cams[1].model_name == "PINHOLE"  # fx ≠ fy resolved; the distortion test found none


def test_multi_camera_database(synthetic_database_multi, tmp_path):
    s = synthetic_database_multi
    report = pipeline.run(PipelineOptions(database=s.database_path, output=tmp_path / "out", verbosity=0,
                                          figure=False))
    cams = colmap_io.read_database(s.database_path).cameras
    for cid in (1, 2):
        K = np.array(report["cameras"][str(cid)]["calibration"]["K"])
        assert np.all(np.abs(_rel(K, s.K[cid], s.image_size[0])) < 0.01), (cid, K)
        np.testing.assert_allclose(cams[cid].K[[0, 1, 0, 1], [0, 1, 2, 2]], K[[0, 1, 0, 1], [0, 1, 2, 2]])
    only = stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path, camera_id=2).check())
    assert set(only) == {2}


def _keep_one_pair_of_camera(db: Path, camera_id: int) -> None:
    """Delete all but one verified pair among the images of one camera (cross-camera pairs stay)."""
    import sqlite3

    con = sqlite3.connect(str(db))
    try:
        ids = [r[0] for r in con.execute("SELECT image_id FROM images WHERE camera_id = ?", (camera_id,))]
        mine = [(min(a, b), max(a, b)) for a in ids for b in ids if a < b]
        pair_ids = [int(pycolmap.image_pair_to_pair_id(a, b)) for a, b in mine]
        con.executemany("DELETE FROM two_view_geometries WHERE pair_id = ?", [(p,) for p in pair_ids[1:]])
        con.commit()
    finally:
        con.close()


def test_a_camera_with_too_few_pairs_is_left_to_colmap(synthetic_database_multi, tmp_path, capsys):
    # a portrait photograph among landscape ones, or a camera per image: the camera has (almost) no pairs of its
    # own; it keeps COLMAP's camera and the mapping goes on, the other camera calibrated as usual
    s = synthetic_database_multi
    _keep_one_pair_of_camera(s.database_path, 2)
    stored2 = database_write.read_cameras(s.database_path)[2]
    cals = stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path).check())
    assert set(cals) == {1} and set(cals.left_out) == {2} and "only 1 usable image pair" in cals.left_out[2]
    decisions = stages.decide(cals, PipelineOptions(database=s.database_path).check())
    # a camera nothing calibrated is mapped as an untrusted one: bundle adjustment refines all its intrinsics
    assert not decisions[2].write and decisions[2].mapping_refine == "all"
    assert "refining focal length, principal point and distortion" in decisions[2].action
    left_default = stages.decide(cals, PipelineOptions(database=s.database_path, untrusted_refine="default").check())
    assert left_default[2].mapping_refine == "default" and "COLMAP's default refinement" in left_default[2].action
    # the mapper's switches are global: the cautious one
    assert stages._mapping_refine(left_default) == "default"
    held = stages.decide(cals, PipelineOptions(database=s.database_path, trusted_refine="none").check())
    assert held[1].mapping_refine == "none" and stages._mapping_refine(held) == "all"  # camera 2 not held
    assert stages._mapping_refine({1: held[1]}) == "none"
    pp_held = stages.decide(cals, PipelineOptions(database=s.database_path, trusted_refine="default").check())
    assert pp_held[1].mapping_refine == "default" and "principal point held" in pp_held[1].reason
    with pytest.raises(ScrewcalError, match="unknown trusted refine 'focal'"):
        PipelineOptions(database=s.database_path, trusted_refine="focal").check()
    images = tmp_path / "images"
    images.mkdir()
    out = tmp_path / "out"
    assert main(["--database", str(s.database_path), "--images", str(images), "--output", str(out), "-q",
                 "--no-figure"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert any(e.startswith("warning: camera 2: not calibrated (only 1 usable image pair") for e in err), err
    report = json.loads((out / "report.json").read_text())
    assert report["cameras"]["2"]["calibration"] is None and report["cameras"]["2"]["not_calibrated"]
    assert report["cameras"]["2"]["decision"]["written"] is False
    assert report["cameras"]["1"]["decision"]["written"] is True
    assert report["registered_images"] == len(s.camera_of_image)
    assert "K_after_mapping" in report["cameras"]["2"]
    # camera 2's true fy/fx is 640/620: COLMAP's SIMPLE_RADIAL explains part of it with k, which BIC keeps
    assert not report["cameras"]["2"]["fusion"]["distortion_test"]["dropped"]
    assert report["mapping_refine"] == "all" and "remapped_selected_model" not in report
    # with COLMAP's default refinement asked for, its principal point (305, 251), 15 px off the centre, is held
    # there while mapping: the centre test rejects the centre and the mapping runs again with it refined
    out_default = tmp_path / "out_default"
    assert main(["--database", str(s.database_path), "--images", str(images), "--output", str(out_default), "-q",
                 "--no-figure", "--untrusted-refine", "default"]) == 0
    report = json.loads((out_default / "report.json").read_text())
    remap = report["remapped_selected_model"]
    assert remap["changes"] == {"2": ["principal point freed"]} and remap["mapping_refine"] == ["default", "all"]
    assert remap["kept"] and not remap["tests"]["2"]["centre_test"]["held"]
    assert "mapping_selected_model" in report["timings"]
    assert database_write.read_cameras(s.database_path)[2] == stored2  # COLMAP's camera 2 untouched
    # --strict: not calibrated acts as not trusted (exit 2), nothing written
    before = database_fingerprint(s.database_path)
    assert main(["--database", str(s.database_path), "--output", str(tmp_path / "o2"), "-q", "--strict",
                 "--no-figure"]) == 2
    assert database_fingerprint(s.database_path) == before
    # the camera asked for by --camera-id lacking pairs is an error, whatever the other cameras
    with pytest.raises(ScrewcalError, match="camera 2: only 1 usable image pair"):
        stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path, camera_id=2).check())


def test_no_camera_with_enough_pairs_is_an_error_unless_a_mapping_follows(synthetic_database_multi, tmp_path, capsys):
    # calibration only: nothing to do is an error; with a mapping, every camera is left to COLMAP (a flat field
    # seen from straight above has only plane-dominated pairs, and COLMAP maps it): warnings, the database as it
    # was, COLMAP's own mapping; --strict refuses
    s = synthetic_database_multi
    _keep_one_pair_of_camera(s.database_path, 1)
    _keep_one_pair_of_camera(s.database_path, 2)
    with pytest.raises(ScrewcalError, match="camera 1: only 1 usable image pair"):
        stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path).check())
    images = tmp_path / "images"
    images.mkdir()
    with pytest.raises(ScrewcalError, match="camera 1: only 1 usable image pair"):  # a dry run maps nothing
        stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path, images=images,
                                                                   dry_run=True).check())
    cals = stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path, images=images).check())
    assert not list(cals) and set(cals.left_out) == {1, 2}
    before = database_fingerprint(s.database_path)
    out = tmp_path / "out"
    assert main(["--database", str(s.database_path), "--images", str(images), "--output", str(out), "-q"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    warnings = [e for e in err if e.startswith("warning")]
    assert len(warnings) == 1 and warnings[0].startswith("warning: cameras 1-2: not calibrated (only 1 usable"), err
    report = json.loads((out / "report.json").read_text())
    assert all(report["cameras"][c]["not_calibrated"] and not report["cameras"][c]["decision"]["written"]
               for c in ("1", "2"))
    assert report["registered_images"] == len(s.camera_of_image)
    assert database_fingerprint(s.database_path) == before
    assert main(["--database", str(s.database_path), "--images", str(images), "--output", str(tmp_path / "o2"),
                 "-q", "--strict"]) == 2
    assert database_fingerprint(s.database_path) == before


def test_bad_arguments(synthetic_database):
    db = synthetic_database.database_path
    with pytest.raises(ScrewcalError, match="camera 9"):
        stages.calibrate_database(db, PipelineOptions(database=db, camera_id=9).check())
    with pytest.raises(ScrewcalError, match="refine"):
        pipeline.run(PipelineOptions(database=db, refine="everything"))
    with pytest.raises(ScrewcalError, match="mapper"):
        pipeline.run(PipelineOptions(database=db, mapper="magic"))
    with pytest.raises(ScrewcalError, match="give --database"):
        pipeline.run(PipelineOptions())


def test_orbit_database_is_not_trusted_and_stays_untouched(synthetic_database_factory, tmp_path, capsys):
    # pycolmap's synthesizer points every optical axis at the scene centre: F's cannot determine K
    s = synthetic_database_factory(rotation_deg=(0.0, 0.0), num_images_per_camera=8, seed=3)
    db = s.database_path
    before = database_fingerprint(db)
    out = tmp_path / "out"
    assert main(["--database", str(db), "--output", str(out), "-q", "--no-figure"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: camera 1: calibration not trusted"), err
    assert database_fingerprint(db) == before
    assert not Path(str(db) + database_write.BACKUP_SUFFIX).exists()
    report = json.loads((out / "report.json").read_text())
    cal = report["cameras"]["1"]["calibration"]
    assert cal["trusted"] is False and cal["trust_reasons"]
    assert report["cameras"]["1"]["decision"]["written"] is False
    # --strict: exit 2, one-line error, database untouched
    assert main(["--database", str(db), "--output", str(tmp_path / "strict"), "--strict", "-q"]) == 2
    msg = capsys.readouterr().err.strip().splitlines()
    assert msg[-1].startswith("error: camera 1: calibration not trusted") and "--strict" in msg[-1]
    assert database_fingerprint(db) == before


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
    assert colmap_io.read_database(db).cameras[1].image_size == (3072, 2048)
    report = pipeline.run(PipelineOptions(database=db, images=scene / "images", output=tmp_path / "out",
                                          verbosity=0))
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


@pytest.mark.slow
def test_the_aspect_test_falls_back_to_the_likelihood_ratio_on_a_narrow_crop(shared_data, tmp_path):
    """herzjesu-P8's 1024×768 centre crop (field of view 21°): the principal point is nearly free, and the
    Gauss–Newton step of the aspect test's PINHOLE alternative raises the cost and is refused (measured on three
    databases of it, 22nd session). The likelihood ratio decides there, with the value the test has without steps."""
    from colmap_screwcal import intrinsics_fusion as fz
    from colmap_screwcal.research.evaluation import crop_strecha

    images, K_gt, size = crop_strecha(shared_data / "herzjesu-P8", tmp_path / "crop", "zoom")
    db = tmp_path / "zoom.db"
    features.build_database(images, db)
    # one thread: with two the mapping differs run to run, k1's BIC statistic straddles its threshold (7.2–8.6
    # against 8.8 where it passed), and where k1 was kept the camera ended with distortion and no aspect test
    # (measured at 146e703: one run in four)
    report = pipeline.run(PipelineOptions(database=db, images=images, output=tmp_path / "out", verbosity=0,
                                          figure=False, num_threads=1))
    test = report["cameras"]["1"]["fusion"]["aspect_test"]
    assert test["statistic"] == "likelihood ratio" and not test["freed"], test
    # the same on the final model read back as one focal length: the steps' fallback equals the test without them
    rec = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse" / "0"))
    cam = rec.cameras[1]
    f = [float(cam.params[i]) for i in cam.focal_length_idxs()]
    cx, cy = (float(cam.params[i]) for i in cam.principal_point_idxs())
    rec.cameras[1] = pycolmap.Camera(camera_id=1, model="SIMPLE_PINHOLE", width=cam.width, height=cam.height,
                                     params=[float(np.mean(f)), cx, cy])
    work, _, _ = fz.hold_out_short_tracks(rec, 3)
    same: dict = {}
    adjusted, _, _ = fz.information_bundle_adjustment(work, stats=same)
    tests = {n: fz.aspect_test(adjusted, same, [1], alpha=0.01, steps=n)[1] for n in (3, 0)}
    assert tests[3]["statistic"] == tests[0]["statistic"] == "likelihood ratio"
    assert tests[3]["chi2"] == pytest.approx(tests[0]["chi2"], rel=1e-6, abs=1e-6)


def test_synthetic_database_global_mapper(synthetic_database, tmp_path):
    s = synthetic_database
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(PipelineOptions(database=s.database_path, images=images, output=tmp_path / "out",
                                          mapper="global", verbosity=0, figure=False))
    assert report["registered_images"] == len(s.camera_of_image)
    assert np.all(np.abs(_rel(report["cameras"]["1"]["K_after_mapping"], s.K[1], s.image_size[0])) < 0.01)


def test_lens_distortion_is_found_undone_and_written(synthetic_database):
    # issue 10: the keypoints of a camera stored without distortion carry barrel distortion (division model)
    from colmap_screwcal import distortion

    s = synthetic_database
    # about the principal point (11.7 px off the image centre), as COLMAP's radial models and a real lens
    truth = distortion.DivisionModel(lam=-0.12, image_size=s.image_size, centre_px=tuple(s.K[1][:2, 2]))
    distort_keypoints(s.database_path, truth)
    opts = PipelineOptions(database=s.database_path).check()
    cc = stages.calibrate_database(s.database_path, opts)[1]
    assert cc.distortion is not None and cc.distortion.present
    assert abs(cc.distortion.lam_estimate - truth.lam) < 0.01
    assert np.all(np.abs(_rel(cc.K, s.K[1], s.image_size[0])) < 0.01), cc.K
    # re-centred on the calibrated principal point (off the image centre beyond its σ): towards the lens's own
    # centre (each round halves the distance here, 11.7 px at the start), whose fixed point it is
    assert np.linalg.norm(cc.distortion.centre - truth.centre) < 0.2 * 11.7 and "centred at" in cc.distortion.reason
    many = stages.calibrate_database(s.database_path, PipelineOptions(
        database=s.database_path, distortion=distortion.DistortionOptions(recentre_rounds=8)).check())[1]
    assert np.linalg.norm(many.distortion.centre - truth.centre) < 0.1
    assert abs(many.distortion.lam - truth.lam) < 1e-3 and np.hypot(*(many.K[:2, 2] - s.K[1][:2, 2])) < 0.1
    kept = stages.calibrate_database(s.database_path, PipelineOptions(
        database=s.database_path, distortion=distortion.DistortionOptions(recentre_rounds=0)).check())[1]
    assert np.allclose(kept.distortion.centre, np.array(s.image_size) / 2.0)
    assert np.hypot(*(kept.K[:2, 2] - s.K[1][:2, 2])) > 3 * np.hypot(*(cc.K[:2, 2] - s.K[1][:2, 2]))
    model, params = stages.camera_parameters(cc)
    assert model == "OPENCV" and params[4] < 0  # fx ≠ fy, and the barrel distortion as COLMAP's k1
    # without the estimate the same F's bias K
    biased = stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path,
                                                                        estimate_distortion=False).check())[1]
    assert np.max(np.abs(_rel(biased.K, s.K[1], s.image_size[0]))) > 0.01


def test_a_crop_through_a_lens_is_calibrated_about_its_own_distortion_centre(synthetic_database_factory):
    """Failure family "crop + lens": the principal point, and with it the lens's distortion centre, 125 px off the
    image centre. About the image centre the division model is wrong and K 12 % off, untrusted; re-centred on the
    calibrated principal point (3 rounds) K is within 0.5 %, trusted."""
    from colmap_screwcal import distortion

    K = np.array([[800.0, 0.0, 430.0], [0.0, 800.0, 300.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(num_cameras=1, num_images_per_camera=6, seed=3, true_K={1: K})
    truth = distortion.DivisionModel(lam=-0.12, image_size=s.image_size, centre_px=(430.0, 300.0))
    distort_keypoints(s.database_path, truth)
    cc = stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path).check())[1]
    assert cc.trusted and abs(cc.K[0, 0] / 800.0 - 1) < 0.005 and np.hypot(*(cc.K[:2, 2] - K[:2, 2])) < 5.0
    assert np.hypot(*(cc.distortion.centre - truth.centre)) < 10.0
    centred = stages.calibrate_database(s.database_path, PipelineOptions(
        database=s.database_path, distortion=distortion.DistortionOptions(recentre_rounds=0)).check())[1]
    assert not centred.trusted and abs(centred.K[0, 0] / 800.0 - 1) > 0.05


def test_mapper_auto_is_incremental_with_a_global_fallback_only_for_an_untrusted_camera_in_forward_motion():
    from colmap_screwcal.stages import Decision, fallback_mapper, resolve_mapper

    trusted = Decision(1, True, "PINHOLE", [1.0, 1.0, 0.0, 0.0], "all", "trusted")
    orbit = Decision(2, False, None, None, "all", "not trusted", start="view_graph")
    drive = Decision(3, False, None, None, "all", "not trusted", start="view_graph", forward_motion=True)
    auto = PipelineOptions(database="db.db")
    assert auto.mapper == "auto"
    assert resolve_mapper({1: trusted, 2: orbit}, auto) == "incremental"
    assert resolve_mapper({1: trusted, 3: drive}, auto) == "incremental"
    assert fallback_mapper({1: trusted, 2: orbit}, auto) is None
    assert fallback_mapper({1: trusted, 3: drive}, auto) == "global"
    chosen = PipelineOptions(database="db.db", mapper="incremental")
    assert resolve_mapper({3: drive}, chosen) == "incremental" and fallback_mapper({3: drive}, chosen) is None
    assert resolve_mapper({3: drive}, PipelineOptions(database="db.db", mapper="global")) == "global"


def test_forward_motion_maps_incrementally_from_the_stored_camera_and_globally_from_the_view_graph(
        synthetic_database, tmp_path):
    """Forward motion: the view graph's focal comes from the same F's, which hold none; the incremental mapping
    starts from the camera as stored, prior flag included (a focal prior changes COLMAP's mapping), and only
    the global fallback gets COLMAP's own view-graph calibration."""
    from colmap_screwcal.stages import Paths, _mapping_copy

    s = synthetic_database
    cid = s.camera_ids[0]
    paths = Paths(Path(s.database_path), None, tmp_path, False)
    opts = PipelineOptions(database=s.database_path, seed=0).check()
    stored = database_write.read_cameras(s.database_path)[cid]
    cals = stages.calibrate_database(s.database_path, opts)
    drive_cal = dataclasses.replace(cals[cid], forward_motion=True, trusted=False,
                                    trust_reasons=["degenerate: near-pure translation"])
    drive = stages.decide({cid: drive_cal}, opts)
    assert drive[cid].start == "colmap" and drive[cid].mapping_refine == "default"
    assert "the mapping starts from COLMAP's camera" in drive[cid].reason
    orbit_cal = dataclasses.replace(drive_cal, forward_motion=False)
    orbit = stages.decide({cid: orbit_cal}, opts)
    assert orbit[cid].start == "view_graph" and "view-graph focal" in orbit[cid].reason
    _mapping_copy(paths, tmp_path / "drive.db", drive, opts, "incremental")
    copied = database_write.read_cameras(tmp_path / "drive.db")[cid]
    assert drive[cid].pinhole_start and copied[0] == "SIMPLE_PINHOLE"  # the fixture has no distortion
    assert list(copied[1]) == list(stored[1][:3]) and copied[4] == stored[4] == 0  # COLMAP's guess, no prior
    assert not (tmp_path / "view_graph.db").exists()
    _mapping_copy(paths, tmp_path / "drive_global.db", drive, opts, "global")
    assert database_write.read_cameras(tmp_path / "drive_global.db")[cid][1] != stored[1]
    _mapping_copy(paths, tmp_path / "orbit.db", orbit, opts, "incremental")
    assert database_write.read_cameras(tmp_path / "orbit.db")[cid][1] != stored[1]


def test_mapping_plans_end_with_colmap_default_where_the_policy_refines_otherwise():
    from colmap_screwcal.stages import Decision, MappingPlan, mapping_plans

    trusted = Decision(1, True, "PINHOLE", [1.0, 1.0, 0.0, 0.0], "all", "trusted")
    orbit = Decision(2, False, None, None, "all", "not trusted", start="view_graph")
    drive = Decision(3, False, None, None, "default", "not trusted", start="view_graph", forward_motion=True)
    auto = PipelineOptions(database="db.db")
    colmap_default = MappingPlan("incremental", "default", "stored")
    assert mapping_plans({1: trusted, 2: orbit}, auto) == [MappingPlan("incremental", "all"), colmap_default]
    # forward motion maps with COLMAP's default refinement already: the global mapper is its fallback
    assert mapping_plans({3: drive}, auto) == [MappingPlan("incremental", "default"), MappingPlan("global", "default")]
    # a mapper or a refinement the user chose is run as chosen, alone
    assert mapping_plans({1: trusted}, PipelineOptions(database="db.db", mapper="incremental")) == [
        MappingPlan("incremental", "all")]
    assert mapping_plans({1: trusted}, auto, mapper="global") == [MappingPlan("global", "all")]
    assert mapping_plans({1: dataclasses.replace(trusted, mapping_refine="focal")},
                         PipelineOptions(database="db.db", refine="focal")) == [MappingPlan("incremental", "focal")]


def test_map_database_keeps_a_complete_first_model_and_names_its_mapper(synthetic_database, tmp_path):
    """A forward-motion camera gets the fallback only when the incremental mapper leaves images out."""
    from colmap_screwcal.stages import Decision, Paths, database_image_count, map_database

    s = synthetic_database
    out, images = tmp_path / "out", tmp_path / "images"
    out.mkdir()
    images.mkdir()
    paths = Paths(Path(s.database_path), images, out, False)
    drive = {1: Decision(1, False, None, None, "default", "not trusted", start="stored", forward_motion=True)}
    rec, mapper, _ = map_database(paths, drive, PipelineOptions(database=s.database_path, seed=0).check())
    assert mapper == "incremental"
    assert rec.num_reg_images() == database_image_count(paths.database) == 6
    assert (out / "sparse" / "0" / "cameras.bin").is_file() and not (out / "_mapping_db").exists()


def test_map_database_tries_the_fallback_when_images_are_left_out(synthetic_database, tmp_path, caplog):
    """An image without any verified pair cannot register: the global mapper is tried, registers no more, and
    the incremental model (first on a tie) is kept; the user's database is not touched."""
    import logging
    import sqlite3

    from colmap_screwcal.stages import Decision, Paths, map_database

    s = synthetic_database
    con = sqlite3.connect(s.database_path)
    with con:
        for table in ("two_view_geometries", "matches"):
            con.execute(f"DELETE FROM {table} WHERE pair_id % 2147483647 = 6 OR pair_id / 2147483647 = 6")
    con.close()
    before = database_fingerprint(s.database_path)
    out, images = tmp_path / "out", tmp_path / "images"
    out.mkdir()
    images.mkdir()
    paths = Paths(Path(s.database_path), images, out, False)
    drive = {1: Decision(1, False, None, None, "default", "not trusted", start="stored", forward_motion=True)}
    with caplog.at_level(logging.INFO, logger="colmap_screwcal.stages"):
        rec, mapper, _ = map_database(paths, drive, PipelineOptions(database=s.database_path, seed=0).check())
    assert "registered 5 of 6 images: trying the global mapper" in caplog.text
    assert mapper == "incremental" and rec.num_reg_images() == 5
    assert database_fingerprint(s.database_path) == before
    assert not (out / "_mapping_db").exists()
    # a camera refined otherwise than COLMAP's default gets COLMAP's default mode as the last try
    caplog.clear()
    orbit = {1: Decision(1, False, None, None, "all", "not trusted", start="view_graph")}
    with caplog.at_level(logging.INFO, logger="colmap_screwcal.stages"):
        rec, mapper, _ = map_database(paths, orbit, PipelineOptions(database=s.database_path, seed=0).check())
    assert ("registered 5 of 6 images: trying the incremental mapper with COLMAP's default refinement from the "
            "stored cameras") in caplog.text
    assert mapper == "incremental" and rec.num_reg_images() == 5  # no more registered: the first model kept
    assert database_fingerprint(s.database_path) == before
    # a re-mapping runs its first plan only, and says how many of the images it registered it placed
    caplog.clear()
    placed: dict = {}
    with caplog.at_level(logging.INFO, logger="colmap_screwcal.stages"):
        rec, mapper, _ = map_database(paths, drive, PipelineOptions(database=s.database_path, seed=0).check(),
                                      first_plan_only=True, placed=placed)
    assert "trying" not in caplog.text and mapper == "incremental"
    assert placed == {"registered": 5, "placed": 5} and rec.num_reg_images() == 5


def test_untrusted_start_without_distortion_is_pinhole_from_the_stored_camera(synthetic_database):
    from colmap_screwcal.stages import Decision, _start_models

    db = synthetic_database.database_path
    cid = synthetic_database.camera_ids[0]
    before = database_write.read_cameras(db)[cid]
    _start_models(db, {cid: Decision(cid, False, None, None, "all", "not trusted", pinhole_start=True)})
    model, params = database_write.read_cameras(db)[cid][:2]
    stored = pycolmap.Camera(model=before[0], width=before[2], height=before[3], params=before[1])
    pp = [float(stored.params[i]) for i in stored.principal_point_idxs()]
    f = [float(stored.params[i]) for i in stored.focal_length_idxs()]
    assert model == "PINHOLE"
    np.testing.assert_allclose(params, [f[0], f[-1], *pp])  # the stored camera's focal and principal point
    # a camera that keeps its model (distortion found or stored) is not touched
    _start_models(db, {cid: Decision(cid, False, None, None, "all", "not trusted", pinhole_start=False)})
    assert database_write.read_cameras(db)[cid][0] == "PINHOLE"
    # forward motion, from a stored camera of one focal length: SIMPLE_PINHOLE (COLMAP's default refinement
    # without the distortion term, not a second focal length the F's cannot determine)
    database_write.write_cameras(db, {cid: before[:2]}, backup=False)
    assert len(f) == 1  # the fixture's COLMAP guess is SIMPLE_RADIAL
    _start_models(db, {cid: Decision(cid, False, None, None, "default", "not trusted", pinhole_start=True,
                                     pinhole_model="SIMPLE_PINHOLE", forward_motion=True)})
    model, params = database_write.read_cameras(db)[cid][:2]
    assert model == "SIMPLE_PINHOLE"
    np.testing.assert_allclose(params, [f[0], *pp])
    # the stored prior flag stays: COLMAP's guess (no prior) is not made a known focal length, a prior stays one
    for flag in (False, True):
        database_write.write_cameras(db, {cid: before[:2]}, prior_focal_length=flag, backup=False)
        _start_models(db, {cid: Decision(cid, False, None, None, "all", "not trusted", pinhole_start=True)})
        assert database_write.read_cameras(db)[cid][0] == "PINHOLE"
        assert bool(database_write.read_cameras(db)[cid][4]) is flag


def test_a_remapping_starts_a_camera_from_the_fused_camera_keeping_its_prior_flag(synthetic_database):
    from colmap_screwcal.stages import Decision, _start_models

    db = synthetic_database.database_path
    cid = synthetic_database.camera_ids[0]
    before = database_write.read_cameras(db)[cid]
    fused = ("SIMPLE_PINHOLE", [713.25, 598.23, 173.91])
    _start_models(db, {cid: Decision(cid, False, None, None, "default", "not trusted", start="colmap",
                                     forward_motion=True, pinhole_start=True, pinhole_model="SIMPLE_PINHOLE",
                                     start_camera=fused)})
    model, params, w, h, prior = database_write.read_cameras(db)[cid]
    assert (model, list(params)) == fused and (w, h) == tuple(before[2:4]) and bool(prior) is bool(before[4])
    # a written camera is the calibration's, whatever a decision's start_camera says
    database_write.write_cameras(db, {cid: before[:2]}, backup=False)
    _start_models(db, {cid: Decision(cid, True, "PINHOLE", [1, 1, 1, 1], "all", "trusted", start_camera=fused)})
    assert database_write.read_cameras(db)[cid][:2] == before[:2]


def test_untrusted_start_with_distortion_found_is_radial_at_the_stored_focal(synthetic_database):
    from colmap_screwcal import distortion
    from colmap_screwcal.stages import Decision, _start_models

    db = synthetic_database.database_path
    cid = synthetic_database.camera_ids[0]
    model0, params0, w, h, _ = database_write.read_cameras(db)[cid]
    stored = pycolmap.Camera(model=model0, width=w, height=h, params=params0)
    f = float(stored.params[stored.focal_length_idxs()[0]])
    pp = [float(stored.params[i]) for i in stored.principal_point_idxs()]
    found = distortion.DivisionModel(lam=-0.1, image_size=(w, h), lam_estimate=-0.1, lam_std=0.001, present=True)
    _start_models(db, {cid: Decision(cid, False, None, None, "all", "not trusted", distortion_start=found)})
    model, params = database_write.read_cameras(db)[cid][:2]
    K = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])
    assert model == "RADIAL"
    np.testing.assert_allclose(params, [f, *pp, *distortion.division_to_colmap(found, K, (w, h), "RADIAL")])
    assert params[3] < 0  # barrel: λ < 0 gives k1 < 0
    # a trusted (written) camera or one without a found distortion is not touched
    before = database_write.read_cameras(db)[cid]
    _start_models(db, {cid: Decision(cid, True, "PINHOLE", [1, 1, 1, 1], "all", "trusted", distortion_start=found)})
    _start_models(db, {cid: Decision(cid, False, None, None, "all", "not trusted")})
    assert database_write.read_cameras(db)[cid][:2] == before[:2]


def test_forward_motion_principal_point_contradicted_keeps_the_mapping(synthetic_database):
    """Forward motion: bundle adjustment's freed principal point is tested against the F's (χ², 2 dof); where
    the F's state it 60 px away with σ 1 px, the mapping's reconstruction (principal point as mapped) stands."""

    from colmap_screwcal.camera_calibration import calibrate_camera

    s = synthetic_database
    read = colmap_io.read_database(s.database_path)
    cid = s.camera_ids[0]
    cc = calibrate_camera(read.pairs[cid], read.cameras[cid])
    rec = pycolmap.Reconstruction(s.reconstruction)
    cov = np.zeros((5, 5))
    cov[3:5, 3:5] = np.eye(2)
    K = s.K[cid].copy()
    agree = dataclasses.replace(cc, forward_motion=True, K=K, covariance=cov * 1e4)
    final, info = stages.fuse_intrinsics(rec, {cid: agree}, PipelineOptions(), mapper="global")
    assert info[cid]["principal_point_test"]["consistent"] is True
    K_off = K.copy()
    K_off[0, 2] += 60.0
    off = dataclasses.replace(cc, forward_motion=True, K=K_off, covariance=cov)
    final, info = stages.fuse_intrinsics(rec, {cid: off}, PipelineOptions(), mapper="global")
    test = info[cid]["principal_point_test"]
    assert test["consistent"] is False and test["chi2"] > test["threshold"] and test["dof"] == 2
    assert "contradicts" in info[cid]["status"]
    np.testing.assert_allclose(final.cameras[cid].params, rec.cameras[cid].params)
    calm = dataclasses.replace(off, forward_motion=False)  # not forward motion: no test
    _, info = stages.fuse_intrinsics(rec, {cid: calm}, PipelineOptions(), mapper="global")
    assert "principal_point_test" not in info[cid]


def _mapped_with_principal_point_shift(s, shift):
    """(camera id, its calibration, the true reconstruction with its principal point moved by ``shift`` px (as a
    mapping that held a wrong one), the principal point's parameter indices)."""
    from colmap_screwcal.camera_calibration import calibrate_camera

    read = colmap_io.read_database(s.database_path)
    cid = s.camera_ids[0]
    cc = calibrate_camera(read.pairs[cid], read.cameras[cid])
    rec = pycolmap.Reconstruction(s.reconstruction)
    cam = rec.cameras[cid]
    idx = list(cam.principal_point_idxs())
    params = np.array(cam.params, float)
    params[idx] += np.asarray(shift, float)
    cam.params = params
    rec.cameras[cid] = cam
    return cid, cc, rec, idx


def test_forward_motion_principal_point_moves_only_on_evidence_against_the_held_one(synthetic_database):
    """The mapping held the principal point 8 px off; bundle adjustment frees it. F's at the truth with σ 1 px
    reject the held one and agree with bundle adjustment's: it moves. F's as vague as σ 100 px cannot reject the
    held one: the mapping's reconstruction stands, principal point as held."""

    s = synthetic_database
    cid, cc, rec, idx = _mapped_with_principal_point_shift(s, (8.0, 0.0))
    cam = rec.cameras[cid]
    held = np.array(rec.cameras[cid].params, float)[idx]
    cov = np.zeros((5, 5))
    cov[3:5, 3:5] = np.eye(2)
    sharp = dataclasses.replace(cc, forward_motion=True, K=s.K[cid].copy(), covariance=cov)
    final, info = stages.fuse_intrinsics(rec, {cid: sharp}, PipelineOptions(), mapper="global")
    test = info[cid]["principal_point_test"]
    assert test["consistent"] and not test["held_test"]["consistent"] and test["supports_move"]
    np.testing.assert_allclose(test["held"], held)
    moved = np.array(final.cameras[cid].params, float)[list(cam.principal_point_idxs())]
    assert np.hypot(*(moved - s.K[cid][:2, 2])) < 1.0  # back at the truth
    np.testing.assert_allclose(moved, test["fused"])  # the information-weighted mean of the two
    assert "information-weighted mean" in info[cid]["status"]
    vague = dataclasses.replace(sharp, covariance=cov * 1e4)
    final, info = stages.fuse_intrinsics(rec, {cid: vague}, PipelineOptions(), mapper="global")
    test = info[cid]["principal_point_test"]
    assert test["consistent"] and test["held_test"]["consistent"] and not test["supports_move"]
    assert "do not reject" in info[cid]["status"]
    np.testing.assert_allclose(final.cameras[cid].params, rec.cameras[cid].params)


def test_forward_motion_principal_point_from_the_fs_where_they_reject_the_held_one_beyond_their_disagreement(
        synthetic_database):
    """The mapping held the principal point 60 px off (a crop's image centre); the F's say 4 px from the truth
    with σ 1 px: bundle adjustment's freed one (near the truth) disagrees with them (χ² ~16), but scaled by that
    disagreement the F's still reject the held one (χ² ~3000 / 8): the principal point is held at the
    information-weighted mean of the two (nearer bundle adjustment's, the sharper) and the rest re-adjusted. Where
    the disagreement is as large as the rejection the mapping stands (test above)."""
    s = synthetic_database
    cid, cc, rec, idx = _mapped_with_principal_point_shift(s, (60.0, 0.0))
    params = np.array(rec.cameras[cid].params, float)
    cov = np.zeros((5, 5))
    cov[3:5, 3:5] = np.eye(2)
    K_fs = s.K[cid].copy()
    K_fs[0, 2] += 4.0
    fs = dataclasses.replace(cc, forward_motion=True, K=K_fs, covariance=cov)
    final, info = stages.fuse_intrinsics(rec, {cid: fs}, PipelineOptions(), mapper="global")
    test = info[cid]["principal_point_test"]
    assert not test["consistent"] and not test["held_test"]["consistent"]
    assert test["held_test"]["chi2"] / (test["chi2"] / 2) > test["held_test"]["threshold"]
    assert "held at the information-weighted mean" in info[cid]["status"]
    fused = np.asarray(test["fused"])
    np.testing.assert_allclose(np.array(final.cameras[cid].params, float)[idx], fused)
    ba, fs_pp = np.asarray(test["bundle_adjustment"]), K_fs[:2, 2]
    assert np.linalg.norm(fused - s.K[cid][:2, 2]) < 0.5 * np.linalg.norm(fs_pp - s.K[cid][:2, 2])  # 4 px → < 2
    assert np.linalg.norm(fused - ba) < np.linalg.norm(fused - fs_pp)  # nearer the sharper estimate
    np.testing.assert_allclose(info[cid]["K_after_principal_point_rule"], mapping.camera_K(final.cameras[cid]))
    np.testing.assert_allclose(np.array(rec.cameras[cid].params, float)[idx], params[idx])  # input untouched


def test_view_graph_start_for_the_incremental_mapper_keeps_colmaps_verified_pairs(synthetic_database, tmp_path):
    """focal_only: the view-graph focal reaches the mapping copy, its re-estimated pairs do not (with a wrong
    focal they turn DEGENERATE and the incremental mapper loses them); the full start upgrades the pairs."""
    import shutil

    from colmap_screwcal.stages import Decision, _view_graph_start

    cid = synthetic_database.camera_ids[0]

    def pairs(path):
        with pycolmap.Database.open(str(path)) as db:
            ids, geoms = db.read_two_view_geometries()
            return sorted((int(i), int(g.config), len(g.inlier_matches)) for i, g in zip(ids, geoms))

    decision = {cid: Decision(cid, False, None, None, "all", "not trusted", start="view_graph")}
    focal_only, full = tmp_path / "a.db", tmp_path / "b.db"
    shutil.copyfile(synthetic_database.database_path, focal_only)
    shutil.copyfile(synthetic_database.database_path, full)
    before_pairs = pairs(focal_only)
    before_cam = database_write.read_cameras(focal_only)[cid]
    opts = PipelineOptions(database="db.db")
    assert _view_graph_start(full, decision, opts) is True
    assert _view_graph_start(focal_only, decision, opts, focal_only=True) is True
    assert pairs(focal_only) == before_pairs  # COLMAP's verified pairs untouched
    assert pairs(full) != before_pairs  # the full start re-estimated them
    cam_focal_only, cam_full = database_write.read_cameras(focal_only)[cid], database_write.read_cameras(full)[cid]
    assert cam_focal_only[:2] == cam_full[:2] and cam_focal_only[1] != before_cam[1]
    assert not (tmp_path / "view_graph.db").exists()


def test_a_camera_per_image_kept_as_stored_is_an_error_that_says_why(synthetic_database_factory):
    # by default such identical single-image cameras are one lens (tests/test_camera_groups.py)
    K = np.array([[900.0, 0.0, 331.0], [0.0, 870.0, 236.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(num_cameras=5, num_images_per_camera=1, seed=4,
                                   true_K={c: K for c in range(1, 6)})
    with pytest.raises(ScrewcalError, match="every camera has a single image.*single_camera 1"):
        stages.calibrate_database(s.database_path, PipelineOptions(database=s.database_path,
                                                                   camera_grouping="stored").check())


def test_a_dropped_distortion_starts_the_next_mapping_as_pinhole():
    from colmap_screwcal.stages import Decision, selected_model_starts

    trusted = Decision(1, True, "SIMPLE_RADIAL", [900.0, 320.0, 240.0, 0.01], "all", "trusted")
    left = Decision(2, False, None, None, "default", "not calibrated", start="view_graph")
    member = Decision(3, False, None, None, "default", "not calibrated", start="view_graph")
    drive = Decision(4, False, None, None, "default", "not trusted", start="colmap", forward_motion=True)
    decisions = {1: trusted, 2: left, 3: member, 4: drive}
    info = {1: {"distortion_dropped": True}, 2: {"distortion_dropped": True}, 4: {"distortion_dropped": True}}
    models = {c: ("SIMPLE_PINHOLE", [630.0, 320.0, 240.0]) for c in (1, 2, 4)}
    out, changes = selected_model_starts(decisions, info, {2: [2, 3]}, models, "default")
    # a camera the database keeps as COLMAP's, and the lens members mapped as it, start as the model the fusion
    # selected; a written camera (its start is the calibration's) and forward motion are not re-started
    assert changes == {2: ["distortion dropped"], 3: ["distortion dropped"]}
    assert out[2].pinhole_start and out[2].pinhole_model == "SIMPLE_PINHOLE" and out[2].mapping_refine == "default"
    assert out[3].pinhole_start and out[1] is trusted and out[4] is drive and not left.pinhole_start
    opencv = ("OPENCV", [630.0, 630.0, 320.0, 240.0, 0, 0, 0, 0])
    assert selected_model_starts(decisions, info, {}, {**models, 2: opencv}, "default")[1] == {}  # not a pinhole
    assert selected_model_starts(decisions, {2: {"distortion_dropped": False}}, {}, models, "default") == ({}, {})
    with pytest.raises(ScrewcalError, match="remap_selected_model must be True or False"):
        PipelineOptions(database="db.db", remap_selected_model=1).check()


def test_a_principal_point_held_where_the_centre_test_rejects_it_is_freed_in_the_next_mapping():
    from colmap_screwcal.stages import Decision, selected_model_starts

    rejected = {"centre_test": {"chi2": 4778.0, "threshold": 9.21, "consistent": False, "held": False}}
    not_rejected = {"centre_test": {"chi2": 3.8, "threshold": 9.21, "consistent": True, "held": True}}
    left = Decision(1, False, None, None, "default", "not calibrated", start="view_graph")
    radial = {1: ("SIMPLE_RADIAL", [630.0, 320.0, 240.0, 0.01])}
    out, changes = selected_model_starts({1: left}, {1: rejected}, {}, radial, "default")
    assert changes == {1: ["principal point freed"]} and out[1].mapping_refine == "all" and not out[1].pinhole_start
    # both at once: one re-mapping with the selected model
    out, changes = selected_model_starts({1: left}, {1: {**rejected, "distortion_dropped": True}}, {},
                                         {1: ("SIMPLE_PINHOLE", [630.0, 320.0, 240.0])}, "default")
    assert changes == {1: ["distortion dropped", "principal point freed"]}
    assert out[1].pinhole_start and out[1].mapping_refine == "all"
    # nothing to change: the centre not rejected, or the mapping already refined the principal point
    assert selected_model_starts({1: left}, {1: not_rejected}, {}, radial, "default") == ({}, {})
    assert selected_model_starts({1: left}, {1: rejected}, {}, radial, "all") == ({}, {})
    # another camera holds the principal point (the mapper's switches are global): freeing this one changes nothing
    held = Decision(2, True, "PINHOLE", [900.0, 900.0, 320.0, 240.0], "default", "trusted")
    assert selected_model_starts({1: left, 2: held}, {1: rejected}, {}, radial, "default") == ({}, {})
    # forward motion holds its principal point while mapping (refining it there diverges): not freed, but where
    # bundle adjustment's and the F's agree on another place, the next mapping starts there, from the fused camera
    drive = Decision(1, False, None, None, "default", "not trusted", start="colmap", forward_motion=True)
    fused = {1: ("SIMPLE_PINHOLE", [713.0, 598.0, 174.0])}
    assert selected_model_starts({1: drive}, {1: rejected}, {}, fused, "default") == ({}, {})
    agree = {"principal_point_test": {"consistent": True, "supports_move": True}}
    out, changes = selected_model_starts({1: drive}, {1: agree}, {}, fused, "default")
    assert changes == {1: ["principal point moved"]} and out[1].start_camera == fused[1]
    assert out[1].mapping_refine == "default" and out[1].summary()["mapping_start_model"] == "SIMPLE_PINHOLE"
    disagree = {"principal_point_test": {"consistent": False, "supports_move": False}}
    assert selected_model_starts({1: drive}, {1: disagree}, {}, fused, "default") == ({}, {})


def test_a_camera_left_to_colmap_whose_k_bic_drops_is_mapped_again_without_it(synthetic_database_factory,
                                                                                 tmp_path):
    # camera 2 has fx = fy and no distortion, and too few pairs to be calibrated: COLMAP's SIMPLE_RADIAL maps it,
    # BIC drops the k the data do not ask for, and the mapping runs again with that camera started as
    # SIMPLE_PINHOLE, the model selected
    K2 = np.array([[630.0, 0.0, 305.0], [0.0, 630.0, 251.0], [0.0, 0.0, 1.0]])
    s = synthetic_database_factory(num_cameras=2, num_images_per_camera=5, seed=2, true_K={1: DEFAULT_TRUE_K[1], 2: K2})
    _keep_one_pair_of_camera(s.database_path, 2)
    images = tmp_path / "images"
    images.mkdir()
    out = tmp_path / "out"
    assert main(["--database", str(s.database_path), "--images", str(images), "--output", str(out), "-q",
                 "--no-figure"]) == 0
    report = json.loads((out / "report.json").read_text())
    remap = report["remapped_selected_model"]
    assert remap["cameras"] == [2] and remap["changes"]["2"][0] == "distortion dropped" and remap["kept"]
    assert remap["placed"] == remap["registered"][1] and remap["registered"][1] == len(s.camera_of_image)
    test = remap["tests"]["2"]["distortion_test"]
    assert test["dropped"] and test["chi2"] <= test["threshold"] and test["criterion"] == "BIC"
    assert report["cameras"]["2"]["model_after_mapping"] == "SIMPLE_PINHOLE"
    assert "mapping_selected_model" in report["timings"]
    K = np.array(report["cameras"]["2"]["K_after_mapping"])
    np.testing.assert_allclose([K[0, 0], K[1, 1]], [630.0, 630.0], rtol=0.01)


def test_the_fusion_leaves_out_two_view_tracks_only_where_the_calibration_observes_K(synthetic_database):
    """FusionOptions.min_track_length acts on the cameras whose calibration is an observation of K; where the F's
    name a critical configuration (a "degenerate: …" reason), every track stays in the adjustments."""
    from colmap_screwcal.camera_calibration import calibrate_camera

    s = synthetic_database
    read = colmap_io.read_database(s.database_path)
    cid = s.camera_ids[0]
    cc = calibrate_camera(read.pairs[cid], read.cameras[cid])
    rec, _ = with_two_view_tracks(s, 20)  # 20 points cut to their first two views
    reasons = [r for r in cc.trust_reasons if not r.startswith("degenerate")]
    observing = dataclasses.replace(cc, K=s.K[cid].copy(), covariance=np.eye(5), focal_rel_std=0.001,
                                    trust_reasons=reasons)
    critical = dataclasses.replace(observing, trust_reasons=reasons + ["degenerate: optical axes meet"])
    assert not observing.critical and critical.critical
    final, info = stages.fuse_intrinsics(rec, {cid: observing}, PipelineOptions())
    assert info[cid]["short_tracks"]["held_out"] == 20 and final.num_points3D() == rec.num_points3D()
    _, info = stages.fuse_intrinsics(rec, {cid: critical}, PipelineOptions())
    assert info[cid]["short_tracks"]["held_out"] == 0
