"""Giving freed memory back to the system between the big stages of a command (loading a log, an analysis).

A stage that builds many mid-sized arrays (a log's per-chunk decoded parts, an analysis's temporaries) and frees
them leaves that memory in the C heap: glibc keeps freed blocks below its (dynamic, up to 32 MB) mmap threshold for
reuse, and only the top of the heap is returned by ``free``. The next stage's large arrays are mapped afresh beside
it, so the process's resident size grows by what the last stage left, not by what is live: on a 10-minute 1 kHz
flight that is ~0.3 GB after loading alone. :func:`release_free_memory` returns every free page of the heap
(``malloc_trim(0)``, which also releases free pages inside the heap); it changes no value and costs a few
milliseconds. On a C library without ``malloc_trim`` (musl, macOS, Windows) it does nothing.
"""

from __future__ import annotations

import ctypes
import gc
from collections.abc import Callable

__all__ = ["release_free_memory"]


def _malloc_trim() -> Callable[[int], int] | None:
    try:  # the C library the interpreter runs on (no search for it: that would start ldconfig)
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


_TRIM = _malloc_trim()


def release_free_memory(collect: bool = False) -> None:
    """Return the C heap's free pages to the system (``collect``: run the garbage collector first, for memory held
    only by reference cycles). Nothing is moved or changed; on a C library without ``malloc_trim`` it does nothing."""
    if collect:
        gc.collect()
    if _TRIM is not None:
        _TRIM(0)
