"""Mutation fuzzing of the log readers: seed files, seeded mutators, and a runner with a time and a memory bound.

Seeds (:func:`build_seeds`) are small real files written by real writers — our own (:mod:`palletrone_logs.writers`),
rosbags' ROS 1 writer and the ``mcap`` library's writer — for every reader: ROS 2 MCAP (uncompressed, zstd, lz4, and
one without a chunk index, which takes the record-scan path), ROS 1 MCAP, JSON MCAP, rosbag2 sqlite3, ROS 1 bags
(uncompressed, bz2 and lz4 chunks), the long CSV and Parquet tables, a ULog of our writer, the real lab bags (a
93-column one, the empty one, and the first messages of the 64-column one), the lab's MATLAB-style CSV of one, and a
real PX4 ULog with appended data (``../shared/data/px4``). Bombs are valid files whose one compressed chunk inflates to
``bomb_mib`` MiB of zeros (zstd and lz4 MCAP, bz2 and lz4 ROS 1).

Mutators (:data:`MUTATORS`) take the seed's bytes and a ``random.Random`` and return new bytes and a suffix:
truncation at a random offset, bit/byte flips, zeroed runs, absurd values written into length/offset/count fields
that a format-aware walker found (MCAP records, ROS 1 record headers, ULog message sizes, ids and offsets, the
sqlite3 header and page headers, the Parquet footer), chunk size claims changed (huge, zero, off by one:
decompression bombs and lies), spliced blocks, a wrong suffix, tiny prefixes (empty files, a bare magic), garbage
(random bytes, with or without a magic in front) and bad CSV cells. Case ``i`` of a run with seed ``s`` is a pure
function of ``(s, i)``.

Runner (:func:`run`): the harness process imports every reader module and loads each seed once, then forks one child
per case (``workers`` at a time), so a child starts warm within milliseconds and anything it does — a hang, a
segfault, a runaway allocation — cannot touch the harness. The child caps its address space (``RLIMIT_AS`` = its
size at the fork + ``as_headroom``), runs :func:`exercise` on the mutated file (``load``, the quality report, the
``info``/``validate`` output, resampling with ``to_frame``) and writes one JSON line to a pipe: its outcome, time
and peak-RSS growth (``VmHWM`` at the end minus ``VmRSS`` at the start). A child still running after ``timeout_s``
is killed. Outcomes:

``ok``       loaded (and every derived output was built)
``error``    raised one of our errors (:class:`palletrone_logs.errors.PalletroneError`)
``crash``    anything else: another exception, or the child died without answering
``hang``     killed at the time bound
``memory``   peak-RSS growth above ``mem_bound``, or a ``MemoryError`` anywhere in the exception chain
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import resource
import selectors
import shutil
import signal
import struct
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
LAB_BAGS = ROOT.parent / "shared" / "data" / "lab_bags"
MIB = 1 << 20

# to_frame in a case is bounded to 16 M values (128 MiB of float64); its default limit is 8x that
FRAME_CELLS = 1 << 24
SUFFIXES = (".mcap", ".bag", ".db3", ".csv", ".parquet", ".txt", ".json", ".ulg", "")
PX4_LOGS = ROOT.parent / "shared" / "data" / "px4"


# ---------------------------------------------------------------------------------------------------------------------
# seeds


def _rewrite_mcap(src: Path, dst: Path, **writer_kw: Any) -> Path:
    """Copy every schema, channel and message of ``src`` into a new MCAP written by the ``mcap`` library."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as fi, dst.open("wb") as fo:
        w = Writer(fo, **writer_kw)
        w.start("ros2", "fuzz-seed")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        for schema, channel, msg in make_reader(fi).iter_messages():
            if schema is not None and schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in cids:
                cids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                      sids.get(channel.schema_id, 0))
            w.add_message(cids[channel.id], log_time=msg.log_time, publish_time=msg.publish_time, data=msg.data)
        w.finish()
    return dst


