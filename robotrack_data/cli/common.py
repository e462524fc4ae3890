"""Shared CLI plumbing: one-line error messages, progress bars, the robot and tag-plate options."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

if TYPE_CHECKING:
    from robotrack_data.errors import RtdError

F = TypeVar("F", bound=Callable[..., Any])


#: library parameters whose option has another name (where no rule of :func:`_option` finds it; used only where
#: the command has no option of the parameter's own name)
_OPTION_NAMES = {
    "left_info": "camera_info_left",
    "right_info": "camera_info_right",
    "methods": "tracks",
    "spec": "frames_spec",
    "frames": "frames_spec",
    "check_still": "still_check",
    "per_track": "episode_per_track",
}
#: the attribute of an error where :func:`options_named` keeps its renames
_RENAMED = "_cli_option_names"
#: unit suffixes of library parameter names (house style) that the flags leave to their help text
_UNITS = ("_ns", "_ms", "_s", "_m", "_mps", "_dps", "_px", "_deg", "_rad", "_hz")


def _option(ctx: click.Context, name: str) -> click.Option | None:
    """The option of ``ctx``'s command for library parameter ``name``: the option of that ``.name``, else of
    the name with ``.`` as ``_`` (``mask.resolution``: ``mask_resolution``), without its unit suffix
    (``sync_tolerance_ns``: ``sync_tolerance``), its last part (``mask.fp_blobs``: ``fp_blobs``) or
    :data:`_OPTION_NAMES`'s."""
    options = {p.name: p for p in ctx.command.params if isinstance(p, click.Option)}
    flat = name.replace(".", "_")
    last = name.rpartition(".")[2]
    candidates = [name, flat, last, _OPTION_NAMES.get(name, "")]
    candidates += [c.removesuffix(u) for c in (flat, last) for u in _UNITS if c.endswith(u)]
    return next((options[c] for c in candidates if c in options), None)


def flag_of(ctx: click.Context | None, name: str, value: str | None = None) -> str | None:
    """How the user of ``ctx``'s command gives library parameter ``name`` (with ``value`` as Python writes it,
    e.g. ``"True"``): by its option's long flag (``--every``; ``--force`` for ``force=True``, ``--no-overlay``
    for ``overlay=False``, ``--depth stereo`` for ``depth=stereo``); ``None`` where the command has no such
    option."""
    if ctx is None:
        return None
    if value in ("True", "False"):
        negated = _option(ctx, f"no_{name}")  # `--no-x` alone: the library's x=False
        if negated is not None and negated.is_flag and (value == "False") == bool(negated.flag_value):
            return _longest(negated.opts)
    opt = _option(ctx, name)
    if opt is None:
        return None
    flag = _longest(opt.opts)
    if value is None or flag is None:
        return flag
    if opt.is_flag and value in ("True", "False"):
        return flag if (value == "True") == bool(opt.flag_value) else _longest(opt.secondary_opts)
    return f"{flag} {value}"


def _longest(flags: Sequence[str]) -> str | None:
    return max(flags, key=len) if flags else None


def error_message(err: RtdError, ctx: click.Context | None = None) -> str:
    """``err``'s message for the command line: the library parameters it names (:meth:`RtdError.render`)
    spelt as the flags of the command that runs (:func:`flag_of`, in the current click context by default);
    a parameter the command has no option for keeps the library's spelling."""
    ctx = ctx or click.get_current_context(silent=True)
    renamed: dict[str, str] = getattr(err, _RENAMED, {})
    return err.render(lambda name, value: flag_of(ctx, renamed.get(name, name), value))


@contextmanager
def options_named(**options: str) -> Iterator[None]:
    """Errors of the library calls inside name parameter ``key`` as the command's option ``value``: for a call
    whose parameter has the name of another option of the command (``rtd synth``'s mask noise: its
    ``resolution`` is ``--mask-resolution``, not the image size ``--resolution``)."""
    from robotrack_data.errors import RtdError

    try:
        yield
    except RtdError as err:
        setattr(err, _RENAMED, {**options, **getattr(err, _RENAMED, {})})  # the innermost rename wins
        raise


