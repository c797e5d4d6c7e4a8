#!/usr/bin/env python
"""Reproduce the paper's Fig. 3 table and Fig. 4 curves on the §5 synthetic protocol.

Methods (``--methods``, comma separated; default: every available one):

* ``screwcal``  colmap_screwcal.manifold_intersection.calibrate(Fs, image_size=(w, h), seed=0).K
* ``mc``        Mendonça–Cipolla (full K), started from COLMAP's default guess f = 1.2·max(w, h)
* ``poselib``   focal-only (Bougnoux via poselib), principal point at the centre
* ``ml``        the ML floor: bundle adjustment with one shared K, started at the truth

Fig. 3: 6 cameras; points {100, 60, 30, 10} × mean noise {5, 2, 1, 0.5, 0.25} px; ``--trials`` per cell.
Fig. 4: 60 points, 7 cameras; (a) error vs noise, (b) error vs retinal scene size (camera distance varied,
2 px noise), (c) error of the diagonal entries and (d) of the principal point vs noise.
F from the normalised 8-point algorithm on the noisy points (``--estimator refined`` for Sampson-refined).
Every trial is seeded: seed = cell_index·1000 + trial.

Examples::

    python scripts/bench_synthetic.py --trials 50 --json docs/bench_synthetic.json \
        --markdown docs/bench_synthetic.md --fig4 docs/fig4.png
    python scripts/bench_synthetic.py --methods mc,ml --trials 5 --points 100,10 --noise 5,0.25 --no-fig4
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
import warnings

import numpy as np

from colmap_screwcal.research import baselines as kruppa, synthetic

try:  # the main method, written in parallel: the benchmark runs without it
    from colmap_screwcal.manifold_intersection import calibrate as _screwcal_calibrate
except Exception:  # noqa: BLE001 - any import failure means "not available"
    _screwcal_calibrate = None

try:
    import poselib  # noqa: F401

    _HAVE_POSELIB = True
except ImportError:
    _HAVE_POSELIB = False

IMAGE_SIZE = (500, 500)
POINTS = (100, 60, 30, 10)
NOISES = (5.0, 2.0, 1.0, 0.5, 0.25)
# Fig. 3 of the paper: rows = points, columns = mean noise 5, 2, 1, 0.5, 0.25 px
PAPER = {
    100: (0.0629, 0.0345, 0.0172, 0.00806, 0.00567),
    60: (0.0701, 0.0489, 0.0233, 0.00878, 0.00771),
    30: (0.1880, 0.0583, 0.0359, 0.01400, 0.00855),
    10: (0.5390, 0.1450, 0.1350, 0.03280, 0.03640),
}
ALL_METHODS = ("screwcal", "mc", "poselib", "ml")
LABELS = {"screwcal": "screwcal", "mc": "Mendonça–Cipolla", "poselib": "poselib focal", "ml": "ML floor"}
FIG4_NOISES = (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
FIG4_FILLS = (0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95)
FIG4_CELL_OFFSET = 100  # Fig. 4 cells have indices 100.. so their seeds differ from Fig. 3's


def available_methods() -> list[str]:
    out = []
    if _screwcal_calibrate is not None:
        out.append("screwcal")
    out.append("mc")
    if _HAVE_POSELIB:
        out.append("poselib")
    out.append("ml")
    return out


def _run_method(name, Fs, scene, obs):
    w, h = scene.image_size
    if name == "screwcal":
        return np.asarray(_screwcal_calibrate(Fs, image_size=(w, h), seed=0).K, dtype=float)
    if name == "mc":
        return kruppa.calibrate_mendonca_cipolla(Fs, (w, h))
    if name == "poselib":
        return kruppa.focal_poselib(Fs, (w, h))
    if name == "ml":
        return synthetic.ml_floor(scene, obs)
    raise ValueError(f"unknown method {name!r}")


def _part_errors(K, M):
    """Errors of the diagonal entries (fx, fy) and of the principal point of the Frobenius-normalised K."""
    Kn = K / np.linalg.norm(K)
    Mn = M / np.linalg.norm(M)
    d = Kn - Mn
    return float(np.hypot(d[0, 0], d[1, 1])), float(np.hypot(d[0, 2], d[1, 2]))


def run_trial(task):
    """One seeded trial; returns per-method error, diagonal/pp errors and time (NaN on failure)."""
    cell, trial, n_pts, n_cam, noise, fill, methods, estimator = task
    rng = np.random.default_rng(cell * 1000 + trial)
    scene = synthetic.random_scene(rng, n_pts, n_cam, IMAGE_SIZE, fill=fill)
    x = synthetic.project(scene)
    obs = synthetic.add_noise(rng, x, noise)
    out = {"cell": cell, "trial": trial, "retinal": synthetic.retinal_scene_size(x, scene.image_size)}
    try:
        Fs, _ = synthetic.pair_fundamentals(obs, method=estimator)
    except Exception as exc:  # noqa: BLE001 - a degenerate draw counts as a failure of every method
        for m in methods:
            out[m] = {"err": np.nan, "diag": np.nan, "pp": np.nan, "time": np.nan, "fail": str(exc)}
        return out
    for m in methods:
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                M = _run_method(m, Fs, scene, obs)
            dt = time.perf_counter() - t0
            err = synthetic.calibration_error(scene.K, M)
            diag, pp = _part_errors(scene.K, M)
            out[m] = {"err": err, "diag": diag, "pp": pp, "time": dt, "fail": None}
        except Exception as exc:  # noqa: BLE001 - record, never stop the benchmark
            out[m] = {"err": np.nan, "diag": np.nan, "pp": np.nan, "time": time.perf_counter() - t0,
                      "fail": f"{type(exc).__name__}: {exc}"}
    return out


def _median(v):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def summarise(results, methods):
    """Median error/diag/pp/time and failure count per method over the trials of one cell."""
    s = {}
    for m in methods:
        rs = [r[m] for r in results]
        s[m] = {
            "median_error": _median([r["err"] for r in rs]),
            "mean_error": float(np.nanmean([r["err"] for r in rs])) if any(np.isfinite(r["err"]) for r in rs)
            else float("nan"),
            "median_diag_error": _median([r["diag"] for r in rs]),
            "median_pp_error": _median([r["pp"] for r in rs]),
            "median_time_s": _median([r["time"] for r in rs]),
            "failures": int(sum(r["fail"] is not None for r in rs)),
        }
    s["median_retinal_size"] = _median([r["retinal"] for r in results])
    return s


def _fmt(v, digits=4):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def run_pool(tasks, workers):
    if workers <= 1:
        return [run_trial(t) for t in tasks]
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(workers) as pool:
        return list(pool.imap(run_trial, tasks, chunksize=max(1, len(tasks) // (workers * 20))))


def fig3(args, methods):
    cells = []
    tasks = []
    for pi, n_pts in enumerate(POINTS):
        for ni, noise in enumerate(NOISES):
            idx = pi * len(NOISES) + ni
            if n_pts not in args.points or noise not in args.noise:
                continue
            cells.append((idx, n_pts, noise))
            tasks += [(idx, t, n_pts, 6, noise, (0.5, 0.9), tuple(methods), args.estimator)
                      for t in range(args.trials)]
    t0 = time.perf_counter()
    res = run_pool(tasks, args.workers)
    wall = time.perf_counter() - t0
    by_cell = {}
    for r in res:
        by_cell.setdefault(r["cell"], []).append(r)
    rows = []
    for idx, n_pts, noise in cells:
        s = summarise(by_cell[idx], methods)
        paper = PAPER[n_pts][NOISES.index(noise)]
        row = {"cell": idx, "points": n_pts, "noise_px": noise, "paper": paper, "methods": s}
        ours = s.get("screwcal", {}).get("median_error", float("nan"))
        ml = s.get("ml", {}).get("median_error", float("nan"))
        row["ours_over_paper"] = ours / paper if np.isfinite(ours) else float("nan")
        row["ours_over_ml"] = ours / ml if np.isfinite(ours) and np.isfinite(ml) and ml > 0 else float("nan")
        rows.append(row)
    ratios = np.array([r["ours_over_paper"] for r in rows], dtype=float)
    fin = ratios[np.isfinite(ratios)]
    summary = {
        "cells": len(rows),
        "mean_ours_over_paper": float(fin.mean()) if fin.size else float("nan"),
        "cells_beating_paper": int((fin < 1).sum()),
        "wall_time_s": wall,
        "trials_total": len(tasks),
    }
    return rows, summary


def print_table(rows, summary, methods):
    head = ["pts", "noise", "paper"] + [LABELS[m] for m in methods] + ["ours/paper", "ours/ML"] + \
        [f"t {m} [ms]" for m in methods]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        s = r["methods"]
        cells = [str(r["points"]), f"{r['noise_px']:g}", _fmt(r["paper"], 3)]
        for m in methods:
            f = s[m]["failures"]
            cells.append(_fmt(s[m]["median_error"]) + (f" ({f} fail)" if f else ""))
        cells += [_fmt(r["ours_over_paper"], 3), _fmt(r["ours_over_ml"], 3)]
        cells += [_fmt(1e3 * s[m]["median_time_s"], 3) for m in methods]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Mean ours/paper over {summary['cells']} cells: {_fmt(summary['mean_ours_over_paper'], 3)}; "
                 f"cells beating the paper: {summary['cells_beating_paper']}/{summary['cells']}; "
                 f"{summary['trials_total']} trials in {summary['wall_time_s']:.1f} s.")
    return "\n".join(lines)


def fig4(args, methods):
    n_tr = args.fig4_trials
    tasks_a = []
    for k, noise in enumerate(FIG4_NOISES):
        idx = FIG4_CELL_OFFSET + k
        tasks_a += [(idx, t, 60, 7, noise, (0.5, 0.9), tuple(methods), args.estimator) for t in range(n_tr)]
    tasks_b = []
    for k, fill in enumerate(FIG4_FILLS):
        idx = FIG4_CELL_OFFSET + 50 + k
        tasks_b += [(idx, t, 60, 7, 2.0, (fill, fill), tuple(methods), args.estimator) for t in range(n_tr)]
    t0 = time.perf_counter()
    res = run_pool(tasks_a + tasks_b, args.workers)
    wall = time.perf_counter() - t0
    by_cell = {}
    for r in res:
        by_cell.setdefault(r["cell"], []).append(r)
    a = [dict(noise_px=n, **summarise(by_cell[FIG4_CELL_OFFSET + k], methods)) for k, n in enumerate(FIG4_NOISES)]
    b = []
    for k, fill in enumerate(FIG4_FILLS):
        rs = by_cell[FIG4_CELL_OFFSET + 50 + k]
        b.append(dict(fill=fill, **summarise(rs, methods)))
    return {"a_c_d_vs_noise": a, "b_vs_retinal_size": b, "trials_per_point": n_tr, "wall_time_s": wall}


def plot_fig4(data, methods, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 8))
    a, b = data["a_c_d_vs_noise"], data["b_vs_retinal_size"]
    noise = [r["noise_px"] for r in a]
    for m in methods:
        ax[0, 0].plot(noise, [r[m]["median_error"] for r in a], "o-", label=LABELS[m])
        ax[0, 1].plot([r["median_retinal_size"] for r in b], [r[m]["median_error"] for r in b], "o-",
                      label=LABELS[m])
        ax[1, 0].plot(noise, [r[m]["median_diag_error"] for r in a], "o-", label=LABELS[m])
        ax[1, 1].plot(noise, [r[m]["median_pp_error"] for r in a], "o-", label=LABELS[m])
    ax[0, 0].set(title="(a) error vs noise", xlabel="mean noise [px]", ylabel="median error")
    ax[0, 1].set(title="(b) error vs retinal scene size (2 px noise)",
                 xlabel="smallest retinal scene size (bbox diag / image diag)", ylabel="median error")
    ax[1, 0].set(title="(c) diagonal entries (fx, fy) vs noise", xlabel="mean noise [px]", ylabel="median error")
    ax[1, 1].set(title="(d) principal point vs noise", xlabel="mean noise [px]", ylabel="median error")
    for x in ax.ravel():
        x.set_yscale("log")
        x.grid(True, alpha=0.3)
        x.legend(fontsize=8)
    fig.suptitle(f"§5 protocol, 60 points, 7 cameras, {data['trials_per_point']} trials per point")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _floats(s):
    return tuple(float(v) for v in s.split(",") if v.strip())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--methods", default=",".join(available_methods()),
                   help=f"comma-separated subset of {','.join(ALL_METHODS)} (default: all available)")
    p.add_argument("--trials", type=int, default=50, help="trials per Fig. 3 cell (default 50)")
    p.add_argument("--fig4-trials", type=int, default=None, help="trials per Fig. 4 point (default --trials)")
    p.add_argument("--estimator", choices=("8point", "refined"), default="8point")
    p.add_argument("--points", default=",".join(map(str, POINTS)), help="subset of 100,60,30,10")
    p.add_argument("--noise", default=",".join(f"{n:g}" for n in NOISES), help="subset of 5,2,1,0.5,0.25")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", default=None, help="write results as JSON here")
    p.add_argument("--markdown", default=None, help="write the Fig. 3 table as Markdown here")
    p.add_argument("--fig4", default="docs/fig4.png", help="PNG path for Fig. 4 (default docs/fig4.png)")
    p.add_argument("--no-fig4", action="store_true", help="skip Fig. 4")
    args = p.parse_args(argv)

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in ALL_METHODS:
            p.error(f"unknown method {m!r}; choose from {', '.join(ALL_METHODS)}")
        if m not in available_methods():
            p.error(f"method {m!r} is not available here (screwcal needs manifold_intersection.calibrate, "
                    "poselib needs the 'bench' extra)")
    args.points = tuple(int(v) for v in _floats(args.points))
    args.noise = _floats(args.noise)
    if any(n not in POINTS for n in args.points) or any(n not in NOISES for n in args.noise):
        p.error("--points / --noise must be subsets of the paper's grid")
    if args.trials < 1:
        p.error("--trials must be >= 1")
    args.fig4_trials = args.trials if args.fig4_trials is None else args.fig4_trials

    print(f"methods: {', '.join(methods)}; estimator: {args.estimator}; trials/cell: {args.trials}; "
          f"workers: {args.workers}", flush=True)
    rows, summary = fig3(args, methods)
    table = print_table(rows, summary, methods)
    print("\nFig. 3 (median calibration error, 6 cameras)\n")
    print(table, flush=True)

    out = {"config": {"methods": methods, "estimator": args.estimator, "trials": args.trials,
                      "image_size": IMAGE_SIZE, "seed_rule": "cell_index*1000 + trial"},
           "fig3": rows, "fig3_summary": summary}
    if not args.no_fig4:
        data = fig4(args, methods)
        plot_fig4(data, methods, args.fig4)
        out["fig4"] = data
        print(f"\nFig. 4: {args.fig4} ({data['wall_time_s']:.1f} s)")
        for r in data["a_c_d_vs_noise"]:
            print(f"  noise {r['noise_px']:g} px: " + ", ".join(
                f"{m} {_fmt(r[m]['median_error'])}" for m in methods))
        for r in data["b_vs_retinal_size"]:
            print(f"  retinal size {r['median_retinal_size']:.3f}: " + ", ".join(
                f"{m} {_fmt(r[m]['median_error'])}" for m in methods))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)
    if args.markdown:
        os.makedirs(os.path.dirname(os.path.abspath(args.markdown)), exist_ok=True)
        with open(args.markdown, "w") as f:
            f.write(f"Median calibration error, §5 protocol, 6 cameras, {args.trials} trials per cell, "
                    f"F from the {args.estimator} estimator.\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
