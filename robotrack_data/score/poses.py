"""Tracks: ``tracks/<run>/poses.parquet`` (``schemas/poses.json``) + ``meta.json``, imports and exports.

A track holds one ``T_cam_base`` (left camera optical frame <- robot base link) for every frame of its
sequence, indexed by the sequence's own ``frame_index`` (also for a run made playing the sequence
backwards: ``meta.json`` then says ``"reverse": true``).

Import formats (:func:`import_poses`):

* ``foundationpose`` — a folder of per-frame text files, one 4x4 object-in-camera pose each (16
  whitespace- or comma-separated numbers, row-major; ``#`` comments allowed). The object is the robot base,
  so each file is ``T_cam_base``. A file's stem must be the frame index in decimal, zero padding allowed
  (``000123.txt``, ``123.txt``); other ``.txt`` names are refused. Every frame of the sequence needs a
  file, and no file may name a frame the sequence lacks.
* ``tum`` — lines ``timestamp tx ty tz qx qy qz qw`` (seconds; ``#`` comments), the pose of the robot base
  in the left camera frame, i.e. ``T_cam_base`` with translation (tx, ty, tz) and quaternion (x, y, z, w).
  Each frame takes the line with the nearest stamp, which must lie within ``tolerance_ns``.
* ``roboreg`` — one 4x4 matrix (``.npy``, or ``.csv``/``.txt`` with 4 rows of 4 numbers) applied to every
  frame (a static registration). It is read as ``T_cam_base`` (the robot base in the camera frame: roboreg
  registers the robot mesh onto the camera's observation); pass ``invert=True`` (``--invert``) when the file
  holds ``T_base_cam``.

Matrices are checked to be rigid (orthonormal rotation block with det +1 and a ``[0, 0, 0, 1]`` bottom row,
within ``RIGID_ATOL`` to tolerate files written with six decimals) and then projected exactly onto SE(3).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa

from robotrack_data.atomic import atomic_dir
from robotrack_data.geometry import check_transform, matrix_to_quat, quat_to_matrix
from robotrack_data.score.exceptions import ScoreError
from robotrack_data.score.track_meta import TrackMeta
from robotrack_data.sidecars import read_sidecar, write_sidecar
from robotrack_data.tables import build_table, column_matrices, read_table, write_table

FORMATS = ("foundationpose", "tum", "roboreg")
RIGID_ATOL = 1e-4
DIAGNOSTICS = (
    "loss",
    "iou_left",
    "iou_right",
    "regime",
    "lr",
    "iterations",
    "ms",
    "decode_ms",
    "segment_ms",
    "latency_ms",
    "quality",
    "start",
    "edge_bias_px",
    "contour_steps",
    "start_held",
    "fused_from",
)
_INDEX_RE = re.compile(r"^\d+$")


@dataclass(frozen=True)
class Track:
    """A track read back: poses table columns as arrays and its meta.json."""

    frame_index: np.ndarray
    stamp_ns: np.ndarray
    T_cam_base: np.ndarray
    meta: TrackMeta
    table: pa.Table

    @property
    def reverse(self) -> bool:
        return bool(self.meta.get("reverse", False))

    def by_frame(self, n: int, where: str = "poses.parquet") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The track spread over a sequence's ``n`` frames: ``T_cam_base`` ``(n, 4, 4)`` (NaN where the track
        has no row or no finite pose), ``valid`` ``(n,)`` (a finite pose) and ``quality`` ``(n,)`` int64, the
        frame's flag as an index into :data:`robotrack_data.score.summary.QUALITY_FLAGS` (-1: none, as for
        imports). Raises :class:`robotrack_data.sequence.SequenceError` for frame indices outside ``0..n-1``."""
        from robotrack_data.score.summary import QUALITY_FLAGS
        from robotrack_data.sequence import spread_by_frame

        T, has = spread_by_frame(self.frame_index, n, self.T_cam_base, np.nan, where)
        valid = has & np.isfinite(T).all(axis=(1, 2))
        T[~valid] = np.nan
        flags = self.table.column("quality").to_pylist()
        codes = np.array([QUALITY_FLAGS.index(f) if f in QUALITY_FLAGS else -1 for f in flags], dtype=np.int64)
        quality, _ = spread_by_frame(self.frame_index, n, codes, -1, where)
        return T, valid, quality


def rigid(T: Any, name: str) -> np.ndarray:
    """``T`` (..., 4, 4) checked rigid within :data:`RIGID_ATOL` and projected onto SE(3) (SVD)."""
    arr = check_transform(T, name, atol=RIGID_ATOL, error=ScoreError)
    U, _, Vt = np.linalg.svd(arr[..., :3, :3])
    out = arr.copy()
    out[..., :3, :3] = U @ Vt
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def poses_table(
    frame_index: Any, stamp_ns: Any, T_cam_base: Any, diagnostics: dict[str, Any] | None = None
) -> pa.Table:
    """A validated poses table; missing diagnostics columns are null."""
    frame_index = np.asarray(frame_index, dtype=np.int64)
    n = len(frame_index)
    cols: dict[str, Any] = {
        "frame_index": frame_index,
        "stamp_ns": np.asarray(stamp_ns, dtype=np.int64),
        "T_cam_base": np.asarray(T_cam_base, dtype=np.float64).reshape(n, 16),
    }
    diagnostics = diagnostics or {}
    unknown = set(diagnostics) - set(DIAGNOSTICS)
    if unknown:
        raise ScoreError(f"unknown tracker diagnostics {sorted(unknown)} (known: {', '.join(DIAGNOSTICS)})")
    for name in DIAGNOSTICS:
        cols[name] = diagnostics.get(name, [None] * n)
    return build_table("poses", cols)


