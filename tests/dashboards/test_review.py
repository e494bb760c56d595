"""palletrone-review: the .rrd read back with rerun.chunk.RrdReader against the FlightLog it came from."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import rerun.chunk as rc

from dashboards import data as review_data
from dashboards import record as review_record
from dashboards.blueprints import BLUEPRINTS, blueprint, blueprint_name
from dashboards.cli import main
from dashboards.errors import UnknownBlueprintError
from dashboards.record import GROUP_NAMES
from dashboards.review import review_log, write_review
from dashboards.viewer import free_port
from palletrone_logs import FlightLog, load
from palletrone_logs.schema import STREAMS
from palletrone_logs.writers import write
from replay.params import load_profile

from .conftest import read_rrd


def test_every_stream_is_logged_whole_with_both_timelines(reviewed) -> None:
    _out, log, ents, _stdout = reviewed
    t0 = log.t_start_ns
    checked = 0
    for name, s in log.items():
        for group, gname in zip(STREAMS[name].groups, GROUP_NAMES[name], strict=True):
            if group[0] not in s.channels:
                continue
            e = ents[f"/signals/{name}/{gname}"]
            np.testing.assert_array_equal(e.times, np.asarray(s.t_ns) - t0)  # flight_time: ns since the first sample
            np.testing.assert_array_equal(e.log_times, np.asarray(s.t_ns))  # log_time: the log's own clock
            np.testing.assert_array_equal(e.scalars(), s.columns(*group))
            assert e.static["SeriesLines:names"] == ([f"ref {c}" for c in group] if name == "reference"
                                                     else list(group))
            checked += 1
    assert checked == 23  # every group of the 12 simulated streams (actuators: thrust, servo, servo_cmd)


def test_derived_attitude_and_saturation(reviewed) -> None:
    _out, log, ents, _ = reviewed
    q = log["pose"].columns("qw", "qx", "qy", "qz")
    rp = ents["/signals/pose/roll_pitch"].scalars()
    # roll from the quaternion directly: atan2(2(w x + y z), 1 - 2(x² + y²))
    roll = np.degrees(np.arctan2(2 * (q[:, 0] * q[:, 1] + q[:, 2] * q[:, 3]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)))
    np.testing.assert_allclose(rp[:, 0], roll, atol=1e-9)
    assert np.max(np.abs(rp)) < 5.0  # a fully-actuated vehicle stays level (deg)
    sat = ents["/signals/actuators/saturated"].scalars()
    assert sat.shape == (len(log["actuators"]), 1) and set(np.unique(sat)) <= set(range(9))


def test_estimators_beside_truth(reviewed) -> None:
    _out, log, ents, _ = reviewed
    from replay.estimate import estimate

    est = estimate(log, load_profile("paper")).table
    truth = log["human_wrench_truth"]
    for i, ch in enumerate(("fx", "fy", "fz", "tz")):
        dob = ents[f"/estimators/{ch}/dob"]
        np.testing.assert_array_equal(dob.times, est["t_ns"].to_numpy() - log.t_start_ns)
        np.testing.assert_array_equal(dob.scalars()[:, 0], est[f"human_{ch}"].to_numpy())
        np.testing.assert_array_equal(ents[f"/estimators/{ch}/truth"].scalars()[:, 0],
                                      truth.columns("fx", "fy", "fz", "tz")[:, i])


def test_identification_and_scene(reviewed) -> None:
    _out, log, ents, stdout = reviewed
    seg = ents["/ident/mass/segments"].scalars()[:, 0]
    assert abs(seg[0] - 10.565) < 0.3  # 7.635 kg vehicle + 2.93 kg cargo (sample_logs/README.md)
    rls = ents["/ident/mass/recursive"]
    assert len(rls.times) == len(log["imu"])
    assert ents["/ident/frf"].static["EncodedImage:media_type"] == ["image/png"]
    # diag(J) is not identifiable on any axis of this flight, and the review must say so rather than show a number
    # (the profile's J = 0.458 kg·m² echoed, replay/profiles/paper.toml, or a fit that read human_wrench_truth,
    # which identification never does: issue 14). Why: ident/inertia.py fits only contact-free samples and needs
    # >= MIN_FIT_S = 1 s of them with an angular-excitation SNR >= 5; in the first 3 s of exp3-cargo
    # (tests/dashboards/conftest.py, replay/scenarios.py::_exp3) the vehicle hovers level until the person's push
    # ramps in from 0.8 s (their yaw torque from 1.5 s), so less than 1 s is contact-free and nothing turns the
    # vehicle in it (measured: excitation SNR 0.0, fitted on 0.00 s, on all three axes).
    inertia = ents["/ident/inertia"].static["TextDocument:text"][0].splitlines()
    assert [row for row in inertia if row.startswith("| 0 ")] == \
        ["| 0 | not identifiable | not identifiable | not identifiable | actuators, contact-free samples |"], inertia
    assert not any(row.startswith("| 1 ") for row in inertia) and "±" not in "\n".join(inertia)  # one mass segment
    assert "inertia diag(J), segment 0: [not identifiable, not identifiable, not identifiable] kg·m²" in stdout
    # the vehicle's transform follows the pose (thinned to <= 50 Hz), translation equal to the pose
    v = ents["/world/vehicle"]
    pose = log["pose"]
    k = np.searchsorted(np.asarray(pose.t_ns) - log.t_start_ns, v.times)
    np.testing.assert_allclose(np.asarray(v.column("Transform3D:translation"), dtype=float).reshape(-1, 3),
                               pose.columns("x", "y", "z")[k], rtol=0, atol=1e-6)  # stored as float32
    assert np.diff(v.times).min() >= 20_000_000 - 1
    for i in range(1, 5):
        assert len(ents[f"/world/vehicle/rotor_{i}/thrust"].times) == len(ents[f"/world/vehicle/rotor_{i}"].times)
    assert ents["/world/vehicle/cargo"].times.size >= 1  # cargo on board from the start (mass_truth)
    assert "/world/vehicle/human_force/truth" in ents and "/world/vehicle/human_force/estimate" in ents
    assert "identified mass" in stdout and "estimators (" in stdout and "open it with: rerun" in stdout


def test_one_default_blueprint_store(reviewed) -> None:
    out, *_ = reviewed
    reader = rc.RrdReader(out)
    assert len(reader.recordings()) == 1
    bps = reader.blueprints()
    assert len(bps) == 1  # default_blueprint only, never also send_blueprint
    assert bps[0].application_id == reader.recordings()[0].application_id == "palletrone-review"
    assert sum(1 for _ in reader.stream(store=bps[0])) > 10  # views and containers


def test_blueprints_are_data() -> None:
    for name in BLUEPRINTS:
        assert blueprint(name) is not None
        assert blueprint_name(name.upper()) == name
    with pytest.raises(UnknownBlueprintError, match="Review, Estimators, Identification, Actuators"):
        blueprint_name("nope")


def _partial(log: FlightLog, keep: list[str], path: Path) -> Path:
    return write(FlightLog([log[n] for n in keep], log.metadata), path)


def test_log_lacking_streams_still_produces_a_recording(sim_flight, tmp_path: Path) -> None:
    _path, log = sim_flight
    src = _partial(log, ["imu", "wrench_cmd"], tmp_path / "bare.mcap")
    out = tmp_path / "bare.rrd"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([str(src), "-o", str(out), "--no-progress"]) == 0
    text = buf.getvalue()
    ents = read_rrd(out)
    assert "/signals/imu/accel" in ents and "/estimators/fx/dob" in ents and "/world/vehicle/body" in ents
    assert "/estimators/fx/truth" not in ents and "/signals/pose/position" not in ents
    assert "/world/vehicle/rotor_1/thrust" in ents  # thrust from wrench_cmd through the inverse allocation
    for needed in ("no human_wrench_truth", "no pose", "no actuators", "no reference"):
        assert needed in text
    assert "not in the log: pose, velocity, actuators" in text

    only_pose = _partial(log, ["pose"], tmp_path / "pose.mcap")
    out2 = tmp_path / "pose.rrd"
    with contextlib.redirect_stdout(io.StringIO()) as buf2:
        assert main([str(only_pose), "-o", str(out2), "--no-progress"]) == 0
    assert "the log lacks imu (accel and gyro) and wrench_cmd or actuators" in buf2.getvalue()
    ents2 = read_rrd(out2)
    assert "/world/vehicle" in ents2 and "/signals/pose/position" in ents2 and "/estimators/fx/dob" not in ents2
    assert len(rc.RrdReader(out2).blueprints()) == 1


def test_estimators_take_any_mapping(sim_flight, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A comparison with another estimator goes through
    the same logging and table as the DOB alone (a fake compare_flight: the DOB's estimate plus 5 N on fx)."""
    _path, log = sim_flight
    params = load_profile("paper")

    def fake_compare(lg: FlightLog, p: object) -> SimpleNamespace:
        from replay.estimate import estimate

        tab = estimate(lg, p).table  # type: ignore[arg-type]
        series = pd.DataFrame({"t_ns": tab["t_ns"]})
        for name, off in (("dob", 0.0), ("fake", 5.0)):
            for c in ("fx", "fy", "fz", "tz"):
                series[f"{name}_{c}"] = tab[f"human_{c}"] + (off if c == "fx" else 0.0)
        report = {"truth": True, "estimators": {"fake": {"lag_s": {"fx": 0.012, "fy": 0.02}, "us_per_sample": 3.5}},
                  "disturbances": []}
        return SimpleNamespace(series=series, report=report)

    monkeypatch.setattr(review_data, "_compare_flight", lambda: fake_compare)
    data = review_log(log, params)
    assert data.estimators is not None and list(data.estimators.series) == ["dob", "fake"]
    rows = {r["name"]: r for r in review_data.comparison_rows(data.estimators)}
    dob_fx = rows["dob"]["rmse"]["fx"]
    assert 5.0 - dob_fx <= rows["fake"]["rmse"]["fx"] <= 5.0 + dob_fx  # triangle inequality: |RMS(e + 5) - 5| <= RMS(e)
    assert rows["fake"]["rmse"]["fy"] == pytest.approx(rows["dob"]["rmse"]["fy"])
    assert rows["fake"]["lag_s"] == 0.02 and rows["fake"]["us_per_sample"] == 3.5
    res = write_review(data, tmp_path / "fake.rrd")
    assert "fake" in res.summary and "ident.compare.compare_flight" in res.summary
    ents = read_rrd(tmp_path / "fake.rrd")
    np.testing.assert_allclose(ents["/estimators/fx/fake"].scalars()[:, 0],
                               ents["/estimators/fx/dob"].scalars()[:, 0] + 5.0)

    monkeypatch.setattr(review_data, "_compare_flight", lambda: None)
    dob_only = review_log(log, params)
    assert dob_only.estimators is not None and list(dob_only.estimators.series) == ["dob"]
    assert "comparison is not available" in dob_only.estimators.notes[0]


