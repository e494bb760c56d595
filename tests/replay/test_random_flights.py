"""Randomized flights (issue 16, section 2): the draw stays in its documented ranges, a seed is one file, and the
written flights load back through the loaders (topic map, frames, rates, jitter, latency, a dropped burst, the
metadata) and replay to their on-board estimates."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import FlightLog, load
from palletrone_logs.cli import main as main_logs
from palletrone_logs.frames import quat_to_yaw
from palletrone_logs.mapping import load_topic_map
from replay.cli import main
from replay.flight import FlightAnalysis
from replay.params import Params, apply_overrides
from replay.randomflight import (
    SPEC_KEY,
    FlightSpec,
    RandomFlightError,
    draw,
    plant_params,
    simulate_spec,
    write_random,
    write_spec,
)
from replay.sim import simulate
from replay.simlog import T0_NS
from tests.reference import REPLAY_MATCH

ROOT = Path(__file__).resolve().parents[2]
G = 9.80665
DRAWS = 200


def _find(pred: Callable[[FlightSpec], bool], duration: float) -> FlightSpec:
    """The first seed's flight (with ``duration``) that ``pred`` accepts: the tests pick their flights by what they
    must exercise, from draws alone (cheap)."""
    for seed in range(2000):
        spec = draw(seed, duration=duration)
        if pred(spec):
            return spec
    raise AssertionError("no seed in 0..1999 draws such a flight")  # pragma: no cover


# -- the draw ---------------------------------------------------------------------------------------------------------


def _check_ranges(spec: FlightSpec, nominal_mass: float, nominal_inertia: tuple[float, ...]) -> None:
    """Every draw of ``spec`` inside the ranges of issue 16 / the module docstring's table (numbers written here
    again, so that a change of the module's constants shows)."""
    tm, v = spec.timing, spec.vehicle
    assert 20.0 <= spec.duration_s <= 60.0
    assert tm.loop_rate_hz in (200.0, 250.0, 400.0, 500.0, 1000.0)
    assert tm.imu_every in (1, 2, 4, 5) and tm.loop_rate_hz % tm.imu_every == 0 and tm.imu_rate_hz >= 100.0
    assert tm.aux_every in (1, tm.imu_every, round(tm.loop_rate_hz / 100))
    assert 50.0 - 1e-9 <= tm.pose_rate_hz <= 200.0 + 1e-9
    assert 0.005 - 1e-12 <= tm.pose_latency_s <= 0.030 + 1e-12 and tm.pose_latency_frames >= 1
    assert 0.0 <= tm.jitter <= 0.2
    if tm.drop is not None:
        assert 0.2 * spec.duration_s <= tm.drop.start_s <= 0.8 * spec.duration_s
        assert 0.1 <= tm.drop.duration_s <= 1.0 and tm.drop.streams in ("pose", "all")
    assert 0.9 <= v.mass_factor <= 1.5 and v.mass_kg == pytest.approx(v.mass_factor * nominal_mass, rel=1e-12)
    assert float(np.linalg.norm(v.com_m)) <= 0.03 + 1e-12
    assert all(0.7 <= f <= 1.3 for f in v.inertia_factors)
    np.testing.assert_allclose(v.inertia_kgm2, np.multiply(v.inertia_factors, nominal_inertia), rtol=1e-12)
    assert 0.0 <= v.motor_time_constant_s <= 0.06 and 0.0 <= v.servo_time_constant_s <= 0.06
    assert all(0.5 <= f <= 3.0 for f in (*v.noise_factors, *v.bias_factors))
    assert spec.output.layout in ("project", "generic") and spec.output.container in ("mcap", "db3", "bag")
    aboard = spec.initial_cargo
    last_cargo = -math.inf
    for e in spec.events:
        assert 0.0 <= e.start_s <= e.end_s <= spec.duration_s - 1.0
        if e.kind in ("load", "unload"):
            assert e.start_s == e.end_s and e.start_s - last_cargo >= 3.0 and e.start_s <= spec.duration_s - 3.0
            assert (aboard is None) == (e.kind == "load")  # a load only with none on board, an unload only with one
            aboard, last_cargo = e.cargo, e.start_s
            if e.cargo is not None:
                c = e.cargo
                assert 0.5 <= c.mass_kg <= 3.0 and c.position_m[2] == -0.25
                assert c.position_m == (0.0, 0.0, -0.25) if c.centred else max(map(abs, c.position_m[:2])) <= 0.15
            continue
        assert e.release in ("slow", "abrupt")
        if e.release == "abrupt":
            assert 0.02 <= e.release_s <= 0.08
        elif e.kind != "gust":
            assert 0.4 <= e.release_s <= 1.2
        f = np.asarray(e.force_n)
        if e.kind == "push":
            nz = np.flatnonzero(f)
            assert e.label == "".join("xyz"[i] for i in nz) and np.all(e.torque_nm == np.zeros(3))
            limits = [15.0, 12.0, 12.0] if len(nz) == 1 else [7.0] * 3
            assert all((3.0 if len(nz) > 1 else 5.0) <= abs(f[i]) <= limits[i] for i in nz)
            assert 0.2 <= e.rise_s <= 0.8 and 0.8 - 1e-9 <= e.end_s - e.start_s - e.rise_s - e.release_s <= 3.0
        elif e.kind == "twist":
            assert e.force_n == (0.0, 0.0, 0.0) and e.torque_nm[:2] == (0.0, 0.0) and 1.0 <= abs(e.torque_nm[2]) <= 3.0
        elif e.kind == "pull":
            tension = float(np.linalg.norm(f))
            assert 3.0 <= tension <= 12.0 and 0.0 <= math.degrees(math.asin(f[2] / tension)) <= 20.0 + 1e-9
            assert 0.1 <= e.rise_s <= 0.5 and 2.0 - 1e-9 <= e.end_s - e.start_s - e.rise_s - e.release_s <= 8.0
        else:
            assert e.kind == "gust" and 0.2 <= e.rise_s <= 1.0 and 0.2 <= e.release_s <= 1.0
            if e.label == "down":
                assert f[0] == f[1] == 0.0 and 3.0 <= f[2] <= 10.0
            else:
                assert f[2] == 0.0 and 3.0 <= float(np.linalg.norm(f)) <= 12.0
    # the segments: the plant's mass, vehicle + cargo
    cargo_masses = [spec.initial_cargo.mass_kg if spec.initial_cargo else 0.0] + [
        e.cargo.mass_kg if e.cargo else 0.0 for e in spec.events if e.kind in ("load", "unload")]
    assert [s.mass_kg for s in spec.segments] == pytest.approx([v.mass_kg + m for m in cargo_masses], rel=1e-12)
    assert spec.segments[0].start_s == 0.0 and spec.segments[-1].end_s == spec.duration_s


