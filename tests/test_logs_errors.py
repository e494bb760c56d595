"""Broken input: every case raises one of our errors, naming the file; the CLI prints one line, no traceback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import (
    CorruptLogError,
    FlightLog,
    LogError,
    LogNotFoundError,
    MappingError,
    UnknownFormatError,
    UnknownMessageTypeError,
    load,
)
from palletrone_logs.cli import main
from palletrone_logs.quality import quality_report
from palletrone_logs.writers import write
from tests.conftest import synthetic_flight

FORMATS = ("mcap", "db3", "bag", "csv", "parquet")
ROS_FORMATS = ("mcap", "db3", "bag")


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("good")
    log = synthetic_flight(seconds=1.0)
    return {fmt: write(log, d / f"f.{fmt}") for fmt in FORMATS}


@pytest.fixture(scope="module")
def clean(written: dict[str, Path]) -> dict[str, FlightLog]:
    """Each written file loaded undamaged: the reference a damaged copy is compared with (it equals the flight)."""
    src = synthetic_flight(seconds=1.0)
    out = {fmt: load(f) for fmt, f in written.items()}
    for fmt, log in out.items():
        assert list(log) == list(src) and all(log[n].equals(src[n]) for n in src), fmt
    return out


def _warns_about_its_own_damage(log: FlightLog) -> None:
    """Every backwards or repeated stamp and every NaN/inf value of ``log`` (whose undamaged file has none) is named,
    with its count, in the quality report (the report ``info``/``validate`` print and the analyses' gate reads)."""
    rep = quality_report(log)
    for name, s in log.items():
        dt = np.diff(np.asarray(s.t_ns))
        d = np.asarray(s.data)
        for count, what in ((int(np.sum(dt < 0)), "non-monotonic stamps"), (int(np.sum(dt == 0)), "duplicate stamps"),
                            (int(np.isnan(d).sum()), "NaN values"), (int(np.isinf(d).sum()), "infinite values")):
            if count:
                assert f"{count} {what}" in rep.streams[name].warnings, (name, rep.streams[name].warnings)


# A cut ROS or parquet file is always detectable (the MCAP footer and summary, the bag's index at its end, the sqlite
# header's page count, the parquet footer), so it must be refused; a CSV has no trailer, so a cut one may load the rows
# it still has.
TRUNCATED_SILENTLY = {("db3", 0.999)}  # product bug: the last message of every topic is lost without a word


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("frac", [0.02, 0.3, 0.77, 0.999])
def test_truncated(tmp_path: Path, written: dict[str, Path], clean: dict[str, FlightLog], fmt: str, frac: float,
                   request: pytest.FixtureRequest) -> None:
    if (fmt, frac) in TRUNCATED_SILENTLY:
        request.applymarker(pytest.mark.xfail(strict=True, reason="product bug: a .db3 cut inside its last page "
                                                                  "loads without the messages stored there"))
    data = written[fmt].read_bytes()
    f = tmp_path / f"cut.{fmt}"
    f.write_bytes(data[: int(len(data) * frac)])
    if fmt != "csv":
        with pytest.raises(CorruptLogError) as err:  # TruncatedLogError is one
            load(f)
        assert str(f) in str(err.value)
        return
    try:
        log = load(f)
    except LogError as err:  # refusing the cut file is fine too (e.g. a cut inside a row's stream name)
        assert isinstance(err, CorruptLogError) and str(f) in str(err), repr(err)
        return
    _check_cut_csv(log, clean[fmt])


def _check_cut_csv(log: FlightLog, ref: FlightLog) -> None:
    """The CSV's rows come stream after stream: what a cut one loads is the first streams of the clean file ``ref``,
    the last of them possibly shorter, every row equal to the clean file's except the cut last line, which, if it
    reads differently (a stamp or a number cut short, missing cells), is flagged by the quality report."""
    names = list(log)
    assert names and names == list(ref)[: len(names)], names
    for name in names[:-1]:
        assert log[name].equals(ref[name]), name
    last, r = log[names[-1]], ref[names[-1]]
    k = len(last) - 1
    assert last.channels == r.channels and 0 <= k < len(r)
    np.testing.assert_array_equal(last.t_ns[:k], r.t_ns[:k])
    np.testing.assert_array_equal(last.data[:k], r.data[:k])
    if last.t_ns[k] != r.t_ns[k] or not np.array_equal(last.data[k], r.data[k]):
        assert quality_report(log).streams[names[-1]].warnings, (last.t_ns[k], last.data[k], r.data[k])
    _warns_about_its_own_damage(log)


@pytest.mark.xfail(strict=True, reason="product bug: a CSV cut inside the last number of a row loads the shorter "
                                       "number it has become, with neither a note nor a quality warning")
def test_csv_cut_inside_its_last_number(tmp_path: Path, written: dict[str, Path], clean: dict[str, FlightLog]) -> None:
    lines = written["csv"].read_bytes().split(b"\n")
    f = tmp_path / "cut.csv"
    f.write_bytes(b"\n".join(lines[:101]) + b"\n" + lines[101].rstrip(b",")[:-10])  # imu row 100, gyro_z cut short
    try:
        log = load(f)
    except LogError as err:  # refusing the cut file is fine too
        assert isinstance(err, CorruptLogError) and str(f) in str(err), repr(err)
        return
    _check_cut_csv(log, clean["csv"])


# Byte flips. The ROS files our writers produce carry no checksum (rosbags writes MCAP chunks with CRC 0; ROS 1 bags
# and sqlite3 have none), so a flipped byte inside a number reads as another number: undetectable. What a load that
# raised nothing must still guarantee: no stream, channel or sample lost, gained or shifted; at most one value
# changed per flipped byte (no misaligned decoding, no frame or unit applied wrongly from a damaged header); and every
# backwards stamp or NaN/inf it produced named by the quality report.
FLIPS = 20
# product bug: a flip that turns a message's topic_id into one the topics table lacks drops that message silently
SQLITE_ORPHANED_MESSAGE = {("db3", 3), ("db3", 10)}


def _flipped(data: bytes, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    out = bytearray(data)
    for _ in range(FLIPS):
        out[int(rng.integers(64, len(out)))] ^= 0xFF
    return bytes(out)


def _changed_values(log: FlightLog, ref: FlightLog) -> int:
    """Stamps and values of ``log`` that differ from ``ref``, after checking that both hold the same samples."""
    assert list(log) == list(ref), (list(log), list(ref))
    changed = 0
    for name, r in ref.items():
        s = log[name]
        assert s.channels == r.channels and len(s) == len(r), (name, len(s), len(r))
        assert s.t_ns.dtype == np.int64 and s.data.dtype == np.float64
        changed += int(np.sum(s.t_ns != r.t_ns))
        changed += int(np.sum((s.data != r.data) & ~(np.isnan(s.data) & np.isnan(r.data))))
    return changed


@pytest.mark.parametrize("fmt", ROS_FORMATS)
@pytest.mark.parametrize("seed", range(12))
def test_flipped_bytes(tmp_path: Path, written: dict[str, Path], clean: dict[str, FlightLog], fmt: str, seed: int,
                       request: pytest.FixtureRequest) -> None:
    if (fmt, seed) in SQLITE_ORPHANED_MESSAGE:
        request.applymarker(pytest.mark.xfail(strict=True, reason="product bug: a message of an unknown topic id "
                                                                  "is skipped without a word"))
    f = tmp_path / f"flip.{fmt}"
    f.write_bytes(_flipped(written[fmt].read_bytes(), seed))
    try:
        log = load(f)
    except LogError as err:
        assert isinstance(err, CorruptLogError) and str(f) in str(err), repr(err)
        return
    assert _changed_values(log, clean[fmt]) <= FLIPS
    _warns_about_its_own_damage(log)


@pytest.mark.parametrize("fmt", ROS_FORMATS)
def test_flipped_byte_in_a_number(tmp_path: Path, written: dict[str, Path], clean: dict[str, FlightLog],
                                  fmt: str) -> None:
    """The one flip a checksum-free file cannot reveal (inside an imu value) loads, and changes that value only."""
    value = np.float64(clean[fmt]["imu"].data[500, 0])
    data = bytearray(written[fmt].read_bytes())
    at = bytes(data).find(value.tobytes())
    assert at > 0 and bytes(data).count(value.tobytes()) == 1
    data[at + 7] ^= 0xFF  # the sign and exponent byte
    f = tmp_path / f"flip.{fmt}"
    f.write_bytes(bytes(data))
    log = load(f)
    assert _changed_values(log, clean[fmt]) == 1
    assert log["imu"].data[500, 0] == np.frombuffer(bytes(data[at:at + 8]), "<f8")[0] != value


def test_flipped_byte_under_a_chunk_crc(tmp_path: Path, written: dict[str, Path], clean: dict[str, FlightLog]) -> None:
    """An MCAP whose chunks carry CRCs (the mcap library's writer): the same flip is refused, never loaded."""
    from mcap.writer import CompressionType

    from tests.fuzz.harness.seeds import _rewrite_mcap

    f = _rewrite_mcap(written["mcap"], tmp_path / "crc.mcap", compression=CompressionType.NONE)
    log = load(f)
    assert _changed_values(log, clean["mcap"]) == 0  # read through the same chunk index path, CRCs checked
    value = np.float64(clean["mcap"]["imu"].data[500, 0]).tobytes()
    data = bytearray(f.read_bytes())
    at = bytes(data).find(value)
    assert at > 0 and bytes(data).count(value) == 1
    data[at + 7] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(CorruptLogError, match="chunk CRC mismatch") as err:
        load(f)
    assert str(f) in str(err.value)


@pytest.mark.xfail(strict=True, reason="product bug: palletrone_logs.sources_native.Sqlite3Source reads only the "
                                       "messages of known topic ids and says nothing of the others")
def test_sqlite_message_of_no_topic(tmp_path: Path, written: dict[str, Path]) -> None:
    """What flip seed 10 does to the .db3 above (there sqlite's integrity_check fails too), made on purpose: one
    message's topic_id names no topic of the topics table. Such a bag is damaged: refused, not read short by one."""
    import shutil
    import sqlite3

    f = tmp_path / "orphan.db3"
    shutil.copyfile(written["db3"], f)
    con = sqlite3.connect(f)
    with con:
        con.execute("UPDATE messages SET topic_id = 99 WHERE id = (SELECT MIN(id) FROM messages WHERE topic_id = 1)")
    con.close()
    with pytest.raises(CorruptLogError) as err:
        load(f)
    assert str(f) in str(err.value)


def test_empty_and_garbage(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(CorruptLogError, match="empty file"):
        load(empty)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not a log at all" * 10)
    with pytest.raises(UnknownFormatError, match="suffix says mcap"):
        load(garbage)
    with pytest.raises(UnknownFormatError):
        load(tmp_path)  # a directory without metadata.yaml
    with pytest.raises(LogNotFoundError):
        load(tmp_path / "nope.bag")
    bad_magic = tmp_path / "x.mcap"
    bad_magic.write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 100)
    with pytest.raises(CorruptLogError):
        load(bad_magic)


def test_empty_but_valid_lab_bag(lab_bags: Path) -> None:
    log = load(lab_bags / "_2023-10-09-15-26-22.bag")
    assert len(log) == 0
    assert "no messages" in log.metadata.notes


def test_unknown_type(tmp_path: Path) -> None:
    from mcap.writer import Writer

    f = tmp_path / "noschema.mcap"
    with f.open("wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        cid = w.register_channel("/thing", "cdr", 0)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00abcd")
        w.finish()
    m = tmp_path / "m.toml"
    m.write_text('[streams.battery]\ntopic = "/thing"\nfields = {voltage = "v"}\n')
    with pytest.raises(UnknownMessageTypeError, match="/thing"):
        load(f, m)


def test_bad_topic_maps(tmp_path: Path, written: dict[str, Path]) -> None:
    cases = {
        "not toml [": "not valid TOML",
        '[streams.nonsense]\ntopic = "/x"\n': "unknown stream",
        '[streams.imu]\ntopic = "/missing"\n': "not in the log",
        '[streams.imu]\ntopic = "/palletrone/imu"\nframe = "XYZ"\n': "frame must be",
        '[streams.imu]\ntopic = "/palletrone/imu"\nfields = {bogus = "a"}\n': "unknown channel",
        '[streams.imu]\ntopic = "/palletrone/imu"\nfields = {accel_x = "no.such"}\n': "no numeric field",
        '[streams.imu]\ntopic = "/palletrone/imu"\ncolor = 1\n': "unknown key",
    }
    for i, (text, msg) in enumerate(cases.items()):
        m = tmp_path / f"m{i}.toml"
        m.write_text(text)
        with pytest.raises(MappingError, match=msg):
            load(written["mcap"], m)


def test_cli_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "broken.bag"
    f.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 50)
    assert main(["info", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(f) in err and "Traceback" not in err
    assert main(["info", str(f), "--debug"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_failed_convert_leaves_no_output(tmp_path: Path, written: dict[str, Path],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.xyz"
    assert main(["convert", str(written["mcap"]), "-o", str(out)]) == 2
    assert "unknown output suffix" in capsys.readouterr().err
    broken = tmp_path / "b.mcap"
    broken.write_bytes(written["mcap"].read_bytes()[:5000])
    target = tmp_path / "never.parquet"
    assert main(["convert", str(broken), "-o", str(target)]) == 2
    assert not target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.mcap"]  # no temporary leftovers either


def test_topic_map_column_out_of_range(tmp_path: Path, lab_bags: Path) -> None:
    m = tmp_path / "cols.toml"
    m.write_text('[streams.actuators]\ntopic = "/data_log"\ncolumns = { thrust_1 = 500 }\n')
    with pytest.raises(MappingError, match="column 500 is out of range; topic /data_log has 93 columns"):
        load(lab_bags / "_2023-10-17-16-54-45.bag", m)
