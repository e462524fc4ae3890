"""The JSON sidecars' schemas (``schemas/sidecars/``): valid JSON Schemas, met by every writer's real output, and
readers that refuse a file that does not match (naming the property) or is of a newer major format version."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator

from robotrack_data.errors import SidecarError, TransformFileError
from robotrack_data.sidecars import SIDECARS, read_sidecar, sidecar_schema, write_sidecar

ROOT = Path(__file__).resolve().parents[1]


def _described(schema: dict, where: str) -> list[str]:
    """The properties (at any depth) without a description."""
    missing = []
    for name, sub in schema.get("properties", {}).items():
        if "description" not in sub:
            missing.append(f"{where}.{name}")
        missing += _described(sub, f"{where}.{name}")
    return missing


def test_every_sidecar_has_a_valid_schema_shipped_with_the_package():
    on_disk = sorted(p.stem for p in (ROOT / "schemas" / "sidecars").glob("*.json"))
    assert on_disk == sorted(SIDECARS)
    shipped = resources.files("robotrack_data.schemas") / "sidecars"
    assert sorted(p.name.removesuffix(".json") for p in shipped.iterdir() if p.name.endswith(".json")) == on_disk
    for kind in SIDECARS:
        schema = sidecar_schema(kind)
        Draft202012Validator.check_schema(schema)
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert schema["$id"].endswith(kind) and schema["title"] and schema["description"]
        assert "additionalProperties" in schema, kind
        assert not _described(schema, kind)


def test_table_schemas_are_listed_without_the_sidecars():
    from robotrack_data.tables import available_schemas

    assert "sidecars" not in available_schemas()
    assert available_schemas() == sorted(p.stem for p in (ROOT / "schemas").glob("*.json"))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """A synthetic recording (synth.json) ingested (meta.json)."""
    from robotrack_data.ingest import ingest_bag
    from robotrack_data.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("sidecars")
    synth = synthesize(root / "raw", SynthConfig(frames=8, width=160, height=90, seed=5))
    ingest_bag(synth.bag_path, root / "seq")
    return synth, root / "seq"


def test_synth_and_ingest_outputs_validate(sequence):
    from robotrack_data.sequence import Sequence

    synth, seq_dir = sequence
    read_sidecar(synth.out_dir / "synth.json", "synth", error=SidecarError)
    meta = read_sidecar(seq_dir / "meta.json", "sequence", error=SidecarError)
    assert Sequence.open(seq_dir).meta == meta


def test_track_meta_is_written_valid_and_read_typed(sequence, tmp_path):
    from robotrack_data.formats import TRACK_FORMAT_VERSION
    from robotrack_data.score import read_track
    from robotrack_data.score.errors import ScoreError
    from robotrack_data.score.stage import import_track
    from robotrack_data.sequence import Sequence

    _, seq_dir = sequence
    seq = Sequence.open(seq_dir)
    tum = tmp_path / "poses.tum"
    stamps = seq.stamps_ns
    tum.write_text("".join(f"{s / 1e9:.9f} 0.1 0.2 1.5 0 0 0 1\n" for s in stamps))
    out = import_track(seq, "tum", tum, "imported")
    meta = read_track(out).meta
    assert meta["format_version"] == TRACK_FORMAT_VERSION and meta["reverse"] is False
    doc = json.loads((out / "meta.json").read_text())

    (out / "meta.json").write_text(json.dumps({**doc, "reverse": "yes"}))
    with pytest.raises(ScoreError, match=r"meta\.json: not a valid .* at property reverse: 'yes' is not of type"):
        read_track(out)
    (out / "meta.json").write_text(json.dumps({k: v for k, v in doc.items() if k != "reverse"}))
    with pytest.raises(ScoreError, match="'reverse' is a required property"):
        read_track(out)
    (out / "meta.json").write_text(json.dumps({**doc, "format_version": "2.0.0"}))
    with pytest.raises(ScoreError, match=r"format version 2\.0\.0 is newer than this rtd reads"):
        read_track(out)
    older = {k: v for k, v in doc.items() if k != "format_version"}  # written before versioning
    (out / "meta.json").write_text(json.dumps(older))
    assert read_track(out).meta == older


def test_a_sequence_meta_of_a_wrong_type_is_refused_naming_the_property(tmp_path):
    from robotrack_data.sequence import Sequence, SequenceError

    (tmp_path / "video").mkdir()
    for name in ("frames.parquet", "calibration.parquet", "video/left.mp4", "video/right.mp4"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "meta.json").write_text(json.dumps({"format": "rtd-sequence", "frames": {"count": "12"}}))
    with pytest.raises(SequenceError, match=r"meta\.json: not a valid .* at property frames\.count: '12' is not"):
        Sequence.open(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"format": "rtd-sequence", "frames": {"count": 12}}))
    assert Sequence.open(tmp_path).meta["frames"]["count"] == 12  # no format_version: an older sequence
    # a newer minor version's key (or a user's) is read; the same key is refused where rtd writes the file
    newer = {"format": "rtd-sequence", "format_version": "1.99.0", "frames": {"count": 12}, "added_later": [1]}
    (tmp_path / "meta.json").write_text(json.dumps(newer))
    assert Sequence.open(tmp_path).meta["added_later"] == [1]
    with pytest.raises(SidecarError, match="'added_later' was unexpected"):
        write_sidecar(tmp_path / "written.json", newer, "sequence")


def test_transform_files_calibration_and_ee_tag(tmp_path):
    from robotrack_data.reference import write_T_ee_tag
    from robotrack_data.transform_json import read_transform_json, write_transform_json
    from tracking.errors import TrackError
    from tracking.occluders import read_tag_plate
    from tracking.run import init_provenance, read_edge_bias

    T = np.eye(4)
    path = write_T_ee_tag(tmp_path / "ee_tag.json", T, extra={"ee_link": "link_ee", "frames": [0, 1]})
    doc = read_sidecar(path, "ee_tag", error=SidecarError)
    assert doc["format"] == "rtd-ee-tag" and doc["format_version"] == 1
    assert read_tag_plate(path, default_link="other").link == "link_ee"
    (tmp_path / "new.json").write_text(json.dumps({**doc, "format_version": 2}))
    with pytest.raises(TransformFileError, match="newer than this rtd reads"):
        read_transform_json(tmp_path / "new.json", "T_ee_tag")

    calib = {"format": "rtd-calibration", "format_version": 1, "edge_bias_px": 0.5}
    calib["edge_bias"] = {"resolution": [64, 36]}
    write_transform_json(tmp_path / "calib.json", "T_cam_base", T, extra=calib)
    assert read_edge_bias(tmp_path / "calib.json") == (0.5, 64)
    assert init_provenance(tmp_path / "calib.json")["kind"] == "calibration"
    (tmp_path / "bad.json").write_text(json.dumps({**calib, "T_cam_base": T.tolist(), "edge_bias_px": "0.5"}))
    with pytest.raises(TrackError, match=r"bad\.json: not a valid .* at property edge_bias_px"):
        read_edge_bias(tmp_path / "bad.json")
    with pytest.raises(SidecarError, match="property frames"):  # a writer's bug: nothing written
        write_transform_json(tmp_path / "c2.json", "T_cam_base", T, extra={**calib, "frames": "all"})
    assert not (tmp_path / "c2.json").exists()


def test_the_lock_file_round_trips_and_a_newer_one_is_refused(tmp_path):
    from robotrack_data.pipeline.errors import LockFileError
    from robotrack_data.pipeline.lock import LOCK_NAME, LockFile

    lock = LockFile.read(tmp_path)
    lock.stages["s@x"] = {"stage": "s", "cmd": "rtd s", "env": {}, "params": {"a": 1}, "inputs": {"i": None}}
    lock.write()
    assert LockFile.read(tmp_path).stages == lock.stages
    doc = json.loads((tmp_path / LOCK_NAME).read_text())
    (tmp_path / LOCK_NAME).write_text(json.dumps({**doc, "rtd_lock": 2}))
    with pytest.raises(LockFileError, match="format version 2 is newer than this rtd reads"):
        LockFile.read(tmp_path)
    (tmp_path / LOCK_NAME).write_text(json.dumps({**doc, "stages": {"s@x": {"seconds": "long"}}}))
    with pytest.raises(LockFileError, match=r"property stages\.s@x\.seconds"):
        LockFile.read(tmp_path)


def test_write_sidecar_keeps_the_formatting_and_refuses_a_bad_document(tmp_path):
    doc = {"format": "rtd-report", "runs": [], "notes": ["b", "a"]}
    write_sidecar(tmp_path / "report.json", doc, "report")
    assert (tmp_path / "report.json").read_text() == json.dumps(doc, indent=2, sort_keys=True) + "\n"
    with pytest.raises(SidecarError, match="at the top level: Additional properties are not allowed"):
        write_sidecar(tmp_path / "r2.json", {**doc, "surprise": 1}, "report")
    assert not (tmp_path / "r2.json").exists()


def test_an_overlay_json_of_a_newer_rtd_is_not_current(tmp_path):
    from robotrack_data.report.overlay import overlay_is_current

    (tmp_path / "poses.parquet").write_bytes(b"x")
    from robotrack_data.pipeline.hashing import sha256_file

    doc = {"format": "rtd-overlay", "format_version": "1.0.0", "poses_sha256": sha256_file(tmp_path / "poses.parquet")}
    (tmp_path / "overlay.json").write_text(json.dumps(doc))
    assert overlay_is_current(tmp_path)
    (tmp_path / "overlay.json").write_text(json.dumps({**doc, "format_version": "2.0.0"}))
    assert not overlay_is_current(tmp_path)
