"""Mutation fuzzing of the log readers: seed files, seeded mutators, and a runner with a time and a memory bound.

* :mod:`.seeds` — small real files of every format the readers take, written by real writers, and bombs
  (:func:`build_seeds`);
* :mod:`.walkers` — where each format's length, size, offset and count fields are (:func:`fields_of`);
* :mod:`.mutators` — the mutators (:data:`MUTATORS`) and the cases they make of the seeds (:func:`cases`; case ``i`` of
  a run with seed ``s`` is a pure function of ``(s, i)``);
* :mod:`.runner` — what a case runs (:func:`exercise`) and the forked runner (:func:`run`), one child per case with a
  time and an address-space bound, and its report (:func:`markdown`).

Outcomes of a case:

``ok``       loaded (and every derived output was built)
``error``    raised one of our errors (:class:`palletrone_logs.errors.PalletroneError`)
``crash``    anything else: another exception, or the child died without answering
``hang``     killed at the time bound
``memory``   peak-RSS growth above ``mem_bound``, or a ``MemoryError`` anywhere in the exception chain

Used by ``tests/fuzz`` and ``benchmarks/fuzz_readers.py``; the names below are those of the four modules.
"""

from __future__ import annotations

from .mutators import MUTATORS, SUFFIXES, WEIGHTS, Case, Mutator, case_at, cases, put_field
from .runner import FRAME_CELLS, Outcome, Report, exercise, markdown, run, warm_up
from .seeds import LAB_BAGS, MIB, PX4_LOGS, ROOT, SEED_NAMES, build_seeds
from .walkers import Field, bag_fields, fields_of, mcap_fields, parquet_fields, sqlite_fields, uint_at, ulog_fields

__all__ = [
    "FRAME_CELLS", "LAB_BAGS", "MIB", "MUTATORS", "PX4_LOGS", "ROOT", "SEED_NAMES", "SUFFIXES", "WEIGHTS", "Case",
    "Field", "Mutator", "Outcome", "Report", "bag_fields", "build_seeds", "case_at", "cases", "exercise",
    "fields_of", "markdown", "mcap_fields", "parquet_fields", "put_field", "run", "sqlite_fields", "uint_at",
    "ulog_fields", "warm_up",
]
