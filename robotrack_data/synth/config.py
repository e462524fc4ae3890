"""Parameters of ``rtd synth`` (every one is recorded in ``synth.json``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from robotrack_data.errors import SynthError
from robotrack_data.synth.bag import Storage, Topics
from robotrack_data.synth.motion import MotionKind, MotionProfile
from robotrack_data.synth.noise import MaskNoise, SensorNoise
from robotrack_data.synth.tag import TagSpec

Occlusion = Literal["none", "mild", "severe"]


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines a synthetic sequence; the same config gives the same bytes."""

    frames: int = 120
    width: int = 1920
    height: int = 1080
    fps: float = 10.0
    kind: MotionKind = "robot"
    occlusion: Occlusion = "none"
    seed: int = 0
    storage: Storage = "mcap"
    depth: bool = False
    robot: str = "med7"
    package_paths: dict[str, str] = field(default_factory=dict)
    name: str | None = None
    fx_1080p: float = 1067.0
    baseline_m: float = 0.12
    joint_rate_hz: float = 100.0
    start_ns: int = 1_700_000_000_000_000_000
    image_latency_ns: int = 25_000_000
    motion_scale: float = 1.0
    motion: MotionProfile = field(default_factory=MotionProfile)
    tag: TagSpec = field(default_factory=TagSpec)
    tag_yaw_deg: float = 0.0
    sensor: SensorNoise = field(default_factory=SensorNoise)
    mask: MaskNoise = field(default_factory=MaskNoise)
    topics: Topics = field(default_factory=Topics)
    images: bool = True  # False: truth, masks and silhouettes only (no bag, no camera images)

    def __post_init__(self) -> None:
        if self.frames < 8:
            raise SynthError(
                f"`frames` must be at least 8 (calibrate–move–calibrate), got {self.frames}", param="frames"
            )
        if self.width < 64 or self.height < 36:
            raise SynthError(f"resolution {self.width}x{self.height} is too small (at least 64x36)")
        if self.fps <= 0 or self.joint_rate_hz < self.fps:
            raise SynthError(
                "`fps` must be positive and `joint_rate_hz` at least the frame rate", param=("fps", "joint_rate_hz")
            )
        if self.kind not in ("robot", "camera", "both"):
            raise SynthError(f"unknown `kind` {self.kind!r}; use robot, camera or both", param="kind")
        if self.occlusion not in ("none", "mild", "severe"):
            raise SynthError(f"unknown `occlusion` {self.occlusion!r}; use none, mild or severe", param="occlusion")
        if self.storage not in ("mcap", "sqlite3"):
            raise SynthError(f"unknown `storage` {self.storage!r}; use mcap or sqlite3", param="storage")
        if self.seed < 0:
            raise SynthError(f"`seed` must be non-negative, got {self.seed}", param="seed")
        res = self.mask.resolution
        if res is not None and (res[0] > self.width or res[1] > self.height):
            raise SynthError(
                f"`mask.resolution` {res[0]}x{res[1]} is larger than the images ({self.width}x{self.height}): a "
                "network's output is at most the image size",
                param="mask.resolution",
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
