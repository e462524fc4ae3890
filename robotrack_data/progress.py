"""The two camera views, and the progress callbacks stages report through (the library never prints).

Every stage that works through frames takes ``progress: ProgressFn | None`` and calls ``progress(done, total)``
after each unit of work, in order; the CLI turns the calls into a progress bar. ``total`` is ``None`` where the
input has no known length (:data:`OpenProgressFn`, a bag read as a stream); a stage of several steps names the
step first (:data:`StepProgressFn`: ``progress(step, done, total)``).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["VIEWS", "OpenProgressFn", "ProgressFn", "StepProgressFn"]

#: the views of a stereo rig, in the order every table and folder lists them
VIEWS: tuple[str, str] = ("left", "right")

ProgressFn = Callable[[int, int], None]
"""``progress(done, total)``: units finished so far, of ``total``."""

OpenProgressFn = Callable[[int, "int | None"], None]
"""``progress(done, total)`` where ``total`` is ``None`` when the input has no length."""

StepProgressFn = Callable[[str, int, int], None]
"""``progress(step, done, total)`` of a stage in named steps."""
