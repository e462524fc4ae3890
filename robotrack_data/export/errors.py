"""The error types of ``rtd export``: LeRobot datasets (and their video remux) and MCAP exports."""

from __future__ import annotations

from robotrack_data.errors import RtdError


class RemuxError(RtdError):
    """A video that cannot be remuxed into a LeRobot video file as it is."""


class LeRobotExportError(RtdError):
    """A dataset that cannot be exported as a LeRobot dataset as asked."""


class McapExportError(RtdError):
    """A sequence or track that cannot be exported as MCAP."""
