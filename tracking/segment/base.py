"""The segmenter protocol, its errors and the registry of back ends.

A segmenter turns one stereo frame into robot probabilities for both views:
:meth:`Segmenter.segment` takes a :class:`~robotrack_data.frames.StereoFrame` and returns two ``(h, w)``
uint8 arrays (0 = background, 255 = robot) at :meth:`Segmenter.output_size` — exactly what
``rtd segment`` stores in ``masks/{left,right}.mp4`` and what :mod:`robotrack_data.masks` reads back, so a track
run inline and a track run from the written videos see the same bytes. Back ends that do not look at the
images (precomputed masks) say so with ``needs_images = False``; the caller may then hand them frames
without pixels (:func:`index_frame`).

Specs are ``SCHEME`` or ``SCHEME:ARGUMENT`` (``color``, ``masks:DIR``, ``torchscript:PATH``, ``onnx:PATH``);
back-end options come as keyword arguments (``rtd --seg-option KEY=VALUE``). Register another back end
with :func:`register_segmenter`; build one with :func:`make_segmenter`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np

from robotrack_data.frames import StereoFrame
from tracking.segment.errors import SegmentError


@runtime_checkable
class Segmenter(Protocol):
    """Robot probabilities for both views of a stereo frame.

    ``spec``: the spec string it was built from. ``needs_images``: whether :meth:`segment` reads the
    frame's pixels. Implementations need not be thread-safe (one stage thread uses one segmenter).
    """

    spec: str
    needs_images: bool

    def output_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        """``(width, height)`` of the probabilities for images of ``image_size`` ``(width, height)``."""
        ...

    def segment(self, frame: StereoFrame) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)`` probabilities, each ``(h, w)`` uint8 (255 = robot) at :meth:`output_size`."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable record for ``meta.json``: spec, back end, model path and sha256, settings."""
        ...

    def close(self) -> None: ...


class PendingSegmentation(Protocol):
    """A segmentation under way (what :meth:`AsyncSegmenter.submit` returns)."""

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)``, once the segmentation is done (waits for it)."""
        ...


@runtime_checkable
class AsyncSegmenter(Segmenter, Protocol):
    """A segmenter that can start a frame and return before it is done (:meth:`submit`), so that the tracking
    pipeline segments frame N+1 while it optimises frame N (:mod:`tracking.pipeline`'s ``cuda-streams`` mode).
    ``asynchronous``: whether :meth:`submit` really returns at once (TorchScript on CUDA) rather than computing
    the result first (on CPU)."""

    asynchronous: bool

    def submit(self, frame: StereoFrame) -> PendingSegmentation:
        """Start segmenting ``frame``; the result's ``.result()`` gives ``(left, right)`` as :meth:`segment` does."""
        ...


def is_asynchronous(segmenter: Segmenter) -> bool:
    """Whether ``segmenter`` is an :class:`AsyncSegmenter` whose :meth:`~AsyncSegmenter.submit` returns at once."""
    return isinstance(segmenter, AsyncSegmenter) and bool(segmenter.asynchronous)


SegmenterFactory = Callable[..., Segmenter]
"""``factory(argument: str | None, spec: str, **options) -> Segmenter``; raises :class:`SegmentError`."""

_REGISTRY: dict[str, tuple[SegmenterFactory, str]] = {}


def register_segmenter(scheme: str, factory: SegmenterFactory, summary: str, *, replace: bool = False) -> None:
    """Make ``factory`` available under spec scheme ``scheme`` (``summary``: one line for ``--help``)."""
    if scheme in _REGISTRY and not replace:
        raise SegmentError(f"segmenter {scheme!r} is already registered")
    _REGISTRY[scheme] = (factory, summary)


def available_segmenters() -> dict[str, str]:
    """Registered schemes and their one-line summaries."""
    _load_builtins()
    return {name: summary for name, (_, summary) in sorted(_REGISTRY.items())}


def parse_spec(spec: str) -> tuple[str, str | None]:
    """``"torchscript:model.pt"`` -> ``("torchscript", "model.pt")``; ``"color"`` -> ``("color", None)``."""
    if not isinstance(spec, str) or not spec.strip():
        raise SegmentError("empty segmenter spec; use e.g. color, masks:DIR, torchscript:PATH, onnx:PATH")
    scheme, sep, arg = spec.partition(":")
    return scheme.strip().lower(), (arg if sep else None)


def make_segmenter(spec: str, **options: Any) -> Segmenter:
    """Build the segmenter of ``spec`` with back-end ``options`` (see :func:`available_segmenters`)."""
    _load_builtins()
    scheme, arg = parse_spec(spec)
    entry = _REGISTRY.get(scheme)
    if entry is None:
        known = ", ".join(sorted(_REGISTRY))
        raise SegmentError(f"unknown segmenter {scheme!r}; available: {known}")
    return entry[0](arg, spec, **options)


def parse_options(pairs: tuple[str, ...] | list[str]) -> dict[str, str]:
    """``["size=576x960", "fp16=0"]`` -> ``{"size": "576x960", "fp16": "0"}`` (values stay strings)."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise SegmentError(f"segmenter option {pair!r} is not KEY=VALUE")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


def unknown_options(backend: str, options: dict[str, Any], known: tuple[str, ...] = ()) -> None:
    """Raise for options a back end does not take."""
    extra = sorted(set(options) - set(known))
    if extra:
        takes = f"; it takes {', '.join(known)}" if known else "; it takes none"
        raise SegmentError(f"segmenter {backend} has no option(s) {', '.join(extra)}{takes}")


def as_bool(value: Any, name: str) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise SegmentError(f"segmenter option {name}={value!r} is not a boolean (use 1/0, true/false)")


def as_float(value: Any, name: str, lo: float = -np.inf, hi: float = np.inf) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as err:
        raise SegmentError(f"segmenter option {name}={value!r} is not a number") from err
    if not lo <= out <= hi:
        raise SegmentError(f"segmenter option {name}={value!r} must lie in [{lo:g}, {hi:g}]")
    return out


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file (models are hashed whole into ``meta.json``)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def index_frame(frame_index: int, stamp_ns: int = 0) -> StereoFrame:
    """A frame without pixels, for segmenters with ``needs_images = False``."""
    empty = np.zeros((0, 0, 3), dtype=np.uint8)
    return StereoFrame(int(frame_index), int(stamp_ns), empty, empty)


def to_uint8(prob: np.ndarray) -> np.ndarray:
    """Probabilities in [0, 1] (any float dtype) -> uint8 0..255, rounded to nearest."""
    return cast(np.ndarray, np.clip(np.rint(np.asarray(prob, dtype=np.float32) * 255.0), 0, 255).astype(np.uint8))


_BUILTINS_LOADED = False


def _load_builtins() -> None:
    """Register rtd's own back ends (deferred so that importing this module stays light)."""
    global _BUILTINS_LOADED
    if _BUILTINS_LOADED:
        return
    _BUILTINS_LOADED = True
    from tracking.segment import color, network, precomputed

    for module in (color, precomputed, network):
        module.register()