def reports_errors(func: F) -> F:
    """Run a command; an :class:`RtdError` becomes ``error: <message>`` on stderr (:func:`error_message`: the
    parameters it names as the command's flags) and exit code 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from robotrack_data.errors import RtdError

        try:
            return func(*args, **kwargs)
        except RtdError as err:
            click.echo(f"error: {error_message(err)}", err=True)
            sys.exit(1)
        except KeyboardInterrupt:
            click.echo("interrupted; no partial output was left behind", err=True)
            sys.exit(130)

    return wrapper  # type: ignore[return-value]


@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar (stderr) yielding a ``progress(done, total)`` callback for the library.

    The bar appears at the first callback, so a command that fails while checking its input prints
    only its error line.
    """
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    bar = Progress(*columns, console=Console(stderr=True))
    task = bar.add_task(description, total=total, rate="")
    started = False

    def update(done: int, total_: int) -> None:
        nonlocal started
        if not started:
            bar.start()
            started = True
        elapsed = bar.tasks[0].elapsed or 0.0
        rate = f"{done / elapsed:.1f}/s" if elapsed > 0 else ""
        bar.update(task, completed=done, total=total_, rate=rate)

    failed = False
    try:
        yield update
    except BaseException:
        failed = True
        raise
    finally:
        if started:
            if failed:  # the error line alone: the bar is cleared (the message says how far the work got)
                bar.live.transient = True
            bar.stop()


def _with_options(func: F, options: Sequence[Callable[[F], F]]) -> F:
    """``func`` decorated with ``options`` in the order listed (the first shows first in ``--help``)."""
    for option in reversed(options):
        func = option(func)
    return func


_ROBOT_OPTIONS = [
    click.option(
        "--robot",
        default="med7",
        show_default=True,
        help="Built-in robot model ('med7': the LBR Med 7 that rtd generates itself).",
    ),
    click.option(
        "--urdf",
        type=click.Path(dir_okay=False, exists=True),
        default=None,
        help="Any other robot: a URDF (meshes relative, file:// or package://). Overrides --robot.",
    ),
    click.option(
        "--package-path",
        "package_paths",
        multiple=True,
        metavar="NAME=DIR",
        help="Resolve package://NAME/ mesh paths of --urdf to DIR (repeatable).",
    ),
]


def robot_options(func: F) -> F:
    """``--robot med7 | --urdf PATH`` with ``--package-path NAME=DIR`` on a command."""
    return _with_options(func, _ROBOT_OPTIONS)


def _robot_and_ee_link(func: F, ee_link_help: str) -> F:
    """:func:`robot_options` and ``--ee-link`` (its help: what the link is on this command) on a command."""
    return _with_options(func, [*_ROBOT_OPTIONS, click.option("--ee-link", default=None, help=ee_link_help)])


def chain_robot_options(func: F) -> F:
    """:func:`robot_options` and ``--ee-link``, the end of the kinematic chain to pose (default: its last link)."""
    return _robot_and_ee_link(func, "End link of the kinematic chain (default: the chain's end).")


def tag_mount_robot_options(func: F) -> F:
    """:func:`robot_options` and ``--ee-link``, the link that the end-effector tag is mounted on."""
    return _robot_and_ee_link(func, "End-effector link the tag is mounted on (default: chain end).")


def track_robot_options(func: F) -> F:
    """:func:`robot_options` and ``--ee-link`` on a command that draws a track's robot (:func:`track_robot`)."""
    return _robot_and_ee_link(func, "End link of the kinematic chain (default: the track's, else the end).")


def robot_given(ctx: click.Context) -> bool:
    """Did the user choose a robot (``--robot`` / ``--urdf`` given) rather than take the default?"""
    return any(
        ctx.get_parameter_source(name) not in (None, click.core.ParameterSource.DEFAULT) for name in ("robot", "urdf")
    )


