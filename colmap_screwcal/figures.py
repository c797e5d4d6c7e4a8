"""A PNG that shows a calibration: manifold samples near the solution, the estimate with its uncertainty, votes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import ScrewcalError

__all__ = ["MAX_FIGURE_PAIRS", "figure_pair_sample", "plot_calibration"]

#: Default number of pairs whose manifolds the figure draws: the cost is ~10 ms a pair, so drawing every
#: pair of a large database (thousands) took longer than the calibration itself.
MAX_FIGURE_PAIRS = 24


def _ellipse(ax, mean, cov, nsig, **kw):
    from matplotlib.patches import Ellipse

    cov = np.asarray(cov, float)
    if not np.all(np.isfinite(cov)) or np.allclose(cov, 0):
        return
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0, None)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    ax.add_patch(Ellipse(mean, 2 * nsig * np.sqrt(vals[1]), 2 * nsig * np.sqrt(vals[0]), angle=angle,
                         fill=False, **kw))


def figure_pair_sample(cal, num_pairs: int, max_pairs: int | None = MAX_FIGURE_PAIRS, *, seed: int = 0) -> np.ndarray:
    """Indices (ascending) of at most ``max_pairs`` of the ``num_pairs`` pairs to draw (None or 0: all).

    The calibration's voting pairs (``cal.diagnostics["voting_pairs"]``) first, then up to a quarter of the
    sample from the rejected pairs (so that outliers stay visible), then a seeded random draw of the rest.
    Deterministic for a given calibration and seed.
    """
    if not max_pairs or num_pairs <= max_pairs:
        return np.arange(num_pairs)
    diag = cal.diagnostics if isinstance(getattr(cal, "diagnostics", None), dict) else {}
    chosen: list[int] = []
    seen: set[int] = set()

    def add(indices, limit):
        for i in indices:
            i = int(i)
            if len(chosen) >= limit:
                return
            if 0 <= i < num_pairs and i not in seen:
                seen.add(i)
                chosen.append(i)

    add(diag.get("voting_pairs", []), max_pairs)
    rejected = np.asarray(getattr(cal, "pairs_rejected", []), dtype=int).ravel()
    add(rejected[: max(1, max_pairs // 4)], max_pairs)
    add(np.random.default_rng(seed).permutation(num_pairs), max_pairs)
    return np.sort(np.asarray(chosen, dtype=int))


def plot_calibration(cal, fundamentals, image_size, path: str | os.PathLike, *, relative_half_width: float = 0.08,
                     n: int = 400, title: str | None = None, max_pairs: int | None = MAX_FIGURE_PAIRS,
                     seed: int = 0) -> Path:
    """Write a 3-panel PNG: manifold samples (sketch_manifolds) near cal.K projected on (fx, fy) and on (cx, cy),
    one colour per pair (rejected pairs grey), the estimate with its 1σ/3σ ellipses from ``cal.covariance``,
    and the winning voxel's votes per zoom level.  Returns the path.

    The cost is bounded: the manifolds of at most ``max_pairs`` pairs are drawn (:func:`figure_pair_sample`:
    the voting pairs first; None or 0: all), ``n`` samples each; the title says how many of how many."""
    # matplotlib's object API with its Agg canvas, no pyplot: no global state and no GUI backend, so the figure
    # can be drawn in a thread while the mapping runs (pipeline.run)
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .manifold_intersection import sketch_manifolds

    path = Path(path)
    Fs_all = np.asarray(fundamentals, float)
    K = np.asarray(cal.K, float)
    shown = figure_pair_sample(cal, len(Fs_all), max_pairs, seed=seed)
    Fs = Fs_all[shown]
    try:
        S = sketch_manifolds(Fs, image_size, K, relative_half_width=relative_half_width, n=n, seed=seed)
    except ScrewcalError:
        S = np.full((len(Fs), 0, 5), np.nan)
    rejected_all = set(int(i) for i in np.asarray(cal.pairs_rejected).ravel())
    rejected = {k for k, i in enumerate(shown) if int(i) in rejected_all}  # positions in the sample
    cov = np.asarray(cal.covariance, float)
    cmap = colormaps["tab20"]

    fig = Figure(figsize=(15, 4.8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    panels = ((axes[0], 0, 1, "fx [px]", "fy [px]", (K[0, 0], K[1, 1])),
              (axes[1], 3, 4, "cx [px]", "cy [px]", (K[0, 2], K[1, 2])))
    for ax, a, b, xl, yl, est in panels:
        for i in range(S.shape[0]):
            pts = S[i]
            pts = pts[np.isfinite(pts).all(axis=1)]
            if not len(pts):
                continue
            if i in rejected:
                ax.scatter(pts[:, a], pts[:, b], s=3, color="0.6", alpha=0.5, lw=0)
            else:
                ax.scatter(pts[:, a], pts[:, b], s=3, color=cmap(i % 20), alpha=0.35, lw=0)
        sub = cov[np.ix_([a, b], [a, b])]
        _ellipse(ax, est, sub, 1, color="k", lw=1.5, label="1σ")
        _ellipse(ax, est, sub, 3, color="k", lw=1, ls="--", label="3σ")
        ax.plot(*est, "k+", ms=14, mew=2, label="estimate")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    drawn = "" if len(shown) == len(Fs_all) else f"; {len(shown)} of {len(Fs_all)} drawn"
    axes[0].set_title(f"manifold samples near K ({len(Fs_all) - len(rejected_all)} pairs used, "
                      f"{len(rejected_all)} rejected{drawn})")
    axes[1].set_title(f"principal point (image {image_size[0]}×{image_size[1]})")
    votes = list(cal.diagnostics.get("votes", [])) if isinstance(cal.diagnostics, dict) else []
    ax = axes[2]
    if votes:
        ax.bar(np.arange(len(votes)), votes, color="tab:blue")
        levels = cal.diagnostics.get("levels") or []
        if levels and "manifolds" in levels[0]:
            ax.axhline(levels[0]["manifolds"], color="k", ls=":", label="voting manifolds")
            ax.legend(loc="lower left", fontsize=8)
    ax.set_xlabel("zoom level")
    ax.set_ylabel("manifolds in the winning voxel")
    ax.set_title(f"votes per zoom level (confidence {cal.confidence:.2f})")
    fig.suptitle(title or (f"fx={K[0, 0]:.1f}  fy={K[1, 1]:.1f}  cx={K[0, 2]:.1f}  cy={K[1, 2]:.1f}  "
                           f"skew={K[0, 1]:.2g}"))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path
