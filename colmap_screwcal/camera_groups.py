"""Which cameras of a database are one lens: cameras COLMAP's image reader made identical.

COLMAP's feature extractor, run with its defaults (``ImageReaderOptions`` without ``single_camera``; pycolmap's
``CameraMode.AUTO``), gives every image its own camera, each with the same model, size and parameters where the
images share a size and an EXIF focal length (or have none). screwcal calibrates a camera from pairs of its own
images, so such a database has no pair to calibrate from: every camera has one image. A COLMAP user expects
images of one size and one EXIF focal length to be one lens, so by default (``PipelineOptions.camera_grouping =
"identical"``) the calibration treats single-image cameras whose stored rows are identical (model, width,
height, parameters, prior-focal-length flag) as one camera: it reads a private copy of the database in which
their images refer to one representative camera (the smallest id), and the K it finds is written to every
camera of the group. Cameras with two or more images keep the stored layout, identical or not: that is a
layout somebody chose (one camera per folder, per lens), and two different lenses of one image size without
EXIF get identical guesses (tests/test_pipeline.py's two-camera database). The user's database keeps its camera
layout. The mapping's private copy makes the group one camera too (:func:`merge_cameras`), so that bundle
adjustment refines one set of intrinsics for the lens rather than one per image (each image's own principal
point and distortion are not determined by its tracks alone), unless the F's disagree with one K
(stages.mapping_groups: an untrusted calibration in general motion, e.g. a zoom lens without EXIF).
``"calibrate"``: grouped in the calibration only, the mapping refines every camera as stored, as COLMAP's own
modes do on that database; ``"stored"``: every camera on its own, as stored.

Functions:
    :func:`lens_groups`: {representative: [camera ids]} for the groups of two or more cameras.
    :func:`merged_copy`: a copy of the database whose images refer to their group's representative.
    :func:`merge_cameras`: a private mapping copy's groups made one camera each (rigs and frames too).
    :func:`focal_clusters`: the lenses among cameras mapped one per image, from their focal lengths after mapping.
"""

from __future__ import annotations

import sqlite3
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import ScrewcalError

__all__ = ["CAMERA_GROUPINGS", "lens_groups", "merged_copy", "merge_cameras", "describe", "focal_clusters"]

#: ``PipelineOptions.camera_grouping`` values: "identical" (identical single-image cameras are one lens, in the
#: calibration and, unless the F's disagree with one K, in the mapping), "calibrate" (one lens in the calibration only: the
#: mapping refines each camera as stored, as COLMAP's own modes do), "stored" (every camera on its own).
CAMERA_GROUPINGS = ("identical", "calibrate", "stored")


def _connect_ro(path: Path) -> sqlite3.Connection:
    try:
        return sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise ScrewcalError(f"not a readable COLMAP database: {path} ({exc})") from None


def lens_groups(database: str | Path) -> dict[int, list[int]]:
    """Single-image cameras whose stored rows are identical, grouped (read-only SQLite: the file is not migrated).

    Args:
        database: a COLMAP database (3.x or 4.x schema: the ``cameras`` and ``images`` tables are the same).
    Returns:
        {representative camera id (the smallest): sorted camera ids of the group} for every group of two or
        more cameras that each hold exactly one image; {} when there is none.
    """
    path = Path(database)
    con = _connect_ro(path)
    try:
        rows = con.execute(
            "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras "
            "WHERE camera_id IN (SELECT camera_id FROM images GROUP BY camera_id HAVING COUNT(*) = 1) "
            "ORDER BY camera_id").fetchall()
    except sqlite3.Error as exc:
        raise ScrewcalError(f"not a readable COLMAP database: {path} ({exc})") from None
    finally:
        con.close()
    by_key: dict[tuple, list[int]] = defaultdict(list)
    for cid, model, width, height, params, prior in rows:
        by_key[(int(model), int(width), int(height), bytes(params or b""), int(bool(prior)))].append(int(cid))
    return {min(ids): sorted(ids) for ids in by_key.values() if len(ids) > 1}


def merged_copy(database: str | Path, groups: dict[int, list[int]], destination: str | Path) -> Path:
    """A copy of ``database`` (SQLite backup API: a consistent snapshot, the -wal included) whose images refer to
    their group's representative camera; for reading only (its rigs and frames still name the cameras as stored).

    Args:
        database: the user's database (only read).
        groups: :func:`lens_groups`' result.
        destination: the copy's path (must not exist).
    Returns:
        ``destination``.
    """
    src_path, dst_path = Path(database), Path(destination)
    if dst_path.exists():
        raise ScrewcalError(f"{dst_path} exists: the merged copy is never written over a file")
    src = _connect_ro(src_path)
    try:
        with _writing(dst_path, f"copy {src_path} to group its cameras") as dst:
            src.backup(dst)
            for rep, members in groups.items():
                others = [m for m in members if m != rep]
                dst.executemany("UPDATE images SET camera_id = ? WHERE camera_id = ?", [(rep, m) for m in others])
    finally:
        src.close()
    return dst_path


@contextmanager
def _writing(path: Path, what: str) -> Iterator[sqlite3.Connection]:
    """An SQLite connection to ``path``, committed when the block ends normally; errors as one-line
    ScrewcalErrors ("cannot <what>: …")."""
    try:
        con = sqlite3.connect(str(path))
    except sqlite3.Error as exc:
        raise ScrewcalError(f"cannot {what}: {path} ({exc})") from None
    try:
        yield con
        con.commit()
    except sqlite3.Error as exc:
        raise ScrewcalError(f"cannot {what}: {path} ({exc})") from None
    finally:
        con.close()


