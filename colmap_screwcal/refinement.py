"""Beyond the paper: robust refinement of the §4 estimate, and the covariance of K.

The refinement is a robust nonlinear least squares on the Mendonça–Cipolla residual of every pair (the
retraction residual's scalar cousin: zero exactly on all manifolds), plus the priors' rows, started from the
intersection point and from the zoom centres (the cost has local minima when the F's are poor); outlier pairs
are those whose residual is far beyond the robust scale.  The covariance of K comes from the Jacobian at the
solution, scaled by the residual variance, and is carried to pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .calibration_options import CalibrationOptions
from .kspace import mc_residuals, pixel_jacobian
from .priors import SearchSpace

__all__ = ["Objective", "Refinement", "Uncertainty", "no_refinement", "robust_refinement", "uncertainty"]

_TINY = 1e-300  # a guard against division by zero, not a tuned constant


class Objective:
    """Residuals and Jacobian of the refinement over the free coordinates x of v.

    Args:
        F: (m, 3, 3) normalised fundamental matrices.
        sqrt_w: (m,) square roots of the pair weights (mean weight 1).
        space: the search space (free coordinates, fixed values, priors).
        options: the tuned constants.
    """

    def __init__(self, F: np.ndarray, sqrt_w: np.ndarray, space: SearchSpace, options: CalibrationOptions):
        self.F, self.sqrt_w, self.space, self.options = F, sqrt_w, space, options
        self.unit = 1.0  # the data residuals' robust scale: robust_refinement sets it before any prior row is used

    def data(self, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Weighted residuals (k,) of the pairs idx (k,)."""
        r, _ = mc_residuals(self.space.full_v(x), self.F[idx], jac=False)
        return r * self.sqrt_w[idx]

    def per_pair(self, x: np.ndarray) -> np.ndarray:
        """|residual| (m,) of every pair, unweighted."""
        return np.abs(self.data(x, np.arange(len(self.F)))) / np.maximum(self.sqrt_w, _TINY)

    def _prior_rows(self, v: np.ndarray) -> list[np.ndarray]:
        ctx = self.space.context
        return [p.residuals(v, ctx, self.unit) for p in self.space.priors]

    def residuals(self, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The data rows of the pairs idx, then the priors' rows, (k + rows,)."""
        return np.concatenate([self.data(x, idx)] + self._prior_rows(self.space.full_v(x)))

    def jacobian(self, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """∂residuals/∂x (k + rows, n_free): exact for the data, the priors' own or forward differences."""
        free, ctx = self.space.free, self.space.context
        v = self.space.full_v(x)
        _, J = mc_residuals(v, self.F[idx], jac=True)
        blocks = [J[:, free] * self.sqrt_w[idx, None]]
        step = self.options.prior_difference_step
        for p in self.space.priors:
            p0 = p.residuals(v, ctx, self.unit)
            if not p0.size:
                continue
            Jp = p.jacobian(v, ctx, self.unit)
            if Jp is not None:
                blocks.append(np.asarray(Jp, float)[:, free])
                continue
            Jp = np.empty((p0.size, len(x)))
            for k in range(len(x)):
                d = np.zeros(len(x))
                d[k] = step
                Jp[:, k] = (p.residuals(self.space.full_v(x + d), ctx, self.unit) - p0) / step
            blocks.append(Jp)
        return np.vstack(blocks) if len(blocks) > 1 else blocks[0]


@dataclass
class Refinement:
    """The refined estimate."""

    x: np.ndarray  # (n_free,) free coordinates of v
    v: np.ndarray  # (5,) coordinates of K
    used: np.ndarray  # indices of the inlier pairs
    rejected: np.ndarray  # indices of the outlier pairs
    per_pair: np.ndarray  # (m,) |residual| of every pair at v (zeros without refinement)
    jacobian: np.ndarray | None  # plain Gauss–Newton Jacobian over the inliers (None without refinement)
    objective: Objective | None


def no_refinement(v0: np.ndarray, space: SearchSpace, m: int) -> Refinement:
    """The §4 estimate as it is (``refine=False``): every pair used, nothing measured."""
    x = v0[space.free].copy()
    return Refinement(x=x, v=space.full_v(x), used=np.arange(m), rejected=np.array([], dtype=int),
                      per_pair=np.zeros(m), jacobian=None, objective=None)


def _bounds(space: SearchSpace, options: CalibrationOptions) -> tuple[np.ndarray, np.ndarray]:
    """The refinement stays inside the plausible box (a little enlarged): outside it the cost has spurious
    minima (f → 0, extreme aspect) that poor F's can reach."""
    box = np.asarray(options.search_box, float)
    margin = options.bound_margin * (box[:, 1] - box[:, 0])
    return (box[:, 0] - margin)[space.free], (box[:, 1] + margin)[space.free]


def _robust_scale(r: np.ndarray, options: CalibrationOptions) -> float:
    return options.mad_to_sigma * np.median(r)


def robust_refinement(F: np.ndarray, weights: np.ndarray, space: SearchSpace, starts: list[np.ndarray],
                      options: CalibrationOptions) -> Refinement:
    """Robust (``options.loss``) least squares from each start, then rounds of outlier rejection.

    Args:
        F: (m, 3, 3) normalised fundamental matrices.
        weights: (m,) pair weights, mean 1.
        space: the search space.
        starts: start coordinates v (5,), the first the §4 estimate (its residuals set the robust scale).
        options: the tuned constants.
    Returns:
        Refinement.
    """
    m = len(F)
    sqrt_w = np.sqrt(weights)
    obj = Objective(F, sqrt_w, space, options)
    lb, ub = _bounds(space, options)
    all_idx = np.arange(m)

    def fit(x0, idx, f_scale):
        return least_squares(obj.residuals, x0, jac=obj.jacobian, args=(idx,), loss=options.loss, f_scale=f_scale,
                             method="trf", bounds=(lb, ub), xtol=options.xtol, ftol=options.ftol,
                             gtol=options.gtol, max_nfev=options.max_evaluations_per_parameter * len(x0))

    xs = [np.asarray(s)[space.free] for s in starts]
    # one robust scale for all starts, from the residuals at the intersection point (a plain least-squares
    # first step would let the outlier pairs drag the start away)
    f_scale = max(_robust_scale(np.abs(obj.data(xs[0], all_idx)), options), options.min_residual_scale)
    obj.unit = f_scale  # the Gaussian priors' rows are in units of the robustly scaled data residuals
    best = None
    for x0 in xs:
        res = fit(np.clip(x0, lb, ub), all_idx, f_scale)
        if best is None or res.cost < best.cost - options.start_cost_margin:
            best = res
    x, used = best.x, all_idx
    # outliers: residual beyond outlier_sigmas robust standard deviations of the inliers (and clearly non-zero)
    for _ in range(options.outlier_iterations):
        per_pair = obj.per_pair(x)
        sigma = _robust_scale(per_pair[used], options)
        new_used = np.flatnonzero(per_pair <= max(options.outlier_sigmas * sigma, options.outlier_min_threshold))
        if len(new_used) < options.min_inlier_pairs:
            keep = max(options.min_inlier_pairs, int(m * options.fallback_inlier_fraction))
            new_used = np.sort(np.argsort(per_pair)[:keep])
        x = fit(x, new_used, max(sigma, options.min_residual_scale)).x
        settled = np.array_equal(new_used, used)
        used = new_used
        if settled:
            break
    return Refinement(x=x, v=space.full_v(x), used=used, rejected=np.setdiff1d(all_idx, used),
                      per_pair=obj.per_pair(x),
                      jacobian=obj.jacobian(x, used),  # plain Gauss–Newton (least_squares scales its own by the loss)
                      objective=obj)


@dataclass
class Uncertainty:
    """The covariance of K."""

    covariance: np.ndarray  # (5, 5) over (fx, fy, skew, cx, cy), pixels² (zeros when not assessed)
    std: np.ndarray  # (5,) standard deviations of (fx, fy, skew, cx, cy), pixels
    singular_values: np.ndarray | None  # of the refinement's Jacobian (None: not assessed)
    residual_variance: float | None  # s² = |r|² / dof over the inliers and priors
    clustered: np.ndarray | None = None  # (5, 5) cluster-robust covariance, pixels² (None: no groups given)


def _clustered_v(fit: Refinement, r: np.ndarray, groups: np.ndarray, s2: float,
                 JtJ_inv: np.ndarray) -> np.ndarray | None:
    """Cluster-robust (sandwich) covariance over the free coordinates: (JᵀJ)⁺ M (JᵀJ)⁺ with the meat
    M = G/(G−1) Σ_g (J_gᵀ r_g)(J_gᵀ r_g)ᵀ over the clusters g of the inlier pairs, plus s² J_pᵀ J_p of the priors'
    rows (Liang & Zeger 1986). The infinitesimal jackknife over the clusters: it allows any correlation of the
    residuals within a cluster, and, being linear at the solution, a cluster without which some direction of K
    would be undetermined does not send a deleted estimate to another minimum. ``r``: the residuals at the
    solution, the inlier pairs' rows then the priors' (as :meth:`Objective.residuals`, the rows of
    ``fit.jacobian``). None below 2 clusters."""
    used = fit.used
    k = len(used)
    J = fit.jacobian
    g = np.asarray(groups)[used]
    labels = np.unique(g)
    G = len(labels)
    if G < 2:
        return None
    meat = np.zeros((J.shape[1], J.shape[1]))
    for lab in labels:
        rows = np.flatnonzero(g == lab)
        s = J[rows].T @ r[rows]
        meat += np.outer(s, s)
    meat *= G / (G - 1)
    if J.shape[0] > k:  # the priors' rows: their model-based share
        meat += s2 * J[k:].T @ J[k:]
    return JtJ_inv @ meat @ JtJ_inv


def uncertainty(fit: Refinement, space: SearchSpace, T: np.ndarray, options: CalibrationOptions,
                groups: np.ndarray | None = None) -> Uncertainty:
    """Covariance of K from the Jacobian, s² (JᵀJ)⁺ in v, propagated to pixels.

    Args:
        fit: the refinement; space: the search space; T: (3, 3) normalised → pixels; options: the tuned constants.
        groups: optional (m,) cluster label of every pair (pairs of one cluster may have correlated errors, e.g.
            pairs sharing images): the cluster-robust covariance is computed too (:func:`_clustered_v`).
    Returns:
        Uncertainty.
    """
    cov_pix = np.zeros((5, 5))
    sv, s2, clustered = None, None, None
    if fit.jacobian is not None and len(fit.used) >= 1:
        r = fit.objective.residuals(fit.x, fit.used)
        dof = max(r.size - len(fit.x), 1)
        s2 = float(r @ r) / dof
        sv = np.linalg.svd(fit.jacobian, compute_uv=False)
        JtJ_inv = np.linalg.pinv(fit.jacobian.T @ fit.jacobian)
        cov_v = np.zeros((5, 5))
        cov_v[np.ix_(space.free, space.free)] = JtJ_inv * s2
        G = pixel_jacobian(fit.v, T, options.covariance_difference_step)
        cov_pix = G @ cov_v @ G.T
        cl = None if groups is None else _clustered_v(fit, r, groups, s2, JtJ_inv)
        if cl is not None:
            cl_v = np.zeros((5, 5))
            cl_v[np.ix_(space.free, space.free)] = cl
            clustered = G @ cl_v @ G.T
    std = np.sqrt(np.clip(np.diag(cov_pix), 0, None))
    return Uncertainty(covariance=cov_pix, std=std, singular_values=sv, residual_variance=s2, clustered=clustered)
