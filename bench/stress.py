"""The tracker's stress suite: segmentations and motion that real segmenters and real recordings give.

``rtd synth``'s default masks are one generator's noise: coherent in time, unbiased, at the image resolution.
Real networks are biased (dilated or eroded by a fraction of a pixel, more when their low-resolution output
is upsampled), flicker from frame to frame, take thin things attached to the robot for robot, and real carts
and cameras move faster. Each :data:`CONDITIONS` entry varies one of these (``hard`` all at once) on
synthetic stereo sequences of the **real** LBR Med 7 (73k triangles, ``$RTD_MED7_DIR``), rendered and tracked
with its meshes, at 960x540 and 10 Hz (60 frames: 9 static, 42 moving, 9 static).

:data:`PROBES` are conditions beyond the suite's (larger edge biases, a coarser and softer warp, faster motion,
quarter-resolution masks, noise independent from frame to frame, clutter), tracked the same way
(``bench/track.py --part probes``): how the defaults carry over to data they were not chosen on.

:func:`build_suite` synthesises the sequences (masks only: no bag and no camera images) into a cache folder
(reused while the configuration is unchanged); :func:`track_suite` tracks each from its first frame's true
pose forward and from its last frame's true pose in reverse, and :func:`summarise` reports the paper's
metrics of the tag position (``T_cam_base · FK(q) · T_ee_tag`` against the truth, in the left camera frame)
per condition and pooled: mean 3D error, σ, % < 1 cm, % > 5 cm, max, per-axis signed bias, the static
endpoint error (the run's last frame: the tag and ``T_cam_base``), iterations and optimisation frames/s.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robotrack_data.camera import zed2i_like
from robotrack_data.geometry import rotation_angle_deg
from robotrack_data.masks import open_masks
from robotrack_data.robot import RobotModel, load_robot
from robotrack_data.score.summary import pooled_stats
from robotrack_data.synth import MOTION_PRESETS, MaskNoise, SynthConfig, mask_preset, synthesize
from robotrack_data.synth.motion import MotionProfile
from robotrack_data.tables import column_matrices, read_table
from tracking.occluders import tag_plate
from tracking.tracker import StereoTracker, TrackerConfig

REPO = Path(__file__).resolve().parents[1]
MED7_DIR = Path(os.environ.get("RTD_MED7_DIR", REPO.parent / "shared/robots/lbr_med7"))
WIDTH, HEIGHT = 960, 540
SIZE = (WIDTH, HEIGHT)


@dataclass(frozen=True)
class Condition:
    """One stress condition: what moves, the occlusion, the mask noise and the motion profile (a preset's name
    or a profile)."""

    name: str
    description: str
    kind: str = "robot"
    occlusion: str = "none"
    mask: MaskNoise = field(default_factory=MaskNoise)
    motion: str | MotionProfile = "default"


CONDITIONS: tuple[Condition, ...] = (
    Condition("default", "rtd synth's default masks, robot moves", "robot"),
    Condition("dilated", "masks dilated by 0.75 px, camera moves", "camera", mask=MaskNoise(edge_bias_px=(0.75, 0.75))),
    Condition("eroded", "masks eroded by 0.75 px, robot moves", "robot", mask=MaskNoise(edge_bias_px=(-0.75, -0.75))),
    Condition(
        "lowres",
        "masks made at 480x270, bias drawn in -0.5..0.5 px there, upsampled; both move",
        "both",
        mask=MaskNoise(resolution=(480, 270), edge_bias_px=(-0.5, 0.5), edge_jitter_px=0.6, edge_softness_px=0.6),
    ),
    Condition(
        "structures",
        "two thin false positives (cables, instruments) attached",
        "robot",
        mask=MaskNoise(fp_structures=2.0),
    ),
    Condition(
        "flicker",
        "noise 30 % coherent from frame to frame, camera moves",
        "camera",
        mask=MaskNoise(temporal_coherence=0.3),
    ),
    Condition("fast-robot", "base peaks at 0.7 m/s and 70°/s", "robot", motion="fast"),
    Condition("fast-camera", "camera peaks at 0.7 m/s and 70°/s (pan)", "camera", motion="fast"),
    Condition("occluded", "an operator's arm rests on a link", "robot", occlusion="mild"),
    Condition(
        "hard",
        "the hard preset: all of the above at once, both move",
        "both",
        mask=mask_preset("hard", (WIDTH, HEIGHT)),
    ),
)


#: off-suite probes (``bench/track.py --part probes``): segmentations and motion beyond the suite's, to see how
#: its defaults carry over to data they were not chosen on. Only ``dilated-1.5`` informed a default (the width of
#: the edge-bias prior, tracking.tracker._BIAS_PRIOR_FLOOR); the others were never tuned on.
PROBES: tuple[Condition, ...] = (
    Condition("dilated-1.5", "masks dilated by 1.5 px, robot moves", "robot", mask=MaskNoise(edge_bias_px=(1.5, 1.5))),
    Condition(
        "eroded-1.5", "masks eroded by 1.5 px, camera moves", "camera", mask=MaskNoise(edge_bias_px=(-1.5, -1.5))
    ),
    Condition(
        "warped",
        "edges warped by 2 px at a 48 px scale and 2.5 px soft, both move",
        "both",
        mask=MaskNoise(edge_jitter_px=2.0, edge_jitter_scale_px=48.0, edge_softness_px=2.5),
    ),
    Condition(
        "faster",
        "peaks of 1.2 m/s and 120°/s, both move",
        "both",
        motion=MotionProfile(fast_fraction=0.12, peak_speed_mps=1.2, peak_rate_dps=120.0),
    ),
    Condition(
        "quarter",
        "masks made at 240x135, bias drawn in -0.5..0.5 px there, upsampled",
        "robot",
        mask=MaskNoise(resolution=(240, 135), edge_bias_px=(-0.5, 0.5), edge_jitter_px=0.4, edge_softness_px=0.5),
    ),
    Condition(
        "independent",
        "noise independent from frame to frame, dilated by 0.4 px, camera moves",
        "camera",
        mask=MaskNoise(temporal_coherence=0.0, edge_bias_px=(0.4, 0.4)),
    ),
    Condition(
        "clutter",
        "6 false-positive blobs and 4 holes a frame, both move",
        "both",
        mask=MaskNoise(fp_blobs=6.0, holes=4.0),
    ),
)


@dataclass(frozen=True)
class SuiteSequence:
    condition: str
    seed: int
    path: Path


def _config(cond: Condition, seed: int, frames: int, urdf: Path) -> SynthConfig:
    return SynthConfig(
        frames=frames,
        width=WIDTH,
        height=HEIGHT,
        kind=cond.kind,  # type: ignore[arg-type]
        occlusion=cond.occlusion,  # type: ignore[arg-type]
        seed=seed,
        robot=str(urdf),
        mask=cond.mask,
        motion=MOTION_PRESETS[cond.motion] if isinstance(cond.motion, str) else cond.motion,
        images=False,
    )


def _synthesize(path: Path, config: SynthConfig) -> float:
    t0 = time.perf_counter()
    synthesize(path, config, force=True)
    return time.perf_counter() - t0


def build_suite(
    cache: Path,
    *,
    seeds: int = 2,
    frames: int = 60,
    conditions: Iterable[Condition] = CONDITIONS,
    log: Callable[[str], None] = print,
    jobs: int = 2,
) -> list[SuiteSequence]:
    """Synthesise (``jobs`` at a time) or reuse from ``cache`` ``seeds`` sequences of each condition."""
    urdf = MED7_DIR / "lbr_med7.urdf"
    if not urdf.is_file():
        raise SystemExit(f"the stress suite needs the real LBR Med 7 description: {urdf} is missing (set RTD_MED7_DIR)")
    out, todo = [], []
    names = [c.name for c in CONDITIONS + PROBES]  # a condition's seeds follow from its place here
    for cond in conditions:
        c = names.index(cond.name) if cond.name in names else len(names)
        for s in range(seeds):
            seed = 1000 + 100 * c + s
            config = _config(cond, seed, frames, urdf)
            path = cache / f"{cond.name}_{s}"
            want = json.loads(json.dumps(config.to_dict()))
            if (path / "synth.json").is_file() and json.loads((path / "synth.json").read_text())["config"] == want:
                log(f"  reuse {path.name}")
            else:
                todo.append((path, config))
            out.append(SuiteSequence(cond.name, seed, path))
    if todo:
        paths, configs = [p for p, _ in todo], [c for _, c in todo]
        with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
            for path, seconds in zip(paths, pool.map(_synthesize, paths, configs), strict=True):
                log(f"  synth {path.name} ({seconds:.1f} s)")
    return out


def _silhouette(path: Path) -> np.ndarray:
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is None:
        raise FileNotFoundError(path)
    return (labels > 0).astype(np.float64)


@dataclass(frozen=True)
class _Truth:
    """A suite sequence's truth: ``T_cam_base`` (N, 4, 4), ``T_cam_tag`` (N, 4, 4) (left camera optical frame),
    the tag centre in the base frame, the joints, the true edge bias (px at 960 px wide), the tag plate."""

    T_cam_base: np.ndarray
    T_cam_tag: np.ndarray
    p_base_tag: np.ndarray
    q: np.ndarray
    edge_bias_px: float
    plate: Any

    def tag_error(self, T: np.ndarray, i: int) -> np.ndarray:
        """The tag centre's error (3,) m of a pose ``T`` of frame ``i``, in the left camera frame."""
        return (T[:3, :3] @ self.p_base_tag + T[:3, 3]) - self.T_cam_tag[i][:3, 3]


