"""Writers from a :class:`FlightLog` to ROS 2 MCAP (bare ``.mcap``), rosbag2 sqlite3 (``.db3``), ROS 1 ``.bag``,
CSV and Parquet. Every writer writes to a temporary name beside the target and renames it into place, so a failure
never leaves a partial file.

ROS formats use the project's own topic layout (:data:`palletrone_logs.mapping.PROJECT_TOPICS`): standard message
types where one fits, ``palletrone_msgs`` custom types (definitions stored in the file) for the rest; or another
layout (``layout=``: any topic names, any type of :data:`~palletrone_logs.mapping.DEFAULT_FIELDS`) in ENU/FLU frames
(``frame="ENU/FLU"``: the loaders' conversions are their own inverses, so the same functions convert the other way).
The log's :attr:`~palletrone_logs.model.LogMetadata.attributes` are written as one JSON ``std_msgs/String`` message on
:data:`~palletrone_logs.mapping.METADATA_TOPIC`, which the loaders read back. Messages are
serialized in bulk: one prototype message is serialized by rosbags, its layout computed, and every sample's numbers
written into a copy of it at their fixed offsets. Header stamps and log times are the samples' ``t_ns``. A channel
group that a stream lacks but its message type carries is written as NaN (and dropped again when read back).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .atomic import atomic_path as atomic_path  # re-exported for older importers
from .errors import OutputError
from .mapping import DEFAULT_FIELDS, METADATA_TOPIC, METADATA_TYPE, PROJECT_TOPICS, convert_frames
from .model import FlightLog, Stream
from .rosmsg import compute_layout

CUSTOM_MSGS: dict[str, str] = {
    "palletrone_msgs/msg/Actuators": (
        "std_msgs/Header header\nfloat64[4] thrust\nfloat64[4] servo\nfloat64[] servo_cmd\nfloat64[] pwm\n"),
    "palletrone_msgs/msg/WrenchEstimate": (
        "std_msgs/Header header\ngeometry_msgs/Wrench dob\nfloat64 human_fx\nfloat64 human_fy\nfloat64 human_fz\n"
        "float64 human_tz\n"),
    "palletrone_msgs/msg/Reference": "std_msgs/Header header\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 yaw\n",
    "palletrone_msgs/msg/Mass": "std_msgs/Header header\nfloat64 mass\n",
    "palletrone_msgs/msg/Battery": "std_msgs/Header header\nfloat64 voltage\n",
}

ROS_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3", ".bag": "rosbag1"}
TABLE_SUFFIXES = {".csv": "csv", ".parquet": "parquet"}


def _typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    typs: dict[str, Any] = {}
    for name, text in CUSTOM_MSGS.items():
        typs.update(get_types_from_msg(text, name))
    store.register(typs)
    return store


def _set(obj: Any, path: str, value: Any) -> Any:
    """Return a copy of the (frozen-dataclass) message ``obj`` with field ``path`` set to ``value``."""
    import dataclasses

    head, _, rest = path.partition(".")
    if rest:
        return dataclasses.replace(obj, **{head: _set(getattr(obj, head), rest, value)})
    return dataclasses.replace(obj, **{head: value})


FRAME_IDS = {"NED/FRD": ("ned", "palletrone_frd"), "ENU/FLU": ("map", "base_link")}
"""``header.frame_id`` of world (pose) and body messages in each frame convention the writers write."""


def _prototype(store: Any, msgtype: str, stream: Stream, frame: str = "NED/FRD") -> Any:
    """A message of ``msgtype`` with zeros everywhere, sized for ``stream`` (sequences get their lengths)."""
    from rosbags.interfaces import Nodetype

    def build(mtype: str) -> Any:
        cls = store.types[mtype]
        kwargs: dict[str, Any] = {}
        for fname, (ntype, detail) in store.fielddefs[mtype][1]:
            if ntype == Nodetype.BASE:
                kwargs[fname] = "" if detail[0] == "string" else (0.0 if "float" in detail[0] else 0)
            elif ntype == Nodetype.NAME:
                kwargs[fname] = build(detail)
            elif ntype == Nodetype.ARRAY:
                (_st, sd), length = detail
                kwargs[fname] = np.zeros(length, dtype=np.float64 if "float" in sd[0] else np.int64).astype(
                    _np_dtype(sd[0]))
            else:
                (_st, sd), _b = detail
                kwargs[fname] = np.zeros(0, dtype=_np_dtype(sd[0]))
        return cls(**kwargs)

    msg = build(msgtype)
    if msgtype == "palletrone_msgs/msg/Actuators":
        if stream.has("servo_cmd_1"):
            msg = _set(msg, "servo_cmd", np.zeros(4))
        if stream.has("pwm_1"):
            msg = _set(msg, "pwm", np.zeros(8))
    if msgtype == "sensor_msgs/msg/Imu":
        cov = np.zeros(9)
        cov[0] = -1.0  # REP-145: orientation not provided
        msg = _set(msg, "orientation_covariance", cov)
        msg = _set(msg, "orientation.w", 1.0)
    if msgtype == "geometry_msgs/msg/PoseStamped" and not stream.has("qw"):
        msg = _set(msg, "pose.orientation.w", 1.0)
    if hasattr(msg, "header"):
        world, body = FRAME_IDS[frame]
        msg = _set(msg, "header.frame_id", world if msgtype == "geometry_msgs/msg/PoseStamped" else body)
    return msg


def _np_dtype(t: str) -> str:
    return {"float64": "<f8", "float32": "<f4", "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8",
            "uint8": "u1", "int8": "i1", "int16": "<i2", "uint16": "<u2", "bool": "u1", "byte": "u1",
            "char": "u1"}.get(t, "<f8")


class _Rows:
    """Serialized messages of ``msgtype`` for any samples of ``stream``: the prototype serialized once by rosbags,
    its layout computed, and each requested sample's numbers written into a copy at their fixed offsets."""

    def __init__(self, store: Any, stream: Stream, msgtype: str, ros1: bool, frame: str = "NED/FRD") -> None:
        proto = _prototype(store, msgtype, stream, frame)
        raw = bytes(store.serialize_ros1(proto, msgtype) if ros1 else store.serialize_cdr(proto, msgtype))
        self.raw = np.frombuffer(raw, np.uint8)
        self.layout = compute_layout(store, msgtype, raw, "ros1" if ros1 else "cdr")
        self.stream = stream
        self.fields = DEFAULT_FIELDS[stream.name][msgtype]

    def rows(self, idx: slice | NDArray[np.int64]) -> NDArray[np.uint8]:
        """Samples ``idx`` of the stream (a slice or (m,) indices) as an (m, L) uint8 array, in ``idx``'s order."""
        stream, layout = self.stream, self.layout
        t = np.asarray(stream.t_ns, dtype=np.int64)[idx]
        n = len(t)
        rows = np.tile(self.raw, (n, 1))
        sec = np.floor_divide(t, 1_000_000_000)
        nsec = t - sec * 1_000_000_000
        if "header.stamp.sec" in layout.leaves:  # a type without a header (std_msgs/Float64) has the log time only
            _put(rows, layout.leaves["header.stamp.sec"], sec.astype("<i4"))
            _put(rows, layout.leaves["header.stamp.nanosec"], nsec.astype("<u4"))
        for ch, path in self.fields.items():
            vals = stream[ch][idx] if ch in stream.channels else np.full(n, np.nan)
            if path.endswith("]"):
                base, i = path[:-1].rsplit("[", 1)
                leaf = layout.leaves[base]
                if leaf.count == 0:
                    continue
                sub = type(leaf)(leaf.offset + int(i) * 8, leaf.dtype, 1, False)
                _put(rows, sub, vals.astype("<f8"))
            else:
                _put(rows, layout.leaves[path], vals.astype(layout.leaves[path].dtype))
        return rows


