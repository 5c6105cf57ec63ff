"""Exceptions of dvf-geo, all rooted in :class:`DvfGeoError`."""

from __future__ import annotations

import errno
from os import PathLike
from pathlib import Path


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


class OutputError(DvfGeoError):
    """The output folder cannot be written (read-only, full, removed during the run)."""


#: errno values that mean the output cannot be written, whatever is tried next.
OUTPUT_ERRNOS = frozenset({errno.EACCES, errno.ENOSPC, errno.EROFS, errno.EDQUOT})


def output_fault(exc: BaseException, out: str | PathLike) -> OutputError | None:
    """The :class:`OutputError` an OS error writing under ``out`` means (None: another
    fault): a full or read-only file system, no permission, or the folder gone."""
    if not isinstance(exc, OSError):
        return None
    name = str(exc.filename or "")
    gone = isinstance(exc, FileNotFoundError) and name.startswith(str(out)) \
        and not Path(name).parent.is_dir()           # the folder it wrote into is gone
    if exc.errno in OUTPUT_ERRNOS or gone:
        what = "the output folder was removed" if gone else exc.strerror or str(exc)
        return OutputError(f"cannot write the outputs ({what})", out)
    return None


class OutputExistsError(DvfGeoError):
    """An output exists and ``--overwrite`` was not given."""
