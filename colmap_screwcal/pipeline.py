"""The screwcal-colmap pipeline: database (or images) → full-K calibration → mapping → metric PLY and report.

hloc style: plain functions over paths.

* :func:`calibrate_database` reads the verified pairs of a COLMAP database (colmap_io), calibrates every
  camera on its own (manifold_intersection.calibrate) and writes all K back in one atomic replace.
* :func:`run` validates every input before touching anything, builds a database from images when none
  exists, calibrates, maps (pycolmap incremental or global mapper), and writes ``out/sparse/0``,
  ``out/points.ply``, ``out/report.json`` and ``out/calibration.png``.
* :func:`run_demo` renders the embedded three-wall scene and runs the whole chain on it.

Defaults chosen by measurement: see the numbers at DEFAULT_WEIGHTS and DEFAULT_REFINE below.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pycolmap

pycolmap.logging.logtostderr = True
pycolmap.logging.minloglevel = 2

import numpy as np  # noqa: E402

from . import colmap_io, database_write, features, mapping  # noqa: E402
from .errors import ScrewcalError  # noqa: E402
from .manifold_intersection import Calibration, Priors, calibrate  # noqa: E402

__all__ = [
    "CameraResult",
    "DEFAULT_REFINE",
    "DEFAULT_WEIGHTS",
    "MIN_PAIRS",
    "calibrate_database",
    "run",
    "run_demo",
]

#: Fewest usable pairs calibrate() needs for a full K without priors.
MIN_PAIRS = 3

#: σ of the principal-point prior used when the data do not determine it (std above PP_TRUST_FRACTION of
#: the width), as a fraction of max(w, h): the image centre, held practically fixed.
PP_PRIOR_SIGMA = 0.001

#: Pair weights for calibrate(): "inliers" (weight = inlier count) or "none" (every pair counts the same).
#: Measured with the re-estimated F's (calibration before mapping; fx / fy error in %, principal point error
#: in % of the width; scripts: SIFT 1600 px databases of scripts/bench_strecha.py, the demo at 1024×768):
#:
#: ======================  ====================  ====================
#: data                    none                  inliers
#: ======================  ====================  ====================
#: fountain-P11 full       -0.20 / -0.37, 0.15   -0.04 / -0.21, 0.23
#: fountain-P11 top-left   +0.17 / +0.00, 0.39   -0.04 / -0.21, 0.24
#: fountain-P11 zoom       +0.96 / +0.78, 2.25   +1.65 / +1.47, 2.25
#: fountain-P11 half       +0.17 / +0.00, 0.39   +0.14 / -0.03, 0.33
#: herzjesu-P8 full        -0.35 / -0.52, 0.62   -0.29 / -0.46, 0.63
#: herzjesu-P8 top-left    +0.08 / -0.08, 0.26   -0.02 / -0.19, 0.09
#: herzjesu-P8 zoom        -4.15 / -4.31, 2.25   -2.20 / -2.36, 2.25
#: herzjesu-P8 half        -0.03 / -0.20, 0.74   +0.09 / -0.08, 0.48
#: demo                    +0.03 / +0.03, 0.07   +0.00 / +0.02, 0.06
#: ======================  ====================  ====================
#:
#: Mean |focal error| 0.69 % (none) vs 0.53 % (inliers), principal point 0.79 % vs 0.73 %: inlier-count
#: weights help once the F's are re-estimated from the matches (with COLMAP's stored F's they did not).
DEFAULT_WEIGHTS = "inliers"

#: What bundle adjustment refines after the calibration.  "auto" (:func:`choose_refine`): fx, fy, cx, cy where
#: the data pin the principal point to PP_TRUST_FRACTION of the width, the focal lengths only elsewhere.
#: Measured (scripts/bench_strecha.py, README table, 2026-12-13): with "all", bundle adjustment started at
#: screwcal's K reaches the K of COLMAP's PINHOLE refinement and matches the best baseline's poses on every
#: full, top-left and half-size crop (fountain top-left 3.8 mm / 0.145° against COLMAP default's
#: 105 mm / 3.9°).  Holding screwcal's K fixed ("none") is worse on three of those six (fountain half
#: 3.7 mm / 0.130° against 3.0 mm / 0.075°), mixed on fountain full (3.0 mm / 0.098° against 3.5 mm / 0.073°)
#: and better on both top-left crops (fountain 2.7 mm / 0.051°, as good as the true K).  On the narrow zoom
#: crops bundle adjustment cannot determine the principal point (PINHOLE refinement ends 42 px off on
#: fountain), hence "focal" there.
DEFAULT_REFINE = "auto"

#: refine="auto": bundle adjustment refines the principal point only where the two-view data already pin it
#: to within this fraction of the image width (std from the calibration without priors); elsewhere (narrow
#: fields of view, e.g. the central "digital zoom" crop) it keeps the calibrated principal point and refines
#: the focal lengths only, since BA cannot determine it there either (README, Strecha table).
PP_TRUST_FRACTION = 0.1


def choose_refine(results: "dict[int, CameraResult]") -> str:
    """The refinement refine="auto" resolves to for these calibrations ("all" or "focal")."""
    ok = all(r.principal_point_std <= PP_TRUST_FRACTION * r.image_size[0] for r in results.values())
    return "all" if ok else "focal"


WEIGHTS = ("inliers", "none")
REFINES = ("auto", "none", "focal", "all")


@dataclass
class CameraResult:
    """The calibration of one camera of a database."""

    camera_id: int
    K: np.ndarray  # 3×3, pixels (COLMAP convention), skew kept here (PINHOLE drops it when written)
    K_std: np.ndarray  # 3×3 standard deviations of the entries of K
    confidence: float
    image_size: tuple[int, int]
    num_pairs: int
    pairs_used: int
    pairs_rejected: int
    principal_point_determined: bool
    principal_point_prior: bool  # True: the principal point was drawn towards the image centre by a prior
    K_stored: np.ndarray  # K the database held before
    model_stored: str
    principal_point_std: float = float("nan")  # px, the larger of std(cx), std(cy) from the data alone
    K_full: np.ndarray | None = None  # the five-parameter estimate (skew and aspect free) and its std
    K_full_std: np.ndarray | None = None
    model_constraints: list[str] = field(default_factory=list)  # "zero_skew", "unit_aspect" where assumed
    num_images: int = 0  # images of this camera in the database
    warnings: list[str] = field(default_factory=list)
    skipped_pairs: dict[str, int] = field(default_factory=dict)
    calibration: Calibration | None = None
    fundamentals: np.ndarray | None = None
    image_pairs: list[tuple[int, int]] = field(default_factory=list)
    time_s: float = 0.0

    @property
    def skew(self) -> float:
        return float(self.K[0, 1])

    def line(self) -> str:
        K = self.K
        return (f"camera {self.camera_id}: fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f} "
                f"skew={K[0, 1]:.3g} confidence={self.confidence:.2f} ({self.pairs_used} pairs, "
                f"{self.pairs_rejected} rejected)")

    def summary(self) -> dict:
        K, S = self.K, self.K_std
        return {
            "camera_id": self.camera_id,
            "image_size": list(self.image_size),
            "K": K.tolist(),
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "skew": float(K[0, 1]),
            "std": {"fx": float(S[0, 0]), "fy": float(S[1, 1]), "skew": float(S[0, 1]),
                    "cx": float(S[0, 2]), "cy": float(S[1, 2])},
            "confidence": self.confidence,
            "num_pairs": self.num_pairs,
            "pairs_used": self.pairs_used,
            "pairs_rejected": self.pairs_rejected,
            "rejected_image_pairs": [list(self.image_pairs[i]) for i in
                                     (self.calibration.pairs_rejected.tolist() if self.calibration else [])],
            "principal_point_determined": self.principal_point_determined,
            "principal_point_prior": self.principal_point_prior,
            "principal_point_std_px": self.principal_point_std,
            "K_full": None if self.K_full is None else self.K_full.tolist(),
            "K_full_std": None if self.K_full_std is None else self.K_full_std.tolist(),
            "model_constraints": list(self.model_constraints),
            "K_stored": self.K_stored.tolist(),
            "model_stored": self.model_stored,
            "warnings": list(self.warnings),
            "skipped_pairs": dict(self.skipped_pairs),
            "time_s": self.time_s,
        }


def _calibrate_recording(Fs, size, **kw) -> tuple[Calibration, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cal = calibrate(Fs, size, **kw)
    msgs = list(dict.fromkeys([str(w.message) for w in caught] + list(cal.warnings)))
    return cal, msgs


def calibrate_database(
    database_path: str | os.PathLike,
    *,
    camera_id: int | None = None,
    min_inliers: int = 30,
    reestimate: bool = True,
    weights: str = DEFAULT_WEIGHTS,
    dry_run: bool = False,
    seed: int = 0,
) -> dict[int, CameraResult]:
    """Calibrate every camera of a COLMAP database (or only ``camera_id``) and write the K back.

    Each camera is calibrated from the verified pairs whose two images share it (F in COLMAP pixel
    coordinates, image size from the camera).  ``reestimate`` (default) re-estimates every pair's F from its
    inlier matches (MAGSAC++ then Sampson refinement): measured on the demo scene, COLMAP's stored F's give
    K with (cx, cy) 56/50 px off and skew 6.8 px, the re-estimated ones 0.7/0.3 px and 0.2 px.
    The full five-parameter K is estimated first (``K_full``); where its skew is within 3σ of 0 or its
    aspect fy/fx within 3σ of 1, the camera is re-calibrated with that constraint (``model_constraints``):
    the data cannot tell the difference, and the constraint buys accuracy in the rest (fountain-P11 top-left
    crop: focal −1.6/+1.0 % free, +0.2/+0.0 % with square pixels).
    The principal point counts as determined when its std is below 2 % of the width.  Between 2 % and
    PP_TRUST_FRACTION (10 %) the estimate is kept, with a warning, and refine="auto" lets bundle adjustment
    refine it (:func:`choose_refine`); above, the data say nothing useful (narrow fields of view): the
    camera is re-calibrated with the principal point at the image centre, as COLMAP assumes
    (``principal_point_prior`` in the result, and a warning), and mapping keeps it there.  All K
    are written in one :func:`colmap_io.write_intrinsics` call (atomic, with a backup) unless ``dry_run``.

    Raises ScrewcalError (before anything is written) for bad databases, an unknown camera_id, or a camera
    with fewer than MIN_PAIRS usable pairs.
    """
    if weights not in WEIGHTS:
        raise ScrewcalError(f"unknown weights {weights!r}: use one of {', '.join(WEIGHTS)}")
    path = Path(database_path)
    result = colmap_io.read_database(path, min_inliers=min_inliers, reestimate=reestimate)
    cameras, pairs = result
    if camera_id is not None:
        if int(camera_id) not in cameras:
            known = ", ".join(map(str, sorted(cameras))) or "none"
            raise ScrewcalError(f"database {path} has no camera {camera_id} with images (cameras: {known})")
        todo = [int(camera_id)]
    else:
        todo = sorted(cameras)
    # check every camera before calibrating any (a clear error early, nothing written)
    for cid in todo:
        n = len(pairs.get(cid, []))
        if n < MIN_PAIRS:
            skipped = ", ".join(f"{k}: {v}" for k, v in result.skipped.items()) or "none"
            raise ScrewcalError(
                f"camera {cid}: only {n} usable image pair(s) with its images, calibration needs at least "
                f"{MIN_PAIRS} (skipped pairs: {skipped})")

    out: dict[int, CameraResult] = {}
    for cid in todo:
        t0 = time.perf_counter()
        cam = cameras[cid]
        plist = pairs[cid]
        Fs = np.stack([p.F for p in plist])
        ids = [(p.image_id1, p.image_id2) for p in plist]
        wts = np.array([p.num_inliers for p in plist], float) if weights == "inliers" else None
        size = cam.image_size
        full, msgs = _calibrate_recording(Fs, size, pairs=ids, weights=wts, seed=seed)
        # model selection: keep skew and aspect free only where the data tell them from 0 and 1 (3σ)
        S = full.K_std
        square = {"zero_skew": bool(abs(full.K[0, 1]) < 3 * S[0, 1]),
                  "unit_aspect": bool(abs(full.K[0, 0] - full.K[1, 1]) < 3 * np.hypot(S[0, 0], S[1, 1]))}
        cal = full
        if any(square.values()):
            cal, msgs = _calibrate_recording(Fs, size, pairs=ids, weights=wts, seed=seed, priors=Priors(**square),
                                             start_K=full.K)
        pp_std = float(max(cal.K_std[0, 2], cal.K_std[1, 2]))
        pp_determined = bool(cal.principal_point_determined)  # by the data alone, before any prior
        pp_prior = False
        if pp_std > PP_TRUST_FRACTION * size[0]:
            w, h = size
            K0 = cal.K.copy()
            K0[:2, 2] = (w / 2.0, h / 2.0)
            cal, msgs2 = _calibrate_recording(Fs, size, pairs=ids, weights=wts, seed=seed, start_K=K0,
                                              priors=Priors(**square, principal_point=(w / 2.0, h / 2.0),
                                                            principal_point_sigma=PP_PRIOR_SIGMA * max(w, h)))
            pp_prior = True
            msgs = list(dict.fromkeys(msgs + msgs2 + [
                f"principal point not determined by the data (std {pp_std:.0f} px): held at the image centre, "
                "as COLMAP assumes"]))
        elif not pp_determined:
            msgs.append(f"principal point only loosely determined (std {pp_std:.0f} px): mapping refines it")
        if cal is not full:  # re-calibrations start from the five-parameter result: keep its voting record
            cal.diagnostics.update({k: full.diagnostics[k] for k in
                                    ("levels", "votes", "region_half_width", "K_voting", "voting_pairs")})
            cal.diagnostics["voting_of"] = "the five-parameter calibration (skew and aspect free)"
        K = np.asarray(cal.K, float)
        msgs += [f"{k.replace('_', ' ')} assumed: the data do not tell it apart (full-K estimate "
                 f"{'skew %.3g ± %.2g px' % (full.K[0, 1], S[0, 1]) if k == 'zero_skew' else 'fy/fx %.4f' % (full.K[1, 1] / full.K[0, 0])})"
                 for k, v in square.items() if v]
        if abs(K[0, 1]) > 1e-3 * K[0, 0]:
            msgs.append(f"skew {K[0, 1]:.3g} px is not negligible (> 1e-3·fx) but COLMAP's PINHOLE model "
                        "cannot store it: it is dropped when written")
        out[cid] = CameraResult(
            camera_id=cid, K=K, K_std=np.asarray(cal.K_std, float), confidence=float(cal.confidence),
            image_size=tuple(size), num_pairs=len(plist), pairs_used=len(cal.pairs_used),
            pairs_rejected=len(cal.pairs_rejected), principal_point_determined=pp_determined,
            principal_point_prior=pp_prior, principal_point_std=pp_std, K_full=np.asarray(full.K, float),
            K_full_std=np.asarray(full.K_std, float), model_constraints=[k for k, v in square.items() if v],
            K_stored=np.asarray(cam.K, float), model_stored=cam.model_name, num_images=len(cam.image_ids),
            warnings=msgs, skipped_pairs=dict(result.skipped), calibration=cal, fundamentals=Fs, image_pairs=ids,
            time_s=time.perf_counter() - t0,
        )
    if not dry_run:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the skew warning is already in the results
            database_write.write_intrinsics(path, {cid: r.K for cid, r in out.items()}, backup=True)
    return out


# ----------------------------------------------------------------------------------------------------
# run()


class _Stages:
    """One line per stage with its time; a tqdm timer for long stages (on a terminal)."""

    def __init__(self, verbosity: int):
        self.verbosity = verbosity
        self.timings: dict[str, float] = {}

    def say(self, msg: str, level: int = 1, err: bool = False) -> None:
        if self.verbosity >= level:
            print(msg, file=sys.stderr if err else sys.stdout, flush=True)

    def run(self, name: str, fn, describe=None, long: bool = False):
        t0 = time.perf_counter()
        stop = threading.Event()
        thread = None
        if long and self.verbosity >= 1 and sys.stderr.isatty():
            try:
                from tqdm import tqdm

                bar = tqdm(desc=f"[{name}]", bar_format="{desc} {elapsed}", leave=False, file=sys.stderr)

                def tick():
                    while not stop.wait(0.5):
                        bar.refresh()
                    bar.close()

                thread = threading.Thread(target=tick, daemon=True)
                thread.start()
            except ImportError:
                thread = None
        try:
            value = fn()
        finally:
            stop.set()
            if thread is not None:
                thread.join()
        dt = time.perf_counter() - t0
        self.timings[name] = self.timings.get(name, 0.0) + dt
        lines = describe(value) if describe else [""]
        for line in ([lines] if isinstance(lines, str) else lines):
            self.say(f"[{name}] {line}  {dt:.1f} s".replace("]   ", "] "))
        return value


def _check_output_dir(output: Path) -> None:
    """Output folder: usable as a directory and writable (checked before anything is created)."""
    probe = output
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ScrewcalError(f"output folder {output} cannot be created: {probe} is not a directory")
    if probe != output and not os.access(probe, os.W_OK | os.X_OK):
        raise ScrewcalError(f"output folder {output} cannot be created: {probe} is not writable")
    try:  # os.access is not enough (root, read-only mounts): try to create a file
        fd, name = tempfile.mkstemp(prefix=".screwcal-probe-", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise ScrewcalError(f"output folder {output} is not writable: {exc.strerror or exc}") from None


def _versions() -> dict:
    from . import __version__

    try:
        import scipy

        scipy_v = scipy.__version__
    except ImportError:  # pragma: no cover
        scipy_v = None
    return {"colmap_screwcal": __version__, "pycolmap": pycolmap.__version__, "numpy": np.__version__,
            "scipy": scipy_v, "python": platform.python_version()}


def _K_line(K) -> str:
    K = np.asarray(K, float)
    return f"fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}"


def run(
    database: str | os.PathLike | None = None,
    images: str | os.PathLike | None = None,
    output: str | os.PathLike = Path("screwcal-out"),
    *,
    mapper: str = "incremental",
    refine: str = DEFAULT_REFINE,
    camera_id: int | None = None,
    dry_run: bool = False,
    camera_mode: str = "single",
    verbosity: int = 1,
    seed: int = 0,
    weights: str = DEFAULT_WEIGHTS,
    min_inliers: int = 30,
    max_num_features: int = 8192,
    max_image_size: int = 3200,
    num_threads: int = 2,
    figure: bool = True,
) -> dict:
    """Calibrate a COLMAP database (built from ``images`` when it does not exist), map it, write the outputs.

    Everything is validated before anything is touched: the mapper/refine/camera-mode names, the images
    folder, the output folder (must be creatable and writable), the database (must exist and be readable,
    unless ``images`` is given, in which case it is created at ``database`` or ``output/database.db``).
    ``dry_run``: calibrate and print K, write nothing (no database update, no output folder, no mapping).
    Without ``images`` only the calibration is done (mapping needs the images).

    Returns the report dict (also written to ``output/report.json`` unless dry_run).
    """
    t_start = time.perf_counter()
    st = _Stages(verbosity)
    # --- validation (nothing touched yet)
    if mapper not in mapping.MAPPERS:
        raise ScrewcalError(f"unknown mapper {mapper!r}: use one of {', '.join(mapping.MAPPERS)}")
    if refine not in REFINES:
        raise ScrewcalError(f"unknown refine {refine!r}: use one of {', '.join(REFINES)}")
    if camera_mode not in features.CAMERA_MODES:
        raise ScrewcalError(f"unknown camera mode {camera_mode!r}: use one of {', '.join(features.CAMERA_MODES)}")
    output = Path(output)
    image_dir = Path(images) if images is not None else None
    if image_dir is not None:
        if not image_dir.exists():
            raise ScrewcalError(f"images folder not found: {image_dir}")
        if not image_dir.is_dir():
            raise ScrewcalError(f"images path is not a folder: {image_dir}")
    if database is None:
        if image_dir is None:
            raise ScrewcalError("give --database, --images or both")
        db_path = output / "database.db"
    else:
        db_path = Path(database)
    if db_path.exists() and not db_path.is_file():
        raise ScrewcalError(f"database path is not a file: {db_path}")
    build = not db_path.exists()
    if build and image_dir is None:
        raise ScrewcalError(f"database not found: {db_path}")
    if build and dry_run:
        raise ScrewcalError(f"database not found: {db_path} (--dry-run does not create one)")
    if build and not features.list_images(image_dir):
        raise ScrewcalError(f"no images in {image_dir}")
    if not dry_run:
        _check_output_dir(output)
        if build:
            _check_output_dir(db_path.parent)

    report: dict[str, Any] = {
        "database": str(db_path), "images": str(image_dir) if image_dir else None, "output": str(output),
        "mapper": mapper, "refine": refine, "weights": weights, "dry_run": dry_run, "seed": seed,
        "versions": _versions(), "cameras": {}, "timings": st.timings,
    }

    # --- features (only when the database does not exist)
    if build:
        output.mkdir(parents=True, exist_ok=True)
        db_path.parent.mkdir(parents=True, exist_ok=True)

        def describe_db(p):
            with pycolmap.Database.open(str(p)) as db:  # our own, freshly built database
                return (f"{db.num_images()} images, {db.num_cameras()} camera(s), {db.num_keypoints()} keypoints, "
                        f"{db.num_verified_image_pairs()} verified pairs -> {p}")

        st.run("features", lambda: features.build_database(
            image_dir, db_path, camera_mode=camera_mode, max_num_features=max_num_features,
            max_image_size=max_image_size, num_threads=num_threads), describe_db, long=True)
        report["database_created"] = True

    # --- calibration
    results = st.run("calibrate", lambda: calibrate_database(
        db_path, camera_id=camera_id, min_inliers=min_inliers, weights=weights, dry_run=dry_run, seed=seed),
        lambda res: [r.line() for r in res.values()])
    for r in results.values():
        for msg in r.warnings:
            st.say(f"warning: camera {r.camera_id}: {msg}", level=1, err=True)
        st.say(f"[calibrate] camera {r.camera_id}: std fx={r.K_std[0, 0]:.2f} fy={r.K_std[1, 1]:.2f} "
               f"cx={r.K_std[0, 2]:.2f} cy={r.K_std[1, 2]:.2f}; stored before: {r.model_stored} "
               f"{_K_line(r.K_stored)}; skipped pairs {r.skipped_pairs or 'none'}", level=2)
        report["cameras"][str(r.camera_id)] = {"calibration": r.summary()}
    if dry_run:
        st.say("[calibrate] dry run: nothing written")
        report["total_time_s"] = time.perf_counter() - t_start
        return report
    report["database_backup"] = str(Path(str(db_path) + colmap_io.BACKUP_SUFFIX))

    output.mkdir(parents=True, exist_ok=True)
    # --- figure
    if figure:
        from .figures import plot_calibration

        def figs():
            paths = []
            for i, r in enumerate(results.values()):
                name = "calibration.png" if i == 0 else f"calibration_camera{r.camera_id}.png"
                paths.append(plot_calibration(r.calibration, r.fundamentals, r.image_size, output / name))
            return paths

        fig_paths = st.run("figure", figs, lambda ps: ", ".join(str(p) for p in ps))
        report["figures"] = [str(p) for p in fig_paths]

    # --- mapping
    if image_dir is not None:
        refine_used = choose_refine(results) if refine == "auto" else refine
        report["refine_used"] = refine_used
        rec = st.run("mapping", lambda: mapping.run_mapping(
            db_path, image_dir, output, mapper=mapper, refine=refine_used, num_threads=num_threads, seed=seed),
            lambda rec: f"{mapper}: {rec.num_reg_images()}/{len(rec.images)} images registered, "
                        f"{rec.num_points3D()} points, mean reprojection error "
                        f"{rec.compute_mean_reprojection_error():.3f} px -> {output / 'sparse' / '0'}", long=True)
        summ = mapping.reconstruction_summary(rec)
        for cid, r in results.items():
            cam = rec.cameras.get(cid) if hasattr(rec.cameras, "get") else (rec.cameras[cid] if cid in rec.cameras else None)
            entry = report["cameras"][str(cid)]
            entry["K_before_mapping"] = r.K.tolist()
            entry["num_images"] = r.num_images
            entry["registered_images"] = sum(1 for im in rec.images.values() if int(im.camera_id) == cid
                                             and im.has_pose)
            if cam is not None:
                Ka = mapping.camera_K(cam)
                entry["K_after_mapping"] = Ka.tolist()
                entry["model_after_mapping"] = cam.model.name
                entry["params_after_mapping"] = [float(v) for v in cam.params]
                st.say(f"[mapping] camera {cid}: after mapping {_K_line(Ka)} (before {_K_line(r.K)})")
        report["reconstruction"] = {k: v for k, v in summ.items() if k != "cameras"}
        report["registered_images"] = summ["num_registered_images"]
        report["mean_reprojection_error"] = summ["mean_reprojection_error"]
        report["sparse"] = str(output / "sparse" / "0")
        ply = st.run("ply", lambda: mapping.export_ply(rec, output / "points.ply"),
                     lambda p: f"{rec.num_points3D()} coloured points -> {p}")
        report["ply"] = str(ply)
    report["total_time_s"] = time.perf_counter() - t_start
    rpath = output / "report.json"
    tmp = rpath.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_jsonable(report), indent=2))
    os.replace(tmp, rpath)
    st.say(f"[report] {rpath}  total {report['total_time_s']:.1f} s")
    report["report"] = str(rpath)
    return report


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


# ----------------------------------------------------------------------------------------------------
# demo


def run_demo(
    output: str | os.PathLike = Path("screwcal-demo"),
    *,
    image_size: tuple[int, int] = (1024, 768),
    n_views: int = 10,
    max_num_features: int = 4000,
    refine: str = DEFAULT_REFINE,
    verbosity: int = 1,
    seed: int = 0,
) -> dict:
    """Render the embedded scene (three textured walls at right angles) into ``output/images`` and run the whole
    chain on it (features → calibration → incremental mapping → PLY); compare K with the truth and measure the
    angles between the RANSAC-fitted wall planes of the PLY (90° when metric).  Returns the report, with
    ``report["demo"]`` = {"K_true", "K_estimated", "K_after_mapping", "K_error_percent", "plane_angles_deg"}."""
    from .demo_scene import fit_planes, load_point_cloud, plane_angles, render_demo

    output = Path(output)
    _check_output_dir(output)
    img_dir = output / "images"
    db_path = output / "database.db"
    if db_path.exists():
        if not (img_dir / "ground_truth.json").is_file():
            raise ScrewcalError(f"{db_path} exists and {output} is not a previous demo output: choose another --output")
        for p in (db_path, Path(str(db_path) + colmap_io.BACKUP_SUFFIX)):
            p.unlink(missing_ok=True)
    if img_dir.is_dir():
        shutil.rmtree(img_dir)
    st = _Stages(verbosity)
    scene = st.run("render", lambda: render_demo(img_dir, n_views=n_views, image_size=tuple(image_size), seed=seed),
                   lambda s: f"{s.n_views} views {image_size[0]}x{image_size[1]} -> {img_dir}")
    report = run(db_path, img_dir, output, mapper="incremental", refine=refine, verbosity=verbosity, seed=seed,
                 max_num_features=max_num_features)
    report["timings"] = {**st.timings, **report["timings"]}
    K_true = np.asarray(scene.K, float)
    cam = report["cameras"][next(iter(report["cameras"]))]
    K_est = np.asarray(cam["calibration"]["K"], float)
    K_map = np.asarray(cam.get("K_after_mapping", K_est), float)
    names = (("fx", 0, 0), ("fy", 1, 1), ("cx", 0, 2), ("cy", 1, 2))
    err = {n: {"true": K_true[i, j], "estimated": K_est[i, j], "after_mapping": K_map[i, j],
               "error_percent": 100 * (K_est[i, j] - K_true[i, j]) / K_true[i, j],
               "error_percent_after_mapping": 100 * (K_map[i, j] - K_true[i, j]) / K_true[i, j]} for n, i, j in names}
    for n, e in err.items():
        st.say(f"[demo] {n}: true {e['true']:.2f}  estimated {e['estimated']:.2f} ({e['error_percent']:+.2f}%)  "
               f"after mapping {e['after_mapping']:.2f} ({e['error_percent_after_mapping']:+.2f}%)")
    t0 = time.perf_counter()
    pts, cols = load_point_cloud(report["ply"])
    planes = fit_planes(pts, cols, n_planes=3, seed=seed)
    angles = plane_angles(planes)
    st.say(f"[demo] angles between the fitted wall planes: {', '.join(f'{a:.2f}°' for a in angles)} "
           f"(90° when metric)  {time.perf_counter() - t0:.1f} s")
    report["demo"] = {"K_true": K_true.tolist(), "K_estimated": K_est.tolist(), "K_after_mapping": K_map.tolist(),
                      "K_error": err, "plane_angles_deg": [float(a) for a in angles],
                      "n_views": n_views, "image_size": list(image_size)}
    rpath = output / "report.json"
    rpath.write_text(json.dumps(_jsonable(report), indent=2))
    return report
