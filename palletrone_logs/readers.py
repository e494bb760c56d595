"""Reading any supported log into a :class:`FlightLog`: a reader ``Protocol`` and an explicit registry.

A file is recognised by what it is (magic bytes, or the layout of a directory), the suffix only deciding between text
formats; a file whose suffix claims one format while its bytes say another is read by its bytes, and a file that is
none of them raises :class:`UnknownFormatError`.

=================  =====================================================  ==========================
format             recognised by                                          reader
=================  =====================================================  ==========================
``mcap``           magic ``\\x89MCAP0\\r\\n`` (ROS 2 CDR, ROS 1 or JSON)   :class:`McapReader`
``rosbag1``        magic ``#ROSBAG V2.0``                                 :class:`RosbagReader`
``rosbag2``        a directory with ``metadata.yaml`` (mcap or sqlite3)   :class:`Rosbag2DirReader`
``sqlite3``        magic ``SQLite format 3`` (a rosbag2 ``.db3``)         :class:`RosbagReader`
``ulog``           magic ``ULog\x01\x12\x35`` (PX4; read by pyulog)           :class:`UlogReader`
``parquet``        magic ``PAR1``                                         :class:`TableReader`
``csv``            text with a header line, suffix ``.csv``/``.txt``     :class:`TableReader`
=================  =====================================================  ==========================
"""

from __future__ import annotations

import json
import sqlite3
import stat
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .errors import CorruptLogError, LogError, MappingError, SchemaError, UnknownFormatError
from .mapping import (
    METADATA_TOPIC,
    METADATA_TYPE,
    TopicMap,
    auto_map,
    build_stream,
    decode_list,
    load_topic_map,
    required_paths,
)
from .model import FlightLog, LogMetadata, Stream
from .rawsource import RawSource
from .sources import McapSource
from .sources_native import Ros1BagSource, open_sqlite

MAGICS: dict[bytes, str] = {
    b"\x89MCAP0\r\n": "mcap",
    b"#ROSBAG V2.0\n": "rosbag1",
    b"SQLite format 3\x00": "sqlite3",
    b"PAR1": "parquet",
    b"ULog\x01\x12\x35": "ulog",
}
SUFFIX_FORMAT = {".mcap": "mcap", ".bag": "rosbag1", ".db3": "sqlite3", ".parquet": "parquet", ".csv": "csv",
                 ".txt": "csv", ".ulg": "ulog"}


class LogReader(Protocol):
    """What a reader of one format offers."""

    name: str

    def sniff(self, path: Path, head: bytes) -> bool:
        """True when ``path`` (whose first bytes are ``head``; empty for a directory) is this format."""
        ...

    def load(self, path: Path, topic_map: TopicMap | None, *, force_fallback: bool = False) -> FlightLog:
        """Read ``path`` into a :class:`FlightLog`, mapping topics by ``topic_map`` or a built-in profile."""
        ...


def load_from_source(src: RawSource, topic_map: TopicMap | None, fmt: str,
                     force_fallback: bool = False) -> FlightLog:
    """The common path of every message-based format: choose the map, decode what it needs, build streams."""
    path = src.path
    tmap = topic_map if topic_map is not None else auto_map(src)
    custom = topic_map is not None
    notes = list(tmap.notes)
    plans: list[tuple[Any, str, dict[str, str], dict[str, Any]]] = []
    wanted: dict[str, list[str]] = {}
    for sm in tmap.streams.values():
        info = src.topics.get(sm.topic)
        if info is None:
            if custom:
                raise MappingError(path, f"stream {sm.stream!r}: topic {sm.topic!r} is not in the log; it has "
                                         f"{sorted(src.topics) or 'no topics'}")
            continue
        if info.count == 0:
            notes.append(f"{sm.stream}: topic {sm.topic} has no messages")
            continue
        leaves: dict[str, Any] = {}
        json_first: Any = None
        if info.encoding == "json":
            json_first = src.first_json(sm.topic)
        else:
            leaves = src.field_leaves(sm.topic)
        paths = required_paths(sm, info.msgtype, leaves, json_first, path)
        paths_e = {f"_e{i}": f"data[{i}]" for i in (sm.euler or ())}
        if sm.delta_column is not None:
            paths_e["_dt"] = f"data[{sm.delta_column}]"
        dl = decode_list(sm, info.msgtype, {**paths, **paths_e})
        stamp_src = leaves if leaves else (json_first or {})
        for stamp in _stamp_paths(stamp_src, info.encoding):
            dl.append(stamp)
        plans.append((sm, info.msgtype, paths, leaves))
        acc = wanted.setdefault(sm.topic, [])
        acc.extend(p for p in dl if p not in acc)
    from .memory import release_free_memory

    data = src.read(wanted, force_fallback=force_fallback) if wanted else {}
    last = {sm.topic: i for i, (sm, *_rest) in enumerate(plans)}  # a topic's decoded data is freed after its last use
    streams: list[Stream] = []
    for i, (sm, msgtype, paths, leaves) in enumerate(plans):
        try:
            streams.append(share_stamps(build_stream(sm, msgtype, data[sm.topic], paths, leaves), streams))
        except MappingError as err:
            raise MappingError(path, err.problem) from err
        if last[sm.topic] == i:
            del data[sm.topic]
            release_free_memory()  # its memory back to the system before the next stream is built
    attributes = read_attributes(src, notes)
    unused = sorted(set(src.topics) - {sm.topic for sm in tmap.streams.values()} - {METADATA_TOPIC})
    if unused:
        notes.append(f"topics not mapped to a stream: {', '.join(unused)}")
    if not src.topics or all(i.count == 0 for i in src.topics.values()):
        notes = ["no messages"]
    meta = LogMetadata(str(path), fmt, tmap.profile, tuple(notes), attributes)
    return FlightLog(streams, meta)


