#!/usr/bin/env python
"""Probe: leaving out the observations beyond a family-wise outlier bound, on cached final models (22nd session).

Under the least-squares model every observation's squared reprojection error over σ̂² is χ²(2); the bound at which
*any* of n observations exceeds it with probability α is the χ²(2) quantile at 1 − α/n, −2 ln(α/n)
(Bonferroni): 5.0–5.7σ̂ on the benchmark models, against the 16th session's per-observation 99 % quantile
(3.0σ̂, 2–3 % of the observations). For each benchmark scene cached by scripts/bench_policy.py (``--cache``),
the screwcal run's final model (``runs/SCENE/screwcal/seedN/out/sparse/0``) is adjusted to convergence with
every intrinsic free (intrinsics_fusion.bundle_adjust), the observations beyond the bound deleted, and the
model adjusted again; pose errors of both against the ground truth in the run's spec.

Example:
  python scripts/probe_outlier_bound.py --cache /work/bench_cache /work/bench_cache2 --scenes facade herzjesu-P8-zoom
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pycolmap

from colmap_screwcal import intrinsics_fusion as fz
from colmap_screwcal.console import quiet_pycolmap
from colmap_screwcal.research.bench_methods import cached_model, gt_from_json
from colmap_screwcal.research.evaluation import pose_errors


def squared_errors(rec: "pycolmap.Reconstruction") -> list[tuple[int, int, float]]:
    """(image id, point2D index, squared reprojection error px²) of every observation of a 3-D point."""
    out = []
    for iid in rec.reg_image_ids():
        img = rec.images[iid]
        cam = rec.cameras[img.camera_id]
        idx = [k for k, p in enumerate(img.points2D) if p.has_point3D()]
        if not idx:
            continue
        xy = np.array([img.points2D[k].xy for k in idx])
        X = np.array([rec.points3D[img.points2D[k].point3D_id].xyz for k in idx])
        pose = img.cam_from_world()
        proj = np.asarray(cam.img_from_cam(X @ pose.rotation.matrix().T + pose.translation))[:, :2]
        out += [(int(iid), k, float(v)) for k, v in zip(idx, np.sum((proj - xy) ** 2, axis=1))]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=Path, nargs="+", required=True)
    ap.add_argument("--scenes", nargs="+", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--alpha", type=float, default=fz.FusionOptions().alpha, help="family-wise level")
    args = ap.parse_args(argv)
    quiet_pycolmap()
    print("| scene | least squares: centre / rot ° | beyond the bound left out: centre / rot ° | left out (of) |"
          " bound (σ̂) | σ̂ px |")
    print("|---|---|---|---|---|---|")
    for scene in args.scenes:
        found = cached_model(args.cache, scene, "screwcal", args.seed)
        if found is None:
            print(f"| {scene} | no cached model | | | | |")
            continue
        run, model = found
        gt = gt_from_json(json.loads((run / f"seed{args.seed}.spec.json").read_text())["gt"])
        ls = pycolmap.Reconstruction(str(model))
        sigma2, _ = fz.bundle_adjust(ls, refine_focal=True, refine_principal_point=True, refine_extra=True)
        errors = squared_errors(ls)
        bound = -2.0 * np.log(args.alpha / len(errors))
        beyond = [(i, k) for i, k, e2 in errors if e2 / sigma2 > bound]
        trimmed = pycolmap.Reconstruction(ls)
        for i, k in beyond:
            if trimmed.images[i].points2D[k].has_point3D():
                trimmed.delete_observation(i, k)
        fz.bundle_adjust(trimmed, refine_focal=True, refine_principal_point=True, refine_extra=True)
        a, b = pose_errors(ls, gt), pose_errors(trimmed, gt)
        print(f"| {scene} | {a['median_center_error']:.4g} / {a['median_rotation_error_deg']:.4g} | "
              f"{b['median_center_error']:.4g} / {b['median_rotation_error_deg']:.4g} | "
              f"{len(beyond)} ({len(errors)}) | "
              f"{np.sqrt(bound):.2f} | {np.sqrt(sigma2):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
