"""The multi-flight review (issue 19): several short simulated flights, shifted in time and re-simulated with other
parameters, in one recording read back with ``rerun.chunk.RrdReader``.

The flights (3 s each, :func:`flights`):

* ``alpha`` — exp3-cargo (2.93 kg cargo from the start, the push ramps in from 0.8 s), PX4 ULog with the log
  parameters ``MPC_XY_P = 0.95``, ``MC_ROLL_P = 6.5``;
* ``bravo`` — exp3's walk with the cargo *loaded at 1.6 s*, simulated with ``admittance.horizontal.M=1.0`` (and
  reviewed with ``--set bravo:admittance.horizontal.M=1.0``), seed 1, its clock 600 s later, ULog with
  ``MPC_XY_P = 1.2`` (``MC_ROLL_P`` the same);
* ``charlie`` — exp3-cargo, seed 2, its clock 50 s earlier, MCAP without the battery stream (the format stores no
  parameters).

So the diff's parameters are exactly ``admittance.horizontal.M`` (analysis) and ``MPC_XY_P`` (log), and its streams
exactly ``battery``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun.chunk as rc

from dashboards.cli import main
from dashboards.errors import AlignError, FlightNameError
from dashboards.flights import (
    OVERLAYS,
    Align,
    flight_colors,
    flight_names,
    flight_zero,
    params_for,
    parse_align,
    write_flights,
)
from dashboards.review import review_log, write_review
from palletrone_logs import FlightLog, load
from palletrone_logs.model import Provenance, Stream
from palletrone_logs.schema import STREAMS
from palletrone_logs.ulog_writer import write_ulog
from palletrone_logs.writers import write
from replay.params import apply_overrides, load_profile
from replay.scenarios import CARGO_MASS, Cargo, get_scenario
from replay.simlog import T0_NS, run_scenario, to_flight_log

from .conftest import read_rrd

SECONDS = 3.0
PUSH_S = 0.8  # exp3's push starts ramping in here (replay/scenarios.py::_exp3)
LOAD_S = 1.6  # bravo's cargo is loaded here
SHIFT_NS = {"alpha": 0, "bravo": 600 * 10**9, "charlie": -50 * 10**9}
NAMES = ["alpha", "bravo", "charlie"]
BRAVO_SET = "admittance.horizontal.M=1.0"


def _ulog_params(**values: float) -> tuple[tuple[str, str], ...]:
    return (("ulog.parameters", json.dumps(values)),)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with the three flights of the module docstring."""
    d = tmp_path_factory.mktemp("flights")
    paper = load_profile("paper")
    exp3 = get_scenario("exp3-cargo")
    res = run_scenario(exp3, paper, seed=0, duration=SECONDS)
    write_ulog(to_flight_log(res, paper, name="alpha", aux_rate_hz=200.0,
                             attributes=_ulog_params(MPC_XY_P=0.95, MC_ROLL_P=6.5)), d / "alpha.ulg")
    heavier_later = dataclasses.replace(exp3, cargo=None, cargo_events=((LOAD_S, Cargo(CARGO_MASS, (0, 0, -0.25))),))
    pb = apply_overrides(paper, [BRAVO_SET])
    res = run_scenario(heavier_later, pb, seed=1, duration=SECONDS)
    write_ulog(to_flight_log(res, pb, name="bravo", aux_rate_hz=200.0, t0_ns=T0_NS + SHIFT_NS["bravo"],
                             attributes=_ulog_params(MPC_XY_P=1.2, MC_ROLL_P=6.5)), d / "bravo.ulg")
    res = run_scenario(exp3, paper, seed=2, duration=SECONDS)
    c = to_flight_log(res, paper, name="charlie", aux_rate_hz=200.0, t0_ns=T0_NS + SHIFT_NS["charlie"])
    write(FlightLog([s for n, s in c.items() if n != "battery"], c.metadata), d / "charlie.mcap")
    return d


@pytest.fixture(scope="module")
def compared(flights: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], str, str]:
    """``palletrone-review DIR --align push --set bravo:… --json``: (rrd, the JSON diff, stdout, stderr)."""
    out = tmp_path_factory.mktemp("compare") / "compare.rrd"
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc_ = main([str(flights), "-o", str(out), "--align", "push", "--set", f"bravo:{BRAVO_SET}", "--json",
                    "--no-progress"])
    assert rc_ == 0, e.getvalue()
    return out, json.loads(o.getvalue()), o.getvalue(), e.getvalue()


