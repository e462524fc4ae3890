"""The error type of the scoring stage (here, not in ``errors.py``: that module computes the per-frame pose errors)."""

from __future__ import annotations

from robotrack_data.errors import RtdError


class ScoreError(RtdError):
    """Bad input to ``rtd score`` / ``import-poses`` / ``export-poses``: tracks, formats, references, frames."""
