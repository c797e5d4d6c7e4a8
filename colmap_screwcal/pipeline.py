"""The screwcal-colmap pipeline: database (or images) → full-K calibration → decision → mapping → fusion →
metric PLY and report.

:func:`run` composes the stages of :mod:`stages` under one :class:`options.PipelineOptions`; the console
output is :mod:`console`'s, the report :mod:`report`'s. :func:`run_demo` renders the embedded three-wall
scene and runs the whole chain on it. Measurements behind the defaults: docs/ and the README.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from . import camera_groups, database_write, stages, zlib_order
from .console import Console, quiet_pycolmap
from .errors import ScrewcalError
from .options import PipelineOptions
from .report import add_mapping, new_report, write_report

__all__ = ["run", "run_demo"]


def _warn_calibrations(con: Console, cals: "stages.Calibrations", decisions: dict) -> None:
    """The calibrations' warnings, once per calibrated lens (a group of identical cameras is named as one)."""
    for ids, cc in cals.unique():
        who = camera_groups.describe(ids)
        for msg in cc.warnings:
            con.warn(f"{who}: {msg}")
        if not cc.trusted:
            con.warn(f"{who}: calibration not trusted ({'; '.join(cc.trust_reasons)}); "
                     f"{decisions[ids[0]].action}", always=True)
        S = cc.K_std
        con.say(f"[calibrate] {who}: std fx={S[0, 0]:.2f} fy={S[1, 1]:.2f} cx={S[0, 2]:.2f} "
                f"cy={S[1, 2]:.2f}; stored before: {cc.camera.model_name}; degeneracies: "
                f"{'; '.join(cc.degeneracies) or 'none'}", level=2)
    by_reason: dict[tuple, list[int]] = {}
    for cid, why in cals.left_out.items():
        by_reason.setdefault((why, decisions[cid].action), []).append(cid)
    for (why, action), ids in by_reason.items():
        con.warn(f"{camera_groups.describe(ids)}: not calibrated ({why}); {action}", always=True)


def _aspect_note(test: dict | None, cid: int) -> str:
    """The fusion line's note on intrinsics_fusion.aspect_test, where a camera was tested."""
    if not test:
        return ""
    verdict = (f"fx, fy freed (fy/fx {test['fy_over_fx'][cid]:.5f})" if test["freed"] else "fx = fy kept")
    if test.get("radial_explains_more"):
        verdict += f" (radial distortion explains more: chi2 {test['radial']['chi2']:.3g}, {test['radial']['dof']} dof)"
    return f"; aspect test chi2 {test['chi2']:.3g} ({test['dof']} dof, threshold {test['threshold']:.3g}): {verdict}"


def _centre_note(test: dict | None) -> str:
    """The fusion line's note on intrinsics_fusion.centre_test, where the image centre was not rejected."""
    if not test or not test.get("held"):
        return ""
    return (f"; principal point held at the image centre (chi2 {test['chi2']:.3g} <= {test['threshold']:.3g}, "
            "2 dof: the data do not reject it)")


def _distortion_note(test: dict | None) -> str:
    """The fusion line's note on intrinsics_fusion.distortion_test, where it dropped the distortion."""
    if not test or not test.get("dropped"):
        return ""
    return (f"; distortion dropped (BIC: chi2 {test['chi2']:.3g} <= {test['dof']} ln {test['residuals']} = "
            f"{test['threshold']:.3g})")


def _radial_term_note(test: dict | None) -> str:
    """The fusion line's note on intrinsics_fusion.radial_term_test, where it added k2."""
    if not test or not test.get("added"):
        return ""
    return (f"; k2 added (BIC: likelihood ratio {test['chi2']:.3g} > {test['threshold']:.3g}, "
            f"{test['dof']} camera(s)): RADIAL")


def _K_line(K) -> str:
    K = np.asarray(K, float)
    return f"fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}"


