#!/usr/bin/env python
"""Diagnostics behind measured claims of README.md, on the benchmark cache (scripts/bench_policy.py's layout).

Subcommands (each prints its raw numbers; nothing in the cache is modified, databases are read on private copies):

  epipolar-cost      the robust (Cauchy) Sampson cost of each reconstruction over all verified matches of the
                     database, beside its centre / rotation errors: does the lowest cost pick the best model?
      python scripts/diagnostics.py epipolar-cost forward screwcal screwcal-incr viewgraph_global
  recentre-division  re-centre the division distortion model at the calibrated principal point and re-calibrate,
                     round after round: does the principal point move towards the truth?
      python scripts/diagnostics.py recentre-division forward-barrel --rounds 4
  pp-clustered       the calibration's stated σ of the principal point beside its cluster-robust σ
                     (CameraCalibration.principal_point_cov_clustered), its error against the truth, and the χ²
                     with which it rejects (or not) the principal point the mapping held
      python scripts/diagnostics.py pp-clustered forward-barrel kitti-seq1 forward kitti-seq1-barrel --seeds 0 1 2
  distortion-test    the F's distortion test per scene: λ̂ ± σ_λ, detected, ruled out, the model it leads to
      python scripts/diagnostics.py distortion-test orbit orbit-barrel dtu-scan37-barrel fountain-P11
  drop-k2            screwcal's final model re-adjusted as RADIAL and as SIMPLE_RADIAL (k2 dropped): errors and
                     bundle adjustment's z-score of k2
      python scripts/diagnostics.py drop-k2 herzjesu-P8-barrel --seeds 0 1 2
  residual-distortion  each run's final model re-adjusted as RADIAL (focal, principal point, k1, k2 free): the
                     distortion the pixels carry, k1 ± σ, k2 ± σ (bundle adjustment's covariance), the radial
                     displacement it makes at the image corner, and the errors before and after
      python scripts/diagnostics.py residual-distortion herzjesu-P8 fountain-P11 --methods colmap_default

Layout (``--cache``, default /work/bench_cache): databases CACHE/db/SCENE/sift1600/database.db; runs
CACHE/runs/SCENE/METHOD/seedN with seedN.result.json and seedN.spec.json beside them. The true K of a scene is
read from SCENE/gt/K.txt under the first of ``--scene-roots`` that has it (/work/bench_scenes, /work/shared/data).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pycolmap

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colmap_screwcal import distortion, intrinsics_fusion, stages  # noqa: E402
from colmap_screwcal.research import evaluation, model_selection  # noqa: E402
from colmap_screwcal.camera_calibration import CameraCalibrationOptions  # noqa: E402
from colmap_screwcal.options import PipelineOptions  # noqa: E402
from colmap_screwcal.research.bench_methods import evaluate, gt_from_json  # noqa: E402
from colmap_screwcal.research.evaluation import read_strecha_ground_truth  # noqa: E402

SCENE_ROOTS = (Path("/work/bench_scenes"), Path("/work/shared/data"))


def database_of(cache: Path, scene: str) -> Path:
    return cache / "db" / scene / "sift1600" / "database.db"


@contextlib.contextmanager
def private_database(path: Path):
    """A temporary copy of a database (with its -wal file): pycolmap migrates a database in place on open."""
    with tempfile.TemporaryDirectory(prefix="diagnostics-") as tmp:
        copy = Path(tmp) / "database.db"
        shutil.copyfile(path, copy)
        if Path(str(path) + "-wal").is_file():
            shutil.copyfile(str(path) + "-wal", str(copy) + "-wal")
        yield copy


def true_K(scene: str, roots) -> np.ndarray:
    """The scene's ground-truth K; for a benchmark crop NAME-KIND (evaluation.CROP_KINDS) of a scene NAME, the
    source's K cropped as bench_policy.py crops it."""
    for root in roots:
        if (Path(root) / scene / "gt" / "K.txt").is_file():
            return read_strecha_ground_truth(Path(root) / scene)[0]
    source, _, kind = scene.rpartition("-")
    if source and kind in evaluation.CROP_KINDS and kind != "full":
        for root in roots:
            if (Path(root) / source / "gt" / "K.txt").is_file():
                K, gt = read_strecha_ground_truth(Path(root) / source)
                return evaluation.crop_K(K, kind, next(iter(gt.values()))[2])[0]
    raise SystemExit(f"no ground truth K for {scene} under {', '.join(map(str, roots))}")


