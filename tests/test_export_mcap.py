"""``rtd export mcap``: the MCAP read back with mcap's ROS 2 decoder and with rosbags' AnyReader.

One export of the shared report dataset (tests/test_overlay.py: 8 frames at 640x360, tracked by the robust
tracker, reference poses) is checked topic by topic: counts, the tf chain against the track's ``T_cam_base`` and
the robot's forward kinematics, CameraInfo against the calibration, the images against the decoded video, the
overlay against the rendered silhouette, the robot description and meshes, and the shipped Foxglove layout.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability

from robotrack_data.cli.main import cli
from robotrack_data.export.mcap import TAG_FRAME, TOPICS, foxglove_layout, foxglove_layout_path
from robotrack_data.geometry import quat_to_matrix
from robotrack_data.report import render_silhouette
from robotrack_data.robot import load_robot
from robotrack_data.robot.med7 import med7_urdf_text
from robotrack_data.score import read_track
from robotrack_data.sequence import Sequence
from robotrack_data.tables import column_vectors
from tests.test_overlay import TRACKER_RUN, build_report_dataset

ROOT = Path(__file__).resolve().parents[1]
PER_FRAME = [t for t in TOPICS if t not in ("/tf_static", "/robot_description", "/robot_meshes", "/reference/tag_pose")]
LATCHED = ("/tf_static", "/robot_description", "/robot_meshes")

pytestmark = pytest.mark.slow


class Export:
    def __init__(self, seq: Sequence, path: Path, output: str) -> None:
        self.seq = seq
        self.path = path
        self.output = output
        self.track = read_track(seq.path / "tracks" / TRACKER_RUN)
        self.robot = load_robot("med7")
        self.rig = seq.rig()
        with AnyReader([path]) as reader:
            self.connections = {c.topic: c for c in reader.connections}
            self.messages: dict[str, list[tuple[int, Any]]] = {t: [] for t in self.connections}
            for conn, log_ns, raw in reader.messages():
                self.messages[conn.topic].append((log_ns, reader.deserialize(raw, conn.msgtype)))


@pytest.fixture(scope="session")
def export(tmp_path_factory: pytest.TempPathFactory) -> Export:
    data = build_report_dataset(tmp_path_factory)
    out = tmp_path_factory.mktemp("mcap") / "seq.mcap"
    res = CliRunner().invoke(cli, ["export", "mcap", str(data.seq), str(out), "--track", TRACKER_RUN])
    assert res.exit_code == 0, res.output
    return Export(Sequence.open(data.seq), out, res.output)


def _matrix(transform: Any) -> np.ndarray:
    """``T_parent_child`` (4, 4) of a geometry_msgs Transform (or Pose: position / orientation)."""
    t = getattr(transform, "translation", None) or transform.position
    r = getattr(transform, "rotation", None) or transform.orientation
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix([r.x, r.y, r.z, r.w])
    T[:3, 3] = (t.x, t.y, t.z)
    return T


def _stamp_ns(header: Any) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _tree(*tf_messages: Any) -> dict[str, tuple[str, np.ndarray]]:
    """child -> (parent, T_parent_child) over the transforms of the messages; a child never has two parents."""
    tree: dict[str, tuple[str, np.ndarray]] = {}
    for msg in tf_messages:
        for ts in msg.transforms:
            assert ts.child_frame_id not in tree, f"{ts.child_frame_id} has two parents"
            tree[ts.child_frame_id] = (ts.header.frame_id, _matrix(ts.transform))
    return tree


def _chain(tree: dict[str, tuple[str, np.ndarray]], root: str, frame: str) -> np.ndarray:
    """``T_root_frame`` composed along the tree's parent links."""
    T = np.eye(4)
    while frame != root:
        assert frame in tree, f"{frame} is not connected to {root}"
        parent, T_parent_frame = tree[frame]
        T = T_parent_frame @ T
        frame = parent
    return T


def test_every_topic_is_written_with_its_count(export):
    n = len(export.seq)
    assert set(export.connections) == set(TOPICS)
    for topic, msgtype in TOPICS.items():
        assert export.connections[topic].msgtype == msgtype
    for topic in PER_FRAME:
        assert len(export.messages[topic]) == n, topic
    for topic in LATCHED:
        assert len(export.messages[topic]) == 1, topic
        qos = export.connections[topic].ext.offered_qos_profiles
        assert [q.durability for q in qos] == [QosDurability.TRANSIENT_LOCAL], topic
    assert export.connections["/tf"].ext.offered_qos_profiles[0].durability == QosDurability.VOLATILE
    valid = np.asarray(read_reference_valid(export.seq))
    assert len(export.messages["/reference/tag_pose"]) == int(valid.sum()) > 0
    assert f"{n} frames, {len(TOPICS)} topics" in export.output


def read_reference_valid(seq: Sequence) -> list[bool]:
    from robotrack_data.reference import read_reference

    return read_reference(seq.path / "reference.parquet").column("valid").to_pylist()


