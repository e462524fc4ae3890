"""Image formation and the segmentation noise model of ``rtd synth``.

Camera images: the shaded render (linear RGB in [0, 1]) is blurred with a Gaussian of
``blur_sigma_px`` (optics and demosaicing), darkened towards the corners (cos⁴-like vignetting of
``vignetting`` at the corners), given signal-dependent sensor noise (σ² = read² + gain · signal, in
8-bit units; a ``chroma_fraction`` of the variance independent per channel, the rest shared, as after
demosaicing; the defaults match the fairly clean output of a ZED-class ISP) and quantised to 8 bits.

Segmentation probabilities (what a segmentation network would output for the robot), made from the
clean visible-robot silhouette in documented steps, each with its parameter in :class:`MaskNoise`:

0. the network's view (off by default): the silhouette, with the thin structures attached to the robot
   (``fp_structures``: cables and instruments, real geometry of the scene that a segmenter takes for robot,
   :mod:`robotrack_data.synth.structures`), is area-averaged to the network's output ``resolution``
   (``(W, H)``; the steps below then work in that resolution's pixels) and its boundary is moved outward by
   the systematic ``edge_bias_px`` (dilation > 0, erosion < 0; one value per sequence, drawn uniformly from the
   range ``(lo, hi)``, recorded in ``synth.json``): the mask is ``clip(0.5 + φ + b, 0, 1)`` with ``φ`` the
   signed distance to the silhouette's boundary (from the area coverage where the boundary is soft);
1. edge jitter: the silhouette is warped by a smooth random displacement field of amplitude
   ``edge_jitter_px`` (boundaries wander by about a pixel, differently along the outline);
2. soft edges: Gaussian blur of ``edge_softness_px`` turns the hard edge into a probability ramp;
3. false-positive blobs: Poisson(``fp_blobs``) ellipses near the robot's bounding box, radius
   ``fp_radius`` (fraction of the image diagonal), peak probability drawn from ``fp_prob``;
4. holes: Poisson(``holes``) ellipses centred on robot pixels whose probability is multiplied by
   (1 − depth), depth drawn from ``hole_depth``;
5. probability noise: Gaussian of ``prob_noise`` · 4p(1 − p) on the probabilities p (a network is noisy
   where it is unsure, not where it is saturated), then clipping to [0, 1];
6. with a ``resolution``: bilinear upsampling to the image size (pixel centres kept, as ``cv2.resize``
   does), as a user upsamples a network's output; then 8-bit quantisation (255 = certainly robot).

Presets (``rtd synth --noise``, :data:`MASK_PRESETS`): ``clean`` (the exact silhouette, hard 0/1),
``default`` (the fields' defaults: mild, unbiased, coherent noise at the image resolution) and ``hard``
(what real segmenters also do: an edge bias drawn in −1…+1 px at half the image resolution, thin false
positives, noise that flickers from frame to frame, more blobs and holes).

Temporal coherence: a network's errors follow the image, so on a still scene consecutive masks are almost
identical, and they change when the robot moves. A fraction ``temporal_coherence`` = c of the noise persists
(drawn from a generator of the current *epoch*, :class:`MaskEpochs`: a new epoch begins when the robot's
silhouette has moved by ``refresh_shift`` of the image diagonal or changed its area by ``refresh_area`` since
the epoch began): the jitter field is ``sqrt(c)`` · the epoch's field + ``sqrt(1 − c)`` · a fresh one, and of
the blobs and holes a Poisson(c · rate) set persists — placed relative to the robot's bounding box, so they
move with the robot — and a Poisson((1 − c) · rate) set is new each frame. c = 0 gives masks that are
independent from frame to frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from scipy.special import erfinv

from robotrack_data.errors import SynthParameterError


@dataclass(frozen=True)
class SensorNoise:
    """Camera image formation parameters (at the rendered resolution)."""

    blur_sigma_px: float = 0.6
    read_noise: float = 1.0
    shot_gain: float = 0.012
    chroma_fraction: float = 0.3
    vignetting: float = 0.15

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class MaskNoise:
    """Segmentation noise model parameters (see module docstring)."""

    edge_jitter_px: float = 1.2
    edge_jitter_scale_px: float = 24.0
    edge_softness_px: float = 1.0
    fp_blobs: float = 1.5
    fp_radius: tuple[float, float] = (0.005, 0.02)
    fp_prob: tuple[float, float] = (0.3, 0.8)
    holes: float = 1.0
    hole_radius: tuple[float, float] = (0.003, 0.012)
    hole_depth: tuple[float, float] = (0.4, 0.9)
    prob_noise: float = 0.02
    temporal_coherence: float = 0.998
    refresh_shift: float = 0.01
    refresh_area: float = 0.03
    edge_bias_px: tuple[float, float] = (0.0, 0.0)
    resolution: tuple[int, int] | None = None
    fp_structures: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.temporal_coherence <= 1.0:
            raise SynthParameterError(
                f"`temporal_coherence` must be in [0, 1], got {self.temporal_coherence}", param="temporal_coherence"
            )
        lo, hi = self.edge_bias_px
        if not (-3.0 <= lo <= hi <= 3.0):
            raise SynthParameterError(
                f"`edge_bias_px` must be a range lo <= hi within [-3, 3] px, got {self.edge_bias_px}",
                param="edge_bias_px",
            )
        if self.resolution is not None and (len(self.resolution) != 2 or min(self.resolution) < 16):
            raise SynthParameterError(
                f"`resolution` must be (W, H) of at least 16 px, got {self.resolution}", param="resolution"
            )
        for name in ("edge_jitter_px", "edge_softness_px", "fp_blobs", "holes", "prob_noise", "fp_structures"):
            if getattr(self, name) < 0:
                raise SynthParameterError(f"`{name}` must not be negative, got {getattr(self, name)}", param=name)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


class MaskEpochs:
    """Counts the epochs of the persistent mask noise of one view (see the module docstring)."""

    def __init__(self, params: MaskNoise) -> None:
        self.params = params
        self.epoch = 0
        self._anchor: tuple[float, float, float] | None = None

    def update(self, silhouette: np.ndarray) -> int:
        """The epoch of this frame's clean boolean silhouette ``(H, W)``."""
        ys, xs = np.nonzero(silhouette)
        if len(xs) == 0:
            return self.epoch
        now = (float(xs.mean()), float(ys.mean()), float(len(xs)))
        if self._anchor is None:
            self._anchor = now
            return self.epoch
        diag = float(np.hypot(*silhouette.shape))
        shift = np.hypot(now[0] - self._anchor[0], now[1] - self._anchor[1]) / diag
        area = abs(now[2] / self._anchor[2] - 1.0)
        if shift > self.params.refresh_shift or area > self.params.refresh_area:
            self.epoch += 1
            self._anchor = now
        return self.epoch


