"""Errors of the log layer.

Every error a user can cause by handing us a bad file or a bad option is one of these. They subclass the builtin
that fits (``ValueError``, ``FileNotFoundError``, ``KeyError``…), so callers can catch either. Messages name the file
and the problem in one line; the CLIs print exactly ``str(err)``.
"""

from __future__ import annotations

from pathlib import Path


class PalletroneError(Exception):
    """Base of every error raised on purpose by this project."""


def _where(path: str | Path | None, problem: str) -> str:
    return f"{path}: {problem}" if path is not None else problem


class LogError(PalletroneError):
    """A problem with one log file. ``path`` is the file, ``problem`` the reason."""

    def __init__(self, path: str | Path | None, problem: str) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(_where(path, problem))

    def __str__(self) -> str:
        return _where(self.path, self.problem)


class LogNotFoundError(LogError, FileNotFoundError):
    """The file does not exist or cannot be opened."""


class UnknownFormatError(LogError, ValueError):
    """The file is not a format we can read (by magic bytes and suffix)."""


class CorruptLogError(LogError, ValueError):
    """The file claims a known format but its content is broken."""


class TruncatedLogError(CorruptLogError):
    """The file ends in the middle of a record."""


class UnknownMessageTypeError(LogError, KeyError):
    """A message type has no definition in the file and is not a standard type."""


class MappingError(LogError, ValueError):
    """A topic map (``--topics``) is malformed or names topics/fields the log does not have."""


class SchemaError(PalletroneError, ValueError):
    """A stream or channel does not fit the canonical flight-log model."""


class OutputError(LogError, OSError):
    """An output file cannot be written (bad suffix, unwritable place)."""
