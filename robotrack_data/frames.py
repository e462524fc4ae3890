"""The unit that stages exchange: one rectified stereo frame of a sequence."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class StereoFrame:
    """Frame ``frame_index`` of a sequence: both views as ``(H, W, 3)`` uint8 BGR images.

    ``stamp_ns`` is the left image's header stamp (int64 nanoseconds).
    """

    frame_index: int
    stamp_ns: int
    left: np.ndarray
    right: np.ndarray
