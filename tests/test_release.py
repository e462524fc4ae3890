"""rtd release / rtd verify: the release folder, its metadata, hash and schema checks, safe extraction."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.pipeline import LocalExecutor, build_plan, load_pipeline, run_plan
from robotrack_data.release import ReleaseError, make_release, safe_extract, verify_release

INGEST_ONLY = """
rtd_pipeline: 1
name: ingest-only
sources: {dir: sources, require: ["${seq}"]}
stages:
  ingest:
    cmd: rtd ingest ${source}/${seq} --out ${seqdir} --force
    inputs: ["${source}/${seq}"]
    outputs: ["${seqdir}/meta.json", "${seqdir}/frames.parquet", "${seqdir}/video/left.mp4",
              "${seqdir}/video/right.mp4", "${seqdir}/calibration.parquet"]
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A one-sequence dataset (8 stereo frames, 64x48) ingested through `rtd run` (a real `rtd` stage subprocess)."""
    from tests.bagfactory import write_bag

    root = tmp_path_factory.mktemp("release")
    (root / "data" / "sources" / "s1").mkdir(parents=True)
    write_bag(root / "data" / "sources" / "s1" / "s1", frames=8)
    (root / "ingest.yaml").write_text(INGEST_ONLY)
    report = run_plan(build_plan(load_pipeline(root / "ingest.yaml"), root / "data"), LocalExecutor(jobs=1))
    assert report.ok, report.failed
    scores = root / "data" / "scores"
    scores.mkdir()
    (scores / "tables.md").write_text(
        "# Dataset scores\n\n## Static endpoint error\n\n| a | b |\n|---|---|\n| 1 | 2 |\n"
    )
    return root / "data"


def test_release_metadata_and_verify(dataset, tmp_path):
    out = tmp_path / "rel"
    res = CliRunner().invoke(
        cli, ["release", str(dataset), "--version", "1.2.3", "--out", str(out), "--author", "Doe, Jane"]
    )
    assert res.exit_code == 0, res.output
    assert (out / "sequences" / "s1.tar.gz").is_file() and (out / "provenance" / "rtd.lock").is_file()

    sums = dict(reversed(line.split("  ", 1)) for line in (out / "SHA256SUMS").read_text().splitlines())
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {"SHA256SUMS"}
    assert set(sums) == on_disk

    package = json.loads((out / "datapackage.json").read_text())
    assert package["version"] == "1.2.3" and package["contributors"][0]["title"] == "Doe, Jane"
    by_path = {r["path"]: r for r in package["resources"]}
    archive = by_path["sequences/s1.tar.gz"]
    assert archive["hash"] == f"sha256:{sums['sequences/s1.tar.gz']}" and archive["bytes"] > 0
    members = {m["path"]: m for m in archive["rtd:members"]}
    assert set(members) == {"s1/video/left.mp4", "s1/video/right.mp4"}  # the media; tables lie beside it
    assert all(m["hash"].startswith("sha256:") and m["bytes"] > 0 for m in members.values())
    frames = by_path["sequences/s1/frames.parquet"]
    assert frames["type"] == "table" and (out / "sequences" / "s1" / "frames.parquet").is_file()
    fields = {f["name"]: f for f in frames["schema"]["fields"]}
    assert fields["frame_index"]["type"] == "integer" and frames["schema"]["primaryKey"] == ["frame_index"]
    assert fields["stamp_ns"]["rtd:unit"] == "ns"
    calib = {f["name"]: f for f in by_path["sequences/s1/calibration.parquet"]["schema"]["fields"]}
    assert calib["T_cam_left"]["type"] == "any" and calib["T_cam_left"]["rtd:type"] == "transform"
    assert all(r["hash"].startswith("sha256:") for r in package["resources"])
    # frictionless counts no bytes of a parquet file: only the other resources declare them (SHA256SUMS has all)
    assert all(("bytes" in r) == (not r["path"].endswith(".parquet")) for r in package["resources"])
    assert package["rtd:checksums"] == "SHA256SUMS"
    assert "sequences/s1/video/left.mp4" not in by_path

    crois = json.loads((out / "croissant.json").read_text())
    assert crois["conformsTo"] == "http://mlcommons.org/croissant/1.0" and crois["@type"] == "sc:Dataset"
    objects = {d["@id"]: d for d in crois["distribution"]}
    assert objects["sequences/s1.tar.gz"]["sha256"] == sums["sequences/s1.tar.gz"]
    assert objects["frames-files"]["includes"] == ["sequences/*/frames.parquet"]
    assert objects["videos"]["containedIn"] == [{"@id": "sequences/s1.tar.gz"}]
    record_sets = {r["name"]: r for r in crois["recordSet"]}
    assert {"frames", "calibration", "joints"} <= set(record_sets)
    assert record_sets["frames"]["field"][0]["source"]["extract"] == {"column": "frame_index"}

    card = (out / "README.md").read_text()
    front = yaml.safe_load(card.split("---")[1])
    assert front["license"] == "cc-by-4.0" and front["size_categories"] == ["n<1K"]
    assert "| s1 | 8 |" in card and "## Dataset tables" in card
    cff = yaml.safe_load((out / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["version"] == "1.2.3"
    assert cff["authors"] == [{"family-names": "Doe", "given-names": "Jane"}]

    report = verify_release(out)
    assert report.ok, [str(f) for f in report.failures]
    assert report.sequences == 1 and report.videos == 2 and report.tables >= 5
    res = CliRunner().invoke(cli, ["verify", str(out)])
    assert res.exit_code == 0 and "OK" in res.output


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def test_one_flipped_byte_fails_verify_naming_the_file(dataset, tmp_path):
    out = tmp_path / "rel"
    make_release(dataset, "1.0.0", out, layout="folders")
    assert verify_release(out).ok
    video = out / "sequences" / "s1" / "video" / "right.mp4"
    _flip(video, video.stat().st_size // 2)
    res = CliRunner().invoke(cli, ["verify", str(out)])
    assert res.exit_code == 1
    fails = [line for line in res.output.splitlines() if line.startswith("FAIL")]
    assert "FAIL sequences/s1/video/right.mp4: sha256 mismatch" in fails[0]
    assert all("right.mp4" in line for line in fails), fails  # only the damaged file is named

    archived = tmp_path / "rel2"
    make_release(dataset, "1.0.0", archived)
    _flip(archived / "sequences" / "s1.tar.gz", (archived / "sequences" / "s1.tar.gz").stat().st_size // 2)
    failures = [str(f) for f in verify_release(archived).failures]
    assert any(f.startswith("sequences/s1.tar.gz: sha256 mismatch") for f in failures), failures

    table = tmp_path / "rel3"
    make_release(dataset, "1.0.0", table, layout="folders")
    (table / "sequences" / "s1" / "extra.txt").write_text("not in the release\n")
    shutil.copy(dataset / "sequences" / "s1" / "calibration.parquet", table / "sequences" / "s1" / "frames.parquet")
    failures = [str(f) for f in verify_release(table).failures]
    assert "sequences/s1/extra.txt: not listed in SHA256SUMS" in failures
    assert any(f.startswith("sequences/s1/frames.parquet: sha256 mismatch") for f in failures), failures
    assert any(f.startswith("sequences/s1/frames.parquet: table does not match schema frames") for f in failures)


def _crafted(path: Path, member: tarfile.TarInfo, data: bytes = b"x") -> Path:
    with tarfile.open(path, "w:gz") as tar:
        ok = tarfile.TarInfo("seq/fine.txt")
        ok.size = 2
        tar.addfile(ok, io.BytesIO(b"ok"))
        member.size = len(data) if member.isfile() else 0
        tar.addfile(member, io.BytesIO(data) if member.isfile() else None)
    return path


def _link(name: str, target: str, kind: bytes) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = target
    return info


@pytest.mark.parametrize(
    ("member", "why"),
    [
        (tarfile.TarInfo("seq/../../evil.txt"), "'..' in the path"),
        (tarfile.TarInfo("../evil.txt"), "'..' in the path"),
        (tarfile.TarInfo("/tmp/rtd-evil.txt"), "absolute path"),
        (_link("seq/link", "../../outside", tarfile.SYMTYPE), "points outside"),
        (_link("seq/abs", "/etc/passwd", tarfile.SYMTYPE), "link to an absolute path"),
        (_link("seq/hard", "../outside", tarfile.LNKTYPE), "points outside"),
    ],
)
def test_crafted_archive_is_refused(tmp_path, member, why):
    archive = _crafted(tmp_path / "bad.tar.gz", member)
    target = tmp_path / "target" / "inner"
    with pytest.raises(ReleaseError) as err:
        safe_extract(archive, target)
    assert repr(member.name) in str(err.value) and why in str(err.value)
    assert not target.exists(), "nothing is extracted from an archive with one bad member"
    assert not (tmp_path / "target" / "evil.txt").exists() and not (tmp_path / "evil.txt").exists()


def test_verify_names_a_crafted_archive(dataset, tmp_path):
    out = tmp_path / "rel"
    make_release(dataset, "1.0.0", out)
    _crafted(out / "sequences" / "s1.tar.gz", tarfile.TarInfo("../evil.txt"))
    failures = [str(f) for f in verify_release(out).failures]
    assert any(f.startswith("sequences/s1.tar.gz: refused member '../evil.txt'") for f in failures), failures
    assert not (out / "evil.txt").exists()


def test_release_refuses_bad_versions_and_existing_output(dataset, tmp_path):
    with pytest.raises(ReleaseError, match=r"MAJOR\.MINOR\.PATCH"):
        make_release(dataset, "v1", tmp_path / "x")
    (tmp_path / "exists").mkdir()
    res = CliRunner().invoke(cli, ["release", str(dataset), "--version", "1.0.0", "--out", str(tmp_path / "exists")])
    assert res.exit_code == 1 and "--force" in res.output


def test_verify_names_a_video_shorter_than_its_frames_table(dataset, tmp_path):
    from robotrack_data.video import VideoReader, VideoWriter

    data = tmp_path / "data"
    shutil.copytree(dataset / "sequences", data / "sequences")
    video = data / "sequences" / "s1" / "video" / "right.mp4"
    with VideoReader(video) as reader:
        frames = [reader.read(i) for i in range(5)]
        width, height = reader.width, reader.height
    video.unlink()
    with VideoWriter(video, width, height, fps=10.0) as writer:
        for frame in frames:
            writer.write(frame)
    out = tmp_path / "rel"
    make_release(data, "1.0.0", out)
    failures = [str(f) for f in verify_release(out).failures]
    assert failures == ["sequences/s1.tar.gz:s1/video/right.mp4: decodes to 5 frames; frames.parquet has 8"]


def test_a_release_carries_the_depth_a_sequence_kept(synth_small, tmp_path):
    """``rtd ingest --keep-depth``: depth.parquet beside, the PNGs in the archive, all verified."""
    from robotrack_data.ingest import IngestOptions, ingest_bag

    synth, _ = synth_small
    data = tmp_path / "data"
    ingest_bag(synth.bag_path, data / "sequences" / "d1", IngestOptions(keep_depth=True))
    out = tmp_path / "rel"
    make_release(data, "1.0.0", out)
    assert (out / "sequences" / "d1" / "depth.parquet").is_file()
    with tarfile.open(out / "sequences" / "d1.tar.gz") as tar:
        pngs = [m for m in tar.getnames() if m.startswith("d1/depth/") and m.endswith(".png")]
    assert len(pngs) == 12
    report = verify_release(out)
    assert report.ok, report.failures


def _frictionless_validate(release: Path) -> None:
    """``frictionless validate datapackage.json`` in the release folder, as a user runs it: valid, exit 0."""
    proc = subprocess.run(
        [sys.executable, "-m", "frictionless", "validate", "--json", "datapackage.json"],
        cwd=release,
        capture_output=True,
        text=True,
        timeout=300,
    )
    try:
        result = json.loads(proc.stdout)
    except json.JSONDecodeError:
        pytest.fail(f"frictionless gave no report (exit {proc.returncode}): {proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    errors = [
        f"{task['name']}: {e['type']} {e.get('fieldName') or ''} {e['message']}"
        for task in result["tasks"]
        for e in task["errors"]
    ]
    assert result["valid"] and not errors and proc.returncode == 0, errors[:10] or proc.stderr[-2000:]
    assert result["stats"]["tasks"] == len(json.loads((release / "datapackage.json").read_text())["resources"])


@pytest.mark.slow
def test_a_release_passes_the_frictionless_validator(dataset, tmp_path):
    """The reference validator (frictionless-py with its parquet plugin) finds every resource valid, as it is.

    The dataset has what once failed there: parquet tables (their bytes), an integer column with nulls (an
    import's ``iterations``), a table of an older schema version (lacking the later columns) and a scores CSV
    whose method names look like numbers but one.
    """
    pytest.importorskip("frictionless", reason='the reference validator: pip install "frictionless[parquet]"')
    import numpy as np
    import pyarrow.parquet as pq

    from robotrack_data.score.tables import STATIC_FIELDS, rows_csv
    from robotrack_data.tables import load_schema

    data = tmp_path / "data"
    shutil.copytree(dataset, data, ignore=shutil.ignore_patterns(".rtd", "sources"))
    seq = data / "sequences" / "s1"
    T = np.eye(4)
    T[:3, 3] = (0.1, 0.0, 1.0)
    np.savetxt(tmp_path / "T_cam_base.csv", T, delimiter=",")
    res = CliRunner().invoke(
        cli, ["import-poses", "--format", "roboreg", str(tmp_path / "T_cam_base.csv"), str(seq), "--name", "static"]
    )
    assert res.exit_code == 0, res.output
    poses = pq.read_table(seq / "tracks" / "static" / "poses.parquet")
    assert poses.column("iterations").null_count == poses.num_rows, "an integer column with nulls"
    first = [c.name for c in load_schema("poses").columns if c.since is None]
    (seq / "tracks" / "old").mkdir()
    old = poses.select(first).replace_schema_metadata({"rtd_schema": "poses", "rtd_schema_version": "1.0.0"})
    pq.write_table(old, seq / "tracks" / "old" / "poses.parquet")
    shutil.copy(seq / "tracks" / "static" / "meta.json", seq / "tracks" / "old" / "meta.json")
    rows = [{"method": str(i), "direction": "forward", "n": 1, "trans_cm_mean": 0.5} for i in range(30)]
    rows.append({"method": "robust-full", "direction": "forward", "n": 0})
    (data / "scores" / "static.csv").write_text(rows_csv(rows, STATIC_FIELDS))

    for layout in ("archive", "folders"):
        out = tmp_path / f"rel-{layout}"
        make_release(data, "1.0.0", out, layout=layout)
        _frictionless_validate(out)
        report = verify_release(out)
        assert report.ok, [str(f) for f in report.failures]
    package = json.loads((tmp_path / "rel-folders" / "datapackage.json").read_text())
    by_path = {r["path"]: r for r in package["resources"]}
    assert "sequences/s1/video/left.mp4" in by_path and by_path["sequences/s1/video/left.mp4"]["bytes"] > 0
    old_schema = by_path["sequences/s1/tracks/old/poses.parquet"]["schema"]
    assert [f["name"] for f in old_schema["fields"]] == first and old_schema["rtd:schema_version"] == "1.0.0"
    fields = {f["name"]: f for f in by_path["sequences/s1/tracks/static/poses.parquet"]["schema"]["fields"]}
    assert fields["iterations"]["type"] == "number" and fields["iterations"]["rtd:type"] == "int64"
    assert fields["frame_index"]["type"] == "integer"
    static = {f["name"]: f["type"] for f in by_path["scores/static.csv"]["schema"]["fields"]}
    assert static["method"] == "string" and static["n"] == "integer" and static["rot_deg_max"] == "number"


def test_verify_needs_the_sha256_and_bytes_of_every_resource(dataset, tmp_path):
    """A datapackage resource without its sha256, or without bytes where frictionless counts them, fails."""
    out = tmp_path / "rel"
    make_release(dataset, "1.0.0", out, layout="folders")
    path = out / "datapackage.json"
    package = json.loads(path.read_text())
    for r in package["resources"]:
        if r["path"] == "sequences/s1/meta.json":
            del r["bytes"]
        if r["path"] == "sequences/s1/frames.parquet":
            del r["hash"]
    path.write_text(json.dumps(package, indent=2) + "\n")
    failures = [str(f) for f in verify_release(out).failures]
    assert "sequences/s1/meta.json: datapackage.json declares no sha256 or no bytes of it" in failures
    assert "sequences/s1/frames.parquet: datapackage.json declares no sha256 or no bytes of it" in failures
    assert any(f.startswith("datapackage.json: sha256 mismatch") for f in failures), failures


@pytest.mark.parametrize("layout", ["archive", "folders"])
def test_a_release_is_readable_by_others(dataset, tmp_path, layout):
    """Under the usual umask 022 every file of a release is 0644 and every folder 0755 (not the temporaries'
    private 0600 / 0700), the archives' members included."""
    import stat
    import tarfile

    old = os.umask(0o022)
    try:
        out = make_release(dataset, "1.0.0", tmp_path / layout, layout=layout).out
    finally:
        os.umask(old)
    modes = {p: stat.S_IMODE(p.stat().st_mode) for p in [out, *out.rglob("*")]}
    assert {m for p, m in modes.items() if p.is_dir()} == {0o755}
    assert {m for p, m in modes.items() if p.is_file()} == {0o644}
    for archive in out.rglob("*.tar.gz"):
        with tarfile.open(archive) as tar:
            assert all(m.mode & 0o044 == 0o044 for m in tar.getmembers()), archive
