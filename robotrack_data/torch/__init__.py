"""PyTorch datasets of rtd sequences: :class:`SequenceDataset`, :class:`DatasetOfSequences`, :func:`collate`.

A sample is one stereo frame as a dict of tensors; what it holds is chosen when the dataset is made:

=====================  ===================  ==========================================================================
key                    dtype, shape         what
=====================  ===================  ==========================================================================
``frame_index``        int64 ``()``         the frame's index in its sequence (``frames.parquet``)
``stamp_ns``           int64 ``()``         the left image's header stamp, ns
``left``, ``right``    uint8 ``(3, H, W)``  the views (``views=``), BGR like every rtd image (``channels="rgb"``: RGB)
``mask_left``, …       float32 ``(1,H,W)``  robot probabilities in [0, 1] of each view read (``masks=``), at the
                                            image size (bilinear on the stored 8-bit values, as the tracker reads them)
``joints``             float64 ``(J,)``     joint positions at the frame stamp, rad, in ``dataset.joint_names`` order
``T_cam_base``         float64 ``(4, 4)``   a track's pose (``track=RUN``: ``tracks/RUN/poses.parquet``): left camera
                                            optical frame <- robot base link; NaN where the track has no row
``T_cam_base_valid``   bool ``()``          the track has a pose for the frame
``T_cam_base_quality`` int64 ``()``         the tracker's flag as an index into :data:`QUALITY` (converged, lagging,
                                            lost); -1 where none (imports)
``T_cam_tag``          float64 ``(4, 4)``   the AprilTag reference (``reference=True``: ``reference.parquet``): left
                                            camera optical frame <- tag frame; NaN where not ``valid``
``T_cam_tag_valid``    bool ``()``          the reference's ``valid`` flag
``K_left``, ``D_left``, float64             with ``calibration=True``: intrinsics (3, 3), distortion (n,) of both
``…``, ``T_right_left``                     views and ``T_right_left`` (4, 4), left optical -> right optical, metres
``sequence``           int64 ``()``         :class:`DatasetOfSequences` only: the index into ``dataset.sequences``
=====================  ===================  ==========================================================================

Missing data is NaN with a ``_valid`` flag, so that torch's default collate and :func:`collate` both stack
it. The calibration is the same for every frame of a sequence: it is ``dataset.calibration`` (a dict of
tensors, same keys) and goes into each sample only on request (sequences of a :class:`DatasetOfSequences`
may come from different rigs).

Frames are read through :class:`robotrack_data.sequence.Sequence`'s videos with the same decoder as
``Sequence.frame(i)`` (pixel for pixel equal). Each process (the main one, each DataLoader worker) opens
its own readers the first time it reads a frame, and keeps them: they are never pickled (a worker started
by fork or spawn opens fresh ones), and a frame at or just after the decoder's position is decoded forward
without a seek (a seek only where a keyframe lies between), so a dataset read in order pays about one seek a
keyframe interval per worker; a random frame costs a seek and up to a keyframe interval (30 frames) of
decoding. With several workers reading in order, :class:`SpanBatchSampler` gives each worker a contiguous span
(otherwise each decodes through the frames of the others). Forked workers never touch the FFmpeg state they
inherit (decoders, PyAV's pixel-format converter), whose threads did not survive the fork: the first dataset a
process makes registers a fork hook that sets PyAV's converter aside and freezes the inherited objects out of the
child's garbage collection (``gc.freeze``; CPython's own advice for forked children).

A training loop (a small segmentation net trained on the left view's masks of every sequence):

    import torch
    from torch.utils.data import DataLoader

    from robotrack_data.torch import DatasetOfSequences, collate

    data = DatasetOfSequences("data", views=("left",), channels="rgb", masks="{sequence}/masks")
    loader = DataLoader(data, batch_size=8, shuffle=True, num_workers=2, collate_fn=collate, persistent_workers=True)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 16, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(16, 1, 1))
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3)
    for epoch in range(10):
        for batch in loader:
            logits = net(batch["left"].float() / 255)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, batch["mask_left"])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()

:class:`LabelDataset` reads the segmentation labels of ``rtd label`` (one view of a kept frame per sample: the
decoded image and its 0/1/255 label), what ``rtd train-segmenter`` trains on.

Importing this module imports torch; ``import robotrack_data`` does not.
"""

from robotrack_data.torch.batching import SpanBatchSampler, collate
from robotrack_data.torch.datasets import CHANNELS, QUALITY, DatasetOfSequences, Sample, SequenceDataset
from robotrack_data.torch.errors import DatasetError, FrameIndexError
from robotrack_data.torch.labels import LabelDataset

__all__ = [
    "CHANNELS",
    "QUALITY",
    "DatasetError",
    "DatasetOfSequences",
    "FrameIndexError",
    "LabelDataset",
    "Sample",
    "SequenceDataset",
    "SpanBatchSampler",
    "collate",
]
