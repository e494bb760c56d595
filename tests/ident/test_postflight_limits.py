"""The post-flight residual's honest limits (issue 15): static offsets on a flight pushed nearly all of the time; the
what-if figure of the mass mismatch (item 1).

Truth (``human_wrench_truth``) is read here only to score; the estimators never see it.
"""

from __future__ import annotations

import numpy as np
import pytest

from ident.compare import compare_flight, format_report
from ident.estimators import FlightInputs, run_estimator
from ident.estimators.postflight import (
    MAX_OFFSET_ACCEL,
    MIN_QUIET_S,
    mass_corrected_onboard,
    residual_of,
    static_offsets,
)
from palletrone_logs import FlightLog, load
from palletrone_logs.samples import sample_path
from replay.flight import FlightAnalysis
from replay.params import apply_overrides, load_profile
from replay.scenarios import get_scenario
from replay.sim import simulate
from replay.simlog import to_flight_log
from tests.conftest import pushes_around_cargo

PAPER = load_profile("paper")
FORCES = ("fx", "fy", "fz")


@pytest.fixture(scope="module")
def tiled_cargo() -> FlightLog:
    """exp3-cargo's pushes repeated with their 12 s period for 72 s (250 Hz loop, seeded), as
    benchmarks/bench_review.py makes its 10-minute flight: pushed ~85 % of the time, 1.8 s of every 12 quiet."""
    params = apply_overrides(PAPER, ["loop.rate_hz=250"])
    sc = get_scenario("exp3-cargo")
    seconds = 72.0
    t = (np.arange(round(seconds * params.loop.rate_hz)) * params.loop.dt) % sc.duration
    res = simulate(params, seconds, human=sc.human(t), cargo=sc.cargo, cargo_events=sc.cargo_events, seed=0,
                   engine="numba")
    return to_flight_log(res, params, name="exp3-cargo-tiled-72s")


def test_a_push_nearly_always_on_is_not_removed_as_a_static_offset(tiled_cargo: FlightLog) -> None:
    # before: the residual's contact-free mask (judged against the segment's median) found 0.67 s at the push's
    # level and its median, f_x 7.06 N, was removed as a bias: the best estimate's f_x 6.9 N low throughout. The
    # DOBs' absolute mask has 5.5 s at the true 0.21 N (0.02 m/s² x 10.57 kg): measured 0.214 / -0.108 / 0.167 N
    flight = FlightAnalysis(tiled_cargo, PAPER)
    res = residual_of(flight)
    (seg,) = res.segments
    assert seg.offsets is not None and seg.offsets_mask == "dob"
    assert np.all(np.abs(seg.offsets[:3]) < 0.3), seg.offsets
    assert any("a push was taken for its level" in w for w in res.warnings), res.warnings
    out = run_estimator("zero-phase", FlightInputs(flight))
    s = tiled_cargo["human_wrench_truth"]
    keep = out.extra["edge"] == 0
    for j, ch in enumerate(FORCES):
        err = out.human[keep, j] - np.interp(flight.t_ns, s.t_ns, s[ch])[keep]
        assert abs(float(np.mean(err))) < 0.1, (ch, float(np.mean(err)))  # measured (before: -6.85 N on f_x)


def test_an_offset_above_an_accelerometer_bias_is_not_removed() -> None:
    # only the residual's mask usable (the DOBs' too short), its samples at a 7 N push: refused, with a warning
    n, dt, m = 2000, 0.004, 10.0
    force = np.tile([7.0, 0.1, 0.2], (n, 1))
    torque = np.zeros((n, 3))
    few = np.zeros(n, dtype=bool)
    few[: round(0.5 * MIN_QUIET_S / dt)] = True
    got = static_offsets(force, torque, {"residual": np.ones(n, dtype=bool), "dob": few}, dt, m)
    assert got.offsets is None and got.mask is None and "not removed" in got.warnings[0]
    # a bias-sized one is removed; f_z unbounded (the mass's error times g is there, or the cargo's weight with the
    # nominal mass)
    force[:, 0] = 0.9 * MAX_OFFSET_ACCEL * m
    force[:, 2] = 20.0
    got = static_offsets(force, torque, {"residual": np.ones(n, dtype=bool), "dob": few}, dt, m)
    assert got.offsets is not None and got.mask == "residual" and got.offsets[2] == pytest.approx(20.0)
    force[:, 1] = -1.1 * MAX_OFFSET_ACCEL * m  # f_y above it: refused
    assert static_offsets(force, torque, {"residual": np.ones(n, dtype=bool)}, dt, m).offsets is None


