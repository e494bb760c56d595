"""Writing PX4 ULog (``.ulg``): a small writer of the published format, for tests and ``palletrone-logs convert``.

pyulog 1.3.0 has a writer, ``ULog.write_ulog``, but only for a ``ULog`` it parsed itself: building one from our
streams means filling its private ``_message_formats``/``_data_list`` objects, and it packs every field of every
sample with ``struct`` one at a time (minutes for a 10-minute 1 kHz flight). So this module writes the format
itself, vectorized; *reading* always goes through pyulog (:mod:`palletrone_logs.ulog`), which is what checks us.

The format (PX4 ``docs/en/dev_log/ulog_file_format.md``), as written here, little-endian throughout:

* header, 16 bytes: ``ULog`` ``01 12 35``, version ``1``, ``uint64`` start time (µs);
* definitions: every message is ``uint16 size`` (of the payload), ``uint8 type``, payload —
  ``B`` flag bits (8 compat + 8 incompat bytes, 3 ``uint64`` appended offsets; all zero), ``F`` formats
  (``name:type field;type[n] field;…``), ``I`` info (``uint8 key length``, ``"type name"``, value),
  ``M`` info-multiple (an ``is_continued`` byte before it), ``P`` parameters (as info, ``int32_t`` or ``float``);
* data: ``A`` subscriptions (``uint8 multi_id``, ``uint16 msg_id``, topic name), ``D`` data (``uint16 msg_id``, the
  fields packed without padding), ``P`` parameter changes, ``O`` dropouts (``uint16`` ms), in time order.

Layout: ``px4-palletrone`` (the first candidate of each channel group in :data:`palletrone_logs.ulog.GROUPS`:
PX4's topics for what PX4 logs, the lab firmware's for the rest it has, ``palletrone_<stream>`` for every other
channel), every channel as ``double`` so that nothing is rounded, ``timestamp`` = ``t_ns // 1000`` µs, and a
``uint16 palletrone_ns`` field with ``t_ns % 1000`` on the topics whose stamps have a sub-µs part. Loading the file
back gives every stream equal (times, channels and values). A log read from ULog gets its info messages, parameters,
parameter changes and dropouts written back (a changed parameter or a dropout is preceded by a
``palletrone_clock`` sample at its time, so that readers, which stamp them with the last data time seen, stamp them
as they were); the log's other attributes (``ulog.start_utc`` too) go into the info-multiple message
``palletrone_attributes`` (JSON).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .atomic import atomic_path
from .errors import OutputError
from .model import FlightLog
from .ulog_meta import ulog_metadata
from .ulog_profiles import ATTRIBUTES_INFO, CLOCK_TOPIC, GROUPS, NS_FIELD, ULOG_MAGIC

NATIVE = ("ulog.info", "ulog.parameters", "ulog.parameter_changes", "ulog.dropouts")  # written as ULog messages
INFO_CHUNK = 32000  # at most this many bytes of attribute JSON per info-multiple message (65535 at most)
ROW_BLOCK = 1 << 16  # rows scattered into the output at a time


@dataclass
class UlogTopic:
    """One topic instance to write: ``t_ns`` (N,) int64 ns ≥ 0, and ``double`` fields added with :meth:`add`
    (``"x"`` or ``"q[2]"``: the elements of an array field, indices 0 … n-1)."""

    name: str
    t_ns: NDArray[np.int64]
    fields: dict[str, list[tuple[int | None, NDArray[np.float64]]]] = field(default_factory=dict)  # base → elements
    instance: int = 0

    def add(self, path: str, col: NDArray[np.float64]) -> None:
        if path.endswith("]"):
            base, idx = path[:-1].split("[")
            self.fields.setdefault(base, []).append((int(idx), col))
        else:
            self.fields.setdefault(path, []).append((None, col))


def _msg(kind: str, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"a ULog {kind!r} message of {len(payload)} bytes (at most 65535)")
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _info_payload(key: str, value: Any) -> bytes:
    """The payload of an info or parameter message: ``uint8 len``, ``"type key"``, the value."""
    if isinstance(value, bool | int) and not -(1 << 63) <= int(value) < (1 << 63):
        value = str(value)  # beyond int64: kept as its digits
    if isinstance(value, str):
        raw = value.encode("utf-8")
        tk = f"char[{len(raw)}] {key}".encode()
    elif isinstance(value, bool | int):
        big = not -(1 << 31) <= int(value) < (1 << 31)
        tk = f"{'int64_t' if big else 'int32_t'} {key}".encode()
        raw = struct.pack("<q" if big else "<i", int(value))
    elif isinstance(value, float):
        tk = f"float {key}".encode()  # parameters are float32; a float64 value read from ULog is one
        raw = struct.pack("<f", value)
    else:
        raise ValueError(f"info {key!r}: cannot write a {type(value).__name__}")
    return bytes([len(tk)]) + tk + raw


def _param_payload(key: str, value: Any) -> bytes:
    if isinstance(value, bool | int) and -(1 << 31) <= int(value) < (1 << 31):
        tk = f"int32_t {key}".encode()
        return bytes([len(tk)]) + tk + struct.pack("<i", int(value))
    tk = f"float {key}".encode()
    return bytes([len(tk)]) + tk + struct.pack("<f", float(value))


def topics_of(log: FlightLog) -> list[UlogTopic]:
    """The ULog topics ``log`` is written as (module docstring: *Layout*)."""
    out: dict[str, UlogTopic] = {}
    for name, s in log.items():
        for gi, cands in enumerate(GROUPS[name]):
            from .schema import STREAMS

            group = STREAMS[name].groups[gi]
            if not s.has(*group):
                continue
            c = cands[0]
            wt = out.get(c.topic)
            if wt is None:
                wt = out[c.topic] = UlogTopic(c.topic, np.asarray(s.t_ns))
            elif not np.array_equal(wt.t_ns, s.t_ns):
                raise AssertionError(f"topic {c.topic} given two time bases")  # the layout maps a topic to one stream
            for ch in group:
                wt.add(c.fields[ch][0], np.asarray(s[ch]))
    return list(out.values())


def _dtype(wt: UlogTopic, with_ns: bool) -> tuple[np.dtype[Any], str]:
    spec: list[tuple[Any, ...]] = [("size", "<u2"), ("type", "u1"), ("msg_id", "<u2"), ("timestamp", "<u8")]
    fmt = [f"{wt.name}:uint64_t timestamp;"]
    if with_ns:
        spec.append((NS_FIELD, "<u2"))
        fmt.append(f"uint16_t {NS_FIELD};")
    for base, elems in wt.fields.items():
        if elems[0][0] is None:
            spec.append((base, "<f8"))
            fmt.append(f"double {base};")
        else:
            n = max(i for i, _c in elems if i is not None) + 1
            spec.append((base, "<f8", (n,)))
            fmt.append(f"double[{n}] {base};")
    return np.dtype(spec), "".join(fmt)


def _rows(wt: UlogTopic, msg_id: int, t_us: NDArray[np.int64], ns: NDArray[np.int64] | None) -> NDArray[np.uint8]:
    dt, _f = _dtype(wt, ns is not None)
    rec = np.zeros(len(wt.t_ns), dtype=dt)
    rec["size"] = dt.itemsize - 3
    rec["type"] = ord("D")
    rec["msg_id"] = msg_id
    rec["timestamp"] = t_us
    if ns is not None:
        rec[NS_FIELD] = ns
    for base, elems in wt.fields.items():
        for i, col in elems:
            if i is None:
                rec[base] = col
            else:
                rec[base][:, i] = col
    return rec.view(np.uint8).reshape(len(rec), dt.itemsize)


def encode(log: FlightLog) -> bytes:
    """``log`` as the bytes of a ULog file (module docstring)."""
    um = ulog_metadata(log.metadata)
    events: list[tuple[int, bytes]] = []  # (t_ns, message) of parameter changes and dropouts
    if um is not None:
        events += [(t, _msg("P", _param_payload(n, v))) for t, n, v in um.parameter_changes]
        events += [(t, _msg("O", struct.pack("<H", min(0xFFFF, round(d * 1000))))) for t, d in um.dropouts]
    info: dict[str, Any] = dict(um.info) if um is not None else {"sys_name": "palletrone-logs"}
    own = [(k, v) for k, v in log.metadata.attributes if k not in NATIVE]
    return encode_topics(topics_of(log), info=info, attributes=own,
                         parameters=um.parameters if um is not None else {}, events=events)


def encode_topics(topics: list[UlogTopic], *, info: dict[str, Any] | None = None,
                  attributes: Iterable[tuple[str, str]] = (), parameters: dict[str, Any] | None = None,
                  events: Iterable[tuple[int, bytes]] = ()) -> bytes:
    """The bytes of a ULog file holding ``topics`` (any names: tests write PX4's old and new layouts with it), the
    ``info`` messages, ``attributes`` (as :data:`~palletrone_logs.ulog.ATTRIBUTES_INFO`), initial ``parameters`` and
    ``events``: ``(t_ns, message bytes)`` of the data section (parameter changes, dropouts), each preceded by a
    :data:`~palletrone_logs.ulog.CLOCK_TOPIC` sample at its time."""
    t_all = [wt.t_ns for wt in topics if len(wt.t_ns)]
    if t_all and min(int(t.min()) for t in t_all) < 0:
        raise ValueError("the log has stamps before 0 ns; ULog stamps are unsigned microseconds")
    events = [(max(0, t), m) for t, m in events]
    start_us = min([int(t.min()) // 1000 for t in t_all] + [t // 1000 for t, _m in events] or [0])
    info = {"sys_name": "palletrone-logs"} if info is None else info
    own = [[k, v] for k, v in attributes]

    head = bytearray(ULOG_MAGIC + b"\x01" + struct.pack("<Q", start_us))
    head += _msg("B", bytes(16) + bytes(24))
    plans = []
    clock = UlogTopic(CLOCK_TOPIC, np.array([t for t, _m in events], dtype=np.int64)) if events else None
    every = [*topics, *([clock] if clock is not None else [])]
    sub_us = {wt.name for wt in every if bool(np.any(wt.t_ns % 1000))}  # one format per name: all instances alike
    formats: dict[str, str] = {}
    for msg_id, wt in enumerate(every):
        t_us = wt.t_ns // 1000
        ns = wt.t_ns - t_us * 1000 if wt.name in sub_us else None
        fmt = _dtype(wt, ns is not None)[1]
        if formats.setdefault(wt.name, fmt) != fmt:
            raise ValueError(f"topic {wt.name}: instances with different fields")
        plans.append((msg_id, wt, t_us, ns))
    for fmt in formats.values():
        head += _msg("F", fmt.encode())
    for k, v in info.items():
        head += _msg("I", _info_payload(k, v))
    if own:
        text = json.dumps(own)
        step = INFO_CHUNK // 4  # characters per message: at most 4 bytes each in UTF-8, never split
        parts = [text[i:i + step].encode("utf-8") for i in range(0, len(text), step)]
        for j, part in enumerate(parts):
            tk = f"char[{len(part)}] {ATTRIBUTES_INFO}".encode()
            head += _msg("M", bytes([1 if j else 0, len(tk)]) + tk + part)
    for k, v in (parameters or {}).items():
        head += _msg("P", _param_payload(k, v))
    for msg_id, wt, _t, _n in plans:
        head += _msg("A", struct.pack("<BH", wt.instance, msg_id) + wt.name.encode())

    # the data section in time order: data rows (kind 0), the clock samples (1), then their events (2)
    keys: list[NDArray[np.int64]] = []
    kinds: list[NDArray[np.int64]] = []
    lens: list[NDArray[np.int64]] = []
    for _id, wt, _t, ns in plans:
        dt, _f = _dtype(wt, ns is not None)
        keys.append(wt.t_ns)
        kinds.append(np.full(len(wt.t_ns), 1 if wt is clock else 0, np.int64))
        lens.append(np.full(len(wt.t_ns), dt.itemsize, np.int64))
    ev_t = np.array([t for t, _m in events], dtype=np.int64)
    keys.append(ev_t)
    kinds.append(np.full(len(events), 2, np.int64))
    lens.append(np.array([len(m) for _t, m in events], dtype=np.int64))
    key = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    order = np.lexsort((np.concatenate(kinds), key))
    length = np.concatenate(lens)[order]
    where = np.empty(len(order), np.int64)  # the output offset of every record, in concatenation order
    where[order] = np.concatenate([[0], np.cumsum(length)[:-1]]) if len(order) else np.zeros(0, np.int64)
    body = np.zeros(int(length.sum()), np.uint8)
    at = 0
    for msg_id, wt, t_us, ns in plans:
        rows = _rows(wt, msg_id, t_us, ns)
        n, width = int(rows.shape[0]), int(rows.shape[1])
        span = np.arange(width)
        for a in range(0, n, ROW_BLOCK):
            dest = where[at + a:at + min(n, a + ROW_BLOCK)]
            body[(dest[:, None] + span).ravel()] = rows[a:a + ROW_BLOCK].ravel()
        at += n
    for j, (_when, m) in enumerate(events):
        w = int(where[at + j])
        body[w:w + len(m)] = np.frombuffer(m, np.uint8)
    return bytes(head) + body.tobytes()


def write_ulog(log: FlightLog, out: str | Path, *, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write ``log`` as a ULog file ``out`` (atomically; never over one of ``inputs``); see the module docstring."""
    target = Path(out)
    try:
        data = encode(log)
    except ValueError as err:
        raise OutputError(target, f"cannot write as ULog: {err}") from err
    with atomic_path(target, inputs=inputs) as tmp:
        tmp.write_bytes(data)
    return target
