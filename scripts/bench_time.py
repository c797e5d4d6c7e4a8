#!/usr/bin/env python
"""Pipeline time against COLMAP's default mapping, runs interleaved (issue 9's time target).

The policy benchmark times each method's seeds one after the other, so a drift of the machine's speed between
them (measured on this shared 2-core machine: COLMAP's default mapping of fountain-P11 13.0-16.1 s in windows an
hour apart) lands in the ratio. Here every round runs each method once, on its own fresh copy of the benchmark's
cached database (scripts/bench_policy.py --cache), in the order given; the ratio is the median over rounds of
the method's wall time (screwcal-colmap: the whole command, start-up included; features and matching excluded)
over the median of COLMAP's default mapping.

Methods: colmap_default (research.bench_methods.method_colmap_default: SIMPLE_RADIAL, incremental mapping),
screwcal (screwcal-colmap --database COPY --images DIR --output RUN --seed S -q), and screwcal-NAME for each
--variant NAME="extra CLI arguments".

Example:
  python scripts/bench_time.py --scenes fountain-P11 herzjesu-P8 --rounds 5 --variant mapfixed="--trusted-refine none" \\
      --markdown docs/time_bench.md
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def _time_one(method: str, extra: str, db: Path, images: Path, work: Path, seed: int) -> float:
    from colmap_screwcal.research import bench_methods as bm

    run = work / method
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir(parents=True)
    copy = run / "database.db"
    shutil.copy(db, copy)
    t0 = time.perf_counter()
    if method == "colmap_default":
        bm.method_colmap_default(copy, images, run, seed)
    else:
        bm.method_screwcal(copy, images, run, seed, extra_args=extra)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["fountain-P11", "herzjesu-P8"],
                    help="scene folders under --data (default: the two Strecha scenes)")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--cache", type=Path, default=Path("/work/bench_cache"), help="bench_policy.py's cache")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--variant", action="append", default=[], metavar='NAME="ARGS"')
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    methods = [("colmap_default", ""), ("screwcal", "")]
    for v in args.variant:
        name, sep, extra = v.partition("=")
        if not sep or not name:
            ap.error(f"--variant wants NAME=\"ARGS\", got {v!r}")
        methods.append((f"screwcal-{name}", extra.strip('"')))
    from colmap_screwcal.console import quiet_pycolmap

    quiet_pycolmap()  # as screwcal-colmap does: glog's lines would cost COLMAP's default time only
    rows: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_time_") as tmp:
        for scene in args.scenes:
            db = args.cache / "db" / scene / "sift1600" / "database.db"
            images = args.data / scene / "images"
            if not db.is_file() or not images.is_dir():
                print(f"error: {scene}: no cached database {db} or no images {images} "
                      "(run scripts/bench_policy.py on it first)", file=sys.stderr)
                return 1
            times = {m: [] for m, _ in methods}
            for r in range(args.rounds):
                for m, extra in methods:
                    t = _time_one(m, extra, db, images, Path(tmp) / scene, r)
                    times[m].append(t)
                    print(f"{scene} round {r} {m}: {t:.2f} s", flush=True)
            rows[scene] = times
    base = {s: statistics.median(t["colmap_default"]) for s, t in rows.items()}
    lines = ["# Pipeline time against COLMAP's default mapping, interleaved (scripts/bench_time.py)", "",
             f"{platform.machine()}, {args.rounds} rounds, each method once a round in the order "
             f"{', '.join(m for m, _ in methods)}; median wall time (s); screwcal: the whole command "
             "(start-up, calibration, mapping, fusion, PLY, figure, report); features and matching excluded.", "",
             "| scene | method | median s | min – max s | ratio to colmap_default |", "|---|---|---|---|---|"]
    for s, t in rows.items():
        for m, _ in methods:
            med = statistics.median(t[m])
            lines.append(f"| {s} | {m} | {med:.2f} | {min(t[m]):.2f} – {max(t[m]):.2f} | {med / base[s]:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if args.json:
        args.json.write_text(json.dumps({"rounds": args.rounds, "methods": dict(methods), "times": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
