"""rtd run / rtd status: pipeline files, planning, the lock (skip, rerun, resume), executors, DVC export.

The lock logic is tested on a toy pipeline whose stages are small python commands (cheap); the shipped
pipelines are checked as plans; `make demo` runs pipelines/default.yaml end to end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.pipeline import (
    LocalExecutor,
    PipelineError,
    build_plan,
    dvc_document,
    export_dvc,
    load_pipeline,
    plan_status,
    run_plan,
)

ROOT = Path(__file__).resolve().parents[1]

# A stage command: sums the integers in its input files, times --mul, plus --add; writes OUT atomically and
# appends its output name to calls.log in the working directory (the dataset) so tests can count runs.
TOOL = """
import argparse, os, signal, sys, time
from pathlib import Path
p = argparse.ArgumentParser()
p.add_argument("out"); p.add_argument("inputs", nargs="*")
p.add_argument("--mul", type=int, default=1); p.add_argument("--add", type=int, default=0)
p.add_argument("--sleep-once", default=None, help="MARKER: the first time (no MARKER yet), wait 60 s first")
p.add_argument("--die-once", default=None, help="MARKER: the first time, write half a temp file and SIGKILL itself")
a = p.parse_args()
total = sum(int(Path(f).read_text().split()[0]) for f in a.inputs) * a.mul + a.add
out = Path(a.out); out.parent.mkdir(parents=True, exist_ok=True)
with open("calls.log", "a") as log:
    log.write(a.out + "\\n")
if a.sleep_once and not Path(a.sleep_once).exists():
    Path(a.sleep_once).write_text(str(os.getpid()))
    time.sleep(60)
tmp = out.with_name("." + out.name + f".{os.getpid()}.x.partial")
tmp.write_text(f"{total}\\n")
if a.die_once and not Path(a.die_once).exists():
    Path(a.die_once).write_text("died")
    os.kill(os.getpid(), signal.SIGKILL)
os.replace(tmp, out)
"""

PIPELINE = """
rtd_pipeline: 1
name: toy
sources: {dir: src, require: [value.txt]}
axes:
  k: [1, 2]
stages:
  gen:
    cmd: python ${tool} ${seqdir}/gen.txt ${source}/value.txt --mul ${params.scale} EXTRA_GEN
    params: {scale: 10}
    inputs: ["${source}/value.txt"]
    outputs: ["${seqdir}/gen.txt"]
  times:
    foreach: [sequence, k]
    cmd: python ${tool} ${seqdir}/k${k}.txt ${seqdir}/gen.txt --mul ${k} --add ${params.offset} EXTRA_TIMES
    params: {offset: 0}
    inputs: ["${seqdir}/gen.txt"]
    outputs: ["${seqdir}/k${k}.txt"]
  total:
    foreach: []
    cmd: python ${tool} total.txt ${inputs}
    inputs: ["${seqdir}/k${k}.txt"]
    outputs: [total.txt]
