"""One analysis of a flight (issue 13 item 2): the DOB replay runs once per review, identification, comparison and
regression, with and without truth; velocity is derived from the pose when the log has none."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

import replay.flight as flight_mod
from palletrone_logs import FlightLog, load
from palletrone_logs.samples import sample_path
from replay.blocks.dob import TranslationalDob
from replay.params import load_profile


@pytest.fixture
def counts(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, int]]:
    """How often the flight replay runs, and how often any code builds a translational DOB to filter with."""
    seen = {"replay": 0, "dob": 0}
    real_replay, real_from = flight_mod._replay, TranslationalDob.from_params.__func__  # type: ignore[attr-defined]

    def replay(flight: flight_mod.FlightAnalysis):  # type: ignore[no-untyped-def]
        seen["replay"] += 1
        return real_replay(flight)

    def from_params(cls, params):  # type: ignore[no-untyped-def]
        seen["dob"] += 1
        return real_from(cls, params)

    monkeypatch.setattr(flight_mod, "_replay", replay)
    monkeypatch.setattr(TranslationalDob, "from_params", classmethod(from_params))
    yield seen


def _without(log: FlightLog, *names: str) -> FlightLog:
    return FlightLog([s for n, s in log.items() if n not in names], log.metadata)


@pytest.fixture(scope="module")
def cargo_log() -> FlightLog:
    return load(sample_path("exp3-cargo.mcap"))


@pytest.mark.parametrize("truth", [True, False], ids=["with-truth", "without-truth"])
def test_the_review_replays_the_dobs_once(cargo_log: FlightLog, counts: dict[str, int], truth: bool) -> None:
    from dashboards.data import prepare

    log = cargo_log if truth else _without(cargo_log, "human_wrench_truth", "mass_truth")
    data = prepare(log, load_profile("paper"))
    ests = data.estimators  # waits for the comparison
    assert data.ident is not None and ests is not None and ests.report is not None
    assert {"dob", "kf", "ukf", "momentum"} <= set(ests.series)
    assert counts == {"replay": 1, "dob": 1}


def test_identify_compare_and_regress_share_one_replay(cargo_log: FlightLog, counts: dict[str, int]) -> None:
    from ident.regress import flight_figures

    flight_figures(cargo_log, load_profile("paper"))
    assert counts == {"replay": 1, "dob": 1}


def test_compare_replays_once_also_without_truth(cargo_log: FlightLog, counts: dict[str, int]) -> None:
    from ident.compare import compare_flight

    rep = compare_flight(_without(cargo_log, "human_wrench_truth", "mass_truth"), load_profile("paper")).report
    assert rep["cargo"]["source"] == "identified"  # the mass segments came from the same analysis
    assert counts == {"replay": 1, "dob": 1}


def test_velocity_is_derived_from_the_pose_for_the_momentum_observer_and_the_velocity_kf(cargo_log: FlightLog) -> None:
    """IMU + motion capture, no velocity stream: the momentum observer and the velocity-form KFs run on the velocity
    derived from the pose, about as well as on the logged one (reference: the same estimators on the logged
    velocity of the same flight)."""
    from ident.compare import compare_flight

    names = ["momentum", "kf-vel-dob"]
    params = load_profile("paper")
    logged = compare_flight(cargo_log, params, names).report["estimators"]
    derived = compare_flight(_without(cargo_log, "velocity"), params, names).report["estimators"]
    for name in names:
        assert derived[name]["error"] is None, derived[name]["error"]
        for ch in ("fx", "fy"):
            a, b = logged[name]["rmse_N"][ch], derived[name]["rmse_N"][ch]
            assert np.isfinite(b) and b <= 1.5 * a + 0.2, (name, ch, a, b)


def test_without_pose_or_velocity_the_error_names_both(cargo_log: FlightLog) -> None:
    from ident.compare import compare_flight

    rep = compare_flight(_without(cargo_log, "velocity", "pose"), load_profile("paper"), ["momentum", "kf"]).report
    err = rep["estimators"]["momentum"]["error"]
    assert err and "velocity" in err and "pose" in err
    assert rep["estimators"]["kf"]["error"] is None
