"""Writing calibrated cameras back into a COLMAP database, leaving it usable by the COLMAP that made it.

Design (issue 11). pycolmap's ``Database.open`` migrates a database to its own schema generation
(pycolmap 4.x turns a COLMAP 3.x database, ``PRAGMA user_version`` 3900, into a 4.x one that COLMAP
3.12, GLOMAP 1.4 and pycolmap 3.13 can no longer open), so nothing here opens the user's database with
pycolmap. The ``cameras`` table is the same in every generation::

    camera_id INTEGER PRIMARY KEY, model INTEGER, width INTEGER, height INTEGER,
    params BLOB (float64 little-endian), prior_focal_length INTEGER

and :func:`write_cameras` updates, with Python's ``sqlite3``, only the columns ``model``, ``params``
and ``prior_focal_length`` of the requested rows, in ONE transaction, in place:

* atomicity: the update is a single SQLite transaction, made atomic by SQLite's own journal (rollback
  journal or WAL, whichever the database uses; COLMAP uses WAL). An interruption (exception, Ctrl-C,
  kill, power loss with ``synchronous=FULL``) leaves the old or the new cameras, never a mix; an
  interrupted transaction is rolled back the next time any SQLite program opens the file. There is no
  temporary copy and no ``os.replace``, so the schema, ``user_version``, every other table, the file's
  inode, mode, owner and group and any hard or symbolic links stay as they were.
* concurrency: the write lock is taken with ``BEGIN IMMEDIATE`` and a short busy timeout
  (:data:`LOCK_TIMEOUT`). A program in the middle of a write (COLMAP extracting or matching) holds it:
  the result is the one-line ScrewcalError "database X is in use by another program (SQLite lock held):
  close it and retry", and the file is not touched. A program that merely has the database open
  without a transaction cannot be seen by any lock test; SQLite keeps both consistent, but a COLMAP GUI
  that has its own copy of the cameras in memory may later write them back: close it first.
* a stale ``-wal`` (left by a program that was killed) is recovered by SQLite itself: it is
  checkpointed into the database file (what COLMAP would do when it next opens it) before anything
  else; if that is impossible the error says what to do.
* backup: with ``backup=True`` the database, checkpointed and under the write lock (so nobody can change
  it meanwhile), is copied byte for byte to ``<database>.screwcal-backup``, with the original's mode
  (and owner and group where permitted), unless that file already exists (re-runs keep the true
  original). Restoring is ``cp db.db.screwcal-backup db.db``.
* no-op: when the rows already hold exactly these values nothing is written and the file stays
  byte-identical.

:func:`write_intrinsics` is the thin PINHOLE wrapper the pipeline uses; :func:`check_database_usable`
is the pre-flight check the pipeline calls before reading.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import sqlite3
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np
import pycolmap

from .colmap_io import BACKUP_SUFFIX, _check_exists, _one_line
from .errors import ScrewcalError

__all__ = [
    "BACKUP_SUFFIX",
    "DatabaseStatus",
    "LOCK_TIMEOUT",
    "SKEW_TOLERANCE",
    "camera_model_num_params",
    "check_database_usable",
    "read_cameras",
    "skew_dropped",
    "write_cameras",
    "write_intrinsics",
]

log = logging.getLogger(__name__)

#: Seconds to wait for another program's SQLite lock before reporting the database as in use.
LOCK_TIMEOUT = 1.0

#: |skew| above SKEW_TOLERANCE·fx is not negligible (PINHOLE cannot store it: see :func:`skew_dropped`).
SKEW_TOLERANCE = 1e-3

#: ``PRAGMA user_version`` below this: a COLMAP 3.x database (3.12 writes 3900; pycolmap 4.2.1 writes
#: 4020100).
_FIRST_4X_USER_VERSION = 4_000_000

#: Largest camera model id COLMAP 3.12 knows (RAD_TAN_THIN_PRISM_FISHEYE); SIMPLE_DIVISION (12) and
#: later came with 4.x. A 3.x database holding a newer id could not be read by the COLMAP that made it.
_MAX_3X_MODEL_ID = 11

_CAMERAS_COLUMNS = ("camera_id", "model", "width", "height", "params", "prior_focal_length")


# ----------------------------------------------------------------------------------------------------
# camera models


def camera_model_num_params(model_name: str) -> int:
    """Number of parameters of a COLMAP camera model (ScrewcalError for an unknown name)."""
    return len(_model_info(str(model_name), None)[1])


def _model_info(model_name: str, camera_id: int | None) -> tuple[int, list[str]]:
    """(model id, parameter names) from pycolmap; one-line ScrewcalError for an unknown model."""
    who = f"camera {camera_id}: " if camera_id is not None else ""
    members = pycolmap.CameraModelId.__members__
    if not isinstance(model_name, str) or model_name not in members or members[model_name].value < 0:
        known = ", ".join(n for n, m in members.items() if m.value >= 0)
        raise ScrewcalError(f"{who}unknown COLMAP camera model {model_name!r} (known: {known})")
    cam = pycolmap.Camera.create_from_model_name(1, model_name, 1.0, 1, 1)
    names = [s.strip() for s in str(cam.params_info).split(",")]
    if len(names) != len(cam.params):  # params_info is informative only; the count is what matters
        names = [f"p{i}" for i in range(len(cam.params))]
    return int(members[model_name].value), names


def _encode_params(params: Sequence[float]) -> bytes:
    """COLMAP's params BLOB: the doubles in little-endian order."""
    return np.asarray(params, dtype="<f8").tobytes()


