#!/usr/bin/env python
"""The aspect test's two likelihood ratios on synthetic scenes with a known answer (FusionOptions.test_aspect).

The tests' synthetic database (tests/conftest.py: one camera, 6 images, 640x480, keypoint noise 0.5 px), mapped as
SIMPLE_PINHOLE, then intrinsics_fusion.fuse_reconstruction with its defaults. Cases: a true aspect fy/fx of 0.967,
0.994, 0.998 (fx 900); fx = fy with every keypoint radially distorted by k1 = +0.05 / -0.05 (focal-normalised);
fx = fy undistorted. Prints the aspect's ratio (1 dof), the radial terms' (2 dof; only where the aspect's passes),
whether fx, fy were freed, the final model, and the gauge excess: 2 (C_info − C_free) / σ̂² of the information
bundle adjustment (mapped model, all intrinsics free) against its result adjusted again with no gauge fixed. ``--gauge THREE_POINTS`` repeats it with the information bundle
adjustment's gauge as it was before the 15th session (9 point coordinates held: 2 constraints too many).

Example:
  python scripts/probe_aspect_synthetic.py [--gauge THREE_POINTS]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import pycolmap

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from conftest import make_synthetic_database  # noqa: E402
from test_intrinsics_fusion import _distort_keypoints_radially, _single_focal_copy  # noqa: E402

from colmap_screwcal import intrinsics_fusion as fz  # noqa: E402

CASES = [("fy/fx 0.967", 870 / 900, 0.0), ("fy/fx 0.994", 0.994, 0.0), ("fy/fx 0.998", 0.998, 0.0),
         ("fx=fy, k1 +0.05", 1.0, 0.05), ("fx=fy, k1 -0.05", 1.0, -0.05), ("fx=fy", 1.0, 0.0)]


def _gauge_excess(rec: pycolmap.Reconstruction) -> float:
    """2 (C_info - C_free) / sigma2: how far the information bundle adjustment's optimum lies above the free one
    (its result adjusted again with no gauge fixed); 0 where the gauge holds the 7 similarity dof and no more."""
    same: dict = {}
    work, sigma2, _ = fz.information_bundle_adjustment(rec, stats=same)
    free: dict = {}
    fz.bundle_adjust(pycolmap.Reconstruction(work), refine_focal=True, refine_principal_point=True,
                     refine_extra=True, stats=free)
    return 2.0 * (same["cost"] - free["cost"]) / sigma2


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gauge", choices=("default", "THREE_POINTS"), default="default")
    args = ap.parse_args(argv)
    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    if args.gauge == "THREE_POINTS":
        orig = pycolmap.BundleAdjustmentConfig.fix_gauge
        pycolmap.BundleAdjustmentConfig.fix_gauge = (
            lambda self, g: orig(self, pycolmap.BundleAdjustmentGauge.THREE_POINTS))
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, ratio, k1) in enumerate(CASES):
            K = np.array([[900.0, 0, 331.0], [0, 900.0 * ratio, 236.0], [0, 0, 1]])
            s = make_synthetic_database(Path(tmp) / f"s{i}.db", seed=1, true_K={1: K})
            rec, cid = _single_focal_copy(s, 0.5, 3)
            if k1:
                _distort_keypoints_radially(rec, K, k1)
            final, info = fz.fuse_reconstruction(rec, {cid: None})
            t = info[cid].get("aspect_test", {})
            rad = t.get("radial", {})
            print(f"{args.gauge:12s} {name:16s} aspect chi2 {t.get('chi2', float('nan')):9.2f}  radial chi2 "
                  f"{rad.get('chi2', float('nan')):8.2f}  freed {t.get('freed')}  "
                  f"final {final.cameras[cid].model.name}  gauge excess {_gauge_excess(rec):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
