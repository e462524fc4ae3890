"""The error types of segmentation: segmenter specs and models (``rtd segment``, ``--segmenter``) and
``rtd train-segmenter``."""

from __future__ import annotations

from robotrack_data.errors import RtdError


class SegmentError(RtdError):
    """A bad segmenter spec or option, an unloadable model, or a model whose output does not fit."""


class TrainError(RtdError):
    """Bad input to ``rtd train-segmenter``: data, settings, a checkpoint that does not fit."""
