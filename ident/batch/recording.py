"""The batch table as a Rerun recording (``palletrone-ident batch … --review OUT.rrd``): a trend you can scrub.

Two timelines: ``flight_start`` (timestamp: the flight's first sample, UTC) and ``flight`` (sequence: the flight's
place in the batch, by start time then file — as the trend plot orders them; a flight whose start is unknown, e.g.
one that could not be read, is on this timeline only). Entities (every value a scalar in the unit its column name
says: ``_kg``, ``_m``, ``_kgm2``, ``_s``, ``_hz``, ``_db``, ``_deg``…; NaN or inf — not identified — is not logged):

- ``batch/flights/<column>``: each per-flight figure of the table (duration, handle arm, FRF fidelity, rendered
  admittance, human wrench statistics…), one sample per identified flight;
- ``batch/segments/<i>/<column>``: each per-segment figure (mass and its routes, CoM, J, excitation…) of mass
  segment ``i``, one sample per flight that has that segment;
- ``batch/failed``: the marker series, 1 for a flight that failed, 0 for one identified, one sample per flight;
- ``batch/log``: one TextLog line per flight (its file name; a failed one at level ERROR with its error);
- ``batch/table`` (static): a TextDocument naming the table and counting the flights.

Written with ``send_columns`` (one call per entity), never row by row.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .table import BOOL_COLUMNS, COLUMNS, SEGMENT_PREFIXES
from .trend import flight_order

APPLICATION_ID = "palletrone-batch"
NOT_FIGURES = ("segment",)  # numeric columns that are no figure of the flight (the segment's index)


def _numeric(df: pd.DataFrame) -> list[str]:
    """The numeric figure columns of ``df`` (floats and counts, not flags), in the table's order."""
    out = []
    for c in df.columns:
        if c in NOT_FIGURES or c in BOOL_COLUMNS or c == "traceback":
            continue
        kind = df[c].dtype.kind if not isinstance(df[c].dtype, pd.BooleanDtype) else "b"
        if kind in "fiu" or (isinstance(df[c].dtype, pd.Int64Dtype)):
            out.append(str(c))
    return sorted(out, key=lambda c: (COLUMNS.index(c) if c in COLUMNS else len(COLUMNS), c))


def _is_segment_column(c: str) -> bool:
    return c.startswith(SEGMENT_PREFIXES)


def _start_ns(text: Any) -> int | None:
    """An ISO 8601 start time (the table's ``start_time``) as ns since the Unix epoch; ``None`` when unknown."""
    if text is None or text is pd.NA or (isinstance(text, float) and np.isnan(text)):
        return None
    try:
        return int(pd.Timestamp(str(text)).value)
    except (ValueError, TypeError):
        return None


class _Flights:
    """The flights of a table in batch order: ``files``, ``start_ns`` (``None``: unknown), ``failed``."""

    def __init__(self, df: pd.DataFrame) -> None:
        self.files = flight_order(df)
        first = df.drop_duplicates("file").set_index("file")
        self.start_ns = [_start_ns(first.loc[f, "start_time"]) for f in self.files]
        failed = df.groupby("file")["error"].apply(lambda e: bool(e.notna().any()))
        self.failed = [bool(failed[f]) for f in self.files]
        self.errors = {f: str(first.loc[f, "error"]) for f, bad in zip(self.files, self.failed, strict=True) if bad}
        self.index = {f: i for i, f in enumerate(self.files)}


def write_recording(df: pd.DataFrame, path: Path, *, name: str = "batch") -> int:
    """Write the batch table ``df`` (:func:`ident.batch.table.to_frame`) as a Rerun recording at ``path`` (entities
    in the module docstring); the caller makes it atomic (``path`` is a temporary name). ``name``: the recording's
    name (the table's file name). Returns the number of scalar series written."""
    os.environ.setdefault("RUST_LOG", "off")  # Rerun's own log lines beside ours (see dashboards.cli)
    import rerun as rr

    fl = _Flights(df)
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(str(path))
    n_series = 0

    def send(entity: str, flights: list[int], columns: Any) -> None:
        """``columns`` of the flights at positions ``flights`` (batch order): those with a start time on both
        timelines, the others on ``flight`` only."""
        timed = [k for k, i in enumerate(flights) if fl.start_ns[i] is not None]
        untimed = [k for k, i in enumerate(flights) if fl.start_ns[i] is None]
        for rows, with_start in ((timed, True), (untimed, False)):
            if not rows:
                continue
            seq = np.asarray([flights[k] for k in rows], dtype=np.int64)
            indexes = [rr.TimeColumn("flight", sequence=seq)]
            if with_start:
                ts = np.asarray([fl.start_ns[flights[k]] for k in rows], dtype="int64").astype("datetime64[ns]")
                indexes.append(rr.TimeColumn("flight_start", timestamp=ts))
            rec.send_columns(entity, indexes=indexes, columns=columns(rows))

    try:
        if name:
            rec.send_recording_name(name)
        n_failed = sum(fl.failed)
        rec.log("batch/table", rr.TextDocument(f"{name}: {len(fl.files)} flight(s), {n_failed} failed", media_type=
                                               "text/plain"), static=True)
        every = list(range(len(fl.files)))
        marker = np.asarray(fl.failed, dtype=float)
        if every:
            send("batch/failed", every, lambda rows: rr.Scalars.columns(scalars=marker[rows]))
            lines = [f"{Path(f).name}: FAILED: {fl.errors[f]}" if bad else f"{Path(f).name}: identified"
                     for f, bad in zip(fl.files, fl.failed, strict=True)]
            levels = ["ERROR" if bad else "INFO" for bad in fl.failed]
            send("batch/log", every, lambda rows: rr.TextLog.columns(text=[lines[k] for k in rows],
                                                                     level=[levels[k] for k in rows]))
            n_series += 1
        ok = df[df["error"].isna()]
        first = ok.drop_duplicates("file")
        for col in _numeric(df):
            segments = ok["segment"].dropna().to_numpy(dtype=np.int64)
            groups = ([(f"batch/segments/{s}/{col}", ok[ok["segment"] == s]) for s in sorted(set(segments.tolist()))]
                      if _is_segment_column(col) else [(f"batch/flights/{col}", first)])
            for entity, g in groups:
                values = pd.to_numeric(g[col], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
                keep = np.isfinite(values)
                if not keep.any():
                    continue
                pos = [fl.index[f] for f in g["file"][keep]]
                order = np.argsort(pos, kind="stable")
                flights = [pos[k] for k in order]
                vals = values[keep][order]
                send(entity, flights, lambda rows, vals=vals: rr.Scalars.columns(scalars=vals[rows]))
                n_series += 1
        rec.flush(timeout_sec=60.0)
    finally:
        rec.disconnect()
    return n_series
