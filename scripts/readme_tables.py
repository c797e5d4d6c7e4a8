#!/usr/bin/env python
"""Condensed README tables from the benchmark JSON files in docs/ (written by bench_synthetic.py; the
policy tables come from bench_policy.py's own --markdown).  Usage:  python scripts/readme_tables.py [synthetic|distortion]  (prints Markdown; default both)."""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def synthetic() -> str:
    d = json.loads((DOCS / "bench_synthetic.json").read_text())
    cells = {(r["points"], r["noise_px"]): r for r in d["fig3"]}
    noises = sorted({n for _, n in cells}, reverse=True)
    points = sorted({p for p, _ in cells}, reverse=True)
    out = ["| points \\ mean noise | " + " | ".join(f"{n:g} px" for n in noises) + " |",
           "|---|" + "---|" * len(noises)]
    for p in points:
        row = []
        for n in noises:
            r = cells[(p, n)]
            ours, paper = r["methods"]["screwcal"]["median_error"], r["paper"]
            mark = "" if ours < paper else " ✗"
            row.append(f"**{ours:.3g}** / {paper:.3g}{mark}")
        out.append(f"| {p} | " + " | ".join(row) + " |")
    out += ["", "| points \\ mean noise | " + " | ".join(f"{n:g} px" for n in noises) + " |",
            "|---|" + "---|" * len(noises)]
    for p in points:
        row = []
        for n in noises:
            m = cells[(p, n)]["methods"]
            row.append(f"{m['mc']['median_error']:.3g} / {m['ml']['median_error']:.3g} / "
                       f"{m['screwcal']['median_error'] / m['ml']['median_error']:.1f}×")
        out.append(f"| {p} | " + " | ".join(row) + " |")
    s = d["fig3_summary"]
    out += ["", f"Mean ours/paper over the {s['cells']} cells: **{s['mean_ours_over_paper']:.3f}**; cells below the "
            f"paper: **{s['cells_beating_paper']}/{s['cells']}**."]
    return "\n".join(out)


BASELINES = ("colmap_default", "colmap_pinhole_all", "viewgraph_global")
DISTORTED = ("herzjesu-P8-barrel", "herzjesu-P8-barrel-strong", "herzjesu-P8-pincushion", "fountain-P11-barrel",
             "fountain-P11-barrel-strong", "fountain-P11-pincushion", "facade-barrel",
             "herzjesu-P8-barrel-mild", "fountain-P11-barrel-mild", "herzjesu-P8-barrel-wide", "fountain-P11-barrel-wide")
LENS_SUFFIXES = ("-barrel-strong", "-barrel-mild", "-barrel-wide", "-barrel", "-pincushion")


def distortion_after_mapping() -> str:
    """Issue 10's after-mapping table from docs/policy_bench.json: screwcal's medians over seeds, their ratio to the
    best baseline's medians (each measure on its own), to screwcal on the undistorted control (NAME-plain: the same
    photographs through the same resampling with k = 0) and the median |k1 error|."""
    rows = json.loads((DOCS / "policy_bench.json").read_text())["rows"]
    runs: dict = {}
    for r in rows:
        if r.get("ok"):
            runs.setdefault((r["scene"], r["method"]), []).append(r)

    def med(scene, method, key):
        v = [r[key] for r in runs.get((scene, method), []) if r.get(key) is not None]
        return statistics.median(v) if v else None

    out = ["| scene | centre / rot, screwcal | ratio to COLMAP's best mode | ratio to the undistorted control | k1 error |",
           "|---|---|---|---|---|"]
    for scene in DISTORTED:
        c, t = med(scene, "screwcal", "center_err"), med(scene, "screwcal", "rot_err_deg")
        if c is None:
            continue
        bc = min(x for x in (med(scene, b, "center_err") for b in BASELINES) if x is not None)
        bt = min(x for x in (med(scene, b, "rot_err_deg") for b in BASELINES) if x is not None)
        base = next(scene[: -len(x)] for x in LENS_SUFFIXES if scene.endswith(x))
        cc, ct = med(base + "-plain", "screwcal", "center_err"), med(base + "-plain", "screwcal", "rot_err_deg")
        control = f"{c / cc:.2f} / {t / ct:.2f}" if cc and ct else "–"
        k1e = [abs(r["k1_err"]) for r in runs[(scene, "screwcal")] if r.get("k1_err") is not None]
        first = runs[(scene, "screwcal")][0]
        k1 = first["k1"] - first["k1_err"] if first.get("k1_err") is not None else None  # the truth
        k1s = f"{statistics.median(k1e):.4f}" + (f" ({100 * statistics.median(k1e) / abs(k1):.1f} %)" if k1 else "")
        out.append(f"| {scene} | {c:.3g} / {t:.3g}° | {c / bc:.2f} / {t / bt:.2f} | {control} | {k1s} |")
    return "\n".join(out)


if __name__ == "__main__":
    which = sys.argv[1:] or ["synthetic", "distortion"]
    if "synthetic" in which:
        print(synthetic())
        print()
    if "distortion" in which:
        print(distortion_after_mapping())
        print()
