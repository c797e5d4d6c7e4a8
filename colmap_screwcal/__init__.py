"""colmap-screwcal: full-K self-calibration of COLMAP databases from screw-transform manifolds."""

__version__ = "0.1.0"
