"""Cameras stored identically are one lens: COLMAP's default extraction (a camera per image) calibrates.

The database: pycolmap's synthesizer with one rig, camera and frame per image (the layout COLMAP's default
feature extraction writes), every camera with the same true K and COLMAP's identical guess stored.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3

import numpy as np
import pytest

from colmap_screwcal import camera_groups, pipeline, stages
from colmap_screwcal.cli import main
from colmap_screwcal.errors import ScrewcalError
from colmap_screwcal.options import PipelineOptions

from conftest import DEFAULT_TRUE_K

N = 6
TRUE_K = DEFAULT_TRUE_K[1]


@pytest.fixture
def per_image(synthetic_database_factory):
    """Six images, each its own camera (ids 1-6), all the same lens."""
    return synthetic_database_factory(num_cameras=N, num_images_per_camera=1,
                                      true_K={c: TRUE_K for c in range(1, N + 1)}, seed=1)


def _sha1(path) -> str:
    return hashlib.sha1(open(path, "rb").read()).hexdigest()


def _rows(path):
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        cams = con.execute("SELECT camera_id, model, params FROM cameras ORDER BY camera_id").fetchall()
        imgs = con.execute("SELECT image_id, camera_id FROM images ORDER BY image_id").fetchall()
        version = con.execute("PRAGMA user_version").fetchone()[0]
    finally:
        con.close()
    return cams, imgs, version


def test_identical_cameras_form_one_group_read_only(per_image):
    db = per_image.database_path
    before = _sha1(db)
    assert camera_groups.lens_groups(db) == {1: list(range(1, N + 1))}
    assert _sha1(db) == before  # read-only: not migrated, not touched


def test_a_camera_stored_differently_is_its_own(per_image):
    db = per_image.database_path
    con = sqlite3.connect(str(db))
    con.execute("UPDATE cameras SET params = ? WHERE camera_id = 4",
                (np.array([700.0, 320.0, 240.0, 0.0]).tobytes(),))
    con.commit()
    con.close()
    assert camera_groups.lens_groups(db) == {1: [1, 2, 3, 5, 6]}


def test_cameras_of_several_images_keep_the_stored_layout(synthetic_database_multi):
    # two different lenses of one size, stored with COLMAP's identical guess: a layout somebody chose
    assert camera_groups.lens_groups(synthetic_database_multi.database_path) == {}


def test_merged_copy_refers_images_to_the_representative(per_image, tmp_path):
    db = per_image.database_path
    before = _rows(db)
    copy = camera_groups.merged_copy(db, {1: [1, 2, 3, 4, 5, 6]}, tmp_path / "merged.db")
    cams, imgs, _ = _rows(copy)
    assert {c for _, c in imgs} == {1} and len(cams) == N  # camera rows kept, images re-pointed
    assert _rows(db) == before
    with pytest.raises(ScrewcalError, match="exists"):
        camera_groups.merged_copy(db, {1: [1, 2]}, copy)


def test_describe():
    assert camera_groups.describe([3]) == "camera 3"
    assert camera_groups.describe([1, 2, 3, 4]) == "cameras 1-4"
    assert camera_groups.describe([7, 1, 3, 4, 5]) == "cameras 1, 3-5, 7"


def test_calibrated_as_one_lens(per_image):
    db = per_image.database_path
    cals = stages.calibrate_database(db, PipelineOptions(database=db).check())
    assert sorted(cals) == list(range(1, N + 1)) and cals.groups == {1: list(range(1, N + 1))}
    assert len({id(cc) for cc in cals.values()}) == 1 and len(cals.unique()) == 1
    assert cals.members(4) == list(range(1, N + 1))
    K = cals[1].K
    assert abs(K[0, 0] / TRUE_K[0, 0] - 1) < 0.02 and abs(K[1, 1] / TRUE_K[1, 1] - 1) < 0.02
    assert np.hypot(K[0, 2] - TRUE_K[0, 2], K[1, 2] - TRUE_K[1, 2]) < 0.02 * 640
    with pytest.raises(ScrewcalError, match="every camera has a single image"):
        stages.calibrate_database(db, PipelineOptions(database=db, camera_grouping="stored").check())
    with pytest.raises(ScrewcalError, match="camera grouping"):
        PipelineOptions(database=db, camera_grouping="exif").check()
    with pytest.raises(ScrewcalError, match="lens_rounds"):
        PipelineOptions(database=db, lens_rounds=-1).check()


def test_written_to_every_camera_of_the_lens_layout_kept(per_image, tmp_path):
    db = per_image.database_path
    cams0, imgs0, version0 = _rows(db)
    report = pipeline.run(PipelineOptions(database=db, output=tmp_path / "out", verbosity=0, mapping=False))
    cams, imgs, version = _rows(db)
    assert imgs == imgs0 and version == version0 and len(cams) == N  # the user's layout and schema kept
    params = {p for _, _, p in cams}
    assert len(params) == 1 and params != {p for _, _, p in cams0}  # one K, written to all six
    assert report["camera_groups"] == {"1": list(range(1, N + 1))}
    assert report["cameras"]["5"]["calibrated_with"] == list(range(1, N + 1))
    assert report["cameras"]["5"]["calibration"] == {"same_as_camera": 1}  # the lens's calibration once
    assert np.asarray(report["cameras"]["1"]["calibration"]["K"]).shape == (3, 3)
    assert all(report["cameras"][str(c)]["decision"]["written"] for c in range(1, N + 1))


def test_camera_id_writes_that_camera_only(per_image, tmp_path):
    db = per_image.database_path
    cams0, _, _ = _rows(db)
    pipeline.run(PipelineOptions(database=db, output=tmp_path / "out", verbosity=0, mapping=False, camera_id=3))
    cams, _, _ = _rows(db)
    changed = [c for (c, _, p), (_, _, p0) in zip(cams, cams0) if p != p0]
    assert changed == [3]


def test_cli_names_the_lens_once(per_image, tmp_path, capsys):
    db = per_image.database_path
    rc = main(["--database", str(db), "--output", str(tmp_path / "out"), "--no-mapping"])
    out = capsys.readouterr()
    assert rc == 0
    assert out.out.count("cameras 1-6, identical as stored: one lens") == 1
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["camera_groups"] == {"1": list(range(1, N + 1))}
    rc = main(["--database", str(db), "--output", str(tmp_path / "out2"), "--no-mapping", "--camera-grouping",
               "stored"])
    err = capsys.readouterr().err
    assert rc != 0 and err.count("\n") == 1 and "single image" in err


def test_merge_cameras_makes_one_camera_the_mapper_can_read(per_image, tmp_path):
    import shutil

    import pycolmap

    copy = tmp_path / "mapping.db"
    shutil.copyfile(per_image.database_path, copy)
    assert camera_groups.merge_cameras(copy, {1: list(range(1, N + 1))}) == {1: list(range(1, N + 1))}
    with pycolmap.Database.open(str(copy)) as db:
        assert [int(c.camera_id) for c in db.read_all_cameras()] == [1]
        assert {int(im.camera_id) for im in db.read_all_images()} == {1}
        assert len(db.read_all_rigs()) == 1 and {int(f.rig_id) for f in db.read_all_frames()} == {
            int(db.read_all_rigs()[0].rig_id)}


def test_a_trusted_lens_is_mapped_as_one_camera(per_image, tmp_path):
    db = per_image.database_path  # an empty image folder: the mapper needs the keypoints only
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(PipelineOptions(database=db, images=images, output=tmp_path / "out", verbosity=0,
                                          figure=False))
    assert report["mapped_as_one_camera"] == {"1": list(range(1, N + 1))}
    assert report["registered_images"] == N
    assert report["cameras"]["4"]["mapped_as_camera"] == 1
    assert report["cameras"]["4"]["K_after_mapping"] == report["cameras"]["1"]["K_after_mapping"]
    assert report["cameras"]["4"]["fusion"] == {"same_as_camera": 1} and "used" in report["cameras"]["1"]["fusion"]
    # trusted: the mapping started from the calibration's K, written to the mapping's copy
    start = report["cameras"]["1"]["mapping_start_camera"]
    assert start == report["cameras"]["4"]["mapping_start_camera"]
    assert start["params"][0] == pytest.approx(report["cameras"]["1"]["K_before_mapping"][0][0], rel=1e-9)
    K = np.asarray(report["cameras"]["1"]["K_after_mapping"])
    assert np.all(np.abs([K[0, 0] / TRUE_K[0, 0] - 1, K[1, 1] / TRUE_K[1, 1] - 1]) < 0.01), K
    assert np.hypot(K[0, 2] - TRUE_K[0, 2], K[1, 2] - TRUE_K[1, 2]) < 0.01 * 640, K
    kept = pipeline.run(PipelineOptions(database=db, images=images, output=tmp_path / "out2", verbosity=0,
                                        figure=False, camera_grouping="calibrate"))
    assert "mapped_as_one_camera" not in kept and kept["registered_images"] == N


def test_an_untrusted_lens_is_one_camera_too_and_one_warning(synthetic_database_factory, tmp_path, capsys):
    # every optical axis through the scene centre: the F's cannot determine K (orbit), one camera per image
    from colmap_screwcal.colmap_io import database_fingerprint

    s = synthetic_database_factory(rotation_deg=(0.0, 0.0), num_cameras=8, num_images_per_camera=1, seed=3,
                                   true_K={c: TRUE_K for c in range(1, 9)})
    db = s.database_path
    before = database_fingerprint(db)
    images = tmp_path / "images"
    images.mkdir()
    out = tmp_path / "out"
    assert main(["--database", str(db), "--images", str(images), "--output", str(out), "-q", "--no-figure"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: cameras 1-8: calibration not trusted"), err
    assert database_fingerprint(db) == before  # untrusted: nothing written
    report = json.loads((out / "report.json").read_text())
    # the stored cameras are identical single-image cameras: one lens in the mapping as well (one set of
    # intrinsics for bundle adjustment; per-image principal points are not determined by one image's tracks)
    assert report["mapped_as_one_camera"] == {"1": list(range(1, 9))}
    # untrusted: the calibration's K is reported, but the mapping started from another camera (the view graph's)
    start = report["cameras"]["1"]["mapping_start_camera"]
    assert start["params"][0] != pytest.approx(report["cameras"]["1"]["K_before_mapping"][0][0], rel=1e-6)


def test_mapping_groups_follow_the_evidence_for_one_lens(per_image):
    import dataclasses

    db = per_image.database_path
    cals = stages.calibrate_database(db, PipelineOptions(database=db).check())
    assert cals[1].trusted and stages.mapping_groups(cals) == {1: list(range(1, N + 1))}
    # untrusted in general motion (the F's do not agree on one K: a zoom lens without EXIF?): as stored
    loose = dataclasses.replace(cals[1], trusted=False,
                                trust_reasons=["focal length not determined to 2 % at 3σ (σ_f = 17 %)"])
    assert stages.mapping_groups(stages.Calibrations({c: loose for c in cals}, groups=cals.groups)) == {}
    # a critical configuration: the F's cannot tell, COLMAP's identical cameras decide
    critical = dataclasses.replace(loose, trust_reasons=["degenerate: near-pure translation: ..."])
    assert stages.mapping_groups(stages.Calibrations({c: critical for c in cals}, groups=cals.groups)) == {
        1: list(range(1, N + 1))}


def test_bad_input_is_one_line(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not a database at all" * 100)
    with pytest.raises(ScrewcalError, match="not a readable COLMAP database") as e:
        camera_groups.lens_groups(junk)
    assert "\n" not in str(e.value)
    with pytest.raises(ScrewcalError, match="cannot merge the cameras") as e:
        camera_groups.merge_cameras(junk, {1: [1, 2]})
    assert "\n" not in str(e.value)


def _as_colmap312(src, dst):
    """The same database in COLMAP 3.12's schema (user_version 3900), as COLMAP 3.12's extraction writes it."""
    from test_database_write import COLMAP_312_SCHEMA

    con = sqlite3.connect(str(dst))
    con.executescript(COLMAP_312_SCHEMA)
    con.execute("PRAGMA user_version = 3900")
    con.execute("ATTACH DATABASE ? AS src", (str(src),))
    for t in ("rigs", "rig_sensors", "cameras", "frames", "frame_data", "images", "keypoints", "matches"):
        con.execute(f"INSERT INTO {t} SELECT * FROM src.{t}")
    con.execute("INSERT INTO descriptors SELECT image_id, rows, cols, data FROM src.descriptors")
    con.execute("INSERT INTO two_view_geometries SELECT pair_id, rows, cols, data, config, F, E, H, qvec, tvec "
                "FROM src.two_view_geometries")
    con.commit()
    con.execute("DETACH DATABASE src")
    con.close()
    return dst


def test_a_colmap312_database_with_a_camera_per_image_stays_readable_to_colmap312(per_image, tmp_path):
    db = _as_colmap312(per_image.database_path, tmp_path / "db312.db")
    cams0, imgs0, version0 = _rows(db)
    assert version0 == 3900 and len(cams0) == N
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(PipelineOptions(database=db, images=images, output=tmp_path / "out", verbosity=0,
                                          figure=False))
    cams, imgs, version = _rows(db)
    assert version == 3900 and imgs == imgs0 and len(cams) == N  # not migrated, layout kept
    assert len({p for _, _, p in cams}) == 1 and cams != cams0  # the lens's K written to all six
    assert report["mapped_as_one_camera"] == {"1": list(range(1, N + 1))} and report["registered_images"] == N


def test_focal_clusters_find_the_zoom_steps_and_keep_one_lens_whole():
    rng = np.random.default_rng(0)
    sigma = np.full(11, 10.0)
    one = 2760.0 + rng.normal(0, 10.0, 11)
    assert camera_groups.focal_clusters(one, sigma) == [list(range(11))]
    two = one.copy()
    two[6:] *= 1 / 0.85  # five images zoomed (the benchmark's fountain-P11-zoom-percam)
    assert camera_groups.focal_clusters(two, sigma) == [list(range(6)), list(range(6, 11))]
    three = np.array([1000.0, 1300.0, 1001.0, 1600.0, 1299.0])
    assert camera_groups.focal_clusters(three, np.ones(5)) == [[0, 2], [1, 4], [3]]
    assert camera_groups.focal_clusters([5.0], [1.0]) == [[0]]


@pytest.mark.parametrize("focal, sigma, alpha", [([1.0, 2.0], [1.0], 0.01), ([1.0, 2.0], [1.0, 0.0], 0.01),
                                                 ([1.0, np.nan], [1.0, 1.0], 0.01), ([1.0, 2.0], [1.0, 1.0], 1.0)])
def test_focal_clusters_refuse_bad_input(focal, sigma, alpha):
    with pytest.raises(ScrewcalError):
        camera_groups.focal_clusters(focal, sigma, alpha)


def _add_keypoint_noise(database, sigma_px: float, seed: int) -> None:
    import pycolmap

    rng = np.random.default_rng(seed)
    with pycolmap.Database.open(str(database)) as db:
        with pycolmap.DatabaseTransaction(db):
            for im in db.read_all_images():
                kp = np.array(db.read_keypoints(im.image_id))
                kp[:, :2] += rng.normal(0.0, sigma_px, (len(kp), 2))
                db.update_keypoints(im.image_id, kp.astype(np.float32))


def test_a_zoom_lens_without_exif_is_mapped_again_as_its_lenses(synthetic_database_factory, tmp_path):
    # a camera per image, all stored identically (no EXIF), four images at one focal length and four zoomed 1.2x:
    # the F's cannot agree on one K (untrusted, general motion: mapped one camera per image), bundle adjustment's
    # focal lengths then show the lenses, and each lens is mapped again as one camera; never two lenses as one
    zoom = TRUE_K.copy()
    zoom[:2, :2] *= 1.2
    true = {c: (TRUE_K if c <= 4 else zoom) for c in range(1, 9)}
    s = synthetic_database_factory(num_cameras=8, num_images_per_camera=1, num_points3D=300, seed=1, true_K=true)
    _add_keypoint_noise(s.database_path, 0.5, seed=1)
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(PipelineOptions(database=s.database_path, images=images, output=tmp_path / "out",
                                          verbosity=0, figure=False))
    assert report["cameras"]["1"]["calibration"]["trusted"] is False
    clusters = {int(r): ids for r, ids in report["lens_clusters"].items()}
    assert clusters and "lens_clusters_rejected" not in report and report["registered_images"] == 8
    assert "mapping_lenses1" in report["timings"] and "fusion_lenses1" in report["timings"]
    for ids in clusters.values():
        assert len(ids) >= 2 and (max(ids) <= 4 or min(ids) >= 5), clusters  # one lens each
    assert report["mapped_as_one_camera"] == report["lens_clusters"]
    for rep, ids in clusters.items():
        K = np.asarray(report["cameras"][str(rep)]["K_after_mapping"])
        np.testing.assert_allclose([K[0, 0], K[1, 1]], [true[rep][0, 0], true[rep][1, 1]], rtol=0.01)
        assert all(report["cameras"][str(m)]["mapped_as_camera"] == rep for m in ids if m != rep)


def test_one_lens_mapped_as_one_camera_is_not_clustered_again(per_image, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    report = pipeline.run(PipelineOptions(database=per_image.database_path, images=images, output=tmp_path / "out",
                                          verbosity=0, figure=False))
    assert "lens_clusters" not in report and not any(k.startswith("mapping_lenses") for k in report["timings"])