def sparse_dir(run: Path) -> Path | None:
    """The reconstruction of a run: run/out/sparse/0, run/sparse/0 or any folder below run with cameras.bin."""
    for d in (run / "out" / "sparse" / "0", run / "sparse" / "0"):
        if d.is_dir():
            return d
    found = sorted(run.rglob("cameras.bin"))
    return found[0].parent if found else None


def calibrate(database: Path, seed: int = 0) -> dict:
    """stages.calibrate_database with the pipeline's defaults (and ``seed``, the CLI's --seed), on a private copy."""
    with private_database(database) as db:
        return stages.calibrate_database(db, PipelineOptions(database=db, seed=seed).check())


def pose_errors(rec, scene: dict, gt) -> dict:
    r = evaluate(rec, scene, gt)
    return {k: r[k] for k in ("center_err", "rot_err_deg", "f_err_pct", "pp_err_px")}


def epipolar_cost(cache: Path, scene: str, methods, seeds, tau: float = 1.0) -> list[dict]:
    """The epipolar (Sampson) cost of each run's model over all verified matches, beside its pose errors.

    The cost is colmap_screwcal.research.model_selection.epipolar_cost. Claim (README, shortfalls): it does not
    pick the better of the incremental and the global mapper's models (the street's global models after the
    fusion: the lowest cost, 1.4× the rotation error). Prints each run, then per group (all runs, each seed) the
    relative spread of the costs and the lowest-cost model's rotation error against the group's lowest (only
    models over the same pairs)."""
    pairs = model_selection.read_verified_matches(database_of(cache, scene))
    print(f"{scene}: {len(pairs)} verified pairs with 15+ inlier matches, τ = {tau} px")
    rows = []
    for method in methods:
        if not (cache / "runs" / scene / method).is_dir():
            print(f"{scene} {method}: no runs, skipped")
            continue
        for seed in seeds:
            run = cache / "runs" / scene / method / f"seed{seed}"
            sp, res_path = sparse_dir(run), run.parent / f"seed{seed}.result.json"
            if sp is None or not res_path.is_file():
                print(f"{scene} {method:20s} seed {seed}: no model / result")
                continue
            res = json.loads(res_path.read_text())
            rec = pycolmap.Reconstruction(str(sp))
            ec = model_selection.epipolar_cost(rec, pairs, tau_px=tau)
            c, n, npairs, nreg = ec.cost, ec.num_matches, ec.num_pairs, rec.num_reg_images()
            rows.append({"method": method, "seed": seed, "cost": c, "pairs": npairs, "rot": res.get("rot_err_deg")})
            print(f"{scene} {method:20s} seed {seed} reg {nreg:3d} pairs {npairs:4d} cost {c:10.1f} per-obs "
                  f"{c / max(n, 1):.5f}  centre {res.get('center_err'):.5f} rot {res.get('rot_err_deg'):.5f}")
    most = max((r["pairs"] for r in rows), default=0)
    for label, group in [("all runs", rows)] + [(f"seed {s}", [r for r in rows if r["seed"] == s]) for s in seeds]:
        group = [r for r in group if r["pairs"] == most]  # only costs over the same pairs compare
        if len(group) < 2:
            continue
        costs = np.array([r["cost"] for r in group])
        best, rot_min = group[int(np.argmin(costs))], min(r["rot"] for r in group)
        print(f"{scene} {label} ({len(group)} models over {most} pairs): cost spread (max − min) / min "
              f"{100 * (costs.max() - costs.min()) / costs.min():.3f} %; lowest cost {best['method']} seed "
              f"{best['seed']}, rot {best['rot']:.5f}° = {best['rot'] / rot_min:.2f}× the lowest ({rot_min:.5f}°)")
    return rows


