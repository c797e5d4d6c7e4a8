"""Every tuned constant of :func:`colmap_screwcal.calibrate`, named, with its meaning and default.

In the spirit of PoseLib's RansacOptions/BundleOptions and COLMAP's ``Options::Check()``: the defaults are the
values the benchmarks (docs/bench_synthetic.md, docs/robustness.md) were measured with; :meth:`check` raises
ScrewcalError with a one-line message for an invalid value.

Units: "v" are the K-space coordinates (log fx, log(fy/fx), skew/fx, cx, cy) of colmap_screwcal.kspace, in
normalised image units (pixels / max(w, h), origin at the image centre).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field, fields

import numpy as np

from .errors import ScrewcalError

__all__ = ["CalibrationOptions", "SEARCH_BOX"]

#: Plausible cameras, in v = (log fx, log(fy/fx), skew/fx, cx, cy), normalised image units: fields of view from
#: ~11° to ~130°, aspect within ±35 %, skew below 30 % of f, principal point anywhere inside the image.
SEARCH_BOX = np.array(
    [[np.log(0.22), np.log(5.0)], [-0.3, 0.3], [-0.3, 0.3], [-0.5, 0.5], [-0.5, 0.5]]
)

_LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


@dataclass
class CalibrationOptions:
    """Options of :func:`colmap_screwcal.calibrate`, grouped by stage.  Construct with keywords, e.g.
    ``CalibrationOptions(bins=5, refine=False)``; :func:`calibrate` calls :meth:`check`."""

    # --- search space from the priors
    search_box: np.ndarray = field(default_factory=SEARCH_BOX.copy)
    """(5, 2) [low, high] of the first search volume V in v (§4 step 1); also bounds the refinement."""
    prior_box_sigmas: float = 3.0
    """A Gaussian prior (principal point, focal length) narrows the search box to its mean ± this many σ."""
    principal_point_sigma: float = 0.02
    """σ of a PrincipalPoint prior given without ``sigma_px``, as a fraction of max(w, h)."""

    # --- voting and zoom (§4 steps 2–6)
    max_voting_pairs: int = 24
    """At most this many manifolds vote (spread over the images); the refinement uses every pair."""
    bins: int = 4
    """Voxels per free dimension of the volume V at every level (§4 step 2: bins⁵ voxels)."""
    samples_per_level: int | None = None
    """Draws per manifold per level; None: ``sample_budget // voting pairs`` clipped to the range below."""
    sample_budget: int = 6000
    """Total draws per level over all voting manifolds, when ``samples_per_level`` is None."""
    min_samples_per_level: int = 300
    """Lower clip of the draws per manifold per level (``samples_per_level`` None)."""
    max_samples_per_level: int = 600
    """Upper clip of the draws per manifold per level (``samples_per_level`` None)."""
    first_level_oversampling: int = 8
    """Level 0 (the whole plausible box) draws this many times more samples."""
    local_fraction: float = 0.5
    """Share of a level's draws made near the manifold's own samples of the previous level (local sketching)."""
    local_jitter: float = 0.25
    """Local draws are uniform within ± this fraction of the half-width around a previous sample."""
    fixed_tolerance_floor: float = 1e-6
    """A retracted sample must land within one voxel (at least this, in v) of the prior-fixed coordinates."""
    min_rotation_angle: float = 1e-4
    """A pair whose rotation angle (radians) at K is below this gives no screw (its retraction is invalid)."""
    max_levels: int = 9
    """Most zoom levels (§4 step 6)."""
    zoom_min_votes: int = 3
    """The zoom stops (noise floor) when the winning voxel holds fewer manifolds than this ..."""
    zoom_min_vote_fraction: float = 0.4
    """... or than this fraction of the voting manifolds."""
    zoom_factor: float = 0.5
    """Each level's volume has this times the half-width of the previous one (§4 step 5: half the size)."""
    stop_half_width_principal_point: float = 0.008
    """The zoom stops once the half-width in cx and cy (normalised units) is below this ..."""
    stop_half_width_log_focal: float = 0.016
    """... and the half-width in log fx is below this."""

    # --- hyperplane intersection (§4 linearisation)
    hyperplane_min_samples_per_dimension: int = 3
    """A manifold enters the intersection with at least this many samples per free dimension in the volume."""
    hyperplane_max_offset: float = 4.0
    """An intersection farther than this many half-widths from the last winner is replaced by the winner."""
    fallback_focal: float = 1.2
    """When no manifold reaches the volume, the start is fx = fy = this × max(w, h) (COLMAP's default guess)."""

    # --- robust refinement (beyond the paper)
    refine: bool = True
    """Refine by robust nonlinear least squares on every pair's Mendonça–Cipolla residual."""
    loss: str = "cauchy"
    """scipy.optimize.least_squares loss of the refinement."""
    extra_starts: int = 2
    """Besides the intersection point, the refinement also starts from the zoom centres of levels 1 .. this."""
    start_cost_margin: float = 1e-15
    """A later start replaces the best so far only if its cost is lower by more than this."""
    bound_margin: float = 0.1
    """The refinement stays in the search box enlarged by this fraction of its width on each side."""
    xtol: float = 1e-12
    """least_squares xtol."""
    ftol: float = 1e-12
    """least_squares ftol."""
    gtol: float = 1e-12
    """least_squares gtol."""
    max_evaluations_per_parameter: int = 30
    """least_squares max_nfev = this × the number of free parameters."""
    prior_difference_step: float = 1e-7
    """Forward-difference step (in v) of the Jacobian rows of priors that give no analytic Jacobian."""
    mad_to_sigma: float = 1.4826
    """Robust scale: σ = this × the median absolute residual (the MAD of a Gaussian)."""
    min_residual_scale: float = 1e-12
    """Floor of the robust scale (the loss's f_scale and the unit of the Gaussian priors)."""
    outlier_sigmas: float = 4.0
    """A pair is an outlier when its residual exceeds this many robust σ of the inliers ..."""
    outlier_min_threshold: float = 1e-9
    """... and exceeds this (noise-free data reject nothing)."""
    outlier_iterations: int = 3
    """Most rounds of outlier rejection and refit."""
    min_inlier_pairs: int = 2
    """When fewer inliers than this remain, the pairs with the smallest residuals are kept instead ..."""
    fallback_inlier_fraction: float = 0.5
    """... this fraction of them (at least ``min_inlier_pairs``)."""
    rotation_prior_failed_residual: float = 1.0
    """Residual (radians) of a RotationAngles prior row where the retraction gives no angle."""

    # --- uncertainty (covariance)
    covariance_difference_step: float = 1e-6
    """Central-difference step (in v) of d(K in pixels)/dv, to carry the covariance to pixels."""
    degeneracy_ratio: float = 1e-6
    """A direction of K is undetermined when the Jacobian's smallest singular value is below this × its largest."""

    # --- assessment (confidence, degeneracy, warnings)
    min_pairs: int = 3
    """Fewer usable pairs than this determine K only with skew and aspect fixed (ZeroSkew and UnitAspect)."""
    confidence_focal_scale: float = 0.02
    """confidence = inlier fraction × exp(−(relative std of fx) / this)."""
    focal_warning_rel_std: float = 0.05
    """Warn that the focal length is poorly determined above this relative std of fx."""
    outlier_warning_fraction: float = 0.5
    """Warn about outliers when fewer than this fraction of the pairs are inliers."""
    principal_point_determined_fraction: float = 0.02
    """The principal point counts as determined when the std of cx and of cy is below this × the width."""

    def check(self) -> None:
        """Raise ScrewcalError (one line, naming the field) if any option is invalid."""
        box = np.asarray(self.search_box, dtype=float) if _is_array_like(self.search_box) else None
        if box is None or box.shape != (5, 2) or not np.all(np.isfinite(box)) or not np.all(box[:, 0] < box[:, 1]):
            _fail("search_box", "a finite (5, 2) array of [low, high] with low < high", self.search_box)
        for name in ("max_voting_pairs", "sample_budget", "min_samples_per_level", "first_level_oversampling",
                     "max_levels", "zoom_min_votes", "hyperplane_min_samples_per_dimension",
                     "max_evaluations_per_parameter", "outlier_iterations", "min_inlier_pairs", "min_pairs"):
            _check_int(self, name, 1)
        _check_int(self, "bins", 2)
        _check_int(self, "extra_starts", 0)
        _check_int(self, "max_samples_per_level", self.min_samples_per_level)
        if self.samples_per_level is not None:
            _check_int(self, "samples_per_level", 2)
        for name in ("prior_box_sigmas", "principal_point_sigma", "local_jitter", "fixed_tolerance_floor",
                     "stop_half_width_principal_point", "stop_half_width_log_focal", "hyperplane_max_offset",
                     "fallback_focal", "xtol", "ftol", "gtol", "prior_difference_step", "mad_to_sigma",
                     "min_residual_scale", "outlier_sigmas", "covariance_difference_step", "confidence_focal_scale",
                     "focal_warning_rel_std", "principal_point_determined_fraction"):
            _check_float(self, name, low=0.0, low_open=True)
        for name in ("min_rotation_angle", "start_cost_margin", "bound_margin", "outlier_min_threshold",
                     "rotation_prior_failed_residual"):
            _check_float(self, name, low=0.0)
        for name in ("local_fraction", "zoom_min_vote_fraction", "outlier_warning_fraction",
                     "fallback_inlier_fraction", "degeneracy_ratio"):
            _check_float(self, name, low=0.0, high=1.0)
        _check_float(self, "zoom_factor", low=0.0, high=1.0, low_open=True, high_open=True)
        if not isinstance(self.refine, (bool, np.bool_)):
            _fail("refine", "True or False", self.refine)
        if self.loss not in _LOSSES:
            _fail("loss", f"one of {', '.join(_LOSSES)}", self.loss)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The names of all options."""
        return tuple(f.name for f in fields(cls))


def _is_array_like(x) -> bool:
    try:
        np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def _fail(name: str, what: str, value) -> None:
    shown = " ".join(repr(value).split())  # one line, also for arrays
    if len(shown) > 80:
        shown = shown[:77] + "..."
    raise ScrewcalError(f"CalibrationOptions.{name} must be {what}, got {shown}")


def _check_int(opts: CalibrationOptions, name: str, low: int) -> None:
    value = getattr(opts, name)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < low:
        _fail(name, f"an integer >= {low}", value)


def _check_float(opts: CalibrationOptions, name: str, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False) -> None:
    value = getattr(opts, name)
    ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and np.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        lo = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
        hi = "" if high is None else f"{'<' if high_open else '<='} {high:g}"
        _fail(name, " ".join(["a finite number", lo, "and" if lo and hi else "", hi]).replace("  ", " ").strip(),
              value)
