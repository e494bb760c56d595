"""``palletrone-replay analyze --plots DIR`` writes its PNG like every other output (issue 12, items 1 and 11): a
directory where the PNG goes is refused and kept, a file where DIR goes is our error naming it, never an internal
one."""

from __future__ import annotations

from pathlib import Path

import pytest

from replay.cli import main


def test_plots_into_a_directory_named_like_the_png_is_refused(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "figure5.png").mkdir()
    (tmp_path / "figure5.png" / "keep").write_text("x", encoding="utf-8")
    assert main(["analyze", "--plots", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "figure5.png: is a directory" in err[0], err
    assert (tmp_path / "figure5.png" / "keep").read_text(encoding="utf-8") == "x"


def test_plots_dir_that_is_a_file_names_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "plots").write_text("x", encoding="utf-8")
    assert main(["analyze", "--plots", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{tmp_path / 'plots'}: cannot make the plot directory" in err[0], err


def test_plots_are_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--plots", str(tmp_path / "p")]) == 0
    assert (tmp_path / "p" / "figure5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in (tmp_path / "p").iterdir()] == ["figure5.png"]
