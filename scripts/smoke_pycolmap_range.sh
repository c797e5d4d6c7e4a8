#!/usr/bin/env bash
# Smoke test of colmap-screwcal on one pycolmap version (CI runs it on the LOW end of the supported range;
# the full test suite covers the high end).
#
#   scripts/smoke_pycolmap_range.sh [PYCOLMAP_VERSION [VENV_DIR [WORK_DIR]]]
#
# Defaults: the lowest version of pyproject.toml's range (4.1.0), a venv in $TMPDIR named after it, a temporary work dir.
# Steps (about 2 minutes on 2 cores):
#   1. a virtual environment with pycolmap==VERSION and this checkout (`pip install ".[cpu]"`);
#   2. the demo scene (demo_scene.render_demo) and its database (features.build_database, this pycolmap);
#   3. screwcal-colmap: calibration, write-back, mapping; K checked against the demo's ground truth;
#   4. the same database turned into COLMAP 3.12's schema (user_version 3900) by plain SQL, then
#      screwcal-colmap --database only (calibration and write-back): schema and user_version must be unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VERSION=${1:-4.1.0}
VENV=${2:-${TMPDIR:-/tmp}/screwcal-venv-pycolmap-$VERSION}
WORK=${3:-$(mktemp -d "${TMPDIR:-/tmp}/screwcal-smoke-XXXXXX")}
mkdir -p "$WORK"

echo "[smoke] pycolmap==$VERSION in $VENV, work in $WORK"
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet "pycolmap==$VERSION" "$ROOT[cpu]"
PY="$VENV/bin/python"
CLI="$VENV/bin/screwcal-colmap"
"$PY" -c "import pycolmap, sys; v = pycolmap.__version__; print('[smoke] pycolmap', v); sys.exit(v != '$VERSION')"

cd "$WORK"
rm -rf images out out312 db.db db312.db ground_truth.json
"$PY" - <<'EOF'
from colmap_screwcal.demo_scene import render_demo
from colmap_screwcal.features import build_database
render_demo("images")
build_database("images", "db.db")
print("[smoke] demo database built")
EOF

"$PY" - <<'EOF'
# COLMAP 3.12's schema, filled from the 4.x database: what `colmap feature_extractor` + `exhaustive_matcher`
# of COLMAP 3.12 would have left (no pycolmap involved).
import sqlite3
src = sqlite3.connect("db.db")
dst = sqlite3.connect("db312.db", isolation_level=None)
dst.execute("PRAGMA journal_mode=WAL")
dst.executescript("""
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
PRAGMA user_version = 3900;
""")
dst.execute("BEGIN")
copy = {
    "rigs": "rig_id, ref_sensor_id, ref_sensor_type",
    "rig_sensors": "rig_id, sensor_id, sensor_type, sensor_from_rig",
    "cameras": "camera_id, model, width, height, params, prior_focal_length",
    "frames": "frame_id, rig_id",
    "frame_data": "frame_id, data_id, sensor_id, sensor_type",
    "images": "image_id, name, camera_id",
    "keypoints": "image_id, rows, cols, data",
    "descriptors": "image_id, rows, cols, data",
    "matches": "pair_id, rows, cols, data",
    "two_view_geometries": "pair_id, rows, cols, data, config, F, E, H, qvec, tvec",
}
for table, cols in copy.items():
    rows = src.execute(f"SELECT {cols} FROM {table}").fetchall()
    marks = ", ".join("?" * len(cols.split(",")))
    dst.executemany(f"INSERT INTO {table} ({cols}) VALUES ({marks})", rows)
dst.execute("COMMIT")
dst.close()
print("[smoke] COLMAP 3.12-schema copy made")
EOF

schema() {  # sqlite_master text and user_version, read with sqlite3 only
    "$PY" -c "
import sqlite3, sys
c = sqlite3.connect(sys.argv[1])
print(sorted(c.execute('SELECT type, name, sql FROM sqlite_master').fetchall(), key=str))
print('user_version', c.execute('PRAGMA user_version').fetchone()[0])
c.close()" "$1"
}
schema db312.db > schema312.before

start=$(date +%s)
"$CLI" --database db.db --images images --output out -q
echo "[smoke] calibration + write-back + mapping: $(( $(date +%s) - start )) s"
"$CLI" --database db312.db --output out312 -q
schema db312.db > schema312.after
if ! cmp -s schema312.before schema312.after; then
    echo "[smoke] FAILED: the COLMAP 3.12 database's schema or user_version changed" >&2
    diff schema312.before schema312.after >&2 || true
    exit 1
fi

"$PY" - <<'EOF'
import json, sqlite3, sys
from pathlib import Path
import numpy as np
import pycolmap

truth = json.loads(Path("ground_truth.json").read_text())
K_true = np.array(truth["K"], dtype=float)
failed = []
for out, db in (("out", "db.db"), ("out312", "db312.db")):
    report = json.loads((Path(out) / "report.json").read_text())
    (cam,) = report["cameras"].values()
    K = np.array(cam["calibration"]["K"], dtype=float)
    err = np.abs(K - K_true)[[0, 1, 0, 1], [0, 1, 2, 2]] / K_true[0, 0]
    print(f"[smoke] {out}: fx fy cx cy = {K[0, 0]:.1f} {K[1, 1]:.1f} {K[0, 2]:.1f} {K[1, 2]:.1f}"
          f" (truth {K_true[0, 0]:.0f} {K_true[1, 1]:.0f} {K_true[0, 2]:.0f} {K_true[1, 2]:.0f}),"
          f" max error {100 * err.max():.2f}% of f")
    if err.max() > 0.03:
        failed.append(f"{out}: K off by {100 * err.max():.1f}% of f")
    c = sqlite3.connect(db)
    model, params = c.execute("SELECT model, params FROM cameras").fetchone()
    c.close()
    stored = np.frombuffer(params, dtype="<f8")
    print(f"[smoke] {db}: stored model id {model}, params {np.round(stored, 2).tolist()}")
    if not np.all(np.isfinite(stored)) or not stored[0] > 0:
        failed.append(f"{db}: stored camera invalid")
sparse = sorted(Path("out").glob("sparse/*"))
if not sparse:
    failed.append("no sparse model written by the mapping")
else:
    rec = pycolmap.Reconstruction(str(sparse[0]))
    print(f"[smoke] mapping: {rec.num_reg_images()} images registered, {rec.num_points3D()} points")
    if rec.num_reg_images() < 8:
        failed.append(f"only {rec.num_reg_images()} images registered")
if failed:
    print("[smoke] FAILED: " + "; ".join(failed), file=sys.stderr)
    sys.exit(1)
print(f"[smoke] OK with pycolmap {pycolmap.__version__}")
EOF
