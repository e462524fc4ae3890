"""rtd score: poses tables, imports / exports, per-frame errors and the paper's statistics."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.geometry import make_T, quat_to_matrix
from robotrack_data.score import (
    ScoreError,
    direction_stats,
    endpoint_error,
    frame_errors,
    pooled_stats,
    poses_table,
    position_stats,
    read_track,
    recall_curve,
    static_stats,
    write_track,
)
from robotrack_data.score.poses import format_stamp, match_stamps, read_tum_file, tum_text
from robotrack_data.tables import column_matrices, column_vectors, read_table

# ------------------------------------------------------------------------------------------------
# statistics on synthetic arrays (hand-computed)


def test_constant_offset_is_pure_bias():
    err = np.tile([0.01, -0.02, 0.03], (50, 1))
    s = position_stats(err)
    assert s["n"] == 50
    for axis, bias in zip("xyz", (1.0, -2.0, 3.0), strict=True):
        a = s["axes"][axis]
        assert a["bias_cm"] == pytest.approx(bias)
        assert a["mae_cm"] == pytest.approx(abs(bias))
        assert a["bias_ratio"] == pytest.approx(1.0)
        assert a["signed_std_cm"] == pytest.approx(0.0, abs=1e-12)
    d = s["err_3d"]
    assert d["mean_cm"] == pytest.approx(np.sqrt(14.0))
    assert d["rmse_cm"] == pytest.approx(np.sqrt(14.0))
    assert d["std_cm"] == pytest.approx(0.0, abs=1e-12)


def test_symmetric_errors_have_no_bias():
    err = np.zeros((4, 3))
    err[:, 0] = [0.01, -0.01, 0.02, -0.02]
    a = position_stats(err)["axes"]["x"]
    assert a["bias_cm"] == pytest.approx(0.0, abs=1e-12)
    assert a["mae_cm"] == pytest.approx(1.5)
    assert a["bias_ratio"] == pytest.approx(0.0, abs=1e-12)
    assert position_stats(err)["axes"]["y"]["bias_ratio"] is None, "no error at all: ratio undefined"


def test_percentages_median_and_nan_rows():
    cm = np.array([0.5, 0.9, 1.0, 2.0, 5.0, 6.0, 10.0, 3.0])
    err = np.zeros((len(cm) + 2, 3))
    err[: len(cm), 2] = -cm / 100
    err[len(cm) :] = np.nan  # frames without a valid reference are skipped
    s = position_stats(err)
    d = s["err_3d"]
    assert s["n"] == 8
    assert d["pct_below_1cm"] == pytest.approx(25.0), "0.5 and 0.9; 1.0 is not below 1 cm"
    assert d["pct_above_5cm"] == pytest.approx(25.0), "6 and 10; 5.0 is not above 5 cm"
    assert d["median_cm"] == pytest.approx(2.5)
    assert d["max_cm"] == pytest.approx(10.0) and d["min_cm"] == pytest.approx(0.5)
    assert d["mean_cm"] == pytest.approx(cm.mean())
    assert d["std_cm"] == pytest.approx(cm.std())
    z = s["axes"]["z"]
    assert z["bias_cm"] == pytest.approx(-cm.mean()) and z["bias_ratio"] == pytest.approx(1.0)
    assert s["axes"]["x"]["pct_below_1cm"] == pytest.approx(100.0)


def test_recall_curve():
    r = recall_curve(np.array([0.0, 0.0]))
    assert len(r["thresholds_cm"]) == 51 and r["thresholds_cm"][-1] == pytest.approx(5.0)
    assert r["auc"] == pytest.approx(1.0)
    assert recall_curve(np.array([10.0]))["auc"] == pytest.approx(0.0)
    r = recall_curve(np.array([1.0, 3.0]))
    t = np.array(r["thresholds_cm"])
    assert r["recall"][int(np.argmin(np.abs(t - 1.0)))] == pytest.approx(0.5), "<= threshold counts"
    assert r["recall"][int(np.argmin(np.abs(t - 3.0)))] == pytest.approx(1.0)
    # recall = 0 below 1, 0.5 on [1, 3), 1 from 3: area (0.5 * 2 + 2) / 5, up to one trapezoid step at each jump
    assert r["auc"] == pytest.approx(3.0 / 5.0, abs=0.011)
    assert recall_curve(np.array([]))["auc"] is None


def test_forward_reverse_combined_pool_frames():
    fwd = [np.array([[0.01, 0, 0]] * 3)]
    rev = [np.array([[0.03, 0, 0]])]
    s = direction_stats(fwd, rev)
    assert s["forward"]["n"] == 3 and s["reverse"]["n"] == 1 and s["combined"]["n"] == 4
    assert s["forward"]["err_3d"]["mean_cm"] == pytest.approx(1.0)
    assert s["reverse"]["err_3d"]["mean_cm"] == pytest.approx(3.0)
    assert s["combined"]["err_3d"]["mean_cm"] == pytest.approx(1.5), "pooled frames, not the mean of means (2)"
    assert s["combined"]["err_3d"]["pct_above_5cm"] == 0.0
    assert pooled_stats([])["n"] == 0 and pooled_stats([])["err_3d"] is None


def test_static_endpoint_errors():
    T_ref = make_T(np.eye(3), [0.1, 0.2, 1.5])
    R = quat_to_matrix(np.array([np.sin(np.radians(1.0)), 0, 0, np.cos(np.radians(1.0))]))  # 2 deg about x
    e = endpoint_error(make_T(R, [0.1, 0.23, 1.5 + 0.04]), T_ref)
    assert e["trans_cm"] == pytest.approx(5.0) and e["rot_deg"] == pytest.approx(2.0)
    s = static_stats([{"trans_cm": 1.0, "rot_deg": 0.5}, {"trans_cm": 3.0, "rot_deg": 1.5}])
    assert s["trans_cm"] == {"mean": 2.0, "std": 1.0, "min": 1.0, "max": 3.0}
    assert s["rot_deg"]["mean"] == pytest.approx(1.0)


def test_frame_errors_hand_computed():
    n = 3
    T_cam_base = np.tile(make_T(np.eye(3), [0.0, 0.0, 2.0]), (n, 1, 1))
    T_base_ee = np.tile(make_T(np.eye(3), [0.1, 0.0, 0.5]), (n, 1, 1))
    T_ee_tag = make_T(np.eye(3), [0.0, 0.05, 0.0])
    T_cam_tag = np.tile(make_T(np.eye(3), [0.1, 0.04, 2.5]), (n, 1, 1))
    fe = frame_errors(np.arange(n), np.arange(n) * 100, T_cam_base, T_base_ee, T_ee_tag, T_cam_tag, [1, 1, 0])
    np.testing.assert_allclose(fe.p_track, [[0.1, 0.05, 2.5]] * n)
    np.testing.assert_allclose(fe.err[:2], [[0.0, 0.01, 0.0]] * 2, atol=1e-12)
    assert np.isnan(fe.err[2]).all() and np.isnan(fe.err_3d[2])
    with pytest.raises(ScoreError, match="T_ee_tag"):
        frame_errors(np.arange(n), np.arange(n), T_cam_base, T_base_ee, np.eye(3), T_cam_tag, [1, 1, 1])


def test_tum_stamps_exact_and_matching(tmp_path):
    assert format_stamp(1_700_000_000_123_456_789) == "1700000000.123456789"
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, 3] = [0.1, 0.2, 0.3]
    stamps = np.array([1_700_000_000_123_456_789, 1_700_000_000_223_456_789])
    path = tmp_path / "t.txt"
    path.write_text(tum_text(stamps, T))
    ns, T2 = read_tum_file(path)
    assert ns.tolist() == stamps.tolist()
    np.testing.assert_allclose(T2, T, atol=1e-15)
    idx = match_stamps(np.array([0, 100, 200]), np.array([190, 10, 104]), 20, "x")
    assert idx.tolist() == [2, 0, 1]
    with pytest.raises(ScoreError, match="no pose within"):
        match_stamps(np.array([0, 100]), np.array([50]), 20, "x")


def test_poses_table_rejects_unknown_diagnostics_and_reads_back(tmp_path):
    T = np.tile(np.eye(4), (2, 1, 1))
    with pytest.raises(ScoreError, match="unknown tracker diagnostics"):
        poses_table([0, 1], [0, 1], T, {"speed": [1, 2]})
    table = poses_table([0, 1], [5, 6], T, {"loss": [0.5, 0.25], "regime": ["stable", "rotation"]})
    write_track(tmp_path / "run", table, {"reverse": True, "format": "rtd"})
    track = read_track(tmp_path / "run")
    assert track.reverse and track.stamp_ns.tolist() == [5, 6]
    assert track.table.column("loss").to_pylist() == [0.5, 0.25]
    assert track.table.column("ms").to_pylist() == [None, None]


# ------------------------------------------------------------------------------------------------
# the CLI chain on one small synthetic sequence (built once)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    runner = CliRunner()
    root = tmp_path_factory.mktemp("score")
    raw = root / "raw" / "seq"
    seq = root / "data" / "sequences" / "seq"
    for args in (
        ["synth", str(raw), "--frames", "12", "--resolution", "960x540", "--seed", "2"],
        ["ingest", str(raw / "seq"), "--out", str(seq)],
        ["reference", str(seq), "--jobs", "2"],
        ["ee-tag", str(seq), "--poses", str(raw / "truth.parquet"), "--out", str(root / "ee_tag.json")],
    ):
        res = runner.invoke(cli, args)
        assert res.exit_code == 0, res.output
    truth = read_table(raw / "truth.parquet", "truth")
    fp = root / "fp"
    fp.mkdir()
    for i, T in zip(truth.column("frame_index").to_pylist(), column_matrices(truth, "T_cam_base"), strict=True):
        (fp / f"{i:06d}.txt").write_text("\n".join(" ".join(f"{v:.17g}" for v in row) for row in T) + "\n")
    return {"root": root, "raw": raw, "seq": seq, "truth": truth, "ee_tag": root / "ee_tag.json", "fp": fp}


def _run(*args: str, code: int = 0) -> str:
    res = CliRunner().invoke(cli, [str(a) for a in args])
    assert res.exit_code == code, res.output
    return res.output


@pytest.mark.slow
def test_truth_track_scores_reference_noise_only(chain):
    seq, truth = chain["seq"], chain["truth"]
    _run("import-poses", "--format", "foundationpose", chain["fp"], seq, "--name", "truth-fp")
    meta = json.loads((seq / "tracks/truth-fp/meta.json").read_text())
    assert meta["format"] == "foundationpose" and meta["reverse"] is False
    out = _run(
        "score", seq, "--track", "truth-fp", "--ee-tag", chain["ee_tag"], "--truth", chain["raw"] / "truth.parquet"
    )
    assert "3D error" in out
    errors = read_table(seq / "scores/truth-fp/errors.parquet", "errors")
    assert max(errors.column("trans_err_m").to_pylist()) < 1e-9
    assert max(errors.column("rot_err_deg").to_pylist()) < 1e-6
    valid = np.array(errors.column("valid").to_pylist())
    assert valid.sum() >= 10
    err_3d = errors.column("err_3d").to_numpy(zero_copy_only=False)
    assert np.isfinite(err_3d[valid]).all() and np.isnan(err_3d[~valid]).all()
    assert np.median(err_3d[valid]) < 0.005, "exact poses: only the reference's millimetre noise remains"
    p_track = column_vectors(errors, "p_track")
    np.testing.assert_allclose(p_track, column_matrices(truth, "T_cam_tag")[:, :3, 3], atol=0.003)

    summary = json.loads((seq / "scores/truth-fp/summary.json").read_text())
    assert summary["n_frames"] == 12 and summary["n_valid"] == int(valid.sum())
    assert summary["dynamic"]["err_3d"]["mean_cm"] < 0.5
    assert summary["static"]["frame_index"] == 11 and summary["static"]["trans_cm"] < 1e-7
    assert summary["pose_vs_truth"]["trans_max_cm"] < 1e-7
    assert "| 3D |" in (seq / "scores/truth-fp/summary.md").read_text()
    _run("score", seq, "--track", "truth-fp", "--ee-tag", chain["ee_tag"], code=1)  # exists without --force


@pytest.mark.slow
def test_tum_round_trip_reverse_and_static_ref(chain):
    seq, root = chain["seq"], chain["root"]
    _run("import-poses", "--format", "foundationpose", chain["fp"], seq, "--name", "rt-src", "--force")
    _run("export-poses", seq, "--track", "rt-src", "--format", "tum", root / "rt.tum")
    _run("import-poses", "--format", "tum", root / "rt.tum", seq, "--name", "rt-rev", "--reverse")
    a, b = read_track(seq / "tracks/rt-src"), read_track(seq / "tracks/rt-rev")
    np.testing.assert_allclose(b.T_cam_base, a.T_cam_base, atol=1e-9, rtol=0)
    assert b.stamp_ns.tolist() == a.stamp_ns.tolist() and b.reverse

    T0 = column_matrices(chain["truth"], "T_cam_base")[0]
    (root / "calib.json").write_text(json.dumps({"T_cam_base": T0.tolist()}))
    _run("score", seq, "--track", "rt-rev", "--ee-tag", chain["ee_tag"], "--static-ref", root / "calib.json", "--plots")
    for name in ("positions.png", "cdf.png"):
        assert (seq / "scores/rt-rev" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((seq / "scores/rt-rev/summary.json").read_text())
    assert summary["reverse"] is True
    assert summary["static"]["frame_index"] == 0, "a reverse run ends on the first frame"
    assert summary["static"]["trans_cm"] < 1e-6
    errors = read_table(seq / "scores/rt-rev/errors.parquet", "errors")
    assert errors.column("trans_err_m").null_count == 12, "no --truth: null pose errors"


@pytest.mark.slow
def test_roboreg_static_import(chain):
    seq, root = chain["seq"], chain["root"]
    T0 = column_matrices(chain["truth"], "T_cam_base")[0]
    np.save(root / "HT.npy", np.linalg.inv(T0))
    _run("import-poses", "--format", "roboreg", root / "HT.npy", seq, "--name", "rr", "--invert")
    np.testing.assert_allclose(read_track(seq / "tracks/rr").T_cam_base, np.tile(T0, (12, 1, 1)), atol=1e-12)
    np.savetxt(root / "HT.csv", T0, delimiter=",")
    _run("import-poses", "--format", "roboreg", root / "HT.csv", seq, "--name", "rr", "--force")
    np.testing.assert_allclose(read_track(seq / "tracks/rr").T_cam_base[5], T0, atol=1e-12)


@pytest.mark.slow
def test_bad_inputs(chain, tmp_path):
    seq, root = chain["seq"], chain["root"]
    # import: wrong shapes, non-rigid matrices, missing frames, stamps off, --invert misuse
    np.save(tmp_path / "bad.npy", np.eye(3))
    assert "4x4" in _run("import-poses", "--format", "roboreg", tmp_path / "bad.npy", seq, "--name", "x", code=1)
    np.save(tmp_path / "scaled.npy", np.diag([2.0, 2.0, 2.0, 1.0]))
    out = _run("import-poses", "--format", "roboreg", tmp_path / "scaled.npy", seq, "--name", "x", code=1)
    assert "not orthonormal" in out
    fp = tmp_path / "fp"
    shutil.copytree(chain["fp"], fp)
    (fp / "000004.txt").unlink()
    out = _run("import-poses", "--format", "foundationpose", fp, seq, "--name", "x", code=1)
    assert "no pose for 1 frames" in out and "[4]" in out
    (fp / "000004.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    assert "16 numbers" in _run("import-poses", "--format", "foundationpose", fp, seq, "--name", "x", code=1)
    (fp / "000004.txt").unlink()
    (fp / "frame4.txt").write_text("")
    assert "named by frame index" in _run("import-poses", "--format", "foundationpose", fp, seq, "--name", "x", code=1)
    (tmp_path / "far.tum").write_text("1.0 0 0 0 0 0 0 1\n")
    assert "no pose within" in _run("import-poses", "--format", "tum", tmp_path / "far.tum", seq, "--name", "x", code=1)
    (tmp_path / "short.tum").write_text("1.0 0 0 0 0 0 1\n")
    assert "7 fields" in _run("import-poses", "--format", "tum", tmp_path / "short.tum", seq, "--name", "x", code=1)
    out = _run("import-poses", "--format", "tum", tmp_path / "far.tum", seq, "--name", "x", "--invert", code=1)
    assert "--invert" in out
    assert not (seq / "tracks/x").exists()

    # score: an ee-tag of the wrong shape, a track of another length, a sequence without reference
    _run("import-poses", "--format", "foundationpose", chain["fp"], seq, "--name", "ok", "--force")
    (tmp_path / "ee3.json").write_text(json.dumps({"T_ee_tag": np.eye(3).tolist()}))
    assert "T_ee_tag" in _run("score", seq, "--track", "ok", "--ee-tag", tmp_path / "ee3.json", code=1)
    write_track(seq / "tracks/short", poses_table([0, 1], [0, 1], np.tile(np.eye(4), (2, 1, 1))), {"reverse": False})
    out = _run("score", seq, "--track", "short", "--ee-tag", chain["ee_tag"], code=1)
    assert "has 2 frames, the sequence 12" in out
    assert "no such track" in _run("score", seq, "--track", "nope", "--ee-tag", chain["ee_tag"], code=1)
    bare = tmp_path / "bare"
    shutil.copytree(seq, bare, ignore=shutil.ignore_patterns("reference.parquet", "scores"))
    out = _run("score", bare, "--track", "ok", "--ee-tag", chain["ee_tag"], code=1)
    assert "reference.parquet is missing" in out
    assert not (bare / "scores").exists()
    assert Path(root).is_dir()


@pytest.mark.slow
def test_dataset_tables_forward_reverse_combined(chain):
    seq, data = chain["seq"], chain["seq"].parent.parent
    _run("import-poses", "--format", "foundationpose", chain["fp"], seq, "--name", "m")
    _run("import-poses", "--format", "foundationpose", chain["fp"], seq, "--name", "m-rev", "--reverse")
    static = chain["root"] / "HT_static.npy"  # this test's own file: tests do not depend on each other's order
    np.save(static, np.linalg.inv(column_matrices(chain["truth"], "T_cam_base")[0]))
    _run("import-poses", "--format", "roboreg", static, seq, "--name", "s", "--invert", "--force")
    _run("score", seq, "--track", "m", "--ee-tag", chain["ee_tag"], "--truth", chain["raw"] / "truth.parquet")
    out = _run("score", data, "--tracks", "m,s", "--ee-tag", chain["ee_tag"], "--plots")
    assert "scored seq/m-rev" in out and "m combined" in out
    doc = json.loads((data / "scores/tables.json").read_text())
    fwd, rev, cmb = (doc["dynamic"]["m"][d] for d in ("forward", "reverse", "combined"))
    assert fwd["n"] == rev["n"] > 0 and cmb["n"] == 2 * fwd["n"], "combined pools the frames of both directions"
    assert cmb["err_3d"]["mean_cm"] == pytest.approx(fwd["err_3d"]["mean_cm"])
    assert doc["dynamic"]["s"]["reverse"]["n"] == 0 and doc["dynamic"]["s"]["combined"]["n"] == fwd["n"]
    st = doc["static"]["m"]
    assert st["forward"]["n"] == 1 and st["reverse"]["n"] == 0, "m-rev was scored without a static reference"
    assert st["combined"]["n"] == 1 and st["combined"]["trans_cm"]["max"] < 1e-6
    assert doc["per_sequence"]["m"]["seq"]["n"] == 2 * fwd["n"]
    md = (data / "scores/tables.md").read_text()
    assert "| m | combined | 3d |" in md and "| seq |" in md
    # s has no reverse run: its forward rows only (the CSV and JSON keep every row)
    assert "| s | forward | 3d |" in md and "| s | reverse |" not in md and "| s | combined |" not in md
    assert "One run per sequence (forward rows only): s." in md
    header = (data / "scores/dynamic.csv").read_text().splitlines()[0]
    assert header.startswith("method,direction,axis,n,mean_cm")
    assert (data / "scores/violin.png").read_bytes()[:4] == b"\x89PNG"
    assert "exists" in _run("score", data, "--tracks", "m", code=1)
    assert "no sequence" in _run("score", data, "--tracks", "nothing", "--force", code=1)
    assert "--track RUN" in _run("score", data, code=1)
    _run("import-poses", "--format", "foundationpose", chain["fp"], seq, "--name", "f-rev")  # no --reverse
    _run("score", seq, "--track", "f-rev", "--ee-tag", chain["ee_tag"])
    assert "reverse flag" in _run("score", data, "--tracks", "f", "--force", code=1)
