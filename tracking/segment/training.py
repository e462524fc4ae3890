"""``rtd train-segmenter``: train :class:`tracking.segment.net.RtdSegNet` on ``rtd label`` folders.

Data: each labels folder's kept frames (:class:`robotrack_data.torch.labels.LabelDataset`), both views, resized
to the network's input size as :func:`tracking.segment.network.preprocess` resizes a frame for inference
(stretch), labels by nearest neighbour. The held-out split is ``val`` folders when given, else the last
``val_fraction`` of each folder's kept frames (a contiguous block: neighbouring frames are nearly the same
image, so a random split would leak).

Training: random crops of ``crop`` pixels at the input scale, domain-randomised (:mod:`tracking.segment.augment`),
a per-pixel binary cross-entropy plus a soft Dice loss on the logits upsampled to the crop (labels 255 are left
out), AdamW with a linear warm-up and a cosine decay over all steps. Sample order and augmentation are drawn
from generators seeded by ``(seed, epoch)`` and ``(seed, epoch, sample)``, so an interrupted run resumed from
its checkpoint goes on exactly as the uninterrupted one would (bit for bit on CPU).

Validation after every epoch: the IoU of ``sigmoid > 0.5`` with the labels, per view, over the held-out frames at
the full input size. The model of the best mean IoU is exported (:mod:`tracking.segment.export`).

Checkpoints (``checkpoints/last.pt`` after every epoch, atomically) hold the model, the optimiser, the epoch, the
history, the best model and what the run was made from (settings and the labels' sha256); ``resume`` refuses a
checkpoint made from other settings or data.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robotrack_data.progress import ProgressFn
from tracking.segment.augment import Augmentation, augment
from tracking.segment.errors import TrainError
from tracking.segment.net import ARCHITECTURE, STRIDE, WIDTHS

__all__ = ["EpochStats", "TrainConfig", "TrainError", "TrainResult", "train_segmenter"]

CHECKPOINT_FORMAT = "rtd-segmenter-checkpoint"
CHECKPOINT_VERSION = 1
WARMUP = 0.03  # share of the steps with a linear warm-up
FINAL_LR = 0.05  # the cosine ends at this share of lr


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run (recorded in ``model.json`` and the checkpoints)."""

    input_size: tuple[int, int] = (576, 960)  # (H, W) of the network input; multiples of 32
    crop: tuple[int, int] = (288, 480)  # (H, W) of the training crops, at the input scale
    widths: tuple[int, int, int, int, int] = WIDTHS
    epochs: int = 40
    batch_size: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.2
    seed: int = 0
    augmentation: Augmentation = field(default_factory=Augmentation)

    def __post_init__(self) -> None:
        for name, (h, w) in (("input_size", self.input_size), ("crop", self.crop)):
            if h < STRIDE or w < STRIDE or h % STRIDE or w % STRIDE:
                raise TrainError(f"{name} {h}x{w}: height and width must be positive multiples of {STRIDE}")
        if self.crop[0] > self.input_size[0] or self.crop[1] > self.input_size[1]:
            raise TrainError(f"crop {self.crop[0]}x{self.crop[1]} is larger than the input size")
        if self.epochs < 1 or self.batch_size < 1:
            raise TrainError("epochs and batch_size must be at least 1")
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise TrainError("lr must be positive and weight_decay non-negative")
        if not 0 <= self.val_fraction < 1:
            raise TrainError(f"val_fraction must lie in [0, 1), got {self.val_fraction}")
        if len(self.widths) != 5 or min(self.widths) < 1:
            raise TrainError(f"widths must be 5 positive channel counts, got {self.widths}")

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["input_size"], d["crop"], d["widths"] = list(self.input_size), list(self.crop), list(self.widths)
        return d


@dataclass(frozen=True)
class EpochStats:
    """One epoch: mean training loss, validation IoU per view (None without a held-out split), seconds."""

    epoch: int
    loss: float
    iou: dict[str, float] | None
    seconds: float
    best: bool


