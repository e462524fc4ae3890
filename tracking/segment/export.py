"""The trained segmenter's files: TorchScript, ONNX and ``model.json``.

``OUT.pt`` is the scripted network (not frozen, so that ``rtd segment`` can still move it to CUDA and to half
precision) in the roboreg real-time convention that ``--segmenter torchscript:OUT.pt`` reads: a ``(2, 3, H, W)``
left+right batch of RGB in [0, 1] in, logits ``(2, 1, H/4, W/4)`` out. ``OUT.onnx`` is the same network for
onnxruntime (static input ``(2, 3, H, W)``, named ``images``; output ``logits``), written when the ``onnx``
package is installed. ``OUT.json`` (the "model.json") records the input size, the pre-processing, the
architecture, the training data and its sha256, the settings and the validation IoU; ``rtd segment`` and
``rtd track --segmenter`` take their size, normalisation, channel order and aspect handling from it when it lies
beside the model (options given on the command line win).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from robotrack_data import __version__
from robotrack_data.atomic import atomic_path
from robotrack_data.formats import MODEL_FORMAT_VERSION
from robotrack_data.sidecars import check_sidecar, write_sidecar
from tracking.segment.errors import SegmentError
from tracking.segment.net import ARCHITECTURE, OUTPUT_STRIDE

__all__ = ["MODEL_FORMAT", "export_model", "read_model_json", "sidecar_path"]

MODEL_FORMAT = "rtd-segmenter"


def sidecar_path(model: str | os.PathLike[str]) -> Path:
    """The ``model.json`` beside a model file: same folder and stem, ``.json``."""
    return Path(model).with_suffix(".json")


def read_model_json(model: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The rtd ``model.json`` beside ``model``, or None when there is none (or it is another tool's JSON)."""
    path = sidecar_path(model)
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        return None
    check_sidecar(meta, "model", what=str(path), error=SegmentError)  # its format version, then its schema
    return meta


def export_model(model: Any, out: str | os.PathLike[str], meta: dict[str, Any], onnx: bool = True) -> dict[str, Path]:
    """Write ``out`` (TorchScript), ``out.onnx`` (if ``onnx`` and the onnx package is there) and ``out.json``
    (``meta`` plus the input convention and the files' sha256), each atomically. Returns the paths written."""
    import torch

    from robotrack_data.pipeline.hashing import sha256_file

    out = Path(out)
    H, W = meta["config"]["input_size"]
    model = model.cpu().eval()
    written: dict[str, Path] = {}
    scripted = torch.jit.script(model)
    with atomic_path(out, replace=True) as tmp:
        scripted.save(str(tmp))
    written["torchscript"] = out
    onnx_note = None
    if onnx:
        try:
            import onnx as _onnx  # noqa: F401  (torch's exporter needs it)
        except ImportError:
            onnx_note = "not written: the onnx package is not installed (pip install 'rtd[onnx]')"
        else:
            path = out.with_suffix(".onnx")
            with atomic_path(path, replace=True) as tmp:
                torch.onnx.export(
                    model,
                    (torch.zeros(2, 3, H, W),),
                    str(tmp),
                    dynamo=False,
                    input_names=["images"],
                    output_names=["logits"],
                    opset_version=17,
                )
            written["onnx"] = path
    files: dict[str, dict[str, str | None]] = {
        k: {"path": p.name, "sha256": sha256_file(p)} for k, p in written.items()
    }
    if onnx_note:
        files["onnx"] = {"path": None, "note": onnx_note}
    doc = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "rtd_version": __version__,
        "torch_version": torch.__version__,
        "architecture": ARCHITECTURE,
        "input": {
            "size": [H, W],
            "batch": "(2, 3, H, W): left, right",
            "aspect": "stretch",
            "normalise": "unit",
            "channels": "rgb",
            "output": "logits",
            "output_stride": OUTPUT_STRIDE,
        },
        "files": files,
        **meta,
    }
    path = sidecar_path(out)
    write_sidecar(path, doc, "model", sort_keys=False)
    written["json"] = path
    return written
