#!/usr/bin/env python
"""Benchmark of the radial-distortion correction (colmap_screwcal.distortion) on real and synthetic scenes.

For each scene: the cached SIFT database (SIMPLE_RADIAL, k = 0: COLMAP's default guess; built once under
/work/bench_cache/db/NAME/sift1600/database.db by bench_methods.build_database), colmap_io.read_database,
calibrate_camera (default options) on the F's as read, then distortion.correct_pairs and calibrate_camera on
the corrected F's.  K errors against gt/K.txt: focal error in % (max over fx, fy), principal-point error in %
of the image width.

Usage: python scripts/bench_distortion.py [--scenes NAME ...] [--out docs/distortion_bench]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from colmap_screwcal import colmap_io
from colmap_screwcal.camera_calibration import calibrate_camera
from colmap_screwcal.distortion import DistortionOptions, correct_pairs, division_to_colmap
from colmap_screwcal.options import PipelineOptions
from colmap_screwcal.stages import recentre_distortion
from colmap_screwcal.research.bench_methods import build_database, read_scene

BENCH = Path("/work/bench_scenes")
SHARED = Path("/work/shared/data")
CACHE = Path("/work/bench_cache/db")

# (name, folder): distorted copies, then their undistorted counterparts (the "no loss" check)
SCENES = [
    ("herzjesu-P8-barrel", BENCH), ("herzjesu-P8-pincushion", BENCH), ("herzjesu-P8-barrel-strong", BENCH),
    ("fountain-P11-barrel", BENCH), ("fountain-P11-pincushion", BENCH), ("fountain-P11-barrel-strong", BENCH),
    ("facade-barrel", BENCH), ("facade-barrel-crop", BENCH),
    ("herzjesu-P8", SHARED), ("fountain-P11", SHARED), ("facade", BENCH), ("dtu-scan37", SHARED),
    ("dtu-scan37-barrel", BENCH), ("dtu-scan37-pincushion", BENCH), ("dtu-scan37-barrel-strong", BENCH),
]


def k_errors(K: np.ndarray, K_gt: np.ndarray, width: float) -> dict:
    fx = (K[0, 0] - K_gt[0, 0]) / K_gt[0, 0]
    fy = (K[1, 1] - K_gt[1, 1]) / K_gt[1, 1]
    pp = float(np.hypot(K[0, 2] - K_gt[0, 2], K[1, 2] - K_gt[1, 2]))
    return {"f_err_pct": 100 * float(max(abs(fx), abs(fy))), "fx_err_pct": 100 * float(fx),
            "fy_err_pct": 100 * float(fy), "pp_err_px": pp, "pp_err_pct_width": 100 * pp / width,
            "K": K.tolist()}


def run_scene(name: str, folder: Path, opt: DistortionOptions) -> dict:
    scene = read_scene(folder / name)
    db_path = CACHE / name / "sift1600" / "database.db"
    t0 = time.perf_counter()
    meta = build_database(scene.image_dir, db_path, num_threads=2)
    t_db = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = colmap_io.read_database(db_path, num_workers=1)
    t_read = time.perf_counter() - t0
    (cid, cam), = [(c, v) for c, v in res.cameras.items() if res.pairs[c]][:1]
    pairs = res.pairs[cid]
    w, h = cam.image_size
    # the ground truth is given at scene.size; the database holds the images at their own size
    sx, sy = w / scene.size[0], h / scene.size[1]
    K_gt = np.diag([sx, sy, 1.0]) @ scene.K_gt
    t0 = time.perf_counter()
    before = calibrate_camera(pairs, cam, skipped=res.skipped)
    t_before = time.perf_counter() - t0
    t0 = time.perf_counter()
    new_pairs, model = correct_pairs(pairs, res.cameras, db_path, opt)
    t_corr = time.perf_counter() - t0
    t0 = time.perf_counter()
    after = calibrate_camera(new_pairs, cam, skipped=res.skipped) if model.present else before
    if model.present:  # as the pipeline does: about the calibrated principal point where it is off-centre
        after, model = recentre_distortion(after, model, pairs, res.cameras, db_path, res.skipped,
                                           PipelineOptions(database=db_path, distortion=opt).check())
    t_after = time.perf_counter() - t0 if model.present else 0.0
    k_est = division_to_colmap(model, after.K, (w, h), "RADIAL")
    k_simple = division_to_colmap(model, after.K, (w, h), "SIMPLE_RADIAL")
    row = {
        "scene": name, "image_size": [w, h], "num_images": len(cam.image_ids), "num_pairs": len(pairs),
        "k_gt": scene.distortion or [0.0, 0.0],
        "lambda": model.lam_estimate, "lambda_std": model.lam_std, "present": model.present,
        "k1_est_radial": k_est[0], "k2_est_radial": k_est[1], "k_est_simple_radial": k_simple[0],
        "before": {**k_errors(before.K, K_gt, w), "trusted": before.trusted, "focal_rel_std": before.focal_rel_std},
        "after": {**k_errors(after.K, K_gt, w), "trusted": after.trusted, "focal_rel_std": after.focal_rel_std},
        "model": model.summary(), "K_gt": K_gt.tolist(),
        "time_s": {"database": t_db, "database_cached": bool(meta.get("cached")), "read": t_read,
                   "calibrate_before": t_before, "correct_pairs": t_corr, "estimate_lambda": model.time_s
                   if not model.present else None, "calibrate_after": t_after},
    }
    return row


def fmt_row(r: dict) -> str:
    kg = r["k_gt"]
    b, a = r["before"], r["after"]
    k_gt = f"{kg[0]:+.2f}" + (f" / {kg[1]:+.2f}" if len(kg) > 1 and kg[1] else "")
    m = r.get("model", {})
    second = (f"; λ₂ {m['lambda2_estimate']:+.4f} ± {m['lambda2_std']:.4f} "
              f"{'kept: λ, λ₂ = ' + format(m['lambda'], '+.4f') + ', ' + format(m['lambda2'], '+.4f') if m['lambda2'] else 'not kept'}"
              if r["present"] and m.get("lambda2_std") == m.get("lambda2_std") and "lambda2_std" in m else "")
    est = (f"{r['lambda']:+.4f} ± {r['lambda_std']:.4f}{second} → k1 {r['k1_est_radial']:+.3f}, k2 {r['k2_est_radial']:+.3f}"
           if r["present"] else f"{r['lambda']:+.4f} ± {r['lambda_std']:.4f} (absent, λ = 0)")
    t = r["time_s"]
    return (f"| {r['scene']} | {k_gt} | {est} | {b['f_err_pct']:.2f} | {b['pp_err_pct_width']:.2f} | "
            f"{a['f_err_pct']:.2f} | {a['pp_err_pct_width']:.2f} | {t['correct_pairs']:.1f} |")


NOTES = """Notes (reading the table):

