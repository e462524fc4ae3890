"""``color``: a classical segmenter for rtd's synthetic robot — a baseline, not a learnt model.

rtd's synthetic robot (:mod:`robotrack_data.synth.scene`) is painted in two near-neutral greys (albedo
0.86–0.88 and 0.62–0.68 per channel, flat Lambert shading, no texture), whereas the background has
random, mostly saturated albedos with procedural textures, a beige tiled floor, a dark cart and a skin /
blue-sleeved operator. Per view:

1. HSV (an optional median blur, ``blur_px``, off by default: it cost IoU at low resolution);
2. candidates: saturation ``<= s_max`` and value ``>= v_min`` (OpenCV 0..255 scales);
3. morphological opening (ellipse, 5 px at 640 px width) drops the thin low-saturation fringes that chroma
   subsampling leaves along colour edges;
4. connected components (4-connected) smaller than ``min_area`` of the image, or touching an image border
   along more than ``border`` of its length (ceiling, walls), are dropped;
5. a component dropped at the border may be the robot merged with a grey wall or the ceiling behind it: it
   is cut along Canny edges of the grey image (``canny`` = upper threshold) and its pieces are tested
   again (and grown back over the cut inside the component);
6. a closing fills small gaps.

Output: 0 or 255 (no soft probabilities). Measured against the exact silhouettes ``rtd synth`` writes
(``OUT/silhouettes/``), through ingest's H.264, 8 frames a sequence, both views: at 640x360 on 7 sequences
(seeds 0–6; robot / camera / both motion; no / mild / severe occlusion) mean IoU 0.77, per sequence
0.72–0.82, worst frame 0.45; at 320x180 on 4 sequences (seeds 0–3, robot motion) per sequence 0.54–0.86
(mean 0.71). It fails where a wall is as grey as the robot with no edge between them, on the darker links
under grazing light, and it never sees the tag plate as robot. Real images need a learnt model
(``torchscript:`` / ``onnx:``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, cast

import cv2
import numpy as np

from robotrack_data.frames import StereoFrame
from tracking.segment.base import as_float, register_segmenter, unknown_options
from tracking.segment.errors import SegmentError

REFERENCE_WIDTH = 640


@dataclass(frozen=True)
class ColorParams:
    """Thresholds of :class:`ColorSegmenter` (pixel sizes are for a 640 px wide image and scale with it)."""

    s_max: float = 25.0
    v_min: float = 75.0
    canny: float = 150.0
    kernel_px: float = 5.0
    blur_px: float = 0.0
    border: float = 0.1
    min_area: float = 0.0005


def _odd(x: float, lo: int = 1) -> int:
    k = max(lo, round(x))
    return k if k % 2 == 1 else k + 1


def _border_touch(labels: np.ndarray, i: int, x: int, y: int, w: int, h: int) -> float:
    """Largest fraction of an image side that component ``i`` (bounding box x, y, w, h) touches."""
    H, W = labels.shape
    touch = 0.0
    if y == 0:
        touch = max(touch, np.count_nonzero(labels[0] == i) / W)
    if y + h == H:
        touch = max(touch, np.count_nonzero(labels[-1] == i) / W)
    if x == 0:
        touch = max(touch, np.count_nonzero(labels[:, 0] == i) / H)
    if x + w == W:
        touch = max(touch, np.count_nonzero(labels[:, -1] == i) / H)
    return touch


def _components(mask: np.ndarray, min_px: float, border: float) -> tuple[np.ndarray, np.ndarray]:
    """``(kept, dropped_at_border)`` uint8 masks: 4-connected components of ``mask`` with at least ``min_px``
    pixels that touch no image side along more than ``border`` of it, and those dropped for the border."""
    n, labels, stats, _ = cast(  # (count, int32 labels, stats, centroids)
        tuple[int, np.ndarray, np.ndarray, np.ndarray],
        cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=4),
    )
    keep = np.zeros(n, dtype=bool)
    at_border = np.zeros(n, dtype=bool)
    for i in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[i])
        if area < min_px:
            continue
        if _border_touch(labels, i, x, y, w, h) > border:
            at_border[i] = True
        else:
            keep[i] = True
    return keep[labels].astype(np.uint8), at_border[labels].astype(np.uint8)


def color_mask(image: np.ndarray, params: ColorParams = ColorParams()) -> np.ndarray:
    """Robot pixels of one ``(H, W, 3)`` uint8 BGR image as ``(H, W)`` uint8 0 / 255."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise SegmentError(f"the color segmenter takes (H, W, 3) uint8 BGR images, got {image.shape} {image.dtype}")
    H, W = image.shape[:2]
    scale = W / REFERENCE_WIDTH
    blurred = cv2.medianBlur(image, _odd(params.blur_px * scale, 1)) if params.blur_px > 0 else image
    hsv = cv2.cvtColor(blurred, cv2.COLOR_BGR2HSV)
    cand: np.ndarray = ((hsv[..., 1] <= params.s_max) & (hsv[..., 2] >= params.v_min)).astype(np.uint8)
    k = _odd(params.kernel_px * scale, 3)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, kernel)
    min_px = params.min_area * H * W
    out, rejected = _components(cand, min_px, params.border)
    if params.canny > 0 and rejected.any():
        # a component dropped for touching the border may be the robot merged with a grey wall or the
        # ceiling: cut it along the image's edges and keep the pieces that pass on their own
        edges = cv2.Canny(cv2.cvtColor(blurred, cv2.COLOR_BGR2GRAY), params.canny / 2, params.canny)
        edges = cv2.dilate(edges, np.ones((3, 3), np.uint8))
        pieces, _ = _components(rejected & (edges == 0), min_px, params.border)
        out |= cv2.dilate(pieces, np.ones((5, 5), np.uint8)) & rejected
    out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, kernel)
    return out * np.uint8(255)


class ColorSegmenter:
    """Appearance thresholds + morphology on each view (see the module docstring)."""

    needs_images = True

    def __init__(self, params: ColorParams = ColorParams(), spec: str = "color") -> None:
        self.params = params
        self.spec = spec

    def output_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        return cast(tuple[int, int], tuple(image_size))

    def segment(self, frame: StereoFrame) -> tuple[np.ndarray, np.ndarray]:
        return color_mask(frame.left, self.params), color_mask(frame.right, self.params)

    def describe(self) -> dict[str, Any]:
        return {"spec": self.spec, "backend": "color", "settings": asdict(self.params)}

    def close(self) -> None:
        pass


def _factory(arg: str | None, spec: str, **options: Any) -> ColorSegmenter:
    if arg:
        raise SegmentError(f"color takes no argument (got {spec!r}); tune it with options {', '.join(_FIELDS)}")
    unknown_options("color", options, _FIELDS)
    values = {key: as_float(value, key, 0.0, 1e6) for key, value in options.items()}
    for key in ("border", "min_area"):
        if key in values and values[key] > 1:
            raise SegmentError(f"segmenter option {key} is a fraction in [0, 1], got {values[key]:g}")
    return ColorSegmenter(ColorParams(**values), spec)


_FIELDS = tuple(ColorParams.__dataclass_fields__)


def register() -> None:
    register_segmenter(
        "color",
        _factory,
        "color — classical baseline for rtd's synthetic robot (grey, unsaturated): HSV thresholds + morphology",
    )
