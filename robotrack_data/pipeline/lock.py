"""``DATASET/rtd.lock``: what each stage instance last ran with, and what it wrote.

JSON (``schemas/sidecars/lock.json``), validated and rewritten atomically after every stage::

    {"rtd_lock": 1,
     "stages": {"track@robot_fast,adaptive-5it-full,forward": {
         "stage": "track", "cmd": "rtd track sequences/robot_fast ...", "env": {}, "params": {"iters": 5},
         "rtd_version": "0.1.0",
         "inputs": {"sequences/robot_fast/frames.parquet": "<sha256>", "../raw/robot_fast/masks": "dir:<sha256>"},
         "outputs": {"sequences/robot_fast/tracks/adaptive-5it-full": "dir:<sha256>"},
         "seconds": 12.5, "finished_utc": "2026-12-12T19:00:00Z"}},
     "hashes": {"<path>": [size, mtime_ns, "<sha256>"]}}

An instance is up to date when its command, environment, parameters, rtd's version and the hashes of its inputs
and outputs all equal the entry. Entries of instances that the current plan lacks (another pipeline on the same
dataset) are kept.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotrack_data.errors import OutputError
from robotrack_data.formats import LOCK_VERSION, major_version
from robotrack_data.pipeline.errors import LockFileError
from robotrack_data.pipeline.hashing import HashCache
from robotrack_data.pipeline.plan import StageInstance
from robotrack_data.sidecars import check_sidecar, write_sidecar

LOCK_NAME = "rtd.lock"
STATE_DIR = ".rtd"  # logs and the run mutex, inside the dataset


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, sort_keys=True))


@dataclass
class LockFile:
    path: Path
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    hashes: HashCache = field(default_factory=HashCache)

    @classmethod
    def read(cls, data: Path) -> LockFile:
        path = Path(data) / LOCK_NAME
        if not path.is_file():
            return cls(path)
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise LockFileError(f"{path}: not valid JSON ({err}); remove it to rerun every stage") from err
        version = doc.get("rtd_lock") if isinstance(doc, dict) else None
        newer = (major_version(version) or 0) > LOCK_VERSION  # refused by check_sidecar: "written by a newer rtd"
        if version != LOCK_VERSION and not newer:
            raise LockFileError(f"{path}: not an rtd lock file of version {LOCK_VERSION}; remove it to rerun all")
        check_sidecar(doc, "lock", what=str(path), error=LockFileError)  # a newer version: refused, named
        return cls(path, dict(doc.get("stages", {})), HashCache(doc.get("hashes", {})))

    def write(self) -> None:
        """Write atomically; the hash cache keeps only paths some entry names."""
        tracked = {p for e in self.stages.values() for key in ("inputs", "outputs") for p in e.get(key, {})}
        stages = dict(sorted(self.stages.items()))
        doc = {"rtd_lock": LOCK_VERSION, "stages": stages, "hashes": self.hashes.to_json(tracked)}
        write_sidecar(self.path, doc, "lock")

    def record(
        self,
        inst: StageInstance,
        *,
        version: str,
        inputs: Mapping[str, str | None],
        outputs: Mapping[str, str | None],
        seconds: float,
        finished_utc: str,
    ) -> None:
        self.stages[inst.id] = {
            "stage": inst.stage,
            "cmd": inst.command,
            "env": dict(inst.env),
            "params": _jsonable(dict(inst.params)),
            "rtd_version": version,
            "inputs": dict(inputs),
            "outputs": dict(outputs),
            "seconds": round(seconds, 3),
            "finished_utc": finished_utc,
        }

    def forget(self, instance_id: str) -> None:
        self.stages.pop(instance_id, None)


def stale_reason(
    inst: StageInstance,
    entry: Mapping[str, Any] | None,
    *,
    version: str,
    inputs: Mapping[str, str | None],
    outputs: Mapping[str, str | None],
) -> str | None:
    """Why ``inst`` must run (``None``: it is up to date)."""
    if entry is None:
        return "never ran"
    old_params, new_params = entry.get("params", {}), _jsonable(dict(inst.params))
    if old_params != new_params:
        changed = sorted(k for k in {*old_params, *new_params} if old_params.get(k) != new_params.get(k))
        return "params changed: " + ", ".join(f"{k} {old_params.get(k)!r} -> {new_params.get(k)!r}" for k in changed)
    if entry.get("env", {}) != dict(inst.env):
        return "environment changed"
    if entry.get("rtd_version") != version:
        return f"rtd version changed ({entry.get('rtd_version')} -> {version})"
    if entry.get("cmd") != inst.command:
        return "command changed"
    old_inputs = entry.get("inputs", {})
    if set(old_inputs) != set(inputs):
        return "the list of inputs changed"
    for path, digest in inputs.items():
        if old_inputs.get(path) != digest:
            return f"input changed: {path}"
    old_outputs = entry.get("outputs", {})
    if set(old_outputs) != set(outputs):
        return "the list of outputs changed"
    for path, digest in outputs.items():
        if digest is None:
            return f"output missing: {path}"
        if old_outputs.get(path) != digest:
            return f"output changed: {path}"
    return None


@contextlib.contextmanager
def dataset_mutex(data: Path) -> Iterator[int]:
    """Hold ``DATASET/.rtd/run.lock`` so that two ``rtd run`` never write one dataset at once. Yields the lock's
    descriptor: stage subprocesses that inherit it keep the lock held while any of them lives (an flock belongs
    to the open file, shared by every process that has it open)."""
    state = Path(data) / STATE_DIR
    try:
        state.mkdir(parents=True, exist_ok=True)
        fd = os.open(state / "run.lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise OutputError(f"cannot write the dataset {data}: {err.strerror or err}") from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            raise LockFileError(f"{data}: another rtd run is working on this dataset") from err
        yield fd
    finally:
        os.close(fd)
