#!/usr/bin/env python
"""Probe: a robust loss in the last bundle adjustment, against least squares, on cached final models.

For each benchmark scene cached by scripts/bench_policy.py (``--cache``), the screwcal run's final model
(``runs/SCENE/screwcal/seedN/out/sparse/0``) is adjusted twice with every intrinsic free, run to convergence:
least squares (pycolmap's default, what the fusion uses) and a Cauchy loss whose scale is c·σ̂ (σ̂ the residual
std of the least-squares fit; c = 2.3849, the Cauchy constant of 95 % efficiency under Gaussian noise). Pose
errors against the ground truth in the run's spec, and the mean of the point errors' quantiles.

Example:
  python scripts/probe_robust_loss.py --cache /work/bench_cache7 --scenes nadir-flat nadir
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pycolmap

CAUCHY_95 = 2.3849


def _ba(rec, loss: str = "TRIVIAL", scale: float = 1.0):
    o = pycolmap.BundleAdjustmentOptions()
    o.refine_focal_length = o.refine_principal_point = o.refine_extra_params = True
    o.ceres.solver_options.max_num_iterations = 1000
    o.ceres.solver_options.parameter_tolerance = 1e-12
    o.ceres.solver_options.num_threads = 2
    o.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, loss)
    o.ceres.loss_function_scale = float(scale)
    cfg = pycolmap.BundleAdjustmentConfig()
    for i in rec.reg_image_ids():
        cfg.add_image(i)
    s = pycolmap.create_default_ceres_bundle_adjuster(o, cfg, rec).solve().ceres_summary
    dof = max(int(s.num_residuals) - int(s.num_effective_parameters), 1)
    return 2.0 * float(s.final_cost) / dof


def main(argv=None) -> int:
    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.research.bench_methods import gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=Path, nargs="+", required=True)
    ap.add_argument("--scenes", nargs="+", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", default="screwcal")
    ap.add_argument("--c", type=float, default=CAUCHY_95, help="Cauchy scale in residual stds")
    ap.add_argument("--params", action="store_true", help="also print each adjustment's camera parameters")
    args = ap.parse_args(argv)
    print("| scene | least squares: centre / rot ° / f | Cauchy c·σ̂: centre / rot ° / f | σ̂ px | p99 / max point error px |"
          " best COLMAP mode (seed) centre / rot ° |")
    print("|---|---|---|---|---|---|")
    for scene in args.scenes:
        run = next((c / "runs" / scene / args.method for c in args.cache
                    if (c / "runs" / scene / args.method / f"seed{args.seed}" / "out" / "sparse" / "0").is_dir()), None)
        if run is None:
            print(f"| {scene} | no cached model | | | | |")
            continue
        spec = json.loads((run / f"seed{args.seed}.spec.json").read_text())
        gt = gt_from_json(spec["gt"])
        f_gt = float(spec["scene"]["K_gt"][0][0])
        base = pycolmap.Reconstruction(str(run / f"seed{args.seed}" / "out" / "sparse" / "0"))
        errs = np.array([p.error for p in base.points3D.values()])
        out = []
        ls = pycolmap.Reconstruction(base)
        sigma = float(np.sqrt(_ba(ls)))
        for rec in (ls, None):
            if rec is None:
                rec = pycolmap.Reconstruction(base)
                _ba(rec, "CAUCHY", args.c * sigma)
            pe = pose_errors(rec, gt)
            cams = [c for c in rec.cameras.values()]
            f = float(np.mean([cams[0].params[i] for i in cams[0].focal_length_idxs()]))
            out.append(f"{pe['median_center_error']:.4g} / {pe['median_rotation_error_deg']:.4g} / "
                       f"{100 * (f - f_gt) / f_gt:+.2f} %")
            if args.params:
                print(f"{scene}: {'Cauchy' if len(out) == 2 else 'least squares'} camera "
                      f"{np.round(cams[0].params, 2).tolist()}", flush=True)
        best = []
        for m in ("colmap_default", "colmap_pinhole_all", "viewgraph_global"):
            for c in args.cache:
                p = c / "runs" / scene / m / f"seed{args.seed}.result.json"
                if p.is_file():
                    r = json.loads(p.read_text())
                    if r.get("center_err") is not None:
                        best.append((m, r["center_err"], r["rot_err_deg"]))
                    break
        b = (f"{min(x[1] for x in best):.4g} / {min(x[2] for x in best):.4g}" if best else "–")
        print(f"| {scene} | {out[0]} | {out[1]} | {sigma:.3f} | {np.percentile(errs, 99):.2f} / {errs.max():.2f} | {b} |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