def _ranges(ids: list[int]) -> str:
    out, start, prev = [], ids[0], ids[0]
    for i in ids[1:] + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        if i is not None:
            start = prev = i
    return ", ".join(out)


def describe(members: list[int]) -> str:
    """'cameras 1-24' / 'cameras 1, 3, 5-7' / 'camera 4'."""
    ids = sorted(int(m) for m in members)
    return f"camera {ids[0]}" if len(ids) == 1 else f"cameras {_ranges(ids)}"


#: COLMAP's sensor type of a camera in the rigs / frame_data tables (4.x schema).
_CAMERA_SENSOR = 0


def merge_cameras(database: str | Path, groups: dict[int, list[int]]) -> dict[int, list[int]]:
    """Make each group one camera, in place, in a private copy the mapper will read (never the user's file).

    Every image of a group then refers to its representative camera; with the 4.x schema its frame moves to
    the representative's rig and the members' single-camera rigs and camera rows are deleted, so that the
    mapper refines one set of intrinsics for the lens. A group whose members are not single-camera rigs of
    their own (a real multi-sensor rig) is left as stored.

    Args:
        database: the private copy (SQLite, not open elsewhere).
        groups: {representative: camera ids}, e.g. :func:`lens_groups`' result.
    Returns:
        The groups merged.
    """
    path = Path(database)
    done: dict[int, list[int]] = {}
    with _writing(path, "merge the cameras") as con:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        rigs = {"rigs", "frames", "frame_data"} <= tables
        prior_columns = ({r[1] for r in con.execute("PRAGMA table_info(pose_priors)")} if "pose_priors" in tables
                         else set())

        def rig_of(cid: int) -> int | None:
            row = con.execute("SELECT rig_id FROM rigs WHERE ref_sensor_id = ? AND ref_sensor_type = ?",
                              (cid, _CAMERA_SENSOR)).fetchone()
            return None if row is None else int(row[0])

        for rep, members in groups.items():
            others = [m for m in members if m != rep]
            if rigs:
                rep_rig = rig_of(rep)
                their = {m: rig_of(m) for m in others}
                every = [rep_rig, *their.values()]
                if any(r is None for r in every):
                    continue
                if "rig_sensors" in tables and any(  # rig_sensors lists a rig's sensors besides its reference
                        con.execute("SELECT COUNT(*) FROM rig_sensors WHERE rig_id = ?", (r,)).fetchone()[0]
                        for r in every):
                    continue
                for m, r in their.items():
                    con.execute("UPDATE frames SET rig_id = ? WHERE rig_id = ?", (rep_rig, r))
                    con.execute("UPDATE frame_data SET sensor_id = ? WHERE sensor_id = ? AND sensor_type = ?",
                                (rep, m, _CAMERA_SENSOR))
                    if "corr_sensor_id" in prior_columns:  # 4.x; COLMAP 3.12's pose priors are per image
                        con.execute("UPDATE pose_priors SET corr_sensor_id = ? WHERE corr_sensor_id = ? "
                                    "AND corr_sensor_type = ?", (rep, m, _CAMERA_SENSOR))
                    con.execute("DELETE FROM rigs WHERE rig_id = ?", (r,))
            for m in others:
                con.execute("UPDATE images SET camera_id = ? WHERE camera_id = ?", (rep, m))
                con.execute("DELETE FROM cameras WHERE camera_id = ?", (m,))
            done[rep] = list(members)
    return done


def focal_clusters(focal, sigma, alpha: float = 0.01) -> list[list[int]]:
    """The lenses among cameras each mapped on its own: groups of cameras whose focal lengths agree with one.

    A group is consistent with one focal length when χ² = Σ (f_i − f̄)² / σ_i² about the information-weighted
    mean f̄ is within the χ²(n − 1) quantile 1 − α. The lenses are contiguous in the sorted focal lengths
    (two lenses' values do not interleave where each agrees with its own): a group that fails is split at its
    largest gap in units of the two neighbours' combined σ, and each part tested again.

    Args:
        focal: (n,) focal lengths in pixels (bundle adjustment's, one per camera).
        sigma: (n,) their standard deviations, positive.
        alpha: significance level of the test (default 0.01).
    Returns:
        Lists of indices into ``focal``, each sorted, ordered by focal length; every index in exactly one.
    """
    import numpy as np
    from scipy.special import chdtri

    f = np.asarray(focal, float).reshape(-1)
    s = np.asarray(sigma, float).reshape(-1)
    if f.shape != s.shape or not (np.all(np.isfinite(f)) and np.all(np.isfinite(s)) and np.all(s > 0)):
        raise ScrewcalError("focal_clusters needs finite focal lengths and positive finite σ's of one length")
    if not 0 < alpha < 1:
        raise ScrewcalError(f"focal_clusters: alpha must lie in (0, 1), got {alpha}")
    order = [int(i) for i in np.argsort(f, kind="stable")]

    def split(idx: list[int]) -> list[list[int]]:
        if len(idx) < 2:
            return [idx]
        w = 1.0 / s[idx] ** 2
        mean = float(np.sum(w * f[idx]) / np.sum(w))
        if float(np.sum(w * (f[idx] - mean) ** 2)) <= float(chdtri(len(idx) - 1, alpha)):
            return [idx]
        gaps = np.diff(f[idx]) / np.hypot(s[idx][:-1], s[idx][1:])
        k = int(np.argmax(gaps)) + 1
        return split(idx[:k]) + split(idx[k:])

    return [sorted(c) for c in split(order)]
