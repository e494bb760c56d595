"""CSV and Parquet: the project's long table layout, per-stream exports, and mapped foreign tables.

*Long layout* (what :func:`write_table` writes and reads back exactly): one row per sample of any stream, columns
``stream`` (name), ``t_ns`` (int64) and ``<stream>.<channel>`` (float64) for every channel of every stream; a row's
columns of other streams are empty. Parquet files also carry the log metadata and per-stream provenance as JSON in
the schema metadata key ``palletrone``.

*The lab's MATLAB-style CSV* (what its analysis scripts write, ``rostopic echo -p`` of ``/data_log``): columns
``time`` (ns since the recording's start), ``layout.data_offset`` and ``data[0]`` … ``data[92]`` (or ``data[63]``;
``field.data0`` … and ``%time`` are read too). It is recognised without a topic map and read with the lab profiles
exactly as the ``/data_log`` bags are (:func:`palletrone_logs.mapping.lab_map`: the same columns, frames and the
logger's own time step for the sample times).

*Foreign tables* need a topic map whose stream entries name columns: ``fields = {accel_x = "ax", …}``, with
``time_column`` (default ``t_ns``) and ``time_unit`` (``ns``, ``us``, ``ms`` or ``s``; default ``ns``), and ``frame``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import atomic_path
from .errors import CorruptLogError, LogError, MappingError, OutputError
from .mapping import TopicMap, convert_frames
from .model import FlightLog, LogMetadata, Provenance, Stream, stream_from_columns
from .schema import STREAMS

UNITS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}


def long_frame(log: FlightLog) -> pd.DataFrame:
    """The long layout of ``log`` as a DataFrame."""
    parts = []
    for name, s in log.items():
        df = pd.DataFrame(np.array(s.data), columns=[f"{name}.{c}" for c in s.channels])
        df.insert(0, "t_ns", np.array(s.t_ns))
        df.insert(0, "stream", name)
        parts.append(df)
    if not parts:
        return pd.DataFrame({"stream": pd.Series([], dtype=str), "t_ns": pd.Series([], dtype=np.int64)})
    out = pd.concat(parts, ignore_index=True, sort=False)
    out["t_ns"] = out["t_ns"].astype(np.int64)
    return out


def _meta_json(log: FlightLog) -> str:
    return json.dumps({
        "format": "palletrone-long-1",
        "metadata": {"source_file": log.metadata.source_file, "format": log.metadata.format,
                     "profile": log.metadata.profile, "attributes": [list(kv) for kv in log.metadata.attributes]},
        "provenance": {n: {"topic": s.provenance.topic, "msgtype": s.provenance.msgtype,
                           "time_source": s.provenance.time_source, "frame": s.provenance.frame}
                       for n, s in log.items()},
    })


def write_table(log: FlightLog, out: str | Path, *, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write ``log`` in the long layout to ``.csv`` or ``.parquet`` (atomically; never over one of ``inputs``)."""
    target = Path(out)
    df = long_frame(log)
    with atomic_path(target, inputs=inputs) as tmp:
        if target.suffix.lower() == ".parquet":
            write_parquet(df, tmp, {"palletrone": _meta_json(log)})
        elif target.suffix.lower() == ".csv":
            df.to_csv(tmp, index=False)
        else:
            raise OutputError(target, "table output must end in .csv or .parquet")
    return target


def write_parquet(df: pd.DataFrame, path: Path, meta: dict[str, str] | None = None) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    if meta:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **meta})
    pq.write_table(table, path)


