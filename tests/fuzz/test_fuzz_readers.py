"""A short seeded mutation-fuzzing run over every reader (the long run is ``benchmarks/fuzz_readers.py``).

Every case must load or raise one of our errors, within the time bound and the memory bound: no crash, no hang, no
runaway allocation. The harness itself is checked to catch each of those (so the zeros below can fail).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from palletrone_logs import CorruptLogError
from palletrone_logs.sources import BOMB_FLOOR_BYTES, MAX_CHUNK_BYTES, MAX_RATIO

from . import harness as h

BOMB_MIB = 80  # above the 64 MiB floor under which a chunk's compression ratio is not questioned
CASES = 500
SEED = 20240607


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    s = h.build_seeds(tmp_path_factory.mktemp("seeds"), bomb_mib=BOMB_MIB)
    h.warm_up(s.values())
    return s


def test_seeds_load(seeds: dict[str, Path]) -> None:
    """Unmutated, every seed loads, except the bombs: zstd and bz2 are refused before inflating (their ratio), the
    lz4 ones inflate to what they truthfully claim and then fail to decode (64 KiB of zeros is not an Imu)."""
    rep = h.run([h.Case(i, n, "none", "", p.read_bytes(), p.suffix) for i, (n, p) in enumerate(sorted(seeds.items()))],
                seeds["ros2.mcap"].parent / "work")
    by = {o.seed: o for o in rep.outcomes}
    # what 64 KiB of zeros decodes as, in each lz4 bomb: not a refusal of the chunk, a message that is no message
    not_a_message = {"bomb-lz4.bag": "topic /data_log: message is 65536 bytes but its fields end at 12",
                     "bomb-lz4.mcap": "topic /palletrone/imu: big-endian CDR is not supported"}
    for name, o in by.items():
        if name.startswith("bomb-"):
            assert o.status == "error" and o.error == "CorruptLogError", (name, o)
            if "lz4" not in name:
                assert "a decompression bomb?" in o.message and o.rss_growth < 32 * h.MIB, (name, o)
            else:
                assert not_a_message[name] in o.message, (name, o)
        else:
            assert o.status == "ok", (name, o)
    assert {"ros2.mcap", "ros2-noindex.mcap", "json.mcap", "ros2.db3", "ros1-bz2.bag", "lab-93.bag",
            "long.parquet"} <= set(by)


@pytest.mark.parametrize("seed_name", ["bomb-zstd.mcap", "bomb-lz4.mcap", "bomb-bz2.bag", "bomb-lz4.bag"])
def test_bomb_claims(seeds: dict[str, Path], seed_name: str) -> None:
    """A bomb whose chunks claim a huge size is refused by the claim; one that claims a small size is cut off at
    the claim: either way the memory stays far below the bomb's real size."""
    data = seeds[seed_name].read_bytes()
    usize = [f for f in h.fields_of(data) if f.kind == "usize"]
    assert usize
    cases = []
    for i, claim in enumerate((1 << 40, (1 << 30) + 1, 0xFFFFFFFF, 4096, 0)):
        out = bytearray(data)
        for f in usize:
            h.put_field(out, f, claim & ((1 << (8 * f.width)) - 1))
        cases.append(h.Case(i, seed_name, "bomb_claim", str(claim), bytes(out), Path(seed_name).suffix))
    rep = h.run(cases, seeds[seed_name].parent / "work")
    assert [o.detail for o in rep.outcomes] == [c.detail for c in cases]
    (width,) = {f.width for f in usize}
    for o in rep.outcomes:
        assert o.status == "error" and o.error == "CorruptLogError" and o.rss_growth < BOMB_MIB * h.MIB // 2, o
        claim = int(o.detail) & ((1 << (8 * width)) - 1)  # the claim as it stands in the field
        if claim > MAX_CHUNK_BYTES:  # refused by the claim, before inflating
            assert f"chunk claims {claim} bytes uncompressed (limit {MAX_CHUNK_BYTES})" in o.message, o
        elif seed_name.startswith("bomb-zstd"):  # a zstd frame states its own size: the lie is refused up front
            assert f"chunk claims {claim} bytes uncompressed, its zstd frame" in o.message, o
        else:  # lz4 and bz2 state none: inflating stops at the claim
            assert f"chunk decompresses to more than the {claim} bytes its header claims" in o.message, o