def _rewrite_bag(src: Path, dst: Path, compression: str | None, limit: int | None = None) -> Path:
    """Copy a ROS 1 bag with rosbags (optionally only the first ``limit`` messages), chunks bz2/lz4 compressed."""
    from rosbags.rosbag1 import Reader, Writer

    w = Writer(dst)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    w.open()
    try:
        with Reader(src) as r:
            conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
                     for c in r.connections}
            for i, (c, t, raw) in enumerate(r.messages()):
                if limit is not None and i >= limit:
                    break
                w.write(conns[c.id], t, raw)
    finally:
        w.close()
    return dst


def _ros1_mcap(bag: Path, dst: Path) -> Path:
    """The messages of a ROS 1 bag as ROS 1-encoded MCAP channels (schemas ``ros1msg``)."""
    from mcap.writer import Writer
    from rosbags.rosbag1 import Reader

    with dst.open("wb") as fo, Reader(bag) as r:
        w = Writer(fo)
        w.start("ros1", "fuzz-seed")
        cids = {}
        for c in r.connections:
            sid = w.register_schema(c.msgtype, "ros1msg", c.msgdef.data.encode())
            cids[c.id] = w.register_channel(c.topic, "ros1", sid)
        for c, t, raw in r.messages():
            w.add_message(cids[c.id], log_time=t, publish_time=t, data=bytes(raw))
        w.finish()
    return dst


