"""Our own readers for ROS 1 bags and rosbag2 sqlite3 files, built for whole-topic numpy decoding.

* :class:`Ros1BagSource`: an indexed ROS 1 ``.bag`` (v2.0). The connection and chunk-info records at ``index_pos``
  give topics, types, stored definitions and counts; each chunk is decompressed once (bounded by its claimed size)
  and the index-data records after it give each connection's message offsets, so the messages are sliced out with
  numpy like the MCAP path. An unindexed bag (an unfinished recording) raises :class:`TruncatedLogError`.
* :class:`Sqlite3Source`: one uncompressed rosbag2 ``.db3``, read with plain SQL in one ordered pass, each batch's
  blobs joined and sliced with numpy. Compressed bags go through rosbags.
"""

from __future__ import annotations

import sqlite3
import struct
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from .chunks import check_claim, inflate
from .errors import CorruptLogError, LogError, TruncatedLogError
from .rawsource import BATCH, RawSource, TopicData, TopicInfo, _feed_slices, _finish_all, _typestore_from_defs
from .rosmsg import LayoutError

U32 = struct.Struct("<I")


def _u32(b: bytes) -> int:
    return int(U32.unpack(b)[0])


def bag_header(buf: bytes, path: Path) -> dict[str, bytes]:
    """Parse a ROS 1 record header: repeated ``u32 length, name=value`` fields."""
    out: dict[str, bytes] = {}
    pos = 0
    n = len(buf)
    while pos < n:
        if pos + 4 > n:
            raise CorruptLogError(path, "a record header field is cut off")
        flen = U32.unpack_from(buf, pos)[0]
        pos += 4
        field = buf[pos:pos + flen]
        if len(field) != flen or b"=" not in field:
            raise CorruptLogError(path, "a record header field is broken")
        name, _, value = field.partition(b"=")
        out[name.decode("ascii", errors="replace")] = value
        pos += flen
    return out


def _need(hdr: dict[str, bytes], key: str, size: int, path: Path) -> bytes:
    v = hdr.get(key)
    if v is None or len(v) != size:
        raise CorruptLogError(path, f"a record lacks its {key!r} field")
    return v


