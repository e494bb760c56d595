"""Broken input: every case raises one of our errors, naming the file; the CLI prints one line, no traceback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import (
    CorruptLogError,
    LogError,
    LogNotFoundError,
    MappingError,
    UnknownFormatError,
    UnknownMessageTypeError,
    load,
)
from palletrone_logs.cli import main
from palletrone_logs.writers import write
from tests.conftest import synthetic_flight


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("good")
    log = synthetic_flight(seconds=1.0)
    return {fmt: write(log, d / f"f.{fmt}") for fmt in ("mcap", "db3", "bag", "csv", "parquet")}


@pytest.mark.parametrize("fmt", ["mcap", "db3", "bag", "csv", "parquet"])
@pytest.mark.parametrize("frac", [0.02, 0.3, 0.77, 0.999])
def test_truncated(tmp_path: Path, written: dict[str, Path], fmt: str, frac: float) -> None:
    data = written[fmt].read_bytes()
    f = tmp_path / f"cut.{fmt}"
    f.write_bytes(data[: int(len(data) * frac)])
    try:
        log = load(f)
    except LogError as err:
        assert str(f) in str(err)
        return
    # a cut that leaves a readable prefix (CSV, a bag whose index survives) must still give consistent streams
    for s in log.values():
        assert s.data.shape[0] == s.t_ns.shape[0]


@pytest.mark.parametrize("fmt", ["mcap", "db3", "bag"])
def test_flipped_bytes(tmp_path: Path, written: dict[str, Path], fmt: str) -> None:
    rng = np.random.default_rng(3)
    data = bytearray(written[fmt].read_bytes())
    for _ in range(20):
        pos = int(rng.integers(64, len(data)))
        data[pos] ^= 0xFF
    f = tmp_path / f"flip.{fmt}"
    f.write_bytes(bytes(data))
    try:
        load(f)
    except LogError as err:
        assert str(f) in str(err)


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