@contextlib.contextmanager
def division_centre(centre):
    """The division model centred at ``centre`` (pixels) instead of the image centre; None: unchanged.

    The product has no option for it, so two things are patched for the duration (and restored after):
    ``DivisionModel.centre`` (used by undistort_points / distort_points), and ``distortion._prepare_pairs``,
    which normalises the estimation's points by (x − (w/2, h/2)) / s: its input is shifted by (w/2, h/2) − c,
    so that it normalises by (x − c) / s without a copy of its code."""
    if centre is None:
        yield
        return
    c = np.asarray(centre, float)
    orig_centre, orig_prepare = distortion.DivisionModel.centre, distortion._prepare_pairs

    def prepare(correspondences, size, opt):
        shift = np.array([size[0] / 2.0, size[1] / 2.0]) - c
        return orig_prepare([(np.asarray(x1, float) + shift, np.asarray(x2, float) + shift)
                             for x1, x2 in correspondences], size, opt)

    distortion.DivisionModel.centre = property(lambda self: c.copy())
    distortion._prepare_pairs = prepare
    try:
        yield
    finally:
        distortion.DivisionModel.centre, distortion._prepare_pairs = orig_centre, orig_prepare


def recentre_division(cache: Path, scene: str, truth: np.ndarray, rounds: int = 4) -> list[np.ndarray]:
    """The calibrated principal point when the division model is re-centred at it, round after round.

    Measures whether the division model's fixed centre (the image centre) is what biases the calibrated
    principal point of a distorted capture (README: forward-barrel's is 7 px off at a stated σ of 1 px).
    Round 0 calibrates as the product does; each next round centres the model at the previous round's
    principal point and calibrates again (stages.calibrate_database, defaults). Prints pp, error, σ, f, λ."""
    centre, pps = None, []
    for it in range(rounds):
        with division_centre(centre):
            cals = calibrate(database_of(cache, scene))
        cc = cals[min(cals)]
        pp, m = cc.K[:2, 2].copy(), cc.distortion
        lam = "none" if m is None else f"{m.lam:.4f}"
        where = "image centre" if centre is None else f"({centre[0]:.1f}, {centre[1]:.1f})"
        print(f"{scene} round {it} division centre {where} -> pp ({pp[0]:.1f}, {pp[1]:.1f}) err "
              f"{np.linalg.norm(pp - truth):.1f} px (dx {pp[0] - truth[0]:+.1f}, dy {pp[1] - truth[1]:+.1f}; σ "
              f"{cc.K_std[0, 2]:.1f}, {cc.K_std[1, 2]:.1f}) f {cc.K[0, 0]:.1f} λ {lam} trusted {cc.trusted}",
              flush=True)
        pps.append(pp)
        centre = pp
    return pps


def pp_clustered(cache: Path, scene: str, truth: np.ndarray, seeds=(0,)) -> dict:
    """The calibration's stated σ of the principal point beside its cluster-robust σ and its actual error.

    Claims (README and CameraCalibrationOptions.cluster_groups): in forward motion the Jacobian's σ is
    optimistic (a sequence's pairs share images) and the cluster-robust σ over image blocks is nearer the error; and
    the fusion moves the principal point only where the F's reject the one the mapping held, the stored camera's
    (the "held" χ², 2 dof, against its 1 % threshold: intrinsics_fusion.principal_point_test). Prints the
    product's own fields (K_std, principal_point_cov_clustered, principal_point_test_covariance), per seed (the
    calibration's voting seed, the CLI's --seed)."""
    for seed in seeds:
        cals = calibrate(database_of(cache, scene), seed)
        for cid, cc in cals.items():
            pp, J = cc.K[:2, 2], cc.principal_point_cov_clustered
            jack = "n/a (not forward motion)" if J is None else "({:.2f}, {:.2f})".format(*np.sqrt(np.diag(J)))
            S = cc.principal_point_test_covariance()
            test = np.sqrt(np.diag(S))
            held = np.asarray(cc.camera.K, float)[:2, 2]
            h = intrinsics_fusion.consistency_test(pp, S, held, np.zeros((2, 2)), intrinsics_fusion.FusionOptions().alpha)
            print(f"{scene} seed {seed} camera {cid}: pp ({pp[0]:.1f}, {pp[1]:.1f}) err ({pp[0] - truth[0]:+.1f}, "
                  f"{pp[1] - truth[1]:+.1f}) px; σ (cx, cy) stated ({cc.K_std[0, 2]:.2f}, {cc.K_std[1, 2]:.2f}) "
                  f"clustered (G={CameraCalibrationOptions().cluster_groups}) {jack} test ({test[0]:.2f}, "
                  f"{test[1]:.2f}); held ({held[0]:.1f}, {held[1]:.1f}) err ({held[0] - truth[0]:+.1f}, "
                  f"{held[1] - truth[1]:+.1f}) χ² {h['chi2']:.2f} / {h['threshold']:.2f} "
                  f"{'rejected' if not h['consistent'] else 'not rejected'}; forward motion {cc.forward_motion}, "
                  f"{cc.pairs_used} pairs used", flush=True)
    return cals


