"""Raw message sources: what topics a file has, and their messages decoded into field columns.

* MCAP (bare ``.mcap`` or inside a rosbag2 directory): our own reader over the file's summary and chunk/message
  indexes; each chunk holding a wanted channel is decompressed once (with a CRC check, and bounded by its claimed size:
  see :func:`inflate`) and its messages are sliced out per channel with numpy, so a fixed-layout topic never passes
  through a per-message Python loop. Files without a usable index are scanned record by record with the ``mcap``
  library's stream reader instead (its chunks decompressed by :func:`inflate` too, its reads clamped to the file).
  Channels may be ROS 2 CDR, ROS 1, or JSON encoded.
* ROS 1 ``.bag`` and uncompressed rosbag2 sqlite3: our own readers in :mod:`palletrone_logs.sources_native`.
* Compressed or multi-file rosbag2 sqlite3 bags: rosbags' reader for raw bytes (:class:`RosbagsSource`), batched into
  the same vectorized decoder.

Message definitions always come from the file itself (custom types included), registered in a fresh rosbags typestore.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

import numpy as np
from numpy.typing import NDArray

from .errors import CorruptLogError, LogError, TruncatedLogError, UnknownMessageTypeError
from .rosmsg import Encoding, LayoutError, Leaf, TopicDecoder

MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30  # refuse chunks that claim more than 1 GiB uncompressed (decompression bombs)
# above BOMB_FLOOR_BYTES, a chunk may claim at most MAX_RATIO times its compressed size: real ROS data compresses by
# 2-50x, zeros by up to ~30 000x (zstd, bz2); lz4 cannot exceed ~255x, so an lz4 chunk is bounded by MAX_CHUNK_BYTES
MAX_RATIO = 1024
BOMB_FLOOR_BYTES = 64 << 20
BATCH = 1 << 16


class ClampedFile:
    """A read-only binary file whose ``read(n)`` never asks for more than what is left of the file.

    The ``mcap`` library reads a record's fields with ``read(length)`` using lengths taken from the file; a plain
    buffered file allocates ``length`` bytes first, so one corrupt length of 4 GiB costs 4 GiB of address space."""

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self._size = size

    def read(self, n: int = -1) -> bytes:
        left = max(0, self._size - self._f.tell())
        return self._f.read(left if n is None or n < 0 else min(n, left))

    def seek(self, offset: int, whence: int = 0) -> int:
        base = (0, self._f.tell(), self._size)[whence]
        target = base + offset
        if target < 0:
            raise ValueError(f"seek to {target}, before the start of the file")
        return self._f.seek(min(target, self._size))

    def tell(self) -> int:
        return self._f.tell()

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True


def check_claim(path: Path, usize: int, csize: int) -> None:
    """Refuse a chunk whose claimed uncompressed size ``usize`` is over the limit or implausible for ``csize``."""
    if usize > MAX_CHUNK_BYTES:
        raise CorruptLogError(path, f"chunk claims {usize} bytes uncompressed (limit {MAX_CHUNK_BYTES})")
    if usize > BOMB_FLOOR_BYTES and usize > MAX_RATIO * csize:
        raise CorruptLogError(path, f"chunk claims {usize} bytes uncompressed from {csize} compressed, a ratio "
                                    f"over {MAX_RATIO} (a decompression bomb?)")


def inflate(path: Path, compression: str, data: bytes, usize: int) -> bytes:
    """Decompress one chunk (``zstd``, ``lz4``, ``bz2`` or none) to exactly its claimed ``usize`` bytes.

    The claim is checked first (:func:`check_claim`) and the decompressors never produce more than ``usize + 1``
    bytes, so a chunk that lies about its size costs at most what it claims."""
    if compression in ("", "none"):
        out = data
    else:
        check_claim(path, usize, len(data))
        try:
            if compression == "zstd":
                import zstandard

                # one-shot decompression allocates the frame's own content size when its header has one: it must
                # be the claim; without one, the output buffer is the claim (+1 to notice a longer output)
                fcs = zstandard.frame_content_size(data)
                if fcs not in (-1, usize):
                    raise CorruptLogError(path, f"chunk claims {usize} bytes uncompressed, its zstd frame {fcs}")
                out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize + 1)
            elif compression == "lz4":
                import lz4.frame

                out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=usize + 1)
            elif compression == "bz2":
                import bz2

                out = bz2.BZ2Decompressor().decompress(data, max_length=usize + 1)
            else:
                raise CorruptLogError(path, f"unknown chunk compression {compression!r}")
        except CorruptLogError:
            raise
        except Exception as err:  # zstd, lz4 and bz2 raise their own types
            raise CorruptLogError(path, f"chunk does not decompress ({type(err).__name__}: {err})") from err
    if len(out) > usize:
        raise CorruptLogError(path, f"chunk decompresses to more than the {usize} bytes its header claims")
    if len(out) != usize:
        raise CorruptLogError(path, f"chunk decompressed to {len(out)} bytes, header says {usize}")
    return out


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


# ---------------------------------------------------------------------------------------------------------------------
# MCAP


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


# ---------------------------------------------------------------------------------------------------------------------
# rosbags-backed: compressed or multi-file rosbag2 sqlite3 (and ROS 1, as the tests' independent reference)


class RosbagsSource(RawSource):
    """ROS 1 ``.bag``, rosbag2 ``.db3`` or a rosbag2 directory, through rosbags' readers."""

    def __init__(self, path: Path, kind: str) -> None:
        super().__init__(path)
        self.kind = kind
        self.format = kind
        self._reader_cls: Any
        if kind == "rosbag1":
            from rosbags.rosbag1 import Reader as Reader1

            self._reader_cls = Reader1
            self.encoding = "ros1"
        else:
            from rosbags.rosbag2 import Reader as Reader2

            self._reader_cls = Reader2
            self.encoding = "cdr"
        with self._open() as reader:
            defs = []
            for c in reader.connections:
                fmt = getattr(c.msgdef, "format", None)
                fmtname = getattr(fmt, "name", "MSG")
                if fmtname == "NONE" or not c.msgdef.data:
                    continue
                defs.append((c.msgtype, "idl" if fmtname == "IDL" else "msg", c.msgdef.data))
                info = self.topics.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, self.encoding))
                info.count += int(c.msgcount)
            missing = [c for c in reader.connections if c.topic not in self.topics]
            if missing and not defs:
                self.typestore = self._default_store()
            elif defs:
                self.typestore = _typestore_from_defs(defs, path)
            for c in missing:
                info = self.topics.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, self.encoding))
                info.count += int(c.msgcount)

    def _default_store(self) -> Any:
        from rosbags.typesys import Stores, get_typestore

        return get_typestore(Stores.ROS2_HUMBLE if self.encoding == "cdr" else Stores.ROS1_NOETIC)

    def _open(self) -> Any:
        from contextlib import contextmanager

        @contextmanager
        def ctx() -> Iterator[Any]:
            try:
                reader = self._reader_cls(self.path)
                reader.open()
            except FileNotFoundError as err:
                raise CorruptLogError(self.path, f"incomplete bag ({err})") from err
            except Exception as err:
                raise _bag_error(self.path, err) from err
            try:
                yield reader
            finally:
                reader.close()

        return ctx()

    def first_message(self, topic: str) -> bytes | None:
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            try:
                for _c, _t, raw in reader.messages(connections=conns):
                    return bytes(raw)
            except LogError:
                raise
            except Exception as err:
                raise _bag_error(self.path, err) from err
        return None

    def read(self, wanted: dict[str, list[str]], force_fallback: bool = False) -> dict[str, TopicData]:
        decs = {t: self._decoder(t, paths, force_fallback) for t, paths in wanted.items()}
        times: dict[str, list[NDArray[np.int64]]] = {t: [] for t in wanted}
        pending: dict[str, list[bytes]] = defaultdict(list)
        ptimes: dict[str, list[int]] = defaultdict(list)
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic in wanted]
            try:
                for c, t, raw in reader.messages(connections=conns):
                    lst = pending[c.topic]
                    lst.append(raw)
                    ptimes[c.topic].append(t)
                    if len(lst) >= BATCH:
                        decs[c.topic].add_raw(pending.pop(c.topic))
                        times[c.topic].append(np.array(ptimes.pop(c.topic), np.int64))
                for topic, raws in pending.items():
                    decs[topic].add_raw(raws)
                    times[topic].append(np.array(ptimes[topic], np.int64))
            except LayoutError as err:
                raise CorruptLogError(self.path, str(err)) from err
            except LogError:
                raise
            except Exception as err:
                raise _bag_error(self.path, err) from err
        return _finish_all(self.path, decs, times)


def _bag_error(path: Path, err: Exception) -> LogError:
    text = str(err) or type(err).__name__
    low = text.lower()
    if any(k in low for k in ("truncat", "unexpected end", "eof", "short read", "could not read")):
        return TruncatedLogError(path, f"the file ends early ({text})")
    return CorruptLogError(path, f"cannot read the bag ({text})")
