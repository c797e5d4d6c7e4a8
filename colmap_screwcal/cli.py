"""The ``screwcal-colmap`` command: calibrate a COLMAP database (or images) and map it; ``screwcal-colmap demo``."""

from __future__ import annotations

import argparse
import sys

_DESCRIPTION = """\
Full-K self-calibration of a COLMAP database by intersecting screw-transform manifolds, then metric mapping.

  screwcal-colmap --database db.db --images dir [--output out] ...
  screwcal-colmap demo [--output dir] [--size WxH]     (renders a synthetic three-wall scene and runs the chain)

Outputs: out/sparse/0, out/points.ply, out/report.json, out/calibration.png. A trusted calibration is
written to the database's camera (its distortion family kept; a backup is kept as <db>.screwcal-backup);
an untrusted one leaves the database as it was and says so on stderr (--strict: exit 2)."""


def _quiet_glog() -> None:
    from .console import quiet_pycolmap

    quiet_pycolmap()


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 1024x768, got {text!r}") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"image size {w}x{h} out of range (64..8192)")
    return w, h


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _verbosity(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="print errors only")
    g.add_argument("-v", "--verbose", action="store_true", help="print more detail per stage")


def build_parser() -> argparse.ArgumentParser:
    from . import features
    from .camera_groups import CAMERA_GROUPINGS
    from .options import CAMERA_MODELS, DEFAULT_MAX_PAIRS, MAPPERS, REFINES, TRUSTED_REFINES

    p = argparse.ArgumentParser(prog="screwcal-colmap", description=_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--database", help="COLMAP database (created from --images when it does not exist; "
                                      "default with --images: OUTPUT/database.db)")
    p.add_argument("--images", help="folder of the images (needed for mapping and for creating a database)")
    p.add_argument("--output", default="screwcal-out", help="output folder (default: %(default)s)")
    p.add_argument("--mapper", choices=MAPPERS, default="auto",
                   help="pycolmap mapper (default: %(default)s: incremental; for an untrusted camera in near-pure "
                        "translation, e.g. a street drive, global too when incremental leaves images out)")
    p.add_argument("--refine", choices=REFINES, default="auto",
                   help="intrinsics refined by bundle adjustment; auto: a trusted calibration is the mapping's "
                        "start, an untrusted one leaves COLMAP's camera, and all the evidence on K is fused "
                        "after mapping (default: %(default)s)")
    p.add_argument("--camera-model", choices=CAMERA_MODELS, default="auto",
                   help="camera model written back (default: %(default)s: keep the stored distortion family)")
    p.add_argument("--no-distortion", action="store_true",
                   help="the images are undistorted: do not estimate lens distortion for cameras stored without "
                        "it (implied by --camera-model PINHOLE)")
    p.add_argument("--camera-id", type=_positive_int, help="calibrate only this camera")
    p.add_argument("--camera-grouping", choices=CAMERA_GROUPINGS, default="identical",
                   help="identical (default): single-image cameras stored with identical model, size and parameters "
                        "(COLMAP's default extraction: a camera per image) are calibrated as one lens, and mapped as "
                        "one camera unless their F's disagree with one K; calibrate: calibrated as one, each mapped "
                        "as stored; stored: each camera on its own")
    p.add_argument("--max-pairs", type=int, default=DEFAULT_MAX_PAIRS,
                   help="image pairs per camera used by the calibration, 0 for all (default: %(default)s)")
    p.add_argument("--dry-run", action="store_true", help="print K, write nothing")
    p.add_argument("--no-mapping", action="store_true",
                   help="calibrate and write the database only (then map with colmap or glomap)")
    p.add_argument("--no-figure", action="store_true", help="do not draw calibration.png")
    p.add_argument("--no-planar-pairs", action="store_true",
                   help="leave out the pairs COLMAP labels plane-dominated (by default they are used where their "
                        "raw matches give an F with enough off-plane support)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 2, database untouched, when a calibration is not trusted")
    p.add_argument("--trusted-refine", choices=TRUSTED_REFINES, default="all",
                   help="with --refine auto, what bundle adjustment refines while mapping a trusted calibration "
                        "(the fusion frees the intrinsics afterwards; default: %(default)s)")
    p.add_argument("--untrusted-refine", choices=("all", "default"), default="all",
                   help="with --refine auto, what bundle adjustment refines for an untrusted calibration, from "
                        "COLMAP's own camera (default: %(default)s)")
    p.add_argument("--untrusted-start", choices=("view_graph", "colmap"), default="view_graph",
                   help="with --refine auto, the mapping's start for an untrusted calibration: COLMAP's view-graph "
                        "focal estimate or the camera as stored (default: %(default)s; forward motion: as stored)")
    p.add_argument("--camera-mode", choices=features.CAMERA_MODES, default="per_image_size",
                   help="cameras when creating a database from --images (default: %(default)s: one camera for "
                        "all images of one size; COLMAP's single camera would skip a turned photograph)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the calibration and the mapper "
                                                        "(default: %(default)s)")
    p.add_argument("--version", action="version", version=_version())
    _verbosity(p)
    return p


def _version() -> str:
    """``screwcal-colmap X (pycolmap Y)``: the two versions a bug report needs."""
    from . import __version__

    try:
        import pycolmap

        return f"screwcal-colmap {__version__} (pycolmap {pycolmap.__version__})"
    except ImportError:  # pragma: no cover - main() reports a missing pycolmap before any parser is built
        return f"screwcal-colmap {__version__}"


def build_demo_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="screwcal-colmap demo",
                                description="Render the embedded three-wall scene, calibrate, map, and compare "
                                            "with the truth (K and the 90° angles between the walls).")
    p.add_argument("--output", default="screwcal-demo", help="output folder (default: %(default)s)")
    p.add_argument("--size", type=_size, default=(1024, 768), help="image size WxH (default: 1024x768)")
    _verbosity(p)
    return p