"""


def write_toy(root: Path, *, scale: int = 10, offset: int = 0, extra_gen: str = "", extra_times: str = "") -> Path:
    """The toy pipeline and its sources (a: 1, b: 2) under ``root``; returns the pipeline path."""
    tool = root / "tool.py"
    tool.write_text(TOOL)
    for name, value in (("a", 1), ("b", 2)):
        (root / "data" / "src" / name).mkdir(parents=True, exist_ok=True)
        src = root / "data" / "src" / name / "value.txt"
        if not src.exists():
            src.write_text(f"{value}\n")
    inputs = " ".join(f"sequences/{s}/k{k}.txt" for s in "ab" for k in (1, 2))
    text = (
        PIPELINE.replace("${tool}", str(tool))
        .replace("${inputs}", inputs)
        .replace("scale: 10", f"scale: {scale}")
        .replace("offset: 0", f"offset: {offset}")
        .replace("EXTRA_GEN", extra_gen)
        .replace("EXTRA_TIMES", extra_times)
    )
    path = root / "toy.yaml"
    path.write_text(text)
    return path


def run_toy(root: Path, pipeline: Path, *, jobs: int = 2, force: bool = False):
    plan = build_plan(load_pipeline(pipeline), root / "data")
    return run_plan(plan, LocalExecutor(jobs=jobs), force=force)


def calls(root: Path) -> list[str]:
    log = root / "data" / "calls.log"
    return log.read_text().split() if log.exists() else []


def value(root: Path, rel: str) -> int:
    return int((root / "data" / rel).read_text())


def expected_total(scale: int = 10, offset: int = 0) -> int:
    return sum((v * scale) * k + offset for v in (1, 2) for k in (1, 2))


def test_second_run_runs_nothing(tmp_path):
    pipeline = write_toy(tmp_path)
    first = run_toy(tmp_path, pipeline)
    assert first.ok and len(first.ran) == 2 + 4 + 1 and not first.skipped
    assert value(tmp_path, "sequences/b/k2.txt") == 40
    assert value(tmp_path, "total.txt") == expected_total()
    n_calls = len(calls(tmp_path))
    lock = json.loads((tmp_path / "data" / "rtd.lock").read_text())
    assert set(lock["stages"]) == {"gen@a", "gen@b", "times@a,1", "times@a,2", "times@b,1", "times@b,2", "total"}
    assert lock["stages"]["gen@a"]["params"] == {"scale": 10}
    assert lock["stages"]["gen@a"]["rtd_version"]

    second = run_toy(tmp_path, pipeline)
    assert second.ran == [] and len(second.skipped) == 7
    assert len(calls(tmp_path)) == n_calls, "nothing ran"
    assert all(s.state == "up to date" for s in plan_status(build_plan(load_pipeline(pipeline), tmp_path / "data")))


def test_changing_one_parameter_reruns_only_what_depends_on_it(tmp_path):
    run_toy(tmp_path, write_toy(tmp_path))
    pipeline = write_toy(tmp_path, offset=5)  # a parameter of `times` only
    status = plan_status(build_plan(load_pipeline(pipeline), tmp_path / "data"))
    todo = {s.instance.id: s.reason for s in status if s.state == "will run"}
    assert set(todo) == {"times@a,1", "times@a,2", "times@b,1", "times@b,2", "total"}
    assert todo["times@a,1"] == "params changed: offset 0 -> 5"
    before = len(calls(tmp_path))
    report = run_toy(tmp_path, pipeline)
    assert sorted(report.ran) == sorted(todo) and sorted(report.skipped) == ["gen@a", "gen@b"]
    assert len(calls(tmp_path)) == before + 5
    assert value(tmp_path, "total.txt") == expected_total(offset=5)

    pipeline = write_toy(tmp_path, scale=3, offset=5)  # upstream parameter: everything below reruns
    report = run_toy(tmp_path, pipeline)
    assert len(report.ran) == 7 and value(tmp_path, "total.txt") == expected_total(scale=3, offset=5)


def test_changed_input_deleted_output_and_force(tmp_path):
    pipeline = write_toy(tmp_path)
    run_toy(tmp_path, pipeline)
    (tmp_path / "data" / "src" / "a" / "value.txt").write_text("7\n")
    report = run_toy(tmp_path, pipeline)
    assert sorted(report.ran) == ["gen@a", "times@a,1", "times@a,2", "total"]
    assert value(tmp_path, "total.txt") == 70 * 3 + 20 * 3

    # a deleted output reruns its stage; the same bytes again leave the downstream stage up to date
    (tmp_path / "data" / "sequences" / "b" / "k1.txt").unlink()
    status = {s.instance.id: s.reason for s in plan_status(build_plan(load_pipeline(pipeline), tmp_path / "data"))}
    assert status["times@b,1"] == "output missing: sequences/b/k1.txt"
    report = run_toy(tmp_path, pipeline)
    assert report.ran == ["times@b,1"] and "total" in report.skipped

    # an output edited by hand is not trusted
    (tmp_path / "data" / "total.txt").write_text("0\n")
    assert run_toy(tmp_path, pipeline).ran == ["total"]
    assert value(tmp_path, "total.txt") == 70 * 3 + 20 * 3
    assert len(run_toy(tmp_path, pipeline, force=True).ran) == 7


def test_stage_killed_mid_write_then_rerun_completes(tmp_path):
    marker = tmp_path / "died"
    pipeline = write_toy(tmp_path, extra_times=f"--die-once {marker}")
    report = run_toy(tmp_path, pipeline, jobs=1)
    assert [f[0] for f in report.failed] == ["times@a,1"] and "exit code -9" in report.failed[0][1]
    assert report.blocked == ["total"]
    assert not (tmp_path / "data" / "sequences" / "a" / "k1.txt").exists(), "no half output"
    lock = json.loads((tmp_path / "data" / "rtd.lock").read_text())
    assert "times@a,1" not in lock["stages"] and "gen@a" in lock["stages"]

    before = len(calls(tmp_path))
    report = run_toy(tmp_path, pipeline, jobs=1)
    assert report.ok and sorted(report.ran) == ["times@a,1", "total"]
    assert len(calls(tmp_path)) == before + 2
    assert value(tmp_path, "total.txt") == expected_total()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0] != "Z" if Path("/proc").is_dir() else True


def test_runner_killed_mid_stage_resumes(tmp_path):
    """SIGKILL `rtd run` alone while a stage runs: the stage is ended with it, the dataset stays locked until the
    stage is gone, and the next run does only what was left."""
    from robotrack_data.pipeline.errors import LockFileError
    from robotrack_data.pipeline.lock import dataset_mutex

    marker = tmp_path / "started"
    pipeline = write_toy(tmp_path, extra_times=f"--sleep-once {marker}")
    cmd = [sys.executable, "-m", "robotrack_data.cli.main", "run", str(pipeline), "--data", str(tmp_path / "data")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not (marker.exists() and marker.read_text().isdigit()):
            assert proc.poll() is None, "rtd run ended before the slow stage started"
            assert time.monotonic() < deadline, "the slow stage never started"
            time.sleep(0.05)
    finally:
        proc.kill()  # the runner only: its stage is in a group of its own
        proc.wait()
    stage = int(marker.read_text())
    deadline = time.monotonic() + 10
    while True:  # the lock is held exactly as long as the stage lives
        alive = _alive(stage)
        try:
            with dataset_mutex(tmp_path / "data"):
                assert not alive, "the dataset lock was free while the killed runner's stage still ran"
                break
        except LockFileError:
            assert time.monotonic() < deadline, "the killed runner's stage is still running after 10 s"
            time.sleep(0.05)
    assert not _alive(stage)
    lock = json.loads((tmp_path / "data" / "rtd.lock").read_text())  # whole JSON: written atomically
    assert {"gen@a", "gen@b"} <= set(lock["stages"]) and "total" not in lock["stages"]
    done_before = set(lock["stages"])

    report = run_toy(tmp_path, pipeline)
    assert report.ok
    assert set(report.skipped) == done_before and "total" in report.ran
    assert value(tmp_path, "total.txt") == expected_total()
    assert run_toy(tmp_path, pipeline).ran == []


def test_a_second_runner_on_one_dataset_is_refused(tmp_path):
    from robotrack_data.pipeline.lock import dataset_mutex

    pipeline = write_toy(tmp_path)
    (tmp_path / "data").mkdir(exist_ok=True)
    with dataset_mutex(tmp_path / "data"):
        res = CliRunner().invoke(cli, ["run", str(pipeline), "--data", str(tmp_path / "data")])
    assert res.exit_code == 1 and res.output.strip().splitlines() == [
        f"error: {tmp_path / 'data'}: another rtd run is working on this dataset"
    ], res.output
    assert not (tmp_path / "data" / "rtd.lock").exists()


def test_a_dataset_that_cannot_be_written_is_one_line(tmp_path, make_unwritable):
    pipeline = write_toy(tmp_path)
    make_unwritable(tmp_path / "ro")
    args = ["run", str(pipeline), "--data", str(tmp_path / "ro" / "data"), "--sources", str(tmp_path / "data" / "src")]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and res.output.startswith("error: cannot write the dataset"), res.output
    assert len(res.output.strip().splitlines()) == 1


def test_interrupted_runner_ends_its_stages(tmp_path):
    """Ctrl-C reaches only the runner (its stages are in groups of their own): it ends them, then exits 130."""
    marker = tmp_path / "started"
    pipeline = write_toy(tmp_path, extra_times=f"--sleep-once {marker}")
    cmd = [sys.executable, "-m", "robotrack_data.cli.main", "run", str(pipeline), "--data", str(tmp_path / "data")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 60
    while not (marker.exists() and marker.read_text().isdigit()):
        assert proc.poll() is None and time.monotonic() < deadline, "the slow stage never started"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 130, out
    assert not _alive(int(marker.read_text()))
    assert b"Traceback" not in out


def test_cli_run_status_dry_run_and_failure(tmp_path):
    pipeline = write_toy(tmp_path)
    runner = CliRunner()
    data = str(tmp_path / "data")
    res = runner.invoke(cli, ["run", str(pipeline), "--data", data, "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "never ran" in res.output and "7 to run" in res.output
    assert not (tmp_path / "data" / "rtd.lock").exists()
    res = runner.invoke(cli, ["run", str(pipeline), "--data", data, "--jobs", "2"])
    assert res.exit_code == 0, res.output
    assert "ran 7, up to date 0" in res.output
    res = runner.invoke(cli, ["status", str(pipeline), "--data", data])
    assert res.exit_code == 0 and "0 to run, 7 up to date" in res.output

    bad = write_toy(tmp_path, offset=1, extra_times="--no-such-flag")
    res = runner.invoke(cli, ["run", str(bad), "--data", data])
    assert res.exit_code == 1
    assert "times@a,1" in res.output and "exit code 2" in res.output and "blocked" in res.output


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("outputs: [total.txt]", "outputs: [total.txt]\n    colour: red"), "stage 'total': unknown keys ['colour']"),
        (("${params.offset}", "${params.ofset}"), "stage 'times': key 'cmd': ${params.ofset}: no such parameter"),
        (("foreach: [sequence, k]", "foreach: [sequence, kk]"), "stage 'times': key 'foreach': unknown axis 'kk'"),
        (("    outputs: [total.txt]\n", ""), "stage 'total': required: at least one output"),
        (("${seqdir}/gen.txt ${source}", "${seqdir}/gen.txt ${k} ${source}"), "stage 'gen': key 'cmd': ${k}"),
        (("rtd_pipeline: 1", "rtd_pipeline: 9"), "key 'rtd_pipeline'"),
        (("  k: [1, 2]", "  k: [1, 1]"), "key 'axes.k': value ids repeat"),
    ],
)
def test_pipeline_errors_name_file_stage_and_key(tmp_path, edit, expected):
    path = write_toy(tmp_path)
    text = path.read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(PipelineError) as err:
        build_plan(load_pipeline(path), tmp_path / "data")
    assert str(path) in str(err.value) and expected in str(err.value)


def test_plan_refuses_two_writers_and_cycles(tmp_path):
    path = write_toy(tmp_path)
    text = path.read_text()
    path.write_text(text.replace('outputs: ["${seqdir}/k${k}.txt"]', 'outputs: ["${seqdir}/gen.txt/${k}"]'))
    with pytest.raises(PipelineError, match="both write"):
        build_plan(load_pipeline(path), tmp_path / "data")
    path.write_text(text.replace('inputs: ["${source}/value.txt"]', 'inputs: ["total.txt"]'))
    with pytest.raises(PipelineError, match="cycle"):
        build_plan(load_pipeline(path), tmp_path / "data")


def _fake_sources(root: Path, names=("robot_fast", "camera_mild")) -> Path:
    for name in names:
        (root / name / name).mkdir(parents=True)
        (root / name / "masks").mkdir()
        (root / name / "truth.parquet").write_bytes(b"")
    (root / "notes").mkdir()  # not a sequence: skipped with a reason
    return root


def test_shipped_pipelines_plan_the_demo_chain_and_the_ablation(tmp_path):
    sources = _fake_sources(tmp_path / "raw")
    plan = build_plan(load_pipeline(ROOT / "pipelines" / "default.yaml"), tmp_path / "data", sources=sources)
    assert [s.name for s in plan.sequences] == ["camera_mild", "robot_fast"]
    assert plan.skipped_sources and "notes" in plan.skipped_sources[0][0]
    ids = [i.id for i in plan.instances]
    # per sequence: ingest, reference, 2 calibrations, ee-tag, 2 tracks, fuse, 2 + 1 scores; the tables and report
    assert len(ids) == 2 * (2 + 2 + 1 + 2 + 1 + 3) + 2
    track = plan.by_id["track@robot_fast,robust-full,reverse"]
    assert track.argv[:3] == ("rtd", "track", "sequences/robot_fast")
    assert "--reverse" in track.argv and track.argv[track.argv.index("--name") + 1] == "robust-full-rev"
    assert track.argv[track.argv.index("--init") + 1] == "sequences/robot_fast/calib_end.json"
    assert track.params == {"preset": "robust", "resolution": "full"}
    forward = plan.by_id["track@robot_fast,robust-full,forward"]
    assert "--reverse" not in forward.argv and "sequences/robot_fast/calib_start.json" in forward.argv
    assert "calibrate@robot_fast,start" in forward.upstream and "ee_tag@robot_fast" in forward.upstream
    assert set(plan.by_id["ee_tag@robot_fast"].upstream) == {
        "calibrate@robot_fast,start",
        "reference@robot_fast",
        "ingest@robot_fast",
    }
    readers = [i for i in plan.instances if i.stage not in ("score", "score_fused")]
    assert not any("truth" in a for i in readers for a in i.argv), "no stage but the scores reads the truth"
    score = plan.by_id["score@robot_fast,robust-full,reverse"]
    assert set(score.upstream) == {
        "track@robot_fast,robust-full,reverse",
        "ee_tag@robot_fast",
        "reference@robot_fast",
        "ingest@robot_fast",
        "calibrate@robot_fast,start",
    }
    # the truth is an extra where a source has it: scored against, never read upstream
    assert "--truth" in score.argv and "../raw/robot_fast/truth.parquet" in score.inputs
    assert score.argv[score.argv.index("--static-ref") + 1] == "sequences/robot_fast/calib_start.json"
    fused = plan.by_id["fuse@robot_fast,robust-full"]
    assert set(fused.upstream) == {"track@robot_fast,robust-full,forward", "track@robot_fast,robust-full,reverse"}
    tables = plan.by_id["tables"]
    assert len(tables.upstream) == 6 and tables.argv[-5:-2] == ("--tracks", "robust-full", "--fused")
    assert ids.index("ingest@robot_fast") < ids.index("reference@robot_fast") < ids.index("tables")

    ablation = build_plan(load_pipeline(ROOT / "pipelines" / "paper-ablation.yaml"), tmp_path / "data", sources=sources)
    assert len(ablation.instances) == 2 * (2 + 2 + 1 + 24 + 12 + 36) + 2
    tables = ablation.by_id["ablation_tables"]
    tracks = tables.argv[tables.argv.index("--tracks") + 1].split(",")
    assert len(tracks) == 12 and "fixed-aggressive-10it-low" in tracks
    # its dataset-wide stages are its own (`tables: null` drops the inherited one), writing folders of their own
    assert "tables" not in ablation.by_id and "report" not in ablation.by_id
    assert tables.outputs == ("scores-ablation",) or list(tables.outputs) == ["scores-ablation"]
    low = ablation.by_id["track@camera_mild,fixed-10it-low,reverse"]
    assert low.params == {"preset": "paper", "mode": "fixed", "iters": 10, "resolution": "low"}
    assert low.argv[low.argv.index("--preset") + 1] == "paper"
    # the stages are default.yaml's: the instances both pipelines have are the same commands (shared lock entries)
    for inst in plan.instances:
        if inst.id in ablation.by_id:
            assert ablation.by_id[inst.id].argv == inst.argv
            assert ablation.by_id[inst.id].outputs == inst.outputs


def test_self_train_pipeline_plans_the_loop(tmp_path):
    """pipelines/self-train.yaml: pre-training on rendered scenes, round r0 with that model, labels, fine-tuning
    on every recording's labels, round r1 with the fine-tuned model."""
    sources = _fake_sources(tmp_path / "raw")
    (sources / "robot_fast" / "masks").rename(sources / "robot_fast" / "no-masks")  # masks are not needed
    plan = build_plan(load_pipeline(ROOT / "pipelines" / "self-train.yaml"), tmp_path / "data", sources=sources)
    # 6 scenes x 3 + pretrain + finetune + tables; per recording: ingest, reference, label and per round
    # segment, 2 calibrations, ee-tag, 2 tracks, fuse, score
    assert len(plan.instances) == 6 * 3 + 3 + 2 * (3 + 2 * 8)
    assert set(plan.by_id["pretrain"].upstream) == {f"pretrain_label@p{k}" for k in range(1, 7)}
    assert set(plan.by_id["segment@robot_fast,r0"].upstream) >= {"pretrain", "ingest@robot_fast"}
    replay = {f"pretrain_label@p{k}" for k in range(1, 7)}  # the rendered scenes stay in the fine-tuning
    assert set(plan.by_id["finetune"].upstream) == {"label@robot_fast", "label@camera_mild", "pretrain"} | replay
    finetune = plan.by_id["finetune"].argv
    assert finetune[finetune.index("--labels") + 1] == "selftrain-r0,synth" and "pretrain/sequences" in finetune
    assert "finetune" in plan.by_id["segment@camera_mild,r1"].upstream
    label = plan.by_id["label@robot_fast"]
    assert label.argv[label.argv.index("--track") + 1] == "selftrain-r0-fused"
    track = plan.by_id["track@robot_fast,r1,reverse"]
    assert track.argv[track.argv.index("--init") + 1] == "sequences/robot_fast/calib_end-r1.json"
    assert plan.by_id["tables"].upstream and len(plan.by_id["tables"].upstream) == 4