def share_stamps(stream: Stream, earlier: Sequence[Stream]) -> Stream:
    """``stream``, its ``t_ns`` replaced by an ``earlier`` stream's equal stamps when there is one: streams logged
    on one clock (the IMU, the wrench command and the estimates of one control loop) share one read-only array, not
    one copy each (~5 MB per stream and 10 minutes at 1 kHz; the review's peak memory, issue 12)."""
    t = stream.t_ns
    for other in earlier:
        if other.t_ns.shape == t.shape and len(t) and np.array_equal(other.t_ns, t):
            return replace(stream, t_ns=other.t_ns)
    return stream


def read_attributes(src: RawSource, notes: list[str]) -> tuple[tuple[str, str], ...]:
    """The log's attributes: the JSON object of strings in the first message on :data:`METADATA_TOPIC` (a
    ``std_msgs/msg/String``, CDR or ROS 1), ``()`` without one; one that cannot be read is a note, not an error
    (the flight itself is still there)."""
    info = src.topics.get(METADATA_TOPIC)
    if info is None or info.count == 0:
        return ()
    raw = src.first_message(METADATA_TOPIC)
    try:
        if raw is None or info.msgtype != METADATA_TYPE:
            raise ValueError(f"expected one {METADATA_TYPE} message, got {info.msgtype or '?'}")
        if info.encoding == "json":
            text = json.loads(bytes(raw))["data"]
        else:
            little = info.encoding != "cdr" or raw[1] == 1  # CDR: encapsulation 0x0001 little, 0x0000 big endian
            at = 4 if info.encoding == "cdr" else 0
            (size,) = struct.unpack_from("<I" if little else ">I", raw, at)
            body = bytes(raw[at + 4:at + 4 + size])
            if len(body) != size:
                raise ValueError("the string runs past the message")
            text = body.rstrip(b"\x00").decode("utf-8")
        obj = json.loads(text)
        if not isinstance(obj, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in obj.items()):
            raise ValueError("not a JSON object of strings")
    except (ValueError, KeyError, TypeError, IndexError, struct.error) as err:
        notes.append(f"metadata topic {METADATA_TOPIC}: cannot read its attributes ({err})")
        return ()
    return tuple(obj.items())


def _stamp_paths(leaves_or_json: Any, encoding: str) -> list[str]:
    if encoding == "json":
        out = []
        for sec, nsec in (("header.stamp.sec", "header.stamp.nanosec"), ("header.stamp.sec", "header.stamp.nsec"),
                          ("timestamp.sec", "timestamp.nsec")):
            from .mapping import _has_json

            if _has_json(leaves_or_json, sec) and _has_json(leaves_or_json, nsec):
                out = [sec, nsec]
                break
        return out
    if "header.stamp.sec" in leaves_or_json and "header.stamp.nanosec" in leaves_or_json:
        return ["header.stamp.sec", "header.stamp.nanosec"]
    return []


@dataclass
class McapReader:
    name: str = "mcap"

    def sniff(self, path: Path, head: bytes) -> bool:
        return head.startswith(b"\x89MCAP0\r\n")

    def load(self, path: Path, topic_map: TopicMap | None, *, force_fallback: bool = False) -> FlightLog:
        return load_from_source(McapSource(path), topic_map, self.name, force_fallback)


@dataclass
class RosbagReader:
    name: str
    magic: bytes

    def sniff(self, path: Path, head: bytes) -> bool:
        return head.startswith(self.magic)

    def load(self, path: Path, topic_map: TopicMap | None, *, force_fallback: bool = False) -> FlightLog:
        if self.name == "rosbag1":
            return load_from_source(Ros1BagSource(path), topic_map, self.name, force_fallback)
        return load_from_source(open_sqlite(path), topic_map, self.name, force_fallback)


