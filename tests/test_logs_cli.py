from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from palletrone_logs import load
from palletrone_logs.cli import main
from palletrone_logs.writers import write
from tests.conftest import synthetic_flight


def test_info_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write(synthetic_flight(seconds=1.0), tmp_path / "f.mcap")
    assert main(["info", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    imu = d["streams"]["imu"]
    assert set(imu) >= {"count", "rate_hz", "t_start_ns", "t_end_ns", "channels"}
    assert imu["count"] == 1000 and abs(imu["rate_hz"] - 1000.0) < 1e-6
    assert imu["channels"] == ["accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"]
    assert d["streams"]["pose"]["rate_hz"] == pytest.approx(200.0)


def test_info_default_flight_and_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "exp3-cargo.mcap" in out and "profile project" in out and "human_wrench_truth" in out


def test_validate_reports_anomalies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from palletrone_logs import FlightLog, Stream

    base = synthetic_flight(seconds=1.0, streams=["imu", "pose"])
    t = np.array(base["imu"].t_ns)
    t[100] = t[99]  # duplicate
    t[200] = t[150]  # backwards
    t[500:] += 3_000_000_000  # clock jump
    d = np.array(base["imu"].data)
    d[10, 0] = np.nan
    d[:, 2] *= -1  # wrong sign: specific force pointing down
    log = FlightLog([Stream("imu", t, d, base["imu"].channels), base["pose"]])
    f = write(log, tmp_path / "anom.parquet")
    assert main(["validate", str(f), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    q = rep["streams"]["imu"]
    assert q["duplicates"] == 1 and q["non_monotonic"] == 1 and q["clock_jumps"] >= 1 and q["nan"] == 1
    assert any("points down" in w for w in q["warnings"])
    assert rep["ok"] is False
    assert main(["validate", str(f), "--strict"]) == 1


def test_validate_units(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from palletrone_logs import FlightLog, Stream

    base = synthetic_flight(seconds=0.5, streams=["imu"])
    d = np.array(base["imu"].data)
    d[:, :3] /= 9.81  # g units
    f = write(FlightLog([Stream("imu", base["imu"].t_ns, d, base["imu"].channels)]), tmp_path / "g.csv")
    main(["validate", str(f)])
    assert "g units" in capsys.readouterr().out


@pytest.mark.parametrize("suffix", ["mcap", "db3", "bag", "csv", "parquet"])
def test_convert(tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]) -> None:
    log = synthetic_flight(seconds=0.3)
    src = write(log, tmp_path / "src.mcap")
    out = tmp_path / f"out.{suffix}"
    assert main(["convert", str(src), "-o", str(out)]) == 0
    back = load(out)
    for n in log:
        np.testing.assert_array_equal(back[n].data, log[n].data)


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_export(tmp_path: Path, suffix: str) -> None:
    log = synthetic_flight(seconds=0.3)
    src = write(log, tmp_path / "src.bag")
    out = tmp_path / f"imu.{suffix}"
    assert main(["export", str(src), "--stream", "imu", "-o", str(out)]) == 0
    df = pd.read_csv(out) if suffix == "csv" else pd.read_parquet(out)
    assert list(df.columns) == ["t_ns", *log["imu"].channels]
    np.testing.assert_array_equal(df["t_ns"].to_numpy(), log["imu"].t_ns)
    np.testing.assert_array_equal(df["accel_z"].to_numpy(), log["imu"]["accel_z"])


def test_console_script_runs_without_traceback(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "palletrone_logs.cli", "validate", str(tmp_path / "none.mcap")],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"palletrone-logs: error: {tmp_path / 'none.mcap'}: no such file or "
                                             f"directory"]