def test_every_draw_stays_in_its_documented_range(paper: Params) -> None:
    specs = [draw(seed) for seed in range(DRAWS)]
    for spec in specs:
        _check_ranges(spec, paper.nominal.mass, paper.nominal.inertia)
    # ... and the ranges are used: every rate, every kind of event, both layouts, every container
    events = [e for s in specs for e in s.events]
    assert {s.timing.loop_rate_hz for s in specs} == {200.0, 250.0, 400.0, 500.0, 1000.0}
    assert {s.timing.imu_every for s in specs} == {1, 2, 4, 5}
    assert {s.timing.drop.streams if s.timing.drop else None for s in specs} == {None, "pose", "all"}
    assert {e.kind for e in events} == {"push", "twist", "pull", "gust", "load", "unload"}
    assert {e.label for e in events if e.kind == "push"} == {"x", "y", "z", "xy", "xz", "yz", "xyz"}
    assert {e.release for e in events if e.kind == "push"} == {"slow", "abrupt"}
    assert {e.label for e in events if e.kind in ("load", "unload")} == {"centre", "off-centre"}
    assert {e.label for e in events if e.kind == "gust"} == {"horizontal", "down"}
    assert any(s.initial_cargo is not None for s in specs) and any(s.initial_cargo is None for s in specs)
    assert all(s.events for s in specs)  # 20-60 s always hold an event
    gaps = [b.start_s - a.end_s for s in specs for a, b in zip(s.events, s.events[1:], strict=False)]
    assert min(gaps) < 0.0 and max(gaps) > 3.0  # overlapping events (no quiet stretch) and long quiet stretches
    assert min(s.events[0].start_s for s in specs if s.events) < 0.3  # no quiet hover before the first event
    assert {(s.output.layout, s.output.container) for s in specs} == {
        (lay, c) for lay in ("project", "generic") for c in ("mcap", "db3", "bag")}
    assert max(s.timing.jitter for s in specs) > 0.19 and min(s.timing.jitter for s in specs) < 0.01