def serialize_stream(store: Any, stream: Stream, msgtype: str, ros1: bool) -> NDArray[np.uint8]:
    """All samples of ``stream`` as serialized messages of ``msgtype``: an (N, L) uint8 array."""
    return _Rows(store, stream, msgtype, ros1).rows(slice(None))


def _put(rows: NDArray[np.uint8], leaf: Any, vals: NDArray[Any]) -> None:
    size = np.dtype(leaf.dtype).itemsize
    rows[:, leaf.offset:leaf.offset + size] = np.ascontiguousarray(vals).view(np.uint8).reshape(-1, size)


def in_frame(stream: Stream, frame: str) -> Stream:
    """``stream`` (world NED / body FRD) with its vectors and attitude in ``frame`` (``"NED/FRD"``: itself;
    ``"ENU/FLU"``: world ENU, body FLU), for writing only: the loaders' conversion to NED/FRD
    (:func:`~palletrone_logs.mapping.convert_frames`) is its own inverse, so it converts this way too."""
    if frame == "NED/FRD":
        return stream
    if frame != "ENU/FLU":
        raise ValueError(f"frame must be 'NED/FRD' or 'ENU/FLU', got {frame!r}")
    cols = convert_frames(stream.name, {c: stream[c] for c in stream.channels}, "ENU", "FLU")
    return Stream(stream.name, stream.t_ns, np.column_stack([cols[c] for c in stream.channels]), stream.channels,
                  stream.provenance)


