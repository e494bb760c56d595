"""Truth is for judging, never an input (issue 14, item 1): the wall between truth and estimation.

Two checks: (1) behaviour — the replay, the identification and every estimator give bit-identical results on a
sample flight and on the same flight with every truth stream removed (so no figure a user gets, on a flight without
truth, differs from the figure we test); (2) the code — no estimation module names a truth stream or the simulated
plant's true parameters (``vehicle.mass`` / ``inertia`` / ``com`` / ``handle``). ``vehicle.rotors`` and
``vehicle.gravity`` are design constants the controller itself is built with (the allocation, ``g``), not plant
truth, and stay allowed.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ident.compare import compare_flight
from ident.report import identify
from ident.score import score_identification, truth_handle_arm
from palletrone_logs import FlightLog, load
from palletrone_logs.clikit import jsonable
from palletrone_logs.samples import sample_path
from replay.flight import FlightAnalysis
from replay.params import load_profile

ROOT = Path(__file__).resolve().parents[2]
PAPER = load_profile("paper")
# a truth stream, or the simulated plant's parameters reached in any way (``params.vehicle.mass``, ``veh =
# params.vehicle``) except its design constants
TRUTH = re.compile(r"_truth\b|\.vehicle\b(?!\.(rotors|gravity)\b)")
# Modules allowed to read truth, each with why. Everything else under replay/ and ident/ must not.
ALLOWED = {
    "ident/compare.py": "scores the estimators (RMSE against human_wrench_truth, cargo spans from mass_truth) and "
                        "names the disturbance score against external_wrench_truth (computed by ident/score.py)",
    "ident/score.py": "scores the identification (accuracy.* figures of regress) and the disturbance spans against "
                      "external_wrench_truth",
    "replay/flight.py": "cleans the truth streams with the others so that the scorers see them on the same stamps",
    "replay/simlog.py": "the simulator writes the truth streams",
    "replay/randomflight.py": "draws a random flight's simulated plant (vehicle.*) and writes its truth streams and "
                              "its spec (the truth of every draw, for scoring)",
    "replay/plant.py": "the simulated plant is built from vehicle.*",
    "replay/whatif.py": "the what-if's simulated plant is built from vehicle.* (its CoM turns the re-simulation's "
                        "CoM path into the body origin's)",
}


def _without_truth(log: FlightLog) -> FlightLog:
    return FlightLog({n: s for n, s in log.items() if not n.endswith("_truth")}, log.metadata)


def _same(a: object, b: object, path: str = "") -> None:
    """``a == b`` exactly (NaN equal to NaN), saying where they differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        pass
    else:
        assert a == b, f"{path}: {a!r} with truth, {b!r} without"


# every sample flight with truth (lab-2023-10-17.bag has none, nor an accelerometer to identify from)
@pytest.mark.parametrize("name", ["ident-excitation.mcap", "exp3-cargo.mcap", "exp1-4dof.mcap", "wind-gust.mcap",
                                  "wind-gust-2s.db3", "exp2-pulley.mcap", "exp2-pulley.bag"])
def test_identification_is_the_same_without_truth(name: str) -> None:
    log = load(sample_path(name))
    # the check means something only with truth
    assert {"human_wrench_truth", "external_wrench_truth", "mass_truth"} <= set(log)
    bare = _without_truth(log)
    assert not any(n.endswith("_truth") for n in bare) and len(bare) == len(log) - 3
    _same(jsonable(identify(log, PAPER, ignore_quality=True)), jsonable(identify(bare, PAPER, ignore_quality=True)))


def test_replay_and_estimators_are_the_same_without_truth() -> None:
    log = load(sample_path("exp3-cargo.mcap"))
    with_t, without = FlightAnalysis(log, PAPER), FlightAnalysis(_without_truth(log), PAPER)
    assert with_t.replay.table.equals(without.replay.table)
    names = ("dob", "kf", "ukf", "momentum", "dob-id", "zero-phase")
    a = compare_flight(with_t, None, names, ignore_quality=True)
    b = compare_flight(without, None, names, ignore_quality=True)
    est_cols = [c for c in a.series.columns if not c.startswith("truth_")]
    assert len(est_cols) > 5 and not any(c.startswith("truth_") for c in b.series.columns)
    np.testing.assert_array_equal(a.series[est_cols].to_numpy(), b.series[est_cols].to_numpy())
    # the estimators agree with each other identically: the agreement needs no truth
    _same(jsonable(a.summary.to_json()["agreement"]), jsonable(b.summary.to_json()["agreement"]))


def test_disturbances_are_the_same_without_truth() -> None:
    # wind-gust: a gust at the CoM, flagged; the flagged spans do not depend on external_wrench_truth, only their
    # score does (and it is absent without the truth)
    log = load(sample_path("wind-gust.mcap"))
    assert "external_wrench_truth" in log
    a = compare_flight(FlightAnalysis(log, PAPER), None, ("dob",), ignore_quality=True).report
    b = compare_flight(FlightAnalysis(_without_truth(log), PAPER), None, ("dob",), ignore_quality=True).report
    assert len(a["disturbances"]) == 1
    _same(jsonable(a["events"]), jsonable(b["events"]))
    assert a["disturbance_score"] is not None and b["disturbance_score"] is None


def test_no_estimation_module_names_truth() -> None:
    offenders = []
    for layer in ("replay", "ident"):
        for path in sorted((ROOT / layer).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel in ALLOWED:
                continue
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if TRUTH.search(line):
                    offenders.append(f"{rel}:{i}: {line.strip()}")
    assert not offenders, "truth read outside the scorers:\n" + "\n".join(offenders)
    for rel in ALLOWED:  # an allowance for a file that no longer exists or no longer needs it is stale
        text = (ROOT / rel).read_text(encoding="utf-8")
        assert TRUTH.search(text), f"{rel} no longer reads truth: remove it from ALLOWED"


def test_the_grep_catches_a_truth_reader() -> None:
    assert TRUTH.search('h = log["human_wrench_truth"]') and TRUTH.search("arm = params.vehicle.handle[0]")
    assert TRUTH.search("veh = flight.params.vehicle") and TRUTH.search("m = p.vehicle.mass")
    assert not TRUTH.search("params.nominal.handle_arm") and not TRUTH.search("params.vehicle.rotors")
    assert not TRUTH.search("g = params.vehicle.gravity")


def test_scores_sit_beside_the_figures() -> None:
    # ident-excitation: 7.635 kg, 2.93 kg cargo at 6 s (sample_logs/README.md); arm 0.55 m before the cargo moves the
    # CoM 2.77 cm toward the handle (0.5223 m after): the truth's own fit lies between the two
    log = load(sample_path("ident-excitation.mcap"))
    rep = jsonable(identify(log, PAPER, ignore_quality=True))
    score = score_identification(log, rep)
    arm_t = truth_handle_arm(log)
    assert arm_t is not None and 0.52 < arm_t < 0.551
    assert [s["mass_truth_kg"] for s in score["segments"]] == pytest.approx([7.635, 7.635 + 2.93], abs=1e-9)
    assert all(abs(s["mass_error_kg"]) < 0.08 for s in score["segments"])  # ~1 % of the mass
    assert score["handle_arm_error_m"] == pytest.approx(rep["handle_arm_m"] - arm_t)
    assert score_identification(_without_truth(log), rep)["handle_arm_error_m"] is None
