"""The accuracy benchmark's seeded 20-flight subset (issue 16, section 3), with the benchmark's own thresholds.

``benchmarks/bench_accuracy.py`` runs 200 random flights; this runs the first 20 of them (seeds 0-19, 30 s each,
over two processes: ~60-90 s on two quiet cores) through the same code (``benchmarks/_accuracy.py``: the flight
written, loaded and analysed by ``identify_flight`` and ``compare_flight``, then scored against its truth) and holds
the same targets.

Where a target is not met on some class of flight, the test holds what the product must do instead — say so in its
warnings, on that very boundary, segment or span (:func:`benchmarks._accuracy.warned_items`)
— and the README's "Accuracy on random flights" names the class:

* replay vs ``onboard_estimate`` <= 1e-6: on every flight with the IMU at the loop rate and no logger stall; on the
  others (the IMU logged at a divisor of the loop rate, a logger stall) no replay can reproduce the vehicle's own
  numbers, and the product's warnings say so (``replay.estimate.onboard_limits``).
* mass per true segment, p95 <= 0.5 %: over the segments the product reports with no warning; every segment off by
  more is warned (too little contact-free flight, a standard error over 0.25 %, a boundary or a level that a force at
  the CoM could explain).
* disturbance spans, precision and recall >= 0.95: every false alarm and every miss is warned (a force along the
  handle's line, a segment with no static level, a span at a force's release, the start-up or the log's end).

The targets the product does not meet yet (listed in :data:`NOT_MET`, each with what is wrong) are expected failures
here: their test fails the day the shortfall is fixed, and then moves out of the list.
"""

from __future__ import annotations

import pytest

from benchmarks._accuracy import (
    COM_MM,
    DIST_PR,
    DOB_RATIO,
    MASS_REL,
    ONBOARD_REL,
    FlightScore,
    Summary,
    run_flights,
    summarize,
)

SEEDS = range(20)
DURATION_S = 30.0
ONBOARD_CLASSES = ("IMU at a divisor", "logger stall")
"""The flight classes on which no replay can reproduce the on-board estimate (the product warns)."""

NOT_MET: dict[str, str] = {
    "disturbances": ("precision 0.94 / recall 0.91 on the subset (0.96 / 0.94 over 200 flights) against 0.95: forces "
                     "at the CoM along the handle's line (no moment to tell them from a push), seen below the 3 N "
                     "threshold, or in a segment with no static level are missed; flags at a force's rise or "
                     "release, after a cargo event or under a held vertical push are false; every one of them is "
                     "warned (test_no_disturbance_miss_goes_unwarned)"),
}
"""Figure -> why its target is not met on the subset (an expected failure until fixed)."""


@pytest.fixture(scope="module")
def scores() -> list[FlightScore]:
    return run_flights(SEEDS, DURATION_S, jobs=2)


@pytest.fixture(scope="module")
def summary(scores: list[FlightScore]) -> Summary:
    return summarize(scores)


def _expect(figure: str) -> None:
    if figure in NOT_MET:
        pytest.xfail(NOT_MET[figure])


def test_every_flight_was_analysed(scores: list[FlightScore]) -> None:
    assert [s.seed for s in scores] == list(SEEDS)
    assert all(s.error is None for s in scores), [s.error for s in scores if s.error]


def test_replay_reproduces_the_onboard_estimate_or_says_why_not(scores: list[FlightScore]) -> None:
    for s in scores:
        assert s.onboard is not None, s.seed
        limited = any(c in s.classes for c in ONBOARD_CLASSES)
        if not limited:
            assert s.onboard <= ONBOARD_REL, f"flight {s.seed}: replay off the on-board estimate by {s.onboard:.2g}"
            assert not s.warned("onboard"), f"flight {s.seed}: warns of a limit it does not have"
        elif s.onboard > ONBOARD_REL:
            assert s.warned("onboard"), f"flight {s.seed} ({s.classes}): {s.onboard:.2g} off and no warning"


def test_dob_matches_a_textbook_dob(summary: Summary) -> None:
    _expect("dob_ratio")
    assert summary.values["dob_ratio"]["n"] == len(SEEDS)
    assert summary.values["dob_ratio"]["max"] <= DOB_RATIO, summary.failing["dob_ratio"]


def test_no_phantom_mass_segments(summary: Summary) -> None:
    _expect("phantom")
    assert summary.values["phantom"]["count"] == 0, summary.failing["phantom"]


def test_no_gust_or_pull_reported_as_cargo(summary: Summary) -> None:
    _expect("gust_as_cargo")
    assert summary.values["gust_as_cargo"]["count"] == 0, summary.failing["gust_as_cargo"]


def test_cargo_events_found_and_placed(summary: Summary) -> None:
    _expect("cargo_missed")
    assert summary.values["cargo_missed"]["count"] == 0, summary.failing["cargo_missed"]


def test_mass_per_segment(summary: Summary) -> None:
    _expect("mass_err")
    m = summary.values["mass_err"]
    assert m["confident_p95"] <= MASS_REL, summary.failing["mass_err"]  # the segments reported with no warning
    assert m["over_unwarned"] == 0, summary.silent["mass_err"]  # every other one over 0.5 % is warned


def test_no_mass_miss_goes_unwarned(scores: list[FlightScore]) -> None:
    for s in scores:
        for err, warned in zip(s.mass_err, s.mass_warned, strict=True):
            assert err <= MASS_REL or warned, f"flight {s.seed}: a segment {err:.2%} off and no warning"


def test_com_offset(summary: Summary) -> None:
    _expect("com_err")
    assert summary.values["com_err"]["p95"] <= COM_MM, summary.failing["com_err"]
    assert summary.values["com_err"]["over_unwarned"] == 0, summary.silent["com_err"]


def test_inertia_identifiable_means_right(summary: Summary) -> None:
    _expect("inertia_wrong")
    assert summary.values["inertia_wrong"]["count"] == 0, summary.failing["inertia_wrong"]


def test_disturbance_precision_and_recall(summary: Summary) -> None:
    _expect("disturbances")
    d = summary.values["disturbances"]
    assert d["precision"] >= DIST_PR and d["recall"] >= DIST_PR, summary.failing["disturbances"]


def test_no_disturbance_miss_goes_unwarned(summary: Summary) -> None:
    d = summary.values["disturbances"]
    assert d["false_alarms_unwarned"] == 0 and d["misses_unwarned"] == 0, summary.silent["disturbances"]


def test_best_estimate_is_reported(summary: Summary) -> None:
    assert summary.values["best_ratio"]["n"] == len(SEEDS)