def track_robot(
    ctx: click.Context,
    track_dir: Path,
    robot: str,
    urdf: str | None,
    ee_link: str | None,
    package_paths: tuple[str, ...],
) -> Any:
    """The :class:`~robotrack_data.robot.RobotModel` to draw a track with: ``--robot`` / ``--urdf`` where given,
    else the robot recorded in the track's ``meta.json`` (the built-in med7 where the track has none or is
    missing: the stage then reports the missing track)."""
    from robotrack_data.errors import RtdError
    from robotrack_data.report import robot_spec_from_track
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.score import read_track

    if robot_given(ctx):
        spec, track_ee = robot_spec(robot, urdf), None
    else:
        try:
            spec, track_ee = robot_spec_from_track(read_track(track_dir).meta)
        except RtdError:
            spec, track_ee = "med7", None
    return load_robot(spec, ee_link=ee_link or track_ee, package_paths=parse_package_paths(package_paths))


def robot_spec(robot: str, urdf: str | None) -> str:
    """The spec for :func:`robotrack_data.robot.load_robot` from ``--robot`` / ``--urdf``."""
    from robotrack_data.errors import RtdError

    if urdf is not None:
        return urdf
    if robot != "med7":
        raise RtdError(f"unknown built-in robot {robot!r} (built in: med7); give other robots with --urdf PATH")
    return robot


def topic_options(func: F) -> F:
    """The topic choices of a bag (``--left``, ``--right``, ``--camera-info-left``, ``--camera-info-right``,
    ``--joints``; discovered when not given) and ``--sync-tolerance`` (ms) for stereo pairing."""
    options = [
        click.option("--left", default=None, help="Left image topic (default: discovered)."),
        click.option("--right", default=None, help="Right image topic (default: discovered)."),
        click.option("--camera-info-left", default=None, help="Left camera_info topic (default: discovered)."),
        click.option("--camera-info-right", default=None, help="Right camera_info topic (default: discovered)."),
        click.option("--joints", default=None, help="sensor_msgs/JointState topic (default: discovered)."),
        click.option(
            "--sync-tolerance",
            default=5.0,
            show_default=True,
            type=float,
            help="Pair left/right images whose header stamps differ by at most this many milliseconds.",
        ),
    ]
    return _with_options(func, options)


def tag_plate_options(func: F) -> F:
    """``--tag-plate EE_TAG.json`` with ``--plate-size`` / ``--plate-thickness`` on a command."""
    from tracking.config import DEFAULT_PLATE_SIZE_M, DEFAULT_PLATE_THICKNESS_M

    options = [
        click.option(
            "--tag-plate",
            type=click.Path(path_type=Path, dir_okay=False, exists=True),
            default=None,
            help="An `rtd ee-tag` JSON (T_ee_tag): render the tag's plate on the flange as an occluder, so that "
            "the robot pixels it hides (segmented as background) are left out of the loss.",
        ),
        click.option(
            "--plate-size",
            type=click.FloatRange(min=0.0, min_open=True),
            default=DEFAULT_PLATE_SIZE_M,
            show_default=True,
            help="Side of the square tag plate, metres.",
        ),
        click.option(
            "--plate-thickness",
            type=click.FloatRange(min=0.0, min_open=True),
            default=DEFAULT_PLATE_THICKNESS_M,
            show_default=True,
            help="Thickness of the tag plate (behind the printed face), metres.",
        ),
    ]
    return _with_options(func, options)


def tag_plate_occluders(robot: Any, tag_plate: Path | None, plate_size: float, plate_thickness: float) -> tuple:
    """The occluders of ``--tag-plate`` (none without it), on the file's ``ee_link`` or the robot's."""
    if tag_plate is None:
        return ()
    from tracking.occluders import read_tag_plate

    return (read_tag_plate(tag_plate, default_link=robot.ee_link, size_m=plate_size, thickness_m=plate_thickness),)