def _truth(seq: SuiteSequence, robot: RobotModel) -> _Truth:
    meta = json.loads((seq.path / "synth.json").read_text())
    truth = read_table(seq.path / "truth.parquet", "truth")
    T_true = column_matrices(truth, "T_cam_base")
    T_cam_tag = column_matrices(truth, "T_cam_tag")
    mask_width = (meta.get("mask_resolution") or [WIDTH])[0]
    return _Truth(
        T_cam_base=T_true,
        T_cam_tag=T_cam_tag,
        p_base_tag=(np.linalg.inv(T_true[0]) @ T_cam_tag[0])[:3, 3],  # the tag centre in the base frame
        q=np.array(meta["joint_positions_rad"]),
        edge_bias_px=float(meta["mask_edge_bias_px"]) * WIDTH / mask_width,
        plate=tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link),
    )


def fit_floor(seq: SuiteSequence, robot: RobotModel, config: TrackerConfig) -> dict[str, Any]:
    """Where each frame's masks put the robot on their own: every frame fitted once by a fresh tracker from its
    TRUE pose, with the TRUE edge bias taken out and held, and no held start (``config`` otherwise). No
    tracking lag and no bias to estimate: what is left is the masks' own optimum, the floor under any tracker
    that fits each frame to its masks. A run dict as :func:`track_one`'s (``direction`` ``per-frame``)."""
    truth = _truth(seq, robot)
    config = replace(config, edge_bias_px=truth.edge_bias_px, adapt_edge_bias=False, start_sigma_m=None)
    rig = zed2i_like(WIDTH, HEIGHT)
    source = open_masks(seq.path / "masks")
    n = len(truth.T_cam_base)
    err = np.zeros((n, 3))
    rot, ms, flags = [], [], []
    for i in range(n):
        tracker = StereoTracker(robot, rig, truth.T_cam_base[i], config, occluders=[truth.plate])
        r = tracker.step(source.read("left", i), source.read("right", i), truth.q)
        err[i] = truth.tag_error(r.T_cam_base, i)
        rot.append(rotation_angle_deg(r.T_cam_base[:3, :3], truth.T_cam_base[i][:3, :3]))
        ms.append(r.ms)
        flags.append(r.quality)
    source.close()
    last = truth.T_cam_base[-1]
    return {
        "condition": seq.condition,
        "seed": seq.seed,
        "direction": "per-frame",
        "frame_index": list(range(n)),
        "tag_error_m": err.tolist(),
        "endpoint": {
            "tag_cm": 100 * float(np.linalg.norm(err[-1])),
            "trans_cm": 100 * float(np.linalg.norm(r.T_cam_base[:3, 3] - last[:3, 3])),
            "rot_deg": rot[-1],
        },
        "mean_rot_deg": float(np.mean(rot)),
        "iterations_mean": float(config.cap),
        "optimise_ms_mean": float(np.mean(ms)),
        "frames_per_s": n / sum(ms) * 1000.0,
        "seconds": sum(ms) / 1000.0,
        "quality": flags,
    }


