"""Reading an MCAP bag while it is being recorded (``rtd track --follow``).

A recorder (rosbag2's MCAP storage, or rosbags' writer) appends records to the file as it goes: the header,
then schemas, channels and chunks of messages, and only at the end the summary and the footer. The usual
readers need that summary; :class:`McapFollower` instead parses the records in file order with
``mcap``'s :class:`~mcap.stream_reader.StreamReader` over a file object that waits for bytes that are not
written yet. It ends at the footer (a bag closed normally) or when the file has not grown for
``idle_timeout_s`` (a recorder that stopped, or died, without closing the bag; :attr:`McapFollower.closed`
says which, and :attr:`McapFollower.truncated` whether the file ends inside a record). Messages are yielded
as soon as the chunk holding them is on disk, each with the monotonic time at which its record was read
(``arrival_ns``), for latency figures.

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
from typing import Any

from robotrack_data.bags.reader import BagError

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

    Returns fewer (``b""`` at a record boundary) only once the file has not grown for ``idle_timeout_s`` or
    ``stop`` is set; a record cut in the middle raises :class:`BagError`.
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
                if out:
                    raise BagError(
                        f"{self.path}: the recording stopped in the middle of a record "
                        f"(no growth for {self.idle_timeout_s:g} s)"
                    )
                return b""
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
            raise BagError(f"{path}: --follow reads MCAP bags (a .mcap file or a rosbag2 folder with one)")
        return path
    deadline = time.monotonic() + idle_timeout_s
    while True:
        if path.is_dir():
            found = sorted(path.glob("*.mcap"))
            if found:
                return found[0]
            if list(path.glob("*.db3")):
                raise BagError(
                    f"{path} is a sqlite3 bag: --follow reads MCAP recordings (record with --storage mcap, or "
                    "track the finished bag with rtd ingest + rtd track)"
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
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Footer, Message, Schema
        from mcap.stream_reader import StreamReader

        self.file = _mcap_file(self.path, self.idle_timeout_s, self.poll_s, self.stop)
        stream = _GrowingFile(self.file, self.idle_timeout_s, self.poll_s, self.stop)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        try:
            records = StreamReader(stream, record_size_limit=1 << 31).records  # type: ignore[arg-type]
            while True:
                try:
                    record: Any = next(records)
                except (StopIteration, EndOfFile):
                    return
                except BagError:
                    if stream.idle:  # cut in the middle of a record: what came before stands
                        self.truncated = True
                        return
                    raise
                except Exception as err:  # a damaged record: say where
                    raise BagError(f"{self.file}: cannot parse the recording: {err}") from err
                if isinstance(record, Message):
                    topic, msgtype = channels.get(record.channel_id, ("", ""))
                    if topic:
                        yield LiveMessage(topic, msgtype, int(record.log_time), record.data, time.monotonic_ns())
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    msgtype = schemas.get(record.schema_id, "")
                    if record.message_encoding == "cdr" and msgtype:
                        channels[record.id] = (record.topic, msgtype)
                        self.topics[record.topic] = msgtype
                elif isinstance(record, Footer):
                    self.closed = True
        finally:
            stream.close()
