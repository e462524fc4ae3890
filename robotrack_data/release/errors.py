"""Errors of releases."""

from robotrack_data.errors import RtdError


class ReleaseError(RtdError):
    """A dataset that cannot be released, or a release (or archive) that cannot be read safely."""
