#!/usr/bin/env python
"""Probe: a mapping's own model against the fusion's least-squares adjustment run to convergence from it.

The scene's cached benchmark database (scripts/bench_policy.py ``--cache``) is copied, its camera written as
``--model`` (SIMPLE_PINHOLE or PINHOLE) at focal ``--focal`` and the image centre, and mapped by COLMAP's
incremental mapper refining every intrinsic (``mapping.run_mapping``, refine "all"). Printed: the mapping's camera
and pose errors; the same after ``intrinsics_fusion.bundle_adjust`` with every intrinsic free (least squares, to
convergence, as the fusion adjusts); and after one with a Cauchy loss at c·σ̂ (σ̂ the least-squares residual
std). The ground truth is the run spec's (``runs/SCENE/screwcal/seed0.spec.json``).

Example (docs/raw/probes_s20.md):
  python scripts/probe_final_adjustment.py --cache /work/bench_cache7 --scene nadir-flat --model SIMPLE_PINHOLE \\
      --focal 1920
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pycolmap

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    from probe_robust_loss import CAUCHY_95, _ba

    from colmap_screwcal import database_write, intrinsics_fusion, mapping
    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.research.bench_methods import gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=Path, required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--model", choices=("SIMPLE_PINHOLE", "PINHOLE"), default="SIMPLE_PINHOLE")
    ap.add_argument("--focal", type=float, required=True, help="the mapping's start focal length, px")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--c", type=float, default=CAUCHY_95, help="Cauchy scale in residual stds")
    args = ap.parse_args(argv)
    spec = json.loads((args.cache / "runs" / args.scene / "screwcal" / "seed0.spec.json").read_text())
    gt = gt_from_json(spec["gt"])
    images = Path(spec["scene"]["image_dir"])
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "database.db"
        shutil.copy(args.cache / "db" / args.scene / "sift1600" / "database.db", db)
        cams = database_write.read_cameras(db)
        cid = next(iter(cams))
        w, h = cams[cid][2], cams[cid][3]
        f = args.focal
        params = [f, w / 2, h / 2] if args.model == "SIMPLE_PINHOLE" else [f, f, w / 2, h / 2]
        database_write.write_cameras(db, {cid: (args.model, params)}, backup=False)
        rec = mapping.run_mapping(db, images, Path(tmp) / "out", refine="all", seed=args.seed)

    def show(what, r):
        pe = pose_errors(r, gt)
        print(f"{what}: {np.round(r.cameras[cid].params, 2).tolist()} centre {pe['median_center_error']:.5g} "
              f"rot {pe['median_rotation_error_deg']:.5g}", flush=True)

    print(f"{args.scene}: {args.model} from f = {f:g}, seed {args.seed}; ground truth K {spec['scene']['K_gt']}")
    show("mapping only", rec)
    errs = np.array([p.error for p in rec.points3D.values()])
    print("point mean reprojection errors: median %.3f p90 %.3f p99 %.3f max %.3f px"
          % tuple(np.percentile(errs, [50, 90, 99, 100])))
    ls = pycolmap.Reconstruction(rec)
    sigma2, _ = intrinsics_fusion.bundle_adjust(ls, refine_focal=True, refine_principal_point=True,
                                                refine_extra=True)
    show(f"least squares to convergence (sigma {np.sqrt(sigma2):.3f} px)", ls)
    robust = pycolmap.Reconstruction(rec)
    _ba(robust, "CAUCHY", args.c * float(np.sqrt(sigma2)))
    show(f"Cauchy at {args.c:g} sigma", robust)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
