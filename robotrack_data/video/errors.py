"""The error of :mod:`robotrack_data.video`."""

from robotrack_data.errors import RtdError


class VideoError(RtdError):
    """A video cannot be written or read: bad frames or settings, a missing, foreign or truncated file."""
