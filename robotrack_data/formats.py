"""Format versions of rtd's JSON sidecars (a sequence's ``meta.json``, a calibration, a model's ``model.json``,
a track's ``meta.json``, ...); their schemas are ``schemas/sidecars/*.json`` (:mod:`robotrack_data.sidecars`).

A writer records ``format_version`` (``"MAJOR.MINOR.PATCH"``, or an integer major); a reader accepts its own
major version and older ones, and refuses a newer major version with a message that says so, rather than
misreading a file whose layout it does not know. A file without ``format_version`` predates versioning and is
read as version 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from robotrack_data.errors import RtdError

__all__ = [
    "CALIBRATION_FORMAT",
    "CALIBRATION_FORMAT_VERSION",
    "EE_TAG_FORMAT",
    "EE_TAG_FORMAT_VERSION",
    "LOCK_VERSION",
    "MODEL_FORMAT_VERSION",
    "OVERLAY_FORMAT",
    "OVERLAY_FORMAT_VERSION",
    "REFERENCE_SUMMARY_FORMAT_VERSION",
    "SCORE_SUMMARY_FORMAT_VERSION",
    "SEQUENCE_FORMAT",
    "SEQUENCE_FORMAT_VERSION",
    "TRACK_FORMAT",
    "TRACK_FORMAT_VERSION",
    "check_format_version",
    "major_version",
]

#: a sequence folder (its meta.json and tables), written by rtd ingest, read by Sequence.open
SEQUENCE_FORMAT = "rtd-sequence"
SEQUENCE_FORMAT_VERSION = "1.1.0"
#: an rtd calibrate JSON, read by rtd track (--init, its edge bias) and rtd reference
CALIBRATION_FORMAT = "rtd-calibration"
CALIBRATION_FORMAT_VERSION = 1
#: a model.json of rtd train-segmenter, read by the torchscript: / onnx: segmenters
MODEL_FORMAT_VERSION = "1.0.0"
#: a track's meta.json (tracks/<run>/), read by rtd score, fuse, report and export
TRACK_FORMAT = "rtd-track"
TRACK_FORMAT_VERSION = "1.0.0"
#: an rtd ee-tag JSON (T_ee_tag), read by rtd score --ee-tag and --tag-plate
EE_TAG_FORMAT = "rtd-ee-tag"
EE_TAG_FORMAT_VERSION = 1
#: a track's overlay.json (rtd overlay), read to know whether the overlay is current
OVERLAY_FORMAT = "rtd-overlay"
OVERLAY_FORMAT_VERSION = "1.0.0"
#: a sequence's reference_summary.json (rtd reference), read by the overlay and rtd release
REFERENCE_SUMMARY_FORMAT_VERSION = "1.0.0"
#: a run's scores/<run>/summary.json (rtd score), read by the dataset tables, rtd report and rtd release
SCORE_SUMMARY_FORMAT_VERSION = "1.0.0"
#: DATASET/rtd.lock (rtd run): its version is the integer under "rtd_lock"
LOCK_VERSION = 1


def major_version(version: object) -> int | None:
    """The major version of ``version`` (``"1.2.0"``, ``"1"``, ``1``), or None if it is not one."""
    if isinstance(version, bool):
        return None
    if isinstance(version, int):
        return version
    if isinstance(version, str):
        head = version.strip().split(".", 1)[0]
        if head.isdigit():
            return int(head)
    return None


def check_format_version(
    doc: Mapping[str, Any], supported: str | int, what: str, error: type[RtdError], *, key: str = "format_version"
) -> None:
    """Raise ``error`` when ``doc``'s ``format_version`` (or ``key``) is not a version, or a newer major one than
    ``supported`` (what this rtd writes); ``what`` names the file in the message."""
    found = doc.get(key)
    if found is None:
        return
    have, want = major_version(found), major_version(supported)
    assert want is not None, supported
    if have is None:
        raise error(f"{what}: format_version {found!r} is not a version")
    if have > want:
        raise error(
            f"{what}: format version {found} is newer than this rtd reads (version {want}); "
            "it was written by a newer rtd: upgrade rtd to read it"
        )