def test_optional_inputs_join_when_present(tmp_path):
    sources = _fake_sources(tmp_path / "raw")
    (sources / "camera_mild" / "truth.parquet").unlink()
    plan = build_plan(load_pipeline(ROOT / "pipelines" / "default.yaml"), tmp_path / "data", sources=sources)
    with_truth = plan.by_id["score@robot_fast,robust-full,forward"]
    without = plan.by_id["score@camera_mild,robust-full,forward"]
    assert "--truth" in with_truth.argv and "--truth" not in without.argv
    assert not any("truth" in p for p in without.inputs)
    (tmp_path / "bad").mkdir()
    path = write_toy(tmp_path / "bad")
    path.write_text(path.read_text().replace("    outputs: [total.txt]", "    outputs: [total.txt]\n    optional: [x]"))
    with pytest.raises(PipelineError, match="optional"):
        load_pipeline(path)


def test_export_dvc_shape(tmp_path):
    sources = _fake_sources(tmp_path / "raw", names=("s1",))
    plan = build_plan(load_pipeline(ROOT / "pipelines" / "default.yaml"), tmp_path / "data", sources=sources)
    (tmp_path / "data").mkdir()
    path = export_dvc(plan)
    assert path == tmp_path / "data" / "dvc.yaml"
    doc = yaml.safe_load(path.read_text())
    assert doc == dvc_document(plan)
    assert list(doc) == ["stages"] and len(doc["stages"]) == len(plan.instances)
    stage = doc["stages"]["track-s1-robust-full-reverse"]
    assert set(stage) <= {"cmd", "deps", "outs", "desc"}
    assert stage["cmd"].startswith("rtd track sequences/s1 --masks ../raw/s1/masks")
    assert "sequences/s1/calib_end.json" in stage["deps"]
    assert stage["outs"] == [
        "sequences/s1/tracks/robust-full-rev/poses.parquet",
        "sequences/s1/tracks/robust-full-rev/meta.json",
    ]
    assert "../raw/s1/truth.parquet" in doc["stages"]["score-s1-robust-full-reverse"]["deps"]
    assert doc["stages"]["tables"]["outs"] == ["scores"]
    for name in doc["stages"]:
        assert all(c.isalnum() or c in "_-" for c in name), name
    args = ["run", str(ROOT / "pipelines" / "default.yaml"), "--data", str(tmp_path / "d2"), "--sources", str(sources)]
    res = CliRunner().invoke(cli, [*args, "--export-dvc"])
    assert res.exit_code == 0 and (tmp_path / "d2" / "dvc.yaml").is_file(), res.output