# ------------------------------------------------------------------------------------------ distortion-test

def distortion_test(cache: Path, scenes) -> list[dict]:
    """The F's distortion test of each scene's camera: λ̂ ± σ_λ, detected, ruled out (equivalence test).

    Claim (README policy step 2 and DivisionModel.ruled_out): a camera loses its distortion term only where every
    λ within 3σ_λ moves the image corner by less than 0.5 %; the undistorted scenes are ruled out, the orbit with
    a lens (orbit-barrel) and the barrel DTU copy are neither detected nor ruled out."""
    opt = distortion.DistortionOptions()
    rows = []
    for scene in scenes:
        for cid, cc in calibrate(database_of(cache, scene)).items():
            m = cc.distortion_test
            if m is None:
                print(f"{scene} camera {cid}: no distortion test (the camera stores its distortion)")
                continue
            half = opt.detection_sigmas * m.lam_std

            def corner(lam: float) -> float:  # per cent
                return 100 * distortion.corner_shift_fraction(lam, m.image_size)

            bound = max(corner(m.lam_estimate - half), corner(m.lam_estimate + half))
            print(f"{scene:26s} camera {cid}: λ̂ {m.lam_estimate:+.4f} σ {m.lam_std:.4f} z "
                  f"{abs(m.lam_estimate) / m.lam_std:5.1f} corner {corner(m.lam_estimate):.2f} % (3σ bound "
                  f"{bound:.2f} %) present {m.present} ruled out {m.ruled_out}; trusted {cc.trusted}, forward "
                  f"motion {cc.forward_motion}, PINHOLE {cc.distortion_absent}", flush=True)
            rows.append({"scene": scene, "camera": cid, "lam": m.lam_estimate, "std": m.lam_std,
                         "present": m.present, "ruled_out": m.ruled_out})
    return rows


# ------------------------------------------------------------------------------------------------ drop-k2

