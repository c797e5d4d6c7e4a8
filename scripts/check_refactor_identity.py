#!/usr/bin/env python
"""Proof that the calibration-layer refactor (issue 8) moved nothing: the same seeded inputs give the same K.

Runs, on a fixed set of inputs,
  (a) four scripts/bench_synthetic.py cells × 5 trials (screwcal only): the K of every trial and the cell's
      median errors;
  (b) calibrate() on seeded synthetic F's with each prior kind (zero skew + unit aspect, principal point with
      and without its sigma, rotation angles, all together), with start_K, without refinement, with weights,
      with a voting subset, with outliers, and on degenerate data (turntable, two pairs),
and writes a JSON of the results.  It runs against either API: the package found first on sys.path decides
(``PYTHONPATH=/tmp/before`` for the tree before the refactor, whose priors were one ``Priors`` dataclass and
whose tuned constants were keyword arguments); only the call syntax is adapted.

Usage::

    cd /tmp && PYTHONPATH=/tmp/before python /work/main/scripts/check_refactor_identity.py --out before.json
    cd /tmp && python /work/main/scripts/check_refactor_identity.py --out after.json
    python /work/main/scripts/check_refactor_identity.py --compare before.json after.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import warnings
from pathlib import Path

import numpy as np

import colmap_screwcal
from colmap_screwcal import calibrate
from colmap_screwcal import screw_transform as st
from colmap_screwcal.research import synthetic as sy

OLD_API = hasattr(colmap_screwcal, "Priors")
SIZE = (500, 500)
BENCH_CELLS = (0, 6, 12, 18)  # (points, noise): (100, 5), (60, 1), (30, 0.5), (10, 0.25) of Fig. 3
BENCH_TRIALS = 5


def _call(Fs, size, prior_spec: dict | None = None, **kw):
    """calibrate() with priors given as the old Priors fields and options as the old keyword arguments."""
    prior_spec = dict(prior_spec or {})
    if OLD_API:
        return calibrate(Fs, size, priors=colmap_screwcal.Priors(**prior_spec), **kw)
    from colmap_screwcal import (CalibrationOptions, PrincipalPoint, RotationAngles, UnitAspect,
                                 ZeroSkew)

    opt_names = ("bins", "samples_per_level", "max_levels", "max_voting_pairs", "refine")
    opts = CalibrationOptions(**{k: kw.pop(k) for k in opt_names if k in kw})
    priors = []
    if prior_spec.get("rotation_angles"):
        priors.append(RotationAngles(prior_spec["rotation_angles"]))
    if prior_spec.get("zero_skew"):
        priors.append(ZeroSkew())
    if prior_spec.get("unit_aspect"):
        priors.append(UnitAspect())
    if prior_spec.get("principal_point") is not None:
        cx, cy = prior_spec["principal_point"]
        priors.append(PrincipalPoint(cx, cy, prior_spec.get("principal_point_sigma")))
    return calibrate(Fs, size, priors=priors, options=opts, **kw)


def _record(cal) -> dict:
    d = cal.diagnostics
    return {
        "K": cal.K.tolist(), "K_std": cal.K_std.tolist(), "covariance": cal.covariance.tolist(),
        "confidence": cal.confidence, "principal_point_determined": cal.principal_point_determined,
        "pairs_used": np.asarray(cal.pairs_used).tolist(), "pairs_rejected": np.asarray(cal.pairs_rejected).tolist(),
        "theta": cal.theta.tolist(), "gamma": cal.gamma.tolist(),
        "axis_vanishing_point": cal.axis_vanishing_point.tolist(), "residuals": cal.residuals.tolist(),
        "warnings": list(cal.warnings),
        "diagnostics": {k: d[k] for k in ("levels", "votes", "region_half_width", "voting_pairs",
                                          "samples_per_level", "K_voting", "hyperplane_manifolds", "flatness",
                                          "normaliser")},
    }


def _scene_fs(seed, n_cameras=6, n_points=60, noise=0.0, **kw):
    rng = np.random.default_rng(seed)
    sc = sy.random_scene(rng, n_points, n_cameras, **kw)
    x = sy.project(sc)
    if noise:
        Fs, pairs = sy.pair_fundamentals(sy.add_noise(rng, x, noise), "8point")
    else:
        Fs = [sy.true_fundamental(sc.K, sc.R[i], sc.t[i], sc.R[j], sc.t[j])
              for i in range(n_cameras) for j in range(i + 1, n_cameras)]
        pairs = [(i, j) for i in range(n_cameras) for j in range(i + 1, n_cameras)]
    return sc, np.asarray(Fs), pairs


def _turntable_fs(K):
    from scipy.spatial.transform import Rotation

    R0 = Rotation.from_euler("xyz", [-110, 5, 80], degrees=True).as_matrix()
    C0 = np.array([3.0, 0.5, 1.5])
    Rs, ts = [], []
    for phi in np.deg2rad([0, 12, 25, 33, 47, 60]):
        Rz = Rotation.from_euler("z", phi).as_matrix()
        Rs.append(R0 @ Rz.T)
        ts.append(-Rs[-1] @ Rz @ C0)
    return np.array([sy.true_fundamental(K, Rs[i], ts[i], Rs[j], ts[j]) for i in range(6) for j in range(i + 1, 6)])


def bench_cells() -> dict:
    root = Path(colmap_screwcal.__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("bench_synthetic", root / "scripts" / "bench_synthetic.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = {}
    for cell in BENCH_CELLS:
        n_pts, noise = bench.POINTS[cell // len(bench.NOISES)], bench.NOISES[cell % len(bench.NOISES)]
        tasks = [(cell, t, n_pts, 6, noise, (0.5, 0.9), ("screwcal",), "8point") for t in range(BENCH_TRIALS)]
        results = [bench.run_trial(t) for t in tasks]
        Ks = []
        for t in range(BENCH_TRIALS):  # the K of each trial, drawn exactly as run_trial draws it
            rng = np.random.default_rng(cell * 1000 + t)
            scene = sy.random_scene(rng, n_pts, 6, bench.IMAGE_SIZE, fill=(0.5, 0.9))
            obs = sy.add_noise(rng, sy.project(scene), noise)
            Fs, _ = sy.pair_fundamentals(obs, method="8point")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                Ks.append(bench._run_method("screwcal", Fs, scene, obs).tolist())
        s = bench.summarise(results, ["screwcal"])["screwcal"]
        out[f"cell{cell}"] = {"points": n_pts, "noise": noise, "Ks": Ks,
                              **{k: s[k] for k in ("median_error", "median_diag_error", "median_pp_error")}}
    return out


def calibrate_cases() -> dict:
    cases = {}
    sc, Fs, pairs = _scene_fs(1)
    sc_n, Fs_n, pairs_n = _scene_fs(2, n_points=40, noise=1.0)
    sc_pp, Fs_pp, _ = _scene_fs(8, n_points=30, noise=2.0)
    i, j = pairs[0]
    theta0 = float(st.screw_from_poses(sc.R[i], sc.t[i], sc.R[j], sc.t[j]).theta)
    i, j = pairs_n[1]
    theta1 = float(st.screw_from_poses(sc_n.R[i], sc_n.t[i], sc_n.R[j], sc_n.t[j]).theta)
    pp = (float(sc_pp.K[0, 2]), float(sc_pp.K[1, 2]))
    rng = np.random.default_rng(10)
    _, Fo, _ = _scene_fs(10, n_cameras=7, n_points=100, noise=0.5)
    for k in rng.choice(len(Fo), len(Fo) // 5, replace=False):
        U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
        Fo[k] = U @ np.diag([1.0, rng.uniform(0.1, 1), 0]) @ Vt
    _, Fs12, pairs12 = _scene_fs(16, n_cameras=12, n_points=40, noise=0.5)
    K_start = sc_n.K * np.array([[1.03, 1, 1], [1, 0.98, 1], [1, 1, 1]]) + np.array([[0, 0, 6], [0, 0, -4], [0, 0, 0]])
    square = {"zero_skew": True, "unit_aspect": True}
    specs = {
        "exact_free": (Fs, {}, {}),
        "exact_seed5": (Fs, {}, {"seed": 5}),
        "noisy_free": (Fs_n, {}, {}),
        "noisy_pairs_weights": (Fs_n, {}, {"pairs": pairs_n, "weights": np.linspace(30, 200, len(Fs_n))}),
        "noisy_no_refine": (Fs_n, {}, {"refine": False}),
        "noisy_options": (Fs_n, {}, {"bins": 5, "samples_per_level": 350, "max_levels": 6}),
        "zero_skew": (Fs_n, {"zero_skew": True}, {}),
        "unit_aspect": (Fs_n, {"unit_aspect": True}, {}),
        "square_pixels": (Fs_n, square, {}),
        "square_three_pairs": (Fs[:3], square, {}),
        "pp_sigma": (Fs_pp, {"principal_point": pp, "principal_point_sigma": 1.0}, {}),
        "pp_default_sigma": (Fs_pp, {"principal_point": pp}, {}),
        "pp_outside_box": (Fs_pp, {"principal_point": (490.0, 10.0), "principal_point_sigma": 30.0}, {}),
        "rotation_exact": (Fs, {"rotation_angles": {0: theta0}}, {}),
        "rotation_noisy": (Fs_n, {"rotation_angles": {1: theta1, 3: 0.4}}, {}),
        "all_priors": (Fs_n, {**square, "principal_point": (250.0, 250.0), "principal_point_sigma": 5.0,
                              "rotation_angles": {1: theta1}}, {}),
        "start_K": (Fs_n, {}, {"start_K": K_start}),
        "start_K_square": (Fs_n, square, {"start_K": K_start}),
        "start_K_square_pp": (Fs_n, {**square, "principal_point": (250.0, 250.0), "principal_point_sigma": 10.0},
                              {"start_K": K_start}),
        "outliers": (Fo, {}, {}),
        "voting_subset": (Fs12, {}, {"pairs": pairs12, "max_voting_pairs": 10}),
        "turntable": (_turntable_fs(np.array([[700.0, 0, 240], [0, 720, 260], [0, 0, 1]])), {}, {}),
        "two_pairs": (Fs[:2], {}, {}),
        "axes_through_one_point": (_scene_fs(21, noise=1.0, target_radius=0.0)[1], {}, {}),
    }
    for name, (F, prior_spec, kw) in specs.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cases[name] = _record(_call(F, SIZE, prior_spec, **kw))
    return cases


def _flatten(a, b, path, out):
    """Walk two JSON trees; collect (path, |Δ|, |Δ|/scale) for numbers and mismatches for the rest."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out["mismatch"].append(f"{path}/{k}: only in one")
            else:
                _flatten(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out["mismatch"].append(f"{path}: lengths {len(a)} vs {len(b)}")
        for n, (x, y) in enumerate(zip(a, b)):
            _flatten(x, y, f"{path}[{n}]", out)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        x, y = float(a), float(b)
        if np.isnan(x) and np.isnan(y):
            return
        d = abs(x - y)
        out["numbers"].append((path, d))
    elif a != b:
        out["mismatch"].append(f"{path}: {a!r} vs {b!r}")


def compare(path_a: str, path_b: str) -> int:
    a, b = (json.loads(Path(p).read_text()) for p in (path_a, path_b))
    out = {"numbers": [], "mismatch": []}
    _flatten(a["results"], b["results"], "", out)
    dK, dK_rel, other = 0.0, 0.0, 0.0
    n_K = 0
    for section in ("bench", "calibrate"):
        for name, ra in a["results"][section].items():
            rb = b["results"][section][name]
            for Ka, Kb in ([(ra["K"], rb["K"])] if "K" in ra else list(zip(ra["Ks"], rb["Ks"]))):
                Ka, Kb = np.asarray(Ka), np.asarray(Kb)
                dK = max(dK, float(np.abs(Ka - Kb).max()))
                dK_rel = max(dK_rel, float(np.abs(Ka - Kb).max() / abs(Ka[0, 0])))
                n_K += 1
    other = max((d for _, d in out["numbers"]), default=0.0)
    print(f"{n_K} K's compared: max |ΔK| = {dK:.3g} px, max |ΔK|/fx = {dK_rel:.3g}")
    print(f"{len(out['numbers'])} numbers compared (K, std, covariance, θ, γ, residuals, votes, errors, …): "
          f"max |Δ| = {other:.3g}")
    worst = sorted(out["numbers"], key=lambda t: -t[1])[:5]
    for p, d in worst:
        if d > 0:
            print(f"  {p}: {d:.3g}")
    print(f"{len(out['mismatch'])} non-numeric differences" + (":" if out["mismatch"] else ""))
    for m in out["mismatch"][:20]:
        print("  " + m)
    return 0 if dK_rel <= 1e-12 and not out["mismatch"] else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="write the results as JSON here")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"), help="compare two outputs")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    res = {"package": str(Path(colmap_screwcal.__file__).resolve().parent), "api": "old" if OLD_API else "new",
           "results": {"bench": bench_cells(), "calibrate": calibrate_cases()}}
    text = json.dumps(res, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(f"{res['package']} ({res['api']} API): {len(res['results']['bench'])} bench cells, "
          f"{len(res['results']['calibrate'])} calibrate() cases" + (f" -> {args.out}" if args.out else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