def track_one(
    seq: SuiteSequence,
    robot: RobotModel,
    config: TrackerConfig,
    *,
    reverse: bool,
    masks: str = "masks",
    tracker_factory: Callable[..., StereoTracker] = StereoTracker,
) -> dict[str, Any]:
    """Track one suite sequence in one direction from its true start; per-frame errors against the truth."""
    truth = _truth(seq, robot)
    T_true, q, plate = truth.T_cam_base, truth.q, truth.plate
    rig = zed2i_like(WIDTH, HEIGHT)
    order = list(range(len(T_true)))[::-1] if reverse else list(range(len(T_true)))
    tracker = tracker_factory(robot, rig, T_true[order[0]], config, occluders=[plate])
    source = open_masks(seq.path / "masks") if masks == "masks" else None
    err = np.zeros((len(order), 3))
    trans, rot, iters, ms, flags = [], [], [], [], []
    t0 = time.perf_counter()
    for k, i in enumerate(order):
        if source is not None:
            segs = source.read("left", i), source.read("right", i)
        else:
            segs = tuple(_silhouette(seq.path / "silhouettes" / v / f"{i:06d}.png") for v in ("left", "right"))
        r = tracker.step(segs[0], segs[1], q)
        T = r.T_cam_base
        err[k] = truth.tag_error(T, i)
        trans.append(float(np.linalg.norm(T[:3, 3] - T_true[i][:3, 3])))
        rot.append(rotation_angle_deg(T[:3, :3], T_true[i][:3, :3]))
        iters.append(r.iterations)
        ms.append(r.ms)
        flags.append(getattr(r, "quality", "n/a"))
    seconds = time.perf_counter() - t0
    if source is not None:
        source.close()
    return {
        "condition": seq.condition,
        "seed": seq.seed,
        "direction": "reverse" if reverse else "forward",
        "frame_index": order,
        "tag_error_m": err.tolist(),
        "endpoint": {"tag_cm": 100 * float(np.linalg.norm(err[-1])), "trans_cm": 100 * trans[-1], "rot_deg": rot[-1]},
        "mean_rot_deg": float(np.mean(rot)),
        "iterations_mean": float(np.mean(iters)),
        "optimise_ms_mean": float(np.mean(ms)),
        "frames_per_s": len(order) / sum(ms) * 1000.0,
        "seconds": seconds,
        "quality": flags,
    }