def drop_k2(cache: Path, scene_name: str, seeds) -> list[dict]:
    """screwcal's final model re-adjusted as RADIAL and as SIMPLE_RADIAL (k2 dropped): errors and k2's z-score.

    Claim (README, "measured and not adopted"): dropping k2 lowers herzjesu-P8-barrel's rotation error, but
    bundle adjustment states k2 at ~8σ. Each seed's final model (RUN/out/sparse/0, RADIAL) is bundle-adjusted
    again (focal, principal point, distortion free; intrinsics_fusion.bundle_adjust with its covariance)."""
    rows = []
    for seed in seeds:
        run = cache / "runs" / scene_name / "screwcal" / f"seed{seed}"
        spec = json.loads((run.parent / f"seed{seed}.spec.json").read_text())
        scene, gt = spec["scene"], gt_from_json(spec["gt"])
        rec0 = pycolmap.Reconstruction(str(run / "out" / "sparse" / "0"))
        cid0 = min(rec0.cameras)
        e = pose_errors(rec0, scene, gt)
        print(f"{scene_name} seed {seed} as run ({rec0.cameras[cid0].model_name}) rot {e['rot_err_deg']:.4f} "
              f"centre {e['center_err']:.5f} f {e['f_err_pct']:.2f}% pp {e['pp_err_px']:.1f}px")
        for model in ("RADIAL", "SIMPLE_RADIAL"):
            rec = pycolmap.Reconstruction(rec0)
            for cid in list(rec.cameras):
                cam = rec.cameras[cid]
                if cam.model_name != "RADIAL":
                    raise SystemExit(f"{run}: camera {cid} is {cam.model_name}, not RADIAL")
                p = list(np.asarray(cam.params, float))
                new = pycolmap.Camera(model=model, width=cam.width, height=cam.height,
                                      params=p if model == "RADIAL" else p[:4])
                new.camera_id = cid
                rec.cameras[cid] = new
            sigma2, covs = intrinsics_fusion.bundle_adjust(rec, refine_focal=True, refine_principal_point=True,
                                                           refine_extra=True, covariance=True)
            e = pose_errors(rec, scene, gt)
            cam, extra = rec.cameras[cid0], ""
            if model == "RADIAL" and cid0 in covs:
                cov, var = covs[cid0]
                i = var.index(list(cam.extra_params_idxs())[1])
                k2, s = cam.params[list(cam.extra_params_idxs())[1]], np.sqrt(cov[i, i])
                extra = f" k2 {k2:.4f} σ {s:.4f} z {k2 / s:.1f}"
            print(f"{scene_name} seed {seed} {model:13s} rot {e['rot_err_deg']:.4f} centre {e['center_err']:.5f} "
                  f"f {e['f_err_pct']:.2f}% pp {e['pp_err_px']:.1f}px params "
                  f"{[round(float(x), 4) for x in cam.params]}{extra} σ² {sigma2:.4f}", flush=True)
            rows.append({"seed": seed, "model": model, **e})
    return rows


# ------------------------------------------------------------------------------------ residual-distortion

