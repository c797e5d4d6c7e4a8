#!/usr/bin/env python
"""A finished reconstruction re-adjusted under each of COLMAP's pinhole-based camera models: pose errors against
ground truth (the radial-term test's evidence, docs/raw/radial_term_s24.md).

For a cached run of scripts/bench_policy.py (CACHE/runs/SCENE/METHOD/seedS/…/sparse/0) every camera is converted to
SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL and OPENCV (pinhole part kept, new terms 0) and bundle-adjusted with
every intrinsic free (intrinsics_fusion.bundle_adjust); the median camera-centre and relative-rotation errors of
each, and the likelihood ratio of k1 (SIMPLE_PINHOLE → SIMPLE_RADIAL) and of k2 (SIMPLE_RADIAL → RADIAL) against
BIC's ln n.

Example:
  python scripts/probe_radial_term.py --scene herzjesu-P8-bottomright --methods screwcal colmap_pinhole_all
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np


def _as_model(pycolmap, rec, model: str):
    rec = pycolmap.Reconstruction(rec)
    for cid, cam in list(rec.cameras.items()):
        p = [float(v) for v in cam.params]
        f, fy = p[0], (p[1] if cam.model.name in ("PINHOLE", "OPENCV") else p[0])
        cx, cy = (p[2], p[3]) if cam.model.name in ("PINHOLE", "OPENCV") else (p[1], p[2])
        k = [] if cam.model.name in ("PINHOLE", "SIMPLE_PINHOLE") else p[4:6] if cam.model.name == "OPENCV" else p[3:5]
        k = (k + [0.0, 0.0])[:2]
        params = {"SIMPLE_PINHOLE": [f, cx, cy], "PINHOLE": [f, fy, cx, cy], "SIMPLE_RADIAL": [f, cx, cy, k[0]],
                  "RADIAL": [f, cx, cy, *k], "OPENCV": [f, fy, cx, cy, *k, 0.0, 0.0]}[model]
        rec.cameras[cid] = pycolmap.Camera(model=model, width=cam.width, height=cam.height, params=params,
                                           camera_id=cid)
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"))
    ap.add_argument("--scene", required=True)
    ap.add_argument("--methods", nargs="+", default=["screwcal", "colmap_pinhole_all", "colmap_default"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import pycolmap

    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    from colmap_screwcal.intrinsics_fusion import bundle_adjust, camera_residuals
    from colmap_screwcal.research.evaluation import pose_errors

    base = args.cache / "runs" / args.scene
    for method in args.methods:
        spec = json.loads((base / method / f"seed{args.seed}.spec.json").read_text())
        gt = {n: (np.array(v[0]), np.array(v[1]), v[2]) for n, v in spec["gt"].items()}
        found = sorted(glob.glob(str(base / method / f"seed{args.seed}" / "**" / "sparse" / "0"), recursive=True))
        if not found:
            print(f"{method}: no cached model")
            continue
        rec = pycolmap.Reconstruction(found[0])
        e = pose_errors(rec, gt)
        cam = next(iter(rec.cameras.values()))
        print(f"{method}: as mapped, {cam.model.name}: centre {e['median_center_error']:.5g} "
              f"rotation {e['median_rotation_error_deg']:.4f}°")
        cost = {}
        for model in ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"):
            r = _as_model(pycolmap, rec, model)
            stats: dict = {}
            sigma2, _ = bundle_adjust(r, refine_focal=True, refine_principal_point=True, refine_extra=True,
                                      stats=stats)
            cost[model] = (stats["cost"], sigma2)
            e = pose_errors(r, gt)
            c = next(iter(r.cameras.values()))
            print(f"  as {model:14s} centre {e['median_center_error']:.5g} rotation "
                  f"{e['median_rotation_error_deg']:.4f}°  params {np.round(np.asarray(c.params), 5).tolist()}")
        n = camera_residuals(rec, cam.camera_id)

        def lr(a: str, b: str) -> float:  # 2 ΔC / σ̂², σ̂² the freer model's
            return 2 * (cost[a][0] - cost[b][0]) / cost[b][1]

        print(f"  likelihood ratios: k1 {lr('SIMPLE_PINHOLE', 'SIMPLE_RADIAL'):.1f}, "
              f"k2 {lr('SIMPLE_RADIAL', 'RADIAL'):.1f}; BIC's ln n = {np.log(n):.1f} (n = {n})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