@dataclass
class TrainResult:
    """What :func:`train_segmenter` did: the history, the best epoch and its IoU, the model (eval mode, CPU)."""

    history: list[EpochStats]
    best_epoch: int
    best_iou: dict[str, float] | None
    model: Any
    train_samples: int
    val_samples: int
    data: list[dict[str, Any]]
    seconds: float
    resumed_from: int | None = None


@dataclass
class _Data:
    images: np.ndarray  # (N, H, W, 3) uint8 RGB at the input size
    labels: np.ndarray  # (N, H, W) uint8
    views: np.ndarray  # (N,) 0 left, 1 right


def _fingerprint(folders: Sequence[Path]) -> list[dict[str, Any]]:
    from robotrack_data.pipeline.hashing import sha256_file

    return [{"folder": str(f.absolute()), "labels_sha256": sha256_file(f / "labels.parquet")} for f in folders]


def _load(
    folders: Sequence[Path], size: tuple[int, int], val_fraction: float, split: bool
) -> tuple[_Data, _Data | None]:
    """Every kept sample of ``folders`` at the input size; with ``split`` the last ``val_fraction`` of each
    folder's frames go to the second set."""
    from robotrack_data.torch.labels import LabelDataset

    H, W = size
    parts: dict[bool, list[tuple[np.ndarray, np.ndarray, int]]] = {False: [], True: []}
    for folder in folders:
        ds = LabelDataset(folder, channels="rgb", cache=True)  # DatasetError: the folder and what is wrong
        frames = ds.folders[0].frames
        n_val = math.ceil(val_fraction * len(frames)) if split and len(frames) > 1 else 0
        first_val = len(frames) - n_val
        for i, (_, view, k) in enumerate(ds.index):
            image, label = ds.sample_arrays(i)
            h0, w0 = label.shape
            interp = cv2.INTER_AREA if w0 > W and h0 > H else cv2.INTER_LINEAR
            image = cv2.resize(image, (W, H), interpolation=interp) if (h0, w0) != (H, W) else image
            label = cv2.resize(label, (W, H), interpolation=cv2.INTER_NEAREST) if (h0, w0) != (H, W) else label
            parts[k >= first_val].append((image, label, 0 if view == "left" else 1))
    sets: list[_Data | None] = []
    for key in (False, True):
        rows = parts[key]
        if not rows:
            sets.append(None)
            continue
        sets.append(
            _Data(
                np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]), np.array([r[2] for r in rows], np.int64)
            )
        )
    if sets[0] is None:
        raise TrainError("no training samples: the labels folders keep no frames (see their labels.parquet)")
    return sets[0], sets[1]


def _merge(a: _Data, b: _Data | None) -> _Data:
    if b is None:
        return a
    return _Data(
        np.concatenate([a.images, b.images]), np.concatenate([a.labels, b.labels]), np.concatenate([a.views, b.views])
    )


def _lr(config: TrainConfig, step: int, total: int) -> float:
    warm = max(1, round(WARMUP * total))
    if step < warm:
        return config.lr * (step + 1) / warm
    t = (step - warm) / max(1, total - warm)
    return config.lr * (FINAL_LR + (1 - FINAL_LR) * 0.5 * (1 + math.cos(math.pi * t)))


def _loss(torch: Any, logits: Any, labels: Any) -> Any:
    """BCE + soft Dice of ``logits (B, 1, h, w)`` upsampled to ``labels (B, H, W)`` (0, 1, 255 ignore)."""
    F = torch.nn.functional
    logits = F.interpolate(logits, size=labels.shape[-2:], mode="bilinear", align_corners=False)[:, 0]
    valid = labels != 255
    target = (labels == 1).float()
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    w = valid.float()
    bce = (bce * w).sum() / w.sum().clamp_min(1.0)
    p = torch.sigmoid(logits) * w
    dice = 1 - (2 * (p * target).sum() + 1) / (p.sum() + (target * w).sum() + 1)
    return bce + dice


def _batch(torch: Any, data: _Data, idx: np.ndarray, config: TrainConfig, epoch: int, device: Any) -> tuple[Any, Any]:
    images, labels = [], []
    for i in idx.tolist():
        rng = np.random.default_rng([config.seed, epoch, i])
        img, lab = augment(data.images[i], data.labels[i], rng, config.crop, config.augmentation)
        images.append(img)
        labels.append(lab)
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)
    y = torch.from_numpy(np.stack(labels))
    return x.to(device), y.to(device)


