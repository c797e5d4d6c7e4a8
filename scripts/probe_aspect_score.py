#!/usr/bin/env python
"""Probe: the aspect test's score statistic (Gauss–Newton steps) against its likelihood ratio (22nd session).

intrinsics_fusion.aspect_test compares a camera mapped with one focal length (SIMPLE_PINHOLE) with the same camera
as PINHOLE (fx, fy apart) and, where the aspect passes, as RADIAL. FusionOptions.aspect_test_steps = N takes
Gauss–Newton steps of each alternative, at most N, until one changes the statistic by less than 1 (Rao's score
statistic; N = 3 by default); 0 runs each to convergence (the likelihood ratio).
For each benchmark scene cached by scripts/bench_policy.py (``--cache``), a method's model
(``runs/SCENE/METHOD/seedN/out/sparse/0``) is read, every camera set to SIMPLE_PINHOLE (its pinhole part: a camera
with distortion becomes a misfit the test sees, which is also what the probe is for), its two-view tracks held out
as the fusion does, and bundle-adjusted with every intrinsic free (intrinsics_fusion.information_bundle_adjustment);
then aspect_test runs with each ``--steps`` value. Printed per scene: the statistics (LR: the likelihood ratio,
score: the score statistic), the decisions and the seconds each test took.

Example:
  python scripts/probe_aspect_score.py --cache /work/bench_cache --scenes fountain-P11 herzjesu-P8 --steps 0 3
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pycolmap

from colmap_screwcal import intrinsics_fusion as fz
from colmap_screwcal.console import quiet_pycolmap
from colmap_screwcal.research.bench_methods import cached_model


def _as_single_focal(rec: "pycolmap.Reconstruction") -> list[str]:
    models = []
    for cid, cam in list(rec.cameras.items()):
        models.append(cam.model.name)
        p = cam.params
        f = [float(p[i]) for i in cam.focal_length_idxs()]
        cx, cy = (float(p[i]) for i in cam.principal_point_idxs())
        rec.cameras[cid] = pycolmap.Camera(camera_id=cid, model="SIMPLE_PINHOLE", width=cam.width,
                                           height=cam.height, params=[sum(f) / len(f), cx, cy])
    return models


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=Path, nargs="+", required=True)
    ap.add_argument("--scenes", nargs="+", required=True)
    ap.add_argument("--method", default="screwcal")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, nargs="+", default=[0, 3])
    ap.add_argument("--alpha", type=float, default=fz.FusionOptions().alpha)
    args = ap.parse_args(argv)
    quiet_pycolmap()
    cols = " | ".join(f"steps {s}: aspect χ² / radial χ² / freed / s" for s in args.steps)
    print(f"| scene | models as read | threshold | {cols} |")
    print("|---|---|---|" + "---|" * len(args.steps))
    for scene in args.scenes:
        found = cached_model(args.cache, scene, args.method, args.seed)
        if found is None:
            print(f"| {scene} | no model | |" + " |" * len(args.steps))
            continue
        rec = pycolmap.Reconstruction(str(found[1]))
        models = _as_single_focal(rec)
        work, _, _ = fz.hold_out_short_tracks(rec, fz.FusionOptions().min_track_length)
        same: dict = {}
        adjusted, _, _ = fz.information_bundle_adjustment(work, stats=same)
        cells, thr = [], ""
        for s in args.steps:
            t = time.perf_counter()
            _, test = fz.aspect_test(adjusted, same, list(adjusted.cameras), alpha=args.alpha, steps=s)
            dt = time.perf_counter() - t
            thr = f"{test['threshold']:.3g} ({test['dof']} dof)"
            radial = f"{test['radial']['chi2']:.4g}" if "radial" in test else "–"
            kind = "LR" if test["statistic"] == "likelihood ratio" else "score"
            cells.append(f"{test['chi2']:.4g} ({kind}) / {radial} / {'yes' if test['freed'] else 'no'} / {dt:.2f}")
        print(f"| {scene} | {', '.join(sorted(set(models)))} | {thr} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
