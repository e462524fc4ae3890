"""The first pass of recovery over a rosbag2 sqlite3 file: every row the ``sqlite3`` module can still read.

The database is opened read-only and immutable, with ``writable_schema`` on so that a schema naming pages
past the end of a cut file still loads (nothing can be written through a read-only connection). The
messages' ids come from two walks that may each stop at a damaged page: the table in rowid order and its
timestamp index; then every row is read by its id, and a row that cannot be read any more (a lost or
damaged page) is counted and skipped. What is left is read back in timestamp order, as rosbags does.
"""

from __future__ import annotations

import contextlib
import sqlite3
import urllib.parse
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from robotrack_data.bags.errors import BagError
from robotrack_data.bags.recover import FileRecovery, FileScan, Key, Segment

__all__ = ["scan_sqlite"]


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _ids(con: sqlite3.Connection, query: str) -> tuple[list[int], str | None]:
    """The ids a walk yields before it stops, and why it stopped early (``None``: it did not)."""
    ids: list[int] = []
    try:
        for (rowid,) in con.execute(query):
            ids.append(int(rowid))
    except sqlite3.DatabaseError as err:
        return ids, _one_line(err)
    return ids, None


def scan_sqlite(path: Path) -> FileScan:
    """Read ``path`` once, keeping the ids of its readable rows (see the module docstring)."""
    path = Path(path)
    report = FileRecovery(path, "sqlite3", path.stat().st_size)
    scan = FileScan(report)
    try:
        con = sqlite3.connect(f"file:{urllib.parse.quote(str(path))}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error as err:
        raise BagError(f"{path}: cannot open the database ({_one_line(err)})") from err
    scan.close = con.close
    with contextlib.suppress(sqlite3.Error):  # without it, a cut file's schema may not load
        con.execute("PRAGMA writable_schema=ON")
    try:
        topics = {
            int(tid): (str(name), str(msgtype))
            for tid, name, msgtype, fmt in con.execute("SELECT id, name, type, serialization_format FROM topics")
            if fmt == "cdr"
        }
    except sqlite3.DatabaseError as err:
        report.end_reason = f"the topics table cannot be read ({_one_line(err)})"
        return scan
    try:
        scan.definitions = [
            (str(t), str(e), str(d))
            for t, e, d in con.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions ORDER BY id"
            )
        ]
    except sqlite3.DatabaseError:
        scan.definitions = []  # older bags have no definitions (or they are lost): the Humble types serve
    by_rowid, rowid_stop = _ids(con, "SELECT id FROM messages ORDER BY id")
    by_stamp, stamp_stop = _ids(con, "SELECT id FROM messages ORDER BY timestamp")
    if rowid_stop is not None and stamp_stop is not None:
        report.end_reason = f"the messages table can be walked only in part ({rowid_stop})"
    wal = path.with_name(path.name + "-wal")
    if report.end_reason is None and wal.is_file() and wal.stat().st_size:
        # read like rosbags reads it (immutable): rows committed only to the log are not seen
        report.end_reason = f"its write-ahead log {wal.name} ({wal.stat().st_size} bytes) is not read"
    ids = sorted(set(by_rowid) | set(by_stamp))
    rows: list[tuple[int, int, int]] = []  # (timestamp, id, topic id) of every row still readable
    unknown = 0
    for rowid in ids:
        try:
            found = con.execute("SELECT topic_id, timestamp, data FROM messages WHERE id = ?", (rowid,)).fetchone()
        except sqlite3.DatabaseError:
            report.rows_skipped += 1
            continue
        if found is None:
            continue
        report.rows_read += 1
        topic_id, stamp = int(found[0]), int(found[1])
        if topic_id in topics:
            rows.append((stamp, rowid, topic_id))
        else:
            unknown += 1
    report.messages_unknown_channel = unknown
    rows.sort()
    table = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    for topic_id, key in topics.items():
        stamps = table[table[:, 2] == topic_id, 0]
        if len(stamps):
            scan.add(key, len(stamps), int(stamps.min()), int(stamps.max()))
    if len(table):
        scan.segments.append(Segment(int(table[0, 0]), lambda: _rows(con, path, table, topics)))
    return scan


def _rows(
    con: sqlite3.Connection, path: Path, table: np.ndarray, topics: dict[int, Key]
) -> Iterator[tuple[Key, int, bytes]]:
    """The rows of ``table`` (timestamp, id, topic id; in timestamp order) read again, with their data."""
    for stamp, rowid, topic_id in table.tolist():
        try:
            found = con.execute("SELECT data FROM messages WHERE id = ?", (rowid,)).fetchone()
        except sqlite3.DatabaseError as err:  # read in the first pass; an immutable file does not change
            raise BagError(f"{path}: row {rowid} could be read once and then not ({_one_line(err)})") from err
        yield topics[topic_id], int(stamp), bytes(found[0])
