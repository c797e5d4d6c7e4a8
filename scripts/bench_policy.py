#!/usr/bin/env python
"""Policy benchmark: screwcal-colmap against plain COLMAP over many scene families (issue 9, items 4-5).

Per scene one SIFT database (max_image_size 1600, exhaustive matching, 2 threads) is built once and cached
under --cache (outside the repository); every method runs on its own copy of it, each (scene, method, seed)
in a child process with a timeout:

  colmap_default      the database as SIFT made it (SIMPLE_RADIAL, f = 1.2 max(w, h), pp at the centre),
                      incremental mapping, COLMAP's default refinement (focal + k, principal point fixed)
  colmap_pinhole_all  PINHOLE from the same guess, BA refines fx, fy, cx, cy
  viewgraph_global    pycolmap.calibrate_view_graph (focal only), then the global mapper (default refinement)
  oracle              PINHOLE with the ground-truth K, held fixed
  screwcal            the product as a user runs it: screwcal-colmap --database COPY --images DIR
                      --output RUN --seed S -q [--screwcal-args]; reads RUN/out/report.json and sparse/0
  screwcal-NAME       a named variant: --variant NAME="extra CLI arguments" (several allowed)

Scenes: --scene-dirs takes scene folders (gt layout: images/, gt/K.txt, gt/cameras/*.camera, optional
gt/distortion.txt) or folders of such folders. Default: the four scenes of ../shared/data, the top-left
2048x1536 crop of the two Strecha scenes (principal point far off-centre; the "full" crop is the shared
scene itself), and whatever scene folders exist under /work/bench_scenes at run time (folders modified in
the last --min-scene-age seconds are skipped as still being written).

Examples:
  python scripts/bench_policy.py --json docs/policy_bench.json --markdown docs/policy_bench.md
  python scripts/bench_policy.py --resume --json docs/policy_bench.json --markdown docs/policy_bench.md \\
      --methods screwcal --variant fixed="--refine none" --variant auto=""
  python scripts/bench_policy.py --resume --rerun screwcal --methods screwcal --json docs/policy_bench.json
  python scripts/bench_policy.py --from-json docs/policy_bench.json --markdown docs/policy_bench.md

Options taking CLI arguments as values (--screwcal-args, --variant) accept the next word even if it
starts with "--" (e.g. --screwcal-args "--refine none").
"""

from __future__ import annotations

import argparse
import datetime
import fnmatch
import hashlib
import json
import math
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data"
DEFAULT_SHARED = ("fountain-P11", "herzjesu-P8", "dtu-scan37", "kitti-seq1")
STRECHA = ("fountain-P11", "herzjesu-P8")
DEFAULT_BENCH_SCENES = Path("/work/bench_scenes")
DEFAULT_CACHE = Path("/work/bench_cache")
BASELINES = ("colmap_default", "colmap_pinhole_all", "viewgraph_global")
BASE_METHODS = BASELINES + ("oracle", "screwcal")
FLAG_RATIO = 1.1
INF = float("inf")

# metrics aggregated over seeds: name -> value of a failed run (None: leave out of the median)
ERROR_METRICS = ("center_err", "center_err_rel", "rot_err_deg", "f_err_pct", "pp_err_px")
OTHER_METRICS = ("before_f_err_pct", "before_pp_err_px", "std_fx", "std_fy", "std_cx", "std_cy", "k1_err_abs",
                 "mapping_s", "pipeline_s", "mean_reprojection_error")


# ----------------------------------------------------------------------------------------------
# pure functions (tested in tests/test_bench_policy.py)
# ----------------------------------------------------------------------------------------------


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def row_metric(row: dict, key: str) -> Optional[float]:
    """The value of a metric in a run row; failures count as infinite error (0 registered)."""
    ok = bool(row.get("ok"))
    if key == "registered":
        return float(row.get("registered") or 0) if ok else 0.0
    if key in ERROR_METRICS:
        v = row.get(key)
        return float(v) if ok and _finite(v) else INF
    if key.startswith("std_"):
        std = row.get("std") or {}
        v = std.get(key[4:]) if isinstance(std, dict) else None
        return float(v) if _finite(v) else None
    if key == "k1_err_abs":
        v = row.get("k1_err")
        return abs(float(v)) if ok and _finite(v) else None
    if key in ("mapping_s", "pipeline_s", "prepare_s"):
        v = (row.get("times") or {}).get(key)
        return float(v) if _finite(v) else None
    v = row.get(key)
    return float(v) if _finite(v) else None


