"""``rtd fuse``: per frame the better of a forward and a reverse track of one sequence."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import reports_errors


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--forward", "forward", required=True, help="The forward run (SEQDIR/tracks/<RUN>).")
@click.option("--reverse", "reverse", required=True, help="The reverse run (made with rtd track --reverse).")
@click.option("--name", required=True, help="The fused run's name (SEQDIR/tracks/<NAME>).")
@click.option("--force", is_flag=True, help="Replace an existing run of that name.")
@reports_errors
def fuse(seqdir: Path, forward: str, reverse: str, name: str, force: bool) -> None:
    """Fuse a forward and a reverse track of SEQDIR frame by frame into SEQDIR/tracks/<NAME>.

    After a fast motion a forward run lags behind the robot and a reverse run, which meets the motion the
    other way round, is still right (and the other way round where the reverse run lags). Per frame the
    pose of the run with the better quality flag (converged > lagging > lost) is taken, then the one with
    the lower tracking loss; poses.parquet's fused_from says which, meta.json how many from each.
    """
    from tracking.fusion import fuse_sequence_tracks

    result = fuse_sequence_tracks(seqdir, forward, reverse, name, force=force)
    click.echo(
        f"wrote {result.out_dir}: {result.n_frames} frames, {result.from_forward} from {forward}, "
        f"{result.from_reverse} from {reverse}"
    )
