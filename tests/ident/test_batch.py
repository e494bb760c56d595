"""palletrone-ident batch (issue 4, section 2): a table of many flights, resumable, on local processes or Dask."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import ident.batch as batch
from ident.cli import main as ident_main
from palletrone_logs import load
from palletrone_logs.samples import sample_path
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

PAPER = load_profile("paper")
CARGO_TOTAL = 10.565  # kg, exp3-cargo: 7.635 kg vehicle + 2.93 kg cargo (sample_logs/README.md)
VEHICLE = 7.635  # kg, Table I m̄ (sample_logs/README.md)


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s seeded exp3-cargo flight (cargo on board from the start), written by the project's MCAP writer."""
    log = to_flight_log(run_scenario(get_scenario("exp3-cargo"), PAPER, seed=3, duration=3.0), PAPER,
                        name="exp3-cargo", aux_rate_hz=200)
    return write(log, tmp_path_factory.mktemp("sim") / "cargo-3s.mcap", compress=True)


@pytest.fixture
def flights(tmp_path: Path, short_flight: Path) -> Path:
    """A directory of flights: three good ones (one with two mass segments, one in a subdirectory), a broken one,
    and a file that is no log."""
    d = tmp_path / "flights"
    (d / "day2").mkdir(parents=True)
    shutil.copy(short_flight, d / "cargo-3s.mcap")
    shutil.copy(sample_path("ident-excitation.mcap"), d / "ident-excitation.mcap")
    shutil.copy(sample_path("wind-gust-2s.db3"), d / "day2" / "wind-gust-2s.db3")
    (d / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)  # an MCAP magic and nothing after it
    (d / "notes.md").write_text("not a log\n")
    return d


def _run(*args: str | Path) -> int:
    return ident_main(["batch", *map(str, args)])


