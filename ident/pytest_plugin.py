"""pytest plugin (entry point ``pytest11: palletrone``): every recorded flight a test case.

    pytest --flights DIR [--flights DIR ...] [--baselines DIR]

Each flight under the directories (found as ``palletrone-ident regress`` finds them) becomes one test item,
``flights/<file name>``, which runs :func:`ident.regress.check_flight` against ``--baselines`` (default
``./baselines``, relative to where pytest is started) and fails with the table of the figures that moved (or with
the reason the flight is unusable, e.g. no baseline). Create or refresh the baselines with
``palletrone-ident regress DIR --baselines BASELINES --update``.

Without ``--flights`` the plugin adds nothing: no items, no fixtures, and nothing heavy is imported (this module is
loaded into every pytest run of an environment where palletrone is installed).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("palletrone", "palletrone flight regression")
    group.addoption("--flights", action="append", metavar="DIR", default=None,
                    help="regress every flight log under DIR against its baseline (one test per flight; repeatable)")
    group.addoption("--baselines", metavar="DIR", default=None,
                    help="baselines of --flights, one <file name>.json per flight (default: ./baselines)")


class FlightRegressionError(AssertionError):
    """A flight whose figures moved, or that could not be checked; the message is the table."""


class FlightItem(pytest.Item):
    """One flight: passes when every figure holds against its baseline."""

    def __init__(self, *, flight: Path, baselines: Path, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.flight = flight
        self.baselines = baselines

    def runtest(self) -> None:
        from ident.regress import check_flight, settings_text
        from replay.params import load_params

        outcome = check_flight(self.flight, self.baselines, load_params("paper"), settings_text("paper", [], None))
        if outcome.status != "hold":
            raise FlightRegressionError(outcome.text())

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> str:
        if isinstance(excinfo.value, FlightRegressionError):
            return str(excinfo.value)
        return str(super().repr_failure(excinfo))

    def reportinfo(self) -> tuple[Path, int | None, str]:
        return self.flight, None, f"flight {self.flight.name}"


class FlightsCollector(pytest.Collector):
    """The flights under ``--flights``, as :class:`FlightItem` s."""

    def __init__(self, *, dirs: list[str], baselines: Path, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.dirs = dirs
        self.baselines = baselines

    def collect(self) -> Iterator[FlightItem]:
        from ident.regress import find_flights

        for f in find_flights(self.dirs, self.baselines):
            yield FlightItem.from_parent(self, name=f.name, flight=f, baselines=self.baselines)


@pytest.hookimpl(tryfirst=True)  # before -k / -m deselection, which also runs in this hook
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    dirs = config.getoption("flights", None)
    if not dirs:
        return
    start = Path(config.invocation_params.dir)
    raw = config.getoption("baselines", None)
    baselines = Path(raw) if raw else Path("baselines")
    if not baselines.is_absolute():
        baselines = start / baselines
    flights = [str(d if Path(d).is_absolute() else start / d) for d in dirs]
    collector = FlightsCollector.from_parent(session, name="flights", nodeid="flights", dirs=flights,
                                             baselines=baselines)
    try:
        found = list(collector.collect())
    except Exception as err:  # a missing directory, no flights, two flights of one name: a usage error
        raise pytest.UsageError(f"--flights: {err}") from err
    items.extend(found)
