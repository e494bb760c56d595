"""The actuators' command-to-wrench dynamics from a flight (issue 15, item 2): :mod:`ident.actuators`.

The simulated plant's lags are set to values that are not the profile's (motor 25 ms, servo 70 ms against the
``paper`` profile's 40 / 50 ms), the flight identified with the ``paper`` profile and every truth stream removed, and
the figures judged against the plant's lags (the scorer's side: the test reads ``vehicle.rotors``, identification
does not). Which lag a wrench channel follows comes from the allocation at zero tilt (:func:`_set_lag`): the tilts
make ``fx``, ``fy`` and (through the arms) ``tz``, the thrusts ``fz``, ``tx`` and ``ty``. A channel's *effective*
first-order lag is that actuator's only to within the other's share at the operating point (a tilted rotor's thrust
moves ``fx`` too): measured within 6 % on the measured actuators (``fz`` 26.2-26.5 ms over seeds 1-3), which the
10 % bound below covers with room.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ident.actuators import (
    CHANNELS,
    MIN_COMMAND_STD,
    MIN_SNR,
    LagData,
    fit_lag,
    flight_actuator_dynamics,
    identify_actuator_dynamics,
    lag_response,
)
from ident.cli import format_report
from ident.compare import compare_flight
from ident.report import identify
from palletrone_logs import FlightLog, load
from palletrone_logs.clikit import jsonable
from palletrone_logs.samples import sample_path
from replay.blocks.allocation import allocation_matrix
from replay.flight import FlightAnalysis
from replay.params import apply_overrides, load_profile
from replay.scenarios import get_scenario
from replay.sim import simulate
from replay.simlog import run_scenario, to_flight_log

PAPER = load_profile("paper")
MOTOR_S, SERVO_S = 0.025, 0.070  # the plant's lags: not the profile's 0.040 / 0.050
PLANT = apply_overrides(PAPER, [f"vehicle.rotors.motor_time_constant={MOTOR_S}",
                                f"vehicle.rotors.servo_time_constant={SERVO_S}"])


def _set_lag(k: int) -> float:
    """The plant's lag (s) wrench channel ``k`` follows: the servos' where the allocation's row draws mostly on the
    tilt columns (``u_i,1 = F_i sin theta_i``, odd columns of A), else the motors'."""
    A = allocation_matrix(PAPER.vehicle.rotors)
    servo_share = float(np.sum(A[k, 0::2] ** 2) / np.sum(A[k] ** 2))
    return SERVO_S if servo_share > 0.5 else MOTOR_S


def _without(log: FlightLog, *names: str) -> FlightLog:
    return FlightLog([s for n, s in log.items() if n not in names and not n.endswith("_truth")], log.metadata)


@pytest.fixture(scope="module")
def flight() -> FlightLog:
    """ident-excitation (pushes, twists, cargo at 6 s) on the plant with the set lags, seed 1; streams as on the sample
    flights (imu and wrench_cmd at 1 kHz, actuators at 200 Hz); no truth."""
    log = to_flight_log(run_scenario(get_scenario("ident-excitation"), PLANT, seed=1), PLANT, aux_rate_hz=200)
    return _without(log)


def test_the_channels_follow_the_actuators_the_allocation_says() -> None:
    assert [_set_lag(k) for k in range(6)] == [SERVO_S, SERVO_S, MOTOR_S, MOTOR_S, MOTOR_S, SERVO_S]


def test_lags_recovered_from_the_measured_actuators(flight: FlightLog) -> None:
    dyn = identify_actuator_dynamics(FlightAnalysis(flight, PAPER))
    assert dyn.source == "actuators"
    for k, ch in enumerate(CHANNELS):
        c = dyn.channels[ch]
        assert c.identifiable, (ch, c.reason)
        assert c.tau_s is not None and c.dead_time_s is not None and c.tau_std_s is not None
        # measured (seed 1): 70.2 / 68.6 / 26.0 / 24.9 / 25.7 / 69.8 ms, dead times <= 0.9 ms, std 0.4-0.8 ms
        assert abs(c.tau_s - _set_lag(k)) <= 0.1 * _set_lag(k), (ch, c)
        assert c.dead_time_s <= 0.002, (ch, c)
        assert c.tau_std_s < 0.002, (ch, c)