def _decode_params(blob) -> list[float]:
    return [] if blob is None else np.frombuffer(bytes(blob), dtype="<f8").tolist()


@dataclass(frozen=True)
class _Row:
    camera_id: int
    model_id: int
    model_name: str
    params: bytes
    prior: int


def _validate_camera(camera_id, spec) -> _Row:
    try:
        cid = int(camera_id)
    except (TypeError, ValueError):
        raise ScrewcalError(f"camera id {camera_id!r} is not an integer") from None
    if cid != camera_id or cid < 1:
        raise ScrewcalError(f"camera id {camera_id!r} is not a positive integer")
    try:
        model_name, params = spec
    except (TypeError, ValueError):
        raise ScrewcalError(f"camera {cid}: expected (model_name, params), got {type(spec).__name__}") from None
    model_id, names = _model_info(model_name, cid)
    try:
        values = np.array(params, dtype=float)
    except (TypeError, ValueError):
        raise ScrewcalError(f"camera {cid}: {model_name} parameters are not numbers") from None
    if values.ndim != 1 or len(values) != len(names):
        got = values.size if values.ndim <= 1 else f"an array of shape {values.shape}"
        raise ScrewcalError(
            f"camera {cid}: model {model_name} takes {len(names)} parameters ({', '.join(names)}), got {got}"
        )
    if not np.all(np.isfinite(values)):
        raise ScrewcalError(f"camera {cid}: {model_name} parameters are not all finite ({values.tolist()})")
    for name, v in zip(names, values):
        if name in ("f", "fx", "fy") and not v > 0:
            raise ScrewcalError(f"camera {cid}: {model_name} focal length {name} = {v:g} is not positive")
    return _Row(cid, model_id, model_name, _encode_params(values), 0)


def _validate_K(camera_id: int, K) -> np.ndarray:
    try:
        K = np.array(K, dtype=float)
    except (TypeError, ValueError):
        raise ScrewcalError(f"K for camera {camera_id} is not a numeric 3x3 matrix") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ScrewcalError(f"K for camera {camera_id} is not a finite 3x3 matrix")
    if K[2, 2] == 0 or abs(K[1, 0]) + abs(K[2, 0]) + abs(K[2, 1]) > 1e-12 * abs(K[2, 2]):
        raise ScrewcalError(f"K for camera {camera_id} is not upper triangular with K[2,2] != 0")
    K = K / K[2, 2]
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ScrewcalError(f"K for camera {camera_id} has non-positive focal lengths ({K[0, 0]:g}, {K[1, 1]:g})")
    return K


