"""§4 of the paper: voting and zoom over the sketched manifolds, then the linearisation (hyperplane intersection).

1. Sketching M_i: uniform draws K ∈ V are *retracted* onto M_i (colmap_screwcal.retraction): the images are
   manifold points spread over the part of M_i inside V (NOTES.md), half of them drawn near the manifold's own
   samples of the previous level (local sketching).
2. Voting (§4 steps 2–4): V is cut into ``bins``⁵ voxels; every manifold votes once per voxel it reaches; the
   voxel reached by the most distinct manifolds wins.
3. Zoom (§4 step 5): a volume half the size is centred on the winner's votes; repeat while the winner keeps
   most manifolds and until V is small (§4 step 6).
4. Linearisation (§4, after the algorithm): inside the final V each manifold is fitted by a 3-D affine
   subspace (PCA of its samples); the hyperplanes are intersected by linear least squares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import screw_transform as st
from .calibration_options import CalibrationOptions
from .errors import ScrewcalError
from .kspace import K_of_v, v_of_K
from .priors import SearchSpace
from .retraction import conic_frame, retract, select_parts

__all__ = ["ZoomLevel", "Voting", "Start", "voting_subset", "samples_per_level", "vote_and_zoom", "initial_estimate"]

#: Dimension of each screw-transform manifold in the 5-D K-space (§3: the screw parameters κ, θ, γ).
MANIFOLD_DIM = 3
_TINY = 1e-300  # a guard against division by zero, not a tuned constant


@dataclass
class ZoomLevel:
    """The samples of one level where the manifolds met."""

    vp: np.ndarray  # (mv, n, 5) retracted samples in v
    inside: np.ndarray  # (mv, n) bool: valid and inside the level's volume
    count: int  # manifolds in the winning voxel
    centre: np.ndarray  # (5,) centre of the level's volume
    half: np.ndarray  # (5,) half-widths of the level's volume


@dataclass
class Voting:
    """The record of the voting and zoom."""

    vote_idx: np.ndarray  # (mv,) indices of the voting pairs
    n_samples: int  # draws per manifold per level (level 0: × first_level_oversampling)
    levels: list[dict] = field(default_factory=list)  # per level: level, half_width, winner_votes, manifolds
    centres: list[np.ndarray] = field(default_factory=list)  # (5,) centre of each level's volume
    last: ZoomLevel | None = None  # the last level where the manifolds met in one voxel (None: never)


@dataclass
class Start:
    """The start of the refinement."""

    v: np.ndarray  # (5,) coordinates
    no_votes: bool  # no manifold reached the search volume (v is the fallback guess)
    hyperplane_manifolds: list[int]  # the manifolds the hyperplane intersection used
    flatness: np.ndarray  # their residual thickness relative to their extent


def voting_subset(m: int, k: int, pairs, rng: np.random.Generator) -> np.ndarray:
    """Indices of at most k pairs for the voting (§4 needs no more than a few dozen manifolds).

    Random, and with ``pairs`` (m, 2) image indices spread so that every image takes part as evenly as
    possible (greedy: the least-used images first).
    """
    if pairs is not None:
        P = np.asarray(pairs)
        if P.shape != (m, 2):
            raise ScrewcalError(f"pairs must give two image indices for each of the {m} fundamental matrices")
    if m <= k:
        return np.arange(m)
    order = rng.permutation(m)
    if pairs is None:
        return np.sort(order[:k])
    images, idx = np.unique(P, return_inverse=True)
    idx = idx.reshape(m, 2)
    use = np.zeros(len(images))
    chosen = np.zeros(m, bool)
    for _ in range(k):
        load = np.where(chosen[order], np.inf, use[idx[order, 0]] + use[idx[order, 1]])
        j = order[int(np.argmin(load))]
        chosen[j] = True
        use[idx[j]] += 1
    return np.flatnonzero(chosen)


def samples_per_level(options: CalibrationOptions, n_voting: int) -> int:
    """Draws per manifold per level."""
    if options.samples_per_level:
        return options.samples_per_level
    return int(np.clip(options.sample_budget // max(n_voting, 1), options.min_samples_per_level,
                       options.max_samples_per_level))


def _draw_samples(rng, centre, half, prev, m, n, options: CalibrationOptions):
    """Draws in the volume centre ± half, (m, n, 5): for each manifold, ``local_fraction`` of them near that
    manifold's own samples of the previous level that lie in it, the rest uniform in the volume (local
    sketching: from close to a manifold the retraction lands close by, from far away it scatters)."""
    uniform = centre + rng.uniform(-1, 1, size=(m, n, 5)) * half
    if prev is None:
        return uniform
    vp, ok = prev
    inside = ok & np.all(np.abs(vp - centre) <= half, axis=-1)  # (m, n_prev)
    counts = inside.sum(axis=1)
    n_local = int(n * options.local_fraction)
    # choose n_local seeds per manifold among its inside samples (with replacement), vectorised
    r = rng.random((m, n_local))
    cum = np.cumsum(inside, axis=1)
    pick = np.minimum((r * counts[:, None]).astype(np.int64), np.maximum(counts[:, None] - 1, 0))
    idx = np.array([np.searchsorted(cum[i], pick[i], side="right") for i in range(m)])
    idx = np.minimum(idx, vp.shape[1] - 1)
    seeds = np.take_along_axis(vp, idx[..., None], axis=1)
    jitter = options.local_jitter
    local = seeds + rng.uniform(-jitter, jitter, size=seeds.shape) * half
    local = np.clip(local, centre - half, centre + half)
    has = (counts > 0)[:, None, None]
    out = uniform.copy()
    out[:, :n_local] = np.where(has & np.isfinite(local), local, uniform[:, :n_local])
    return out


def _vote(vp: np.ndarray, ok: np.ndarray, lo: np.ndarray, hi: np.ndarray, free: np.ndarray, bins: int):
    """Count distinct manifolds per voxel of the box [lo, hi] over the free dimensions (§4 steps 2–4).

    Returns (in_win (mv, n) bool or None when no sample is inside, winner's votes, inside (mv, n) bool).
    """
    m = vp.shape[0]
    inside = ok & np.all((vp[..., free] >= lo[free]) & (vp[..., free] < hi[free]), axis=-1)
    rel = np.nan_to_num((vp[..., free] - lo[free]) / (hi[free] - lo[free]), nan=-1.0, posinf=-1.0, neginf=-1.0)
    idx = np.floor(rel * bins).astype(np.int64)
    idx = np.clip(idx, 0, bins - 1)
    key = np.ravel_multi_index(tuple(np.moveaxis(idx, -1, 0)), (bins,) * int(free.sum()))
    manifold = np.broadcast_to(np.arange(m)[:, None], key.shape)
    k, mf = key[inside], manifold[inside]
    if k.size == 0:
        return None, 0, inside
    uniq = np.unique(k * m + mf)
    voxel_keys, counts = np.unique(uniq // m, return_counts=True)
    best = np.argmax(counts)
    win_key = voxel_keys[best]
    in_win = inside & (key == win_key)
    return in_win, int(counts[best]), inside


@dataclass(frozen=True)
class _Voters:
    """The voting pairs, batch shape (mv, 1) against (mv, n) draws."""

    parts: st.FundamentalParts
    conic: tuple  # conic_frame(parts)
    theta: np.ndarray  # (mv, 1) known rotation angles, NaN where unknown


def _sketch(voters: _Voters, centre, half, prev, n, space: SearchSpace, options: CalibrationOptions, rng):
    """Sketch the voting manifolds in the volume centre ± half (§4 step 1, by retraction).

    Returns (vp (mv, n, 5) retracted samples in v, ok (mv, n) bool: valid, finite and on the fixed coordinates).
    """
    free, fixed = space.free, space.fixed_value
    v_s = _draw_samples(rng, centre, half, prev, voters.parts.F.shape[0], n, options)
    v_s[..., ~free] = fixed[~free]
    Kp, ok, _, _, _ = retract(voters.parts, K_of_v(v_s), theta_known=voters.theta, conic=voters.conic,
                              min_theta=options.min_rotation_angle)
    vp = v_of_K(Kp)
    tol = np.where(free, np.inf, np.maximum(half[free].mean() / options.bins, options.fixed_tolerance_floor))
    ok &= np.all(np.abs(vp - fixed) <= tol, axis=-1) | np.all(free)
    ok &= np.isfinite(vp).all(axis=-1)
    return vp, ok


def _small_enough(half: np.ndarray, options: CalibrationOptions) -> bool:
    """§4 step 6: the volume is small enough in the principal point and the focal length."""
    return bool(np.all(half[3:5] < options.stop_half_width_principal_point)
                and half[0] < options.stop_half_width_log_focal)


def vote_and_zoom(parts: st.FundamentalParts, space: SearchSpace, vote_idx: np.ndarray, options: CalibrationOptions,
                  rng: np.random.Generator, max_levels: int) -> Voting:
    """Voting and zoom (§4 steps 1–6) over the manifolds of the pairs ``vote_idx``.

    Args:
        parts: the decomposed normalised F's of all pairs, batch shape (m,).
        space: the search space of the priors.
        vote_idx: (mv,) indices of the voting pairs.
        options: the tuned constants.
        rng: the seeded generator of the draws.
        max_levels: most levels (0: no voting, e.g. with a start K).
    Returns:
        Voting.
    """
    mv = len(vote_idx)
    vparts = select_parts(parts, vote_idx, add_axis=True)
    voters = _Voters(parts=vparts, conic=conic_frame(vparts), theta=space.theta_known[vote_idx][:, None])
    voting = Voting(vote_idx=vote_idx, n_samples=samples_per_level(options, mv))
    free, fixed = space.free, space.fixed_value
    lo, hi = space.lower, space.upper
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    prev = None
    for level in range(max_levels):
        n = voting.n_samples * (options.first_level_oversampling if level == 0 else 1)
        vp, ok = _sketch(voters, centre, half, prev, n, space, options, rng)
        in_win, count, inside = _vote(vp, ok, centre - half, centre + half, free, options.bins)
        voting.levels.append({"level": level, "half_width": half.tolist(), "winner_votes": count, "manifolds": mv})
        voting.centres.append(centre.copy())
        if in_win is None:
            break
        if voting.last is not None and count < max(options.zoom_min_votes, options.zoom_min_vote_fraction * mv):
            break  # the manifolds no longer meet in one voxel at this resolution: noise floor reached
        voting.last = ZoomLevel(vp=vp, inside=inside, count=count, centre=centre.copy(), half=half.copy())
        prev = (vp, ok)
        centre = np.where(free, vp[in_win].mean(axis=0), fixed)
        half = half * options.zoom_factor
        if _small_enough(half, options):
            break
    return voting


def _hyperplane_intersection(vp, inside, free, scale, min_per_dim: int):
    """§4 linearisation: fit each manifold's samples in the final volume by a 3-D affine subspace (PCA) and
    intersect the hyperplanes by linear least squares.

    Args:
        vp: (mv, n, 5) samples; inside: (mv, n) bool; free: (5,) bool; scale: (5,) units of the fit;
        min_per_dim: a manifold needs this many samples per free dimension.
    Returns:
        (v (5,) or None, manifolds used, flatness (k,)).
    """
    nf = int(free.sum())
    codim = max(nf - MANIFOLD_DIM, 1)
    rows, rhs, flat, used = [], [], [], []
    for i in range(vp.shape[0]):
        pts = vp[i][inside[i]][:, free] / scale[free]
        if len(pts) < min_per_dim * nf:
            continue
        c = pts.mean(axis=0)
        _, s, Vt = np.linalg.svd(pts - c, full_matrices=False)
        N = Vt[nf - codim:]
        rows.append(N)
        rhs.append(N @ c)
        flat.append(s[nf - codim:].max() / max(s[0], _TINY))
        used.append(i)
    if len(used) * codim < nf:
        return None, used, np.array(flat)
    A, b = np.concatenate(rows), np.concatenate(rhs)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    v = np.zeros(vp.shape[-1])
    v[free] = x * scale[free]
    return v, used, np.array(flat)


def initial_estimate(voting: Voting, space: SearchSpace, T: np.ndarray, start_K, options: CalibrationOptions) -> Start:
    """The refinement's start: ``start_K`` (pixels) if given; else the hyperplane intersection in the last volume
    where the manifolds met (its winner's centre if the intersection fails or lands far away); else, when no
    manifold reached the volume, the fallback guess fx = fy = ``fallback_focal`` × max(w, h) at the centre.

    Args:
        voting: the voting record; space: the search space; T: (3, 3) normalised → pixels;
        start_K: (3, 3) K in pixels or None; options: the tuned constants.
    Returns:
        Start.
    """
    free, fixed = space.free, space.fixed_value
    if start_K is not None:
        Ks = np.asarray(start_K, float)
        if Ks.shape != (3, 3):
            raise ScrewcalError("start_K must be a finite upper-triangular K with positive focal lengths")
        Ks = np.linalg.inv(T) @ Ks
        v = np.where(free, v_of_K(Ks / Ks[2, 2]), fixed)
        if not np.all(np.isfinite(v)):
            raise ScrewcalError("start_K must be a finite upper-triangular K with positive focal lengths")
        return Start(v=v, no_votes=False, hyperplane_manifolds=[], flatness=np.zeros(0))
    last = voting.last
    if last is None:
        # e.g. pure turntable motion (γ = 0 for every pair) leaves the scale of h3 undetermined
        v = np.where(free, np.array([np.log(options.fallback_focal), 0, 0, 0, 0]), fixed)
        return Start(v=v, no_votes=True, hyperplane_manifolds=[], flatness=np.zeros(0))
    scale = np.where(free, last.half, 1.0)
    v, used, flatness = _hyperplane_intersection(last.vp, last.inside, free, scale,
                                                 options.hyperplane_min_samples_per_dimension)
    if v is None or not np.all(np.isfinite(v)) or np.any(
            np.abs(v - last.centre)[free] > options.hyperplane_max_offset * last.half[free]):
        v = last.centre.copy()
    v[~free] = fixed[~free]
    return Start(v=v, no_votes=False, hyperplane_manifolds=used, flatness=flatness)