def test_comparison_runs_beside_the_rest_of_the_review(sim_flight, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison runs in the background: prepare returns while it is still running (here it waits for the raw
    streams to be logged), the estimators are logged once it is done, and an error it raises reaches the caller."""
    import threading

    _path, log = sim_flight
    params = load_profile("paper")
    streams_logged = threading.Event()
    real_log_stream = review_record.log_stream

    def log_stream_then_signal(*args: object, **kw: object) -> object:
        out = real_log_stream(*args, **kw)  # type: ignore[arg-type]
        streams_logged.set()
        return out

    def slow_compare(lg: FlightLog, p: object) -> SimpleNamespace:
        assert streams_logged.wait(30), "the raw streams were not logged while the comparison ran"
        from replay.estimate import estimate

        tab = estimate(lg, p).table  # type: ignore[arg-type]
        late = {f"late_{c}": tab[f"human_{c}"] for c in ("fx", "fy", "fz", "tz")}
        series = pd.DataFrame({"t_ns": tab["t_ns"], **late})
        return SimpleNamespace(series=series, report={"truth": True, "estimators": {}, "disturbances": []})

    monkeypatch.setattr(review_data, "_compare_flight", lambda: slow_compare)
    monkeypatch.setattr(review_record, "log_stream", log_stream_then_signal)
    data = review_log(log, params)
    assert not data.pending_estimators.done()  # type: ignore[union-attr]
    res = write_review(data, tmp_path / "late.rrd")
    assert data.estimators is not None and "late" in data.estimators.series and "late" in res.summary
    ents = read_rrd(tmp_path / "late.rrd")
    assert "/estimators/fx/late" in ents and "/summary" in ents

    def failing_compare(lg: FlightLog, p: object) -> SimpleNamespace:
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(review_data, "_compare_flight", lambda: failing_compare)
    broken = review_log(log, params)
    with pytest.raises(ZeroDivisionError, match="boom"):
        write_review(broken, tmp_path / "broken.rrd")
    assert not (tmp_path / "broken.rrd").exists()  # no partial output


def test_series_from_frame_fills_missing_channels() -> None:
    frame = pd.DataFrame({"t_ns": [1, 2], "kf_fx": [1.0, 2.0], "kf_fy": [0.0, 0.0], "kf_fz": [3.0, 4.0],
                          "truth_fx": [0.0, 0.0]})
    series = review_data.series_from_frame(frame)
    assert list(series) == ["kf"]
    s = series["kf"]
    assert s.values.shape == (2, 4) and np.isnan(s.values[:, 3]).all()


def test_cli_errors_and_spawn_without_display(sim_flight, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = sim_flight
    assert main([str(path), "-o", str(tmp_path / "x.rrd"), "--blueprint", "nope"]) == 2
    assert "unknown blueprint 'nope'" in capsys.readouterr().err
    assert main([str(path), "-o", str(tmp_path / "x.rrd"), "--bind", "0.0.0.0"]) == 2
    assert "--bind only applies to --serve-web" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "m.rrd")]) == 2
    assert not (tmp_path / "m.rrd").exists()
    free = free_port()
    assert main([str(path), "-o", str(tmp_path / "c.rrd"), "--connect", f"rerun+http://127.0.0.1:{free}/proxy"]) == 2
    assert "no viewer listening at 127.0.0.1" in capsys.readouterr().err  # fails fast instead of hanging at flush
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "spawn.rrd"
    assert main([str(path), "-o", str(out), "--spawn", "--no-progress", "--no-compare"]) == 1
    err = capsys.readouterr().err
    assert "no display: neither DISPLAY nor WAYLAND_DISPLAY is set" in err and "no viewer will open" in err
    assert out.stat().st_size > 0 and len(rc.RrdReader(out).recordings()) == 1


def test_bundled_default_flight_is_reviewed_without_log_argument(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["--no-progress", "--no-compare"]) == 0
    out = capsys.readouterr().out
    assert "exp3-cargo.mcap" in out and (tmp_path / "review.rrd").is_file()
    ents = read_rrd(tmp_path / "review.rrd")
    assert len(ents["/signals/imu/accel"].times) == len(load(Path(out.split()[0]))["imu"])


def test_servers_bind_to_localhost_unless_told() -> None:
    """Issue 7: ``--serve-web`` (and the screenshot's server) bind to 127.0.0.1 unless ``--bind`` says otherwise."""
    from dashboards.cli import build_parser
    from dashboards.viewer import serve_command

    args = build_parser().parse_args(["--serve-web"])
    assert args.bind == "127.0.0.1"
    cmd = serve_command(Path("r.rrd"), args.bind, 9090, 9876)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert build_parser().parse_args(["--serve-web", "--bind", "0.0.0.0"]).bind == "0.0.0.0"
