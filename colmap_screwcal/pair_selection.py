"""Which verified pairs of a camera to use: a capped, well-spread, well-connected subset.

Why: re-estimating one pair's F costs a few milliseconds and a camera with n images has up to n(n-1)/2
verified pairs (300 images: 44 850 pairs, minutes before mapping starts), while the calibration needs far
fewer: its voting uses at most 24 pairs and its refinement gains little past a few hundred (measured in
docs/scale_bench.md).  The selection runs on what the database stores for free (image ids, inlier counts and
the stored F's), BEFORE any F is re-estimated, so that only the selected pairs are re-estimated.

The algorithm (:func:`select_pairs`), greedy and deterministic:

1. Candidates are ranked by their information on K (:func:`pair_information`: inliers × rotation content²;
   without it, by inlier count), descending (ties: the order given).
2. Each step adds the not-yet-selected candidate with the lexicographically largest key

   ``(coverage, connection, quality quartile, -load, inliers)``

   * coverage: how many of its two images are still in fewer than ``min_pairs_per_image`` selected
     pairs (2, 1 or 0) — every image first gets k pairs, and a pair of two uncovered images covers two;
   * connection: 1 when it joins two different connected components of the selected view graph (component
     labels) — the selection grows towards one connected view graph, a spanning forest of strong pairs;
   * quality quartile: which quarter of the candidates' information it falls in (0–3, by value) — a
     strong pair beats a weak one whatever the load, so the spreading below happens among the strong pairs;
   * load: the number of selected pairs its two images already take part in — once every image is
     covered and the graph connected, the remaining budget goes to the least-used images, so the pairs
     spread evenly over the view graph instead of piling onto a few strongly matched images;
   * information: among equals, the pair with the most information (by inlier count alone: the
     best-determined F).

3. It stops at ``max_pairs`` pairs or when the candidates run out.

With ``max_pairs`` ≥ the number of candidates (or 0 / None) every candidate is selected.  When the cap is
smaller than what full coverage needs (k·n/2 pairs for n images) the coverage stays partial but still
spread: the greedy covers two new images per pair while it can.  ``preselected`` pairs (e.g. those whose
F re-estimated fine in an earlier round) count first, so that pairs whose F failed can be replaced by
calling the function again without them.

The cost is O(max_pairs · m) vectorised over the m candidates (a few milliseconds for m = 45 000).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import ScrewcalError
from .fundamental import rotation_content

__all__ = ["DEFAULT_MAX_PAIRS", "DEFAULT_MIN_PAIRS_PER_IMAGE", "pair_information", "rotation_contents", "select_pairs"]

#: Default cap of pairs per camera, chosen by measurement (docs/scale_bench.md, 300 images, 3 seeds: the
#: median K error 2.97× that of all 44 600 pairs with 200, for ~2 s less than 400, ≈ 6 % of COLMAP's incremental
#: mapping of the same database; docs/cap_seeds.md, 9 seeds: 400 pairs give 1.00× the error of all pairs at the
#: median, 800 pairs 0.63×).
DEFAULT_MAX_PAIRS = 400
#: Default number of selected pairs every image should take part in (when the cap allows it).
DEFAULT_MIN_PAIRS_PER_IMAGE = 3


def rotation_contents(fundamentals: Sequence[np.ndarray | None], image_size: tuple[int, int]) -> np.ndarray:
    """Each pair's :func:`fundamental.rotation_content` (from its F alone, no K); NaN where there is no F.

    Args:
        fundamentals: m F's (3, 3) in pixels, or None; image_size: (w, h).
    Returns:
        (m,) contents in [0, 1].
    """
    out = np.full(len(fundamentals), np.nan)
    have = [k for k, F in enumerate(fundamentals) if F is not None]
    if have:
        out[have] = rotation_content(np.stack([np.asarray(fundamentals[k], float) for k in have]), image_size)
    return out


def pair_information(rotations: Sequence[float] | np.ndarray, num_inliers: Sequence[int] | np.ndarray) -> np.ndarray:
    """What each pair of one camera can tell about K, from what a database stores (nothing estimated).

    To first order the information of a pair's F on K grows with the square of its rotation and with its
    number of matches: a pure translation's F says nothing of K (a critical motion), and in a street drive the
    best-matched pairs are the near-pure translations (inlier count and rotation angle correlate at −0.75 on
    the synthetic street). Hence inliers × rotation content² (bounded: it saturates for large rotations as the
    information does; measured, the unbounded first-order angle in its place gave a median 0.88× the error of all
    pairs on the 300-image databases, one seed 12.8×, against 0.59×). A pair without one (NaN: no stored F, e.g. a
    plane-dominated pair re-estimated from its raw matches) gets the median of the others.

    Args:
        rotations: m rotation contents (:func:`rotation_contents`); num_inliers: m counts.
    Returns:
        (m,) non-negative information measures, for :func:`select_pairs`' ``information``.
    """
    q = np.asarray(num_inliers, dtype=float).reshape(-1)
    rc = np.array(rotations, dtype=float).reshape(-1)
    if rc.shape != q.shape:
        raise ScrewcalError(f"num_inliers must have one entry per pair ({len(rc)}), got {len(q)}")
    finite = np.isfinite(rc)
    rc[~finite] = np.median(rc[finite]) if finite.any() else 1.0
    return np.maximum(q, 0.0) * rc ** 2


def select_pairs(
    image_pairs: Sequence[tuple[int, int]] | np.ndarray,
    num_inliers: Sequence[int] | np.ndarray,
    max_pairs: int | None = DEFAULT_MAX_PAIRS,
    *,
    min_pairs_per_image: int = DEFAULT_MIN_PAIRS_PER_IMAGE,
    preselected: Sequence[int] | np.ndarray = (),
    information: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """Indices (ascending) of the candidate pairs to use; see the module docstring for the algorithm.

    image_pairs: (m, 2) image ids of the candidates; num_inliers: m inlier counts; max_pairs: the cap
    (0 or None: all); min_pairs_per_image: the coverage k; preselected: indices of candidates already
    chosen (they count towards the cap, coverage and connectivity, and are part of the result);
    information: m non-negative measures of what each pair can tell about K, which the quality quartile and
    the last tie-break rank by instead of the inlier counts (None: the inlier counts).
    Pure: the same input gives the same output.
    """
    P = np.asarray(image_pairs, dtype=np.int64).reshape(-1, 2) if len(image_pairs) else np.zeros((0, 2), np.int64)
    m = len(P)
    q = np.asarray(num_inliers, dtype=float).reshape(-1)
    if q.shape != (m,):
        raise ScrewcalError(f"num_inliers must have one entry per pair ({m}), got {q.shape[0]}")
    if not np.all(np.isfinite(q)):
        raise ScrewcalError("num_inliers must be finite")
    if max_pairs is not None and (int(max_pairs) != max_pairs or max_pairs < 0):
        raise ScrewcalError(f"max_pairs must be a non-negative integer or None, got {max_pairs!r}")
    if min_pairs_per_image < 0:
        raise ScrewcalError(f"min_pairs_per_image must be non-negative, got {min_pairs_per_image!r}")
    if information is not None:
        q = np.asarray(information, dtype=float).reshape(-1)
        if q.shape != (m,):
            raise ScrewcalError(f"information must have one entry per pair ({m}), got {q.shape[0]}")
        if not np.all(np.isfinite(q)) or np.any(q < 0):
            raise ScrewcalError("information must be finite and non-negative")
    pre = np.unique(np.asarray(preselected, dtype=np.int64).reshape(-1))
    if len(pre) and (pre[0] < 0 or pre[-1] >= m):
        raise ScrewcalError(f"preselected indices must lie in [0, {m})")
    cap = m if not max_pairs else int(max_pairs)
    if m <= cap:
        return np.arange(m)
    if len(pre) >= cap:
        return pre

    images, idx = np.unique(P, return_inverse=True)
    idx = idx.reshape(m, 2)
    n = len(images)
    # quality rank: 0 = fewest inliers ... m-1 = most (stable: earlier candidates win ties)
    order = np.lexsort((-np.arange(m), q))
    rank = np.empty(m, np.int64)
    rank[order] = np.arange(m)

    qbin = np.searchsorted(np.quantile(q, [0.25, 0.5, 0.75]), q, side="right").astype(np.int64)  # 0..3

    degree = np.zeros(n, np.int64)
    component = np.arange(n)  # component label of each image (relabelled on union)
    chosen = np.zeros(m, bool)

    def take(j: int) -> None:
        chosen[j] = True
        a, b = idx[j]
        degree[a] += 1
        degree[b] += 1
        ca, cb = component[a], component[b]
        if ca != cb:
            component[component == max(ca, cb)] = min(ca, cb)

    for j in pre:
        take(int(j))
    k = int(min_pairs_per_image)
    max_load = 2 * cap + 1
    while chosen.sum() < cap:
        d0, d1 = degree[idx[:, 0]], degree[idx[:, 1]]
        coverage = (d0 < k).astype(np.int64) + (d1 < k)
        connect = (component[idx[:, 0]] != component[idx[:, 1]]).astype(np.int64)
        load = np.minimum(d0 + d1, max_load)
        key = ((((coverage * 2 + connect) * 4 + qbin) * (max_load + 1)) + (max_load - load)) * m + rank
        key[chosen] = -1
        j = int(np.argmax(key))
        if key[j] < 0:
            break
        take(j)
    return np.flatnonzero(chosen)
