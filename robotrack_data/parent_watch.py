"""A stage of ``rtd run`` ends with its runner: ``python -m robotrack_data.parent_watch PID [--keep-fd N] -- CMD…``.

``rtd run`` starts every stage command through this small supervisor (:func:`robotrack_data.pipeline.executors.
run_command`), which leads the stage's own process group and runs ``CMD`` in it. A runner killed hard (``kill
-9``, the OOM killer) cannot stop its stages, so the supervisor watches for it: once its parent is no longer
``PID`` (it was re-parented), it kills the whole group — the command and whatever the command started — and
with it goes the last copy of the runner's dataset lock (``--keep-fd``: the descriptor, held by the supervisor
and the command), so the dataset is free only once the stage is gone. The command's temporaries are removed by
the next run (:func:`robotrack_data.atomic.remove_stale_partials`).

The supervisor ends as the command ended: with its exit status, or by the same signal. SIGINT and
SIGTERM (Ctrl-C, or the runner stopping the group) reach the command, which ends as it does on its own; the
supervisor only waits for it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

POLL_S = 0.2


def _end_group() -> None:
    if os.getpgrp() == os.getpid():  # the supervisor leads the stage's group: end everything in it
        os.killpg(os.getpgrp(), signal.SIGKILL)
    os._exit(137)


def supervise(parent: int, argv: list[str], keep_fds: tuple[int, ...] = ()) -> int:
    """Run ``argv`` while ``parent`` lives; returns its exit status (see the module docstring)."""
    if os.getppid() != parent:  # the runner died before the stage started
        _end_group()
    for sig in (signal.SIGINT, signal.SIGTERM):  # a handler, not SIG_IGN: the command must not inherit "ignored"
        signal.signal(sig, lambda *_: None)
    try:
        proc = subprocess.Popen(argv, pass_fds=keep_fds)
    except OSError as err:
        print(f"cannot start the command: {err}", file=sys.stderr, flush=True)
        return 127
    while True:
        try:
            code = proc.wait(timeout=POLL_S)
            break
        except subprocess.TimeoutExpired:
            if os.getppid() != parent:
                _end_group()
    if code < 0:  # ended by a signal: end the same way, so that the runner sees what the command saw
        if -code in (signal.SIGINT, signal.SIGTERM):
            signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    return code


def main(args: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if args is None else args)
    if "--" not in args or not args or not args[0].isdigit():
        print("usage: python -m robotrack_data.parent_watch PID [--keep-fd N]... -- CMD...", file=sys.stderr)
        return 2
    split = args.index("--")
    head, argv = args[:split], args[split + 1 :]
    keep = tuple(int(head[i + 1]) for i, a in enumerate(head) if a == "--keep-fd")
    if not argv:
        print("parent_watch: no command", file=sys.stderr)
        return 2
    return supervise(int(head[0]), argv, keep)


if __name__ == "__main__":
    sys.exit(main())
