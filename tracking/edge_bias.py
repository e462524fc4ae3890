"""The segmentation's systematic edge bias: measuring it against a render, and taking it out of the masks.

Segmentation networks are biased at the robot's outline: a network whose low-resolution output is upsampled
typically dilates the robot by a fraction of a pixel, a conservative one erodes it. A silhouette loss then
fits a robot that is too close (dilated masks: the render grows by coming nearer) or too far, by centimetres:
on masks dilated by 0.75 px at 960x540 the still robot converges 2–3 cm off at any iteration count. The bias
is a property of the segmenter and the scene, nearly constant over a sequence, and it is not a rigid motion:
a dilation moves every edge outward by the same distance, while moving the robot moves edges in proportion to
their distance from the image of its centre, and differently in the two views. So it can be estimated from
the fit and compensated.

* :func:`shift_edges` takes a bias ``b`` (pixels, > 0 for a dilation) out of a probability map: every value
  is read ``b`` pixels further out along the map's outward normal, ``S_b(x) = S(x + b n(x))``, with ``n``
  from the gradient of ``S`` blurred by ``sigma`` (1 px). On a soft edge this moves the ramp inward by ``b``;
  on a hard 0/1 edge the pixel next to the edge takes the value at ``b`` px, the sub-pixel erosion an area
  average would give. Holes, blobs and thin structures move with it.
* :func:`edge_residual` measures, at a converged pose, how far the map's edge lies outside the render's:
  over a band of ``band`` px on both sides of the render's outline, the area the map has more than the render,
  divided by the outline's length, in tiles of ``tile`` px along the outline, and the length-weighted median
  of the tiles (robust to the tiles where a false positive, a hole or an occluder meets the outline).
* :class:`EdgeBias` keeps the estimate of a sequence: after each frame that converged while still, ``b``
  moves by ``gain`` times the residual of its compensated masks; the pose and the bias are not fitted
  together, so part of a bias first goes into the pose, and the residual left returns it to ``b`` over the
  following frames (measured: 0.75 px recovered to 0.05 px in about 10 still frames).

Pixel convention: OpenCV's (pixel centres at integers); the maps are ``(H, W)`` float in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["EdgeBias", "EdgeResidual", "edge_residual", "shift_edges"]

MAX_BIAS_PX = 3.0
_GRAD_EPS = 1e-3


def _window(mask: np.ndarray, margin: int) -> tuple[int, int, int, int] | None:
    """``(u0, v0, u1, v1)`` of the pixels where ``mask > 0.02``, grown by ``margin``; None if there are none."""
    above = (mask > 0.02).astype(np.uint8)
    u, v, w, h = cv2.boundingRect(above)
    if w == 0 or h == 0:
        return None
    H, W = mask.shape
    return max(0, u - margin), max(0, v - margin), min(W, u + w + margin), min(H, v + h + margin)


def shift_edges(seg: np.ndarray, bias_px: float, *, sigma: float = 1.0) -> np.ndarray:
    """``seg`` ``(H, W)`` with its edges moved inward by ``bias_px`` pixels (outward for a negative bias).

    Returns a new float64 array (``seg`` itself when ``bias_px`` is 0); only the window around the
    segmented pixels is recomputed."""
    if bias_px == 0.0:
        return seg
    if not abs(bias_px) <= MAX_BIAS_PX:
        raise ValueError(f"edge bias must be within ±{MAX_BIAS_PX} px, got {bias_px}")
    out = np.array(seg, dtype=np.float64, copy=True)
    box = _window(out, int(np.ceil(abs(bias_px) + 3 * sigma)) + 2)
    if box is None:
        return out
    u0, v0, u1, v1 = box
    s = out[v0:v1, u0:u1].astype(np.float32)
    g = cv2.GaussianBlur(s, (0, 0), sigma)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    scale = np.float32(bias_px) / np.sqrt(gx * gx + gy * gy + np.float32(_GRAD_EPS**2))
    h, w = s.shape
    xx, yy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    # the outward normal is -grad: read at x + b n = x - b grad / |grad|
    shifted = cv2.remap(s, xx - gx * scale, yy - gy * scale, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out[v0:v1, u0:u1] = np.clip(shifted, 0.0, 1.0)
    return out


@dataclass(frozen=True)
class EdgeResidual:
    """How far a map's edge lies outside a render's: ``px`` (> 0: the map is larger), from ``tiles`` tiles
    covering ``length_px`` of outline; ``spread_px``: the median absolute deviation of the tiles."""

    px: float
    spread_px: float
    tiles: int
    length_px: float


def edge_residual(
    render: np.ndarray, seg: np.ndarray, *, band: int = 3, tile: int = 16, min_tile_length: float = 4.0
) -> EdgeResidual | None:
    """The edge offset of ``seg`` against ``render`` (both ``(h, w)`` in [0, 1], the same window; the render
    antialiased or hard). None when the render has too little outline to say."""
    r = np.asarray(render, dtype=np.float32)
    s = np.asarray(seg, dtype=np.float32)
    inside = (r > 0.5).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
    near = (cv2.dilate(inside, kernel) > 0) & (cv2.erode(inside, kernel) == 0)
    # outline length: the isotropic total variation of the render (a unit step per unit of edge length)
    dx = np.zeros_like(r)
    dy = np.zeros_like(r)
    dx[:, :-1] = np.diff(r, axis=1)
    dy[:-1, :] = np.diff(r, axis=0)
    tv = np.where(near, np.sqrt(dx * dx + dy * dy), 0.0)
    diff = np.where(near, s - r, 0.0)
    h, w = r.shape
    th, tw = -(-h // tile), -(-w // tile)
    pad = ((0, th * tile - h), (0, tw * tile - w))
    length = np.pad(tv, pad).reshape(th, tile, tw, tile).sum(axis=(1, 3)).ravel()
    area = np.pad(diff, pad).reshape(th, tile, tw, tile).sum(axis=(1, 3)).ravel()
    keep = length >= min_tile_length
    if np.count_nonzero(keep) < 8:
        return None
    offsets, weights = area[keep] / length[keep], length[keep]
    order = np.argsort(offsets)
    cum = np.cumsum(weights[order])
    median = float(offsets[order][np.searchsorted(cum, 0.5 * cum[-1])])
    spread = float(np.median(np.abs(offsets - median)))
    return EdgeResidual(median, spread, int(np.count_nonzero(keep)), float(weights.sum()))


class EdgeBias:
    """A sequence's edge-bias estimate (pixels at the render's resolution, > 0: the masks are dilated), the
    same for both views (one segmenter), see the module docstring.

    ``initial``: a known bias (e.g. from a calibration); ``adapt``: update it from the fit. Two updates:

    * :meth:`update_joint` (with the contour alignment): a frame's estimate ``β`` of the bias left in its
      compensated masks, solved together with the pose (so the part of the bias that a pose would absorb is not
      lost) with the accumulated information :attr:`info` as a prior on ``β = 0``: the posterior mean, which is
      the Kalman update of a constant; the frame's own information is added, capped at :data:`MAX_INFO` (the
      noise of consecutive frames is correlated: they are not independent measurements);
    * :meth:`update_residual` (without it): ``gain`` x the area residual of :func:`edge_residual`.

    A segmentation's errors persist while the robot's image stays put: frames that show the robot as the last
    update saw it are not new evidence, so :meth:`is_new_view` lets an update count only once the robot moved
    against the camera by ``new_view_m`` or ``new_view_deg`` since the last one, or its joints moved a point of
    its surface by ``new_view_m`` (the first frame counts).
    Every update moves the estimate by at most ``max_step_px``."""

    MAX_INFO = 1.0 / 0.05**2

    def __init__(
        self,
        initial: float = 0.0,
        *,
        adapt: bool = True,
        gain: float = 1.0,
        max_step_px: float = 2.0,
        new_view_m: float = 0.015,
        new_view_deg: float = 1.5,
    ) -> None:
        self.px = float(np.clip(initial, -MAX_BIAS_PX, MAX_BIAS_PX))
        self.adapt = adapt
        self.gain = float(gain)
        self.max_step_px = float(max_step_px)
        self.info = 0.0
        self.updates = 0
        self.new_view_m = float(new_view_m)
        self.new_view_deg = float(new_view_deg)
        self._last_view: np.ndarray | None = None
        self._last_points: np.ndarray | None = None

    def is_new_view(self, T_cam_base: np.ndarray, points_base: np.ndarray | None = None) -> bool:
        """Whether ``T_cam_base`` (4, 4) shows the robot differently enough from the last update's pose, or the
        robot's shape changed: ``points_base`` ``(N, 3)``, points of its surface posed at this frame's joints
        (base frame, the same points at every frame), moved by ``new_view_m`` or more since the last update."""
        last = self._last_view
        if last is None:
            return True
        dR = last[:3, :3].T @ T_cam_base[:3, :3]
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
        moved = float(np.linalg.norm(T_cam_base[:3, 3] - last[:3, 3]))
        if moved >= self.new_view_m or angle >= self.new_view_deg:
            return True
        seen = self._last_points
        if points_base is None or seen is None or seen.shape != np.shape(points_base):
            return False
        return bool(np.max(np.linalg.norm(np.asarray(points_base) - seen, axis=1)) >= self.new_view_m)

    def seen(self, T_cam_base: np.ndarray, points_base: np.ndarray | None = None) -> None:
        """Record the pose (and the surface points, see :meth:`is_new_view`) of an update."""
        self._last_view = np.array(T_cam_base, dtype=np.float64, copy=True)
        self._last_points = None if points_base is None else np.array(points_base, dtype=np.float64, copy=True)

    def _move(self, step: float) -> None:
        step = float(np.clip(step, -self.max_step_px, self.max_step_px))
        self.px = float(np.clip(self.px + step, -MAX_BIAS_PX, MAX_BIAS_PX))
        self.updates += 1

    def update_joint(self, beta_px: float, info: float) -> None:
        """Fold in one frame's posterior estimate ``beta_px`` of the remaining bias (solved with :attr:`info` as
        its prior) and the frame's own information about it."""
        if not self.adapt or not (np.isfinite(beta_px) and np.isfinite(info) and info > 0):
            return
        self._move(beta_px)
        self.info = min(self.info + info, self.MAX_INFO)

    def update_residual(self, residuals: list[EdgeResidual | None]) -> None:
        """Move by ``gain`` x the mean area residual of the views' compensated masks (a converged, still frame)."""
        values = [r.px for r in residuals if r is not None]
        if self.adapt and values:
            self._move(self.gain * float(np.mean(values)))