def _smooth_field(shape: tuple[int, int], scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std smooth random field ``(H, W)`` with correlation length ``scale_px``."""
    h, w = shape
    gh, gw = max(2, int(np.ceil(h / scale_px)) + 2), max(2, int(np.ceil(w / scale_px)) + 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    std = float(field.std())
    return field / std if std > 0 else field


@lru_cache(maxsize=4)
def _vignette(h: int, w: int, strength: float) -> np.ndarray:
    """Gain ``(H, W)``: 1 at the centre, 1 - strength at the corners (quadratic in the radius)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    gain = 1.0 - strength * r2
    gain.setflags(write=False)
    return gain


@lru_cache(maxsize=4)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    xx.setflags(write=False)
    yy.setflags(write=False)
    return xx, yy


def sensor_image(rgb: np.ndarray, rng: np.random.Generator, params: SensorNoise) -> np.ndarray:
    """Turn a linear render ``(H, W, 3)`` RGB in [0, 1] into a camera image ``(H, W, 4)`` uint8 BGRA."""
    h, w, _ = rgb.shape
    img: np.ndarray = rgb.astype(np.float32) * 255.0
    if params.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), params.blur_sigma_px)
    if params.vignetting > 0:
        img *= _vignette(h, w, params.vignetting)[..., None]
    sigma = np.sqrt(params.read_noise**2 + params.shot_gain * np.maximum(img, 0.0))
    # demosaicing correlates the channels: most of the noise variance is shared (luma), a part per channel
    shared = rng.standard_normal((h, w, 1), dtype=np.float32) * np.float32(np.sqrt(1 - params.chroma_fraction))
    own = rng.standard_normal(img.shape, dtype=np.float32) * np.float32(np.sqrt(params.chroma_fraction))
    img += sigma * (shared + own)
    rgb8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    bgra = np.empty((h, w, 4), dtype=np.uint8)
    bgra[..., 0] = rgb8[..., 2]
    bgra[..., 1] = rgb8[..., 1]
    bgra[..., 2] = rgb8[..., 0]
    bgra[..., 3] = 255
    return bgra


def _ellipse(
    mask: np.ndarray, centre: tuple[float, float], radius: float, rng: np.random.Generator, value: float
) -> None:
    axes = (max(1, round(radius * rng.uniform(0.6, 1.4))), max(1, round(radius * rng.uniform(0.6, 1.4))))
    cv2.ellipse(
        mask,
        (round(centre[0]), round(centre[1])),
        axes,
        float(rng.uniform(0, 180)),
        0,
        360,
        float(value),
        thickness=-1,
        lineType=cv2.LINE_AA,
    )


