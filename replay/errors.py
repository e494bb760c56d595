"""Errors raised by the replay layer.

Each subclasses a builtin so callers can catch either the specific or the generic type.
"""

from __future__ import annotations

__all__ = ["ParameterError", "ReplayError"]


class ReplayError(Exception):
    """Base class of every error raised by :mod:`replay`."""


class ParameterError(ReplayError, ValueError):
    """A parameter set, profile file or ``--set key=value`` override is invalid.

    The message names the offending key (dotted path) and, for unknown keys, lists the valid keys nearby.
    """