def test_lags_recovered_from_the_imu_without_the_actuators(flight: FlightLog) -> None:
    dyn = identify_actuator_dynamics(FlightAnalysis(_without(flight, "actuators"), PAPER))
    assert dyn.source == "imu"
    ok = [ch for ch in CHANNELS if dyn.channels[ch].identifiable]
    # measured (seed 1): fx 69.4 ± 0.4, fy 69.1 ± 0.7, fz 25.9 ± 0.6, tx 24.1 ± 4.7, ty 26.4 ± 3.0 (+ 2.9) ms from
    # 1.8 s of contact-free samples; tz not identifiable (its standard error above 5 ms)
    assert {"fx", "fy", "fz"} <= set(ok), {ch: dyn.channels[ch].reason for ch in CHANNELS}
    for k, ch in enumerate(CHANNELS):
        c = dyn.channels[ch]
        if not c.identifiable:
            assert c.tau_s is None and c.dead_time_s is None and c.reason
            continue
        assert c.tau_s is not None and c.dead_time_s is not None
        assert c.tau_std_s is not None and c.dead_time_std_s is not None
        # within the mixture's 10 % or three of its own standard errors (ty: 1.4 ms off, 0.5 sigma)
        assert abs(c.tau_s - _set_lag(k)) <= max(0.1 * _set_lag(k), 3 * c.tau_std_s), (ch, c)
        assert c.dead_time_s <= max(0.002, 3 * c.dead_time_std_s), (ch, c)
    for ch in ("fx", "fy"):  # the servos' channels, well excited: measured within 1.3 %
        tau = dyn.channels[ch].tau_s
        assert tau is not None and abs(tau - SERVO_S) <= 0.05 * SERVO_S


def test_a_flight_without_excitation_is_not_identifiable() -> None:
    """An ideal hover: no person, no sensor noise, so the command moves by rounding only (~1e-13 N): every channel of
    either route says so, and the report has no number for it."""
    log = _without(to_flight_log(simulate(PLANT, 3.0, ideal_sensors=True, seed=0), PLANT, aux_rate_hz=200))
    for lg, source in ((log, "actuators"), (_without(log, "actuators"), "imu")):
        dyn = identify_actuator_dynamics(FlightAnalysis(lg, PAPER))
        assert dyn.source == source and not dyn.identified
        for ch, c in dyn.channels.items():
            assert not c.identifiable and "no excitation" in (c.reason or ""), (ch, c)
            assert f"{MIN_COMMAND_STD:g}" in (c.reason or "")
        js = jsonable(dyn.to_json())
        for ch in CHANNELS:
            e = js["channels"][ch]
            assert e["identifiable"] is False and e["source"] == source
            assert all(e[k] is None for k in ("tau_s", "dead_time_s", "tau_std_s", "dead_time_std_s"))


def test_hover_torques_from_the_imu_are_not_identifiable() -> None:
    """A hover with the sensors' noise and no person: the torque command moves by ~0.02-0.07 N·m, about the gyro
    derivative's noise (measured excitation SNR 0.15-0.47 against MIN_SNR 2): too little to tell a lag."""
    log = _without(to_flight_log(simulate(PLANT, 4.0, seed=0), PLANT, aux_rate_hz=200), "actuators")
    dyn = identify_actuator_dynamics(FlightAnalysis(log, PAPER))
    for ch in ("tx", "ty", "tz"):
        c = dyn.channels[ch]
        assert not c.identifiable and c.tau_s is None, (ch, c)
        assert c.excitation_snr < MIN_SNR