def _jitter_field(
    shape: tuple[int, int], params: MaskNoise, rng: np.random.Generator, persistent: np.random.Generator | None
) -> np.ndarray:
    field = _smooth_field(shape, params.edge_jitter_scale_px, rng)
    if persistent is not None and params.temporal_coherence > 0:
        c = params.temporal_coherence
        persistent_field = _smooth_field(shape, params.edge_jitter_scale_px, persistent)
        field = np.float32(np.sqrt(c)) * persistent_field + np.float32(np.sqrt(1 - c)) * field
    return field * np.float32(params.edge_jitter_px)


def _event_counts(
    rate: float, params: MaskNoise, rng: np.random.Generator, persistent: np.random.Generator | None
) -> list[np.random.Generator]:
    """One generator per blob / hole of this frame: persistent ones first (drawn identically every frame)."""
    c = params.temporal_coherence if persistent is not None else 0.0
    out: list[np.random.Generator] = []
    if c > 0:
        assert persistent is not None  # c > 0 only with a persistent generator
        out += [persistent] * int(persistent.poisson(c * rate))
    return out + [rng] * int(rng.poisson((1 - c) * rate))


_SDF_SIGMA_PX = 0.7


@lru_cache(maxsize=1)
def _area_edge_response() -> tuple[np.ndarray, np.ndarray]:
    """``(value, d)``: what ``cv2.GaussianBlur`` of σ = ``_SDF_SIGMA_PX`` (its own discrete kernel) gives at a
    pixel centre at signed distance d from a straight, area-sampled edge (pixel coverage clip(0.5 + d, 0, 1)),
    increasing in d, to invert by interpolation."""
    kernel = cv2.getGaussianKernel(round(_SDF_SIGMA_PX * 8 + 1) | 1, _SDF_SIGMA_PX).ravel()
    r = len(kernel) // 2
    d = np.linspace(-r - 0.5, r + 0.5, 400 * r + 201)
    value = np.clip(0.5 + d[:, None] + np.arange(-r, r + 1), 0.0, 1.0) @ kernel
    return value, d


