"""Errors of the review layer. They subclass :class:`~palletrone_logs.errors.PalletroneError` (so every CLI prints
them as one line, exit 2) and the builtin that fits."""

from __future__ import annotations

from palletrone_logs.errors import PalletroneError


class ReviewError(PalletroneError):
    """Base of every error raised on purpose by :mod:`dashboards`."""


class ViewerError(ReviewError, RuntimeError):
    """The viewer side failed: no display for ``--spawn``, no ``rerun``/``chromium`` executable, a server that did not
    start, a screenshot that was not written."""


class UnknownBlueprintError(ReviewError, ValueError):
    """``--blueprint`` names no blueprint of :data:`dashboards.blueprints.BLUEPRINTS`."""


class AlignError(ReviewError, ValueError):
    """``--align`` is not ``start``, ``takeoff``, ``push``, ``cargo`` or ``offset:NAME=SECONDS[,...]``."""


class FlightNameError(ReviewError, ValueError):
    """A multi-flight option (``--align offset:``, ``--set NAME:KEY=VALUE``, ``--flight-profile``) names no flight
    of the review, or no flight log was found."""