def _options(args: argparse.Namespace, verbosity: int):
    from .options import PipelineOptions

    return PipelineOptions(
        database=args.database, images=args.images, output=args.output, mapper=args.mapper, refine=args.refine,
        camera_id=args.camera_id, camera_model=args.camera_model, dry_run=args.dry_run,
        mapping=not args.no_mapping, strict=args.strict, untrusted_refine=args.untrusted_refine,
        trusted_refine=args.trusted_refine,
        untrusted_start=args.untrusted_start,
        figure=not args.no_figure, max_pairs=args.max_pairs, planar_pairs=not args.no_planar_pairs,
        estimate_distortion=not args.no_distortion and args.camera_model != "PINHOLE",
        camera_mode=args.camera_mode, camera_grouping=args.camera_grouping, seed=args.seed, verbosity=verbosity)


def main(argv: list[str] | None = None) -> int:
    try:
        _quiet_glog()
    except ImportError:
        print('error: pycolmap is not installed: pip install "colmap-screwcal[cpu]" (or [cuda12] for '
              "pycolmap-cuda12)", file=sys.stderr)
        return 2
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "demo":
            args = build_demo_parser().parse_args(argv[1:])
        else:
            args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    verbosity = 0 if args.quiet else (2 if args.verbose else 1)
    import logging
    import warnings

    logging.basicConfig(level=logging.INFO if verbosity >= 2 else logging.WARNING, format="%(message)s")
    from .errors import ScrewcalError

    try:
        with warnings.catch_warnings():
            # the pipeline reports its warnings itself (console.py), once each; library noise is muted
            warnings.simplefilter("ignore")
            from . import pipeline

            if argv and argv[0] == "demo":
                pipeline.run_demo(args.output, image_size=args.size, verbosity=verbosity)
            else:
                pipeline.run(_options(args, verbosity))
    except ScrewcalError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
