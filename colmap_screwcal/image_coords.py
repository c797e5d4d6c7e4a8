"""Image sizes and the normalised image coordinates the calibration works in (NOTES.md: pixels make K-space
voxels meaningless; centre the image and divide by max(w, h))."""

from __future__ import annotations

import numpy as np

from .errors import ScrewcalError

__all__ = ["check_image_size", "normalising_transform"]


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
