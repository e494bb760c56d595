"""Decoding ROS messages into columns: a vectorized path for fixed layouts and a per-message fallback.

A message type has a *fixed layout* in a topic when every message has the same byte length and the same string
lengths and sequence counts. Then each numeric field sits at the same offset in every message and a whole batch of
messages, stacked as an (m, L) uint8 array, decodes with one strided view per field. Whether that holds is checked
for every batch (lengths equal, and every length prefix of the batch equal to the first message's); a batch that fails
is decoded message by message with rosbags' own deserializer. Both paths give identical arrays (tested).

Wire formats: ``cdr`` (ROS 2, XCDR1 little-endian with a 4-byte encapsulation header, primitives aligned to their size
relative to the end of that header) and ``ros1`` (no header, no alignment, strings without a terminating NUL).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Nodetype

Encoding = Literal["cdr", "ros1"]

SIZES: dict[str, int] = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
    "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}
DTYPES: dict[str, str] = {
    "bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
    "int32": "<i4", "uint32": "<u4", "float32": "<f4", "int64": "<i8", "uint64": "<u8", "float64": "<f8",
}


class LayoutError(ValueError):
    """The first message does not parse against its type (internal; readers turn it into a CorruptLogError)."""


@dataclass(frozen=True)
class Leaf:
    """A numeric field at a fixed offset: ``count`` elements of ``dtype`` (count 1 for a scalar)."""

    offset: int
    dtype: str
    count: int
    is_array: bool


@dataclass(frozen=True)
class Layout:
    """Offsets of every numeric field of one message, and of every length prefix (with its value)."""

    length: int
    leaves: dict[str, Leaf]
    prefixes: tuple[tuple[int, int], ...]  # (offset, value) of each uint32 string length / sequence count


def _fields(typestore: Any, msgtype: str) -> list[tuple[str, tuple[Any, Any]]]:
    try:
        return list(typestore.fielddefs[msgtype][1])
    except KeyError:
        raise LayoutError(f"no definition for message type {msgtype!r}") from None


def compute_layout(typestore: Any, msgtype: str, raw: bytes | memoryview, encoding: Encoding) -> Layout:
    """Walk one serialized message and return the :class:`Layout` it has."""
    buf = memoryview(raw)
    cdr = encoding == "cdr"
    if cdr:
        if len(buf) < 4:
            raise LayoutError("message shorter than its CDR header")
        if buf[1] != 1:
            raise LayoutError("big-endian CDR is not supported by the fixed-layout path")
    base = 4 if cdr else 0
    leaves: dict[str, Leaf] = {}
    prefixes: list[tuple[int, int]] = []
    pos = base

    def align(p: int, n: int) -> int:
        if not cdr or n <= 1:
            return p
        return p + (-(p - base)) % n

    def need(p: int, n: int) -> None:
        if p + n > len(buf):
            raise LayoutError(f"message of {len(buf)} bytes ends inside a field at byte {p}")

    def read_u32(p: int) -> int:
        need(p, 4)
        return int.from_bytes(buf[p:p + 4], "little")

    def walk_base(name: str, typ: str, p: int) -> int:
        if typ in ("string", "wstring"):
            if typ == "wstring":
                raise LayoutError("wstring is not supported by the fixed-layout path")
            p = align(p, 4)
            n = read_u32(p)
            prefixes.append((p, n))
            need(p + 4, n)
            return p + 4 + n
        size = SIZES.get(typ)
        if size is None:
            raise LayoutError(f"unsupported primitive type {typ!r}")
        p = align(p, size)
        need(p, size)
        leaves[name] = Leaf(p, DTYPES[typ], 1, False)
        return p + size

    def walk_msg(prefix: str, mtype: str, p: int) -> int:
        for fname, (ntype, detail) in _fields(typestore, mtype):
            path = f"{prefix}{fname}"
            if ntype == Nodetype.BASE:
                p = walk_base(path, detail[0], p)
            elif ntype == Nodetype.NAME:
                p = walk_msg(path + ".", detail, p)
            elif ntype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                (sub_t, sub_d), length = detail
                if ntype == Nodetype.SEQUENCE:
                    p = align(p, 4)
                    length = read_u32(p)
                    prefixes.append((p, length))
                    p += 4
                if sub_t == Nodetype.BASE and sub_d[0] in SIZES:
                    size = SIZES[sub_d[0]]
                    if length:
                        p = align(p, size)
                    need(p, size * length)
                    leaves[path] = Leaf(p, DTYPES[sub_d[0]], int(length), True)
                    p += size * length
                else:
                    for i in range(length):
                        if sub_t == Nodetype.BASE:
                            p = walk_base(f"{path}[{i}]", sub_d[0], p)
                        else:
                            p = walk_msg(f"{path}[{i}].", sub_d, p)
            else:
                raise LayoutError(f"unsupported field kind {ntype!r} in {mtype}")
        return p

    end = walk_msg("", msgtype, pos)
    if cdr:
        # CDR messages may be padded to a multiple of 4 after the last field
        if end > len(buf) or len(buf) - end > 7:
            raise LayoutError(f"message is {len(buf)} bytes but its fields end at {end}")
    elif end != len(buf):
        raise LayoutError(f"message is {len(buf)} bytes but its fields end at {end}")
    return Layout(len(buf), leaves, tuple(prefixes))


def _field(rows: NDArray[np.uint8], offset: int, dtype: Any, count: int) -> NDArray[Any]:
    """The field at byte ``offset`` of every row of ``rows`` (m, L) uint8, C-contiguous: (m, count) of ``dtype``, a
    strided view of the rows (one element per row and count gathered, not each of its bytes)."""
    dt = np.dtype(dtype)
    out: NDArray[Any] = np.ndarray((rows.shape[0], count), dt, buffer=rows, offset=offset,
                                   strides=(rows.shape[1], dt.itemsize))
    return out


def batch_matches(layout: Layout, rows: NDArray[np.uint8]) -> bool:
    """True when every message of ``rows`` (m, L) uint8 has the layout's length and length prefixes."""
    if rows.ndim != 2 or rows.shape[1] != layout.length:
        return False
    rows = np.ascontiguousarray(rows)
    return all(bool(np.all(_field(rows, off, "<u4", 1) == val)) for off, val in layout.prefixes)


