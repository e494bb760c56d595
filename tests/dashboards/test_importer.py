"""rerun-importer-palletrone: Rerun's external-importer protocol (file path + recommended settings in, RRD on stdout
out, exit 66 for files it cannot handle)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.chunk as rc

from dashboards.importer import main

from .conftest import read_rrd

IMPORTER = Path(sys.executable).parent / "rerun-importer-palletrone"


def test_incompatible_files_exit_66(tmp_path: Path, reviewed) -> None:
    assert rr.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE == 66
    text = tmp_path / "notes.txt"
    text.write_text("not a flight log\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    rrd, *_ = reviewed
    for f in (text, empty, rrd, tmp_path / "missing.bag", tmp_path):  # text, empty, an .rrd, missing, a directory
        assert main([str(f), "--recording-id", "x"]) == 66, f


def test_console_script_streams_the_review(sim_flight, tmp_path: Path) -> None:
    path, log = sim_flight
    assert IMPORTER.is_file(), f"{IMPORTER} missing: run .venv/bin/pip install -e . --no-deps"
    args = [str(IMPORTER), str(path), "--application-id", "viewer-app", "--recording-id", "rec-42",
            "--entity-path-prefix", "flight", "--time_sequence", "frame=3", "--sequence", "frame=3"]
    res = subprocess.run(args, capture_output=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr.decode()
    out = tmp_path / "imported.rrd"
    out.write_bytes(res.stdout)
    reader = rc.RrdReader(out)
    (recording,) = reader.recordings()
    assert recording.application_id == "viewer-app" and recording.recording_id == "rec-42"
    assert len(reader.blueprints()) == 1
    ents = read_rrd(out)
    assert all(e.startswith("/flight/") or e == "/__properties" for e in ents), sorted(ents)[:5]
    np.testing.assert_array_equal(ents["/flight/signals/imu/accel"].scalars(),
                                  log["imu"].columns("accel_x", "accel_y", "accel_z"))
    assert "/flight/world/vehicle" in ents and "/flight/estimators/fx/dob" in ents
    assert b"identified mass" in res.stderr  # the summary goes to stderr, never stdout


def test_console_script_incompatible(tmp_path: Path) -> None:
    f = tmp_path / "picture.png"
    f.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    res = subprocess.run([str(IMPORTER), str(f), "--recording-id", "r"], capture_output=True, timeout=120,
                         check=False)
    assert res.returncode == 66 and res.stdout == b""
