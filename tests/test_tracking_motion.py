"""Motion cues and regimes of the adaptive tracker on hand-made segmentations."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tracking.motion import FIXED, REGIMES, MotionCues, classify, dilated_roi, hyperparameters, motion_cues

H, W = 120, 160


def _ellipse(cx: float, cy: float, angle: float, axes: tuple[int, int] = (40, 12)) -> np.ndarray:
    img = np.zeros((H * 8, W * 8), np.uint8)  # supersampled for sub-pixel motion
    cv2.ellipse(img, (round(cx * 8), round(cy * 8)), (axes[0] * 8, axes[1] * 8), angle, 0, 360, 255, -1)
    return cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0


def test_identical_segmentations_are_stable():
    a = _ellipse(80, 60, 20)
    cues = motion_cues(a, a, dilated_roi(a))
    assert cues.soft_iou == pytest.approx(1.0)
    assert cues.centroid_shift == pytest.approx(0.0, abs=1e-12)
    assert cues.angle_change_deg == pytest.approx(0.0, abs=1e-9)
    assert classify(cues) == "stable"


def test_translation_is_measured_in_diagonals():
    a, b = _ellipse(80, 60, 0), _ellipse(84, 63, 0)
    roi = dilated_roi(a) | dilated_roi(b)
    cues = motion_cues(a, b, roi)
    assert cues.centroid_shift == pytest.approx(5.0 / np.hypot(W, H), rel=0.05)
    assert cues.angle_change_deg < 0.1
    assert classify(cues) == "translation"


def test_rotation_is_measured_from_moments():
    a, b = _ellipse(80, 60, 10), _ellipse(80, 60, 25)
    cues = motion_cues(a, b, dilated_roi(a) | dilated_roi(b))
    assert cues.angle_change_deg == pytest.approx(15.0, abs=0.5)
    assert classify(cues) == "rotation"
    c, d = _ellipse(80, 60, 89), _ellipse(80, 60, -89)
    wrap = motion_cues(c, d, dilated_roi(c) | dilated_roi(d))
    assert wrap.angle_change_deg == pytest.approx(2.0, abs=0.5), "orientation wraps at 180°"


def test_roi_is_the_render_dilated_by_5_px():
    render = np.zeros((H, W))
    render[50, 70] = 1.0
    roi = dilated_roi(render)
    assert roi[50, 75] and not roi[50, 76] and roi[45, 70] and not roi[44, 70]


def test_regime_table_matches_the_paper():
    assert REGIMES["stable"].lr == 5e-4 and REGIMES["stable"].betas == (0.95, 0.999)
    assert REGIMES["rotation"].lr == 2.75e-2 and REGIMES["rotation"].betas == (0.9, 0.95)
    assert REGIMES["translation"].lr == 2.75e-2 and REGIMES["translation"].betas == (0.9, 0.98)
    assert all(h.weight_decay == 1e-4 and h.grad_clip == 0.1 for h in [*REGIMES.values(), *FIXED.values()])
    assert hyperparameters("fixed", "rotation").lr == 5e-3
    assert hyperparameters("fixed-aggressive", "stable").lr == 2.75e-2
    assert classify(MotionCues(0.99, 0.0005, 0.05)) == "translation", "low IoU without a cue: still moving"
    assert classify(MotionCues(0.996, 0.01, 0.5)) == "stable", "high IoU wins over the cues"
    assert classify(MotionCues(0.99, 0.01, 0.5)) == "rotation", "rotation is tested first"
    with pytest.raises(ValueError, match="unknown mode"):
        hyperparameters("wild", "stable")  # type: ignore[arg-type]
