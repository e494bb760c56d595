"""The flight's own clock (issue 13 item 1): the replay discretizes at the rate the IMU was recorded at.

Reference values: the on-board estimates a simulated flight logged (the simulator steps the same blocks at its own
``loop.rate_hz``), and the continuous first-order Q_t = 15/(s + 15) of Table I, whose step response has the time
constant 1/15 s whatever the sample rate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import FlightLog, LogMetadata, Provenance, Stream, load
from palletrone_logs.schema import STREAMS
from replay.cli import main as replay_main
from replay.estimate import estimate
from replay.flight import GAP_FACTOR, FlightAnalysis, derive_velocity, flight_clock
from replay.params import apply_overrides, load_profile
from tests.reference import REPLAY_MATCH


@pytest.mark.parametrize("rate", [200, 250, 500])
def test_a_flight_simulated_at_another_rate_replays_to_its_onboard_estimate(tmp_path: Path, rate: int) -> None:
    """Simulated at ``rate`` Hz and replayed with the 1 kHz profile, *without* ``--set loop.rate_hz``: the replay
    runs at the log's rate and reproduces the on-board estimate (before: max_rel_deviation 0.92 at 200 Hz)."""
    out = tmp_path / f"f{rate}.mcap"
    assert replay_main(["simulate", "exp3-cargo", "-o", str(out), "--set", f"loop.rate_hz={rate}",
                        "--duration", "3"]) == 0
    res = estimate(load(out), load_profile("paper"))
    assert res.max_rel_deviation is not None and res.max_rel_deviation <= REPLAY_MATCH
    said = [w for w in res.warnings if "recorded at" in w]
    assert said and f"{rate} Hz" in said[0] and "1000 Hz" in said[0]  # which rate was used, and the profile's


def test_a_1khz_flight_keeps_the_profile_rate_without_a_warning() -> None:
    from palletrone_logs.samples import sample_path

    flight = FlightAnalysis(load(sample_path("exp3-cargo.mcap")), load_profile("paper"))
    assert flight.clock.rate_hz == 1000.0 and not flight.clock.from_log
    assert flight.params is flight.profile  # the profile itself: bit for bit the replay of before
    assert not [w for w in flight.warnings if "recorded at" in w]


def _step_flight(rate: float, jitter: float, seconds: float = 3.0, seed: int = 3, gap_s: float = 0.0) -> FlightLog:
    """Hover with a 1 m/s² forward specific force from t = 1 s: IMU and ``wrench_cmd`` (hover wrench) on the same
    stamps, intervals ``(1 + U(-jitter, jitter)) / rate``; an optional gap of ``gap_s`` at 2 s."""
    rng = np.random.default_rng(seed)
    n = round(seconds * rate)
    dt = (1.0 + rng.uniform(-jitter, jitter, n)) / rate
    t_s = np.concatenate([[0.0], np.cumsum(dt[1:])])
    if gap_s:
        t_s[t_s > 2.0] += gap_s
    t = (t_s * 1e9).astype(np.int64)
    p = load_profile("paper")
    imu = np.zeros((n, 6))
    imu[:, 2] = -p.vehicle.gravity
    imu[t_s >= 1.0, 0] = 1.0
    wc = np.zeros((n, 6))
    wc[:, 2] = -p.nominal.mass * p.vehicle.gravity
    return FlightLog([Stream("imu", t, imu, STREAMS["imu"].channels[:6], Provenance("/imu")),
                      Stream("wrench_cmd", t, wc, STREAMS["wrench_cmd"].channels, Provenance("/wrench_cmd"))],
                     LogMetadata("step", "memory", "test"))


