"""Probe: does COLMAP's prior_focal_length flag change an incremental mapping from the same focal? (17th session)

Maps a copy of a database with mapping.run_mapping(refine="default") after setting camera 1's focal (the
view-graph focal kitti-seq1 gets, 1477.08 px; its other parameters as stored) with the prior flag 0 ("vg") or 1
("vgp"); "rm": the database
as stored; "cal": screwcal's calibration first, in the same process, then the mapping as stored.

    python scripts/probe_prior_flag.py SEED TAG [DATABASE [IMAGES [OUT_ROOT]]]
"""
import shutil
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np

import colmap_screwcal  # noqa: F401  (first: zlib before pycolmap)
import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2
from colmap_screwcal import mapping  # noqa: E402

seed, tag = int(sys.argv[1]), sys.argv[2]
database = Path(sys.argv[3] if len(sys.argv) > 3 else "/work/bench_cache/db/kitti-seq1/sift1600/database.db")
images = sys.argv[4] if len(sys.argv) > 4 else "/work/shared/data/kitti-seq1/images"
d = Path(sys.argv[5] if len(sys.argv) > 5 else "/tmp/probe_prior_flag") / f"{tag}{seed}"
shutil.rmtree(d, ignore_errors=True)
d.mkdir(parents=True)
shutil.copy(database, d / "database.db")
if tag in ("vg", "vgp"):
    con = sqlite3.connect(d / "database.db")
    params = np.frombuffer(con.execute("SELECT params FROM cameras WHERE camera_id = 1").fetchone()[0]).copy()
    params[0] = 1477.0845398045687
    con.execute("UPDATE cameras SET params = ?, prior_focal_length = ? WHERE camera_id = 1",
                (params.tobytes(), 1 if tag == "vgp" else 0))
    con.commit()
    con.close()
if tag == "cal":
    from colmap_screwcal import stages
    from colmap_screwcal.options import PipelineOptions
    t = time.perf_counter()
    stages.calibrate_database(d / "database.db", PipelineOptions(database=d / "database.db", output=d / "o"))
    print("calibration", f"{time.perf_counter() - t:.1f} s", flush=True)
t = time.perf_counter()
rec = mapping.run_mapping(d / "database.db", images, d / "out", refine="default", seed=seed, num_threads=2)
print(tag, seed, rec.num_reg_images(), rec.num_points3D(), f"{time.perf_counter() - t:.1f} s", flush=True)
