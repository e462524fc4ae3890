"""MCAP read record by record in file order: the one parser behind following a recording
(:mod:`robotrack_data.bags.follow`) and recovering a damaged one (:mod:`robotrack_data.bags.recover_mcap`).

An MCAP file is the magic, then records, each an opcode byte and a little-endian uint64 length before its
body, and at the end the footer and the magic again. :func:`top_records` reads each top-level record's body
whole and parses it with ``mcap``'s record classes inside those bounds, so a damaged field inside a record
cannot run into the next one. A chunk's content (decompression, the CRC where the writer stored one, every
record inside within the chunk) is checked separately by :func:`chunk_records`: a caller may skip a damaged
chunk and go on at the next record, because the chunk's own length still says where that is.
"""

from __future__ import annotations

import functools
import io
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from robotrack_data.bags.errors import DamagedRecordError, RecordError, TruncatedRecordError

__all__ = [
    "MAGIC",
    "DamagedRecordError",
    "McapChannels",
    "RecordError",
    "TopRecord",
    "TruncatedRecordError",
    "chunk_records",
    "read_magic",
    "top_records",
]

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")  # opcode, body length
_MESSAGE = 0x05


class _Stream(Protocol):
    def read(self, n: int, /) -> bytes: ...


@dataclass(frozen=True)
class TopRecord:
    """One top-level record: its span ``[offset, end)`` in the file and the parsed record (``None`` for an
    opcode rtd does not read: indexes, attachments, metadata, summary offsets, user records; and for a record
    that does not parse, whose ``damage`` then says why)."""

    offset: int
    end: int
    opcode: int
    record: Any
    damage: str | None = None


class _Body(io.BytesIO):
    """One record's body: a read past its end raises instead of returning short (mcap's readers trust the
    lengths they read; a damaged one must not yield a silently short field)."""

    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self._size = len(data)

    def read(self, n: int | None = -1) -> bytes:
        if n is not None and n >= 0 and n > self._size - self.tell():
            raise ValueError(f"a field of {n} bytes runs past the end of its record")
        return super().read(n)


@functools.cache
def _readers(inner: bool) -> dict[int, Any]:
    """The record classes rtd parses, by opcode: inside a chunk, and at the top level."""
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Schema, Statistics

    readers: dict[int, Any] = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel}
    if not inner:
        readers |= {
            Opcode.HEADER: Header,
            Opcode.FOOTER: Footer,
            Opcode.CHUNK: Chunk,
            Opcode.DATA_END: DataEnd,
            Opcode.STATISTICS: Statistics,
        }
    return readers


