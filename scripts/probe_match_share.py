"""Per-image share of matched keypoints a model explains, over cached screwcal models (evidence for a pose test).

For every cached screwcal run (bench_policy.py's cache, /work/bench_cache) of the scenes given: for each registered
image, its observations (points2D with a 3D point) over its keypoints that take part in a verified inlier match
with another registered image; one JSON line per run with the model's median share and its lowest image. With
--rms, also each image's RMS reprojection error and the highest against the model's median (the residual-scale
test tried and reverted in the 12th session).

  python scripts/probe_match_share.py OUT.jsonl SCENE [SCENE ...] [--cache /work/bench_cache] [--rms]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def image_rms(rec) -> dict[str, float]:
    """{image name: RMS reprojection error, px} of every registered image of a model."""
    out = {}
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        obs = [p for p in image.points2D if p.has_point3D()]
        if not obs:
            continue
        xy = np.array([p.xy for p in obs], float)
        X = np.array([rec.points3D[p.point3D_id].xyz for p in obs], float)
        pose = image.cam_from_world()
        Xc = X @ np.asarray(pose.rotation.matrix(), float).T + np.asarray(pose.translation, float)
        proj = np.asarray(rec.cameras[image.camera_id].img_from_cam(Xc), float)
        out[image.name] = float(np.sqrt(np.mean(np.sum((proj - xy) ** 2, axis=1))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="JSON lines to write")
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="bench_policy.py's cache")
    ap.add_argument("--rms", action="store_true", help="also the images' RMS reprojection errors")
    args = ap.parse_args(argv)

    import pycolmap
    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.mapping import image_match_shares

    quiet_pycolmap()
    with args.out.open("w") as fh:
        for scene in args.scenes:
            db = args.cache / "db" / scene / "sift1600" / "database.db"
            if not db.is_file():
                continue
            for seed in range(3):
                found = sorted((args.cache / "runs" / scene / "screwcal" / f"seed{seed}").rglob("cameras.bin"))
                if not found:
                    continue
                rec = pycolmap.Reconstruction(str(found[0].parent))  # mapped from a copy of db: its image ids
                shares = {rec.image(i).name: v for i, v in image_match_shares(rec, db).items()}
                med = float(np.nanmedian([v[2] for v in shares.values()]))
                name, (obs, matched, share) = min(shares.items(), key=lambda kv: kv[1][2])
                row = {"scene": scene, "seed": seed, "median_share": med, "min_image": name, "min_obs": obs,
                       "min_matched": matched, "min_share": share, "min_over_median": share / med}
                if args.rms:
                    rms = image_rms(rec)
                    worst = max(rms, key=rms.get)
                    row.update(max_rms_image=worst, max_rms_over_median=rms[worst] / float(np.median(list(rms.values()))))
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                print(scene, seed, f"median {med:.3f} min {name} {obs}/{matched} = {share:.3f} ({share / med:.2f}x)",
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
