"""The robust epipolar cost of a reconstruction over its database's verified matches: a model-comparison
measure, kept for research and diagnostics (scripts/diagnostics.py epipolar-cost), NOT used by the pipeline.

Where two mappers (the incremental and the global one) register the same images, one could keep the model
whose relative poses and cameras explain the database's verified inlier matches better (:func:`epipolar_cost`
over the pairs both registered)::

    C = Σ_pairs Σ_matches τ² log(1 + d² / τ²),     d² = f² (x̂₂ᵀ E x̂₁)² / (|(E x̂₁)₁,₂|² + |(Eᵀ x̂₂)₁,₂|²),

with x̂ = cam_from_img(x) (the model's camera, distortion undone), E = [t]ₓ R of the model's relative pose
and f the camera's mean focal length (Sampson's first-order distance, in pixels), τ = 1 px (Cauchy loss).
It does not depend on the triangulated points, which each mapper filters differently.

Measured, and why the pipeline does not use it (docs/diagnostics.md; docs/policy_bench.md): on kitti-seq1 the
lower cost went with the lower centre error in every seed (the global mapper's), but on the synthetic street
the global mapper's model after the pipeline's fusion had the LOWEST cost of all twelve runs (0.12 % below the
incremental models) and 1.4× their rotation error, 1.25× their centre error; the pipeline run with this
tie-break (on the mappers' models before the fusion) gave the street 1.14× / 1.39× COLMAP's best mode (the
incremental-first policy: 0.91× / 0.99×).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import pycolmap

from ..colmap_io import _open_private_copy
from ..errors import ScrewcalError

__all__ = ["EpipolarCost", "read_verified_matches", "epipolar_cost"]

#: Pairs with fewer verified inlier matches are left out of the cost (COLMAP's own min_num_inliers is 15).
MIN_MATCHES = 15
#: Scale τ of the Cauchy loss, in pixels.
TAU_PX = 1.0


@dataclass
class EpipolarCost:
    """The robust epipolar cost of one reconstruction (see the module docstring).

    cost: Σ τ² log(1 + d²/τ²) in px²; num_matches / num_pairs: what it sums over; tau_px: τ.
    """

    cost: float
    num_matches: int
    num_pairs: int
    tau_px: float = TAU_PX

    def summary(self) -> dict:
        """JSON-friendly dict of the fields."""
        return {"cost_px2": self.cost, "num_matches": self.num_matches, "num_pairs": self.num_pairs,
                "tau_px": self.tau_px, "per_match_px2": self.cost / max(1, self.num_matches)}


def read_verified_matches(database: str | Path, min_matches: int = MIN_MATCHES
                          ) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """Every verified pair's inlier matches as keypoint pixels, read from a private copy of the database.

    Returns:
        (image name 1, image name 2) -> (x1, x2), each (n, 2) float64 keypoint pixels as stored; pairs with
        fewer than ``min_matches`` inlier matches are left out.
    """
    path = Path(database)
    if not path.is_file():
        raise ScrewcalError(f"database not found: {path}")
    out: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    with _open_private_copy(path) as db:
        try:
            names = {int(im.image_id): str(im.name) for im in db.read_all_images()}
            pair_ids, geometries = db.read_two_view_geometries()
        except Exception as exc:  # noqa: BLE001 - pycolmap raises several types
            raise ScrewcalError(f"not a readable COLMAP database: {path} ({' '.join(str(exc).split())})") from None
        keypoints: dict[int, np.ndarray] = {}
        for pid, g in zip(pair_ids, geometries):
            m = np.asarray(g.inlier_matches).reshape(-1, 2).astype(np.int64)
            if len(m) < min_matches:
                continue
            a, b = (int(v) for v in pycolmap.pair_id_to_image_pair(int(pid)))
            if a not in names or b not in names:
                continue
            for i in (a, b):
                if i not in keypoints:
                    keypoints[i] = np.asarray(db.read_keypoints(i), dtype=float)[:, :2]
            if m.min() < 0 or m[:, 0].max() >= len(keypoints[a]) or m[:, 1].max() >= len(keypoints[b]):
                raise ScrewcalError(f"database {path}: inlier matches of ({a}, {b}) index missing keypoints")
            out[(names[a], names[b])] = (keypoints[a][m[:, 0]], keypoints[b][m[:, 1]])
    return out


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def _cam_from_world(image: "pycolmap.Image") -> "pycolmap.Rigid3d":
    pose = image.cam_from_world  # a method in pycolmap 4.x (a property in 3.x)
    return pose() if callable(pose) else pose


def _posed_images(rec: "pycolmap.Reconstruction") -> dict[str, "pycolmap.Image"]:
    return {im.name: im for im in rec.images.values() if im.has_pose}


def epipolar_cost(rec: "pycolmap.Reconstruction",
                  matches: Mapping[tuple[str, str], tuple[np.ndarray, np.ndarray]],
                  images: set[str] | None = None, tau_px: float = TAU_PX) -> EpipolarCost:
    """The robust epipolar cost of ``rec`` over the verified matches of pairs whose images it registered.

    Args:
        rec: a reconstruction of the database the matches come from.
        matches: :func:`read_verified_matches`.
        images: only pairs of these image names (e.g. those every compared model registered); None: all.
        tau_px: the Cauchy scale τ.
    Returns:
        :class:`EpipolarCost`.
    """
    if not (np.isfinite(tau_px) and tau_px > 0):
        raise ScrewcalError(f"tau_px must be a positive number, got {tau_px!r}")
    posed = _posed_images(rec)
    total, n, npairs = 0.0, 0, 0
    for (na, nb), (x1, x2) in matches.items():
        if na not in posed or nb not in posed or (images is not None and not (na in images and nb in images)):
            continue
        ia, ib = posed[na], posed[nb]
        ca, cb = rec.cameras[ia.camera_id], rec.cameras[ib.camera_id]
        rel = _cam_from_world(ib) * _cam_from_world(ia).inverse()
        E = _skew(np.asarray(rel.translation, float)) @ np.asarray(rel.rotation.matrix(), float)
        u1 = np.c_[np.asarray(ca.cam_from_img(x1), float), np.ones(len(x1))]
        u2 = np.c_[np.asarray(cb.cam_from_img(x2), float), np.ones(len(x2))]
        ok = np.all(np.isfinite(u1), axis=1) & np.all(np.isfinite(u2), axis=1)
        u1, u2 = u1[ok], u2[ok]
        Eu1, Etu2 = u1 @ E.T, u2 @ E
        g = np.sum(u2 * Eu1, axis=1)
        fa, fb = float(ca.mean_focal_length()), float(cb.mean_focal_length())
        den = (Eu1[:, 0] ** 2 + Eu1[:, 1] ** 2) / fb ** 2 + (Etu2[:, 0] ** 2 + Etu2[:, 1] ** 2) / fa ** 2
        d2 = g * g / np.maximum(den, 1e-300)
        total += float(np.sum(tau_px ** 2 * np.log1p(d2 / tau_px ** 2)))
        n += int(len(d2))
        npairs += 1
    return EpipolarCost(total, n, npairs, float(tau_px))