@pytest.fixture(scope="module")
def prepared(flights: Path) -> dict[str, Any]:
    """Each flight's review data (no estimator comparison: the alignment needs only the event timeline)."""
    params = params_for(NAMES, load_profile("paper"), [f"bravo:{BRAVO_SET}"])
    paths = {"alpha": flights / "alpha.ulg", "bravo": flights / "bravo.ulg", "charlie": flights / "charlie.mcap"}
    return {n: review_log(load(paths[n]), params[n], compare=False) for n in NAMES}


def _write(prepared: dict[str, Any], out: Path, align: Align, warnings: list[str] | None = None) -> dict[str, Any]:
    got: list[str] = []
    write_flights([(n, prepared[n].log, prepared[n]) for n in NAMES], out, align=align, warn=got.append)
    if warnings is not None:
        warnings += got
    return read_rrd(out)


def _imu_times(ents: dict[str, Any], name: str) -> tuple[np.ndarray, np.ndarray]:
    e = ents[f"/flights/{name}/signals/imu/accel"]
    return e.times, e.log_times


def test_names_are_unique_and_entity_path_safe(tmp_path: Path) -> None:
    assert flight_names(["a/x.mcap", "b/x.mcap", "c/my flight.v2.ulg", "d/x-2.bag"]) == \
        ["x", "x-2", "my_flight_v2", "x-2-2"]
    (tmp_path / "ros2 bag").mkdir()
    assert flight_names([tmp_path / "ros2 bag"]) == ["ros2_bag"]
    assert len(set(flight_colors(10))) == 10


def test_align_parsing_and_errors(prepared: dict[str, Any], tmp_path: Path) -> None:
    assert parse_align("push") == Align("push")
    assert parse_align("offset:alpha=1.5, charlie=-0.25") == Align("offset", {"alpha": 1.5, "charlie": -0.25})
    for bad in ("sideways", "offset:alpha", "offset:alpha=x", "offset:a=1,a=2", "push:3"):
        with pytest.raises(AlignError):
            parse_align(bad)
    with pytest.raises(FlightNameError, match="no flight named 'zulu'"):
        _write(prepared, tmp_path / "x.rrd", parse_align("offset:zulu=1"))
    assert not (tmp_path / "x.rrd").exists()
    with pytest.raises(FlightNameError, match="no flight named 'zulu'"):
        params_for(NAMES, load_profile("paper"), ["zulu:admittance.horizontal.M=2"])


def test_every_flight_has_the_single_review_tree_and_the_overlay(prepared: dict[str, Any], compared,
                                                                  tmp_path: Path) -> None:
    out, diff, _stdout, _stderr = compared
    ents = read_rrd(out)
    assert len(rc.RrdReader(out).recordings()) == 1 and len(rc.RrdReader(out).blueprints()) == 1
    assert "/diff" in ents
    for name, color in zip(NAMES, flight_colors(3), strict=True):
        data = prepared[name]
        write_review(data, tmp_path / f"{name}.rrd")  # the single review of the same flight (no comparison)
        single = {k for k in read_rrd(tmp_path / f"{name}.rrd") if k != "/__properties"}
        mine = {k[len(f"/flights/{name}"):] for k in ents if k.startswith(f"/flights/{name}/")}
        assert single <= mine  # everything of the single review, under the flight's root
        assert {f"/estimators/{c}/{e}" for c in ("fx", "fy", "fz", "tz") for e in ("dob", "kf", "ukf", "best")} <= mine
        overlay = {k for k in mine if k.startswith("/overlay/")}
        assert overlay == {f"/overlay/{k}" for k, _ in OVERLAYS}
        for k, _ in OVERLAYS:  # one line per flight, in its colour, named by the flight
            st = ents[f"/flights/{name}/overlay/{k}"].static
            assert st["SeriesLines:names"] == [name]
            r, g, b = color
            assert st["SeriesLines:colors"] == [(r << 24) | (g << 16) | (b << 8) | 0xFF]
        # log_time is the log's own clock (each flight's own shift)
        _ft, lt = _imu_times(ents, name)
        np.testing.assert_array_equal(lt, np.asarray(data.log["imu"].t_ns))
        assert lt[0] == T0_NS + SHIFT_NS[name]
        assert "Flight review" in ents[f"/flights/{name}/summary"].static["TextDocument:text"][0]
    assert [f["name"] for f in diff["flights"]] == NAMES
    # the blueprint: the Flights and Diff tabs, then one tab per flight holding the four single-flight layouts
    reader = rc.RrdReader(out)
    shown: list[str] = []
    for ch in reader.stream(store=reader.blueprints()[0]):
        rb = ch.to_record_batch()
        for col in ("ContainerBlueprint:display_name", "ViewBlueprint:display_name"):
            if col in rb.schema.names:
                shown += [str(x[0] if isinstance(x, list) else x) for x in rb.column(col).to_pylist() if x]
    assert {"Flights", "Diff", *NAMES, "Review", "Estimators", "Identification", "Actuators"} <= set(shown)
    assert {title for _, title in OVERLAYS} <= set(shown)


