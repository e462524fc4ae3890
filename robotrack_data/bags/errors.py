"""The error types of reading bags: a bag that cannot be read or lacks what a stage needs, the reader failing
on its bytes, and the records of a damaged MCAP stream."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from robotrack_data.errors import RtdError


class BagError(RtdError):
    """A bag that cannot be read, or that lacks what a stage needs."""


class BagReadError(BagError):
    """The reader failed on the bag's bytes (a truncated or damaged file), on opening it or partway through.

    ``path``: the bag; ``reason``: what the reader said; ``recoverable``: the bag is in a format
    :func:`robotrack_data.bags.recover.open_recovered` reads (ROS 2 MCAP or sqlite3). ``hint``, if given, ends
    the message (``rtd ingest``: how to ingest what can still be read); the parameters it names in backticks
    (`` `recover=True` ``) are the error's ``params``.
    """

    def __init__(self, path: Path, reason: str, *, recoverable: bool, hint: str = "") -> None:
        shown = hint if hint and recoverable else ""
        params = re.findall(r"`([A-Za-z_][\w.]*)(?:=[^`]*)?`", shown)
        super().__init__(f"{path}: {reason}" + (f"; {shown}" if shown else ""), param=params)
        self.path = path
        self.reason = reason
        self.recoverable = recoverable
        self.hint = hint

    def __reduce__(self) -> tuple[Any, ...]:  # crosses process pools (rtd ingest --jobs) whole
        return (_read_error, (self.path, self.reason, self.recoverable, self.hint))


def _read_error(path: Path, reason: str, recoverable: bool, hint: str) -> BagReadError:
    return BagReadError(path, reason, recoverable=recoverable, hint=hint)


class RecordError(BagError):
    """A record of an MCAP stream (at byte ``offset``) that cannot be read; ``reason`` says why."""

    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(offset, reason)
        self.offset = offset
        self.reason = reason

    def __str__(self) -> str:
        return self.reason


class TruncatedRecordError(RecordError):
    """The stream ends inside a record (at ``offset``, where the cut record begins)."""


class DamagedRecordError(RecordError):
    """A record (at ``offset``) whose content cannot be parsed."""
