"""Exceptions of dvf-geo, all rooted in :class:`DvfGeoError`."""

from __future__ import annotations

from os import PathLike


class DvfGeoError(Exception):
    """Base class of every error dvf-geo raises on purpose.

    The command line prints ``str(error)`` as one line and exits non-zero.

    Parameters
    ----------
    message
        What went wrong.
    path
        The file the problem is about; it is put in front of the message.
    """

    exit_code = 1

    def __init__(self, message: str, path: str | PathLike | None = None) -> None:
        self.path = None if path is None else str(path)
        self.message = " ".join(str(message).split())  # always one line
        super().__init__(f"{self.path}: {self.message}" if self.path else self.message)


class InputError(DvfGeoError):
    """A file or value given by the user cannot be used."""


class PointCloudError(InputError):
    """A point cloud file is missing, unreadable or inconsistent."""


class CameraModelError(InputError):
    """A COLMAP model or image is missing, malformed or inconsistent."""


class ConfigError(InputError):
    """A configuration value or file is invalid."""


class ResourceError(DvfGeoError):
    """The run cannot be done within a limit of the machine (memory, disk)."""


class OutputExistsError(DvfGeoError):
    """An output exists and ``--overwrite`` was not given."""
