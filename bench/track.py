"""Benchmark the stereo tracker: accuracy per mode on synthetic sequences, and speed.

Accuracy (``--part accuracy``): synthesises ``--seeds`` sequences of each kind (``robot``: the robot's base
moves, ``camera``: the camera moves; calibrate–move–calibrate, with a fast phase), tracks them with their
NOISY masks (the same masks ``rtd track`` reads) in each mode, and reports the translation / rotation error
of ``T_cam_base`` against the truth:

* from the truth initial pose: mean and max over all frames, the mean signed depth error (z, camera frame);
* from a start perturbed by 1 cm / 0.5° (random direction): the error at the final static frame.

Bias (``--part bias``): where the loss's minimum lies for a still robot, per Tversky alpha (beta = 1 − alpha):
the error after converging from the truth on static frames.

Stress (``--part stress``, :mod:`bench.stress`): the tracker on segmentations and motion it was not tuned on
(edge bias of both signs, low-resolution masks, thin attached false positives, flicker, fast robot and
camera motion, an operator's arm; ``hard``: all at once), 10 conditions x ``--stress-seeds`` sequences of the
real Med 7 at 960x540, forward and reverse from the true start: the default tracker, the real-time setting
(``tracking.config.REALTIME``: at most 3 contour steps, no AdamW step) and the default tracker on the exact
silhouettes; the paper's metrics per condition and pooled. JSON and a markdown table in
``bench/results/`` (``stress.json``, ``stress.md``); the synthesised sequences are cached in
``bench/results/stress_cache/`` and reused while their configuration is unchanged.

Probes (``--part probes``): the same settings (not the exact silhouettes) on ``stress.PROBES``, conditions beyond
the suite's (edge biases of ±1.5 px, a coarser and softer warp, 1.2 m/s and 120°/s, quarter-resolution masks,
noise independent from frame to frame, clutter) x ``--stress-seeds``, cached with the suite's sequences
(``probes.json``, ``probes.md``): how the defaults carry over to data they were not chosen on.

Floor (``--part floor``): where each frame's masks put the robot on their own (:func:`stress.fit_floor`): every
frame of the stress suite, then of the probes, fitted once from its true pose with its true edge bias, no held
start, by the default tracker otherwise: no lag and no bias to estimate, the floor under any tracker that fits
each frame to its masks (``floor.json``: ``summary`` and ``probes_summary``; ``floor.md``).

Ablation (``--part ablation``): the stress suite with each part of the robust tracker switched off alone
(``tracking.config.ABLATIONS``), and the paper's tracker (``tracking.config.PAPER``), pooled and worst
condition (``ablation.json``, ``ablation.md``).

Speed (``--part speed``): the optimisation frames/s of the default, real-time and paper settings on a moving
960x540 sequence with the built-in model; and stereo iterations/s and frames/s of the paper's
``StereoTracker.step`` at ``--iters`` on a static synthetic frame at 960x540 and 1920x1080 with the built-in
Med 7 and, when present, the real LBR Med 7 (``$RTD_MED7_DIR``; 73k triangles, decimated to 32k and 12k, and
midpoint-subdivided to ~150k: whole link meshes, so the surface and the silhouette are unchanged):
``--speed-rounds`` rounds of ``--speed-frames`` frames after warm-up, the median frame time of each round; the
best round is the headline figure and the worst is reported beside it (the benchmark machines are shared, and
rounds differ by up to 1.5x). With a profile of one frame, and per row the phases of one view's objective
(``one_view_phases``, :func:`track_speed.view_phases`: projection, window, triangle setup, rasterising, coverage
sums, boundary pairs, antialiasing, Tversky sums, backward; median ms each, timed separately from Python, and
their sum beside one fused ``view_loss`` call). Summaries under ``speed_phases`` (the real Med 7 at both
resolutions) and ``speed_scaling`` (stereo iterations/s of the real Med 7 against its triangle count at 960x540,
best and worst round, and the growth of the time per iteration from the fewest to the most triangles); the plot
``bench/results/track_speed_scaling.png``. ``--no-speed-phases``, ``--no-speed-scaling`` (no 150k model) and
``--no-speed-rates`` (no frame rates) skip parts.

    .venv/bin/python bench/track.py [--part accuracy|bias|speed|stress|probes|floor|ablation|all] [--resolution 960x540]
        [--frames 40] [--seeds 3] [--modes adaptive,fixed,fixed-aggressive] [--predict none] [--alpha 0.7 --beta 0.3]
        [--no-plate] [--no-speed-phases] [--no-speed-scaling] [--no-speed-rates] [--out bench/results/track.json]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numba
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robotrack_data.allocator import keep_freed_memory  # noqa: E402
from robotrack_data.camera import zed2i_like  # noqa: E402
from robotrack_data.geometry import axis_angle_to_matrix, make_T, rotation_angle_deg  # noqa: E402
from robotrack_data.masks import open_masks  # noqa: E402
from robotrack_data.robot import RobotModel, load_robot  # noqa: E402
from robotrack_data.synth import SynthConfig, synthesize  # noqa: E402
from robotrack_data.tables import column_matrices, read_table  # noqa: E402
from tracking.config import ABLATIONS, PAPER, REALTIME, TRACKER_DEFAULTS  # noqa: E402
from tracking.occluders import tag_plate  # noqa: E402
from tracking.tracker import StereoTracker, TrackerConfig  # noqa: E402

sys.path.insert(0, str(REPO / "bench"))
import stress as stress_suite  # noqa: E402
import track_speed  # noqa: E402

MODES = ("adaptive", "fixed", "fixed-aggressive")
MED7_DIR = Path(os.environ.get("RTD_MED7_DIR", REPO.parent / "shared/robots/lbr_med7"))


def perturbed(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``T`` moved by 1 cm and turned by 0.5° (about the robot base), in random directions."""
    d = rng.normal(size=3)
    axis = rng.normal(size=3)
    R = axis_angle_to_matrix(np.deg2rad(0.5) * axis / np.linalg.norm(axis))
    return make_T(R, 0.01 * d / np.linalg.norm(d)) @ T