def skew_dropped(K) -> bool:
    """True when writing K as PINHOLE drops a non-negligible skew (|K[0,1]| > SKEW_TOLERANCE·fx)."""
    K = np.asarray(K, dtype=float)
    K = K / K[2, 2]
    return bool(abs(K[0, 1]) > SKEW_TOLERANCE * abs(K[0, 0]))


# ----------------------------------------------------------------------------------------------------
# opening, locking, recovering


@dataclass(frozen=True)
class DatabaseStatus:
    """What :func:`check_database_usable` found.

    ``user_version`` (``PRAGMA user_version``: 3900 for COLMAP 3.12, 4020100 for pycolmap 4.2.1),
    ``generation`` ("3.x" or "4.x", from it), ``journal_mode`` ("wal" for databases COLMAP wrote),
    ``recovered_wal`` (True when a stale ``-wal`` was checkpointed into the database file).
    """

    path: Path
    user_version: int
    generation: str
    journal_mode: str
    recovered_wal: bool


def _in_use(path: Path) -> ScrewcalError:
    return ScrewcalError(f"database {path} is in use by another program (SQLite lock held): close it and retry")


def _is_lock_error(exc: BaseException) -> bool:
    text = str(exc).lower()
    return "locked" in text or "busy" in text


def _wal_path(path: Path) -> Path:
    return Path(str(path) + "-wal")


def _has_wal_content(path: Path) -> bool:
    wal = _wal_path(path)
    try:
        return wal.is_file() and wal.stat().st_size > 0
    except OSError:
        return False


@contextlib.contextmanager
def _connect(path: Path, shown: Path, *, writable: bool) -> Iterator[sqlite3.Connection]:
    """sqlite3 connection to an existing file (never creates one), autocommit, short busy timeout."""
    uri = path.absolute().as_uri() + ("?mode=rw" if writable else "?mode=ro")
    try:
        conn = sqlite3.connect(uri, uri=True, timeout=LOCK_TIMEOUT, isolation_level=None)
    except sqlite3.Error as exc:
        raise ScrewcalError(f"not a readable COLMAP database: {shown} ({_one_line(exc)})") from None
    try:
        yield conn
    finally:
        conn.close()


def _inspect(conn: sqlite3.Connection, shown: Path) -> tuple[int, str]:
    """(user_version, journal_mode) of a COLMAP database; one-line ScrewcalError otherwise."""
    try:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        user_version = int(conn.execute("PRAGMA user_version").fetchone()[0])
        journal_mode = str(conn.execute("PRAGMA journal_mode").fetchone()[0]).lower()
        columns = [r[1] for r in conn.execute("PRAGMA table_info(cameras)")] if "cameras" in tables else []
    except sqlite3.Error as exc:
        if _is_lock_error(exc):
            raise _in_use(shown) from None
        raise ScrewcalError(f"not a readable COLMAP database: {shown} ({_one_line(exc)})") from None
    if "cameras" not in tables:
        raise ScrewcalError(f"not a COLMAP database: {shown} (it has no cameras table)")
    missing = [c for c in _CAMERAS_COLUMNS if c not in columns]
    if missing:
        raise ScrewcalError(f"not a COLMAP database: {shown} (its cameras table has no column {missing[0]})")
    return user_version, journal_mode


