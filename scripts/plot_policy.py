#!/usr/bin/env python
"""docs/policy.png from a bench_policy.py JSON: screwcal's error over the best COLMAP mode, per scene.

  python scripts/plot_policy.py docs/policy_bench.json docs/policy.png
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    data = json.loads(Path(argv[0]).read_text())
    rows = [r for r in data["ratios"] if r["method"] == "screwcal"]
    if not rows:
        print("error: no screwcal ratios in the JSON", file=sys.stderr)
        return 2
    scenes = [r["scene"] for r in rows]
    cen = np.array([min(r["center_err"]["ratio"], 5.0) for r in rows])
    rot = np.array([min(r["rot_err_deg"]["ratio"], 5.0) for r in rows])
    y = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(rows) + 1.4))
    ax.barh(y - 0.2, cen, 0.38, label="camera centres", color="#3b75af")
    ax.barh(y + 0.2, rot, 0.38, label="rotations", color="#ef8636")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.axvline(1.1, color="r", lw=0.8, ls="--", label="1.1× (the target)")
    ax.set_yticks(y, scenes)
    ax.invert_yaxis()
    ax.set_xlabel("median error: screwcal-colmap / best of COLMAP default, PINHOLE refine-all, view graph + global"
                  "\n(bars clipped at 5×)", fontsize=8)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"screwcal-colmap against COLMAP's own modes (medians over seeds {data.get('seeds')})", fontsize=9)
    fig.tight_layout()
    fig.savefig(argv[1], dpi=110)
    print(f"wrote {argv[1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
