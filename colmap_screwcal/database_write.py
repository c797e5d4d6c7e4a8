"""Writing calibrated intrinsics back into a COLMAP database.

The original database file is replaced atomically (see :func:`write_intrinsics`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Mapping

import numpy as np
import pycolmap

from .colmap_io import BACKUP_SUFFIX, _check_exists, _one_line, _read_all
from .errors import ScrewcalError

__all__ = ["BACKUP_SUFFIX", "write_intrinsics"]

log = logging.getLogger(__name__)

# ----------------------------------------------------------------------------------------------------
# writing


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


def _copy_to_temp(src: Path, directory: Path, tag: str) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{src.name}.{tag}-", suffix=".tmp", dir=directory)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as out, open(src, "rb") as inp:
            shutil.copyfileobj(inp, out, 1 << 20)
            out.flush()
            os.fsync(out.fileno())
    except BaseException:
        _remove_quietly(tmp)
        raise
    return tmp


def _remove_quietly(path: Path) -> None:
    for p in (path, Path(str(path) + "-wal"), Path(str(path) + "-shm"), Path(str(path) + "-journal")):
        with contextlib.suppress(OSError):
            p.unlink()


def write_intrinsics(
    database_path: str | os.PathLike, intrinsics: Mapping[int, np.ndarray], *, backup: bool = True
) -> Path | None:
    """Store each K as a PINHOLE camera (fx, fy, cx, cy) with ``has_prior_focal_length = True``.

    Safe against interruption: the update is done inside one transaction on a temporary copy in the
    same directory, which then atomically replaces the original (``os.replace``). With ``backup=True`` the
    original is first copied to ``database_path + ".screwcal-backup"`` unless that file already exists
    (so re-runs keep the true original). Skew cannot be stored by PINHOLE: it is dropped, with a warning
    when ``|s| > 1e-3·fx``. When the database already holds exactly these cameras nothing is written
    (re-runs leave the file byte-identical).

    Returns the backup's path (None when ``backup=False``). Raises ScrewcalError, before anything is
    changed, for a missing/unreadable database, an unknown camera id, an invalid K or an unwritable
    directory.
    """
    path = Path(database_path)
    _check_exists(path)
    if not intrinsics:
        raise ScrewcalError("no intrinsics to write")
    Ks: dict[int, np.ndarray] = {}
    for cid, K in intrinsics.items():
        cid = int(cid)
        K = _validate_K(cid, K)
        if abs(K[0, 1]) > 1e-3 * K[0, 0]:
            warnings.warn(
                f"camera {cid}: skew {K[0, 1]:.4g} px is not negligible but COLMAP's PINHOLE model cannot store it;"
                " it is dropped",
                stacklevel=2,
            )
        Ks[cid] = K

    target = path.resolve()  # through symlinks: replace the real file, keep the link
    directory = target.parent
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ScrewcalError(f"cannot write to directory {directory}: permission denied")
    wal = Path(str(path) + "-wal")
    if wal.is_file() and wal.stat().st_size > 0:
        raise ScrewcalError(f"database {path} is open in another program ({wal.name} exists): close it first")
    backup_path = Path(str(path) + BACKUP_SUFFIX)

    try:
        tmp = _copy_to_temp(target, directory, "screwcal")
    except OSError as exc:
        raise ScrewcalError(f"cannot write to directory {directory}: {_one_line(exc)}") from None

    try:
        try:
            db = pycolmap.Database.open(str(tmp))
        except Exception as exc:
            raise ScrewcalError(f"not a readable COLMAP database: {path} ({_one_line(exc)})") from None
        changed = False
        try:
            existing = {int(c.camera_id): c for c in _read_all(db, path, "read_all_cameras")}
            missing = sorted(set(Ks) - set(existing))
            if missing:
                raise ScrewcalError(f"database {path} has no camera with id {missing[0]}")
            new_cams = []
            for cid, K in sorted(Ks.items()):
                cam = existing[cid]
                params = [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]
                same = (
                    cam.model_name == "PINHOLE"
                    and bool(cam.has_prior_focal_length)
                    and list(map(float, cam.params)) == params
                )
                if same:
                    continue
                cam.model = pycolmap.CameraModelId.PINHOLE
                cam.params = params
                cam.has_prior_focal_length = True
                new_cams.append(cam)
            if new_cams:
                with pycolmap.DatabaseTransaction(db):
                    for cam in new_cams:
                        db.update_camera(cam)
                changed = True
        finally:
            db.close()

        if backup and not backup_path.exists():
            bak_tmp = _copy_to_temp(path, directory, "backup")
            try:
                os.replace(bak_tmp, backup_path)
            except BaseException:
                _remove_quietly(bak_tmp)
                raise
            _fsync_dir(directory)

        if changed:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, target)
            _fsync_dir(directory)
            log.info("wrote PINHOLE intrinsics of %d camera(s) to %s", len(new_cams), path)
        else:
            log.info("%s already holds these intrinsics: not modified", path)
    except OSError as exc:
        raise ScrewcalError(f"cannot update database {path}: {_one_line(exc)}") from None
    finally:
        _remove_quietly(tmp)  # no-op once os.replace moved it
    return backup_path if backup else None
