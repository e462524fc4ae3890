"""The error type of the reference stage.

``ReferenceError`` shadows Python's builtin of the same name (weak-reference errors) inside modules that
import it; import it as ``from robotrack_data.reference import ReferenceError`` where that matters.
"""

from __future__ import annotations

from robotrack_data.errors import RtdError


class ReferenceError(RtdError):
    """Bad input to ``rtd reference``: tag parameters, detector names and options, frames, labels, poses."""
