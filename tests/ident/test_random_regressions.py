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
* Random flights 21 and 34: a vertical push held 2-3 s set its segment's static level (7-12 % of mass).
* Random flights 44 and 110: a downdraft running into a cargo event left a phantom cargo segment.
* Random flights 0, 22 and 23: the force balance took the commanded wrench (0.6-0.9 % off the rotors' in hover) and
  the accelerometer's z bias as mass (0.15-0.9 %).
* Random flight 89: downdrafts filling a segment made its mass (8.6 %) with no warning; random flight 2: a gust along
  the handle's line missed with no warning; a boundary whose step builds up had no warning.
"""

from __future__ import annotations

import functools
import re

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


def _segment_errors(seed: int) -> list[tuple[float, float]]:
    """Per true mass segment (after the filters' first 0.5 s) of a random flight: (relative error of the identified
    segment overlapping it most, its true mass kg)."""
    log, spec = _flight(seed)
    fa = FlightAnalysis(log, load_profile("paper"))
    t0 = (int(fa.t_ns[0]) - T0_NS) * 1e-9
    segs = flight_mass(fa).segments
    out = []
    for ts in spec.segments:
        if ts.end_s <= 0.5:
            continue
        over = [max(0.0, min(ts.end_s, s.t_end_s + t0) - max(ts.start_s, s.t_start_s + t0)) for s in segs]
        m = segs[int(np.argmax(over))].mass_kg
        out.append((abs(m - ts.mass_kg) / ts.mass_kg, ts.mass_kg))
    return out


@pytest.mark.parametrize("seed", [21, 34])
def test_a_held_vertical_push_is_not_mass(seed: int) -> None:
    # 21: an 11.2 N push down held 6.8-9.6 s in the cargo segment 5.5-10.3 s (was 12 % heavy); 34: 7.6 N up held
    # 1.7-4.8 s in the segment 0-6.3 s (7 % light). Once held, the push is no contact to the contact mask, and the
    # segment's median of its contact-free samples was the hold's: the static level is the one it returns to
    _log, spec = _flight(seed)
    assert any(e.kind == "push" and e.label == "z" for e in spec.events)
    for err, m in _segment_errors(seed):
        assert err <= 0.005, f"segment of {m:.3f} kg off by {err:.2%}"


@pytest.mark.parametrize(("seed", "downdraft_s"), [(44, (14.4, 19.3)), (110, (17.5, 21.4))])
def test_a_downdraft_into_a_cargo_event_is_no_cargo(seed: int, downdraft_s: tuple[float, float]) -> None:
    # a 3.2-3.3 N downdraft that ran into a cargo load (44: loaded 0.2 s after it ended; 110: during it) left a
    # phantom cargo segment: its step built up, not at once as cargo placed steps
    found, true = _boundaries(seed)
    assert all(any(abs(b - t) <= 0.5 for t in true) for b in found), (found, true)
    assert all(any(abs(b - t) <= 0.3 for b in found) for t in true if t >= 0.5), (found, true)
    log = _flight(seed)[0]
    fa = FlightAnalysis(log, load_profile("paper"))
    t0 = (int(fa.t_ns[0]) - T0_NS) * 1e-9
    steps = [r for r in flight_mass(fa).reverted if r.ran_into_cargo]
    assert len(steps) == 1 and downdraft_s[0] - 0.5 <= steps[0].t_start_s + t0 <= downdraft_s[1]
    dist = flight_events(fa).disturbances
    assert any(d.t_start_s <= steps[0].t_end_s and steps[0].t_start_s <= d.t_end_s for d in dist)


def test_a_step_that_builds_up_is_not_confirmed_as_cargo() -> None:
    from ident.mass import BOUNDARY_UNCONFIRMED, Segment, _boundary_warnings

    t = np.arange(4000) * 1e-3
    segs = [Segment(0.0, 1.999, 8.0, 0.01), Segment(2.0, 3.999, 8.5, 0.01)]
    at_once = np.where(t < 2.0, 8.0, 8.5)
    built_up = 8.0 + 0.5 * np.clip((t - 1.8) / 0.4, 0.0, 1.0)  # a downdraft rising over 0.4 s
    assert _boundary_warnings(segs, [0, 2000, 4000], at_once, t) == []
    said = _boundary_warnings(segs, [0, 2000, 4000], built_up, t)
    assert len(said) == 1 and said[0].startswith(BOUNDARY_UNCONFIRMED.format(t=2.0))


def test_a_lighter_level_between_downdrafts_makes_the_mass_uncertain() -> None:
    # random flight 89: downdrafts 0.1-4.2 s (6.2 N) and 6.3-10.5 s (9.0 N) fill the first segment, whose mass is
    # then theirs (8.8 % heavy); the quiet hover between them looks like a lift that came back
    log = _flight(89)[0]
    said = [w for w in identify_flight(FlightAnalysis(log, load_profile("paper"))).warnings
            if w.startswith("mass of segment 0 ") and "uncertain" in w]
    assert said, "no warning that segment 0's mass may hold a downward force"


def test_a_force_along_the_handle_line_is_said_not_judged() -> None:
    # random flight 2: a 6.6 N gust mostly along body x 13.2-18.2 s, whose moment about the CoM a push at the
    # handle (on the body x axis through the CoM) would share: no rule can tell them apart, and none flagged it
    log, _spec = _flight(2)
    fa = FlightAnalysis(log, load_profile("paper"))
    timeline = flight_events(fa)
    t0 = (int(fa.t_ns[0]) - T0_NS) * 1e-9
    spans = [tuple(float(x) for x in re.findall(r"at (-?[\d.]+)-(-?[\d.]+) s", w)[0])
             for w in timeline.warnings if w.startswith("disturbances not judged")]
    assert any(a + t0 <= 17.8 and b + t0 >= 13.5 for a, b in spans), spans
    assert all(w in identify_flight(fa).warnings for w in timeline.warnings)


@pytest.mark.parametrize("seed", [0, 22, 23])
def test_the_mass_is_the_rotors_thrust_over_the_unbiased_specific_force(seed: int) -> None:
    # 22, 23: the commanded wrench was 0.6-0.9 % off the measured actuators' in steady hover (masses that light);
    # 0: an accelerometer z bias of 0.084 m/s² (x 2.8 the profile's) read as 0.86 % more mass. The force balance
    # now takes the measured actuators' wrench and the z bias estimated from the flight's velocity and attitude
    for err, m in _segment_errors(seed):
        assert err <= 0.002, f"segment of {m:.3f} kg off by {err:.2%}"


def test_the_accelerometer_bias_comes_from_the_flight() -> None:
    from ident.mass import accel_bias_z, flight_signals

    log, spec = _flight(0)
    fa = FlightAnalysis(log, load_profile("paper"))
    s = flight_signals(fa)
    true = fa.params.sensors.accel_bias[2] * spec.vehicle.bias_factors[0]  # the plant's, for scoring only
    got, se = accel_bias_z(fa, s, fa.params.vehicle.gravity)
    assert got == pytest.approx(true, abs=0.01)
    assert 0 < se < 0.01