def write_ros(log: FlightLog, out: str | Path, *, compress: bool = False,
              inputs: Iterable[str | Path | None] = (), layout: Mapping[str, tuple[str, str]] | None = None,
              frame: str = "NED/FRD", log_times: Mapping[str, NDArray[np.int64]] | None = None) -> Path:
    """Write ``log`` as a ROS log chosen by suffix: ``.mcap`` (ROS 2), ``.db3`` (rosbag2 sqlite3), ``.bag`` (ROS 1).

    ``compress``: zstd chunks for MCAP, lz4 chunks for ROS 1 (sqlite3 stays uncompressed). ``inputs``: files the
    output must not be (see :func:`atomic_path`). ``layout``: stream -> (topic, message type), default
    :data:`~palletrone_logs.mapping.PROJECT_TOPICS` (streams it leaves out are not written). ``frame``: the frames
    the messages are written in, ``"NED/FRD"`` or ``"ENU/FLU"`` (:func:`in_frame`). ``log_times``: per stream,
    (N,) int64 ns log (receive) times of its samples when they are not the header stamps (a pose stamped with its
    capture time, received later); messages are written in log-time order."""
    target = Path(out)
    kind = ROS_SUFFIXES.get(target.suffix.lower())
    if kind is None:
        raise OutputError(target, f"unknown output suffix {target.suffix!r}; use .mcap, .db3 or .bag")
    ros1 = kind == "rosbag1"
    store = _typestore(ros1)
    topics: list[tuple[str, str, Any]] = []  # (topic, type, rows of its messages: _Rows, or _Blob for metadata)
    times: list[NDArray[np.int64]] = []
    chosen = PROJECT_TOPICS if layout is None else layout
    received = log_times or {}
    for name, stream in log.items():
        if len(stream) == 0 or name not in chosen:
            continue
        topic, msgtype = chosen[name]
        t_log = np.asarray(received.get(name, stream.t_ns), dtype=np.int64)
        if t_log.shape != stream.t_ns.shape:
            raise ValueError(f"log_times[{name!r}]: {t_log.shape[0]} times for {len(stream)} samples")
        if np.any(stream.t_ns < 0) or np.any(t_log < 0):
            raise OutputError(target, f"stream {name!r} has negative times; ROS logs need t_ns >= 0")
        topics.append((topic, msgtype, _Rows(store, in_frame(stream, frame), msgtype, ros1, frame)))
        times.append(t_log)
    if log.metadata.attributes:  # the log's attributes, first (at the earliest time)
        t_meta = min((int(t.min()) for t in times if len(t)), default=0)
        topics.insert(0, (METADATA_TOPIC, METADATA_TYPE, _metadata_rows(store, log, ros1)))
        times.insert(0, np.array([t_meta], dtype=np.int64))
    all_t = np.concatenate(times) if times else np.zeros(0, np.int64)
    starts = np.cumsum([0, *(len(t) for t in times)])  # where each topic's samples begin in all_t
    order = np.argsort(all_t, kind="stable")  # the messages in time order (a topic's own order on equal stamps)
    with atomic_path(target, inputs=inputs) as tmp:
        if ros1:
            from rosbags.rosbag1 import Writer as Writer1

            w1 = Writer1(tmp)
            if compress:
                w1.set_compression(Writer1.CompressionFormat.LZ4)
            w1.open()
            try:
                conns = [w1.add_connection(topic, msgtype, typestore=store) for topic, msgtype, _ in topics]
                _write_all(w1, conns, topics, all_t, starts, order)
            finally:
                w1.close()
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            bagdir = tmp.parent / "bag"
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            w2 = Writer2(bagdir, version=9, storage_plugin=plugin)
            if compress and kind == "mcap":
                from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

                w2.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            w2.open()
            try:
                conns = [w2.add_connection(topic, msgtype, typestore=store) for topic, msgtype, _ in topics]
                _write_all(w2, conns, topics, all_t, starts, order)
            finally:
                w2.close()
            inner = next(bagdir.glob("*.mcap" if kind == "mcap" else "*.db3"))
            os.replace(inner, tmp)
    return target


