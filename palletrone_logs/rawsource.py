"""What every raw message source shares: the topics of a file (:class:`TopicInfo`), a topic's decoded columns
(:class:`TopicData`), the base class (:class:`RawSource`: a file's topics and a way to read chosen fields of chosen
topics) and the decoding helpers of its readers — the typestore of the definitions stored in the file, JSON messages
as columns, fixed-length messages fed to the vectorized decoder as one strided view. The readers: MCAP
(:mod:`palletrone_logs.sources`), our ROS 1 and sqlite3 readers (:mod:`palletrone_logs.sources_native`) and rosbags'
(:mod:`palletrone_logs.sources_rosbags`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import CorruptLogError, LogError, UnknownMessageTypeError
from .rosmsg import Encoding, LayoutError, Leaf, TopicDecoder

BATCH = 1 << 16


@dataclass
class TopicInfo:
    """A topic of the file: its message type and wire encoding (``cdr``, ``ros1`` or ``json``), message count."""

    topic: str
    msgtype: str
    encoding: str
    count: int = 0
    channel_ids: list[int] = field(default_factory=list)


@dataclass
class TopicData:
    """Decoded columns of one topic: ``log_time_ns`` (N,) int64 and ``fields`` path → (N,) or (N, k) arrays."""

    log_time_ns: NDArray[np.int64]
    fields: dict[str, NDArray[Any]]
    vectorized: int = 0
    fallback: int = 0


def _typestore_from_defs(defs: Sequence[tuple[str, str, str]], path: Path) -> Any:
    """A rosbags typestore holding the definitions stored in the file: (msgtype, format 'msg'|'idl', text)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typs: dict[str, Any] = {}
    for msgtype, fmt, text in defs:
        try:
            if fmt == "idl":
                sep = "=" * 80 + "\n"
                parts = text.split(sep)[1:] if text.startswith(f"{sep}IDL: ") else [text]
                for part in parts:
                    typs.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
            else:
                typs.update(get_types_from_msg(text, msgtype))
        except Exception as err:  # rosbags raises several parser errors
            raise CorruptLogError(path, f"cannot parse the stored definition of {msgtype}: {err}") from err
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(typs)
    except Exception as err:
        raise CorruptLogError(path, f"inconsistent message definitions: {err}") from err
    return store


def _json_get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        if part.endswith("]"):
            name, idx = part[:-1].split("[")
            obj = obj[name][int(idx)]
        else:
            obj = obj[part]
    return obj