def track(seq: Path, config: TrackerConfig, T_init: np.ndarray, plate: bool) -> dict[str, Any]:
    """Track the synthetic sequence ``seq`` with its noisy masks; errors against its truth."""
    meta = json.loads((seq / "synth.json").read_text())
    cams = meta["cameras"]["left"]
    T_true = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")
    q = np.array(meta["joint_positions_rad"])
    robot = load_robot("med7")
    occluders = [tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)] if plate else []
    tracker = StereoTracker(robot, zed2i_like(cams["width"], cams["height"]), T_init, config, occluders=occluders)
    masks = open_masks(seq / "masks")
    trans, rot, dz, ms = [], [], [], []
    for i, T in enumerate(T_true):
        r = tracker.step(masks.read("left", i), masks.read("right", i), q if q.ndim == 1 else q[i])
        trans.append(float(np.linalg.norm(r.T_cam_base[:3, 3] - T[:3, 3])))
        dz.append(float(r.T_cam_base[2, 3] - T[2, 3]))
        rot.append(rotation_angle_deg(r.T_cam_base[:3, :3], T[:3, :3]))
        ms.append(r.ms)
    return {"trans": trans, "rot": rot, "dz": dz, "ms": ms}


def accuracy(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    width, height = (int(x) for x in args.resolution.split("x"))
    runs: dict[str, Any] = {}
    for kind in args.kinds.split(","):
        for s in range(args.seeds):
            seed = 100 * (kind == "camera") + s
            seq = tmp / f"{kind}_{seed}"
            synthesize(seq, SynthConfig(frames=args.frames, width=width, height=height, seed=seed, kind=kind))
            T0 = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")[0]
            for mode in args.modes.split(","):
                for predict in args.predict.split(","):
                    config = replace(
                        PAPER, iters=args.iters, mode=mode, alpha=args.alpha, beta=args.beta, predict=predict
                    )  # type: ignore[arg-type]
                    t0 = time.perf_counter()
                    a = track(seq, config, T0, args.plate)
                    b = track(seq, config, perturbed(T0, np.random.default_rng(seed)), args.plate)
                    key = f"{kind}/{mode}/{predict}"
                    row = {
                        "mean_trans_cm": 100 * float(np.mean(a["trans"])),
                        "max_trans_cm": 100 * float(np.max(a["trans"])),
                        "mean_rot_deg": float(np.mean(a["rot"])),
                        "mean_depth_bias_cm": 100 * float(np.mean(a["dz"])),
                        "perturbed_final_trans_cm": 100 * b["trans"][-1],
                        "perturbed_final_rot_deg": b["rot"][-1],
                        "ms_per_frame_median": float(np.median(a["ms"][1:])),
                        "seconds": time.perf_counter() - t0,
                    }
                    runs.setdefault(key, []).append({"seed": seed, **{k: round(v, 3) for k, v in row.items()}})
                    print(
                        f"{kind:6s} seed {seed:3d} {mode:16s} {predict:17s} mean {row['mean_trans_cm']:5.2f} cm "
                        f"(max {row['max_trans_cm']:5.2f}), {row['mean_rot_deg']:.2f}°, "
                        f"dz {row['mean_depth_bias_cm']:+.2f} cm; perturbed start: final "
                        f"{row['perturbed_final_trans_cm']:.2f} cm {row['perturbed_final_rot_deg']:.2f}°",
                        flush=True,
                    )
    summary = {}
    for key, rows in runs.items():
        summary[key] = {
            k: round(float(np.mean([r[k] for r in rows])), 3) for k in rows[0] if k not in ("seed", "seconds")
        }
    return {"runs": runs, "summary": summary}


def bias(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Where the loss's minimum lies for a still robot: from the truth, 12 frames x ``--iters`` steps (mode
    fixed) on each of the first 4 (static) frames of a sequence per kind, for each Tversky alpha
    (beta = 1 - alpha); the converged error against the truth, mean over frames and sequences."""
    width, height = (int(x) for x in args.resolution.split("x"))
    out: dict[str, Any] = {}
    for alpha in (float(a) for a in args.alphas.split(",")):
        errs = []
        for kind in args.kinds.split(","):
            seq = tmp / f"bias_{kind}"
            if not seq.exists():
                synthesize(seq, SynthConfig(frames=args.frames, width=width, height=height, seed=7, kind=kind))
            meta = json.loads((seq / "synth.json").read_text())
            T_true = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")
            q = np.array(meta["joint_positions_rad"])
            robot = load_robot("med7")
            occluders = [tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)] if args.plate else []
            masks = open_masks(seq / "masks")
            for i in range(4):
                config = replace(PAPER, iters=args.iters, mode="fixed", alpha=alpha, beta=1.0 - alpha)
                tracker = StereoTracker(robot, zed2i_like(width, height), T_true[i], config, occluders=occluders)
                segs = masks.read("left", i), masks.read("right", i)
                for _ in range(12):
                    r = tracker.step(*segs, q)
                errs.append(r.T_cam_base[:3, 3] - T_true[i][:3, 3])
        e = 100 * np.array(errs)
        out[f"alpha={alpha:g}"] = {
            "mean_error_cm": round(float(np.linalg.norm(e, axis=1).mean()), 3),
            "mean_signed_xyz_cm": [round(float(x), 3) for x in e.mean(axis=0)],
        }
        print(f"alpha {alpha:.2f} beta {1 - alpha:.2f}: still-robot error {out[f'alpha={alpha:g}']}", flush=True)
    return out


def _static_frame(tmp: Path, width: int, height: int) -> tuple[Path, dict[str, Any]]:
    seq = tmp / f"speed_{width}x{height}"
    if not seq.exists():
        synthesize(seq, SynthConfig(frames=8, width=width, height=height, seed=7, kind="robot"))
    return seq, json.loads((seq / "synth.json").read_text())


def _use_outline(tracker: StereoTracker, outline: bool) -> None:
    """Switch the tracker's objective between the outline renderer and the z-buffer alone (same scene)."""
    obj = tracker.objective
    obj.outline = outline
    obj.set_scene(obj._verts, obj._topology, obj._n_silhouette_faces, obj._cull)


def speed_one(
    robot: RobotModel, seq: Path, meta: dict[str, Any], iters: int, frames: int, rounds: int, phases: bool = True
) -> dict[str, Any]:
    """``rounds`` rounds of ``frames`` tracked frames; the median per round (the machine is shared: rounds
    differ), the best and worst round, a profile of one frame and (``phases``) the phases of one view
    (:func:`track_speed.view_phases`)."""
    cams = meta["cameras"]["left"]
    T0 = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")[0]
    q = np.array(meta["joint_positions_rad"])
    masks = open_masks(seq / "masks")
    segs = masks.read("left", 0), masks.read("right", 0)
    rig = zed2i_like(cams["width"], cams["height"])
    tracker = StereoTracker(robot, rig, perturbed(T0, np.random.default_rng(0)), replace(PAPER, iters=iters))
    for _ in range(3):  # the first frames JIT-compile
        tracker.step(*segs, q)
    # rounds of the outline renderer (the default) and of the z-buffer of every triangle, interleaved
    by_renderer: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(rounds):
        for outline in (True, False):
            _use_outline(tracker, outline)
            tracker.step(*segs, q)
            by_renderer[outline].append(float(np.median([tracker.step(*segs, q).ms for _ in range(frames)])))
    _use_outline(tracker, True)
    medians = by_renderer[True]
    z_best, z_worst = min(by_renderer[False]), max(by_renderer[False])
    view_phases = track_speed.view_phases(tracker.objective, tracker.T_ref, segs[0]) if phases else None
    best, worst = min(medians), max(medians)
    profiler = cProfile.Profile()
    profiler.enable()
    tracker.step(*segs, q)
    profiler.disable()
    stats = pstats.Stats(profiler)
    top = sorted(stats.stats.items(), key=lambda kv: -kv[1][3])  # type: ignore[attr-defined]
    step_s = max(v[3] for _, v in top)
    profile = [
        {"function": f"{Path(f).name}:{line}:{name}", "cumulative_ms": round(1000 * v[3], 2)}
        for (f, line, name), v in top
        if v[3] >= 0.02 * step_s and ("tracking" in f or "robotrack_data" in f)
    ][:14]
    return {
        "robot": robot.name,
        "faces": robot.n_faces,
        "width": cams["width"],
        "height": cams["height"],
        "iters": iters,
        "backface_culled_face_fraction": round(float(tracker.cull_faces.mean()), 3),
        "numba_threads": numba.get_num_threads(),
        "round_medians_ms_per_frame": [round(m, 2) for m in medians],
        "ms_per_frame": round(best, 2),
        "frames_per_s": round(1000 / best, 2),
        "stereo_iterations_per_s": round(1000 * iters / best, 1),
        "worst_round_stereo_iterations_per_s": round(1000 * iters / worst, 1),
        "zbuffer_round_medians_ms_per_frame": [round(m, 2) for m in by_renderer[False]],
        "zbuffer_stereo_iterations_per_s": round(1000 * iters / z_best, 1),
        "zbuffer_worst_round_stereo_iterations_per_s": round(1000 * iters / z_worst, 1),
        "profile_one_frame": profile,
        **({"one_view_phases": view_phases} if view_phases else {}),
    }


def speed(args: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    robots: list[tuple[str, RobotModel]] = [("builtin", load_robot("med7"))]
    urdf = MED7_DIR / "lbr_med7.urdf"
    if urdf.is_file():
        robots.append(("real", load_robot(str(urdf))))
        for faces in (4000, 1500):
            robots.append((f"real-decimated-{faces}", load_robot(str(urdf), max_faces_per_link=faces)))
        if args.speed_scaling:
            big, links = track_speed.subdivided(robots[1][1], SUBDIVIDED_FACES)
            print(f"real Med 7 subdivided to {big.n_faces} faces ({', '.join(links)} midpoint-subdivided)")
            robots.append((f"real-subdivided-{SUBDIVIDED_FACES}", big))
    out = []
    for width, height in ((960, 540), (1920, 1080)):
        seq, meta = _static_frame(tmp, width, height)
        for label, robot in robots:
            r = {
                "variant": label,
                **speed_one(
                    robot, seq, meta, args.iters, args.speed_frames, args.speed_rounds, phases=args.speed_phases
                ),
            }
            out.append(r)
            print(
                f"{label:22s} {r['faces']:6d} faces {width}x{height}: {r['ms_per_frame']:7.1f} ms/frame, "
                f"{r['stereo_iterations_per_s']:6.1f} stereo it/s "
                f"(worst round {r['worst_round_stereo_iterations_per_s']:.1f}); z-buffer of every triangle "
                f"{r['zbuffer_stereo_iterations_per_s']:.1f} "
                f"(worst {r['zbuffer_worst_round_stereo_iterations_per_s']:.1f})",
                flush=True,
            )
            if "one_view_phases" in r:
                ph = r["one_view_phases"]
                parts = ", ".join(f"{k} {v:.2f}" for k, v in ph["phases_ms"].items())
                print(
                    f"{'':22s} one view (ms): {parts}; sum {ph['sum_of_phases_ms']:.2f} vs view_loss "
                    f"{ph['view_loss_ms']:.2f} (with the z-buffer of every triangle {ph['view_loss_zbuffer_ms']:.2f})",
                    flush=True,
                )
    return out


SUBDIVIDED_FACES = 150_000


def speed_summary(rows: list[dict[str, Any]], plot: Path | None) -> dict[str, Any]:
    """The phases of one view of the real Med 7 (73k triangles) per resolution, and the stereo iterations/s of
    the real Med 7 against its triangle count at 960x540 (decimated, as is, subdivided), and the plot."""
    out: dict[str, Any] = {}
    real = [r for r in rows if r["variant"] == "real" and "one_view_phases" in r]
    if real:
        out["speed_phases"] = {
            "robot": real[0]["robot"],
            "faces": real[0]["faces"],
            "note": "median ms of each phase of one left-view view_loss call with the gradient, one thread, "
            "timed separately from Python (tracking/_view_loss.py's kernels, copies of its inline loops); "
            "phases: " + "; ".join(f"{k}: {d}" for k, d in track_speed.PHASES),
            "per_resolution": {f"{r['width']}x{r['height']}": r["one_view_phases"] for r in real},
        }
    scaling = sorted(
        (r for r in rows if r["width"] == 960 and r["variant"].startswith("real")), key=lambda r: r["faces"]
    )
    if len(scaling) >= 2:
        lo, hi = scaling[0], scaling[-1]
        out["speed_scaling"] = {
            "resolution": "960x540",
            "rows": [
                {
                    "variant": r["variant"],
                    "faces": r["faces"],
                    "stereo_iterations_per_s": r["stereo_iterations_per_s"],
                    "worst_round_stereo_iterations_per_s": r["worst_round_stereo_iterations_per_s"],
                    "ms_per_stereo_iteration": round(1000 / r["stereo_iterations_per_s"], 2),
                    **({"one_view_loss_ms": r["one_view_phases"]["view_loss_ms"]} if "one_view_phases" in r else {}),
                }
                for r in scaling
            ],
            "faces_range": [lo["faces"], hi["faces"]],
            "time_growth_best_round": round(lo["stereo_iterations_per_s"] / hi["stereo_iterations_per_s"], 2),
            "time_growth_worst_round": round(
                lo["worst_round_stereo_iterations_per_s"] / hi["worst_round_stereo_iterations_per_s"], 2
            ),
        }
        s = out["speed_scaling"]
        print(
            f"scaling 960x540: {lo['faces']} -> {hi['faces']} faces, time per stereo iteration x"
            f"{s['time_growth_best_round']} (best rounds), x{s['time_growth_worst_round']} (worst rounds)",
            flush=True,
        )
        if plot is not None and real:
            track_speed.plot(scaling, {f"{r['width']}x{r['height']}": r["one_view_phases"] for r in real}, plot)
            out["speed_plot"] = str(plot)
            print(f"wrote {plot}", flush=True)
    return out


STRESS_SETTINGS = {"default": TRACKER_DEFAULTS, "realtime": REALTIME}


def frame_rates(args: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    """Optimisation frames/s of the default, real-time and paper settings on a moving 960x540 sequence (the
    built-in model's own synthetic robot motion, its masks; from the true start): per setting the best of
    ``--speed-rounds`` rounds' median frame time, and the worst round's beside it."""
    seq = tmp / "rates_960x540"
    if not seq.exists():
        synthesize(seq, SynthConfig(frames=60, width=960, height=540, seed=3, kind="robot", images=False))
    meta = json.loads((seq / "synth.json").read_text())
    T0 = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")[0]
    robot = load_robot("med7")
    q = np.array(meta["joint_positions_rad"])
    masks = open_masks(seq / "masks")
    segs = [(masks.read("left", i), masks.read("right", i)) for i in range(60)]
    plate = tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)
    out = []
    for name, config in {"default": TRACKER_DEFAULTS, "realtime": REALTIME, "paper": PAPER}.items():
        medians = []
        for _ in range(args.speed_rounds):
            tracker = StereoTracker(robot, zed2i_like(960, 540), T0, config, occluders=[plate])
            medians.append(float(np.median([tracker.step(*pair, q).ms for pair in segs][1:])))
        row = {
            "setting": name,
            "robot": robot.name,
            "faces": robot.n_faces,
            "round_medians_ms_per_frame": [round(m, 2) for m in medians],
            "frames_per_s": round(1000 / min(medians), 1),
            "worst_round_frames_per_s": round(1000 / max(medians), 1),
        }
        out.append(row)
        print(
            f"{name:9s} built-in Med 7 960x540, moving: {row['frames_per_s']} frames/s "
            f"(worst round {row['worst_round_frames_per_s']})",
            flush=True,
        )
    return out


def _stress_runs(args: argparse.Namespace, conditions: Any = stress_suite.CONDITIONS) -> tuple[list, Any]:
    cache = args.out.parent / "stress_cache"
    t0 = time.perf_counter()
    suite = stress_suite.build_suite(cache, seeds=args.stress_seeds, frames=args.stress_frames, conditions=conditions)
    print(f"stress suite: {len(suite)} sequences ({time.perf_counter() - t0:.0f} s to synthesise or reuse)", flush=True)
    return suite, stress_suite.real_med7()


def stress(args: argparse.Namespace, *, probes: bool = False) -> dict[str, Any]:
    """Every stress setting, plus the default tracker on the exact silhouettes; tables into stress.md. With
    ``probes``: the off-suite probes (``stress.PROBES``) with the stress settings; tables into probes.md."""
    conditions = stress_suite.PROBES if probes else stress_suite.CONDITIONS
    suite, robot = _stress_runs(args, conditions)
    out: dict[str, Any] = {"conditions": {c.name: c.description for c in conditions}, "settings": {}}
    md = []
    settings = [(name, cfg, "masks") for name, cfg in STRESS_SETTINGS.items()]
    if not probes:
        settings.append(("exact-silhouettes", TRACKER_DEFAULTS, "silhouettes"))
    for name, cfg, masks in settings:
        t0 = time.perf_counter()
        print(f"stress: {name}", flush=True)
        runs = stress_suite.track_suite(suite, robot, cfg, masks=masks)
        summary = stress_suite.summarise(runs)
        out["settings"][name] = {
            "config": stress_suite.config_dict(cfg),
            "masks": masks,
            "summary": summary,
            "seconds": round(time.perf_counter() - t0, 1),
        }
        md.append(stress_suite.table_markdown(summary, f"{name} ({masks}, forward + reverse)"))
        print(md[-1], flush=True)
    (args.out.parent / ("probes.md" if probes else "stress.md")).write_text("\n".join(md))
    return out


def floor(args: argparse.Namespace) -> dict[str, Any]:
    """Each stress frame, and each probe frame, fitted from its truth with its true bias (:func:`stress.fit_floor`);
    both tables into floor.md."""
    config = replace(TRACKER_DEFAULTS, adapt_edge_bias=False, start_sigma_m=None)  # as fit_floor makes it
    out: dict[str, Any] = {"config": stress_suite.config_dict(config)}
    md = []
    for key, conditions, what in (
        ("summary", stress_suite.CONDITIONS, "the stress suite"),
        ("probes_summary", stress_suite.PROBES, "the probes"),
    ):
        suite, robot = _stress_runs(args, conditions)
        runs = []
        for seq in suite:
            run = stress_suite.fit_floor(seq, robot, TRACKER_DEFAULTS)
            e = np.linalg.norm(run["tag_error_m"], axis=1) * 100
            print(f"  {seq.path.name:14s} per frame: mean {e.mean():5.2f} cm, <1 cm {100 * np.mean(e < 1):5.1f} %")
            runs.append(run)
        out[key] = stress_suite.summarise(runs)
        title = f"floor of {what} (masks; each frame from its true pose, true edge bias, no held start)"
        md.append(stress_suite.table_markdown(out[key], title))
        print(md[-1], flush=True)
    (args.out.parent / "floor.md").write_text("\n".join(md))
    return out


ABLATION_SETTINGS = {"default": TRACKER_DEFAULTS, **ABLATIONS, "paper": PAPER}


def _ablation_row(name: str, summary: dict[str, Any]) -> str:
    p = summary["pooled"]
    worst = max((c for c in summary if c != "pooled"), key=lambda c: summary[c]["mean_cm"])
    return (
        f"| {name} | {p['mean_cm']:.2f} ± {p['std_cm']:.2f} | {p['pct_below_1cm']:.1f} % | "
        f"{p['pct_above_5cm']:.2f} % | {p['max_cm']:.2f} | {summary[worst]['mean_cm']:.2f} ({worst}) | "
        f"{p['endpoint_tag_cm']:.2f} | {p['frames_per_s']:.1f} |"
    )


def ablation(args: argparse.Namespace) -> dict[str, Any]:
    """The stress suite with each part of the robust tracker off alone; pooled and worst condition. With
    ``--settings``: only those, merged into the ``ablation`` of an existing ``--out`` (the table keeps them all)."""
    names = args.settings.split(",") if args.settings else list(ABLATION_SETTINGS)
    unknown = [n for n in names if n not in ABLATION_SETTINGS]
    if unknown:
        raise SystemExit(f"unknown --settings {unknown} (known: {', '.join(ABLATION_SETTINGS)})")
    out: dict[str, Any] = {}
    if args.settings and args.out.is_file():
        out = json.loads(args.out.read_text()).get("ablation", {})
    suite, robot = _stress_runs(args)
    for name in names:
        cfg = ABLATION_SETTINGS[name]
        print(f"ablation: {name}", flush=True)
        summary = stress_suite.summarise(stress_suite.track_suite(suite, robot, cfg))
        out[name] = {"config": stress_suite.config_dict(cfg), "summary": summary}
        print(_ablation_row(name, summary), flush=True)
    lines = [
        "| setting | mean ± σ (cm) | < 1 cm | > 5 cm | max (cm) | worst condition mean (cm) | endpoint tag (cm) "
        "| frames/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [_ablation_row(n, out[n]["summary"]) for n in ABLATION_SETTINGS if n in out]
    (args.out.parent / "ablation.md").write_text("\n".join(lines) + "\n")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--part",
        choices=["accuracy", "bias", "speed", "stress", "probes", "floor", "ablation", "all"],
        default="all",
    )
    parser.add_argument("--stress-frames", type=int, default=60, help="frames per stress sequence")
    parser.add_argument("--stress-seeds", type=int, default=2, help="sequences per stress condition")
    parser.add_argument("--settings", default=None, help="--part ablation: only these (comma-separated), merged")
    parser.add_argument("--alphas", default="0.3,0.5,0.6,0.7", help="Tversky alphas of --part bias")
    parser.add_argument("--resolution", default="960x540")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--iters", type=int, default=5)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--predict", default="none", help="comma-separated: none, constant-velocity")
    parser.add_argument("--kinds", default="robot,camera")
    parser.add_argument("--alpha", type=float, default=TrackerConfig.alpha, help="Tversky weight of false positives")
    parser.add_argument("--beta", type=float, default=TrackerConfig.beta, help="Tversky weight of false negatives")
    parser.add_argument("--no-plate", dest="plate", action="store_false", help="do not model the tag plate")
    parser.add_argument("--speed-frames", type=int, default=30, help="frames per speed round")
    parser.add_argument("--speed-rounds", type=int, default=3, help="speed rounds (best and worst reported)")
    parser.add_argument(
        "--no-speed-phases", dest="speed_phases", action="store_false", help="--part speed: no per-phase timing"
    )
    parser.add_argument(
        "--no-speed-scaling",
        dest="speed_scaling",
        action="store_false",
        help=f"--part speed: no {SUBDIVIDED_FACES}-triangle (subdivided) real Med 7",
    )
    parser.add_argument(
        "--no-speed-rates", dest="speed_rates", action="store_false", help="--part speed: skip the frame rates"
    )
    parser.add_argument("--out", type=Path, default=None, help="default: bench/results/<part or track>.json")
    args = parser.parse_args()
    if args.out is None:
        stem = args.part if args.part in ("stress", "probes", "floor", "ablation") else "track"
        args.out = Path(f"bench/results/{stem}.json")
    results: dict[str, Any] = {
        "benchmark": "track",
        "cpu_count": os.cpu_count(),
        "torch_threads": __import__("torch").get_num_threads(),
        # as the rtd command line does for its own process (robotrack_data.allocator)
        "keep_freed_memory": keep_freed_memory(),
        "args": {k: str(v) for k, v in vars(args).items()},
    }
    with tempfile.TemporaryDirectory() as tmp:
        if args.part in ("accuracy", "all"):
            results["accuracy"] = accuracy(args, Path(tmp))
            for key, row in results["accuracy"]["summary"].items():
                print(f"{key:40s} {row}")
        if args.part in ("bias", "all"):
            results["bias"] = bias(args, Path(tmp))
        if args.part in ("speed", "all"):
            results["speed"] = speed(args, Path(tmp))
            results.update(speed_summary(results["speed"], args.out.parent / "track_speed_scaling.png"))
            if args.speed_rates:
                results["frame_rates"] = frame_rates(args, Path(tmp))
        if args.part in ("stress", "all"):
            results["stress"] = stress(args)
        if args.part == "probes":
            results["probes"] = stress(args, probes=True)
        if args.part == "floor":
            results["floor"] = floor(args)
        if args.part == "ablation":
            results["ablation"] = ablation(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
