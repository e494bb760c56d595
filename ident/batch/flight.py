"""The work of one flight: :func:`identify_file` loads a log, identifies it and returns its table rows. It never
raises for a bad file (an error row instead) and is what runs everywhere — in this process, in a local worker process
or on a Dask worker (:mod:`ident.batch.executors`)."""

from __future__ import annotations

import traceback
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from palletrone_logs import detect, load
from replay.params import load_params

from ..report import identify
from .settings import error_text, hash_entry, settings_of
from .table import report_rows


def identify_file(path: str, topics: str | None = None, profile: str = "paper", overrides: Sequence[str] = (),
                  *, content_hash_hex: str | None = None, debug: bool = False,
                  ignore_quality: bool = False) -> list[dict[str, Any]]:
    """The table rows of one flight: load ``path``, identify it, one row per mass segment.

    Never raises for a bad file (or any failure of the identification): the flight's one row then has ``error``
    set and empty quantities; so has a flight failing a unit/frame quality check, unless ``ignore_quality`` (then
    its failed checks are warnings of its rows). ``content_hash_hex``: the file's :func:`content_hash` when already
    computed. With ``debug`` an error row also carries the traceback under ``"traceback"`` (not a table column).
    Interrupts (``KeyboardInterrupt``, ``SystemExit``) propagate.
    """
    base: dict[str, Any] = {"file": str(path), "content_hash": content_hash_hex, "format": None,
                            "start_time": None, "duration_s": float("nan"), "settings": None, "settings_hash": None}
    try:
        base["settings"], base["settings_hash"] = settings_of(profile, overrides, topics, ignore_quality)
        if base["content_hash"] is None:
            base["content_hash"], unreadable = hash_entry(str(path))
            if unreadable is not None:  # e.g. permission denied, or a FIFO (never opened): one line
                return [{**base, "n_segments": 0, "error": unreadable, "warnings": "", "n_warnings": 0}]
        base["format"] = detect(path)
        log = load(path, topics)
        t0, t1 = log.t_start_ns, log.t_end_ns
        if t0 is not None and t1 is not None:
            base["start_time"] = datetime.fromtimestamp(t0 / 1e9, UTC).isoformat()
            base["duration_s"] = (t1 - t0) / 1e9
        rows = report_rows(identify(log, load_params(profile, overrides), ignore_quality=ignore_quality))
        if not rows:
            raise ValueError("the identification gave no mass segment")
        return [{**base, **r} for r in rows]
    except Exception as err:  # a bad file, or a failure on it: an error row, and the batch goes on
        row = {**base, "n_segments": 0, "error": error_text(err, str(path)), "warnings": "", "n_warnings": 0}
        if debug:
            row["traceback"] = traceback.format_exc()
        return [row]


def identify_call(path: str, topics: str | None, profile: str, overrides: list[str], h: str | None,
                  debug: bool, ignore_quality: bool = False) -> list[dict[str, Any]]:
    """:func:`identify_file` with positional arguments only: the task a runner sends to a worker."""
    return identify_file(path, topics, profile, overrides, content_hash_hex=h, debug=debug,
                         ignore_quality=ignore_quality)