@pytest.mark.slow
def test_ray_executor_gives_the_local_results(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'rtd[ray]'); --executor ray untested")
    from robotrack_data.pipeline import RayExecutor

    local_root, ray_root = tmp_path / "local", tmp_path / "ray"
    for root in (local_root, ray_root):
        root.mkdir()
    run_toy(local_root, write_toy(local_root))
    pipeline = write_toy(ray_root)
    text = pipeline.read_text().replace(
        "    outputs: [total.txt]", "    outputs: [total.txt]\n    resources: {cpus: 2}"
    )
    pipeline.write_text(text)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        executor = RayExecutor(jobs=4)
        report = run_plan(build_plan(load_pipeline(pipeline), ray_root / "data"), executor)
        assert report.ok and len(report.ran) == 7
        again = run_plan(build_plan(load_pipeline(pipeline), ray_root / "data"), executor)
        assert again.ran == []
        pipeline.write_text(text.replace("resources: {cpus: 2}", "resources: {cpus: 1, gpus: 1}"))
        with pytest.raises(PipelineError, match=r"total asks for 1 GPUs \(stage 'total', key 'resources'\)"):
            run_plan(build_plan(load_pipeline(pipeline), ray_root / "data"), executor, force=True)
    finally:
        ray.shutdown()
    for rel in ["total.txt"] + [f"sequences/{s}/k{k}.txt" for s in "ab" for k in (1, 2)]:
        assert (ray_root / "data" / rel).read_bytes() == (local_root / "data" / rel).read_bytes()


