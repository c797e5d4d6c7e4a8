"""Probe: is the distortion bundle adjustment keeps after mapping one the data ask for? (17th session)

For a benchmark scene of bench_policy.py's cache and each seed, from screwcal's final model (RUN/out/sparse/0):

* the Wald test of "every extra (distortion) parameter is 0" from a bundle adjustment with every intrinsic free
  (its covariance, pycolmap.estimate_ba_covariance, scaled by the residual variance): χ² = eᵀ Σ_e⁻¹ e on
  dim(e) dof;
* the pose errors against the ground truth of the model as screwcal left it, and after a bundle adjustment with
  the distortion held at 0 and the focal length free (principal point as screwcal left it; then free too).

  python scripts/probe_distortion_zero.py herzjesu-P8-zoom fountain-P11-zoom --seeds 0 1 2 [--cache DIR]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="bench_policy.py's cache")
    ap.add_argument("--method", default="screwcal", help="the cached method whose final models are probed")
    args = ap.parse_args(argv)

    import pycolmap
    from scipy.special import chdtrc

    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.intrinsics_fusion import (bundle_adjust, camera_residuals, distortion_test,
                                                   information_bundle_adjustment)
    from colmap_screwcal.research.bench_methods import gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()
    for scene in args.scenes:
        for seed in args.seeds:
            run = args.cache / "runs" / scene / args.method
            if not (run / f"seed{seed}.spec.json").exists():
                print(f"{scene} seed {seed}: no cached run", flush=True)
                continue
            spec = json.loads((run / f"seed{seed}.spec.json").read_text())
            gt = gt_from_json(spec["gt"])
            rec = pycolmap.Reconstruction(str(run / f"seed{seed}" / "out" / "sparse" / "0"))

            def errs(r):
                e = pose_errors(r, gt)
                return f"centre {e['median_center_error']:.4g} rot {e['median_rotation_error_deg']:.3g}°"

            extras: dict = {}
            free, _, _ = information_bundle_adjustment(rec, distortion=extras)
            tests = []
            for cid, (e, S) in extras.items():
                t = distortion_test(e, S, camera_residuals(free, cid))
                tests.append(f"camera {cid} {free.cameras[cid].model.name} extra {np.round(e, 5).tolist()} "
                             f"σ {np.round(np.sqrt(np.diag(S)), 5).tolist()} χ² {t['chi2']:.3g} "
                             f"p {chdtrc(len(e), t['chi2']):.3g}; BIC threshold {t['threshold']:.3g} "
                             f"({t['residuals']} residuals): {'drop' if t['dropped'] else 'keep'}")
            lines = [f"{scene} seed {seed}: screwcal {errs(rec)}; all free {errs(free)}"]
            for pp in (False, True):
                zero = pycolmap.Reconstruction(rec)
                for cid, cam in zero.cameras.items():
                    params = np.asarray(cam.params, float).copy()
                    params[list(cam.extra_params_idxs())] = 0.0
                    zero.cameras[cid].params = params
                bundle_adjust(zero, refine_focal=True, refine_principal_point=pp, refine_extra=False)
                cam = next(iter(zero.cameras.values()))
                lines.append(f"  distortion 0, focal{' and principal point' if pp else ''} free: {errs(zero)} "
                             f"params {np.round(cam.params, 2).tolist()}")
            print("\n".join([lines[0], *("  " + t for t in tests), *lines[1:]]), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
