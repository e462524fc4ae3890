"""The first pass of recovery over an MCAP file: every whole record, up to the last one.

Records are read in file order with the parser that follows live recordings
(:mod:`robotrack_data.bags.mcap_records`). A chunk is kept when its content passes every check
(decompression, size, the CRC where the writer stored one, each record inside); otherwise it is skipped and
reading goes on at the next record, which the chunk's length locates. A record that does not parse at all is
skipped the same way, but its length is then suspect: the record after it must parse (with a known opcode),
or reading stops there. Reading also stops where the file ends inside a record (a recorder killed, a copy cut
short). Schemas and channels are taken from the chunks and, where the file still has it, from the summary.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from robotrack_data.bags.mcap_records import (
    DamagedRecordError,
    McapChannels,
    TopRecord,
    TruncatedRecordError,
    chunk_records,
    read_magic,
    top_records,
)
from robotrack_data.bags.recover import FileRecovery, FileScan, Key, Segment, SkippedChunk

__all__ = ["scan_mcap"]

_KNOWN_OPCODES = range(0x01, 0x10)
_RUN_BYTES = 16 << 20  # top-level (unchunked) messages are read back in runs of about this size


def _fits(chunk: Any, top: TopRecord) -> bool:
    """The chunk's own sizes fill its record exactly (no writer pads them): its length is not damaged."""
    return 40 + len(chunk.compression.encode()) + len(chunk.data) == top.end - top.offset - 9


Stats = dict[int, list[int]]  # channel id -> [messages, earliest log time, latest log time]


class _Scan:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.report = FileRecovery(path, "mcap", self.size, bytes_read=0)
        self.channels = McapChannels()
        # (offset, end, per-channel stats) of the whole chunks and of the runs of top-level messages; the
        # first pass keeps only where messages are, not their data
        self.chunks: list[tuple[int, int, Stats]] = []
        self.runs: list[tuple[int, int, Stats]] = []
        self.expected: int | None = None

    def read(self) -> None:
        from mcap.records import Chunk, Footer, Message, Statistics

        suspect: str | None = None  # why the last record's length may be wrong: the next one must parse
        footer = False
        with self.path.open("rb") as fh:
            try:
                if not read_magic(fh):
                    self.report.end_reason = "the file is empty"
                    return
                self.report.bytes_read = 8
                for top in top_records(fh, size=self.size):
                    record = top.record
                    if suspect is not None and (top.damage is not None or top.opcode not in _KNOWN_OPCODES):
                        self.report.end_reason = f"no whole record follows at offset {top.offset} ({suspect})"
                        return
                    suspect = None
                    if top.damage is not None:
                        self._skip(top, top.damage)
                        suspect = top.damage
                    elif isinstance(record, Chunk):
                        try:
                            inner = chunk_records(record, top.offset)
                        except DamagedRecordError as err:
                            self._skip(top, err.reason)
                            suspect = None if _fits(record, top) else err.reason
                        else:
                            self._chunk(top, inner)
                    elif isinstance(record, Message):
                        self._message(top, record)
                    elif isinstance(record, Statistics):
                        self.expected = int(record.message_count)
                    else:
                        footer = footer or isinstance(record, Footer)
                        self.channels.add(record)
                    self.report.bytes_read = top.end
            except (TruncatedRecordError, DamagedRecordError) as err:
                lost = f"no whole record follows at offset {err.offset} ({suspect})" if suspect else None
                self.report.end_reason = lost or err.reason
                return
        if footer:
            self.report.bytes_read = (self.report.bytes_read or 0) + 8  # and the closing magic after it
        else:
            self.report.end_reason = "the file ends without a footer (the recording was not closed)"

    def _skip(self, top: TopRecord, reason: str) -> None:
        self.report.chunks_skipped.append(SkippedChunk(top.offset, top.end - top.offset, reason))

    def _chunk(self, top: TopRecord, inner: list[Any]) -> None:
        from mcap.records import Message

        self.report.chunks_read += 1
        stats: Stats = {}
        for record in inner:
            if isinstance(record, Message):
                _add(stats, record)
            else:
                self.channels.add(record)
        if stats:
            self.chunks.append((top.offset, top.end, stats))

    def _message(self, top: TopRecord, message: Any) -> None:
        if self.runs and self.runs[-1][1] == top.offset and top.end - self.runs[-1][0] <= _RUN_BYTES:
            start, _, stats = self.runs[-1]
            self.runs[-1] = (start, top.end, stats)
        else:
            stats = {}
            self.runs.append((top.offset, top.end, stats))
        _add(stats, message)


def _add(stats: Stats, message: Any) -> None:
    entry = stats.setdefault(message.channel_id, [0, int(message.log_time), int(message.log_time)])
    entry[0] += 1
    entry[1] = min(entry[1], int(message.log_time))
    entry[2] = max(entry[2], int(message.log_time))


def scan_mcap(path: Path) -> FileScan:
    """Read ``path`` once, keeping the spans of its whole chunks and messages (see the module docstring)."""
    state = _Scan(Path(path))
    state.read()
    report = state.report
    report.messages_expected = state.expected
    scan = FileScan(report)
    keys = {channel_id: state.channels.topic_type(channel_id) for channel_id in state.channels.channels}
    scan.definitions = [
        (s.name, s.encoding, bytes(s.data).decode("utf-8", "replace")) for s in state.channels.schemas.values()
    ]
    fh = path.open("rb")
    scan.close = fh.close
    for spans, chunked in ((state.chunks, True), (state.runs, False)):
        for offset, end, stats in spans:
            starts = []
            for channel_id, (n, earliest, latest) in stats.items():
                key = keys.get(channel_id)
                if key is None:
                    report.messages_unknown_channel += n
                    continue
                scan.add(key, n, earliest, latest)
                starts.append(earliest)
            if starts:
                scan.segments.append(Segment(min(starts), _loader(fh, offset, end, keys, chunked)))
    return scan


def _loader(fh: Any, offset: int, end: int, keys: dict[int, Key | None], chunked: bool) -> Any:
    """Reads the span ``[offset, end)`` of ``fh`` again (checked in the first pass) and gives its messages on
    known channels, in timestamp order."""
    from mcap.records import Message

    def load() -> list[tuple[Key, int, bytes]]:
        fh.seek(offset)
        records = list(top_records(io.BytesIO(fh.read(end - offset)), start=offset, size=end))
        inner = chunk_records(records[0].record, offset) if chunked else [r.record for r in records]
        out = []
        for record in inner:
            if isinstance(record, Message):
                key = keys.get(record.channel_id)
                if key is not None:
                    out.append((key, int(record.log_time), record.data))
        out.sort(key=lambda m: m[1])
        return out

    return load
