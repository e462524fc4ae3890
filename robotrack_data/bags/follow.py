"""Reading an MCAP bag while it is being recorded (``rtd track --follow``).

A recorder (rosbag2's MCAP storage, or rosbags' writer) appends records to the file as it goes: the header,
then schemas, channels and chunks of messages, and only at the end the summary and the footer. The usual
readers need that summary; :class:`McapFollower` instead parses the records in file order
(:mod:`robotrack_data.bags.mcap_records`, the parser that also recovers damaged bags) over a file object
that waits for bytes that are not written yet. It ends at the footer (a bag closed normally) or when the file
has not grown for ``idle_timeout_s`` (a recorder that stopped, or died, without closing the bag;
:attr:`McapFollower.closed` says which, and :attr:`McapFollower.truncated` whether the file ends inside a
record). Messages are yielded as soon as the chunk holding them is on disk, each with the monotonic time at
which its record was read (``arrival_ns``), for latency figures.

sqlite3 bags are not followed: rosbag2's sqlite3 storage commits in transactions and rosbags' writer only at
the end, so a reader cannot see a recording in progress reliably.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from robotrack_data.bags.errors import BagError
from robotrack_data.bags.mcap_records import (
    DamagedRecordError,
    McapChannels,
    TruncatedRecordError,
    chunk_records,
    read_magic,
    top_records,
)

__all__ = ["LiveMessage", "McapFollower"]


@dataclass(frozen=True)
class LiveMessage:
    """One message of a followed bag: raw CDR ``data`` of ``msgtype`` on ``topic``."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    arrival_ns: int  # time.monotonic_ns() when its record was read


class _GrowingFile:
    """``read(n)`` that waits until ``n`` bytes are in the file (a recording in progress).

    Returns fewer (``b""`` at a record boundary, the bytes there are inside a record) only once the file has
    not grown for ``idle_timeout_s`` or ``stop`` is set (:attr:`idle` then says so).
    """

    def __init__(self, path: Path, idle_timeout_s: float, poll_s: float, stop: threading.Event | None) -> None:
        self._file = path.open("rb")
        self.path = path
        self.idle_timeout_s = idle_timeout_s
        self.poll_s = poll_s
        self.stop = stop
        self.idle = False  # the last read ended because the file stopped growing

    def read(self, n: int = -1) -> bytes:
        if n < 0:
            raise ValueError("the followed file is read in sized pieces only")
        out = bytearray()
        last_growth = time.monotonic()
        while len(out) < n:
            piece = self._file.read(n - len(out))
            if piece:
                out += piece
                last_growth = time.monotonic()
                continue
            if (self.stop is not None and self.stop.is_set()) or time.monotonic() - last_growth > self.idle_timeout_s:
                self.idle = True
                return bytes(out)
            time.sleep(self.poll_s)
        return bytes(out)

    def close(self) -> None:
        self._file.close()


def _mcap_file(path: Path, idle_timeout_s: float, poll_s: float, stop: threading.Event | None) -> Path:
    """The ``.mcap`` file of ``path`` (a file, or a rosbag2 folder where the recorder will create it)."""
    if path.suffix == ".mcap" or path.is_file():
        deadline = time.monotonic() + idle_timeout_s
        while not path.exists():
            if time.monotonic() > deadline or (stop is not None and stop.is_set()):
                raise BagError(f"{path} did not appear within {idle_timeout_s:g} s")
            time.sleep(poll_s)
        if path.suffix != ".mcap":
            raise BagError(f"{path}: following a recording reads MCAP bags (a .mcap file or a rosbag2 folder with one)")
        return path
    deadline = time.monotonic() + idle_timeout_s
    while True:
        if path.is_dir():
            found = sorted(path.glob("*.mcap"))
            if found:
                return found[0]
            if list(path.glob("*.db3")):
                raise BagError(
                    f"{path} is a sqlite3 bag: following a recording reads MCAP (record with ros2 bag record "
                    "--storage mcap, or track the finished bag with rtd ingest + rtd track)"
                )
        if time.monotonic() > deadline or (stop is not None and stop.is_set()):
            raise BagError(f"no .mcap file appeared in {path} within {idle_timeout_s:g} s")
        time.sleep(poll_s)


class McapFollower:
    """Messages of an MCAP bag in file order, as the recorder writes them.

    ``path``: the ``.mcap`` file or the rosbag2 folder (waited for, up to ``idle_timeout_s``, if it does not
    exist yet). ``stop``: set it to end :meth:`messages` early (from another thread).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        idle_timeout_s: float = 10.0,
        poll_s: float = 0.005,
        stop: threading.Event | None = None,
    ) -> None:
        if idle_timeout_s <= 0 or poll_s <= 0:
            raise ValueError("idle_timeout_s and poll_s must be positive")
        self.path = Path(path)
        self.idle_timeout_s = float(idle_timeout_s)
        self.poll_s = float(poll_s)
        self.stop = stop
        self.topics: dict[str, str] = {}  # topic -> message type, as channels appear
        self.closed = False  # the footer was read: the recorder closed the bag
        self.truncated = False  # the file stopped growing in the middle of a record (a recorder that died)
        self.file: Path | None = None

    def messages(self) -> Iterator[LiveMessage]:
        from mcap.records import Channel, Chunk, Footer, Message

        self.file = _mcap_file(self.path, self.idle_timeout_s, self.poll_s, self.stop)
        stream = _GrowingFile(self.file, self.idle_timeout_s, self.poll_s, self.stop)
        channels = McapChannels()
        try:
            if not read_magic(stream):
                return
            for top in top_records(stream, record_size_limit=1 << 31):
                if top.damage is not None:
                    raise DamagedRecordError(top.offset, top.damage)
                inner = chunk_records(top.record, top.offset) if isinstance(top.record, Chunk) else [top.record]
                for record in inner:
                    if isinstance(record, Message):
                        known = channels.topic_type(record.channel_id)
                        if known is not None:
                            yield LiveMessage(*known, int(record.log_time), record.data, time.monotonic_ns())
                    elif isinstance(record, Channel) and channels.add(record):
                        known = channels.topic_type(record.id)
                        if known is not None:
                            self.topics[known[0]] = known[1]
                    else:
                        channels.add(record)
                if isinstance(top.record, Footer):
                    self.closed = True
        except TruncatedRecordError as err:
            if not stream.idle:
                raise BagError(f"{self.file}: cannot parse the recording: {err}") from err
            self.truncated = True  # cut in the middle of a record: what came before stands
        except (DamagedRecordError, OSError) as err:
            raise BagError(f"{self.file}: cannot parse the recording: {err}") from err
        finally:
            stream.close()