def decode_rows(layout: Layout, rows: NDArray[np.uint8], paths: Sequence[str]) -> dict[str, NDArray[Any]]:
    """Decode fields ``paths`` of every row of ``rows`` (m, L) uint8 by their fixed offsets.

    Returns ``path -> (m,)`` for scalars or ``(m, count)`` for arrays and sequences of numbers, in the field's dtype.
    """
    out: dict[str, NDArray[Any]] = {}
    rows = np.ascontiguousarray(rows)
    for path in paths:
        leaf = layout.leaves.get(path)
        if leaf is None:
            raise KeyError(path)
        if leaf.offset + np.dtype(leaf.dtype).itemsize * leaf.count > rows.shape[1]:
            raise LayoutError(f"field {path} runs past the {rows.shape[1]}-byte message")
        vals = _field(rows, leaf.offset, leaf.dtype, leaf.count).copy()  # a copy: the rows are freed
        out[path] = vals if leaf.is_array else vals[:, 0]
    return out


def _getpath(msg: object, path: str) -> Any:
    obj: Any = msg
    for part in path.split("."):
        if part.endswith("]"):
            name, idx = part[:-1].split("[")
            obj = getattr(obj, name)[int(idx)]
        else:
            obj = getattr(obj, part)
    return obj


def decode_messages(
    typestore: Any, msgtype: str, raws: Iterable[bytes | memoryview], encoding: Encoding, paths: Sequence[str],
    leaves: dict[str, Leaf],
) -> dict[str, NDArray[Any]]:
    """Per-message fallback: deserialize each message with rosbags and collect ``paths`` as in :func:`decode_rows`.

    ``leaves`` gives each path's dtype and whether it is an array (from the first message's layout). A sequence whose
    length changes between messages is padded with NaN to the longest.
    """
    deser = typestore.deserialize_cdr if encoding == "cdr" else typestore.deserialize_ros1
    cols: dict[str, list[Any]] = {p: [] for p in paths}
    for raw in raws:
        msg = deser(raw, msgtype)
        for p in paths:
            cols[p].append(_getpath(msg, p))
    out: dict[str, NDArray[Any]] = {}
    for p in paths:
        leaf = leaves[p]
        vals = cols[p]
        if leaf.is_array:
            width = max((len(v) for v in vals), default=leaf.count)
            if all(len(v) == width for v in vals):
                out[p] = np.array(vals, dtype=leaf.dtype).reshape(len(vals), width)
            else:
                arr = np.full((len(vals), width), np.nan)
                for i, v in enumerate(vals):
                    arr[i, :len(v)] = v
                out[p] = arr
        else:
            out[p] = np.array(vals, dtype=leaf.dtype)
    return out


