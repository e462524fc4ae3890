"""A track's ``meta.json`` (``tracks/<run>/``) as read back: the keys its readers use, typed
(``schemas/sidecars/track.json`` has them all, described).

Written by ``rtd track`` and its live mode (:meth:`tracking.record.TrackRecord.meta`), ``rtd fuse`` and
``rtd score import``; every key is optional (an imported track has few), and each kind of run may add its own.
Poses ``T_cam_base`` map the robot base frame into the left camera's optical frame; metres.
"""

from __future__ import annotations

from typing import Any, TypedDict

__all__ = ["TrackInit", "TrackMeta", "TrackRobot"]


class TrackRobot(TypedDict, total=False):
    """The robot a run tracked (:meth:`robotrack_data.robot.RobotModel.describe`)."""

    name: str
    source: str  # builtin:NAME or a URDF path
    ee_link: str | None
    base_link: str


class TrackInit(TypedDict):
    """Where a run's start pose came from: ``kind`` truth, calibration or file, and its path."""

    kind: str
    source: str


class TrackMeta(TypedDict, total=False):
    """A track's ``meta.json``."""

    format: str  # rtd-track, or the format an imported track came from (tum, foundationpose, roboreg)
    format_version: str
    rtd_version: str
    reverse: bool  # the run played the sequence backwards
    tracker: str
    sequence: str
    resolution: str
    render_size: list[int]  # [width, height], px
    segmenter: dict[str, Any]
    pipeline: dict[str, Any]
    config: dict[str, Any]
    robot: TrackRobot
    occluders: list[dict[str, Any]]
    T_cam_base_init: list[list[float]]  # left camera optical <- robot base, m
    T_right_left: list[list[float]]  # right camera optical <- left camera optical, m
    frames: int
    held_frames: int
    start_held_frames: int  # frames whose contour alignment held the start pose (tracking.start_hold)
    quality: dict[str, Any]
    edge_bias_px_final: float | None  # px at render_size
    seconds: float
    masks: str | None
    init: TrackInit | None
    live: dict[str, Any]
    fused: dict[str, Any]
    sources: dict[str, TrackMeta]  # a fused track: its two runs' meta.json
    source: str  # an imported track: the file it came from
    inverted: bool
    n_frames: int