def export_stream(log: FlightLog, name: str, out: str | Path, *, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write one stream as a table with columns ``t_ns`` and its channel names (``.csv`` or ``.parquet``; atomically,
    never over one of ``inputs``). A stream the log lacks is a :class:`LogError` naming the log."""
    target = Path(out)
    suffix = target.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise OutputError(target, "export output must end in .csv or .parquet")
    if name not in log:
        where = log.metadata.source_file or None
        if name not in STREAMS:
            raise LogError(where, f"--stream {name!r}: no such stream; the streams are {', '.join(STREAMS)}")
        raise LogError(where, f"--stream {name!r}: the log has no such stream; it has {', '.join(log) or 'none'}")
    df = log[name].to_pandas()
    with atomic_path(target, inputs=inputs) as tmp:
        if suffix == ".parquet":
            write_parquet(df, tmp)
        else:
            df.to_csv(tmp, index=False)
    return target


def _read_any(path: Path, fmt: str) -> tuple[pd.DataFrame, dict[str, Any]]:
    try:
        if fmt == "parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            raw = (table.schema.metadata or {}).get(b"palletrone")
            meta = json.loads(raw) if raw else {}
            return table.to_pandas(), meta
        return pd.read_csv(path, low_memory=False), {}
    except (OSError, ValueError, pd.errors.ParserError, UnicodeDecodeError) as err:
        raise CorruptLogError(path, f"cannot read the {fmt} table ({type(err).__name__}: {err})") from err
    except Exception as err:  # pyarrow raises ArrowInvalid and friends
        raise CorruptLogError(path, f"cannot read the {fmt} table ({type(err).__name__}: {err})") from err


def read_table(path: Path, fmt: str, topic_map: TopicMap | None) -> FlightLog:
    """Read a CSV/Parquet table: the long layout or the lab's without a map, a foreign table with one."""
    df, meta = _read_any(path, fmt)
    if topic_map is not None:
        return _read_mapped(path, fmt, df, topic_map)
    if "stream" in df.columns and "t_ns" in df.columns:
        return _read_long(path, fmt, df, meta)
    lab = lab_columns(df)
    if lab is not None:
        return _read_lab(path, fmt, df, *lab)
    raise MappingError(path, f"a {fmt} table that is not in the palletrone long layout (columns 'stream', 't_ns', "
                             f"'<stream>.<channel>') nor the lab's (time, data[0] … data[92]) needs --topics with "
                             f"column names; it has columns "
                             f"{list(df.columns)[:12]}")


LAB_TIME = ("time", "%time", "field.time")


def lab_columns(df: pd.DataFrame) -> tuple[str, list[str]] | None:
    """The time column and the 64 or 93 data columns (in index order) of a lab MATLAB-style table, else ``None``."""
    tcol = next((c for c in LAB_TIME if c in df.columns), None)
    if tcol is None:
        return None
    for pattern in ("data[{}]", "field.data{}", "data{}"):
        cols = [pattern.format(i) for i in range(93)]
        n = next((k for k in (93, 64) if all(c in df.columns for c in cols[:k])), 0)
        if n and pattern.format(n) not in df.columns:
            return tcol, cols[:n]
    return None


def _read_lab(path: Path, fmt: str, df: pd.DataFrame, tcol: str, cols: list[str]) -> FlightLog:
    """A lab MATLAB-style table through the same lab profile and stream builder as the ``/data_log`` bags."""
    from .mapping import LAB_TOPIC, LAB_TYPE, build_stream, lab_map, required_paths
    from .rawsource import TopicData

    try:
        t = pd.to_numeric(df[tcol], errors="raise").to_numpy(dtype=np.float64)
    except (ValueError, TypeError) as err:
        raise CorruptLogError(path, f"column {tcol!r} is not numeric ({err})") from err
    if not bool(np.all(np.isfinite(t))):
        raise CorruptLogError(path, f"column {tcol!r} has empty or non-finite times")
    matrix = np.stack([_float_col(path, df, c) for c in cols], axis=1) if len(df) else np.zeros((0, len(cols)))
    data = TopicData(np.round(t).astype(np.int64), {"data": matrix})
    tmap = lab_map(len(cols))
    streams: list[Stream] = []
    for sm in tmap.streams.values():
        paths = required_paths(sm, LAB_TYPE, {}, None, path)
        st = build_stream(sm, LAB_TYPE, data, paths, {})
        streams.append(Stream(st.name, st.t_ns, st.data, st.channels,
                              Provenance(f"{path.name}:{LAB_TOPIC}", LAB_TYPE, st.provenance.time_source, "NED/FRD")))
    notes = tuple(tmap.notes) if len(df) else ("no messages",)
    return FlightLog(streams if len(df) else [], LogMetadata(str(path), fmt, tmap.profile, notes))


def _float_col(path: Path, df: pd.DataFrame, col: str) -> np.ndarray[Any, np.dtype[np.float64]]:
    try:
        return pd.to_numeric(df[col], errors="raise").to_numpy(dtype=np.float64, na_value=np.nan)
    except (ValueError, TypeError) as err:
        raise CorruptLogError(path, f"column {col!r} is not numeric ({err})") from err


def _read_long(path: Path, fmt: str, df: pd.DataFrame, meta: dict[str, Any]) -> FlightLog:
    prov = meta.get("provenance", {})
    streams: list[Stream] = []
    names = df["stream"].astype(str)
    for name in pd.unique(names):
        if name not in STREAMS:
            raise CorruptLogError(path, f"unknown stream {name!r} in the 'stream' column")
        rows = df[names == name]
        t = pd.to_numeric(rows["t_ns"], errors="coerce")
        if t.isna().any():
            raise CorruptLogError(path, f"stream {name!r}: 't_ns' has empty or non-numeric values")
        cols = {c.split(".", 1)[1]: _float_col(path, rows, c) for c in df.columns if c.startswith(f"{name}.")}
        p = prov.get(name, {})
        pv = Provenance(p.get("topic", f"{path.name}:{name}"), p.get("msgtype", ""), p.get("time_source", "column"),
                        p.get("frame", "NED/FRD"))
        streams.append(stream_from_columns(name, t.to_numpy(dtype=np.int64), cols, pv))
    md = meta.get("metadata", {})
    attrs = md.get("attributes", [])
    ok = isinstance(attrs, list) and all(isinstance(kv, list) and len(kv) == 2 and all(isinstance(x, str) for x in kv)
                                         for kv in attrs)
    return FlightLog(streams, LogMetadata(str(path), fmt, md.get("profile", "palletrone-long"),
                                          () if streams else ("no messages",),
                                          tuple((k, v) for k, v in attrs) if ok else ()))


def _read_mapped(path: Path, fmt: str, df: pd.DataFrame, tmap: TopicMap) -> FlightLog:
    streams: list[Stream] = []
    for sm in tmap.streams.values():
        tcol = str(sm.extra.get("time_column", "t_ns"))
        unit = str(sm.extra.get("time_unit", "ns"))
        if unit not in UNITS:
            raise MappingError(path, f"stream {sm.stream!r}: time_unit must be one of {list(UNITS)}, got {unit!r}")
        if tcol not in df.columns:
            raise MappingError(path, f"stream {sm.stream!r}: time column {tcol!r} not in the table; it has "
                                     f"{list(df.columns)[:12]}")
        fields = dict(sm.fields) or {c: c for c in STREAMS[sm.stream].channels if c in df.columns}
        missing = [c for c in fields.values() if c not in df.columns]
        if missing:
            raise MappingError(path, f"stream {sm.stream!r}: column {missing[0]!r} not in the table")
        tv = _float_col(path, df, tcol) if unit != "ns" else None
        if tv is not None:
            t = np.round(tv * UNITS[unit]).astype(np.int64)
        else:
            t = pd.to_numeric(df[tcol], errors="raise").to_numpy(dtype=np.int64)
        cols = {ch: _float_col(path, df, c) for ch, c in fields.items()}
        cols = convert_frames(sm.stream, cols, sm.world, sm.body)
        streams.append(stream_from_columns(sm.stream, t, cols,
                                           Provenance(f"{path.name}:{tcol}", "", "column", f"{sm.world}/{sm.body}")))
    return FlightLog(streams, LogMetadata(str(path), fmt, tmap.profile))