def _json_mcap(dst: Path, n: int = 40) -> Path:
    from mcap.writer import Writer

    with dst.open("wb") as fh:
        w = Writer(fh)
        w.start("", "fuzz-seed")
        sid = w.register_schema("sensor_msgs/msg/Imu", "jsonschema", b"{}")
        cid = w.register_channel("/imu", "json", sid)
        sid2 = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        cid2 = w.register_channel("/pose", "json", sid2)
        for i in range(n):
            msg = {"header": {"stamp": {"sec": 5, "nanosec": i * 1000}, "frame_id": "x"},
                   "linear_acceleration": {"x": 0.1, "y": 0.0, "z": 9.8},
                   "angular_velocity": {"x": 0.01 * i, "y": 0, "z": 0}}
            w.add_message(cid, log_time=i, publish_time=i, data=json.dumps(msg).encode())
            pose = {"timestamp": {"sec": 6, "nsec": i}, "frame_id": "map",
                    "pose": {"position": {"x": 1, "y": 2, "z": 3}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}
            w.add_message(cid2, log_time=i, publish_time=i, data=json.dumps(pose).encode())
        w.finish()
    return dst


def _bomb_mcap(src: Path, dst: Path, compression: str, mib: int) -> Path:
    """A valid MCAP whose one chunk holds ``mib`` MiB of zero-filled 64 KiB messages on the imu topic."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with src.open("rb") as fi:
        summary = make_reader(fi).get_summary()
    assert summary is not None
    schema = next(s for s in summary.schemas.values() if s.name == "sensor_msgs/msg/Imu")
    zeros = bytes(64 * 1024)
    with dst.open("wb") as fo:
        w = Writer(fo, chunk_size=(mib + 8) * MIB, compression=getattr(CompressionType, compression.upper()))
        w.start("ros2", "fuzz-bomb")
        cid = w.register_channel("/palletrone/imu", "cdr", w.register_schema(schema.name, schema.encoding,
                                                                              schema.data))
        for i in range(mib * 16):
            w.add_message(cid, log_time=i, publish_time=i, data=zeros)
        w.finish()
    return dst


def _bomb_bag(dst: Path, compression: str, mib: int) -> Path:
    """A valid ROS 1 bag whose one chunk holds ``mib`` MiB of zero-filled 64 KiB Float64MultiArray messages."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    w = Writer(dst)
    w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    w.chunk_threshold = (mib + 8) * MIB
    w.open()
    try:
        c = w.add_connection("/data_log", "std_msgs/msg/Float64MultiArray", typestore=store)
        zeros = bytes(64 * 1024)
        for i in range(mib * 16):
            w.write(c, 1_000_000 + i, zeros)
    finally:
        w.close()
    return dst


SEED_NAMES = ("ros2.mcap", "ros2-zstd.mcap", "ros2-lz4.mcap", "ros2-noindex.mcap", "json.mcap", "ros2.db3",
              "ros1.bag", "ros1-lz4.bag", "ros1-bz2.bag", "ros1.mcap", "long.csv", "long.parquet", "lab-93.bag",
              "lab-empty.bag", "lab-64.bag", "bomb-zstd.mcap", "bomb-lz4.mcap", "bomb-bz2.bag", "bomb-lz4.bag",
              "ulog.ulg", "px4-appended.ulg", "lab-matlab.csv")


def _lab_csv(bag: Path, dst: Path, limit: int) -> Path:
    """The lab's MATLAB-style CSV (time, layout.data_offset, data[0] …) of the first ``limit`` rows of a lab bag."""
    import numpy as np
    import pandas as pd

    from palletrone_logs.sources_native import Ros1BagSource

    d = Ros1BagSource(bag).read({"/data_log": ["data"]})["/data_log"]
    m = d.fields["data"][:limit]
    t = (d.log_time_ns - d.log_time_ns[0])[:limit]
    cols: dict[str, Any] = {"time": t, "layout.data_offset": np.zeros(len(t), np.int64)}
    cols.update({f"data[{i}]": m[:, i] for i in range(m.shape[1])})
    pd.DataFrame(cols).to_csv(dst, index=False)
    return dst


def build_seeds(directory: Path, *, bomb_mib: int = 128, lab: bool = True) -> dict[str, Path]:
    """Write the seed files into ``directory`` (name → path). Takes a few seconds, most of it the bombs."""
    from palletrone_logs.writers import write
    from tests.conftest import synthetic_flight

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for old in SEED_NAMES:  # rebuilt every time (rosbags' writer refuses to overwrite)
        (d / old).unlink(missing_ok=True)
    log = synthetic_flight(seconds=0.05, seed=11)
    s: dict[str, Path] = {}
    s["ros2.mcap"] = write(log, d / "ros2.mcap")
    s["ros2-zstd.mcap"] = write(log, d / "ros2-zstd.mcap", compress=True)
    from mcap.writer import CompressionType, IndexType

    s["ros2-lz4.mcap"] = _rewrite_mcap(s["ros2.mcap"], d / "ros2-lz4.mcap", compression=CompressionType.LZ4)
    s["ros2-noindex.mcap"] = _rewrite_mcap(s["ros2.mcap"], d / "ros2-noindex.mcap", index_types=IndexType.NONE,
                                           use_summary_offsets=False, use_statistics=False)
    s["json.mcap"] = _json_mcap(d / "json.mcap")
    s["ros2.db3"] = write(log, d / "ros2.db3")
    s["ros1.bag"] = write(log, d / "ros1.bag")
    s["ros1-lz4.bag"] = write(log, d / "ros1-lz4.bag", compress=True)
    s["ros1-bz2.bag"] = _rewrite_bag(s["ros1.bag"], d / "ros1-bz2.bag", "bz2")
    s["ros1.mcap"] = _ros1_mcap(s["ros1.bag"], d / "ros1.mcap")
    s["long.csv"] = write(log, d / "long.csv")
    s["long.parquet"] = write(log, d / "long.parquet")
    s["ulog.ulg"] = write(log, d / "ulog.ulg")  # our ULog writer (px4-palletrone layout, every stream)
    if lab:
        shutil.copyfile(PX4_LOGS / "sample_appended_multiple.ulg", d / "px4-appended.ulg")  # real PX4, appended data
        s["px4-appended.ulg"] = d / "px4-appended.ulg"
        s["lab-matlab.csv"] = _lab_csv(LAB_BAGS / "_2023-10-17-16-54-45.bag", d / "lab-matlab.csv", limit=60)
        for name, src in (("lab-93.bag", "_2023-10-17-16-54-45.bag"), ("lab-empty.bag", "_2023-10-09-15-26-22.bag")):
            shutil.copyfile(LAB_BAGS / src, d / name)
            s[name] = d / name
        s["lab-64.bag"] = _rewrite_bag(LAB_BAGS / "_2023-09-07-17-29-41.bag", d / "lab-64.bag", "lz4", limit=150)
    if bomb_mib:
        s["bomb-zstd.mcap"] = _bomb_mcap(s["ros2.mcap"], d / "bomb-zstd.mcap", "zstd", bomb_mib)
        s["bomb-lz4.mcap"] = _bomb_mcap(s["ros2.mcap"], d / "bomb-lz4.mcap", "lz4", bomb_mib)
        s["bomb-bz2.bag"] = _bomb_bag(d / "bomb-bz2.bag", "bz2", bomb_mib)
        s["bomb-lz4.bag"] = _bomb_bag(d / "bomb-lz4.bag", "lz4", bomb_mib)
    assert set(s) <= set(SEED_NAMES)
    return s


# ---------------------------------------------------------------------------------------------------------------------
# format-aware walkers: where the length, size, offset and count fields are


@dataclass(frozen=True)
class Field:
    """A number in the file: ``width`` bytes at ``offset``, ``endian`` '<' or '>'; kind length|usize|offset|count."""

    offset: int
    width: int
    endian: str
    kind: str


def _u(data: bytes, pos: int, width: int, endian: str = "<") -> int:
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
            p += 4 + _u(data, p, 4)
        return p

    def walk(pos: int, end: int, depth: int) -> None:
        while pos + 9 <= end:
            op = data[pos]
            ln = _u(data, pos + 1, 8)
            f(pos + 1, 8, "length")
            body = pos + 9
            bend = body + ln
            if bend > end:
                return
            if op == 0x06 and ln >= 40:  # chunk
                f(body + 16, 8, "usize")
                f(body + 28, 4, "length")
                clen = _u(data, body + 28, 4)
                rl = body + 32 + clen
                if rl + 8 <= bend:
                    f(rl, 8, "length")
                    if data[body + 32:rl] == b"" and depth == 0:
                        walk(rl + 8, min(bend, rl + 8 + _u(data, rl, 8)), 1)
            elif op == 0x08 and ln >= 36:  # chunk index
                f(body + 16, 8, "offset")
                f(body + 24, 8, "length")
                f(body + 32, 4, "length")
                p = body + 36 + _u(data, body + 32, 4)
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
            hl = _u(data, pos, 4)
            out.append(Field(pos, 4, "<", "length"))
            he = pos + 4 + hl
            if he + 4 > end:
                return
            p = pos + 4
            op = b""
            comp = b"none"
            while p + 4 <= he:
                fl = _u(data, p, 4)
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
            dl = _u(data, he, 4)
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
    page = _u(data, 16, 2, ">") or 65536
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
        size, kind = _u(data, pos, 2), data[pos + 2]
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


# ---------------------------------------------------------------------------------------------------------------------
# mutators

Mutator = Callable[[bytes, random.Random, str], tuple[bytes, str, str]]


def _absurd(rng: random.Random, width: int, orig: int, size: int) -> int:
    top = (1 << (8 * width)) - 1
    vals = [0, 1, orig + 1, orig - 1, orig * 16, size, size + 1, top, top >> 1, (top >> 1) + 1]
    if width == 8:
        vals += [1 << 32, 1 << 40, 1 << 62, (1 << 30) + 1, (1 << 30) - 1]
    return rng.choice(vals) & top


def _put(data: bytearray, fld: Field, value: int) -> None:
    data[fld.offset:fld.offset + fld.width] = value.to_bytes(fld.width, "little" if fld.endian == "<" else "big")


def m_truncate(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    cut = rng.randrange(len(data)) if data else 0
    return data[:cut], suffix, f"cut at {cut}/{len(data)}"


def m_flip(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    out = bytearray(data)
    k = rng.choice((1, 1, 2, 4, 8, 32))
    pos = []
    for _ in range(k):
        p = rng.randrange(len(out))
        out[p] ^= (1 << rng.randrange(8)) if rng.random() < 0.6 else rng.randrange(1, 256)
        pos.append(p)
    return bytes(out), suffix, f"flipped {k} at {pos[:4]}"


def m_zero(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    out = bytearray(data)
    n = rng.choice((4, 16, 64, 512, 4096))
    p = rng.randrange(len(out))
    out[p:p + n] = bytes(len(out[p:p + n]))
    return bytes(out), suffix, f"zeroed {n} at {p}"


def m_absurd_length(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    flds = fields_of(data)
    if not flds:  # text or an unknown layout: a random aligned 4- or 8-byte word
        w = rng.choice((4, 8))
        flds = [Field(rng.randrange(0, max(len(data) - w, 1)), w, "<", "word")]
    fld = rng.choice(flds)
    out = bytearray(data)
    v = _absurd(rng, fld.width, _u(data, fld.offset, fld.width, fld.endian), len(data))
    _put(out, fld, v)
    return bytes(out), suffix, f"{fld.kind} field @{fld.offset} ({fld.width}{fld.endian}) := {v}"


def m_bomb_claim(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    """Change what the chunks claim as their uncompressed size (all claims alike, or one)."""
    flds = [f for f in fields_of(data) if f.kind == "usize"]
    if not flds:
        return m_absurd_length(data, rng, suffix)
    chosen = flds if rng.random() < 0.6 else [rng.choice(flds)]
    out = bytearray(data)
    w = chosen[0].width
    orig = _u(data, chosen[0].offset, w)
    top = (1 << (8 * w)) - 1
    v = rng.choice([1 << 40, 1 << 62, top, top >> 1, (1 << 30) + 1, (1 << 30) - 1, (64 << 20) + 1, 0, 1,
                    orig // 2, orig - 1, orig + 1, orig * 1000]) & top
    for f in chosen:
        _put(out, f, v)
    return bytes(out), suffix, f"{len(chosen)} chunk size claim(s) := {v} (was {orig})"


def m_splice(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    n = rng.choice((8, 64, 1024, 8192))
    a = rng.randrange(len(data))
    b = rng.randrange(len(data))
    block = data[a:a + n]
    if rng.random() < 0.5:
        out = data[:b] + block + data[b:]
        how = "inserted"
    else:
        out = data[:b] + block + data[b + len(block):]
        how = "overwrote"
    return out, suffix, f"{how} {len(block)} bytes from {a} at {b}"


def m_wrong_suffix(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    new = rng.choice([s for s in SUFFIXES if s != suffix])
    if rng.random() < 0.3:
        data = m_flip(data, rng, new)[0]
    return data, new, f"suffix {suffix!r} -> {new!r}"


def m_tiny(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    n = rng.choice((0, 0, 1, 4, 8, 13, 16, 32, 64))
    return data[:n], suffix, f"first {n} bytes"


def m_garbage(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    n = rng.choice((1, 16, 512, 65536))
    body = rng.randbytes(n)
    if rng.random() < 0.5:
        head = data[:rng.choice((4, 8, 13, 16))]
        return head + body, suffix, f"magic {head!r} + {n} random bytes"
    return body, suffix, f"{n} random bytes"


_CELLS = ("", "nan", "inf", "-inf", "1e400", "-0", "9" * 40, "abc", '"', "\x00", "0x10", "1,2", "\u00e9", " ",
          "imu", "9223372036854775808", "-9223372036854775809")


def m_csv_cells(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    """Replace a few cells (or the header) of a CSV; binary content falls back to byte flips."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return m_flip(data, rng, suffix)
    lines = text.split("\n")
    what = []
    for _ in range(rng.choice((1, 3, 10))):
        i = rng.randrange(len(lines))
        cells = lines[i].split(",")
        j = rng.randrange(len(cells))
        cells[j] = rng.choice(_CELLS)
        lines[i] = ",".join(cells)
        what.append((i, j, cells[j]))
    if rng.random() < 0.1:
        lines.insert(rng.randrange(len(lines)), ",".join(rng.choice(_CELLS) for _ in range(rng.randrange(1, 90))))
        what.append("extra row")
    return "\n".join(lines).encode("utf-8"), suffix, f"cells {what[:3]}"


MUTATORS: dict[str, Mutator] = {
    "truncate": m_truncate,
    "flip": m_flip,
    "zero": m_zero,
    "absurd_length": m_absurd_length,
    "bomb_claim": m_bomb_claim,
    "splice": m_splice,
    "wrong_suffix": m_wrong_suffix,
    "tiny": m_tiny,
    "garbage": m_garbage,
    "csv_cells": m_csv_cells,
}
# how often each mutator comes up in the rotation
WEIGHTS: dict[str, int] = {"truncate": 3, "flip": 4, "zero": 2, "absurd_length": 4, "bomb_claim": 2, "splice": 2,
                           "wrong_suffix": 1, "tiny": 1, "garbage": 1, "csv_cells": 1}


@dataclass(frozen=True)
class Case:
    index: int
    seed: str
    mutator: str
    detail: str
    data: bytes
    suffix: str


def case_at(seeds: dict[str, bytes], index: int, seed: int = 0) -> Case:
    """Case ``index`` of :func:`cases` (to reproduce one)."""
    return next(c for c in cases(seeds, index + 1, seed, start=index))


def cases(seeds: dict[str, bytes], n: int, seed: int = 0, mutators: Sequence[str] | None = None,
          start: int = 0) -> Iterator[Case]:
    """``n`` cases: seed file ``i mod S`` and a mutator from the weighted rotation, randomness from ``(seed, i)``.

    ``seeds`` maps a seed name (whose suffix is kept) to its bytes. An unmutated copy of every seed comes first."""
    names = sorted(seeds)
    rotation = [m for m in (mutators or list(MUTATORS)) for _ in range(WEIGHTS.get(m, 1))]
    for i in range(start, n):
        name = names[i % len(names)]
        data = seeds[name]
        suffix = Path(name).suffix
        if i < len(names):
            yield Case(i, name, "none", "unmutated seed", data, suffix)
            continue
        rng = random.Random(seed * 1_000_003 + i)
        mut = rotation[(i // len(names) + seed) % len(rotation)]
        out, suf, detail = MUTATORS[mut](data, rng, suffix)
        yield Case(i, name, mut, detail, out, suf)


# ---------------------------------------------------------------------------------------------------------------------
# what a case runs: the loaders and every output built from a loaded log


def exercise(path: Path) -> str:
    """Load ``path`` and build what ``info``/``validate`` and resampling build from it; returns a short summary.

    Checks the model's invariants on the way (int64 stamps, float64 (N, C) data); a violation is a crash."""
    import numpy as np

    from palletrone_logs import load
    from palletrone_logs.cli import format_info, format_validate, info_dict
    from palletrone_logs.quality import quality_report

    log = load(path)
    for s in log.values():
        assert s.t_ns.dtype == np.int64 and s.t_ns.ndim == 1, s.name
        assert s.data.dtype == np.float64 and s.data.shape == (len(s.t_ns), len(s.channels)), s.name
    rep = quality_report(log)
    json.dumps(rep.to_dict())
    json.dumps(info_dict(log))
    format_validate(rep)
    format_info(log)
    if log.message_count:
        frame = log.to_frame(20.0, max_cells=FRAME_CELLS)
        assert frame["t_ns"].dtype == np.int64
    return f"{len(log)} streams, {log.message_count} samples"


def warm_up(seed_paths: Iterable[Path]) -> None:
    """Import every module a reader may import lazily, and load each seed once, in this (the parent) process."""
    import bz2  # noqa: F401
    import sqlite3  # noqa: F401

    import lz4.frame  # noqa: F401
    import mcap.reader
    import mcap.stream_reader  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import pyulog  # noqa: F401
    import rosbags.rosbag1
    import rosbags.rosbag2
    import rosbags.typesys  # noqa: F401
    import zstandard  # noqa: F401

    from palletrone_logs import PalletroneError

    for p in seed_paths:
        with contextlib.suppress(PalletroneError):
            exercise(p)


# ---------------------------------------------------------------------------------------------------------------------
# the runner


@dataclass
class Outcome:
    index: int
    seed: str
    mutator: str
    detail: str
    status: str  # ok | error | crash | hang | memory
    error: str = ""  # our error's class, or the escaped exception "Type: message"
    message: str = ""
    seconds: float = 0.0  # the child's own time for the case (load and outputs)
    wall_seconds: float = 0.0  # fork to reaped, as the parent saw it
    rss_growth: int = 0  # bytes, the child's peak RSS minus its RSS at the start
    traceback: str = ""


@dataclass
class Report:
    outcomes: list[Outcome] = field(default_factory=list)
    wall_seconds: float = 0.0
    workers: int = 0
    timeout_s: float = 0.0
    mem_bound: int = 0

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def failures(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status in ("crash", "hang", "memory")]

    def figures(self) -> dict[str, Any]:
        done = [o for o in self.outcomes if o.status != "hang"]
        return {
            "cases": len(self.outcomes), "ok": self.count("ok"), "our_errors": self.count("error"),
            "crashes": self.count("crash"), "hangs": self.count("hang"), "memory": self.count("memory"),
            "max_case_s": max((o.seconds for o in done), default=0.0),
            "max_wall_s": max((o.wall_seconds for o in self.outcomes), default=0.0),
            "median_case_s": sorted(o.seconds for o in done)[len(done) // 2] if done else 0.0,
            "max_rss_growth_mib": max((o.rss_growth for o in self.outcomes), default=0) / MIB,
            "wall_s": self.wall_seconds, "workers": self.workers, "timeout_s": self.timeout_s,
            "mem_bound_mib": self.mem_bound / MIB,
        }

    def error_classes(self) -> Counter[str]:
        return Counter(o.error for o in self.outcomes if o.status == "error")

    def describe_failures(self, limit: int = 20) -> str:
        lines = []
        for o in self.failures[:limit]:
            lines.append(f"#{o.index} {o.seed} {o.mutator} ({o.detail}): {o.status} {o.error} {o.message[:200]}")
            if o.traceback:
                lines.append("    " + o.traceback.strip().replace("\n", "\n    ")[-1500:])
        return "\n".join(lines)


def _status_line(path: str, name: str) -> int:
    try:
        with open(path, encoding="ascii") as f:
            for line in f:
                if line.startswith(name):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _chain_has_memory_error(err: BaseException) -> bool:
    seen = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, MemoryError):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _child(path: Path, wfd: int, op: Callable[[Path], str], as_headroom: int) -> None:
    """Run in the forked child: cap memory, run ``op(path)``, write one JSON line, and leave without cleanup."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        vm = _status_line("/proc/self/status", "VmSize:")
        if vm and as_headroom:
            resource.setrlimit(resource.RLIMIT_AS, (vm + as_headroom, resource.RLIM_INFINITY))
        from palletrone_logs import PalletroneError

        rss0 = _status_line("/proc/self/status", "VmRSS:")
        res: dict[str, Any] = {}
        t0 = time.perf_counter()
        try:
            res["message"] = op(path)
            res["status"] = "ok"
        except BaseException as err:  # everything is an outcome here
            res["memory_error"] = _chain_has_memory_error(err)
            res["message"] = str(err)[:500]
            if isinstance(err, PalletroneError):
                res["status"] = "error"
                res["error"] = type(err).__name__
            else:
                res["status"] = "crash"
                res["error"] = f"{type(err).__module__}.{type(err).__name__}"
            if res["status"] == "crash" or res["memory_error"]:
                res["traceback"] = "".join(traceback.format_exception(err))[-6000:]
        res["seconds"] = time.perf_counter() - t0
        res["rss_growth"] = max(0, _status_line("/proc/self/status", "VmHWM:") - rss0)
        os.write(wfd, (json.dumps(res) + "\n").encode())
    finally:
        os._exit(0)


def run(case_iter: Iterable[Case], work_dir: Path, *, workers: int = 2, timeout_s: float = 20.0,
        mem_bound: int = 512 * MIB, as_headroom: int = 2048 * MIB,
        op: Callable[[Path], str] = exercise, progress: Callable[[int, Outcome], None] | None = None) -> Report:
    """Run every case in its own forked child, ``workers`` at a time; see the module docstring for the outcomes."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    report = Report(workers=workers, timeout_s=timeout_s, mem_bound=mem_bound)
    sel = selectors.DefaultSelector()
    running: dict[int, tuple[Case, Path, int, float, bytearray]] = {}
    it = iter(case_iter)
    exhausted = False
    t_start = time.perf_counter()

    def start(case: Case) -> None:
        path = work / f"case{case.index:06d}{case.suffix}"
        path.write_bytes(case.data)
        rfd, wfd = os.pipe()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child never returns
            os.close(rfd)
            _child(path, wfd, op, as_headroom)
        os.close(wfd)
        running[pid] = (case, path, rfd, time.perf_counter(), bytearray())
        sel.register(rfd, selectors.EVENT_READ, pid)

    def finish(pid: int, hung: bool) -> None:
        case, path, rfd, t0, buf = running.pop(pid)
        sel.unregister(rfd)
        if hung:
            os.kill(pid, signal.SIGKILL)
        _pid, status = os.waitpid(pid, 0)
        wall = time.perf_counter() - t0
        os.close(rfd)
        path.unlink(missing_ok=True)
        o = Outcome(case.index, case.seed, case.mutator, case.detail, "hang", wall_seconds=wall)
        if not hung:
            try:
                res = json.loads(bytes(buf).decode())
            except ValueError:
                sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
                o.status = "crash"
                o.error = f"child died (signal {sig})" if sig else f"child exited {os.WEXITSTATUS(status)}"
            else:
                o.status = res["status"]
                o.error = res.get("error", "")
                o.message = res.get("message", "")
                o.seconds = res["seconds"]
                o.rss_growth = res["rss_growth"]
                o.traceback = res.get("traceback", "")
                if res.get("memory_error") or o.rss_growth > mem_bound:
                    o.status = "memory"
        report.outcomes.append(o)
        if progress is not None:
            progress(len(report.outcomes), o)

    try:
        while running or not exhausted:
            while not exhausted and len(running) < workers:
                try:
                    start(next(it))
                except StopIteration:
                    exhausted = True
            if not running:
                break
            now = time.perf_counter()
            deadline = min(t0 for _c, _p, _r, t0, _b in running.values()) + timeout_s
            for key, _ev in sel.select(timeout=max(0.0, deadline - now)):
                pid = key.data
                chunk = os.read(key.fd, 65536)
                if chunk:
                    running[pid][4].extend(chunk)
                else:
                    finish(pid, hung=False)
            now = time.perf_counter()
            for pid in [p for p, v in running.items() if now - v[3] > timeout_s]:
                finish(pid, hung=True)
    finally:
        for pid in list(running):
            finish(pid, hung=True)
        sel.close()
    report.outcomes.sort(key=lambda o: o.index)
    report.wall_seconds = time.perf_counter() - t_start
    return report


def markdown(report: Report) -> str:
    """The figures of a run as a short markdown table (for the README)."""
    f = report.figures()
    rows = [("cases", f"{f['cases']}"), ("loaded", f"{f['ok']}"), ("refused with our error", f"{f['our_errors']}"),
            ("crashes", f"{f['crashes']}"), ("hangs", f"{f['hangs']} (bound {f['timeout_s']:.0f} s)"),
            ("memory over bound", f"{f['memory']} (bound {f['mem_bound_mib']:.0f} MiB)"),
            ("max time per case", f"{f['max_case_s']:.2f} s (median {f['median_case_s'] * 1e3:.0f} ms)"),
            ("max peak-RSS growth per case", f"{f['max_rss_growth_mib']:.1f} MiB"),
            ("wall time", f"{f['wall_s']:.0f} s on {f['workers']} workers")]
    return "\n".join(["| figure | value |", "| --- | --- |", *(f"| {k} | {v} |" for k, v in rows)])
