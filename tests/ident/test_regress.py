"""``palletrone-ident regress`` (ident.regress) and the ``--flights`` pytest plugin, on the bundled sample flights.

The committed baselines are ``tests/baselines/<flight>.json``, made by ``palletrone-ident regress sample_logs
--baselines tests/baselines --update`` (profile ``paper``). The whole regression over ``sample_logs/`` runs once per
module (``sample_run``); the other tests use the 2 s ``wind-gust-2s.db3``.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from ident.regress import Figure, compare_figures, find_flights, main
from tests.reference import REPLAY_MATCH

pytest_plugins = ["pytester"]


ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_logs"
BASELINES = ROOT / "tests" / "baselines"
SMALL = SAMPLES / "wind-gust-2s.db3"


def run(*argv: str | Path) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    junit = tmp_path_factory.mktemp("junit") / "regress.xml"
    rc, out, err = run(SAMPLES, "--baselines", BASELINES, "--junit", junit)
    return {"rc": rc, "out": out, "err": err, "junit": junit}


@pytest.fixture
def small_flight(tmp_path: Path) -> Path:
    d = tmp_path / "flights"
    d.mkdir()
    shutil.copy2(SMALL, d / SMALL.name)
    return d / SMALL.name


def test_every_sample_flight_has_a_committed_baseline() -> None:
    flights = find_flights([SAMPLES], BASELINES)
    # sample_logs/README.md lists 8 logs: 5 .mcap, 2 .bag, 1 .db3
    assert sorted(f.name for f in flights) == sorted(p.name[:-5] for p in BASELINES.glob("*.json"))
    assert len(flights) == 8


def test_sample_flights_hold_against_their_baselines(sample_run: dict[str, Any]) -> None:
    assert sample_run["rc"] == 0, sample_run["out"] + sample_run["err"]
    assert sample_run["err"] == ""
    for f in find_flights([SAMPLES], BASELINES):
        assert f"{f.name} (sha256 " in sample_run["out"]
    assert sample_run["out"].count(": all ") == 8
    assert "MOVED" not in sample_run["out"]
    assert sample_run["out"].splitlines()[-1].startswith("8 flight(s): 8 hold")


def test_junit_report_has_one_passing_case_per_flight(sample_run: dict[str, Any]) -> None:
    root = ET.parse(sample_run["junit"]).getroot()
    suite = root.find("testsuite")
    assert suite is not None
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("8", "0", "0")
    cases = suite.findall("testcase")
    assert sorted(c.get("name") for c in cases) == sorted(f.name for f in find_flights([SAMPLES], BASELINES))
    assert all(c.find("failure") is None and c.find("error") is None for c in cases)


def test_replay_reproduces_the_onboard_estimates(sample_run: dict[str, Any]) -> None:
    # sample_logs/README.md: the replay reproduces the simulated flights' onboard_estimate to <= 1e-6
    lines = [ln for ln in sample_run["out"].splitlines() if "reproduce the log's onboard_estimate to" in ln]
    assert len(lines) == 7  # every simulated flight; the lab bag cannot be replayed
    for p in BASELINES.glob("*.json"):
        figs = json.loads(p.read_text())["figures"]
        if p.name.startswith("lab-"):
            assert "replay.onboard.max_rel" not in figs
        else:
            assert figs["replay.onboard.max_rel"]["value"] <= REPLAY_MATCH


def test_lab_bag_baseline_records_what_cannot_be_computed(sample_run: dict[str, Any]) -> None:
    base = json.loads((BASELINES / "lab-2023-10-17.bag.json").read_text())
    assert set(base["unavailable"]) == {"replay", "ident", "compare"}
    assert all("accel" in why for why in base["unavailable"].values())
    figs = base["figures"]
    assert figs["log.samples.imu"]["value"] == 213  # sample_logs/README.md: 213 messages at 200 Hz
    assert figs["replay.available"]["value"] is False and figs["ident.available"]["value"] is False
    assert not any(k.startswith("ident.seg") for k in figs)
    assert "lab-2023-10-17.bag (sha256" in sample_run["out"]
    assert "replay: unavailable on this flight" in sample_run["out"]


def test_wall_times_are_not_figures() -> None:
    for p in BASELINES.glob("*.json"):
        names = json.loads(p.read_text())["figures"]
        assert not [n for n in names if "us_per_sample" in n or "seconds" in n or "compile" in n], p.name


def test_a_changed_q_cutoff_moves_figures(tmp_path: Path) -> None:
    before = (BASELINES / f"{SMALL.name}.json").read_bytes()
    junit = tmp_path / "r.xml"
    rc, out, _ = run(SMALL, "--baselines", BASELINES, "--set", "dob.translational.horizontal.cutoff=5",
                     "--junit", junit)
    assert rc == 1, out
    assert f"{SMALL.name} (sha256 " in out and ": MOVED " in out
    moved = {ln.split()[0] for ln in out.splitlines()[2:] if ln.startswith("  ") and len(ln.split()) > 3}
    # a slower DOB: the replay no longer matches the on-board estimates, and the DOB's error against truth changes
    assert {"replay.onboard.max_rel", "replay.onboard.human_fx.max_rel", "compare.dob.rmse.fx"} <= moved
    assert "compare.dob.rmse.fz" not in moved  # the vertical Q was not changed
    assert "note: settings differ from the baseline's" in out
    case = ET.parse(junit).getroot().find("testsuite/testcase")
    assert case is not None
    failure = case.find("failure")
    assert failure is not None and "replay.onboard.max_rel" in (failure.text or "")
    assert (BASELINES / f"{SMALL.name}.json").read_bytes() == before


def test_update_round_trip(small_flight: Path, tmp_path: Path) -> None:
    b = tmp_path / "b"
    rc, out, _ = run(small_flight, "--baselines", b, "--update")
    assert rc == 0 and "created" in out
    path = b / f"{SMALL.name}.json"
    base = json.loads(path.read_text())
    assert base["file"] == SMALL.name and len(base["content_hash"]) == 64
    assert run(small_flight, "--baselines", b)[0] == 0

    figs = base["figures"]
    figs["ident.seg0.mass_kg"]["value"] += 0.1  # 0.1 kg off: beyond rel 1e-3 / abs 1e-3 kg
    figs["compare.dob.rmse.fx"]["value"] *= 1.0005  # within rel 1e-3: holds
    figs["compare.dob.rmse.fy"]["rel"] = 0.05  # an edited tolerance, to be kept by --update
    figs["ident.seg9.mass_kg"] = {"value": 8.0, "unit": "kg", "rel": 1e-3, "abs": 1e-3}  # disappears
    figs["replay.human_fx.rms"]["value"] = None  # was not available, now is
    del figs["replay.human_fy.rms"]  # new: listed, does not fail
    path.write_text(json.dumps(base))
    rc, out, _ = run(small_flight, "--baselines", b)
    assert rc == 1
    table = out.split("\n  held:")[0]
    assert "ident.seg0.mass_kg" in table and "-0.1" in table
    assert "ident.seg9.mass_kg" in table and "disappeared" in table
    assert "replay.human_fx.rms" in table and "now identifiable" in table
    assert "replay.human_fy.rms" in table and "new (not in the baseline)" in table
    assert "compare.dob.rmse.fx" not in table
    assert "MOVED 3 of" in out

    rc, out, _ = run(small_flight, "--baselines", b, "--update")
    assert rc == 0 and "updated" in out and "ident.seg0.mass_kg" in out and "3 of" in out
    again = json.loads(path.read_text())["figures"]
    assert again["compare.dob.rmse.fy"]["rel"] == 0.05
    assert "ident.seg9.mass_kg" not in again and again["replay.human_fx.rms"]["value"] is not None
    assert not [p for p in b.iterdir() if p.name.startswith(".")]  # no temporary left behind
    assert run(small_flight, "--baselines", b)[0] == 0


def test_missing_path_is_unusable(tmp_path: Path) -> None:
    rc, out, err = run(tmp_path / "nope.mcap", "--baselines", BASELINES)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "nope.mcap" in err and "Traceback" not in err


def test_broken_file_is_unusable_and_the_others_still_run(small_flight: Path, tmp_path: Path) -> None:
    broken = small_flight.parent / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    b = tmp_path / "b"
    shutil.copytree(BASELINES, b)
    junit = tmp_path / "r.xml"
    rc, out, err = run(small_flight.parent, "--baselines", b, "--junit", junit)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "broken.mcap" in err and "Traceback" not in err
    assert f"{SMALL.name} (sha256" in out and "all " in out  # the good flight was checked
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert cases["broken.mcap"].find("error") is not None and cases[SMALL.name].find("error") is None
    rc, _, _ = run(broken, "--baselines", b, "--update")
    assert rc == 2 and not (b / "broken.mcap.json").exists()


def test_no_baseline_is_unusable(small_flight: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    rc, _, err = run(small_flight, "--baselines", tmp_path / "empty")
    assert rc == 2 and "no baseline" in err and "--update" in err


def test_tolerances() -> None:
    base = {"a": Figure.of(10.0, "kg"), "b": Figure.of(3, "count"), "c": Figure.of(None, "m"),
            "d": Figure.of("wrench_cmd", "label")}
    # kg: rel 1e-3, abs 1e-3 -> +-0.011 kg at 10 kg
    ok = {"a": Figure.of(10.0109, "kg"), "b": Figure.of(3, "count"), "c": Figure.of(None, "m"),
          "d": Figure.of("wrench_cmd", "label"), "e": Figure.of(1.0, "N")}
    assert [c.status for c in compare_figures(base, ok)] == ["held", "held", "held", "held", "new"]
    bad = {"a": Figure.of(10.0111, "kg"), "b": Figure.of(4, "count"), "c": Figure.of(0.0, "m")}
    assert [(c.name, c.status) for c in compare_figures(base, bad)] == [
        ("a", "moved"), ("b", "moved"), ("c", "moved"), ("d", "disappeared")]


def test_ident_cli_dispatches_regress(tmp_path: Path) -> None:
    from ident.cli import main as ident_main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = ident_main(["regress", str(tmp_path / "nope.mcap")])
    assert rc == 2 and err.getvalue().startswith("palletrone-ident regress: error: ")


def test_replay_regress_says_where_it_moved(tmp_path: Path) -> None:
    """``palletrone-replay regress`` (the old home, reached through an entry point up the layers) is one line saying
    where the command is now, exit 2; nothing runs."""
    from replay.cli import main as replay_main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = replay_main(["regress", str(tmp_path / "flights"), "--baselines", str(tmp_path / "b")])
    assert rc == 2 and out.getvalue() == ""
    assert err.getvalue() == (f"palletrone-replay: error: 'regress' moved: run palletrone-ident regress "
                              f"{tmp_path / 'flights'} --baselines {tmp_path / 'b'}\n")
    assert not (tmp_path / "b").exists()


# -- the pytest plugin -------------------------------------------------------------------------------------------


def _plugin_args(request: pytest.FixtureRequest) -> list[str]:
    """``-p ident.pytest_plugin`` unless the installed entry point already loads it (it cannot be loaded twice)."""
    return [] if request.config.pluginmanager.get_plugin("palletrone") is not None else ["-p", "ident.pytest_plugin"]


def test_plugin_turns_flights_into_tests(pytester: pytest.Pytester, request: pytest.FixtureRequest) -> None:
    flights = pytester.mkdir("flights")
    shutil.copy2(SMALL, flights / SMALL.name)
    baselines = pytester.mkdir("baselines")
    shutil.copy2(BASELINES / f"{SMALL.name}.json", baselines)
    args = _plugin_args(request)

    res = pytester.runpytest(*args, "-p", "no:cacheprovider", "--flights", "flights", "--baselines", "baselines")
    res.assert_outcomes(passed=1)

    path = baselines / f"{SMALL.name}.json"
    base = json.loads(path.read_text())
    base["figures"]["ident.seg0.mass_kg"]["value"] += 0.5
    path.write_text(json.dumps(base))
    res = pytester.runpytest(*args, "-p", "no:cacheprovider", "--flights", "flights", "--baselines", "baselines")
    res.assert_outcomes(failed=1)
    res.stdout.fnmatch_lines([f"*{SMALL.name}*MOVED 1 of*", "*ident.seg0.mass_kg*kg*"])

    res = pytester.runpytest(*args, "-p", "no:cacheprovider")  # without --flights: nothing
    assert res.ret == pytest.ExitCode.NO_TESTS_COLLECTED
