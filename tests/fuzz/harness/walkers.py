"""Format-aware walkers: where a file's length, size, offset and count fields are (:func:`fields_of`: MCAP records,
ROS 1 record headers, ULog message sizes, ids and offsets, the sqlite3 header and page headers, the Parquet footer),
for the mutators that write absurd values into them."""

from __future__ import annotations

import struct
from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    """A number in the file: ``width`` bytes at ``offset``, ``endian`` '<' or '>'; kind length|usize|offset|count."""

    offset: int
    width: int
    endian: str
    kind: str


def uint_at(data: bytes, pos: int, width: int, endian: str = "<") -> int:
    return int.from_bytes(data[pos:pos + width], "little" if endian == "<" else "big")


def mcap_fields(data: bytes) -> list[Field]:
    """Record lengths and the size/offset fields of chunk, chunk-index, message-index, schema, channel, statistics,
    footer and summary-offset records (also inside uncompressed chunks)."""
    out: list[Field] = []

    def f(off: int, width: int, kind: str) -> None:
        if off + width <= len(data):
            out.append(Field(off, width, "<", kind))

    def strings(p: int, count: int, end: int) -> int:
        for _ in range(count):
            if p + 4 > end:
                return end
            f(p, 4, "length")
            p += 4 + uint_at(data, p, 4)
        return p

    def walk(pos: int, end: int, depth: int) -> None:
        while pos + 9 <= end:
            op = data[pos]
            ln = uint_at(data, pos + 1, 8)
            f(pos + 1, 8, "length")
            body = pos + 9
            bend = body + ln
            if bend > end:
                return
            if op == 0x06 and ln >= 40:  # chunk
                f(body + 16, 8, "usize")
                f(body + 28, 4, "length")
                clen = uint_at(data, body + 28, 4)
                rl = body + 32 + clen
                if rl + 8 <= bend:
                    f(rl, 8, "length")
                    if data[body + 32:rl] == b"" and depth == 0:
                        walk(rl + 8, min(bend, rl + 8 + uint_at(data, rl, 8)), 1)
            elif op == 0x08 and ln >= 36:  # chunk index
                f(body + 16, 8, "offset")
                f(body + 24, 8, "length")
                f(body + 32, 4, "length")
                p = body + 36 + uint_at(data, body + 32, 4)
                if p + 12 <= bend:
                    f(p, 8, "length")
                    p = strings(p + 8, 1, bend)
                    f(p, 8, "length")
                    f(p + 8, 8, "usize")
            elif op == 0x07 and ln >= 6:  # message index
                f(body + 2, 4, "length")
            elif op == 0x03:  # schema: id, name, encoding, data
                strings(body + 2, 3, bend)
            elif op == 0x04:  # channel: id, schema id, topic, encoding, metadata map
                strings(body + 4, 3, bend)
            elif op == 0x0B and ln >= 46:  # statistics
                f(body, 8, "count")
                f(body + 22, 4, "count")
                f(body + 42, 4, "length")
            elif op == 0x02:  # footer
                f(body, 8, "offset")
                f(body + 8, 8, "offset")
            elif op == 0x0E:  # summary offset
                f(body + 1, 8, "offset")
                f(body + 9, 8, "length")
            pos = bend

    walk(8, len(data), 0)
    return out