def test_claim_limits() -> None:
    """The bomb rule itself: above the floor, a claim over MAX_RATIO x the compressed size is refused."""
    from palletrone_logs.sources import check_claim

    check_claim(Path("x"), BOMB_FLOOR_BYTES, 1)  # small chunks: any ratio
    check_claim(Path("x"), BOMB_FLOOR_BYTES + 1, (BOMB_FLOOR_BYTES + 1) // MAX_RATIO + 1)
    with pytest.raises(CorruptLogError, match="decompression bomb"):
        check_claim(Path("x"), BOMB_FLOOR_BYTES + 1, (BOMB_FLOOR_BYTES + 1) // MAX_RATIO - 1)
    with pytest.raises(CorruptLogError, match="limit"):
        check_claim(Path("x"), (1 << 30) + 1, 1 << 30)


def test_short_fuzz_run(seeds: dict[str, Path]) -> None:
    """≥ 500 seeded cases over every seed but the two lz4 bombs (each of those inflates 80 MiB by design; they are
    in the long run): 0 crashes, 0 hangs, 0 over the memory bound."""
    pool = {n: p.read_bytes() for n, p in seeds.items() if n not in ("bomb-lz4.mcap", "bomb-lz4.bag")}
    t0 = time.perf_counter()
    rep = h.run(h.cases(pool, CASES, SEED), seeds["ros2.mcap"].parent / "work", workers=2, timeout_s=30.0,
                mem_bound=256 * h.MIB)
    f = rep.figures()
    print(h.markdown(rep), f"\n{time.perf_counter() - t0:.1f} s", dict(rep.error_classes()))
    assert f["cases"] == CASES
    assert (f["crashes"], f["hangs"], f["memory"]) == (0, 0, 0), rep.describe_failures()
    # the run did exercise both outcomes and every mutator
    assert f["ok"] > 20 and f["our_errors"] > 200
    assert {o.mutator for o in rep.outcomes} == {"none", *h.MUTATORS}


def test_ulog_fuzz_run(seeds: dict[str, Path]) -> None:
    """ULog (issue 18) on its own: 200 seeded cases over our writer's ULog and a real PX4 one with appended data
    (truncations, flips, absurd message sizes, ids and appended offsets…), and the lab's MATLAB-style CSV: pyulog
    reads what it can, and the rest is our error naming the file — 0 crashes, 0 hangs, 0 over the memory bound."""
    pool = {n: seeds[n].read_bytes() for n in ("ulog.ulg", "px4-appended.ulg", "lab-matlab.csv")}
    assert h.ulog_fields(pool["ulog.ulg"]) and h.ulog_fields(pool["px4-appended.ulg"])
    rep = h.run(h.cases(pool, 200, SEED + 18), seeds["ros2.mcap"].parent / "work-ulog", workers=2, timeout_s=30.0,
                mem_bound=256 * h.MIB)
    f = rep.figures()
    print(h.markdown(rep), dict(rep.error_classes()))
    assert f["cases"] == 200
    assert (f["crashes"], f["hangs"], f["memory"]) == (0, 0, 0), rep.describe_failures()
    assert f["ok"] > 20 and f["our_errors"] > 20
    assert {o.error for o in rep.outcomes if o.status == "error"} <= {"CorruptLogError", "UnknownFormatError",
                                                                       "MappingError", "SchemaError",
                                                                       "TruncatedLogError"}


def _raises(path: Path) -> str:
    raise TypeError("boom")


def _sleeps(path: Path) -> str:
    time.sleep(60)
    return ""


def _allocates(path: Path) -> str:
    blob = b"\x01" * (300 * h.MIB)  # written: counts in RSS
    return str(len(blob))


def _exits(path: Path) -> str:
    import os

    os._exit(3)


def test_harness_catches_each_failure(tmp_path: Path) -> None:
    """The runner reports a foreign exception as a crash, a dying child as a crash, a sleeper as a hang, and an
    allocation above the bound as memory, while our own errors are errors."""
    case = h.Case(0, "x", "none", "", b"", ".bin")
    expect = {_raises: "crash", _exits: "crash", _sleeps: "hang", _allocates: "memory"}
    for op, status in expect.items():
        rep = h.run([case], tmp_path, timeout_s=2.0, mem_bound=200 * h.MIB, op=op)
        assert rep.outcomes[0].status == status, (op.__name__, rep.outcomes[0])
    rep = h.run([h.Case(0, "x", "none", "", b"", ".mcap")], tmp_path)
    assert rep.outcomes[0].status == "error" and rep.outcomes[0].error == "CorruptLogError"
    assert list(tmp_path.iterdir()) == []  # case files are removed


# ---------------------------------------------------------------------------------------------------------------------
# one regression test per crash class the fuzzer found (each failed before its fix)


def _peak_alloc(fn: object) -> tuple[BaseException | None, int]:
    import tracemalloc

    tracemalloc.start()
    err: BaseException | None = None
    try:
        fn()  # type: ignore[operator]
    except BaseException as e:  # the caller checks which
        err = e
    _cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return err, peak


def test_absurd_mcap_lengths_cost_no_memory(seeds: dict[str, Path], tmp_path: Path) -> None:
    """A 4 GiB record or string length in a small MCAP (with and without a summary) used to make the mcap library
    (and our chunk reader) allocate that much before reading; now the reads are clamped to the file."""
    from palletrone_logs import FlightLog, LogError, load

    clean = {name: load(seeds[name]) for name in ("ros2-noindex.mcap", "json.mcap", "ros2.mcap")}
    for name in clean:
        data = seeds[name].read_bytes()
        flds = [f for f in h.mcap_fields(data) if f.kind == "length"]
        for k, fld in enumerate(flds[:: max(1, len(flds) // 12)]):
            out = bytearray(data)
            h.put_field(out, fld, (1 << (8 * fld.width)) - 1)
            f = tmp_path / f"{k}-{name}"
            f.write_bytes(bytes(out))
            got: list[FlightLog] = []
            err, peak = _peak_alloc(lambda f=f, got=got: got.append(load(f)))
            assert peak < 64 * h.MIB, (name, fld, peak)
            if err is not None:
                assert isinstance(err, LogError) and str(f) in str(err), (name, fld, repr(err))
                continue
            # it loaded: the absurd length lay in a record the reader did not need (the header, or a summary record
            # while the data section is read as it is), so the log is the unmodified file's, sample for sample
            (log,) = got
            assert list(log) == list(clean[name]) and all(log[n].equals(clean[name][n]) for n in log), (name, fld)


def test_sqlite_null_in_topics_table(seeds: dict[str, Path], tmp_path: Path) -> None:
    """A NULL topic id (a damaged table without its constraints) used to escape as TypeError from ``int(None)``."""
    import shutil
    import sqlite3

    from palletrone_logs import load

    f = tmp_path / "null.db3"
    shutil.copyfile(seeds["ros2.db3"], f)
    con = sqlite3.connect(f)
    con.executescript("ALTER TABLE topics RENAME TO t_old; CREATE TABLE topics AS SELECT * FROM t_old; "
                      "DROP TABLE t_old; UPDATE topics SET id = NULL WHERE id = 1;")
    con.commit()
    con.close()
    with pytest.raises(CorruptLogError, match="topics table has a broken row"):
        load(f)


def test_to_frame_refuses_a_grid_that_would_not_fit(seeds: dict[str, Path]) -> None:
    """One stamp decades away (a flipped bit) used to make ``to_frame`` ask numpy for hundreds of GiB."""
    import numpy as np

    from palletrone_logs import SchemaError, Stream, load

    log = load(seeds["ros2.mcap"])
    imu = log["imu"]
    t = np.array(imu.t_ns)
    t[-1] += 40 * 365 * 86400 * 10**9
    bad = log.with_streams([Stream("imu", t, imu.data, imu.channels, imu.provenance)])
    err, peak = _peak_alloc(lambda: bad.to_frame(20.0))
    assert isinstance(err, SchemaError) and "clock jump" in str(err), err
    assert peak < 16 * h.MIB
    assert len(bad.to_frame(20.0, ["pose"])) > 0  # the other streams still resample
