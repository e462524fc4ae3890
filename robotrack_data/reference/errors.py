"""The error type of the reference stage.

:class:`RefError` is named so that it does not shadow Python's builtin ``ReferenceError`` (weak-reference
errors). ``ReferenceError`` is kept as a deprecated alias, importable from :mod:`robotrack_data.reference`.
"""

from __future__ import annotations

from robotrack_data.errors import RtdError


class RefError(RtdError):
    """Bad input to ``rtd reference``: tag parameters, detector names and options, frames, labels, poses."""


#: deprecated alias of :class:`RefError` (it shadowed the builtin in modules that imported it)
ReferenceError = RefError
