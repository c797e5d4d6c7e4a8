"""Self-calibration by intersecting screw-transform manifolds (paper §4), then a robust refinement.

Each fundamental matrix F_i defines a 3-D manifold M_i in the 5-D space of calibration matrices, parametrised by
the screw parameters (κ, θ, γ) of §3.1.  The true K lies on all of them.

The algorithm (§4, with the sampling planned as ../shared/paper/NOTES.md asks):

1. Work in normalised image coordinates (pixels / max(w, h), origin at the image centre) and in the K-space
   coordinates v = (log fx, log(fy/fx), skew/fx, cx, cy), where a voxel means the same relative accuracy
   everywhere.  The first search volume V is the box of plausible cameras (``SEARCH_BOX``).
2. Sketching M_i: uniform draws K ∈ V are *retracted* onto M_i — the screw parameters (h3, θ, γ) that K would
   give the pair (from the essential matrix nearest to Kᵀ F_i K) are fed through §3.1 steps 1–4 with h3 moved
   onto F_i's conic.  A K on M_i maps to itself exactly; the images are manifold points spread over the part
   of M_i inside V, instead of the 0–0.7 % that uniform (κ, θ, γ) draws put there.
3. Voting (§4 steps 2–4): V is cut into ``bins``⁵ voxels; every manifold votes once per voxel it reaches; the
   voxel reached by the most distinct manifolds wins.
4. Zoom (§4 step 5): a volume half the size is centred on the winner's votes; repeat while the winner keeps
   most manifolds and until V is small (§4 step 6).
5. Linearisation (§4, after the algorithm): inside the final V each manifold is fitted by a 3-D affine
   subspace (PCA of its samples); the hyperplanes are intersected by linear least squares.
6. Beyond the paper: a robust (soft-L1) nonlinear least squares on the retraction residuals
   v(P_i(K)) − v(K) over all pairs, outlier pairs rejected by their residual, and a covariance of K from the
   Jacobian.  Degenerate data (a near-null direction of the Jacobian) lowers ``confidence`` and warns.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from . import screw_transform as st
from .errors import ScrewcalError
from .image_coords import check_image_size, normalising_transform

__all__ = ["Calibration", "Priors", "ScrewcalWarning", "calibrate", "retract", "sketch_manifolds", "SEARCH_BOX"]

# Plausible cameras, in v = (log fx, log(fy/fx), skew/fx, cx, cy), normalised image units: fields of view from
# ~11° to ~130°, aspect within ±35 %, skew below 30 % of f, principal point anywhere inside the image.
SEARCH_BOX = np.array(
    [[np.log(0.22), np.log(5.0)], [-0.3, 0.3], [-0.3, 0.3], [-0.5, 0.5], [-0.5, 0.5]]
)
_NAMES = ("fx", "fy", "skew", "cx", "cy")


class ScrewcalWarning(UserWarning):
    """The data do not determine K well (degenerate layout, too few pairs, many outliers)."""


@dataclass
class Priors:
    """Knowledge that shrinks the search (§4, end): each removes dimensions or narrows the volume.

    zero_skew / unit_aspect: fix skew = 0 / fy = fx.  principal_point: (cx, cy) in pixels with
    ``principal_point_sigma`` pixels (default 2 % of max(w, h)).  rotation_angles: {pair index: θ in radians}.
    """

    zero_skew: bool = False
    unit_aspect: bool = False
    principal_point: tuple[float, float] | None = None
    principal_point_sigma: float | None = None
    rotation_angles: dict[int, float] = field(default_factory=dict)

    @classmethod
    def coerce(cls, priors) -> "Priors":
        if priors is None:
            return cls()
        if isinstance(priors, cls):
            return priors
        if isinstance(priors, dict):
            unknown = set(priors) - set(cls.__dataclass_fields__)
            if unknown:
                raise ScrewcalError(f"unknown prior(s): {', '.join(sorted(unknown))}")
            return cls(**priors)
        raise ScrewcalError(f"priors must be a Priors or a dict, got {type(priors).__name__}")


@dataclass
class Calibration:
    """The result of :func:`calibrate`.  K is in pixels with K[2, 2] = 1."""

    K: np.ndarray
    K_std: np.ndarray
    covariance: np.ndarray  # 5×5 over (fx, fy, skew, cx, cy), pixels²
    confidence: float
    principal_point_determined: bool
    pairs_used: np.ndarray
    pairs_rejected: np.ndarray
    theta: np.ndarray  # per pair, radians (nan where the pair gave no screw)
    gamma: np.ndarray  # per pair, rise in units of the camera's distance to the axis
    axis_vanishing_point: np.ndarray  # per pair, homogeneous pixel coordinates of h3 (unit norm)
    residuals: np.ndarray  # per pair, the Mendonça–Cipolla residual (σ1 − σ2)/(σ1 + σ2) of Kᵀ F K at K
    diagnostics: dict
    warnings: list[str]

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def principal_point(self) -> tuple[float, float]:
        return float(self.K[0, 2]), float(self.K[1, 2])

    def summary(self) -> dict:
        """A JSON-ready summary."""
        return {
            "K": self.K.tolist(),
            "std": dict(zip(_NAMES, np.sqrt(np.diag(self.covariance)).tolist())),
            "confidence": self.confidence,
            "principal_point_determined": self.principal_point_determined,
            "pairs_used": self.pairs_used.tolist(),
            "pairs_rejected": self.pairs_rejected.tolist(),
            "warnings": self.warnings,
            "time_s": self.diagnostics.get("time_s"),
        }


# ----------------------------------------------------------------------------------------------------------
# K-space coordinates


def _K_of_v(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float)
    fx = np.exp(v[..., 0])
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 0] = fx
    K[..., 1, 1] = fx * np.exp(v[..., 1])
    K[..., 0, 1] = fx * v[..., 2]
    K[..., 0, 2] = v[..., 3]
    K[..., 1, 2] = v[..., 4]
    K[..., 2, 2] = 1.0
    return K


def _v_of_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, float)
    with np.errstate(all="ignore"):
        fx, fy = K[..., 0, 0], K[..., 1, 1]
        return np.stack([np.log(fx), np.log(fy / fx), K[..., 0, 1] / fx, K[..., 0, 2], K[..., 1, 2]], axis=-1)


def _dK_dv(v: np.ndarray) -> np.ndarray:
    """∂K/∂v_k for the five coordinates v of K, shape (5, 3, 3)."""
    fx = np.exp(v[0])
    fy = fx * np.exp(v[1])
    D = np.zeros((5, 3, 3))
    D[0, 0, 0], D[0, 0, 1], D[0, 1, 1] = fx, fx * v[2], fy
    D[1, 1, 1] = fy
    D[2, 0, 1] = fx
    D[3, 0, 2] = 1.0
    D[4, 1, 2] = 1.0
    return D


def mc_residuals(v: np.ndarray, F: np.ndarray, jac: bool = False):
    """Mendonça–Cipolla residuals r = (σ1 − σ2)/(σ1 + σ2) of E = Kᵀ F K for K = K(v), one per F, and
    optionally their exact Jacobian ∂r/∂v (m, 5) from dσᵢ = uᵢᵀ dE vᵢ, dE = dKᵀ F K + Kᵀ F dK."""
    K = _K_of_v(v)
    E = K.T[None] @ F @ K[None]
    if not jac:
        s = np.linalg.svd(E, compute_uv=False)
        return (s[:, 0] - s[:, 1]) / np.maximum(s[:, 0] + s[:, 1], 1e-300), None
    U, s, Vt = np.linalg.svd(E)
    s1, s2 = s[:, 0], s[:, 1]
    den = np.maximum(s1 + s2, 1e-300)
    r = (s1 - s2) / den
    D = _dK_dv(v)  # (5, 3, 3)
    FK = F @ K[None]  # (m, 3, 3)
    KtF = K.T[None] @ F
    # dE_k = D_kᵀ F K + Kᵀ F D_k, shape (m, 5, 3, 3)
    dE = np.swapaxes(D, -1, -2)[None] @ FK[:, None] + KtF[:, None] @ D[None]
    u1, u2, w1, w2 = U[:, :, 0], U[:, :, 1], Vt[:, 0, :], Vt[:, 1, :]
    ds1 = np.einsum("mi,mkij,mj->mk", u1, dE, w1)
    ds2 = np.einsum("mi,mkij,mj->mk", u2, dE, w2)
    J = 2 * (s2[:, None] * ds1 - s1[:, None] * ds2) / den[:, None] ** 2
    return r, J


_PART_FIELDS = ("F", "Fp", "Fm", "m", "e", "M", "valid")


# ----------------------------------------------------------------------------------------------------------
# Retraction onto a manifold


def conic_frame(parts: st.FundamentalParts):
    """(B, B⁻¹, ok) of each pair's conic (see screw_transform.conic_basis), computed once per F."""
    B, ok = st.conic_basis(parts)
    Binv = np.linalg.inv(np.where(ok[..., None, None], B, np.eye(3)))
    return B, Binv, ok


