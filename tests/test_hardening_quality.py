"""Issue 12, item 3 and the time-base part of item 11: wrong units or frames gate every analysis, an impossible figure
is never printed as a number, and a degenerate time base is our error naming the file.

Every corrupted flight is a modified copy of a bundled sample (loaded data is never changed in place) written by the
project's writers into ``tmp_path`` and read back, as a user's file would be.
"""

from __future__ import annotations

import json
import re
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from palletrone_logs import FlightLog, Stream, load, quality
from palletrone_logs.cli import main as logs_main
from palletrone_logs.frames import quat_mul
from palletrone_logs.samples import sample_dir, sample_path
from palletrone_logs.writers import write
from replay.params import load_profile

G = 9.80665
SAMPLES = sorted(p.name for p in sample_dir().iterdir() if p.suffix in (".mcap", ".bag", ".db3"))
LAB = ["_2023-09-07-17-29-41.bag", "_2023-10-09-15-26-22.bag", "_2023-10-09-15-47-39.bag", "_2023-10-11-14-35-54.bag",
       "_2023-10-17-16-54-45.bag"]  # every bag of ../shared/data/lab_bags (its README)
STREAMS = ("imu", "pose", "actuators", "wrench_cmd")  # what the checks compare (smaller files, quicker tests)


@lru_cache(maxsize=4)
def sample(name: str) -> FlightLog:
    return load(sample_path(name))


def _cols(s: Stream, *names: str) -> list[int]:
    return [s.channels.index(n) for n in names]


def modified(log: FlightLog, name: str, change: Any, keep: tuple[str, ...] | None = STREAMS) -> FlightLog:
    """A copy of ``log`` (only the streams ``keep``) whose stream ``name`` has its data (a copy) passed through
    ``change(data, stream)``; ``log`` is not changed."""
    s = log[name]
    data = change(np.array(s.data), s)
    streams = [x for n, x in log.items() if (keep is None or n in keep) and n != name]
    return FlightLog([*streams, Stream(name, np.array(s.t_ns), data, s.channels, s.provenance)], log.metadata)


def g_units(d: np.ndarray, s: Stream) -> np.ndarray:
    d[:, _cols(s, "accel_x", "accel_y", "accel_z")] /= G
    return d


def flu_imu(d: np.ndarray, s: Stream) -> np.ndarray:
    d[:, _cols(s, "accel_y", "accel_z", "gyro_y", "gyro_z")] *= -1  # FRD -> FLU, declared FRD
    return d


def deg_per_s(d: np.ndarray, s: Stream) -> np.ndarray:
    d[:, _cols(s, "gyro_x", "gyro_y", "gyro_z")] *= 180 / np.pi
    return d


def quat_xyzw(d: np.ndarray, s: Stream) -> np.ndarray:
    i = _cols(s, "qw", "qx", "qy", "qz")
    d[:, i] = d[:, i][:, [1, 2, 3, 0]]  # (x, y, z, w) stored where (w, x, y, z) belongs
    return d


def quat_scaled(d: np.ndarray, s: Stream) -> np.ndarray:
    d[:, _cols(s, "qw", "qx", "qy", "qz")] *= 1.01
    return d


def enu_pose(d: np.ndarray, s: Stream) -> np.ndarray:
    """The pose as an ENU/FLU source gives it (the inverse of palletrone_logs.frames.attitude), declared NED."""
    p = d[:, _cols(s, "x", "y", "z")]
    d[:, _cols(s, "x", "y", "z")] = np.column_stack([p[:, 1], p[:, 0], -p[:, 2]])
    q_ned_enu = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
    q_flu_frd = np.array([0.0, 1.0, 0.0, 0.0])
    conj = np.array([1.0, -1.0, -1.0, -1.0])
    i = _cols(s, "qw", "qx", "qy", "qz")
    d[:, i] = quat_mul(quat_mul(q_ned_enu * conj, d[:, i]), q_flu_frd * conj)
    return d


def thrust_scale(factor: float) -> Any:
    def change(d: np.ndarray, s: Stream) -> np.ndarray:
        d[:, _cols(s, *(f"thrust_{i}" for i in range(1, 5)))] *= factor
        return d

    return change


