#!/usr/bin/env python
"""Condensed README tables from the benchmark JSON files in docs/ (written by bench_synthetic.py; the
policy tables come from bench_policy.py's own --markdown).  Usage:  python scripts/readme_tables.py  (prints Markdown)."""

from __future__ import annotations

import json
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


if __name__ == "__main__":
    print(synthetic())
    print()
