#!/usr/bin/env python
"""K before mapping under two settings of the calibration, on the benchmark's cached databases
(scripts/bench_policy.py --cache): the calibration the pipeline hands to the mapper (stages.calibrate_database,
seeds 0 1 2: focal error, principal-point error, stated σ_f, trusted, within 3σ). Ground truth: gt/K.txt.

--compare planar (issue 9, item 3): without / with the pairs COLMAP labels PLANAR / PLANAR_OR_PANORAMIC (how
    many had enough off-plane support to join: colmap_io.off_plane_support).
--compare cap (issue 12): all pairs / at most --max-pairs (default 400) well-spread pairs per camera.

Examples:
  python scripts/bench_k_before.py --compare planar --scenes /work/bench_scenes/facade /work/bench_scenes/facade-crop \\
      --json docs/planar_bench.json --markdown docs/planar_bench.md
  python scripts/bench_k_before.py --compare cap --scenes ../shared/data/kitti-seq1 /work/bench_scenes/forward \\
      --json docs/cap_bench.json --markdown docs/cap_bench.md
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


#: --compare name -> ((label, PipelineOptions overrides) off, (label, overrides) on)
COMPARISONS = {
    "planar": (("without plane-dominated pairs", {"planar_pairs": False}),
               ("with them", {"planar_pairs": True})),
    "cap": (("all pairs", {"max_pairs": 0}), ("capped", {})),
}


def run_scene(scene: Path, db_path: Path, seeds, compare: str, max_pairs: int) -> dict:
    K = np.loadtxt(scene / "gt" / "K.txt")
    out = {"scene": scene.name, "database": str(db_path), "configurations": configurations(db_path), "runs": []}
    for label, over in COMPARISONS[compare]:
        over = {"max_pairs": max_pairs, **over}
        for seed in seeds:
            opts = PipelineOptions(database=db_path, seed=seed, figure=False, **over).check()
            cc = next(iter(stages.calibrate_database(db_path, opts).values()))
            f = 0.5 * (cc.K[0, 0] + cc.K[1, 1])
            out["runs"].append({
                "setting": label, **over, "seed": seed, "pairs": int(cc.num_pairs),
                "off_plane_pairs": int(sum(1 for p in cc.image_pairs if p in _off_plane(db_path, over))),
                "f_err_pct": float(100 * (f / K[0, 0] - 1)),
                "pp_err_px": float(np.hypot(cc.K[0, 2] - K[0, 2], cc.K[1, 2] - K[1, 2])),
                "sigma_f_pct": float(100 * cc.focal_rel_std), "trusted": bool(cc.trusted),
                "within_3sigma": bool(abs(f / K[0, 0] - 1) <= 3 * cc.focal_rel_std),
                "time_s": float(cc.time_s), "degeneracies": list(cc.degeneracies)})
    return out


def _off_plane(db_path: Path, over: dict) -> set:
    """The image pairs whose F came from off-plane matches, for the settings ``over``."""
    key = (str(db_path), over.get("planar_pairs", True), over.get("max_pairs"))
    if key not in _OFF_PLANE:
        read = colmap_io.read_database(db_path, planar=key[1], max_pairs_per_camera=key[2] or None, num_workers=1)
        _OFF_PLANE[key] = {(p.image_id1, p.image_id2) for ps in read.pairs.values() for p in ps
                           if p.source == colmap_io.OFF_PLANE_SOURCE}
    return _OFF_PLANE[key]


_OFF_PLANE: dict = {}


def markdown(results: list[dict], compare: str) -> str:
    lines = [f"# K before mapping: {' / '.join(l for l, _ in COMPARISONS[compare])} (scripts/bench_k_before.py "
             f"--compare {compare})", "",
             "| scene | verified pairs by configuration | setting | pairs used | of them off-plane | "
             "median focal err % | median pp err px | σ_f % | trusted | within 3σ | calibrate_camera s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        conf = ", ".join(f"{k} {v}" for k, v in sorted(r["configurations"].items()))
        for label, _ in COMPARISONS[compare]:
            runs = [x for x in r["runs"] if x["setting"] == label]
            med = lambda k: float(np.median([abs(x[k]) for x in runs]))  # noqa: E731
            lines.append(f"| {r['scene']} | {conf} | {label} | {runs[0]['pairs']} | {runs[0]['off_plane_pairs']} | "
                         f"{med('f_err_pct'):.3g} | {med('pp_err_px'):.3g} | {med('sigma_f_pct'):.3g} | "
                         f"{sum(x['trusted'] for x in runs)}/{len(runs)} | "
                         f"{sum(x['within_3sigma'] for x in runs)}/{len(runs)} | {med('time_s'):.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--compare", choices=sorted(COMPARISONS), required=True)
    ap.add_argument("--scenes", nargs="+", type=Path, required=True, help="scene folders (gt/K.txt)")
    ap.add_argument("--max-pairs", type=int, default=400, help="the cap (default %(default)s)")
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
        results.append(run_scene(scene, db, args.seeds, args.compare, args.max_pairs))
        print(json.dumps({k: v for k, v in results[-1].items() if k != "runs"}))
    text = markdown(results, args.compare)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if args.markdown:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
