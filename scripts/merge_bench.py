#!/usr/bin/env python
"""Merge policy-benchmark reports (scripts/bench_policy.py --json) scene by scene.

Every scene of a later report replaces that scene in the earlier ones (its rows, scene entry and database: a
scene's methods are only comparable on one database); the medians, ratios and coverage are recomputed.
Reports given with --append add their rows (extra methods, e.g. a --variant) to the merged scenes instead; a
row whose database differs from its scene's is refused. Reports given with --replace do the same, but their rows
replace the merged rows of the same scene and method (a method rerun on the same databases, e.g. screwcal after
a change of the product).

Example:
  python scripts/merge_bench.py docs/policy_bench.json /work/bench_out/kitti.json --out docs/policy_bench.json
  python scripts/merge_bench.py docs/policy_bench.json --append /work/bench_out/fixed.json --out docs/policy_bench.json
  python scripts/merge_bench.py docs/policy_bench.json --replace /work/bench_out/rerun.json --out docs/policy_bench.json
  python scripts/bench_policy.py --from-json docs/policy_bench.json --markdown docs/policy_bench.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_policy  # noqa: E402


def merge(reports: list[dict]) -> dict:
    """The scene-by-scene union of ``reports`` (later ones win), with the summaries recomputed."""
    out = {k: v for k, v in reports[0].items() if k not in ("medians", "ratios", "coverage", "time_ratios")}
    out["rows"] = list(reports[0].get("rows", []))
    for rep in reports[1:]:
        scenes = {r["scene"] for r in rep.get("rows", [])}
        out["rows"] = [r for r in out["rows"] if r["scene"] not in scenes] + list(rep.get("rows", []))
        for key in ("scenes", "databases"):
            out.setdefault(key, {})
            for s in scenes:
                out[key].pop(s, None)
            out[key].update({s: v for s, v in rep.get(key, {}).items() if s in scenes})
        out.setdefault("screwcal_args", {}).update(rep.get("screwcal_args", {}))
        out["seeds"] = sorted(set(out.get("seeds", [])) | set(rep.get("seeds", [])))
        out.setdefault("merged", []).append({"date": rep.get("date"), "scenes": sorted(scenes),
                                             "versions": rep.get("versions")})
    return bench_policy.finalize(out)


def append(report: dict, extra: list[dict], replace: bool = False) -> dict:
    """``report`` with the rows of ``extra`` added (same databases only: ValueError otherwise); with ``replace``
    they replace the report's rows of the same (scene, method)."""
    shas = {}
    for r in report["rows"]:
        if r.get("database_sha1"):
            shas.setdefault(r["scene"], r["database_sha1"])
    if replace:
        rerun = {(r["scene"], r["method"]) for rep in extra for r in rep.get("rows", [])}
        report["rows"] = [r for r in report["rows"] if (r["scene"], r["method"]) not in rerun]
    keys = {bench_policy.row_key(r) for r in report["rows"]}
    for rep in extra:
        for r in rep.get("rows", []):
            if r["scene"] not in shas:
                raise ValueError(f"--append: scene {r['scene']} is not in the merged report")
            if r.get("database_sha1") and r["database_sha1"] != shas[r["scene"]]:
                raise ValueError(f"--append: {r['scene']} {r['method']} ran on another database")
            if bench_policy.row_key(r) not in keys:
                report["rows"].append(r)
        report.setdefault("screwcal_args", {}).update(rep.get("screwcal_args", {}))
    return bench_policy.finalize(report)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reports", nargs="+", type=Path, help="reports, earliest first")
    ap.add_argument("--append", nargs="+", type=Path, default=[], help="reports whose rows are added, not merged")
    ap.add_argument("--replace", nargs="+", type=Path, default=[],
                    help="reports whose rows replace the merged rows of the same scene and method")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    merged = merge([json.loads(p.read_text()) for p in args.reports])
    if args.append:
        merged = append(merged, [json.loads(p.read_text()) for p in args.append])
    if args.replace:
        merged = append(merged, [json.loads(p.read_text()) for p in args.replace], replace=True)
    args.out.write_text(bench_policy.dump_report(merged))
    print(f"{len(merged['rows'])} rows over {len({r['scene'] for r in merged['rows']})} scenes -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
