"""AprilTag detectors behind one protocol, all reporting corners the same way.

Every back end returns :class:`Detection` objects whose ``corners`` are ``(4, 2)`` pixel positions
``(u, v)`` in the **canonical corner order** of :mod:`robotrack_data.reference.params` (tag-frame
(-s/2,+s/2), (+s/2,+s/2), (+s/2,-s/2), (-s/2,-s/2)) and in **OpenCV's pixel convention** (pixel centres
at integer coordinates). Conversions happen here, at the boundary:

* ``"pupil"`` (pupil-apriltags, the AprilRobotics C library): corners are reported +0.5 px off OpenCV's
  convention and wound the other way, so ``canonical = pupil[[1, 0, 3, 2]] - 0.5``. It reports the
  decision margin and the number of corrected bits (hamming). ``quad_decimate`` (default 1.0, full
  resolution) trades speed for robustness of the quad search; edges are refined at full resolution
  either way. Measured on 1920x1080 rendered frames (one core): ~210 ms per image at 1.0, ~35 ms at 2.0,
  mean corner error 0.04 px for both; at 960x540: ~33 ms at 1.0, ~8 ms at 2.0, 0.05–0.06 px. Tag edges
  parallel to the pixel grid are the exception: there its corners were 0.13–0.2 px off.
* ``"opencv"`` (``cv2.aruco.ArucoDetector``, ``DICT_APRILTAG_36h11``, ``CORNER_REFINE_SUBPIX``): already
  canonical and in OpenCV's convention (OpenCV's 36h11 images are the official ones rotated by 180°, and
  both libraries decode the same id). ~6 ms per 1080p image; no decision margin or hamming (``NaN`` and
  ``-1``). ``CORNER_REFINE_SUBPIX`` alone (window 5 px, ``relativeCornerRefinmentWinSize`` 1.0; OpenCV's
  default 0.3 is worse) leaves corners ~0.18 px (1080p) to ~0.27 px (540p) off, pulled 0.15–0.26 px
  towards the tag centre, which biases depth by +1 mm (1080p) to +3.6 mm (540p) at 1.2–1.3 m. So by
  default (``refine_edges=True``) the corners are then re-fitted from the four edges
  (:mod:`robotrack_data.reference.edges`, ~1 ms a tag): mean error 0.01 px at 1080p, 0.04 px at 540p
  on rendered frames. ``refine_edges=False`` gives OpenCV's corners unchanged.

Detectors hold native state and are not thread-safe: create one per thread (the stage does).

Register another back end with :func:`register_detector`; build one with :func:`make_detector`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from robotrack_data.reference.edges import refine_quad_edges
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.params import TagParams

#: pupil-apriltags corner k that is canonical corner i: ``canonical[i] = pupil[_PUPIL_TO_CANONICAL[i]]``.
_PUPIL_TO_CANONICAL = np.array([1, 0, 3, 2])
#: pupil-apriltags reports corners in a pixel-corner convention: subtract this to get OpenCV's.
PUPIL_PIXEL_OFFSET = 0.5

_CV_DICTIONARIES = {"tag36h11": cv2.aruco.DICT_APRILTAG_36h11}
_CV_REFINEMENT = {
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "none": cv2.aruco.CORNER_REFINE_NONE,
}


@dataclass(frozen=True, eq=False)
class Detection:
    """One decoded tag in one image.

    ``corners``: ``(4, 2)`` float64 ``(u, v)`` px, canonical order, OpenCV pixel convention.
    ``decision_margin``: the decoder's confidence (``NaN`` where the back end does not report it).
    ``hamming``: number of corrected bits (``-1`` where unknown).
    """

    tag_id: int
    corners: np.ndarray
    decision_margin: float = math.nan
    hamming: int = -1


@runtime_checkable
class Detector(Protocol):
    """Finds tags of one family in a grayscale image.

    ``detect(gray)`` takes an ``(H, W)`` uint8 image and returns every decoded tag of the family.
    Implementations need not be thread-safe.
    """

    name: str

    def detect(self, gray: np.ndarray) -> list[Detection]: ...


DetectorFactory = Callable[..., Detector]
"""``factory(params: TagParams, **options) -> Detector``; raises :class:`RefError` on bad options."""

_REGISTRY: dict[str, DetectorFactory] = {}


def register_detector(name: str, factory: DetectorFactory, *, replace: bool = False) -> None:
    """Make ``factory`` available as detector ``name``."""
    if name in _REGISTRY and not replace:
        raise RefError(f"detector {name!r} is already registered")
    _REGISTRY[name] = factory


def available_detectors() -> tuple[str, ...]:
    """Names accepted by :func:`make_detector`."""
    return tuple(sorted(_REGISTRY))


def make_detector(name: str, params: TagParams, **options: Any) -> Detector:
    """Build detector ``name`` for ``params.family`` with back-end ``options``."""
    factory = _REGISTRY.get(name)
    if factory is None:
        raise RefError(f"unknown detector {name!r}; available: {', '.join(available_detectors())}")
    return factory(params, **options)


def _check_gray(gray: np.ndarray) -> np.ndarray:
    if not isinstance(gray, np.ndarray) or gray.ndim != 2 or gray.dtype != np.uint8:
        shape = getattr(gray, "shape", None)
        dtype = getattr(gray, "dtype", type(gray).__name__)
        raise RefError(f"detectors take (H, W) uint8 grayscale images, got shape {shape} dtype {dtype}")
    return np.ascontiguousarray(gray)


def _unknown_options(backend: str, options: dict[str, Any]) -> None:
    if options:
        raise RefError(f"detector {backend!r}: unknown option(s) {', '.join(sorted(options))}")


class PupilDetector:
    """pupil-apriltags back end (see the module docstring for speed and accuracy)."""

    name = "pupil"

    def __init__(
        self,
        params: TagParams,
        *,
        quad_decimate: float = 1.0,
        quad_sigma: float = 0.0,
        refine_edges: bool = True,
        decode_sharpening: float = 0.25,
        nthreads: int = 1,
        **options: Any,
    ) -> None:
        _unknown_options(self.name, options)
        if not (isinstance(quad_decimate, int | float) and quad_decimate >= 1.0):
            raise RefError(f"detector 'pupil': quad_decimate must be >= 1.0, got {quad_decimate!r}")
        if not (isinstance(quad_sigma, int | float) and quad_sigma >= 0.0):
            raise RefError(f"detector 'pupil': quad_sigma must be >= 0, got {quad_sigma!r}")
        if not (isinstance(nthreads, int) and nthreads >= 1):
            raise RefError(f"detector 'pupil': nthreads must be a positive integer, got {nthreads!r}")
        if not (isinstance(decode_sharpening, int | float) and decode_sharpening >= 0.0):
            raise RefError(f"detector 'pupil': decode_sharpening must be >= 0, got {decode_sharpening!r}")
        import pupil_apriltags

        self.options = {
            "quad_decimate": float(quad_decimate),
            "quad_sigma": float(quad_sigma),
            "refine_edges": bool(refine_edges),
            "decode_sharpening": float(decode_sharpening),
            "nthreads": nthreads,
        }
        self._detector = pupil_apriltags.Detector(
            families=params.family,
            nthreads=nthreads,
            quad_decimate=float(quad_decimate),
            quad_sigma=float(quad_sigma),
            refine_edges=int(bool(refine_edges)),
            decode_sharpening=float(decode_sharpening),
        )
        # pupil-apriltags 1.0.4 stores int(decode_sharpening), i.e. 0 for the default 0.25: set the double
        self._detector.tag_detector_ptr.contents.decode_sharpening = float(decode_sharpening)

    def close(self) -> None:
        """Free the native detector (also done on garbage collection); the object is unusable afterwards.

        pupil-apriltags 1.0.4's own ``Detector.__del__`` frees the tag families *before* the detector,
        whose destructor then reads the families' freed quick-decode tables: an intermittent segfault
        in ``libapriltag.so`` (seen here in threaded runs; pupil-labs/apriltags#46). This frees them in
        the right order and disarms that ``__del__``.
        """
        det = getattr(self, "_detector", None)
        ptr = getattr(det, "tag_detector_ptr", None)
        if det is None or ptr is None:
            return
        libc = det.libc
        libc.apriltag_detector_destroy.restype = None
        libc.apriltag_detector_destroy(ptr)  # first: it clears the families' decode tables
        det.tag_detector_ptr = None  # pupil's __del__ now does nothing
        for family, handle in getattr(det, "tag_families", {}).items():
            destroy = getattr(libc, f"{family}_destroy")
            destroy.restype = None
            destroy(handle)
        det.tag_families = {}

    def __del__(self) -> None:
        self.close()

    def detect(self, gray: np.ndarray) -> list[Detection]:
        if getattr(self._detector, "tag_detector_ptr", None) is None:
            raise RefError("detector 'pupil' was closed")
        gray = _check_gray(gray)
        out = []
        for det in self._detector.detect(gray):
            corners = np.asarray(det.corners, dtype=np.float64)[_PUPIL_TO_CANONICAL] - PUPIL_PIXEL_OFFSET
            out.append(Detection(int(det.tag_id), corners, float(det.decision_margin), int(det.hamming)))
        return out


class OpenCVDetector:
    """OpenCV ArUco back end for AprilTag dictionaries (see the module docstring)."""

    name = "opencv"

    def __init__(
        self,
        params: TagParams,
        *,
        corner_refinement: str = "subpix",
        win_size: int = 5,
        relative_win_size: float = 1.0,
        max_iterations: int = 100,
        min_accuracy: float = 0.01,
        refine_edges: bool = True,
        **options: Any,
    ) -> None:
        _unknown_options(self.name, options)
        if params.family not in _CV_DICTIONARIES:
            raise RefError(f"detector 'opencv' does not know tag family {params.family!r}")
        if corner_refinement not in _CV_REFINEMENT:
            raise RefError(
                f"detector 'opencv': corner_refinement must be one of {', '.join(_CV_REFINEMENT)}, "
                f"got {corner_refinement!r}"
            )
        if not (isinstance(win_size, int) and win_size >= 1):
            raise RefError(f"detector 'opencv': win_size must be a positive integer, got {win_size!r}")
        if not (isinstance(relative_win_size, int | float) and relative_win_size > 0):
            raise RefError(f"detector 'opencv': relative_win_size must be > 0, got {relative_win_size!r}")
        self.options = {
            "corner_refinement": corner_refinement,
            "win_size": win_size,
            "relative_win_size": float(relative_win_size),
            "max_iterations": int(max_iterations),
            "min_accuracy": float(min_accuracy),
            "refine_edges": bool(refine_edges),
        }
        p = cv2.aruco.DetectorParameters()
        p.cornerRefinementMethod = _CV_REFINEMENT[corner_refinement]
        p.cornerRefinementWinSize = win_size
        p.relativeCornerRefinmentWinSize = float(relative_win_size)
        p.cornerRefinementMaxIterations = int(max_iterations)
        p.cornerRefinementMinAccuracy = float(min_accuracy)
        dictionary = cv2.aruco.getPredefinedDictionary(_CV_DICTIONARIES[params.family])
        self._cells = int(dictionary.markerSize) + 2  # data bits plus the one-module black border
        self._refine_edges = bool(refine_edges)
        self._detector = cv2.aruco.ArucoDetector(dictionary, p)

    def detect(self, gray: np.ndarray) -> list[Detection]:
        gray = _check_gray(gray)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None:
            return []
        out = []
        for c, i in zip(corners, ids.reshape(-1), strict=True):
            quad = np.asarray(c, dtype=np.float64).reshape(4, 2)
            if self._refine_edges:
                quad = refine_quad_edges(gray, quad, cells=self._cells)
            out.append(Detection(int(i), quad))
        return out


register_detector("pupil", PupilDetector)
register_detector("opencv", OpenCVDetector)