def _map(con: Console, paths, cals, decisions, opts, report) -> None:
    from . import mapping

    total = stages.database_image_count(paths.database)
    groups = stages.mapping_groups(cals) if opts.camera_grouping == "identical" else {}

    def map_and_fuse(groups: dict, suffix: str = "", decisions: dict = decisions, placed: dict | None = None):
        # placed (a re-mapping): only the first mapping plan runs, and it receives the model's registered and
        # well-placed images; a model that places an image against its matches is not fused (it is not kept)
        starts: dict = {}  # the cameras the kept model's mapping started from
        rec, mapper, refine = con.stage(
            "mapping" + suffix, lambda: stages.map_database(paths, decisions, opts, groups=groups, starts=starts,
                                                            first_plan_only=placed is not None, placed=placed),
            lambda r: f"{r[1]}: {r[0].num_reg_images()}/{total} images registered, {r[0].num_points3D()} points, "
                      f"mean reprojection error {r[0].compute_mean_reprojection_error():.3f} px", long=True)
        info = None
        if placed is not None and placed["placed"] < placed["registered"]:
            return rec, mapper, refine, info, starts
        if opts.refine == "auto":
            rec, info = con.stage("fusion" + suffix, lambda: stages.fuse_intrinsics(rec, cals, opts, mapper),
                                  lambda res: [(f"camera {cid}: {', '.join(i.get('used', []))} "
                                                f"{'(rejected: ' + ', '.join(i['rejected']) + ')' if i.get('rejected') else ''}"
                                                ).rstrip() + _aspect_note(i.get("aspect_test"), cid)
                                              + _centre_note(i.get("centre_test"))
                                              + _distortion_note(i.get("distortion_test"))
                                              + _radial_term_note(i.get("radial_term_test"))
                                               for cid, i in res[1].items()])
        return rec, mapper, refine, info, starts

    rec, mapper, refine, info, starts = map_and_fuse(groups)
    # a lens group mapped one camera per image (its F's did not agree on one K): the lenses its images show after
    # mapping (cameras that share a focal length), mapped again with each lens one camera, round after round while
    # lenses merge (at most opts.lens_rounds re-mappings); a round's model is kept unless it registers fewer images
    clusters: dict = {}
    for round_ in range(int(opts.lens_rounds) if info is not None and opts.camera_grouping == "identical" else 0):
        new = stages.lens_clusters(rec, info, cals, groups, opts.calibration.fusion.alpha, found=clusters)
        if new == clusters:
            break
        con.say("[mapping] " + "; ".join(camera_groups.describe(ids) for ids in new.values())
                + ": one focal length after mapping each: mapped again with "
                + ("it" if len(new) == 1 else "each") + " one camera")
        again = map_and_fuse({**groups, **new}, f"_lenses{round_ + 1}")  # timings: mapping_lenses1, fusion_lenses1, ...
        if again[0].num_reg_images() < rec.num_reg_images():
            con.say(f"[mapping] with those lenses {again[0].num_reg_images()}/{total} images registered, fewer: the "
                    "previous model is kept")
            report["lens_clusters_rejected"] = {str(r): ids for r, ids in new.items()}
            break
        rec, mapper, refine, info, starts = again
        clusters = new
    if clusters:
        report["lens_clusters"] = {str(r): ids for r, ids in clusters.items()}
        groups = {**groups, **clusters}
    # the model the fusion selected differs from the one the mapping refined (distortion dropped by BIC, or a
    # principal point held where the data put it elsewhere): map once more with the selected model (a free
    # k or a misplaced principal point during the mapping shapes the structure it leaves); one mapping plan, kept
    # only if it places every image it registers and registers no fewer
    remap, changes = (stages.selected_model_starts(decisions, info, groups,
                                                   {int(c): (cam.model.name, list(cam.params))
                                                    for c, cam in rec.cameras.items()}, refine)
                      if info is not None and opts.remap_selected_model else ({}, {}))
    if changes:
        what = sorted({w for ws in changes.values() for w in ws})
        con.say(f"[mapping] {camera_groups.describe(list(changes))}: {' and '.join(what)} after mapping: mapped "
                "again with the model selected")
        placed: dict = {}
        try:
            again = map_and_fuse(groups, "_selected_model", decisions=remap, placed=placed)
        except ScrewcalError as exc:  # the re-mapping's one plan made no model: the previous one stands
            again = None
            con.say(f"[mapping] with the model selected: {exc}: the previous model is kept")
        n_again = 0 if again is None else again[0].num_reg_images()
        kept = again is not None and placed["placed"] == placed["registered"] and n_again >= rec.num_reg_images()
        report["remapped_selected_model"] = {
            "cameras": list(changes), "changes": {str(c): w for c, w in changes.items()}, "kept": kept,
            "registered": [rec.num_reg_images(), n_again], "placed": placed.get("placed", 0),
            "mapping_refine": [refine, None if again is None else again[2]],
            "tests": {str(c): {t: i[t] for t in ("distortion_test", "centre_test", "principal_point_test") if t in i}
                      for c, i in info.items() if any(m in changes for m in groups.get(int(c), [int(c)]))}}
        if kept:
            rec, mapper, refine, info, starts = again
        elif again is not None:
            con.say(f"[mapping] with the model selected {n_again}/{total} images registered, "
                    f"{placed['placed']} of them placed with their matches: the previous model is kept")
    report["mapping_refine"] = refine
    report["mapper_run"] = mapper
    # a lens mapped as one camera: its members' images refer to the representative in the model
    mapped_as = {m: r for r, ids in groups.items() if r in rec.cameras for m in ids
                 if m != r and m not in rec.cameras}
    if mapped_as:
        report["mapped_as_one_camera"] = {str(r): ids for r, ids in groups.items()
                                          if any(mapped_as.get(m) == r for m in ids)}
    add_mapping(report, rec, cals, info, left_out=cals.left_out, mapped_as=mapped_as, starts=starts)
    for cid in cals:
        if cid in rec.cameras:
            who = camera_groups.describe([cid, *(m for m, r in mapped_as.items() if r == cid)])
            con.say(f"[mapping] {who}: final {_K_line(mapping.camera_K(rec.cameras[cid]))} "
                    f"(before {_K_line(cals[cid].K)})")
    ply = con.stage("ply", lambda: stages.export_ply(rec, paths.output),
                    lambda p: f"{rec.num_points3D()} coloured points -> {p}")
    report["sparse"] = str(paths.output / "sparse" / "0")
    report["ply"] = str(ply)