def track_suite(
    suite: list[SuiteSequence],
    robot: RobotModel,
    config: TrackerConfig,
    *,
    masks: str = "masks",
    log: Callable[[str], None] = print,
    tracker_factory: Callable[..., StereoTracker] = StereoTracker,
) -> list[dict[str, Any]]:
    """Every sequence of ``suite`` forward and in reverse."""
    runs = []
    for seq in suite:
        for reverse in (False, True):
            run = track_one(seq, robot, config, reverse=reverse, masks=masks, tracker_factory=tracker_factory)
            e = np.linalg.norm(run["tag_error_m"], axis=1) * 100
            log(
                f"  {seq.path.name:14s} {run['direction']:7s} mean {e.mean():5.2f} cm, max {e.max():6.2f}, "
                f"<1 cm {100 * np.mean(e < 1):5.1f} %, end {run['endpoint']['tag_cm']:.2f} cm, "
                f"{run['iterations_mean']:.1f} it, {run['frames_per_s']:.1f} frames/s"
            )
            runs.append(run)
    return runs


def _row(runs: list[dict[str, Any]]) -> dict[str, Any]:
    stats = pooled_stats([np.asarray(r["tag_error_m"]) for r in runs])
    e3 = stats["err_3d"]
    ends = [r["endpoint"] for r in runs]
    frames = sum(len(r["frame_index"]) for r in runs)
    seconds = sum(len(r["frame_index"]) / r["frames_per_s"] for r in runs)
    quality: dict[str, int] = {}
    for r in runs:
        for flag in r["quality"]:
            quality[flag] = quality.get(flag, 0) + 1
    return {
        "runs": len(runs),
        "frames": stats["n"],
        "mean_cm": round(e3["mean_cm"], 3),
        "std_cm": round(e3["std_cm"], 3),
        "median_cm": round(e3["median_cm"], 3),
        "pct_below_1cm": round(e3["pct_below_1cm"], 2),
        "pct_above_5cm": round(e3["pct_above_5cm"], 2),
        "max_cm": round(e3["max_cm"], 3),
        "bias_xyz_cm": [round(stats["axes"][a]["bias_cm"], 3) for a in ("x", "y", "z")],
        "endpoint_tag_cm": round(float(np.mean([e["tag_cm"] for e in ends])), 3),
        "endpoint_trans_cm": round(float(np.mean([e["trans_cm"] for e in ends])), 3),
        "endpoint_rot_deg": round(float(np.mean([e["rot_deg"] for e in ends])), 3),
        "mean_rot_deg": round(float(np.mean([r["mean_rot_deg"] for r in runs])), 3),
        "iterations_mean": round(float(np.mean([r["iterations_mean"] for r in runs])), 2),
        "frames_per_s": round(frames / seconds, 2),
        "quality_frames": quality,
    }


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per condition and pooled: the paper's metrics of the tag position (cm), endpoint errors, speed."""
    conditions = list(dict.fromkeys(r["condition"] for r in runs))
    out = {c: _row([r for r in runs if r["condition"] == c]) for c in conditions}
    out["pooled"] = _row(runs)
    out["pooled"]["worst_condition_mean_cm"] = max(out[c]["mean_cm"] for c in conditions)
    return out


