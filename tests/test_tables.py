"""Versioned parquet tables and atomic outputs."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from robotrack_data.atomic import atomic_dir, atomic_path, write_json_atomic
from robotrack_data.errors import OutputExistsError, SchemaError
from robotrack_data.tables import (
    available_schemas,
    build_table,
    column_matrices,
    column_vectors,
    load_schema,
    parse_schema,
    read_table,
    write_table,
)


def _truth_columns(n: int = 3) -> dict[str, object]:
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return {
        "frame_index": np.arange(n),
        "stamp_ns": 1_700_000_000_000_000_000 + np.arange(n) * 100_000_000,
        "phase": ["static_start"] * n,
        "T_cam_base": T,
        "T_cam_tag": T,
        "T_world_cam": T,
        "T_world_base": T,
        "tag_corners_left": rng.uniform(0, 100, (n, 8)),
        "tag_corners_right": rng.uniform(0, 100, (n, 8)),
        "tag_visible_left": [True] * n,
        "tag_visible_right": [False] * n,
        "robot_pixels_left": [10] * n,
        "robot_pixels_right": [11] * n,
        "occluded_fraction_left": [0.0] * n,
        "occluded_fraction_right": [0.0] * n,
    }


def test_every_shipped_schema_parses():
    names = available_schemas()
    assert "truth" in names
    for name in names:
        schema = load_schema(name)
        assert schema.name == name
        assert all(c.description for c in schema.columns)


def test_roundtrip_keeps_matrices_row_major(tmp_path):
    cols = _truth_columns()
    path = write_table(tmp_path / "truth.parquet", "truth", cols)
    table = read_table(path, "truth")
    np.testing.assert_array_equal(column_matrices(table, "T_cam_base"), cols["T_cam_base"])
    np.testing.assert_array_equal(column_vectors(table, "tag_corners_left"), cols["tag_corners_left"])
    # row-major: element 3 of the stored list is the x translation
    assert table.column("T_cam_base")[0].as_py()[3] == cols["T_cam_base"][0, 0, 3]
    meta = pq.read_schema(path).metadata
    assert meta[b"rtd_schema"] == b"truth" and meta[b"rtd_schema_version"] == b"1.0.0"


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda c: c.pop("phase"), "missing columns"),
        (lambda c: c.update(extra=[1, 2, 3]), "unexpected columns"),
        (lambda c: c.update(T_cam_base=np.zeros((3, 3, 3))), "16 values"),
        (lambda c: c["tag_corners_left"].__setitem__((1, 2), np.nan), "NaN"),
        (lambda c: c.update(frame_index=[0, 0, 1]), "not unique"),
        (lambda c: c.update(phase=["a", None, "b"]), "missing values"),
        (lambda c: c.update(robot_pixels_left=[1, 2]), "differ in length"),
    ],
)
def test_write_rejects_bad_tables(tmp_path, mutate, message):
    cols = _truth_columns()
    mutate(cols)
    with pytest.raises(SchemaError, match=message):
        write_table(tmp_path / "t.parquet", "truth", cols)
    assert not list(tmp_path.iterdir()), "a rejected table must leave nothing behind"


def test_read_rejects_foreign_and_newer_tables(tmp_path):
    plain = tmp_path / "plain.parquet"
    pq.write_table(pa.table({"x": [1]}), plain)
    with pytest.raises(SchemaError, match="expected 'truth'"):
        read_table(plain, "truth")
    table = build_table("truth", _truth_columns())
    newer = table.replace_schema_metadata({"rtd_schema": "truth", "rtd_schema_version": "1.9.0"})
    pq.write_table(newer, tmp_path / "newer.parquet")
    with pytest.raises(SchemaError, match="not readable"):
        read_table(tmp_path / "newer.parquet", "truth")
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(SchemaError, match="not a readable parquet"):
        read_table(tmp_path / "junk.parquet", "truth")
    with pytest.raises(SchemaError, match="no such table"):
        read_table(tmp_path / "absent.parquet", "truth")


def test_read_validates_content(tmp_path):
    table = build_table("truth", _truth_columns())
    tampered = table.set_column(0, "frame_index", pa.array([0, 0, 0], pa.int64()))
    pq.write_table(tampered, tmp_path / "dup.parquet")
    with pytest.raises(SchemaError, match="not unique"):
        read_table(tmp_path / "dup.parquet", "truth")


def test_schema_documents_are_checked():
    with pytest.raises(SchemaError, match="unknown column type"):
        parse_schema(
            {
                "name": "x",
                "version": "1.0.0",
                "description": "d",
                "columns": [{"name": "a", "type": "complex", "description": "d"}],
            }
        )
    with pytest.raises(SchemaError, match="bad schema version"):
        parse_schema({"name": "x", "version": "1", "description": "d", "columns": []})
    with pytest.raises(SchemaError, match="no schema named"):
        load_schema("does-not-exist")


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("killed")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_refuses_existing_and_replaces_with_force(tmp_path):
    out = tmp_path / "seq"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("1")
    with pytest.raises(OutputExistsError, match="force=True"), atomic_dir(out):
        pass
    with pytest.raises(RuntimeError), atomic_dir(out, force=True) as tmp:
        (tmp / "b.txt").write_text("2")
        raise RuntimeError("killed")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"], "a failed rerun keeps the old output"
    with atomic_dir(out, force=True) as tmp:
        (tmp / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]


def test_json_is_stable(tmp_path):
    write_json_atomic(tmp_path / "a.json", {"b": 1, "a": [1.5]})
    assert json.loads((tmp_path / "a.json").read_text()) == {"a": [1.5], "b": 1}
    assert (tmp_path / "a.json").read_text().startswith('{\n  "a"')


def test_killed_runs_leave_partials_that_the_next_run_removes(tmp_path):
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    stale = tmp_path / f".seq.{dead_pid}.abc123.partial"
    stale.mkdir()
    (stale / "frames.parquet").write_bytes(b"half")
    live = tmp_path / f".seq.{os.getpid()}.def456.partial"
    live.mkdir()
    with atomic_dir(tmp_path / "seq") as tmp:
        (tmp / "ok").write_text("1")
    assert not stale.exists(), "the killed run's temporary is removed"
    assert live.exists(), "a running process's temporary is kept"
    assert (tmp_path / "seq" / "ok").is_file()


def test_transform_json_round_trip_and_errors(tmp_path):
    from robotrack_data.transform_json import TransformFileError, read_transform_json, write_transform_json

    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 1.5]
    write_transform_json(tmp_path / "calib.json", "T_cam_base", T, extra={"frames": [0, 1]})
    np.testing.assert_array_equal(read_transform_json(tmp_path / "calib.json", "T_cam_base"), T)
    assert json.loads((tmp_path / "calib.json").read_text())["frames"] == [0, 1]
    with pytest.raises(OutputExistsError):
        write_transform_json(tmp_path / "calib.json", "T_cam_base", T)
    with pytest.raises(TransformFileError, match="'T_ee_tag'"):
        read_transform_json(tmp_path / "calib.json", "T_ee_tag")
    (tmp_path / "bad.json").write_text(json.dumps({"T_cam_base": (2 * np.eye(4)).tolist()}))
    with pytest.raises(TransformFileError, match="T_cam_base"):
        read_transform_json(tmp_path / "bad.json", "T_cam_base")


def test_columns_added_in_a_minor_version_read_as_null_from_older_files(tmp_path):
    from robotrack_data.tables.schema import parse_schema

    doc = {
        "name": "t",
        "version": "1.2.0",
        "description": "d",
        "columns": [
            {"name": "a", "type": "int64", "description": "x"},
            {"name": "b", "type": "float64", "description": "x", "nullable": True, "since": "1.2.0"},
        ],
    }
    assert parse_schema(doc).column("b").since == "1.2.0"
    with pytest.raises(SchemaError, match="must be nullable"):
        parse_schema({**doc, "columns": [doc["columns"][0], {**doc["columns"][1], "nullable": False}]})
    with pytest.raises(SchemaError, match="not in this major"):
        parse_schema({**doc, "columns": [doc["columns"][0], {**doc["columns"][1], "since": "1.3.0"}]})