def test_a_seed_is_one_flight_and_seeds_differ() -> None:
    a, b = draw(7), draw(7)
    assert a == b and FlightSpec.from_json(a.to_json()) == a
    assert draw(8) != a and draw(8).to_json() != a.to_json()
    # --duration changes the events (laid out over the new span) and nothing else
    short = draw(7, duration=9.0)
    assert short.duration_s == 9.0 and (short.timing.loop_rate_hz, short.vehicle) == (a.timing.loop_rate_hz, a.vehicle)
    assert all(e.end_s <= 8.0 for e in short.events)
    with pytest.raises(RandomFlightError, match="not a random flight's spec"):
        FlightSpec.from_json(json.dumps({"seed": 1}))
    with pytest.raises(RandomFlightError, match="layout"):
        draw(1, layout="ros3")


def test_the_plant_is_the_draw_and_the_nominal_model_the_profile(paper: Params) -> None:
    spec = draw(3)
    p = plant_params(spec, paper)
    v = spec.vehicle
    assert (p.loop.rate_hz, p.vehicle.mass, p.vehicle.com, p.vehicle.inertia) == (
        spec.timing.loop_rate_hz, v.mass_kg, v.com_m, v.inertia_kgm2)
    assert p.vehicle.rotors.motor_time_constant == v.motor_time_constant_s
    assert p.sensors.gyro_noise_std == pytest.approx(paper.sensors.gyro_noise_std * v.noise_factors[1], rel=1e-15)
    assert p.nominal == paper.nominal and p.dob == paper.dob and p.pid == paper.pid  # the analysis's model: the paper's
    with pytest.raises(RandomFlightError, match=r"vehicle\.mass is drawn"):
        plant_params(spec, paper, ["vehicle.mass=9"])


def test_the_pose_latency_is_the_drawn_one_in_the_closed_loop(paper: Params) -> None:
    """The plant delays its pose by whole frames (module docstring); the drawn latency is what the controller sees:
    every frame's position is the body's position exactly ``pose_latency_s`` earlier."""
    for spec in (_find(lambda s: s.timing.pose_latency_frames >= 2, 3.0),
                 _find(lambda s: s.timing.pose_latency_frames == 1 and s.timing.pose_every >= 5, 3.0)):
        spec = dataclasses.replace(spec, vehicle=dataclasses.replace(spec.vehicle, com_m=(0.0, 0.0, 0.0)))
        p = apply_overrides(plant_params(spec, paper), ["sensors.position_noise_std=0"])
        n = round(3.0 * p.loop.rate_hz)
        t = np.arange(n) * p.loop.dt
        human = np.zeros((n, 6))
        human[:, 0] = 10.0 * np.clip(t - 0.5, 0.0, 1.0)  # a moving body
        r = simulate(p, 3.0, human=human, seed=0)
        tm = spec.timing
        lag = tm.pose_latency_frames * tm.pose_every
        frames = np.arange(0, n, tm.pose_every)
        frames = frames[frames >= lag]
        measured, true = r.signals["meas_position"][frames], r.signals["position"][frames - lag]
        assert float(np.max(np.abs(true[:, 0] - true[0, 0]))) > 0.05  # it moved
        np.testing.assert_allclose(measured, true, rtol=0, atol=1e-12)
        assert lag * p.loop.dt == pytest.approx(tm.pose_latency_s, rel=1e-12)


# -- written and loaded back ------------------------------------------------------------------------------------------

DURATION = 6.0
# what the written flights must exercise: a logger stall (an IMU gap), strong jitter, the IMU at a divisor, a lost
# pose; each in the generic layout (ENU/FLU, topic map) in every container, and one in the project's layout
STALL = _find(lambda s: s.timing.drop is not None and s.timing.drop.streams == "all" and s.timing.imu_every == 1
              and s.timing.jitter > 0.1 and s.timing.drop.duration_s > 0.3 and s.timing.pose_latency_frames >= 2,
              DURATION)
DIVISOR = _find(lambda s: s.timing.drop is not None and s.timing.drop.streams == "pose" and s.timing.imu_every > 1
                and s.timing.jitter > 0.1 and s.timing.drop.duration_s > 0.3, DURATION)
