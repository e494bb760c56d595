"""Raw message sources: what topics a file has, and their messages decoded into field columns.

* MCAP (bare ``.mcap`` or inside a rosbag2 directory): our own reader over the file's summary and chunk/message
  indexes; each chunk holding a wanted channel is decompressed once (with a CRC check, and bounded by its claimed size:
  see :func:`inflate`) and its messages are sliced out per channel with numpy, so a fixed-layout topic never passes
  through a per-message Python loop. Files without a usable index are scanned record by record with the ``mcap``
  library's stream reader instead (its chunks decompressed by :func:`inflate` too, its reads clamped to the file).
  Channels may be ROS 2 CDR, ROS 1, or JSON encoded.
* ROS 1 ``.bag`` and uncompressed rosbag2 sqlite3: our own readers in :mod:`palletrone_logs.sources_native`.
* Compressed or multi-file rosbag2 sqlite3 bags: rosbags' reader for raw bytes
  (:class:`~palletrone_logs.sources_rosbags.RosbagsSource`), batched into the same vectorized decoder.

Message definitions always come from the file itself (custom types included), registered in a fresh rosbags typestore.
What the sources share is :mod:`palletrone_logs.rawsource` (topics, columns, the base class) and
:mod:`palletrone_logs.chunks` (bounded decompression); their names are importable from here too.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
from numpy.typing import NDArray

from .chunks import BOMB_FLOOR_BYTES, MAX_CHUNK_BYTES, MAX_RATIO, ClampedFile, check_claim, inflate
from .errors import CorruptLogError, LogError, TruncatedLogError
from .rawsource import (
    BATCH,
    RawSource,
    TopicData,
    TopicInfo,
    _feed_slices,
    _finish_all,
    _JsonDecoder,
    _typestore_from_defs,
    _windows,
)
from .rosmsg import LayoutError, TopicDecoder
from .sources_rosbags import RosbagsSource

__all__ = [  # this module's McapSource, and what the sources share (importable from here as before)
    "BATCH", "BOMB_FLOOR_BYTES", "MAX_CHUNK_BYTES", "MAX_RATIO", "MCAP_MAGIC", "ClampedFile", "McapSource", "RawSource",
    "RosbagsSource", "TopicData", "TopicInfo", "check_claim", "inflate",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"


class McapSource(RawSource):
    """A bare MCAP file (ROS 2 CDR, ROS 1 or JSON channels)."""

    format = "mcap"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader

        self.size = path.stat().st_size
        self.channels: dict[int, tuple[str, str, str]] = {}  # id -> (topic, msgtype, encoding)
        self.summary: Any = None
        try:
            with path.open("rb") as f:
                magic = f.read(8)
                if magic != MCAP_MAGIC:
                    raise CorruptLogError(path, "not an MCAP file (bad magic)")
                f.seek(0)
                try:
                    self.summary = SeekingReader(cast(IO[bytes], ClampedFile(f, self.size)), validate_crcs=True,
                                                 record_size_limit=self.size).get_summary()
                except (McapError, struct.error, ValueError, EOFError, KeyError, IndexError, UnicodeDecodeError):
                    self.summary = None
        except OSError as err:
            raise LogError(path, f"cannot read: {err.strerror or err}") from err
        if self.summary is not None and self.summary.chunk_indexes:
            schemas = self.summary.schemas
            chans = self.summary.channels
            counts = dict(self.summary.statistics.channel_message_counts) if self.summary.statistics else {}
        else:
            self.summary = None
            schemas, chans, counts = self._scan_meta()
        self._setup(schemas, chans, counts)

    # -- metadata

    def _scan_meta(self) -> tuple[dict[int, Any], dict[int, Any], dict[int, int]]:
        schemas: dict[int, Any] = {}
        chans: dict[int, Any] = {}
        counts: dict[int, int] = defaultdict(int)
        for rec in self._stream_records():
            name = type(rec).__name__
            if name == "Schema":
                schemas[rec.id] = rec
            elif name == "Channel":
                chans[rec.id] = rec
            elif name == "Message":
                counts[rec.channel_id] += 1
        return schemas, chans, counts

    def _stream_records(self) -> Iterator[Any]:
        from mcap.exceptions import McapError
        from mcap.records import Chunk
        from mcap.stream_reader import StreamReader, breakup_chunk

        try:
            with self.path.open("rb") as f:
                reader = StreamReader(cast(IO[bytes], ClampedFile(f, self.size)), skip_magic=False, validate_crcs=True,
                                      emit_chunks=True, record_size_limit=min(self.size, MAX_CHUNK_BYTES))
                for rec in reader.records:
                    if not isinstance(rec, Chunk):
                        yield rec
                        continue
                    # decompress here, bounded by the chunk's claim (the library's own path is not bounded)
                    data = inflate(self.path, rec.compression, rec.data, rec.uncompressed_size)
                    if rec.uncompressed_crc and zlib.crc32(data) != rec.uncompressed_crc:
                        raise CorruptLogError(self.path, "chunk CRC mismatch (the data is damaged)")
                    plain = Chunk(compression="", data=data, message_end_time=rec.message_end_time,
                                  message_start_time=rec.message_start_time, uncompressed_crc=0,
                                  uncompressed_size=len(data))
                    yield from breakup_chunk(plain)
        except LogError:
            raise
        except (McapError, struct.error, EOFError) as err:
            raise TruncatedLogError(self.path, f"MCAP data ends or breaks inside a record ({err})") from err
        except (ValueError, KeyError, IndexError, UnicodeDecodeError, zlib.error, MemoryError) as err:
            raise CorruptLogError(self.path, f"broken MCAP record ({type(err).__name__}: {err})") from err
        except Exception as err:  # zstd/lz4 raise their own error types
            raise CorruptLogError(self.path, f"broken MCAP record ({type(err).__name__}: {err})") from err

    def _setup(self, schemas: dict[int, Any], chans: dict[int, Any], counts: dict[int, int]) -> None:
        defs: list[tuple[str, str, str]] = []
        for cid, ch in chans.items():
            schema = schemas.get(ch.schema_id)
            msgtype = schema.name if schema is not None else ""
            enc = ch.message_encoding
            if enc not in ("cdr", "ros1", "json"):
                continue  # protobuf, flatbuffer… are not ours to read
            if enc in ("cdr", "ros1") and schema is not None:
                text = schema.data.decode("utf-8", errors="replace")
                fmt = "idl" if schema.encoding == "ros2idl" else "msg"
                defs.append((msgtype, fmt, text))
            self.channels[cid] = (ch.topic, msgtype, enc)
            info = self.topics.setdefault(ch.topic, TopicInfo(ch.topic, msgtype, enc))
            info.channel_ids.append(cid)
            info.count += int(counts.get(cid, 0))
        if defs:
            self.typestore = _typestore_from_defs(defs, self.path)

    # -- messages

    def _chunks(
        self, cids: set[int],
    ) -> Iterator[tuple[NDArray[np.uint8], dict[int, NDArray[np.uint64]], dict[int, NDArray[np.int64]]]]:
        """Yield (uncompressed chunk bytes, channel → message record offsets, channel → log times) per chunk that
        holds messages of channels ``cids`` (other chunks are not read)."""
        assert self.summary is not None
        index_dtype = np.dtype([("t", "<u8"), ("off", "<u8")])
        with self.path.open("rb") as f:
            for ci in sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                if not cids & set(ci.message_index_offsets):
                    continue
                check_claim(self.path, ci.uncompressed_size, ci.compressed_size)
                if ci.chunk_start_offset + ci.chunk_length > self.size:
                    raise TruncatedLogError(self.path, "a chunk runs past the end of the file")
                f.seek(ci.chunk_start_offset)
                head = f.read(9)
                if len(head) < 9 or head[0] != 0x06:
                    raise CorruptLogError(self.path, f"no chunk record at offset {ci.chunk_start_offset}")
                blen = struct.unpack_from("<Q", head, 1)[0]
                if ci.chunk_start_offset + 9 + blen > self.size:
                    raise TruncatedLogError(self.path, "a chunk record runs past the end of the file")
                body = f.read(blen)
                data = self._decompress_chunk(body)
                ub = np.frombuffer(data, np.uint8)
                offsets: dict[int, NDArray[np.uint64]] = {}
                times: dict[int, NDArray[np.int64]] = {}
                for cid, mio in ci.message_index_offsets.items():
                    if cid not in self.channels or cid not in cids:
                        continue
                    f.seek(mio)
                    mh = f.read(15)
                    if len(mh) < 15 or mh[0] != 0x07:
                        raise CorruptLogError(self.path, f"no message index at offset {mio}")
                    nbytes = struct.unpack_from("<I", mh, 11)[0]
                    if mio + 15 + nbytes > self.size or nbytes % 16:
                        raise CorruptLogError(self.path, f"the message index at offset {mio} has a broken length")
                    arr = np.frombuffer(f.read(nbytes), index_dtype)
                    if arr.shape[0] * 16 != nbytes:
                        raise TruncatedLogError(self.path, "a message index runs past the end of the file")
                    order = np.argsort(arr["off"], kind="stable")
                    offsets[cid] = arr["off"][order]
                    times[cid] = arr["t"][order].astype(np.int64)
                yield ub, offsets, times

    def _decompress_chunk(self, body: bytes) -> bytes:
        try:
            _start, _end, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
            comp = body[32:32 + clen].decode()
            pos = 32 + clen
            rlen = struct.unpack_from("<Q", body, pos)[0]
            records = body[pos + 8:pos + 8 + rlen]
        except (struct.error, UnicodeDecodeError) as err:
            raise TruncatedLogError(self.path, f"chunk header is broken ({err})") from err
        if len(records) != rlen:
            raise TruncatedLogError(self.path, "chunk data ends early")
        if comp not in ("", "zstd", "lz4"):
            raise CorruptLogError(self.path, f"unknown chunk compression {comp!r}")
        data = inflate(self.path, comp, records, usize)
        if crc and zlib.crc32(data) != crc:
            raise CorruptLogError(self.path, "chunk CRC mismatch (the data is damaged)")
        return data

    def first_message(self, topic: str) -> bytes | None:
        ids = set(self.topics[topic].channel_ids)
        if self.summary is not None:
            for ub, offsets, _times in self._chunks(ids):
                for cid in ids:
                    if cid in offsets and len(offsets[cid]):
                        return self._slice(ub, offsets[cid][:1])[0]
            return None
        for rec in self._stream_records():
            if type(rec).__name__ == "Message" and rec.channel_id in ids:
                return bytes(rec.data)
        return None

    def _slice(self, ub: NDArray[np.uint8], offs: NDArray[np.uint64]) -> list[bytes]:
        out = []
        for o in offs.tolist():
            if o + 31 > ub.shape[0] or ub[o] != 0x05:
                raise CorruptLogError(self.path, f"message index points at no message (offset {o})")
            n = int(ub[o + 1:o + 9].view("<u8")[0]) - 22
            if n < 0 or o + 31 + n > ub.shape[0]:
                raise CorruptLogError(self.path, "message record runs past its chunk")
            out.append(ub[o + 31:o + 31 + n].tobytes())
        return out

    def read(self, wanted: dict[str, list[str]], force_fallback: bool = False) -> dict[str, TopicData]:
        decs = {t: self._decoder(t, paths, force_fallback) for t, paths in wanted.items()}
        times: dict[str, list[NDArray[np.int64]]] = {t: [] for t in wanted}
        cid_topic = {cid: t for t in wanted for cid in self.topics[t].channel_ids}
        try:
            if self.summary is not None:
                for ub, offsets, ctimes in self._chunks(set(cid_topic)):
                    for cid, offs in offsets.items():
                        topic = cid_topic.get(cid)
                        if topic is None or len(offs) == 0:
                            continue
                        self._feed_chunk(decs[topic], ub, offs)
                        times[topic].append(ctimes[cid])
            else:
                pending: dict[str, list[bytes]] = defaultdict(list)
                ptimes: dict[str, list[int]] = defaultdict(list)
                for rec in self._stream_records():
                    if type(rec).__name__ != "Message":
                        continue
                    topic = cid_topic.get(rec.channel_id)
                    if topic is None:
                        continue
                    pending[topic].append(bytes(rec.data))
                    ptimes[topic].append(rec.log_time)
                    if len(pending[topic]) >= BATCH:
                        decs[topic].add_raw(pending.pop(topic))
                        times[topic].append(np.array(ptimes.pop(topic), np.int64))
                for topic, raws in pending.items():
                    decs[topic].add_raw(raws)
                    times[topic].append(np.array(ptimes[topic], np.int64))
        except LayoutError as err:
            raise CorruptLogError(self.path, str(err)) from err
        except LogError:
            raise
        except Exception as err:  # rosbags SerdeError and friends from the fallback path
            raise CorruptLogError(self.path, f"a message does not decode ({type(err).__name__}: {err})") from err
        return _finish_all(self.path, decs, times)

    def _feed_chunk(self, dec: TopicDecoder | _JsonDecoder, ub: NDArray[np.uint8], offs: NDArray[np.uint64]) -> None:
        o = offs.astype(np.int64)
        if o.max() + 31 > ub.shape[0]:
            raise CorruptLogError(self.path, "message index points past its chunk")
        lens = _windows(ub, 8)[o + 1].view("<u8")[:, 0].astype(np.int64) - 22
        if bool(np.any(ub[o] != 0x05)) or bool(np.any(lens < 0)) or bool(np.any(o + 31 + lens > ub.shape[0])):
            raise CorruptLogError(self.path, "message index points at no message, or a message runs past its chunk")
        _feed_slices(dec, ub, o + 31, lens)
