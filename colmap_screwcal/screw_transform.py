"""The paper's screw-transform equations (Manning & Dyer, §2, §3 and Appendices A–C), vectorised.

Conventions (../shared/paper/NOTES.md): the world frame of a pair has the screw axis as its z axis and camera
A's centre at (1, 0, 0); Π_A = K R [I | -(1,0,0)ᵀ] = [h1 h2 h3 | -h1], Π_B = Π_A S(-γ, -θ).  F maps points of
image A to epipolar lines of image B: x_Bᵀ F x_A = 0, which is COLMAP's x2ᵀ F x1 = 0 for (image1=A, image2=B).

Every function takes stacks: arrays whose trailing dimensions are (3, 3) or (3,) and any leading batch shape.
Functions that can fail on some samples return a boolean ``valid`` mask instead of raising; the helpers
``check_fundamental`` / ``check_screw`` raise :class:`ScrewcalError` (a ValueError) for single bad inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ScrewcalError

__all__ = [
    "skew",
    "FundamentalParts",
    "check_fundamental",
    "check_screw",
    "decompose_fundamental",
    "h3_from_kappa",
    "kappa_from_h3",
    "conic_basis",
    "h3_from_conic",
    "conic_angle_from_h3",
    "screw_columns",
    "H_from_screw",
    "K_from_omega",
    "K_from_screw",
    "K_from_conic",
    "fundamental_from_screw",
    "fundamental_decomposition",
    "rotation_angle_from_homography",
    "rotation_angle_axis",
    "infinite_homography_from_screw",
    "ScrewMotion",
    "screw_from_poses",
    "true_screw_parameters",
]

_RANK_TOL = 1e-9  # σ3/σ1 below this counts as zero, σ2/σ1 above it as non-zero


def skew(v: np.ndarray) -> np.ndarray:
    """[v]ₓ for a stack of 3-vectors: skew(v) @ w == cross(v, w)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _unskew(S: np.ndarray) -> np.ndarray:
    """m with [m]ₓ = S for skew-symmetric S: m = (S₃₂, S₁₃, S₂₁) (NOTES.md: the OCR's F₁₂ is F₂₁)."""
    return np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", A, v)


# ----------------------------------------------------------------------------------------------------------
# Input checks


