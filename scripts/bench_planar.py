#!/usr/bin/env python
"""Plane-dominated pairs (issue 9, item 3): K before mapping with and without the pairs COLMAP labels PLANAR /
PLANAR_OR_PANORAMIC, on the benchmark's cached databases (scripts/bench_policy.py --cache).

For each scene: the configurations of its verified pairs, how many plane-dominated pairs had enough off-plane
support to join (colmap_io.off_plane_support), and the calibration the pipeline hands to the mapper
(stages.calibrate_database, seeds 0 1 2: focal error, principal-point error, stated σ_f, trusted) with
``planar_pairs`` off and on. Ground truth from the scene folder (gt/K.txt).

Example:
  python scripts/bench_planar.py --scenes /work/bench_scenes/facade /work/bench_scenes/facade-crop \\
      --cache /work/bench_cache --json docs/planar_bench.json --markdown docs/planar_bench.md
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pycolmap

from colmap_screwcal import colmap_io, stages
from colmap_screwcal.console import quiet_pycolmap
from colmap_screwcal.options import PipelineOptions


def configurations(db_path: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "db.db"
        shutil.copy(db_path, copy)
        with pycolmap.Database.open(str(copy)) as db:
            _, geoms = db.read_two_view_geometries()
    return dict(Counter(pycolmap.TwoViewGeometryConfiguration(int(g.config)).name for g in geoms))


def run_scene(scene: Path, db_path: Path, seeds) -> dict:
    K = np.loadtxt(scene / "gt" / "K.txt")
    out = {"scene": scene.name, "database": str(db_path), "configurations": configurations(db_path), "runs": []}
    for planar in (False, True):
        read = colmap_io.read_database(db_path, planar=planar, num_workers=1)
        cid = sorted(read.pairs)[0]
        sources = Counter(p.source for p in read.pairs[cid])
        for seed in seeds:
            opts = PipelineOptions(database=db_path, seed=seed, planar_pairs=planar, figure=False).check()
            cc = stages.calibrate_database(db_path, opts)[cid]
            f = 0.5 * (cc.K[0, 0] + cc.K[1, 1])
            out["runs"].append({
                "planar_pairs": planar, "seed": seed, "pairs": len(read.pairs[cid]),
                "off_plane_pairs": int(sources.get(colmap_io.OFF_PLANE_SOURCE, 0)), "skipped": read.skipped,
                "f_err_pct": float(100 * (f / K[0, 0] - 1)),
                "pp_err_px": float(np.hypot(cc.K[0, 2] - K[0, 2], cc.K[1, 2] - K[1, 2])),
                "sigma_f_pct": float(100 * cc.focal_rel_std), "trusted": bool(cc.trusted),
                "within_3sigma": bool(abs(f / K[0, 0] - 1) <= 3 * cc.focal_rel_std),
                "degeneracies": list(cc.degeneracies)})
    return out


def markdown(results: list[dict]) -> str:
    lines = ["# Plane-dominated pairs: K before mapping without / with them (scripts/bench_planar.py)", "",
             "| scene | verified pairs by configuration | planar pairs | pairs used | off-plane pairs joined | "
             "median focal err % | median pp err px | σ_f % | trusted | within 3σ |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        conf = ", ".join(f"{k} {v}" for k, v in sorted(r["configurations"].items()))
        n_planar = sum(v for k, v in r["configurations"].items() if k.startswith("PLANAR"))
        for planar in (False, True):
            runs = [x for x in r["runs"] if x["planar_pairs"] == planar]
            med = lambda k: float(np.median([abs(x[k]) for x in runs]))  # noqa: E731
            lines.append(f"| {r['scene']} | {conf} | {n_planar} | {runs[0]['pairs']} | "
                         f"{runs[0]['off_plane_pairs'] if planar else '(off)'} | {med('f_err_pct'):.2f} | "
                         f"{med('pp_err_px'):.1f} | {med('sigma_f_pct'):.2f} | "
                         f"{sum(x['trusted'] for x in runs)}/{len(runs)} | "
                         f"{sum(x['within_3sigma'] for x in runs)}/{len(runs)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", type=Path, required=True, help="scene folders (gt/K.txt)")
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    quiet_pycolmap()
    results = []
    for scene in args.scenes:
        db = args.cache / "db" / scene.name / "sift1600" / "database.db"
        if not db.is_file():
            print(f"{scene.name}: no cached database at {db}: run scripts/bench_policy.py first", file=sys.stderr)
            return 2
        results.append(run_scene(scene, db, args.seeds))
        print(json.dumps({k: v for k, v in results[-1].items() if k != "runs"}))
    text = markdown(results)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if args.markdown:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