class Ros1BagSource(RawSource):
    """An indexed ROS 1 ``.bag`` (v2.0)."""

    format = "rosbag1"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.size = path.stat().st_size
        self.chunks: list[tuple[int, dict[int, int]]] = []  # (chunk position, connection -> message count)
        try:
            with path.open("rb") as f:
                self._read_index(f)
        except OSError as err:
            raise LogError(path, f"cannot read: {err.strerror or err}") from err

    def _read_index(self, f: BinaryIO) -> None:
        path = self.path
        if f.read(13) != b"#ROSBAG V2.0\n":
            raise CorruptLogError(path, "not a ROS 1 bag v2.0")
        hdr, _data, _end = self._record(f, 13)
        if hdr.get("op") != b"\x03":
            raise CorruptLogError(path, "the bag header record is missing")
        index_pos = struct.unpack("<Q", _need(hdr, "index_pos", 8, path))[0]
        nconn = _u32(_need(hdr, "conn_count", 4, path))
        nchunk = _u32(_need(hdr, "chunk_count", 4, path))
        if nconn == 0 and nchunk == 0 and index_pos in (0, self.size):
            return  # an empty but valid bag (an aborted recording)
        if index_pos == 0 or index_pos >= self.size:
            raise TruncatedLogError(path, "the bag has no index (an unfinished recording?)")
        from rosbags.typesys.msg import normalize_msgtype

        defs: list[tuple[str, str, str]] = []
        counts: dict[int, int] = defaultdict(int)
        conns: dict[int, str] = {}
        pos = index_pos
        while pos < self.size:
            hdr, data, pos = self._record(f, pos)
            op = hdr.get("op")
            if op == b"\x07":
                cid = _u32(_need(hdr, "conn", 4, path))
                ch = bag_header(data, path)
                topic = hdr.get("topic", ch.get("topic", b"")).decode("utf-8", errors="replace")
                msgtype = normalize_msgtype(ch.get("type", b"").decode("utf-8", errors="replace"))
                conns[cid] = topic
                info = self.topics.setdefault(topic, TopicInfo(topic, msgtype, "ros1"))
                info.channel_ids.append(cid)
                if ch.get("message_definition"):
                    defs.append((msgtype, "msg", ch["message_definition"].decode("utf-8", errors="replace")))
            elif op == b"\x06":
                cpos = struct.unpack("<Q", _need(hdr, "chunk_pos", 8, path))[0]
                m = len(data) // 8
                pairs = np.frombuffer(data[:m * 8], "<u4").reshape(m, 2)
                per = {int(c): int(k) for c, k in pairs}
                for c, k in per.items():
                    counts[c] += k
                self.chunks.append((int(cpos), per))
        if len(self.chunks) != nchunk or len(conns) != nconn:
            raise CorruptLogError(path, f"the bag index lists {len(self.chunks)} chunks and {len(conns)} connections; "
                                        f"its header says {nchunk} and {nconn}")
        for cid, topic in conns.items():
            self.topics[topic].count += counts.get(cid, 0)
        self.chunks.sort()
        if defs:
            self.typestore = _typestore_from_defs(defs, path)

    def _record(self, f: BinaryIO, pos: int) -> tuple[dict[str, bytes], bytes, int]:
        """The record at ``pos``: (header fields, data — empty for a chunk, position after it)."""
        f.seek(pos)
        head = f.read(4)
        if len(head) < 4:
            raise TruncatedLogError(self.path, f"the bag ends inside a record at byte {pos}")
        hlen = _u32(head)
        if pos + 8 + hlen > self.size:
            raise TruncatedLogError(self.path, f"a record header at byte {pos} runs past the end of the file")
        hdr = bag_header(f.read(hlen), self.path)
        dlen = _u32(f.read(4))
        end = pos + 8 + hlen + dlen
        if end > self.size:
            raise TruncatedLogError(self.path, f"a record at byte {pos} runs past the end of the file")
        if hdr.get("op") == b"\x05":
            return hdr, b"", end
        return hdr, f.read(dlen), end

    def _chunk(self, f: BinaryIO, cpos: int) -> tuple[NDArray[np.uint8], int]:
        """The uncompressed data of the chunk at ``cpos`` and the file position after it."""
        hdr, _, end = self._record(f, cpos)
        if hdr.get("op") != b"\x05":
            raise CorruptLogError(self.path, f"no chunk record at byte {cpos}")
        usize = _u32(_need(hdr, "size", 4, self.path))
        comp = hdr.get("compression", b"none").decode(errors="replace")
        if comp not in ("none", "bz2", "lz4"):
            raise CorruptLogError(self.path, f"unknown chunk compression {comp!r}")
        f.seek(cpos)
        hlen = _u32(f.read(4))
        f.seek(cpos + 4 + hlen)
        dlen = _u32(f.read(4))
        check_claim(self.path, usize, dlen if comp != "none" else usize)
        raw = f.read(dlen)
        data = inflate(self.path, comp, raw, usize)
        return np.frombuffer(data, np.uint8), end

    def _chunk_indexes(self, f: BinaryIO, pos: int,
                       per: dict[int, int]) -> dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]]:
        """The index-data records after a chunk: connection → (message record offsets in the chunk, times in ns)."""
        out: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        entry = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("off", "<u4")])
        for _ in range(len(per)):
            hdr, data, pos = self._record(f, pos)
            if hdr.get("op") != b"\x04":
                raise CorruptLogError(self.path, "an index-data record is missing after a chunk")
            cid = _u32(_need(hdr, "conn", 4, self.path))
            count = _u32(_need(hdr, "count", 4, self.path))
            if len(data) != count * 12:
                raise CorruptLogError(self.path, "an index-data record has the wrong size")
            arr = np.frombuffer(data, entry)
            order = np.argsort(arr["off"], kind="stable")
            t = arr["sec"].astype(np.int64) * 1_000_000_000 + arr["nsec"].astype(np.int64)
            out[cid] = (arr["off"][order].astype(np.int64), t[order])
        return out

    def _messages(self, f: BinaryIO, cids: set[int]) -> Iterator[tuple[int, NDArray[np.uint8], NDArray[np.int64],
                                                                       NDArray[np.int64], NDArray[np.int64]]]:
        """Per chunk and wanted connection: (connection, chunk bytes, data starts, data lengths, times)."""
        for cpos, per in self.chunks:
            if not cids & set(per):
                continue
            ub, after = self._chunk(f, cpos)
            for cid, (offs, times) in self._chunk_indexes(f, after, per).items():
                if cid in cids and len(offs):
                    start, length = self._slices(ub, offs)
                    yield cid, ub, start, length, times

    def _slices(self, ub: NDArray[np.uint8], o: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Data starts and lengths of the message-data records at offsets ``o`` of chunk ``ub``."""
        n = ub.shape[0]
        if o.max() + 8 > n:
            raise CorruptLogError(self.path, "an index entry points past its chunk")
        win4 = np.lib.stride_tricks.sliding_window_view(ub, 4)
        hl = win4[o].copy().view("<u4")[:, 0].astype(np.int64)
        dpos = o + 4 + hl
        if bool(np.any(dpos + 4 > n)):
            raise CorruptLogError(self.path, "a message record runs past its chunk")
        length = win4[dpos].copy().view("<u4")[:, 0].astype(np.int64)
        start = dpos + 4
        if bool(np.any(start + length > n)):
            raise CorruptLogError(self.path, "a message record runs past its chunk")
        return start, length

    def first_message(self, topic: str) -> bytes | None:
        with self.path.open("rb") as f:
            for _cid, ub, start, length, _t in self._messages(f, set(self.topics[topic].channel_ids)):
                return ub[start[0]:start[0] + length[0]].tobytes()
        return None

    def read(self, wanted: dict[str, list[str]], force_fallback: bool = False) -> dict[str, TopicData]:
        decs = {t: self._decoder(t, paths, force_fallback) for t, paths in wanted.items()}
        times: dict[str, list[NDArray[np.int64]]] = {t: [] for t in wanted}
        cid_topic = {cid: t for t in wanted for cid in self.topics[t].channel_ids}
        try:
            with self.path.open("rb") as f:
                for cid, ub, start, length, t in self._messages(f, set(cid_topic)):
                    topic = cid_topic[cid]
                    _feed_slices(decs[topic], ub, start, length)
                    times[topic].append(t)
        except LayoutError as err:
            raise CorruptLogError(self.path, str(err)) from err
        except LogError:
            raise
        except Exception as err:  # rosbags SerdeError and friends from the per-message path
            raise CorruptLogError(self.path, f"a message does not decode ({type(err).__name__}: {err})") from err
        return _finish_all(self.path, decs, times)


class Sqlite3Source(RawSource):
    """One uncompressed rosbag2 ``.db3`` file (``db``) of the bag at ``path``, read with plain SQL."""

    format = "sqlite3"

    def __init__(self, path: Path, db: Path) -> None:
        super().__init__(path)
        self.db = db
        defs: list[tuple[str, str, str]] = []
        try:
            con = self._connect()
            try:
                tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if not {"topics", "messages"} <= tables:
                    raise CorruptLogError(path, "not a rosbag2 database (no topics/messages tables)")
                counts = dict(con.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
                for tid, name, msgtype, ser in con.execute("SELECT id, name, type, serialization_format FROM topics"):
                    if not (isinstance(tid, int) and isinstance(name, str) and isinstance(msgtype, str)):
                        raise CorruptLogError(path, f"the topics table has a broken row ({tid!r}, {name!r}, "
                                                    f"{msgtype!r})")
                    info = self.topics.setdefault(name, TopicInfo(name, msgtype, "cdr" if ser == "cdr" else str(ser)))
                    info.channel_ids.append(tid)
                    count = counts.get(tid, 0)
                    info.count += count if isinstance(count, int) else 0
                if "message_definitions" in tables:
                    for msgtype, enc, text in con.execute(
                            "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"):
                        if text and isinstance(text, str) and isinstance(msgtype, str):
                            defs.append((msgtype, "idl" if enc == "ros2idl" else "msg", text))
            finally:
                con.close()
        except sqlite3.DatabaseError as err:
            raise CorruptLogError(path, f"the sqlite3 database is damaged ({err})") from err
        have = {d[0] for d in defs}
        if defs and all(i.msgtype in have for i in self.topics.values()):
            self.typestore = _typestore_from_defs(defs, path)
        else:  # older bags store no definitions: standard ROS 2 types, plus whatever the file does define
            from rosbags.typesys import Stores, get_typestore

            self.typestore = get_typestore(Stores.ROS2_HUMBLE)
            if defs:
                extra = _typestore_from_defs(defs, path)
                self.typestore.register({k: v for k, v in extra.fielddefs.items()
                                         if k not in self.typestore.fielddefs})

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(f"file:{self.db}?mode=ro", uri=True)

    def _where(self, tids: list[int]) -> str:
        return f"WHERE topic_id IN ({','.join('?' * len(tids))}) ORDER BY id"

    def first_message(self, topic: str) -> bytes | None:
        ids = self.topics[topic].channel_ids
        try:
            con = self._connect()
            try:
                row = con.execute(f"SELECT data FROM messages {self._where(ids)} LIMIT 1", ids).fetchone()
            finally:
                con.close()
        except sqlite3.DatabaseError as err:
            raise CorruptLogError(self.path, f"the sqlite3 database is damaged ({err})") from err
        return None if row is None else bytes(row[0])

    def read(self, wanted: dict[str, list[str]], force_fallback: bool = False) -> dict[str, TopicData]:
        decs = {t: self._decoder(t, paths, force_fallback) for t, paths in wanted.items()}
        times: dict[str, list[NDArray[np.int64]]] = {t: [] for t in wanted}
        tid_topic = {tid: t for t in wanted for tid in self.topics[t].channel_ids}
        ids = sorted(tid_topic)
        try:
            con = self._connect()
            try:
                cur = con.execute(f"SELECT topic_id, timestamp, data FROM messages {self._where(ids)}", ids)
                while rows := cur.fetchmany(BATCH):
                    m = len(rows)
                    tid_a = np.fromiter((r[0] for r in rows), np.int64, m)
                    t_a = np.fromiter((r[1] for r in rows), np.int64, m)
                    blobs = [r[2] for r in rows]
                    length = np.fromiter(map(len, blobs), np.int64, m)
                    ub = np.frombuffer(b"".join(blobs), np.uint8)
                    starts = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
                    for tid in np.unique(tid_a).tolist():
                        sel = np.flatnonzero(tid_a == tid)
                        topic = tid_topic[tid]
                        _feed_slices(decs[topic], ub, starts[sel], length[sel])
                        times[topic].append(t_a[sel])
            finally:
                con.close()
        except sqlite3.DatabaseError as err:
            raise CorruptLogError(self.path, f"the sqlite3 database is damaged ({err})") from err
        except LayoutError as err:
            raise CorruptLogError(self.path, str(err)) from err
        except LogError:
            raise
        except Exception as err:
            raise CorruptLogError(self.path, f"a message does not decode ({type(err).__name__}: {err})") from err
        return _finish_all(self.path, decs, times)


def sqlite_uncompressed(path: Path) -> Path | None:
    """The single ``.db3`` of ``path`` (a ``.db3`` file or a rosbag2 directory) when it is stored uncompressed."""
    dbs = [path] if path.is_file() else sorted(path.glob("*.db3"))
    if len(dbs) != 1:
        return None
    text = ""
    if path.is_dir() and (path / "metadata.yaml").is_file():
        text = (path / "metadata.yaml").read_text(encoding="utf-8", errors="replace")
    else:
        try:
            con = sqlite3.connect(f"file:{dbs[0]}?mode=ro", uri=True)
            try:
                row = con.execute("SELECT metadata FROM metadata ORDER BY id DESC LIMIT 1").fetchone()
                text = str(row[0]) if row else ""
            finally:
                con.close()
        except sqlite3.DatabaseError:
            text = ""  # no metadata table (older bags): uncompressed; a damaged file is reported by the reader
    for line in text.splitlines():
        key, _, value = line.strip().partition(":")
        if key == "compression_mode" and value.strip().strip("'\"") not in ("", "none"):
            return None
    return dbs[0]


def open_sqlite(path: Path) -> RawSource:
    """Plain SQL for an uncompressed rosbag2 sqlite3 bag, rosbags' reader for a compressed one."""
    from .sources_rosbags import RosbagsSource

    db = sqlite_uncompressed(path)
    return Sqlite3Source(path, db) if db is not None else RosbagsSource(path, "rosbag2")
