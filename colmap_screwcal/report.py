"""``report.json``: what the pipeline did, per camera, with versions and stage timings."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

__all__ = ["versions", "new_report", "add_mapping", "write_report", "jsonable"]


def versions() -> dict:
    """Versions of the package and of what it ran with."""
    from . import __version__

    import scipy

    return {"colmap_screwcal": __version__, "pycolmap": pycolmap.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "python": platform.python_version()}


def new_report(opts, paths, timings: dict) -> dict[str, Any]:
    """The report's header: inputs, settings, versions; ``cameras`` filled by the stages."""
    return {"database": str(paths.database), "images": str(paths.images) if paths.images else None,
            "output": str(paths.output), "mapper": opts.mapper, "refine": opts.refine,
            "camera_model": opts.camera_model, "weights": opts.calibration.weights, "dry_run": opts.dry_run,
            "seed": opts.seed, "max_pairs": opts.max_pairs, "versions": versions(), "cameras": {},
            "timings": timings}


def add_mapping(report: dict, rec: "pycolmap.Reconstruction", calibrations: dict, fusion_info: dict | None,
                left_out: dict | None = None, mapped_as: dict | None = None, starts: dict | None = None) -> None:
    """Per camera (calibrated, or ``left_out`` to COLMAP): K before mapping (the calibration's), the camera the
    mapping started from (``starts``: {camera id: {"model", "params"}}, stages.map_database; for an untrusted
    camera COLMAP's or the view graph's, not the calibration's), K after mapping, registered images, the fusion;
    and the model's summary. ``mapped_as``: {camera id: the camera of the model its images refer to} for the
    cameras of a lens mapped as one camera (their entries get that camera's K and its fusion)."""
    from . import mapping

    mapped_as = mapped_as or {}
    summ = mapping.reconstruction_summary(rec)
    for cid in [*calibrations, *(left_out or {})]:  # disjoint: a left-out camera has no calibration
        cc = calibrations.get(cid)
        entry = report["cameras"][str(cid)]
        model_cid = mapped_as.get(cid, cid)
        if cc is not None:
            entry["K_before_mapping"] = cc.K.tolist()
            entry["num_images"] = len(cc.camera.image_ids)
        if model_cid != cid:
            entry["mapped_as_camera"] = model_cid
        if starts and model_cid in starts:
            entry["mapping_start_camera"] = starts[model_cid]
        entry["registered_images"] = sum(1 for im in rec.images.values()
                                         if int(im.camera_id) == model_cid and im.has_pose)
        if model_cid in rec.cameras:
            cam = rec.cameras[model_cid]
            entry["K_after_mapping"] = mapping.camera_K(cam).tolist()
            entry["model_after_mapping"] = cam.model.name
            entry["params_after_mapping"] = [float(v) for v in cam.params]
        if fusion_info is not None and model_cid in fusion_info:
            entry["fusion"] = fusion_info[model_cid] if model_cid == cid else {"same_as_camera": model_cid}
    report["reconstruction"] = {k: v for k, v in summ.items() if k != "cameras"}
    report["registered_images"] = summ["num_registered_images"]
    report["mean_reprojection_error"] = summ["mean_reprojection_error"]


def jsonable(obj):
    """Plain JSON types of numpy arrays and scalars, paths, tuples."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_report(report: dict, path: Path) -> Path:
    """Atomically write the report as JSON."""
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(jsonable(report), indent=2))
    os.replace(tmp, path)
    return path