def retract(parts: st.FundamentalParts, K: np.ndarray, theta_known=None, conic=None):
    """P(K): a point of each manifold near K, with the screw parameters it was made from.

    parts: decomposed F's (normalised coordinates) of batch shape broadcastable against K's.
    Kᵀ F K → nearest essential matrix (SVD) → relative pose X2 = R X1 + t (of the twisted pair, the smaller
    rotation) →
    screw: axis a and θ of Q = Rᵀ, h3 = K a (the vanishing point of the axis in image 1), γ = rise / radius →
    h3 moved radially onto F's conic → §3.1 steps 1–4.  P(K) = K for every K on the manifold.
    Returns (K', valid, theta, gamma, h3).
    """
    if conic is None:
        conic = conic_frame(parts)
    B, Binv, conic_ok = conic
    E = np.swapaxes(K, -1, -2) @ parts.F @ K
    U, _, Vt = np.linalg.svd(E)
    U = U * np.sign(np.linalg.det(U))[..., None, None]
    Vt = Vt * np.sign(np.linalg.det(Vt))[..., None, None]
    W = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    Ra, Rb = U @ W @ Vt, U @ W.T @ Vt
    t = U[..., :, 2]
    ta, aa = st.rotation_angle_axis(np.swapaxes(Ra, -1, -2))
    tb, ab = st.rotation_angle_axis(np.swapaxes(Rb, -1, -2))
    use_a = ta <= tb
    theta = np.where(use_a, ta, tb)
    axis = np.where(use_a[..., None], aa, ab)
    R = np.where(use_a[..., None, None], Ra, Rb)
    C2 = -np.einsum("...ji,...j->...i", R, t)
    rise = np.einsum("...i,...i->...", axis, C2)
    with np.errstate(all="ignore"):
        radius = np.linalg.norm(C2 - rise[..., None] * axis, axis=-1) / (2 * np.sin(theta / 2))
        gamma = rise / radius
    if theta_known is not None:
        theta = np.where(np.isfinite(theta_known), theta_known, theta)
    h3 = np.einsum("...ij,...j->...i", K, axis)
    with np.errstate(all="ignore"):
        y = np.einsum("...ij,...j->...i", Binv, h3)
        y12 = y[..., :2] * (np.sign(y[..., 2:]) / np.linalg.norm(y[..., :2], axis=-1, keepdims=True))
        h3c = np.einsum("...ij,...j->...i", B, np.concatenate([y12, np.ones_like(y[..., :1])], axis=-1))
    Kp, valid = st._K_from_h3(parts, h3c, theta, gamma)
    valid &= conic_ok & np.isfinite(gamma) & (theta > 1e-4)
    return Kp, valid, theta, gamma, h3c


