"""Where stage commands run: ``local`` (subprocesses on this machine) or ``ray`` (Ray tasks).

Every stage runs as a subprocess of its command line, with the dataset folder as working directory and its
output in a log file. ``rtd ...`` runs as ``<this python> -m robotrack_data.cli.main ...`` and ``python ...`` as
``<this python> ...``, so a stage always uses the rtd (and the version) that the runner checks against the lock.
Subprocesses rather than in-process calls: a stage that crashes, leaks memory or is killed cannot take the runner
(and the lock) down with it; torch, numba and video threads live and die with the stage; the command that ran is
exactly the one a user can copy, the one the lock records and the one a DVC export or a Ray worker runs.

Each stage runs in its own process group under a small supervisor (:mod:`robotrack_data.parent_watch`): a stage
whose runner dies (``kill -9``) is ended with everything it started, and a runner that stops (Ctrl-C, an error)
ends the running stages' groups (:meth:`LocalExecutor.stop`). The runner's dataset lock is inherited by the
stages (``keep_fds``), so the lock is free only once every stage is gone.

An executor only runs commands; the runner hashes inputs and outputs and keeps the lock. New executors register
in :data:`EXECUTORS`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from robotrack_data.errors import OutputError
from robotrack_data.pipeline.errors import PipelineError
from robotrack_data.pipeline.plan import StageInstance


@dataclass(frozen=True)
class CommandResult:
    returncode: int
    seconds: float


def resolve_argv(argv: Sequence[str], python: str | None = None) -> list[str]:
    """The argv to execute: ``rtd`` and ``python`` map to the running interpreter (``python``)."""
    python = python or sys.executable
    if not argv:
        raise PipelineError("empty command")
    head, rest = argv[0], list(argv[1:])
    if head == "rtd":
        return [python, "-m", "robotrack_data.cli.main", *rest]
    if head == "python":
        return [python, *rest]
    return list(argv)


#: seconds a stopped stage has to end after SIGINT before it is killed
STOP_GRACE_S = 10.0


def run_command(
    argv: Sequence[str],
    env: Mapping[str, str],
    cwd: str,
    log: str,
    *,
    keep_fds: Sequence[int] = (),
    live: set[subprocess.Popen[bytes]] | None = None,
) -> CommandResult:
    """Run one stage command to completion in its own process group, supervised (see the module docstring);
    stdout and stderr go to ``log``.
    ``keep_fds``: descriptors the stage inherits (the dataset lock); ``live``: a set the running process is in
    while it runs (for :meth:`LocalExecutor.stop`)."""
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **env}
    keep = [a for fd in keep_fds for a in ("--keep-fd", str(fd))]
    supervised = [sys.executable, "-m", "robotrack_data.parent_watch", str(os.getpid()), *keep, "--"]
    t0 = time.perf_counter()
    try:
        Path(log).parent.mkdir(parents=True, exist_ok=True)
        out = open(log, "wb")  # noqa: SIM115 - closed by the with below
    except OSError as err:
        raise OutputError(f"cannot write the stage's log {log}: {err.strerror or err}") from err
    with out:
        out.write(f"$ {' '.join(argv)}\n".encode())
        out.flush()
        try:
            proc = subprocess.Popen(
                supervised + resolve_argv(argv),
                cwd=cwd,
                env=full_env,
                stdout=out,
                stderr=subprocess.STDOUT,
                process_group=0,
                pass_fds=tuple(keep_fds),
            )
        except OSError as err:
            out.write(f"cannot start the command: {err}\n".encode())
            return CommandResult(127, time.perf_counter() - t0)
        if live is not None:
            live.add(proc)
        try:
            returncode = proc.wait()
        finally:
            if live is not None:
                live.discard(proc)
    return CommandResult(returncode, time.perf_counter() - t0)


def stop_groups(procs: Sequence[subprocess.Popen[bytes]], grace_s: float = STOP_GRACE_S) -> None:
    """End the process groups of ``procs``: SIGINT (a stage removes its temporaries and says "interrupted"),
    then SIGKILL for those still running after ``grace_s``."""
    for sig in (signal.SIGINT, signal.SIGKILL):
        for proc in procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, sig)
        deadline = time.monotonic() + (grace_s if sig == signal.SIGINT else 5.0)
        while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.05)


class Executor(Protocol):
    """Runs one stage instance's command (blocking; the runner calls it from up to ``parallel`` threads)."""

    name: str
    parallel: int

    def validate(self, instances: Sequence[StageInstance]) -> None:
        """Raise :class:`PipelineError` before anything runs when an instance can never be scheduled."""
        ...

    def run(self, inst: StageInstance, cwd: Path, log: Path) -> CommandResult: ...

    def inherit(self, fds: tuple[int, ...]) -> None:
        """Descriptors every command started from now on inherits (the runner's dataset lock)."""
        ...

    def stop(self) -> None:
        """End the commands that are running (the runner stops: Ctrl-C, an error)."""
        ...

    def close(self) -> None: ...


