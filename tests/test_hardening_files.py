"""Issue 12, items 1, 2, 9 and 11 (file-system parts): outputs never delete a directory nor overwrite an input, inputs
that are not regular files are refused before they are opened, and write failures name the output.

Every case uses real files in ``tmp_path``; the FIFO cases run in a subprocess with a timeout, so a regression fails
after the timeout instead of hanging the suite.
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import pandas as pd
import pytest

from palletrone_logs import OutputError, UnknownFormatError, detect, load
from palletrone_logs.atomic import atomic_path
from palletrone_logs.writers import write
from tests.conftest import synthetic_flight

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 60.0  # a FIFO regression blocks forever: this bounds it (a normal run takes ~2 s)

Main = Callable[[Sequence[str] | None], int]


def _logs_main(argv: Sequence[str] | None) -> int:
    from palletrone_logs.cli import main

    return main(argv)


def _replay_main(argv: Sequence[str] | None) -> int:
    from replay.cli import main

    return main(argv)


def _ident_main(argv: Sequence[str] | None) -> int:
    from ident.cli import main

    return main(argv)


def _regress_main(argv: Sequence[str] | None) -> int:
    from ident.regress import main

    return main(argv)


def _review_main(argv: Sequence[str] | None) -> int:
    from dashboards.cli import main

    return main(argv)


@pytest.fixture(scope="module")
def small_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 0.5 s synthetic flight (every stream, 200 Hz) written by the project's writers as .mcap, .csv, .parquet."""
    d = tmp_path_factory.mktemp("small")
    log = synthetic_flight(seconds=0.5, rate=200)
    return {s: write(log, d / f"flight.{s}") for s in ("mcap", "csv", "parquet")}


@pytest.fixture
def work(tmp_path: Path, small_logs: dict[str, Path]) -> dict[str, Path]:
    """Copies of the small logs in this test's own directory (the commands may only read them)."""
    return {s: Path(shutil.copy(p, tmp_path / p.name)) for s, p in small_logs.items()}


def _error_line(err: str, *parts: str) -> str:
    """The one line a command printed on stderr: ``prog: error: …`` with every one of ``parts``."""
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    line = lines[0]
    assert ": error: " in line and "internal error" not in line, line
    assert ".tmp" not in line, line  # the output's name, never the temporary one
    for part in parts:
        assert part in line, line
    return line


def _leftovers(directory: Path, keep: set[str]) -> list[str]:
    return sorted(n for n in os.listdir(directory) if n not in keep)


# -- item 1: an existing directory is refused, never deleted ---------------------------------------------------------


WRITERS: list[tuple[str, Main, Callable[[dict[str, Path], Path, Path], list[str]], str]] = [
    ("convert-mcap", _logs_main, lambda lg, out, b: ["convert", str(lg["mcap"]), "-o", str(out)], "d.mcap"),
    ("convert-csv", _logs_main, lambda lg, out, b: ["convert", str(lg["mcap"]), "-o", str(out)], "d.csv"),
    ("export", _logs_main, lambda lg, out, b: ["export", str(lg["mcap"]), "--stream", "imu", "-o", str(out)],
     "e.parquet"),
    ("simulate", _replay_main, lambda lg, out, b: ["simulate", "exp1-4dof", "-o", str(out), "--duration", "0.1"],
     "s.mcap"),
    ("simulate-format", _replay_main, lambda lg, out, b: ["simulate", "exp1-4dof", "-o", str(out.with_suffix("")),
                                                          "--format", "bag", "--duration", "0.1"], "s.bag"),
    ("estimate", _replay_main, lambda lg, out, b: ["estimate", str(lg["mcap"]), "-o", str(out)], "est.parquet"),
    ("whatif", _replay_main, lambda lg, out, b: ["whatif", str(lg["mcap"]), "--set", "admittance.horizontal.D=8",
                                                 "-o", str(out)], "w.mcap"),
    ("review", _review_main, lambda lg, out, b: [str(lg["mcap"]), "-o", str(out), "--no-progress"], "r.rrd"),
    ("review-screenshot", _review_main, lambda lg, out, b: [str(lg["mcap"]), "-o", str(out.parent / "ok.rrd"),
                                                            "--screenshot", str(out), "--no-progress"], "shot.png"),
    ("ident-regress", _regress_main, lambda lg, out, b: [str(lg["mcap"]), "--baselines", str(b), "--junit",
                                                         str(out)], "j.xml"),
    ("ident-cli-regress", _ident_main, lambda lg, out, b: ["regress", str(lg["mcap"]), "--baselines", str(b),
                                                           "--junit", str(out)], "j.xml"),
    ("compare", _ident_main, lambda lg, out, b: ["compare", str(lg["mcap"]), "-o", str(out)], "c.parquet"),
]


