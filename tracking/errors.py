"""The error types of the tracker's stages: ``rtd track`` (and ``--follow``), ``rtd fuse``, ``rtd label`` and
the occluder descriptions they read. (Segmenters: :mod:`tracking.segment.errors`; calibration:
:mod:`tracking.calibrate.errors`.)"""

from __future__ import annotations

from robotrack_data.errors import RtdError


class TrackError(RtdError):
    """Bad input to the tracker (masks, initial pose, cameras)."""


class TrackConfigError(TrackError, ValueError):
    """A bad tracker parameter (:class:`~tracking.config.TrackerConfig`, the thread count, an occluder on no
    link of the robot), naming it (``param``); a :class:`ValueError` too, as these checks raised before."""


class FusionError(RtdError):
    """Tracks that cannot be fused (other sequences, the same direction, no diagnostics)."""


class LabelError(RtdError):
    """Bad input to ``rtd label``: the pose source, masks, cameras, parameters."""


class OccluderError(RtdError):
    """A bad occluder description."""
