"""The retraction P(K) onto the screw-transform manifold of a fundamental matrix (§3.1, used by §4's sketching).

Each F defines a 3-D manifold in the 5-D space of calibration matrices, parametrised by the screw parameters
(κ, θ, γ) of §3.1.  P(K) is the point of that manifold made from the screw parameters K would give the pair:
a K on the manifold maps to itself exactly, so P both sketches the manifolds (§4 steps 1–2) and measures how
far a K is from them.
"""

from __future__ import annotations

import numpy as np

from . import screw_transform as st

__all__ = ["MIN_ROTATION_ANGLE", "conic_frame", "retract", "select_parts"]

#: Default of the smallest rotation angle (radians) of a pair that gives a screw (CalibrationOptions has it too).
MIN_ROTATION_ANGLE = 1e-4

_PART_FIELDS = ("F", "Fp", "Fm", "m", "e", "M", "valid")


def select_parts(parts: st.FundamentalParts, idx, add_axis: bool = False) -> st.FundamentalParts:
    """The decomposed F's of the pairs ``idx`` (any numpy index), with a sample axis after the pair axis if
    ``add_axis`` (batch shape (k, 1), to broadcast against (k, n) draws of K)."""
    if add_axis:
        return st.FundamentalParts(*(getattr(parts, f)[idx][:, None] for f in _PART_FIELDS))
    return st.FundamentalParts(*(getattr(parts, f)[idx] for f in _PART_FIELDS))


def conic_frame(parts: st.FundamentalParts):
    """(B, B⁻¹, ok) of each pair's conic (see screw_transform.conic_basis), computed once per F."""
    B, ok = st.conic_basis(parts)
    Binv = np.linalg.inv(np.where(ok[..., None, None], B, np.eye(3)))
    return B, Binv, ok


def retract(parts: st.FundamentalParts, K: np.ndarray, theta_known=None, conic=None,
            min_theta: float = MIN_ROTATION_ANGLE):
    """P(K): a point of each manifold near K, with the screw parameters it was made from.

    Kᵀ F K → nearest essential matrix (SVD) → relative pose X2 = R X1 + t (of the twisted pair, the smaller
    rotation) → screw: axis a and θ of Q = Rᵀ, h3 = K a (the vanishing point of the axis in image 1),
    γ = rise / radius → h3 moved radially onto F's conic → §3.1 steps 1–4.  P(K) = K for every K on the
    manifold.

    Args:
        parts: decomposed F's (normalised coordinates), batch shape broadcastable against K's.
        K: (..., 3, 3) calibration matrices in normalised coordinates.
        theta_known: per pair, a known rotation angle (NaN where unknown), broadcastable like ``parts``.
        conic: :func:`conic_frame` of ``parts`` if already computed.
        min_theta: pairs rotating less than this (radians) give no screw (``valid`` False).
    Returns:
        (K', valid, theta, gamma, h3): K' (..., 3, 3), valid (...), θ (...), γ (...), h3 (..., 3).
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
    valid &= conic_ok & np.isfinite(gamma) & (theta > min_theta)
    return Kp, valid, theta, gamma, h3c
