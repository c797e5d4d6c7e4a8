"""Probe (18th session, not adopted): leaving out the observations a final model rejects, with a keypoint-scale
noise model instead of one σ for every observation.

The 16th session's trimming (branch exp-outlier-trim: squared reprojection error beyond σ̂² χ²(2) 99 %, one σ̂ for
every observation) cost courtyard 1.39× / 1.29× and orbit-long 3.0× in rotation; its likely cause, named then and
not isolated, was that SIFT's localisation error grows with the feature's scale, so one threshold cuts valid
large-scale features. This probe measures that cause and the obvious repair on the benchmark's cached runs:

1. the reprojection error against the keypoint's scale (sqrt|det| of the database's affine keypoint shape), by
   scale quintile ("--resid");
2. per run directory: the final model (out/sparse/0) re-adjusted once as the fusion's last stage refined it (from
   report.json: intrinsics held where the fusion held K, principal point held where it held the centre, else all
   free), (a) as it is, (b) after leaving out e² > χ²(2, 0.99) σ̂² with one σ̂² = Σe²/dof, (c) after leaving out
   e² > χ²(2, 0.99) σ²(s) with σ²(s) = a + b s² fitted by least squares to e²/2 (refitted twice on the
   observations it accepts, scaled by 2n/dof like σ̂²). A point left with fewer than two observations goes.
   Pose errors against the run's ground truth (its spec.json).

    python scripts/probe_scale_trim.py [--resid] [--held] RUN_DIR [RUN_DIR ...]

--held adds (d), (e): (b) and (c) re-adjusted with every intrinsic parameter held at the final model's.

RUN_DIR: a bench_policy.py run of the screwcal method (…/runs/SCENE/screwcal/seedN). Raw output of the 18th
session: docs/raw/scale_trim_probe_s18.md.
"""
from __future__ import annotations

import json
import sys

import numpy as np

import colmap_screwcal  # noqa: F401  (first: zlib before pycolmap)
import pycolmap
from scipy.special import chdtri

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2
from colmap_screwcal.intrinsics_fusion import bundle_adjust  # noqa: E402
from colmap_screwcal.research.bench_methods import gt_from_json  # noqa: E402
from colmap_screwcal.research.evaluation import pose_errors  # noqa: E402

QUANTILE = float(chdtri(2, 0.01))  # χ²(2) 99 %


def squared_errors(rec):
    """(e² (n,) px², obs (n, 3): point3D_id, image_id, point2D_idx) of every observation of ``rec``."""
    errs, obs = [], []
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        ids = [(i, p.point3D_id) for i, p in enumerate(image.points2D) if p.has_point3D()]
        idx = np.array([i for i, _ in ids], np.int64)
        pids = np.array([q for _, q in ids], np.int64)
        X = np.array([rec.points3D[int(q)].xyz for q in pids], float)
        T = image.cam_from_world().matrix()
        uv = np.asarray(rec.cameras[image.camera_id].img_from_cam(X @ T[:, :3].T + T[:, 3]), float)[:, :2]
        xy = np.array([image.points2D[int(i)].xy for i in idx], float)
        errs.append(np.sum((uv - xy) ** 2, axis=1))
        obs.append(np.column_stack([pids, np.full(len(idx), image_id), idx]))
    return np.concatenate(errs), np.concatenate(obs)


def keypoint_scales(rec, obs, database):
    """The SIFT scale (sqrt|det| of the affine shape) of every observation's keypoint."""
    scale = np.zeros(len(obs))
    with pycolmap.Database.open(database) as db:
        by_name = {im.name: im.image_id for im in db.read_all_images()}
        for image_id in np.unique(obs[:, 1]):
            kp = db.read_keypoints(by_name[rec.image(int(image_id)).name])
            s = np.sqrt(np.abs(kp[:, 2] * kp[:, 5] - kp[:, 3] * kp[:, 4]))
            m = obs[:, 1] == image_id
            scale[m] = s[obs[m, 2]]
    return scale


def dof(rec, n):
    return max(2 * n - 3 * rec.num_points3D() - 6 * rec.num_reg_images(), 1)


def scale_variance(e2, scale, rec):
    A = np.column_stack([np.ones_like(scale), scale ** 2])
    keep = np.ones(len(e2), bool)
    for _ in range(3):
        c = np.maximum(np.linalg.lstsq(A[keep], e2[keep] / 2, rcond=None)[0], [1e-6, 0.0])
        var = A @ c
        keep = e2 <= QUANTILE * var
    return var * 2 * len(e2) / dof(rec, len(e2)), c


def leave_out(rec, e2, obs, var):
    removed = 0
    for k in np.flatnonzero(e2 > QUANTILE * var):
        pid, image_id, idx = (int(v) for v in obs[k])
        if pid not in rec.points3D:
            continue
        if rec.points3D[pid].track.length() > 2:
            rec.delete_observation(image_id, idx)
        else:
            rec.delete_point3D(pid)
        removed += 1
    return removed


def main(argv):
    resid, held_too = "--resid" in argv, "--held" in argv
    for run in [a for a in argv if a not in ("--resid", "--held")]:
        spec = json.load(open(run + ".spec.json"))
        report = json.load(open(run + "/out/report.json"))
        gt = gt_from_json(spec["gt"])
        fusion = [c.get("fusion") or {} for c in report["cameras"].values()]
        centre = any(f.get("centre_held") for f in fusion)
        held = any(f.get("held_fixed") for f in fusion) and not centre
        refine = dict(refine_focal=not held, refine_principal_point=not (held or centre), refine_extra=True)
        base = pycolmap.Reconstruction(run + "/out/sparse/0")
        e2, obs = squared_errors(base)
        scale = keypoint_scales(base, obs, run + "/database.db")
        name = run.split("/runs/")[-1]
        if resid:
            q = np.quantile(scale, [0, .25, .5, .75, .9, 1])
            print(f"{name}: {len(e2)} observations; rms reprojection error by keypoint scale:")
            for lo, hi in zip(q[:-1], q[1:]):
                m = (scale >= lo) & (scale <= hi)
                print(f"   scale {lo:6.2f}-{hi:6.2f} px: rms {np.sqrt(e2[m].mean()):.3f} px, beyond the uniform "
                      f"99 % threshold {np.mean(e2[m] > QUANTILE * e2.sum() / dof(base, len(e2))):.3f}")
            continue
        e0 = pose_errors(base, gt)
        cols = [f"{name:36s} refine {'f' if refine['refine_focal'] else '-'}"
                f"{'p' if refine['refine_principal_point'] else '-'}e  final "
                f"{e0['median_center_error']:.5f}/{e0['median_rotation_error_deg']:.4f}"]
        variants = ("as-is", "uniform", "scale") + (("uniform-held", "scale-held") if held_too else ())
        for variant in variants:
            rec = pycolmap.Reconstruction(base)
            if variant.startswith("uniform"):
                n = leave_out(rec, e2, obs, np.full(len(e2), e2.sum() / dof(base, len(e2))))
            elif variant.startswith("scale"):
                n = leave_out(rec, e2, obs, scale_variance(e2, scale, base)[0])
            else:
                n = 0
            bundle_adjust(rec, num_threads=2, **(refine if not variant.endswith("-held") else
                                                dict(refine_focal=False, refine_principal_point=False,
                                                     refine_extra=False)))
            e = pose_errors(rec, gt)
            cols.append(f"{variant} -{n} {e['median_center_error']:.5f}/{e['median_rotation_error_deg']:.4f}")
        print("  ".join(cols), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
