"""Bounded reads of compressed chunks, shared by the MCAP and ROS 1 readers: a chunk's claimed uncompressed size is
checked against hard limits before anything is allocated (:func:`check_claim`), it decompresses to exactly that size
or is refused (:func:`inflate`), and the ``mcap`` library's record reads never ask for more than the file holds
(:class:`ClampedFile`): a corrupt length or a decompression bomb costs at most what the chunk claims."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

from .errors import CorruptLogError

MAX_CHUNK_BYTES = 1 << 30  # refuse chunks that claim more than 1 GiB uncompressed (decompression bombs)
# above BOMB_FLOOR_BYTES, a chunk may claim at most MAX_RATIO times its compressed size: real ROS data compresses by
# 2-50x, zeros by up to ~30 000x (zstd, bz2); lz4 cannot exceed ~255x, so an lz4 chunk is bounded by MAX_CHUNK_BYTES
MAX_RATIO = 1024
BOMB_FLOOR_BYTES = 64 << 20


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
