"""colmap-screwcal: full-K self-calibration of COLMAP databases from screw-transform manifolds."""

from .errors import ScrewcalError
from .manifold_intersection import Calibration, Priors, ScrewcalWarning, calibrate

__version__ = "0.1.0"
__all__ = ["Calibration", "Priors", "ScrewcalError", "ScrewcalWarning", "calibrate", "__version__"]
