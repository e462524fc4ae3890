"""``rtd segment``: run a segmenter over a sequence -> ``SEQDIR/masks/{left,right}.mp4`` + ``meta.json``."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors

SEGMENTER_HELP = (
    "Segmenter spec: 'color' (classical baseline for rtd's synthetic robot: HSV thresholds + morphology), "
    "'masks:DIR' (precomputed DIR/{left,right}/NNNNNN.png or DIR/{left,right}.mp4), "
    "'torchscript:PATH' (a TorchScript network: (2,3,H,W) left+right batch in, logits out; LOADING RUNS CODE "
    "stored in the model file: use only models you trust), 'onnx:PATH' (run by onnxruntime: standard "
    "operators only, no code from the file; needs the 'onnx' extra)."
)
SEG_OPTION_HELP = (
    "Segmenter option KEY=VALUE (repeatable). Networks: size=HxW (576x960), aspect=stretch|pad, "
    "normalise=unit|imagenet|none, channels=rgb|bgr, output=logits|probabilities, snap=T (p >= T -> 1); "
    "defaults from a model.json beside the model (rtd train-segmenter writes one); "
    "torchscript: device=auto|cpu|cuda, fp16=auto|0|1, cuda_graph=auto|0|1, freeze=auto|0|1 (CPU); onnx: "
    "provider=auto|cpu|cuda, threads=N. color: s_max, v_min, canny, kernel_px, blur_px, border, min_area."
)


def segmenter_options(func):
    """``--segmenter SPEC`` and ``--seg-option KEY=VALUE`` on a command."""
    func = click.option("--seg-option", "seg_options", multiple=True, metavar="KEY=VALUE", help=SEG_OPTION_HELP)(func)
    return func


def build_segmenter(spec: str, seg_options: tuple[str, ...]):
    """The segmenter of ``--segmenter`` / ``--seg-option`` (imports the back ends lazily)."""
    from tracking.segment import make_segmenter, parse_options

    return make_segmenter(spec, **parse_options(seg_options))


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--segmenter", "spec", required=True, metavar="SPEC", help=SEGMENTER_HELP)
@segmenter_options
@click.option(
    "--out",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Output folder (default: SEQDIR/masks, which rtd track then uses by default).",
)
@click.option("--force", is_flag=True, help="Replace an existing masks folder.")
@reports_errors
def segment(seqdir: Path, spec: str, seg_options: tuple[str, ...], out: Path | None, force: bool) -> None:
    """Segment the robot in every frame of SEQDIR into SEQDIR/masks/.

    Writes masks/left.mp4 and masks/right.mp4 — 8-bit robot probabilities (255 = robot) in all three
    channels of a lossless RGB H.264 video, bit-exact, frame k = frame_index k, at the segmenter's output
    size — and masks/meta.json (segmenter spec, model sha256, settings, timings). `rtd track --masks
    SEQDIR/masks` reads them back, and `rtd track` uses SEQDIR/masks by default when it exists.
    """
    from robotrack_data.sequence import Sequence
    from tracking.segment import segment_sequence

    seq = Sequence.open(seqdir)
    segmenter = build_segmenter(spec, seg_options)
    try:
        with progress_bar(f"segment {seq.name}", len(seq)) as progress:
            result = segment_sequence(seq, segmenter, out=out, force=force, progress=progress)
    finally:
        segmenter.close()
    w, h = result.size
    click.echo(
        f"wrote {result.out_dir}: {result.n_frames} stereo frames at {w}x{h} in {result.seconds:.1f} s "
        f"({result.fps:.1f} frames/s; segmenter {result.segment_ms:.1f} ms a stereo frame)"
    )