* Target: |k1| ≤ 0.15 (+ k2) → focal within 1 %, principal point within 1 % of the width. Strecha scenes
  (herzjesu-P8-*, fountain-P11-*) and facade-barrel: focal 0.03–0.48 % and pp 0.10–0.68 % after correction
  (run of 2026-12-16, 8th session). With the one-parameter model only (`--one-term`, same databases, same code
  otherwise: /tmp output, figures in the README) fountain-P11-barrel-strong was at 0.90 % (1.07 % in an earlier
  run): the division model needs its r⁴ term λ₂ to follow k1 = −0.15, k2 = +0.02 (its exact division
  equivalent has λ₂ ≈ (k2 − 2k1²)(s/f)⁴ ≈ −0.04). λ₂ is kept on four of the seven (|λ₂| > 3σ, σ the larger
  of curvature and jackknife over pairs); it cost focal accuracy on one, herzjesu-P8-pincushion (0.15 → 0.48 %:
  λ₂ = +0.025 ± 0.0035 where the truth's is ≈ +0.004, a bias the σ does not cover, likely from the distortion
  centre fixed at the image centre, ~12 px from the lens's).
* Undistorted counterparts (herzjesu-P8, fountain-P11, facade): λ within 1σ of 0, judged absent, K unchanged.
* dtu-scan37*: the calibration fails before AND after (focal error ~67 %, already on the undistorted scene:
  the DTU camera arc is a degenerate motion for F-based self-calibration), so these rows say nothing about the
  correction's effect on K. With a narrow field of view (f ≈ 1.8 max(w, h)) the distortion displaces the
  corners by only ~10 px and λ is small; the undistorted scene's λ is +0.0135 ± 0.003 (detected at 4σ: a
  model/scene bias of that size), and its λ₂ is "kept" too (+0.042 ± 0.009) with the joint fit's profile
  within ~1 px of the one-parameter one over the image.
"""

HEADER = ("| scene | k1 (/ k2) gt | λ ± σ → k estimated (RADIAL) | focal err % before | pp err % w before | "
          "focal err % after | pp err % w after | correct_pairs time (s) |\n|---|---|---|---|---|---|---|---|")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="*", help="scene names (default: all)")
    ap.add_argument("--out", default="docs/distortion_bench", help="output stem (.json, .md)")
    ap.add_argument("--one-term", action="store_true",
                    help="the one-parameter division model only (DistortionOptions.second_term=False)")
    ap.add_argument("--image-centre", action="store_true",
                    help="the distortion centred at the image centre only (DistortionOptions.recentre_rounds=0)")
    args = ap.parse_args(argv)
    wanted = [s for s in SCENES if not args.scenes or s[0] in args.scenes]
    opt = DistortionOptions(second_term=not args.one_term, recentre_rounds=0 if args.image_centre else 3)
    out = Path(args.out)
    rows = []
    old = {}
    if out.with_suffix(".json").is_file():
        try:
            old = {r["scene"]: r for r in json.loads(out.with_suffix(".json").read_text()).get("rows", [])}
        except (json.JSONDecodeError, KeyError):
            old = {}
    print(HEADER, flush=True)
    for name, folder in wanted:
        if not (folder / name / "images").is_dir():
            print(f"| {name} | missing |", flush=True)
            continue
        r = run_scene(name, folder, opt)
        rows.append(r)
        print(fmt_row(r), flush=True)
        _write(out, opt, {**old, **{r["scene"]: r for r in rows}})  # after every scene: partial runs count
    return 0


def _write(out: Path, opt: DistortionOptions, merged: dict) -> None:
    order = [n for n, _ in SCENES]
    all_rows = sorted(merged.values(), key=lambda r: order.index(r["scene"]) if r["scene"] in order else 99)
    doc = {"options": opt.__dict__, "rows": all_rows,
           "notes": "K errors vs gt/K.txt; focal error max over fx, fy; pp error in % of the image width; "
                    "before: calibrate_camera on read_database's F's; after: on correct_pairs' F's."}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    md = ["# Radial-distortion correction benchmark (scripts/bench_distortion.py)", "",
          "SIFT databases (COLMAP SIMPLE_RADIAL, k = 0), `colmap_io.read_database` → `calibrate_camera` (default "
          "options) before, and after `distortion.correct_pairs`. Errors against gt/K.txt: focal error % (max of "
          "fx, fy), principal-point error in % of the width. λ: division model on r = |x − c| / max(w, h); "
          "k: its least-squares COLMAP RADIAL equivalent with the corrected K.", "", HEADER]
    md += [fmt_row(r) for r in all_rows]
    md += ["", NOTES]
    out.with_suffix(".md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    sys.exit(main())
