"""``torchscript:PATH`` and ``onnx:PATH``: segmentation networks in the roboreg real-time model's convention.

The model takes one batch of both views, ``(2, 3, H, W)`` (left, right) float, and returns logits
``(2, 1, h, w)`` (sigmoid), ``(2, h, w)`` (sigmoid) or ``(2, 2, h, w)`` (softmax, channel 1 = robot); with
``output=probabilities`` it already returns probabilities in [0, 1]. ``h, w`` may be smaller than the input
(strided heads): the output is mapped back by its proportions.

Settings (``--seg-option KEY=VALUE``, all recorded in ``meta.json``; a ``model.json`` beside the model, as
``rtd train-segmenter`` writes it, gives the defaults of ``size``, ``aspect``, ``normalise``, ``channels`` and
``output``):

* ``size=HxW`` network input, default ``576x960`` (roboreg's); an ONNX model with a static input size uses
  its own.
* ``aspect=stretch|pad``: resize each image to the input size ignoring its aspect ratio (default, what a
  model trained on stretched frames expects), or keep the aspect ratio and pad the bottom/right with zeros
  (letterbox).
* ``normalise=unit|imagenet|none``: pixels / 255 (default), ImageNet mean/std on /255 RGB, or raw 0..255;
  ``channels=rgb|bgr`` (default rgb). These must match how the model was trained.
* ``snap=T``: probabilities >= T become 1 (roboreg snaps confident pixels); default off.
* ``device=auto|cpu|cuda`` (TorchScript; ``provider=auto|cpu|cuda`` for ONNX), ``fp16=auto|0|1`` and
  ``cuda_graph=auto|0|1`` (TorchScript on CUDA: half-precision input and model, CUDA-graph capture of the
  forward pass; auto = on when on CUDA), ``freeze=auto|0|1`` (TorchScript on CPU: ``torch.jit.freeze`` and
  ``optimize_for_inference``, which fold batch norms and pick oneDNN layouts; on rtd train-segmenter's network
  the forward pass alone went from 40 to 25 ms, the whole call changed within this machine's noise; auto = on
  for CPU), ``threads=N`` (ONNX intra-op threads; default half the cores, the
  other half being the tracker's).

Output size: the image scaled to fit the input (1920x1080 at 576x960 -> 960x540), about the resolution the
network saw, never larger than the image. Both views are mapped back with the same bilinear resize of the
probabilities (after cropping the padding for ``aspect=pad``).

On CUDA (TorchScript) the segmenter is asynchronous: :meth:`TorchScriptSegmenter.submit` copies the batch
into pinned memory, launches the upload, the forward pass (a replayed CUDA graph when captured) and the
download on one of two CUDA streams, alternating per frame, and records an event; ``result()`` waits on that
event only. Each stream has its own static input/output buffers and graph, so frame N+1 can run while frame
N is being consumed (the paper's ``stream_current`` / ``stream_next`` ping-pong). This CUDA path was written
against PyTorch's documented stream / event / CUDAGraph API and has NOT been run: rtd's development
machines have no GPU. The CPU path is what the tests exercise.

Trust: ``torch.jit.load`` deserialises a TorchScript program — the model file carries code that runs when
the model is called (and pickled constants unpickled on load): load only models you trust. An ONNX file
is a graph of standard operators executed by onnxruntime; it carries no Python code, and rtd registers no
custom-operator libraries.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np

from robotrack_data.frames import StereoFrame
from tracking.segment.base import (
    PendingSegmentation,
    as_bool,
    as_float,
    register_segmenter,
    sha256_file,
    to_uint8,
    unknown_options,
)
from tracking.segment.errors import SegmentError

ASPECTS = ("stretch", "pad")
NORMALISATIONS = ("unit", "imagenet", "none")
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
DEFAULT_SIZE = (576, 960)  # (H, W), roboreg's real-time model


@dataclass(frozen=True)
class NetworkSettings:
    """Pre- and post-processing of a segmentation network (see the module docstring)."""

    height: int = DEFAULT_SIZE[0]
    width: int = DEFAULT_SIZE[1]
    aspect: str = "stretch"
    normalise: str = "unit"
    channels: str = "rgb"
    output: str = "logits"
    snap: float | None = None

    def __post_init__(self) -> None:
        if self.height < 1 or self.width < 1:
            raise SegmentError(f"network input size must be positive, got {self.height}x{self.width}")
        for name, value, allowed in (
            ("aspect", self.aspect, ASPECTS),
            ("normalise", self.normalise, NORMALISATIONS),
            ("channels", self.channels, ("rgb", "bgr")),
            ("output", self.output, ("logits", "probabilities")),
        ):
            if value not in allowed:
                raise SegmentError(f"segmenter option {name}={value!r}; use one of {', '.join(allowed)}")

    def fit(self, image_size: tuple[int, int]) -> tuple[int, int]:
        """``(w, h)`` of an image of ``image_size`` scaled to fit inside the network input (never enlarged)."""
        W, H = image_size
        s = min(self.width / W, self.height / H)
        if s >= 1:
            return W, H
        return max(1, min(self.width, round(W * s))), max(1, min(self.height, round(H * s)))

    def placed(self, image_size: tuple[int, int]) -> tuple[int, int]:
        """``(w, h)`` the image occupies in the network input: all of it (stretch) or its fitted box (pad)."""
        if self.aspect == "stretch":
            return self.width, self.height
        W, H = image_size
        s = min(self.width / W, self.height / H)
        return max(1, min(self.width, round(W * s))), max(1, min(self.height, round(H * s)))


def preprocess(frame: StereoFrame, settings: NetworkSettings) -> np.ndarray:
    """Both views as the network's ``(2, 3, H, W)`` float32 input.

    Written plane by plane (one contiguous copy and conversion per channel, then the normalisation in place):
    the same values as converting the interleaved image and transposing it, about five times faster (3.7 against
    21 ms for a 960x540 pair at 576x960).
    """
    batch = np.zeros((2, 3, settings.height, settings.width), dtype=np.float32)
    order = (2, 1, 0) if settings.channels == "rgb" else (0, 1, 2)  # images are BGR
    for k, image in enumerate((frame.left, frame.right)):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise SegmentError(f"segmentation networks take (H, W, 3) uint8 BGR images, got {image.shape}")
        H, W = image.shape[:2]
        w, h = settings.placed((W, H))
        interp = cv2.INTER_AREA if w < W and h < H else cv2.INTER_LINEAR
        img = cv2.resize(image, (w, h), interpolation=interp) if (w, h) != (W, H) else image
        planes = cv2.split(img)
        for c, src in enumerate(order):
            batch[k, c, :h, :w] = planes[src]
        view = batch[k, :, :h, :w]
        if settings.normalise != "none":
            np.divide(view, np.float32(255.0), out=view)
        if settings.normalise == "imagenet":
            mean, std = IMAGENET_MEAN, IMAGENET_STD
            if settings.channels == "bgr":
                mean, std = mean[::-1], std[::-1]
            view -= mean[:, None, None]
            view /= std[:, None, None]
    return batch


def _probabilities(out: np.ndarray, settings: NetworkSettings, where: str) -> np.ndarray:
    """Network output -> ``(2, h, w)`` float32 robot probabilities."""
    out = np.asarray(out, dtype=np.float32)
    if out.ndim == 4 and out.shape[0] == 2 and out.shape[1] in (1, 2):
        if out.shape[1] == 2:
            if settings.output == "probabilities":
                return out[:, 1]
            z = out - out.max(axis=1, keepdims=True)
            e = np.exp(z)
            return cast(np.ndarray, e[:, 1] / e.sum(axis=1))
        out = out[:, 0]
    elif not (out.ndim == 3 and out.shape[0] == 2):
        raise SegmentError(
            f"{where}: the model returned shape {tuple(out.shape)}; expected (2, 1, h, w), (2, h, w) or (2, 2, h, w) "
            "for a (left, right) batch"
        )
    if settings.output == "probabilities":
        return cast(np.ndarray, np.clip(out, 0.0, 1.0))
    return cast(np.ndarray, 1.0 / (1.0 + np.exp(-np.clip(out, -80.0, 80.0))))


def postprocess(
    out: np.ndarray, settings: NetworkSettings, image_size: tuple[int, int], where: str
) -> tuple[np.ndarray, np.ndarray]:
    """Network output -> ``(left, right)`` uint8 probabilities at ``settings.fit(image_size)``."""
    probs = _probabilities(out, settings, where)
    if not np.all(np.isfinite(probs)):
        raise SegmentError(f"{where}: the model returned non-finite values")
    w, h = settings.fit(image_size)
    pw, ph = settings.placed(image_size)
    ho, wo = probs.shape[1:]
    views = []
    for p in probs:
        if settings.aspect == "pad":
            p = p[: max(1, round(ho * ph / settings.height)), : max(1, round(wo * pw / settings.width))]
        if p.shape != (h, w):
            p = cv2.resize(np.ascontiguousarray(p), (w, h), interpolation=cv2.INTER_LINEAR)
        if settings.snap is not None:
            p = np.where(p >= settings.snap, np.float32(1.0), p)
        views.append(to_uint8(p))
    return views[0], views[1]


#: ``finish(output) -> (left, right)``: :func:`postprocess` of one batch's network output
_Finish = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class _Done:
    """An already computed result (CPU back ends)."""

    def __init__(self, value: tuple[np.ndarray, np.ndarray]) -> None:
        self.value = value

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.value


# ---------------------------------------------------------------------------------------------------
# TorchScript


class _CudaPending:
    def __init__(self, event: Any, host_out: Any, finish: _Finish) -> None:
        self.event, self.host_out, self.finish = event, host_out, finish

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        self.event.synchronize()  # waits for this frame's stream only
        return self.finish(self.host_out.numpy().copy())


class _CudaPingPong:
    """Two CUDA streams used alternately, each with static input/output buffers and an optional CUDA graph.

    Not run on rtd's machines (no GPU); see the module docstring.
    """

    def __init__(self, model: Any, shape: tuple[int, ...], device: Any, fp16: bool, graph: bool) -> None:
        import torch

        self.torch = torch
        dtype = torch.float16 if fp16 else torch.float32
        self.model = model
        # torch leaves the constructors of torch.cuda.Stream and Event unannotated
        self.streams = [torch.cuda.Stream(device=device), torch.cuda.Stream(device=device)]  # type: ignore[no-untyped-call]
        self.static_in = [torch.zeros(shape, dtype=dtype, device=device) for _ in range(2)]
        self.host_in = [torch.zeros(shape, dtype=torch.float32).pin_memory() for _ in range(2)]
        self.uploaded = [torch.cuda.Event() for _ in range(2)]  # type: ignore[no-untyped-call]
        self.done = [torch.cuda.Event() for _ in range(2)]  # type: ignore[no-untyped-call]
        self.slot = 0

        def forward(x: Any) -> Any:
            return model(x).float()

        self.forward = forward
        with torch.no_grad():
            side = torch.cuda.Stream(device=device)  # type: ignore[no-untyped-call]  # unannotated in torch
            side.wait_stream(torch.cuda.current_stream(device))
            with torch.cuda.stream(side):  # warm-up (cuDNN autotuning, lazy init) before any capture
                for _ in range(3):
                    out = forward(self.static_in[0])
            torch.cuda.current_stream(device).wait_stream(side)
            torch.cuda.synchronize(device)
            out_shape = tuple(out.shape)
            self.graphs: list[Any] | None = None
            self.static_out: list[Any] = []
            if graph:
                self.graphs = []
                for k in range(2):
                    g = torch.cuda.CUDAGraph()
                    with torch.cuda.graph(g):
                        self.static_out.append(forward(self.static_in[k]))
                    self.graphs.append(g)
                torch.cuda.synchronize(device)
        self.host_out = [torch.zeros(out_shape, dtype=torch.float32).pin_memory() for _ in range(2)]

    def submit(self, batch: np.ndarray, finish: _Finish) -> _CudaPending:
        torch = self.torch
        k = self.slot
        self.slot ^= 1
        # slot k was used two frames ago: its upload must have finished before its pinned input is refilled,
        # and its result must have been read (the caller consumes results in order) before it is overwritten
        self.uploaded[k].synchronize()
        self.done[k].synchronize()
        self.host_in[k].numpy()[...] = batch
        stream = self.streams[k]
        with torch.cuda.stream(stream), torch.no_grad():
            self.static_in[k].copy_(self.host_in[k], non_blocking=True)
            self.uploaded[k].record(stream)
            if self.graphs is not None:
                self.graphs[k].replay()  # launched on the current stream, i.e. streams[k]
                out = self.static_out[k]
            else:
                out = self.forward(self.static_in[k])
            self.host_out[k].copy_(out, non_blocking=True)
            self.done[k].record(stream)
        return _CudaPending(self.done[k], self.host_out[k], finish)


def _frozen(torch: Any, model: Any) -> tuple[Any, bool]:
    """``model`` frozen for CPU inference (parameters inlined, batch norms folded into the convolutions, oneDNN
    layouts: ``torch.jit.optimize_for_inference``), or unchanged where TorchScript cannot freeze it."""
    try:
        return torch.jit.optimize_for_inference(torch.jit.freeze(model)), True
    except Exception:  # a model TorchScript cannot freeze (attributes it mutates, …) runs as it is
        return model, False


class TorchScriptSegmenter:
    """A TorchScript segmentation network (roboreg real-time model compatible); see the module docstring."""

    needs_images = True

    def __init__(
        self,
        path: str | Path,
        settings: NetworkSettings = NetworkSettings(),
        *,
        device: str = "auto",
        fp16: bool | None = None,
        cuda_graph: bool | None = None,
        freeze: bool | None = None,
        spec: str | None = None,
    ) -> None:
        import torch

        self.path = Path(path)
        self.spec = spec or f"torchscript:{self.path}"
        self.settings = settings
        if not self.path.is_file():
            raise SegmentError(f"{self.path}: no such TorchScript model file")
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
            raise SegmentError(f"segmenter option device={device!r}; use auto, cpu or cuda[:N]")
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise SegmentError("segmenter option device=cuda, but torch sees no CUDA device")
        self.device = torch.device(device)
        on_cuda = self.device.type == "cuda"
        self.fp16 = on_cuda if fp16 is None else fp16
        self.cuda_graph = on_cuda if cuda_graph is None else cuda_graph
        if not on_cuda and (self.fp16 or self.cuda_graph):
            raise SegmentError("fp16 and cuda_graph need device=cuda (CPU inference runs in float32)")
        self.sha256 = sha256_file(self.path)
        try:
            # torch leaves torch.jit.load unannotated
            model = torch.jit.load(str(self.path), map_location=self.device)  # type: ignore[no-untyped-call]
        except Exception as err:  # torch raises RuntimeError, ValueError, pickle errors ... for bad files
            raise SegmentError(f"{self.path}: not a loadable TorchScript model ({type(err).__name__}: {err})") from err
        model.eval()
        if self.fp16:
            model = model.half()
        self.frozen = False
        if not on_cuda and freeze is not False:
            model, self.frozen = _frozen(torch, model)
        self.model = model
        self.asynchronous = on_cuda
        shape = (2, 3, settings.height, settings.width)
        t0 = time.perf_counter()
        try:
            if on_cuda:
                self._cuda: _CudaPingPong | None = _CudaPingPong(model, shape, self.device, self.fp16, self.cuda_graph)
                probe = self._cuda.host_out[0].numpy()
            else:
                self._cuda = None
                with torch.inference_mode():
                    probe = model(torch.zeros(shape)).float().numpy()
        except SegmentError:
            raise
        except Exception as err:
            raise SegmentError(
                f"{self.path}: the model fails on a (2, 3, {settings.height}, {settings.width}) batch "
                f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})"
            ) from err
        _probabilities(probe, settings, str(self.path))  # output shape check
        self.check_ms = 1000 * (time.perf_counter() - t0)

    def output_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        return self.settings.fit(image_size)

    def _finish(self, image_size: tuple[int, int]) -> _Finish:
        return lambda out: postprocess(out, self.settings, image_size, str(self.path))

    def submit(self, frame: StereoFrame) -> PendingSegmentation:
        """Start segmenting ``frame``; ``.result()`` gives ``(left, right)`` (asynchronous on CUDA)."""
        import torch

        batch = preprocess(frame, self.settings)
        size = (frame.left.shape[1], frame.left.shape[0])
        if self._cuda is not None:
            return self._cuda.submit(batch, self._finish(size))
        try:
            with torch.inference_mode():
                out = self.model(torch.from_numpy(batch)).float().numpy()
        except Exception as err:
            raise SegmentError(f"{self.path}: inference failed ({type(err).__name__}: {err})") from err
        return _Done(self._finish(size)(out))

    def segment(self, frame: StereoFrame) -> tuple[np.ndarray, np.ndarray]:
        return self.submit(frame).result()

    def describe(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "backend": "torchscript",
            "model": str(self.path),
            "model_sha256": self.sha256,
            "settings": asdict(self.settings),
            "device": str(self.device),
            "fp16": self.fp16,
            "cuda_graph": self.cuda_graph,
            "frozen": self.frozen,
            "streams": 2 if self._cuda is not None else 0,
        }

    def close(self) -> None:
        self._cuda = None


# ---------------------------------------------------------------------------------------------------
# ONNX


class OnnxSegmenter:
    """An ONNX segmentation network run by onnxruntime; see the module docstring."""

    needs_images = True
    asynchronous = False

    def __init__(
        self,
        path: str | Path,
        settings: NetworkSettings = NetworkSettings(),
        *,
        provider: str = "auto",
        threads: int | None = None,
        size_given: bool = False,
        spec: str | None = None,
    ) -> None:
        self.path = Path(path)
        self.spec = spec or f"onnx:{self.path}"
        if not self.path.is_file():
            raise SegmentError(f"{self.path}: no such ONNX model file")
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise SegmentError("onnx segmenters need onnxruntime: pip install 'rtd[onnx]'") from err
        available = ort.get_available_providers()
        if provider == "auto":
            providers = ["CUDAExecutionProvider"] if "CUDAExecutionProvider" in available else []
        elif provider == "cuda":
            if "CUDAExecutionProvider" not in available:
                raise SegmentError(f"provider=cuda, but this onnxruntime offers only {', '.join(available)}")
            providers = ["CUDAExecutionProvider"]
        elif provider == "cpu":
            providers = []
        else:
            raise SegmentError(f"segmenter option provider={provider!r}; use auto, cpu or cuda")
        providers.append("CPUExecutionProvider")
        self.threads = threads if threads is not None else max(1, (os.cpu_count() or 1) // 2)
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        self.sha256 = sha256_file(self.path)
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=options, providers=providers)
        except Exception as err:  # onnxruntime raises its own Fail / InvalidGraph / InvalidProtobuf types
            raise SegmentError(f"{self.path}: not a loadable ONNX model ({type(err).__name__}: {err})") from err
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            shapes = [tuple(i.shape) for i in inputs]
            raise SegmentError(f"{self.path}: expected one (2, 3, H, W) input, the model has {shapes}")
        self.input_name = inputs[0].name
        self.input_dtype = np.float16 if "float16" in inputs[0].type else np.float32
        _, c, h, w = inputs[0].shape
        if isinstance(c, int) and c != 3:
            raise SegmentError(f"{self.path}: the model takes {c} channels; segmenters feed 3 (RGB or BGR)")
        if isinstance(h, int) and isinstance(w, int) and (h, w) != (settings.height, settings.width):
            if size_given:
                raise SegmentError(
                    f"{self.path}: the model's input is {h}x{w}, size={settings.height}x{settings.width}"
                )
            settings = replace(settings, height=h, width=w)  # a static model decides its own input size
        self.settings = settings
        self.providers = self.session.get_providers()
        t0 = time.perf_counter()
        probe = self._run(np.zeros((2, 3, settings.height, settings.width), dtype=np.float32))
        _probabilities(probe, settings, str(self.path))
        self.check_ms = 1000 * (time.perf_counter() - t0)

    def _run(self, batch: np.ndarray) -> np.ndarray:
        try:
            return cast(
                np.ndarray, self.session.run(None, {self.input_name: batch.astype(self.input_dtype, copy=False)})[0]
            )
        except Exception as err:
            raise SegmentError(f"{self.path}: inference failed ({type(err).__name__}: {err})") from err

    def output_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        return self.settings.fit(image_size)

    def segment(self, frame: StereoFrame) -> tuple[np.ndarray, np.ndarray]:
        out = self._run(preprocess(frame, self.settings))
        return postprocess(out, self.settings, (frame.left.shape[1], frame.left.shape[0]), str(self.path))

    def describe(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "backend": "onnx",
            "model": str(self.path),
            "model_sha256": self.sha256,
            "settings": asdict(self.settings),
            "providers": list(self.providers),
            "threads": self.threads,
        }

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------------------------------
# factories

_COMMON = ("size", "aspect", "normalise", "channels", "output", "snap")


def _with_model_json(model: str, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` over the defaults of the ``model.json`` that ``rtd train-segmenter`` wrote beside ``model``
    (its input size, aspect, normalisation, channel order and output kind); unchanged without one."""
    from tracking.segment.export import read_model_json

    meta = read_model_json(model)
    if meta is None:
        return options
    given = meta.get("input", {})
    defaults: dict[str, Any] = {k: given[k] for k in ("aspect", "normalise", "channels", "output") if k in given}
    if "size" in given:
        defaults["size"] = f"{int(given['size'][0])}x{int(given['size'][1])}"
    return {**defaults, **options}


