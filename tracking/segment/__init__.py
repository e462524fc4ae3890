"""Segmentation back ends behind one protocol: robot probabilities for both views of a stereo frame.

Specs (:func:`make_segmenter`): ``color`` (classical baseline for rtd's synthetic robot), ``masks:DIR``
(precomputed PNG folders or mask videos), ``torchscript:PATH`` and ``onnx:PATH`` (networks in the roboreg
real-time convention: a (2, 3, H, W) left+right batch in, logits out). :func:`segment_sequence` writes a
sequence's ``masks/{left,right}.mp4`` + ``meta.json`` (``rtd segment``).
"""

from tracking.segment.base import (
    Segmenter,
    available_segmenters,
    index_frame,
    make_segmenter,
    parse_options,
    parse_spec,
    register_segmenter,
)
from tracking.segment.errors import SegmentError
from tracking.segment.write import SegmentRunResult, segment_sequence, sequence_frames

__all__ = [
    "SegmentError",
    "SegmentRunResult",
    "Segmenter",
    "available_segmenters",
    "index_frame",
    "make_segmenter",
    "parse_options",
    "parse_spec",
    "register_segmenter",
    "segment_sequence",
    "sequence_frames",
]
