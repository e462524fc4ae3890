"""Library errors name the parameters of the library call; the CLI shows them as the flags of the command."""

from __future__ import annotations

import pickle

import click
import pytest
from click.testing import CliRunner

from robotrack_data.cli.common import error_message, flag_of, options_named
from robotrack_data.cli.main import cli
from robotrack_data.errors import OutputExistsError, RtdError, SynthError


@click.command()
@click.option("--every", type=int, default=1)
@click.option("--force", is_flag=True)
@click.option("--no-overlay", is_flag=True)
@click.option("--still-check/--no-still-check", default=True)
@click.option("--depth", default="auto")
@click.option("--sync-tolerance", type=float, default=5.0)
@click.option("--camera-info-left", default=None)
@click.option("--frames", "frames_spec", default="start")
def _command(**_: object) -> None:
    """A command with the kinds of options rtd's commands have."""


def _ctx() -> click.Context:
    return click.Context(_command)


@pytest.mark.parametrize(
    ("name", "value", "flag"),
    [
        ("every", None, "--every"),
        ("force", "True", "--force"),
        ("overlay", "False", "--no-overlay"),  # a lone --no-x flag is the library's x=False
        ("check_still", "False", "--no-still-check"),  # another name (cli/common.py's table), the off switch
        ("depth", "stereo", "--depth stereo"),
        ("sync_tolerance_ns", None, "--sync-tolerance"),  # the unit suffix left to the flag's help
        ("left_info", None, "--camera-info-left"),
        ("spec", None, "--frames"),
        ("seed", None, None),  # the command has no such option
    ],
)
def test_a_library_parameter_is_spelt_as_the_flag_of_the_command(name, value, flag):
    assert flag_of(_ctx(), name, value) == flag


def test_the_message_names_the_flag_where_the_command_has_one_else_the_parameter():
    err = RtdError("`every` must be at least 1, got 0; `seed` too; the word every stays", param=("every", "seed"))
    assert err.params == ("every", "seed")
    assert str(err) == "`every` must be at least 1, got 0; `seed` too; the word every stays"
    assert error_message(err, _ctx()) == "--every must be at least 1, got 0; `seed` too; the word every stays"
    exists = OutputExistsError("out exists; pass `force=True` to overwrite it", param="force")
    assert error_message(exists, _ctx()) == "out exists; pass --force to overwrite it"
    assert error_message(exists, None) == str(exists), "outside a command: the library's spelling"
    assert error_message(RtdError("`every` is not declared"), _ctx()) == "`every` is not declared"


def test_params_cross_processes_and_renames_apply_to_the_errors_inside():
    err = pickle.loads(pickle.dumps(SynthError("`resolution` too small", param="resolution")))
    assert type(err) is SynthError and err.params == ("resolution",)
    with pytest.raises(SynthError) as caught, options_named(resolution="every"):
        raise err
    assert error_message(caught.value, _ctx()) == "--every too small"


def test_rtd_commands_name_their_flags(tmp_path):
    """Bad values that the library rejects (not click): the error line names the flag the user typed."""
    runner = CliRunner()
    res = runner.invoke(cli, ["ingest", str(tmp_path), "--every", "0"])
    assert res.exit_code == 1 and "error: --every must be at least 1, got 0" in res.output, res.output
    res = runner.invoke(cli, ["synth", str(tmp_path / "s"), "--frames", "4"])
    assert res.exit_code == 1 and "error: --frames must be at least 8" in res.output, res.output
    res = runner.invoke(cli, ["synth", str(tmp_path / "s"), "--mask-resolution", "8x8"])
    assert res.exit_code == 1 and "error: --mask-resolution must be (W, H) of at least 16 px" in res.output, res.output
    assert "`" not in res.output and not (tmp_path / "s").exists()
