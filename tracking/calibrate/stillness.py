"""Are the frames of a static calibration still? Camera and robot base must not move between them.

A calibration fits one ``T_cam_base`` to all its frames; if the camera or the base moved in between, it fits
none of them. Three checks, on the frames' segmentations and left images, before any fitting:

* **The robot's image** — frames whose joints equal the reference frame's (the first one) must show the robot
  where the reference shows it, in the *camera image*, whose frame-to-frame noise is the sensor's and not the
  segmenter's. :func:`image_motion` fits a 2-D affine map of the left image onto the reference's inside the
  robot's pixels (both frames' masks, dilated by 3 px so that the outline against the background is in:
  that is where the gradients are), with OpenCV's ECC (invariant to a change of brightness and contrast),
  and reports the shift of the region's centroid and the scale change. Between still frames of rtd's
  synthetic recordings (H.264 decoded back) they stay within 0.02 px and 0.01 %; a 1 cm move of the base
  shifts the robot by ~3 px sideways or scales it by ~0.5 % towards the camera, and a 1 mm move already
  shows (0.1–0.36 px). The frames are refused beyond ``max_image_shift_px`` or ``max_image_scale``.

* **Robot masks** — frames whose joints equal the reference frame's (the first one) must show the robot's
  silhouette where the reference shows it. A real segmenter's masks are noisy from frame to frame (edges that
  wander by a pixel, false positives and holes that come and go), so the overlap of two masks of a truly still
  robot says little (IoU 0.75–0.97 on ``rtd synth --noise hard`` masks at 960x540 and 1080p, the same as a base
  moved by a centimetre). What a motion does and noise does not is move the *whole* outline coherently. So
  :func:`mask_motion` fits a 2-D similarity (translation, scale about the outline's centroid, rotation) that
  maps one mask's outline onto the other's: the outline is the 0.5 crossing of the probabilities (sub-pixel,
  along rows and columns), after the small components (false-positive blobs) are dropped and the holes filled;
  each point's residual is its distance along the other outline's normal to the nearest point of it; Gauss–
  Newton with Tukey weights (scale 1.4826 · MAD, at least ``MIN_SCALE_PX``) leaves out what appears in one mask
  only. The fit is made both ways and averaged (symmetric), in each view, and the two views are averaged
  (a still robot is still in both; noise is independent between them). The frames are refused when the shift
  exceeds ``max_shift_px`` or the scale changes by more than ``max_scale`` (both shrink with the fit's residual
  scale, the masks' frame-to-frame edge noise, below ``noise_ref_px``: cleaner masks catch smaller motions;
  :func:`thresholds`); frames with other joints (several configurations, Hydra-style) are not compared. The
  mask IoU is reported, and refuses only with ``min_iou``. The limit is the masks' noise: its coherent part
  between two frames (0.5 px of shift, 0.4 % of scale typically with the hard preset at 960x540) hides a 1 cm
  move of the base along the line of sight (0.55 % of scale), not one sideways (3 px); the image check above
  does not have that limit, this one also holds where the images cannot say (a robot without texture or
  outline in view, images that differ for other reasons).
* **Background** — the shift of the left image's background against the reference (phase correlation with a
  Hann window, the robot's pixels of every frame, dilated, replaced by the background's mean). A camera that
  moved shifts it (0.4–0.75 px on rtd's synthetic camera motion, 0.01 px between still frames); a base that
  moved does not. Scenes change for other reasons (people, light), so this one only warns, beyond
  ``max_background_shift_px``.

Pixels are those of the images (the masks are read at the image size); the defaults of :class:`StillOptions`
were set on rtd's synthetic masks (the README, "Static calibration", has the figures).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.spatial import cKDTree

from robotrack_data.masks import mask_iou
from robotrack_data.progress import VIEWS
from tracking.calibrate.errors import CalibrationError

__all__ = [
    "ImageMotion",
    "MaskMotion",
    "StillOptions",
    "Stillness",
    "background_shifts",
    "check_stillness",
    "image_motion",
    "mask_iou",
    "mask_motion",
    "thresholds",
]

DILATE_PX = 7  # margin around the robot's pixels left out of the background
MIN_SCALE_PX = 0.25  # floor of the robust residual scale of the outline fit
MIN_COMPONENT = 0.02  # components smaller than this share of the largest one are dropped
MIN_POINTS = 20  # an outline with fewer points cannot say how it moved
TUKEY_C = 4.685  # Tukey's constant, in units of the robust scale
IMAGE_REGION_PX = 3  # the robot's pixels, dilated by this much: the region of the image check
MIN_IMAGE_PIXELS = 200  # a region with fewer pixels cannot say how the robot's image moved


@dataclass(frozen=True)
class StillOptions:
    """Thresholds of the stillness checks (pixels at the image resolution).

    ``max_shift_px``: the robot masks' coherent shift (mean of the views) beyond which the camera or the base
    moved; ``max_scale``: the same for the scale change (a fraction: 0.012 = 1.2 %). Both hold for masks whose
    outlines differ by ``noise_ref_px`` or more between still frames (the fit's robust residual scale, the
    "edge noise"); for cleaner masks they shrink in proportion, to ``min_factor`` of themselves at most, so
    that a good segmenter's masks catch smaller motions. ``min_iou``: optionally also refuse a mask IoU
    below it (``None``: reported only); ``max_image_shift_px`` / ``max_image_scale``: the same for the robot's
    image in the left camera image (:func:`image_motion`; still frames: 0.02 px and 0.01 %);
    ``max_background_shift_px``: the background shift beyond which a
    camera motion is reported; ``joint_tolerance_rad``: joints that differ by more are another
    configuration (not compared)."""

    max_shift_px: float = 1.5
    max_scale: float = 0.012
    noise_ref_px: float = 1.5
    min_factor: float = 0.2
    min_iou: float | None = None
    max_image_shift_px: float = 0.25
    max_image_scale: float = 0.0015
    max_background_shift_px: float = 0.25
    joint_tolerance_rad: float = 1e-3

    def __post_init__(self) -> None:
        if not (self.max_shift_px > 0 and self.max_scale > 0 and self.max_background_shift_px >= 0):
            raise CalibrationError(f"bad stillness thresholds {self}")
        if not (self.max_image_shift_px > 0 and self.max_image_scale > 0):
            raise CalibrationError(f"bad stillness thresholds {self}")
        if not (self.noise_ref_px > 0 and 0 < self.min_factor <= 1):
            raise CalibrationError(f"bad stillness thresholds {self}")
        if self.min_iou is not None and not 0.0 <= self.min_iou <= 1.0:
            raise CalibrationError(f"the least mask IoU must be in [0, 1], got {self.min_iou}")


@dataclass(frozen=True)
class MaskMotion:
    """The coherent motion of one mask's robot outline against another's (image pixels, x right, y down).

    ``shift_px`` ``(dx, dy)`` of the outline's centroid, ``scale``: relative size change (0.01 = 1 % larger),
    ``rotation_deg`` (positive from x towards y); ``scale_px``: the robust residual scale (the masks' edge noise),
    ``points``: outline points of the two masks, ``inliers``: the share of them the fit kept."""

    shift_px: tuple[float, float]
    scale: float
    rotation_deg: float
    scale_px: float
    points: int
    inliers: float

    @property
    def shift(self) -> float:
        return float(np.hypot(*self.shift_px))


@dataclass(frozen=True)
class ImageMotion:
    """The coherent motion of the robot in the left image against the reference's (image pixels): ``shift_px``
    ``(dx, dy)`` of the region's centroid, ``scale`` (0.01 = 1 % larger), ``rotation_deg``, and ``correlation``,
    the fit's enhanced correlation coefficient (1: the images agree)."""

    shift_px: tuple[float, float]
    scale: float
    rotation_deg: float
    correlation: float

    @property
    def shift(self) -> float:
        return float(np.hypot(*self.shift_px))


@dataclass(frozen=True)
class Stillness:
    """The checks' numbers for each frame against ``reference_frame``, and what they found."""

    reference_frame: int
    mask_iou: dict[int, dict[str, float]]  # frames with the reference's joints: robot-mask IoU per view
    mask_motion: dict[int, dict[str, MaskMotion | None]]  # the same frames: outline motion per view
    background_shift_px: dict[int, float]  # every frame: the left background's shift
    options: StillOptions
    errors: list[str] = field(default_factory=list)  # a moved camera or base, from the robot's image or masks
    warnings: list[str] = field(default_factory=list)  # a moved background
    image_motion: dict[int, ImageMotion | None] = field(default_factory=dict)  # the robot's image (left)

    @property
    def still(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict[str, Any]:
        def motion(m: MaskMotion | None) -> dict[str, Any] | None:
            if m is None:
                return None
            return {
                "shift_px": [round(m.shift_px[0], 4), round(m.shift_px[1], 4)],
                "scale": round(m.scale, 6),
                "rotation_deg": round(m.rotation_deg, 4),
                "edge_noise_px": round(m.scale_px, 3),
                "points": m.points,
                "inliers": round(m.inliers, 4),
            }

        rows = []
        for i, views in self.mask_motion.items():
            shift, scale = _combined(views)
            max_shift, max_scale = thresholds(views, self.options)
            rows.append(
                {
                    "frame_index": i,
                    "shift_px": None if shift is None else round(shift, 4),
                    "scale": None if scale is None else round(scale, 6),
                    "max_shift_px": round(max_shift, 4),
                    "max_scale": round(max_scale, 6),
                    **{v: motion(views.get(v)) for v in VIEWS},
                }
            )
        images = [
            {
                "frame_index": i,
                "shift_px": None if m is None else [round(m.shift_px[0], 4), round(m.shift_px[1], 4)],
                "scale": None if m is None else round(m.scale, 6),
                "rotation_deg": None if m is None else round(m.rotation_deg, 4),
                "correlation": None if m is None else round(m.correlation, 5),
            }
            for i, m in self.image_motion.items()
        ]
        return {
            "reference_frame": self.reference_frame,
            "image_motion": images,
            "mask_motion": rows,
            "mask_iou": [{"frame_index": i, **v} for i, v in self.mask_iou.items()],
            "background_shift_px": [  # null: the robot masks fill the view, no background to compare
                {"frame_index": i, "shift_px": s if np.isfinite(s) else None}
                for i, s in self.background_shift_px.items()
            ],
            "thresholds": asdict(self.options),
            "still": self.still,
            "errors": list(self.errors),
            "warnings": list(self.warnings),
        }


def _cleaned(seg: np.ndarray) -> np.ndarray:
    """``seg`` (float) with the components smaller than :data:`MIN_COMPONENT` of the largest dropped and the
    holes (background not connected to the image border) filled: what flickers is left out of the outline."""
    above = (seg > 0.5).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(above, connectivity=8)
    out = np.array(seg, dtype=np.float32)
    if n <= 1:
        return out
    areas = stats[1:, cv2.CC_STAT_AREA]
    small = np.nonzero(areas < MIN_COMPONENT * areas.max())[0] + 1
    if len(small):
        out[np.isin(labels, small)] = 0.0
    kept = (out > 0.5).astype(np.uint8)
    padded = np.pad(1 - kept, 1, constant_values=1)
    cv2.floodFill(padded, None, (0, 0), 2)  # the background reached from the border
    holes = padded[1:-1, 1:-1] == 1
    out[holes] = 1.0
    return out


def _outline(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 0.5 crossings of ``seg`` between horizontal and vertical neighbours ``(N, 2)`` (x, y; sub-pixel,
    linear) and the unit normals there ``(N, 2)`` (gradient of the lightly blurred map)."""
    s = np.asarray(seg, dtype=np.float64) - 0.5
    points = []
    for axis in (1, 0):
        a = s[:, :-1] if axis == 1 else s[:-1, :]
        b = s[:, 1:] if axis == 1 else s[1:, :]
        v, u = np.nonzero((a >= 0) != (b >= 0))
        f = a[v, u] / (a[v, u] - b[v, u])
        points.append(np.column_stack([u + f, v]) if axis == 1 else np.column_stack([u, v + f]))
    p = np.concatenate(points)
    g = cv2.GaussianBlur(np.asarray(seg, dtype=np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    h, w = s.shape
    ui = np.clip(np.rint(p[:, 0]).astype(np.int64), 0, w - 1)
    vi = np.clip(np.rint(p[:, 1]).astype(np.int64), 0, h - 1)
    n = np.column_stack([gx[vi, ui], gy[vi, ui]]).astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return p, n


def _fit(
    src: np.ndarray, dst: np.ndarray, dst_normals: np.ndarray, *, iterations: int = 20, gate_px: float = 20.0
) -> tuple[np.ndarray, float, float]:
    """Similarity ``x = (tx, ty, log s, θ)`` mapping ``src`` ``(N, 2)`` onto the outline ``dst`` (point-to-line,
    Tukey); ``src`` is scaled and rotated about its centroid. Returns ``(x, robust scale px, inlier share)``."""
    tree = cKDTree(dst)
    centre = src.mean(axis=0)
    d = src - centre
    x = np.zeros(4)
    scale, share = float("nan"), 0.0
    for _ in range(iterations):
        c, s = np.cos(x[3]), np.sin(x[3])
        q = centre + np.exp(x[2]) * d @ np.array([[c, s], [-s, c]]) + x[:2]
        dist, idx = tree.query(q, distance_upper_bound=gate_px)
        ok = np.isfinite(dist)
        if np.count_nonzero(ok) < MIN_POINTS:
            return x, float("nan"), 0.0
        n, r = dst_normals[idx[ok]], np.einsum("ij,ij->i", dst_normals[idx[ok]], q[ok] - dst[idx[ok]])
        qd = q[ok] - centre - x[:2]
        J = np.column_stack([n, np.einsum("ij,ij->i", n, qd), n[:, 1] * qd[:, 0] - n[:, 0] * qd[:, 1]])
        scale = max(1.4826 * float(np.median(np.abs(r))), MIN_SCALE_PX)
        z = r / (TUKEY_C * scale)
        wt = np.where(np.abs(z) < 1.0, (1.0 - z * z) ** 2, 0.0)
        share = float(np.count_nonzero(wt) / len(src))
        H = (J * wt[:, None]).T @ J
        try:
            dx = -np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(4), (J * wt[:, None]).T @ r)
        except np.linalg.LinAlgError:
            return x, float("nan"), 0.0
        x = x + dx
        if np.abs(dx[:2]).max() < 1e-4 and abs(dx[2]) < 1e-6 and abs(dx[3]) < 1e-6:
            break
    return x, scale, share


def mask_motion(reference: np.ndarray, seg: np.ndarray) -> MaskMotion | None:
    """How ``seg``'s robot outline moved against ``reference``'s (both ``(H, W)`` probabilities in [0, 1], the
    same size); None when either has too little outline to say (see the module docstring)."""
    pa, na = _outline(_cleaned(reference))
    pb, nb = _outline(_cleaned(seg))
    if len(pa) < MIN_POINTS or len(pb) < MIN_POINTS:
        return None
    fwd, scale_f, share_f = _fit(pb, pa, na)  # seg -> reference: minus the motion
    bwd, scale_b, share_b = _fit(pa, pb, nb)  # reference -> seg: the motion
    if not (np.isfinite(scale_f) and np.isfinite(scale_b)):
        return None
    x = (bwd - fwd) / 2.0
    return MaskMotion(
        shift_px=(float(x[0]), float(x[1])),
        scale=float(np.expm1(x[2])),
        rotation_deg=float(np.degrees(x[3])),
        scale_px=(scale_f + scale_b) / 2.0,
        points=len(pa) + len(pb),
        inliers=(share_f * len(pb) + share_b * len(pa)) / (len(pa) + len(pb)),
    )


def _combined(views: dict[str, MaskMotion | None]) -> tuple[float | None, float | None]:
    """``(|mean shift| px, mean scale change)`` over the views that could say; None where none could."""
    known = [m for m in views.values() if m is not None]
    if not known:
        return None, None
    shift = np.mean([m.shift_px for m in known], axis=0)
    return float(np.hypot(*shift)), float(np.mean([m.scale for m in known]))


def thresholds(views: dict[str, MaskMotion | None], options: StillOptions) -> tuple[float, float]:
    """The ``(shift px, scale)`` thresholds for one frame pair: ``options``' scaled by the pair's edge noise
    (mean of the views' robust residual scales) over ``noise_ref_px``, within ``[min_factor, 1]``."""
    known = [m.scale_px for m in views.values() if m is not None]
    noise = float(np.mean(known)) if known else options.noise_ref_px
    factor = float(np.clip(noise / options.noise_ref_px, options.min_factor, 1.0))
    return options.max_shift_px * factor, options.max_scale * factor


def image_motion(reference: np.ndarray, gray: np.ndarray, region: np.ndarray) -> ImageMotion | None:
    """How the robot moved in grey image ``gray`` against ``reference`` (both ``(H, W)``, the same size): the
    2-D affine map of ECC (:func:`cv2.findTransformECC`) inside ``region`` ``(H, W)`` bool, the robot's pixels;
    None when the region is too small or the fit does not converge (images without structure there)."""
    vs, us = np.nonzero(region)
    if len(us) < MIN_IMAGE_PIXELS:
        return None
    h, w = region.shape
    pad = 8  # the crop's margin around the region (ECC's gradient filter reaches past it)
    u0, v0 = max(0, int(us.min()) - pad), max(0, int(vs.min()) - pad)
    u1, v1 = min(w, int(us.max()) + pad + 1), min(h, int(vs.max()) + pad + 1)
    a = np.ascontiguousarray(reference[v0:v1, u0:u1], dtype=np.float32)
    b = np.ascontiguousarray(gray[v0:v1, u0:u1], dtype=np.float32)
    mask = region[v0:v1, u0:u1].astype(np.uint8)
    warp = np.eye(2, 3, dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-7)
    try:
        correlation, found = cv2.findTransformECC(a, b, warp, cv2.MOTION_AFFINE, criteria, mask, 3)
    except cv2.error:  # no structure to align, or it did not converge
        return None
    fit = np.asarray(found, dtype=np.float64)
    A, t = fit[:, :2], fit[:, 2]
    if not (np.isfinite(A).all() and np.isfinite(t).all()):
        return None
    centre = np.array([us.mean() - u0, vs.mean() - v0])
    shift = A @ centre + t - centre  # where the reference's centroid is found in ``gray``
    return ImageMotion(
        shift_px=(float(shift[0]), float(shift[1])),
        scale=float(np.sqrt(abs(np.linalg.det(A))) - 1.0),
        rotation_deg=float(np.degrees(np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1]))),
        correlation=float(correlation),
    )


def background_shifts(grays: Sequence[np.ndarray], robot: np.ndarray) -> list[float]:
    """The shift (px) of each grey image's background against the first one's; ``robot`` (H, W) bool: the
    pixels left out (filled with the background's mean, so that they carry no structure)."""
    h, w = robot.shape
    window = cv2.createHanningWindow((w, h), cv2.CV_64F)
    background = ~robot
    if np.count_nonzero(background) < 0.1 * robot.size:
        return [float("nan")] * len(grays)  # the robot fills the view: no background to compare

    def prepared(gray: np.ndarray) -> np.ndarray:
        img = gray.astype(np.float64)
        img[robot] = img[background].mean()
        return img

    ref = prepared(grays[0])
    out = []
    for gray in grays:
        (dx, dy), _ = cv2.phaseCorrelate(ref, prepared(gray), window)
        out.append(float(np.hypot(dx, dy)))
    return out


def _mask_errors(
    i: int, ref: int, views: dict[str, MaskMotion | None], ious: dict[str, float], o: StillOptions
) -> list[str]:
    """Why frame ``i``'s masks say that the camera or the base moved since frame ``ref`` (empty: they do not)."""
    moved = "the camera or the robot base moved"
    if all(m is None for m in views.values()):
        return [f"frame {i} has the joints of frame {ref} but no robot outline to compare in either view: {moved}?"]
    shift, scale = _combined(views)
    assert shift is not None and scale is not None
    max_shift, max_scale = thresholds(views, o)
    found = []
    if shift > max_shift:
        found.append(f"moved by {shift:.2f} px (> {max_shift:.2f})")
    if abs(scale) > max_scale:
        found.append(f"changed size by {100 * scale:+.2f} % (beyond ±{100 * max_scale:.2f} %)")
    if o.min_iou is not None:
        low = {v: x for v, x in ious.items() if x < o.min_iou}
        if low:
            found.append(f"mask IoU {min(low.values()):.3f} < {o.min_iou:g} ({', '.join(sorted(low))})")
    if not found:
        return []
    return [f"frame {i} has the joints of frame {ref} but its robot silhouette {' and '.join(found)}: {moved}"]


def _image_errors(i: int, ref: int, m: ImageMotion | None, o: StillOptions) -> list[str]:
    """Why frame ``i``'s left image says that the camera or the base moved since frame ``ref`` (empty: it does
    not, or it cannot say)."""
    if m is None:
        return []
    found = []
    if m.shift > o.max_image_shift_px:
        found.append(f"moved by {m.shift:.2f} px (> {o.max_image_shift_px:g})")
    if abs(m.scale) > o.max_image_scale:
        found.append(f"changed size by {100 * m.scale:+.2f} % (beyond ±{100 * o.max_image_scale:g} %)")
    if not found:
        return []
    return [
        f"frame {i} has the joints of frame {ref} but the robot in its left image {' and '.join(found)}: "
        "the camera or the robot base moved"
    ]


def check_stillness(
    frames: Sequence[int],
    segs: Sequence[dict[str, np.ndarray]],
    left_images: Sequence[np.ndarray],
    joints: np.ndarray,
    options: StillOptions | None = None,
) -> Stillness:
    """Check that ``frames`` (their segmentations ``segs[k][view]`` as float probabilities at the image size,
    their left BGR images, ``joints`` (len(frames), n_joints)) show a still camera and robot base."""
    o = options or StillOptions()
    if not (len(frames) == len(segs) == len(left_images) == len(joints)):
        raise ValueError("frames, segs, left_images and joints must have one entry per frame")
    ref = frames[0]
    ious: dict[int, dict[str, float]] = {}
    motions: dict[int, dict[str, MaskMotion | None]] = {}
    images: dict[int, ImageMotion | None] = {}
    errors: list[str] = []
    grays = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img in left_images]
    near = np.ones((2 * IMAGE_REGION_PX + 1,) * 2, np.uint8)
    for k, i in enumerate(frames[1:], start=1):
        if np.abs(np.asarray(joints[k]) - np.asarray(joints[0])).max() > o.joint_tolerance_rad:
            continue  # another configuration: its silhouette differs anyway
        region = cv2.dilate(((segs[0]["left"] > 0.5) | (segs[k]["left"] > 0.5)).astype(np.uint8), near) > 0
        images[i] = image_motion(grays[0], grays[k], region)
        errors.extend(_image_errors(i, ref, images[i], o))
        ious[i] = {v: mask_iou(segs[0][v], segs[k][v]) for v in VIEWS}
        motions[i] = {v: mask_motion(segs[0][v], segs[k][v]) for v in VIEWS}
        errors.extend(_mask_errors(i, ref, motions[i], ious[i], o))
    robot = np.zeros(segs[0]["left"].shape, bool)
    for s in segs:
        robot |= s["left"] > 0.1
    robot = cv2.dilate(robot.astype(np.uint8), np.ones((2 * DILATE_PX + 1,) * 2, np.uint8)) > 0
    shifts = dict(zip(frames, background_shifts(grays, robot), strict=True))
    warnings = [
        f"the background of frame {i} is shifted by {s:.2f} px against frame {ref} (> {o.max_background_shift_px:g}): "
        "did the camera move?"
        for i, s in shifts.items()
        if np.isfinite(s) and s > o.max_background_shift_px
    ]
    return Stillness(ref, ious, motions, shifts, o, errors, warnings, images)