def test_the_fit_recovers_a_known_lag_and_its_uncertainty() -> None:
    """The fitter alone: a band-limited command (0-15 Hz) through tau = 33 ms and d = 7 ms sample by sample (what
    :func:`lag_response` applies), with white noise of 5 % of the response's std; fitted on 10 ms block means.
    Measured: 32.92 and 6.91 ms (the delay interpolated between block means: 0.09 ms), standard errors 0.03 and
    0.01 ms."""
    from scipy.signal import butter, sosfilt

    rng = np.random.default_rng(7)
    dt, n, B = 1e-3, 30_000, 10
    u = sosfilt(butter(2, 15.0, fs=1 / dt, output="sos"), rng.normal(0.0, 5.0, n))
    y = lag_response(u, 0.033, 0.007, dt)
    y = y + rng.normal(0.0, 0.05 * float(np.std(y)), n)
    M = (n - 1) // B
    ub = u[1 : 1 + M * B].reshape(M, B)  # each block's samples
    yb = y[1 : 1 + M * B].reshape(M, B).mean(axis=1)
    idx = np.arange(50, M)
    c = fit_lag(LagData(yb, ub, idx, np.zeros(len(idx), dtype=np.intp), dt))
    assert c.identifiable and c.tau_s is not None and c.dead_time_s is not None
    assert c.tau_std_s is not None and c.dead_time_std_s is not None
    assert abs(c.tau_s - 0.033) < max(5e-4, 4 * c.tau_std_s)
    assert abs(c.dead_time_s - 0.007) < max(5e-4, 4 * c.dead_time_std_s)
    assert c.tau_std_s < 1e-3 and math.isclose(c.gain, 1.0, rel_tol=0.02)


def test_the_report_carries_the_lags() -> None:
    log = load(sample_path("wind-gust-2s.db3"))
    rep = jsonable(identify(log, PAPER, ignore_quality=True))
    dyn = rep["actuator_dynamics"]
    assert dyn["source"] == "actuators" and dyn["rate_hz"] == pytest.approx(100.0)
    assert list(dyn["channels"]) == list(CHANNELS)
    keys = {"tau_s", "dead_time_s", "tau_std_s", "dead_time_std_s", "source", "identifiable", "reason"}
    for ch, e in dyn["channels"].items():
        assert keys <= set(e), ch
        assert (e["tau_s"] is None) == (not e["identifiable"]), ch
    assert any(e["identifiable"] for e in dyn["channels"].values())
    line = next(x for x in format_report(sample_path("wind-gust-2s.db3"), rep).splitlines() if "actuator lag" in x)
    assert "from actuators" in line and all(f"{ch} " in line for ch in CHANNELS)


def test_zero_phase_applies_the_identified_lags_without_measured_actuators() -> None:
    """ident-excitation with the actuators stream removed: zero-phase's applied wrench is the command through the
    lags the IMU gave. Measured RMSE against human_wrench_truth (the scorer's): fx / fy / fz 0.067 / 0.043 / 0.108 N,
    against 1.417 / 0.771 / 1.351 N with the raw command (and 0.012 / 0.010 / 0.055 N from the measured
    actuators)."""
    log = load(sample_path("ident-excitation.mcap"))
    fa = FlightAnalysis(FlightLog([s for n, s in log.items() if n != "actuators"], log.metadata), PAPER)
    res = compare_flight(fa, None, ("zero-phase",))
    e = res.report["estimators"]["zero-phase"]
    assert not e.get("error"), e
    assert all(e["rmse_N"][c] < 0.2 for c in ("fx", "fy", "fz")), e["rmse_N"]
    source = res.outputs["zero-phase"].notes["wrench_source"]
    assert "identified lag" in str(source) and "fx" in str(source)
    # the same lags the report shows (one identification per flight)
    dyn = flight_actuator_dynamics(fa)
    assert dyn.source == "imu" and dyn.channels["fx"].identifiable


def test_without_a_command_there_is_nothing_to_lag() -> None:
    # exp3-cargo without wrench_cmd: the applied wrench is then the measured actuators' own (replay.estimate)
    log = load(sample_path("exp3-cargo.mcap"))
    dyn = identify_actuator_dynamics(FlightAnalysis(_without(log, "wrench_cmd"), PAPER))
    assert not dyn.identified
    assert all("no command logged" in (c.reason or "") for c in dyn.channels.values())
