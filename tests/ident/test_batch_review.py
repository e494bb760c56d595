"""``palletrone-ident batch … --review OUT.rrd`` (issue 19, item 4): the batch table as a Rerun recording, read back
with ``rerun.chunk.RrdReader`` — every per-flight figure a scalar against the flight's start time, failed flights
marked — and ``run_batch`` called from Python with plain arguments."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import rerun.chunk as rc

from ident.batch import run_batch
from ident.cli import main as ident_main
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import T0_NS, run_scenario, to_flight_log

PAPER = load_profile("paper")
DAY_NS = 86_400 * 10**9
VEHICLE = 7.635  # kg, Table I m̄ (sample_logs/README.md)
TIMELINES = ("flight_start", "flight")


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 2 s simulated wind-gust flights a day apart (seeds 0-2) and a broken file."""
    d = tmp_path_factory.mktemp("flights")
    for k in range(3):
        res = run_scenario(get_scenario("wind-gust"), PAPER, seed=k, duration=2.0)
        log = to_flight_log(res, PAPER, name=f"gust-{k}", t0_ns=T0_NS + k * DAY_NS, aux_rate_hz=200.0)
        write(log, d / f"gust-{k}.mcap")
    (d / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    return d


def read_rrd(path: Path) -> dict[str, dict[str, list[Any]]]:
    """entity -> column -> values (a component of one instance as its value), every chunk's rows in order; a
    timeline a chunk is not on is ``None`` in its rows (static entities' columns are prefixed ``static:``)."""
    out: dict[str, dict[str, list[Any]]] = {}
    for ch in rc.RrdReader(path).stream():
        e = out.setdefault(ch.entity_path, {})
        rb = ch.to_record_batch()
        names = [n for n in rb.schema.names if n != "rerun.controls.RowId"]
        for n in names:
            col = rb.column(n)
            if n in TIMELINES:
                col = col.cast("int64")
            values = [v[0] if isinstance(v, list) and len(v) == 1 else v for v in col.to_pylist()]  # one per row
            e.setdefault(("static:" if ch.is_static else "") + n, []).extend(values)
        if not ch.is_static:
            for n in TIMELINES:
                if n not in names:
                    e.setdefault(n, []).extend([None] * rb.num_rows)
    return out


def _series(e: dict[str, list[Any]]) -> dict[int, float]:
    """A scalar entity as ``{flight_start ns: value}`` (its samples on that timeline)."""
    return {t: float(v) for t, v in zip(e["flight_start"], e["Scalars:scalars"], strict=True)
            if t is not None}


def test_review_recording_of_the_batch_table(flights: Path, tmp_path: Path) -> None:
    out, rrd = tmp_path / "results.parquet", tmp_path / "batch.rrd"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert ident_main(["batch", str(flights), "-o", str(out), "--review", str(rrd)]) == 0
    assert f"recording {rrd}" in stdout.getvalue() and "3 identified" in stdout.getvalue()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["batch.rrd", "results.parquet", "results.trend.png"]
    table = pd.read_parquet(out)
    ok = table[table["error"].isna()]
    starts = {Path(f).name: int(pd.Timestamp(t).value) for f, t in zip(ok["file"], ok["start_time"], strict=True)}
    assert sorted(starts.values()) == [T0_NS + k * DAY_NS for k in range(3)]
    ents = read_rrd(rrd)

    # a per-segment figure: segment 0's mass of every flight, at its flight's start
    seg0 = ok[ok["segment"] == 0].set_index("file")
    mass = _series(ents["/batch/segments/0/mass_kg"])
    assert mass == pytest.approx({starts[Path(f).name]: m for f, m in seg0["mass_kg"].items()}, rel=1e-12)
    assert all(v == pytest.approx(VEHICLE, rel=0.05) for v in mass.values())
    # a per-flight figure, once per flight
    dur = _series(ents["/batch/flights/duration_s"])
    assert dur == pytest.approx({starts[Path(f).name]: d for f, d in seg0["duration_s"].items()})
    # every numeric figure of the table is a series (flags, texts and the segment index are not; NaN / inf, not
    # identified, are not logged)
    numeric = [c for c in ok.columns if c not in ("segment", "J_xx_identifiable", "J_yy_identifiable",
                                                  "J_zz_identifiable")
               and pd.api.types.is_numeric_dtype(ok[c])
               and np.isfinite(ok[c].to_numpy(dtype=float, na_value=np.nan)).any()]
    for c in numeric:
        assert f"/batch/flights/{c}" in ents or f"/batch/segments/0/{c}" in ents, c

    # the failed flight: marked 1 on the `flight` timeline (it has no start time), the others 0 at their start
    failed = ents["/batch/failed"]
    marks = dict(zip(failed["flight"], (float(v) for v in failed["Scalars:scalars"]), strict=True))
    assert sorted(marks.values()) == [0.0, 0.0, 0.0, 1.0] and marks[0] == 1.0  # no start time: first, as in the plot
    assert failed["flight_start"][failed["flight"].index(0)] is None
    assert _series(failed) == {t: 0.0 for t in starts.values()}
    log = ents["/batch/log"]
    lines = dict(zip(log["TextLog:text"], log["TextLog:level"], strict=True))
    [bad] = [t for t, lv in lines.items() if lv == "ERROR"]
    assert bad.startswith("broken.mcap: FAILED: ") and str(flights / "broken.mcap") in bad
    assert sorted(t for t, lv in lines.items() if lv == "INFO") == [f"gust-{k}.mcap: identified" for k in range(3)]
    assert "4 flight(s), 1 failed" in ents["/batch/table"]["static:TextDocument:text"][-1]


def test_run_batch_from_python_and_a_bad_review_name(flights: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.parquet"
    res = run_batch([flights], out, review=tmp_path / "r.rrd")
    assert res.status == 0 and res.summary.done == 3 and res.summary.failed == 1
    assert res.table is not None and len(res.table) == len(pd.read_parquet(out))
    assert res.errors and "broken.mcap" in res.errors[0]
    again = run_batch([flights], out, review=tmp_path / "r.rrd")  # resumed: skipped flights still in the recording
    assert again.summary.skipped == 3
    assert len(read_rrd(tmp_path / "r.rrd")["/batch/log"]["TextLog:text"]) == 4
    capsys.readouterr()
    before = sorted(p.name for p in tmp_path.iterdir())
    assert ident_main(["batch", str(flights), "-o", str(tmp_path / "x.parquet"), "--review",
                       str(tmp_path / "x.png")]) == 2
    assert capsys.readouterr().err == (f"palletrone-ident batch: error: {tmp_path / 'x.png'}: --review writes a "
                                       "Rerun recording: give a .rrd name\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_a_failing_recording_writes_none_of_the_outputs(flights: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """The table, the plot and the recording are renamed into place together: when the recording cannot be written
    (here a full disk), none of them is, and no temporary is left."""
    import ident.batch.recording as recording

    def full(df: pd.DataFrame, path: Path, **kw: Any) -> int:
        Path(path).write_bytes(b"RRF2 half a recording")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recording, "write_recording", full)
    rrd = tmp_path / "b.rrd"
    assert ident_main(["batch", str(flights), "-o", str(tmp_path / "b.parquet"), "--review", str(rrd)]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == (f"palletrone-ident batch: error: {rrd}: cannot write: No "
                                                        "space left on device")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".b.parquet.journal"]  # the flights kept for a rerun