def test_stamps_are_the_frame_stamps_as_header_and_log_times(export):
    stamps = export.seq.stamps_ns.tolist()
    for topic in ("/tf", "/joint_states", "/left/image/compressed", "/right/camera_info", "/left/overlay/compressed"):
        log_times = [t for t, _ in export.messages[topic]]
        assert log_times == stamps, topic
        if topic == "/tf":
            heads = [_stamp_ns(ts.header) for _, m in export.messages[topic] for ts in m.transforms]
            assert set(heads) == set(stamps)
        else:
            assert [_stamp_ns(m.header) for _, m in export.messages[topic]] == stamps, topic
    for topic in LATCHED:
        assert export.messages[topic][0][0] == stamps[0]


def test_tf_chain_reproduces_the_track_and_forward_kinematics(export):
    left, right = export.rig.left.frame_id, export.rig.right.frame_id
    robot = export.robot
    (static,) = [m for _, m in export.messages["/tf_static"]]
    q = export.seq.joint_positions_for(robot.joint_names)
    poses = dict(zip(export.track.frame_index.tolist(), export.track.T_cam_base, strict=True))
    reference = {i: T for i, T in enumerate(_reference_poses(export.seq))}
    tag_frames = 0
    for i, (_, msg) in enumerate(export.messages["/tf"]):
        tree = _tree(static, msg)
        assert tree[robot.base_link][0] == left, "the tracked edge: left optical -> robot base"
        np.testing.assert_allclose(_chain(tree, left, robot.base_link), poses[i], rtol=0, atol=1e-9)
        fk = robot.fk(q[i])
        for link in robot.links:
            np.testing.assert_allclose(_chain(tree, robot.base_link, link), fk[link], rtol=0, atol=1e-9)
        T_left_ee = poses[i] @ fk[robot.ee_link]
        np.testing.assert_allclose(_chain(tree, left, robot.ee_link), T_left_ee, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.linalg.inv(_chain(tree, left, right)), export.rig.T_right_left, atol=1e-9)
        if TAG_FRAME in tree:
            tag_frames += 1
            np.testing.assert_allclose(_chain(tree, left, TAG_FRAME), reference[i], rtol=0, atol=1e-9)
        else:
            assert reference[i] is None
    assert tag_frames == len(export.messages["/reference/tag_pose"])
    for _, pose in export.messages["/reference/tag_pose"]:
        i = export.seq.stamps_ns.tolist().index(_stamp_ns(pose.header))
        assert pose.header.frame_id == left
        np.testing.assert_allclose(_matrix(pose.pose), reference[i], rtol=0, atol=1e-9)
    static_tree = _tree(static)
    assert static_tree[right][0] == left
    np.testing.assert_allclose(np.linalg.inv(static_tree[right][1]), export.rig.T_right_left, atol=1e-12)
    assert static_tree[robot.ee_link][0] == "lbr_link_7", "the fixed joint to the flange frame is static"


def _reference_poses(seq: Sequence) -> list[np.ndarray | None]:
    from robotrack_data.reference import read_reference
    from robotrack_data.tables import column_matrices

    table = read_reference(seq.path / "reference.parquet")
    T = column_matrices(table, "T_cam_tag")
    by_frame = {
        int(i): T[k]
        for k, (i, ok) in enumerate(
            zip(table.column("frame_index").to_pylist(), table.column("valid").to_pylist(), strict=True)
        )
        if ok
    }
    return [by_frame.get(i) for i in range(len(seq))]


def test_joint_states_and_camera_info_match_the_sequence(export):
    robot = export.robot
    q = export.seq.joint_positions_for(robot.joint_names)
    for i, (_, msg) in enumerate(export.messages["/joint_states"]):
        assert tuple(msg.name) == robot.joint_names
        np.testing.assert_array_equal(msg.position, q[i])
    table = export.seq.calibration_table
    rows = {cam: k for k, cam in enumerate(table.column("camera").to_pylist())}
    for view, cam in (("left", export.rig.left), ("right", export.rig.right)):
        for _, info in export.messages[f"/{view}/camera_info"]:
            assert (info.width, info.height) == (cam.width, cam.height)
            assert info.header.frame_id == cam.frame_id
            assert info.distortion_model == cam.distortion_model
            np.testing.assert_array_equal(info.k, cam.K.reshape(-1))
            np.testing.assert_array_equal(info.d, cam.D)
            np.testing.assert_array_equal(info.r, column_vectors(table, "r")[rows[view]])
            np.testing.assert_array_equal(info.p, column_vectors(table, "p")[rows[view]])


def _decode(msg: Any) -> np.ndarray:
    assert msg.format == "jpeg"
    image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def test_images_decode_to_the_sequence_frames(export):
    for i, frame in enumerate(export.seq.frames()):
        for view, original in (("left", frame.left), ("right", frame.right)):
            _, msg = export.messages[f"/{view}/image/compressed"][i]
            assert msg.header.frame_id == getattr(export.rig, view).frame_id
            image = _decode(msg)
            assert image.shape == original.shape
            psnr = cv2.PSNR(image, original)
            assert psnr > 35, f"frame {i} {view}: JPEG quality 90 gives {psnr:.1f} dB"