def stack_equal(raws: Sequence[bytes | memoryview]) -> NDArray[np.uint8] | None:
    """Stack messages into an (m, L) uint8 array when they all have one length, else ``None``."""
    if not raws:
        return np.zeros((0, 0), np.uint8)
    length = len(raws[0])
    if any(len(r) != length for r in raws):
        return None
    return np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), length)


ROW_BATCH = 1 << 15
"""Rows a :class:`TopicDecoder` gathers before it decodes them (at most ~L × 32 k bytes held)."""


class TopicDecoder:
    """Accumulates one topic's messages, batch by batch, into columns for ``paths``.

    Feed batches with :meth:`add_rows` (an (m, L) uint8 array of equal-length messages) or :meth:`add_raw`
    (a list of messages of any length); :meth:`finish` returns ``path -> array`` over all messages in feed order.
    """

    def __init__(self, typestore: Any, msgtype: str, encoding: Encoding, paths: Sequence[str],
                 force_fallback: bool = False) -> None:
        self.typestore = typestore
        self.msgtype = msgtype
        self.encoding: Encoding = encoding
        self.paths = list(paths)
        self.layout: Layout | None = None
        self.force_fallback = force_fallback
        self.parts: list[dict[str, NDArray[Any]]] = []
        self.vectorized = 0
        self.fallback = 0
        self._pending: list[NDArray[np.uint8]] = []  # equal-length rows not decoded yet (see add_rows)
        self._pending_n = 0

    def _ensure_layout(self, first: bytes | memoryview) -> Layout:
        if self.layout is None:
            self.layout = compute_layout(self.typestore, self.msgtype, first, self.encoding)
            missing = [p for p in self.paths if p not in self.layout.leaves]
            if missing:
                raise LayoutError(f"type {self.msgtype} has no numeric field {missing[0]!r}")
        return self.layout

    def add_rows(self, rows: NDArray[np.uint8]) -> None:
        """Equal-length messages (m, L) uint8. Small batches (one MCAP chunk's messages of a topic: ~700) are
        gathered and decoded ROW_BATCH rows at a time: the per-batch checks and views cost as much as the decoding
        of a few hundred rows (10-minute flight: 7,400 batches, 1.1 s -> 0.1 s)."""
        if rows.shape[0] == 0:
            return
        self._ensure_layout(rows[0].tobytes())
        if self._pending and rows.shape[1] != self._pending[0].shape[1]:
            self._flush()
        self._pending.append(rows)
        self._pending_n += rows.shape[0]
        if self._pending_n >= ROW_BATCH:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        rows = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
        self._pending, self._pending_n = [], 0
        assert self.layout is not None
        if not self.force_fallback and batch_matches(self.layout, rows):
            self.parts.append(decode_rows(self.layout, rows, self.paths))
            self.vectorized += rows.shape[0]
        else:
            self._fallback([r.tobytes() for r in rows])

    def add_raw(self, raws: Sequence[bytes | memoryview]) -> None:
        if not raws:
            return
        self._flush()  # feed order is kept
        rows = stack_equal(raws)
        if rows is not None:
            self.add_rows(rows)
        else:
            self._ensure_layout(raws[0])
            self._fallback(raws)

    def _fallback(self, raws: Sequence[bytes | memoryview]) -> None:
        assert self.layout is not None
        self.parts.append(decode_messages(self.typestore, self.msgtype, raws, self.encoding, self.paths,
                                          self.layout.leaves))
        self.fallback += len(raws)

    def finish(self) -> dict[str, NDArray[Any]]:
        self._flush()
        out: dict[str, NDArray[Any]] = {}
        for p in self.paths:
            chunks = [part[p] for part in self.parts]
            if not chunks:
                out[p] = np.zeros(0)
                continue
            if chunks[0].ndim == 2:
                width = max(c.shape[1] for c in chunks)
                if any(c.shape[1] != width for c in chunks):
                    chunks = [np.pad(c.astype(np.float64), ((0, 0), (0, width - c.shape[1])),
                                     constant_values=np.nan) for c in chunks]
            out[p] = np.concatenate(chunks)
        return out
