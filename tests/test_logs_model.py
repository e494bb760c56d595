from __future__ import annotations

import numpy as np
import pytest

from palletrone_logs import FlightLog, SchemaError, Stream
from palletrone_logs.frames import attitude, body_vec, euler_zyx_to_quat, quat_to_yaw, rotate, world_vec
from tests.conftest import synthetic_flight


def test_stream_is_read_only_and_checked() -> None:
    s = Stream("velocity", np.arange(3), np.zeros((3, 3)), ("vx", "vy", "vz"))
    assert s.t_ns.dtype == np.int64
    with pytest.raises(ValueError):
        s.data[0, 0] = 1.0
    with pytest.raises(SchemaError):
        Stream("velocity", np.arange(3), np.zeros((3, 2)), ("vx", "vy"))  # not a whole group
    with pytest.raises(SchemaError):
        Stream("velocity", np.arange(3), np.zeros((4, 3)), ("vx", "vy", "vz"))  # shape mismatch
    with pytest.raises(SchemaError):
        Stream("nonsense", np.arange(3), np.zeros((3, 1)), ("a",))
    with pytest.raises(SchemaError):
        Stream("imu", np.arange(3), np.zeros((3, 6)), ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"))


def test_to_frame_methods() -> None:
    t = np.array([0, 10_000_000, 20_000_000], dtype=np.int64)  # 0, 10, 20 ms
    vel = Stream("velocity", t, np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), ("vx", "vy", "vz"))
    ref = Stream("reference", t, np.array([[0.0, 0, 0, 0], [5, 0, 0, 0], [7, 0, 0, 0]]), ("x", "y", "z", "yaw"))
    q0 = euler_zyx_to_quat(np.zeros(1), np.zeros(1), np.zeros(1))[0]
    q1 = -euler_zyx_to_quat(np.zeros(1), np.zeros(1), np.array([0.2]))[0]  # same attitude family, other hemisphere
    pose = Stream("pose", t[:2], np.array([[0, 0, 0, *q0], [1, 0, 0, *q1]]), ("x", "y", "z", "qw", "qx", "qy", "qz"))
    df = FlightLog([vel, ref, pose]).to_frame(rate_hz=200)
    assert df["t_ns"].dtype == np.int64
    np.testing.assert_allclose(df["velocity.vx"].to_numpy(), [0, 0.5, 1, 1.5, 2])  # linear
    np.testing.assert_allclose(df["reference.x"].to_numpy(), [0, 0, 5, 5, 7])  # hold
    yaw = quat_to_yaw(df[["pose.qw", "pose.qx", "pose.qy", "pose.qz"]].to_numpy()[:3])
    np.testing.assert_allclose(yaw, [0, 0.1, 0.2], atol=1e-3)  # nlerp along the short arc
    assert np.isnan(df["pose.x"].iloc[-1])  # outside pose's span: no extrapolation


def test_frames() -> None:
    v = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(world_vec(v, "ENU"), [[2.0, 1.0, -3.0]])
    np.testing.assert_array_equal(body_vec(v, "FLU"), [[1.0, -2.0, -3.0]])
    # a vehicle level in ENU/FLU with its nose to the north (ENU yaw 90°) has NED yaw 0
    q_enu = np.array([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]])
    q_ned = attitude(q_enu, "ENU", "FLU")
    assert abs(quat_to_yaw(q_ned)[0]) < 1e-12
    np.testing.assert_allclose(rotate(q_ned, np.array([[0.0, 0, 1]])), [[0, 0, 1]], atol=1e-12)  # body down = down


def test_parquet_export_of_the_model(tmp_path) -> None:
    log = synthetic_flight(seconds=0.2)
    from palletrone_logs.writers import write

    out = write(log, tmp_path / "f.parquet")
    import pyarrow.parquet as pq

    assert b"palletrone" in pq.read_schema(out).metadata
    df = log["imu"].to_pandas()
    assert list(df.columns) == ["t_ns", *log["imu"].channels]
