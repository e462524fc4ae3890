"""Running a plan: skip what is up to date, run the rest in dependency order, record each stage in the lock.

An instance becomes ready when every upstream instance ran or was up to date; the runner then hashes its
inputs and outputs, compares them with ``rtd.lock`` (:func:`~robotrack_data.pipeline.lock.stale_reason`) and
runs it only when something differs. After each instance that ran, the lock is rewritten atomically, so a run
that is killed resumes with the instances left. Instances of different sequences (and variants) run in parallel,
up to the executor's ``parallel``. A failed instance blocks what depends on it; the others go on.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from robotrack_data import __version__
from robotrack_data.pipeline.errors import PipelineError
from robotrack_data.pipeline.executors import Executor, LocalExecutor
from robotrack_data.pipeline.hashing import HashCache
from robotrack_data.pipeline.lock import STATE_DIR, LockFile, dataset_mutex, stale_reason
from robotrack_data.pipeline.plan import Plan, StageInstance, abs_path

EventKind = Literal["start", "ran", "skipped", "failed", "blocked"]


@dataclass(frozen=True)
class RunEvent:
    kind: EventKind
    instance: StageInstance
    reason: str = ""  # why it runs, why it failed, or what blocks it
    seconds: float = 0.0
    log: Path | None = None


@dataclass
class RunReport:
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed and not self.blocked


@dataclass(frozen=True)
class InstanceStatus:
    instance: StageInstance
    state: Literal["up to date", "will run"]
    reason: str = ""


def log_path(data: Path, instance_id: str) -> Path:
    return Path(data) / STATE_DIR / "logs" / (re.sub(r"[^A-Za-z0-9_.,@+-]", "_", instance_id) + ".log")


def _hashes(paths: tuple[str, ...], data: Path, cache: HashCache) -> dict[str, str | None]:
    return {p: cache.path(abs_path(data, p), p) for p in paths}


def _tail(path: Path, lines: int = 6) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(line.strip() for line in text[-lines:] if line.strip())


def plan_status(plan: Plan, *, force: bool = False) -> list[InstanceStatus]:
    """What ``rtd run`` would do, in order, without running anything or writing the lock."""
    lock = LockFile.read(plan.data)
    out: list[InstanceStatus] = []
    will_run: set[str] = set()
    for inst in plan.instances:
        ups = [u for u in inst.upstream if u in will_run]
        if force:
            reason: str | None = "forced"
        elif ups:
            reason = f"after {ups[0]}" + (f" (+{len(ups) - 1})" if len(ups) > 1 else "")
        else:
            inputs = _hashes(inst.inputs, plan.data, lock.hashes)
            missing = [p for p, h in inputs.items() if h is None]
            if missing:
                reason = f"input missing: {missing[0]}"
            else:
                outputs = _hashes(inst.outputs, plan.data, lock.hashes)
                reason = stale_reason(
                    inst, lock.stages.get(inst.id), version=__version__, inputs=inputs, outputs=outputs
                )
        if reason is None:
            out.append(InstanceStatus(inst, "up to date"))
        else:
            will_run.add(inst.id)
            out.append(InstanceStatus(inst, "will run", reason))
    return out


@dataclass(frozen=True)
class _Outcome:
    kind: Literal["ran", "skipped", "failed"]
    reason: str = ""
    inputs: dict[str, str | None] = field(default_factory=dict)
    outputs: dict[str, str | None] = field(default_factory=dict)
    seconds: float = 0.0
    finished_utc: str = ""


def run_plan(
    plan: Plan,
    executor: Executor | None = None,
    *,
    force: bool = False,
    on_event: Callable[[RunEvent], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RunReport:
    """Bring every instance of ``plan`` up to date (all of them with ``force``); see the module docstring."""
    executor = executor or LocalExecutor()
    data = plan.data
    t0 = time.perf_counter()
    report = RunReport()
    events_lock = threading.Lock()

    def emit(event: RunEvent) -> None:
        if on_event is not None:
            with events_lock:
                on_event(event)

    executor.validate(plan.instances)
    with dataset_mutex(data) as mutex_fd:  # makes the dataset folder (one line if it cannot)
        executor.inherit((mutex_fd,))  # the lock stays held while a stage lives, even if this process dies
        lock = LockFile.read(data)

        def process(inst: StageInstance) -> _Outcome:
            inputs = _hashes(inst.inputs, data, lock.hashes)
            missing = [p for p, h in inputs.items() if h is None]
            if missing:
                return _Outcome("failed", f"input missing: {', '.join(missing)}")
            reason = "forced" if force else None
            if reason is None:
                outputs = _hashes(inst.outputs, data, lock.hashes)
                entry = lock.stages.get(inst.id)
                reason = stale_reason(inst, entry, version=__version__, inputs=inputs, outputs=outputs)
                if reason is None:
                    return _Outcome("skipped")
            log = log_path(data, inst.id)
            emit(RunEvent("start", inst, reason, log=log))
            result = executor.run(inst, data, log)
            if result.returncode != 0:
                tail = _tail(log)
                return _Outcome(
                    "failed", f"exit code {result.returncode}" + (f": {tail}" if tail else ""), seconds=result.seconds
                )
            outputs = _hashes(inst.outputs, data, lock.hashes)
            absent = [p for p, h in outputs.items() if h is None]
            if absent:
                return _Outcome("failed", f"exited 0 but did not write {', '.join(absent)}", seconds=result.seconds)
            finished = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            return _Outcome("ran", reason, inputs, outputs, result.seconds, finished)

        state: dict[str, str] = {}
        pending = list(plan.instances)
        running: dict[Future[_Outcome], StageInstance] = {}
        total = len(pending)
        with ThreadPoolExecutor(max_workers=executor.parallel, thread_name_prefix="rtd-stage") as pool:
            try:
                while pending or running:
                    for inst in list(pending):
                        if len(running) >= executor.parallel:
                            break
                        ups = [state.get(u) for u in inst.upstream]
                        bad = [u for u in inst.upstream if state.get(u) in ("failed", "blocked")]
                        if bad:
                            pending.remove(inst)
                            state[inst.id] = "blocked"
                            report.blocked.append(inst.id)
                            emit(RunEvent("blocked", inst, f"{bad[0]} did not complete"))
                            continue
                        if all(s in ("ran", "skipped") for s in ups):
                            pending.remove(inst)
                            running[pool.submit(process, inst)] = inst
                    if progress is not None:
                        progress(total - len(pending) - len(running), total)
                    if not running:
                        if pending:  # cannot happen with a topological plan; guard against a silent hang
                            raise PipelineError(f"internal: {pending[0].id} waits on instances not in the plan")
                        break
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for fut in done:
                        inst = running.pop(fut)
                        outcome = fut.result()
                        state[inst.id] = outcome.kind
                        if outcome.kind == "skipped":
                            report.skipped.append(inst.id)
                            emit(RunEvent("skipped", inst))
                        elif outcome.kind == "ran":
                            lock.record(
                                inst,
                                version=__version__,
                                inputs=outcome.inputs,
                                outputs=outcome.outputs,
                                seconds=outcome.seconds,
                                finished_utc=outcome.finished_utc,
                            )
                            lock.write()
                            report.ran.append(inst.id)
                            emit(RunEvent("ran", inst, outcome.reason, outcome.seconds, log_path(data, inst.id)))
                        else:
                            if inst.id in lock.stages:
                                lock.forget(inst.id)
                                lock.write()
                            report.failed.append((inst.id, outcome.reason))
                            emit(RunEvent("failed", inst, outcome.reason, outcome.seconds, log_path(data, inst.id)))
                if progress is not None:
                    progress(total, total)
            except BaseException:
                executor.stop()  # an interrupt or an error here: end the running stages, then wait for them
                raise
            finally:
                for fut in running:
                    fut.cancel()
        if lock.hashes.files_hashed and not report.ran:
            lock.write()  # keep the hash cache warm: files touched but unchanged are not read again
    report.seconds = time.perf_counter() - t0
    return report