def _recover_wal(conn: sqlite3.Connection, path: Path, shown: Path) -> bool:
    """Checkpoint a non-empty -wal into the database file; True when there was one."""
    if not _has_wal_content(path):
        return False
    try:
        busy, _, _ = conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
    except sqlite3.Error as exc:
        if _is_lock_error(exc):
            raise _in_use(shown) from None
        raise _unrecovered_wal(shown, exc) from None
    if busy:
        raise _in_use(shown)
    log.info("recovered the write-ahead log %s into %s", _wal_path(path).name, shown)
    return True


def _unrecovered_wal(shown: Path, exc: BaseException | str) -> ScrewcalError:
    return ScrewcalError(
        f"database {shown} has a write-ahead log {_wal_path(shown).name} that could not be recovered "
        f"({exc if isinstance(exc, str) else _one_line(exc)}): open and close it once with COLMAP, "
        f"or run sqlite3 {shown} 'PRAGMA wal_checkpoint(TRUNCATE)', with write access, then retry"
    )


def _begin_immediate(conn: sqlite3.Connection, shown: Path) -> None:
    try:
        conn.execute("BEGIN IMMEDIATE")
    except sqlite3.Error as exc:
        if _is_lock_error(exc):
            raise _in_use(shown) from None
        if "readonly" in str(exc).lower().replace("-", "").replace(" ", ""):
            raise ScrewcalError(f"cannot update database {shown}: {_one_line(exc)}") from None
        raise ScrewcalError(f"not a readable COLMAP database: {shown} ({_one_line(exc)})") from None


def _check_directory(directory: Path) -> None:
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ScrewcalError(f"cannot write to directory {directory}: permission denied")


def _generation(user_version: int) -> str:
    return "4.x" if user_version >= _FIRST_4X_USER_VERSION else "3.x"


def check_database_usable(database_path: str | os.PathLike, *, for_writing: bool = False) -> DatabaseStatus:
    """Pre-flight check before reading (and, with ``for_writing``, before writing back) a COLMAP database.

    The file must exist and be a SQLite database with a COLMAP ``cameras`` table, and no other program
    may hold its SQLite write lock (tested with ``BEGIN IMMEDIATE`` and :data:`LOCK_TIMEOUT`, then rolled
    back: nothing is written). A stale non-empty ``-wal`` is checkpointed into the database file, which
    needs write access to the file and its directory; without it the error says what to do. With
    ``for_writing`` the file and its directory must be writable too. Raises a one-line ScrewcalError;
    returns a :class:`DatabaseStatus`. The schema is never changed.
    """
    shown = Path(database_path)
    _check_exists(shown)
    target = shown.resolve()
    wal = _has_wal_content(target)
    writable = os.access(target, os.W_OK) and os.access(target.parent, os.W_OK | os.X_OK)
    if for_writing:
        _check_directory(target.parent)
    if wal and not writable:
        raise _unrecovered_wal(shown, "no write access")
    with _connect(target, shown, writable=writable or for_writing) as conn:
        user_version, journal_mode = _inspect(conn, shown)
        recovered = _recover_wal(conn, target, shown) if writable else False
        if writable or for_writing:
            _begin_immediate(conn, shown)
            conn.execute("ROLLBACK")
        else:
            # read-only access: a reader can at least see whether a writer holds an exclusive lock
            try:
                conn.execute("BEGIN")
                conn.execute("SELECT count(*) FROM cameras").fetchone()
                conn.execute("ROLLBACK")
            except sqlite3.Error as exc:
                if _is_lock_error(exc):
                    raise _in_use(shown) from None
                raise ScrewcalError(f"not a readable COLMAP database: {shown} ({_one_line(exc)})") from None
    return DatabaseStatus(shown, user_version, _generation(user_version), journal_mode, recovered)