def _parse(opcode: int, body: bytes, *, inner: bool) -> Any:
    """``body`` as mcap's record object; ``None`` for an opcode that is skipped. Raises on damage."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Message

    stream = ReadDataStream(_Body(body))
    if opcode == _MESSAGE:
        if len(body) < 22:
            raise ValueError(f"a message record of {len(body)} bytes (at least 22)")
        return Message.read(stream, len(body))
    cls = _readers(inner).get(opcode)
    return None if cls is None else cls.read(stream)


def read_magic(stream: _Stream) -> bool:
    """Read the leading magic: False for an empty stream, True for the magic; raises otherwise."""
    magic = stream.read(len(MAGIC))
    if not magic:
        return False
    if len(magic) < len(MAGIC):
        raise TruncatedRecordError(0, f"the file ends inside the MCAP magic ({len(magic)} bytes)")
    if magic != MAGIC:
        raise DamagedRecordError(0, "not an MCAP file (bad magic)")
    return True


def top_records(
    stream: _Stream, *, start: int = len(MAGIC), size: int | None = None, record_size_limit: int = 1 << 32
) -> Iterator[TopRecord]:
    """The top-level records of ``stream`` (positioned at file offset ``start``, after the magic), in file order.

    Ends after the footer and the closing magic, or at the end of the stream on a record boundary. A record
    that does not parse comes with its ``damage`` (its length still says where the next one begins). Raises
    :class:`TruncatedRecordError` where the stream ends inside a record (or inside the closing magic) and
    :class:`DamagedRecordError` for a length beyond ``record_size_limit`` or the reserved opcode 0.
    ``size``, the file's size where it is known (not for a recording in progress), finds a length that runs
    past the end of the file before anything is read.
    """
    from mcap.records import Footer

    offset = start
    while True:
        head = stream.read(_HEAD.size)
        if not head:
            return
        if len(head) < _HEAD.size:
            raise TruncatedRecordError(offset, f"the file ends inside the record header at offset {offset}")
        opcode, length = _HEAD.unpack(head)
        if opcode == 0:  # reserved: never written, but what a file extended and not written to its end holds
            raise DamagedRecordError(offset, f"no record at offset {offset} (opcode 0x00: zeros, not MCAP data)")
        left = None if size is None else size - offset - _HEAD.size
        if left is not None and length > left:
            cut = f"the file ends inside the record at offset {offset} ({length} bytes, {left} left)"
            raise TruncatedRecordError(offset, cut)
        if length > record_size_limit:
            raise DamagedRecordError(offset, f"the record at offset {offset} claims {length} bytes")
        body = stream.read(length)
        if len(body) < length:
            cut = f"the file ends inside the record at offset {offset} ({length} bytes, {len(body)} left)"
            raise TruncatedRecordError(offset, cut)
        end = offset + _HEAD.size + length
        try:
            record = _parse(opcode, body, inner=False)
        except Exception as err:  # any failure of parsing these bytes is damage of this record
            yield TopRecord(
                offset, end, opcode, None, f"damaged record (opcode 0x{opcode:02x}) at offset {offset}: {err}"
            )
            offset = end
            continue
        yield TopRecord(offset, end, opcode, record)
        offset = end
        if isinstance(record, Footer):
            magic = stream.read(len(MAGIC))
            if magic != MAGIC:
                raise TruncatedRecordError(offset, f"the file ends inside its closing magic ({len(magic)} of 8 bytes)")
            return


def chunk_records(chunk: Any, offset: int) -> list[Any]:
    """The schemas, channels and messages inside ``chunk`` (the chunk record at file ``offset``), in order.

    Raises :class:`DamagedRecordError` when it cannot be decompressed, its size or CRC do not match, or a record
    inside does not fit or parse.
    """
    from mcap.stream_reader import CRCValidationError, get_chunk_data_stream

    try:
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(size) if size else b""
    except CRCValidationError as err:
        raise DamagedRecordError(offset, f"chunk at offset {offset}: CRC mismatch ({err})") from err
    except Exception as err:  # a decompressor's error on these bytes
        reason = f"chunk at offset {offset} cannot be decompressed ({chunk.compression or 'none'}): {err}"
        raise DamagedRecordError(offset, reason) from err
    if len(data) != chunk.uncompressed_size:
        reason = f"chunk at offset {offset}: {len(data)} bytes uncompressed, its header says {chunk.uncompressed_size}"
        raise DamagedRecordError(offset, reason)
    records = []
    pos = 0
    while pos < len(data):
        if len(data) - pos < _HEAD.size:
            raise DamagedRecordError(offset, f"chunk at offset {offset}: a record header is cut at the chunk's end")
        opcode, length = _HEAD.unpack_from(data, pos)
        if opcode == 0:
            raise DamagedRecordError(offset, f"chunk at offset {offset}: zeros at {pos} where a record should start")
        if length > len(data) - pos - _HEAD.size:
            raise DamagedRecordError(offset, f"chunk at offset {offset}: the record at {pos} runs past the chunk's end")
        try:
            record = _parse(opcode, data[pos + _HEAD.size : pos + _HEAD.size + length], inner=True)
        except Exception as err:  # damage of this record's bytes
            raise DamagedRecordError(offset, f"chunk at offset {offset}: damaged record at {pos}: {err}") from err
        if record is not None:
            records.append(record)
        pos += _HEAD.size + length
    return records


class McapChannels:
    """The schemas and channels of an MCAP file as their records appear (in chunks or in the summary)."""

    def __init__(self) -> None:
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}

    def add(self, record: Any) -> bool:
        """Take ``record`` if it is a schema or a channel; True if it was."""
        from mcap.records import Channel, Schema

        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        else:
            return False
        return True

    def topic_type(self, channel_id: int) -> tuple[str, str] | None:
        """(topic, message type) of a CDR channel whose schema is known; None otherwise."""
        channel = self.channels.get(channel_id)
        if channel is None or channel.message_encoding != "cdr":
            return None
        schema = self.schemas.get(channel.schema_id)
        return None if schema is None or not schema.name else (channel.topic, schema.name)
