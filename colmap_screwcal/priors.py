"""Priors of :func:`colmap_screwcal.calibrate`: knowledge that shrinks the search (§4, end).

A prior is one object with up to four contributions (override what applies, see :class:`Prior`):

* ``fixed()``       coordinates of v it fixes: they leave the search and the refinement (ZeroSkew, UnitAspect);
* ``restrict()``    a narrower search box for the voting (the Gaussian priors: mean ± 3σ);
* ``known_angles()`` rotation angles fed into the retraction (RotationAngles);
* ``residuals()``   rows added to the refinement's least squares (and ``jacobian()`` for their rows, or None
                    to let the refinement difference them).

Adding a prior is one new subclass.  The Gaussian priors' rows are (value − mean)/σ × unit, where ``unit`` is
the robust scale of the data residuals, so that a 1σ deviation costs as much as a typical pair's residual.

v are the K-space coordinates (log fx, log(fy/fx), skew/fx, cx, cy) of colmap_screwcal.kspace, in normalised
image units (pixels / max(w, h), origin at the image centre).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import screw_transform as st
from .calibration_options import CalibrationOptions
from .errors import ScrewcalError
from .kspace import K_of_v
from .retraction import retract, select_parts

__all__ = ["Prior", "PriorContext", "ZeroSkew", "UnitAspect", "PrincipalPoint", "RotationAngles", "FocalLength",
           "SearchSpace", "search_space"]

# indices of the coordinates v
_LOG_FX, _LOG_ASPECT, _SKEW, _CX, _CY = range(5)


@dataclass(frozen=True)
class PriorContext:
    """What a prior may need to know about the data it is applied to."""

    image_size: tuple[float, float]  # (w, h) in pixels
    n_pairs: int  # number of fundamental matrices
    parts: st.FundamentalParts  # the normalised F's decomposed, batch shape (n_pairs,)
    conic: tuple  # retraction.conic_frame(parts)
    options: CalibrationOptions

    @property
    def scale(self) -> float:
        """Pixels per normalised image unit, max(w, h)."""
        return float(max(self.image_size))

    def normalised_point(self, x_px: float, y_px: float) -> np.ndarray:
        """A pixel position in normalised image coordinates, shape (2,)."""
        w, h = self.image_size
        return (np.asarray((x_px, y_px), float) - [w / 2, h / 2]) / self.scale


class Prior:
    """Base class of the priors.  Every method has a neutral default; a prior overrides what it contributes."""

    def check(self, ctx: PriorContext) -> None:
        """Raise ScrewcalError if the prior does not fit the data (e.g. names a pair that does not exist)."""

    def fixed(self) -> dict[int, float]:
        """{index of v: value} of the coordinates this prior fixes."""
        return {}

    def restrict(self, box: np.ndarray, ctx: PriorContext) -> np.ndarray:
        """The search box (5, 2) of the voting, narrowed by this prior (return a new array)."""
        return box

    def known_angles(self, ctx: PriorContext) -> dict[int, float]:
        """{pair index: rotation angle θ in radians} known from this prior."""
        return {}

    def residuals(self, v: np.ndarray, ctx: PriorContext, unit: float) -> np.ndarray:
        """Rows (k,) added to the refinement at coordinates v (5,); ``unit`` is the data residuals' robust scale."""
        return np.zeros(0)

    def jacobian(self, v: np.ndarray, ctx: PriorContext, unit: float) -> np.ndarray | None:
        """∂residuals/∂v (k, 5), or None: the refinement then takes forward differences."""
        return None


