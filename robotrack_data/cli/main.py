"""``rtd``: the robot-tracking dataset toolkit.

Subcommands are imported lazily so that ``rtd --help`` stays instant.
"""

from __future__ import annotations

import sys

import click

from robotrack_data import __version__
from robotrack_data.allocator import keep_freed_memory
from robotrack_data.cli.calibrate import calibrate
from robotrack_data.cli.export import export
from robotrack_data.cli.fuse import fuse
from robotrack_data.cli.ingest import ingest
from robotrack_data.cli.label import label
from robotrack_data.cli.reference import ee_tag, reference
from robotrack_data.cli.release import release, verify
from robotrack_data.cli.report import overlay, report
from robotrack_data.cli.run import run, status
from robotrack_data.cli.score import export_poses, import_poses, score
from robotrack_data.cli.segment import segment
from robotrack_data.cli.synth import synth
from robotrack_data.cli.track import track
from robotrack_data.cli.train_segmenter import train_segmenter


class RtdGroup(click.Group):
    """The ``rtd`` group: click's usage errors (a bad option, a path that does not exist) in rtd's one-line
    ``error:`` form with exit code 1, like every other error rtd reports."""

    def main(self, *args, **kwargs):
        kwargs["standalone_mode"] = False
        try:
            code = super().main(*args, **kwargs)
        except click.UsageError as err:
            if type(err).__name__ == "NoArgsIsHelpError" and err.ctx is not None:  # bare `rtd`: its help
                click.echo(err.ctx.get_help())
                sys.exit(0)
            command = err.ctx.command_path if err.ctx is not None else "rtd"
            click.echo(f"error: {command}: {err.format_message()} (see '{command} --help')", err=True)
            sys.exit(1)
        except click.ClickException as err:
            click.echo(f"error: {err.format_message()}", err=True)
            sys.exit(1)
        except click.Abort:
            click.echo("interrupted", err=True)
            sys.exit(130)
        sys.exit(code if isinstance(code, int) else 0)


@click.group(cls=RtdGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="rtd")
def cli() -> None:
    """rtd — robot-tracking datasets: ROS 2 bags to sequences, references, tracks and scores.

    Stages: `rtd synth` writes realistic synthetic recordings with exact ground truth (the default
    data of the demo and the tests); `rtd ingest` turns ROS bags into sequence folders (H.264 stereo
    video + parquet tables); `rtd reference` solves AprilTag stereo-PnP reference poses, `rtd ee-tag`
    the tag mount; `rtd segment` segments the robot; `rtd calibrate` registers the robot to the camera
    from static frames; `rtd track` runs the stereo differentiable-rendering tracker (`rtd fuse` merges a forward and a
    reverse run); `rtd score`
    compares tracks with the reference (the paper's tables); `rtd overlay` and `rtd report` show them;
    `rtd import-poses` / `export-poses` exchange tracks with other tools, `rtd export` writes LeRobot datasets and
    Foxglove/Rerun MCAPs, `rtd label` renders segmentation labels from trusted poses and
    `rtd train-segmenter` trains a real-time segmenter on them. `rtd run` / `rtd status`
    chain the stages through a pipeline file, `rtd release` / `rtd verify` publish a dataset.
    Conventions: T_a_b maps points in frame b into frame a; cameras are OpenCV optical frames; data in
    SI units (m, rad, ns).
    """
    keep_freed_memory()  # this process's large per-frame arrays reuse freed memory (robotrack_data.allocator)


cli.add_command(synth)
cli.add_command(ingest)
cli.add_command(reference)
cli.add_command(ee_tag)
cli.add_command(segment)
cli.add_command(track)
cli.add_command(fuse)
cli.add_command(calibrate)
cli.add_command(import_poses)
cli.add_command(export_poses)
cli.add_command(label)
cli.add_command(train_segmenter)
cli.add_command(export)
cli.add_command(score)
cli.add_command(run)
cli.add_command(status)
cli.add_command(release)
cli.add_command(verify)
cli.add_command(overlay)
cli.add_command(report)

if __name__ == "__main__":
    cli()
