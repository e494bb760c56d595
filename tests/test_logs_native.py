"""Our own ROS 1 bag and sqlite3 readers: cross-checked against rosbags' readers on the same files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import FlightLog, TruncatedLogError, load
from palletrone_logs.readers import load_from_source
from palletrone_logs.sources import RosbagsSource
from palletrone_logs.sources_native import Ros1BagSource, Sqlite3Source, open_sqlite
from palletrone_logs.writers import _typestore, serialize_stream, write
from tests.test_logs_formats import assert_same


def _via_rosbags(path: Path, kind: str) -> FlightLog:
    return load_from_source(RosbagsSource(path, kind), None, kind)


@pytest.mark.parametrize("name", ["_2023-09-07-17-29-41.bag", "_2023-10-11-14-35-54.bag",
                                  "_2023-10-17-16-54-45.bag", "_2023-10-09-15-26-22.bag"])
def test_ros1_reader_matches_rosbags_on_lab_bags(lab_bags: Path, name: str) -> None:
    ours = load_from_source(Ros1BagSource(lab_bags / name), None, "rosbag1")
    assert_same(ours, _via_rosbags(lab_bags / name, "rosbag1"))


def test_ros1_reader_uses_the_index_path(tmp_path: Path, flight: FlightLog) -> None:
    out = write(flight, tmp_path / "f.bag")
    data = Ros1BagSource(out).read({"/palletrone/imu": ["linear_acceleration.z"]})["/palletrone/imu"]
    assert data.vectorized == len(flight["imu"]) and data.fallback == 0
    np.testing.assert_array_equal(data.fields["linear_acceleration.z"], flight["imu"]["accel_z"])


@pytest.mark.parametrize("comp", ["BZ2", "LZ4"])
def test_ros1_compressed_chunks(tmp_path: Path, flight: FlightLog, comp: str) -> None:
    from rosbags.rosbag1 import Writer

    store = _typestore(True)
    out = tmp_path / f"c_{comp}.bag"
    w = Writer(out)
    w.set_compression(getattr(Writer.CompressionFormat, comp))
    w.open()
    c = w.add_connection("/palletrone/imu", "sensor_msgs/msg/Imu", typestore=store)
    for t, r in zip(flight["imu"].t_ns.tolist(), serialize_stream(store, flight["imu"], "sensor_msgs/msg/Imu", True),
                    strict=True):
        w.write(c, t, r.tobytes())
    w.close()
    log = load(out)
    np.testing.assert_array_equal(log["imu"].data, flight["imu"].data)
    assert_same(log, _via_rosbags(out, "rosbag1"))


def test_ros1_unindexed_bag(tmp_path: Path, flight: FlightLog) -> None:
    out = write(flight, tmp_path / "f.bag")
    data = bytearray(out.read_bytes())
    # zero the index position in the bag header record, as an unfinished recording leaves it
    pos = data.index(b"index_pos=") + len(b"index_pos=")
    data[pos:pos + 8] = bytes(8)
    bad = tmp_path / "unfinished.bag"
    bad.write_bytes(bytes(data))
    with pytest.raises(TruncatedLogError, match="no index"):
        load(bad)


def test_sqlite_reader_matches_rosbags(tmp_path: Path, flight: FlightLog) -> None:
    out = write(flight, tmp_path / "f.db3")
    src = open_sqlite(out)
    assert isinstance(src, Sqlite3Source)
    assert_same(load(out), _via_rosbags(out, "rosbag2"))
    data = src.read({"/palletrone/imu": ["linear_acceleration.z"]})["/palletrone/imu"]
    assert data.vectorized == len(flight["imu"]) and data.fallback == 0


def test_compressed_rosbag2_goes_through_rosbags(tmp_path: Path, flight: FlightLog) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    store = _typestore(False)
    bag = tmp_path / "zbag"
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3)
    w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    w.open()
    c = w.add_connection("/palletrone/imu", "sensor_msgs/msg/Imu", typestore=store)
    for t, r in zip(flight["imu"].t_ns.tolist(), serialize_stream(store, flight["imu"], "sensor_msgs/msg/Imu", False),
                    strict=True):
        w.write(c, t, r.tobytes())
    w.close()
    assert isinstance(open_sqlite(bag), RosbagsSource)
    np.testing.assert_array_equal(load(bag)["imu"].data, flight["imu"].data)