def test_push_alignment_puts_the_first_contact_at_zero(compared) -> None:
    out, diff, _stdout, _stderr = compared
    ents = read_rrd(out)
    for f in diff["flights"]:
        name = f["name"]
        zero_s = f["align"]["zero_s"]
        assert f["align"]["mode"] == "push" and f["align"]["warning"] is None
        assert abs(zero_s - PUSH_S) < 0.1, (name, zero_s)  # the push ramps in from 0.8 s in every flight
        ft, lt = _imu_times(ents, name)
        np.testing.assert_array_equal(ft, lt - lt[0] - round(zero_s * 1e9))
        # the flight's own event timeline: its first contact starts at flight_time 0
        c = ents[f"/flights/{name}/events/contacts"]
        v = c.scalars()[:, 0]
        assert c.times[int(np.argmax(v > 0.5))] == 0


def test_start_cargo_and_offset_alignment(prepared: dict[str, Any], tmp_path: Path) -> None:
    ents = _write(prepared, tmp_path / "start.rrd", Align())
    for n in NAMES:
        ft, lt = _imu_times(ents, n)
        assert ft[0] == 0 and lt[0] == T0_NS + SHIFT_NS[n]

    warnings: list[str] = []
    ents = _write(prepared, tmp_path / "cargo.rrd", parse_align("cargo"), warnings)
    ft, lt = _imu_times(ents, "bravo")
    zero = lt[0] - ft[0]
    assert abs((zero - lt[0]) * 1e-9 - LOAD_S) < 0.05  # bravo's cargo loaded at 1.6 s
    seg = ents["/flights/bravo/overlay/mass"]
    assert seg.times[2] == 0 and seg.scalars()[2, 0] > seg.scalars()[0, 0] + 2.0  # the heavier segment from zero
    assert sorted(warnings) == [f"flight {n}: no cargo to align on: its event timeline has no cargo event; its start "
                                f"is used" for n in ("alpha", "charlie")]
    for n in ("alpha", "charlie"):
        assert _imu_times(ents, n)[0][0] == 0

    ents = _write(prepared, tmp_path / "offset.rrd", parse_align("offset:alpha=1.5,charlie=-0.25"))
    assert _imu_times(ents, "alpha")[0][0] == -1_500_000_000
    assert _imu_times(ents, "bravo")[0][0] == 0
    assert _imu_times(ents, "charlie")[0][0] == 250_000_000


def _ground_log() -> FlightLog:
    """On the ground until 1.3 s (thrust ramping 0 → 1.1 × the weight over 0.5-1.5 s), then rising at 0.5 m/s."""
    p = load_profile("paper")
    w = p.nominal.mass * p.vehicle.gravity
    t = np.arange(0, 300, dtype=np.int64) * 10_000_000 + T0_NS  # 100 Hz, 3 s
    ts = (t - T0_NS) * 1e-9
    up = np.clip(ts - 1.3, 0, None) * 0.5
    pose = np.column_stack([np.zeros_like(ts), np.zeros_like(ts), -up, np.ones_like(ts), *([np.zeros_like(ts)] * 3)])
    thrust = np.clip((ts - 0.5) / 1.0, 0, 1) * 1.1 * w / 4
    act = np.column_stack([thrust] * 4 + [np.zeros_like(ts)] * 4)
    prov = Provenance("test", "test", "header")
    return FlightLog([Stream("pose", t, pose, STREAMS["pose"].channels, prov),
                      Stream("actuators", t, act, STREAMS["actuators"].channels[:8], prov)])


