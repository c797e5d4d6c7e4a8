#!/usr/bin/env python
"""Condensed README tables from the benchmark JSON files in docs/ (written by bench_synthetic.py and
bench_strecha.py).  Usage:  python scripts/readme_tables.py  (prints Markdown)."""

from __future__ import annotations

import json
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"
WIDTH = {"full": 3072, "topleft": 2048, "zoom": 1024, "half": 1536}  # image widths of the Strecha crops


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


def strecha() -> str:
    d = json.loads((DOCS / "strecha.json").read_text())
    by: dict = {}
    for r in d["runs"]:
        if "pose" in r:
            by.setdefault((r["scene"], r["crop"]), {})[r["method"]] = r
    cols = [("colmap", "(a) COLMAP"), ("pinhole", "(b) PINHOLE BA"), ("viewgraph", "(c) view graph + global"),
            ("screwcal", "(d) screwcal"), ("screwcal_global", "(d) screwcal + global"), ("oracle", "(e) true K")]
    out = ["| scene / crop | screwcal K before BA: focal, pp (% of w) | "
           + " | ".join(c[1] for c in cols) + " | (d) vs best of a–c | time (a) → (d) |",
           "|---|---|" + "---|" * len(cols) + "---|---|"]

    def pose(r):
        p = r["pose"]
        return p["median_center_error"] * 1000, p["median_rotation_error_deg"]

    for (scene, crop), m in by.items():
        cells = []
        for key, _ in cols:
            if key in m:
                c, rot = pose(m[key])
                reg = "" if m[key]["num_registered"] == m[key]["num_images"] else \
                    f" ({m[key]['num_registered']}/{m[key]['num_images']})"
                cells.append(f"{c:.1f} mm / {rot:.3f}°{reg}")
            else:
                cells.append("–")
        s = m.get("screwcal", {})
        kc = {}
        if s.get("K_calibrated"):
            Kc, Kg = s["K_calibrated"], d["gt_K"][f"{scene}/{crop}"]
            w = WIDTH[crop]
            kc = {"focal_rel": max(abs(Kc[0][0] / Kg[0][0] - 1), abs(Kc[1][1] / Kg[1][1] - 1)),
                  "pp_rel": ((Kc[0][2] - Kg[0][2]) ** 2 + (Kc[1][2] - Kg[1][2]) ** 2) ** 0.5 / w}
        kb = (f"{100 * kc['focal_rel']:.2f} %, {100 * kc['pp_rel']:.2f} %"
              + ("" if s.get("principal_point_determined", True) else " (pp not determined)")) if kc else "–"
        best_c = min(pose(m[k])[0] for k in ("colmap", "pinhole", "viewgraph", "viewgraph_inc") if k in m)
        best_r = min(pose(m[k])[1] for k in ("colmap", "pinhole", "viewgraph", "viewgraph_inc") if k in m)
        ratio = (f"{pose(s)[0] / best_c:.2f}× / {pose(s)[1] / best_r:.2f}×") if s else "–"
        ta = m["colmap"]["time"]["mapping"] if "colmap" in m else float("nan")
        td = (s["time"]["calibration"] + s["time"]["mapping"]) if s else float("nan")
        out.append(f"| {scene} {crop} | {kb} | " + " | ".join(cells) + f" | {ratio} | {ta:.1f} → {td:.1f} s |")
    out += ["", f"{d['date']}, pycolmap {d['versions'].get('pycolmap')}, numpy {d['versions'].get('numpy')}, "
            f"SIFT at {d['max_image_size']} px, {d['num_threads']} threads, seed {d['seed']}. Centre error: median "
            "camera-centre error after a similarity alignment to the ground truth; rotation error: median "
            "pairwise relative-rotation error. Time: features and matching excluded; (d) = calibration + mapping."]
    return "\n".join(out)


if __name__ == "__main__":
    print(synthetic())
    print()
    print(strecha())
