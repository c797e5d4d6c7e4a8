#!/usr/bin/env python
"""Scale benchmark (issue 12): the calibration stages against COLMAP's incremental mapping, 20 → 300 images.

Its own fast generator: synthetic COLMAP databases written directly with pycolmap's Database API — no
image rendering, no SIFT.  One camera of known K (1024×768, fx 1100, fy 1090, cx 530, cy 372); random 3-D
points in a ball of radius 3 with outward "surface normals" (a point is seen from a camera within 75° of
its normal, and detected with probability 0.8); cameras at distance 9–11 from the centre within 55° of
the +z axis, each looking at a random target within ±1.5 of the centre with a random roll (general
motion: the optical axes do not all meet).  Keypoints: the projections + 0.5 px Gaussian noise (+ 30 %
unmatched clutter); matches: the shared points (+ 2 % wrong matches); two-view geometry UNCALIBRATED
with the true F.  The stored camera is COLMAP's guess (SIMPLE_RADIAL, f = 1.2·max(w, h), centre, k = 0).

For each size: read + F re-estimation (colmap_io.read_database) with the per-camera cap and with all pairs,
calibrate() on the result, the figure (figures.plot_calibration, bounded and — up to --figure-all-max-pairs
— drawing every pair as before issue 12), and COLMAP's incremental mapping of the database (the capped
calibration's K written, refine "focal").  The K error with the cap vs with all pairs is the median over
the seeds (each seed a new database).

Usage:  python scripts/bench_scale.py [--sizes 20 50 100 200 300] [--seeds 0 1 2] [--quick]
Writes docs/scale_bench.{json,md,png}.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pycolmap

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from colmap_screwcal import colmap_io, database_write, figures, mapping  # noqa: E402
from colmap_screwcal.manifold_intersection import calibrate  # noqa: E402
from colmap_screwcal.pair_selection import DEFAULT_MAX_PAIRS  # noqa: E402

K_TRUE = np.array([[1100.0, 0.0, 530.0], [0.0, 1090.0, 372.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (1024, 768)


# ----------------------------------------------------------------------------------------------------------
# generator


def _look_at(centre: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """R (cam_from_world) of a camera at ``centre`` whose optical axis (+z) points at ``target``."""
    z = target - centre
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    c, s = math.cos(roll), math.sin(roll)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ R


def _skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0.0]])


def make_scale_database(
    path: str | Path,
    num_images: int,
    *,
    K: np.ndarray = K_TRUE,
    image_size: tuple[int, int] = IMAGE_SIZE,
    num_points: int = 2500,
    seed: int = 0,
    noise_px: float = 0.5,
    outlier_fraction: float = 0.02,
    min_matches: int = 20,
    stored_model: str = "SIMPLE_RADIAL",
    stored_params: list[float] | None = None,
    distortion_camera: "pycolmap.Camera | None" = None,
) -> dict:
    """Write a synthetic one-camera database (see the module docstring); returns its ground truth.

    ``distortion_camera``: a pycolmap camera (same size) whose model distorts the keypoints (img_from_cam);
    its K must be ``K``.  ``stored_model``/``stored_params``: the camera written to the database (default
    COLMAP's guess).  Returns {"K", "image_size", "cam_from_world": {image_id: 3×4}, "num_pairs"}.
    """
    path = Path(path)
    if path.exists():
        raise FileExistsError(path)
    rng = np.random.default_rng(seed)
    w, h = image_size
    # scene
    d = rng.normal(size=(num_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = d * (3.0 * rng.uniform(0.3, 1.0, size=(num_points, 1)) ** (1 / 3))
    normals = d
    # cameras
    poses = {}
    for i in range(1, num_images + 1):
        while True:
            v = rng.normal(size=3)
            v /= np.linalg.norm(v)
            if v[2] > math.cos(math.radians(55)):
                break
        centre = v * rng.uniform(9.0, 11.0)
        R = _look_at(centre, rng.uniform(-1.5, 1.5, size=3), rng.uniform(-math.pi, math.pi))
        poses[i] = np.c_[R, -R @ centre]
    # projections and visibility
    ids = sorted(poses)
    kp_index = np.full((len(ids), num_points), -1, dtype=np.int64)
    keypoints = {}
    for a, i in enumerate(ids):
        P = poses[i]
        C = -P[:, :3].T @ P[:, 3]
        Xc = X @ P[:, :3].T + P[:, 3]
        view = C - X
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        seen = (Xc[:, 2] > 0.1) & (np.einsum("ij,ij->i", view, normals) > math.cos(math.radians(75)))
        seen &= rng.uniform(size=num_points) < 0.8
        n = Xc[:, :2] / np.where(Xc[:, 2:] > 0.1, Xc[:, 2:], 1.0)
        if distortion_camera is not None:
            xy = np.asarray(distortion_camera.img_from_cam(np.c_[n, np.ones(num_points)]), dtype=float)
        else:
            xy = n @ K[:2, :2].T + K[:2, 2]
        xy = xy + rng.normal(scale=noise_px, size=xy.shape)
        seen &= np.isfinite(xy).all(axis=1) & (xy[:, 0] > 0) & (xy[:, 0] < w) & (xy[:, 1] > 0) & (xy[:, 1] < h)
        pts = np.flatnonzero(seen)
        clutter = rng.uniform([0, 0], [w, h], size=(int(0.3 * len(pts)), 2))
        allxy = np.concatenate([xy[pts], clutter])
        order = rng.permutation(len(allxy))  # keypoint order unrelated to the point ids
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        kp_index[a, pts] = inv[: len(pts)]
        keypoints[i] = allxy[order].astype(np.float32)
    Kinv = np.linalg.inv(K)
    num_pairs = 0
    cfg = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
    with pycolmap.Database.open(str(path)) as db:
        with pycolmap.DatabaseTransaction(db):
            cam = pycolmap.Camera.create_from_model_name(1, stored_model, 1.2 * max(w, h), w, h)
            if stored_params is not None:
                cam.params = stored_params
            cid = db.write_camera(cam)
            rig = pycolmap.Rig(rig_id=1)
            sensor = pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=cid)
            rig.add_ref_sensor(sensor)
            rid = db.write_rig(rig)
            for i in ids:
                fr = pycolmap.Frame()
                fr.rig_id = rid
                fr.add_data_id(pycolmap.data_t(sensor_id=sensor, id=i))
                fid = db.write_frame(fr)
                db.write_image(pycolmap.Image(name=f"{i:05d}.png", camera_id=cid, frame_id=fid, image_id=i),
                               use_image_id=True)
                db.write_keypoints(i, keypoints[i])
            for a in range(len(ids)):
                for b in range(a + 1, len(ids)):
                    shared = (kp_index[a] >= 0) & (kp_index[b] >= 0)
                    m = int(shared.sum())
                    if m < min_matches:
                        continue
                    M = np.stack([kp_index[a, shared], kp_index[b, shared]], axis=1)
                    n_out = int(round(outlier_fraction * m))
                    if n_out:
                        rows = rng.choice(m, n_out, replace=False)
                        M[rows, 1] = rng.integers(0, len(keypoints[ids[b]]), size=n_out)
                    M = M.astype(np.uint32)
                    P1, P2 = poses[ids[a]], poses[ids[b]]
                    R = P2[:, :3] @ P1[:, :3].T
                    t = P2[:, 3] - R @ P1[:, 3]
                    F = Kinv.T @ _skew(t) @ R @ Kinv
                    g = pycolmap.TwoViewGeometry()
                    g.config = cfg
                    g.F = F / np.linalg.norm(F)
                    g.inlier_matches = M
                    db.write_matches(ids[a], ids[b], M)
                    db.write_two_view_geometry(ids[a], ids[b], g)
                    num_pairs += 1
    return {"K": K, "image_size": image_size, "cam_from_world": poses, "num_pairs": num_pairs}


# ----------------------------------------------------------------------------------------------------------
# stages


def k_error(K: np.ndarray, K0: np.ndarray = K_TRUE) -> dict:
    """Relative focal error (max of fx, fy), principal-point error (px) and the RMS of the four entries / f."""
    d = np.array([K[0, 0] - K0[0, 0], K[1, 1] - K0[1, 1], K[0, 2] - K0[0, 2], K[1, 2] - K0[1, 2]])
    return {"focal_rel": float(max(abs(d[0]) / K0[0, 0], abs(d[1]) / K0[1, 1])),
            "pp_px": float(np.hypot(d[2], d[3])),
            "k_rms_rel": float(np.sqrt(np.mean(d ** 2)) / K0[0, 0])}


def calibration_stages(db: Path, cap: int | None, *, workers: int, seed: int, figure_dir: Path | None,
                       figure_all: bool = False) -> dict:
    t0 = time.perf_counter()
    res = colmap_io.read_database(db, max_pairs_per_camera=cap, num_workers=workers)
    t_read = time.perf_counter() - t0
    plist = res.pairs[1]
    Fs = np.stack([p.F for p in plist])
    ids = [(p.image_id1, p.image_id2) for p in plist]
    wts = np.array([p.num_inliers for p in plist], float)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate(Fs, IMAGE_SIZE, pairs=ids, weights=wts, seed=seed)
    t_cal = time.perf_counter() - t0
    out = {"pairs_total": res.total[1], "pairs_used": len(plist), "reestimated": res.reestimated[1],
           "read_s": t_read, "reestimate_s": res.reestimate_time_s, "calibrate_s": t_cal,
           "workers": res.num_workers, "K": np.asarray(cal.K).tolist(), **k_error(np.asarray(cal.K))}
    if figure_dir is not None:
        t0 = time.perf_counter()
        figures.plot_calibration(cal, Fs, IMAGE_SIZE, figure_dir / "fig.png")
        out["figure_s"] = time.perf_counter() - t0
        if figure_all:
            t0 = time.perf_counter()
            figures.plot_calibration(cal, Fs, IMAGE_SIZE, figure_dir / "fig_all.png", max_pairs=None)
            out["figure_all_s"] = time.perf_counter() - t0
    out["_K"] = np.asarray(cal.K)
    return out


def run_map(db: Path, K: np.ndarray, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    dbm = work / "map.db"
    shutil.copyfile(db, dbm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        database_write.write_intrinsics(dbm, {1: K}, backup=False)
    images = work / "images"
    images.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    rec = mapping.run_mapping(dbm, images, work / "map", mapper="incremental", refine="focal", num_threads=2, seed=0)
    t = time.perf_counter() - t0
    cam = next(iter(rec.cameras.values()))
    return {"mapping_s": t, "registered": int(rec.num_reg_images()), "points": int(rec.num_points3D()),
            "K_after_mapping": np.asarray(cam.calibration_matrix()).tolist()}


# ----------------------------------------------------------------------------------------------------------
# report


def write_report(results: dict, out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scale_bench.json").write_text(json.dumps(results, indent=1, default=float))
    rows = results["rows"]
    cap = results["cap"]
    lines = [
        "# Scale benchmark (issue 12)",
        "",
        f"Generated by `python scripts/bench_scale.py {' '.join(results['argv'])}` on {results['machine']}. "
        "Synthetic one-camera databases written directly with pycolmap's Database API (module docstring of "
        "the script); every pair with ≥ 20 shared points is a verified UNCALIBRATED pair. Times in seconds, "
        f"seed 0; F re-estimation with {results['workers']} worker process(es); mapping: COLMAP's incremental "
        "mapper, 2 threads, refine focal, from the capped calibration's K.",
        "",
        f"## Stage times, cap = {cap} pairs per camera vs all pairs",
        "",
        "| images | pairs | read+reestimate s (cap / all) | calibrate() s (cap / all) | figure s (bounded / all pairs) "
        "| mapping s | calibration stages / mapping (cap / all) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def f(x, fmt="{:.2f}"):
        return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)

    for r in rows:
        c, a = r["cap"][0], (r["all"][0] if r["all"] else None)
        m = r.get("mapping", {}).get("mapping_s")
        m_note = "" if not r.get("mapping_extrapolated") else " (extrap.)"
        st_c = c["read_s"] + c["calibrate_s"] + c.get("figure_s", 0.0)
        st_a = a["read_s"] + a["calibrate_s"] + a.get("figure_all_s", a.get("figure_s", 0.0)) if a else None
        fig_all = a.get("figure_all_s") if a else None
        if fig_all is None and r.get("figure_all_extrapolated_s"):
            fig_all = r["figure_all_extrapolated_s"]
        lines.append(
            f"| {r['images']} | {c['pairs_total']} | {f(c['read_s'])} / {f(a['read_s'] if a else None)} "
            f"| {f(c['calibrate_s'])} / {f(a['calibrate_s'] if a else None)} "
            f"| {f(c.get('figure_s'))} / {f(fig_all)}{' (extrap.)' if a and 'figure_all_s' not in a else ''} "
            f"| {f(m, '{:.1f}')}{m_note} | {f(st_c / m if m else None, '{:.1%}')} / "
            f"{f(st_a / m if (m and st_a) else None, '{:.1%}')} |")
    lines += ["", "## K error with the cap vs all pairs (median over seeds "
              f"{', '.join(map(str, results['seeds']))})", "",
              "| images | pairs | seeds | focal err (cap / all) | pp err px (cap / all) | K rms / f (cap / all) | ratio cap/all |",
              "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if not r["all"]:
            continue
        n = min(len(r["cap"]), len(r["all"]))
        med = {k: (float(np.median([x[k] for x in r["cap"][:n]])), float(np.median([x[k] for x in r["all"][:n]])))
               for k in ("focal_rel", "pp_px", "k_rms_rel")}
        ratio = med["k_rms_rel"][0] / max(med["k_rms_rel"][1], 1e-12)
        r["k_error_median"] = med
        lines.append(f"| {r['images']} | {r['cap'][0]['pairs_total']} | {n} | {med['focal_rel'][0]:.3%} / "
                     f"{med['focal_rel'][1]:.3%} | {med['pp_px'][0]:.2f} / {med['pp_px'][1]:.2f} | "
                     f"{med['k_rms_rel'][0]:.3%} / {med['k_rms_rel'][1]:.3%} | {ratio:.2f} |")
    if results.get("cap_sweep"):
        lines += ["", "## Choosing the default cap (K error vs cap, median over seeds)", "",
                  "| images | cap | read+reestimate s | calibrate() s | K rms / f | focal err | pp err px |",
                  "|---:|---:|---:|---:|---:|---:|---:|"]
        for s in results["cap_sweep"]:
            lines.append(f"| {s['images']} | {s['cap'] or 'all'} | {s['read_s']:.2f} | {s['calibrate_s']:.2f} | "
                         f"{s['k_rms_rel']:.3%} | {s['focal_rel']:.3%} | {s['pp_px']:.2f} |")
    lines += ["", *results.get("notes", [])]
    (out_dir / "scale_bench.md").write_text("\n".join(lines) + "\n")
    (out_dir / "scale_bench.json").write_text(json.dumps(results, indent=1, default=float))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        P = [r["cap"][0]["pairs_total"] for r in rows]
        ax.loglog(P, [r["cap"][0]["read_s"] for r in rows], "o-", label=f"read+reestimate, cap {cap}")
        ax.loglog(P, [r["cap"][0]["calibrate_s"] for r in rows], "s-", label=f"calibrate(), cap {cap}")
        ax.loglog(P, [r["cap"][0].get("figure_s", np.nan) for r in rows], "^-", label="figure (bounded)")
        pa = [(p, r["all"][0]) for p, r in zip(P, rows) if r["all"]]
        if pa:
            ax.loglog([p for p, _ in pa], [a["read_s"] for _, a in pa], "o--", label="read+reestimate, all pairs")
            ax.loglog([p for p, _ in pa], [a["calibrate_s"] for _, a in pa], "s--", label="calibrate(), all pairs")
        pm = [(p, r["mapping"]["mapping_s"]) for p, r in zip(P, rows) if r.get("mapping")]
        if pm:
            ax.loglog([p for p, _ in pm], [m for _, m in pm], "k*-", label="incremental mapping")
        ax.set_xlabel("verified pairs (one camera)")
        ax.set_ylabel("time [s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        ax.set_title("Calibration stages vs mapping")
        fig.tight_layout()
        fig.savefig(out_dir / "scale_bench.png", dpi=100)
        plt.close(fig)
    except Exception as exc:  # the tables matter more than the plot
        print(f"plot not written: {exc}", file=sys.stderr)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 50, 100, 200, 300])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--cap", type=int, default=DEFAULT_MAX_PAIRS)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--all-max-images", type=int, default=300, help="largest size also run with all pairs")
    ap.add_argument("--all-seeds-max-images", type=int, default=200,
                    help="above this size the all-pairs run uses the first seed only")
    ap.add_argument("--map-max-images", type=int, default=300, help="largest size mapped (others extrapolated)")
    ap.add_argument("--figure-all-max-pairs", type=int, default=3000,
                    help="draw every pair (the figure before issue 12) only up to this many pairs")
    ap.add_argument("--cap-sweep", type=int, nargs="*", default=[], help="caps to sweep at --sweep-images")
    ap.add_argument("--sweep-images", type=int, default=100)
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    ap.add_argument("--resume", action="store_true", help="keep the sizes already in OUT/scale_bench.json")
    ap.add_argument("--all-pairs-seeds", type=int, nargs="*", default=[],
                    help="with --resume: run the all-pairs stage for these extra seeds at the kept sizes "
                         "(the K-error medians over seeds), nothing else")
    args = ap.parse_args(argv)
    pycolmap.logging.minloglevel = 2
    pycolmap.logging.logtostderr = True
    import platform
    import os

    results = {"argv": list(argv if argv is not None else sys.argv[1:]), "cap": args.cap, "workers": args.workers,
               "seeds": args.seeds, "machine": f"{platform.machine()}, {os.cpu_count()} cores (shared)",
               "rows": [], "notes": []}
    old = args.out / "scale_bench.json"
    if args.resume and old.is_file():
        prev = json.loads(old.read_text())
        results["rows"] = [r for r in prev.get("rows", []) if r["images"] in args.sizes]
        if prev.get("cap_sweep"):
            results["cap_sweep"] = prev["cap_sweep"]
        results["argv"] = prev.get("argv", []) + ["+"] + results["argv"]
        results["notes"] = prev.get("notes", [])
    done = {r["images"] for r in results["rows"]}
    if args.resume and args.all_pairs_seeds:
        with tempfile.TemporaryDirectory(prefix="screwcal-scale-") as tmp:
            for row in results["rows"]:
                for seed in args.all_pairs_seeds:
                    if seed < len(row["all"]) or seed >= len(row["cap"]):
                        continue
                    db = Path(tmp) / f"n{row['images']}_s{seed}.db"
                    make_scale_database(db, row["images"], seed=seed)
                    a = calibration_stages(db, 0, workers=args.workers, seed=seed, figure_dir=None)
                    a.pop("_K")
                    row["all"].append(a)
                    db.unlink()
                    print(f"[{row['images']} images, seed {seed}] all pairs: read {a['read_s']:.2f} s calibrate "
                          f"{a['calibrate_s']:.2f} s K rms {a['k_rms_rel']:.3%}", flush=True)
                    write_report(results, args.out)
        write_report(results, args.out)
        return 0
    with tempfile.TemporaryDirectory(prefix="screwcal-scale-") as tmp:
        tmp = Path(tmp)
        for n in args.sizes:
            if n in done:
                continue
            row = {"images": n, "cap": [], "all": []}
            for seed in args.seeds:
                db = tmp / f"n{n}_s{seed}.db"
                t0 = time.perf_counter()
                if db.exists():  # made by the cap sweep
                    with pycolmap.Database.open(str(db)) as d:
                        gt = {"num_pairs": int(d.num_verified_image_pairs())}
                else:
                    gt = make_scale_database(db, n, seed=seed)
                t_gen = time.perf_counter() - t0
                figdir = tmp / f"fig_{n}_{seed}"
                figdir.mkdir()
                c = calibration_stages(db, args.cap, workers=args.workers, seed=seed,
                                       figure_dir=figdir if seed == args.seeds[0] else None)
                Kc = c.pop("_K")
                c["generate_s"] = t_gen
                row["cap"].append(c)
                print(f"[{n} images, seed {seed}] {gt['num_pairs']} pairs; cap: read {c['read_s']:.2f} s "
                      f"calibrate {c['calibrate_s']:.2f} s fig {c.get('figure_s', float('nan')):.2f} s "
                      f"K rms {c['k_rms_rel']:.3%}", flush=True)
                if n <= args.all_max_images and (seed == args.seeds[0] or n <= args.all_seeds_max_images):
                    a = calibration_stages(db, 0, workers=args.workers, seed=seed,
                                           figure_dir=figdir if seed == args.seeds[0] else None,
                                           figure_all=gt["num_pairs"] <= args.figure_all_max_pairs)
                    a.pop("_K")
                    row["all"].append(a)
                    print(f"    all pairs: read {a['read_s']:.2f} s calibrate {a['calibrate_s']:.2f} s "
                          f"fig(all) {a.get('figure_all_s', float('nan')):.2f} s K rms {a['k_rms_rel']:.3%}",
                          flush=True)
                if seed == args.seeds[0] and n <= args.map_max_images:
                    row["mapping"] = run_map(db, Kc, tmp / f"map_{n}")
                    print(f"    mapping {row['mapping']['mapping_s']:.1f} s, "
                          f"{row['mapping']['registered']}/{n} registered", flush=True)
                if seed == args.seeds[0] and n == args.sweep_images:
                    for cap in args.cap_sweep:
                        errs = []
                        for s2 in args.seeds:
                            db2 = db if s2 == seed else tmp / f"n{n}_s{s2}.db"
                            if not db2.exists():
                                make_scale_database(db2, n, seed=s2)
                            errs.append(calibration_stages(db2, cap, workers=args.workers, seed=s2, figure_dir=None))
                        results.setdefault("cap_sweep", []).append({
                            "images": n, "cap": cap, **{k: float(np.median([e[k] for e in errs])) for k in
                                                        ("read_s", "calibrate_s", "k_rms_rel", "focal_rel", "pp_px")}})
                        print(f"    sweep cap {cap}: {results['cap_sweep'][-1]}", flush=True)
                if seed != args.seeds[-1]:
                    db.unlink()
            # figure drawing every pair, extrapolated linearly from the largest measured one
            if row["all"] and "figure_all_s" not in row["all"][0]:
                meas = [(r["all"][0]["pairs_used"], r["all"][0]["figure_all_s"]) for r in results["rows"]
                        if r["all"] and "figure_all_s" in r["all"][0]]
                if meas:
                    p0, t0_ = meas[-1]
                    row["figure_all_extrapolated_s"] = t0_ * row["all"][0]["pairs_used"] / p0
            if "mapping" not in row:
                meas = [(r["images"], r["mapping"]["mapping_s"]) for r in results["rows"] if r.get("mapping")]
                if len(meas) >= 2:
                    (n1, t1), (n2, t2) = meas[-2], meas[-1]
                    expo = math.log(t2 / t1) / math.log(n2 / n1)
                    row["mapping"] = {"mapping_s": t2 * (n / n2) ** expo}
                    row["mapping_extrapolated"] = True
            results["rows"].append(row)
            write_report(results, args.out)
    write_report(results, args.out)
    print((args.out / "scale_bench.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