def bag_fields(data: bytes) -> list[Field]:
    """Header and data lengths of every ROS 1 record, the numeric header fields (chunk ``size``, ``index_pos``,
    ``chunk_pos``, counts), chunk-info counts and index-data offsets (also inside uncompressed chunks)."""
    out: list[Field] = []
    numeric = {b"size": (4, "usize"), b"count": (4, "count"), b"conn_count": (4, "count"),
               b"chunk_count": (4, "count"), b"conn": (4, "count"), b"index_pos": (8, "offset"),
               b"chunk_pos": (8, "offset"), b"ver": (4, "count")}

    def walk(pos: int, end: int, depth: int) -> None:
        while pos + 8 <= end:
            hl = uint_at(data, pos, 4)
            out.append(Field(pos, 4, "<", "length"))
            he = pos + 4 + hl
            if he + 4 > end:
                return
            p = pos + 4
            op = b""
            comp = b"none"
            while p + 4 <= he:
                fl = uint_at(data, p, 4)
                out.append(Field(p, 4, "<", "length"))
                name, _, value = data[p + 4:p + 4 + fl].partition(b"=")
                voff = p + 4 + len(name) + 1
                if name in numeric and len(value) == numeric[name][0]:
                    out.append(Field(voff, numeric[name][0], "<", numeric[name][1]))
                if name == b"op":
                    op = value
                if name == b"compression":
                    comp = value
                p += 4 + fl
            dl = uint_at(data, he, 4)
            out.append(Field(he, 4, "<", "length"))
            ds = he + 4
            de = min(ds + dl, end)
            if op == b"\x05" and comp == b"none" and depth == 0:
                walk(ds, de, 1)
            elif op == b"\x06":
                out.extend(Field(q, 4, "<", "count") for q in range(ds + 4, de - 3, 8))
            elif op == b"\x04":
                out.extend(Field(q, 4, "<", "offset") for q in range(ds + 8, min(de, ds + 12 * 16) - 3, 12))
            pos = ds + dl

    walk(13, len(data), 0)
    return out


def sqlite_fields(data: bytes) -> list[Field]:
    """The database header numbers and each b-tree page's cell count, content start and right pointer."""
    out = [Field(o, w, ">", k) for o, w, k in ((16, 2, "length"), (28, 4, "count"), (32, 4, "offset"),
                                                (36, 4, "count"), (40, 4, "count"), (44, 4, "count"),
                                                (48, 4, "count"), (52, 4, "offset"), (56, 4, "count"))]
    page = uint_at(data, 16, 2, ">") or 65536
    if page < 512:
        return out
    for start in range(0, len(data), page):
        h = start + (100 if start == 0 else 0)
        if h + 12 > len(data) or data[h] not in (2, 5, 10, 13):
            continue
        out += [Field(h + 3, 2, ">", "count"), Field(h + 5, 2, ">", "offset")]
        if data[h] in (2, 5):
            out.append(Field(h + 8, 4, ">", "offset"))
    return out


def parquet_fields(data: bytes) -> list[Field]:
    return [Field(len(data) - 8, 4, "<", "length")] if len(data) >= 12 else []


def ulog_fields(data: bytes) -> list[Field]:
    """ULog: every message's ``uint16`` size, the appended-data offsets of the flag bits, the key lengths of info and
    parameter messages, and the message ids of subscriptions and data."""
    out: list[Field] = []
    pos = 16
    while pos + 3 <= len(data):
        size, kind = uint_at(data, pos, 2), data[pos + 2]
        out.append(Field(pos, 2, "<", "length"))
        body = pos + 3
        if kind == ord("B"):
            out += [Field(body + 16 + 8 * i, 8, "<", "offset") for i in range(3) if body + 24 + 8 * i <= len(data)]
        elif kind in (ord("I"), ord("P")) and body < len(data):
            out.append(Field(body, 1, "<", "length"))
        elif kind == ord("M") and body + 1 < len(data):
            out.append(Field(body + 1, 1, "<", "length"))
        elif kind == ord("A") and body + 3 <= len(data):
            out.append(Field(body + 1, 2, "<", "count"))
        elif kind == ord("D") and body + 2 <= len(data):
            out.append(Field(body, 2, "<", "count"))
        pos = body + size
    return out


def fields_of(data: bytes) -> list[Field]:
    """The numeric fields of ``data`` by its magic (empty for text and unknown content)."""
    try:
        if data.startswith(b"\x89MCAP0\r\n"):
            return mcap_fields(data)
        if data.startswith(b"#ROSBAG V2.0\n"):
            return bag_fields(data)
        if data.startswith(b"SQLite format 3\x00"):
            return sqlite_fields(data)
        if data.startswith(b"PAR1"):
            return parquet_fields(data)
        if data.startswith(b"ULog\x01\x12\x35"):
            return ulog_fields(data)
    except (IndexError, ValueError, struct.error):
        return []
    return []
