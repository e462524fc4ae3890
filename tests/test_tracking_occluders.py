"""Known occluders (the tag plate): rendered with the robot, hiding it, left out of the loss."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import trimesh

from robotrack_data.camera import zed2i_like
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from tests.test_tracking_render import H, K, W, _ellipsoid
from tracking.occluders import Occluder, OccluderError, read_tag_plate, tag_plate
from tracking.silhouette import coverage, neighbours, render_occluded_silhouette, render_silhouette
from tracking.tracker import StereoTracker, TrackerConfig


def _scene(box_x: float, box_z: float):
    """An ellipsoid 0.8 m in front of the camera and a 6 cm box centred at ``(box_x, 0, box_z)``."""
    p, f = _ellipsoid()
    p = p + np.array([0.0, 0.0, 0.8])
    box = trimesh.creation.box(extents=(0.06, 0.06, 0.01))
    bv = np.asarray(box.vertices) + np.array([box_x, 0.0, box_z])
    verts = np.concatenate([p, bv])
    faces = np.concatenate([f, np.asarray(box.faces, np.int64) + len(p)])
    return torch.as_tensor(verts), neighbours(faces), len(f), p, f


def test_occluder_in_front_hides_the_object():
    verts, topo, n_obj, p, f = _scene(0.05, 0.6)
    mask, occluded = render_occluded_silhouette(verts, topo, n_obj, K, W, H)
    obj = coverage(p, f, K, W, H) >= 0
    box_only = coverage(verts.numpy(), topo.faces, K, W, H) >= n_obj
    np.testing.assert_array_equal(occluded, box_only)
    assert (occluded & obj).sum() > 100, "the box covers part of the object"
    hard = mask.numpy() > 0.5
    assert not hard[occluded].any()
    differ = hard != (obj & ~occluded)
    assert differ.mean() <= 0.005, differ.sum()


def test_occluder_behind_changes_nothing_on_the_object():
    verts, topo, n_obj, p, f = _scene(0.2, 1.2)
    mask, occluded = render_occluded_silhouette(verts, topo, n_obj, K, W, H)
    plain = render_silhouette(torch.as_tensor(p), f, K, W, H)
    obj = coverage(p, f, K, W, H) >= 0
    assert occluded.any() and not (occluded & obj).any()
    # identical except on the object's edge pairs that touch the visible box, which stay hard
    near_box = cv2.dilate(occluded.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    np.testing.assert_allclose(mask.numpy()[~near_box], plain.numpy()[~near_box], atol=1e-12)


def test_no_gradient_across_occlusion_edges():
    verts, topo, n_obj, p, f = _scene(0.05, 0.6)
    verts = verts.clone().requires_grad_(True)
    mask, occluded = render_occluded_silhouette(verts, topo, n_obj, K, W, H)
    near_box = cv2.dilate(occluded.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~occluded
    far_from_outline = near_box & (cv2.erode((coverage(p, f, K, W, H) >= 0).astype(np.uint8), np.ones((5, 5))) > 0)
    assert far_from_outline.any()
    (mask * torch.as_tensor(far_from_outline, dtype=mask.dtype)).sum().backward()
    assert float(verts.grad.abs().sum()) == 0.0


def test_bad_occluders_are_refused(tmp_path):
    with pytest.raises(OccluderError, match="positive"):
        tag_plate(np.eye(4), "lbr_link_ee", size_m=0.0)
    with pytest.raises(OccluderError, match="face indices"):
        Occluder("x", "lbr_link_ee", np.eye(4), np.zeros((3, 3)), np.array([[0, 1, 5]]))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(OccluderError, match="T_link_o"):
        tag_plate(bad, "lbr_link_ee")
    (tmp_path / "ee.json").write_text(json.dumps({"T_ee_tag": np.eye(4).tolist(), "ee_link": "lbr_link_7"}))
    plate = read_tag_plate(tmp_path / "ee.json", default_link="lbr_link_ee", size_m=0.05)
    assert plate.link == "lbr_link_7" and np.allclose(np.ptp(plate.vertices, axis=0), [0.05, 0.05, 0.004])
    assert plate.vertices[:, 2].max() == pytest.approx(0.0), "the printed face is at z = 0"
    with pytest.raises(ValueError, match="not a link"):
        StereoTracker(load_robot("med7"), zed2i_like(96, 54), np.eye(4), occluders=[tag_plate(np.eye(4), "nope")])


@pytest.mark.slow
def test_the_tag_plate_explains_the_hidden_robot_pixels(tmp_path):
    out = tmp_path / "seq"
    synthesize(out, SynthConfig(frames=8, width=480, height=270, seed=2))
    meta = json.loads((out / "synth.json").read_text())
    T0 = column_matrices(read_table(out / "truth.parquet", "truth"), "T_cam_base")[0]
    q = np.array(meta["joint_positions_rad"])
    sil = {
        v: (cv2.imread(str(out / "silhouettes" / v / "000000.png"), cv2.IMREAD_UNCHANGED) > 0)
        for v in ("left", "right")
    }
    robot = load_robot("med7")
    losses, ious = {}, {}
    for with_plate in (False, True):
        occ = [tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)] if with_plate else []
        tracker = StereoTracker(robot, zed2i_like(480, 270), T0, TrackerConfig(iters=1), occluders=occ)
        tracker.set_joints(q)
        views, loss = tracker.render(torch.as_tensor(T0), {v: s.astype(np.float64) for v, s in sil.items()})
        losses[with_plate] = float(loss)
        ious[with_plate] = min(
            float(
                ((tracker.full_image(*views[v], v) > 0.5) & sil[v]).sum()
                / ((tracker.full_image(*views[v], v) > 0.5) | sil[v]).sum()
            )
            for v in sil
        )
    assert ious[True] >= 0.99 and ious[False] < ious[True], ious
    assert losses[True] < 0.6 * losses[False], losses
