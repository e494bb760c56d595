"""The truth of every force (issue 16, section 1): ``external_wrench_truth`` carries what the simulator applies apart
from the person at the handle, and ``compare`` scores its disturbance list against it (precision / recall)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ident.compare import compare_flight, format_report
from ident.compare import main as compare_main
from ident.events import Span
from ident.regress import flight_figures
from ident.score import (
    MATCH_SLACK_S,
    TRUE_FORCE_N,
    disturbance_score,
    external_force_spans,
    score_disturbances,
)
from palletrone_logs import FlightLog, load
from palletrone_logs.clikit import jsonable
from palletrone_logs.samples import sample_path
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.sim import SimResult
from replay.simlog import external_wrench, run_scenario, to_flight_log

PAPER = load_profile("paper")


def _run(name: str, duration: float | None = None) -> tuple[SimResult, FlightLog]:
    res = run_scenario(get_scenario(name), PAPER, seed=0, duration=duration)
    return res, to_flight_log(res, PAPER, name=name)  # every stream at the 1 kHz control rate


@pytest.fixture(scope="module")
def pulley() -> tuple[SimResult, FlightLog]:
    return _run("exp2-pulley")


@pytest.fixture(scope="module")
def gust() -> tuple[SimResult, FlightLog]:
    return _run("wind-gust")


def _force(log: FlightLog) -> np.ndarray:  # type: ignore[type-arg]
    return log["external_wrench_truth"].columns("fx", "fy", "fz")


# -- the stream ------------------------------------------------------------------------------------------------------


def test_the_pulley_tension_is_in_the_stream(pulley: tuple[SimResult, FlightLog]) -> None:
    res, log = pulley
    pul = get_scenario("exp2-pulley").pulley
    assert pul is not None and pul.mass == 1.0 and pul.drop == 0.73 and pul.direction == (1.0, 0.0, 0.0)
    # the scenario's definition (replay.sim.Pulley), recomputed here from the true motion: T = m_w (g - a_w) while
    # the weight has fallen less than `drop` (the vehicle's travel along the tether), a_w the vehicle's acceleration
    # along it over the previous step; 0 once the weight rests on the ground
    d = np.asarray(pul.direction)
    p, v = res.signals["position"], res.signals["velocity"]
    a_w = np.concatenate([[0.0], np.diff(v @ d) / PAPER.loop.dt])
    fallen = (p - p[0]) @ d
    tension = np.where(fallen < pul.drop, np.maximum(0.0, pul.mass * (PAPER.vehicle.gravity - a_w)), 0.0)
    f = _force(log)
    # the tether's force rotated into the body: its magnitude is the tension whatever the attitude
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), tension, atol=1e-9)
    pull = tension > 0
    t = res.t
    assert t[pull][0] == 0.0 and 1.4 < t[pull][-1] < 1.7  # released at 0 s, lands after 0.73 m (~1.56 s)
    assert not pull[t > t[pull][-1]].any()  # slack for good
    # issue 16 / sample_logs/README.md: the scenario applies m_w (g - a_w) ≈ 9.4 N (m_w g = 9.81 N less the
    # vehicle's acceleration toward the pulley); measured median 9.35 N over the pull
    assert np.median(f[pull, 0]) == pytest.approx(9.4, abs=0.1)
    assert f[pull, 0].max() <= pul.mass * PAPER.vehicle.gravity + 1e-12
    assert np.abs(f[:, 1:]).max() < 0.05  # along body +x: the vehicle stays nearly level and facing the pulley
    np.testing.assert_array_equal(log["external_wrench_truth"].columns("tx", "ty", "tz"), 0.0)  # at the CoM
    np.testing.assert_array_equal(log["human_wrench_truth"].columns("fx", "fy", "fz"), 0.0)  # no human


def test_the_gust_is_in_the_stream_and_the_push_is_not(gust: tuple[SimResult, FlightLog]) -> None:
    res, log = gust
    scenario = get_scenario("wind-gust")
    assert scenario.external is not None
    world = scenario.external(res.t)  # (N, 3) N world NED at the CoM: 10 N north 0.8-2.3 s, 6 N west 1.3-2.8 s
    f = _force(log)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), np.linalg.norm(world, axis=1), atol=1e-9)
    np.testing.assert_allclose(f, world, atol=0.05)  # nearly level, yaw ≈ 0: body ≈ world
    assert np.linalg.norm(f, axis=1).max() == pytest.approx(np.hypot(10.0, 6.0), abs=1e-6)
    assert np.all(f[(res.t < 0.8) | (res.t > 2.8)] == 0.0)  # the 10 N push at the handle (3.5-5 s) is not in it
    assert log["human_wrench_truth"]["fx"][(res.t > 4.0) & (res.t < 4.5)].min() > 9.9  # it is the human's


def test_the_force_is_rotated_into_the_body() -> None:
    # world NED forces at the CoM, seen from a vehicle facing east (yaw +90°) and one rolled right by 90° (body
    # FRD: north is on the left (-y) of the first; the second's +z (down) points west (world -y))
    world = np.array([[1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 3.0]])
    euler = np.array([[0.0, 0.0, np.pi / 2], [np.pi / 2, 0.0, 0.0], [0.0, 0.0, 0.3]])
    np.testing.assert_allclose(external_wrench(world, euler), [[0.0, -1.0, 0.0, 0, 0, 0], [0.0, 0.0, 2.0, 0, 0, 0],
                                                               [0.0, 0.0, 3.0, 0, 0, 0]], atol=1e-15)


@pytest.mark.parametrize(("name", "duration"), [("exp1-4dof", 4.0), ("ident-excitation", 7.0)])
def test_no_external_force_is_all_zeros(name: str, duration: float) -> None:
    # pushes at the handle only; ident-excitation also loads 2.93 kg of cargo at 6 s: a mass change, not in it
    _res, log = _run(name, duration)
    s = log["external_wrench_truth"]
    assert len(s) == len(log["imu"]) and s.channels == ("fx", "fy", "fz", "tx", "ty", "tz")
    np.testing.assert_array_equal(s.data, 0.0)
    score = disturbance_score(log, np.asarray(log["imu"].t_ns), [])
    assert score is not None and score.truth_spans == () and score.precision is None and score.recall is None


@pytest.mark.parametrize("suffix", [".mcap", ".db3", ".bag", ".csv", ".parquet"])
def test_every_writer_round_trips_the_stream(pulley: tuple[SimResult, FlightLog], tmp_path: Path,
                                             suffix: str) -> None:
    _res, log = pulley
    small = FlightLog({n: log[n] for n in ("imu", "external_wrench_truth")}, log.metadata)
    back = load(write(small, tmp_path / f"flight{suffix}"))
    a, b = small["external_wrench_truth"], back["external_wrench_truth"]
    assert b.channels == a.channels
    np.testing.assert_array_equal(b.t_ns, a.t_ns)
    np.testing.assert_array_equal(b.data, a.data)
    assert np.abs(b["fx"]).max() > 9.0  # not a stream of zeros


# -- the matching rule -----------------------------------------------------------------------------------------------


def test_true_spans_and_precision_recall_on_a_hand_made_case() -> None:
    dt = 0.01
    t = np.arange(0.0, 10.0, dt)
    mag = np.zeros_like(t)
    mag[(t >= 0.1) & (t < 0.4)] = 5.0  # before the detector settles (0.5 s): no span
    mag[(t >= 1.0) & (t < 2.0)] = 5.0  # span A
    mag[(t >= 3.0) & (t < 3.2)] = 6.0  # too short (0.2 s < 0.3 s): no span
    mag[(t >= 4.0) & (t < 4.6)] = 0.8 * TRUE_FORCE_N  # too weak: no span
    mag[(t >= 5.0) & (t < 7.0)] = 6.0  # span B, with a 0.1 s gap (closed)
    mag[(t >= 6.0) & (t < 6.1)] = 0.0
    mag[(t >= 8.0) & (t < 9.0)] = 8.0  # span C
    u = np.array([0.6, -0.8, 0.0])
    truth = external_force_spans(t, mag[:, None] * u, dt)
    assert [(s.t_start_s, s.t_end_s) for s in truth] == [
        pytest.approx((1.0, 1.99)), pytest.approx((5.0, 6.99)), pytest.approx((8.0, 8.99))]
    a, b, _c = truth  # A, B, C
    flags = [
        Span(1.1, 2.1),  # on A: a true positive, A hit
        Span(4.0, 4.5),  # on the weak force: a false alarm
        Span(6.99 + MATCH_SLACK_S - 0.01, 7.5),  # starts after B ends, within the slack: a true positive
        Span(6.99 + MATCH_SLACK_S + 0.01, 7.6),  # beyond the slack: a false alarm
    ]  # C is missed
    sc = score_disturbances(flags, truth)
    assert (sc.flagged, sc.true_positives, sc.false_alarms) == (4, 2, 2)
    assert (len(sc.truth_spans), sc.hits, sc.misses) == (3, 2, 1)
    assert sc.precision == pytest.approx(2 / 4) and sc.recall == pytest.approx(2 / 3)
    # one flag over two true spans: one true positive, two hits (precision counts flags, recall true spans)
    both = score_disturbances([Span(1.5, 5.5)], truth)
    assert (both.precision, both.recall) == (1.0, pytest.approx(2 / 3))
    # two flags on one true span: both true positives, one hit
    split = score_disturbances([Span(5.1, 5.5), Span(6.2, 6.8)], [b])
    assert (split.true_positives, split.hits, split.precision, split.recall) == (2, 1, 1.0, 1.0)
    # nothing flagged, nothing true: neither is defined (not a perfect score, not zero)
    empty = score_disturbances([], [])
    assert empty.precision is None and empty.recall is None
    assert score_disturbances([], [a]).recall == 0.0 and score_disturbances([Span(3.0, 3.5)], []).precision == 0.0


def test_the_score_of_the_gust(gust: tuple[SimResult, FlightLog]) -> None:
    _res, log = gust
    res = compare_flight(log, PAPER, ("dob",))
    rep = jsonable(res.summary.to_json())
    score = rep["disturbance_score"]
    assert score["true_spans"] == 1 and len(rep["disturbances"]) == 1
    (true,) = score["truth"]
    # |gust| >= 3 N from ~0.95 s (10 N x rising from 0.8 s over 0.4 s) to ~2.6 s (6 N y falling until 2.8 s)
    assert true["t_start_s"] == pytest.approx(0.95, abs=0.02) and true["t_end_s"] == pytest.approx(2.6, abs=0.02)
    assert (score["precision"], score["recall"], score["false_alarms"], score["misses"]) == (1.0, 1.0, 0, 0)
    text = format_report(rep)
    assert "disturbances vs external_wrench_truth: precision 1.00" in text and "recall 1.00" in text
    bare = FlightLog({n: s for n, s in log.items() if n != "external_wrench_truth"}, log.metadata)
    assert compare_flight(bare, PAPER, ("dob",)).summary.to_json()["disturbance_score"] is None


def test_compare_json_and_regress_figures_on_the_sample_flights(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    # the 2 s clip of wind-gust (rosbag2 sqlite3): the gust from 0.95 s to the end of the clip, flagged
    path = sample_path("wind-gust-2s.db3")
    assert compare_main([str(path), "--json", "--estimators", "dob"]) == 0
    score = json.loads(capsys.readouterr().out)["disturbance_score"]
    assert (score["precision"], score["recall"], score["true_spans"]) == (1.0, 1.0, 1)
    figs = flight_figures(load(path), PAPER, path).figures
    assert figs["compare.disturbance_score.precision"].value == 1.0
    assert figs["compare.disturbance_score.recall"].value == 1.0
    assert figs["compare.disturbance_score.true_spans"].value == 1
    assert figs["compare.disturbance_score.misses"].value == 0
    assert figs["compare.disturbance_score.false_alarms"].value == 0
    # without that truth (a real flight): no score, no figure
    log = load(path)
    bare = FlightLog({n: s for n, s in log.items() if n != "external_wrench_truth"}, log.metadata)
    assert not any(k.startswith("compare.disturbance_score") for k in flight_figures(bare, PAPER, path).figures)
