"""A full disk while the review's recording is written (issue 12, item 11): our one-line error naming the ``.rrd``,
no partial file, and not Rerun's "File-writer thread shut down prematurely" as an internal error.

Rerun writes the ``.rrd`` from a thread of its own, so the failure reaches us only when the recording is flushed. The
test points Rerun's file sink at ``/dev/full`` (every write fails with ENOSPC, as on a full disk).
"""

from __future__ import annotations

import contextlib
import io
import os
import stat
from pathlib import Path

import pytest
import rerun as rr

import dashboards.review as review
from dashboards.cli import main


def test_a_full_disk_names_the_recording_and_leaves_nothing(sim_flight, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    real_sink = rr.FileSink
    monkeypatch.setattr(review.rr, "FileSink", lambda _path: real_sink("/dev/full"))
    path, _ = sim_flight
    out = tmp_path / "r.rrd"
    with contextlib.redirect_stdout(io.StringIO()):
        rc = main([str(path), "-o", str(out), "--no-progress", "--no-compare"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1, err
    assert err[0].startswith(f"palletrone-review: error: {out}: cannot write the recording"), err
    assert "internal error" not in err[0]
    assert sorted(os.listdir(tmp_path)) == [], "no partial .rrd, no temporary directory left"
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)
