"""Benchmark the trained segmenter (``rtd train-segmenter``): speed, held-out IoU, and tracking with it.

``--part speed`` (default): per stereo pair (the median call of the best of 3 rounds, and the worst round),
the whole ``rtd segment`` call (resize, the network, the sigmoid and
the resize back) of the TorchScript model through ``--segmenter torchscript:`` on 960x540 frames, at the network
inputs 576x960 and 288x480, on ``--threads`` CPU threads (2: the brief's machine); also the ONNX model through
onnxruntime; and the training speed: seconds per step of ``--batch-size`` 288x480 crops (augmentation included)
and so per epoch of ``--epoch-images`` images. ``--model`` times a trained model; without it an untrained one of
the default widths (the speed does not depend on the weights).

``--part iou``: the IoU of ``--model`` (sigmoid > 0.5) against ``--test`` labels folders (``rtd label``) per view
at its input size, per folder and pooled.

``--part loop``: one round of the self-training loop, measured against the synthetic truth, in ``--work`` (kept
between runs: scenes, models and tracks already there are reused; ``--fresh`` starts over). ``rtd synth`` renders
:data:`TRAIN_SCENES` and the held-out :data:`TEST_SCENES` with the real Med 7 (``--urdf``), ``rtd label --synth``
labels the training scenes, ``rtd train-segmenter`` pre-trains on them (``--epochs``); the test scenes are then
treated as new recordings: ``rtd segment`` with the pre-trained model, ``rtd reference``, ``rtd calibrate`` of the
start and end frames, ``rtd ee-tag``, ``rtd track`` forward and in reverse, ``rtd fuse``, ``rtd label --track``
(the steps of ``pipelines/self-train.yaml``) once per ``--occluded-px`` setting in :data:`LOOP_LABELS`, and a
fine-tuning on each (``--init``, lr 1e-3; :data:`LOOP_FINETUNES`: alone, and mixed with the rendered training
scenes; and the control, the rendered scenes alone for as long). Reported: each model's IoU per test scene and view
(against the exact silhouettes, at the input size), each label set's frames kept and its agreement with the truth
(IoU on the pixels not ignored, false positives and ignored share of the robot's pixels).

``--part tracking``: ``--pairs SEQDIR=RAW …`` (sequences ingested from ``rtd synth`` recordings RAW) tracked
forward from the truth's first pose with the default tracker and ``--urdf`` (the real Med 7), the tag plate
modelled, with four segmentations: the synthetic noisy masks (RAW/masks), the exact silhouettes, the colour
baseline (``--segmenter color``) and ``--model`` inline (``--segmenter torchscript:``); the tag position's 3D error
against the truth (mean, % < 1 cm, % > 5 cm), per sequence and pooled.

    .venv/bin/python bench/segment.py [--part speed] [--model M.pt] [--threads 2] [--out bench/results/segment.json]
    .venv/bin/python bench/segment.py --part iou --model M.pt --test SEQ/labels/synth … [--out …]
    .venv/bin/python bench/segment.py --part tracking --model M.pt --pairs SEQ=RAW … [--urdf …] [--out …]
    .venv/bin/python bench/segment.py --part loop --work /tmp/rtd-loop [--epochs 40] [--out …]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robotrack_data.atomic import write_json_atomic  # noqa: E402
from robotrack_data.frames import StereoFrame  # noqa: E402

DEFAULT_URDF = REPO.parent / "shared" / "robots" / "lbr_med7" / "lbr_med7.urdf"

#: ``--part loop``'s rendered scenes: (name, --kind, --occlusion, --seed, --noise); the noise preset changes only the
#: masks (not used here: labels are the exact silhouettes), so the scenes differ by motion, occluder and seed
TRAIN_SCENES = [
    *[
        (f"s{11 + 3 * k + o}", kind, occ, 11 + 3 * k + o, "default")
        for k, kind in enumerate(("robot", "camera", "both"))
        for o, occ in enumerate(("none", "mild", "severe"))
    ],
    ("s110", "robot", "mild", 110, "hard"),
    ("s111", "camera", "severe", 111, "hard"),
    ("s112", "both", "mild", 112, "hard"),
]
TEST_SCENES = [
    ("te1", "robot", "severe", 21, "default"),  # an operator's body crosses the view
    ("te2", "camera", "mild", 22, "hard"),  # a hand rests on a link
    ("te3", "both", "none", 23, "hard"),
]
#: ``--part loop``'s label sets of round r0: name -> rtd label's --occluded-px
LOOP_LABELS = {"r0-occluded0": 0, "r0-occluded3": 3}
#: ``--part loop``'s fine-tunings from the pre-trained model: (label set, with the rendered training scenes too
#: (replay), epochs); 10 epochs with replay are about 6 times the steps of 15 without. The last is the control:
#: as many more epochs on the rendered scenes alone (no label of the new recordings)
LOOP_FINETUNES: list[tuple[str | None, bool, int]] = [
    ("r0-occluded0", False, 15),
    ("r0-occluded3", False, 15),
    ("r0-occluded3", True, 10),
    (None, True, 10),
]


def _median_ms(fn, reps: int) -> float:
    for _ in range(5):  # TorchScript's profiling executor optimises the graph over the first calls
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def _rounds_ms(fn, reps: int, rounds: int = 3) -> dict[str, Any]:
    """The median call of each of ``rounds`` rounds (this shared machine's speed drifts): best, worst, all."""
    medians = [_median_ms(fn, reps) for _ in range(rounds)]
    return {"ms_pair": min(medians), "ms_pair_worst_round": max(medians), "rounds_ms": medians}


def _untrained(tmp: Path) -> Path:
    import torch

    from tracking.segment.net import RtdSegNet

    torch.manual_seed(0)
    path = tmp / "untrained.pt"
    torch.jit.script(RtdSegNet().eval()).save(str(path))
    return path


def speed(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    import torch

    from tracking.segment import make_segmenter
    from tracking.segment.augment import augment
    from tracking.segment.net import RtdSegNet
    from tracking.segment.training import _loss

    torch.set_num_threads(args.threads)
    model = Path(args.model) if args.model else _untrained(tmp)
    rng = np.random.default_rng(0)
    frame = StereoFrame(
        0, 0, rng.integers(0, 255, (540, 960, 3), np.uint8), rng.integers(0, 255, (540, 960, 3), np.uint8)
    )
    out: dict[str, Any] = {"model": str(model), "threads": args.threads, "image": "960x540", "inference": []}
    for size in ("576x960", "288x480"):
        for freeze in ("1", "0"):
            seg = make_segmenter(f"torchscript:{model}", size=size, device="cpu", freeze=freeze)
            r = _rounds_ms(lambda s=seg: s.segment(frame), args.reps)
            out["inference"].append({"backend": "torchscript", "size": size, "frozen": freeze == "1", **r})
            print(
                f"torchscript {size} frozen={freeze}: {r['ms_pair']:.1f} ms per stereo pair "
                f"(worst round {r['ms_pair_worst_round']:.1f})"
            )
    try:
        import onnx  # noqa: F401

        onnx_path = tmp / "speed.onnx"
        net = torch.jit.load(str(model)).eval()
        for size in ("576x960", "288x480"):
            h, w = (int(v) for v in size.split("x"))
            torch.onnx.export(net, (torch.zeros(2, 3, h, w),), str(onnx_path), dynamo=False, input_names=["images"])
            seg = make_segmenter(f"onnx:{onnx_path}", threads=args.threads)
            r = _rounds_ms(lambda s=seg: s.segment(frame), args.reps)
            out["inference"].append({"backend": "onnxruntime", "size": size, **r})
            worst = r["ms_pair_worst_round"]
            print(f"onnxruntime {size}: {r['ms_pair']:.1f} ms per stereo pair (worst round {worst:.1f})")
    except ImportError:
        print("onnx not installed: no ONNX timing")
    net = RtdSegNet().train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    images = rng.integers(0, 255, (args.batch_size, 576, 960, 3), np.uint8)
    labels = np.zeros((args.batch_size, 576, 960), np.uint8)
    labels[:, 150:450, 300:600] = 1

    def step() -> None:
        pairs = [augment(images[i], labels[i], np.random.default_rng(i), (288, 480)) for i in range(args.batch_size)]
        x = torch.from_numpy(np.stack([p[0] for p in pairs])).permute(0, 3, 1, 2).float() / 255
        y = torch.from_numpy(np.stack([p[1] for p in pairs]))
        loss = _loss(torch, net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step_ms = _median_ms(step, max(3, args.reps // 3))
    out["training"] = {
        "batch_size": args.batch_size,
        "crop": "288x480",
        "ms_per_step": step_ms,
        "images_per_s": 1000 * args.batch_size / step_ms,
        "epoch_images": args.epoch_images,
        "s_per_epoch": step_ms / 1000 * np.ceil(args.epoch_images / args.batch_size),
    }
    print(
        f"training: {step_ms:.0f} ms per step of {args.batch_size} crops; an epoch of {args.epoch_images} images "
        f"{out['training']['s_per_epoch']:.0f} s (validation not included)"
    )
    return out


def iou(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from tracking.segment.export import read_model_json
    from tracking.segment.training import _load, evaluate_iou

    torch.set_num_threads(args.threads)
    meta = read_model_json(args.model)
    size = tuple(meta["input"]["size"]) if meta else (576, 960)
    net = torch.jit.load(args.model).eval()
    rows, inter = [], []
    for folder in args.test:
        data, _ = _load([Path(folder)], size, 0.0, split=False)
        r = evaluate_iou(net, data)
        rows.append({"folder": folder, "images": len(data.views), **r})
        inter.append(data)
        print(f"{folder}: IoU left {r['left']:.3f} right {r['right']:.3f}")
    from tracking.segment.training import _merge

    pooled = inter[0]
    for d in inter[1:]:
        pooled = _merge(pooled, d)
    p = evaluate_iou(net, pooled)
    print(f"pooled: IoU left {p['left']:.3f} right {p['right']:.3f}")
    return {"model": args.model, "input_size": list(size), "folders": rows, "pooled": p}


def _tag_errors(track_dir: Path, raw: Path) -> np.ndarray:
    from robotrack_data.score.poses import read_track
    from robotrack_data.tables import column_matrices, read_table

    truth = read_table(raw / "truth.parquet", "truth")
    T_true, T_cam_tag = column_matrices(truth, "T_cam_base"), column_matrices(truth, "T_cam_tag")
    t = read_track(track_dir)
    T, valid, _ = t.by_frame(len(T_true), str(track_dir))
    errs = []
    for i in range(len(T_true)):
        T_est_tag = T[i] @ np.linalg.inv(T_true[i]) @ T_cam_tag[i]  # the tag as the estimate places it
        errs.append(100 * np.linalg.norm(T_est_tag[:3, 3] - T_cam_tag[i][:3, 3]) if valid[i] else np.inf)
    return np.asarray(errs)


def _clean_masks(raw: Path, out: Path) -> Path:
    for v in ("left", "right"):
        (out / v).mkdir(parents=True, exist_ok=True)
        for p in sorted((raw / "silhouettes" / v).glob("*.png")):
            cv2.imwrite(
                str(out / v / p.name), np.where(cv2.imread(str(p), cv2.IMREAD_UNCHANGED) > 0, 255, 0).astype(np.uint8)
            )
    return out


def tracking(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    import torch

    from robotrack_data.robot import load_robot
    from robotrack_data.sequence import Sequence
    from robotrack_data.tables import column_matrices, read_table
    from tracking.config import TRACKER_DEFAULTS
    from tracking.occluders import tag_plate
    from tracking.run import track_sequence
    from tracking.segment import make_segmenter

    torch.set_num_threads(args.threads)
    robot = load_robot(str(args.urdf))
    sources = ["noisy masks", "exact silhouettes", "colour baseline", "trained model"]
    rows: dict[str, list[np.ndarray]] = {s: [] for s in sources}
    per_seq = []
    for pair in args.pairs:
        seq_dir, raw = (Path(p) for p in pair.split("="))
        seq = Sequence.open(seq_dir)
        meta = json.loads((raw / "synth.json").read_text())
        plate = tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)
        T0 = column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")[0]
        masks = {
            "noisy masks": raw / "masks",
            "exact silhouettes": _clean_masks(raw, tmp / seq_dir.name / "clean"),
            "colour baseline": make_segmenter("color"),
            "trained model": make_segmenter(f"torchscript:{args.model}", device="cpu"),
        }
        entry: dict[str, Any] = {"sequence": str(seq_dir)}
        for name, m in masks.items():
            run = f"bench-{name.replace(' ', '-')}"
            t0 = time.perf_counter()
            track_sequence(seq, m, T0, robot, TRACKER_DEFAULTS, name=run, occluders=(plate,), force=True)
            e = _tag_errors(seq_dir / "tracks" / run, raw)
            rows[name].append(e)
            entry[name] = {
                "mean_cm": float(np.mean(e)),
                "pct_below_1cm": float(100 * np.mean(e < 1)),
                "pct_above_5cm": float(100 * np.mean(e > 5)),
                "seconds": time.perf_counter() - t0,
            }
            print(
                f"{seq_dir.name} {name:18s} mean {np.mean(e):6.2f} cm, <1 cm {100 * np.mean(e < 1):5.1f} %, "
                f">5 cm {100 * np.mean(e > 5):5.1f} %"
            )
        per_seq.append(entry)
    pooled = {}
    for name in sources:
        e = np.concatenate(rows[name])
        pooled[name] = {
            "mean_cm": float(np.mean(e)),
            "pct_below_1cm": float(100 * np.mean(e < 1)),
            "pct_above_5cm": float(100 * np.mean(e > 5)),
            "max_cm": float(np.max(e)),
        }
    ratio = pooled["trained model"]["mean_cm"] / pooled["noisy masks"]["mean_cm"]
    print(f"trained model / noisy masks mean error: {ratio:.2f}")
    return {"model": args.model, "urdf": str(args.urdf), "sequences": per_seq, "pooled": pooled, "ratio": ratio}


def _rtd(*args: object, log: Path) -> None:
    """Run ``rtd ARGS`` (this interpreter's), its output appended to ``log``; a failure stops the bench."""
    cmd = [str(Path(sys.executable).with_name("rtd")), *map(str, args)]
    with log.open("a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        if subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False).returncode != 0:
            raise SystemExit(f"failed: {' '.join(cmd)} (see {log})")


def _render_scene(work: Path, split: str, scene: tuple[str, str, str, int, str], urdf: Path, log: Path) -> Path:
    """One rendered scene: rtd synth -> ingest -> label --synth (skipped when its labels exist)."""
    name, kind, occ, seed, noise = scene
    raw, seq = work / split / "raw" / name, work / split / "sequences" / name
    if not (seq / "labels" / "synth" / "labels.parquet").is_file():
        _rtd("synth", raw, "--frames", 40, "--resolution", "960x540", "--kind", kind, "--occlusion", occ,
             "--seed", seed, "--noise", noise, "--urdf", urdf, "--force", log=log)  # fmt: skip
        _rtd("ingest", raw / name, "--out", seq, "--force", log=log)
        _rtd("label", seq, "--synth", raw, "--force", log=log)
    return seq


def _label_quality(labels: Path, raw: Path) -> dict[str, Any]:
    """A label folder against the exact silhouettes: IoU on the pixels not ignored, false positives, false
    negatives and ignored pixels as shares of the robot's pixels."""
    from robotrack_data.tables import read_table

    table = read_table(labels / "labels.parquet", "labels")
    tp = fp = fn = ignored = robot = 0
    for view in ("left", "right"):
        for rel in table.column(f"label_{view}").to_pylist():
            if rel is None:
                continue
            lab = cv2.imread(str(labels / rel), cv2.IMREAD_UNCHANGED)
            sil = cv2.imread(str(raw / "silhouettes" / view / Path(rel).name), cv2.IMREAD_UNCHANGED) > 0
            known, said = lab != 255, lab == 1
            tp += np.count_nonzero(said & sil & known)
            fp += np.count_nonzero(said & ~sil & known)
            fn += np.count_nonzero(~said & sil & known)
            ignored += np.count_nonzero(~known & sil)
            robot += np.count_nonzero(sil)
    return {
        "frames_kept": int(sum(table.column("kept").to_pylist())),
        "frames": table.num_rows,
        "iou_known": tp / max(tp + fp + fn, 1),
        "false_positive_share": fp / max(robot, 1),
        "false_negative_share": fn / max(robot, 1),
        "ignored_share": ignored / max(robot, 1),
    }


def _model_iou(model: Path, tests: list[Path], threads: int) -> dict[str, Any]:
    ns = argparse.Namespace(model=str(model), test=[str(t / "labels" / "synth") for t in tests], threads=threads)
    return iou(ns)


def loop(args: argparse.Namespace) -> dict[str, Any]:
    from concurrent.futures import ThreadPoolExecutor

    work = Path(args.work)
    if args.fresh and work.exists():
        shutil.rmtree(work)
    (work / "models").mkdir(parents=True, exist_ok=True)
    log = work / "loop.log"
    urdf = Path(args.urdf)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:  # two rtd processes at once: 2 cores
        train = list(pool.map(lambda s: _render_scene(work, "train", s, urdf, log), TRAIN_SCENES))
        tests = list(pool.map(lambda s: _render_scene(work, "test", s, urdf, log), TEST_SCENES))
    print(f"scenes rendered: {len(train)} training, {len(tests)} held out ({time.perf_counter() - t0:.0f} s)")
    pre = work / "models" / "pretrained.pt"
    if not pre.is_file():
        _rtd("train-segmenter", *[s / "labels" / "synth" for s in train], "--out", pre, "--epochs", args.epochs,
             "--seed", 0, "--threads", args.threads, "--force", log=log)  # fmt: skip
    print(f"pre-trained ({time.perf_counter() - t0:.0f} s)")
    models: dict[str, Any] = {"pretrained": _model_iou(pre, tests, args.threads)}
    labels: dict[str, Any] = {}
    for seq, (name, *_rest) in zip(tests, TEST_SCENES, strict=True):
        if not (seq / "tracks" / "r0-fused" / "poses.parquet").is_file():
            _rtd("segment", seq, "--segmenter", f"torchscript:{pre}", "--out", seq / "masks-r0", "--force", log=log)
            _rtd("reference", seq, "--tag-id", 0, "--tag-size", 0.06, "--force", log=log)
            for end in ("start", "end"):
                _rtd("calibrate", seq, "--masks", seq / "masks-r0", "--frames", end, "--urdf", urdf,
                     "--out", seq / f"calib_{end}-r0.json", "--force", log=log)  # fmt: skip
            _rtd("ee-tag", seq, "--poses", seq / "calib_start-r0.json", "--tag-size", 0.06, "--urdf", urdf,
                 "--out", seq / "ee_tag-r0.json", "--force", log=log)  # fmt: skip
            for run, end, flag in (("r0", "start", []), ("r0-rev", "end", ["--reverse"])):
                _rtd("track", seq, "--masks", seq / "masks-r0", "--init", seq / f"calib_{end}-r0.json",
                     "--tag-plate", seq / "ee_tag-r0.json", "--urdf", urdf, *flag, "--name", run, "--force",
                     log=log)  # fmt: skip
            _rtd("fuse", seq, "--forward", "r0", "--reverse", "r0-rev", "--name", "r0-fused", "--force", log=log)
        for lab, occluded in LOOP_LABELS.items():
            out = seq / "labels" / lab
            _rtd("label", seq, "--track", "r0-fused", "--masks", seq / "masks-r0", "--min-iou", 0.8,
                 "--ignore-px", 1, "--occluded-px", occluded, "--tag-plate", seq / "ee_tag-r0.json",
                 "--urdf", urdf, "--out", out, "--force", log=log)  # fmt: skip
            labels.setdefault(lab, {})[name] = q = _label_quality(out, work / "test" / "raw" / name)
            print(
                f"{name} labels {lab}: {q['frames_kept']}/{q['frames']} frames, IoU {q['iou_known']:.4f} "
                f"(false positives {q['false_positive_share']:.4f}, ignored {q['ignored_share']:.4f})"
            )
    print(f"round r0 tracked and labelled ({time.perf_counter() - t0:.0f} s)")
    for lab, replay, epochs in LOOP_FINETUNES:
        name = "rendered" if lab is None else f"{lab}+rendered" if replay else lab
        ft = work / "models" / f"finetuned-{name}.pt"
        data = [s / "labels" / lab for s in tests] if lab is not None else []
        data += [s / "labels" / "synth" for s in train] if replay else []
        if not ft.is_file():
            _rtd("train-segmenter", *data, "--init", pre, "--lr", 1e-3, "--epochs", epochs, "--out", ft,
                 "--seed", 0, "--threads", args.threads, "--force", log=log)  # fmt: skip
        models[f"finetuned on {name}"] = _model_iou(ft, tests, args.threads)
    return {
        "work": str(work),
        "urdf": str(urdf),
        "epochs": args.epochs,
        "train_scenes": TRAIN_SCENES,
        "test_scenes": TEST_SCENES,
        "labels": labels,
        "models": models,
        "seconds": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=["speed", "iou", "tracking", "loop"], default="speed")
    ap.add_argument("--model", default=None)
    ap.add_argument("--test", nargs="+", default=[])
    ap.add_argument("--pairs", nargs="+", default=[])
    ap.add_argument("--urdf", type=Path, default=DEFAULT_URDF)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--epoch-images", type=int, default=384)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--work", type=Path, default=Path("/tmp/rtd-segment-loop"), help="--part loop's folder")
    ap.add_argument("--epochs", type=int, default=40, help="--part loop: pre-training epochs")
    ap.add_argument("--fresh", action="store_true", help="--part loop: delete --work first")
    args = ap.parse_args()
    if args.part not in ("speed", "loop") and not args.model:
        ap.error(f"--part {args.part} needs --model")
    with tempfile.TemporaryDirectory() as d:
        if args.part == "speed":
            result = speed(args, Path(d))
        elif args.part == "iou":
            result = iou(args)
        elif args.part == "loop":
            result = loop(args)
        else:
            result = tracking(args, Path(d))
    out = args.out or REPO / "bench" / "results" / f"segment_{args.part}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, {"part": args.part, "date": time.strftime("%Y-%m-%d %H:%M"), **result})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
