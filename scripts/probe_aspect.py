"""Offline probe of the aspect test (intrinsics_fusion.aspect_test): re-adjust cached screwcal models with fx, fy apart.

For every cached screwcal run of the policy benchmark (bench_policy.py's cache, RUN/out/sparse/0, one camera),
bundle-adjust the final model twice from where it is: every intrinsic free in its own model, and with fx, fy
apart (SIMPLE_PINHOLE -> PINHOLE; SIMPLE_RADIAL, RADIAL -> OPENCV, whose tangential terms are then free too).
Prints one JSON line per run (likelihood ratio 2(C_same - C_free)/sigma2_free on the added dof, pose errors of
the final model, of the re-adjusted one and of the freed one against the run's ground truth) and, with
--analyse, the medians over seeds as ratios to the best COLMAP mode of a policy-benchmark report. With
--without-distortion, cameras with distortion (SIMPLE_RADIAL, RADIAL) are re-adjusted instead as the model as
mapped, PINHOLE and SIMPLE_PINHOLE (the distortion dropped; PINHOLE has as many parameters as SIMPLE_RADIAL).

  python scripts/probe_aspect.py --out rows.jsonl fountain-P11 herzjesu-P8-four ...
  python scripts/probe_aspect.py --analyse rows.jsonl --report docs/policy_bench.json
  python scripts/probe_aspect.py --without-distortion --out rows.jsonl dtu-scan37-corner ...
  python scripts/probe_aspect.py --radial --out rows.jsonl fountain-P11 herzjesu-P8 facade ...

With --radial, cameras without distortion (SIMPLE_PINHOLE, PINHOLE: the models the aspect test chooses between)
are re-adjusted from their final model as SIMPLE_PINHOLE (one focal length), PINHOLE (fx, fy apart: the aspect
test's alternative) and RADIAL (one focal length, k1, k2: the residual radial distortion of the pixels), each with
every intrinsic free; each alternative's likelihood ratio against SIMPLE_PINHOLE, 2(C_SP − C_alt)/σ²_alt, on its
added dof (1 and 2), and the pose errors of all three.
"""

from __future__ import annotations

import argparse
import json
import statistics as st
from pathlib import Path

import numpy as np

CONVERT = {"SIMPLE_PINHOLE": ("PINHOLE", lambda p: [p[0], p[0], p[1], p[2]], 1),
           "SIMPLE_RADIAL": ("OPENCV", lambda p: [p[0], p[0], p[1], p[2], p[3], 0, 0, 0], 4),
           "RADIAL": ("OPENCV", lambda p: [p[0], p[0], p[1], p[2], p[3], p[4], 0, 0], 3)}
BASELINES = ("colmap_default", "colmap_pinhole_all", "viewgraph_global")


def _ba(rec) -> tuple[float, float]:
    from colmap_screwcal import intrinsics_fusion

    stats: dict = {}
    sigma2, _ = intrinsics_fusion.bundle_adjust(rec, refine_focal=True, refine_principal_point=True,
                                                refine_extra=True, stats=stats)
    return stats["cost"], sigma2


def probe(cache: Path, scenes: list[str], out: Path, without_distortion: bool = False,
          method: str = "screwcal", radial: bool = False) -> None:
    import pycolmap
    from colmap_screwcal.console import quiet_pycolmap
    from colmap_screwcal.research.bench_methods import gt_from_json
    from colmap_screwcal.research.evaluation import pose_errors

    quiet_pycolmap()
    with out.open("a") as fh:
        for name in scenes:
            for spec_path in sorted((cache / "runs" / name / method).glob("seed*.spec.json")):
                seed = int(spec_path.name[len("seed"):].split(".")[0])
                found = sorted(spec_path.with_name(f"seed{seed}").rglob("cameras.bin"))  # RUN[/out]/sparse/0
                if not found:
                    continue
                sparse = found[0].parent
                spec = json.loads(spec_path.read_text())
                gt = gt_from_json(spec["gt"])
                rec = pycolmap.Reconstruction(str(sparse))
                if len(rec.cameras) != 1:
                    continue
                cid, cam = next(iter(rec.cameras.items()))
                if radial:
                    if cam.model.name in ("SIMPLE_PINHOLE", "PINHOLE"):
                        _probe_radial(rec, cid, cam, gt, name, seed, fh)
                    continue
                if without_distortion:
                    if cam.model.name in ("SIMPLE_RADIAL", "RADIAL"):
                        _probe_without_distortion(rec, cid, cam, gt, name, seed, fh)
                    continue
                if cam.model.name not in CONVERT:
                    continue
                to, params, ddof = CONVERT[cam.model.name]
                same = pycolmap.Reconstruction(rec)
                c_same, _ = _ba(same)
                free = pycolmap.Reconstruction(rec)
                free.cameras[cid] = pycolmap.Camera(camera_id=cid, model=to, width=cam.width, height=cam.height,
                                                    params=params(list(cam.params)))
                c_free, s2 = _ba(free)
                err = {k: pose_errors(r, gt) for k, r in (("final", rec), ("reba", same), ("free", free))}
                row = {"scene": name, "seed": seed, "model": cam.model.name, "to": to, "ddof": ddof,
                       "lr": 2 * (c_same - c_free) / s2,
                       **{k: [e["median_center_error"], e["median_rotation_error_deg"]] for k, e in err.items()},
                       "paramsA": [float(v) for v in same.cameras[cid].params],
                       "paramsB": [float(v) for v in free.cameras[cid].params]}
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                print(name, seed, cam.model.name, f"lr={row['lr']:.1f}", row["final"], row["free"], flush=True)


