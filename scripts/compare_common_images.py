#!/usr/bin/env python
"""Pose errors on the images two methods both register (a benchmark refinement, 19th session).

scripts/bench_policy.py compares each method's median centre and rotation error over the images *it* registers.
Where a mode registers fewer images (kitti-seq1-corner: COLMAP's PINHOLE refine-all 37 of 51), its error is taken
over an easier subset, and the ratio compares two different sets. Here, for each COLMAP mode B, each seed s and
a method M (default screwcal): the images M and B both register in seed s, the ground truth restricted to them,
both models aligned and scored on that set alone (research.evaluation.pose_errors); then medians over seeds.

Reads bench_policy.py's cache: RUN = CACHE/runs/SCENE/METHOD/seedS, the model in RUN/out/sparse/0 (screwcal) or
RUN/sparse/0 (the modes), the ground truth in RUN.spec.json.

  python scripts/compare_common_images.py kitti-seq1-corner --cache /work/bench_cache5 [--markdown FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

MODES = ("colmap_default", "colmap_pinhole_all", "viewgraph_global")


def _model(run: Path):
    import pycolmap

    for sub in ("out/sparse/0", "sparse/0"):
        if (run / sub / "images.bin").exists() or (run / sub / "images.txt").exists():
            return pycolmap.Reconstruction(str(run / sub))
    return None


def _names(rec) -> set[str]:
    return {img.name for img in rec.images.values() if img.has_pose}


def compare(cache: Path, scene: str, method: str, seeds: list[int]) -> list[dict]:
    """One row per COLMAP mode: the medians over seeds of both methods' errors on their common images."""
    from colmap_screwcal.research.evaluation import pose_errors

    rows = []
    for mode in MODES:
        per_seed = []
        for seed in seeds:
            a_run, b_run = (cache / "runs" / scene / m / f"seed{seed}" for m in (method, mode))
            spec = a_run.with_suffix(".spec.json")
            if not spec.exists() or not b_run.with_suffix(".spec.json").exists():
                continue
            gt_all = {k: (np.array(v[0]), np.array(v[1]), v[2]) for k, v in json.loads(spec.read_text())["gt"].items()}
            a, b = _model(a_run), _model(b_run)
            if a is None or b is None:
                continue
            common = _names(a) & _names(b) & set(gt_all)
            gt = {n: gt_all[n] for n in common}
            ea, eb = pose_errors(a, gt), pose_errors(b, gt)
            per_seed.append({"seed": seed, "common": len(common), "a_registered": len(_names(a)),
                             "b_registered": len(_names(b)),
                             "a_centre": ea["median_center_error"], "b_centre": eb["median_center_error"],
                             "a_rot": ea["median_rotation_error_deg"], "b_rot": eb["median_rotation_error_deg"]})
        if not per_seed:
            continue
        med = {k: statistics.median(r[k] for r in per_seed)
               for k in ("common", "a_registered", "b_registered", "a_centre", "b_centre", "a_rot", "b_rot")}
        rows.append({"scene": scene, "method": method, "mode": mode, "seeds": per_seed, **med,
                     "centre_ratio": med["a_centre"] / med["b_centre"], "rot_ratio": med["a_rot"] / med["b_rot"]})
    return rows


def markdown(rows: list[dict]) -> str:
    out = ["| scene | mode | images (method / mode / common) | method centre | mode centre | ratio | method rot ° "
           "| mode rot ° | ratio |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['scene']} | {r['mode']} | {r['a_registered']:g} / {r['b_registered']:g} / {r['common']:g} | "
                   f"{r['a_centre']:.3g} | {r['b_centre']:.3g} | {r['centre_ratio']:.2f} | {r['a_rot']:.3g} | "
                   f"{r['b_rot']:.3g} | {r['rot_ratio']:.2f} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="bench_policy.py's cache")
    ap.add_argument("--method", default="screwcal")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)

    from colmap_screwcal.console import quiet_pycolmap

    quiet_pycolmap()
    rows = [r for scene in args.scenes for r in compare(args.cache, scene, args.method, args.seeds)]
    md = markdown(rows)
    print(md, end="")
    for r in rows:
        for s in r["seeds"]:
            print(f"  {r['scene']} {r['mode']} seed {s['seed']}: common {s['common']}; {r['method']} "
                  f"{s['a_centre']:.4g} / {s['a_rot']:.4g}°, {r['mode']} {s['b_centre']:.4g} / {s['b_rot']:.4g}°")
    if args.markdown:
        args.markdown.write_text(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
