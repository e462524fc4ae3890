"""How the process's C allocator treats large, short-lived arrays.

glibc's ``malloc`` serves an allocation above its *mmap threshold* (128 kB at start, raised adaptively) with fresh
pages from the kernel and hands them back on ``free``, and trims the heap's free top above its *trim threshold*.
Numpy arrays come from ``malloc``, so a loop that makes and drops a few large arrays each time round (the tracker
makes full-image float64 masks each frame, 4 MB each at 960×540) gets new pages, faulted in and zeroed by the
kernel, every time: about 1,100 page faults a frame, and 8-11 % of the default tracker's frame rate on the real
LBR Med 7 (``bench/track.py``'s stress sequences, measured on 2026-12-24). :func:`keep_freed_memory` raises both
thresholds so that freed memory stays in the process and is reused; the price is that the process's memory
stays near its peak instead of shrinking between frames (``rtd track`` of the demo's ``robot_fast``: 666 MB
at peak against 648 MB).

It is process-wide, so the library never calls it on its own: the ``rtd`` command line does, for its own
process, and the benchmarks do, to measure what the command line gives. A program that uses rtd as a library can
call it, or set glibc's ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` itself (they are left alone when
set). Elsewhere than on glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform

__all__ = ["MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES", "keep_freed_memory"]

#: allocations below this come from the heap and are reused after ``free`` (glibc's largest allowed value on
#: 64-bit systems)
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: free memory at the heap's top that stays in the process before it is returned to the kernel
TRIM_THRESHOLD_BYTES = 512 * 1024 * 1024

_M_TRIM_THRESHOLD = -1  # glibc's malloc.h
_M_MMAP_THRESHOLD = -3


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (see the module docstring). Returns whether it
    did: False off glibc, where ``mallopt`` refuses, or where the process's environment sets either threshold."""
    if os.environ.get("MALLOC_MMAP_THRESHOLD_") or os.environ.get("MALLOC_TRIM_THRESHOLD_"):
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return False
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    mmap_set = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    trim_set = mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    return bool(mmap_set and trim_set)