CASES = {
    "stall-generic-mcap": (STALL, "generic", "mcap"),
    "stall-generic-db3": (STALL, "generic", "db3"),
    "stall-generic-bag": (STALL, "generic", "bag"),
    "divisor-generic-bag": (DIVISOR, "generic", "bag"),
    "divisor-project-mcap": (DIVISOR, "project", "mcap"),
}


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[FlightSpec, Path, Path | None]]:
    d = tmp_path_factory.mktemp("random")
    out = {}
    for name, (spec, layout, fmt) in CASES.items():
        spec = dataclasses.replace(spec, output=dataclasses.replace(spec.output, layout=layout))
        files = write_spec(spec, d / name, fmt=fmt)
        assert files.log.suffix == f".{fmt}" and (files.topics is not None) == (layout == "generic")
        out[name] = (files.spec, files.log, files.topics)
    return out


def _load(written: dict[str, tuple[FlightSpec, Path, Path | None]], name: str) -> tuple[FlightSpec, FlightLog]:
    spec, path, topics = written[name]
    return spec, load(path, topics)


def _intervals(t_ns: np.ndarray) -> np.ndarray:
    return np.diff(np.asarray(t_ns, dtype=np.int64)).astype(float)


@pytest.mark.parametrize("name", list(CASES))
def test_a_written_flight_loads_back_as_simulated(written: dict[str, tuple[FlightSpec, Path, Path | None]],
                                                  name: str) -> None:
    """Through the loaders (and the topic map in the generic layout) every stream is the simulation's, in NED/FRD:
    stamps identical, values to rounding (the frame conversions are exact up to the quaternion products)."""
    spec, log = _load(written, name)
    assert FlightSpec.from_json(log.metadata.attribute(SPEC_KEY) or "") == spec  # the metadata round-trips
    assert log.metadata.profile == ("project" if spec.output.layout == "project" else "custom:" +
                                    f"{name}.topics.toml")
    assert not any("not mapped" in n for n in log.metadata.notes), log.metadata.notes
    ref = simulate_spec(spec)
    assert set(log) == set(ref)
    for s in ref:
        np.testing.assert_array_equal(log[s].t_ns, ref[s].t_ns, err_msg=s)
        assert log[s].channels == ref[s].channels, s
        if s == "battery" and spec.output.layout == "generic":  # sensor_msgs/BatteryState: float32 volts
            np.testing.assert_allclose(log[s].data, ref[s].data, rtol=1e-7, err_msg=s)
        else:
            np.testing.assert_allclose(log[s].data, ref[s].data, rtol=0, atol=1e-9, err_msg=s)


@pytest.mark.parametrize("name", ["stall-generic-db3", "divisor-generic-bag"])
def test_frames_are_converted_to_ned_frd(written: dict[str, tuple[FlightSpec, Path, Path | None]],
                                         name: str, tmp_path: Path) -> None:
    """The file holds ENU/FLU; loaded with its topic map the IMU reads -g on z while still (FRD: the specific force
    points up, -z) and the pose z is NED's (down); read as if it were NED/FRD, the same file says +g and -z."""
    _spec, path, topics = written[name]
    assert topics is not None
    log = load(path, topics)
    same = tmp_path / "as-is.toml"  # the same topics with no frame: no conversion, the file's own numbers
    same.write_text(re.sub(r'\nframe = "(ENU|FLU)"', "", topics.read_text()))
    raw = load(path, same)
    imu = log["imu"]  # hovering: the specific force is -g along body z (FRD: it points up), pushes or not
    assert float(np.median(imu["accel_z"])) == pytest.approx(-G, abs=0.3)
    assert float(np.median(raw["imu"]["accel_z"])) == pytest.approx(G, abs=0.3)  # FLU in the file
    np.testing.assert_allclose(raw["imu"]["accel_y"], -imu["accel_y"], atol=1e-12)
    z = log["pose"]["z"]
    assert float(np.max(np.abs(z))) > 1e-3
    np.testing.assert_allclose(raw["pose"]["z"], -z, atol=1e-12)  # ENU up = -NED down
    np.testing.assert_allclose(raw["pose"]["x"], log["pose"]["y"], atol=1e-12)  # ENU east = NED y
    # the attitude: ENU yaw (from east, counter-clockwise) = pi/2 - NED yaw (from north, clockwise)
    yaw_ned = quat_to_yaw(log["pose"].columns("qw", "qx", "qy", "qz"))
    yaw_enu = quat_to_yaw(raw["pose"].columns("qw", "qx", "qy", "qz"))
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw_enu + yaw_ned - np.pi / 2))), 0.0, atol=1e-9)
    assert float(np.ptp(yaw_ned)) > 1e-3