class _JsonDecoder:
    """Accumulates JSON messages of one topic into columns (missing fields become NaN)."""

    def __init__(self, paths: Sequence[str], path: Path, topic: str) -> None:
        self.paths = list(paths)
        self.cols: dict[str, list[Any]] = {p: [] for p in self.paths}
        self.path = path
        self.topic = topic
        self.fallback = 0
        self.vectorized = 0

    def add_raw(self, raws: Sequence[bytes | memoryview]) -> None:
        for raw in raws:
            try:
                msg = json.loads(bytes(raw))
            except (ValueError, UnicodeDecodeError) as err:
                raise CorruptLogError(self.path, f"topic {self.topic}: message is not valid JSON ({err})") from err
            for p in self.paths:
                try:
                    v = _json_get(msg, p)
                except (KeyError, IndexError, TypeError):
                    v = np.nan
                self.cols[p].append(v)
        self.fallback += len(raws)

    def finish(self) -> dict[str, NDArray[Any]]:
        out: dict[str, NDArray[Any]] = {}
        for p, vals in self.cols.items():
            try:
                arr = np.array(vals, dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.array([v if isinstance(v, int | float) else np.nan for v in vals], dtype=np.float64)
            out[p] = arr
        return out


class RawSource:
    """Base: topics of a file and a way to read chosen fields of chosen topics."""

    format = ""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.topics: dict[str, TopicInfo] = {}
        self.typestore: Any = None
        self._leaves: dict[str, dict[str, Leaf]] = {}  # field_leaves per topic: several streams may share a topic

    def first_message(self, topic: str) -> bytes | None:
        raise NotImplementedError

    def read(self, wanted: dict[str, list[str]], force_fallback: bool = False) -> dict[str, TopicData]:
        raise NotImplementedError

    def field_leaves(self, topic: str) -> dict[str, Leaf]:
        """The numeric fields (path → leaf) of ``topic``'s type, from its first message (ROS encodings only).

        Computed once per topic (the lab layout maps eight streams from one topic)."""
        if topic not in self._leaves:
            self._leaves[topic] = self._field_leaves(topic)
        return self._leaves[topic]

    def _field_leaves(self, topic: str) -> dict[str, Leaf]:
        from .rosmsg import compute_layout

        info = self.topics[topic]
        if info.encoding == "json":
            return {}
        if self.typestore is None or info.msgtype not in self.typestore.fielddefs:
            raise UnknownMessageTypeError(self.path, f"topic {topic}: no definition for type {info.msgtype or '?'} "
                                                     f"in the file")
        raw = self.first_message(topic)
        if raw is None:
            return {}
        try:
            return compute_layout(self.typestore, info.msgtype, raw, _enc(info.encoding)).leaves
        except LayoutError as err:
            raise CorruptLogError(self.path, f"topic {topic}: {err}") from err

    def first_json(self, topic: str) -> Any:
        raw = self.first_message(topic)
        if raw is None:
            return None
        try:
            return json.loads(bytes(raw))
        except ValueError as err:
            raise CorruptLogError(self.path, f"topic {topic}: message is not valid JSON ({err})") from err

    def _decoder(self, topic: str, paths: list[str], force_fallback: bool) -> TopicDecoder | _JsonDecoder:
        info = self.topics[topic]
        if info.encoding == "json":
            return _JsonDecoder(paths, self.path, topic)
        if self.typestore is None or info.msgtype not in self.typestore.fielddefs:
            raise UnknownMessageTypeError(self.path, f"topic {topic}: no definition for type {info.msgtype}")
        return TopicDecoder(self.typestore, info.msgtype, _enc(info.encoding), paths, force_fallback)


def _enc(encoding: str) -> Encoding:
    return "cdr" if encoding == "cdr" else "ros1"


def _finish(path: Path, topic: str, dec: TopicDecoder | _JsonDecoder, times: list[NDArray[np.int64]]) -> TopicData:
    try:
        fields = dec.finish()  # decodes the decoder's last gathered rows (rosmsg.ROW_BATCH)
    except LayoutError as err:
        raise CorruptLogError(path, f"topic {topic}: {err}") from err
    except LogError:
        raise
    except Exception as err:  # rosbags SerdeError and friends from the per-message path of those rows
        raise CorruptLogError(path, f"topic {topic}: a message does not decode ({type(err).__name__}: {err})") from err
    t = np.concatenate(times).astype(np.int64) if times else np.zeros(0, np.int64)
    return TopicData(t, fields, dec.vectorized, dec.fallback)


def _finish_all(path: Path, decs: dict[str, TopicDecoder | _JsonDecoder],
                times: dict[str, list[NDArray[np.int64]]]) -> dict[str, TopicData]:
    """Every topic's data (``decs`` and ``times`` are emptied): each topic's decoder, holding its decoded parts, is
    released once the topic is joined, and the memory returned (:mod:`palletrone_logs.memory`), so a log's parts
    and its joined arrays are not both resident (~0.3 GB less at the peak of loading a 10-minute 1 kHz flight)."""
    from .memory import release_free_memory

    out: dict[str, TopicData] = {}
    for t in list(decs):
        out[t] = _finish(path, t, decs.pop(t), times.pop(t))
        release_free_memory()
    return out


def _windows(ub: NDArray[np.uint8], width: int) -> NDArray[np.uint8]:
    """Every ``width``-byte window of ``ub`` (n - width + 1, width), a read-only view: what
    ``numpy.lib.stride_tricks.sliding_window_view`` gives, without its ~25 µs of checks per call (two calls per MCAP
    chunk and topic)."""
    if width > ub.shape[0]:
        return np.zeros((0, width), np.uint8)
    base = np.ascontiguousarray(ub)
    w: NDArray[np.uint8] = np.ndarray((base.shape[0] - width + 1, width), np.uint8, buffer=base, strides=(1, 1))
    w.flags.writeable = False
    return w


def _feed_slices(dec: TopicDecoder | _JsonDecoder, ub: NDArray[np.uint8], start: NDArray[np.int64],
                 length: NDArray[np.int64]) -> None:
    """Feed the messages ``ub[start:start+length]`` to ``dec``: one (m, L) view when they all have one length."""
    if len(start) == 0:
        return
    if isinstance(dec, TopicDecoder) and bool(np.all(length == length[0])) and length[0] > 0:
        dec.add_rows(_windows(ub, int(length[0]))[start])
    else:
        dec.add_raw([ub[a:a + n].tobytes() for a, n in zip(start.tolist(), length.tolist(), strict=True)])