def _time_constant(flight: FlightLog, m_bar: float) -> float:
    """Of the forward force DOB's step response: the slope of -ln(1 - y) against time over 0.1-0.9 of the step."""
    res = estimate(flight, load_profile("paper"))
    t = (res.table["t_ns"].to_numpy() - flight["imu"].t_ns[0]) * 1e-9
    y = res.table["dob_fx"].to_numpy() / m_bar  # E_f,x = Q_t (m_bar f_x - F_x): m_bar (1 - exp(-t/tau))
    k0 = int(np.searchsorted(t, 1.0))
    sel = (y > 0.1) & (y < 0.9) & (np.arange(len(t)) >= k0)
    slope, _ = np.polyfit(t[sel] - t[k0], -np.log(1.0 - y[sel]), 1)
    return float(1.0 / slope)


@pytest.mark.parametrize("rate", [200.0, 500.0])
def test_timing_jitter_keeps_the_dob_bandwidth(rate: float) -> None:
    """±20 % timing jitter: the translational DOB's step response still has Table I's time constant 1/15 s
    (within 5 %); at the profile's 1 kHz instead of the log's rate it would be 2-5 times too slow."""
    m_bar = load_profile("paper").nominal.mass
    tau = _time_constant(_step_flight(rate, 0.2), m_bar)
    assert tau == pytest.approx(1.0 / 15.0, rel=0.05)
    assert _time_constant(_step_flight(rate, 0.0), m_bar) == pytest.approx(1.0 / 15.0, rel=0.05)


def test_the_clock_reads_the_mean_interval_and_names_gaps() -> None:
    log = _step_flight(500.0, 0.2, gap_s=0.5)
    clock = flight_clock(np.asarray(log["imu"].t_ns), 1000.0)
    assert clock.rate_hz == pytest.approx(500.0, rel=0.01)  # the gap is not part of the rate
    assert clock.gaps == 1 and clock.largest_gap_s == pytest.approx(0.5, abs=0.01)
    assert clock.jitter == pytest.approx(0.4 / np.sqrt(12), rel=0.15)  # std of U(-0.2, 0.2) relative to the mean
    assert any("gap" in w and f"{GAP_FACTOR:g} sample periods" in w for w in clock.warnings)
    res = estimate(log, load_profile("paper"))
    assert any("gap" in w for w in res.warnings)


def test_an_explicit_loop_rate_equal_to_the_log_is_used_silently() -> None:
    log = _step_flight(250.0, 0.0)
    params = apply_overrides(load_profile("paper"), ["loop.rate_hz=250"])
    flight = FlightAnalysis(log, params)
    assert flight.params.loop.rate_hz == 250.0 and not flight.clock.warnings


def test_derived_velocity_is_the_derivative_of_a_jittered_pose() -> None:
    """The local line through the pose samples, on their own jittered stamps: the analytic derivative of a
    0.5 Hz swing of ±3.1 m/s to within 1 cm/s (noise-free), with no lag."""
    rng = np.random.default_rng(1)
    t_s = np.cumsum(np.full(1000, 0.01) * (1 + rng.uniform(-0.2, 0.2, 1000)))
    w = 2 * np.pi * 0.5
    pos = np.column_stack([np.sin(w * t_s), 0.3 * t_s**2, np.zeros_like(t_s)])
    v = derive_velocity((t_s * 1e9).astype(np.int64), pos, window_s=0.06)
    inner = slice(5, -5)
    assert np.max(np.abs(v[inner, 0] - w * np.cos(w * t_s[inner]))) < 1e-2
    assert np.max(np.abs(v[inner, 1] - 0.6 * t_s[inner])) < 1e-6  # exact for a constant acceleration
    assert np.all(np.isfinite(v))
    v = derive_velocity((t_s * 1e9).astype(np.int64), pos)  # the default 0.15 s: a 0.5 Hz swing is well inside it
    assert np.max(np.abs(v[20:-20, 0] - w * np.cos(w * t_s[20:-20]))) < 0.05
    assert np.max(np.abs(v[:, 1] - 0.6 * t_s)) < 1e-6  # the ends too (one-sided parabolas)
