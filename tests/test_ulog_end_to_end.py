"""A flight through ULog end to end (issue 18): a simulated flight written as ``.ulg`` (px4-palletrone layout) is
identified, compared and reviewed as its MCAP twin is; a stock PX4 flight (../shared/data/px4/sample.ulg) gets a
real review that says which analyses need a wrench in newtons."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from palletrone_logs import FlightLog, load
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log
from tests.conftest import SHARED

PAPER = load_profile("paper")


@pytest.fixture(scope="module")
def flight() -> FlightLog:
    return to_flight_log(run_scenario(get_scenario("wind-gust"), PAPER, seed=4, duration=6.0), PAPER,
                         name="wind-gust", aux_rate_hz=200.0)


def test_ident_and_compare_on_a_ulog_flight(flight: FlightLog, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main as ident_main
    from ident.compare import main as compare_main

    ulg = write(flight, tmp_path / "f.ulg")
    mcap = write(flight, tmp_path / "f.mcap")
    reports = []
    for path in (ulg, mcap):
        assert ident_main([str(path), "--json"]) == 0
        reports.append(json.loads(capsys.readouterr().out))
    ours, twin = reports
    for r in reports:  # the file names differ, nothing else
        r.pop("file", None)
        r.pop("source_file", None)
    assert ours["mass_segments"] == twin["mass_segments"]
    assert ours["wrench_source"] == twin["wrench_source"]
    assert compare_main([str(ulg), "--json", "--estimators", "dob,kf"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep["estimators"]) == {"dob", "kf"} and rep["estimators"]["dob"]["error"] is None


def test_review_of_a_ulog_flight(flight: FlightLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dashboards.cli import main as review_main

    ulg = write(flight, tmp_path / "f.ulg")
    assert review_main([str(ulg), "-o", str(tmp_path / "f.rrd"), "--no-progress", "--no-compare"]) == 0
    out = capsys.readouterr().out
    assert "(ulog, profile px4-palletrone)" in out and "identified mass" in out
    assert (tmp_path / "f.rrd").stat().st_size > 100_000


def test_review_of_a_stock_px4_flight(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dashboards.cli import main as review_main

    path = SHARED / "data" / "px4" / "sample.ulg"
    assert review_main([str(path), "-o", str(tmp_path / "s.rrd"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "vehicle: PX4 on AUAV_X21" in out and "parameters: 493, 6 changed during the flight" in out
    assert "COM_AUTOS_PAR = 0 (was 1)" in out
    assert "no wrench in newtons (a stock PX4 log" in out
    assert "the logger dropped data 4 times" in out
    log = load(path)
    assert len(log["imu"]) == 17070 and (tmp_path / "s.rrd").stat().st_size > 100_000
    # the viewer shows the parameters (issue 18): the table, each change at its time, the logger's dropouts
    from tests.dashboards.conftest import read_rrd

    ents = read_rrd(tmp_path / "s.rrd")
    text = ents["/log/parameters"].static["TextDocument:text"]
    doc = str(text[0] if isinstance(text, list) else text)
    assert "493 parameters, 6 changes during the flight, 4 logger dropout(s)" in doc
    # 1 at the start, then changed four times (pyulog's changed_parameters of sample.ulg: 0, 1, 0, 1)
    row = next(r for r in doc.splitlines() if r.startswith("| `COM_AUTOS_PAR` |"))
    assert row.startswith("| `COM_AUTOS_PAR` | 1 | 0 at ") and row.count(" at ") == 4 and row.rstrip(" |").endswith("s")
    assert "| `MPC_Z_VEL_MAX_DN` |" in doc and "| `VT_WV_YAWR_SCL` | 0.15 |" in doc  # float32 shown as 0.15
    changes = ents["/log/parameter_changes"]
    texts = [x[0] if isinstance(x, list) else x for x in changes.column("TextLog:text")]
    assert len(changes.times) == 6 and texts[:3] == ["COM_AUTOS_PAR = 0", "MPC_Z_VEL_MAX_DN = 1", "COM_AUTOS_PAR = 1"]
    t0 = log.t_start_ns or 0
    first = min(t for t, _n, _v in json_changes(log))
    assert changes.times[0] == first - t0  # at the change's own time on flight_time
    assert len(ents["/log/dropouts"].times) == 4
    levels = [x[0] if isinstance(x, list) else x for x in ents["/log/dropouts"].column("TextLog:level")]
    assert set(levels) == {"WARN"}


def json_changes(log: FlightLog) -> list[tuple[int, str, object]]:
    from palletrone_logs.ulog import ulog_metadata

    um = ulog_metadata(log.metadata)
    assert um is not None
    return um.parameter_changes


def test_regress_holds_a_ulog_flight(flight: FlightLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ident.regress import main as regress_main

    ulg = write(flight, tmp_path / "f.ulg")
    assert regress_main([str(ulg), "--baselines", str(tmp_path / "bl"), "--update"]) == 0
    assert regress_main([str(ulg), "--baselines", str(tmp_path / "bl")]) == 0
    assert "1 flight(s): 1 hold" in capsys.readouterr().out
