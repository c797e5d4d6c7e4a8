"""screwcal-colmap: bad inputs (one-line error, exit code != 0, database byte-identical), --dry-run, re-runs, --help."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from colmap_screwcal import colmap_io, database_write
from colmap_screwcal.cli import main
from colmap_screwcal.colmap_io import database_fingerprint


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got {lines!r}"
    assert lines[0].startswith("error: "), lines[0]
    return lines[0]


def _run_bad(capsys, argv, db: Path | None, *needles: str) -> str:
    before = database_fingerprint(db) if db is not None and db.exists() else None
    code = main(argv + ["-q"])
    assert code != 0
    line = _error_line(capsys)
    low = line.lower()
    for needle in needles:
        assert needle.lower() in low, f"{needle!r} not in {line!r}"
    if before is not None:
        assert database_fingerprint(db) == before, "database modified"
        assert not Path(str(db) + colmap_io.BACKUP_SUFFIX).exists()
    return line


def _edit_camera(db_path: Path, model: str, params) -> None:
    with pycolmap.Database.open(str(db_path)) as db:  # a test database: editing it is fine
        for cam in db.read_all_cameras():
            cam.model = getattr(pycolmap.CameraModelId, model)
            cam.params = params
            db.update_camera(cam)


def test_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "--database" in out and "--refine" in out and "demo" in out
    assert main(["demo", "--help"]) == 0
    assert "--size" in capsys.readouterr().out


def test_version_names_both_versions(capsys):
    import colmap_screwcal

    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == f"screwcal-colmap {colmap_screwcal.__version__} (pycolmap {pycolmap.__version__})"


def test_usage_error_is_nonzero(capsys):
    assert main(["--mapper", "magic"]) == 2


def test_missing_database(tmp_path, capsys):
    missing = tmp_path / "nope.db"
    _run_bad(capsys, ["--database", str(missing), "--output", str(tmp_path / "out")], None, "not found", "nope.db")
    assert not missing.exists() and not (tmp_path / "out").exists()


def test_neither_database_nor_images(tmp_path, capsys):
    _run_bad(capsys, ["--output", str(tmp_path / "out")], None, "--database")


def test_corrupt_database(tmp_path, capsys):
    db = tmp_path / "corrupt.db"
    db.write_bytes(b"this is not an sqlite file\x00" * 200)
    _run_bad(capsys, ["--database", str(db), "--output", str(tmp_path / "out")], db, "corrupt.db")


def test_database_without_images(tmp_path, capsys):
    db = tmp_path / "empty.db"
    pycolmap.Database.open(str(db)).close()
    _run_bad(capsys, ["--database", str(db), "--output", str(tmp_path / "out")], db, "no images")


def test_database_without_two_view_geometries(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    with pycolmap.Database.open(str(db)) as d:
        d.clear_two_view_geometries()
    _run_bad(capsys, ["--database", str(db), "--output", str(tmp_path / "out")], db, "two-view geometries")


def test_too_few_pairs(synthetic_database_factory, tmp_path, capsys):
    s = synthetic_database_factory(num_images_per_camera=2, seed=5)
    _run_bad(capsys, ["--database", str(s.database_path), "--output", str(tmp_path / "out")], s.database_path,
             "camera 1", "at least 3")


def test_fisheye_camera_is_calibrated_through_its_model(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    _edit_camera(db, "OPENCV_FISHEYE", [768.0, 768.0, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0])
    out = tmp_path / "out"
    assert main(["--database", str(db), "--output", str(out), "--dry-run", "-q"]) == 0
    cal = _dry_run_report(db, out)["cameras"]["1"]["calibration"]
    assert cal["keypoints_undistorted_with"] == "OPENCV_FISHEYE"


def test_strong_distortion_is_undone_and_reported(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    _edit_camera(db, "SIMPLE_RADIAL", [768.0, 320.0, 240.0, 0.3])
    cal = _dry_run_report(db, tmp_path / "out")["cameras"]["1"]["calibration"]
    assert cal["keypoints_undistorted_with"] == "SIMPLE_RADIAL"


def _dry_run_report(db, out):
    from colmap_screwcal import pipeline
    from colmap_screwcal.options import PipelineOptions

    return pipeline.run(PipelineOptions(database=db, output=out, dry_run=True, verbosity=0))


def test_missing_images_folder(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    _run_bad(capsys, ["--database", str(db), "--images", str(tmp_path / "no_such_dir"),
                      "--output", str(tmp_path / "out")], db, "images folder", "no_such_dir")


def test_unwritable_output_folder(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    images = tmp_path / "images"
    images.mkdir()
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    _run_bad(capsys, ["--database", str(db), "--images", str(images), "--output", str(blocker / "out")], db,
             "output folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_output_folder(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        _run_bad(capsys, ["--database", str(db), "--output", str(ro / "out")], db, "output folder")
    finally:
        ro.chmod(0o700)


def test_ctrl_c_while_writing_leaves_database_intact(synthetic_database, tmp_path, capsys, monkeypatch):
    db = synthetic_database.database_path
    before = database_fingerprint(db)

    def interrupted_update(conn, rows):  # inside the write-back transaction
        raise KeyboardInterrupt

    monkeypatch.setattr(database_write, "_update_rows", interrupted_update)
    code = main(["--database", str(db), "--output", str(tmp_path / "out"), "-q"])
    monkeypatch.undo()
    assert code == 130
    assert capsys.readouterr().err.strip() == "interrupted"
    assert database_fingerprint(db) == before
    cams = colmap_io.read_database(db).cameras
    assert cams[1].model_name == "SIMPLE_RADIAL"  # still COLMAP's guess
    leftovers = [p.name for p in db.parent.iterdir() if p.name.startswith(f".{db.name}.")]
    assert not leftovers, leftovers


def test_dry_run_writes_nothing(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    before = database_fingerprint(db)
    out = tmp_path / "out"
    assert main(["--database", str(db), "--output", str(out), "--dry-run"]) == 0
    stdout = capsys.readouterr().out
    assert "[calibrate] camera 1: fx=" in stdout and "dry run" in stdout
    assert database_fingerprint(db) == before
    assert not out.exists()
    assert not Path(str(db) + colmap_io.BACKUP_SUFFIX).exists()


def test_calibrate_only_then_rerun_same_K(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    original = database_fingerprint(db)
    out = tmp_path / "out"
    assert main(["--database", str(db), "--output", str(out), "-q"]) == 0
    assert capsys.readouterr().err == ""
    report = json.loads((out / "report.json").read_text())
    K1 = np.array(report["cameras"]["1"]["calibration"]["K"])
    np.testing.assert_allclose(K1, synthetic_database.K[1], rtol=1e-2, atol=0.01 * 640)
    backup = Path(str(db) + colmap_io.BACKUP_SUFFIX)
    assert database_fingerprint(backup) == original
    cams = colmap_io.read_database(db).cameras
    # COLMAP's SIMPLE_RADIAL guess becomes PINHOLE: fx ≠ fy resolved, and the distortion test found none
    assert cams[1].model_name == "PINHOLE"
    np.testing.assert_allclose(cams[1].params, [K1[0, 0], K1[1, 1], K1[0, 2], K1[1, 2]])
    assert report["cameras"]["1"]["decision"]["model_written"] == "PINHOLE"
    written = database_fingerprint(db)
    assert (out / "calibration.png").stat().st_size > 10_000

    assert main(["--database", str(db), "--output", str(out), "-q"]) == 0
    K2 = np.array(json.loads((out / "report.json").read_text())["cameras"]["1"]["calibration"]["K"])
    np.testing.assert_allclose(K2, K1, rtol=1e-9, atol=1e-9)
    assert database_fingerprint(db) == written  # idempotent
    assert database_fingerprint(backup) == original  # the backup keeps the true original


def test_unknown_camera_id(synthetic_database, tmp_path, capsys):
    db = synthetic_database.database_path
    _run_bad(capsys, ["--database", str(db), "--output", str(tmp_path / "out"), "--camera-id", "7"], db, "camera 7")
