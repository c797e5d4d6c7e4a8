"""The one exception type the package raises for bad input (a ValueError, so callers may catch either)."""


class ScrewcalError(ValueError):
    """Bad input or data that cannot be calibrated; the message is one line naming the problem."""
