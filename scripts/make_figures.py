#!/usr/bin/env python
"""README figures from a demo run: views of the embedded scene, the reconstructed PLY, the calibration plot.

Usage:  screwcal-colmap demo --output /tmp/screwcal-demo && python scripts/make_figures.py /tmp/screwcal-demo
Writes docs/demo_views.png, docs/demo_ply.png and docs/demo_calibration.png.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import cv2  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from colmap_screwcal.demo_scene import fit_planes, load_point_cloud, plane_angles  # noqa: E402


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    run = Path(argv[0] if argv else "screwcal-demo")
    docs = Path(__file__).resolve().parents[1] / "docs"
    docs.mkdir(exist_ok=True)

    views = sorted((run / "images").glob("*.jpg"))[:4]
    fig, axes = plt.subplots(1, len(views), figsize=(4 * len(views), 3.2))
    for ax, v in zip(np.atleast_1d(axes), views):
        ax.imshow(cv2.cvtColor(cv2.imread(str(v)), cv2.COLOR_BGR2RGB))
        ax.set_title(v.name, fontsize=9)
        ax.axis("off")
    fig.suptitle("embedded demo: three textured walls at right angles (4 of the 10 views)")
    fig.tight_layout()
    fig.savefig(docs / "demo_views.png", dpi=80)
    plt.close(fig)

    pts, cols = load_point_cloud(run / "points.ply")
    planes = fit_planes(pts, n_planes=3, seed=0)
    angles = plane_angles([p.normal for p in planes])
    rng = np.random.default_rng(0)
    sel = rng.choice(len(pts), min(len(pts), 6000), replace=False)
    P, C = pts[sel], (cols[sel] / 255.0 if cols is not None else None)
    # look along the corner's diagonal and from above: the three walls show as three faces
    n = np.array([p.normal for p in planes])
    fig = plt.figure(figsize=(10, 4.5))
    for k, (elev, azim) in enumerate([(25, 45), (80, 45)]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.scatter(P[:, 0], P[:, 1], P[:, 2], c=C, s=1.5, depthshade=False)
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect(np.ptp(P, axis=0))
        ax.set_axis_off()
    fig.suptitle("reconstructed PLY (screwcal K, incremental mapper); angles between the fitted walls: "
                 + ", ".join(f"{a:.2f}°" for a in angles))
    fig.tight_layout()
    fig.savefig(docs / "demo_ply.png", dpi=80)
    plt.close(fig)
    shutil.copyfile(run / "calibration.png", docs / "demo_calibration.png")
    print("plane normals", np.round(n, 3).tolist(), "angles", np.round(angles, 3).tolist())


if __name__ == "__main__":
    main()
