"""Map a benchmark scene's database from chosen start focal lengths, refining as the policy or as COLMAP's default.

For a scene of bench_policy.py's cache (its SIFT database and ground truth, read from the cached screwcal run's
spec): for each start focal length, a private copy of the database with the camera as SIMPLE_RADIAL (f, image
centre, k = 0), mapped by colmap_screwcal.mapping.run_mapping refining "all" (focal length, principal point,
distortion: the policy for an untrusted camera) and "default" (COLMAP's: principal point held), for each seed;
prints registered images, median centre / rotation error against the ground truth and the final parameters.

  python scripts/probe_mapping_starts.py fountain-P11-zoom --focals 1228.8 2255.5 2635.3 2759.5 --seeds 0 1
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
    ap.add_argument("scene")
    ap.add_argument("--focals", type=float, nargs="+", required=True, help="start focal lengths, px")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--refines", nargs="+", default=["all", "default"])
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="bench_policy.py's cache")
    args = ap.parse_args(argv)

    from colmap_screwcal import database_write, mapping
    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.research.bench_methods import gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()
    spec = json.loads((args.cache / "runs" / args.scene / "screwcal" / "seed0.spec.json").read_text())
    gt = gt_from_json(spec["gt"])
    images = Path(spec["scene"]["image_dir"])
    with tempfile.TemporaryDirectory() as tmp:
        for f in args.focals:
            for refine in args.refines:
                for seed in args.seeds:
                    work = Path(tmp) / f"{int(f)}_{refine}_{seed}"
                    work.mkdir()
                    db = work / "database.db"
                    shutil.copy(spec["database"], db)
                    cid, (_, _, w, h, _) = next(iter(database_write.read_cameras(db).items()))
                    database_write.write_cameras(db, {cid: ("SIMPLE_RADIAL", [f, w / 2, h / 2, 0.0])}, backup=False)
                    rec = mapping.run_mapping(db, images, work, refine=refine, seed=seed)
                    e = pose_errors(rec, gt)
                    cam = next(iter(rec.cameras.values()))
                    print(f"{args.scene} start {f:g} refine {refine} seed {seed}: {rec.num_reg_images()} registered, "
                          f"centre {e['median_center_error']:.4g} rot {e['median_rotation_error_deg']:.3g}° "
                          f"params {np.round(cam.params, 3).tolist()}", flush=True)
                    shutil.rmtree(work)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