def test_takeoff_alignment(prepared: dict[str, Any], tmp_path: Path) -> None:
    ground = review_log(_ground_log(), load_profile("paper"), compare=False)
    zero, problem = flight_zero(ground, Align("takeoff"), "ground")
    assert problem is None and abs((zero - T0_NS) * 1e-9 - 1.3) <= 0.021  # it leaves the ground at 1.3 s
    zero, problem = flight_zero(prepared["alpha"], Align("takeoff"), "alpha")  # a simulated flight starts hovering
    assert zero == prepared["alpha"].log.t_start_ns and problem is not None and "starts in the air" in problem
    got: list[str] = []
    write_flights([("ground", ground.log, ground), ("alpha", prepared["alpha"].log, prepared["alpha"])],
                  tmp_path / "takeoff.rrd", align=Align("takeoff"), warn=got.append)
    ents = read_rrd(tmp_path / "takeoff.rrd")
    pose = ents["/flights/ground/signals/pose/position"]
    at_zero = np.flatnonzero(pose.times == 0)  # a pose sample is flight_time zero: the takeoff
    assert at_zero.size == 1 and abs(pose.log_times[at_zero[0]] - T0_NS - 1_300_000_000) <= 20_000_000
    assert len(got) == 1 and got[0].startswith("flight alpha: no takeoff to align on: it starts in the air")


def test_diff_lists_exactly_what_differs(compared) -> None:
    out, diff, _stdout, stderr = compared
    d = diff["differences"]
    assert [(p["key"], p["source"]) for p in d["parameters"]] == [("admittance.horizontal.M", "analysis"),
                                                                   ("MPC_XY_P", "log")]
    m = d["parameters"][0]["values"]
    assert m == {"alpha": 0.5, "bravo": 1.0, "charlie": 0.5}
    xy = d["parameters"][1]["values"]
    assert xy["alpha"] == pytest.approx(0.95) and xy["bravo"] == pytest.approx(1.2) and xy["charlie"] is None
    assert d["log_parameters_not_stored"] == ["charlie"]
    assert d["streams"] == {"battery": {"alpha": 10.0, "bravo": 10.0, "charlie": None}}
    by = {f["name"]: f for f in diff["flights"]}
    assert len(by["alpha"]["mass_segments"]) == 1 and abs(by["alpha"]["mass_segments"][0]["mass_kg"] - 10.565) < 0.3
    bravo = [s["mass_kg"] for s in by["bravo"]["mass_segments"]]
    assert len(bravo) == 2 and abs(bravo[0] - 7.635) < 0.3 and abs(bravo[1] - 10.565) < 0.4
    for f in diff["flights"]:
        assert {"dob", "kf", "ukf", "momentum", "best"} <= set(f["estimator_rmse"])  # truth is in every flight
        assert f["estimator_rmse"]["dob"]["fx"] < 3.0
        assert f["duration_s"] == pytest.approx(SECONDS, abs=0.01)
        assert f["streams"]["imu"]["rate_hz"] == pytest.approx(1000.0)
        for key in ("com_offset_by_segment", "J_diag_by_segment", "handle_arm_m", "rendered_admittance",
                    "phri_fidelity", "warnings"):
            assert key in f
    # the same table in the recording and in the terminal summary (stderr under --json)
    doc = read_rrd(out)["/diff"].static["TextDocument:text"][0]
    for text in (doc, stderr):
        assert "parameters that differ (2):" in text
        rows = [ln.split() for ln in text.splitlines()
                if ln.strip().startswith(("admittance.horizontal.M", "MPC_XY_P"))]
        assert rows == [["admittance.horizontal.M", "analysis", "0.5", "1", "0.5"],
                        ["MPC_XY_P", "log", "0.95", "1.2", "-"]]
        assert "not stored by the format of charlie" in text


