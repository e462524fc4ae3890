"""``rtd train-segmenter``: train the real-time robot segmenter on ``rtd label`` folders."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors


def _size(text: str, what: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().replace("×", "x").split("x"))
    except ValueError:
        raise click.BadParameter(f"{what} {text!r} is not HxW (e.g. 576x960)") from None
    return h, w


def _label_folders(paths: tuple[Path, ...], labels: str | None) -> list[Path]:
    """Labels folders from DATA: a folder with labels.parquet; a sequence, whose labels/*/ (or labels/LABELS/,
    LABELS a comma-separated list of names or globs) are taken; or a folder of sequences (a dataset's sequences/,
    or the dataset itself). Each folder once, in the order found."""
    patterns = [x.strip() for x in labels.split(",") if x.strip()] if labels else ["*"]
    folders: list[Path] = []
    for p in paths:
        if (p / "labels.parquet").is_file():
            if p not in folders:
                folders.append(p)
            continue
        root = p / "sequences" if (p / "sequences").is_dir() else p
        seqs = [root] if (root / "labels").is_dir() else sorted(d for d in root.iterdir() if (d / "labels").is_dir())
        found = [
            d
            for s in seqs
            for d in sorted({d for pat in patterns for d in (s / "labels").glob(pat)})
            if (d / "labels.parquet").is_file()
        ]
        if not found:
            which = " or ".join(f"labels/{pat}/" for pat in patterns)
            raise click.BadParameter(
                f"{p} holds no labels: it is no labels folder (labels.parquet), no sequence with {which} and no "
                "folder of such sequences (write them with rtd label)",
                param_hint="DATA",
            )
        folders.extend(d for d in found if d not in folders)
    return folders


@click.command("train-segmenter")
@click.argument("data", nargs=-1, required=True, type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option(
    "--out",
    type=click.Path(path_type=Path, dir_okay=False),
    required=True,
    help="The TorchScript model to write (e.g. model.pt); OUT.onnx and OUT.json (model.json) beside it.",
)
@click.option(
    "--val",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    multiple=True,
    help="Held-out labels folders or sequences (repeatable). Default: the last --val-fraction of each DATA folder.",
)
@click.option(
    "--labels",
    default=None,
    help="For sequences and datasets in DATA and --val: take only labels/LABELS/ (a name or a glob, or several "
    "separated by commas: selftrain-r0,synth; default all).",
)
@click.option(
    "--init",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="Fine-tune: start from this earlier rtd model (OUT of a train-segmenter run, same --widths).",
)
@click.option(
    "--val-fraction",
    type=click.FloatRange(0.0, 0.9),
    default=0.2,
    show_default=True,
    help="Without --val: the share of each folder's kept frames held out (its last frames, a block).",
)
@click.option(
    "--epochs",
    type=click.IntRange(min=1),
    default=40,
    show_default=True,
    help="Passes over the training images (40 gave the README's model: 12 scenes, 35 min on 2 cores).",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True, help="Crops per step.")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=3e-3, show_default=True, help="AdamW peak.")
@click.option("--weight-decay", type=click.FloatRange(min=0), default=1e-4, show_default=True)
@click.option(
    "--input-size", default="576x960", show_default=True, help="Network input HxW (roboreg's), multiples of 32."
)
@click.option("--crop", default="288x480", show_default=True, help="Training crops HxW at the input scale.")
@click.option(
    "--widths",
    default="12,16,24,32,48",
    show_default=True,
    help="Channels at 1/4, 1/8, 1/16, 1/32 of the input and of the head.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Weights, sample order and augmentation.")
@click.option("--no-augment", is_flag=True, help="Switch the domain randomisation off (ablation).")
@click.option(
    "--checkpoints",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Checkpoint folder (default OUT with .ckpt instead of its suffix).",
)
@click.option("--resume", is_flag=True, help="Go on from the checkpoint folder's last.pt (same data and settings).")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--threads", type=click.IntRange(min=1), default=None, help="CPU threads of torch (default: torch's).")
@click.option("--no-onnx", is_flag=True, help="Do not write OUT.onnx.")
@click.option("--force", is_flag=True, help="Replace existing model files and start afresh (without --resume).")
@reports_errors
def train_segmenter(
    data: tuple[Path, ...],
    out: Path,
    val: tuple[Path, ...],
    labels: str | None,
    init: Path | None,
    val_fraction: float,
    epochs: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    input_size: str,
    crop: str,
    widths: str,
    seed: int,
    no_augment: bool,
    checkpoints: Path | None,
    resume: bool,
    device: str,
    threads: int | None,
    no_onnx: bool,
    force: bool,
) -> None:
    """Train a small real-time segmenter of the robot on labelled frames and export it for `rtd segment`.

    DATA: labels folders written by `rtd label` (SEQDIR/labels/RUN/), sequences (their labels/*/ folders, or
    labels/LABELS/), or folders of sequences (a dataset). Labels come from tracks and calibrations of your own
    recordings (`rtd label --track RUN`) or from rendered scenes (`rtd label --synth RAW` on a sequence
    ingested from `rtd synth`). Both views of every kept frame are used, resized to --input-size as
    `rtd segment` resizes frames; training takes random --crop crops with domain randomisation (backgrounds,
    lighting and colour, blur and noise, occluders, mirroring). The network is trained from scratch (no
    downloaded weights) or fine-tuned from --init, on CUDA when there is one.

    After every epoch: the validation IoU per view and a checkpoint (--checkpoints/last.pt); --resume continues an
    interrupted run exactly. The best epoch's model is written as OUT (TorchScript: a (2, 3, H, W) left+right RGB
    batch in [0, 1] in, logits out), OUT.onnx and OUT.json (input size, normalisation, data sha256, settings,
    validation IoU), which `rtd segment SEQDIR --segmenter torchscript:OUT` and `rtd track --segmenter` read.
    """
    import torch

    from robotrack_data.atomic import check_output
    from tracking.segment.augment import Augmentation
    from tracking.segment.export import export_model, sidecar_path
    from tracking.segment.training import TrainConfig, train_segmenter

    if out.suffix.lower() in (".json", ".onnx", ""):
        raise click.BadParameter(f"{out}: give the TorchScript file's name, e.g. model.pt", param_hint="--out")
    try:
        width_list = tuple(int(v) for v in widths.split(","))
    except ValueError:
        raise click.BadParameter(f"{widths!r} is not 5 comma-separated integers", param_hint="--widths") from None
    if len(width_list) != 5:
        raise click.BadParameter(f"{widths!r} is not 5 comma-separated integers", param_hint="--widths")
    config = TrainConfig(
        input_size=_size(input_size, "--input-size"),
        crop=_size(crop, "--crop"),
        widths=width_list,
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        weight_decay=weight_decay,
        val_fraction=val_fraction,
        seed=seed,
        augmentation=Augmentation.none() if no_augment else Augmentation(),
    )
    folders = _label_folders(data, labels)
    val_folders = _label_folders(val, labels) if val else []
    for path in (out, sidecar_path(out)) + (() if no_onnx else (out.with_suffix(".onnx"),)):
        check_output(path, force=force)
    if threads is not None:
        torch.set_num_threads(threads)
    ck = checkpoints if checkpoints is not None else out.with_suffix(".ckpt")
    if force and not resume:
        (ck / "last.pt").unlink(missing_ok=True)  # --force starts afresh (a pipeline's rerun)

    def report(stats) -> None:
        iou = stats.iou
        text = "no held-out frames" if iou is None else f"val IoU left {iou['left']:.3f} right {iou['right']:.3f}"
        best = " (best)" if stats.best else ""
        click.echo(f"epoch {stats.epoch}/{epochs}: loss {stats.loss:.4f}, {text}{best}, {stats.seconds:.0f} s")

    with progress_bar(f"train {out.name}", 1) as progress:
        result = train_segmenter(
            folders,
            ck,
            config,
            val=val_folders,
            init=init,
            resume=resume,
            device=device,
            progress=progress,
            on_epoch=report,
        )
    meta = {
        "config": config.as_dict(),
        "data": result.data,
        "train_samples": result.train_samples,
        "val_samples": result.val_samples,
        "val_split": "folders" if val_folders else f"last {val_fraction:g} of each folder's kept frames",
        "best_epoch": result.best_epoch,
        "val_iou": result.best_iou,
        "history": [
            {"epoch": h.epoch, "loss": round(h.loss, 6), "val_iou": h.iou, "seconds": round(h.seconds, 2)}
            for h in result.history
        ],
        "train_seconds": round(sum(h.seconds for h in result.history), 1),
        "device": device,
        "threads": torch.get_num_threads(),
    }
    written = export_model(result.model, out, meta, onnx=not no_onnx)
    iou = result.best_iou
    summary = "" if iou is None else f", val IoU left {iou['left']:.3f} right {iou['right']:.3f}"
    click.echo(f"wrote {', '.join(str(p) for p in written.values())} (epoch {result.best_epoch}{summary})")
    click.echo(f"  {result.train_samples} training and {result.val_samples} held-out images; checkpoints in {ck}")
    click.echo(f"  use it: rtd segment SEQDIR --segmenter torchscript:{out}")
