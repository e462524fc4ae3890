"""Batching for :mod:`robotrack_data.torch`: :class:`SpanBatchSampler` (each DataLoader worker decodes its own
contiguous span) and :func:`collate` (stacks what has one shape, lists what differs)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping, Sized
from collections.abc import Sequence as SequenceT
from typing import Any

import torch
from torch.utils.data import Sampler, default_collate

from robotrack_data.torch.errors import DatasetError

__all__ = ["SpanBatchSampler", "collate"]


class SpanBatchSampler(Sampler[list[int]]):
    """Batches of consecutive indices for reading every frame once with ``workers`` DataLoader workers, each
    worker decoding only its own frames.

    A DataLoader hands batch k to worker ``k % workers``. Read in order, each worker would then decode forward
    through the other workers' frames too (they lie between its batches, within a keyframe interval); this
    sampler cuts ``0..n-1`` into ``workers`` contiguous spans and interleaves their batches so that worker w
    reads span w from start to end. Every index comes exactly once; batches come span by span, interleaved
    (samples carry ``frame_index`` and ``sequence``). Pass it as ``batch_sampler=`` with ``num_workers=workers``.
    """

    def __init__(self, n: int | Sized, batch_size: int, workers: int) -> None:
        n = n if isinstance(n, int) else len(n)
        for name, value, least in (("n", n, 0), ("batch_size", batch_size, 1), ("workers", workers, 1)):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise DatasetError(f"{name} must be an int >= {least}, got {value!r}")
        self.n, self.batch_size, self.workers = n, batch_size, workers

    def _spans(self) -> list[list[list[int]]]:
        bounds = [self.n * w // self.workers for w in range(self.workers + 1)]
        return [
            [list(range(b, min(b + self.batch_size, stop))) for b in range(start, stop, self.batch_size)]
            for start, stop in itertools.pairwise(bounds)
        ]

    def __iter__(self) -> Iterator[list[int]]:
        spans = self._spans()
        for k in range(max((len(s) for s in spans), default=0)):
            for span in spans:
                if k < len(span):
                    yield span[k]

    def __len__(self) -> int:
        return sum(len(s) for s in self._spans())


def collate(samples: SequenceT[Mapping[str, Any]]) -> dict[str, Any]:
    """A batch of samples: each key's tensors stacked along a new first dimension where their shapes agree
    (torch's ``default_collate``, which a DataLoader worker stacks into shared memory), a list where they differ
    (images of sequences of different sizes, distortion vectors of different lengths); anything else as a list.
    Every sample must have the same keys."""
    if not samples:
        raise DatasetError("collate needs at least one sample")
    keys = list(samples[0])
    for sample in samples[1:]:
        if list(sample) != keys:
            raise DatasetError(f"samples with different keys: {sorted(keys)} and {sorted(sample)}")
    batch: dict[str, Any] = {}
    for key in keys:
        values = [sample[key] for sample in samples]
        if all(isinstance(v, torch.Tensor) for v in values) and all(
            v.shape == values[0].shape and v.dtype == values[0].dtype for v in values
        ):
            batch[key] = default_collate(values)
        else:
            batch[key] = values
    return batch
