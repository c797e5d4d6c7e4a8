#!/usr/bin/env python
"""Probe: the two-view tracks of mapped reconstructions, their noise, and what leaving them out of the last
adjustment does (FusionOptions.min_track_length, 21st session).

For each benchmark scene cached by scripts/bench_policy.py (``--cache``), a method's model
(``runs/SCENE/METHOD/seedN/out/sparse/0`` or ``.../sparse/0``) is read and:

- the residual variance per degree of freedom of its two-view points (4 coordinates, 3 unknowns: 1 dof each) is
  compared with that of the longer tracks (2L − 3 dof each): F = s²(two-view) / s²(longer), with the F
  distribution's upper tail p (the two populations share one noise model under H0);
- the model is adjusted to convergence twice, intrinsics as in ``--refine`` (default: focal length and distortion,
  the principal point held as the model has it): with every point, and with the two-view points deleted (what
  intrinsics_fusion.hold_out_short_tracks leaves out, without its guard for an image resting on them); pose errors
  against the ground truth in the run's spec.

With ``--influence``, each two-view point is also left out alone, and as many random points of the longer tracks
are left out four times (seeded): how much one observation moves a weakly determined principal point.

Example:
  python scripts/probe_short_tracks.py --cache /work/bench_cache --method colmap_pinhole_all \\
      --scenes fountain-P11-zoom herzjesu-P8-zoom orbit
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pycolmap
from scipy.stats import f as f_distribution


def _variance_ratio(rec) -> tuple[int, float, float, float, float]:
    """(two-view points, s² two-view, s² longer, F, p) over squared reprojection residuals per dof."""
    rss, dof, n2 = [0.0, 0.0], [0, 0], 0
    for p in rec.points3D.values():
        length = p.track.length()
        r2 = 0.0
        for el in p.track.elements:
            image = rec.images[el.image_id]
            uv = rec.cameras[image.camera_id].img_from_cam(image.cam_from_world() * p.xyz)
            r2 += float(np.sum((np.asarray(uv) - np.asarray(image.points2D[el.point2D_idx].xy)) ** 2))
        g = 0 if length == 2 else 1
        n2 += g == 0
        rss[g] += r2
        dof[g] += 2 * length - 3
    if not dof[0] or not dof[1]:
        return n2, float("nan"), float("nan"), float("nan"), float("nan")
    s0, s1 = rss[0] / dof[0], rss[1] / dof[1]
    F = s0 / s1
    return n2, s0, s1, F, float(f_distribution.sf(F, dof[0], dof[1]))


def main(argv=None) -> int:
    from colmap_screwcal import intrinsics_fusion as fz
    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.research.bench_methods import cached_model, gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=Path, nargs="+", required=True)
    ap.add_argument("--scenes", nargs="+", required=True)
    ap.add_argument("--method", default="colmap_pinhole_all")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--refine", choices=("focal", "all"), default="focal",
                    help="focal: focal length and distortion refined, principal point held; all: every intrinsic")
    ap.add_argument("--influence", action="store_true", help="leave each two-view point out alone, too")
    args = ap.parse_args(argv)

    def adjust(rec, drop=()):
        r = pycolmap.Reconstruction(rec)
        for pid in drop:
            r.delete_point3D(pid)
        fz.bundle_adjust(r, refine_focal=True, refine_principal_point=args.refine == "all", refine_extra=True)
        return r

    def errors(r, gt) -> str:
        pe = pose_errors(r, gt)
        return f"{pe['median_center_error']:.4g} / {pe['median_rotation_error_deg']:.4g}"

    print("| scene | two-view points | s² two-view / longer px² | F | p | every point: centre / rot ° |"
          " without two-view: centre / rot ° |")
    print("|---|---|---|---|---|---|---|")
    for scene in args.scenes:
        found = cached_model(args.cache, scene, args.method, args.seed)
        if found is None:
            print(f"| {scene} | no cached model | | | | | |")
            continue
        run, d = found
        spec = json.loads((run / f"seed{args.seed}.spec.json").read_text())
        gt = gt_from_json(spec["gt"])
        base = pycolmap.Reconstruction(str(d))
        n2, s0, s1, F, p = _variance_ratio(base)
        short = [pid for pid, q in base.points3D.items() if q.track.length() == 2]
        print(f"| {scene} | {n2} of {base.num_points3D()} | {s0:.3f} / {s1:.3f} | {F:.2f} | {p:.2g} | "
              f"{errors(adjust(base), gt)} | {errors(adjust(base, short), gt)} |", flush=True)
        if args.influence:
            for pid in short:
                r = adjust(base, [pid])
                cam = next(iter(r.cameras.values()))
                print(f"  {scene}: without point {pid} (error {base.points3D[pid].error:.2f} px): {errors(r, gt)}, "
                      f"camera {np.round(cam.params, 2).tolist()}", flush=True)
            rng = np.random.default_rng(0)
            longer = [pid for pid, q in base.points3D.items() if q.track.length() > 2]
            for k in range(4):
                r = adjust(base, list(rng.choice(longer, len(short), replace=False)))
                cam = next(iter(r.cameras.values()))
                print(f"  {scene}: without {len(short)} random longer-track points (#{k}): {errors(r, gt)}, "
                      f"camera {np.round(cam.params, 2).tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
