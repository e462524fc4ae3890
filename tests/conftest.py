"""Shared fixtures: small synthetic recordings written once per test session."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

# A shell starts a background job (`make test &`, `nohup … &`) with SIGINT ignored, and an ignored signal stays
# ignored through exec: the Ctrl-C tests would then interrupt nothing (`_thread.interrupt_main` does nothing
# either), in this process and in the `rtd` processes they start. A handler is not inherited through exec, so
# installing Python's own here gives every child the default disposition back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

MED7_DIR = Path(os.environ.get("RTD_MED7_DIR", Path(__file__).resolve().parents[2] / "shared/robots/lbr_med7"))


@pytest.fixture(scope="session")
def med7_dir() -> Path:
    """The real LBR Med 7 description (tests that need it skip cleanly without it)."""
    if not (MED7_DIR / "lbr_med7.urdf").is_file():
        pytest.skip(f"real LBR Med 7 description not found at {MED7_DIR} (set RTD_MED7_DIR)")
    return MED7_DIR


@pytest.fixture(scope="session")
def synth_small(tmp_path_factory: pytest.TempPathFactory):
    """A 12-frame 320x180 robot-motion sequence with depth (MCAP)."""
    from robotrack_data.synth import SynthConfig, synthesize

    out = tmp_path_factory.mktemp("synth") / "small_seq"
    config = SynthConfig(frames=12, width=320, height=180, seed=3, depth=True, storage="mcap")
    return synthesize(out, config), config


@pytest.fixture
def make_unwritable():
    """``make(folder)``: make ``folder`` (not there yet) refuse new files: its mode for an ordinary user; for root,
    which ignores modes, a link to a kernel folder that refuses writes even to root (skips where there is none)."""
    import os

    def make(folder: Path) -> None:
        if os.geteuid() != 0:
            folder.mkdir()
            folder.chmod(0o555)
            return
        target = Path("/sys/kernel")
        try:
            (target / ".rtd-probe").write_text("")
        except OSError:
            folder.symlink_to(target, target_is_directory=True)
            return
        (target / ".rtd-probe").unlink()
        pytest.skip("no folder here refuses writes to root")

    return make