def _sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_bad_file_gives_an_error_row_and_the_batch_goes_on(flights: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "results.parquet"
    assert _run(flights, "-o", out) == 0
    std = capsys.readouterr()
    assert "4 flight(s): 3 identified, 0 skipped" in std.out and "1 failed" in std.out
    assert "broken.mcap" in std.err  # the failure named on stderr, no traceback
    assert "Traceback" not in std.err
    df = pd.read_parquet(out)
    names = [Path(f).name for f in df["file"]]
    assert sorted(set(names)) == ["broken.mcap", "cargo-3s.mcap", "ident-excitation.mcap", "wind-gust-2s.db3"]
    bad = df[df["file"].str.endswith("broken.mcap")]
    assert len(bad) == 1 and "broken.mcap" in bad["error"].iloc[0] and np.isnan(bad["mass_kg"].iloc[0])
    good = df[df["error"].isna()]
    assert good["mass_kg"].notna().all() and good["mass_std_kg"].notna().all()
    exc = good[good["file"].str.endswith("ident-excitation.mcap")]
    assert list(exc["segment"]) == [0, 1] and list(exc["n_segments"]) == [2, 2]  # one row per mass segment
    assert exc["t_start_s"].iloc[1] == pytest.approx(6.0, abs=0.5)  # cargo placed at 6.0 s (README)
    assert exc["mass_kg"].to_list() == pytest.approx([VEHICLE, CARGO_TOTAL], rel=0.01)
    cargo = good[good["file"].str.endswith("cargo-3s.mcap")]
    assert cargo["mass_kg"].iloc[0] == pytest.approx(CARGO_TOTAL, rel=0.01)
    assert cargo["duration_s"].iloc[0] == pytest.approx(3.0, abs=0.01)
    assert cargo["content_hash"].iloc[0] == _sha256(flights / "cargo-3s.mcap")
    # the same numbers as the single-flight report
    rep_j = exc[["J_xx_kgm2", "J_yy_kgm2", "J_zz_kgm2"]].iloc[0].to_list()
    from ident.cli import identify

    rep = identify(load(flights / "ident-excitation.mcap"), PAPER)
    assert rep_j == pytest.approx(rep["inertia"]["J_diag"], rel=1e-12)
    assert exc[["J_xx_identifiable", "J_yy_identifiable", "J_zz_identifiable"]].iloc[0].to_list() == \
        rep["inertia"]["identifiable"] == [True, True, True]  # excited on every axis (test_inertia_cli)
    wind = good[good["file"].str.endswith("wind-gust-2s.db3")]
    assert wind["format"].iloc[0] == "sqlite3" and not bool(wind["J_xx_identifiable"].iloc[0])
    assert np.isnan(wind["J_xx_kgm2"].iloc[0])  # not identifiable: empty, never a number
    assert "not identifiable" in wind["warnings"].iloc[0]


def test_interrupt_leaves_no_partial_output(flights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "results.parquet"
    calls = []
    real = batch.flight.identify

    def interrupted(log: Any, params: Any, **kwargs: Any) -> dict[str, Any]:
        calls.append(log)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C during the second flight
        return real(log, params, **kwargs)

    monkeypatch.setattr(batch.flight, "identify", interrupted)
    assert _run(flights, "-o", out) == 130
    assert len(calls) == 2
    jdir = tmp_path / ".results.parquet.journal"
    # no table, no plot, no temporary left; the one finished flight kept in the journal
    assert sorted(p.name for p in tmp_path.iterdir()) == [jdir.name, "flights"]
    assert len(list(jdir.glob("*.parquet"))) == 1 and not list(jdir.glob(".*"))

    calls.clear()
    monkeypatch.setattr(batch.flight, "identify",
                        lambda log, params, **kw: (calls.append(log), real(log, params, **kw))[1])
    assert _run(flights, "-o", out) == 0
    assert len(calls) == 2  # resumed: three good flights, one finished before the interrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flights", "results.parquet", "results.trend.png"]
    before = out.read_bytes()
    calls.clear()
    monkeypatch.setattr(batch.flight, "identify", interrupted)
    assert _run(flights, "--force", "-o", out) == 130
    assert out.read_bytes() == before  # the earlier table is as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == [jdir.name, "flights", "results.parquet",
                                                           "results.trend.png"]
    monkeypatch.setattr(batch.flight, "identify", real)
    assert _run(flights, "--force", "-o", out) == 0  # --force starts afresh and the journal goes
    assert not jdir.exists()


def test_killed_batch_leaves_no_partial_output_and_a_rerun_resumes(flights: Path, tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """SIGKILL mid-way (no handler runs): the table and plot do not exist, and the rerun identifies only the flights
    the killed run had not finished, giving the table of an uninterrupted run."""
    import subprocess
    import sys
    import time

    out = tmp_path / "results.parquet"
    jdir = tmp_path / ".results.parquet.journal"
    script = (  # the second flight hangs, so that the kill lands after exactly one finished flight
        "import time\n"
        "import ident.batch.flight as b\n"
        "real, n = b.identify, []\n"
        "def slow(log, params, **kw):\n"
        "    n.append(1)\n"
        "    if len(n) == 2:\n"
        "        time.sleep(300)\n"
        "    return real(log, params, **kw)\n"
        "b.identify = slow\n"
        "from ident.cli import main\n"
        f"main(['batch', {str(flights)!r}, '-o', {str(out)!r}])\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list(jdir.glob("*.parquet")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert len(list(jdir.glob("*.parquet"))) == 1, "the first flight never reached the journal"
    finally:
        proc.kill()
        proc.wait()
    assert not out.exists() and not batch.trend_path(out).exists()
    calls: list[Any] = []
    real = batch.flight.identify
    try:
        batch.flight.identify = lambda log, params, **kw: (calls.append(log), real(log, params, **kw))[1]  # type: ignore[assignment]
        capsys.readouterr()
        assert _run(flights, "-o", out) == 0
    finally:
        batch.flight.identify = real  # type: ignore[assignment]
    assert len(calls) == 2 and "1 resumed" in capsys.readouterr().out
    assert not jdir.exists()
    resumed = pd.read_parquet(out)
    fresh = tmp_path / "fresh.parquet"
    assert _run(flights, "-o", fresh) == 0
    pd.testing.assert_frame_equal(resumed, pd.read_parquet(fresh))


def test_interrupt_while_writing_the_table(flights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "results.parquet"

    def half_written(self: pd.DataFrame, path: Path, **kw: Any) -> None:
        Path(path).write_bytes(b"PAR1 half a table")
        raise KeyboardInterrupt

    real_to_parquet = pd.DataFrame.to_parquet

    def journal_only(self: pd.DataFrame, path: Path, **kw: Any) -> None:
        if Path(path).parent.parent.name.endswith(".journal"):  # the journal's entries are written for real
            real_to_parquet(self, path, **kw)
        else:
            half_written(self, path, **kw)

    monkeypatch.setattr(pd.DataFrame, "to_parquet", journal_only)
    assert _run(flights, "-o", out) == 130
    # no table (not even half of one); every finished flight in the journal, so a rerun identifies none again
    assert sorted(p.name for p in tmp_path.iterdir()) == [".results.parquet.journal", "flights"]
    monkeypatch.setattr(pd.DataFrame, "to_parquet", real_to_parquet)
    monkeypatch.setattr(batch.flight, "identify", lambda log, params, **kw: pytest.fail("identified again"))
    assert _run(flights, "-o", out) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flights", "results.parquet", "results.trend.png"]
    assert pd.read_parquet(out)["mass_kg"].notna().sum() == 4  # three good flights, one with two segments


def test_resume_skips_by_content_hash_and_force_recomputes(flights: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "results.parquet"
    assert _run(flights, "-o", out) == 0
    first = pd.read_parquet(out)
    seen: list[str] = []
    real = batch.flight.identify_file

    def spy(path: str, *a: Any, **kw: Any) -> list[dict[str, Any]]:
        seen.append(Path(path).name)
        return real(path, *a, **kw)

    monkeypatch.setattr(batch.flight, "identify_file", spy)
    capsys.readouterr()
    assert _run(flights, "-o", out) == 0
    assert seen == ["broken.mcap"]  # the good flights are skipped; a failed one is tried again
    assert "0 identified, 3 skipped" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_parquet(out), first)  # merged: the same rows, no duplicates

    # a renamed file has the same content: still skipped, its rows now under the new name
    (flights / "cargo-3s.mcap").rename(flights / "cargo-renamed.mcap")
    seen.clear()
    assert _run(flights, "-o", out) == 0
    assert seen == ["broken.mcap"]
    names = sorted(Path(f).name for f in pd.read_parquet(out)["file"])
    assert names == ["broken.mcap", "cargo-renamed.mcap", "ident-excitation.mcap", "ident-excitation.mcap",
                     "wind-gust-2s.db3"]
    # a copy of a flight already identified: skipped too, the copy gets the rows of its content
    shutil.copy(flights / "day2" / "wind-gust-2s.db3", flights / "copy.db3")
    seen.clear()
    assert _run(flights, "-o", out) == 0
    assert seen == ["broken.mcap"]
    df = pd.read_parquet(out)
    copy = df[df["file"].str.endswith("copy.db3")].drop(columns="file").reset_index(drop=True)
    orig = df[df["file"].str.endswith("wind-gust-2s.db3")].drop(columns="file").reset_index(drop=True)
    pd.testing.assert_frame_equal(copy, orig)
    # new content under an old name is identified, and the earlier rows of that name replaced
    shutil.copy(sample_path("exp2-pulley.bag"), flights / "ident-excitation.mcap")
    seen.clear()
    assert _run(flights, "-o", out) == 0
    assert seen == ["broken.mcap", "ident-excitation.mcap"]
    df = pd.read_parquet(out)
    replaced = df[df["file"].str.endswith("ident-excitation.mcap")]
    assert len(replaced) == 1 and replaced["format"].iloc[0] == "rosbag1"  # one segment now, not the old two
    # other parameters: recomputed
    seen.clear()
    assert _run(flights, "-o", out, "--set", "nominal.mass=8.0") == 0
    assert len(seen) == 5
    seen.clear()
    assert _run(flights, "-o", out, "--set", "nominal.mass=8.0", "--force") == 0
    assert len(seen) == 5
    assert len(pd.read_parquet(out)) == len(df)


def test_trend_plot_is_a_png(flights: Path, tmp_path: Path) -> None:
    import matplotlib.image

    out = tmp_path / "results.parquet"
    assert _run(flights, "-o", out) == 0
    png = tmp_path / "results.trend.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    assert float(np.std(img[..., :3])) > 0.01  # something is drawn


def test_jobs_2_gives_the_rows_of_jobs_1(flights: Path, tmp_path: Path) -> None:
    assert _run(flights, "-o", tmp_path / "one.parquet", "--jobs", "1") == 0
    assert _run(flights, "-o", tmp_path / "two.parquet", "--jobs", "2") == 0
    one, two = pd.read_parquet(tmp_path / "one.parquet"), pd.read_parquet(tmp_path / "two.parquet")
    assert len(one) == 5
    pd.testing.assert_frame_equal(one, two)


def test_dask_scheduler(flights: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    assert _run(flights, "-o", tmp_path / "local.parquet") == 0
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert _run(flights, "-o", tmp_path / "dask.parquet", "--dask-scheduler", cluster.scheduler_address) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "local.parquet"),
                                  pd.read_parquet(tmp_path / "dask.parquet"))


def test_rosbag2_directory_is_one_log(tmp_path: Path, short_flight: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from palletrone_logs.mapping import PROJECT_TOPICS
    from palletrone_logs.writers import _typestore, serialize_stream

    log = load(short_flight)
    bag = tmp_path / "flights" / "bag_2024"
    bag.parent.mkdir()
    store = _typestore(False)
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        for name in ("imu", "wrench_cmd", "pose", "human_wrench_truth"):
            topic, msgtype = PROJECT_TOPICS[name]
            c = w.add_connection(topic, msgtype, typestore=store)
            for t, r in zip(log[name].t_ns.tolist(), serialize_stream(store, log[name], msgtype, False), strict=True):
                w.write(c, t, r.tobytes())
    assert batch.find_logs([tmp_path / "flights"]) == [bag]
    h = batch.content_hash(bag)
    assert h == batch.content_hash(bag) and len(h) == 64
    out = tmp_path / "r.parquet"
    assert _run(tmp_path / "flights", "-o", out) == 0
    df = pd.read_parquet(out)
    assert len(df) == 1 and df["format"].iloc[0] == "rosbag2" and df["content_hash"].iloc[0] == h
    assert df["error"].isna().all() and df["mass_kg"].iloc[0] == pytest.approx(CARGO_TOTAL, rel=0.01)
    (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text() + "\n# edited\n")
    assert batch.content_hash(bag) != h  # every file of the bag counts


def test_usage_errors(tmp_path: Path, flights: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.md").write_text("no logs here\n")
    out = tmp_path / "r.parquet"
    cases = [
        ([empty, "-o", out], "no logs found"),
        ([tmp_path / "missing.mcap", "-o", out], "no such file"),
        ([flights, "-o", tmp_path / "nodir" / "r.parquet"], "does not exist"),
        ([flights, "-o", tmp_path / "r.csv"], ".parquet"),
        ([flights, "-o", out, "--set", "nominal.nope=1"], "nominal.nope"),
        ([flights, "-o", out, "--jobs", "-1"], "--jobs"),
    ]
    for args, text in cases:
        capsys.readouterr()
        assert _run(*args) == 2, args
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1, (args, err)
    out.write_bytes(b"not a table")
    assert _run(flights, "-o", out) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == b"not a table"
    assert not list(tmp_path.glob("*.png"))


def test_rows_carry_report_items_the_table_does_not_name() -> None:
    from ident.cli import identify

    rep = identify(load(sample_path("wind-gust-2s.db3")), PAPER)
    rep["rendered_admittance"] = {"M_kg": 12.5, "D": {"x": 3.0, "y": None}, "curve": list(range(50))}
    rows = batch.report_rows(rep)
    assert len(rows) == len(rep["mass_segments"]) == 1
    assert rows[0]["rendered_admittance_M_kg"] == 12.5 and rows[0]["rendered_admittance_D_x"] == 3.0
    assert np.isnan(rows[0]["rendered_admittance_D_y"])
    assert not any(k.startswith("rendered_admittance_curve") for k in rows[0])  # curves stay in --json
    df = batch.to_frame([{**rows[0], "file": "a.mcap"}])
    assert list(df.columns[: len(batch.COLUMNS)]) == batch.COLUMNS and "rendered_admittance_M_kg" in df


def test_identify_file_never_raises(tmp_path: Path) -> None:
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    for p in (empty, tmp_path / "gone.mcap", sample_path("lab-2023-10-17.bag")):
        rows = batch.identify_file(str(p))
        assert len(rows) == 1 and str(p) in rows[0]["error"]
    assert "imu" in batch.identify_file(str(sample_path("lab-2023-10-17.bag")))[0]["error"]  # no accelerometer