def test_a_new_stage_slots_in_by_its_paths(tmp_path):
    """A segmentation stage on top of default.yaml: tracking then depends on it, through the masks folder."""
    default = yaml.safe_load((ROOT / "pipelines" / "default.yaml").read_text())
    track_inputs = [p for p in default["stages"]["track"]["inputs"] if p != "${source}/masks"]
    extension = {
        "rtd_pipeline": 1,
        "extends": str(ROOT / "pipelines" / "default.yaml"),
        "name": "segmented",
        "stages": {
            "segment": {
                "cmd": "rtd segment ${seqdir} --segmenter color --force",
                "inputs": ["${seqdir}/video/left.mp4", "${seqdir}/video/right.mp4"],
                "outputs": ["${seqdir}/masks"],
            },
            "track": {
                "cmd": default["stages"]["track"]["cmd"].replace("${source}/masks", "${seqdir}/masks"),
                "inputs": [*track_inputs, "${seqdir}/masks"],
            },
        },
    }
    path = tmp_path / "segmented.yaml"
    path.write_text(yaml.safe_dump(extension))
    plan = build_plan(load_pipeline(path), tmp_path / "data", sources=_fake_sources(tmp_path / "raw", names=("s1",)))
    track = plan.by_id["track@s1,robust-full,forward"]
    assert "segment@s1" in track.upstream and "sequences/s1/masks" in track.argv
    ids = [i.id for i in plan.instances]
    assert ids.index("ingest@s1") < ids.index("segment@s1") < ids.index("track@s1,robust-full,forward")


def test_sources_list_and_a_stage_that_writes_nothing(tmp_path):
    write_toy(tmp_path)
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "value.txt").write_text("5\n")
    text = (tmp_path / "toy.yaml").read_text()
    text = text.replace("sources: {dir: src, require: [value.txt]}", "sources: {list: {c: ../elsewhere, a: src/a}}")
    path = tmp_path / "listed.yaml"
    path.write_text(text.replace("${seqdir}/k${k}.txt ${seqdir}/gen.txt", "${seqdir}/nowhere.txt ${seqdir}/gen.txt"))
    plan = build_plan(load_pipeline(path), tmp_path / "data")
    assert [s.name for s in plan.sequences] == ["c", "a"]
    assert "../elsewhere/value.txt" in plan.by_id["gen@c"].argv
    report = run_plan(plan, LocalExecutor(jobs=2))
    assert value(tmp_path, "sequences/c/gen.txt") == 50
    failed = dict(report.failed)
    assert failed["times@c,1"] == "exited 0 but did not write sequences/c/k1.txt" and "total" in report.blocked
    path.write_text(text.replace("a: src/a", "a: src/missing"))
    with pytest.raises(PipelineError, match="does not exist"):
        build_plan(load_pipeline(path), tmp_path / "data")