def write_track(
    track_dir: str | os.PathLike[str], table: pa.Table, meta: Mapping[str, Any], *, force: bool = False
) -> Path:
    """Write ``track_dir/poses.parquet`` and ``meta.json`` (``schemas/sidecars/track.json``) atomically as one
    folder."""
    if "reverse" not in meta:
        raise ScoreError("track meta needs 'reverse' (bool)")
    final = Path(track_dir)
    with atomic_dir(final, force=force) as tmp:
        write_table(tmp / "poses.parquet", "poses", table)
        write_sidecar(tmp / "meta.json", meta, "track", allow_nan=True)
    return final


def read_track(track_dir: str | os.PathLike[str]) -> Track:
    """A track folder (``poses.parquet`` + ``meta.json``)."""
    track_dir = Path(track_dir)
    if not (track_dir / "poses.parquet").is_file():
        raise ScoreError(f"{track_dir}: no poses.parquet (no such track)")
    table = read_table(track_dir / "poses.parquet", "poses")
    meta: TrackMeta = {}
    if (track_dir / "meta.json").is_file():
        meta = cast(TrackMeta, read_sidecar(track_dir / "meta.json", "track", error=ScoreError))
    return Track(
        frame_index=table.column("frame_index").to_numpy(),
        stamp_ns=table.column("stamp_ns").to_numpy(),
        T_cam_base=column_matrices(table, "T_cam_base"),
        meta=meta,
        table=table,
    )


# ------------------------------------------------------------------------------------------------
# readers of foreign formats -> T_cam_base (N, 4, 4) for the sequence's frames


def _numbers(text: str, where: str) -> np.ndarray:
    lines = [line.split("#", 1)[0] for line in text.splitlines()]
    tokens = " ".join(lines).replace(",", " ").split()
    try:
        return np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError as err:
        raise ScoreError(f"{where}: not a list of numbers ({err})") from err


def read_foundationpose(src: Path, frame_index: np.ndarray) -> np.ndarray:
    """``T_cam_base`` per frame from a folder of ``<frame>.txt`` 4x4 poses (see the module docstring)."""
    if not src.is_dir():
        raise ScoreError(f"{src}: FoundationPose poses are a folder of per-frame .txt files")
    files: dict[int, Path] = {}
    for path in sorted(src.glob("*.txt")):
        if not _INDEX_RE.match(path.stem):
            raise ScoreError(f"{path}: FoundationPose files must be named by frame index (e.g. 000123.txt)")
        index = int(path.stem)
        if index in files:
            raise ScoreError(f"{path}: frame {index} also in {files[index].name}")
        files[index] = path
    if not files:
        raise ScoreError(f"{src}: no .txt pose files")
    wanted = {int(i) for i in frame_index}
    missing = sorted(wanted - set(files))
    if missing:
        raise ScoreError(f"{src}: no pose for {len(missing)} frames of the sequence (first: {missing[:5]})")
    extra = sorted(set(files) - wanted)
    if extra:
        raise ScoreError(f"{src}: poses for {len(extra)} frames the sequence lacks (first: {extra[:5]})")
    out = np.empty((len(frame_index), 4, 4))
    for k, i in enumerate(frame_index):
        path = files[int(i)]
        values = _numbers(path.read_text(), str(path))
        if values.size != 16:
            raise ScoreError(f"{path}: expected a 4x4 matrix (16 numbers), got {values.size}")
        out[k] = values.reshape(4, 4)
    return rigid(out, f"{src}: T_cam_base")


def _parse_stamp_ns(token: str, where: str) -> int:
    """Seconds as text -> integer ns, exact for plain decimals (``1700000000.123456789``)."""
    match = re.fullmatch(r"([+-]?)(\d*)(?:\.(\d*))?", token)
    if match and (match[2] or match[3]):
        sign = -1 if match[1] == "-" else 1
        frac = (match[3] or "")[:9].ljust(9, "0")
        return sign * (int(match[2] or 0) * 1_000_000_000 + int(frac))
    try:
        return round(float(token) * 1e9)
    except (ValueError, OverflowError) as err:
        raise ScoreError(f"{where}: bad timestamp {token!r}") from err