@pytest.mark.parametrize("name", ["stall-generic-mcap", "divisor-generic-bag", "divisor-project-mcap"])
def test_rates_jitter_and_latency_are_the_drawn_ones(written: dict[str, tuple[FlightSpec, Path, Path | None]],
                                                     name: str, tmp_path: Path) -> None:
    """Measured from the loaded stamps: the IMU's and the pose's rates, the jitter (every interval within ±j of
    the period, std j/sqrt 6; the IMU at a divisor d shares the loop's clock: j/d), the pose latency (log time minus
    header stamp), and the dropped burst as a gap of its length."""
    spec, path, topics = written[name]
    tm = spec.timing
    log = load(path, topics)
    for stream, period_s, jitter in (("imu", tm.imu_every / tm.loop_rate_hz, tm.jitter / tm.imu_every),
                                     ("pose", tm.pose_every / tm.loop_rate_hz, tm.jitter)):
        dt = _intervals(log[stream].t_ns) * 1e-9
        regular = dt[dt < 3 * period_s]
        assert len(dt) - len(regular) <= 1  # the burst, if it is this stream's
        assert float(np.median(regular)) == pytest.approx(period_s, rel=0.02)
        assert float(np.mean(regular)) == pytest.approx(period_s, rel=1e-3)
        dev = np.abs(regular / period_s - 1.0)
        assert float(dev.max()) <= jitter + 2e-6 and float(dev.max()) >= 0.7 * jitter  # 2e-6: whole ns
        assert float(np.std(regular) / np.mean(regular)) == pytest.approx(jitter / math.sqrt(6), rel=0.2)
    # the latency: the same pose messages by their log (arrival) time
    tmap = topics.read_text() if topics is not None else '[streams.pose]\ntopic = "/palletrone/pose"\n'
    by_log = tmp_path / "by-log.toml"
    by_log.write_text(tmap.replace('[streams.pose]\n', '[streams.pose]\ntime = "log"\n'))
    assert load_topic_map(by_log).streams["pose"].time == "log"
    arrival = load(path, by_log)["pose"].t_ns
    latency = (np.asarray(arrival) - np.asarray(log["pose"].t_ns)) * 1e-9
    np.testing.assert_allclose(latency, tm.pose_latency_s, rtol=0, atol=1e-9)
    # the dropped burst: a gap of its length where it was drawn, in the streams it drops and no other
    assert tm.drop is not None
    lost = "imu" if tm.drop.streams == "all" else "pose"
    for stream in ("imu", "pose"):
        t = np.asarray(log[stream].t_ns)
        dt = _intervals(t) * 1e-9
        k = int(np.argmax(dt))
        if stream == lost or tm.drop.streams == "all":
            assert tm.drop.duration_s <= dt[k] <= tm.drop.duration_s + 2.5 * tm.pose_every / tm.loop_rate_hz
            assert 0.0 <= tm.drop.start_s - (t[k] - T0_NS) * 1e-9 <= 0.03  # the last sample before it
        else:
            assert dt[k] < 2 * tm.imu_every / tm.loop_rate_hz


def test_the_same_seed_writes_the_same_file(tmp_path: Path) -> None:
    a = write_random(11, tmp_path / "a.bag", duration=3.0)
    b = write_random(11, tmp_path / "b.bag", duration=3.0)
    c = write_random(12, tmp_path / "c.bag", duration=3.0, layout=a.spec.output.layout)
    assert a.log.read_bytes() == b.log.read_bytes()  # bit for bit
    assert a.log.read_bytes() != c.log.read_bytes()
    if a.topics is not None and b.topics is not None:
        assert a.topics.read_text() == b.topics.read_text()


# -- the commands -----------------------------------------------------------------------------------------------------


