"""Time anomalies of the stamps, NaN/inf samples and missing streams: every path works with a warning or refuses
with one of our errors, and never gives silently wrong numbers.

The base flight is a seeded 4 s simulation (``exp1-4dof``); anomalies are injected into the stamps or samples of one
stream by hypothesis. Checked on each: the quality report (exact counts, a warning whenever something is off), the
``palletrone-logs info/validate`` commands on a written file, loading every format back (each sample keeps its own
stamp), ``to_frame`` (finite, within the samples' range, never steeper than the samples), and the estimator replay.
Identification is checked on fixed cases (it takes ~0.3 s per flight), among them the ones that used to crash or return
NaN silently (now held or dropped by ``replay.sanitize``, with a warning).
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palletrone_logs import FlightLog, Stream, load
from palletrone_logs.cli import main as logs_main
from palletrone_logs.quality import quality_report
from palletrone_logs.schema import STREAMS
from palletrone_logs.writers import write

SECOND = 1_000_000_000
SETTINGS = settings(max_examples=20, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@lru_cache(maxsize=1)
def params() -> Any:
    from replay.params import load_profile

    return load_profile("paper")


@lru_cache(maxsize=1)
def base_log() -> FlightLog:
    """A seeded 4 s simulated flight with every canonical stream (1 kHz imu/actuators/wrench, 200 Hz pose)."""
    from replay.scenarios import get_scenario
    from replay.simlog import run_scenario, to_flight_log

    return to_flight_log(run_scenario(get_scenario("exp1-4dof"), params(), seed=1, duration=4.0), params())


@lru_cache(maxsize=1)
def short_log() -> FlightLog:
    """The first 0.3 s of four streams of :func:`base_log` (to write and read back quickly)."""
    log = base_log()
    t_end = int(log["imu"].t_ns[0]) + 3 * SECOND // 10
    out = []
    for name in ("imu", "pose", "wrench_cmd", "actuators"):
        s = log[name]
        keep = np.asarray(s.t_ns) < t_end
        out.append(Stream(name, s.t_ns[keep], s.data[keep], s.channels, s.provenance))
    return FlightLog(out, log.metadata)


@dataclass(frozen=True)
class Anomaly:
    """``kind`` at fraction ``at`` of the stream; ``size``: seconds (gap, jump_back) or a count (duplicate, nan,
    inf)."""

    kind: str
    at: float
    size: float


STAMP_KINDS = ("duplicate", "swap", "gap", "jump_back", "all_same")
SAMPLE_KINDS = ("nan", "inf")


def anomalies(kinds: tuple[str, ...]) -> st.SearchStrategy[list[Anomaly]]:
    one = st.builds(Anomaly, st.sampled_from(kinds), st.floats(0.05, 0.9),
                    st.floats(0.002, 30.0, allow_nan=False))
    return st.lists(one, min_size=1, max_size=3)


def inject(log: FlightLog, name: str, anoms: list[Anomaly]) -> FlightLog:
    """``log`` with the anomalies applied in order to stream ``name`` (stamps or samples)."""
    s = log[name]
    t = np.array(s.t_ns)
    d = np.array(s.data)
    n = len(t)
    for a in anoms:
        i = min(max(1, int(a.at * n)), n - 2)
        if a.kind == "duplicate":
            k = min(1 + int(a.size) % 5, n - i - 1)
            t[i:i + k] = t[i - 1]
        elif a.kind == "swap":
            t[[i, i + 1]] = t[[i + 1, i]]
        elif a.kind == "gap":
            t[i:] += int(a.size * SECOND)
        elif a.kind == "jump_back":
            t[i:] -= int(min(a.size, 3.0) * SECOND)
        elif a.kind == "all_same":
            t[:] = t[0]
        elif a.kind in ("nan", "inf"):
            rows = (i + np.arange(1 + int(a.size) % 4) * 7) % n
            col = int(a.size * 1000) % d.shape[1]
            d[rows, col] = np.nan if a.kind == "nan" else (np.inf if int(a.size * 10) % 2 else -np.inf)
    return log.with_streams([Stream(name, t, d, s.channels, s.provenance)])


def test_base_flight_is_clean() -> None:
    """The quality report of the unmodified flight has no warnings, so any warning below comes from an anomaly."""
    for log in (base_log(), short_log()):
        rep = quality_report(log)
        assert rep.ok, rep.to_dict()


def _expected_counts(t: np.ndarray[Any, Any], d: np.ndarray[Any, Any]) -> dict[str, int]:
    # counted with plain Python, independently of quality.py's numpy
    tl = t.tolist()
    return {"duplicates": sum(b == a for a, b in itertools.pairwise(tl)),
            "non_monotonic": sum(b < a for a, b in itertools.pairwise(tl)),
            "nan": sum(math.isnan(v) for v in d.ravel().tolist()),
            "inf": sum(math.isinf(v) for v in d.ravel().tolist())}


@SETTINGS
@given(name=st.sampled_from(["imu", "pose", "wrench_cmd", "actuators"]),
       anoms=anomalies(STAMP_KINDS + SAMPLE_KINDS))
def test_quality_report_counts_and_warns(name: str, anoms: list[Anomaly]) -> None:
    log = inject(short_log(), name, anoms)
    s = log[name]
    q = quality_report(log).streams[name]
    exp = _expected_counts(np.asarray(s.t_ns), np.asarray(s.data))
    assert {k: getattr(q, k) for k in exp} == exp
    dt = np.diff(np.asarray(s.t_ns))
    pos = dt[dt > 0]
    gap = bool(pos.size) and bool(np.any(dt > max(5 * np.median(pos), 1e6)))
    anomalous = any(exp.values()) or gap
    assert bool(q.warnings) == anomalous, (q.warnings, exp)
    # documented (quality.py): 1 / median of the positive stamp differences; None only when there is none
    assert q.rate_hz == (pytest.approx(1e9 / float(np.median(pos))) if pos.size else None)
    assert math.isfinite(q.max_gap_s)


def _kept(t: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """Samples ``to_frame`` keeps (documented: a sample whose stamp is not above every earlier one is dropped)."""
    keep = np.ones(len(t), dtype=bool)
    for k in range(1, len(t)):
        keep[k] = t[k] > t[:k].max()
    return keep


@SETTINGS
@given(name=st.sampled_from(["imu", "pose", "wrench_cmd", "actuators"]), anoms=anomalies(STAMP_KINDS),
       rate=st.sampled_from([50.0, 333.0, 1000.0, 2500.0]))
def test_to_frame_never_invents_numbers(name: str, anoms: list[Anomaly], rate: float) -> None:
    """Duplicated, swapped or jumping stamps: the resampled values stay finite inside the stream's span, within its
    range, and (linear channels) never steeper than the steepest step between kept samples: no infinite slopes."""
    log = inject(short_log(), name, anoms)
    s = log[name]
    frame = log.to_frame(rate, [name])
    g = frame["t_ns"].to_numpy()
    assert g.dtype == np.int64
    assert len(g) == 1 or bool(np.all(np.diff(g) == g[1] - g[0]) and g[1] > g[0])
    t = np.asarray(s.t_ns)
    keep = _kept(t)
    tk, dk = t[keep], np.asarray(s.data)[keep]
    inside = (g >= tk[0]) & (g <= tk[-1])
    linear = STREAMS[name].resample in ("linear", "nlerp")
    for i, c in enumerate(s.channels):
        col = frame[f"{name}.{c}"].to_numpy()
        assert np.all(np.isfinite(col[inside])), c
        assert np.all(np.isnan(col[~inside])), c  # no extrapolation
        if c in ("qw", "qx", "qy", "qz"):
            continue
        lo, hi = dk[:, i].min(), dk[:, i].max()
        tol = 1e-9 * max(1.0, abs(lo), abs(hi))
        assert col[inside].min() >= lo - tol and col[inside].max() <= hi + tol, c
        if linear and len(tk) > 1 and inside.sum() > 1:
            src_slope = np.max(np.abs(np.diff(dk[:, i])) / np.diff(tk))
            gi = np.flatnonzero(inside)
            run = gi[np.r_[True, np.diff(gi) == 1]]
            fr_slope = np.max(np.abs(np.diff(col[run])) / np.diff(g[run])) if len(run) > 1 else 0.0
            assert fr_slope <= src_slope * (1 + 1e-9) + 1e-12, c
    if name == "pose":
        q = frame[[f"pose.{c}" for c in ("qw", "qx", "qy", "qz")]].to_numpy()[inside]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)


def _run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = logs_main(argv)
    return code, out.getvalue(), err.getvalue()


@SETTINGS
@given(name=st.sampled_from(["imu", "pose", "wrench_cmd", "actuators"]),
       anoms=anomalies(STAMP_KINDS + SAMPLE_KINDS), fmt=st.sampled_from(["mcap", "db3", "bag", "csv", "parquet"]))
def test_written_files_keep_every_sample_with_its_stamp(name: str, anoms: list[Anomaly], fmt: str) -> None:
    """Write the anomalous log, load it back, run ``info`` and ``validate``: the ROS writers order messages by time
    (stably), the tables keep file order; either way each sample comes back with its own stamp, and ``validate``
    reports the anomalies that survive (exit 0, ``--strict`` exit 1)."""
    log = inject(short_log(), name, anoms)
    with tempfile.TemporaryDirectory() as d:
        f = write(log, Path(d) / f"anomalous.{fmt}")
        back = load(f)
        src = log[name]
        order = np.argsort(np.asarray(src.t_ns), kind="stable") if fmt in ("mcap", "db3", "bag") else \
            np.arange(len(src))
        got = back[name]
        np.testing.assert_array_equal(got.t_ns, np.asarray(src.t_ns)[order])
        np.testing.assert_array_equal(got.data, np.asarray(src.data)[order])
        code, out, err = _run_cli(["validate", str(f), "--json"])
        assert code == 0 and err == ""
        rep = json.loads(out)
        assert rep["streams"][name] == json.loads(json.dumps(quality_report(back).to_dict()))["streams"][name]
        has_warnings = bool(rep["streams"][name]["warnings"])
        assert _run_cli(["validate", str(f), "--strict"])[0] == (1 if has_warnings else 0)
        code, out, _ = _run_cli(["info", str(f), "--json"])
        assert code == 0 and json.loads(out)["streams"][name]["count"] == len(src)


# what the replay and the identification need (replay.flight, ident): imu (accel and gyro) and the applied wrench
# (wrench_cmd or actuators); without pose they run with a warning. The first missing need is the one named.
NEEDS_IMU = r"needs 'imu' with accel_\* and gyro_\* \(has no imu stream\)"
NEEDS_WRENCH = r"needs 'wrench_cmd' or 'actuators' \(thrust and servo\) to know the applied wrench"
MISSING = {  # dropped streams -> the MissingStreamError message, or None: runs, with a warning naming pose
    ("imu",): NEEDS_IMU,
    ("pose",): None,
    ("wrench_cmd", "actuators"): NEEDS_WRENCH,
    ("imu", "pose", "wrench_cmd"): NEEDS_IMU,
}


@pytest.mark.parametrize("drop", list(MISSING), ids="+".join)
def test_missing_streams(tmp_path: Path, drop: tuple[str, ...]) -> None:
    """A log without some streams loads; ``validate`` names them as absent; the replay works with a warning (no
    pose) or refuses with our error naming what it needs; so does identification (on the 4 s flight: the 0.3 s one
    is refused for its length whatever it lacks)."""
    from ident.cli import identify
    from replay.errors import MissingStreamError
    from replay.estimate import estimate

    log = FlightLog([s for n, s in short_log().items() if n not in drop], short_log().metadata)
    f = write(log, tmp_path / "partial.mcap")
    back = load(f)
    assert set(back) == set(log)
    code, out, err = _run_cli(["validate", str(f)])
    assert code == 0 and err == ""
    assert "absent streams: " in out and all(n in out.split("absent streams: ")[1] for n in drop)
    rep = quality_report(back)
    assert set(drop) <= set(rep.absent)
    long = FlightLog([s for n, s in base_log().items() if n not in drop], base_log().metadata)
    needs = MISSING[drop]
    if needs is not None:
        with pytest.raises(MissingStreamError, match=needs) as e:
            estimate(back, params())
        assert str(f) in str(e.value)
        with pytest.raises(MissingStreamError, match=needs):
            identify(long, params())
        return
    res = estimate(back, params())
    assert any(w.startswith("no pose attitude") for w in res.warnings), res.warnings
    assert np.all(np.isfinite(res.table.drop(columns="t_ns").to_numpy()))
    ident = identify(long, params())
    assert any("no pose in the log" in w for w in ident["warnings"]), ident["warnings"]
    # without the pose the accelerometer's bias cannot be estimated, and the report says so
    assert any(w.startswith("accelerometer z bias not estimated") for w in ident["warnings"]), ident["warnings"]
    _assert_vehicle_mass(ident)


@SETTINGS
@given(name=st.sampled_from(["imu", "pose", "wrench_cmd", "actuators"]), anoms=anomalies(STAMP_KINDS))
def test_estimate_with_stamp_anomalies(name: str, anoms: list[Anomaly]) -> None:
    """The DOB replay runs on the samples whose stamps increase (the flight's one cleaning drops the others, and
    says so): with bad stamps its numbers stay finite, one row per kept IMU sample, and the dropped samples and the
    gaps (replay.flight's clock rule) are named in its warnings."""
    from replay.estimate import estimate
    from replay.flight import GAP_FACTOR
    from replay.sanitize import increasing

    log = inject(base_log(), name, anoms)
    res = estimate(log, params())
    assert np.all(np.isfinite(res.table.drop(columns="t_ns").to_numpy()))
    t = np.asarray(log["imu"].t_ns)
    keep = increasing(t)
    assert len(res.table) == int(keep.sum())
    if not keep.all():
        assert any(w.startswith("imu: ") and "dropped" in w for w in res.warnings), res.warnings
    dt = np.diff(t[keep])
    if len(dt) > 1 and np.median(dt) > 0 and np.any(dt > GAP_FACTOR * np.median(dt)):
        assert any("imu: " in w and "gap(s)" in w for w in res.warnings), res.warnings


@pytest.mark.parametrize("name", ["imu", "wrench_cmd"])
def test_estimate_with_one_bad_sample(name: str) -> None:
    """One NaN input sample would poison the DOB filter states for the rest of the flight: it is held at the last
    finite value (replay.sanitize) and the warning names the stream."""
    from replay.estimate import estimate

    log = inject(base_log(), name, [Anomaly("nan", 0.3, 0.0)])
    res = estimate(log, params())
    tab = res.table.drop(columns="t_ns").to_numpy()
    assert np.all(np.isfinite(tab))
    assert any(w.startswith(f"{name}: ") and "NaN or inf" in w for w in res.warnings), res.warnings
    clean = estimate(base_log(), params()).table.drop(columns="t_ns").to_numpy()
    assert np.max(np.abs(tab - clean)) < 1.0  # one held sample moves the estimates by far less than a push


def _nonfinite_paths(obj: Any, path: str = "") -> set[str]:
    if isinstance(obj, dict):
        return set().union(*(_nonfinite_paths(v, f"{path}.{k}") for k, v in obj.items()))
    if isinstance(obj, list | tuple):
        return set().union(*(_nonfinite_paths(v, f"{path}[{i}]") for i, v in enumerate(obj)))
    if isinstance(obj, float) and not math.isfinite(obj):
        return {path}
    return set()


@lru_cache(maxsize=1)
def _clean_identification() -> tuple[frozenset[str], frozenset[str]]:
    from ident.cli import identify

    rep = identify(base_log(), params())
    return frozenset(_nonfinite_paths(rep)), frozenset(rep["warnings"])


VEHICLE_KG = 7.635  # exp1-4dof carries no cargo: the vehicle's mass, Table I m̄ (replay/profiles/paper.toml)


UNCORRECTED_BIAS_KG = 0.023  # the simulated accelerometer's z bias, 0.03 m/s² (paper.toml sensors.accel_bias), as mass
# uncorrected: 7.635 kg × 0.03 / 9.81 (the clean flight without the pose gives 7.6576 kg)


def _assert_vehicle_mass(rep: dict[str, Any]) -> None:
    """One mass segment, the vehicle's mass to 20 g (the clean 4 s flight gives 7.6346 kg): a number, never None or
    NaN, and not moved by an anomaly that was held or dropped — but for the accelerometer's bias when the anomaly
    leaves too little pose to estimate it from, which the identification then says (ident.mass.BIAS_NOT_ESTIMATED)."""
    masses = [s["mass_kg"] for s in rep["mass_segments"]]
    unbiased = not any(w.startswith("accelerometer z bias not estimated") for w in rep["warnings"])
    bound = 0.02 if unbiased else 0.02 + UNCORRECTED_BIAS_KG
    assert len(masses) == 1 and masses[0] is not None and abs(masses[0] - VEHICLE_KG) < bound, (masses, unbiased)


def _identify_works(log: FlightLog, expected: list[str]) -> list[str]:
    """Identification of ``log`` runs (an error of ours fails the test as much as any other: these cases are meant to
    work), says each ``expected`` (a warning starting with it), gives no new non-finite figure, and finds the
    vehicle's mass. Returns the warnings the clean flight does not have."""
    from ident.cli import identify

    rep = identify(log, params())
    base_nonfinite, base_warnings = _clean_identification()
    new_warnings = sorted(set(rep["warnings"]) - base_warnings)
    for e in expected:
        assert any(w.startswith(e) for w in new_warnings), (e, new_warnings)
    assert not _nonfinite_paths(rep) - base_nonfinite, sorted(_nonfinite_paths(rep) - base_nonfinite)[:5]
    _assert_vehicle_mass(rep)
    return new_warnings


def _dropped(name: str, log: FlightLog) -> list[str]:
    """The warning replay.sanitize gives when it drops the samples of ``name`` whose stamps do not increase (counted
    here with :func:`_kept`), or none when every stamp increases."""
    n = int((~_kept(np.asarray(log[name].t_ns))).sum())
    return [f"{name}: {n} sample(s) whose stamp is not later than an earlier one were dropped"] if n else []


def _held(name: str, log: FlightLog) -> list[str]:
    """The warning replay.sanitize gives when it holds the samples of ``name`` that have a NaN or inf."""
    n = int((~np.isfinite(np.asarray(log[name].data))).any(axis=1).sum())
    assert n
    return [f"{name}: {n} sample(s) with NaN or inf"]


IDENT_OK = {
    "one duplicate imu stamp": ("imu", [Anomaly("duplicate", 0.4, 0.0)]),
    "swapped imu stamps": ("imu", [Anomaly("swap", 0.6, 0.0)]),
    "pose clock steps back 1 s": ("pose", [Anomaly("jump_back", 0.5, 1.0)]),
    "pose gap of 2 s": ("pose", [Anomaly("gap", 0.5, 2.0)]),  # nothing dropped: every stamp still increases
    "wrench_cmd duplicates": ("wrench_cmd", [Anomaly("duplicate", 0.3, 4.0), Anomaly("duplicate", 0.7, 4.0)]),
}
DROPPED = {"one duplicate imu stamp": 1, "swapped imu stamps": 1, "pose clock steps back 1 s": 200,
           "pose gap of 2 s": 0, "wrench_cmd duplicates": 10}  # by construction (inject); _kept counts them too


@pytest.mark.parametrize("case", list(IDENT_OK))
def test_identify_with_mild_anomalies(case: str) -> None:
    name, anoms = IDENT_OK[case]
    log = inject(base_log(), name, anoms)
    n = DROPPED[case]
    expected = [f"{name}: {n} sample(s) whose stamp is not later than an earlier one were dropped"] if n else []
    assert _dropped(name, log) == expected  # the construction and the count of _kept agree
    new = _identify_works(log, expected)
    assert [w for w in new if "sample(s)" in w] == expected  # and nothing else was dropped or held


def _dup_half(log: FlightLog) -> FlightLog:
    s = log["imu"]
    t = np.array(s.t_ns)
    t[1::2] = t[0::2][: len(t[1::2])]
    return log.with_streams([Stream("imu", t, s.data, s.channels, s.provenance)])


def _inf_row(log: FlightLog, name: str) -> FlightLog:
    s = log[name]
    d = np.array(s.data)
    d[len(d) // 3] = np.inf
    return log.with_streams([Stream(name, s.t_ns, d, s.channels, s.provenance)])


IDENT_BAD = {
    # were: a zero time step (median of the stamp differences) and a ZeroDivisionError in ident/mass.py
    "half the imu stamps duplicated": ("imu", _dropped, lambda log: _dup_half(log)),
    # were: numpy.linalg.LinAlgError ('SVD did not converge') escaping from the identification
    "an inf imu row": ("imu", _held, lambda log: _inf_row(log, "imu")),
    # were: ValueError('array must not contain infs or NaNs') from numpy
    "a NaN pose sample": ("pose", _held, lambda log: inject(log, "pose", [Anomaly("nan", 0.3, 0.0)])),
    # was: the mass NaN, with only an unrelated warning about contact
    "a NaN wrench_cmd sample": ("wrench_cmd", _held,
                                lambda log: inject(log, "wrench_cmd", [Anomaly("nan", 0.3, 0.0)])),
}


@pytest.mark.parametrize("case", list(IDENT_BAD))
def test_identify_with_bad_input(case: str) -> None:
    """Identification holds NaN/inf samples and drops non-increasing stamps (replay.sanitize), says so in its
    warnings with the count, and its numbers stay finite."""
    stream, what, make = IDENT_BAD[case]
    log = make(base_log())
    try:
        _identify_works(log, what(stream, log))
    except AssertionError:
        raise
    except Exception as err:  # any error, ours included, is the defect: these flights must be identified
        raise AssertionError(f"{type(err).__name__}: {err}") from err
