"""Errors of :mod:`robotrack_data.torch`."""

from __future__ import annotations

from robotrack_data.errors import RtdError

__all__ = ["DatasetError", "FrameIndexError"]


class DatasetError(RtdError):
    """Bad arguments to a dataset, or sequence data that a dataset cannot serve."""


class FrameIndexError(DatasetError, IndexError):
    """An index outside a dataset (an ``IndexError`` too, so that plain iteration over a dataset ends)."""