def signed_distance(coverage: np.ndarray) -> np.ndarray:
    """Signed distance ``(H, W)`` float32 (pixels, > 0 inside) of each pixel centre to the boundary of a
    coverage map ``(H, W)`` in [0, 1] (1 = covered; hard or area-averaged).

    Near the boundary it is read off the map blurred by a Gaussian of σ = 0.7 px. A hard (0/1, point-sampled)
    map's straight edge at distance d gives about Φ(d / σ), so d = σ Φ⁻¹(value), sub-pixel and the same along
    a staircase as along the straight edge it samples; an area-averaged map's edge is wider by the pixel's
    box, and d is read off that edge's exact response (:func:`_area_edge_response`): within a few hundredths of
    a pixel, where σ Φ⁻¹ would put it 8 % too close. Farther out (beyond about 1.5 px), the distance
    transform between pixel centres (shifted by half a pixel, so that a hard map's boundary lies between the
    centres; off by up to about 0.2 px on slanted edges)."""
    cov = np.asarray(coverage, dtype=np.float32)
    inside = cov >= 0.5
    d_in = cv2.distanceTransform(inside.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    phi = np.where(inside, d_in - 0.5, 0.5 - d_out).astype(np.float32)
    blurred = cv2.GaussianBlur(cov, (0, 0), _SDF_SIGMA_PX)
    near = (blurred > 0.01) & (blurred < 0.99)
    values = blurred[near].astype(np.float64)
    if np.any((cov > 0.0) & (cov < 1.0)):  # area-averaged
        phi[near] = np.interp(values, *_area_edge_response()).astype(np.float32)
    else:
        phi[near] = (_SDF_SIGMA_PX * np.sqrt(2.0) * erfinv(2.0 * values - 1.0)).astype(np.float32)
    return phi


def network_view(silhouette: np.ndarray, resolution: tuple[int, int] | None, edge_bias_px: float) -> np.ndarray:
    """Step 0 of the noise model: the silhouette ``(H, W)`` (bool or coverage in [0, 1]) at the network's
    ``resolution`` ``(W, H)`` (area-averaged; ``None``: the image's), its boundary moved outward by
    ``edge_bias_px`` pixels of that resolution (< 0 erodes). Returns float32 probabilities."""
    prob: np.ndarray = np.asarray(silhouette, dtype=np.float32)
    h, w = prob.shape
    if resolution is not None and tuple(resolution) != (w, h):
        prob = cv2.resize(prob, tuple(int(x) for x in resolution), interpolation=cv2.INTER_AREA)
    if edge_bias_px != 0.0:
        prob = np.clip(0.5 + signed_distance(prob) + np.float32(edge_bias_px), 0.0, 1.0).astype(np.float32)
    return prob


def segmentation_probabilities(
    silhouette: np.ndarray,
    rng: np.random.Generator,
    params: MaskNoise,
    persistent: np.random.Generator | None = None,
    *,
    edge_bias_px: float = 0.0,
) -> np.ndarray:
    """Noisy robot probabilities ``(H, W)`` uint8 from a clean boolean silhouette ``(H, W)``.

    ``rng`` draws this frame's noise; ``persistent`` (a generator seeded per sequence and view, created
    afresh with the same seed for every frame) the part that persists (``params.temporal_coherence``).
    ``edge_bias_px``: this sequence's systematic edge bias (drawn from ``params.edge_bias_px``), in pixels of
    ``params.resolution``. ``silhouette`` holds what the segmenter takes for robot (the thin structures
    attached to the robot included); the output has its size.
    """
    full_h, full_w = silhouette.shape
    if params.resolution is None and edge_bias_px == 0.0:
        prob: np.ndarray = silhouette.astype(np.float32)
        robot = np.asarray(silhouette, dtype=bool)
    else:
        prob = network_view(silhouette, params.resolution, edge_bias_px)
        robot = prob >= 0.5
    h, w = prob.shape
    diag = float(np.hypot(h, w))
    if params.edge_jitter_px > 0:
        dx = _jitter_field((h, w), params, rng, persistent)
        dy = _jitter_field((h, w), params, rng, persistent)
        xx, yy = _pixel_grid(h, w)
        prob = cv2.remap(
            prob, xx + dx, yy + dy, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
        )
    if params.edge_softness_px > 0:
        prob = cv2.GaussianBlur(prob, (0, 0), params.edge_softness_px)

    ys, xs = np.nonzero(robot)
    if len(xs):
        x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
        cx, cy, half_w, half_h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * 0.75 + 5, (y1 - y0) * 0.75 + 5
        blobs: np.ndarray = np.zeros((h, w), dtype=np.float32)
        for g in _event_counts(params.fp_blobs, params, rng, persistent):
            centre = (cx + g.uniform(-half_w, half_w), cy + g.uniform(-half_h, half_h))
            _ellipse(blobs, centre, g.uniform(*params.fp_radius) * diag, g, g.uniform(*params.fp_prob))
        if blobs.any():
            blobs = cv2.GaussianBlur(blobs, (0, 0), max(1.0, params.edge_softness_px * 2))
            prob = np.maximum(prob, blobs)
        holes: np.ndarray = np.zeros((h, w), dtype=np.float32)
        for g in _event_counts(params.holes, params, rng, persistent):
            # centred on the robot pixel nearest to a point drawn in the bounding box (moves with the robot)
            px, py = x0 + g.uniform() * (x1 - x0), y0 + g.uniform() * (y1 - y0)
            k = int(np.argmin((xs - px) ** 2 + (ys - py) ** 2))
            _ellipse(holes, (xs[k], ys[k]), g.uniform(*params.hole_radius) * diag, g, g.uniform(*params.hole_depth))
        if holes.any():
            holes = cv2.GaussianBlur(holes, (0, 0), max(1.0, params.edge_softness_px))
            prob *= 1.0 - holes
    if params.prob_noise > 0:  # where the network is unsure: none where it is saturated at 0 or 1
        prob += params.prob_noise * 4.0 * prob * (1.0 - prob) * rng.standard_normal(prob.shape, dtype=np.float32)
    if (w, h) != (full_w, full_h):  # the network's output, upsampled to the image as a user would
        prob = cv2.resize(np.clip(prob, 0.0, 1.0), (full_w, full_h), interpolation=cv2.INTER_LINEAR)
    return np.clip(np.rint(prob * 255.0), 0, 255).astype(np.uint8)


MASK_PRESETS: dict[str, MaskNoise] = {
    "clean": MaskNoise(
        edge_jitter_px=0.0, edge_softness_px=0.0, fp_blobs=0.0, holes=0.0, prob_noise=0.0, temporal_coherence=1.0
    ),
    "default": MaskNoise(),
    "hard": MaskNoise(
        edge_bias_px=(-1.0, 1.0),
        resolution=None,  # rtd synth sets half the image size
        fp_structures=1.5,
        temporal_coherence=0.5,
        fp_blobs=2.5,
        holes=1.5,
        prob_noise=0.04,
    ),
}
"""``rtd synth --noise`` presets (``hard``'s network resolution is half the image size, set by the caller)."""


def mask_preset(name: str, image_size: tuple[int, int], **overrides: Any) -> MaskNoise:
    """The preset ``name`` for images of ``image_size`` ``(W, H)``, with fields replaced by ``overrides``
    (``None`` values are ignored)."""
    if name not in MASK_PRESETS:
        raise SynthParameterError(f"unknown noise preset `name` {name!r}; use {', '.join(MASK_PRESETS)}", param="name")
    base = MASK_PRESETS[name]
    if name == "hard":
        base = replace(base, resolution=(max(16, image_size[0] // 2), max(16, image_size[1] // 2)))
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
