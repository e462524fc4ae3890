"""The one error type of ``rtd calibrate``."""

from __future__ import annotations

from robotrack_data.errors import RtdError


class CalibrationError(RtdError):
    """Bad input to the calibration (frames, masks, depth, bag) or a registration that cannot succeed."""