# ----------------------------------------------------------------------------------------------------------
# Voting (§4 steps 2–6) and linearisation


def _draw_samples(rng, centre, half, prev, m, n):
    """Draws in the volume centre ± half, (m, n, 5): for each manifold, half of them uniform in the volume
    and half near that manifold's own samples of the previous level that lie in it (local sketching: from
    close to a manifold the retraction lands close by, from far away it scatters)."""
    uniform = centre + rng.uniform(-1, 1, size=(m, n, 5)) * half
    if prev is None:
        return uniform
    vp, ok = prev
    inside = ok & np.all(np.abs(vp - centre) <= half, axis=-1)  # (m, n_prev)
    counts = inside.sum(axis=1)
    n_local = n // 2
    # choose n_local seeds per manifold among its inside samples (with replacement), vectorised
    r = rng.random((m, n_local))
    cum = np.cumsum(inside, axis=1)
    pick = np.minimum((r * counts[:, None]).astype(np.int64), np.maximum(counts[:, None] - 1, 0))
    idx = np.array([np.searchsorted(cum[i], pick[i], side="right") for i in range(m)])
    idx = np.minimum(idx, vp.shape[1] - 1)
    seeds = np.take_along_axis(vp, idx[..., None], axis=1)
    local = seeds + rng.uniform(-0.25, 0.25, size=seeds.shape) * half
    local = np.clip(local, centre - half, centre + half)
    has = (counts > 0)[:, None, None]
    out = uniform.copy()
    out[:, :n_local] = np.where(has & np.isfinite(local), local, uniform[:, :n_local])
    return out


