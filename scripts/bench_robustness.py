#!/usr/bin/env python
"""calibrate(): exactness, outlier robustness, determinism and speed (issue 'Self-calibration by manifold
intersection', targets other than the Fig. 3 table, which scripts/bench_synthetic.py measures).

On the §5 protocol (colmap_screwcal.research.synthetic, 500×500 images):
  exact      noise-free F's of 6 cameras: max relative error of K entries (target ≤ 1e-6)
  outliers   100 points, 1 px, 6 or 7 cameras, 8-point F's; 20 % of the F's replaced by random rank-2 matrices:
             median error vs the clean run (target ≤ 1.5×) and the share of outliers named (target ≥ 90 %)
  speed      time per call against the number of pairs (6 … 30 cameras, i.e. 15 … 435 pairs)
  determinism  the same seed gives the same K
Usage:  python scripts/bench_robustness.py [--trials 50] [--json out.json] [--markdown out.md]
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import date

import numpy as np

import colmap_screwcal
from colmap_screwcal import calibrate
from colmap_screwcal.research import synthetic as sy

SIZE = (500, 500)


def _fs(rng, n_cam, n_pts, noise):
    sc = sy.random_scene(rng, n_pts, n_cam, image_size=SIZE)
    x = sy.project(sc)
    if noise > 0:
        x = sy.add_noise(rng, x, noise)
        Fs, _ = sy.pair_fundamentals(x, "8point")
    else:
        Fs = [sy.true_fundamental(sc.K, sc.R[i], sc.t[i], sc.R[j], sc.t[j])
              for i in range(n_cam) for j in range(i + 1, n_cam)]
    return sc, np.asarray(Fs)


def exactness(trials):
    errs = []
    for t in range(trials):
        sc, Fs = _fs(np.random.default_rng(10_000 + t), 6, 60, 0.0)
        K = calibrate(Fs, SIZE, seed=0).K
        errs.append(np.abs(K - sc.K).max() / sc.K[0, 0])
    return {"trials": trials, "median": float(np.median(errs)), "max": float(np.max(errs))}


def outliers(trials, n_cam):
    clean, dirty, named, false_rej = [], [], [], []
    for t in range(trials):
        rng = np.random.default_rng(20_000 + 100 * n_cam + t)
        sc, Fs = _fs(rng, n_cam, 100, 1.0)
        clean.append(sy.calibration_error(sc.K, calibrate(Fs, SIZE, seed=0).K))
        bad = rng.choice(len(Fs), max(1, round(0.2 * len(Fs))), replace=False)
        Fo = Fs.copy()
        for k in bad:
            U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
            Fo[k] = U @ np.diag([1.0, rng.uniform(0.05, 1.0), 0.0]) @ Vt
        cal = calibrate(Fo, SIZE, seed=0)
        dirty.append(sy.calibration_error(sc.K, cal.K))
        named.append(np.isin(bad, cal.pairs_rejected).mean())
        false_rej.append(np.setdiff1d(cal.pairs_rejected, bad).size / (len(Fs) - len(bad)))
    return {"cameras": n_cam, "pairs": n_cam * (n_cam - 1) // 2, "trials": trials,
            "median_clean": float(np.median(clean)), "median_with_outliers": float(np.median(dirty)),
            "ratio": float(np.median(dirty) / np.median(clean)), "outliers_named": float(np.mean(named)),
            "inliers_rejected": float(np.mean(false_rej))}


def speed(trials):
    rows = []
    for n_cam in (6, 10, 15, 20, 30):
        times, errs = [], []
        for t in range(trials):
            sc, Fs = _fs(np.random.default_rng(30_000 + 100 * n_cam + t), n_cam, 100, 1.0)
            t0 = time.perf_counter()
            K = calibrate(Fs, SIZE, seed=0).K
            times.append(time.perf_counter() - t0)
            errs.append(sy.calibration_error(sc.K, K))
        rows.append({"cameras": n_cam, "pairs": len(Fs), "median_s": float(np.median(times)),
                     "max_s": float(np.max(times)), "median_error": float(np.median(errs))})
    return rows


def determinism():
    sc, Fs = _fs(np.random.default_rng(1), 6, 60, 1.0)
    a, b = calibrate(Fs, SIZE, seed=7).K, calibrate(Fs, SIZE, seed=7).K
    return bool(np.array_equal(a, b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--speed-trials", type=int, default=10)
    ap.add_argument("--json")
    ap.add_argument("--markdown")
    args = ap.parse_args(argv)
    res = {"date": date.today().isoformat(), "version": colmap_screwcal.__version__,
           "exact": exactness(args.trials), "outliers": [outliers(args.trials, n) for n in (6, 7)],
           "speed": speed(args.speed_trials), "deterministic": determinism()}
    lines = [f"calibrate() robustness, {res['date']}, colmap_screwcal {res['version']}, {args.trials} trials", "",
             f"- noise-free F's, 6 cameras: max relative K error {res['exact']['max']:.1e} "
             f"(median {res['exact']['median']:.1e}); deterministic for a seed: {res['deterministic']}", "",
             "| cameras (pairs) | median error clean | with 20 % outlier F's | ratio | outliers named | inliers rejected |",
             "|---|---|---|---|---|---|"]
    for o in res["outliers"]:
        lines.append(f"| {o['cameras']} ({o['pairs']}) | {o['median_clean']:.4f} | {o['median_with_outliers']:.4f} | "
                     f"{o['ratio']:.2f} | {100 * o['outliers_named']:.0f} % | {100 * o['inliers_rejected']:.0f} % |")
    lines += ["", "| cameras | pairs | median time per call | max | median error (100 pts, 1 px) |",
              "|---|---|---|---|---|"]
    for r in res["speed"]:
        lines.append(f"| {r['cameras']} | {r['pairs']} | {r['median_s']:.2f} s | {r['max_s']:.2f} s | "
                     f"{r['median_error']:.4f} |")
    text = "\n".join(lines)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
