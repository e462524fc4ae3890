"""Every pipeline in pipelines/ settles: after one `rtd run`, the next ones run nothing.

End to end on one small synthetic recording (24 frames at 640x360: the issue's reproduction), with the real
stage commands as subprocesses: the default pipeline three times, then the paper's ablation on top of it (one
variant of its grid, the same stage definitions) twice.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.synth import SynthConfig, synthesize

ROOT = Path(__file__).resolve().parents[1]


def _ran(output: str) -> int:
    found = re.search(r": ran (\d+), up to date (\d+), failed (\d+), blocked (\d+)", output)
    assert found, output
    ran, _, failed, blocked = map(int, found.groups())
    assert failed == 0 and blocked == 0, output
    return ran


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("settle")
    synthesize(root / "src" / "s1", SynthConfig(frames=24, width=640, height=360, seed=7, images=True))
    return root


def _run(root: Path, pipeline: Path, command: str = "run") -> str:
    args = [command, str(pipeline), "--data", str(root / "D"), "--sources", str(root / "src")]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    return res.output


@pytest.mark.slow
def test_the_default_pipeline_settles(dataset):
    pipeline = ROOT / "pipelines" / "default.yaml"
    assert _ran(_run(dataset, pipeline)) > 0
    assert _ran(_run(dataset, pipeline)) == 0  # the report's overlays are not the track's outputs
    assert _ran(_run(dataset, pipeline)) == 0
    assert ", 0 to run," in _run(dataset, pipeline, "status")
    title = (dataset / "D" / "report" / "index.html").read_text()
    assert "Dataset D" in title or ">D<" in title


@pytest.mark.slow
def test_the_paper_ablation_settles_on_top(dataset, tmp_path):
    if not (dataset / "D" / "rtd.lock").exists():
        _run(dataset, ROOT / "pipelines" / "default.yaml")
    doc = yaml.safe_load((ROOT / "pipelines" / "paper-ablation.yaml").read_text())
    doc["extends"] = str(ROOT / "pipelines" / "paper-ablation.yaml")
    doc["axes"]["variant"]["matrix"] = {"preset": ["paper"], "mode": ["adaptive"], "iters": [5], "resolution": ["low"]}
    doc = {k: doc[k] for k in ("rtd_pipeline", "extends", "name", "axes")}
    pipeline = tmp_path / "ablation-one.yaml"
    pipeline.write_text(yaml.safe_dump(doc))
    first = _ran(_run(dataset, pipeline))
    assert first > 0
    assert _ran(_run(dataset, pipeline)) == 0
    assert _ran(_run(dataset, ROOT / "pipelines" / "default.yaml")) == 0  # the two share a dataset peacefully