def _probe_without_distortion(rec, cid, cam, gt, name, seed, fh) -> None:
    import pycolmap
    from colmap_screwcal.research.evaluation import pose_errors

    p = [float(v) for v in cam.params]
    row = {"scene": name, "seed": seed, "model": cam.model.name}
    for label, model, params in (("same", cam.model.name, p), ("PINHOLE", "PINHOLE", [p[0], p[0], p[1], p[2]]),
                                 ("SIMPLE_PINHOLE", "SIMPLE_PINHOLE", p[:3])):
        r = pycolmap.Reconstruction(rec)
        r.cameras[cid] = pycolmap.Camera(camera_id=cid, model=model, width=cam.width, height=cam.height, params=params)
        cost, s2 = _ba(r)
        e = pose_errors(r, gt)
        row[label] = {"cost": cost, "s2": s2, "err": [e["median_center_error"], e["median_rotation_error_deg"]],
                      "params": [float(v) for v in r.cameras[cid].params]}
    fh.write(json.dumps(row) + "\n")
    fh.flush()
    s2 = row["same"]["s2"]
    print(name, seed, cam.model.name, " ".join(
        f"{k}: 2dC/s2 {2 * (row[k]['cost'] - row['same']['cost']) / s2:.1f} rot {row[k]['err'][1]:.4f}"
        for k in ("same", "PINHOLE", "SIMPLE_PINHOLE")), flush=True)


def _probe_radial(rec, cid, cam, gt, name, seed, fh) -> None:
    import pycolmap
    from colmap_screwcal.research.evaluation import pose_errors

    K = np.asarray(cam.calibration_matrix(), float)
    f, cx, cy = (K[0, 0] + K[1, 1]) / 2, K[0, 2], K[1, 2]
    final = pose_errors(rec, gt)
    row = {"scene": name, "seed": seed, "model": cam.model.name,
           "final": [final["median_center_error"], final["median_rotation_error_deg"]]}
    for label, params in (("SIMPLE_PINHOLE", [f, cx, cy]), ("PINHOLE", [f, f, cx, cy]),
                          ("RADIAL", [f, cx, cy, 0.0, 0.0])):
        r = pycolmap.Reconstruction(rec)
        r.cameras[cid] = pycolmap.Camera(camera_id=cid, model=label, width=cam.width, height=cam.height,
                                         params=params)
        cost, s2 = _ba(r)
        e = pose_errors(r, gt)
        row[label] = {"cost": cost, "s2": s2, "err": [e["median_center_error"], e["median_rotation_error_deg"]],
                      "params": [float(v) for v in r.cameras[cid].params]}
    for label in ("PINHOLE", "RADIAL"):
        row[label]["lr"] = 2 * (row["SIMPLE_PINHOLE"]["cost"] - row[label]["cost"]) / row[label]["s2"]
    fh.write(json.dumps(row) + "\n")
    fh.flush()
    print(name, seed, cam.model.name, f"final c/r {row['final'][0]:.5g} / {row['final'][1]:.4f};", " ".join(
        f"{k}: lr {row[k].get('lr', 0.0):.1f} c/r {row[k]['err'][0]:.5g} / {row[k]['err'][1]:.4f};"
        for k in ("SIMPLE_PINHOLE", "PINHOLE", "RADIAL")), flush=True)


def analyse(rows_path: Path, report: Path) -> None:
    from scipy.special import chdtri

    rows = [json.loads(line) for line in rows_path.read_text().splitlines() if line.strip()]
    rep = json.loads(report.read_text())
    per: dict = {}
    for r in rep["rows"]:
        if r["method"] in BASELINES and r.get("ok"):
            per.setdefault(r["scene"], {}).setdefault(r["method"], []).append((r["center_err"], r["rot_err_deg"]))
    best = {s: tuple(min(st.median(x[i] for x in v) for v in m.values()) for i in (0, 1)) for s, m in per.items()}
    by: dict = {}
    for r in rows:
        by.setdefault(r["scene"], []).append(r)
    print(f"{'scene':34s} {'model':14s} {'LR':>7s}  final c/r ratio   free c/r ratio   policy")
    for s, v in by.items():
        lr = st.median(x["lr"] for x in v)
        thr = float(chdtri(v[0]["ddof"], 0.01))
        f = [st.median(x["final"][i] for x in v) for i in (0, 1)]
        g = [st.median(x["free"][i] for x in v) for i in (0, 1)]
        b = best.get(s, (float("nan"),) * 2)
        pol = g if lr > thr else f
        print(f"{s:34s} {v[0]['model']:14s} {lr:7.1f}  {f[0] / b[0]:5.2f}/{f[1] / b[1]:5.2f}      "
              f"{g[0] / b[0]:5.2f}/{g[1] / b[1]:5.2f}      {pol[0] / b[0]:5.2f}/{pol[1] / b[1]:5.2f}"
              f"{' *' if lr > thr else ''}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="*")
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"))
    ap.add_argument("--out", type=Path, help="JSON lines to append to")
    ap.add_argument("--analyse", type=Path, help="JSON lines of an earlier probe")
    ap.add_argument("--method", default="screwcal", help="the cached method whose models are probed (screwcal)")
    ap.add_argument("--without-distortion", action="store_true",
                    help="re-adjust cameras with distortion without it (PINHOLE, SIMPLE_PINHOLE) instead")
    ap.add_argument("--radial", action="store_true",
                    help="re-adjust cameras without distortion as SIMPLE_PINHOLE, PINHOLE and RADIAL instead")
    ap.add_argument("--report", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "policy_bench.json")
    args = ap.parse_args(argv)
    if args.analyse:
        analyse(args.analyse, args.report)
        return 0
    if not args.out or not args.scenes:
        ap.error("give --out and scenes, or --analyse")
    probe(args.cache, args.scenes, args.out, without_distortion=args.without_distortion, method=args.method,
          radial=args.radial)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
