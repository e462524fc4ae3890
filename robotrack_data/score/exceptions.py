"""The error type of the scoring stage."""

from __future__ import annotations

from robotrack_data.errors import RtdError


class ScoreError(RtdError):
    """Bad input to ``rtd score`` / ``import-poses`` / ``export-poses``: tracks, formats, references, frames."""