def median_or_none(values: Iterable[Optional[float]]) -> Optional[float]:
    """Median of the values that are not None (inf included: a majority of failures gives inf)."""
    vals = sorted(v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v)))
    if not vals:
        return None
    n = len(vals)
    if n % 2:
        return vals[n // 2]
    a, b = vals[n // 2 - 1], vals[n // 2]
    return 0.5 * (a + b)


def aggregate(rows: Sequence[dict]) -> Dict[Tuple[str, str], dict]:
    """(scene, method) -> medians over seeds of every metric, plus n_seeds, n_fail, trusted counts."""
    groups: Dict[Tuple[str, str], List[dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["method"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        m: Dict[str, Any] = {"n_seeds": len(rs), "n_fail": sum(1 for r in rs if not r.get("ok"))}
        for k in ("registered",) + ERROR_METRICS + OTHER_METRICS:
            m[k] = median_or_none(row_metric(r, k) for r in rs)
        m["num_images"] = max((r.get("num_images") or 0) for r in rs) or None
        tr = [r.get("trusted") for r in rs if r.get("trusted") is not None]
        m["n_trusted"] = sum(1 for t in tr if t) if tr else None
        cov = [r.get("covered_3sigma") for r in rs if r.get("covered_3sigma") is not None]
        m["n_covered"] = sum(1 for c in cov if c) if cov else None
        m["n_with_std"] = len(cov)
        out[key] = m
    return out


def best_baseline(medians: Dict[Tuple[str, str], dict], scene: str, metric: str,
                  baselines: Sequence[str] = BASELINES, min_registered: Optional[float] = None
                  ) -> Tuple[Optional[str], Optional[float]]:
    """The baseline with the smallest median `metric` on `scene` (None when no baseline ran there), among those
    whose median registration is at least `min_registered` (ratio_rows: PARTIAL_FRACTION of the method's own; an
    error over 5 of 51 images is not comparable with one over 51: kitti-seq1-barrel-corner's PINHOLE refine-all);
    all of them where none is."""
    ran = [b for b in baselines if (scene, b) in medians and medians[(scene, b)].get(metric) is not None]

    def comparable(b: str) -> bool:
        reg = medians[(scene, b)].get("registered")
        return min_registered is None or reg is None or reg >= min_registered

    cands = [(medians[(scene, b)][metric], b) for b in ([b for b in ran if comparable(b)] or ran)]
    if not cands:
        return None, None
    v, b = min(cands)
    return b, v


def ratio(value: Optional[float], best: Optional[float]) -> Optional[float]:
    """value / best with failures: both infinite -> None (no comparison), best 0 -> inf unless value 0."""
    if value is None or best is None:
        return None
    if math.isinf(value) and math.isinf(best):
        return None
    if math.isinf(value):
        return INF
    if math.isinf(best):
        return 0.0
    if best == 0:
        return 1.0 if value == 0 else INF
    return value / best


def ratio_rows(medians: Dict[Tuple[str, str], dict], method: str, scenes: Sequence[str],
               baselines: Sequence[str] = BASELINES, flag: float = FLAG_RATIO) -> List[dict]:
    """Per scene: method / best-of(baselines) for the centre and the rotation error, flagged above `flag`."""
    out = []
    for s in scenes:
        if (s, method) not in medians:
            continue
        row = {"scene": s, "method": method}
        own = medians[(s, method)].get("registered")
        for metric in ("center_err", "rot_err_deg"):
            b, bv = best_baseline(medians, s, metric, baselines,
                                  min_registered=None if own is None else PARTIAL_FRACTION * own)
            v = medians[(s, method)].get(metric)
            r = ratio(v, bv)
            row[metric] = {"best_baseline": b, "best": bv, "value": v, "ratio": r,
                           "flag": r is not None and r > flag}
        regs = [(medians[(s, b)]["registered"], b) for b in baselines
                if (s, b) in medians and medians[(s, b)].get("registered") is not None]
        breg, bname = max(regs) if regs else (None, None)
        vreg = medians[(s, method)].get("registered")
        row["registered"] = {"best_baseline": bname, "best": breg, "value": vreg,
                             "flag": breg is not None and vreg is not None and vreg < breg}
        row["flag"] = row["center_err"]["flag"] or row["rot_err_deg"]["flag"] or row["registered"]["flag"]
        out.append(row)
    return out


def coverage(rows: Sequence[dict], method: str, K_gt_of: Dict[str, Any]) -> dict:
    """Per (scene, seed) of `method`: |f_before - f_gt| vs 3 sigma_f as the report states, trust; fractions."""
    items = []
    for r in rows:
        if r["method"] != method:
            continue
        std = r.get("std") if isinstance(r.get("std"), dict) else None
        Kb = r.get("K_before")
        K_gt = K_gt_of.get(r["scene"])
        item = {"scene": r["scene"], "seed": r["seed"], "trusted": r.get("trusted"), "trust": r.get("trust"),
                "covered": None, "f_err_px": None, "sigma_f": None, "z": None}
        if Kb is not None and K_gt is not None and std and _finite(std.get("fx")):
            Kb, K_gt = np.asarray(Kb, float), np.asarray(K_gt, float)
            ex, ey = Kb[0, 0] - K_gt[0, 0], Kb[1, 1] - K_gt[1, 1]
            sx = float(std["fx"])
            sy = float(std["fy"]) if _finite(std.get("fy")) else sx
            zx = abs(ex) / sx if sx > 0 else INF
            zy = abs(ey) / sy if sy > 0 else INF
            item.update(f_err_px=float(ex if abs(ex) >= abs(ey) else ey), sigma_f=sx if zx >= zy else sy,
                        z=float(max(zx, zy)), covered=bool(max(zx, zy) <= 3.0))
        items.append(item)
    with_std = [i for i in items if i["covered"] is not None]
    trusted = [i for i in with_std if i["trusted"]]
    untrusted = [i for i in with_std if i["trusted"] is False]

    def frac(xs):
        return (sum(1 for i in xs if i["covered"]) / len(xs)) if xs else None

    return {"method": method, "items": items, "n": len(items), "n_with_std": len(with_std),
            "fraction_covered": frac(with_std), "n_trusted": len(trusted), "fraction_covered_trusted": frac(trusted),
            "n_untrusted": len(untrusted), "fraction_covered_untrusted": frac(untrusted)}


def time_ratio_rows(medians: Dict[Tuple[str, str], dict], method: str, scenes: Sequence[str]) -> List[dict]:
    """Per scene: median pipeline time of `method` / median mapping time of colmap_default."""
    out = []
    for s in scenes:
        a, b = medians.get((s, method)), medians.get((s, "colmap_default"))
        if a is None:
            continue
        t, t0 = a.get("pipeline_s"), (b or {}).get("mapping_s")
        out.append({"scene": s, "method": method, "pipeline_s": t, "colmap_default_mapping_s": t0,
                    "ratio": (t / t0) if t is not None and t0 else None})
    return out


def parse_variants(items: Sequence[str]) -> Dict[str, str]:
    """["fixed=--refine none", "auto="] -> {"screwcal-fixed": "--refine none", "screwcal-auto": ""}."""
    out = {}
    for it in items or ():
        if "=" not in it:
            raise SystemExit(f"--variant expects NAME=\"ARGS\", got {it!r}")
        name, args = it.split("=", 1)
        name = name.strip()
        if not name or not all(c.isalnum() or c in "_-." for c in name):
            raise SystemExit(f"--variant name must be alphanumeric, got {name!r}")
        out[f"screwcal-{name}"] = args.strip().strip('"').strip("'")
    return out


def fix_argv(argv: Sequence[str], options=("--screwcal-args", "--variant")) -> List[str]:
    """Join a value that starts with '-' to its option (--screwcal-args "--refine none" -> --screwcal-args=...)."""
    out, i = [], 0
    argv = list(argv)
    while i < len(argv):
        a = argv[i]
        if a in options and i + 1 < len(argv):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


PARTIAL_FRACTION = 0.5


def partial_registrations(rows: Sequence[dict], fraction: float = PARTIAL_FRACTION) -> List[dict]:
    """Successful runs that registered fewer than `fraction` of the scene's images."""
    return [r for r in rows if r.get("ok") and r.get("num_images")
            and (r.get("registered") or 0) < fraction * r["num_images"]]


def database_mismatches(rows: Sequence[dict]) -> Dict[str, int]:
    """Scenes whose rows record more than one database hash (every method must see the same database)."""
    seen: Dict[str, set] = {}
    for r in rows:
        if r.get("database_sha1"):
            seen.setdefault(r["scene"], set()).add(r["database_sha1"])
    return {s: len(v) for s, v in seen.items() if len(v) > 1}


def row_key(r: dict) -> Tuple[str, str, int]:
    return (r["scene"], r["method"], int(r["seed"]))


# ----------------------------------------------------------------------------------------------
# markdown
# ----------------------------------------------------------------------------------------------


def _fmt(v, fmt=".3g", inf="fail") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return inf
    return format(v, fmt)


def _sig(v) -> str:
    if v is None:
        return "–"
    if math.isinf(v):
        return "fail"
    if v == 0:
        return "0"
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.0f}"


def scene_order(report: dict) -> List[str]:
    seen = list(report.get("scenes", {}))
    for r in report["rows"]:
        if r["scene"] not in seen:
            seen.append(r["scene"])
    return seen


def method_order(report: dict) -> List[str]:
    ms = [m for m in BASE_METHODS if any(r["method"] == m for r in report["rows"])]
    ms += sorted({r["method"] for r in report["rows"]} - set(ms))
    return ms


def screwcal_methods(methods: Sequence[str]) -> List[str]:
    return [m for m in methods if m == "screwcal" or m.startswith("screwcal-")]


def markdown(report: dict) -> str:
    rows = report["rows"]
    med = {tuple(k.split("|")): v for k, v in report["medians"].items()}
    scenes, methods = scene_order(report), method_order(report)
    v = report.get("versions", {})
    L = [f"# Policy benchmark: screwcal-colmap against plain COLMAP ({report.get('date', '')})", "",
         f"pycolmap {v.get('pycolmap')}, numpy {v.get('numpy')}, Python {v.get('python')}, repository "
         f"{v.get('git_head', '?')}; SIFT max_image_size {report.get('max_image_size')}, exhaustive matching, "
         f"{report.get('num_threads')} threads; seeds {', '.join(str(s) for s in report.get('seeds', []))}; "
         f"timeout {report.get('timeout_s')} s per run. Generated by `scripts/bench_policy.py`.", ""]
    loads = [r["load_avg_1min"] for r in rows if _finite(r.get("load_avg_1min"))]
    if loads:
        L += [f"Machine load at the start of the runs (1-min load average, {os.cpu_count()} cores, shared with other "
              f"jobs): median {np.median(loads):.1f}, max {max(loads):.1f}; times are wall-clock under that load.", ""]
    sc_cmds = report.get("screwcal_args", {})
    if sc_cmds:
        L.append("screwcal methods (CLI arguments added to `screwcal-colmap --database COPY --images DIR --output "
                 "RUN --seed S -q`): " + "; ".join(f"`{m}`: `{a or '(none)'}`" for m, a in sc_cmds.items()) + ".")
        L.append("")
    prods: Dict[str, List[str]] = {}
    for r in rows:
        if r.get("product"):
            p = r["product"]
            key = f"{p.get('git_head')}+{p.get('source_sha1')}" + (" (uncommitted changes)" if p.get("dirty_files") else "")
            prods.setdefault(key, []).append(f"{r['scene']}/{r['method']}/{r['seed']}")
    if prods:
        L += [f"The product's CLI ran as it was at the time of each run; screwcal rows come from {len(prods)} "
              "version(s) of colmap_screwcal (commit + hash of its sources): "
              + "; ".join(f"`{k}`: {len(v)} runs" for k, v in prods.items()) + ".", ""]
    L += ["## Scenes and databases", "",
          "| scene | images | size | K gt (fx, fy, cx, cy) | k1 gt | keypoints | verified pairs | features s | "
          "matching s |", "|---|---|---|---|---|---|---|---|---|"]
    for s in scenes:
        info = report.get("scenes", {}).get(s, {})
        db = report.get("databases", {}).get(s, {})
        K = np.asarray(info["K_gt"]) if info.get("K_gt") else None
        Ks = f"{K[0, 0]:.1f}, {K[1, 1]:.1f}, {K[0, 2]:.1f}, {K[1, 2]:.1f}" if K is not None else "–"
        dist = info.get("distortion")
        L.append(f"| {s} | {info.get('num_images', '–')} | {'x'.join(str(x) for x in info.get('size', []))} | {Ks} | "
                 f"{_fmt(dist[0], '.4g') if dist else '0'} | {db.get('num_keypoints', '–')} | "
                 f"{db.get('num_verified_pairs', '–')} | {_fmt(db.get('features_s'), '.1f')} | "
                 f"{_fmt(db.get('matching_s'), '.1f')} |")
    L += ["", "## 1. Medians over seeds", "",
          "Centre err: median camera-centre error after a similarity alignment, in ground-truth units (metres for "
          "Strecha and KITTI, millimetres for DTU); rel: the same relative to the median camera distance to the "
          "centroid. Rot err: median relative-rotation error over all registered pairs. f/pp err: final camera "
          "(after mapping); before: the K the method hands to the mapper. σ_f: the focal std the calibration states. "
          "A failed run (crash, timeout, nothing registered) counts as infinite error ('fail') in the medians. "
          "Times exclude features and matching; pipeline = calibration + mapping (+ report, figure, PLY for the CLI).",
          "", "| scene | method | reg | centre err | rel % | rot err ° | f err % | pp err px | f before % | "
          "pp before px | σ_f px | k1 err | map s | pipeline s | fails |", "|" + "---|" * 15]
    for s in scenes:
        for m in methods:
            a = med.get((s, m))
            if a is None:
                continue
            reg = f"{_fmt(a['registered'], '.0f')}/{a.get('num_images') or '?'}"
            rel = a.get("center_err_rel")
            L.append(f"| {s} | {m} | {reg} | {_sig(a['center_err'])} | {_fmt(None if rel is None else 100 * rel, '.3g')} "
                     f"| {_sig(a['rot_err_deg'])} | {_fmt(a['f_err_pct'], '.2f')} | {_fmt(a['pp_err_px'], '.1f')} | "
                     f"{_fmt(a.get('before_f_err_pct'), '.2f')} | {_fmt(a.get('before_pp_err_px'), '.1f')} | "
                     f"{_fmt(a.get('std_fx'), '.3g')} | {_fmt(a.get('k1_err_abs'), '.3g')} | "
                     f"{_fmt(a.get('mapping_s'), '.1f')} | {_fmt(a.get('pipeline_s'), '.1f')} | "
                     f"{a['n_fail']}/{a['n_seeds']} |")
    sms = screwcal_methods(methods)
    L += ["", f"## 2. screwcal / best baseline (best of {', '.join(BASELINES)}; flagged ⚠ where > {FLAG_RATIO})", ""]
    if not sms:
        L.append("(no screwcal runs yet)")
    else:
        L += ["Registered: median registered images of the method against the most any baseline registers "
              "(flagged ⚠ where fewer).", "",
              "| scene | method | centre: best baseline | centre ratio | rot: best baseline | rot ratio | registered "
              "(best baseline) | |", "|---|---|---|---|---|---|---|---|"]
        for rr in report.get("ratios", []):
            c, r_ = rr["center_err"], rr["rot_err_deg"]
            L.append(f"| {rr['scene']} | {rr['method']} | {c['best_baseline'] or '–'} ({_sig(c['best'])}) | "
                     f"{_fmt(c['ratio'], '.2f', inf='inf')}{' ⚠' if c['flag'] else ''} | "
                     f"{r_['best_baseline'] or '–'} ({_sig(r_['best'])}) | {_fmt(r_['ratio'], '.2f', inf='inf')}"
                     f"{' ⚠' if r_['flag'] else ''} | {_fmt(rr.get('registered', {}).get('value'), '.0f')} "
                     f"({_fmt(rr.get('registered', {}).get('best'), '.0f')}){' ⚠' if rr.get('registered', {}).get('flag') else ''} "
                     f"| {'**worse**' if rr['flag'] else ''} |")
    L += ["", "## 3. Coverage of the stated focal std (|f before − f gt| ≤ 3σ_f)", ""]
    for cov in report.get("coverage", []):
        L += [f"**{cov['method']}**: covered in {cov['n_with_std'] and sum(1 for i in cov['items'] if i['covered'])}"
              f"/{cov['n_with_std']} runs with a stated std ({_fmt(cov['fraction_covered'], '.0%')}); trusted runs: "
              f"{cov['n_trusted']} ({_fmt(cov['fraction_covered_trusted'], '.0%')} covered); runs marked untrusted: "
              f"{cov['n_untrusted']} ({_fmt(cov['fraction_covered_untrusted'], '.0%')} covered).", "",
              "| scene | seed | f err px | σ_f px | \\|err\\|/σ | ≤ 3σ | trust |", "|---|---|---|---|---|---|---|"]
        for i in cov["items"]:
            L.append(f"| {i['scene']} | {i['seed']} | {_fmt(i['f_err_px'], '.1f')} | {_fmt(i['sigma_f'], '.2f')} | "
                     f"{_fmt(i['z'], '.2f')} | {'–' if i['covered'] is None else ('yes' if i['covered'] else '**no**')} "
                     f"| {i['trust'] if i['trust'] is not None else '(not in report)'} |")
        L.append("")
    if not report.get("coverage"):
        L += ["(no screwcal runs yet)", ""]
    L += ["## 4. Time: screwcal pipeline / colmap_default mapping (medians)", ""]
    if report.get("time_ratios"):
        L += ["| scene | method | pipeline s | colmap_default mapping s | ratio |", "|---|---|---|---|---|"]
        for t in report["time_ratios"]:
            L.append(f"| {t['scene']} | {t['method']} | {_fmt(t['pipeline_s'], '.1f')} | "
                     f"{_fmt(t['colmap_default_mapping_s'], '.1f')} | {_fmt(t['ratio'], '.2f')} |")
    else:
        L.append("(no screwcal runs yet)")
    mixed = database_mismatches(rows)
    if mixed:
        L += ["", "**Warning**: runs of these scenes used different databases (the cache was rebuilt between runs): "
              + ", ".join(f"{s} ({n} versions)" for s, n in mixed.items())]
    fails = [r for r in rows if not r.get("ok")]
    L += ["", "## Failures", ""]
    if fails:
        L += ["| scene | method | seed | error |", "|---|---|---|---|"]
        for r in fails:
            err = " ".join(str(r.get("error", "registered nothing")).split()).replace("|", "\\|")[:300]
            L.append(f"| {r['scene']} | {r['method']} | {r['seed']} | {err} |")
    else:
        L.append("none")
    partial = partial_registrations(rows)
    L += ["", f"## Partial reconstructions (fewer than {PARTIAL_FRACTION:.0%} of the images registered)", ""]
    if partial:
        L += ["Not counted as failures (the errors are those of the registered images), but a user would call "
              "them failed reconstructions.", "", "| scene | method | seed | registered |", "|---|---|---|---|"]
        for r in partial:
            L.append(f"| {r['scene']} | {r['method']} | {r['seed']} | {r.get('registered')}/{r.get('num_images')} |")
    else:
        L.append("none")
    return "\n".join(L) + "\n"


def finalize(report: dict) -> dict:
    """Recompute medians, ratios, coverage and time ratios from the rows."""
    rows = report["rows"]
    med = aggregate(rows)
    report["medians"] = {f"{s}|{m}": v for (s, m), v in sorted(med.items())}
    scenes, methods = scene_order(report), method_order(report)
    K_gt_of = {s: i.get("K_gt") for s, i in report.get("scenes", {}).items()}
    report["ratios"], report["coverage"], report["time_ratios"] = [], [], []
    for m in screwcal_methods(methods):
        report["ratios"] += ratio_rows(med, m, scenes)
        report["coverage"].append(coverage(rows, m, K_gt_of))
        report["time_ratios"] += time_ratio_rows(med, m, scenes)
    return report


# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------


def _versions() -> dict:
    import pycolmap

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=20).stdout.strip()
        except Exception:  # noqa: BLE001
            return None

    return {"pycolmap": pycolmap.__version__, "numpy": np.__version__, "python": platform.python_version(),
            "platform": platform.platform(), "git_head": git("rev-parse", "--short", "HEAD")}


def product_fingerprint() -> dict:
    """Commit and a hash of the product's source files as they are now (the CLI may change during a run)."""
    h = hashlib.sha1()
    for p in sorted((ROOT / "colmap_screwcal").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    dirty = subprocess.run(["git", "status", "--porcelain", "--", "colmap_screwcal"], cwd=ROOT, capture_output=True,
                           text=True).stdout
    return {"git_head": head.strip(), "source_sha1": h.hexdigest()[:12],
            "dirty_files": [ln[3:] for ln in dirty.splitlines() if ln.strip() and "research/" not in ln]}


def discover_scenes(args, log=print) -> list:
    from colmap_screwcal.research.bench_methods import BenchError, read_scene, scene_age_s, strecha_crop_scene

    scenes = []
    dirs: List[Path] = []
    if args.scene_dirs:
        dirs = list(args.scene_dirs)
    else:
        dirs = [args.data / n for n in DEFAULT_SHARED]
        if DEFAULT_BENCH_SCENES.is_dir():
            dirs.append(DEFAULT_BENCH_SCENES)
    folders: List[Path] = []
    for d in dirs:
        if (d / "gt" / "K.txt").is_file():
            folders.append(d)
        elif d.is_dir():
            folders += sorted(p for p in d.iterdir() if p.is_dir() and (p / "gt" / "K.txt").is_file())
        else:
            log(f"warning: {d} is not a scene folder: skipped")
    names = set()
    for f in folders:
        if not args.scene_dirs or f.parent == DEFAULT_BENCH_SCENES:
            age = scene_age_s(f)
            if f.parent == DEFAULT_BENCH_SCENES and age < args.min_scene_age:
                log(f"warning: {f} was modified {age:.0f} s ago (still being written?): skipped")
                continue
        name = f.name if f.name not in names else f"{f.parent.name}-{f.name}"
        try:
            sc = read_scene(f, name)
        except (BenchError, OSError) as e:
            log(f"warning: {f}: {e}: skipped")
            continue
        names.add(name)
        scenes.append(sc)
        shared_strecha = f.name in STRECHA and f.parent.resolve() == args.data.resolve()
        if shared_strecha or any(fnmatch.fnmatch(f.name, pat) for pat in args.crops_of):
            for crop in args.crops:
                if crop == "full":
                    continue  # the shared scene itself
                try:
                    scenes.append(strecha_crop_scene(f, crop, args.cache))
                except Exception as e:  # noqa: BLE001
                    log(f"warning: crop {crop} of {f}: {e}: skipped")
    if args.scenes:
        scenes = [s for s in scenes if any(fnmatch.fnmatch(s.name, pat) for pat in args.scenes)]
    return scenes


def run_child(spec: dict, run_dir: Path, timeout_s: float) -> dict:
    """One method run in a child process (own process group); killed after timeout_s."""
    run_dir.mkdir(parents=True, exist_ok=True)
    spec_path = run_dir.parent / f"{run_dir.name}.spec.json"
    out_path = run_dir.parent / f"{run_dir.name}.result.json"
    out_path.unlink(missing_ok=True)
    spec_path.write_text(json.dumps(spec))
    log_path = run_dir.parent / f"{run_dir.name}.log"
    t0 = time.perf_counter()
    with open(log_path, "w") as logf:
        proc = subprocess.Popen([sys.executable, "-m", "colmap_screwcal.research.bench_methods", str(spec_path),
                                 str(out_path)], stdout=logf, stderr=subprocess.STDOUT, start_new_session=True,
                                cwd=str(ROOT))
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
            return {"ok": False, "error": f"timeout after {timeout_s:.0f} s", "wall_s": time.perf_counter() - t0}
    if out_path.is_file():
        return json.loads(out_path.read_text())
    tail = log_path.read_text()[-800:] if log_path.is_file() else ""
    return {"ok": False, "error": f"worker died (exit code {rc}): {' '.join(tail.split())[-400:]}",
            "wall_s": time.perf_counter() - t0}


def dump_report(report: dict) -> str:
    """JSON of the report: the summary parts indented, one line per raw run row (diffable, compact)."""
    head = {k: v for k, v in report.items() if k != "rows"}
    text = json.dumps(head, indent=1, default=float)
    rows = ",\n".join(json.dumps(r, default=float, separators=(",", ":")) for r in report["rows"])
    return text[:-2] + ',\n "rows": [\n' + rows + "\n ]\n}\n"


def save(report: dict, args) -> None:
    finalize(report)
    if args.json:
        tmp = args.json.with_suffix(".json.tmp")
        tmp.write_text(dump_report(report))
        os.replace(tmp, args.json)
    if args.markdown:
        args.markdown.write_text(markdown(report))


def main(argv=None) -> int:
    argv = fix_argv(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene-dirs", nargs="+", type=Path, help="scene folders or folders of scene folders")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder (default scenes)")
    ap.add_argument("--crops", nargs="*", default=["topleft"], help="crops of the Strecha scenes (default topleft)")
    ap.add_argument("--crops-of", nargs="+", default=[], metavar="PATTERN",
                    help="also crop these scene folders (fnmatch on the folder name, e.g. 'fountain-P11-barrel'; "
                         "default: only the shared Strecha scenes)")
    ap.add_argument("--scenes", nargs="+", help="only scenes matching these names (fnmatch patterns)")
    ap.add_argument("--methods", nargs="+", help=f"default: {' '.join(BASE_METHODS)} (+ variants)")
    ap.add_argument("--screwcal-args", default="", help="extra screwcal-colmap arguments of method 'screwcal'")
    ap.add_argument("--variant", action="append", default=[], metavar='NAME="ARGS"',
                    help="a screwcal variant screwcal-NAME with these extra CLI arguments (repeatable)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--resume", action="store_true", help="keep the rows of --json and skip runs already there")
    ap.add_argument("--rerun", nargs="+", default=[], metavar="METHOD",
                    help="with --resume: drop the rows of these methods (fnmatch) for the selected scenes first")
    ap.add_argument("--retry-failed", action="store_true", help="with --resume: rerun failed rows")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per method run (default 900)")
    ap.add_argument("--num-threads", type=int, default=2)
    ap.add_argument("--max-image-size", type=int, default=1600)
    ap.add_argument("--min-scene-age", type=float, default=120.0,
                    help="skip /work/bench_scenes folders modified within this many seconds")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--from-json", type=Path, help="only re-render --markdown from an earlier --json")
    ap.add_argument("--dry-run", action="store_true", help="list scenes and runs, run nothing")
    args = ap.parse_args(argv)

    if args.from_json:
        report = finalize(json.loads(args.from_json.read_text()))
        if args.json:
            args.json.write_text(dump_report(report))
        md = markdown(report)
        if args.markdown:
            args.markdown.write_text(md)
        else:
            print(md)
        return 0
    try:
        args.cache.resolve().relative_to(ROOT)
        print(f"error: --cache {args.cache} is inside the repository; use a folder outside it", file=sys.stderr)
        return 2
    except ValueError:
        pass

    import pycolmap

    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    from colmap_screwcal.research.bench_methods import DatabaseBusy, build_database, gt_to_json, scene_camera_mode

    variants = parse_variants(args.variant)
    methods = list(args.methods or BASE_METHODS)
    for m in variants:
        if m not in methods:
            methods.append(m)
    for m in methods:
        if m not in BASE_METHODS and m not in variants:
            print(f"error: unknown method {m!r} (methods: {', '.join(BASE_METHODS)}, or --variant NAME=ARGS)",
                  file=sys.stderr)
            return 2
    sc_args = {m: variants[m] for m in variants}
    if "screwcal" in methods:
        sc_args = {"screwcal": args.screwcal_args, **sc_args}

    report = None
    if args.resume and args.json and args.json.is_file():
        report = json.loads(args.json.read_text())
    if report is None:
        report = {"rows": [], "scenes": {}, "databases": {}, "screwcal_args": {}}
    report.update(date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"), versions=_versions(),
                  max_image_size=args.max_image_size, num_threads=args.num_threads, timeout_s=args.timeout,
                  cache=str(args.cache))
    report["seeds"] = sorted(set(report.get("seeds", [])) | set(args.seeds))
    report.setdefault("screwcal_args", {}).update(sc_args)

    scenes = discover_scenes(args)
    if not scenes:
        print("error: no scene found", file=sys.stderr)
        return 2
    names = {s.name for s in scenes}
    if args.rerun:
        before = len(report["rows"])
        report["rows"] = [r for r in report["rows"] if not (r["scene"] in names and any(
            fnmatch.fnmatch(r["method"], p) for p in args.rerun))]
        print(f"dropped {before - len(report['rows'])} rows of {', '.join(args.rerun)}")
    if args.retry_failed:
        report["rows"] = [r for r in report["rows"] if r.get("ok") or r["scene"] not in names
                          or r["method"] not in methods]
    done = {row_key(r) for r in report["rows"]}
    todo = [(m, s.name, seed) for m in methods for s in scenes for seed in args.seeds if (s.name, m, seed) not in done]
    print(f"{len(scenes)} scenes: {', '.join(s.name for s in scenes)}")
    print(f"methods: {', '.join(methods)}; seeds {args.seeds}; {len(todo)} runs to do")
    if args.dry_run:
        for m, s, seed in todo:
            print(f"  {s} {m} seed {seed}")
        return 0

    dbs = {}
    queue = [(s, False) for s in scenes]  # (scene, wait): busy databases (built by another process) go last
    while queue:
        s, wait = queue.pop(0)
        report["scenes"][s.name] = s.to_json()
        db = args.cache / "db" / s.name / f"sift{args.max_image_size}" / "database.db"
        if not any(t[1] == s.name for t in todo):
            dbs[s.name] = db
            continue
        try:
            meta = build_database(s.image_dir, db, max_image_size=args.max_image_size, num_threads=args.num_threads,
                                  wait=wait, camera_mode=scene_camera_mode(s.image_dir.parent))
        except DatabaseBusy:
            print(f"{s.name}: database being built by another process: later", flush=True)
            queue.append((s, True))
            continue
        except Exception as e:  # noqa: BLE001
            print(f"{s.name}: database failed: {e}", flush=True)
            report["databases"][s.name] = {"error": str(e)}
            continue
        report["databases"][s.name] = meta
        dbs[s.name] = db
        print(f"{s.name}: {s.size[0]}x{s.size[1]}, {meta['num_images']} images, features {meta['features_s']:.1f} s, "
              f"matching {meta['matching_s']:.1f} s{' (cached)' if meta.get('cached') else ''}", flush=True)
    save(report, args)

    by_name = {s.name: s for s in scenes}
    for i, (m, sname, seed) in enumerate(todo, 1):
        s = by_name[sname]
        base = {"scene": sname, "method": m, "seed": seed,
                "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                "load_avg_1min": os.getloadavg()[0]}
        if sname not in dbs or not dbs[sname].is_file():
            row = {**base, "ok": False, "error": "no database"}
        else:
            run_dir = args.cache / "runs" / sname / m / f"seed{seed}"
            spec = {"run_dir": str(run_dir), "database": str(dbs[sname]), "method": m.split("-")[0]
                    if m.startswith("screwcal") else m, "seed": seed, "num_threads": args.num_threads,
                    "scene": report["scenes"][sname], "gt": gt_to_json(s.gt),
                    "extra_args": sc_args.get(m, ""), "timeout_s": max(args.timeout - 30, 30)}
            if m.startswith("screwcal"):
                base["product"] = product_fingerprint()
                base["screwcal_args"] = sc_args.get(m, "")
            row = {**base, **run_child(spec, run_dir, args.timeout)}
        report["rows"] = [r for r in report["rows"] if row_key(r) != (sname, m, seed)] + [row]
        if row.get("ok"):
            print(f"[{i}/{len(todo)}] {sname} {m} seed {seed}: reg {row['registered']}/{row.get('num_images')} "
                  f"centre {_sig(row.get('center_err'))} rot {_sig(row.get('rot_err_deg'))}° f err "
                  f"{_fmt(row.get('f_err_pct'), '.2f')}% pp {_fmt(row.get('pp_err_px'), '.1f')} px, "
                  f"{_fmt((row.get('times') or {}).get('pipeline_s'), '.1f')} s", flush=True)
        else:
            print(f"[{i}/{len(todo)}] {sname} {m} seed {seed}: FAILED {row.get('error')}", flush=True)
        save(report, args)
    save(report, args)
    if not args.markdown:
        print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
