"""PX4 ULog (issue 18): the three real PX4 flights of ../shared/data/px4 through pyulog, the px4 and px4-palletrone
profiles, metadata, instances, old and new names, joins, and ULogs the project writes (round trips, truncation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import CorruptLogError, FlightLog, LogMetadata, Provenance, Stream, UnknownFormatError, load
from palletrone_logs.cli import main as logs_main
from palletrone_logs.quality import frame_checks, quality_report
from palletrone_logs.readers import detect
from palletrone_logs.ulog import ulog_metadata
from palletrone_logs.ulog_writer import UlogTopic, encode_topics
from palletrone_logs.writers import write
from tests.conftest import SHARED, synthetic_flight
from tests.test_logs_formats import assert_same

PX4 = SHARED / "data" / "px4"
# (file, PX4 hardware, parameters, sensor_combined samples) — pyulog's own figures for these files
REAL = [("sample.ulg", "AUAV_X21", 493, 17070), ("sample_log_small.ulg", "CUBEPILOT_CUBEORANGE", 980, 1298),
        ("sample_appended_multiple.ulg", "PX4FMU_V4PRO", 750, 2373)]


@pytest.fixture
def px4() -> Path:
    if not PX4.is_dir():
        pytest.fail(f"the PX4 logs are expected at {PX4} (../shared beside the repository)")
    return PX4


# ---------------------------------------------------------------------------------------------------------------------
# the real flights


@pytest.mark.parametrize(("name", "hw", "nparams", "nimu"), REAL)
def test_real_ulog(px4: Path, name: str, hw: str, nparams: int, nimu: int) -> None:
    import pyulog

    path = px4 / name
    assert detect(path) == "ulog"
    log = load(path)
    assert log.metadata.format == "ulog" and log.metadata.profile == "px4"
    assert {"imu", "pose", "velocity", "actuators"} <= set(log)
    assert len(log["imu"]) == nimu and log["imu"].provenance.topic == "sensor_combined"
    ref = pyulog.ULog(str(path)).get_dataset("sensor_combined")
    np.testing.assert_array_equal(log["imu"].t_ns, ref.data["timestamp"].astype(np.int64) * 1000)
    np.testing.assert_array_equal(log["imu"]["gyro_x"], ref.data["gyro_rad[0]"].astype(np.float64))
    assert log["actuators"].channels == tuple(f"pwm_{i}" for i in range(1, 9))
    um = ulog_metadata(log.metadata)
    assert um is not None and um.info["sys_name"] == "PX4" and um.info["ver_hw"] == hw
    assert len(um.info["ver_sw"]) == 40 and um.info["time_ref_utc"] == 0
    assert len(um.parameters) == nparams
    # real flights in NED/FRD: the gravity, quaternion and attitude checks pass on the real samples
    assert frame_checks(log) == []
    q = log["pose"].columns("qw", "qx", "qy", "qz")
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-3)
    assert -10.5 < float(np.median(log["imu"]["accel_z"])) < -9.0  # still on the ground at some point: up is -z


def test_old_2017_log_metadata_and_dropouts(px4: Path) -> None:
    log = load(px4 / "sample.ulg")
    um = ulog_metadata(log.metadata)
    assert um is not None
    names = [n for _t, n, _v in um.parameter_changes]
    assert names == ["COM_AUTOS_PAR", "MPC_Z_VEL_MAX_DN"] * 2 + ["COM_AUTOS_PAR"] * 2
    assert um.parameter_changes[0][0] == 158_196_367_000  # on the boot clock, as the streams
    assert len(um.dropouts) == 4 and sum(d for _t, d in um.dropouts) == pytest.approx(0.119)
    rep = quality_report(log)
    assert any("the logger dropped data 4 times" in w for w in rep.warnings)
    # attitude (94 Hz) and local position (10 Hz) joined on the attitude's stamps, inside the position's span
    pose = log["pose"]
    assert pose.provenance.topic == "vehicle_local_position+vehicle_attitude"
    assert 6400 < len(pose) <= 6461 and any("resampled onto vehicle_attitude" in n for n in log.metadata.notes)


def test_instances_kept_apart(px4: Path, tmp_path: Path) -> None:
    import pyulog

    path = px4 / "sample_log_small.ulg"
    log = load(path)
    notes = " ".join(log.metadata.notes)
    assert "battery_status: instances 0, 1" in notes and "actuator_outputs: instances 0, 1" in notes
    u = pyulog.ULog(str(path))
    b0, b1 = u.get_dataset("battery_status", 0), u.get_dataset("battery_status", 1)
    np.testing.assert_array_equal(log["battery"]["voltage"], b0.data["voltage_v"].astype(np.float64))
    # a topic map picks instance 1: the profile's fields apply without 'fields'
    tm = tmp_path / "map.toml"
    tm.write_text('[streams.battery]\ntopic = "battery_status/1"\n[streams.actuators]\ntopic = "actuator_outputs/1"\n'
                  'fields = { pwm_1 = "output[0]", pwm_2 = "output[1]" }\n')
    other = load(path, tm)
    np.testing.assert_array_equal(other["battery"]["voltage"], b1.data["voltage_v"].astype(np.float64))
    np.testing.assert_array_equal(other["battery"].t_ns, b1.data["timestamp"].astype(np.int64) * 1000)
    a1 = u.get_dataset("actuator_outputs", 1)
    np.testing.assert_array_equal(other["actuators"]["pwm_2"], a1.data["output[1]"].astype(np.float64))
    assert other["actuators"].channels == tuple(f"pwm_{i}" for i in range(1, 9))  # the group kept whole (NaN)
    tm.write_text('[streams.battery]\ntopic = "battery_status/7"\n')
    with pytest.raises(Exception, match="battery_status/7"):
        load(path, tm)


def test_appended_data_and_wall_clock(px4: Path) -> None:
    import pyulog

    app = px4 / "sample_appended_multiple.ulg"
    u = pyulog.ULog(str(app))
    assert u.has_data_appended
    log = load(app)
    assert len(log["actuators"]) == len(u.get_dataset("actuator_outputs", 0).data["timestamp"])
    small = load(px4 / "sample_log_small.ulg")
    um = ulog_metadata(small.metadata)
    assert um is not None and um.start_utc == "2021-04-21T06:30:38.141Z"  # from the GPS' time_utc_usec


@pytest.mark.parametrize("name", [r[0] for r in REAL])
def test_cli_on_real_ulogs(px4: Path, tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = px4 / name
    assert logs_main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "vehicle: PX4 on " in out and "parameters: " in out and "(ulog, profile px4)" in out
    assert logs_main(["info", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["ulog"]["info"]["sys_name"] == "PX4" and len(d["ulog"]["parameters"]) > 400
    assert logs_main(["validate", str(path), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frame_checks"] == []  # gravity, quaternion and attitude checks pass on the real samples
    assert logs_main(["export", str(path), "--stream", "imu", "-o", str(tmp_path / "imu.csv")]) == 0
    log = load(path)
    assert (tmp_path / "imu.csv").read_text().count("\n") == len(log["imu"]) + 1
    for fmt in ("mcap", "ulg"):  # to MCAP and back, and through our own ULog writer: every stream and attribute
        out_path = tmp_path / f"copy.{fmt}"
        assert logs_main(["convert", str(path), "-o", str(out_path)]) == 0
        back = load(out_path)
        assert_same(log, back)
        assert dict(back.metadata.attributes) == dict(log.metadata.attributes)
        assert logs_main(["convert", str(out_path), "-o", str(tmp_path / f"again-{fmt}.ulg")]) == 0
        assert_same(log, load(tmp_path / f"again-{fmt}.ulg"))
    capsys.readouterr()


# ---------------------------------------------------------------------------------------------------------------------
# ULogs we write


def test_round_trip_every_stream_sub_us_and_attributes(tmp_path: Path) -> None:
    log = synthetic_flight(seconds=0.5)
    shifted = [Stream(n, s.t_ns + 137 * (np.arange(len(s)) % 7), s.data, s.channels, s.provenance)
               for n, s in log.items()]  # stamps off the µs grid
    big = "é" * 40_000 + "✓"  # over one info message's 65535 bytes, UTF-8 split across parts
    log = FlightLog(shifted, LogMetadata("x", "memory", "test", (), (("random_flight", '{"seed": 3}'), ("big", big))))
    out = write(log, tmp_path / "f.ulg")
    back = load(out)
    assert back.metadata.profile == "px4-palletrone" and back.metadata.format == "ulog"
    assert_same(log, back)
    assert back.metadata.attribute("random_flight") == '{"seed": 3}' and back.metadata.attribute("big") == big
    assert back["wrench_cmd"].provenance.topic == "wrench_command"
    assert back["onboard_estimate"].provenance.topic == "palletrone_onboard_estimate+torque_dhat"


def test_written_ulog_is_px4_layout_for_pyulog(tmp_path: Path) -> None:
    import pyulog

    log = synthetic_flight(seconds=0.2)
    out = write(log, tmp_path / "f.ulg")
    u = pyulog.ULog(str(out))
    assert not u.file_corruption
    names = {d.name for d in u.data_list}
    assert {"sensor_combined", "vehicle_attitude", "vehicle_local_position", "actuator_outputs", "battery_status",
            "thrust_command", "servo_angle", "servo_command", "wrench_command", "torque_dhat"} <= names
    sc = u.get_dataset("sensor_combined").data
    np.testing.assert_array_equal(sc["gyro_rad[2]"], log["imu"]["gyro_z"])
    np.testing.assert_array_equal(sc["timestamp"].astype(np.int64) * 1000, log["imu"].t_ns)
    wc = u.get_dataset("wrench_command").data
    np.testing.assert_array_equal(wc["tr_d"], log["wrench_cmd"]["tx"])
    np.testing.assert_array_equal(u.get_dataset("torque_dhat").data["xyz[1]"], log["onboard_estimate"]["dob_ty"])


def test_round_trip_random_flight(tmp_path: Path) -> None:
    from replay.randomflight import SPEC_KEY, simulate_random

    log, _spec = simulate_random(5, duration=3.0)
    back = load(write(log, tmp_path / "r.ulg"))
    assert_same(log, back)
    assert back.metadata.attribute(SPEC_KEY) == log.metadata.attribute(SPEC_KEY)


def test_profile_choice(tmp_path: Path) -> None:
    stock = synthetic_flight(seconds=0.2, streams=["imu", "pose"])
    assert load(write(stock, tmp_path / "stock.ulg")).metadata.profile == "px4"
    lab = synthetic_flight(seconds=0.2, streams=["imu", "wrench_cmd"])
    assert load(write(lab, tmp_path / "lab.ulg")).metadata.profile == "px4-palletrone"


def _topic(name: str, t_ns: np.ndarray, instance: int = 0, **fields: np.ndarray) -> UlogTopic:
    tp = UlogTopic(name, t_ns.astype(np.int64), instance=instance)
    for k, v in fields.items():
        if v.ndim == 2:
            for i in range(v.shape[1]):
                tp.add(f"{k}[{i}]", v[:, i].astype(np.float64))
        else:
            tp.add(k, v.astype(np.float64))
    return tp


def _ulg(tmp_path: Path, name: str, topics: list[UlogTopic]) -> Path:
    p = tmp_path / name
    p.write_bytes(encode_topics(topics, info={"sys_name": "PX4", "ver_hw": "TEST"}))
    return p


def test_lab_topics_old_names_and_odometry(tmp_path: Path) -> None:
    n = 50
    t = 1_000_000_000 + np.arange(n) * 10_000_000
    rng = np.random.default_rng(1)
    w = rng.normal(size=(n, 6))
    yaw90 = np.tile([np.sqrt(0.5), 0, 0, np.sqrt(0.5)], (n, 1))  # 90° about z (down): body x = world y (east)
    topics = [
        _topic("wrench_command", t, fx_d=w[:, 0], fy_d=w[:, 1], fz_d=w[:, 2], tr_d=w[:, 3], tp_d=w[:, 4],
               ty_d=w[:, 5]),
        _topic("torque_dhat", t, xyz=w[:, 3:]),
        _topic("thrust_command", t, thrust_command=w[:, :4] + 20),
        _topic("sensor_combined", t, gyro_rad_s=w[:, :3], accelerometer_m_s2=w[:, 3:]),  # PX4 < 1.7: gyro_rad_s
        _topic("vehicle_odometry", t, position=w[:, :3], q=yaw90, velocity=np.tile([1.0, 0, 0], (n, 1)),
               velocity_frame=np.full(n, 3)),  # body FRD velocity: rotated into NED by the odometry's q
        _topic("battery_status", t, voltage_filtered_v=np.full(n, 16.0)),
    ]
    log = load(_ulg(tmp_path, "lab.ulg", topics))
    assert log.metadata.profile == "px4-palletrone"
    np.testing.assert_array_equal(log["wrench_cmd"].columns("fx", "fy", "fz", "tx", "ty", "tz"), w)
    np.testing.assert_array_equal(log["onboard_estimate"].columns("dob_tx", "dob_ty", "dob_tz"), w[:, 3:])
    assert log["onboard_estimate"].channels == ("dob_tx", "dob_ty", "dob_tz")
    np.testing.assert_array_equal(log["actuators"].columns("thrust_1", "thrust_2", "thrust_3", "thrust_4"),
                                  w[:, :4] + 20)
    np.testing.assert_array_equal(log["imu"]["gyro_y"], w[:, 1])
    np.testing.assert_array_equal(log["pose"].columns("x", "y", "z"), w[:, :3])
    assert log["pose"].provenance.topic == "vehicle_odometry"
    np.testing.assert_allclose(log["velocity"].columns("vx", "vy", "vz"), np.tile([0, 1.0, 0], (n, 1)), atol=1e-12)
    assert float(log["battery"]["voltage"][0]) == 16.0
    # the px4 profile does not read the lab's topics
    only = load(_ulg(tmp_path, "stock.ulg", [t_ for t_ in topics if t_.name not in
                                             ("wrench_command", "torque_dhat", "thrust_command")]))
    assert only.metadata.profile == "px4" and "wrench_cmd" not in only


def test_join_rule_attitude_and_position(tmp_path: Path) -> None:
    ta = 2_000_000_000 + np.arange(200) * 5_000_000  # attitude at 200 Hz
    tp = 2_003_000_000 + np.arange(20) * 40_000_000  # position at 25 Hz, starting 3 ms later
    x = np.arange(20, dtype=float)
    q = np.tile([1.0, 0, 0, 0], (200, 1))
    log = load(_ulg(tmp_path, "j.ulg", [_topic("vehicle_attitude", ta, q=q),
                                        _topic("vehicle_local_position", tp, x=x, y=x, z=-x)]))
    pose = log["pose"]
    inside = (ta >= tp[0]) & (ta <= tp[-1])
    np.testing.assert_array_equal(pose.t_ns, ta[inside])  # the faster topic's stamps, inside the slower one's span
    np.testing.assert_allclose(pose["x"], np.interp(ta[inside], tp, x))
    np.testing.assert_array_equal(pose["qw"], 1.0)


def test_truncated_last_message_and_garbage(tmp_path: Path) -> None:
    log = synthetic_flight(seconds=0.2, streams=["imu"])
    out = write(log, tmp_path / "f.ulg")
    data = out.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[:-5])  # the last message (the last imu sample) cut short
    back = load(cut)
    assert len(back["imu"]) == len(log["imu"]) - 1
    assert any("the file ends inside a message" in n for n in back.metadata.notes)
    assert not any("ends inside" in n for n in load(out).metadata.notes)
    np.testing.assert_array_equal(back["imu"].data, log["imu"].data[:-1])
    magic = tmp_path / "magic.ulg"
    magic.write_bytes(data[:10])
    with pytest.raises(CorruptLogError, match=r"magic\.ulg: not a readable ULog"):
        load(magic)
    header = tmp_path / "header.ulg"
    header.write_bytes(data[:16])
    assert load(header).metadata.notes[:1] == ("no messages",)
    other = tmp_path / "other.ulg"
    other.write_bytes(b"not a ulog at all\n" * 4)
    with pytest.raises(UnknownFormatError, match="suffix says ulog"):
        load(other)


def test_negative_stamps_refused(tmp_path: Path) -> None:
    from palletrone_logs import OutputError

    s = Stream("battery", np.array([-5, 10], np.int64), np.ones((2, 1)), ("voltage",), Provenance("x"))
    with pytest.raises(OutputError, match=r"n\.ulg: cannot write as ULog"):
        write(FlightLog([s]), tmp_path / "n.ulg")
