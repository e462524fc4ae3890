"""The error type of the report stage (``rtd overlay``, ``rtd report``)."""

from __future__ import annotations

from robotrack_data.errors import RtdError


class ReportError(RtdError):
    """Bad input to ``rtd overlay`` / ``rtd report``: tracks, views, cameras, outputs."""