def test_one_log_is_still_the_single_review(sim_flight, tmp_path: Path) -> None:
    """One LOG: the single-flight tree at the root, as ever; ``--align`` moves its flight_time zero."""
    path, log = sim_flight
    out = tmp_path / "one.rrd"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main([str(path), "-o", str(out), "--no-progress", "--no-compare",
                     "--align", "offset:exp3-cargo-3s=1"]) == 0
    ents = read_rrd(out)
    assert "/signals/imu/accel" in ents and not any(k.startswith("/flights") for k in ents)
    assert ents["/signals/imu/accel"].times[0] == -1_000_000_000
    assert ents["/signals/imu/accel"].log_times[0] == log["imu"].t_ns[0]


def _flight_lines(png: Path) -> tuple[list[str], dict[str, int]]:
    """What a screenshot of the Flights tab shows: the problems found (empty: none) and, per flight, the number of
    its six plots that show its line."""
    import matplotlib.image as mpimg

    img = mpimg.imread(png)[..., :3]  # (H, W, 3) float in [0, 1]
    assert img.shape[:2] == (900, 1600)
    h, w = img.shape[:2]
    body = img[int(0.08 * h):int(0.86 * h)]  # below the top bar and tabs, above the time panel
    bh = body.shape[0]
    seen = {n: 0 for n in NAMES}
    several = 0
    problems = []
    for row in range(2):
        for col in range(3):
            pane = body[row * bh // 2:(row + 1) * bh // 2, col * w // 3:(col + 1) * w // 3]
            drawn = [n for n, rgb in zip(NAMES, flight_colors(3), strict=True)
                     if np.all(np.abs(pane - np.asarray(rgb) / 255.0) < 0.12, axis=-1).mean() > 5e-4]
            if not drawn:
                problems.append(f"plot {row * 3 + col + 1} of 6 shows no flight's line")
            several += len(drawn) >= 2
            for n in drawn:
                seen[n] += 1
    if several < 5:
        problems.append(f"only {several} of the 6 plots show two flights or more")
    if min(seen.values()) < 5:
        problems.append(f"flights' lines in fewer than 5 of the 6 plots: {seen}")
    return problems, seen


def test_flights_tab_in_headless_chromium(prepared: dict[str, Any], tmp_path: Path) -> None:
    """The Flights tab (the default with several flights) shows one line per flight, in the flight's colour: a line
    in each of its six plots, two flights' or more in five of them, and every flight's in five or six (alpha and
    charlie fly the same scenario: their identified masses are one line, the later drawn over the other); a colour
    counts when it covers more of a plot than its legend's dot (< 3e-4).

    One retry: on a loaded machine the viewer's welcome page (not yet connected to the recording's server) has been
    captured as the settled picture (:func:`dashboards.viewer.screenshot` waits for a page that is not blank and
    then for two equal captures)."""
    if shutil.which("chromium") is None and not Path("/usr/bin/chromium").is_file():
        pytest.fail("this test needs Debian's chromium at /usr/bin/chromium: .ci/run installs it "
                    "(apt-get install -y chromium)")
    from dashboards.viewer import screenshot

    out = tmp_path / "flights.rrd"
    write_flights([(n, prepared[n].log, prepared[n]) for n in NAMES], out, align=Align("push"), warn=lambda _: None)
    problems: list[str] = []
    for attempt in range(2):
        png = screenshot(out, tmp_path / f"flights-{attempt}.png", settle_s=5.0)
        problems, _seen = _flight_lines(png)
        if not problems:
            break
    assert not problems, problems


def test_cli_errors_before_any_work(flights: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.rrd"
    for argv, message in (
            (["--blueprint", "nope"], "choose one of Flights, Diff, Review, Estimators, Identification, Actuators"),
            (["--align", "offset:zulu=1"], "--align offset: no flight named 'zulu'; the flights are alpha, bravo"),
            (["--align", "sideways"], "expected start, takeoff, push, cargo or offset"),
            (["--set", "zulu:admittance.horizontal.M=2"], "no flight named 'zulu'"),
            (["--flight-profile", "alpha=nope"], "nope")):
        assert main([str(flights), "-o", str(out), "--no-progress", *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), str(tmp_path / "empty"), "-o", str(out)]) == 2
    assert "no flight logs found in" in capsys.readouterr().err
