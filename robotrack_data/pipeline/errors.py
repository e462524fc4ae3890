"""Errors of the pipeline runner."""

from robotrack_data.errors import RtdError


class PipelineError(RtdError):
    """A pipeline file that is malformed, or a plan that cannot be built (cycles, missing inputs)."""


class StageFailedError(PipelineError):
    """One or more stages exited non-zero; the others that could run did, and the lock records them."""


class LockFileError(PipelineError):
    """``rtd.lock`` is unreadable, or another ``rtd run`` holds the dataset."""
