"""Errors raised by the replay layer.

Each subclasses a builtin so callers can catch either the specific or the generic type.
"""

from __future__ import annotations

from palletrone_logs.errors import PalletroneError

__all__ = ["MissingStreamError", "ParameterError", "ReplayError"]


class ReplayError(PalletroneError):
    """Base class of every error raised by :mod:`replay` (a :class:`PalletroneError`, so every CLI prints it as one
    line)."""


class MissingStreamError(ReplayError, KeyError):
    """A log lacks a stream an operation needs; the message names the stream and the file."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class ParameterError(ReplayError, ValueError):
    """A parameter set, profile file or ``--set key=value`` override is invalid.

    The message names the offending key (dotted path) and, for unknown keys, lists the valid keys nearby.
    """