CORRUPTIONS = {  # kind: (stream, change, the check that must fail, a phrase of its message)
    "g": ("imu", g_units, "accel_units", "g units"),
    "flu": ("imu", flu_imu, "accel_frame", "points down"),
    "quat-norm": ("pose", quat_scaled, "quat_norm", "norm ≠ 1"),
    "deg/s": ("imu", deg_per_s, "gyro_units", "deg/s"),
    "xyzw": ("pose", quat_xyzw, "quat_order", "stored xyzw"),
    "enu": ("pose", enu_pose, "position_frame", "ENU position declared NED"),
    "grams": ("actuators", thrust_scale(1000 / G), "thrust_units", "grams"),
    "kgf": ("actuators", thrust_scale(1 / G), "thrust_units", "kgf"),
}


def write_corrupted(tmp_path: Path, kind: str, name: str = "ident-excitation.mcap", suffix: str = "mcap",
                    keep: tuple[str, ...] | None = STREAMS) -> Path:
    stream, change, _, _ = CORRUPTIONS[kind]
    out = tmp_path / f"{kind.replace('/', '-')}-{Path(name).stem}.{suffix}"
    return write(modified(sample(name), stream, change, keep), out)


def one_error_line(err: str, *phrases: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "internal error" not in lines[0] and "Traceback" not in err
    for p in phrases:
        assert p in lines[0], (p, lines[0])
    return lines[0]


# -- 1. the checks: no false positive on any real or sample flight, a positive on each corruption ------------------


@pytest.mark.parametrize("name", SAMPLES)
def test_no_check_fails_on_a_sample_flight(name: str) -> None:
    log = sample(name)
    assert quality.frame_checks(log) == []
    assert quality.quality_report(log).frame_checks == []
    assert quality.gate(log, nominal_mass_kg=load_profile("paper").nominal.mass) == []  # does not refuse


@pytest.mark.parametrize("name", LAB)
def test_no_check_fails_on_a_lab_bag(name: str, lab_bags: Path) -> None:
    assert sorted(p.name for p in lab_bags.glob("*.bag")) == LAB
    log = load(lab_bags / name)
    assert quality.frame_checks(log) == [] and quality.quality_report(log).frame_checks == []


@pytest.mark.parametrize("kind", list(CORRUPTIONS))
def test_validate_flags_each_corruption(kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write_corrupted(tmp_path, kind)
    _, _, check, phrase = CORRUPTIONS[kind]
    assert logs_main(["validate", str(f), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    failed = {c["name"]: c for c in rep["frame_checks"]}
    assert check in failed, rep["frame_checks"]
    assert phrase in failed[check]["message"]
    assert failed[check]["message"] in rep["streams"][failed[check]["stream"]]["warnings"]
    assert rep["ok"] is False
    assert logs_main(["validate", str(f), "--strict"]) == 1
    assert phrase in capsys.readouterr().out


def test_the_attitude_rate_tells_deg_xyzw_and_flipped_frames_apart(tmp_path: Path) -> None:
    """The gyro against the attitude's rate names the explanation that fits (module docstring of quality)."""
    names = {kind: {c.name for c in quality.frame_checks(load(write_corrupted(tmp_path, kind, "exp1-4dof.mcap")))}
             for kind in ("deg/s", "xyzw", "enu", "flu")}
    assert "gyro_units" in names["deg/s"] and "quat_order" not in names["deg/s"]
    assert names["xyzw"] == {"quat_order"}
    assert {"attitude_frame", "position_frame"} <= names["enu"]
    assert {"accel_frame", "attitude_frame", "attitude_gravity"} <= names["flu"]


def test_a_level_quaternion_stored_xyzw_disagrees_with_gravity(tmp_path: Path) -> None:
    """Without rotation to compare rates with, a level vehicle at a yaw of 90° stored xyzw appears tilted by 90°."""
    base = sample("exp2-pulley.mcap")  # no human: the vehicle hardly rotates

    def yaw90_xyzw(d: np.ndarray, s: Stream) -> np.ndarray:
        i = _cols(s, "qw", "qx", "qy", "qz")
        d[:, i] = quat_mul(np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]), d[:, i])[:, [1, 2, 3, 0]]
        return d

    f = write(modified(base, "pose", yaw90_xyzw), tmp_path / "yaw90.mcap")
    assert {c.name for c in quality.frame_checks(load(f))} == {"attitude_gravity"}


def test_thrust_in_grams_without_a_commanded_wrench(tmp_path: Path) -> None:
    """Without wrench_cmd the summed thrust while still is compared with m̄ g."""
    f = write_corrupted(tmp_path, "grams", keep=("imu", "pose", "actuators"))
    msgs = [c.message for c in quality.frame_checks(load(f)) if c.name == "thrust_units"]
    assert msgs and "grams" in msgs[0] and "m̄ g" in msgs[0]
    ok = write(FlightLog([sample("ident-excitation.mcap")[n] for n in ("imu", "pose", "actuators")]),
               tmp_path / "ok.mcap")
    assert quality.frame_checks(load(ok), quality.NOMINAL_MASS_KG) == []


# -- 2. the checks gate every analysis --------------------------------------------------------------------------------


def test_ident_refuses_a_g_unit_imu_unless_told(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main

    f = write_corrupted(tmp_path, "g")
    assert main([str(f)]) == 2
    one_error_line(capsys.readouterr().err, str(f), "accel_units", "--ignore-quality")
    assert main([str(f), "--json", "--ignore-quality"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert any(w.startswith("quality check accel_units failed") for w in rep["warnings"])
    # the masses of a g-unit IMU (74.9 kg for 7.63 kg) are withheld, never numbers
    assert [s["mass_kg"] for s in rep["mass_segments"]] and all(s["mass_kg"] is None for s in rep["mass_segments"])
    assert all(m["mass_kg"] is None or 0.2 * 7.635 <= m["mass_kg"] <= 5 * 7.635
               for per in rep["mass_methods"].values() for m in per)
    assert any("implausible" in w for w in rep["warnings"])
    assert main([str(f), "--ignore-quality"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"mass - ± - kg", text) and "implausible" in text and not re.search(r"mass 7\d\.\d", text)


def test_a_negative_mass_from_an_flu_imu_is_null(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main

    f = write_corrupted(tmp_path, "flu")
    assert main([str(f)]) == 2
    one_error_line(capsys.readouterr().err, str(f), "accel_frame")
    assert main([str(f), "--json", "--ignore-quality"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert all(s["mass_kg"] is None for s in rep["mass_segments"])  # was -7.63 kg
    assert all(c == [None, None] for c in rep["com_offset_by_segment"])


def test_absurd_inertia_from_thrust_in_grams_is_null(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main

    f = write_corrupted(tmp_path, "grams")
    assert main([str(f)]) == 2
    one_error_line(capsys.readouterr().err, str(f), "thrust_units", "grams")
    assert main([str(f), "--json", "--ignore-quality"]) == 0
    rep = json.loads(capsys.readouterr().out)
    # J_xx of the bare vehicle came out 58 kg·m² for 0.458 (the other axes, and the cargo segment without the truth's
    # human torque, are not identifiable): no J is a number
    assert all(inr["J_diag"] == [None, None, None] for inr in rep["inertia_by_segment"])
    # J_xx is withheld as implausible, or (fitted on less than ident.inertia.MIN_FIT_S of contact-free samples: issue
    # 13's rule) not identifiable in the first place; either way a warning says which
    assert not rep["inertia_by_segment"][0]["identifiable"][0]
    n = sum(sum(inr["implausible"]) for inr in rep["inertia_by_segment"])
    assert sum("inertia" in w and "implausible" in w for w in rep["warnings"]) == n
    assert any("J_xx (segment 0)" in w for w in rep["warnings"])


def test_compare_refuses_unless_told(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main

    f = write_corrupted(tmp_path, "deg/s", "wind-gust.mcap")
    assert main(["compare", str(f), "--estimators", "dob"]) == 2
    one_error_line(capsys.readouterr().err, str(f), "gyro_units")
    assert main(["compare", str(f), "--estimators", "dob", "--json", "--ignore-quality"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert any(w.startswith("quality check gyro_units failed") for w in rep["warnings"])


def test_batch_gives_a_refused_flight_an_error_row(tmp_path: Path) -> None:
    from ident.batch import main as batch_main

    flights = tmp_path / "flights"
    flights.mkdir()
    good = write(sample("wind-gust-2s.db3"), flights / "good.mcap")
    bad = write_corrupted(flights, "g", "wind-gust-2s.db3")
    out = tmp_path / "results.parquet"
    assert batch_main([str(flights), "-o", str(out)]) == 0
    df = pd.read_parquet(out)
    by_file = {Path(f).name: g for f, g in df.groupby("file")}
    err = by_file[bad.name]["error"]
    assert len(err) == 1 and str(bad) in err.iloc[0] and "accel_units" in err.iloc[0]
    assert "internal error" not in err.iloc[0]
    assert by_file[bad.name]["mass_kg"].isna().all()
    ok = by_file[good.name]
    assert ok["error"].isna().all() and 7.0 < float(ok["mass_kg"].iloc[0]) < 8.2
    # --ignore-quality: other settings, so both flights are identified again; the bad one's row carries the failed
    # check as a warning, and its mass in g units (~10x) is withheld, never a number
    assert batch_main([str(flights), "-o", str(out), "--ignore-quality"]) == 0
    df = pd.read_parquet(out)
    by_file = {Path(f).name: g for f, g in df.groupby("file")}
    bad_rows = by_file[bad.name]
    assert bad_rows["error"].isna().all()
    assert bad_rows["settings"].str.contains("ignore-quality").all()
    assert bad_rows["warnings"].str.contains("accel_units").all()
    assert bad_rows["mass_kg"].isna().all()
    assert np.allclose(by_file[good.name]["mass_kg"].to_numpy(), ok["mass_kg"].to_numpy())


def test_replay_estimate_and_whatif_refuse_unless_told(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from replay.cli import main

    f = write_corrupted(tmp_path, "g", "wind-gust-2s.db3")
    assert main(["estimate", str(f)]) == 2
    one_error_line(capsys.readouterr().err, str(f), "accel_units")
    assert main(["estimate", str(f), "--json", "--ignore-quality"]) == 0
    assert any("accel_units" in w for w in json.loads(capsys.readouterr().out)["warnings"])
    assert main(["whatif", str(f), "--set", "admittance.horizontal.D=8"]) == 2
    one_error_line(capsys.readouterr().err, str(f), "accel_units")
    assert main(["whatif", str(f), "--set", "admittance.horizontal.D=8", "--ignore-quality"]) == 0
    assert "warning: quality check accel_units failed" in capsys.readouterr().out


def test_the_review_shows_the_warning_and_no_identification(tmp_path: Path) -> None:
    from dashboards.data import prepare
    from dashboards.summary import summary_text

    params = load_profile("paper")
    bad = load(write_corrupted(tmp_path, "g", "wind-gust-2s.db3", keep=None))
    data = prepare(bad, params)
    assert data.ident is None and data.estimate is None and data.estimators is None
    assert any("refused" in m and "accel_units" in m for m in data.missing)
    text = summary_text(data)
    assert "looks like g units" in text and "identified mass" not in text and "not shown: identification" in text
    good = prepare(sample("wind-gust-2s.db3"), params, compare=False)
    assert good.ident is not None and good.estimate is not None and not any("refused" in m for m in good.missing)


def test_the_review_prints_a_withheld_figure_as_a_dash() -> None:
    from dashboards.data import Identification, ReviewData
    from dashboards.summary import summary_text
    from ident.gate import withhold_implausible

    params = load_profile("paper")
    rep: dict[str, Any] = {
        "mass_segments": [{"t_start_s": 0.0, "t_end_s": 5.0, "mass_kg": 74.87, "mass_std_kg": 0.1}],
        "mass_methods": {"force_balance": [{"t_start_s": 0.0, "t_end_s": 5.0, "mass_kg": 74.87, "mass_std_kg": 0.1}]},
        "com_offset_by_segment": [[0.02, 0.01]], "com_offset_m": [0.02, 0.01],
        "inertia_by_segment": [{"J_diag": [57.8, 0.46, -0.1], "J_std": [1.0, 0.01, 0.01],
                                "identifiable": [True, True, True]}],
        "handle_arm_m": 0.55, "frf": {"fidelity": {}}, "warnings": []}
    rep["warnings"] = withhold_implausible(rep, params)
    log = sample("wind-gust-2s.db3")
    idn = Identification(rep, np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))
    text = summary_text(ReviewData(log, params, None, None, idn, [], []))
    assert "74.87" not in text and "57.8" not in text and "- ± - kg" in text
    inertia = [ln for ln in text.splitlines() if "inertia diag(J)" in ln]
    assert inertia == ["  inertia diag(J), segment 0: [implausible, 0.460, implausible] kg·m²"]


def test_withhold_implausible_bounds() -> None:
    from ident.gate import withhold_implausible

    params = load_profile("paper")  # m̄ 7.635 kg, J̄ 0.458 kg·m², handle arm 0.55 m

    def rep(mass: float, j: float, arm: float) -> dict[str, Any]:
        return {"mass_segments": [{"t_start_s": 0.0, "t_end_s": 1.0, "mass_kg": mass, "mass_std_kg": 0.1}],
                "mass_methods": {"dob_bias": [{"mass_kg": mass, "mass_std_kg": 0.1}]},
                "com_offset_by_segment": [[0.01, 0.0]], "com_offset_m": [0.01, 0.0],
                "inertia_by_segment": [{"J_diag": [j, j, j], "J_std": [0.01] * 3, "identifiable": [True] * 3}],
                "handle_arm_m": arm, "handle_arm_dob_m": arm}

    for mass, j, arm in ((10.565, 0.607, 0.536), (1.6, 0.1, 0.12), (38.0, 2.2, 1.6), (float("nan"), 0.458, 0.55)):
        r = rep(mass, j, arm)
        assert withhold_implausible(r, params) == [], (mass, j, arm)
        assert r["inertia_by_segment"][0]["J_diag"] == [j, j, j] and r["handle_arm_m"] == arm
    for mass, j, arm in ((-7.63, -0.1, -0.55), (74.9, 56.8, 2.0), (1.4, 0.08, 0.1), (float("inf"), 0.0, 1.7)):
        r = rep(mass, j, arm)
        warnings = withhold_implausible(r, params)
        assert r["mass_segments"][0]["mass_kg"] is None and r["mass_methods"]["dob_bias"][0]["mass_kg"] is None
        assert r["com_offset_by_segment"] == [[None, None]] and r["com_offset_m"] == [None, None]
        assert r["inertia_by_segment"][0]["J_diag"] == [None] * 3 == r["inertia"]["J_diag"]
        assert r["inertia_by_segment"][0]["identifiable"] == [False] * 3
        assert r["handle_arm_m"] is None and r["handle_arm_dob_m"] is None
        assert len(warnings) == 7 and all("implausible" in w for w in warnings)


def test_quality_gate_error_names_file_and_every_failed_check(tmp_path: Path) -> None:
    log = load(write_corrupted(tmp_path, "flu"))
    with pytest.raises(quality.QualityGateError) as info:
        quality.gate(log)
    msg = str(info.value)
    assert msg.startswith(str(log.metadata.source_file)) and "accel_frame" in msg and "attitude_frame" in msg
    assert isinstance(info.value, ValueError)
    warnings = quality.gate(log, ignore=True)
    assert len(warnings) == 3 and all(w.startswith("quality check ") for w in warnings)


# -- 3. degenerate time bases are our error naming the file ------------------------------------------------------------


def _degenerate(kind: str, tmp_path: Path) -> Path:
    """wind-gust-2s with every stream's stamps degenerated; CSV keeps the rows in the order given (reversed too)."""
    out = []
    for name, s in sample("wind-gust-2s.db3").items():
        t, d = np.array(s.t_ns), np.array(s.data)
        if kind == "equal":
            t = np.full_like(t, t[0])
        elif kind == "one":
            t, d = t[:1], d[:1]
        elif kind == "reversed":
            t, d = t[::-1].copy(), d[::-1].copy()
        elif kind == "short":
            keep = t < t[0] + 200_000_000
            t, d = t[keep], d[keep]
        out.append(Stream(name, t, d, s.channels, s.provenance))
    return write(FlightLog(out), tmp_path / f"{kind}.csv")


@pytest.mark.parametrize(("kind", "phrase"), [("equal", "all with the same stamp"), ("one", "has one sample"),
                                              ("reversed", "run backwards"), ("short", "spans only")])
@pytest.mark.parametrize("command", [[], ["compare"]])
def test_degenerate_time_base_is_our_error(kind: str, phrase: str, command: list[str], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from ident.cli import main

    f = _degenerate(kind, tmp_path)
    assert main([*command, str(f)]) == 2
    line = one_error_line(capsys.readouterr().err, str(f), "imu", phrase, "needs at least 1 s")
    assert line.startswith("palletrone-ident")


def test_compare_leaves_out_a_degenerate_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A stream other than the imu with all stamps equal: the estimators that need it say so; no internal error."""
    from ident.cli import main

    log = sample("wind-gust-2s.db3")
    streams = [s if n == "imu" else Stream(n, np.full(len(s), s.t_ns[0]), s.data, s.channels, s.provenance)
               for n, s in log.items()]
    f = write(FlightLog(streams), tmp_path / "equal-aux.csv")
    assert main(["compare", str(f), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert any("velocity has" in w and "same stamp" in w for w in rep["warnings"])
    assert "velocity" in rep["estimators"]["momentum"]["error"]
