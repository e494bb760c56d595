"""What the review forgets once it has what it shows (issue 12's peak memory): the post-flight residual and the
identification's derived signals after the identification, every full-rate estimate after the comparison. Each is
recomputed if asked again, to the bit: forgetting changes the memory, never a figure."""

from __future__ import annotations

import json

import numpy as np

from ident.best import best_estimate
from ident.estimators import run_estimator
from ident.estimators.base import FlightInputs
from ident.estimators.postflight import RESIDUAL_CACHES, release_estimates, release_residual, residual_of
from ident.mass import flight_signals
from ident.report import identify_flight
from palletrone_logs import load
from palletrone_logs.samples import sample_path
from replay.flight import FlightAnalysis
from replay.params import load_profile

PAPER = load_profile("paper")


def _signal_keys(flight: FlightAnalysis) -> set[str]:
    sig = flight.peek("ident.flight_signals")
    return {k[0] for k in sig.cache.values if isinstance(k, tuple)} if sig is not None else set()


def test_released_results_are_gone_and_come_back_the_same() -> None:
    flight = FlightAnalysis(load(sample_path("exp3-cargo.mcap")), PAPER)
    report = identify_flight(flight).to_json()  # the identification, and with it the best estimate
    res = residual_of(flight)
    best = best_estimate(flight)
    force, torque = res.force.copy(), res.torque.copy()
    assert flight.peek("ident.postflight.residual") is res
    assert "actuator_wrench" in _signal_keys(flight)  # a log with actuators: their wrench is derived

    release_residual(flight)
    assert flight.peek("ident.postflight.residual") is None
    assert not _signal_keys(flight) & set(RESIDUAL_CACHES)
    assert best_estimate(flight) is best  # the best estimate, the mass segments and the events stay
    assert flight.peek("ident.mass") is not None and flight.peek("ident.events") is not None

    again = residual_of(flight)  # recomputed: the same to the bit
    assert again is not res
    np.testing.assert_array_equal(again.force, force)
    np.testing.assert_array_equal(again.torque, torque)

    human = np.array(best.human, copy=True)
    release_estimates(flight)
    for key in ("ident.postflight.residual", "ident.flight_signals", "ident.estimators.inputs", "applied",
                ("ident.zero_phase", "zero-phase"), ("ident.best", "zero-phase")):
        assert flight.peek(key) is None, key
    assert flight.peek("replay") is not None and flight.peek("ident.mass") is not None
    redo = run_estimator("zero-phase", FlightInputs(flight))
    assert redo is not best
    np.testing.assert_array_equal(redo.human, human)
    assert flight_signals(flight) is not None
    # every figure the same after forgetting it all (as JSON text: the report's NaNs compare equal there)
    assert json.dumps(identify_flight(flight).to_json(), sort_keys=True) == json.dumps(report, sort_keys=True)


def test_a_lean_best_gives_the_comparison_the_same_figures() -> None:
    """``keep_human_only``: the review takes the best estimate (thinned) before the comparison, which then holds only
    its human wrench; the comparison's figures of it are the same as with the whole output."""
    from ident.best import BEST_ESTIMATOR
    from ident.compare import compare_flight
    from ident.estimators.postflight import keep_human_only

    log = load(sample_path("exp3-cargo.mcap"))
    whole = compare_flight(FlightAnalysis(log, PAPER), None, ("dob", BEST_ESTIMATOR), keep_outputs=False).report
    flight = FlightAnalysis(log, PAPER)
    best = best_estimate(flight)
    human = best.human
    keep_human_only(flight, BEST_ESTIMATOR)
    lean = best_estimate(flight)
    assert lean is not best and lean.wrench.shape == (0, 6) and lean.human is human
    assert run_estimator(BEST_ESTIMATOR, FlightInputs(flight)) is lean  # one lean output under both keys
    rep = compare_flight(flight, None, ("dob", BEST_ESTIMATOR), keep_outputs=False).report
    assert _figures(rep) == _figures(whole)


def _figures(x: object) -> str:
    """A report as JSON text without its wall times (``compile_s``, ``seconds``, ``us_per_sample``)."""
    def drop(v: object) -> object:
        if isinstance(v, dict):
            return {k: drop(w) for k, w in v.items() if k not in ("compile_s", "seconds", "us_per_sample")}
        return [drop(w) for w in v] if isinstance(v, list) else v
    return json.dumps(drop(x), sort_keys=True, default=str)
