"""Every format: write → read gives the same arrays; vectorized and per-message decoding agree; profiles and maps."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import FlightLog, load
from palletrone_logs.writers import write
from tests.conftest import synthetic_flight

FORMATS = ["mcap", "db3", "bag", "csv", "parquet"]


def assert_same(a: FlightLog, b: FlightLog) -> None:
    assert list(a) == list(b)
    for name in a:
        assert a[name].channels == b[name].channels, name
        np.testing.assert_array_equal(a[name].t_ns, b[name].t_ns, err_msg=name)
        np.testing.assert_array_equal(a[name].data, b[name].data, err_msg=name)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip(tmp_path: Path, fmt: str, flight: FlightLog) -> None:
    out = write(flight, tmp_path / f"flight.{fmt}")
    back = load(out)
    assert_same(flight, back)
    if fmt in ("mcap", "db3", "bag"):
        assert back.metadata.profile == "project"
        assert back["imu"].provenance.time_source == "header"
        assert back["actuators"].provenance.msgtype == "palletrone_msgs/msg/Actuators"  # custom type from the file


@pytest.mark.parametrize("fmt", ["mcap", "db3", "bag"])
def test_vectorized_equals_per_message(tmp_path: Path, fmt: str, flight: FlightLog) -> None:
    out = write(flight, tmp_path / f"flight.{fmt}")
    fast = load(out)
    slow = load(out, force_fallback=True)
    assert_same(fast, slow)


def test_round_trip_of_partial_streams(tmp_path: Path, lab_bags: Path) -> None:
    lab = load(lab_bags / "_2023-10-17-16-54-45.bag")  # imu has gyro only, actuators every group, NaNs inside
    for fmt in FORMATS:
        assert_same(lab, load(write(lab, tmp_path / f"lab.{fmt}")))


def test_rosbag2_directory(tmp_path: Path, flight: FlightLog) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from palletrone_logs.writers import _typestore, serialize_stream

    store = _typestore(False)
    for plugin in (StoragePlugin.MCAP, StoragePlugin.SQLITE3):
        bag = tmp_path / f"bag_{plugin.name}"
        with Writer(bag, version=9, storage_plugin=plugin) as w:
            c = w.add_connection("/palletrone/imu", "sensor_msgs/msg/Imu", typestore=store)
            rows = serialize_stream(store, flight["imu"], "sensor_msgs/msg/Imu", False)
            for t, r in zip(flight["imu"].t_ns.tolist(), rows, strict=True):
                w.write(c, t, r.tobytes())
        log = load(bag)
        assert log.metadata.format.startswith("rosbag2")
        np.testing.assert_array_equal(log["imu"].data, flight["imu"].data)


def _ros2_bag(path: Path, topics: dict[str, tuple[str, list[object]]], stamps: list[int]) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    tmp = path.parent / (path.stem + "_dir")
    with Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, (msgtype, msgs) in topics.items():
            c = w.add_connection(topic, msgtype, typestore=store)
            for t, m in zip(stamps, msgs, strict=True):
                w.write(c, t, store.serialize_cdr(m, msgtype))
    next(tmp.glob("*.mcap")).rename(path)


def _std_msgs(n: int, frame_ids: list[str] | None = None):  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    imus, poses = [], []
    for i in range(n):
        h = Header(stamp=Time(sec=100 + i // 100, nanosec=(i % 100) * 10_000_000),
                   frame_id=(frame_ids[i] if frame_ids else "imu_link"))
        imus.append(T["sensor_msgs/msg/Imu"](
            header=h, orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=np.zeros(9),
            angular_velocity=V3(x=0.01 * i, y=0.2, z=0.3), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V3(x=0.1, y=0.2, z=9.81), linear_acceleration_covariance=np.zeros(9)))
        # ENU: 1 m east, 2 m north, 3 m up; nose to the north (ENU yaw 90°)
        poses.append(T["geometry_msgs/msg/PoseStamped"](header=h, pose=T["geometry_msgs/msg/Pose"](
            position=P(x=1.0, y=2.0, z=3.0), orientation=Q(x=0.0, y=0.0, z=np.sin(np.pi / 4), w=np.cos(np.pi / 4)))))
    return imus, poses


def test_generic_ros_profile_converts_rep103_frames(tmp_path: Path) -> None:
    imus, poses = _std_msgs(50)
    f = tmp_path / "generic.mcap"
    _ros2_bag(f, {"/imu/data": ("sensor_msgs/msg/Imu", imus), "/vrpn/pose": ("geometry_msgs/msg/PoseStamped", poses)},
              list(range(1000, 1050)))
    log = load(f)
    assert log.metadata.profile == "generic-ros"
    np.testing.assert_allclose(log["imu"].columns("accel_x", "accel_y", "accel_z")[0], [0.1, -0.2, -9.81])
    np.testing.assert_allclose(log["pose"].columns("x", "y", "z")[0], [2.0, 1.0, -3.0])
    from palletrone_logs.frames import quat_to_yaw

    assert abs(quat_to_yaw(log["pose"].columns("qw", "qx", "qy", "qz"))[0]) < 1e-9
    assert log["imu"].provenance.time_source == "header"
    assert log["imu"].t_ns[1] - log["imu"].t_ns[0] == 10_000_000
    assert any("no source assigned for" in n and "actuators" in n for n in log.metadata.notes)


def test_generic_ros_says_when_ambiguous(tmp_path: Path) -> None:
    imus, _ = _std_msgs(5)
    f = tmp_path / "two_imus.mcap"
    _ros2_bag(f, {"/imu/a": ("sensor_msgs/msg/Imu", imus), "/imu/b": ("sensor_msgs/msg/Imu", imus)}, list(range(5)))
    log = load(f)
    assert "imu" not in log
    assert any("ambiguous" in n and "/imu/a" in n for n in log.metadata.notes)


def test_varying_lengths_fall_back_per_message(tmp_path: Path) -> None:
    ids = ["a" * (1 + i % 3) for i in range(40)]  # frame_id lengths change: no fixed layout
    imus, _ = _std_msgs(40, ids)
    f = tmp_path / "vary.mcap"
    _ros2_bag(f, {"/imu": ("sensor_msgs/msg/Imu", imus)}, list(range(40)))
    log = load(f)
    np.testing.assert_allclose(log["imu"]["gyro_x"], [0.01 * i for i in range(40)])
    np.testing.assert_array_equal(log["imu"].data, load(f, force_fallback=True)["imu"].data)


def test_topic_map(tmp_path: Path) -> None:
    imus, poses = _std_msgs(20)
    f = tmp_path / "mapped.mcap"
    _ros2_bag(f, {"/a": ("sensor_msgs/msg/Imu", imus), "/b": ("sensor_msgs/msg/Imu", imus),
                  "/vrpn/pose": ("geometry_msgs/msg/PoseStamped", poses)}, list(range(20)))
    m = tmp_path / "topics.toml"
    m.write_text('[streams.imu]\ntopic = "/b"\nframe = "FRD"\ntime = "log"\n'
                 '[streams.pose]\ntopic = "/vrpn/pose"\nframe = "ENU"\n'
                 '[streams.velocity]\ntopic = "/a"\nframe = "NED"\n'
                 'fields = { vx = "angular_velocity.x", vy = "angular_velocity.y", vz = "angular_velocity.z" }\n')
    log = load(f, m)
    assert log.metadata.profile == "custom:topics.toml"
    np.testing.assert_allclose(log["imu"]["accel_z"], 9.81)  # FRD given: no conversion
    np.testing.assert_array_equal(log["imu"].t_ns, np.arange(20))  # log time
    np.testing.assert_allclose(log["velocity"]["vx"], [0.01 * i for i in range(20)])


def test_json_mcap(tmp_path: Path) -> None:
    from mcap.writer import Writer

    f = tmp_path / "foxglove.mcap"
    with f.open("wb") as fh:
        w = Writer(fh)
        w.start("", "test")
        sid = w.register_schema("sensor_msgs/msg/Imu", "jsonschema", b"{}")
        cid = w.register_channel("/imu", "json", sid)
        sid2 = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        cid2 = w.register_channel("/pose", "json", sid2)
        for i in range(30):
            msg = {"header": {"stamp": {"sec": 5, "nanosec": i * 1000}, "frame_id": "x"},
                   "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 9.8}, "angular_velocity": {"x": i, "y": 0, "z": 0}}
            w.add_message(cid, log_time=i, publish_time=i, data=json.dumps(msg).encode())
            pose = {"timestamp": {"sec": 6, "nsec": i}, "frame_id": "map",
                    "pose": {"position": {"x": 1, "y": 2, "z": 3}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}
            w.add_message(cid2, log_time=i, publish_time=i, data=json.dumps(pose).encode())
        w.finish()
    log = load(f)
    assert log.metadata.format == "mcap"
    np.testing.assert_allclose(log["imu"]["accel_z"], -9.8)  # generic profile: FLU → FRD
    np.testing.assert_allclose(log["imu"]["gyro_x"], np.arange(30))
    assert log["imu"].t_ns[3] == 5_000_000_000 + 3000
    assert log["pose"].t_ns[2] == 6_000_000_002
    np.testing.assert_allclose(log["pose"].columns("x", "y", "z")[0], [2, 1, -3])


def test_mapped_csv(tmp_path: Path) -> None:
    f = tmp_path / "foreign.csv"
    f.write_text("time,ax,ay,az,gx,gy,gz\n0.0,0,0,9.8,0,0,0.1\n0.01,0,0,9.8,0,0,0.2\n")
    m = tmp_path / "t.toml"
    m.write_text('[streams.imu]\ntime_column = "time"\ntime_unit = "s"\nframe = "FLU"\n'
                 'fields = {accel_x="ax",accel_y="ay",accel_z="az",gyro_x="gx",gyro_y="gy",gyro_z="gz"}\n')
    log = load(f, m)
    np.testing.assert_array_equal(log["imu"].t_ns, [0, 10_000_000])
    np.testing.assert_allclose(log["imu"]["accel_z"], -9.8)
    np.testing.assert_allclose(log["imu"]["gyro_z"], [-0.1, -0.2])


def test_wrong_suffix_is_read_by_content(tmp_path: Path) -> None:
    log = synthetic_flight(seconds=0.1, streams=["imu"])
    out = write(log, tmp_path / "f.bag")
    renamed = out.rename(tmp_path / "f.mcap")
    assert load(renamed).metadata.format == "rosbag1"


def test_mcap_index_path_is_used_and_matches_the_scan(tmp_path: Path, flight: FlightLog,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from palletrone_logs.sources import McapSource

    out = write(flight, tmp_path / "f.mcap")
    src = McapSource(out)
    assert src.summary is not None  # the chunk/message-index path, not the record-by-record scan
    data = src.read({"/palletrone/imu": ["linear_acceleration.z"]})["/palletrone/imu"]
    assert data.vectorized == len(flight["imu"]) and data.fallback == 0
    indexed = load(out)
    from mcap.reader import SeekingReader

    def no_summary(self: object) -> None:
        raise ValueError("pretend the summary is damaged")

    monkeypatch.setattr(SeekingReader, "get_summary", no_summary)
    assert McapSource(out).summary is None
    assert_same(indexed, load(out))  # the stream-scan fallback gives the same arrays


def test_partial_group_from_the_issue_example_map(tmp_path: Path, lab_bags: Path) -> None:
    m = tmp_path / "t.toml"
    m.write_text('[streams.actuators]\ntopic = "/data_log"\ncolumns = { thrust_1 = 34, thrust_2 = 35 }\n')
    log = load(lab_bags / "_2023-10-11-14-35-54.bag", m)
    act = log["actuators"]
    assert act.channels == ("thrust_1", "thrust_2", "thrust_3", "thrust_4")
    assert np.isnan(act["thrust_3"]).all() and np.nanmax(act["thrust_1"]) > 10  # README: ~15 N per motor