class LocalExecutor:
    """Up to ``jobs`` stage subprocesses at once on this machine (resources are not checked; --jobs is the cap)."""

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise PipelineError(f"`jobs` must be at least 1, got {jobs}", param="jobs")
        self.parallel = jobs
        self.keep_fds: tuple[int, ...] = ()  # descriptors every stage inherits (the runner's dataset lock)
        self._live: set[subprocess.Popen[bytes]] = set()

    def validate(self, instances: Sequence[StageInstance]) -> None:
        pass  # resources are requests for Ray; locally a stage that wants a GPU looks for one itself

    def run(self, inst: StageInstance, cwd: Path, log: Path) -> CommandResult:
        return run_command(inst.argv, inst.env, str(cwd), str(log), keep_fds=self.keep_fds, live=self._live)

    def inherit(self, fds: tuple[int, ...]) -> None:
        self.keep_fds = tuple(fds)

    def stop(self) -> None:
        stop_groups(list(self._live.copy()))  # copy(): atomic, while run() threads add and discard

    def close(self) -> None:
        self.stop()


def _ray_run(argv: list[str], env: dict[str, str], cwd: str, log: str) -> CommandResult:
    return run_command(argv, env, cwd, log)


class RayExecutor:
    """Each stage instance is a Ray task asking for its ``resources`` (``num_cpus``, ``num_gpus``).

    Connects to ``address`` (or ``RAY_ADDRESS``), or starts a local Ray when there is none and no Ray is
    initialised yet. The dataset (and sources) must be on a file system every Ray node sees at the same path.
    ``jobs`` caps the tasks in flight (Ray also queues by resources).
    """

    name = "ray"

    def __init__(self, jobs: int = 64, address: str | None = None) -> None:
        try:
            import ray
        except ImportError as err:
            raise PipelineError("the Ray executor needs Ray: pip install 'rtd[ray]'") from err
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            ray.init(address=address or os.environ.get("RAY_ADDRESS"), include_dashboard=False)
            self._started = True
        self._remote = ray.remote(_ray_run)
        self.parallel = max(1, jobs)

    def validate(self, instances: Sequence[StageInstance]) -> None:
        """Refuse requests no node of the cluster can meet (Ray would queue them forever)."""
        total = self._ray.cluster_resources()
        for inst in instances:
            for key, wanted in (("CPU", inst.resources.cpus), ("GPU", inst.resources.gpus)):
                if wanted > total.get(key, 0.0):
                    raise PipelineError(
                        f"{inst.id} asks for {wanted:g} {key}s (stage {inst.stage!r}, key 'resources'); the Ray "
                        f"cluster has {total.get(key, 0.0):g}"
                    )

    def run(self, inst: StageInstance, cwd: Path, log: Path) -> CommandResult:
        task = self._remote.options(
            num_cpus=inst.resources.cpus, num_gpus=inst.resources.gpus, name=inst.id, max_retries=0
        )
        return self._ray.get(task.remote(list(inst.argv), dict(inst.env), str(cwd), str(log)))

    def inherit(self, fds: tuple[int, ...]) -> None:
        pass  # Ray workers are other processes, maybe on other machines: they cannot share the lock

    def stop(self) -> None:
        pass  # a Ray task's stage ends when its worker does (the supervisor watches its parent)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()


EXECUTORS: dict[str, Callable[..., Executor]] = {"local": LocalExecutor, "ray": RayExecutor}


def make_executor(name: str, *, jobs: int, **options: object) -> Executor:
    if name not in EXECUTORS:
        raise PipelineError(f"unknown executor {name!r} (known: {', '.join(EXECUTORS)})")
    return EXECUTORS[name](jobs=jobs, **options)