def _vote(vp: np.ndarray, ok: np.ndarray, lo: np.ndarray, hi: np.ndarray, free: np.ndarray, bins: int):
    """Count distinct manifolds per voxel of the box [lo, hi] over the free dimensions; return the winner."""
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


def _hyperplane_intersection(vp, inside, free, scale):
    """§4: fit each manifold's samples in the final volume by a 3-D affine subspace (PCA) and intersect the
    hyperplanes by linear least squares.  Returns (v, manifolds used, flatness)."""
    nf = int(free.sum())
    codim = max(nf - 3, 1)
    rows, rhs, flat, used = [], [], [], []
    for i in range(vp.shape[0]):
        pts = vp[i][inside[i]][:, free] / scale[free]
        if len(pts) < 3 * nf:
            continue
        c = pts.mean(axis=0)
        _, s, Vt = np.linalg.svd(pts - c, full_matrices=False)
        N = Vt[nf - codim:]
        rows.append(N)
        rhs.append(N @ c)
        flat.append(s[nf - codim:].max() / max(s[0], 1e-300))
        used.append(i)
    if len(used) * codim < nf:
        return None, used, np.array(flat)
    A, b = np.concatenate(rows), np.concatenate(rhs)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    v = np.zeros(vp.shape[-1])
    v[free] = x * scale[free]
    return v, used, np.array(flat)


# ----------------------------------------------------------------------------------------------------------
# The public entry point


def _voting_subset(m: int, k: int, pairs, rng) -> np.ndarray:
    """Indices of at most k pairs for the voting: random, and with ``pairs`` (image indices) spread so that
    every image takes part as evenly as possible (greedy: the least-used images first)."""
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


def _check_inputs(fundamentals, image_size):
    """Validated F's (pixels), (w, h), the normalising transform T and the parts of the normalised F's."""
    w, h = check_image_size(image_size)
    if fundamentals is None or len(fundamentals) == 0:
        raise ScrewcalError("no fundamental matrices given")
    F = np.asarray(fundamentals, dtype=float)
    if F.ndim != 3 or F.shape[1:] != (3, 3):
        raise ScrewcalError(f"fundamental matrices must have shape (n, 3, 3), got {F.shape}")
    if len(F) < 2:
        raise ScrewcalError("calibration needs at least 2 fundamental matrices (3 or more without priors)")
    valid, reason = st._fundamental_validity(F)
    if not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        raise ScrewcalError(f"fundamental matrix {i} {st._REASONS[int(reason[i])]}")
    T = normalising_transform((w, h))
    return F, (w, h), T, st.decompose_fundamental(np.swapaxes(T, 0, 1)[None] @ F @ T[None])