def _fundamental_validity(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(valid mask, reason code) for a stack of F: 0 ok, 1 non-finite, 2 zero, 3 rank 3, 4 rank ≤ 1."""
    finite = np.isfinite(F).all(axis=(-2, -1))
    Fs = np.where(finite[..., None, None], F, 0.0)
    s = np.linalg.svd(Fs, compute_uv=False)
    s1 = s[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        r2, r3 = s[..., 1] / s1, s[..., 2] / s1
    reason = np.zeros(F.shape[:-2], dtype=int)
    reason[~(r2 > _RANK_TOL)] = 4
    reason[r3 > 1e-6] = 3
    reason[s1 == 0] = 2
    reason[~finite] = 1
    return reason == 0, reason


_REASONS = {
    1: "contains NaN or infinite entries",
    2: "is all zeros",
    3: "has rank 3 (a fundamental matrix has rank 2)",
    4: "has rank 1 or less (a fundamental matrix has rank 2)",
}


def check_fundamental(F) -> np.ndarray:
    """Return F as a float (3, 3) array or raise ScrewcalError naming what is wrong with it."""
    F = np.asarray(F, dtype=float)
    if F.shape != (3, 3):
        raise ScrewcalError(f"fundamental matrix must have shape (3, 3), got {F.shape}")
    valid, reason = _fundamental_validity(F)
    if not valid:
        raise ScrewcalError(f"fundamental matrix {_REASONS[int(reason)]}")
    return F


def check_screw(theta, gamma) -> None:
    """Raise ScrewcalError unless θ ∈ (0, π) and γ ≠ 0 (γ = 0 is pure turntable motion)."""
    theta, gamma = np.asarray(theta, float), np.asarray(gamma, float)
    if not np.all(np.isfinite(theta)) or not np.all(np.isfinite(gamma)):
        raise ScrewcalError("screw parameters θ and γ must be finite")
    if np.any(theta <= 0) or np.any(theta >= np.pi):
        raise ScrewcalError("rotation angle θ must lie in (0, π); θ = 0 is a pure translation")
    if np.any(gamma == 0):
        raise ScrewcalError("rise γ must be non-zero; γ = 0 is pure turntable motion and fixes no scale")


# ----------------------------------------------------------------------------------------------------------
# §3.1: the parts of F


@dataclass(frozen=True)
class FundamentalParts:
    """F⁺, F⁻, m ([m]ₓ = F⁻), e_B (unit left null vector), invertible M with F = [e_B]ₓ M (Eq. 11, 12)."""

    F: np.ndarray
    Fp: np.ndarray
    Fm: np.ndarray
    m: np.ndarray
    e: np.ndarray
    M: np.ndarray
    valid: np.ndarray


def decompose_fundamental(F) -> FundamentalParts:
    """Split a stack of F into F⁺ = (F+Fᵀ)/2, F⁻ = (F−Fᵀ)/2 (Eq. 11), m, e_B and M (Eq. 12).

    M = −[e_B]ₓ F + e_B e_Bᵀ satisfies F = [e_B]ₓ M and is invertible (NOTES.md).  e_B is the unit left null
    vector of F with its largest-magnitude entry positive (a fixed sign makes results deterministic).
    Samples that are not rank-2 finite matrices are marked invalid (their parts are zeros).
    """
    F = np.asarray(F, dtype=float)
    if F.shape[-2:] != (3, 3):
        raise ScrewcalError(f"fundamental matrices must have shape (..., 3, 3), got {F.shape}")
    valid, _ = _fundamental_validity(F)
    F = np.where(valid[..., None, None], F, 0.0)
    F = F / np.maximum(np.linalg.norm(F, axis=(-2, -1)), 1e-300)[..., None, None]
    U, _, _ = np.linalg.svd(F)
    e = U[..., :, 2]
    idx = np.argmax(np.abs(e), axis=-1)
    sign = np.sign(np.take_along_axis(e, idx[..., None], axis=-1))
    e = e * np.where(sign == 0, 1.0, sign)
    Fp = 0.5 * (F + np.swapaxes(F, -1, -2))
    Fm = 0.5 * (F - np.swapaxes(F, -1, -2))
    M = -skew(e) @ F + e[..., :, None] * e[..., None, :]
    return FundamentalParts(F=F, Fp=Fp, Fm=Fm, m=_unskew(Fm), e=e, M=M, valid=valid)


def h3_from_kappa(parts: FundamentalParts, kappa) -> np.ndarray:
    """h̲3 = (κI − M)⁻¹ e_B (Eq. 12): a point on the conic xᵀFx = 0 for every real κ."""
    kappa = np.asarray(kappa, dtype=float)
    A = kappa[..., None, None] * np.eye(3) - parts.M
    # invalid F (zeroed) or κ exactly at an eigenvalue of M: solve against I; those samples are marked
    # invalid elsewhere (parts.valid) or give h̲3 = e_B, the κ → ∞ point of the conic
    singular = ~(np.abs(np.linalg.det(A)) > 0) | ~np.isfinite(A).all(axis=(-2, -1))
    A = np.where(singular[..., None, None], np.eye(3), A)
    return np.linalg.solve(A, np.broadcast_to(parts.e, A.shape[:-1])[..., None])[..., 0]


def kappa_from_h3(parts: FundamentalParts, h3) -> np.ndarray:
    """Inverse of Eq. 12: κ with (κI − M) h3 ∝ e_B, by least squares on κ h3 − μ e_B = M h3."""
    h3 = np.asarray(h3, dtype=float)
    A = np.stack([h3, -np.broadcast_to(parts.e, h3.shape)], axis=-1)  # (..., 3, 2)
    b = _mv(parts.M, h3)
    AtA = np.swapaxes(A, -1, -2) @ A
    sol = np.linalg.solve(AtA, np.einsum("...ji,...j->...i", A, b)[..., None])[..., 0]
    return sol[..., 0]


def conic_basis(parts: FundamentalParts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A bounded parametrisation of the conic xᵀF⁺x = 0 (equivalently xᵀFx = 0), replacing the unbounded κ.

    In the eigenbasis V of F⁺ (eigenvalues λ) the conic is Σ λᵢ yᵢ² = 0.  With k the eigenvalue whose sign
    differs from the other two, x(t) = V · (cos t/√|λᵢ|, sin t/√|λⱼ|, 1/√|λ_k|) (in the order i, j, k) runs once
    round the conic for t ∈ [0, 2π).  Returns (B, conic_valid) with x(t) = B @ (cos t, sin t, 1).
    """
    lam, V = np.linalg.eigh(parts.Fp)
    sgn = np.sign(lam)
    # index of the odd-signed eigenvalue: the middle one's sign is shared by one neighbour
    odd = np.where(sgn[..., 1] == sgn[..., 0], 2, 0)
    order = np.where(odd[..., None] == 2, np.array([0, 1, 2]), np.array([1, 2, 0]))
    lam_o = np.take_along_axis(lam, order, axis=-1)
    V_o = np.take_along_axis(V, order[..., None, :], axis=-1)
    scale = np.abs(lam).max(axis=-1)
    ok = (np.abs(lam_o) > 1e-12 * scale[..., None]).all(axis=-1) & parts.valid
    ok &= np.sign(lam_o[..., 0]) == np.sign(lam_o[..., 1])
    ok &= np.sign(lam_o[..., 2]) != np.sign(lam_o[..., 0])
    inv_sqrt = 1.0 / np.sqrt(np.where(ok[..., None], np.abs(lam_o), 1.0))
    B = V_o * inv_sqrt[..., None, :]
    return B, ok


def h3_from_conic(B: np.ndarray, t) -> np.ndarray:
    """The conic point x(t) = B (cos t, sin t, 1) of :func:`conic_basis`."""
    t = np.asarray(t, dtype=float)
    y = np.stack([np.cos(t), np.sin(t), np.ones_like(t)], axis=-1)
    return _mv(B, y)


def conic_angle_from_h3(B: np.ndarray, h3) -> np.ndarray:
    """The angle t ∈ [0, 2π) of a conic point h3 (inverse of :func:`h3_from_conic`)."""
    y = np.linalg.solve(B, np.asarray(h3, dtype=float)[..., None])[..., 0]
    return np.mod(np.arctan2(y[..., 1] / y[..., 2], y[..., 0] / y[..., 2]), 2 * np.pi)


# ----------------------------------------------------------------------------------------------------------
# §3.1 steps 1–4: (κ, θ, γ) → H → ω* → K


def _null_vector_3x2(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit (σ1, σ2) minimising |σ1 a + σ2 b|: the smaller eigenvector of the 2×2 Gram matrix, closed form."""
    aa, ab, bb = _dot(a, a), _dot(a, b), _dot(b, b)
    # eigenvector of [[aa, ab], [ab, bb]] for the smaller eigenvalue λ = (aa+bb)/2 − sqrt(((aa−bb)/2)² + ab²)
    half = 0.5 * (aa - bb)
    root = np.sqrt(half**2 + ab**2)
    # two algebraically equal forms; take the better-conditioned one per sample
    x1, y1 = -ab, half + root  # from row 1: (aa − λ) x + ab y = 0
    x2, y2 = -(root - half), ab  # from row 2: ab x + (bb − λ) y = 0, sign-aligned with form 1
    use1 = np.abs(x1) + np.abs(y1) >= np.abs(x2) + np.abs(y2)
    x, y = np.where(use1, x1, x2), np.where(use1, y1, y2)
    n = np.hypot(x, y)
    degenerate = n == 0  # a ∥ b with equal Gram entries: any vector; take (1, 0)
    n = np.where(degenerate, 1.0, n)
    return np.where(degenerate, 1.0, x / n), np.where(degenerate, 0.0, y / n)


def screw_columns(parts: FundamentalParts, h3u, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """§3.1 steps 1–3: φh1, φh2, σ2·h̲3 (= φγh3) and h̲3 from a conic point h̲3 and θ; γ is not needed yet.

    Step 0 (Eq. 13): h̲1 = (F⁺m) × (F⁺h̲3).
    Step 1: (σ1, σ2) = null vector of [F⁺h̲1, −F⁻h̲3] (it is (1/s1, γ/s3) up to φ).
    Step 2: φ from φF⁺h̲3 = σ1(1 − cos θ)(h̲1 × h̲3) by least squares.
    Step 3: φh2 = (φm − σ2 cos θ h̲3) / sin θ.
    """
    h3u = np.asarray(h3u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    h3u = h3u / np.linalg.norm(h3u, axis=-1, keepdims=True)
    Fp_m = _mv(parts.Fp, parts.m)
    Fp_h3 = _mv(parts.Fp, h3u)
    h1u = np.cross(Fp_m, Fp_h3)
    h1u = h1u / np.maximum(np.linalg.norm(h1u, axis=-1, keepdims=True), 1e-300)
    sig1, sig2 = _null_vector_3x2(_mv(parts.Fp, h1u), -_mv(parts.Fm, h3u))
    c, s = np.cos(theta), np.sin(theta)
    rhs = np.cross(h1u, h3u)
    phi = sig1 * (1 - c) * _dot(Fp_h3, rhs) / np.maximum(_dot(Fp_h3, Fp_h3), 1e-300)
    phi_h1 = sig1[..., None] * h1u
    phi_h2 = (phi[..., None] * parts.m - (sig2 * c)[..., None] * h3u) / s[..., None]
    return phi_h1, phi_h2, sig2[..., None] * h3u, h3u


def H_from_screw(parts: FundamentalParts, h3u, theta, gamma) -> np.ndarray:
    """§3.1 steps 1–4: H ≅ [φh1, φh2, φh3] with φh3 = σ2 h̲3 / γ (step 4)."""
    phi_h1, phi_h2, sig2_h3, _ = screw_columns(parts, h3u, theta)
    gamma = np.asarray(gamma, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi_h3 = sig2_h3 / gamma[..., None]
    return np.stack([phi_h1, phi_h2, phi_h3], axis=-1)


def K_from_omega(omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper-triangular K with ω* = K Kᵀ and K₃₃ = 1 (closed-form 3×3 'upper Cholesky'), and a validity mask.

    Eq. 10: ω* = H Hᵀ = K Kᵀ.  Invalid (no real K) where ω* is not positive definite or not finite.
    """
    w = np.asarray(omega, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        f2 = w[..., 2, 2]
        f = np.sqrt(f2)
        c, e = w[..., 0, 2] / f, w[..., 1, 2] / f
        d2 = w[..., 1, 1] - e**2
        d = np.sqrt(d2)
        b = (w[..., 0, 1] - c * e) / d
        a2 = w[..., 0, 0] - b**2 - c**2
        a = np.sqrt(a2)
        K = np.zeros(w.shape)
        K[..., 0, 0], K[..., 0, 1], K[..., 0, 2] = a / f, b / f, c / f
        K[..., 1, 1], K[..., 1, 2] = d / f, e / f
        K[..., 2, 2] = 1.0
    valid = (f2 > 0) & (d2 > 0) & (a2 > 0) & np.isfinite(K).all(axis=(-2, -1))
    K[~valid] = np.nan
    return K, valid


def K_from_screw(F, kappa, theta, gamma) -> tuple[np.ndarray, np.ndarray]:
    """(κ, θ, γ) → K for each sample (§3.1 steps 1–4 then Eq. 10); returns (K, valid).

    F, κ, θ, γ broadcast against each other; a sample is invalid when F is not a finite rank-2 matrix,
    θ ∉ (0, π), γ = 0, or ω* = HHᵀ is not positive definite.  A single bad F raises instead.
    """
    F = np.asarray(F, dtype=float)
    if F.ndim == 2:
        check_fundamental(F)
    parts = decompose_fundamental(F)
    return _K_from_h3(parts, h3_from_kappa(parts, kappa), theta, gamma)


def K_from_conic(F, t, theta, gamma) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`K_from_screw` with the bounded conic angle t ∈ [0, 2π) in place of κ."""
    F = np.asarray(F, dtype=float)
    if F.ndim == 2:
        check_fundamental(F)
    parts = decompose_fundamental(F)
    B, ok = conic_basis(parts)
    K, valid = _K_from_h3(parts, h3_from_conic(B, t), theta, gamma)
    return K, valid & ok


def _K_from_h3(parts, h3u, theta, gamma):
    theta, gamma = np.asarray(theta, float), np.asarray(gamma, float)
    with np.errstate(all="ignore"):
        H = H_from_screw(parts, h3u, theta, gamma)
        K, valid = K_from_omega(H @ np.swapaxes(H, -1, -2))
    valid = valid & parts.valid & (theta > 0) & (theta < np.pi) & (gamma != 0) & np.isfinite(gamma)
    return K, valid


# ----------------------------------------------------------------------------------------------------------
# §2: the forward model, Eq. 1–6


def fundamental_from_screw(H, theta, gamma) -> np.ndarray:
    """Eq. 4/5: F = [(1 − cos θ)h1 + sin θ h2 + γ h3]ₓ H∞, H∞ = [g1 g2 g3][h1 h2 h3]⁻¹ (Eq. 6–9)."""
    H = np.asarray(H, float)
    theta, gamma = np.asarray(theta, float), np.asarray(gamma, float)
    c, s = np.cos(theta), np.sin(theta)
    h1, h2, h3 = H[..., :, 0], H[..., :, 1], H[..., :, 2]
    G = np.stack([c[..., None] * h1 - s[..., None] * h2, s[..., None] * h1 + c[..., None] * h2, h3], axis=-1)
    Hinf = G @ np.linalg.inv(H)
    v = (1 - c)[..., None] * h1 + s[..., None] * h2 + gamma[..., None] * h3
    return skew(v) @ Hinf


def fundamental_decomposition(H, theta, gamma) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 1–3: F = F⁻ + F⁺ with F⁻ = [sin θ h2 + γ cos θ h3]ₓ and F⁺ the symmetric form of Eq. 3."""
    H = np.asarray(H, float)
    theta, gamma = np.asarray(theta, float), np.asarray(gamma, float)
    c, s = np.cos(theta), np.sin(theta)
    h1, h2, h3 = H[..., :, 0], H[..., :, 1], H[..., :, 2]
    detH = np.linalg.det(H)
    Fm = skew(s[..., None] * h2 + (gamma * c)[..., None] * h3)
    a13, a12, a23 = np.cross(h1, h3), np.cross(h1, h2), np.cross(h2, h3)

    def sym(u, v):
        return u[..., :, None] * v[..., None, :] + v[..., :, None] * u[..., None, :]

    Fp = ((1 - c) / detH)[..., None, None] * sym(a13, a12) + ((gamma * s) / detH)[..., None, None] * (
        a13[..., :, None] * a13[..., None, :] + a23[..., :, None] * a23[..., None, :]
    )
    return Fm + Fp, Fm, Fp


# ----------------------------------------------------------------------------------------------------------
# Appendix A and §3.2: rotation angle and the infinite homography


def rotation_angle_from_homography(Hinf) -> np.ndarray:
    """Eq. 19: θ = arccos(½(α / ∛γ' − 1)) with α = −trace(H∞), γ' = −det(H∞) (the constant term of Eq. 18).

    H∞ ≅ K R K⁻¹ may carry any non-zero scale; θ ∈ [0, π] (its sign is not determined, Appendix A).
    """
    Hinf = np.asarray(Hinf, float)
    alpha = -np.trace(Hinf, axis1=-2, axis2=-1)
    gamma_c = -np.linalg.det(Hinf)
    return np.arccos(np.clip(0.5 * (alpha / np.cbrt(gamma_c) - 1.0), -1.0, 1.0))


def infinite_homography_from_screw(F, kappa, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """§3.2: H∞ from F and (κ, θ) alone; returns (H∞ scaled to det 1, ξ = e_B·l12, valid).

    Re-derived from H∞h3 ≅ h3 (Eq. 14), H∞ᵀl12 ≅ l12 (Eq. 15) and H∞ ≅ G = M + e_B aᵀ (Eq. 16) (the OCR of
    Fig. 2 is garbled).  With unknowns a ∈ ℝ³ and μ, the real eigenvalue of G (G h3 = μ h3):
      rows 1–3 (Eq. 14):  e_B (h3·a) − μ h3 = −M h3
      rows 4–6 (Eq. 15):  (q + ξ a) ∥ l12, i.e.  ξ [l12]ₓ a = −[l12]ₓ q, with q = Mᵀl12, ξ = e_B·l12
      row 7 (App. C):     trace G = μ(1 + 2cos θ), i.e.  e_B·a − (1 + 2cos θ) μ = −trace M
    solved as the null vector of the homogeneous 7×5 system in (a, μ, 1).  Needs ξ ≠ 0 (γ ≠ 0): |ξ| ≪ 1
    means pure turntable motion.
    """
    F = np.asarray(F, dtype=float)
    if F.ndim == 2:
        check_fundamental(F)
    parts = decompose_fundamental(F)
    theta = np.asarray(theta, float)
    h3u = h3_from_kappa(parts, kappa)
    phi_h1, phi_h2, _, h3u = screw_columns(parts, h3u, theta)
    l12 = np.cross(phi_h1, phi_h2)
    l12 = l12 / np.linalg.norm(l12, axis=-1, keepdims=True)
    xi = _dot(parts.e, l12)
    q = np.einsum("...ji,...j->...i", parts.M, l12)
    shape = np.broadcast_shapes(parts.M.shape[:-2], theta.shape, h3u.shape[:-1])
    A = np.zeros(shape + (7, 5))
    e = np.broadcast_to(parts.e, shape + (3,))
    h3b = np.broadcast_to(h3u, shape + (3,))
    A[..., 0:3, 0:3] = e[..., :, None] * h3b[..., None, :]
    A[..., 0:3, 3] = -h3b
    A[..., 0:3, 4] = _mv(parts.M, h3b)
    Lx = skew(np.broadcast_to(l12, shape + (3,)))
    A[..., 3:6, 0:3] = xi[..., None, None] * Lx
    A[..., 3:6, 4] = _mv(Lx, np.broadcast_to(q, shape + (3,)))
    A[..., 6, 0:3] = e
    A[..., 6, 3] = -(1 + 2 * np.cos(theta))
    A[..., 6, 4] = np.trace(parts.M, axis1=-2, axis2=-1)
    _, sv, Vt = np.linalg.svd(A)
    x = Vt[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        a = x[..., 0:3] / x[..., 4:5]
        G = parts.M + e[..., :, None] * a[..., None, :]
        G = G / np.cbrt(np.linalg.det(G))[..., None, None]
    valid = np.isfinite(G).all(axis=(-2, -1)) & (np.abs(xi) > 1e-12) & parts.valid
    return G, xi, valid


# ----------------------------------------------------------------------------------------------------------
# The inverse, for tests: ordinary poses → screw motion → true (κ, θ, γ)


@dataclass(frozen=True)
class ScrewMotion:
    """The screw taking camera A to camera B and the world frame of §2.

    axis: unit direction of the screw axis (world); point: the foot of camera A's centre on the axis;
    radius: distance of camera A's centre to the axis; theta ∈ (0, π); gamma: rise along the axis in units of
    radius; W: rows = the §2 frame's x, y, z axes in world coordinates; R_A: camera A's world-to-camera rotation
    in the §2 frame (H = K R_A).  A point X (world) has §2 coordinates W (X − point) / radius.
    """

    axis: np.ndarray
    point: np.ndarray
    radius: float
    theta: float
    gamma: float
    W: np.ndarray
    R_A: np.ndarray


def rotation_angle_axis(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle θ ∈ [0, π] and unit axis of a stack of rotations (the axis oriented so that θ ≥ 0).

    Where the skew part vanishes (θ ≈ 0 or π) the axis is the eigenvector of the symmetric part
    (R + Rᵀ)/2 = cos θ I + (1 − cos θ) a aᵀ with the largest eigenvalue.
    """
    R = np.asarray(R, dtype=float)
    cos_t = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    n = np.linalg.norm(w, axis=-1, keepdims=True)
    axis = w / np.maximum(n, 1e-300)
    flat = n[..., 0] <= 1e-8
    if np.any(flat):
        S = 0.5 * (R[flat] + np.swapaxes(R[flat], -1, -2))
        axis[flat] = np.linalg.eigh(S)[1][..., :, -1]
    return np.arccos(cos_t), axis


def screw_from_poses(R1, t1, R2, t2) -> ScrewMotion:
    """The screw transform between two cameras with the same K, given world-to-camera poses (R, t).

    The rigid motion taking camera 1 to camera 2 is C2 = Q C1 + d with Q = R2ᵀR1 (so that R2 = R1 Qᵀ).
    """
    R1, R2 = np.asarray(R1, float), np.asarray(R2, float)
    C1, C2 = -R1.T @ np.asarray(t1, float), -R2.T @ np.asarray(t2, float)
    Q = R2.T @ R1
    theta, axis = rotation_angle_axis(Q)
    theta = float(theta)
    if theta < 1e-9:
        raise ScrewcalError("the two cameras have the same orientation: no screw axis (pure translation)")
    d = C2 - Q @ C1
    rise = float(axis @ d)
    # a point p on the axis: (I − Q) p = d − rise·axis, solved in the plane orthogonal to the axis
    p = np.linalg.lstsq(np.eye(3) - Q, d - rise * axis, rcond=None)[0]
    p = p - axis * (axis @ p)
    foot = p + axis * (axis @ (C1 - p))
    radial = C1 - foot
    radius = float(np.linalg.norm(radial))
    if radius < 1e-12 * max(1.0, np.linalg.norm(C1)):
        raise ScrewcalError("camera A lies on the screw axis: the §2 frame is undefined")
    x = radial / radius
    W = np.stack([x, np.cross(axis, x), axis])
    return ScrewMotion(axis=axis, point=foot, radius=radius, theta=theta, gamma=rise / radius, W=W,
                       R_A=R1 @ W.T)


def true_screw_parameters(F, K, R1, t1, R2, t2) -> dict:
    """The true (κ, t, θ, γ, h3) of a pair for a given F of that pair (κ depends on F's scale and on M)."""
    F = check_fundamental(F)
    sm = screw_from_poses(R1, t1, R2, t2)
    H = np.asarray(K, float) @ sm.R_A
    h3 = H[:, 2]
    parts = decompose_fundamental(F)
    B, _ = conic_basis(parts)
    return {
        "kappa": float(kappa_from_h3(parts, h3)),
        "t": float(conic_angle_from_h3(B, h3)),
        "theta": sm.theta,
        "gamma": sm.gamma,
        "h3": h3,
        "H": H,
        "screw": sm,
    }
