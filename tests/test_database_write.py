"""database_write: in-place write-back with sqlite3 that leaves the database usable by the COLMAP that made it.

Databases of two generations: COLMAP 3.12's schema (made here with plain SQL, user_version 3900) and
pycolmap 4.x's (the synthetic fixtures of conftest.py). Neither is ever opened with pycolmap before the
assertions about its schema.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from colmap_screwcal import database_write  # noqa: E402
from colmap_screwcal.colmap_io import BACKUP_SUFFIX, database_fingerprint, read_database  # noqa: E402
from colmap_screwcal.database_write import (  # noqa: E402
    check_database_usable,
    read_cameras,
    skew_dropped,
    write_cameras,
    write_intrinsics,
)
from colmap_screwcal.errors import ScrewcalError  # noqa: E402

PROJECT_ROOT = Path(__file__).resolve().parents[1]

K1 = np.array([[900.0, 0.0, 331.0], [0.0, 870.0, 236.0], [0.0, 0.0, 1.0]])


@pytest.fixture(autouse=True)
def _short_lock_timeout(monkeypatch):
    monkeypatch.setattr(database_write, "LOCK_TIMEOUT", 0.2)


# ------------------------------------------------------------------------------------------ helpers

#: The tables and indices COLMAP 3.12 creates (src/colmap/scene/database.cc, Database::CreateTables),
#: written out here so that the test does not depend on any pycolmap to make a 3.x database.
COLMAP_312_SCHEMA = """
CREATE TABLE rigs (rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, ref_sensor_id INTEGER NOT NULL,
    ref_sensor_type INTEGER NOT NULL);
CREATE UNIQUE INDEX rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type);
CREATE TABLE rig_sensors (rig_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL,
    sensor_from_rig BLOB, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type);
CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL,
    width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE frames (frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, rig_id INTEGER NOT NULL,
    FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE TABLE frame_data (frame_id INTEGER NOT NULL, data_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL,
    sensor_type INTEGER NOT NULL, FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX frame_sensor_assignment ON frame_data(data_id, sensor_type);
CREATE TABLE images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE,
    camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647),
    FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX index_name ON images(name);
CREATE TABLE pose_priors (image_id INTEGER PRIMARY KEY NOT NULL, position BLOB,
    coordinate_system INTEGER NOT NULL, position_covariance BLOB,
    FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL,
    data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE descriptors (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL,
    data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL,
    data BLOB);
CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL,
    cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB);
"""


def _blob(values, dtype="<f8"):
    return np.asarray(values, dtype=dtype).tobytes()


def make_colmap312_database(path: Path, *, journal_mode: str = "WAL") -> Path:
    """A small database as COLMAP 3.12 writes it: its schema, user_version 3900, WAL journal."""
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute(f"PRAGMA journal_mode={journal_mode}")
    conn.executescript(COLMAP_312_SCHEMA)
    conn.execute("PRAGMA user_version = 3900")
    conn.execute("BEGIN")
    conn.execute("INSERT INTO cameras VALUES (1, 2, 640, 480, ?, 0)", (_blob([768.0, 320.0, 240.0, 0.0]),))
    conn.execute("INSERT INTO cameras VALUES (2, 4, 800, 600, ?, 0)", (_blob([960.0, 960.0, 400.0, 300.0, 0, 0, 0, 0]),))
    rng = np.random.default_rng(0)
    for i, cam in [(1, 1), (2, 1), (3, 2)]:
        conn.execute("INSERT INTO images VALUES (?, ?, ?)", (i, f"img{i}.jpg", cam))
        kp = rng.uniform(0, 480, (20, 6)).astype(np.float32)
        conn.execute("INSERT INTO keypoints VALUES (?, 20, 6, ?)", (i, kp.tobytes()))
        desc = rng.integers(0, 255, (20, 128), dtype=np.uint8)
        conn.execute("INSERT INTO descriptors VALUES (?, 20, 128, ?)", (i, desc.tobytes()))
    pair_id = 1 * 2147483647 + 2
    m = np.c_[np.arange(20), np.arange(20)].astype(np.uint32)
    conn.execute("INSERT INTO matches VALUES (?, 20, 2, ?)", (pair_id, m.tobytes()))
    conn.execute(
        "INSERT INTO two_view_geometries VALUES (?, 20, 2, ?, 3, ?, ?, ?, ?, ?)",
        (pair_id, m.tobytes(), _blob(rng.normal(size=9)), _blob(np.zeros(9)), _blob(np.zeros(9)),
         _blob([1.0, 0, 0, 0]), _blob([0.0, 0, 0])),
    )
    conn.execute("COMMIT")
    conn.close()
    return path


def _reader(path) -> sqlite3.Connection:
    """A connection that only reads (a mode=ro one would leave -wal/-shm files behind on a WAL database)."""
    return sqlite3.connect(path)


def schema(path) -> dict:
    """Everything that must survive the write-back untouched: schema SQL text, user_version, journal mode."""
    conn = _reader(path)
    try:
        return {
            "sqlite_master": sorted(conn.execute("SELECT type, name, tbl_name, sql FROM sqlite_master").fetchall(),
                                    key=lambda r: (r[0], r[1])),
            "user_version": conn.execute("PRAGMA user_version").fetchone()[0],
            "journal_mode": conn.execute("PRAGMA journal_mode").fetchone()[0],
        }
    finally:
        conn.close()


def table_contents(path, *, skip=("cameras",)) -> dict:
    conn = _reader(path)
    try:
        tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
        return {t: conn.execute(f"SELECT * FROM {t} ORDER BY rowid").fetchall() for t in tables if t not in skip}
    finally:
        conn.close()


def raw_cameras(path) -> dict:
    """camera_id -> (model id, params decoded from the float64 little-endian BLOB, width, height, prior)."""
    conn = _reader(path)
    try:
        return {
            cid: (model, np.frombuffer(params, dtype="<f8").tolist(), w, h, prior)
            for cid, model, w, h, params, prior in conn.execute("SELECT * FROM cameras")
        }
    finally:
        conn.close()


def integrity_ok(path) -> bool:
    conn = _reader(path)
    try:
        return conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    finally:
        conn.close()


def listing(directory) -> list[str]:
    return sorted(p.name for p in Path(directory).iterdir())


def _assert_one_line_error(excinfo, *fragments):
    msg = str(excinfo.value)
    assert isinstance(excinfo.value, ScrewcalError)
    assert "\n" not in msg and msg.strip() == msg and msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def _pinhole(K):
    return [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]


@pytest.fixture
def db312(tmp_path) -> Path:
    (tmp_path / "p312").mkdir()
    return make_colmap312_database(tmp_path / "p312" / "database.db")


# ------------------------------------------------------------------------------------------ generations


def test_colmap312_database_keeps_schema_and_user_version(db312):
    before_schema, before_tables = schema(db312), table_contents(db312)
    original = database_fingerprint(db312)
    assert before_schema["user_version"] == 3900 and before_schema["journal_mode"] == "wal"

    backup = write_intrinsics(db312, {1: K1})
    write_cameras(db312, {2: ("OPENCV", [1000.0, 990.0, 401.0, 299.0, -0.01, 0.002, 0.0, 0.0])})

    assert schema(db312) == before_schema  # schema text of every table and index, user_version, WAL
    assert table_contents(db312) == before_tables  # every other table untouched
    cams = raw_cameras(db312)
    assert cams[1] == (1, _pinhole(K1), 640, 480, 1)  # PINHOLE, exact doubles, size kept, prior set
    assert cams[2] == (4, [1000.0, 990.0, 401.0, 299.0, -0.01, 0.002, 0.0, 0.0], 800, 600, 1)
    assert integrity_ok(db312)
    assert listing(db312.parent) == ["database.db", "database.db" + BACKUP_SUFFIX]  # no -wal, -journal, temp
    # the backup is the untouched original: plain copy back restores it
    assert database_fingerprint(backup) == original
    restored = db312.parent / "restored.db"
    shutil.copyfile(backup, restored)
    assert integrity_ok(restored) and schema(restored) == before_schema
    assert raw_cameras(restored)[1][0] == 2  # SIMPLE_RADIAL as COLMAP left it


def test_colmap312_refuses_models_it_does_not_know(db312):
    before = database_fingerprint(db312)
    with pytest.raises(ScrewcalError) as excinfo:
        write_cameras(db312, {1: ("SIMPLE_DIVISION", [700.0, 320.0, 240.0, 0.0])})
    _assert_one_line_error(excinfo, "camera 1", "SIMPLE_DIVISION", "COLMAP 3.x")
    assert database_fingerprint(db312) == before and listing(db312.parent) == ["database.db"]


def test_pycolmap4_database_keeps_schema_and_opens_in_pycolmap(synthetic_database_multi, tmp_path):
    s = synthetic_database_multi
    path = s.database_path
    before_schema, before_tables = schema(path), table_contents(path)
    assert before_schema["user_version"] >= 4_000_000
    pairs_before = read_database(path).pairs

    write_intrinsics(path, {1: s.K[1], 2: s.K[2]})
    assert schema(path) == before_schema
    assert table_contents(path) == before_tables
    for cid in (1, 2):
        assert raw_cameras(path)[cid][0] == 1 and raw_cameras(path)[cid][1] == _pinhole(s.K[cid])
    # the pycolmap that made it opens it and sees the calibrated K
    with pycolmap.Database.open(str(path)) as db:
        cams = {c.camera_id: c for c in db.read_all_cameras()}
    for cid in (1, 2):
        assert cams[cid].model_name == "PINHOLE" and cams[cid].has_prior_focal_length
        np.testing.assert_array_equal(np.asarray(cams[cid].calibration_matrix()), s.K[cid])
    result = read_database(path)
    for cid in (1, 2):
        assert [(p.image_id1, p.image_id2) for p in result.pairs[cid]] == [
            (p.image_id1, p.image_id2) for p in pairs_before[cid]
        ]


@pytest.mark.parametrize(
    "model,params",
    [
        ("SIMPLE_PINHOLE", [700.0, 320.0, 240.0]),
        ("PINHOLE", [700.0, 710.0, 320.0, 240.0]),
        ("SIMPLE_RADIAL", [700.0, 320.0, 240.0, 0.01]),
        ("RADIAL", [700.0, 320.0, 240.0, 0.01, -0.001]),
        ("OPENCV", [700.0, 710.0, 320.0, 240.0, 0.01, -0.001, 1e-4, -1e-4]),
        ("FULL_OPENCV", [700.0, 710.0, 320.0, 240.0] + [1e-3] * 8),
    ],
)
def test_write_cameras_any_model(synthetic_database, model, params):
    path = synthetic_database.database_path
    write_cameras(path, {1: (model, params)}, prior_focal_length=False, backup=False)
    model_id, stored, w, h, prior = raw_cameras(path)[1]
    assert model_id == pycolmap.CameraModelId.__members__[model].value and stored == params and prior == 0
    assert (w, h) == synthetic_database.image_size
    assert read_cameras(path)[1] == (model, params, w, h, False)
    with pycolmap.Database.open(str(path)) as db:
        cam = db.read_camera(1)
    assert cam.model_name == model and list(cam.params) == params


def test_mode_owner_and_inode_preserved(db312):
    os.chmod(db312, 0o640)
    if os.geteuid() == 0:
        os.chown(db312, 12345, 23456)
    st = db312.stat()
    backup = write_intrinsics(db312, {1: K1})
    after = db312.stat()
    assert (after.st_mode, after.st_uid, after.st_gid, after.st_ino) == (st.st_mode, st.st_uid, st.st_gid, st.st_ino)
    b = backup.stat()
    assert (b.st_mode, b.st_uid, b.st_gid) == (st.st_mode, st.st_uid, st.st_gid)
    # a second write (new K, backup kept) keeps them too
    write_intrinsics(db312, {1: K1 * [[1.01], [1.0], [1.0]]})
    after = db312.stat()
    assert (after.st_mode, after.st_uid, after.st_gid, after.st_ino) == (st.st_mode, st.st_uid, st.st_gid, st.st_ino)


def test_rollback_journal_database(tmp_path):
    path = make_colmap312_database(tmp_path / "delete.db", journal_mode="DELETE")
    before = schema(path)
    assert before["journal_mode"] == "delete"
    write_intrinsics(path, {1: K1})
    assert schema(path) == before and raw_cameras(path)[1][1] == _pinhole(K1)
    assert listing(tmp_path) == ["delete.db", "delete.db" + BACKUP_SUFFIX]


# ------------------------------------------------------------------------------------------ round trip


def test_write_intrinsics_round_trip(synthetic_database_multi):
    s = synthetic_database_multi
    path = s.database_path
    original = database_fingerprint(path)
    backup = write_intrinsics(path, {1: s.K[1]})
    assert backup == path.with_name(path.name + BACKUP_SUFFIX) and backup.is_file()
    assert database_fingerprint(backup) == original
    assert listing(path.parent) == sorted([path.name, backup.name])
    cams = read_cameras(path)
    assert cams[1][0] == "PINHOLE" and cams[1][1] == _pinhole(s.K[1]) and cams[1][4] is True
    assert cams[2][0] == "SIMPLE_RADIAL"  # untouched

    # idempotent: same K again leaves the file byte-identical and the backup untouched
    after_first = database_fingerprint(path)
    assert write_intrinsics(path, {1: s.K[1]}) == backup
    assert database_fingerprint(path) == after_first
    assert database_fingerprint(backup) == original

    # a second calibration keeps the true original in the backup
    write_intrinsics(path, {1: s.K[1] * [[1.01], [1.0], [1.0]], 2: s.K[2]})
    assert database_fingerprint(backup) == original
    cams = read_cameras(path)
    assert cams[1][0] == cams[2][0] == "PINHOLE" and cams[1][4] and cams[2][4]
    np.testing.assert_allclose(cams[2][1], _pinhole(s.K[2]))

    # the backup is a working database
    shutil.copyfile(backup, path.parent / "restored.db")
    assert integrity_ok(path.parent / "restored.db")
    assert read_database(path.parent / "restored.db").cameras[1].model_name == "SIMPLE_RADIAL"


def test_write_without_backup(synthetic_database):
    path = synthetic_database.database_path
    assert write_intrinsics(path, {1: synthetic_database.K[1]}, backup=False) is None
    assert not os.path.exists(str(path) + BACKUP_SUFFIX)
    assert read_cameras(path)[1][0] == "PINHOLE"


def test_write_through_symlink_keeps_link(synthetic_database, tmp_path):
    link = tmp_path / "link.db"
    link.symlink_to(synthetic_database.database_path)
    original = database_fingerprint(synthetic_database.database_path)
    backup = write_intrinsics(link, {1: synthetic_database.K[1]})
    assert link.is_symlink()
    assert read_cameras(synthetic_database.database_path)[1][0] == "PINHOLE"
    assert backup == tmp_path / ("link.db" + BACKUP_SUFFIX) and database_fingerprint(backup) == original


def test_skew_is_dropped_silently_and_reported_by_skew_dropped(synthetic_database):
    K = synthetic_database.K[1].copy()
    K[0, 1] = 5.0
    assert skew_dropped(K)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_intrinsics(synthetic_database.database_path, {1: K})
    model, params, *_, prior = read_cameras(synthetic_database.database_path)[1]
    assert model == "PINHOLE" and prior and params == _pinhole(K)
    K[0, 1] = 1e-4 * K[0, 0]
    assert not skew_dropped(K)
    assert not skew_dropped(2.0 * K)  # scale-free


# ------------------------------------------------------------------------------------------ locks, WAL

_HOLD_LOCK = textwrap.dedent(
    """
    import sqlite3, sys
    conn = sqlite3.connect(sys.argv[1], isolation_level=None)
    conn.execute(sys.argv[2])
    if len(sys.argv) > 3:
        conn.execute(sys.argv[3]).fetchall()
    print("locked", flush=True)
    sys.stdin.read()
    conn.execute("ROLLBACK")
    """
)


def _hold_lock(path, begin, statement=None):
    args = [sys.executable, "-c", _HOLD_LOCK, str(path), begin] + ([statement] if statement else [])
    proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _release(proc):
    proc.stdin.close()
    assert proc.wait(timeout=30) == 0


@pytest.mark.parametrize("journal_mode,begin", [("WAL", "BEGIN IMMEDIATE"), ("WAL", "BEGIN EXCLUSIVE"),
                                                ("DELETE", "BEGIN IMMEDIATE"), ("DELETE", "BEGIN EXCLUSIVE")])
def test_lock_held_by_another_program(tmp_path, journal_mode, begin):
    path = make_colmap312_database(tmp_path / "locked.db", journal_mode=journal_mode)
    before = database_fingerprint(path)
    proc = _hold_lock(path, begin)
    try:
        for call in (lambda: write_intrinsics(path, {1: K1}), lambda: check_database_usable(path)):
            with pytest.raises(ScrewcalError) as excinfo:
                call()
            _assert_one_line_error(
                excinfo, f"database {path} is in use by another program (SQLite lock held): close it and retry"
            )
        assert database_fingerprint(path) == before
        assert not os.path.exists(str(path) + BACKUP_SUFFIX)
    finally:
        _release(proc)
    assert database_fingerprint(path) == before
    write_intrinsics(path, {1: K1})  # once released it works
    assert raw_cameras(path)[1][1] == _pinhole(K1)


def test_lock_held_in_this_process(synthetic_database):
    path = synthetic_database.database_path
    before = database_fingerprint(path)
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    try:
        with pytest.raises(ScrewcalError) as excinfo:
            write_intrinsics(path, {1: synthetic_database.K[1]})
        _assert_one_line_error(excinfo, "in use by another program (SQLite lock held)")
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert database_fingerprint(path) == before


def test_wal_reader_does_not_block(synthetic_database):
    """A reader (COLMAP's GUI browsing the database) holds no write lock: the write goes through."""
    path = synthetic_database.database_path
    proc = _hold_lock(path, "BEGIN", "SELECT * FROM cameras")
    try:
        write_intrinsics(path, {1: synthetic_database.K[1]})
    finally:
        _release(proc)
    assert read_cameras(path)[1][0] == "PINHOLE"


def test_reader_in_rollback_mode_blocks_commit(tmp_path):
    """Rollback journal: a reader's SHARED lock stops the commit; the transaction is rolled back."""
    path = make_colmap312_database(tmp_path / "delete.db", journal_mode="DELETE")
    before = database_fingerprint(path)
    proc = _hold_lock(path, "BEGIN", "SELECT * FROM cameras")
    try:
        with pytest.raises(ScrewcalError) as excinfo:
            write_intrinsics(path, {1: K1})
        _assert_one_line_error(excinfo, "in use by another program (SQLite lock held)")
    finally:
        _release(proc)
    assert database_fingerprint(path) == before
    assert set(listing(tmp_path)) <= {"delete.db", "delete.db" + BACKUP_SUFFIX}
    # a backup made before the failed commit is the original
    backup = Path(str(path) + BACKUP_SUFFIX)
    if backup.exists():
        assert database_fingerprint(backup) == before


_DIE_WITH_WAL = textwrap.dedent(
    """
    import os, sqlite3, sys
    conn = sqlite3.connect(sys.argv[1], isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA wal_autocheckpoint=0")
    conn.execute("UPDATE images SET name = 'renamed.jpg' WHERE image_id = 1")  # committed, only in the -wal
    os._exit(0)  # killed: no checkpoint, the -wal stays
    """
)


def _leave_stale_wal(path):
    subprocess.run([sys.executable, "-c", _DIE_WITH_WAL, str(path)], check=True)
    wal = Path(str(path) + "-wal")
    assert wal.is_file() and wal.stat().st_size > 0


def _image_name(path, image_id=1):
    conn = sqlite3.connect(path)
    try:
        return conn.execute("SELECT name FROM images WHERE image_id = ?", (image_id,)).fetchone()[0]
    finally:
        conn.close()


def test_stale_wal_is_recovered_by_check(db312):
    _leave_stale_wal(db312)
    status = check_database_usable(db312)
    assert status.recovered_wal and status.user_version == 3900 and status.generation == "3.x"
    wal = Path(str(db312) + "-wal")
    assert not wal.exists() or wal.stat().st_size == 0
    # the committed change is in the database file itself now: a plain copy has it
    shutil.copyfile(db312, db312.parent / "copy.db")
    assert _image_name(db312.parent / "copy.db") == "renamed.jpg"
    assert schema(db312)["user_version"] == 3900


def test_stale_wal_is_recovered_before_write_and_backup(db312):
    _leave_stale_wal(db312)
    backup = write_intrinsics(db312, {1: K1})
    assert set(listing(db312.parent)) <= {"database.db", backup.name, "database.db-shm", "database.db-wal"}
    wal = Path(str(db312) + "-wal")
    assert not wal.exists() or wal.stat().st_size == 0
    restored = db312.parent / "restored.db"
    shutil.copyfile(backup, restored)  # plain copy, without any -wal
    assert integrity_ok(restored) and _image_name(restored) == "renamed.jpg"
    assert raw_cameras(restored)[1][0] == 2 and raw_cameras(db312)[1][1] == _pinhole(K1)


def test_check_database_usable(db312, synthetic_database, tmp_path):
    st = check_database_usable(db312, for_writing=True)
    assert (st.user_version, st.generation, st.journal_mode, st.recovered_wal) == (3900, "3.x", "wal", False)
    st = check_database_usable(synthetic_database.database_path)
    assert st.generation == "4.x" and st.user_version >= 4_000_000
    before = database_fingerprint(db312)
    check_database_usable(db312)
    assert database_fingerprint(db312) == before and listing(db312.parent) == ["database.db"]
    with pytest.raises(ScrewcalError) as excinfo:
        check_database_usable(tmp_path / "nope.db")
    _assert_one_line_error(excinfo, "database not found")
    assert not (tmp_path / "nope.db").exists()
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE x (a)").connection.close()
    with pytest.raises(ScrewcalError) as excinfo:
        check_database_usable(other)
    _assert_one_line_error(excinfo, "not a COLMAP database", "no cameras table")


# ------------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "cameras,fragments",
    [
        ({1: K1, 42: K1}, ["no camera with id 42"]),
        ({1: np.full((3, 3), np.nan)}, ["camera 1", "finite"]),
        ({1: np.array([[np.inf, 0, 320], [0, 800, 240], [0, 0, 1]])}, ["camera 1", "finite"]),
        ({1: np.array([[800.0, 0, 320], [5.0, 800, 240], [0, 0, 1]])}, ["camera 1", "upper triangular"]),
        ({1: np.array([[-800.0, 0, 320], [0, 800, 240], [0, 0, 1]])}, ["camera 1", "non-positive"]),
        ({1: np.eye(2)}, ["camera 1", "3x3"]),
        ({}, ["no intrinsics"]),
    ],
)
def test_write_intrinsics_bad_input_changes_nothing(db312, cameras, fragments):
    before, files = database_fingerprint(db312), listing(db312.parent)
    with pytest.raises(ScrewcalError) as excinfo:
        write_intrinsics(db312, cameras)
    _assert_one_line_error(excinfo, *fragments)
    assert database_fingerprint(db312) == before and listing(db312.parent) == files


@pytest.mark.parametrize(
    "cameras,fragments",
    [
        ({1: ("PINHOLE", [700.0, 320.0, 240.0])}, ["camera 1", "PINHOLE takes 4 parameters (fx, fy, cx, cy), got 3"]),
        ({1: ("OPENCV", [700.0] * 4)}, ["camera 1", "OPENCV takes 8 parameters", "got 4"]),
        ({1: ("PINHOLE", [[700.0, 700.0], [320.0, 240.0]])}, ["camera 1", "takes 4 parameters"]),
        ({1: ("FISHEYE_PRO", [700.0])}, ["camera 1", "unknown COLMAP camera model 'FISHEYE_PRO'", "PINHOLE"]),
        ({1: ("INVALID", [])}, ["unknown COLMAP camera model 'INVALID'"]),
        ({1: ("PINHOLE", [700.0, np.nan, 320.0, 240.0])}, ["camera 1", "not all finite"]),
        ({1: ("PINHOLE", [700.0, "x", 320.0, 240.0])}, ["camera 1", "not numbers"]),
        ({1: ("SIMPLE_PINHOLE", [0.0, 320.0, 240.0])}, ["camera 1", "focal length f = 0 is not positive"]),
        ({7: ("PINHOLE", [700.0, 700.0, 320.0, 240.0])}, ["no camera with id 7"]),
        ({0: ("PINHOLE", [700.0, 700.0, 320.0, 240.0])}, ["camera id 0 is not a positive integer"]),
        ({1: "PINHOLE"}, ["camera 1", "expected (model_name, params)"]),
        ({}, ["no cameras to write"]),
    ],
)
def test_write_cameras_bad_input_changes_nothing(db312, cameras, fragments):
    before, files = database_fingerprint(db312), listing(db312.parent)
    with pytest.raises(ScrewcalError) as excinfo:
        write_cameras(db312, cameras)
    _assert_one_line_error(excinfo, *fragments)
    assert database_fingerprint(db312) == before and listing(db312.parent) == files


@pytest.mark.parametrize("content", ["random", "text", "header", "empty", "other_sqlite"])
def test_not_a_colmap_database(tmp_path, content):
    path = tmp_path / "bad.db"
    rng = np.random.default_rng(7)
    if content == "random":
        path.write_bytes(rng.integers(0, 256, 8192, dtype=np.uint8).tobytes())
    elif content == "text":
        path.write_bytes(b"this is not a database\n" * 50)
    elif content == "header":  # SQLite magic followed by garbage
        path.write_bytes(b"SQLite format 3\x00" + rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif content == "empty":
        path.write_bytes(b"")
    else:
        conn = sqlite3.connect(path)
        conn.execute("CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY, model INTEGER)")
        conn.execute("INSERT INTO cameras VALUES (1, 1)")
        conn.commit()
        conn.close()
    before = database_fingerprint(path)
    for call in (lambda: write_intrinsics(path, {1: K1}), lambda: check_database_usable(path)):
        with pytest.raises(ScrewcalError) as excinfo:
            call()
        _assert_one_line_error(excinfo, str(path))
        assert "COLMAP database" in str(excinfo.value)
    assert database_fingerprint(path) == before
    assert listing(tmp_path) == ["bad.db"]


def test_missing_database(tmp_path):
    path = tmp_path / "nope.db"
    with pytest.raises(ScrewcalError) as excinfo:
        write_intrinsics(path, {1: np.eye(3)})
    _assert_one_line_error(excinfo, "database not found")
    assert not path.exists()
    (tmp_path / "dir.db").mkdir()
    with pytest.raises(ScrewcalError) as excinfo:
        write_cameras(tmp_path / "dir.db", {1: ("PINHOLE", [1.0, 1.0, 0.0, 0.0])})
    _assert_one_line_error(excinfo, "not a regular file")


def test_unwritable_directory(synthetic_database, monkeypatch):
    path = synthetic_database.database_path
    before = database_fingerprint(path)
    files = listing(path.parent)
    real_access = os.access
    monkeypatch.setattr(
        database_write.os, "access",
        lambda p, mode, **kw: False if str(p) == str(path.parent) else real_access(p, mode, **kw),
    )
    with pytest.raises(ScrewcalError) as excinfo:
        write_intrinsics(path, {1: synthetic_database.K[1]})
    _assert_one_line_error(excinfo, "cannot write to directory")
    assert database_fingerprint(path) == before
    assert listing(path.parent) == files


def test_unwritable_directory_real_permissions(synthetic_database):
    if os.geteuid() == 0:
        pytest.skip("running as root: directory permissions are not enforced")
    path = synthetic_database.database_path
    before = database_fingerprint(path)
    os.chmod(path.parent, 0o555)
    try:
        with pytest.raises(ScrewcalError) as excinfo:
            write_intrinsics(path, {1: synthetic_database.K[1]})
    finally:
        os.chmod(path.parent, 0o755)
    _assert_one_line_error(excinfo, "cannot write to directory")
    assert database_fingerprint(path) == before


# ------------------------------------------------------------------------------------------ interruption


def _partial_update(exc):
    """_update_rows replacement: update the first camera (inside the transaction), then fail."""
    real = database_write._update_rows

    def update(conn, rows):
        real(conn, rows[:1])
        raise exc

    return update


@pytest.mark.parametrize("exc", [KeyboardInterrupt, ScrewcalError("boom"), sqlite3.OperationalError("disk I/O error")])
def test_failed_transaction_leaves_original(synthetic_database_multi, monkeypatch, exc):
    s = synthetic_database_multi
    path = s.database_path
    before = database_fingerprint(path)
    monkeypatch.setattr(database_write, "_update_rows", _partial_update(exc))
    with pytest.raises((KeyboardInterrupt, ScrewcalError)):
        write_intrinsics(path, {1: s.K[1], 2: s.K[2]})
    monkeypatch.undo()
    assert database_fingerprint(path) == before  # neither camera changed: no mix
    assert set(listing(path.parent)) <= {path.name, path.name + BACKUP_SUFFIX}
    # and a later run succeeds, with the backup holding the original
    write_intrinsics(path, {1: s.K[1], 2: s.K[2]})
    assert database_fingerprint(str(path) + BACKUP_SUFFIX) == before
    assert [read_cameras(path)[c][0] for c in (1, 2)] == ["PINHOLE", "PINHOLE"]


def test_interrupted_backup_leaves_no_partial_file(synthetic_database, monkeypatch):
    path = synthetic_database.database_path
    before = database_fingerprint(path)

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(database_write.shutil, "copyfileobj", boom)
    with pytest.raises(KeyboardInterrupt):
        write_intrinsics(path, {1: synthetic_database.K[1]})
    monkeypatch.undo()
    assert database_fingerprint(path) == before
    assert listing(path.parent) == [path.name]
    write_intrinsics(path, {1: synthetic_database.K[1]})
    assert database_fingerprint(str(path) + BACKUP_SUFFIX) == before


_KILLED_MID_TRANSACTION = textwrap.dedent(
    """
    import os, sys
    import numpy as np
    from colmap_screwcal import database_write
    real = database_write._update_rows
    def update(conn, rows):
        real(conn, rows[:1])
        os._exit(9)  # killed between the two UPDATEs, before COMMIT
    database_write._update_rows = update
    K = np.array([[900.0, 0, 331], [0, 870, 236], [0, 0, 1]])
    database_write.write_intrinsics(sys.argv[1], {1: K, 2: K}, backup=False)
    """
)


@pytest.mark.parametrize("journal_mode", ["WAL", "DELETE"])
def test_killed_mid_transaction_leaves_original(tmp_path, journal_mode):
    path = make_colmap312_database(tmp_path / "killed.db", journal_mode=journal_mode)
    cams_before, before = raw_cameras(path), database_fingerprint(path)
    proc = subprocess.run([sys.executable, "-c", _KILLED_MID_TRANSACTION, str(path)], cwd=PROJECT_ROOT)
    assert proc.returncode == 9
    assert database_fingerprint(path) == before  # the database file itself was not written
    check_database_usable(path)  # recovers whatever journal the killed process left
    assert raw_cameras(path) == cams_before and integrity_ok(path)
    # a rollback journal that was never made hot (killed before COMMIT) is ignored by SQLite and deleted
    # by the next write transaction
    assert set(listing(tmp_path)) <= {"killed.db", "killed.db-journal"}
    write_intrinsics(path, {1: K1, 2: K1})
    assert [raw_cameras(path)[c][0] for c in (1, 2)] == [1, 1]
    assert listing(tmp_path) == ["killed.db", "killed.db" + BACKUP_SUFFIX]
    assert database_fingerprint(str(path) + BACKUP_SUFFIX) == before


# ------------------------------------------------------------------------------------------ packaging


def test_pycolmap_is_an_extra_not_a_hard_dependency():
    """pycolmap-cuda12 users keep their build: the base install must not pull in the CPU pycolmap."""
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["project"]
    names = [d.split(";")[0].split("[")[0].split("=")[0].split("<")[0].split(">")[0].strip().lower()
             for d in project["dependencies"]]
    assert "pycolmap" not in names and "pycolmap-cuda12" not in names
    extras = project["optional-dependencies"]
    assert any(d.startswith("pycolmap>=4") for d in extras["cpu"])
    assert any(d.startswith("pycolmap-cuda12>=4") for d in extras["cuda12"])