def _settings(options: dict[str, Any]) -> tuple[NetworkSettings, bool]:
    kwargs: dict[str, Any] = {}
    size_given = "size" in options
    if size_given:
        text = str(options["size"]).lower().replace("×", "x")
        try:
            h, w = (int(v) for v in text.split("x"))
        except ValueError as err:
            raise SegmentError(f"segmenter option size={options['size']!r} is not HxW (e.g. 576x960)") from err
        kwargs["height"], kwargs["width"] = h, w
    for key in ("aspect", "normalise", "channels", "output"):
        if key in options:
            kwargs[key] = str(options[key]).lower()
    if "snap" in options:
        kwargs["snap"] = as_float(options["snap"], "snap", 0.0, 1.0)
    return NetworkSettings(**kwargs), size_given


def _auto_bool(value: Any, name: str) -> bool | None:
    return None if value is None or str(value).lower() == "auto" else as_bool(value, name)


def _torchscript(arg: str | None, spec: str, **options: Any) -> TorchScriptSegmenter:
    if not arg:
        raise SegmentError("torchscript needs a model file: torchscript:PATH")
    unknown_options("torchscript", options, (*_COMMON, "device", "fp16", "cuda_graph", "freeze"))
    options = _with_model_json(arg, options)
    settings, _ = _settings(options)
    return TorchScriptSegmenter(
        arg,
        settings,
        device=str(options.get("device", "auto")).lower(),
        fp16=_auto_bool(options.get("fp16"), "fp16"),
        cuda_graph=_auto_bool(options.get("cuda_graph"), "cuda_graph"),
        freeze=_auto_bool(options.get("freeze"), "freeze"),
        spec=spec,
    )


def _onnx(arg: str | None, spec: str, **options: Any) -> OnnxSegmenter:
    if not arg:
        raise SegmentError("onnx needs a model file: onnx:PATH")
    unknown_options("onnx", options, (*_COMMON, "provider", "threads"))
    options = _with_model_json(arg, options)
    settings, size_given = _settings(options)
    threads = None
    if "threads" in options:
        threads = int(as_float(options["threads"], "threads", 1, 1024))
    return OnnxSegmenter(
        arg,
        settings,
        provider=str(options.get("provider", "auto")).lower(),
        threads=threads,
        size_given=size_given,
        spec=spec,
    )


def register() -> None:
    register_segmenter(
        "torchscript",
        _torchscript,
        "torchscript:PATH — a TorchScript network, (2,3,H,W) left+right in, logits out (RUNS CODE from the file)",
    )
    register_segmenter(
        "onnx", _onnx, "onnx:PATH — an ONNX network run by onnxruntime (standard operators only, no code)"
    )
