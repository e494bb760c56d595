"""replay.sanitize: NaN/inf samples held at the last finite value, non-increasing stamps dropped, never in place."""

from __future__ import annotations

import numpy as np

from replay.sanitize import clean_log, hold_nonfinite, increasing
from tests.conftest import synthetic_flight


def test_hold_nonfinite() -> None:
    x = np.array([[np.nan, 1.0], [2.0, np.inf], [3.0, 4.0], [-np.inf, 5.0], [np.nan, np.nan]])
    y, rows = hold_nonfinite(x)
    # leading run takes the first finite value; later ones the last finite value before them
    np.testing.assert_array_equal(y, [[2.0, 1.0], [2.0, 1.0], [3.0, 4.0], [3.0, 5.0], [3.0, 5.0]])
    assert rows == 4 and np.isnan(x[0, 0])  # not in place
    z, n = hold_nonfinite(np.full((3, 1), np.nan))
    assert n == 3 and not z.any()  # a channel with no finite value at all becomes 0
    same, none = hold_nonfinite(np.ones((4, 2)))
    assert none == 0 and same.tolist() == np.ones((4, 2)).tolist()


def test_increasing() -> None:
    t = np.array([0, 10, 10, 5, 20, 15, 30], dtype=np.int64)
    assert increasing(t).tolist() == [True, True, False, False, True, False, True]


def test_clean_log_names_what_it_did() -> None:
    log = synthetic_flight(0.2, streams=["imu", "pose"])
    assert clean_log(log)[0] is log and clean_log(log)[1] == []  # clean: the same log, no warnings
    imu = log["imu"]
    d = np.array(imu.data)
    d[7, 2] = np.nan
    t = np.array(imu.t_ns)
    t[20] = t[19]
    from palletrone_logs import Stream

    bad = log.with_streams([Stream("imu", t, d, imu.channels, imu.provenance)])
    out, warns = clean_log(bad, ("imu",), monotonic=("imu",))
    assert len(out["imu"]) == len(imu) - 1 and np.all(np.isfinite(out["imu"].data))
    assert any("1 sample(s) whose stamp" in w for w in warns) and any("NaN or inf" in w for w in warns)
    assert np.isnan(bad["imu"].data[7, 2])  # the input log is unchanged
