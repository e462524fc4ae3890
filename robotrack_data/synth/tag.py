"""The synthetic AprilTag: a tag36h11 marker printed on a white plate at the flange.

Tag frame (shared by synthesis, ``rtd reference`` and scoring): origin at the tag centre, x to the
right and y up as the marker is printed, z out of the printed face (towards a viewer who reads it).
``size_m`` is the edge length of the black square (the AprilTag convention); the detectors report
that square's outer corners. Canonical corner order, as OpenCV reports it::

    0: (-s/2, +s/2, 0)  top-left      1: (+s/2, +s/2, 0)  top-right
    3: (-s/2, -s/2, 0)  bottom-left   2: (+s/2, -s/2, 0)  bottom-right

The marker bits come from OpenCV's ``DICT_APRILTAG_36h11`` (the official images rotated by 180°;
pupil-apriltags decodes the same id).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
import trimesh

from robotrack_data.errors import SynthError

_FAMILIES = {"tag36h11": cv2.aruco.DICT_APRILTAG_36h11}


def tag_object_points(size_m: float) -> np.ndarray:
    """The four corners ``(4, 3)`` in the tag frame, canonical order (see module docstring)."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class TagSpec:
    """A printed tag: family, id, black-square size and the white plate it is printed on."""

    family: str = "tag36h11"
    tag_id: int = 0
    size_m: float = 0.06
    plate_size_m: float = 0.09
    plate_thickness_m: float = 0.004

    def __post_init__(self) -> None:
        if self.family not in _FAMILIES:
            raise SynthError(f"tag family {self.family!r} not supported; use one of {sorted(_FAMILIES)}")
        if not 0 < self.size_m < self.plate_size_m:
            raise SynthError("tag size must be positive and smaller than the plate")
        n_ids = cv2.aruco.getPredefinedDictionary(_FAMILIES[self.family]).bytesList.shape[0]
        if not 0 <= self.tag_id < n_ids:
            raise SynthError(f"tag id {self.tag_id} outside 0..{n_ids - 1} for {self.family}")

    @cached_property
    def cells(self) -> np.ndarray:
        """``(n, n)`` float: 0 black, 1 white, row 0 at the top (+y), column 0 at the left (-x)."""
        dictionary = cv2.aruco.getPredefinedDictionary(_FAMILIES[self.family])
        n = dictionary.markerSize + 2
        img = cv2.aruco.generateImageMarker(dictionary, self.tag_id, n, borderBits=1)
        return (img > 127).astype(np.float32)

    def intensity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Printed reflectance at tag-frame points ``(x, y)`` (metres): marker cells inside the square,
        white plate outside it."""
        cells = self.cells
        n = cells.shape[0]
        col = np.floor((x + self.size_m / 2) / self.size_m * n).astype(np.int64)
        row = np.floor((self.size_m / 2 - y) / self.size_m * n).astype(np.int64)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        out = np.ones(np.shape(x), dtype=np.float32)
        out[inside] = cells[row[inside], col[inside]]
        return out

    def plate_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plate as a box in the tag frame, its front face at z = 0.

        Returns ``(vertices (V, 3), faces (F, 3), is_front (F,) bool)``; front faces carry the print.
        """
        box = trimesh.creation.box(extents=(self.plate_size_m, self.plate_size_m, self.plate_thickness_m))
        vertices = np.asarray(box.vertices, dtype=np.float64) - [0, 0, self.plate_thickness_m / 2]
        faces = np.asarray(box.faces, dtype=np.int32)
        is_front = np.all(np.abs(vertices[faces][:, :, 2]) < 1e-9, axis=1)
        return vertices, faces, is_front