# -- item 1: the what-if figure of the mass mismatch -----------------------------------------------------------------

LOAD_AT = 3.0  # s


@pytest.fixture(scope="module")
def cargo_event() -> FlightLog:
    """Pushes before and after 2.93 kg of cargo is placed off-centre (0.1, 0.05, -0.25) m at 3 s; 250 Hz loop, every
    stream at it (seeded: tests.conftest.pushes_around_cargo)."""
    return pushes_around_cargo(250, LOAD_AT, 1.0, 7.0, 5, "what-if-cargo", engine="numba")


def test_the_mass_mismatch_explains_the_on_board_error_after_the_cargo(cargo_event: FlightLog) -> None:
    rep = compare_flight(cargo_event, PAPER, ("dob",)).report
    wi = rep["mass_what_if"]
    assert wi["onboard"] == "dob" and "1 - rmse_corrected^2 / rmse_onboard^2" in wi["definition"]
    before, after = wi["segments"]
    assert after["t_start_s"] == pytest.approx(LOAD_AT, abs=0.3) and after["corrected"]
    # before the cargo the nominal model is right: nothing explained, nothing changed (measured |x| <= 0.02)
    assert all(abs(v) < 0.05 for v in before["explained"].values()), before
    assert all(v < 0.05 for v in before["rms_N"].values()), before
    # after it: f_z's on-board error is the off-centre cargo's pitch torque read as a push through Eq. (8) — the
    # mass-corrected DOB's f_z error is back to the one before the cargo (measured: explains 0.84 of its squared
    # error, 2.38 N left against 2.47 before; f_x, f_y the cargo's inertia: 0.43, 0.48)
    assert after["explained"]["fz"] > 0.8, after
    assert after["rmse_corrected_N"]["fz"] < 1.2 * before["rmse_onboard_N"]["fz"], (before, after)
    assert after["rms_N"]["fz"] > 2.0 and after["explained"]["fx"] > 0.2 and after["explained"]["fy"] > 0.2
    assert "mass mismatch" in format_report(rep)
    # without truth: what the mismatch changes is the same figure, the shares are not known
    bare = FlightLog({n: s for n, s in cargo_event.items() if not n.endswith("_truth")}, cargo_event.metadata)
    wi0 = compare_flight(bare, PAPER, ("dob",)).report["mass_what_if"]
    assert wi0["explained"] is None and wi0["rms_N"] == pytest.approx(wi["rms_N"])


def test_the_mass_corrected_dob_is_the_dob_rerun_with_the_identified_mass() -> None:
    # exp3-cargo: one segment, the cargo centred (CoM offset below 0.1 mm): f_x, f_y equal the replay with
    # nominal.mass set to the identified mass (measured 1.8e-14 N); without a mass mismatch (exp1-4dof) the
    # correction is noise and explains nothing (measured 0.001 / 0.001 / 0.002 N, 0.000)
    log = load(sample_path("exp3-cargo.mcap"))
    flight = FlightAnalysis(log, PAPER)
    m = residual_of(flight).segments[0].mass_kg
    again = FlightAnalysis(log, apply_overrides(PAPER, [f"nominal.mass={m!r}"]))
    got = mass_corrected_onboard(flight)[:, :2]
    assert np.abs(got - again.replay.columns("human_fx", "human_fy")).max() < 1e-9
    wi = compare_flight(load(sample_path("exp1-4dof.mcap")), PAPER, ("dob",)).report["mass_what_if"]
    assert all(abs(v) < 0.01 for v in wi["explained"].values()), wi
    assert all(v < 0.01 for v in [*wi["rms_N"].values(), *wi["rms_Nm"].values()]), wi


# -- item 3: no lag from the actuators' log rate or an unidentified lag -----------------------------------------------


def _without(log: FlightLog, stream: str) -> FlightLog:
    return FlightLog({n: s for n, s in log.items() if n != stream}, log.metadata)