def calibrate(
    fundamentals,
    image_size,
    *,
    pairs=None,
    weights=None,
    priors=None,
    seed: int = 0,
    bins: int = 4,
    samples_per_level: int | None = None,
    max_levels: int = 9,
    max_voting_pairs: int = 24,
    refine: bool = True,
    start_K=None,
) -> Calibration:
    """The full K of one camera from fundamental matrices between pairs of its images.

    fundamentals: sequence of 3×3 F with x_jᵀ F x_i = 0 (COLMAP's x2ᵀ F x1 = 0), pixel coordinates of images
    of size ``image_size`` = (width, height).  pairs: optional (i, j) image indices per F (used to spread the
    voting subset over the images when there are many pairs).  weights: optional per-pair weights (e.g. inlier
    counts).  priors: :class:`Priors` or a dict of its fields.  seed: the random draws are seeded.
    start_K: skip the voting and refine from this K (pixels), e.g. to re-calibrate under extra priors from an
    earlier result.
    """
    t0 = time.perf_counter()
    F_pix, (w, h), T, parts = _check_inputs(fundamentals, image_size)
    pri = Priors.coerce(priors)
    m = len(F_pix)
    rng = np.random.default_rng(seed)
    warn_msgs: list[str] = []
    s_img = float(max(w, h))

    wts = np.ones(m) if weights is None else np.asarray(weights, float)
    if wts.shape != (m,) or not np.all(np.isfinite(wts)) or np.any(wts < 0):
        raise ScrewcalError(f"weights must be {m} non-negative finite numbers")
    wts = wts / max(wts.mean(), 1e-300)
    theta_known = np.full(m, np.nan)
    for k, th in pri.rotation_angles.items():
        if not (0 <= int(k) < m) or not (0 < float(th) < np.pi):
            raise ScrewcalError(f"rotation-angle prior {k}: {th} must name a pair index and lie in (0, π)")
        theta_known[int(k)] = float(th)

    # --- the search box and the dimensions the priors fix
    box = SEARCH_BOX.copy()
    free = np.ones(5, bool)
    fixed_value = np.zeros(5)
    if pri.unit_aspect:
        free[1] = False
    if pri.zero_skew:
        free[2] = False
    pp_sigma_n = None
    if pri.principal_point is not None:
        c = (np.asarray(pri.principal_point, float) - [w / 2, h / 2]) / s_img
        pp_sigma_n = (pri.principal_point_sigma or 0.02 * s_img) / s_img
        box[3:5, 0] = np.maximum(box[3:5, 0], c - 3 * pp_sigma_n)
        box[3:5, 1] = np.minimum(box[3:5, 1], c + 3 * pp_sigma_n)
        box[3:5] = np.where(box[3:5, :1] < box[3:5, 1:], box[3:5], np.stack([c - 3 * pp_sigma_n, c + 3 * pp_sigma_n], 1))
        pp_prior = c
    lo, hi = box[:, 0].copy(), box[:, 1].copy()
    lo[~free], hi[~free] = fixed_value[~free], fixed_value[~free]

    # --- voting subset (§4 needs no more than a few dozen manifolds; the refinement uses all pairs)
    vote_idx = _voting_subset(m, max_voting_pairs, pairs, rng)
    mv = len(vote_idx)
    vparts = st.FundamentalParts(*(getattr(parts, f)[vote_idx][:, None] for f in _PART_FIELDS))
    vtheta = theta_known[vote_idx][:, None]
    vconic = conic_frame(vparts)
    all_conic = conic_frame(parts)
    n_samples = samples_per_level or int(np.clip(6000 // max(mv, 1), 300, 600))

    levels = []
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    last = None
    prev = None
    level_centres: list[np.ndarray] = []
    for level in range(max_levels if start_K is None else 0):
        v_s = _draw_samples(rng, centre, half, prev, mv, n_samples * (8 if level == 0 else 1))
        v_s[..., ~free] = fixed_value[~free]
        Kp, ok, _, _, _ = retract(vparts, _K_of_v(v_s), theta_known=vtheta, conic=vconic)
        vp = _v_of_K(Kp)
        tol = np.where(free, np.inf, np.maximum(half[free].mean() / bins, 1e-6))
        ok &= np.all(np.abs(vp - fixed_value) <= tol, axis=-1) | np.all(free)
        ok &= np.isfinite(vp).all(axis=-1)
        blo, bhi = centre - half, centre + half
        in_win, count, inside = _vote(vp, ok, blo, bhi, free, bins)
        levels.append({"level": level, "half_width": half.tolist(), "winner_votes": count, "manifolds": mv})
        level_centres.append(centre.copy())
        if in_win is None:
            break
        if last is not None and count < max(3, 0.4 * mv):
            break  # the manifolds no longer meet in one voxel at this resolution: noise floor reached
        last = {"vp": vp, "inside": inside, "count": count, "centre": centre.copy(), "half": half.copy()}
        prev = (vp, ok)
        centre = np.where(free, vp[in_win].mean(axis=0), fixed_value)
        half = half / 2
        if np.all(half[3:5] < 0.008) and half[0] < 0.016:
            break

    no_votes = last is None and start_K is None
    if start_K is not None:
        Ks = np.linalg.inv(T) @ np.asarray(start_K, float)
        v_lin = np.where(free, _v_of_K(Ks / Ks[2, 2]), fixed_value)
        if not np.all(np.isfinite(v_lin)):
            raise ScrewcalError("start_K must be a finite upper-triangular K with positive focal lengths")
        flat_used, flatness = [], np.zeros(0)
    elif no_votes:
        # no manifold reached the volume: e.g. pure turntable motion (γ = 0 for every pair) leaves the scale of
        # h3 undetermined.  Fall back to COLMAP's default guess as the start and report no confidence.
        warn_msgs.append("degenerate data: no screw-transform manifold reached the search volume (pure turntable "
                         "motion or inconsistent fundamental matrices); K is not determined")
        v_lin = np.where(free, np.array([np.log(1.2), 0, 0, 0, 0]), fixed_value)
        flat_used, flatness = [], np.zeros(0)
    else:
        # --- §4 linearisation in the last volume where the manifolds met
        scale = np.where(free, last["half"], 1.0)
        v_lin, flat_used, flatness = _hyperplane_intersection(last["vp"], last["inside"], free, scale)
        if v_lin is None or not np.all(np.isfinite(v_lin)) or np.any(
                np.abs(v_lin - last["centre"])[free] > 4 * last["half"][free]):
            v_lin = last["centre"]
    v_lin[~free] = fixed_value[~free]
    v_vote = v_lin.copy()

    # --- refinement (beyond the paper): robust nonlinear least squares on the Mendonça–Cipolla residual of
    # every pair, started from the intersection point and from the zoom centres (the cost has local minima
    # when the F's are poor); outlier pairs are those whose residual is far beyond the robust scale
    sqrt_w = np.sqrt(wts)
    prior_pairs = np.flatnonzero(np.isfinite(theta_known))
    prior_unit = [1e-2]  # the data residuals' robust scale, set once it is known

    def prior_residuals(v):
        out = []
        if prior_pairs.size:
            sub = st.FundamentalParts(*(getattr(parts, f)[prior_pairs] for f in _PART_FIELDS))
            _, _, th, _, _ = retract(sub, _K_of_v(v)[None], conic=tuple(c[prior_pairs] for c in all_conic))
            out.append(np.nan_to_num(th - theta_known[prior_pairs], nan=1.0))
        if pp_sigma_n is not None:  # a Gaussian prior, in the units of the (robustly scaled) data residuals
            out.append((v[3:5] - pp_prior) / pp_sigma_n * prior_unit[0])
        return np.concatenate(out) if out else np.zeros(0)

    def full_v(x):
        v = fixed_value.copy()
        v[free] = x
        return v

    def residual_vec(x, idx):
        v = full_v(x)
        r, _ = mc_residuals(v, parts.F[idx], jac=False)
        return np.concatenate([r * sqrt_w[idx], prior_residuals(v)])

    def jacobian(x, idx):
        v = full_v(x)
        _, J = mc_residuals(v, parts.F[idx], jac=True)
        J = J[:, free] * sqrt_w[idx, None]
        p0 = prior_residuals(v)
        if p0.size:  # the priors' few rows by forward differences
            Jp = np.empty((p0.size, len(x)))
            for k in range(len(x)):
                d = np.zeros(len(x))
                d[k] = 1e-7
                Jp[:, k] = (prior_residuals(full_v(x + d)) - p0) / 1e-7
            J = np.vstack([J, Jp])
        return J

    # the refinement stays inside the plausible box (a little enlarged): outside it the cost has spurious
    # minima (f → 0, extreme aspect) that poor F's can reach
    margin = 0.1 * (SEARCH_BOX[:, 1] - SEARCH_BOX[:, 0])
    lb, ub = (SEARCH_BOX[:, 0] - margin)[free], (SEARCH_BOX[:, 1] + margin)[free]

    def robust_fit(x0, idx, f_scale):
        return least_squares(residual_vec, x0, jac=jacobian, args=(idx,), loss="cauchy", f_scale=f_scale,
                             method="trf", bounds=(lb, ub), xtol=1e-12, ftol=1e-12, gtol=1e-12,
                             max_nfev=30 * len(x0))

    all_idx = np.arange(m)
    used = all_idx
    rejected = np.array([], dtype=int)
    x = v_lin[free].copy()
    jac = None
    per_pair = np.zeros(m)
    if refine:
        starts = [v_lin[free]] + [np.asarray(c)[free] for c in reversed(level_centres[1:3])]
        # one robust scale for all starts, from the residuals at the intersection point (a plain least-squares
        # first step would let the outlier pairs drag the start away)
        r0 = np.abs(residual_vec(starts[0], all_idx)[:m])
        f_scale = max(1.4826 * np.median(r0), 1e-12)
        prior_unit[0] = f_scale
        best = None
        for x0 in starts:
            res = robust_fit(np.clip(x0, lb, ub), all_idx, f_scale)
            if best is None or res.cost < best.cost - 1e-15:
                best = res
        x = best.x
        # outliers: residual beyond 4 robust standard deviations of the inliers (and clearly non-zero)
        for _ in range(3):
            per_pair = np.abs(residual_vec(x, all_idx)[:m]) / np.maximum(sqrt_w, 1e-300)
            sigma = 1.4826 * np.median(per_pair[used])
            new_used = np.flatnonzero(per_pair <= max(4.0 * sigma, 1e-9))
            if len(new_used) < 2:
                new_used = np.sort(np.argsort(per_pair)[: max(2, m // 2)])
            f_scale = max(sigma, 1e-12)
            x = robust_fit(x, new_used, f_scale).x
            settled = np.array_equal(new_used, used)
            used = new_used
            if settled:
                break
        jac = jacobian(x, used)  # the plain Gauss–Newton Jacobian (least_squares scales its own by the loss)
        per_pair = np.abs(residual_vec(x, all_idx)[:m]) / np.maximum(sqrt_w, 1e-300)
        rejected = np.setdiff1d(all_idx, used)
    v_fin = fixed_value.copy()
    v_fin[free] = x
    Kn = _K_of_v(v_fin)

    # --- uncertainty: covariance from the Jacobian, propagated to pixels
    cov_pix = np.zeros((5, 5))
    degenerate = False
    if jac is not None and len(used) >= 1:
        r = residual_vec(x, used)
        dof = max(r.size - len(x), 1)
        s2 = float(r @ r) / dof
        sv = np.linalg.svd(jac, compute_uv=False)
        degenerate = sv[-1] < 1e-6 * sv[0] or len(used) < 3 and not (pri.zero_skew and pri.unit_aspect)
        JtJ_inv = np.linalg.pinv(jac.T @ jac)
        cov_v = np.zeros((5, 5))
        cov_v[np.ix_(free, free)] = JtJ_inv * s2
        G = _jac_pixel_of_v(v_fin, T)
        cov_pix = G @ cov_v @ G.T
    K_pix = T @ Kn
    K_pix = K_pix / K_pix[2, 2]
    std = np.sqrt(np.clip(np.diag(cov_pix), 0, None))
    K_std = np.zeros((3, 3))
    K_std[0, 0], K_std[1, 1], K_std[0, 1], K_std[0, 2], K_std[1, 2] = std

    # --- per-pair screw parameters at the solution
    Kp, ok, th_p, ga_p, h3_p = retract(parts, Kn[None], theta_known=theta_known, conic=all_conic)
    h3_pix = h3_p @ T.T
    h3_pix = h3_pix / np.linalg.norm(h3_pix, axis=-1, keepdims=True)
    th_p = np.where(ok, th_p, np.nan)
    ga_p = np.where(ok, ga_p, np.nan)

    # --- confidence
    f_rel = std[0] / K_pix[0, 0]
    inlier_frac = len(used) / m
    confidence = inlier_frac * float(np.exp(-f_rel / 0.02))
    if len(used) < 3 and not (pri.zero_skew and pri.unit_aspect):
        warn_msgs.append(f"only {len(used)} usable pairs: K is not determined without priors")
        confidence = 0.0
    if no_votes:
        confidence = 0.0
    elif degenerate:
        warn_msgs.append("degenerate data: some direction of K is not determined by these fundamental "
                         "matrices (e.g. all optical axes through one point, or pure turntable motion)")
        confidence = 0.0
    elif f_rel > 0.05:
        warn_msgs.append(f"focal length poorly determined (relative std {f_rel:.1%})")
    if inlier_frac < 0.5:
        warn_msgs.append(f"{m - len(used)} of {m} pairs rejected as outliers")
    pp_det = bool(std[3] < 0.02 * w and std[4] < 0.02 * w and not degenerate)
    for msg in warn_msgs:
        warnings.warn(msg, ScrewcalWarning, stacklevel=2)
    diag = {
        "levels": levels,
        "votes": [lv["winner_votes"] for lv in levels],
        "region_half_width": [lv["half_width"] for lv in levels],
        "voting_pairs": vote_idx.tolist(),
        "samples_per_level": n_samples,
        "K_voting": (T @ _K_of_v(v_vote)).tolist(),
        "hyperplane_manifolds": len(flat_used),
        "flatness": flatness.tolist(),
        "time_s": time.perf_counter() - t0,
        "normaliser": T.tolist(),
    }
    return Calibration(
        K=K_pix, K_std=K_std, covariance=cov_pix, confidence=float(confidence), principal_point_determined=pp_det,
        pairs_used=used, pairs_rejected=rejected, theta=th_p, gamma=ga_p, axis_vanishing_point=h3_pix,
        residuals=per_pair, diagnostics=diag, warnings=warn_msgs,
    )


def _jac_pixel_of_v(v: np.ndarray, T: np.ndarray) -> np.ndarray:
    """d(fx, fy, skew, cx, cy in pixels)/dv by central differences."""
    def pix(vv):
        K = T @ _K_of_v(vv)
        return np.array([K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]])

    G = np.zeros((5, 5))
    for j in range(5):
        d = np.zeros(5)
        d[j] = 1e-6
        G[:, j] = (pix(v + d) - pix(v - d)) / 2e-6
    return G


def sketch_manifolds(fundamentals, image_size, K, *, relative_half_width: float = 0.1, n: int = 400, seed: int = 0):
    """Points of each F's manifold near K, for figures: (m, n, 5) array of (fx, fy, skew, cx, cy) in pixels
    (NaN where a draw did not land within the volume).  The volume is K ± relative_half_width in the
    coordinates v (relative in focal and aspect, a fraction of max(w, h) in the principal point)."""
    F_pix, _, T, parts = _check_inputs(fundamentals, image_size)
    parts = st.FundamentalParts(*(getattr(parts, f)[:, None] for f in _PART_FIELDS))
    Kn = np.linalg.inv(T) @ np.asarray(K, float)
    centre = _v_of_K(Kn / Kn[2, 2])
    half = np.full(5, relative_half_width)
    rng = np.random.default_rng(seed)
    v_s = centre + rng.uniform(-1, 1, size=(len(F_pix), n, 5)) * half
    Kp, ok, _, _, _ = retract(parts, _K_of_v(v_s))
    vp = _v_of_K(Kp)
    ok &= np.all(np.abs(vp - centre) <= 2 * half, axis=-1)
    Kpix = T @ _K_of_v(vp)
    out = np.stack([Kpix[..., 0, 0], Kpix[..., 1, 1], Kpix[..., 0, 1], Kpix[..., 0, 2], Kpix[..., 1, 2]], axis=-1)
    out[~ok] = np.nan
    return out