def evaluate_iou(model: Any, data: _Data, device: Any = "cpu", batch: int = 4) -> dict[str, float]:
    """IoU of ``sigmoid(model) > 0.5`` with ``data``'s labels per view (``left``, ``right``), pooled over the
    images (intersections over unions), ignoring 255."""
    import torch

    F = torch.nn.functional
    inter, union = np.zeros(2), np.zeros(2)
    model.eval()
    with torch.inference_mode():
        for s in range(0, len(data.views), batch):
            x = torch.from_numpy(data.images[s : s + batch]).permute(0, 3, 1, 2).float().div_(255.0).to(device)
            logits = F.interpolate(model(x), size=x.shape[-2:], mode="bilinear", align_corners=False)[:, 0]
            pred = (logits > 0).cpu().numpy()
            lab = data.labels[s : s + batch]
            valid = lab != 255
            robot = lab == 1
            for k, view in enumerate(data.views[s : s + batch].tolist()):
                inter[view] += np.count_nonzero(pred[k] & robot[k] & valid[k])
                union[view] += np.count_nonzero((pred[k] | robot[k]) & valid[k])
    # no robot in the labels and none predicted: nothing was wrong (IoU 1 by convention)
    return {v: float(inter[k] / union[k]) if union[k] else 1.0 for k, v in enumerate(("left", "right"))}


def _mean_iou(iou: dict[str, float] | None) -> float:
    if not iou:
        return -1.0
    vals = [v for v in iou.values() if np.isfinite(v)]
    return float(np.mean(vals)) if vals else -1.0


def _save(torch: Any, state: dict[str, Any], path: Path) -> None:
    from robotrack_data.atomic import atomic_path

    with atomic_path(path, replace=True) as tmp:
        torch.save(state, tmp)


def _load_init(torch: Any, model: Any, path: Path) -> None:
    """``model``'s weights from the TorchScript model ``path`` (an earlier ``rtd train-segmenter`` export)."""
    try:
        state = torch.jit.load(str(path), map_location="cpu").state_dict()
    except Exception as err:  # torch raises RuntimeError, ValueError, … for files it cannot read
        raise TrainError(f"{path}: not a loadable TorchScript model ({type(err).__name__})") from err
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise TrainError(
            f"{path} is not an rtd segmenter of widths {model.widths} (give its `widths`, from its model.json)",
            param="widths",
        ) from err


