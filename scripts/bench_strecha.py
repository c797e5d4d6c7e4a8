#!/usr/bin/env python
"""Accuracy benchmark on the Strecha scenes (fountain-P11, herzjesu-P8) with ground-truth K and poses.

For each scene and crop (full, topleft, zoom, half) one database of SIFT features + exhaustive matches is
built (cached) and copied for every method:

  colmap           COLMAP default: SIMPLE_RADIAL, f0 = 1.2 max(w, h), principal point fixed, BA refines f, k
  pinhole          PINHOLE from the same guess, BA refines fx, fy, cx, cy
  viewgraph        pycolmap.calibrate_view_graph (focal only), then the global mapper (COLMAP default refine)
  viewgraph_inc    pycolmap.calibrate_view_graph, then the incremental mapper (COLMAP default refine)
  screwcal         colmap_screwcal.pipeline.calibrate_database, then the incremental mapper refining K as
                   the pipeline does by default (pipeline.DEFAULT_REFINE)
  screwcal_global  the same with the global mapper
  screwcal_fixed   screwcal's K held fixed during incremental mapping (refine none)
  oracle           PINHOLE with the ground-truth K, fixed

Superseded for policy decisions by scripts/bench_policy.py (many scene families, several seeds, the product
run through its CLI); the screwcal* methods here call the pipeline's former calibrate_database API and are
skipped when it is absent.

Example:
  python scripts/bench_strecha.py --scenes fountain-P11 --crops full topleft \
      --methods colmap pinhole viewgraph oracle --json bench.json --markdown bench.md
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import shutil
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

from colmap_screwcal.errors import ScrewcalError  # noqa: E402
from colmap_screwcal.research.evaluation import (  # noqa: E402
    CROP_KINDS,
    crop_ground_truth,
    crop_strecha,
    k_errors,
    pose_errors,
    read_strecha_ground_truth,
)
from colmap_screwcal.mapping import camera_K, reconstruction_summary, run_mapping  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data"
SCENES = ("fountain-P11", "herzjesu-P8")
METHODS = ("colmap", "pinhole", "viewgraph", "viewgraph_inc", "screwcal", "screwcal_global", "screwcal_fixed",
           "oracle")


# ----------------------------------------------------------------------------------------------
# database
# ----------------------------------------------------------------------------------------------


def _own_build_database(image_dir: Path, database_path: Path, max_image_size: int, num_threads: int) -> dict:
    eo = pycolmap.FeatureExtractionOptions()
    eo.max_image_size = max_image_size
    eo.num_threads = num_threads
    eo.use_gpu = False
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = "SIMPLE_RADIAL"
    t0 = time.perf_counter()
    pycolmap.extract_features(
        database_path,
        image_dir,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=ro,
        extraction_options=eo,
        device=pycolmap.Device.cpu,
    )
    t1 = time.perf_counter()
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = num_threads
    mo.use_gpu = False
    pycolmap.match_exhaustive(database_path, matching_options=mo, device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    return {"features": t1 - t0, "matching": t2 - t1, "builder": "bench_strecha"}


def _module_build_database(image_dir: Path, database_path: Path, max_image_size: int, num_threads: int) -> dict:
    from colmap_screwcal.features import build_database as module_build

    t0 = time.perf_counter()
    module_build(image_dir, database_path, max_image_size=max_image_size, num_threads=num_threads)
    return {"features": time.perf_counter() - t0, "matching": 0.0, "builder": "colmap_screwcal.features",
            "note": "features column holds features + matching"}


def build_database(image_dir: Path, database_path: Path, max_image_size: int, num_threads: int,
                   use_features_module: bool = False) -> dict:
    """SIFT + exhaustive matching into database_path (cached with its timings next to it)."""
    timing_file = database_path.with_suffix(".timings.json")
    if database_path.is_file() and timing_file.is_file():
        t = json.loads(timing_file.read_text())
        t["cached"] = True
        return t
    database_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = database_path.with_name("building.db")
    tmp.unlink(missing_ok=True)
    # colmap_screwcal.features.build_database does features and matching in one call (same options), so it
    # cannot time the stages apart; the own helper is the default for the per-stage breakdown.
    builder = _module_build_database if use_features_module else _own_build_database
    timings = builder(image_dir, tmp, max_image_size, num_threads)
    tmp.replace(database_path)
    timing_file.write_text(json.dumps(timings))
    timings["cached"] = False
    return timings


def _set_camera(db_path: Path, model: str, params) -> None:
    db = pycolmap.Database.open(db_path)
    try:
        for cam in db.read_all_cameras():
            cam.model = getattr(pycolmap.CameraModelId, model)
            cam.params = [float(v) for v in params]
            cam.has_prior_focal_length = True
            db.update_camera(cam)
    finally:
        db.close()


def _read_camera(db_path: Path):
    db = pycolmap.Database.open(db_path)
    try:
        cams = db.read_all_cameras()
    finally:
        db.close()
    return cams[0]


# ----------------------------------------------------------------------------------------------
# methods
# ----------------------------------------------------------------------------------------------


def _calibrate(method: str, db_path: Path, K_gt: np.ndarray, seed: int) -> dict:
    """Prepare the copied database for a method; returns mapper settings and notes."""
    cam = _read_camera(db_path)
    if method == "colmap":
        return {"mapper": "incremental", "refine": "default"}
    if method == "pinhole":
        f, cx, cy = cam.params[0], cam.params[1], cam.params[2]
        _set_camera(db_path, "PINHOLE", [f, f, cx, cy])
        return {"mapper": "incremental", "refine": "all"}
    if method in ("viewgraph", "viewgraph_inc"):
        opts = pycolmap.ViewGraphCalibrationOptions()
        opts.random_seed = seed
        ok = pycolmap.calibrate_view_graph(db_path, opts)
        cal = _read_camera(db_path)
        return {
            "mapper": "global" if method == "viewgraph" else "incremental",
            "refine": "default",
            "calibration_ok": bool(ok),
            "K_calibrated": camera_K(cal).tolist(),
        }
    if method in ("screwcal", "screwcal_global", "screwcal_fixed"):
        from colmap_screwcal.pipeline import DEFAULT_REFINE, calibrate_database, choose_refine  # may raise ImportError

        res = calibrate_database(db_path, seed=seed)
        cal = _read_camera(db_path)
        r = next(iter(res.values()))
        return {
            "mapper": "global" if method == "screwcal_global" else "incremental",
            "refine": "none" if method == "screwcal_fixed" else (
                choose_refine(res) if DEFAULT_REFINE == "auto" else DEFAULT_REFINE),
            "K_calibrated": camera_K(cal).tolist(),
            "confidence": r.confidence,
            "principal_point_determined": r.principal_point_determined,
        }
    if method == "oracle":
        _set_camera(db_path, "PINHOLE", [K_gt[0, 0], K_gt[1, 1], K_gt[0, 2], K_gt[1, 2]])
        return {"mapper": "incremental", "refine": "none"}
    raise ScrewcalError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")


def run_one(method, base_db, image_dir, run_dir, K_gt, size, gt, db_timings, args) -> dict:
    row = {"method": method}
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    db_path = run_dir / "database.db"
    shutil.copyfile(base_db, db_path)
    t0 = time.perf_counter()
    try:
        setting = _calibrate(method, db_path, K_gt, args.seed)
    except ImportError as e:
        print(f"  note: method {method} skipped: colmap_screwcal.pipeline is not available ({e})", flush=True)
        return {"method": method, "skipped": f"import failed: {e}"}
    t1 = time.perf_counter()
    row.update(setting)
    row["time"] = {
        "features": db_timings.get("features"),
        "matching": db_timings.get("matching"),
        "calibration": t1 - t0,
    }
    try:
        rec = run_mapping(
            db_path, image_dir, run_dir, mapper=setting["mapper"], refine=setting["refine"],
            num_threads=args.num_threads, seed=args.seed,
        )
    except ScrewcalError as e:
        row["time"]["mapping"] = time.perf_counter() - t1
        row["error"] = str(e)
        return row
    row["time"]["mapping"] = time.perf_counter() - t1
    summ = reconstruction_summary(rec)
    cam = max(rec.cameras.values(), key=lambda c: c.camera_id)
    K = camera_K(cam)
    row["camera"] = {"model": cam.model.name, "params": [float(v) for v in cam.params]}
    row["K"] = K.tolist()
    row["k_errors"] = k_errors(K, K_gt, size)
    pe = pose_errors(rec, gt)
    row["pose"] = pe
    row["num_registered"] = summ["num_registered_images"]
    row["num_images"] = len(gt)
    row["num_points3D"] = summ["num_points3D"]
    row["mean_reprojection_error"] = summ["mean_reprojection_error"]
    return row


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------


def _f(v, fmt):
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def markdown(report: dict) -> str:
    lines = [
        f"# Strecha accuracy benchmark ({report['date']})",
        "",
        f"pycolmap {report['versions']['pycolmap']}, numpy {report['versions']['numpy']}, "
        f"Python {report['versions']['python']}; SIFT max_image_size {report['max_image_size']}, "
        f"{report['num_threads']} threads, seed {report['seed']}.",
        "",
        "| scene | crop | method | mapper/refine | f calib | fx | fy | cx | cy | f err % | pp err px | reg | "
        "centre err mm | centre rel % | rot err ° | reproj px | t feat s | t match s | t calib s | t map s |",
        "|" + "---|" * 20,
    ]
    for r in report["runs"]:
        head = f"| {r['scene']} | {r['crop']} | {r['method']} "
        if "skipped" in r:
            lines.append(head + f"| skipped: {r['skipped']} |" + " |" * 16)
            continue
        t = r.get("time", {})
        if "error" in r:
            lines.append(head + f"| {r.get('mapper')}/{r.get('refine')} | failed: {r['error']} |" + " |" * 10
                         + f" {_f(t.get('features'), '.1f')} | {_f(t.get('matching'), '.1f')} | "
                         f"{_f(t.get('calibration'), '.1f')} | {_f(t.get('mapping'), '.1f')} |")
            continue
        K, ke, pe = np.array(r["K"]), r["k_errors"], r["pose"]
        fcal = f"{r['K_calibrated'][0][0]:.1f}" if r.get("K_calibrated") else "–"
        lines.append(
            head + f"| {r['mapper']}/{r['refine']} | {fcal} | {K[0, 0]:.1f} | {K[1, 1]:.1f} | {K[0, 2]:.1f} | {K[1, 2]:.1f} "
            f"| {100 * ke['focal_rel']:.2f} | {ke['pp_px']:.1f} | {r['num_registered']}/{r['num_images']} "
            f"| {_f(1000 * pe['median_center_error'], '.1f')} | {_f(100 * pe['median_center_error_rel'], '.3f')} "
            f"| {_f(pe['median_rotation_error_deg'], '.3f')} | {r['mean_reprojection_error']:.3f} "
            f"| {_f(t.get('features'), '.1f')} | {_f(t.get('matching'), '.1f')} | {_f(t.get('calibration'), '.1f')} "
            f"| {_f(t.get('mapping'), '.1f')} |"
        )
    lines += ["", "Ground truth K per crop:", ""]
    for key, K in report["gt_K"].items():
        K = np.array(K)
        lines.append(f"- {key}: fx {K[0, 0]:.2f}, fy {K[1, 1]:.2f}, cx {K[0, 2]:.2f}, cy {K[1, 2]:.2f}")
    lines += [
        "",
        "f calib: focal length written by the calibration stage (before mapping); fx..cy: K after mapping. "
        "f err: max(|fx-fx_gt|/fx_gt, |fy-fy_gt|/fy_gt); pp err: principal point distance; centre err: median "
        "camera-centre error after a similarity (Umeyama) alignment to the GT centres, and relative to the median "
        "distance of the GT centres to their centroid; rot err: median relative-rotation error over all registered "
        "pairs. Feature/matching times are those of building the shared database (once per scene and crop; "
        "cached runs reuse them).",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder holding the Strecha scenes")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--crops", nargs="+", default=list(CROP_KINDS), choices=CROP_KINDS)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--max-image-size", type=int, default=1600)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/screwcal_cache"), help="crops, databases, runs")
    ap.add_argument("--num-threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gt-pixel-offset", type=float, default=0.0,
                    help="added to the GT principal point (0.5 if K.txt uses integer pixel centres, COLMAP not)")
    ap.add_argument("--use-features-module", action="store_true",
                    help="build new databases with colmap_screwcal.features.build_database (one timing for both stages)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--from-json", type=Path, help="only re-render the table of an earlier --json report")
    args = ap.parse_args(argv)

    if args.from_json:
        md = markdown(json.loads(args.from_json.read_text()))
        print(md)
        if args.markdown:
            args.markdown.write_text(md)
        return 0

    try:
        args.cache.resolve().relative_to(ROOT)
        print(f"error: --cache {args.cache} is inside the repository; use a folder outside it", file=sys.stderr)
        return 2
    except ValueError:
        pass
    report = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "versions": {"pycolmap": pycolmap.__version__, "numpy": np.__version__, "python": platform.python_version()},
        "max_image_size": args.max_image_size,
        "num_threads": args.num_threads,
        "seed": args.seed,
        "gt_pixel_offset": args.gt_pixel_offset,
        "gt_K": {},
        "runs": [],
    }
    for scene in args.scenes:
        scene_dir = args.data / scene
        try:
            _, gt_full = read_strecha_ground_truth(scene_dir)
        except ScrewcalError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        for crop in args.crops:
            base = args.cache / scene / crop
            t0 = time.perf_counter()
            image_dir, K_gt, size = crop_strecha(scene_dir, base / "images", crop)
            K_gt = K_gt.copy()
            K_gt[0, 2] += args.gt_pixel_offset
            K_gt[1, 2] += args.gt_pixel_offset
            report["gt_K"][f"{scene}/{crop}"] = K_gt.tolist()
            t_crop = time.perf_counter() - t0
            db = base / f"sift{args.max_image_size}" / "database.db"
            db_t = build_database(image_dir, db, args.max_image_size, args.num_threads, args.use_features_module)
            print(f"{scene}/{crop}: {size[0]}x{size[1]}, crop {t_crop:.1f}s, features {db_t['features']:.1f}s, "
                  f"matching {db_t['matching']:.1f}s{' (cached)' if db_t.get('cached') else ''}", flush=True)
            gt = crop_ground_truth(gt_full, crop)
            for method in args.methods:
                run_dir = base / f"sift{args.max_image_size}" / "runs" / method
                try:
                    row = run_one(method, db, image_dir, run_dir, K_gt, size, gt, db_t, args)
                except Exception as e:  # keep the benchmark going; record the failure
                    traceback.print_exc()
                    row = {"method": method, "error": f"{type(e).__name__}: {e}"}
                row = {"scene": scene, "crop": crop, **row}
                report["runs"].append(row)
                if "pose" in row:
                    pe = row["pose"]
                    print(f"  {method:16s} K=({row['K'][0][0]:.1f}, {row['K'][1][1]:.1f}, {row['K'][0][2]:.1f}, "
                          f"{row['K'][1][2]:.1f}) reg {row['num_registered']}/{row['num_images']} "
                          f"centre {1000 * pe['median_center_error']:.1f} mm rot {pe['median_rotation_error_deg']:.3f}° "
                          f"calib {row['time']['calibration']:.1f}s map {row['time']['mapping']:.1f}s", flush=True)
                elif "error" in row:
                    print(f"  {method:16s} failed: {row['error']}", flush=True)
    md = markdown(report)
    print()
    print(md)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=float))
    if args.markdown:
        args.markdown.write_text(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
