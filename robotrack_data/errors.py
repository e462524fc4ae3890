"""The one error hierarchy of rtd.

Library code raises a subclass of :class:`RtdError` for every failure a user can cause (bad input,
missing files, inconsistent data). The CLI turns these into a one-line message and exit code 1;
anything else is a bug and keeps its traceback.
"""


class RtdError(Exception):
    """Root of every error rtd raises on purpose."""


class SchemaError(RtdError):
    """A table does not match its versioned schema."""


class RobotModelError(RtdError):
    """A robot description (URDF, meshes, joint names) cannot be loaded or used."""


class RenderError(RtdError):
    """Bad input to the renderer (shapes, camera parameters)."""


class SynthError(RtdError):
    """Bad synthesis parameters or an output that cannot be written."""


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