def run(options: PipelineOptions, console: Console | None = None) -> dict:
    """Calibrate a COLMAP database (built from the images when it does not exist), map it, write the outputs.

    Everything is validated before anything is touched. ``dry_run``: calibrate and print, write nothing.
    Without images (or with ``mapping=False``) only the calibration and write-back are done.

    numpy's / OpenCV's BLAS runs one thread meanwhile: the calibration's linear algebra is on small matrices
    (n × 9, 9 × 9), where OpenBLAS's threads cost more than they give (measured: a 1558 × 9 SVD 0.12 ms on one
    thread, 41 ms on two with the other core busy; fountain-P11's calibration stage 3.6 s → 1.8 s under load).
    pycolmap's own threads (OpenMP, Ceres) are not BLAS threads and are left as they are.

    Args:
        options: :class:`options.PipelineOptions`.
        console: where the stage lines and warnings go (default: a :class:`console.Console` of
            ``options.verbosity``).

    Returns:
        The report dict (also written to ``output/report.json`` unless dry_run). Raises ScrewcalError.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _run(options, console)


def _run(options: PipelineOptions, console: Console | None) -> dict:
    t_start = time.perf_counter()
    opts = options.check()
    quiet_pycolmap()
    con = console or Console(opts.verbosity)
    paths = stages.resolve_paths(opts)
    if not paths.build:  # a COLMAP database, not locked by another program (a stale -wal is recovered)
        database_write.check_database_usable(paths.database, for_writing=not opts.dry_run)
    report = new_report(opts, paths, con.timings)
    if paths.build:
        con.stage("features", lambda: stages.build_database(paths, opts), lambda s: s, long=True)
        report["database_created"] = True
    cals = con.stage("calibrate", lambda: stages.calibrate_database(paths.database, opts),
                     lambda res: [c.line() + (f" ({camera_groups.describe(ids)}, identical as stored: one lens)"
                                              if len(ids) > 1 else "") for ids, c in res.unique()])
    decisions = stages.decide(cals, opts)
    if cals.groups:
        report["camera_groups"] = {str(r): ids for r, ids in cals.groups.items()}
    for cid in sorted(decisions):
        cc = cals.get(cid)
        lens = cals.members(cid)
        # a lens of several cameras: its calibration once, at its smallest camera id (a report of 500 copies of
        # one calibration helps nobody)
        summary = (cc.summary() if min(lens) == cid else {"same_as_camera": min(lens)}) if cc is not None else None
        report["cameras"][str(cid)] = {"calibration": summary, "decision": decisions[cid].summary()}
        if len(lens) > 1:
            report["cameras"][str(cid)]["calibrated_with"] = lens
        if cc is None:
            report["cameras"][str(cid)]["not_calibrated"] = cals.left_out[cid]
    _warn_calibrations(con, cals, decisions)
    untrusted = [cid for cid, cc in cals.items() if not cc.trusted]
    if opts.strict and cals.left_out:
        cid = min(cals.left_out)
        raise ScrewcalError(f"camera {cid}: not calibrated ({cals.left_out[cid]}); --strict: database untouched")
    if opts.strict and untrusted:
        cc = cals[untrusted[0]]
        raise ScrewcalError(f"camera {cc.camera_id}: calibration not trusted ({'; '.join(cc.trust_reasons)}); "
                            "--strict: database untouched")
    if opts.dry_run:
        con.say("[calibrate] dry run: nothing written")
        report["total_time_s"] = time.perf_counter() - t_start
        return report
    backup = con.stage("write", lambda: stages.write_back(paths.database, decisions),
                       lambda b: (f"{sum(d.write for d in decisions.values())} camera(s) written, backup {b}"
                                  if b else "database unchanged"))
    report["database_backup"] = str(backup) if backup else None
    paths.output.mkdir(parents=True, exist_ok=True)
    describe = lambda ps: ", ".join(str(p) for p in ps)  # noqa: E731
    mapping = stages.maps(opts)  # the dry run has returned above
    figure, draw = None, opts.figure
    if draw and not zlib_order.zlib_usable():
        con.warn("calibration.png not drawn: pycolmap was imported before colmap_screwcal, and the zlib it loads "
                 "would abort this process at the first PNG (import colmap_screwcal first)", always=True)
        report["figures"] = []
        report["figures_skipped"] = "pycolmap imported before colmap_screwcal: zlib unusable in this process"
        draw = False
    if draw and mapping:  # drawn while the mapper runs (it releases the GIL): ~1 s off the pipeline
        figure = con.background("figure", lambda: _figures(cals, paths.output))
    elif draw:
        report["figures"] = con.stage("figure", lambda: _figures(cals, paths.output), describe)
    if mapping:
        try:
            _map(con, paths, cals, decisions, opts, report)
        except BaseException:
            if figure is not None:
                figure.finish()  # no half-written calibration.png behind the mapping's error
            raise
    if figure is not None:
        report["figures"] = figure.join(describe)
    report["total_time_s"] = time.perf_counter() - t_start
    rpath = write_report(report, paths.output / "report.json")
    con.say(f"[report] {rpath}  total {report['total_time_s']:.1f} s")
    report["report"] = str(rpath)
    return report


def _figures(cals: "stages.Calibrations", output: Path) -> list[str]:
    from .figures import plot_calibration

    paths = []
    for i, (_, cc) in enumerate(cals.unique()):
        name = "calibration.png" if i == 0 else f"calibration_camera{cc.camera_id}.png"
        paths.append(str(plot_calibration(cc.calibration, cc.fundamentals, cc.image_size, output / name)))
    return paths


# ----------------------------------------------------------------------------------------------------
# demo


def run_demo(
    output: str | Path = Path("screwcal-demo"),
    *,
    image_size: tuple[int, int] = (1024, 768),
    n_views: int = 10,
    max_num_features: int = 4000,
    refine: str = "auto",
    verbosity: int = 1,
    seed: int = 0,
) -> dict:
    """Render the embedded scene (three textured walls at right angles) into ``output/images`` and run the whole
    chain on it (features → calibration → incremental mapping → PLY); compare K with the truth and measure the
    angles between the RANSAC-fitted wall planes of the PLY (90° when metric).

    Returns:
        The report, with ``report["demo"]`` = {"K_true", "K_estimated", "K_after_mapping", "K_error",
        "plane_angles_deg", …}. The ground truth is written to ``output/ground_truth.json`` (beside the
        images folder, not in it).
    """
    from .demo_scene import fit_planes, load_point_cloud, plane_angles, render_demo

    output = Path(output)
    stages._check_output_dir(output)
    img_dir, db_path, gt_path = output / "images", output / "database.db", output / "ground_truth.json"
    if db_path.exists():
        if not gt_path.is_file():
            raise ScrewcalError(f"{db_path} exists and {output} is not a previous demo output: choose another --output")
        for p in (db_path, Path(str(db_path) + database_write.BACKUP_SUFFIX)):
            p.unlink(missing_ok=True)
    if img_dir.is_dir():
        shutil.rmtree(img_dir)
    con = Console(verbosity)
    scene = con.stage("render", lambda: render_demo(img_dir, n_views=n_views, image_size=tuple(image_size),
                                                    seed=seed, ground_truth_path=gt_path),
                      lambda s: f"{s.n_views} views {image_size[0]}x{image_size[1]} -> {img_dir}")
    report = run(PipelineOptions(database=db_path, images=img_dir, output=output, refine=refine, seed=seed,
                                 max_num_features=max_num_features, verbosity=verbosity), console=con)
    K_true = np.asarray(scene.K, float)
    cam = report["cameras"][next(iter(report["cameras"]))]
    K_est = np.asarray(cam["calibration"]["K"], float)
    K_map = np.asarray(cam.get("K_after_mapping", K_est), float)
    names = (("fx", 0, 0), ("fy", 1, 1), ("cx", 0, 2), ("cy", 1, 2))
    err = {n: {"true": K_true[i, j], "estimated": K_est[i, j], "after_mapping": K_map[i, j],
               "error_percent": 100 * (K_est[i, j] - K_true[i, j]) / K_true[i, j],
               "error_percent_after_mapping": 100 * (K_map[i, j] - K_true[i, j]) / K_true[i, j]} for n, i, j in names}
    for n, e in err.items():
        con.say(f"[demo] {n}: true {e['true']:.2f}  estimated {e['estimated']:.2f} ({e['error_percent']:+.2f}%)  "
                f"after mapping {e['after_mapping']:.2f} ({e['error_percent_after_mapping']:+.2f}%)")
    pts, cols = con.stage("planes", lambda: load_point_cloud(report["ply"]), lambda _: "PLY read")
    angles = plane_angles(fit_planes(pts, cols, n_planes=3, seed=seed))
    con.say(f"[demo] angles between the fitted wall planes: {', '.join(f'{a:.2f}°' for a in angles)} "
            "(90° when metric)")
    report["demo"] = {"K_true": K_true.tolist(), "K_estimated": K_est.tolist(), "K_after_mapping": K_map.tolist(),
                      "K_error": err, "plane_angles_deg": [float(a) for a in angles],
                      "n_views": n_views, "image_size": list(image_size)}
    write_report(report, output / "report.json")
    return report
