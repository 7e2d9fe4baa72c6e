"""Exception hierarchy.

``PhshapeError`` is what the CLI catches and maps to exit codes; everything a user can cause
(bad file, bad config, bad argument) is an ``InputError`` (also a ``ValueError``).
"""

from __future__ import annotations


class PhshapeError(Exception):
    """Base class of every error phshape raises on purpose."""


class InputError(PhshapeError, ValueError):
    """Bad user input: an argument, a file's content or a config value."""


class CaptureFormatError(InputError):
    """A capture file that cannot be read (wrong format, corrupt, unsupported version).

    Parameters
    ----------
    message : str
        What is wrong and, where possible, what to do.
    path, line, column : optional
        Where in the file; included in ``str(err)`` as ``path, line L, column C: message``.
    """

    def __init__(self, message: str, *, path=None, line: int | None = None,
                 column: int | None = None) -> None:
        self.path = path
        self.line = line
        self.column = column
        self.reason = message
        where = []
        if path is not None:
            where.append(str(path))
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column}")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)


class UsageError(InputError):
    """An unknown name or a bad value of a command-line option (``--family``, ``--methods``...):
    a usage error, exit code 2, as the option parser's own choice errors."""


class ConfigError(InputError):
    """A configuration file or value that is invalid."""


class ModelFileError(InputError):
    """A calibration/model JSON file that is corrupt or does not match the run."""


class ConvergenceWarning(UserWarning):
    """A solver did not converge for some frames (they are recorded, not dropped)."""


class DataWarning(UserWarning):
    """Something about the input a run reports (a cut export, frame gaps, frames without a
    pose...): the run routes it to the manifest, the report, stderr and ``--strict``."""
