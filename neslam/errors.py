"""Exceptions raised for bad user input.

Every error names the file (and line) or the config field at fault, so that a user with a
broken dataset knows what to fix without reading a traceback.
"""

from __future__ import annotations


class NeslamError(Exception):
    """Base class of every error neslam raises on purpose."""


class DataError(NeslamError, ValueError):
    """A dataset file or folder is missing, unreadable or malformed."""

    def __init__(self, message: str, path: object = None, line: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)
        self.path = path
        self.line = line


class ConfigError(NeslamError, ValueError):
    """A configuration value is out of range or of the wrong type."""

    def __init__(self, field: str, message: str):
        super().__init__(f"config field '{field}': {message}")
        self.field = field
        self.message = message


class ShapeError(NeslamError, ValueError):
    """A tensor or array argument has the wrong shape or dtype."""


class TrackingLost(NeslamError, RuntimeError):
    """Tracking of a frame failed (non-finite or diverging loss)."""


class OutputError(NeslamError, OSError):
    """An output path cannot be made or written, or a run folder may not be used."""

    def __init__(self, message: str, path: object = None):
        super().__init__(f"{path}: {message}" if path is not None else message)
        self.path = path


class RunInterrupted(NeslamError):
    """A run stopped on Ctrl-C or SIGTERM after saving what it had (see ``neslam run``)."""

    def __init__(self, message: str, signal_name: str = "SIGINT"):
        super().__init__(message)
        self.signal_name = signal_name
