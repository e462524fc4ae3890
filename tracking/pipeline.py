"""Decode -> segment -> optimise, sequentially or overlapped across consecutive frames.

The optimiser is stateful (each frame starts from the previous frame's pose), so it runs frames strictly
in order in the calling thread; what can overlap is the work on *later* frames:

* ``sequential``: per frame decode, segment, optimise — ``t_seq = t_dec + t_seg + t_opt``.
* ``threads`` (CPU): a decode thread and a segment thread feed the optimiser through bounded queues
  (``depth`` frames each, so memory stays bounded and a slow optimiser throttles the others); with
  ``decode_thread=False`` the segment thread decodes too (two compute threads for two cores: a third one
  would take time slices from the optimiser). torch, numba's
  rasteriser entry points, OpenCV and PyAV release the GIL in their kernels, so the stages run in parallel;
  per frame ``t ≈ max(t_dec, t_seg, t_opt)`` when the cores allow it. The intra-op thread pools of torch
  and OpenCV are process-wide (``torch.set_num_threads`` / ``cv2.setNumThreads`` are not per thread), so
  a pipelined run sets them once to the per-stage share of the budget (:func:`thread_plan`) and restores
  them afterwards.
* ``cuda-streams``: for a segmenter with ``asynchronous = True`` (TorchScript on CUDA): frame N+1's
  segmentation is launched on the other of two CUDA streams as soon as frame N's is done, and frame N is
  optimised while it runs; an event per stream tells when a segmentation is complete (the paper's
  ``stream_current`` / ``stream_next`` ping-pong). Decoding stays in its own thread. Written, not run here
  (no GPU on rtd's machines).

Each stage's time is measured on its own thread, per frame (:class:`FrameTiming`); ``latency_ms`` runs from
the start of the frame's decode to the end of its optimisation.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal, cast

from robotrack_data.frames import StereoFrame
from tracking.errors import TrackConfigError

Mode = Literal["sequential", "threads", "cuda-streams"]
Segs = Any
_END = object()
_POLL_S = 0.05


@dataclass(frozen=True)
class FrameTiming:
    """Milliseconds spent on one frame by each stage (measured on the stage's own thread)."""

    decode_ms: float
    segment_ms: float
    optimise_ms: float
    latency_ms: float


#: ``on_frame(frame, result, timing)`` of :func:`run_pipeline`
_Emit = Callable[[StereoFrame, Any, FrameTiming], None]


@dataclass(frozen=True)
class _Failed:
    error: BaseException


def stage_threads(budget: int, *, light_segmenter: bool) -> int:
    """Intra-op threads of torch / OpenCV during a pipelined run with ``budget`` threads in all.

    Two compute stages (segment, optimise) share the budget evenly; a segmenter that only reads files
    (``light_segmenter``) leaves the whole budget to the optimiser.
    """
    return max(1, budget if light_segmenter else budget // 2)


@dataclass(frozen=True)
class ThreadPlan:
    """How a run spends its CPU thread budget (:func:`thread_plan`)."""

    budget: int
    intra: int  # torch / OpenCV / numba threads while the run lasts
    decode_thread: bool  # pipelined: decoding in a thread of its own (else in the segment thread)


def thread_plan(threads: int | None, *, pipelined: bool, light_segmenter: bool) -> ThreadPlan:
    """The budget ``threads`` (default: torch's intra-op thread count, i.e. the cores) split for a run.

    A sequential run gives every stage the whole budget; a pipelined one the per-stage share
    (:func:`stage_threads`), and decoding a thread of its own only beyond two threads: on two cores, two
    compute threads, so decoding goes where the segmentation runs (a third thread would take time slices
    from the optimiser). Raises ``ValueError`` for a budget below one.
    """
    if threads is None:
        import torch

        threads = torch.get_num_threads()
    if threads < 1:
        raise TrackConfigError(f"`threads` must be at least 1, got {threads}", param="threads")
    intra = stage_threads(threads, light_segmenter=light_segmenter) if pipelined else threads
    return ThreadPlan(threads, intra, pipelined and threads > 2)


@contextmanager
def intra_op_threads(n: int) -> Iterator[None]:
    """Set torch's and OpenCV's (process-wide) intra-op thread counts to ``n`` for the block, and numba's
    (the rasteriser's row bands, for the calling thread): a parallel region whose threads have to wait for a
    core that another stage holds stalls the whole optimiser."""
    import cv2
    import numba
    import torch

    old_torch, old_cv, old_numba = torch.get_num_threads(), cv2.getNumThreads(), numba.get_num_threads()
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]  # numba.config sets its attributes at import time
    try:
        yield
    finally:
        torch.set_num_threads(old_torch)
        cv2.setNumThreads(old_cv)
        numba.set_num_threads(old_numba)


def _put(q: queue.Queue[Any], item: Any, stop: threading.Event) -> bool:
    while not stop.is_set():
        try:
            q.put(item, timeout=_POLL_S)
            return True
        except queue.Full:
            continue
    return False


def _get(q: queue.Queue[Any], stop: threading.Event) -> Any:
    while not stop.is_set():
        try:
            return q.get(timeout=_POLL_S)
        except queue.Empty:
            continue
    return None


def _decoder(frames: Iterator[StereoFrame]) -> Callable[[], Any]:
    """``next`` of ``frames`` as the decode queue gives it: ``(frame, t0, decode_ms)``, then ``_END``."""

    def source() -> Any:
        t0 = time.perf_counter()
        try:
            frame = next(frames)
        except StopIteration:
            return _END
        return frame, t0, 1000 * (time.perf_counter() - t0)

    return source


def _decode_worker(frames: Iterator[StereoFrame], out: queue.Queue[Any], stop: threading.Event) -> None:
    source = _decoder(frames)
    try:
        while not stop.is_set():
            item = source()
            if item is _END:
                break
            if not _put(out, item, stop):
                return
    except BaseException as err:  # handed to the consumer, which re-raises it
        _put(out, _Failed(err), stop)
        return
    _put(out, _END, stop)


def _segment_worker(
    segment: Callable[[StereoFrame], Segs], source: Callable[[], Any], out: queue.Queue[Any], stop: threading.Event
) -> None:
    try:
        while True:
            item = source()
            if item is None:
                return
            if item is _END or isinstance(item, _Failed):
                _put(out, item, stop)
                return
            frame, t0, decode_ms = item
            t1 = time.perf_counter()
            segs = segment(frame)
            if not _put(out, (frame, t0, decode_ms, 1000 * (time.perf_counter() - t1), segs), stop):
                return
    except BaseException as err:
        _put(out, _Failed(err), stop)


def run_pipeline(
    frames: Iterator[StereoFrame],
    segment: Callable[[StereoFrame], Segs],
    optimise: Callable[[StereoFrame, Segs], Any],
    *,
    mode: Mode = "threads",
    depth: int = 2,
    decode_thread: bool = True,
    submit: Callable[[StereoFrame], Any] | None = None,
    finish: Callable[[Any], Segs] | None = None,
    on_frame: Callable[[StereoFrame, Any, FrameTiming], None] | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Run every frame of ``frames`` through ``segment`` then ``optimise`` (in order), calling ``on_frame``.

    ``mode="cuda-streams"`` needs ``submit(frame) -> pending`` (launches the segmentation, returns at once)
    and ``finish(pending) -> segs`` (waits for it) instead of ``segment``. ``decode_thread=False`` (threads
    mode) decodes in the segment thread: two compute threads, for two cores. Exceptions of any stage are
    raised here; the stage threads are stopped and joined before this returns.

    ``stop``: the event the stage threads watch (set when this returns, however it returns; setting it
    earlier ends the run without the frames still in flight). A ``frames`` iterator that waits for frames
    to arrive (a live source) should watch it too, so that the thread it runs in can be joined.
    """
    if depth < 1:
        raise ValueError("queue depth must be at least 1")
    emit = on_frame or (lambda frame, result, timing: None)
    stop = stop if stop is not None else threading.Event()
    if mode == "sequential":
        try:
            _run_sequential(frames, segment, optimise, emit, stop)
        finally:
            stop.set()
            _close(frames)
        return
    if mode not in ("threads", "cuda-streams"):
        raise ValueError(f"unknown pipeline mode {mode!r}")
    if mode == "cuda-streams" and (submit is None or finish is None):
        raise ValueError("cuda-streams needs submit and finish")

    decoded: queue.Queue[Any] = queue.Queue(maxsize=depth)
    workers = []
    if mode == "cuda-streams" or decode_thread:
        workers.append(
            threading.Thread(target=_decode_worker, args=(frames, decoded, stop), name="rtd-decode", daemon=True)
        )
    if mode == "threads":
        segmented: queue.Queue[Any] = queue.Queue(maxsize=depth)
        source = (lambda: _get(decoded, stop)) if decode_thread else _decoder(frames)
        workers.append(
            threading.Thread(
                target=_segment_worker, args=(segment, source, segmented, stop), name="rtd-segment", daemon=True
            )
        )
    for w in workers:
        w.start()
    try:
        if mode == "threads":
            _consume_threads(segmented, optimise, emit, stop)
        else:
            _consume_streams(
                decoded,
                cast(Callable[[StereoFrame], Any], submit),  # cuda-streams: submit and finish not None (checked above)
                cast(Callable[[Any], Segs], finish),
                optimise,
                emit,
                stop,
            )
    finally:
        stop.set()
        for w in workers:
            w.join()
        _close(frames)


def _close(frames: Iterator[StereoFrame]) -> None:
    close = getattr(frames, "close", None)
    if close is not None:
        close()


def _run_sequential(
    frames: Iterator[StereoFrame],
    segment: Callable[[StereoFrame], Segs],
    optimise: Callable[[StereoFrame, Segs], Any],
    emit: _Emit,
    stop: threading.Event,
) -> None:
    while not stop.is_set():
        t0 = time.perf_counter()
        try:
            frame = next(frames)
        except StopIteration:
            return
        t1 = time.perf_counter()
        segs = segment(frame)
        t2 = time.perf_counter()
        result = optimise(frame, segs)
        t3 = time.perf_counter()
        emit(frame, result, FrameTiming(1000 * (t1 - t0), 1000 * (t2 - t1), 1000 * (t3 - t2), 1000 * (t3 - t0)))


def _next_item(q: queue.Queue[Any], stop: threading.Event) -> Any:
    item = _get(q, stop)
    if isinstance(item, _Failed):
        raise item.error
    return item


def _consume_threads(
    segmented: queue.Queue[Any], optimise: Callable[[StereoFrame, Segs], Any], emit: _Emit, stop: threading.Event
) -> None:
    while True:
        item = _next_item(segmented, stop)
        if item is _END or item is None:
            return
        frame, t0, decode_ms, segment_ms, segs = item
        t1 = time.perf_counter()
        result = optimise(frame, segs)
        t2 = time.perf_counter()
        emit(frame, result, FrameTiming(decode_ms, segment_ms, 1000 * (t2 - t1), 1000 * (t2 - t0)))


def _consume_streams(
    decoded: queue.Queue[Any],
    submit: Callable[[StereoFrame], Any],
    finish: Callable[[Any], Segs],
    optimise: Callable[[StereoFrame, Segs], Any],
    emit: _Emit,
    stop: threading.Event,
) -> None:
    """Ping-pong: wait for segmentation N, launch N+1 (other stream), optimise N while N+1 runs."""
    item = _next_item(decoded, stop)
    if item is _END or item is None:
        return
    frame, t0, decode_ms = item
    ts = time.perf_counter()
    pending = submit(frame)
    launch_ms = 1000 * (time.perf_counter() - ts)
    while True:
        tw = time.perf_counter()
        segs = finish(pending)
        segment_ms = launch_ms + 1000 * (time.perf_counter() - tw)  # host time: launch + wait (overlap hidden)
        nxt = _next_item(decoded, stop)
        if nxt is not _END and nxt is not None:
            ts = time.perf_counter()
            pending = submit(nxt[0])  # frame N+1 segments on the other stream while frame N optimises
            next_launch_ms = 1000 * (time.perf_counter() - ts)
        t1 = time.perf_counter()
        result = optimise(frame, segs)
        t2 = time.perf_counter()
        emit(frame, result, FrameTiming(decode_ms, segment_ms, 1000 * (t2 - t1), 1000 * (t2 - t0)))
        if nxt is _END or nxt is None:
            return
        frame, t0, decode_ms = nxt
        launch_ms = next_launch_ms
