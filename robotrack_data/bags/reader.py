"""Opening ROS bags with rosbags' ``AnyReader`` (ROS 2 sqlite3 and MCAP, ROS 1), with clear errors.

A ROS 2 bag is a directory with ``metadata.yaml`` (or a single ``.mcap`` file); a ROS 1 bag is a
``.bag`` file. Messages are deserialised with the ROS 2 Humble typestore unless the bag carries its
own message definitions.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from robotrack_data.bags.errors import BagError, BagReadError


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int


def header_stamp_ns(msg: Any) -> int:
    """``msg.header.stamp`` (a message, or a tf transform) in int64 nanoseconds; 0 for an unset stamp."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def is_bag(path: Path) -> bool:
    """True for a rosbag2 directory (``metadata.yaml``), an ``.mcap`` file or a ROS 1 ``.bag`` file."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix in (".mcap", ".bag")


def find_bags(folder: Path) -> list[Path]:
    """The bags directly inside ``folder`` (sorted by name)."""
    return sorted(p for p in Path(folder).iterdir() if not p.name.startswith(".") and is_bag(p))


def bag_name(path: Path) -> str:
    """The bag's name: its directory name, or its file name without suffix."""
    path = Path(path)
    return path.stem if path.is_file() else path.name


def _bag_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    return sorted(p for p in path.iterdir() if p.is_file())


def bag_fingerprint(path: Path, *, samples: int = 16, sample_bytes: int = 1 << 20) -> str:
    """A content fingerprint of a bag: sha256 over every file's name and size and ``samples`` evenly
    spaced chunks of ``sample_bytes`` (the whole file when it is smaller than that). Cheap on many-GB
    bags; it changes whenever a file is added, removed, resized, or any sampled chunk changes."""
    digest = hashlib.sha256()
    for file in _bag_files(Path(path)):
        size = file.stat().st_size
        digest.update(f"{file.name}\0{size}\0".encode())
        with file.open("rb") as fh:
            if size <= samples * sample_bytes:
                digest.update(fh.read())
                continue
            for k in range(samples):
                fh.seek(k * (size - sample_bytes) // (samples - 1))
                digest.update(fh.read(sample_bytes))
    return f"sha256-sampled:{digest.hexdigest()}"


def bag_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in _bag_files(Path(path)))


def not_a_bag(path: Path) -> BagError:
    """The error for a path that exists but is no ROS bag."""
    folder = (
        " (a folder of bags? ingest it with ingest_folder: rtd ingest FOLDER --out DATASET)" if path.is_dir() else ""
    )
    return BagError(f"{path}: not a ROS bag (expected a rosbag2 folder with metadata.yaml, .mcap or .bag){folder}")


def storage_files(path: Path) -> list[Path]:
    """The storage files of a ROS 2 bag (``.mcap`` and ``.db3``, in metadata.yaml's order where it lists them),
    or the file itself for a ``.mcap`` file; empty for a ROS 1 bag."""
    path = Path(path)
    if path.is_file():
        return [path] if path.suffix == ".mcap" else []
    listed: list[Path] = []
    with contextlib.suppress(Exception):  # a damaged metadata.yaml: fall back to the folder's files
        import yaml

        info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        listed = [path / str(name) for name in info.get("relative_file_paths") or ()]
    found = [p for p in listed if p.is_file() and p.suffix in (".mcap", ".db3")]
    return found or sorted(p for p in path.iterdir() if p.is_file() and p.suffix in (".mcap", ".db3"))


def _cause(err: BaseException) -> str:
    """An exception as one line: its text, with its type where the text alone does not say what happened."""
    text = " ".join(str(err).split())
    name = type(err).__name__
    return text if text and name in ("AnyReaderError", "ReaderError", "BagError") else f"{name}: {text}".rstrip(": ")


class BagReader(Protocol):
    """What rtd's stages read from an open bag: rosbags' ``AnyReader`` (:func:`open_bag`) and the recovering
    reader (:func:`robotrack_data.bags.recover.open_recovered`) alike. Times are int64 nanoseconds."""

    @property
    def connections(self) -> Sequence[Any]: ...  # each with .topic, .msgtype, .msgcount (rosbags' Connection)

    @property
    def start_time(self) -> int: ...

    @property
    def duration(self) -> int: ...

    def messages(self, connections: Any = ...) -> Iterator[tuple[Any, int, bytes]]: ...

    def deserialize(self, rawdata: bytes, msgtype: str, /) -> Any: ...


@contextlib.contextmanager
def open_bag(path: str | os.PathLike[str], *, hint: str = "") -> Iterator[BagReader]:
    """Open a bag with ``AnyReader``; errors become one-line :class:`BagError` messages (a reader's failure on
    the bag's bytes a :class:`BagReadError`, with ``hint`` at its end where the bag can be recovered)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if not is_bag(path):
        raise not_a_bag(path)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as err:  # every failure of the reader on this bag's files (rosbags, apsw, struct, OS)
        recoverable = bool(storage_files(path))
        raise BagReadError(path, f"cannot read bag ({_cause(err)})", recoverable=recoverable, hint=hint) from err
    try:
        yield reader
    finally:
        reader.close()


def read_messages(
    reader: BagReader, path: Path, connections: Iterable[Any] = (), *, hint: str = ""
) -> Iterator[tuple[Any, int, bytes]]:
    """``reader.messages(connections=…)``, where an error the reader raises partway (a chunk whose CRC fails,
    a damaged record, a malformed sqlite3 page) becomes a one-line :class:`BagReadError` that says how far it
    got; ``hint`` ends the message where the bag can be recovered."""
    messages = iter(reader.messages(connections=list(connections)))
    count, last_ns = 0, None
    try:
        while True:
            try:
                item = next(messages)
            except StopIteration:
                return
            except BagError:
                raise
            except Exception as err:  # raised inside the reader: its failure on the bag's bytes
                where = f"after {count} messages" + (f" (the last at {last_ns} ns)" if last_ns is not None else "")
                reason = f"reading failed {where}: {_cause(err)}"
                raise BagReadError(Path(path), reason, recoverable=bool(storage_files(path)), hint=hint) from err
            count += 1
            last_ns = item[1]
            yield item
    finally:
        close = getattr(messages, "close", None)
        if close is not None:
            close()


def list_topics(path: str | os.PathLike[str]) -> list[TopicInfo]:
    """Topics of a bag with their message types and counts, sorted by topic."""
    with open_bag(path) as reader:
        return topic_infos(reader.connections)


def topic_infos(connections: Iterable[Any]) -> list[TopicInfo]:
    """One entry per topic, sorted (a topic may have several connections, e.g. publishers with other QoS)."""
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for c in connections:
        counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        types.setdefault(c.topic, c.msgtype)
    return [TopicInfo(t, types[t], counts[t]) for t in sorted(counts)]