def train_segmenter(
    folders: Sequence[str | os.PathLike[str]],
    checkpoints: str | os.PathLike[str],
    config: TrainConfig = TrainConfig(),
    *,
    val: Sequence[str | os.PathLike[str]] = (),
    init: str | os.PathLike[str] | None = None,
    resume: bool = False,
    device: str = "auto",
    progress: ProgressFn | None = None,
    on_epoch: Callable[[EpochStats], None] | None = None,
) -> TrainResult:
    """Train on the labels ``folders`` (see the module docstring), checkpointing into ``checkpoints``.

    ``val``: held-out labels folders (otherwise the last ``config.val_fraction`` of each folder). ``init``: start
    from the weights of an earlier model (a TorchScript file this function's export wrote: fine-tuning), which
    must have ``config.widths``. ``resume``: go on from ``checkpoints/last.pt``. ``progress(done, total)`` after
    each step (all epochs), ``on_epoch`` after each validation.
    """
    import torch

    from tracking.segment.net import RtdSegNet

    t0 = time.perf_counter()
    folders = [Path(f) for f in folders]
    val_folders = [Path(f) for f in val]
    if not folders:
        raise TrainError("no training data: give one or more labels folders (rtd label)")
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    train, held = _load(folders, config.input_size, config.val_fraction, split=not val_folders)
    if val_folders:
        vd, extra = _load(val_folders, config.input_size, 0.0, split=False)
        held = _merge(vd, extra)
    data = _fingerprint(folders) + [dict(d, split="val") for d in _fingerprint(val_folders)]
    if init is not None:
        from robotrack_data.pipeline.hashing import sha256_file

        data.append({"init": str(Path(init).absolute()), "sha256": sha256_file(Path(init))})
    ck_dir = Path(checkpoints)
    last = ck_dir / "last.pt"
    steps_per_epoch = math.ceil(len(train.views) / config.batch_size)
    total = steps_per_epoch * config.epochs

    torch.manual_seed(config.seed)
    model = RtdSegNet(config.widths)
    if init is not None:
        _load_init(torch, model, Path(init))
    model = model.to(dev)
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    optim = torch.optim.AdamW(
        [{"params": decay, "weight_decay": config.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=config.lr,
    )
    history: list[EpochStats] = []
    start_epoch, best_epoch, best_iou, best_state = 0, -1, None, None
    resumed_from = None
    if resume:
        if not last.is_file():
            raise TrainError(f"nothing to resume: {last} does not exist")
        state = torch.load(last, map_location=dev, weights_only=False)
        if state.get("format") != CHECKPOINT_FORMAT or state.get("version") != CHECKPOINT_VERSION:
            raise TrainError(f"{last} is not an rtd segmenter checkpoint of version {CHECKPOINT_VERSION}")
        if state["config"] != config.as_dict() or state["data"] != data:
            raise TrainError(
                f"{last} was made with other settings or labels; train afresh (without resume) or give the same ones"
            )
        model.load_state_dict(state["model"])
        optim.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        history = [EpochStats(**h) for h in state["history"]]
        start_epoch = resumed_from = int(state["epoch"])
        best_epoch, best_iou, best_state = state["best_epoch"], state["best_iou"], state["best_model"]
    elif last.exists():
        raise TrainError(f"{last} exists: resume it, or choose another checkpoint folder")
    ck_dir.mkdir(parents=True, exist_ok=True)

    step = start_epoch * steps_per_epoch
    if progress is not None:
        progress(step, total)
    for epoch in range(start_epoch, config.epochs):
        te = time.perf_counter()
        model.train()
        order = np.random.default_rng([config.seed, epoch]).permutation(len(train.views))
        losses = []
        for s in range(steps_per_epoch):
            idx = order[s * config.batch_size : (s + 1) * config.batch_size]
            x, y = _batch(torch, train, idx, config, epoch, dev)
            for group in optim.param_groups:
                group["lr"] = _lr(config, step, total)
            loss = _loss(torch, model(x), y)
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            losses.append(float(loss.detach()))
            step += 1
            if progress is not None:
                progress(step, total)
        iou = evaluate_iou(model, held, dev) if held is not None else None
        is_best = best_state is None or _mean_iou(iou) > _mean_iou(best_iou) or held is None
        if is_best:
            best_epoch, best_iou = epoch + 1, iou
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        stats = EpochStats(epoch + 1, float(np.mean(losses)), iou, time.perf_counter() - te, is_best)
        history.append(stats)
        _save(
            torch,
            {
                "format": CHECKPOINT_FORMAT,
                "version": CHECKPOINT_VERSION,
                "architecture": ARCHITECTURE,
                "config": config.as_dict(),
                "data": data,
                "epoch": epoch + 1,
                "model": model.state_dict(),
                "optimizer": optim.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "history": [asdict(h) for h in history],
                "best_epoch": best_epoch,
                "best_iou": best_iou,
                "best_model": best_state,
            },
            last,
        )
        if on_epoch is not None:
            on_epoch(stats)
    assert best_state is not None
    model.load_state_dict(best_state)
    model = model.cpu().eval()
    return TrainResult(
        history,
        best_epoch,
        best_iou,
        model,
        len(train.views),
        0 if held is None else len(held.views),
        data,
        time.perf_counter() - t0,
        resumed_from,
    )


def config_with(config: TrainConfig, **changes: Any) -> TrainConfig:
    """``config`` with some fields changed (``augmentation=None`` switches the randomisation off)."""
    if changes.get("augmentation", Augmentation()) is None:
        changes["augmentation"] = Augmentation.none()
    return replace(config, **changes)