def test_actuators_logged_at_200_hz_are_filled_between_their_samples() -> None:
    # exp3-cargo (actuators and truth at 200 Hz, IMU and command at 1 kHz): linearly interpolated, the actuators'
    # aliased jitter left 0.070 / 0.028 / 0.031 N in zero-phase's human force, leading the truth by 1 / 2 / 3 ms;
    # filled by the identified lags: 0.013 / 0.008 / 0.010 N, 0 / -1 / -2 ms (a 1 kHz log of the same flight:
    # 0.010 / 0.008 / 0.009 N, 0 / -1 / -2 ms)
    res = compare_flight(load(sample_path("exp3-cargo.mcap")), PAPER, ("zero-phase",))
    e = res.report["estimators"]["zero-phase"]
    assert all(e["rmse_N"][c] < 0.03 for c in FORCES), e["rmse_N"]
    assert all(abs(v) <= 0.002 for v in e["lag_s"].values() if v is not None), e["lag_s"]
    assert "measured at 200 Hz, filled between the samples" in str(e["notes"]["wrench_source"])


def test_a_lag_the_flight_cannot_tell_comes_from_the_same_actuators() -> None:
    # exp3-cargo without its actuators: the IMU route cannot identify tz's lag (12 s, 0.95 s contact-free): with its
    # raw command tz led the truth by 53 ms (0.111 N·m); with fx / fy's servo lag (tz is 100 % servo-driven):
    # 0 ms, 0.005 N·m
    res = compare_flight(_without(load(sample_path("exp3-cargo.mcap")), "actuators"), PAPER, ("zero-phase",))
    e = res.report["estimators"]["zero-phase"]
    assert abs(e["lag_s"]["tz"]) <= 0.002 and e["rmse_Nm"]["tz"] < 0.02, (e["lag_s"], e["rmse_Nm"])
    assert any("tz: not identifiable" in w and "the lag of fx, fy used" in w for w in e["notes"]["warnings"])


# -- item 4: a gust or a tether is not the person's push ---------------------------------------------------------------


def test_a_gust_at_the_com_is_not_read_as_a_push() -> None:
    # wind-gust: a 10 N gust at the CoM (0.8-2.8 s), then a 10 N push at the handle; the timeline's disturbance
    # 1.01-2.66 s, grown to 0.86-2.73 s, goes to the external wrench: zero-phase's human f_x 4.45 -> 0.043 N RMSE
    # (f_y 2.67 -> 0.030); the external wrench keeps the gust
    res = compare_flight(load(sample_path("wind-gust.mcap")), PAPER, ("zero-phase", "kf-rts"))
    for est in ("zero-phase", "kf-rts"):
        e = res.report["estimators"][est]
        assert e["rmse_N"]["fx"] < 0.1 and e["rmse_N"]["fy"] < 0.1, (est, e["rmse_N"])
        (span,) = e["notes"]["disturbances"]
        assert span["moved"] and span["t_start_moved_s"] < 1.0 and span["t_end_moved_s"] > 2.6, span
    out = res.outputs["zero-phase"]
    moved = out.extra["disturbance"] == 1.0
    assert np.all(out.human[moved, :3] == 0.0) and np.abs(out.wrench[moved, 0]).max() > 9.0  # 10 N gust: external


def test_a_disturbance_across_a_push_stays_with_the_person(monkeypatch: pytest.MonkeyPatch) -> None:
    # a disturbance the event timeline flags in the middle of a push, planted: exp1-4dof pushes at the handle from
    # 0.88 to 1.91 s (its human_wrench_truth above 3 N; replay/scenarios.py _exp1), the span 1.3-1.5 s inside it. (The
    # sample flights' own such span, exp3-cargo's 4.3-4.7 s, is gone since the timeline's 0.5 s minimum span.) A push
    # goes on across it (the span's growth, limited to 0.3 s each way here instead of DIST_GROW_S's 1.5 s, ends inside
    # the push), so it is flagged (0.5), not moved to the external wrench
    import dataclasses

    import ident.estimators.postflight as postflight
    import ident.events as events

    monkeypatch.setattr(postflight, "DIST_GROW_S", 0.3)

    real = events.flight_events

    def planted(flight: FlightAnalysis) -> events.EventTimeline:
        d = events.Disturbance(1.3, 1.5, 0.2, 15.0, (15.0, 0.0, 0.0), None, None, "dob", events.MOMENT_REASON)
        return dataclasses.replace(real(flight), disturbances=[d])

    monkeypatch.setattr(events, "flight_events", planted)
    res = compare_flight(load(sample_path("exp1-4dof.mcap")), PAPER, ("zero-phase",))
    out = res.outputs["zero-phase"]
    (span,) = out.notes["disturbances"]
    assert not span["moved"] and "push across it" in str(span["why"])
    assert (out.extra["disturbance"] == 0.5).any() and not (out.extra["disturbance"] == 1).any()
    assert res.report["estimators"]["zero-phase"]["rmse_N"]["fx"] < 0.1  # the push kept: the person's force
