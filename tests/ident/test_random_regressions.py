"""Regression tests for the failures the accuracy benchmark found on random flights (issue 16, section 3;
``benchmarks/bench_accuracy.py``). Each fails on the code before its fix.

* Random flights 7 and 8 (the IMU at 100 Hz): the first mass segment's force balance had fewer than 300 entries, so
  ``ident.mass._ls`` gave it no standard error, the segment was merged into the next one and the cargo event between
  them was lost.
* Random flights 33 and 39: cargo loaded and unloaded 4-5 s later was taken for a vertical force that reverted
  (``ident.mass.REVERT_S``), and both cargo events lost; a downdraft (flight 10) must still be one.
* Random flight 125: a downdraft whose mass step had a change point inside it (two segments off the same way)
  was not taken for a step that came back: two phantom cargo events.
* Random flight 3: a downdraft in a long cargo segment set the segment's static level (its samples are contact
  free), and the rest of the segment was flagged as three disturbances of minus the downdraft.
* Random flights 25 and 43: a push's slow release (25) or its rise (43) flagged as a disturbance for ~0.4 s: the
  force DOB's estimate (first order, 15 rad/s) and the torque DOB's (second order, 10 rad/s) follow the same push
  with different lags, so for a moment the force lacks its handle moment.
* Random flight 10: an inertia fitted on little excitation (SNR 5.9) was reported identifiable 28 % off.
* The IMU logged at a divisor of the loop rate, or a logger stall: no replay can reproduce the on-board estimate;
  the product now says so in its warnings (``replay.estimate.onboard_limits``).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from ident.events import flight_events
from ident.inertia import flight_inertia
from ident.mass import _ls, flight_mass
from ident.report import identify_flight
from ident.score import disturbance_score
from palletrone_logs import FlightLog
from replay.estimate import ONBOARD_LIMIT, onboard_limits
from replay.flight import FlightAnalysis
from replay.params import load_profile
from replay.randomflight import FlightSpec, simulate_random
from replay.simlog import T0_NS

DURATION_S = 30.0


@functools.cache
def _flight(seed: int) -> tuple[FlightLog, FlightSpec]:
    return simulate_random(seed, duration=DURATION_S)


def _boundaries(seed: int) -> tuple[list[float], list[float]]:
    """The identified mass boundaries and the true cargo event times (s from the start) of a random flight."""
    log, spec = _flight(seed)
    fa = FlightAnalysis(log, load_profile("paper"))
    t0 = (int(fa.t_ns[0]) - T0_NS) * 1e-9  # the segments' times are from the first IMU sample
    found = [s.t_start_s + t0 for s in flight_mass(fa).segments[1:]]
    return found, [e.start_s for e in spec.events if e.kind in ("load", "unload")]


def test_least_squares_has_an_error_on_few_entries() -> None:
    rng = np.random.default_rng(0)
    phi = rng.normal(-9.8, 0.1, 150)  # 50 samples of a 3-axis force balance: 0.5 s of a 100 Hz IMU
    m, se = _ls(phi, 8.0 * phi + rng.normal(0.0, 0.5, 150))
    assert abs(m - 8.0) < 0.05
    assert np.isfinite(se) and 0 < se < 0.05


@pytest.mark.parametrize("seed", [7, 8])
def test_cargo_event_after_a_short_first_segment_at_a_low_imu_rate(seed: int) -> None:
    found, true = _boundaries(seed)
    assert true, "the flight has cargo events"
    for t in true:
        assert any(abs(b - t) <= 0.3 for b in found), f"cargo event at {t:.2f} s not found (boundaries {found})"


@pytest.mark.parametrize("seed", [33, 39])
def test_cargo_on_board_for_less_than_the_revert_time_is_cargo(seed: int) -> None:
    found, true = _boundaries(seed)
    assert len(true) == 2 and true[1] - true[0] < 5.0  # loaded, then unloaded within REVERT_S
    for t in true:
        assert any(abs(b - t) <= 0.3 for b in found), f"cargo event at {t:.2f} s not found (boundaries {found})"


def test_a_downdraft_is_still_no_cargo() -> None:
    log, spec = _flight(10)  # a 4.5 N downdraft 3.9-6.7 s, rise and release 0.23 s; no cargo
    assert not [e for e in spec.events if e.kind in ("load", "unload")]
    fa = FlightAnalysis(log, load_profile("paper"))
    mass = flight_mass(fa)
    assert len(mass.segments) == 1
    assert any(3.5 <= r.t_start_s <= 4.5 for r in mass.reverted)


def _limits(seed: int) -> list[str]:
    return [w for w in identify_flight(FlightAnalysis(_flight(seed)[0], load_profile("paper"))).warnings
            if ONBOARD_LIMIT in w]


def test_imu_at_a_divisor_is_said() -> None:
    log, spec = _flight(8)  # loop 500 Hz, IMU every 5th sample
    assert spec.timing.imu_every == 5 and spec.timing.drop is None
    said = _limits(8)
    assert len(said) == 1 and "1/5 of the controller's rate" in said[0]
    fa = FlightAnalysis(log, load_profile("paper"))
    assert fa.replay.max_rel_deviation is not None and fa.replay.max_rel_deviation > 1e-6
    assert said[0] in fa.replay.warnings  # palletrone-replay estimate says it too


def test_a_logger_stall_is_said() -> None:
    spec = _flight(2)[1]  # 1 kHz, every vehicle stream dropped 0.89 s from 7.67 s
    assert spec.timing.imu_every == 1 and spec.timing.drop is not None and spec.timing.drop.streams == "all"
    said = _limits(2)
    assert len(said) == 1 and "gap" in said[0] and "from 7.6" in said[0]


def test_a_flight_the_replay_reproduces_says_nothing() -> None:
    log, spec = _flight(9)  # 1 kHz, the IMU at the loop rate, no drop
    assert spec.timing.imu_every == 1 and spec.timing.drop is None
    assert onboard_limits(log) == []
    fa = FlightAnalysis(log, load_profile("paper"))
    assert fa.replay.max_rel_deviation is not None and fa.replay.max_rel_deviation <= 1e-6


def test_a_downdraft_does_not_set_the_static_level() -> None:
    log = _flight(3)[0]  # a 6.5 N downdraft 5.6-9.0 s inside the cargo segment 4.0-18.2 s
    fa = FlightAnalysis(log, load_profile("paper"))
    score = disturbance_score(log, fa.t_ns, flight_events(fa).disturbances)
    assert score is not None and len(score.truth_spans) == 1
    assert score.flagged == 1 and score.true_positives == 1 and score.hits == 1


def test_an_inertia_on_little_excitation_is_not_identifiable() -> None:
    log, spec = _flight(10)  # one segment; J_xx excited to SNR ~6 only, fitted 28 % low
    fa = FlightAnalysis(log, load_profile("paper"))
    r = flight_inertia(fa, 0)
    true = spec.segments[0].inertia_kgm2
    for k in range(3):
        if r.identifiable[k]:
            J = r.J_diag[k]
            assert J is not None and abs(J - true[k][k]) / true[k][k] <= 0.10, (k, J, true[k][k])
    assert not r.identifiable[0] and r.J_diag[0] is None


@pytest.mark.parametrize("seed", [25, 43])
def test_a_push_is_not_a_disturbance_while_the_dobs_lags_differ(seed: int) -> None:
    log, spec = _flight(seed)  # pushes at the handle and cargo only: nothing external
    assert not [e for e in spec.events if e.kind in ("gust", "pull")]
    fa = FlightAnalysis(log, load_profile("paper"))
    assert flight_events(fa).disturbances == []


def test_a_downdraft_in_two_levels_is_still_no_cargo() -> None:
    log, spec = _flight(125)  # cargo on board throughout; a 9.8 N downdraft 21.1-23.5 s, then a push x
    assert not [e for e in spec.events if e.kind in ("load", "unload")]
    mass = flight_mass(FlightAnalysis(log, load_profile("paper")))
    assert len(mass.segments) == 1
    assert any(20.5 <= r.t_start_s <= 21.5 for r in mass.reverted)
