"""The stages chained through the CLI, as a user runs them: synth -> ingest -> reference -> ee-tag -> track
-> score."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.geometry import rotation_angle_deg
from robotrack_data.reference import read_reference, read_T_ee_tag
from robotrack_data.tables import column_matrices, read_table


@pytest.mark.slow
def test_synth_ingest_reference_ee_tag_track_score(tmp_path):
    runner = CliRunner()

    def run(*args: str) -> str:
        res = runner.invoke(cli, list(args))
        assert res.exit_code == 0, res.output
        return res.output

    raw = tmp_path / "raw" / "seq"
    run("synth", str(raw), "--frames", "12", "--resolution", "960x540", "--seed", "2")
    seq = tmp_path / "data" / "sequences" / "seq"
    run("ingest", str(raw / "seq"), "--out", str(seq))
    out = run("reference", str(seq), "--jobs", "2")
    assert "detected: left 100.0 %" in out

    ref = read_reference(seq / "reference.parquet")
    truth = read_table(raw / "truth.parquet", "truth")
    valid = np.array(ref.column("valid").to_pylist())
    assert valid.mean() >= 0.9
    err_mm = 1000 * np.linalg.norm(
        column_matrices(ref, "T_cam_tag")[valid, :3, 3] - column_matrices(truth, "T_cam_tag")[valid, :3, 3], axis=1
    )
    assert np.median(err_mm) < 5.0, "540p through H.264: millimetre-level tag positions"

    run("ee-tag", str(seq), "--poses", str(raw / "truth.parquet"), "--out", str(tmp_path / "ee_tag.json"))
    T = read_T_ee_tag(tmp_path / "ee_tag.json")
    T_true = np.array(json.loads((raw / "synth.json").read_text())["T_ee_tag"])
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.003
    assert rotation_angle_deg(T[:3, :3], T_true[:3, :3]) < 1.5, "a 20 px tag at 540p: about 1° per frame"

    T0 = column_matrices(truth, "T_cam_base")[0]
    (tmp_path / "init.json").write_text(json.dumps({"T_cam_base": T0.tolist()}))
    out = run("track", str(seq), "--masks", str(raw / "masks"), "--init", str(tmp_path / "init.json"))
    assert "12 frames" in out
    T_last = column_matrices(truth, "T_cam_base")[-1]  # a reverse run starts from the end's calibration
    (tmp_path / "init_end.json").write_text(json.dumps({"T_cam_base": T_last.tolist()}))
    run("track", str(seq), "--masks", str(raw / "masks"), "--init", str(tmp_path / "init_end.json"), "--reverse")
    for run_name in ("robust-full", "robust-full-rev"):
        run(
            "score",
            str(seq),
            "--track",
            run_name,
            "--ee-tag",
            str(tmp_path / "ee_tag.json"),
            "--truth",
            str(raw / "truth.parquet"),
        )
        summary = json.loads((seq / "scores" / run_name / "summary.json").read_text())
        assert summary["n_valid"] >= 10 and summary["n_frames"] == 12
    errors = read_table(seq / "scores" / "robust-full" / "errors.parquet", "errors")
    trans = np.array(errors.column("trans_err_m").to_pylist())
    assert np.nanmean(trans) < 0.03, "tracking from the true start stays within a few cm on noisy masks"
    summary = json.loads((seq / "scores" / "robust-full" / "summary.json").read_text())
    assert sum(q["n_all"] for q in summary["by_quality"].values()) == 12, "the error by quality flag covers every frame"
    fuse = ["--forward", "robust-full", "--reverse", "robust-full-rev", "--name", "robust-full-fused"]
    out = run("fuse", str(seq), *fuse)
    assert "12 frames" in out
    run("score", str(seq), "--track", "robust-full-fused", "--ee-tag", str(tmp_path / "ee_tag.json"))
    out = run("score", str(tmp_path / "data"), "--tracks", "robust-full", "--fused")
    assert (tmp_path / "data" / "scores" / "tables.md").is_file() and "robust-full-fused" in out

    res = runner.invoke(cli, ["reference", str(seq)])
    assert res.exit_code == 1 and "--force" in res.output
    res = runner.invoke(cli, ["ee-tag", str(seq), "--poses", str(tmp_path / "ee_tag.json"), "--out", "x.json"])
    assert res.exit_code == 1 and "--frames" in res.output


def test_track_refuses_missing_masks(tmp_path):
    from tests.bagfactory import write_bag

    runner = CliRunner()
    bag = write_bag(tmp_path / "bag", frames=4)
    assert runner.invoke(cli, ["ingest", str(bag), "--out", str(tmp_path / "seq")]).exit_code == 0
    (tmp_path / "init.json").write_text(json.dumps({"T_cam_base": np.eye(4).tolist()}))
    (tmp_path / "masks").mkdir()
    res = runner.invoke(
        cli, ["track", str(tmp_path / "seq"), "--masks", str(tmp_path / "masks"), "--init", str(tmp_path / "init.json")]
    )
    assert res.exit_code == 1 and "mask folders" in res.output
    for view in ("left", "right"):
        (tmp_path / "masks" / view).mkdir()
    res = runner.invoke(
        cli, ["track", str(tmp_path / "seq"), "--masks", str(tmp_path / "masks"), "--init", str(tmp_path / "init.json")]
    )
    assert res.exit_code == 1 and "missing or unreadable mask" in res.output