def table_markdown(summary: dict[str, Any], title: str) -> str:
    """A markdown table of :func:`summarise`'s rows."""
    lines = [
        f"**{title}**",
        "",
        "| condition | mean ± σ (cm) | < 1 cm | > 5 cm | max (cm) | bias x, y, z (cm) "
        "| endpoint tag / T_cam_base (cm) | it/frame | frames/s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in summary.items():
        bias = ", ".join(f"{b:+.2f}" for b in r["bias_xyz_cm"])
        lines.append(
            f"| {'**pooled**' if name == 'pooled' else name} | {r['mean_cm']:.2f} ± {r['std_cm']:.2f} | "
            f"{r['pct_below_1cm']:.1f} % | {r['pct_above_5cm']:.2f} % | {r['max_cm']:.2f} | {bias} | "
            f"{r['endpoint_tag_cm']:.2f} / {r['endpoint_trans_cm']:.2f} | {r['iterations_mean']:.1f} | "
            f"{r['frames_per_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def real_med7() -> RobotModel:
    return load_robot(str(MED7_DIR / "lbr_med7.urdf"))


def config_dict(config: TrackerConfig) -> dict[str, Any]:
    return asdict(config)


__all__ = [
    "CONDITIONS",
    "PROBES",
    "Condition",
    "SuiteSequence",
    "build_suite",
    "config_dict",
    "fit_floor",
    "real_med7",
    "replace",
    "summarise",
    "table_markdown",
    "track_one",
    "track_suite",
]
