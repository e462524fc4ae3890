"""Format versions of the JSON sidecars: a newer major version is refused with a clear message."""

from __future__ import annotations

import json

import pytest

from robotrack_data.errors import RtdError
from robotrack_data.formats import SEQUENCE_FORMAT_VERSION, check_format_version, major_version
from robotrack_data.sequence import Sequence, SequenceError
from tracking.errors import TrackError
from tracking.run import read_edge_bias
from tracking.segment.errors import SegmentError
from tracking.segment.export import read_model_json


def test_major_versions_and_the_check():
    assert [major_version(v) for v in ("1.2.0", "2", 3, "x", None, True)] == [1, 2, 3, None, None, None]
    check_format_version({}, "1.0.0", "f", RtdError)  # before versioning: read as version 1
    check_format_version({"format_version": "1.9.3"}, "1.0.0", "f", RtdError)  # a newer minor version is read
    check_format_version({"format_version": "0.4.0"}, "1.0.0", "f", RtdError)
    with pytest.raises(RtdError, match=r"f: format version 2.0.0 is newer than this rtd reads \(version 1\)"):
        check_format_version({"format_version": "2.0.0"}, "1.0.0", "f", RtdError)
    with pytest.raises(RtdError, match="is not a version"):
        check_format_version({"format_version": "latest"}, 1, "f", RtdError)


def _sequence_folder(path, version):
    (path / "video").mkdir(parents=True)
    for name in ("frames.parquet", "calibration.parquet", "video/left.mp4", "video/right.mp4"):
        (path / name).write_bytes(b"")
    (path / "meta.json").write_text(json.dumps({"format": "rtd-sequence", "format_version": version}))
    return path


def test_a_sequence_of_a_newer_major_version_is_refused(tmp_path):
    seq = _sequence_folder(tmp_path / "new", "2.0.0")
    with pytest.raises(SequenceError, match=r"format version 2\.0\.0 is newer than this rtd reads"):
        Sequence.open(seq)
    current = _sequence_folder(tmp_path / "current", SEQUENCE_FORMAT_VERSION)
    assert Sequence.open(current).meta["format_version"] == SEQUENCE_FORMAT_VERSION


def test_a_calibration_and_a_model_json_of_a_newer_major_version_are_refused(tmp_path):
    calib = tmp_path / "calib.json"
    doc = {
        "format": "rtd-calibration",
        "format_version": 2,
        "edge_bias_px": 0.3,
        "edge_bias": {"resolution": [960, 540]},
    }
    calib.write_text(json.dumps(doc))
    with pytest.raises(TrackError, match="newer than this rtd reads"):
        read_edge_bias(calib)
    calib.write_text(json.dumps({**doc, "format_version": 1}))
    assert read_edge_bias(calib) == (0.3, 960)
    model = tmp_path / "model.pt"
    model.write_bytes(b"")
    (tmp_path / "model.json").write_text(json.dumps({"format": "rtd-segmenter", "format_version": "2.0.0"}))
    with pytest.raises(SegmentError, match="newer than this rtd reads"):
        read_model_json(model)