@dataclass
class Rosbag2DirReader:
    name: str = "rosbag2"

    def sniff(self, path: Path, head: bytes) -> bool:
        return path.is_dir() and (path / "metadata.yaml").is_file()

    def load(self, path: Path, topic_map: TopicMap | None, *, force_fallback: bool = False) -> FlightLog:
        from .outputs import check_input, file_kind

        for inner in sorted([*path.glob("*.mcap"), *path.glob("*.db3")]):
            mode = check_input(inner).st_mode
            if not stat.S_ISREG(mode):
                raise UnknownFormatError(inner, f"not a regular file ({file_kind(mode)})")
        mcaps = sorted(path.glob("*.mcap"))
        if len(mcaps) == 1 and not list(path.glob("*.db3")):
            log = load_from_source(McapSource(mcaps[0]), topic_map, "rosbag2-mcap", force_fallback)
            return FlightLog(dict(log), LogMetadata(str(path), "rosbag2-mcap", log.metadata.profile,
                                                    log.metadata.notes, log.metadata.attributes))
        return load_from_source(open_sqlite(path), topic_map, "rosbag2-sqlite3", force_fallback)


@dataclass
class UlogReader:
    """PX4 ULog through pyulog (:mod:`palletrone_logs.ulog`)."""

    name: str = "ulog"

    def sniff(self, path: Path, head: bytes) -> bool:
        from .ulog_profiles import ULOG_MAGIC

        return head.startswith(ULOG_MAGIC)

    def load(self, path: Path, topic_map: TopicMap | None, *, force_fallback: bool = False) -> FlightLog:
        from .ulog import load_ulog

        return load_ulog(path, topic_map)


@dataclass
class TableReader:
    name: str

    def sniff(self, path: Path, head: bytes) -> bool:
        if self.name == "parquet":
            return head.startswith(b"PAR1")
        if path.suffix.lower() not in (".csv", ".txt"):
            return False
        try:
            head.decode("utf-8")
        except UnicodeDecodeError:
            return False
        return b"\x00" not in head

    def load(self, path: Path, topic_map: TopicMap | None, *, force_fallback: bool = False) -> FlightLog:
        from .tabular import read_table

        return read_table(path, self.name, topic_map)


REGISTRY: dict[str, LogReader] = {
    "rosbag2": Rosbag2DirReader(),
    "mcap": McapReader(),
    "rosbag1": RosbagReader("rosbag1", b"#ROSBAG V2.0\n"),
    "sqlite3": RosbagReader("sqlite3", b"SQLite format 3\x00"),
    "ulog": UlogReader(),
    "parquet": TableReader("parquet"),
    "csv": TableReader("csv"),
}


def detect(path: str | Path) -> str:
    """The registry key of the format ``path`` is in (raises a :class:`LogError` when none fits).

    Anything but a regular file or a directory (a FIFO, ``/dev/stdin`` on a pipe, a socket, a device) is refused
    before it is opened (:func:`palletrone_logs.outputs.check_input`): opening a FIFO would block for ever."""
    from .outputs import check_input

    p = Path(path)
    st = check_input(p)  # before opening it: a FIFO would block, a device never end
    head = b""
    if stat.S_ISDIR(st.st_mode):
        if not (p / "metadata.yaml").is_file():
            raise UnknownFormatError(p, "a directory without metadata.yaml is not a rosbag2 bag")
    else:
        try:
            with p.open("rb") as f:
                head = f.read(64)
        except OSError as err:
            raise LogError(p, f"cannot read: {err.strerror or err}") from err
        if not head:
            raise CorruptLogError(p, "empty file (0 bytes)")
    for name, reader in REGISTRY.items():
        if reader.sniff(p, head):
            return name
    claimed = SUFFIX_FORMAT.get(p.suffix.lower())
    if claimed:
        raise UnknownFormatError(p, f"suffix says {claimed} but the content is not ({head[:8]!r}…)")
    raise UnknownFormatError(p, f"not a log format we read (starts with {head[:8]!r}); "
                                f"supported: {', '.join(REGISTRY)}")


def load(path: str | Path, topics: str | Path | TopicMap | None = None, *,
         force_fallback: bool = False) -> FlightLog:
    """Load any supported log into a :class:`FlightLog`.

    Parameters
    ----------
    path : a ``.mcap``, ``.bag``, ``.db3``, ``.ulg`` file, a rosbag2 directory, or a ``.csv`` / ``.parquet`` table
    topics : a topic map (``--topics`` TOML path or a parsed :class:`TopicMap`); ``None`` picks a built-in profile
    force_fallback : decode every message one by one (the reference path; for tests and benchmarks)
    """
    p = Path(path)
    tmap = load_topic_map(topics) if isinstance(topics, str | Path) else topics
    fmt = detect(p)
    reader = REGISTRY[fmt]
    try:
        return reader.load(p, tmap, force_fallback=force_fallback)
    except LogError:
        raise
    except SchemaError as err:  # a map or a file that gives streams the model does not accept
        raise MappingError(p, str(err)) from err
    except MemoryError as err:
        raise CorruptLogError(p, "the file asks for more memory than it can hold (corrupt sizes?)") from err
    except (ValueError, KeyError, IndexError, OSError, EOFError, UnicodeDecodeError, OverflowError, struct.error,
            zlib.error, sqlite3.Error) as err:
        raise CorruptLogError(p, f"cannot read ({type(err).__name__}: {err})") from err

