#!/usr/bin/env python
"""The pair cap's cost in K accuracy over many seeds (issue 12: "K with the cap within 1.1× the error of K from
all pairs, median over seeds"), on scripts/bench_scale.py's synthetic one-camera databases.

Per seed: a database of --images images (bench_scale.make_scale_database, its seed), every pair's F re-estimated
once (colmap_io.read_database with no cap, cached as a pickle under --cache), then calibrate() on all pairs and on
the pairs pair_selection.select_pairs keeps for each cap. A pair's re-estimated F does not depend on which other
pairs are selected, so the capped rows are the ones read_database(max_pairs_per_camera=cap) gives, up to a pair
whose F fails (the pipeline replaces it) and up to the selection's information (pair_selection.pair_information),
computed here from the re-estimated F's where the pipeline reads the database's stored ones.
K error: RMS of (fx, fy, cx, cy) errors / f (bench_scale.k_error). Prints per-seed errors, the median ratio
cap / all and a bootstrap 90 % interval of that median.

Usage: python scripts/bench_cap_seeds.py [--images 300] [--seeds 0 1 2 3 4 5 6 7 8] [--caps 400 800]
           [--cache /work/bench_cache/cap_seeds] [--json docs/cap_seeds.json] [--markdown docs/cap_seeds.md]
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))


def all_pairs(images: int, seed: int, cache: Path, workers: int) -> dict:
    """Every pair's re-estimated F, image ids and stored inlier count (cached)."""
    import pycolmap

    from bench_scale import make_scale_database
    from colmap_screwcal import colmap_io

    path = cache / f"pairs_{images}_{seed}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    cache.mkdir(parents=True, exist_ok=True)
    db = cache / f"db_{images}_{seed}.db"
    db.unlink(missing_ok=True)
    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2
    make_scale_database(db, images, seed=seed)
    t0 = time.perf_counter()
    res = colmap_io.read_database(db, max_pairs_per_camera=None, num_workers=workers)
    pl = res.pairs[1]
    out = {"F": np.stack([p.F for p in pl]), "ids": [(p.image_id1, p.image_id2) for p in pl],
           "inl": np.array([p.num_inliers for p in pl], float), "read_s": time.perf_counter() - t0}
    path.write_bytes(pickle.dumps(out))
    db.unlink(missing_ok=True)  # 200+ MB each; the pickle holds what the comparison needs
    return out


def k_rms(d: dict, sel: np.ndarray, seed: int) -> float:
    from bench_scale import IMAGE_SIZE, k_error
    from colmap_screwcal.manifold_intersection import calibrate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate(d["F"][sel], IMAGE_SIZE, pairs=[d["ids"][i] for i in sel], weights=d["inl"][sel], seed=seed)
    return float(k_error(np.asarray(cal.K))["k_rms_rel"])


def bootstrap_median_interval(x: np.ndarray, level: float = 0.9, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    meds = np.median(rng.choice(x, size=(n, len(x)), replace=True), axis=1)
    a = (1 - level) / 2
    return float(np.quantile(meds, a)), float(np.quantile(meds, 1 - a))


def main(argv=None) -> int:
    from bench_scale import IMAGE_SIZE
    from colmap_screwcal.pair_selection import pair_information, rotation_contents, select_pairs

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(9)))
    ap.add_argument("--caps", type=int, nargs="+", default=[400, 800])
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache/cap_seeds"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    rows = []
    for seed in args.seeds:
        d = all_pairs(args.images, seed, args.cache, args.workers)
        m = len(d["F"])
        row = {"seed": seed, "pairs": m, "all": k_rms(d, np.arange(m), seed)}
        for cap in args.caps:
            info = pair_information(rotation_contents(list(d["F"]), IMAGE_SIZE), d["inl"])
            row[f"cap{cap}"] = k_rms(d, select_pairs(d["ids"], d["inl"], cap, information=info), seed)
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {}
    for cap in args.caps:
        r = np.array([row[f"cap{cap}"] / row["all"] for row in rows])
        lo, hi = bootstrap_median_interval(r)
        summary[f"cap{cap}"] = {"median_ratio": float(np.median(r)), "interval90": [lo, hi],
                                "ratios": r.tolist(), "within_1.1": int(np.sum(r <= 1.1))}
        print(f"cap {cap}: median ratio cap/all {np.median(r):.2f} (bootstrap 90 %: {lo:.2f}-{hi:.2f}), "
              f"per seed {np.round(r, 2).tolist()}")
    out = {"images": args.images, "seeds": args.seeds, "rows": rows, "summary": summary}
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    if args.markdown:
        lines = [f"# The pair cap over {len(rows)} seeds, {args.images} images (`scripts/bench_cap_seeds.py`)", "",
                 "K error = RMS of the fx, fy, cx, cy errors / f, in %; ratio = capped / all pairs.", "",
                 "| seed | pairs | all | " + " | ".join(f"cap {c}" for c in args.caps) + " |",
                 "|---:|---:|---:|" + "---:|" * len(args.caps)]
        for row in rows:
            lines.append(f"| {row['seed']} | {row['pairs']} | {100 * row['all']:.4f} | " + " | ".join(
                f"{100 * row[f'cap{c}']:.4f} ({row[f'cap{c}'] / row['all']:.2f}×)" for c in args.caps) + " |")
        lines.append("")
        for cap in args.caps:
            s = summary[f"cap{cap}"]
            lines.append(f"- cap {cap}: median ratio {s['median_ratio']:.2f}, bootstrap 90 % interval of the median "
                         f"{s['interval90'][0]:.2f}–{s['interval90'][1]:.2f}; ≤ 1.1× on {s['within_1.1']} of {len(rows)} seeds")
        args.markdown.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