class _Blob:
    """The rows of a one-message topic whose message is already serialized (the metadata)."""

    def __init__(self, raw: bytes) -> None:
        self.raw = np.frombuffer(raw, np.uint8)

    def rows(self, idx: slice | NDArray[np.int64]) -> NDArray[np.uint8]:
        return np.tile(self.raw, (len(np.arange(1)[idx]), 1))


def _metadata_rows(store: Any, log: FlightLog, ros1: bool) -> Any:
    """The :data:`METADATA_TOPIC` message of ``log``'s attributes (a JSON object of strings, later keys winning)."""
    import json

    msg = store.types[METADATA_TYPE](data=json.dumps(dict(log.metadata.attributes), sort_keys=False))
    raw = store.serialize_ros1(msg, METADATA_TYPE) if ros1 else store.serialize_cdr(msg, METADATA_TYPE)
    return _Blob(bytes(raw))


WRITE_BLOCK = 1 << 16
"""Messages serialized at a time: the writer holds one block's messages (~20 MB), not the whole log's (a
10-minute 1 kHz flight's are ~0.75 GB, twice over as rows and as bytes)."""


def _write_all(writer: Any, conns: list[Any], topics: list[tuple[str, str, Any]], all_t: NDArray[np.int64],
               starts: NDArray[np.int64], order: NDArray[np.int64]) -> None:
    """Write every message in ``order`` (indexes into ``all_t``, the topics' stamps one after another from
    ``starts``), serialized a block at a time."""
    write = writer.write
    for a in range(0, len(order), WRITE_BLOCK):
        block = order[a:a + WRITE_BLOCK]
        which = np.searchsorted(starts, block, side="right") - 1
        blobs: list[bytes] = [b""] * len(block)
        for k in np.unique(which).tolist():
            at = np.flatnonzero(which == k)
            for p, row in zip(at.tolist(), topics[k][2].rows(block[at] - starts[k]), strict=True):
                blobs[p] = row.tobytes()
        for t, w, blob in zip(all_t[block].tolist(), which.tolist(), blobs, strict=True):
            write(conns[w], t, blob)


def write(log: FlightLog, out: str | Path, *, compress: bool = False,
          inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write ``log`` in the format named by the suffix of ``out`` (.mcap .db3 .bag .csv .parquet .ulg; ULog:
    :mod:`palletrone_logs.ulog_writer`).

    ``compress`` applies to the ROS formats (see :func:`write_ros`). ``inputs``: the files the command read, which
    the output must not be (refused with an :class:`OutputError`, as is an existing directory)."""
    target = Path(out)
    suffix = target.suffix.lower()
    if suffix in ROS_SUFFIXES:
        return write_ros(log, target, compress=compress, inputs=inputs)
    if suffix in TABLE_SUFFIXES:
        from .tabular import write_table

        return write_table(log, target, inputs=inputs)
    if suffix == ".ulg":
        from .ulog_writer import write_ulog

        return write_ulog(log, target, inputs=inputs)
    raise OutputError(target, f"unknown output suffix {suffix!r}; use one of "
                              f"{', '.join([*ROS_SUFFIXES, *TABLE_SUFFIXES, '.ulg'])}")

