#!/usr/bin/env python
"""The fusion's tests per run, read from the report.json files of a policy benchmark's cache.

For every screwcal run under CACHE/runs/SCENE/screwcal/seedN/out/report.json and every camera the fusion saw: the
centre test (intrinsics_fusion.centre_test: χ² of the fused principal point against the image centre, and whether it
was held there), the aspect test's χ² and decision, or why neither ran (forward motion, a freed aspect).

Example:
  python scripts/fusion_tests_table.py /work/bench_cache --markdown docs/raw/centre_test_s16.md
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import sys
from pathlib import Path


def rows(cache: Path, scenes: list[str] | None = None) -> list[tuple]:
    out = []
    for f in sorted(cache.glob("runs/*/screwcal/seed*/out/report.json")):
        scene, seed = f.parts[-5], f.parts[-3]
        if scenes and not any(fnmatch.fnmatch(scene, pat) for pat in scenes):
            continue
        try:
            report = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        for cid, cam in sorted(report.get("cameras", {}).items(), key=lambda kv: int(kv[0])):
            fusion = cam.get("fusion")
            if not fusion:
                continue
            centre = fusion.get("centre_test")
            aspect = fusion.get("aspect_test")
            if centre is not None:
                what = f"{centre['chi2']:.1f} | {'held at the centre' if centre['held'] else 'rejected'}"
            elif aspect is not None and aspect.get("freed"):
                what = "– | not tested: aspect freed"
            elif "principal_point_test" in fusion:
                what = "– | not tested: forward motion"
            else:
                what = "– | not tested"
            asp = "–" if aspect is None else f"{aspect['chi2']:.1f} ({'freed' if aspect['freed'] else 'kept'})"
            out.append((scene, seed, cid, what, asp))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("caches", nargs="+", type=Path, help="bench_policy.py --cache folders")
    ap.add_argument("--scenes", nargs="+", help="only these scenes (fnmatch patterns)")
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    lines = ["| scene | seed | camera | centre χ² (2 dof, threshold 9.21) | centre test | aspect χ² |",
             "|---|---|---|---|---|---|"]
    for cache in args.caches:
        for scene, seed, cid, what, asp in rows(cache, args.scenes):
            lines.append(f"| {scene} | {seed} | {cid} | {what} | {asp} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