# ----------------------------------------------------------------------------------------------------
# backup


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _make_backup(target: Path, backup_path: Path) -> bool:
    """Byte copy of ``target`` to ``backup_path`` with target's mode (owner/group where permitted).

    Called under the write lock with the WAL checkpointed, so the file is complete and nobody changes it
    meanwhile. Never overwrites an existing backup (the link fails instead); True when one was made.
    """
    if backup_path.exists():
        return False
    st = target.stat()
    fd, name = tempfile.mkstemp(prefix=f".{backup_path.name}-", suffix=".tmp", dir=backup_path.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as out, open(target, "rb") as inp:
            shutil.copyfileobj(inp, out, 1 << 20)
            out.flush()
            os.fchmod(out.fileno(), stat.S_IMODE(st.st_mode))
            if hasattr(os, "fchown") and (st.st_uid, st.st_gid) != (os.getuid(), os.getgid()):
                with contextlib.suppress(OSError):  # only root may give a file away
                    os.fchown(out.fileno(), st.st_uid, st.st_gid)
            os.fsync(out.fileno())
        try:
            os.link(tmp, backup_path)  # atomic, and fails if a backup appeared meanwhile
        except FileExistsError:
            return False
        except OSError:  # no hard links on this file system
            if backup_path.exists():
                return False
            os.replace(tmp, backup_path)
        _fsync_dir(backup_path.parent)
        return True
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


# ----------------------------------------------------------------------------------------------------
# writing


def _update_rows(conn: sqlite3.Connection, rows: Sequence[_Row]) -> None:
    """The UPDATE statements (inside the caller's transaction); one row each or ScrewcalError."""
    for r in rows:
        cur = conn.execute(
            "UPDATE cameras SET model = ?, params = ?, prior_focal_length = ? WHERE camera_id = ?",
            (r.model_id, r.params, r.prior, r.camera_id),
        )
        if cur.rowcount != 1:
            raise ScrewcalError(f"camera {r.camera_id}: update changed {cur.rowcount} rows instead of 1")


def write_cameras(
    database_path: str | os.PathLike,
    cameras: Mapping[int, tuple[str, Sequence[float]]],
    *,
    prior_focal_length: bool = True,
    backup: bool = True,
) -> Path | None:
    """Set ``model``, ``params`` and ``prior_focal_length`` of the given cameras, in one transaction.

    ``cameras`` maps camera_id → (COLMAP model name, parameters), e.g. ``{1: ("PINHOLE", [fx, fy, cx,
    cy]), 2: ("OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2])}``; any model pycolmap knows is accepted
    (its id from ``pycolmap.CameraModelId``, its parameter count checked against ``pycolmap.Camera``),
    the parameters must be finite and the focal lengths positive. ``prior_focal_length`` is stored as
    1/0 for every camera given; width, height and the other rows and tables are not touched. A COLMAP
    3.x database (user_version < 4000000) refuses models newer than COLMAP 3.12 (SIMPLE_DIVISION and
    later), which the COLMAP that made it could not read. See the module docstring for atomicity,
    locking, WAL recovery and the backup (``<database>.screwcal-backup``, made when ``backup`` and absent).

    Returns the backup's path (None when ``backup=False``). Raises a one-line ScrewcalError, with the
    file unchanged, for a missing or non-COLMAP database, a database in use, an unknown camera id or
    model, a wrong number of parameters, non-finite values or an unwritable directory.
    """
    shown = Path(database_path)
    _check_exists(shown)
    if not cameras:
        raise ScrewcalError("no cameras to write")
    rows = []
    for cid, spec in cameras.items():
        r = _validate_camera(cid, spec)
        rows.append(_Row(r.camera_id, r.model_id, r.model_name, r.params, 1 if prior_focal_length else 0))
    rows.sort(key=lambda r: r.camera_id)

    target = shown.resolve()  # through symlinks: update the real file, keep the link
    backup_path = Path(str(shown) + BACKUP_SUFFIX)
    _check_directory(target.parent)
    if backup and not backup_path.exists():
        _check_directory(backup_path.parent)

    made_backup = False
    with _connect(target, shown, writable=True) as conn:
        user_version, _ = _inspect(conn, shown)
        if user_version < _FIRST_4X_USER_VERSION:
            newer = [r for r in rows if r.model_id > _MAX_3X_MODEL_ID]
            if newer:
                raise ScrewcalError(
                    f"camera {newer[0].camera_id}: model {newer[0].model_name} is unknown to COLMAP 3.x, which made "
                    f"{shown} (user_version {user_version}): choose an older model"
                )
        try:
            conn.execute("PRAGMA synchronous = FULL")  # per connection: durable commit
        except sqlite3.Error:
            pass
        _recover_wal(conn, target, shown)
        _begin_immediate(conn, shown)
        committed = False
        try:
            existing = {
                int(cid): (int(model), bytes(params) if params is not None else None, int(prior))
                for cid, model, params, prior in conn.execute(
                    "SELECT camera_id, model, params, prior_focal_length FROM cameras"
                )
            }
            missing = [r.camera_id for r in rows if r.camera_id not in existing]
            if missing:
                raise ScrewcalError(f"database {shown} has no camera with id {missing[0]}")
            changed = [r for r in rows if existing[r.camera_id] != (r.model_id, r.params, r.prior)]
            if backup:
                if _has_wal_content(target):  # a writer slipped in between checkpoint and lock
                    raise _in_use(shown)
                made_backup = _make_backup(target, backup_path)
            if changed:
                _update_rows(conn, changed)
                conn.execute("COMMIT")
                committed = True
        except sqlite3.Error as exc:
            if _is_lock_error(exc):
                raise _in_use(shown) from None
            raise ScrewcalError(f"cannot update database {shown}: {_one_line(exc)}") from None
        except OSError as exc:
            raise ScrewcalError(f"cannot write backup {backup_path}: {_one_line(exc)}") from None
        finally:
            if not committed:
                with contextlib.suppress(sqlite3.Error):
                    conn.execute("ROLLBACK")
    if made_backup:
        log.info("backup of %s written to %s", shown, backup_path)
    if changed:
        log.info(
            "wrote %d camera(s) to %s: %s",
            len(changed),
            shown,
            ", ".join(f"{r.camera_id} {r.model_name}" for r in changed),
        )
    else:
        log.info("%s already holds these cameras: not modified", shown)
    return backup_path if backup else None


def write_intrinsics(
    database_path: str | os.PathLike, intrinsics: Mapping[int, np.ndarray], *, backup: bool = True
) -> Path | None:
    """Store each K as a PINHOLE camera (fx, fy, cx, cy) with ``prior_focal_length = 1``.

    A thin wrapper of :func:`write_cameras` (same atomicity, locking, backup and no-op behaviour). K must
    be a finite upper-triangular 3x3 matrix with positive focal lengths; it is normalised by K[2,2].
    PINHOLE cannot store skew: it is dropped silently; ask :func:`skew_dropped` beforehand to report it.
    """
    if not intrinsics:
        raise ScrewcalError("no intrinsics to write")
    cams = {}
    for cid, K in intrinsics.items():
        K = _validate_K(cid, K)
        cams[cid] = ("PINHOLE", [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])])
    return write_cameras(database_path, cams, prior_focal_length=True, backup=backup)


def read_cameras(database_path: str | os.PathLike) -> dict[int, tuple[str, list[float], int, int, bool]]:
    """camera_id → (model name, params, width, height, prior_focal_length), read with sqlite3 only."""
    shown = Path(database_path)
    _check_exists(shown)
    names = {int(m.value): n for n, m in pycolmap.CameraModelId.__members__.items()}
    with _connect(shown.resolve(), shown, writable=False) as conn:
        _inspect(conn, shown)
        out = {}
        for cid, model, width, height, params, prior in conn.execute(
            "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras"
        ):
            out[int(cid)] = (names.get(int(model), f"model {model}"), _decode_params(params), int(width),
                             int(height), bool(prior))
    return out

