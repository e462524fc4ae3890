"""Truncated and damaged bags (issue 16): one-line errors without --recover, every whole frame with it.

The bags are written by rosbags (tests/bagfactory.py) and then cut or damaged on disk; what should survive
is worked out with the mcap library's own reader from the intact file, not with rtd's parser.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin

from robotrack_data.bags import BagError, BagReadError
from robotrack_data.bags.follow import McapFollower
from robotrack_data.bags.recover import open_recovered
from robotrack_data.cli.main import cli
from robotrack_data.ingest import IngestOptions, ingest_bag
from robotrack_data.sequence import Sequence
from robotrack_data.tables import read_table
from robotrack_data.video import EncoderSettings
from tests.bagfactory import (
    LEFT,
    PERIOD,
    RIGHT,
    T0,
    TS,
    add_chunk_crcs,
    mcap_chunks,
    mcap_file,
    pattern,
    whole_frames,
    write_bag,
    write_ros1_bag,
)

FRAMES = 12
SIZE = (320, 240)  # 230 kB an image: five chunks of about 1 MiB (rosbags' chunk size)
RECOVER = IngestOptions(recover=True, encoder=EncoderSettings.lossless_rgb())
HINT = "pass --recover to ingest what can still be read"  # as rtd ingest shows it
LIBRARY_HINT = "pass `recover=True` to ingest what can still be read"  # as the library words it


@pytest.fixture(scope="module")
def intact(tmp_path_factory):
    """(bag, its chunks): MCAP bags with chunk CRCs (uncompressed, zstd) and without (as rosbags writes them),
    and a sqlite3 bag."""
    root = tmp_path_factory.mktemp("intact")
    bags = {}
    for name, kwargs in {"mcap": {}, "zstd": {"zstd": True}, "no crc": {}}.items():
        bag = write_bag(root / name.replace(" ", "_"), frames=FRAMES, size=SIZE, **kwargs)
        if name != "no crc":
            add_chunk_crcs(mcap_file(bag))
        bags[name] = (bag, mcap_chunks(mcap_file(bag)))
    bags["sqlite3"] = (write_bag(root / "sqlite3", frames=FRAMES, size=SIZE, storage=StoragePlugin.SQLITE3), [])
    return bags


def _copy(intact, kind: str, tmp_path: Path) -> tuple[Path, list[dict]]:
    bag, chunks = intact[kind]
    shutil.copytree(bag, tmp_path / "bag")
    return tmp_path / "bag", chunks


def _edit(path: Path, edit) -> None:
    data = bytearray(path.read_bytes())
    data = edit(data)
    path.write_bytes(bytes(data))


def _check_frames(seq_dir: Path, expected: list[int]) -> None:
    """The sequence holds exactly the frames ``expected``, bit-exact, with valid tables."""
    seq = Sequence.open(seq_dir)
    assert seq.check().ok
    frames = read_table(seq_dir / "frames.parquet", "frames")
    assert frames.column("stamp_ns").to_pylist() == [T0 + i * PERIOD for i in expected]
    for frame, i in zip(seq.frames(), expected, strict=True):
        assert np.array_equal(frame.left, pattern(i, *SIZE, 0)) and np.array_equal(frame.right, pattern(i, *SIZE, 1))
    for table in ("joints", "frame_joints", "calibration", "tf"):
        read_table(seq_dir / f"{table}.parquet", table)  # validated on read


def _refused(bag: Path, tmp_path: Path, *args: str) -> str:
    """``rtd ingest`` without --recover: exit 1, one line with the hint, nothing left behind."""
    res = CliRunner().invoke(cli, ["ingest", str(bag), "--out", str(tmp_path / "seq"), *args])
    assert res.exit_code == 1, res.output
    assert isinstance(res.exception, SystemExit), "an RtdError, not an escaped exception"
    line = _error_line(res.output)
    assert line.startswith(f"error: {bag}") and line.endswith(HINT), res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"], "nothing half-written is left"
    return line


def _error_line(output: str) -> str:
    """The one error line, last (before it at most the progress bar's last state), and no traceback."""
    assert "Traceback" not in output
    lines = output.strip().splitlines()
    errors = [line for line in lines if line.startswith("error:")]
    assert errors == lines[-1:], output
    assert all(line.startswith("ingest ") for line in lines[:-1]), output
    return lines[-1]


@pytest.mark.parametrize("cut", ["half", "one byte"])
def test_a_truncated_mcap_is_refused_in_one_line(intact, tmp_path, cut):
    bag, _ = _copy(intact, "mcap", tmp_path)
    mcap = mcap_file(bag)
    _edit(mcap, lambda d: d[: len(d) // 2] if cut == "half" else d[:-1])
    with pytest.raises(Exception, match="magic"):  # the problem as rosbags has it: no footer, no summary
        AnyReader([bag], default_typestore=TS).open()
    _refused(bag, tmp_path)


@pytest.mark.parametrize(("kind", "cut"), [("mcap", "half"), ("mcap", "one byte"), ("zstd", "half")])
def test_a_truncated_mcap_recovers_every_whole_frame(intact, tmp_path, kind, cut):
    bag, chunks = _copy(intact, kind, tmp_path)
    mcap = mcap_file(bag)
    total = mcap.stat().st_size
    at = total // 2 if cut == "half" else total - 1
    _edit(mcap, lambda d: d[:at])
    expected = whole_frames(chunks, lambda c: c["end"] <= at)
    assert 0 < len(expected) < FRAMES if cut == "half" else expected == list(range(FRAMES))

    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    assert result.n_frames == len(expected)
    _check_frames(tmp_path / "seq", expected)
    meta = json.loads((tmp_path / "seq" / "meta.json").read_text())
    assert meta["format_version"] == "1.1.0"
    rec = meta["recovery"]
    whole = [c for c in chunks if c["end"] <= at]
    assert rec["complete"] is False and rec["bytes_total"] == at
    assert whole[-1]["end"] <= rec["bytes_read"] <= at
    assert rec["chunks_read"] == len(whole) and rec["chunks_skipped"] == 0
    assert rec["messages_recovered"] == sum(len(c["messages"]) for c in whole)
    assert rec["messages_expected"] == 9 * FRAMES  # metadata.yaml: 5 joint states, 2 images, 2 camera_infos
    assert "ends inside" in rec["reason"] and rec["files"][0]["path"] == mcap.name
    assert result.warnings[0].startswith("recovered") and result.recovery == rec


def test_a_file_extended_with_zeros_stops_where_the_zeros_start(intact, tmp_path):
    """A crash can leave a file at its full size with its unwritten end zero-filled."""
    bag, chunks = _copy(intact, "mcap", tmp_path)
    mcap = mcap_file(bag)
    at = (chunks[2]["offset"] + chunks[2]["end"]) // 2
    _edit(mcap, lambda d: d[:at] + bytes(len(d) - at))
    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    expected = whole_frames(chunks, lambda c: c["end"] <= at)
    assert result.n_frames == len(expected)
    _check_frames(tmp_path / "seq", expected)
    rec = result.recovery
    assert rec["chunks_skipped"] == 1 and "zeros" in rec["files"][0]["end_reason"]
    assert rec["bytes_read"] == chunks[2]["end"]


def test_a_cut_bag_recovers_through_the_cli_and_a_bare_mcap_file(intact, tmp_path):
    bag, chunks = _copy(intact, "mcap", tmp_path)
    mcap = mcap_file(bag)
    _edit(mcap, lambda d: d[: chunks[3]["end"] + 5])  # a recorder killed: no metadata.yaml, the .mcap cut
    (bag / "metadata.yaml").unlink()
    res = CliRunner().invoke(cli, ["ingest", str(mcap), "--out", str(tmp_path / "seq"), "--recover"])
    assert res.exit_code == 0, res.output
    expected = whole_frames(chunks, lambda c: c["end"] <= chunks[3]["end"])
    assert f"{len(expected)} stereo frames" in res.output and "warning: recovered" in res.output
    meta = json.loads((tmp_path / "seq" / "meta.json").read_text())
    assert meta["recovery"]["messages_expected"] is None  # no metadata.yaml, no summary


@pytest.mark.parametrize("kind", ["mcap", "zstd"])
def test_a_chunk_with_a_crc_mismatch_is_refused_then_skipped(intact, tmp_path, kind):
    bag, chunks = _copy(intact, kind, tmp_path)
    bad = chunks[1]

    def flip(d: bytearray) -> bytearray:
        d[(bad["offset"] + bad["end"]) // 2] ^= 0x40
        return d

    _edit(mcap_file(bag), flip)
    with AnyReader([bag], default_typestore=TS) as reader, pytest.raises(Exception, match="checksum"):
        list(reader.messages())  # rosbags opens it (the summary is whole) and fails partway: ReaderError
    line = _refused(bag, tmp_path)
    assert "reading failed after" in line and "checksum" in line

    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    expected = whole_frames(chunks, lambda c: c is not bad)
    assert len(expected) < FRAMES and result.n_frames == len(expected)
    _check_frames(tmp_path / "seq", expected)
    rec = json.loads((tmp_path / "seq" / "meta.json").read_text())["recovery"]
    skipped = rec["files"][0]["chunks_skipped"]
    assert rec["chunks_skipped"] == 1 and skipped[0]["offset"] == bad["offset"]
    assert skipped[0]["bytes"] == bad["end"] - bad["offset"]
    assert ("CRC" in skipped[0]["reason"]) if kind == "mcap" else skipped[0]["reason"]
    assert rec["bytes_read"] == rec["bytes_total"], "read on to the footer past the damaged chunk"
    assert rec["messages_recovered"] == 9 * FRAMES - len(bad["messages"]) and rec["messages_expected"] == 9 * FRAMES


def test_a_damaged_record_inside_a_chunk_is_one_line_from_the_command(intact, tmp_path):
    """A record length inside chunk 2 damaged: rosbags raises OverflowError partway; the command prints one
    line (run as a process: what a user sees) and --recover skips that chunk (rosbags' chunks have no CRC
    that would find the damage first)."""
    bag, chunks = _copy(intact, "no crc", tmp_path)
    bad = chunks[2]
    first_record = bad["offset"] + 9 + 40  # uncompressed: the chunk's first record (its schema or a message)

    def damage(d: bytearray) -> bytearray:
        d[first_record + 1 : first_record + 9] = b"\xff" * 8
        return d

    _edit(mcap_file(bag), damage)
    with AnyReader([bag], default_typestore=TS) as reader, pytest.raises(OverflowError):
        list(reader.messages())
    rtd = [sys.executable, "-m", "robotrack_data.cli.main"]
    proc = subprocess.run([*rtd, "ingest", str(bag), "--out", str(tmp_path / "seq")], capture_output=True, text=True)
    assert proc.returncode == 1, proc.stderr
    line = _error_line(proc.stderr)
    assert "OverflowError" in line and line.endswith(HINT) and not proc.stdout
    assert not (tmp_path / "seq").exists()

    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    expected = whole_frames(chunks, lambda c: c is not bad)
    assert result.n_frames == len(expected)
    _check_frames(tmp_path / "seq", expected)
    rec = result.recovery
    assert rec["files"][0]["chunks_skipped"][0]["offset"] == bad["offset"]


def test_a_damaged_chunk_header_is_skipped_with_the_rest_read(intact, tmp_path):
    """The compression name's length in chunk 3's header damaged: the record does not parse inside its
    bounds; its length still says where the next one starts."""
    bag, chunks = _copy(intact, "mcap", tmp_path)
    bad = chunks[3]

    def damage(d: bytearray) -> bytearray:
        d[bad["offset"] + 9 + 28 : bad["offset"] + 9 + 32] = b"\xff\xff\xff\x7f"
        return d

    _edit(mcap_file(bag), damage)
    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    expected = whole_frames(chunks, lambda c: c is not bad)
    assert result.n_frames == len(expected)
    _check_frames(tmp_path / "seq", expected)
    assert result.recovery["chunks_skipped"] == 1 and result.recovery["bytes_read"] == result.recovery["bytes_total"]


def _sqlite_image_ids(db: Path) -> dict[int, tuple[int, int]]:
    """frame index -> (left row id, right row id), from the intact database."""
    con = sqlite3.connect(db)
    rows = con.execute(
        "SELECT messages.id, topics.name, timestamp FROM messages JOIN topics ON topics.id = topic_id "
        "WHERE topics.name IN (?, ?)",
        (LEFT, RIGHT),
    ).fetchall()
    con.close()
    ids: dict[int, dict[str, int]] = {}
    for rowid, topic, stamp in rows:
        ids.setdefault((stamp - T0) // PERIOD, {})[topic] = rowid
    return {i: (v[LEFT], v[RIGHT]) for i, v in ids.items()}


def _readable_rows(db: Path) -> set[int]:
    """The message ids whose rows sqlite can still read, asked row by row through apsw (rosbags' binding)."""
    import apsw

    con = apsw.Connection(f"file:{db}?immutable=1", flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI)
    con.execute("PRAGMA writable_schema=ON")  # the schema of a cut file names pages past its end
    readable = set()
    for rowid in range(1, 9 * FRAMES + 1):
        with contextlib.suppress(apsw.Error):
            if con.execute("SELECT data FROM messages WHERE id = ?", (rowid,)).fetchone() is not None:
                readable.add(rowid)
    con.close()
    return readable


def test_a_truncated_sqlite3_bag_recovers_every_readable_row(intact, tmp_path):
    bag, _ = _copy(intact, "sqlite3", tmp_path)
    db = next(bag.glob("*.db3"))
    image_ids = _sqlite_image_ids(db)
    _edit(db, lambda d: d[: len(d) // 2])
    line = _refused(bag, tmp_path)
    assert "malformed" in line

    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    rec = result.recovery
    readable = _readable_rows(db)
    assert 0.4 * 9 * FRAMES <= len(readable) <= 0.6 * 9 * FRAMES
    assert rec["rows_read"] == rec["messages_recovered"] == len(readable)
    expected = [i for i, (left, right) in sorted(image_ids.items()) if {left, right} <= readable]
    assert result.n_frames == len(expected) > 0
    _check_frames(tmp_path / "seq", expected)
    assert rec["complete"] is False and rec["rows_skipped"] > 0 and rec["messages_expected"] == 9 * FRAMES


def test_a_damaged_sqlite3_page_is_one_line_then_skipped(intact, tmp_path):
    bag, _ = _copy(intact, "sqlite3", tmp_path)
    db = next(bag.glob("*.db3"))

    def garbage(d: bytearray) -> bytearray:
        page = len(d) // 2 // 4096 * 4096
        d[page : page + 4096] = b"\x55" * 4096
        return d

    _edit(db, garbage)
    line = _refused(bag, tmp_path)  # rosbags opens it and fails partway (apsw's CorruptError)
    assert "reading failed after" in line

    result = ingest_bag(bag, tmp_path / "seq", RECOVER)
    rec = result.recovery
    assert rec["rows_skipped"] >= 1 and rec["rows_read"] + rec["rows_skipped"] == 9 * FRAMES
    assert FRAMES - rec["rows_skipped"] <= result.n_frames < FRAMES  # a lost row costs at most one frame
    frames = read_table(tmp_path / "seq" / "frames.parquet", "frames")
    _check_frames(tmp_path / "seq", [(s - T0) // PERIOD for s in frames.column("stamp_ns").to_pylist()])


def test_recover_on_a_whole_bag_reads_what_anyreader_reads(intact, tmp_path):
    for kind in ("mcap", "sqlite3"):
        bag, _ = intact[kind]
        with AnyReader([bag], default_typestore=TS) as reader:
            plain = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
            duration = reader.duration
        with open_recovered(bag) as recovered:
            again = [(c.topic, t, bytes(raw)) for c, t, raw in recovered.messages()]
            assert recovered.duration == duration and recovered.report.complete
            assert sum(c.msgcount for c in recovered.connections) == len(plain)
        assert sorted(again) == sorted(plain)
        assert [t for _, t, _ in again] == sorted(t for _, t, _ in plain), "timestamp order across chunks"
        result = ingest_bag(bag, tmp_path / kind, RECOVER)
        assert result.n_frames == FRAMES and not any(w.startswith("recovered") for w in result.warnings)
        assert result.recovery["complete"] and result.recovery["reason"] is None


def test_the_follower_reads_with_the_same_parser(intact, tmp_path):
    bag, chunks = _copy(intact, "mcap", tmp_path)
    mcap = mcap_file(bag)
    whole = McapFollower(mcap, idle_timeout_s=0.1)
    messages = list(whole.messages())
    assert len(messages) == 9 * FRAMES and whole.closed and not whole.truncated
    assert set(whole.topics) >= {LEFT, RIGHT}
    _edit(mcap, lambda d: d[: chunks[2]["end"] + 3])
    cut = McapFollower(mcap, idle_timeout_s=0.1)
    kept = list(cut.messages())
    assert cut.truncated and not cut.closed
    assert [(m.topic, m.log_time_ns) for m in kept] == [(m.topic, m.log_time_ns) for m in messages[: len(kept)]]
    assert len(kept) == sum(len(c["messages"]) for c in chunks[:3])


def test_recover_refuses_ros1_bags_and_a_bag_with_nothing_left(tmp_path):
    old = write_ros1_bag(tmp_path / "old.bag")
    with pytest.raises(BagError, match="not ROS 1"):
        ingest_bag(old, tmp_path / "seq", IngestOptions(recover=True))
    bag = write_bag(tmp_path / "bag", frames=2)
    _edit(mcap_file(bag), lambda d: d[:100])
    with pytest.raises(BagError, match="nothing can be recovered"):
        ingest_bag(bag, tmp_path / "seq", IngestOptions(recover=True))
    with pytest.raises(BagReadError) as err:
        ingest_bag(bag, tmp_path / "seq")
    assert err.value.recoverable and str(err.value).endswith(LIBRARY_HINT)
    assert not (tmp_path / "seq").exists()


def test_a_folder_with_a_cut_bag_in_parallel(tmp_path):
    """The error crosses the process pool whole (rtd ingest bags/ --jobs 2); --recover ingests both."""
    from robotrack_data.ingest import ingest_folder

    bags = tmp_path / "bags"
    bags.mkdir()
    good = write_bag(bags / "good", frames=3)
    cut = write_bag(bags / "cut", frames=3)
    _edit(mcap_file(cut), lambda d: d[:-1])
    folder = ingest_folder([cut, good], tmp_path / "ds", jobs=2)
    assert [r.out_dir.name for r in folder.results] == ["good"]
    assert [(bag, message.endswith(LIBRARY_HINT)) for bag, message in folder.failures] == [(cut, True)]
    recovered = ingest_folder([cut, good], tmp_path / "ds2", IngestOptions(recover=True))
    assert not recovered.failures and [r.n_frames for r in recovered.results] == [3, 3]
    assert [r.recovery["complete"] for r in recovered.results] == [False, True]