@pytest.mark.parametrize(("main", "argv", "name"), [w[1:] for w in WRITERS], ids=[w[0] for w in WRITERS])
def test_an_existing_directory_is_refused_and_kept(main: Main, argv: Callable[..., list[str]], name: str,
                                                   work: dict[str, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / name
    (out / "sub").mkdir(parents=True)
    (out / "keep").write_text("x\n")
    (out / "sub" / "deep").write_text("y\n")
    baselines = tmp_path / "baselines"
    baselines.mkdir()
    rc = main(argv(work, out, baselines))
    err = capsys.readouterr().err
    assert rc == 2, err
    _error_line(err, str(out), "is a directory; refusing to replace it")
    assert (out / "keep").read_text() == "x\n" and (out / "sub" / "deep").read_text() == "y\n"
    assert _leftovers(tmp_path, {*(p.name for p in work.values()), name, "baselines"}) == []


def test_a_directory_made_while_writing_is_not_replaced(tmp_path: Path) -> None:
    out = tmp_path / "late.csv"
    with pytest.raises(OutputError, match="is a directory; refusing to replace it"), atomic_path(out) as tmp:
        tmp.write_text("new\n")
        out.mkdir()
        (out / "keep").write_text("x\n")
    assert (out / "keep").read_text() == "x\n"
    assert os.listdir(tmp_path) == ["late.csv"]


def test_an_existing_file_is_replaced_atomically(work: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "old.csv"
    out.write_text("old contents\n")
    before = os.stat(out)
    with out.open() as reader:  # a reader of the old file keeps reading the old file: a rename, not a rewrite
        assert _logs_main(["convert", str(work["mcap"]), "-o", str(out)]) == 0
        assert reader.read() == "old contents\n"
    assert os.stat(out).st_ino != before.st_ino
    assert pd.read_csv(out)["stream"].nunique() == len(load(work["mcap"]))
    assert _leftovers(tmp_path, {*(p.name for p in work.values()), "old.csv"}) == []


def test_a_fifo_or_device_as_output_is_refused(tmp_path: Path, work: dict[str, Path],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from palletrone_logs.outputs import check_output

    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    assert _logs_main(["convert", str(work["mcap"]), "-o", str(fifo)]) == 2
    _error_line(capsys.readouterr().err, str(fifo), "is a FIFO; refusing to replace it")
    assert fifo.is_fifo()
    with pytest.raises(OutputError, match="is a character device; refusing to replace it"):
        check_output("/dev/full")


# -- item 2: the output is never an input ----------------------------------------------------------------------------


def _links(work: dict[str, Path], tmp_path: Path) -> dict[str, Path]:
    sym = tmp_path / "sym.mcap"
    sym.symlink_to(work["mcap"])
    hard = tmp_path / "hard.mcap"
    os.link(work["mcap"], hard)
    return {"sym": sym, "hard": hard}


SAME: list[tuple[str, Main, Callable[[dict[str, Path], dict[str, Path], Path], list[str]], str]] = [
    ("convert", _logs_main, lambda w, ln, b: ["convert", str(w["mcap"]), "-o", str(w["mcap"])], "mcap"),
    ("convert-symlink-out", _logs_main, lambda w, ln, b: ["convert", str(w["mcap"]), "-o", str(ln["sym"])], "mcap"),
    ("convert-hardlink-out", _logs_main, lambda w, ln, b: ["convert", str(w["mcap"]), "-o", str(ln["hard"])],
     "mcap"),
    ("convert-symlink-in", _logs_main, lambda w, ln, b: ["convert", str(ln["sym"]), "-o", str(w["mcap"])], "mcap"),
    ("export", _logs_main, lambda w, ln, b: ["export", str(w["csv"]), "--stream", "imu", "-o", str(w["csv"])],
     "csv"),
    ("estimate", _replay_main, lambda w, ln, b: ["estimate", str(w["parquet"]), "-o", str(w["parquet"])],
     "parquet"),
    ("whatif", _replay_main, lambda w, ln, b: ["whatif", str(w["mcap"]), "--set", "admittance.horizontal.D=8",
                                               "-o", str(ln["hard"])], "mcap"),
    ("review", _review_main, lambda w, ln, b: [str(w["mcap"]), "-o", str(ln["sym"]), "--no-progress"], "mcap"),
    ("compare", _ident_main, lambda w, ln, b: ["compare", str(w["parquet"]), "-o", str(w["parquet"])], "parquet"),
    ("regress-junit", _regress_main, lambda w, ln, b: [str(w["mcap"]), "--baselines", str(b), "--junit",
                                                       str(w["mcap"])], "mcap"),
]


@pytest.mark.parametrize(("main", "argv", "kind"), [s[1:] for s in SAME], ids=[s[0] for s in SAME])
def test_the_output_is_never_the_input(main: Main, argv: Callable[..., list[str]], kind: str,
                                       work: dict[str, Path], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    links = _links(work, tmp_path)
    original = work[kind].read_bytes()
    baselines = tmp_path / "baselines"
    baselines.mkdir()
    rc = main(argv(work, links, baselines))
    err = capsys.readouterr().err
    assert rc == 2, err
    _error_line(err, "is the input", "refusing to overwrite it")
    assert work[kind].read_bytes() == original
    assert links["sym"].is_symlink() and links["hard"].read_bytes() == work["mcap"].read_bytes()


def test_no_output_inside_an_input_directory(tmp_path: Path) -> None:
    from palletrone_logs.outputs import check_output

    bag = tmp_path / "bag"
    bag.mkdir()
    with pytest.raises(OutputError, match="inside the input directory"):
        check_output(bag / "bag_0.mcap", inputs=[bag])
    assert check_output(tmp_path / "beside.mcap", inputs=[bag, None, tmp_path / "absent.toml"]) == \
        tmp_path / "beside.mcap"


# -- item 9: a FIFO, socket or device is refused before it is opened -------------------------------------------------


def _run(args: list[str], stdin: bytes | None = None) -> subprocess.CompletedProcess[bytes]:
    try:
        return subprocess.run([sys.executable, *args], input=stdin, capture_output=True, cwd=ROOT,
                              timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{args} blocked for {TIMEOUT_S:.0f} s (opened a FIFO?)")


def test_info_on_a_fifo_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "f.mcap"
    os.mkfifo(fifo)
    res = _run(["-m", "palletrone_logs.cli", "info", str(fifo)])
    assert res.returncode == 2, res.stderr
    _error_line(res.stderr.decode(), str(fifo), "not a regular file (a FIFO)")


def test_a_valid_mcap_through_a_pipe_says_not_a_regular_file(small_logs: dict[str, Path]) -> None:
    res = _run(["-m", "palletrone_logs.cli", "info", "/dev/stdin"], stdin=small_logs["mcap"].read_bytes())
    assert res.returncode == 2, res.stderr
    line = _error_line(res.stderr.decode(), "/dev/stdin", "not a regular file (a FIFO)")
    assert "magic" not in line and "not a log format" not in line


def test_load_itself_refuses_a_fifo_and_a_fifo_inside_a_bag(tmp_path: Path) -> None:
    fifo = tmp_path / "f.bag"
    os.mkfifo(fifo)
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n")
    os.mkfifo(bag / "bag_0.mcap")
    code = ("import sys\nfrom palletrone_logs import LogError, load\nfor p in sys.argv[1:]:\n    try:\n"
            "        load(p)\n    except LogError as err:\n        print(type(err).__name__, err)\n")
    res = _run(["-c", code, str(fifo), str(bag)])
    assert res.returncode == 0, res.stderr
    assert res.stdout.decode().splitlines() == [
        f"UnknownFormatError {fifo}: not a regular file (a FIFO); a log must be a file or a rosbag2 directory "
        "(save a piped log to a file first)",
        f"UnknownFormatError {bag / 'bag_0.mcap'}: not a regular file (a FIFO); a log must be a file or a rosbag2 "
        "directory (save a piped log to a file first)"]


def test_a_device_or_a_socket_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UnknownFormatError, match=r"/dev/zero: not a regular file \(a character device\)"):
        detect("/dev/zero")
    sock_path = tmp_path / "s.mcap"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.bind(str(sock_path))
        with pytest.raises(UnknownFormatError, match=r"not a regular file \(a socket\)"):
            load(sock_path)


# -- item 11: write failures, missing streams, topic-map types, long names -------------------------------------------


def _enospc(path: object, *_a: object, **_k: object) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


@pytest.mark.parametrize("suffix", [".csv", ".mcap", ".bag"])
def test_a_full_disk_names_the_output_and_leaves_nothing(suffix: str, work: dict[str, Path], tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    import palletrone_logs.writers as writers

    out = tmp_path / f"out{suffix}"
    if suffix == ".csv":
        monkeypatch.setattr(pd.DataFrame, "to_csv", lambda self, path, **k: _enospc(path))
    else:
        real = writers._write_all

        def write_then_full(writer: object, conns: list[object], topics: list[object], *rest: object) -> None:
            path = getattr(writer, "path", None) or getattr(writer, "filename", None)
            real(writer, conns, topics, *rest)  # every message written, then the disk fills at the close
            _enospc(path)

        monkeypatch.setattr(writers, "_write_all", write_then_full)
    assert _logs_main(["convert", str(work["mcap"]), "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, f"{out}: cannot write: No space left on device")
    assert _leftovers(tmp_path, {p.name for p in work.values()}) == []


def test_a_library_write_error_names_the_output_not_the_temporary_name(work: dict[str, Path], tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import pyarrow.parquet as pq

    def arrow_full(table: object, where: object, **_k: object) -> None:  # pyarrow: an OSError without errno
        raise OSError(f"Failed to open local file '{where}'. Detail: [errno 28] No space left on device")

    monkeypatch.setattr(pq, "write_table", arrow_full)
    out = tmp_path / "t.parquet"
    with pytest.raises(OutputError) as info:
        write(load(work["mcap"]), out)
    assert str(info.value) == (f"{out}: cannot write: Failed to open local file '{out}'. Detail: [errno 28] No "
                               "space left on device")
    assert _leftovers(tmp_path, {p.name for p in work.values()}) == []


def test_nested_outputs_each_name_their_own_file(tmp_path: Path) -> None:
    a, b = tmp_path / "table.parquet", tmp_path / "trend.png"
    for fail_in, named in (("a", a), ("b", b), ("none", b)):
        with pytest.raises(OutputError) as info, atomic_path(a) as ta, atomic_path(b) as tb:
            _enospc({"a": ta, "b": tb, "none": None}[fail_in])
        assert str(info.value) == f"{named}: cannot write: No space left on device", fail_in
    assert os.listdir(tmp_path) == []


def test_a_read_only_output_directory_names_the_output(work: dict[str, Path], tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    # the tests run as root, where chmod 0o500 does not stop a write: the refusals the kernel gives are simulated
    import tempfile

    out_dir = tmp_path / "ro"
    out_dir.mkdir()
    out = out_dir / "x.csv"
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if Path(p) == out_dir else real_access(p, mode))
    assert _logs_main(["convert", str(work["mcap"]), "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, f"{out}: output directory {out_dir} is not writable")
    monkeypatch.setattr(os, "access", real_access)

    def denied(*_a: object, dir: object = None, **_k: object) -> str:
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), f"{dir}/.x.csv.abcd.tmp")

    monkeypatch.setattr(tempfile, "mkdtemp", denied)
    assert _logs_main(["convert", str(work["mcap"]), "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, f"{out}: cannot create a file in {out_dir}: Permission denied")
    monkeypatch.undo()

    def no_rename(src: object, dst: object) -> None:
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(src), str(dst))

    monkeypatch.setattr(os, "replace", no_rename)
    assert _logs_main(["export", str(work["mcap"]), "--stream", "imu", "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, f"{out}: cannot move the finished file into place: Permission denied")
    assert os.listdir(out_dir) == []


def test_export_of_an_absent_stream_names_the_log(work: dict[str, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    no_battery = write(synthetic_flight(seconds=0.2, rate=200, streams=["imu", "pose"]), tmp_path / "two.mcap")
    out = tmp_path / "e.csv"
    assert _logs_main(["export", str(no_battery), "--stream", "battery", "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, f"{no_battery}: --stream 'battery': the log has no such stream; it has "
                                         "imu, pose")
    assert _logs_main(["export", str(work["mcap"]), "--stream", "nope", "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, f"{work['mcap']}: --stream 'nope': no such stream; the streams are imu, ")
    assert not out.exists()


MAPS = [
    ('[streams.actuators]\ntopic = "/palletrone/actuators"\ncolumns = { thrust_1 = true }\n', "mcap",
     "[streams.actuators]: columns.thrust_1 must be a non-negative integer (a column index), got true (a boolean)"),
    ('[streams.imu]\ntopic = "/palletrone/imu"\nframe = 5\n', "mcap",
     '[streams.imu]: frame must be one of "NED", "ENU", "FRD", "FLU", got 5 (an integer)'),
    ('[streams.imu]\ntopic = "/palletrone/imu"\nbody_frame = ["FLU"]\n', "mcap",
     '[streams.imu]: body_frame must be one of "NED", "ENU", "FRD", "FLU", got ["FLU"] (an array)'),
    ('[streams.imu]\ntopic = 7\n', "mcap", "[streams.imu]: 'topic' must be a string, got 7 (an integer)"),
    ('[streams.imu]\ntopic = "/palletrone/imu"\nfields = { accel_x = 3 }\n', "mcap",
     "[streams.imu]: fields.accel_x must be a field path or column name (a string), got 3 (an integer)"),
    ('[streams.imu]\ntime_column = 1\nfields = { accel_x = "imu.accel_x" }\n', "csv",
     "[streams.imu]: 'time_column' must be a column name (a string), got 1 (an integer)"),
    ('[streams.imu]\ntime_column = "t_ns"\ntime_unit = 1\nfields = { accel_x = "imu.accel_x" }\n', "csv",
     "[streams.imu]: 'time_unit' must be one of \"ns\", \"us\", \"ms\", \"s\", got 1 (an integer)"),
    ('[streams.imu]\ntime_column = "t_ns"\ntime_unit = "h"\nfields = { accel_x = "imu.accel_x" }\n', "csv",
     "[streams.imu]: 'time_unit' must be one of \"ns\", \"us\", \"ms\", \"s\", got \"h\" (a string)"),
]


@pytest.mark.parametrize(("text", "kind", "problem"), MAPS, ids=[m[2].split(" must")[0] for m in MAPS])
def test_a_topic_map_value_of_the_wrong_type_names_the_map_and_key(text: str, kind: str, problem: str,
                                                                   work: dict[str, Path], tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "map.toml"
    m.write_text(text)
    assert _logs_main(["info", str(work[kind]), "--topics", str(m)]) == 2
    _error_line(capsys.readouterr().err, f"palletrone-logs: error: {m}: {problem}")


def test_a_malformed_field_index_is_not_called_a_corrupt_log(work: dict[str, Path], tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "map.toml"
    m.write_text('[streams.actuators]\ntopic = "/palletrone/actuators"\nfields = { thrust_1 = "thrust[x]" }\n')
    assert _logs_main(["info", str(work["mcap"]), "--topics", str(m)]) == 2
    line = _error_line(capsys.readouterr().err, "stream 'actuators'", "has no numeric field 'thrust[x]'")
    assert "cannot read" not in line


@pytest.mark.parametrize("name", ["a" * 246 + ".csv", "é" * 123 + ".csv", "b" * 251 + ".csv"],
                         ids=["250-bytes", "250-bytes-utf8", "255-bytes"])
def test_an_output_name_near_the_file_system_limit_works(name: str, work: dict[str, Path], tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    out = tmp_path / name
    assert len(os.fsencode(out.name)) in (250, 255)
    seen: list[str] = []
    real = tempfile.mkdtemp

    def spy(*a: object, **k: object) -> str:
        made = real(*a, **k)  # type: ignore[call-overload]
        seen.append(os.path.basename(made))
        return str(made)

    monkeypatch.setattr(tempfile, "mkdtemp", spy)
    assert _logs_main(["convert", str(work["mcap"]), "-o", str(out)]) == 0
    assert pd.read_csv(out)["stream"].nunique() == len(load(work["mcap"]))
    assert seen and all(len(os.fsencode(s)) <= min(30, len(os.fsencode(name))) for s in seen), seen
    assert _leftovers(tmp_path, {*(p.name for p in work.values()), name}) == []


def test_a_name_over_the_limit_is_a_clear_error(work: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / ("c" * 252 + ".csv")
    assert _logs_main(["convert", str(work["mcap"]), "-o", str(out)]) == 2
    _error_line(capsys.readouterr().err, "the file name is 256 bytes, longer than the file system allows (255)")
