"""The stereo tracker on a synthetic sequence with its noisy masks."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from robotrack_data.camera import zed2i_like
from robotrack_data.geometry import axis_angle_to_matrix, make_T
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from tracking.config import PAPER
from tracking.tracker import StereoTracker, TrackerConfig


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("track") / "seq"
    synthesize(out, SynthConfig(frames=16, width=480, height=270, seed=2))
    meta = json.loads((out / "synth.json").read_text())
    T_true = column_matrices(read_table(out / "truth.parquet", "truth"), "T_cam_base")
    masks = [
        [
            cv2.imread(str(out / "masks" / view / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) / 255.0
            for view in ("left", "right")
        ]
        for i in range(len(T_true))
    ]
    return np.array(meta["joint_positions_rad"]), T_true, masks


def _perturbed(T: np.ndarray) -> np.ndarray:
    return make_T(axis_angle_to_matrix(np.deg2rad(0.5) * np.array([0.0, 0.6, 0.8])), np.array([0.006, -0.008, 0.0])) @ T


def _track(sequence, mode: str, predict: str = "none", base: TrackerConfig = PAPER) -> tuple[np.ndarray, list]:
    q, T_true, masks = sequence
    config = replace(base, mode=mode, predict=predict)
    tracker = StereoTracker(load_robot("med7"), zed2i_like(480, 270), _perturbed(T_true[0]), config)
    results = [tracker.step(left, right, q) for left, right in masks]
    errors = np.array([np.linalg.norm(r.T_cam_base[:3, 3] - T[:3, 3]) for r, T in zip(results, T_true, strict=True)])
    return errors, results


def test_adaptive_tracking_follows_the_robot(sequence):
    errors, results = _track(sequence, "adaptive")
    assert errors.mean() < 0.03 and errors[-1] < 0.02, f"translation errors (m): {np.round(errors, 4)}"
    assert all(not r.held and np.isfinite(r.loss) for r in results)
    assert {r.regime for r in results} <= {"stable", "rotation", "translation"}
    assert all(0.5 < r.iou_left <= 1 and 0.5 < r.iou_right <= 1 for r in results)


def test_constant_velocity_prediction_tracks_too(sequence):
    errors, results = _track(sequence, "adaptive", predict="constant-velocity")
    assert errors.mean() < 0.03 and errors[-1] < 0.02, f"translation errors (m): {np.round(errors, 4)}"
    assert all(not r.held for r in results)


def test_the_robust_tracker_is_closer_than_the_papers(sequence):
    paper, _ = _track(sequence, "adaptive")
    robust, results = _track(sequence, "adaptive", predict="constant-velocity", base=TrackerConfig())
    assert robust.mean() < 0.7 * paper.mean(), f"robust {robust.mean():.4f} m, paper {paper.mean():.4f} m"
    assert {r.quality for r in results} <= {"converged", "lagging"} and all(r.contour_steps >= 0 for r in results)


def test_bad_configs_are_refused():
    for bad in ({"predict": "kalman"}, {"alpha": 1.5}, {"iters": 0, "contour_iters": 0}, {"mode": "fast"}):
        with pytest.raises(ValueError):
            TrackerConfig(**bad)


def test_fixed_modes_run_with_their_learning_rates(sequence):
    _, results = _track(sequence, "fixed")
    assert {r.lr for r in results} == {5e-3} and {r.regime for r in results} == {"fixed"}


def test_non_finite_segmentation_holds_the_pose(sequence):
    q, T_true, masks = sequence
    tracker = StereoTracker(load_robot("med7"), zed2i_like(480, 270), T_true[0])
    bad = np.full_like(masks[0][0], np.nan)
    result = tracker.step(bad, bad, q)
    assert result.held
    np.testing.assert_allclose(result.T_cam_base, T_true[0])
    ok = tracker.step(*masks[1], q)
    assert not ok.held and np.isfinite(ok.T_cam_base).all()


def test_init_files_and_bad_inputs(tmp_path):
    from tracking.run import TrackError, read_init

    T = make_T(axis_angle_to_matrix(np.array([0.1, 0.2, 0.3])), np.array([0.1, -0.2, 1.5]))
    (tmp_path / "init.json").write_text(json.dumps({"T_cam_base": T.tolist()}))
    np.save(tmp_path / "init.npy", T)
    np.savetxt(tmp_path / "init.csv", T, delimiter=",")
    for name in ("init.json", "init.npy", "init.csv"):
        np.testing.assert_allclose(read_init(tmp_path / name), T)
    (tmp_path / "bad.json").write_text(json.dumps({"T_cam_base": np.eye(3).tolist()}))
    with pytest.raises(TrackError, match="T_cam_base"):
        read_init(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(TrackError, match="expected JSON with a 'T_cam_base'"):
        read_init(tmp_path / "other.json")
