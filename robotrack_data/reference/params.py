"""The tag that the reference stage looks for, and its corners in the tag frame.

Tag frame (the same as :mod:`robotrack_data.synth.tag`): origin at the tag centre, x right and y up as
printed, z out of the printed face. ``size_m`` is the edge of the black square (the AprilTag convention).
Canonical corner order, the order OpenCV reports (clockwise in the image of an upright tag)::

    0: (-s/2, +s/2, 0)  top-left      1: (+s/2, +s/2, 0)  top-right
    3: (-s/2, -s/2, 0)  bottom-left   2: (+s/2, -s/2, 0)  bottom-right

This is also the object-point order ``cv2.SOLVEPNP_IPPE_SQUARE`` requires.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robotrack_data.reference.errors import RefError

#: Families both detector back ends decode with the same ids and the canonical corner order
#: (checked by tests/test_reference.py against OpenCV's marker images).
SUPPORTED_FAMILIES = ("tag36h11",)

#: Number of ids in each supported family.
_FAMILY_IDS = {"tag36h11": 587}


def tag_object_points(size_m: float) -> np.ndarray:
    """The four tag corners ``(4, 3)`` in the tag frame (metres), canonical order."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class TagParams:
    """The tag to track: ``family`` (e.g. ``"tag36h11"``), ``tag_id`` and black-square edge ``size_m`` (m)."""

    family: str = "tag36h11"
    tag_id: int = 0
    size_m: float = 0.06

    def __post_init__(self) -> None:
        if self.family not in SUPPORTED_FAMILIES:
            raise RefError(f"unknown tag family {self.family!r}; supported: {', '.join(SUPPORTED_FAMILIES)}")
        if isinstance(self.tag_id, bool) or not isinstance(self.tag_id, int | np.integer):
            raise RefError(f"tag id must be an integer, got {self.tag_id!r}")
        n_ids = _FAMILY_IDS[self.family]
        if not 0 <= int(self.tag_id) < n_ids:
            raise RefError(f"tag id {self.tag_id} outside 0..{n_ids - 1} for {self.family}")
        try:
            size = float(self.size_m)
        except (TypeError, ValueError) as err:
            raise RefError(f"tag size must be a number in metres, got {self.size_m!r}") from err
        if not math.isfinite(size) or size <= 0:
            raise RefError(f"tag size must be a positive length in metres, got {self.size_m!r}")
        if size > 2.0:
            raise RefError(f"tag size {size} m is implausible; give the black square's edge in metres")
        object.__setattr__(self, "tag_id", int(self.tag_id))
        object.__setattr__(self, "size_m", size)

    @classmethod
    def from_spec(cls, spec: Any) -> TagParams:
        """Accept a :class:`TagParams`, anything with ``family``, ``tag_id`` and ``size_m`` attributes
        (e.g. :class:`robotrack_data.synth.TagSpec`) or a mapping with those keys."""
        if isinstance(spec, TagParams):
            return spec
        try:
            if isinstance(spec, dict):
                return cls(spec["family"], spec["tag_id"], spec["size_m"])
            return cls(spec.family, spec.tag_id, spec.size_m)
        except (KeyError, AttributeError) as err:
            raise RefError(f"tag spec needs family, tag_id and size_m; got {spec!r}") from err

    @property
    def object_points(self) -> np.ndarray:
        """Corners ``(4, 3)`` in the tag frame, canonical order."""
        return tag_object_points(self.size_m)

    def to_dict(self) -> dict[str, Any]:
        return {"family": self.family, "tag_id": self.tag_id, "size_m": self.size_m}