def test_simulate_random_prints_every_draw(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = _find(lambda s: s.output.layout == "generic" and bool(s.events), 5.0)
    out = tmp_path / "flight"
    assert main(["simulate", "random", "--seed", str(spec.seed), "-o", str(out), "--duration", "5",
                 "--format", "db3"]) == 0
    text = capsys.readouterr().out
    log_path, topics = tmp_path / "flight.db3", tmp_path / "flight.topics.toml"
    assert log_path.is_file() and topics.is_file()
    for needle in (f"wrote {log_path}", f"--topics {topics}", f"loop {spec.timing.loop_rate_hz:g} Hz",
                   f"mass {spec.vehicle.mass_kg:.3f} kg", "jitter", "latency", "noise ×", "true mass segments",
                   f"events ({len(spec.events)})", "generic ROS 2 topics (ENU/FLU)", "rosbag2 sqlite3"):
        assert needle in text, needle
    back = FlightSpec.from_json(load(log_path, topics).metadata.attribute(SPEC_KEY) or "")
    assert back == dataclasses.replace(spec, output=dataclasses.replace(spec.output, container="db3"))
    assert main_logs(["info", str(log_path), "--topics", str(topics), "--json"]) == 0  # palletrone-logs shows it
    assert SPEC_KEY in json.loads(capsys.readouterr().out)["attributes"]


@pytest.mark.parametrize("argv, message", [
    (["--set", "vehicle.mass=9"], "vehicle.mass is drawn by the random flight"),
    (["--log-rate", "100"], "--log-rate: a random flight draws its log rates"),
    (["--duration", "1e-4"], "shorter than one control step"),
    (["-o", "flight.txt"], "written as .mcap, .db3 or .bag"),
])
def test_simulate_random_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                                             message: str) -> None:
    assert main(["simulate", "random", "--seed", "1", "-o", str(tmp_path / "x.mcap"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and not list(tmp_path.iterdir())


def test_layout_is_an_option_of_random_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "exp1-4dof", "-o", str(tmp_path / "x.mcap"), "--layout", "generic"]) == 2
    assert "'simulate random'" in capsys.readouterr().err


# -- the replay on a random flight -------------------------------------------------------------------------------------

SMOKE = _find(lambda s: s.timing.loop_rate_hz == 200.0 and s.timing.imu_every == 1
              and (s.timing.drop is None or s.timing.drop.streams == "pose") and s.timing.jitter > 0.05, 8.0)
"""A 200 Hz random flight the replay should reproduce: IMU at the loop rate, no logger stall (a lost pose does not
touch the DOBs). Its stamps carry the drawn jitter."""


def _replayed(path: Path, topics: Path | None, paper: Params, capsys: pytest.CaptureFixture[str]) -> list[float]:
    argv = ["estimate", str(path), "--json", *(["--topics", str(topics)] if topics else [])]
    assert main(argv) == 0
    cli = json.loads(capsys.readouterr().out)["max_rel_deviation"]
    flight = FlightAnalysis(load(path, topics), paper)
    assert flight.clock.rate_hz == pytest.approx(200.0, rel=1e-3)  # the replay runs on the flight's clock
    return [cli, flight.replay.max_rel_deviation]


def test_replay_reproduces_a_200hz_random_flight_without_jitter(tmp_path: Path, paper: Params,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    spec = dataclasses.replace(SMOKE, timing=dataclasses.replace(SMOKE.timing, jitter=0.0))
    files = write_spec(spec, tmp_path / "smooth")
    devs = _replayed(files.log, files.topics, paper, capsys)
    assert all(d is not None and d <= REPLAY_MATCH for d in devs), devs


# the clock rule takes a measured rate within SAME_RATE of a whole number of Hz as that number (replay.flight): this
# 8 s flight at 200 Hz with 10 % jitter measured 200.00268 Hz and missed its onboard_estimate by 1.3e-5 before
def test_replay_reproduces_a_200hz_random_flight(tmp_path: Path, paper: Params,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    files = write_spec(SMOKE, tmp_path / "smoke")
    devs = _replayed(files.log, files.topics, paper, capsys)
    assert all(d is not None and d <= 1e-6 for d in devs), devs


# -- the spec is for scoring only --------------------------------------------------------------------------------------


def test_no_analysis_reads_the_spec() -> None:
    """The spec is the truth of every draw: only the simulator (and the command that prints it) may name it."""
    allowed = {"replay/randomflight.py", "replay/cli.py"}
    pattern = re.compile(rf"(from|import) replay\.randomflight|\b{SPEC_KEY}\b|FlightSpec|\.attribute\(")
    offenders = [f"{p.relative_to(ROOT)}:{i}" for layer in ("replay", "ident", "dashboards")
                 for p in sorted((ROOT / layer).rglob("*.py")) if p.relative_to(ROOT).as_posix() not in allowed
                 for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if pattern.search(line)]
    assert not offenders, offenders
