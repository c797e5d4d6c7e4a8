"""Image sizes and the normalised image coordinates the calibration works in (NOTES.md: pixels make K-space
voxels meaningless; centre the image and divide by max(w, h))."""

from __future__ import annotations

import numpy as np

from .errors import ScrewcalError

__all__ = ["COLMAP_FOCAL_FACTOR", "check_image_size", "colmap_guess_K", "normalising_transform"]

#: COLMAP's focal guess for a camera without a prior, a factor of max(w, h) (ImageReaderOptions.
#: default_focal_length_factor).
COLMAP_FOCAL_FACTOR = 1.2


def check_image_size(image_size) -> tuple[float, float]:
    """(width, height) as floats, or ScrewcalError naming the problem."""
    try:
        w, h = (float(v) for v in image_size)
    except (TypeError, ValueError):
        raise ScrewcalError(f"image_size must be (width, height), got {image_size!r}") from None
    if not (np.isfinite(w) and np.isfinite(h) and w > 0 and h > 0):
        raise ScrewcalError(f"image_size must be two positive numbers, got {image_size!r}")
    return w, h


def normalising_transform(image_size) -> np.ndarray:
    """T mapping normalised image coordinates to pixels: x_pix = T x_n, x_n = (x_pix − centre)/max(w, h)."""
    w, h = check_image_size(image_size)
    s = max(w, h)
    return np.array([[s, 0.0, w / 2], [0.0, s, h / 2], [0.0, 0.0, 1.0]])


def colmap_guess_K(image_size) -> np.ndarray:
    """COLMAP's own starting K for an image of ``image_size`` (w, h): f = 1.2·max(w, h), centred principal point
    (w/2, h/2), no skew."""
    w, h = check_image_size(image_size)
    f = COLMAP_FOCAL_FACTOR * max(w, h)
    return np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
