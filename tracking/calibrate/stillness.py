"""Are the frames of a static calibration still? Camera and robot base must not move between them.

A calibration fits one ``T_cam_base`` to all its frames; if the camera or the base moved in between, it fits
none of them. Two checks, on the frames' segmentations and left images, before any fitting:

* **Robot masks** — frames whose joints equal the reference frame's (the first one) must show the same
  silhouette: the IoU of their robot masks (``seg > 0.5``) against the reference, per view, must be at least
  ``min_mask_iou``. A camera or a base that moved changes the silhouette (on rtd's synthetic data: IoU 0.99
  between still frames with noisy masks, 0.6–0.95 once the camera or the base moves). This is the check
  that fails a calibration. Frames with other joints (several configurations, Hydra-style) are not compared.
* **Background** — the shift of the left image's background against the reference (phase correlation with a
  Hann window, the robot's pixels of every frame, dilated, replaced by the background's mean). A camera that
  moved shifts it (0.4–0.75 px on rtd's synthetic camera motion, 0.01 px between still frames); a base that
  moved does not. Scenes change for other reasons (people, light), so this one only warns, beyond
  ``max_background_shift_px``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

DILATE_PX = 7  # margin around the robot's pixels left out of the background


@dataclass(frozen=True)
class Stillness:
    """The two checks' numbers for each frame against ``reference_frame``, and what they found."""

    reference_frame: int
    mask_iou: dict[int, dict[str, float]]  # frames with the reference's joints: robot-mask IoU per view
    background_shift_px: dict[int, float]  # every frame: the left background's shift
    min_mask_iou: float
    max_background_shift_px: float
    errors: list[str] = field(default_factory=list)  # a moved camera or base, from the masks
    warnings: list[str] = field(default_factory=list)  # a moved background

    @property
    def still(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict:
        return {
            "reference_frame": self.reference_frame,
            "mask_iou": [{"frame_index": i, **v} for i, v in self.mask_iou.items()],
            "background_shift_px": [{"frame_index": i, "shift_px": s} for i, s in self.background_shift_px.items()],
            "min_mask_iou": self.min_mask_iou,
            "max_background_shift_px": self.max_background_shift_px,
            "still": self.still,
            "errors": list(self.errors),
            "warnings": list(self.warnings),
        }


def mask_iou(a: np.ndarray, b: np.ndarray, threshold: float = 0.5) -> float:
    """IoU of ``a > threshold`` and ``b > threshold`` (1 when both are empty)."""
    ma, mb = a > threshold, b > threshold
    union = np.count_nonzero(ma | mb)
    return 1.0 if union == 0 else float(np.count_nonzero(ma & mb) / union)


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


def check_stillness(
    frames: Sequence[int],
    segs: Sequence[dict[str, np.ndarray]],
    left_images: Sequence[np.ndarray],
    joints: np.ndarray,
    *,
    min_mask_iou: float = 0.95,
    max_background_shift_px: float = 0.25,
    joint_tolerance_rad: float = 1e-3,
) -> Stillness:
    """Check that ``frames`` (their segmentations ``segs[k][view]`` as float probabilities at the image size,
    their left BGR images, ``joints`` (len(frames), n_joints)) show a still camera and robot base."""
    if not (len(frames) == len(segs) == len(left_images) == len(joints)):
        raise ValueError("frames, segs, left_images and joints must have one entry per frame")
    ref = frames[0]
    ious: dict[int, dict[str, float]] = {}
    errors: list[str] = []
    for k, i in enumerate(frames[1:], start=1):
        if np.abs(np.asarray(joints[k]) - np.asarray(joints[0])).max() > joint_tolerance_rad:
            continue  # another configuration: its silhouette differs anyway
        ious[i] = {v: mask_iou(segs[0][v], segs[k][v]) for v in ("left", "right")}
        low = {v: x for v, x in ious[i].items() if x < min_mask_iou}
        if low:
            worst = min(low.values())
            errors.append(
                f"frame {i} has the joints of frame {ref} but another robot silhouette (mask IoU {worst:.3f} "
                f"< {min_mask_iou:g}, {', '.join(sorted(low))}): the camera or the robot base moved"
            )
    robot = np.zeros(segs[0]["left"].shape, bool)
    for s in segs:
        robot |= s["left"] > 0.1
    robot = cv2.dilate(robot.astype(np.uint8), np.ones((2 * DILATE_PX + 1,) * 2, np.uint8)) > 0
    grays = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img in left_images]
    shifts = dict(zip(frames, background_shifts(grays, robot), strict=True))
    warnings = [
        f"the background of frame {i} is shifted by {s:.2f} px against frame {ref} (> {max_background_shift_px:g}): "
        "did the camera move?"
        for i, s in shifts.items()
        if np.isfinite(s) and s > max_background_shift_px
    ]
    return Stillness(ref, ious, shifts, min_mask_iou, max_background_shift_px, errors, warnings)
