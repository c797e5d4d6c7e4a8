"""colmap-screwcal: full-K self-calibration of COLMAP databases from screw-transform manifolds."""

# before anything imports pycolmap: the system's libz loaded by pycolmap breaks every compression in the process
# (the figure's PNG aborts it; zlib_order's docstring)
import zlib  # isort: skip

del zlib  # loading it is what matters, not the name

from .calibration_options import CalibrationOptions
from .errors import ScrewcalError
from .manifold_intersection import Calibration, ScrewcalWarning, calibrate
from .priors import FocalLength, PrincipalPoint, Prior, RotationAngles, UnitAspect, ZeroSkew

__version__ = "0.1.0"
__all__ = ["Calibration", "CalibrationOptions", "FocalLength", "PrincipalPoint", "Prior", "RotationAngles",
           "ScrewcalError", "ScrewcalWarning", "UnitAspect", "ZeroSkew", "calibrate", "__version__"]
