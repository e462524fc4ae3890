"""The one error hierarchy of rtd.

Library code raises a subclass of :class:`RtdError` for every failure a user can cause (bad input,
missing files, inconsistent data). The CLI turns these into a one-line message and exit code 1;
anything else is a bug and keeps its traceback.

An error about an argument of the library call names it as the library spells it: its message mentions the
parameter in backticks (`` `every` ``, or `` `force=True` `` for the value to pass) and ``param=`` declares it.
A front end renders the mentions in its own terms (:meth:`RtdError.render`): the CLI shows the flag of the
command the user typed (``--every``, ``--force``, ``--no-overlay`` for `` `overlay=False` ``).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable


class RtdError(Exception):
    """Root of every error rtd raises on purpose.

    ``param``: the parameter(s) of the library call that the error is about, each mentioned in the message as
    `` `name` `` or `` `name=value` `` (``params`` holds them, in order).
    """

    params: tuple[str, ...] = ()

    def __init__(self, *args: object, param: str | Iterable[str] | None = None) -> None:
        super().__init__(*args)
        if param is not None:
            self.params = (param,) if isinstance(param, str) else tuple(param)

    def render(self, spell: Callable[[str, str | None], str | None]) -> str:
        """The message with each mention of a declared parameter spelt by ``spell(name, value)`` (``value``:
        the text after ``=`` in `` `name=value` ``, else ``None``); where ``spell`` returns ``None`` the mention
        stays as the library wrote it."""
        text = str(self)
        if not self.params:
            return text
        names = "|".join(re.escape(p) for p in self.params)

        def sub(m: re.Match[str]) -> str:
            spelt = spell(m.group(1), m.group(2))
            return m.group(0) if spelt is None else spelt

        return re.sub(rf"`({names})(?:=([^`]*))?`", sub, text)


class SchemaError(RtdError):
    """A table does not match its versioned schema."""


class RobotModelError(RtdError):
    """A robot description (URDF, meshes, joint names) cannot be loaded or used."""


class RenderError(RtdError):
    """Bad input to the renderer (shapes, camera parameters)."""


class SynthError(RtdError):
    """Bad synthesis parameters or an output that cannot be written."""


class SynthParameterError(SynthError, ValueError):
    """A bad parameter of the mask noise (:class:`~robotrack_data.synth.noise.MaskNoise`, its presets); a
    :class:`ValueError` too, as these checks raised before."""


class OutputExistsError(RtdError):
    """An output exists and the caller did not ask to overwrite it."""


class OutputError(RtdError):
    """An output cannot be created, written or committed (a read-only or full disk, no permission, a name
    too long for the file system)."""


class CameraError(RtdError):
    """Inconsistent camera parameters."""


class MaskError(RtdError):
    """Missing, unreadable or inconsistent segmentation masks."""


class SequenceError(RtdError):
    """A sequence folder that is missing files or inconsistent."""


class TransformFileError(RtdError):
    """A transform JSON that cannot be read or holds no valid rigid transform under its key."""


class SidecarError(RtdError):
    """A JSON sidecar that does not match its schema (``schemas/sidecars/``) as rtd writes it."""
