"""Outputs that others can read, that a second writer cannot clobber, and that fail early and in one line."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotrack_data.atomic import atomic_dir, atomic_path, check_output, remove_stale_partials, write_json_atomic
from robotrack_data.cli.main import cli
from robotrack_data.errors import OutputError, OutputExistsError
from robotrack_data.ingest import ingest_bag
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table


def _modes(root: Path) -> dict[str, int]:
    out = {".": stat.S_IMODE(root.stat().st_mode)}
    for p in root.rglob("*"):
        out[str(p.relative_to(root))] = stat.S_IMODE(p.stat().st_mode)
    return out


@pytest.fixture
def umask():
    """Set the umask for a test, restore it after."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda mask: os.umask(mask)
    os.umask(old)


@pytest.mark.parametrize(("mask", "file_mode", "dir_mode"), [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700)])
def test_outputs_get_the_modes_of_the_umask(tmp_path, umask, mask, file_mode, dir_mode):
    umask(mask)
    with atomic_dir(tmp_path / "out") as tmp:
        (tmp / "sub").mkdir()
        write_json_atomic(tmp / "sub" / "a.json", {"a": 1})  # a nested temporary (mkstemp: 0600)
        with atomic_path(tmp / "b.bin") as t:
            t.write_bytes(b"x")
    write_json_atomic(tmp_path / "alone.json", {})
    modes = _modes(tmp_path / "out")
    assert modes == {".": dir_mode, "sub": dir_mode, "sub/a.json": file_mode, "b.bin": file_mode}
    assert stat.S_IMODE((tmp_path / "alone.json").stat().st_mode) == file_mode


def test_a_synthesised_sequence_is_readable_by_others(tmp_path, umask):
    umask(0o022)
    raw = tmp_path / "raw"
    synthesize(raw, SynthConfig(frames=8, width=160, height=90, seed=2, images=False))
    modes = _modes(raw)
    assert {m for p, m in modes.items() if (raw / p).is_dir()} == {0o755}
    assert {m for p, m in modes.items() if (raw / p).is_file()} == {0o644}


def test_long_names_work_and_too_long_names_fail_before_the_work(tmp_path):
    name = "n" * 250  # valid: the temporary's name is cut and hashed
    with atomic_dir(tmp_path / name) as tmp:
        write_json_atomic(tmp / ("f" * 250), {"ok": True})
    assert json.loads((tmp_path / name / ("f" * 250)).read_text()) == {"ok": True}
    other = tmp_path / f".{'n' * 160}~deadbeef0000.999999999.x.partial"  # a killed run's, of another long name
    other.mkdir()
    assert remove_stale_partials(tmp_path / name) == []
    with pytest.raises(OutputError, match="over the 255"):
        check_output(tmp_path / ("n" * 300))
    with pytest.raises(OutputError, match="not a folder"):
        check_output(tmp_path / name / ("f" * 250) / "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, other.name])


def test_a_second_writer_does_not_replace_the_first(tmp_path):
    """Two writers of one output that did not exist when they started: the first commit wins whole, the second
    is refused (one line), its temporary removed."""
    first_in, second_done = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def writer(tag: str, wait: threading.Event | None, signal: threading.Event | None) -> None:
        try:
            with atomic_dir(tmp_path / "out") as tmp:
                (tmp / "who.txt").write_text(tag)
                if signal is not None:
                    signal.set()
                if wait is not None:
                    wait.wait(10)
        except BaseException as err:
            errors.append(err)
        finally:
            if tag == "second":
                second_done.set()

    a = threading.Thread(target=writer, args=("first", second_done, first_in))
    a.start()
    first_in.wait(10)
    writer("second", None, None)
    a.join(10)
    assert (tmp_path / "out" / "who.txt").read_text() == "second"  # the one that committed first
    assert len(errors) == 1 and isinstance(errors[0], OutputExistsError)
    assert "appeared while this stage ran" in str(errors[0]) and "\n" not in str(errors[0])
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    # a file output: refused at the commit, the other writer's file kept
    with pytest.raises(OutputExistsError), atomic_path(tmp_path / "g.json", replace=False) as tmp:
        tmp.write_text("1")
        (tmp_path / "g.json").write_text("other")
    assert (tmp_path / "g.json").read_text() == "other"


def test_concurrent_ingests_into_one_out_leave_one_whole_output(tmp_path):
    raw = tmp_path / "raw"
    synthesize(raw, SynthConfig(frames=8, width=160, height=90, seed=3, images=True))
    out = tmp_path / "sequences"
    cmd = [sys.executable, "-m", "robotrack_data.cli.main", "ingest", str(raw / "raw"), "--out", str(out)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(120), *p.communicate()) for p in procs]
    codes = sorted(r[0] for r in results)
    assert codes == [0, 1], results
    failed = next(r for r in results if r[0] == 1)
    lines = failed[2].strip().splitlines()  # after its progress bar
    assert lines[-1].startswith("error: ") and "appeared while this stage ran" in lines[-1]
    assert "Traceback" not in failed[2] and sum(line.startswith("error") for line in lines) == 1
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".partial")]
    from robotrack_data.sequence import Sequence

    assert len(Sequence.open(out)) == 8


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("outputs")
    synthesize(root / "raw", SynthConfig(frames=8, width=160, height=90, seed=4))
    ingest_bag(root / "raw" / "raw", root / "seq")
    T = column_matrices(read_table(root / "raw" / "truth.parquet", "truth"), "T_cam_base")
    init = root / "init.json"
    init.write_text(json.dumps({"T_cam_base": T[0].tolist()}))
    return root, init


@pytest.mark.parametrize("case", ["read-only", "name-too-long"])
def test_track_fails_in_one_line_before_any_frame(sequence, tmp_path, case, make_unwritable):
    root, init = sequence
    seq = tmp_path / "seq"
    seq.mkdir()
    for p in (root / "seq").iterdir():  # a copy whose tracks/ cannot be written
        (seq / p.name).symlink_to(p, target_is_directory=p.is_dir())
    name = "robust"
    if case == "read-only":
        make_unwritable(seq / "tracks")
    else:
        name = "r" * 256
    masks = root / "raw" / "masks"
    args = ["track", str(seq), "--init", str(init), "--masks", str(masks), "--name", name]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot create"), res.output
    assert "track " not in res.output and "frames/s" not in res.output  # no progress: nothing was tracked


def test_a_full_disk_is_one_line(tmp_path):
    """Writing into a file system that has no room: the OSError of the write is an OutputError naming the
    output (``/dev/full`` answers every write with ENOSPC)."""
    full = Path("/dev/full")
    if not full.exists():
        pytest.skip("no /dev/full here")

    with pytest.raises(OutputError, match=r"cannot write .*out.*No space left"), atomic_dir(tmp_path / "out") as tmp:
        (tmp / "x").write_text("x")
        with open(full, "wb") as f:
            f.write(np.zeros(1 << 16, dtype=np.uint8).tobytes())
            f.flush()
    assert not list(tmp_path.iterdir())
