"""Decoding video in processes forked from one that already decoded (DataLoader workers on Linux).

A forked child inherits its parent's FFmpeg state (open decoders, the pixel-format converter PyAV keeps per
thread: an FFmpeg SwsContext with a thread pool) but not the threads behind it: using or freeing that state
in the child waits for them forever. :func:`hook_fork` registers :func:`after_fork`, which in every later
child sets PyAV's converter aside and freezes the inherited objects out of the child's garbage collection
(``gc.freeze``, CPython's own advice for forked children); :func:`keep_inherited` holds an inherited reader
(never closed, never freed) so that the child opens its own. Used by :mod:`robotrack_data.torch`.
"""

from __future__ import annotations

import gc
import os
from typing import Any, cast

__all__ = ["after_fork", "hook_fork", "keep_inherited"]

# What a forked child inherited from its parent's FFmpeg (decoders, pixel-format converters): kept referenced
# and never used or freed, because their threads did not survive the fork and FFmpeg would wait for them forever.
_INHERITED: list[Any] = []
_fresh_pid = os.getpid()  # the process whose FFmpeg state is its own
_hooked = False


def after_fork() -> None:
    """Once in a process forked from one that decoded video (a DataLoader worker), right after the fork:

    * freeze the inherited objects out of garbage collection (``gc.freeze``), so that the parent's garbage (an
      unclosed video reader, say) is never finalised here, where its decoder would wait on its threads;
    * set aside the pixel-format converter PyAV keeps per thread (an FFmpeg SwsContext with a thread pool; mask
      videos' RGB frames go through it), so that this process makes its own.
    """
    global _fresh_pid
    pid = os.getpid()
    if pid == _fresh_pid:
        return
    _fresh_pid = pid
    gc.freeze()
    try:
        from av.video import frame as av_frame

        local = cast(Any, av_frame)._thread_local  # PyAV's per-thread VideoReformatter cache (av 14-18)
    except (ImportError, AttributeError):
        return
    inherited = getattr(local, "reformatter", None)
    if inherited is not None:
        _INHERITED.append(inherited)
        local.reformatter = None


def hook_fork() -> None:
    """Run :func:`after_fork` in every child this process forks from now on (registered once; a process that
    may have been forked also runs it before its first read)."""
    global _hooked
    if not _hooked:
        os.register_at_fork(after_in_child=after_fork)
        _hooked = True


def keep_inherited(obj: Any) -> None:
    """Keep ``obj`` (readers inherited through fork) referenced for the life of this process, never used or freed."""
    _INHERITED.append(obj)
