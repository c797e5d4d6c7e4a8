#!/usr/bin/env python
"""Write the benchmark scene families (colmap_screwcal.research.scenes) in the ground-truth layout of ../shared/data.

Each scene folder holds images/, gt/K.txt, gt/cameras/*.camera, gt/distortion.txt and gt/README.txt, and is read by
colmap_screwcal.research.evaluation.read_strecha_ground_truth. Families: orbit (also orbit-barrel), orbit-long,
facade (also facade-crop, facade-barrel, facade-barrel-crop), forward (also forward-barrel), forward-straight (the street without its turn), courtyard (also courtyard-crop), and distorted copies of the real photographs
fountain-P11, herzjesu-P8, dtu-scan37, kitti-seq1 (NAME-barrel, NAME-pincushion, NAME-barrel-strong; skipped when
../shared/data is absent); portrait, mixed, exif (NAME-exif: the focal length in EXIF, a focal prior for COLMAP, and
NAME-exif-corner: a crop keeping the uncropped EXIF, a wrong prior) and zoom (NAME-zoom-percam: five photographs
magnified, a camera per image: a zoom lens without EXIF) take a photo folder (default in the family); lens-range writes
NAME-barrel-mild (k1 -0.02) and NAME-barrel-wide (k1 -0.25, k2 +0.06) of the two Strecha scenes. The output root must lie outside the repository (the photographs must not be committed).

Examples:
  python scripts/make_scenes.py --out /work/bench_scenes --all
  python scripts/make_scenes.py --out /tmp/scenes --families orbit facade --reduced
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from colmap_screwcal.research import scenes

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def _table(infos: list[dict]) -> str:
    rows = ["| scene | images | size | f (px) | pp (px) | distortion | time (s) |", "|---|---|---|---|---|---|---|"]
    for d in infos:
        f = f"{d['fx']:.1f}" if abs(d["fx"] - d["fy"]) < 1e-6 else f"{d['fx']:.1f} / {d['fy']:.1f}"
        rows.append(f"| {d['name']} | {d['images']} | {d['size'][0]}×{d['size'][1]} | {f} | "
                    f"{d['cx']:.1f}, {d['cy']:.1f} | {d['distortion']} | {d['seconds']:.1f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(scenes.DEFAULT_OUT), help="output root (default %(default)s)")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--all", action="store_true", help="every family")
    g.add_argument("--families", nargs="+", choices=list(scenes.FAMILIES), help="these families")
    ap.add_argument("--reduced", action="store_true", help="the small, fast versions used by the tests")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    out = Path(args.out).resolve()
    try:
        out.relative_to(PROJECT_ROOT)
    except ValueError:
        pass
    else:
        ap.error(f"--out {out} is inside the repository; scene folders (and photo copies) must live outside it")

    fams = list(scenes.FAMILIES) if args.all else args.families
    t0 = time.perf_counter()
    infos = []
    for fam in fams:
        t = time.perf_counter()
        if not args.quiet:
            print(f"== {fam}", flush=True)
        infos += scenes.make_all(out, [fam], reduced=args.reduced, verbose=not args.quiet)
        if not args.quiet:
            print(f"   {fam}: {time.perf_counter() - t:.1f}s", flush=True)
    table = _table(infos)
    print(table)
    print(f"total {time.perf_counter() - t0:.1f}s")
    # index of everything under the output root (merged with what is already there)
    index_path = out / "scenes.json"
    index = {}
    if index_path.is_file():
        try:
            index = {d["name"]: d for d in json.loads(index_path.read_text())}
        except (ValueError, KeyError, TypeError):
            index = {}
    for d in infos:
        index[d["name"]] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
    index_path.write_text(json.dumps(sorted(index.values(), key=lambda d: d["name"]), indent=1))
    (out / "README.md").write_text(
        "# Benchmark scenes\n\nWritten by `scripts/make_scenes.py` (colmap_screwcal.research.scenes). Each folder has "
        "the ground-truth layout of ../shared/data (images/, gt/K.txt, gt/cameras/*.camera, gt/distortion.txt, "
        "gt/README.txt with what the scene represents). Synthetic scenes use COLMAP's pixel convention (pixel centres "
        "at +0.5); the distorted photo copies keep their source K.txt convention. The photo copies are derived from "
        "research benchmarks: use them for benchmarks only, never copy them into the project.\n\n"
        + _table(sorted(index.values(), key=lambda d: d["name"])) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
