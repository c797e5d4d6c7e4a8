#!/usr/bin/env python
"""What each intrinsic's freedom costs after mapping: screwcal's final reconstruction re-adjusted from the TRUE
intrinsics with parts of them held (a diagnosis with ground truth, not something the product can do).

For each scene and seed of a policy-benchmark cache (scripts/bench_policy.py, method "screwcal"), the final model
(RUN/out/sparse/0) is bundle-adjusted again (pycolmap's default adjuster, OPENCV camera started at the true fx, fy,
cx, cy and the true k1, k2) in four ways:

  true K, k held       nothing intrinsic free (the oracle's condition, on screwcal's points and tracks)
  pp free              focal and distortion held at the truth, the principal point free
  f free               principal point and distortion held, the focal lengths free
  f, pp free           distortion held, fx, fy, cx, cy free (PINHOLE refine-all's freedom)
  all free             fx, fy, cx, cy and OPENCV's k1, k2, p1, p2 free (more freedom than any mode of the product)

and the camera-centre / relative-rotation errors against ground truth are printed beside screwcal's own.
It shows where the rotation error comes from: on the distorted copies freeing the principal point alone
roughly doubles it (measured: docs/intrinsics_freedom.md).

Usage: python scripts/bench_intrinsics_freedom.py [--cache /work/bench_cache] [--scenes NAME ...] [--seeds 0]
           [--json docs/intrinsics_freedom.json] [--markdown docs/intrinsics_freedom.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pycolmap

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from colmap_screwcal import intrinsics_fusion  # noqa: E402
from colmap_screwcal.research.bench_methods import evaluate, gt_from_json  # noqa: E402

DEFAULT_SCENES = ("fountain-P11-barrel", "fountain-P11-plain", "herzjesu-P8-barrel", "herzjesu-P8-plain",
                  "herzjesu-P8-barrel-strong", "herzjesu-P8-pincushion", "facade-barrel", "fountain-P11-topleft",
                  "forward", "kitti-seq1")
#: (label, refine focal, refine principal point, refine distortion)
CONDITIONS = (("true K, k held", False, False, False), ("pp free", False, True, False),
              ("f free", True, False, False), ("f, pp free", True, True, False),
              ("all free", True, True, True))


def diagnose(run: Path) -> list[dict]:
    """Rows (condition, centre and rotation errors, f and pp errors) for one screwcal run of the cache."""
    spec = json.loads((run.parent / (run.name + ".spec.json")).read_text())
    scene, gt = spec["scene"], gt_from_json(spec["gt"])
    rec0 = pycolmap.Reconstruction(str(run / "out" / "sparse" / "0"))
    K = np.asarray(scene["K_gt"], float)
    k = list(scene.get("distortion") or [0.0, 0.0]) + [0.0, 0.0]
    rows = [{"condition": "screwcal", **_errors(rec0, scene, gt)}]
    for label, rf, rp, re in CONDITIONS:
        rec = pycolmap.Reconstruction(rec0)
        for cid in list(rec.cameras):
            cam = rec.cameras[cid]
            new = pycolmap.Camera(model="OPENCV", width=cam.width, height=cam.height,
                                  params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2], k[0], k[1], 0.0, 0.0])
            new.camera_id = cid
            rec.cameras[cid] = new
        intrinsics_fusion.bundle_adjust(rec, refine_focal=rf, refine_principal_point=rp, refine_extra=re)
        rows.append({"condition": label, **_errors(rec, scene, gt)})
    return rows


def _errors(rec, scene, gt) -> dict:
    r = evaluate(rec, scene, gt)
    return {k: r[k] for k in ("center_err", "rot_err_deg", "f_err_pct", "pp_err_px")}


def markdown(results: dict) -> str:
    lines = ["# What each intrinsic's freedom costs after mapping (`scripts/bench_intrinsics_freedom.py`)", "",
             "screwcal's final reconstruction re-adjusted from the true intrinsics (module docstring); centre error "
             "in ground-truth units, median relative-rotation error in degrees, f / pp: the camera after adjustment.",
             "", "| scene | seed | condition | centre err | rot err ° | f err % | pp err px |", "|---|---|---|---|---|---|---|"]
    for key, rows in results.items():
        scene, seed = key.rsplit("/seed", 1)
        for r in rows:
            lines.append(f"| {scene} | {seed} | {r['condition']} | {r['center_err']:.3g} | {r['rot_err_deg']:.3g} | "
                         f"{r['f_err_pct']:.2f} | {r['pp_err_px']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"))
    ap.add_argument("--scenes", nargs="+", default=list(DEFAULT_SCENES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    results = {}
    for scene in args.scenes:
        for seed in args.seeds:
            run = args.cache / "runs" / scene / "screwcal" / f"seed{seed}"
            if not (run / "out" / "sparse" / "0").is_dir():
                print(f"{scene} seed {seed}: no screwcal run in {run}, skipped", file=sys.stderr)
                continue
            results[f"{scene}/seed{seed}"] = rows = diagnose(run)
            for r in rows:
                print(f"{scene:26s} {seed} {r['condition']:16s} centre {r['center_err']:.4g} rot {r['rot_err_deg']:.4f} "
                      f"f {r['f_err_pct']:.2f}% pp {r['pp_err_px']:.1f}px", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.markdown:
        args.markdown.write_text(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