def test_overlay_outlines_the_tracked_silhouette(export):
    robot, rig = export.robot, export.rig
    q = export.seq.joint_positions_for(robot.joint_names)
    for i, frame in enumerate(export.seq.frames()):
        T_cam_base = export.track.T_cam_base[i]
        for view, original, T_view in (("left", frame.left, np.eye(4)), ("right", frame.right, rig.T_right_left)):
            cam = getattr(rig, view)
            overlay = _decode(export.messages[f"/{view}/overlay/compressed"][i][1]).astype(np.int32)
            magenta = np.minimum(overlay[..., 0], overlay[..., 2]) - overlay[..., 1]
            ref = original.astype(np.int32)
            painted = (magenta - (np.minimum(ref[..., 0], ref[..., 2]) - ref[..., 1])) > 60
            mask = render_silhouette(robot, q[i], T_view @ T_cam_base, cam)
            edge = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0).astype(bool)
            distance = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 5)
            assert painted.sum() > 0.5 * edge.sum(), f"frame {i} {view}: the outline is drawn"
            assert np.median(distance[painted]) <= 2.0, f"frame {i} {view}: on the silhouette's boundary"


def test_robot_description_and_meshes(export):
    robot = export.robot
    ((_, description),) = export.messages["/robot_description"]
    assert description.data == med7_urdf_text()
    ((_, meshes),) = export.messages["/robot_meshes"]
    assert [m.header.frame_id for m in meshes.markers] == [m.link for m in robot.meshes]
    for marker, mesh in zip(meshes.markers, robot.meshes, strict=True):
        assert marker.type == 11 and marker.frame_locked  # TRIANGLE_LIST in the link frame
        points = np.array([(p.x, p.y, p.z) for p in marker.points])
        np.testing.assert_array_equal(points, mesh.vertices[mesh.faces.reshape(-1)])


def test_mcap_ros2_decoder_reads_every_message(export):
    counts: dict[str, int] = {}
    first: dict[str, Any] = {}
    with export.path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == sum(map(len, export.messages.values()))
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            first.setdefault(channel.topic, (channel, message, decoded))
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
    assert counts == {t: len(m) for t, m in export.messages.items()}
    channel, message, tf = first["/tf"]
    (base,) = [t for t in tf.transforms if t.child_frame_id == export.robot.base_link]
    np.testing.assert_allclose(_matrix(base.transform), export.track.T_cam_base[0], rtol=0, atol=1e-9)
    assert message.log_time == int(export.seq.stamps_ns[0])
    assert "durability: transient_local" in first["/tf_static"][0].metadata["offered_qos_profiles"]
    assert "durability: volatile" in channel.metadata["offered_qos_profiles"]


def test_the_foxglove_layout_names_written_topics(export):
    layout = foxglove_layout()
    assert foxglove_layout_path().name == "foxglove_layout.json"
    assert str(foxglove_layout_path()) in export.output
    panels = layout["configById"]
    named: set[str] = set()
    for config in panels.values():
        mode = config.get("imageMode", {})
        named |= {mode[k] for k in ("imageTopic", "calibrationTopic") if k in mode}
        named |= set(mode.get("annotations", {})) | set(config.get("topics", {}))
        named |= {p["value"].split(".")[0] for p in config.get("paths", [])}
    assert named and named <= set(TOPICS), f"layout topics not in the export: {sorted(named - set(TOPICS))}"
    assert {"/left/overlay/compressed", "/right/overlay/compressed", "/robot_meshes"} <= named
    assert panels["3D!rtd-scene"]["followTf"] == export.robot.base_link

    def leaves(node: Any) -> set[str]:
        return {node} if isinstance(node, str) else leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == set(panels)
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "foxglove_layout.json" in package_data.get("robotrack_data.export", []), "ship the layout as package data"


def test_existing_output_is_refused_and_a_failed_export_leaves_nothing(export, tmp_path):
    runner = CliRunner()
    before = export.path.stat().st_mtime_ns
    res = runner.invoke(cli, ["export", "mcap", str(export.seq.path), str(export.path), "--track", TRACKER_RUN])
    assert res.exit_code == 1 and res.output.strip().startswith("error:") and "--force" in res.output
    assert export.path.stat().st_mtime_ns == before
    out = tmp_path / "x.mcap"
    res = runner.invoke(cli, ["export", "mcap", str(export.seq.path), str(out), "--track", "no-such-run"])
    assert res.exit_code == 1 and "no such track" in res.output
    res = runner.invoke(cli, ["export", "mcap", str(export.seq.path), str(tmp_path / "x.bag"), "--track", TRACKER_RUN])
    assert res.exit_code == 1 and ".mcap" in res.output
    assert list(tmp_path.iterdir()) == [], "no output and no temporary left behind"


def test_help_says_what_is_written():
    res = CliRunner().invoke(cli, ["export", "mcap", "--help"])
    assert res.exit_code == 0
    for word in ("/tf", "/tf_static", "/robot_description", "/robot_meshes", "camera_info", "overlay", "Foxglove"):
        assert word in res.output
