"""Every console script's ``--help`` lists its sub-commands, one line each (issue 17): a user learns from
``palletrone-ident --help`` that ``batch``, ``compare`` and ``regress`` exist."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import pytest


def _logs(argv: Sequence[str]) -> int:
    from palletrone_logs.cli import main

    return main(argv)


def _replay(argv: Sequence[str]) -> int:
    from replay.cli import main

    return main(argv)


def _ident(argv: Sequence[str]) -> int:
    from ident.cli import main

    return main(argv)


def _review(argv: Sequence[str]) -> int:
    from dashboards.cli import main

    return main(argv)


CLIS: dict[str, tuple[Callable[[Sequence[str]], int], tuple[str, ...]]] = {
    "palletrone-logs": (_logs, ("info", "validate", "convert", "export")),
    "palletrone-replay": (_replay, ("simulate", "estimate", "whatif", "analyze")),
    "palletrone-ident": (_ident, ("batch", "compare", "regress")),
    "palletrone-review": (_review, ()),  # one command: the review of one or several flights
}


def _help(main: Callable[[Sequence[str]], int], argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("prog", list(CLIS))
def test_help_lists_every_subcommand_on_one_line(prog: str, capsys: pytest.CaptureFixture[str],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")  # a narrow terminal: argparse wraps to it
    main, commands = CLIS[prog]
    text = _help(main, [], capsys)
    assert text.startswith(f"usage: {prog} ")
    lines = text.splitlines()
    for name in commands:
        [line] = [ln for ln in lines if re.match(rf"\s+{name}\s{{2,}}\S", ln)]
        following = [*lines, ""][lines.index(line) + 1]
        assert not re.match(r"\s{10,}\S", following), f"{name}: its description runs onto a second line"
    if prog == "palletrone-ident":  # the single-flight form too
        assert "[LOG]" in lines[0] and "palletrone-ident {batch,compare,regress} ..." in text


@pytest.mark.parametrize("prog", [p for p, (_m, cmds) in CLIS.items() if cmds])
def test_each_subcommand_has_its_own_help(prog: str, capsys: pytest.CaptureFixture[str]) -> None:
    main, commands = CLIS[prog]
    for name in commands:
        assert f"usage: {prog} {name}" in _help(main, [name], capsys)