def residual_distortion(cache: Path, scene_name: str, methods, seeds, model: str = "RADIAL") -> list[dict]:
    """Each run's final model re-adjusted as RADIAL: the radial distortion its pixels carry, with its σ.

    Claim (README, issue 10's k1 target): the "undistorted" herzjesu-P8 photographs carry a residual radial
    distortion of their own, so a copy rendered through a lens of k1 shows the composition of both (to first
    order k1 + k1_residual). Each run's model (first camera; SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL or RADIAL)
    becomes RADIAL at the mean of its focal lengths, its principal point and its k1 (0 without one), k2 = 0, and
    is bundle-adjusted with every intrinsic free (intrinsics_fusion.bundle_adjust with its covariance).
    ``model`` SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL or OPENCV instead: the controls (the same re-adjustment with
    no distortion and one focal length or two, with k1 alone, with k1, k2 and fx ≠ fy plus tangential terms)."""
    rows = []
    for method in methods:
        for seed in seeds:
            run = cache / "runs" / scene_name / method / f"seed{seed}"
            spec_path = run.parent / f"seed{seed}.spec.json"
            sparse = sparse_dir(run)
            if sparse is None or not spec_path.is_file():
                print(f"{scene_name} {method} seed {seed}: no run in {run}", flush=True)
                continue
            spec = json.loads(spec_path.read_text())
            scene, gt = spec["scene"], gt_from_json(spec["gt"])
            rec = pycolmap.Reconstruction(str(sparse))
            cid = min(rec.cameras)
            cam = rec.cameras[cid]
            before = pose_errors(rec, scene, gt)
            K = np.asarray(cam.calibration_matrix(), float)
            extra = list(np.asarray(cam.params, float)[list(cam.extra_params_idxs())])
            k = (extra + [0.0, 0.0])[:2] if cam.model_name in ("SIMPLE_RADIAL", "RADIAL") else [0.0, 0.0]
            f_mean = (K[0, 0] + K[1, 1]) / 2
            params = {"RADIAL": [f_mean, K[0, 2], K[1, 2], *k], "SIMPLE_RADIAL": [f_mean, K[0, 2], K[1, 2], k[0]],
                      "PINHOLE": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
                      "SIMPLE_PINHOLE": [f_mean, K[0, 2], K[1, 2]],
                      "OPENCV": [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *k, 0.0, 0.0]}[model]
            new = pycolmap.Camera(model=model, width=cam.width, height=cam.height, params=params)
            new.camera_id = cid
            rec.cameras[cid] = new
            sigma2, covs = intrinsics_fusion.bundle_adjust(rec, refine_focal=True, refine_principal_point=True,
                                                           refine_extra=True, covariance=True)
            after = pose_errors(rec, scene, gt)
            adj = rec.cameras[cid]
            Ka = np.asarray(adj.calibration_matrix(), float)
            f, cx, cy = (Ka[0, 0] + Ka[1, 1]) / 2, Ka[0, 2], Ka[1, 2]
            ex = list(adj.extra_params_idxs())[:2]
            k1, k2 = ([float(adj.params[i]) for i in ex] + [0.0, 0.0])[:2]
            sd = np.full(2, np.nan)
            if cid in covs:
                cov, var = covs[cid]
                sd[:len(ex)] = [np.sqrt(cov[var.index(i), var.index(i)]) for i in ex]
            r = np.hypot(max(cx, cam.width - cx), max(cy, cam.height - cy)) / f  # the farthest corner
            corner_px = f * r * (k1 * r ** 2 + k2 * r ** 4)
            row = {"scene": scene_name, "method": method, "seed": seed, "model_as_run": cam.model_name, "model": model,
                   "k1": k1, "k1_std": float(sd[0]), "k2": k2, "k2_std": float(sd[1]), "corner_px": corner_px,
                   "sigma_px": float(np.sqrt(sigma2)), "before": before, "after": after}
            rows.append(row)
            print(f"{scene_name} {method} seed {seed} ({cam.model_name} → {model}): k1 {k1:+.5f} ± {sd[0]:.5f} "
                  f"({abs(k1) / sd[0]:.1f}σ), k2 {k2:+.5f} ± {sd[1]:.5f} ({abs(k2) / sd[1]:.1f}σ), corner "
                  f"{corner_px:+.2f} px, σ {np.sqrt(sigma2):.3f} px; rot {before['rot_err_deg']:.4f} → "
                  f"{after['rot_err_deg']:.4f}°, centre {before['center_err']:.5f} → {after['center_err']:.5f}",
                  flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="benchmark cache root")
    ap.add_argument("--scene-roots", type=Path, nargs="+", default=list(SCENE_ROOTS),
                    help="folders holding SCENE/gt/K.txt (the first that has it is used)")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("epipolar-cost", help=epipolar_cost.__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("methods", nargs="+")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--tau", type=float, default=1.0, help="Cauchy scale of the cost, px (1)")
    p = sub.add_parser("recentre-division", help=recentre_division.__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("--rounds", type=int, default=4)
    p = sub.add_parser("pp-clustered", help=pp_clustered.__doc__.splitlines()[0])
    p.add_argument("scenes", nargs="+")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p = sub.add_parser("distortion-test", help=distortion_test.__doc__.splitlines()[0])
    p.add_argument("scenes", nargs="+")
    p = sub.add_parser("drop-k2", help=drop_k2.__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p = sub.add_parser("residual-distortion", help=residual_distortion.__doc__.splitlines()[0])
    p.add_argument("scenes", nargs="+")
    p.add_argument("--methods", nargs="+", default=["colmap_default", "colmap_pinhole_all", "screwcal"])
    p.add_argument("--model", default="RADIAL", choices=("RADIAL", "SIMPLE_RADIAL", "SIMPLE_PINHOLE", "PINHOLE", "OPENCV"),
                   help="the model of the re-adjustment (RADIAL; the others are controls)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    args = ap.parse_args(argv)
    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    if args.command == "epipolar-cost":
        epipolar_cost(args.cache, args.scene, args.methods, args.seeds, args.tau)
    elif args.command == "recentre-division":
        recentre_division(args.cache, args.scene, true_K(args.scene, args.scene_roots)[:2, 2], args.rounds)
    elif args.command == "pp-clustered":
        for scene in args.scenes:
            pp_clustered(args.cache, scene, true_K(scene, args.scene_roots)[:2, 2], args.seeds)
    elif args.command == "distortion-test":
        distortion_test(args.cache, args.scenes)
    elif args.command == "drop-k2":
        drop_k2(args.cache, args.scene, args.seeds)
    elif args.command == "residual-distortion":
        for scene in args.scenes:
            residual_distortion(args.cache, scene, args.methods, args.seeds, args.model)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
