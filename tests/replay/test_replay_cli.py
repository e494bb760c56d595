"""palletrone-replay: simulate → estimate reproduces the on-board numbers; pulley physics; whatif; analyze; errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from palletrone_logs import load
from replay.cli import main
from replay.estimate import estimate
from replay.params import Params, apply_overrides
from replay.scenarios import SCENARIOS, ScenarioError, get_scenario
from replay.simlog import run_scenario, to_flight_log
from tests.reference import REPLAY_MATCH


@pytest.fixture(scope="module")
def sim_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """exp3-cargo (cargo from the start, pushes on every channel), 2.5 s, in all three ROS formats."""
    d = tmp_path_factory.mktemp("sim")
    out = {}
    for fmt in ("mcap", "db3", "bag"):
        f = d / f"exp3.{fmt}"
        assert main(["simulate", "exp3-cargo", "-o", str(f), "--duration", "2.5", "--seed", "3"]) == 0
        out[fmt] = f
    return out


def test_simulated_log_has_every_stream(sim_files: dict[str, Path]) -> None:
    log = load(sim_files["mcap"])
    assert log.metadata.profile == "project"
    from palletrone_logs.schema import STREAMS

    assert set(log) == set(STREAMS)
    assert len(log["imu"]) == 2500 and len(log["pose"]) == 500  # 1 kHz control, 200 Hz pose
    np.testing.assert_allclose(log["mass_truth"]["mass"], 7.635 + 2.93)
    assert log["imu"].provenance.time_source == "header"


@pytest.mark.parametrize("fmt", ["mcap", "db3", "bag"])
def test_estimate_reproduces_onboard(sim_files: dict[str, Path], paper: Params, fmt: str) -> None:
    res = estimate(load(sim_files[fmt]), paper)
    assert res.wrench_source == "wrench_cmd"
    assert res.max_rel_deviation is not None and res.max_rel_deviation <= REPLAY_MATCH  # issue 3 asked for 1e-6
    assert set(res.deviation) >= {"dob_fx", "dob_tz", "human_fz", "human_tz"}


def test_estimate_with_other_parameters_deviates(sim_files: dict[str, Path], paper: Params) -> None:
    changed = apply_overrides(paper, ["dob.translational.horizontal.cutoff=5"])
    res = estimate(load(sim_files["mcap"]), changed)
    assert res.deviation["dob_fx"]["max_rel"] > 1e-3  # the check can fail


def test_estimate_cli_outputs(sim_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "est.parquet"
    assert main(["estimate", str(sim_files["bag"]), "-o", str(out)]) == 0
    df = pd.read_parquet(out)
    assert list(df.columns) == ["t_ns", "dob_fx", "dob_fy", "dob_fz", "dob_tx", "dob_ty", "dob_tz", "human_fx",
                                "human_fy", "human_fz", "human_tz", "ref_x", "ref_y", "ref_z", "ref_yaw"]
    capsys.readouterr()
    assert main(["estimate", str(sim_files["mcap"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["max_rel_deviation"] <= REPLAY_MATCH and d["samples"] == 2500


def test_estimate_from_actuators_only(sim_files: dict[str, Path], paper: Params) -> None:
    log = load(sim_files["mcap"])
    from palletrone_logs import FlightLog

    no_cmd = FlightLog({k: v for k, v in log.items() if k != "wrench_cmd"}, log.metadata)
    res = estimate(no_cmd, paper)
    assert res.wrench_source == "actuators"
    # measured (lagged) actuators are not what the on-board DOB used, but the estimate stays close
    truth = log["human_wrench_truth"]["fx"]
    assert np.sqrt(np.mean((res.table["human_fx"].to_numpy()[1000:] - truth[1000:]) ** 2)) < 2.0


def test_missing_imu_is_one_line(lab_bags: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = lab_bags / "_2023-10-17-16-54-45.bag"  # the lab logs no accelerometer
    assert main(["estimate", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(f) in err and "imu" in err and "Traceback" not in err


def test_pulley_tension_is_estimated(paper: Params) -> None:
    # Fig. 8 / issue 3 §5: while the weight falls, the horizontal estimate matches the tension m_w (g - a_w)
    # ideal sensors and actuators without lag: the DOB then compares the specific force with exactly the wrench that
    # acted, so what remains in its estimate is the tether (with real lags the actuator error adds ~1.5 % here)
    ideal = apply_overrides(paper, ["vehicle.rotors.motor_time_constant=0", "vehicle.rotors.servo_time_constant=0"])
    res = run_scenario(get_scenario("exp2-pulley"), ideal, duration=3.0, ideal_sensors=True)
    s = res.signals
    tension = s["tension"][:, 0]
    falling = np.flatnonzero(tension > 0)
    window = falling[(falling > 1000) & (falling < falling.max() - 50)]  # after the start-up transient
    assert len(window) > 200
    # the estimate is Q_t-filtered (15 rad/s): compare 50 ms means, which average out the 200 Hz pose-update ripple
    k = np.ones(50) / 50
    est = np.convolve(s["e_f_hat"][:, 0], k, "same")[window]
    ten = np.convolve(tension, k, "same")[window]
    np.testing.assert_allclose(est, ten, rtol=0.01)
    assert 9.0 < np.median(tension[window]) < 9.81  # m_w (g - a_w) with a small forward acceleration
    slack = np.flatnonzero(tension == 0)
    assert slack.size and slack.max() == len(tension) - 1  # the weight landed: the tether went slack


def test_whatif(sim_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "traj.parquet"
    assert main(["whatif", str(sim_files["mcap"]), "--set", "admittance.horizontal.D=8", "-o", str(out),
                 "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["human_source"] == "onboard_estimate"  # the estimate the vehicle logged; truth is never read
    assert rep["changes"] == ["admittance.horizontal.D: 16.0 -> 8.0"]
    assert rep["difference"]["position_max_m"] > 0.01  # halving the damping moves the cart further
    # the re-simulation reproduces the recorded flight to a few cm (other noise draws, 15 ms pose latency, and the
    # cargo placed at the CoM since mass_truth gives no position)
    assert rep["recorded_vs_base"]["position_rms_m"] < 0.05
    assert {"x_base", "x_new", "x_recorded"} <= set(pd.read_parquet(out).columns)


def test_analyze_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["analyze", "--json", "--plots", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["small_gain"]) >= {"S_inf", "inv_delta_inf", "stable"}
    assert d["small_gain"]["stable"] is True  # the paper: with Table I the small-gain condition holds up to m_max
    assert "poles_stable_up_to_kg" in d and "thrust_limited_payload_kg" in d
    assert list(tmp_path.glob("*.png"))


def test_bad_set_and_scenario(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["analyze", "--set", "admittance.horizontal.Q=3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "admittance.horizontal.Q" in err
    with pytest.raises(ScenarioError):
        get_scenario("exp9")
    assert main(["simulate", "exp1-4dof", "-o", str(tmp_path / "x.txt"), "--duration", "0.1"]) == 2
    assert "simulate writes" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_runs(paper: Params, name: str) -> None:
    res = run_scenario(get_scenario(name), paper, duration=0.3)
    log = to_flight_log(res, paper, name=name)
    assert np.all(np.isfinite(log["imu"].data))
