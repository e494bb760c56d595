"""The mutators (:data:`MUTATORS`): each takes a seed's bytes and a ``random.Random`` and returns new bytes and a
suffix — truncation at a random offset, bit/byte flips, zeroed runs, absurd values written into the fields a walker
found (:mod:`.walkers`), chunk size claims changed (huge, zero, off by one: decompression bombs and lies), spliced
blocks, a wrong suffix, tiny prefixes (empty files, a bare magic), garbage (random bytes, with or without a magic in
front) and bad CSV cells — and the cases they make (:func:`cases`): case ``i`` of a run with seed ``s`` is a pure
function of ``(s, i)``."""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from .walkers import Field, fields_of, uint_at

SUFFIXES = (".mcap", ".bag", ".db3", ".csv", ".parquet", ".txt", ".json", ".ulg", "")


Mutator = Callable[[bytes, random.Random, str], tuple[bytes, str, str]]


def _absurd(rng: random.Random, width: int, orig: int, size: int) -> int:
    top = (1 << (8 * width)) - 1
    vals = [0, 1, orig + 1, orig - 1, orig * 16, size, size + 1, top, top >> 1, (top >> 1) + 1]
    if width == 8:
        vals += [1 << 32, 1 << 40, 1 << 62, (1 << 30) + 1, (1 << 30) - 1]
    return rng.choice(vals) & top


def put_field(data: bytearray, fld: Field, value: int) -> None:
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
    v = _absurd(rng, fld.width, uint_at(data, fld.offset, fld.width, fld.endian), len(data))
    put_field(out, fld, v)
    return bytes(out), suffix, f"{fld.kind} field @{fld.offset} ({fld.width}{fld.endian}) := {v}"


def m_bomb_claim(data: bytes, rng: random.Random, suffix: str) -> tuple[bytes, str, str]:
    """Change what the chunks claim as their uncompressed size (all claims alike, or one)."""
    flds = [f for f in fields_of(data) if f.kind == "usize"]
    if not flds:
        return m_absurd_length(data, rng, suffix)
    chosen = flds if rng.random() < 0.6 else [rng.choice(flds)]
    out = bytearray(data)
    w = chosen[0].width
    orig = uint_at(data, chosen[0].offset, w)
    top = (1 << (8 * w)) - 1
    v = rng.choice([1 << 40, 1 << 62, top, top >> 1, (1 << 30) + 1, (1 << 30) - 1, (64 << 20) + 1, 0, 1,
                    orig // 2, orig - 1, orig + 1, orig * 1000]) & top
    for f in chosen:
        put_field(out, f, v)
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
