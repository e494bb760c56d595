"""``palletrone-ident compare`` (issue 5): the report on seeded simulations with known truth, disturbance
attribution, missing inputs, and the command line on real files written into tmp_path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ident.compare import compare_flight, main
from palletrone_logs import FlightLog
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

PAPER = load_profile("paper")
FOUR = ("dob", "kf", "ukf", "momentum")


def _sim(name: str, duration: float | None = None, seed: int = 4) -> FlightLog:
    return to_flight_log(run_scenario(get_scenario(name), PAPER, seed=seed, duration=duration), PAPER, name=name,
                         aux_rate_hz=200.0)


@pytest.fixture(scope="module")
def gust() -> FlightLog:
    # wind-gust (replay/scenarios.py _gust): a gust at the CoM 0.8-2.8 s (10 N x, 6 N -y, world), a real 10 N push
    # along body x at the handle 3.5-5.0 s
    return _sim("wind-gust")


def test_report_on_a_flight_with_truth(gust: FlightLog) -> None:
    res = compare_flight(gust, PAPER)
    rep = res.report
    # the default set: the four causal estimators and the three post-flight ones (issue 15)
    assert rep["truth"] is True and list(rep["estimators"]) == [*FOUR, "dob-id", "zero-phase", "kf-rts"]
    for name in rep["estimators"]:
        e = rep["estimators"][name]
        assert e["error"] is None
        assert set(e["rmse_N"]) == {"fx", "fy", "fz"} and set(e["rmse_Nm"]) == {"tz"}
        assert all(np.isfinite(v) for v in e["rmse_N"].values())
        assert e["us_per_sample"] > 0
        assert e["bias_N"] == {"fx": None, "fy": None, "fz": None}  # no cargo in this flight
        if name in FOUR or name == "dob-id":
            assert 0.0 <= e["lag_s"]["fx"] <= 0.3  # every causal estimator lags
        else:  # the smoothers do not (0 ± 1 sample), and say which samples they flag (their edges)
            assert abs(e["lag_s"]["fx"]) <= 0.0011 and e["flagged"]["edge"] > 0
    assert rep["best"]["estimator"] == "zero-phase"
    # the gust is not a human wrench: every estimator mistakes it, so RMSE fx is of the gust's size (> 2 N)
    assert rep["estimators"]["dob"]["rmse_N"]["fx"] > 2.0
    # the residual KF tuned to the DOB's bandwidth is the DOB's first-order filter: they agree closely
    assert rep["agreement"]["reference"] == "dob"
    assert max(rep["agreement"]["estimators"]["kf"]["rms_diff_N"].values()) < 0.05
    cols = res.series.columns
    assert list(cols[:5]) == ["t_ns", "dob_fx", "dob_fy", "dob_fz", "dob_tz"] and "truth_fx" in cols
    assert len(res.series) == len(gust["imu"])


def test_gust_flagged_and_push_not(gust: FlightLog) -> None:
    spans = compare_flight(gust, PAPER, ("dob", "kf")).report["disturbances"]
    assert len(spans) == 1
    d = spans[0]
    assert d["t_start_s"] == pytest.approx(0.8, abs=0.4) and d["t_end_s"] == pytest.approx(2.8, abs=0.4)
    assert d["t_end_s"] < 3.5  # the push at the handle (3.5-5 s) is consistent with the handle geometry
    assert d["torque_seen_fraction"] < 0.2 and d["peak_force_N"] > 8.0


def test_no_disturbance_for_pushes_at_the_handle() -> None:
    rep = compare_flight(_sim("exp1-4dof", 7.0), PAPER, ("dob",)).report  # x and y pushes at the handle
    assert rep["disturbances"] == []


def test_cargo_loading_and_bias() -> None:
    rep = compare_flight(_sim("ident-excitation", 8.0), PAPER, ("dob", "kf")).report  # 2.93 kg placed at 6.0 s
    assert rep["cargo"]["loading_events_s"] == [pytest.approx(6.0, abs=0.01)]
    dob = rep["estimators"]["dob"]
    assert dob["false_force_loading_N"]["fz"] > 0.0
    # with cargo and no contact, Eq. (8) keeps the vertical human force near zero (fz from the pitch torque)
    assert dob["bias_N"]["fz"] is not None and abs(dob["bias_N"]["fz"]) < 6.0


def test_missing_inputs_named_and_others_run(gust: FlightLog) -> None:
    log = FlightLog({n: s for n, s in gust.items() if n not in ("velocity", "pose")}, gust.metadata)
    rep = compare_flight(log, PAPER).report
    assert "'pose'" in rep["estimators"]["ukf"]["error"]
    # with neither, the velocity (logged, else derived from the pose: replay.flight) names both
    assert "needs stream 'velocity' (vx, vy, vz) or a 'pose' (x, y, z) to derive it from" in \
        rep["estimators"]["momentum"]["error"]
    assert rep["estimators"]["dob"]["error"] is None and rep["estimators"]["kf"]["error"] is None


def test_without_truth_agreement(gust: FlightLog) -> None:
    log = FlightLog({n: s for n, s in gust.items() if n not in ("human_wrench_truth", "mass_truth")}, gust.metadata)
    res = compare_flight(log, PAPER, ("dob", "kf", "momentum"))
    rep = res.report
    assert rep["truth"] is False and rep["contact_source"] == "dob"
    assert rep["estimators"]["dob"]["rmse_N"]["fx"] is None
    assert rep["agreement"]["estimators"]["momentum"]["rms_diff_N"]["fx"] > 0.0
    assert "truth_fx" not in res.series.columns


def test_cli_json_and_parquet(tmp_path: Path, gust: FlightLog, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(gust, tmp_path / "gust.mcap")
    out = tmp_path / "series.parquet"
    assert main([str(path), "--json", "-o", str(out), "--estimators", "dob,kf"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep) >= {"truth", "estimators", "disturbances"} and set(rep["estimators"]) == {"dob", "kf"}
    df = pd.read_parquet(out)
    assert list(df.columns[:5]) == ["t_ns", "dob_fx", "dob_fy", "dob_fz", "dob_tz"] and len(df) == len(gust["imu"])
    assert main([str(path), "--estimators", "dob"]) == 0
    assert "disturbance" in capsys.readouterr().out


def test_cli_errors(tmp_path: Path, gust: FlightLog, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(gust, tmp_path / "gust.mcap")
    assert main([str(path), "--estimators", "dob,ekf"]) == 2
    err = capsys.readouterr().err
    assert "unknown estimator(s) 'ekf'" in err and len(err.strip().splitlines()) == 1
    bad_out = tmp_path / "x.csv"
    assert main([str(path), "-o", str(bad_out)]) == 2 and not bad_out.exists()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)  # an MCAP magic and nothing valid after it
    assert main([str(broken), "-o", str(tmp_path / "y.parquet")]) == 2
    assert "broken.mcap" in capsys.readouterr().err and not (tmp_path / "y.parquet").exists()


@pytest.mark.parametrize(("shift", "dt"), [(37, 1e-3), (-12, 1e-3), (9, 4e-3), (0, 2e-3)])
def test_lag_window_matches_full_correlation(shift: int, dt: float) -> None:
    # the lag of ident.compare (one truth transform, only |lag| <= 0.5 s correlated) against the textbook full
    # cross-correlation of scipy.signal.correlate on the same smoothed rates, on a known shift of a random push
    from scipy import signal as sig

    from ident.compare import LAG_MAX_S, _lag_rates, _Lags

    rng = np.random.default_rng(abs(shift) + 1)
    truth = np.convolve(rng.normal(size=6000), np.ones(40) / 40, mode="same") * 20.0
    est = np.roll(truth, shift) + rng.normal(scale=0.05, size=truth.size)
    a, b = _lag_rates(est, dt), _lag_rates(truth, dt)
    c = sig.correlate(a, b, mode="full", method="direct")
    lags = sig.correlation_lags(len(a), len(b), mode="full")
    keep = np.abs(lags) <= round(LAG_MAX_S / dt)
    expected = lags[keep][int(np.argmax(c[keep]))] * dt
    assert _Lags(truth, dt).lag(est) == pytest.approx(expected, abs=1e-15)
    assert expected == pytest.approx(shift * dt, abs=dt)
