"""Typed results (issue 13 item 4): the identification is a :class:`ident.report.FlightReport` and the comparison a
:class:`ident.compare.ComparisonReport`, turned into the ``--json`` objects the README documents by one ``to_json``,
made strict JSON by one function (:func:`palletrone_logs.clikit.jsonable`) at the command line's edge."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from palletrone_logs import FlightLog, clikit, load
from palletrone_logs.samples import sample_path
from replay.flight import FlightAnalysis
from replay.params import apply_overrides, load_profile

README = Path(__file__).resolve().parents[2] / "README.md"
TIMINGS = ("us_per_sample", "seconds", "compile_s")  # wall times: never the same twice
WITHHOLDING = ["nominal.inertia=[0.08,0.08,0.08]", "nominal.handle_arm=0.15"]
"""J ≈ 0.45-0.61 kg·m² on ident-excitation (README) is above 5 × 0.08 (a nominal J such a vehicle can have: above
ident.gate.SIZE_PLAUSIBLE's 0.1 × m̄ r_arm² = 0.070 kg·m²), and its handle arm (0.556 m, measured) above 3 × 0.15:
both must be withheld (ident.gate.PLAUSIBLE, ARM_PLAUSIBLE)."""


def _strict(text: str) -> Any:
    """``text`` parsed as strict JSON: NaN / Infinity are an error, not a value."""
    def refuse(name: str) -> Any:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _documented(after: str, until: str) -> dict[str, set[str]]:
    """The ``--json`` keys the README documents in the sentence starting ``after`` (up to ``until``): top-level key ->
    the keys documented inside it (of each element of a list, of each value of a ``{name: {...}}`` map)."""
    text = README.read_text(encoding="utf-8")
    start = text.index(after)
    sentence = text[start + len(after): text.index(until, start)]
    keys: dict[str, set[str]] = {}
    for chunk in re.findall(r"`([^`]+)`", sentence):
        top = re.match(r"\s*(\w+)", chunk)
        assert top is not None, chunk
        inner = re.findall(r"\{([^{}]*)\}", chunk)
        keys[top.group(1)] = {k.strip() for k in inner[-1].split(",")} if inner else set()
    return keys


def _check_documented(rep: dict[str, Any], documented: dict[str, set[str]]) -> None:
    assert set(documented) <= set(rep), set(documented) - set(rep)
    for key, inner in documented.items():
        if not inner:
            continue
        value = rep[key]
        items = value if isinstance(value, list) else (value.values() if key == "estimators" else [value])
        assert items, key
        for item in items:
            assert inner <= set(item), (key, inner - set(item))


def _without_timings(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in TIMINGS}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _same(a: Any, b: Any) -> bool:
    """Equal as JSON (NaN, which is not equal to itself, compared as the null it is printed as)."""
    return bool(clikit.jsonable(a) == clikit.jsonable(b))


def _without(log: FlightLog, *names: str) -> FlightLog:
    return FlightLog([s for n, s in log.items() if n not in names], log.metadata)


def test_the_readme_documents_the_keys_checked_here() -> None:
    ident = _documented("came from. `--json` keys:", "(times in s")
    assert ident["mass_segments"] == {"t_start_s", "t_end_s", "mass_kg", "mass_std_kg"}
    assert ident["inertia"] == {"J_diag", "J_std", "identifiable", "J_products", "com_z_m", "torque_source", "fit_s"}
    assert {"mass_methods", "com_offset_m", "handle_arm_m", "frf", "rendered_admittance", "events",
            "warnings"} <= set(ident)
    compare = _documented("being set down) are listed as disturbances with their time span. `--json` keys:", "; `-o`")
    assert compare["estimators"] == {"rmse_N", "rmse_Nm", "lag_s", "bias_N", "noise_N", "us_per_sample", "error",
                                     "flagged", "rmse_unflagged_N", "rmse_unflagged_Nm", "notes"}
    assert {"truth", "disturbances", "events"} <= set(compare)


def test_jsonable_is_the_one_json_safety() -> None:
    raw = {"nan": float("nan"), "inf": float("inf"), "ninf": -np.inf, "f32": np.float32(0.5), "i64": np.int64(3),
           "flag": np.bool_(True), 7: "int key", "arr": np.array([1.0, np.nan, np.inf]), "tup": (np.float64(2.0),),
           "nested": [{"x": np.nan}], "text": "a", "none": None, "true": True}
    out = clikit.jsonable(raw)
    assert out == {"nan": None, "inf": None, "ninf": None, "f32": 0.5, "i64": 3, "flag": True, "7": "int key",
                   "arr": [1.0, None, None], "tup": [2.0], "nested": [{"x": None}], "text": "a", "none": None,
                   "true": True}
    assert type(out["i64"]) is int and type(out["flag"]) is bool and type(out["f32"]) is float
    assert _strict(clikit.dumps(raw)) == out
    with pytest.raises(ValueError):
        json.dumps(raw["arr"].tolist(), allow_nan=False)  # what the edge is for


@pytest.fixture(scope="module")
def gust() -> Path:
    return sample_path("wind-gust-2s.db3")  # truth logged, ~1 s to identify and compare


def test_ident_json_is_the_reports_to_json_with_the_documented_keys(gust: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main
    from ident.report import identify_flight

    assert main([str(gust), "--json"]) == 0
    printed = _strict(capsys.readouterr().out)
    _check_documented(printed, _documented("came from. `--json` keys:", "(times in s"))
    report = identify_flight(load(gust), load_profile("paper"))
    figures = report.to_json()
    # the model's FRF at 0 Hz (a double integrator: no finite magnitude) is NaN in the dataclass' object and null
    # in the output
    assert any(isinstance(x, float) and math.isnan(x) for x in figures["frf"]["model"]["mag_db"])
    assert printed == clikit.jsonable(figures)


def test_compare_json_is_the_reports_to_json_with_the_documented_keys(gust: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from ident.compare import ComparisonReport, compare_flight, main

    assert main([str(gust), "--json", "--estimators", "dob,kf"]) == 0
    printed = _strict(capsys.readouterr().out)
    _check_documented(printed, _documented(
        "being set down) are listed as disturbances with their time span. `--json` keys:", "; `-o`"))
    res = compare_flight(load(gust), load_profile("paper"), ("dob", "kf"))
    assert isinstance(res.summary, ComparisonReport)
    assert _without_timings(printed) == _without_timings(clikit.jsonable(res.summary.to_json()))
    assert _same(res.report, res.summary.to_json())  # what dashboards and regress read


@pytest.fixture(scope="module")
def withheld() -> FlightAnalysis:
    """ident-excitation (two mass segments, J identifiable in both) with nominal values its figures are implausible
    against."""
    return FlightAnalysis(load(sample_path("ident-excitation.mcap")),
                          apply_overrides(load_profile("paper"), WITHHOLDING))


def test_flight_report_round_trips_and_withholds_in_to_json(withheld: FlightAnalysis) -> None:
    from ident.admittance import RenderedAdmittance
    from ident.cli import format_report, identify
    from ident.events import EventTimeline
    from ident.frf import FrfResult
    from ident.inertia import InertiaResult
    from ident.mass import MassResult
    from ident.report import FlightReport, identify_flight

    report = identify_flight(withheld)
    assert isinstance(report, FlightReport) and isinstance(report.mass, MassResult)
    assert isinstance(report.frf, FrfResult) and isinstance(report.rendered_admittance, RenderedAdmittance)
    assert isinstance(report.events, EventTimeline)
    assert len(report.inertia) == len(report.mass.segments) == 2 and all(
        isinstance(i, InertiaResult) for i in report.inertia)
    rep = report.to_json()
    # the figures the JSON has are the dataclass' own
    assert [s["mass_kg"] for s in rep["mass_segments"]] == [s.mass_kg for s in report.mass.segments]
    assert _same(rep["frf"], report.frf.to_json()) and _same(rep["events"], report.events.to_json())
    assert _same(rep["rendered_admittance"], report.rendered_admittance.to_json())
    assert rep["rendered_admittance"]["channels"]["x"].get("M") == report.rendered_admittance.channels["x"].M
    assert rep["wrench_source"] == report.wrench_source and rep["handle_arm_source"] == report.handle_arm_source
    assert rep["warnings"] == report.warnings
    # withheld in the JSON, never a number; the dataclass keeps what was computed, the warnings say why
    for i, inr in enumerate(report.inertia):
        assert all(j is not None and j > 0.25 for j in inr.J_diag), inr.J_diag  # J ≈ 0.46-0.61 kg·m² (README)
        assert rep["inertia_by_segment"][i]["J_diag"] == [None] * 3
        assert rep["inertia_by_segment"][i]["implausible"] == [True] * 3
    assert rep["inertia"]["J_diag"] == [None] * 3
    assert report.mass.handle_arm_m is not None and rep["handle_arm_m"] is None
    assert sum(w.startswith("inertia J_") and w.endswith("withheld") for w in report.warnings) == 2 * 3
    assert any(w.startswith("handle arm x_h - x_c is implausible") for w in report.warnings)
    assert "implausible" in format_report(Path("f"), clikit.jsonable(rep))
    # to_json changes nothing it was made from: a second one, and a second identification of the same flight, agree
    assert _same(report.to_json(), rep)
    assert [i.J_diag for i in identify_flight(withheld).inertia] == [i.J_diag for i in report.inertia]
    assert _same(identify(withheld), rep)


def test_comparison_report_round_trips(withheld: FlightAnalysis) -> None:
    from ident.compare import ComparisonReport, EstimatorFigures, compare_flight

    log = _without(withheld.raw, "pose", "velocity")  # the UKF and the momentum observer cannot run
    res = compare_flight(log, withheld.profile, ("dob", "kf", "ukf"))
    summary = res.summary
    assert isinstance(summary, ComparisonReport) and all(isinstance(e, EstimatorFigures)
                                                         for e in summary.estimators.values())
    rep = res.report
    assert summary.truth and rep["truth"]
    assert rep["estimators"]["dob"]["rmse_N"] == summary.estimators["dob"].rmse_N
    assert all(v is not None for v in summary.estimators["dob"].rmse_N.values())  # the truth is logged
    assert summary.estimators["ukf"].error is not None and "pose" in summary.estimators["ukf"].error
    # a failed estimator's object has the keys the comparison always gave it (ident.compare._failed, HEAD 9b2a88c)
    assert set(rep["estimators"]["ukf"]) == {"error", "rmse_N", "rmse_Nm", "lag_s", "bias_N", "bias_Nm", "noise_N",
                                             "noise_Nm", "us_per_sample"}
    assert all(v is None for v in rep["estimators"]["ukf"]["rmse_N"].values())
    assert rep["disturbances"] == rep["events"]["disturbances"] == [d.to_json() for d in summary.disturbances]
    assert rep["agreement"]["reference"] == "dob" and set(rep["agreement"]["estimators"]) == {"kf"}
    assert summary.cargo is not None and rep["cargo"]["loading_events_s"] == summary.cargo.loading_events_s
    assert summary.cargo.source == "mass_truth" and len(summary.cargo.loading_events_s) == 1  # 2.93 kg at 6.0 s
    json.dumps(clikit.jsonable(rep), allow_nan=False)


def test_identifying_a_flight_twice_gives_the_same_report() -> None:
    """Withholding works on a copy: before the typed report it set the flight's cached inertia to None, so the
    second identification of the same flight lost the warnings and the ``implausible`` flags (6 -> 0, measured)."""
    from ident.cli import identify

    flight = FlightAnalysis(load(sample_path("ident-excitation.mcap")),
                            apply_overrides(load_profile("paper"), WITHHOLDING))
    first, second = identify(flight), identify(flight)
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)  # NaN written alike
    assert second["inertia"]["implausible"] == [True] * 3
    assert sum(w.startswith("inertia J_") and w.endswith("withheld") for w in second["warnings"]) == 2 * 3