def _narrow(box: np.ndarray, dims: slice, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """box with [lo, hi] intersected into the rows ``dims``; where the intersection is empty, [lo, hi] itself
    (the prior is trusted over the plausible box)."""
    box = box.copy()
    box[dims, 0] = np.maximum(box[dims, 0], lo)
    box[dims, 1] = np.minimum(box[dims, 1], hi)
    box[dims] = np.where(box[dims, :1] < box[dims, 1:], box[dims], np.stack([lo, hi], 1))
    return box


def _positive(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScrewcalError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise ScrewcalError(f"{name} must be a positive number, got {value!r}")
    return x


def _finite(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScrewcalError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(x):
        raise ScrewcalError(f"{name} must be a finite number, got {value!r}")
    return x


@dataclass(frozen=True)
class ZeroSkew(Prior):
    """skew = 0 (rectangular pixels): removes one dimension."""

    def fixed(self) -> dict[int, float]:
        return {_SKEW: 0.0}


@dataclass(frozen=True)
class UnitAspect(Prior):
    """fy = fx (square pixels when combined with ZeroSkew): removes one dimension."""

    def fixed(self) -> dict[int, float]:
        return {_LOG_ASPECT: 0.0}


@dataclass(frozen=True)
class PrincipalPoint(Prior):
    """A Gaussian prior on the principal point (cx, cy) in pixels with std ``sigma_px`` pixels (None:
    ``CalibrationOptions.principal_point_sigma`` × max(w, h), by default 2 %).  Narrows the search to ± 3σ."""

    cx: float
    cy: float
    sigma_px: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "cx", _finite("PrincipalPoint cx", self.cx))
        object.__setattr__(self, "cy", _finite("PrincipalPoint cy", self.cy))
        if self.sigma_px is not None:
            object.__setattr__(self, "sigma_px", _positive("PrincipalPoint sigma_px", self.sigma_px))

    def _mean_sigma(self, ctx: PriorContext) -> tuple[np.ndarray, float]:
        s = ctx.scale
        return ctx.normalised_point(self.cx, self.cy), (self.sigma_px or ctx.options.principal_point_sigma * s) / s

    def restrict(self, box: np.ndarray, ctx: PriorContext) -> np.ndarray:
        c, sigma = self._mean_sigma(ctx)
        k = ctx.options.prior_box_sigmas
        return _narrow(box, slice(_CX, _CY + 1), c - k * sigma, c + k * sigma)

    def residuals(self, v: np.ndarray, ctx: PriorContext, unit: float) -> np.ndarray:
        c, sigma = self._mean_sigma(ctx)
        return (v[_CX:_CY + 1] - c) / sigma * unit


@dataclass(frozen=True)
class FocalLength(Prior):
    """A Gaussian prior on the focal length fx = ``f_px`` ± ``sigma_px`` pixels (e.g. from EXIF); fy follows
    through the aspect.  For data whose F's leave the focal undetermined (e.g. all optical axes through one
    point).  Narrows the search to ± 3σ."""

    f_px: float
    sigma_px: float

    def __post_init__(self):
        object.__setattr__(self, "f_px", _positive("FocalLength f_px", self.f_px))
        object.__setattr__(self, "sigma_px", _positive("FocalLength sigma_px", self.sigma_px))

    def restrict(self, box: np.ndarray, ctx: PriorContext) -> np.ndarray:
        f, sigma = self.f_px / ctx.scale, self.sigma_px / ctx.scale
        k = ctx.options.prior_box_sigmas
        lo = np.log(f - k * sigma) if f > k * sigma else -np.inf
        return _narrow(box, slice(_LOG_FX, _LOG_FX + 1), np.array([lo]), np.array([np.log(f + k * sigma)]))

    def residuals(self, v: np.ndarray, ctx: PriorContext, unit: float) -> np.ndarray:
        return np.array([(np.exp(v[_LOG_FX]) - self.f_px / ctx.scale) / (self.sigma_px / ctx.scale) * unit])

    def jacobian(self, v: np.ndarray, ctx: PriorContext, unit: float) -> np.ndarray:
        J = np.zeros((1, 5))
        J[0, _LOG_FX] = np.exp(v[_LOG_FX]) / (self.sigma_px / ctx.scale) * unit
        return J


@dataclass(frozen=True)
class RotationAngles(Prior):
    """Known rotation angles {pair index: θ in radians, 0 < θ < π} (e.g. from a turntable's encoder): fed into
    the retraction (the manifolds lose a dimension) and, in the refinement, rows θ(K) − θ in radians."""

    angles: Mapping[int, float] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.angles, Mapping):
            raise ScrewcalError("RotationAngles takes a {pair index: angle} mapping, "
                                f"got {type(self.angles).__name__}")
        clean = {}
        for k, th in self.angles.items():
            try:
                ok = float(int(k)) == float(k) and 0 < float(th) < np.pi
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ScrewcalError(f"rotation-angle prior {k}: {th} must name a pair index and lie in (0, π)")
            clean[int(k)] = float(th)
        object.__setattr__(self, "angles", dict(sorted(clean.items())))

    def check(self, ctx: PriorContext) -> None:
        for k, th in self.angles.items():
            if not 0 <= k < ctx.n_pairs:
                raise ScrewcalError(f"rotation-angle prior {k}: {th} must name a pair index and lie in (0, π)")

    def known_angles(self, ctx: PriorContext) -> dict[int, float]:
        return dict(self.angles)

    def residuals(self, v: np.ndarray, ctx: PriorContext, unit: float) -> np.ndarray:
        if not self.angles:
            return np.zeros(0)
        idx = np.fromiter(self.angles, dtype=np.int64)
        theta = np.fromiter(self.angles.values(), dtype=float)
        _, _, th, _, _ = retract(select_parts(ctx.parts, idx), K_of_v(v)[None],
                                 conic=tuple(c[idx] for c in ctx.conic), min_theta=ctx.options.min_rotation_angle)
        return np.nan_to_num(th - theta, nan=ctx.options.rotation_prior_failed_residual)


# ----------------------------------------------------------------------------------------------------------
# The search space the priors leave


@dataclass(frozen=True)
class SearchSpace:
    """What is searched: the voting box, the free coordinates, the fixed values, the known angles."""

    box: np.ndarray  # (5, 2) [low, high] in v of the voting's first volume, narrowed by the priors
    free: np.ndarray  # (5,) bool: the coordinates searched and refined
    fixed_value: np.ndarray  # (5,) the value of each fixed coordinate (0 where free)
    theta_known: np.ndarray  # (n_pairs,) known rotation angle per pair, NaN where unknown
    priors: tuple[Prior, ...]  # all priors, in the order given
    context: PriorContext

    @property
    def lower(self) -> np.ndarray:
        """(5,) lower corner of the first volume, fixed coordinates at their value."""
        return np.where(self.free, self.box[:, 0], self.fixed_value)

    @property
    def upper(self) -> np.ndarray:
        """(5,) upper corner of the first volume, fixed coordinates at their value."""
        return np.where(self.free, self.box[:, 1], self.fixed_value)

    @property
    def skew_and_aspect_fixed(self) -> bool:
        return not (self.free[_LOG_ASPECT] or self.free[_SKEW])

    def full_v(self, x: np.ndarray) -> np.ndarray:
        """The coordinates v (5,) of the free coordinates x (n_free,)."""
        v = self.fixed_value.copy()
        v[self.free] = x
        return v


def search_space(priors: Sequence[Prior], ctx: PriorContext) -> SearchSpace:
    """The search space of the priors (checked against the data).

    Args:
        priors: prior objects (instances of :class:`Prior` subclasses).
        ctx: the data they apply to.
    Returns:
        SearchSpace.
    """
    if priors is None:
        priors = ()
    if isinstance(priors, (Prior, Mapping, str)) or not isinstance(priors, Sequence):
        raise ScrewcalError("priors must be a sequence of prior objects (ZeroSkew(), UnitAspect(), "
                            f"PrincipalPoint(...), RotationAngles(...), FocalLength(...)), got {type(priors).__name__}")
    for p in priors:
        if not isinstance(p, Prior):
            raise ScrewcalError(f"unknown prior {p!r}: use ZeroSkew, UnitAspect, PrincipalPoint, RotationAngles, "
                                "FocalLength or a subclass of Prior")
        p.check(ctx)
    box = np.asarray(ctx.options.search_box, float).copy()
    free = np.ones(5, bool)
    fixed_value = np.zeros(5)
    theta_known = np.full(ctx.n_pairs, np.nan)
    for p in priors:
        for k, value in p.fixed().items():
            if not free[k] and fixed_value[k] != value:
                raise ScrewcalError(f"priors fix coordinate {k} of K at two values ({fixed_value[k]} and {value})")
            free[k], fixed_value[k] = False, value
        for k, th in p.known_angles(ctx).items():
            if np.isfinite(theta_known[k]) and theta_known[k] != th:
                raise ScrewcalError(f"rotation-angle prior {k}: given twice ({theta_known[k]} and {th})")
            theta_known[k] = th
        box = p.restrict(box, ctx)
    return SearchSpace(box=box, free=free, fixed_value=fixed_value, theta_known=theta_known, priors=tuple(priors),
                       context=ctx)
