#!/usr/bin/env python
"""Probe: after the fusion moves K, does re-triangulating the matches with the new K recover accuracy? (19th session)

A mapping run with a K far from the truth (forward motion maps from the stored camera: kitti-seq1-corner's
principal point held 198 px off) triangulates and filters its tracks against that K; the fusion then moves K
but keeps those tracks. For each seed of bench_policy.py's cache: screwcal's final model (RUN/out/sparse/0),
its points cleared and the database's matches triangulated again with its poses and K
(pycolmap.triangulate_points on a private copy of the database), then one bundle adjustment as the fusion's last
(principal point held, focal length and distortion free; poses free); pose errors against the ground truth of
the model as screwcal left it, of the re-triangulated one, and of its bundle adjustment.

  python scripts/probe_retriangulate.py kitti-seq1-corner --cache /work/bench_cache5 [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="bench_policy.py's cache")
    ap.add_argument("--method", default="screwcal")
    ap.add_argument("--keep-points", action="store_true",
                    help="triangulate_points with clear_points=False: the model's tracks kept, completed and merged")
    args = ap.parse_args(argv)

    import pycolmap

    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.intrinsics_fusion import bundle_adjust
    from colmap_screwcal.research.bench_methods import gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()
    for scene in args.scenes:
        for seed in args.seeds:
            run = args.cache / "runs" / scene / args.method / f"seed{seed}"
            spec = json.loads(run.with_suffix(".spec.json").read_text())
            gt = gt_from_json(spec["gt"])
            rec = pycolmap.Reconstruction(str(run / "out" / "sparse" / "0"))

            def errs(r):
                e = pose_errors(r, gt)
                obs = sum(p.track.length() for p in r.points3D.values())
                return (f"centre {e['median_center_error']:.4g} rot {e['median_rotation_error_deg']:.3g}° "
                        f"({r.num_points3D()} points, {obs} observations)")

            with tempfile.TemporaryDirectory() as tmp:
                db = Path(tmp) / "database.db"
                shutil.copy(spec["database"], db)
                with pycolmap.Database.open(db) as d:  # the copy's cameras as the model's (a model check)
                    for cam in rec.cameras.values():
                        d.update_camera(cam)
                tri = pycolmap.triangulate_points(pycolmap.Reconstruction(rec), db, spec["scene"]["image_dir"],
                                                  Path(tmp) / "tri", clear_points=not args.keep_points)
            lines = [f"{scene} seed {seed}: screwcal {errs(rec)}", f"  re-triangulated: {errs(tri)}"]
            held = pycolmap.Reconstruction(tri)
            bundle_adjust(held, refine_focal=False, refine_principal_point=False, refine_extra=False)
            lines.append(f"  then bundle-adjusted (intrinsics held): {errs(held)}")
            ba = pycolmap.Reconstruction(tri)
            bundle_adjust(ba, refine_focal=True, refine_principal_point=False, refine_extra=True)
            lines.append(f"  then bundle-adjusted (principal point held): {errs(ba)}")
            free = pycolmap.Reconstruction(tri)
            bundle_adjust(free, refine_focal=True, refine_principal_point=True, refine_extra=True)
            cam = next(iter(free.cameras.values()))
            lines.append(f"  then bundle-adjusted (every intrinsic free): {errs(free)} params "
                         f"{np.round(cam.params, 2).tolist()}")
            print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