def read_tum_file(src: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps_ns (M,), T_cam_base (M, 4, 4))`` from a TUM trajectory file."""
    if not src.is_file():
        raise ScoreError(f"{src}: no such TUM file")
    stamps: list[int] = []
    rows: list[list[float]] = []
    for n, line in enumerate(src.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.replace(",", " ").split()
        if len(tokens) != 8:
            raise ScoreError(f"{src}:{n}: expected 'timestamp tx ty tz qx qy qz qw', got {len(tokens)} fields")
        stamps.append(_parse_stamp_ns(tokens[0], f"{src}:{n}"))
        try:
            rows.append([float(t) for t in tokens[1:]])
        except ValueError as err:
            raise ScoreError(f"{src}:{n}: not numbers ({err})") from err
    if not rows:
        raise ScoreError(f"{src}: no poses")
    values = np.array(rows)
    if not np.all(np.isfinite(values)):
        raise ScoreError(f"{src}: non-finite values")
    norms = np.linalg.norm(values[:, 3:], axis=1)
    if np.any(norms < 1e-9):
        raise ScoreError(f"{src}:{int(np.argmin(norms))}: zero quaternion")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = quat_to_matrix(values[:, 3:])
    T[:, :3, 3] = values[:, :3]
    return np.array(stamps, dtype=np.int64), T


def match_stamps(src_ns: np.ndarray, frame_ns: np.ndarray, tolerance_ns: int, where: str) -> np.ndarray:
    """Index into ``src_ns`` of the nearest stamp for every frame; frames without one within tolerance fail."""
    order = np.argsort(src_ns, kind="stable")
    sorted_ns = src_ns[order]
    pos = np.clip(np.searchsorted(sorted_ns, frame_ns), 1, len(sorted_ns) - 1) if len(sorted_ns) > 1 else None
    if pos is None:
        best = np.zeros(len(frame_ns), dtype=np.int64)
    else:
        left, right = pos - 1, pos
        best = np.where(np.abs(frame_ns - sorted_ns[left]) <= np.abs(sorted_ns[right] - frame_ns), left, right).astype(
            np.int64
        )
    dt = np.abs(sorted_ns[best] - frame_ns)
    bad = np.flatnonzero(dt > tolerance_ns)
    if bad.size:
        raise ScoreError(
            f"{where}: {bad.size} frames have no pose within {tolerance_ns / 1e6:g} ms "
            f"(first: frame {int(bad[0])}, nearest {dt[bad[0]] / 1e6:.3f} ms away)"
        )
    return order[best]


def read_roboreg(src: Path, n_frames: int, *, invert: bool = False) -> np.ndarray:
    """One static 4x4 (``.npy`` or text/CSV) broadcast to ``n_frames`` ``T_cam_base``."""
    if not src.is_file():
        raise ScoreError(f"{src}: no such roboreg file")
    if src.suffix == ".npy":
        try:
            T = np.load(src, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise ScoreError(f"{src}: not a readable .npy ({err})") from err
        T = np.asarray(T, dtype=np.float64)
    else:
        T = _numbers(src.read_text(), str(src))
    if T.size != 16 or (T.ndim > 1 and T.shape != (4, 4)):
        raise ScoreError(f"{src}: expected one 4x4 matrix, got shape {T.shape}")
    T = rigid(T.reshape(4, 4), f"{src}: HT")
    if invert:
        T = np.linalg.inv(T)
        T = rigid(T, f"{src}: HT^-1")
    return np.broadcast_to(T, (n_frames, 4, 4)).copy()


def import_poses(
    fmt: str,
    src: str | os.PathLike[str],
    frame_index: np.ndarray,
    stamps_ns: np.ndarray,
    *,
    invert: bool = False,
    tolerance_ns: int = 5_000_000,
) -> np.ndarray:
    """``T_cam_base`` (N, 4, 4) for the sequence's frames from a file/folder in ``fmt`` (:data:`FORMATS`)."""
    src = Path(src)
    if fmt not in FORMATS:
        raise ScoreError(f"unknown pose format {fmt!r} (known: {', '.join(FORMATS)})")
    if invert and fmt != "roboreg":
        raise ScoreError("`invert=True` applies to `fmt=roboreg` only", param=("invert", "fmt"))
    if fmt == "foundationpose":
        return read_foundationpose(src, frame_index)
    if fmt == "tum":
        src_ns, T = read_tum_file(src)
        T = rigid(T, f"{src}: T_cam_base")
        return T[match_stamps(src_ns, np.asarray(stamps_ns, dtype=np.int64), tolerance_ns, str(src))]
    return read_roboreg(src, len(frame_index), invert=invert)


def format_stamp(ns: int) -> str:
    """Integer ns -> exact decimal seconds (``1700000000.123456789``)."""
    sign = "-" if ns < 0 else ""
    ns = abs(int(ns))
    return f"{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def tum_text(stamps_ns: np.ndarray, T_cam_base: np.ndarray) -> str:
    """TUM trajectory text (``timestamp tx ty tz qx qy qz qw``, full float precision) for evo."""
    q = matrix_to_quat(T_cam_base[:, :3, :3])
    lines = ["# timestamp tx ty tz qx qy qz qw  (T_cam_base: robot base in the left camera optical frame)"]
    for ns, T, qi in zip(stamps_ns, T_cam_base, q, strict=True):
        values = " ".join(f"{v:.17g}" for v in (*T[:3, 3], *qi))
        lines.append(f"{format_stamp(int(ns))} {values}")
    return "\n".join(lines) + "\n"
