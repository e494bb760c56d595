"""The regression as a Python function: :func:`run_regress` checks every flight under some paths against its
baseline (or, with ``update``, rewrites the baselines) and returns the outcomes.

>>> from ident.regress import run_regress
>>> result = run_regress(["sample_logs"], "tests/baselines")   # doctest: +SKIP
>>> result.status                                             # doctest: +SKIP
0
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from palletrone_logs import clikit
from palletrone_logs.discover import find_logs
from palletrone_logs.outputs import check_output
from replay.params import load_params

from .baseline import FlightOutcome, check_flight
from .figures import RegressUsageError
from .junit import write_junit

DEFAULT_BASELINES = Path("baselines")
STATUSES = ("hold", "moved", "no-baseline", "error", "created", "updated")


def find_flights(paths: Sequence[str | Path], baselines: Path) -> list[Path]:
    """The flights under ``paths`` (:func:`palletrone_logs.discover.find_logs`, as ``palletrone-ident batch`` finds
    them), the baselines directory excluded; two with the same file name are refused (their baselines would
    collide)."""
    flights = find_logs(paths, exclude=[baselines] if baselines.exists() else [])
    seen: dict[str, Path] = {}
    for f in flights:
        if f.name in seen:
            raise RegressUsageError(f"{seen[f.name]} and {f}: two flights named {f.name!r}; baselines are keyed by "
                                    f"file name, so regress them in separate runs with separate --baselines")
        seen[f.name] = f
    if not flights:
        raise RegressUsageError(f"no flight logs under {', '.join(map(str, paths))}")
    return flights


def settings_text(profile: str, overrides: Sequence[str], topics: str | None) -> str:
    """The settings line a baseline records (the topic map by file name: baselines do not depend on paths)."""
    return f"profile={profile}; set={','.join(overrides) or '-'}; topics={Path(topics).name if topics else '-'}"


@dataclass
class RegressResult:
    """The outcome of :func:`run_regress`: one :class:`FlightOutcome` per flight, in order, and the exit status
    (0 every figure holds, 1 one moved, 2 a flight unusable or without a baseline; with ``update``: 2 only when a
    flight could not be used)."""

    outcomes: list[FlightOutcome]
    status: int
    update: bool = False

    def counts(self) -> dict[str, int]:
        return {s: sum(o.status == s for o in self.outcomes) for s in STATUSES}

    def line(self, junit: str | Path | None = None) -> str:
        """``8 flight(s): 8 hold [3.1 s]``: the summary line."""
        summary = ", ".join(f"{v} {k}" for k, v in self.counts().items() if v)
        total = sum(o.seconds for o in self.outcomes)
        return f"{len(self.outcomes)} flight(s): {summary} [{total:.1f} s]" + (f"; wrote {junit}" if junit else "")


def run_regress(paths: Sequence[str | Path], baselines: str | Path = DEFAULT_BASELINES, *, update: bool = False,
                junit: str | Path | None = None, topics: str | None = None, profile: str = "paper",
                overrides: Sequence[str] = (),
                on_outcome: Callable[[FlightOutcome], None] | None = None) -> RegressResult:
    """Regress every flight under ``paths`` against ``baselines/<file name>.json`` (with ``update``: rewrite them,
    atomically, one file per flight), with ``profile`` and ``overrides`` (``KEY=VALUE``) and the topic map ``topics``;
    ``junit``: also write a JUnit XML report (atomically). ``on_outcome(outcome)`` is called as each flight is done.
    A bad flight or baseline is an outcome (``error`` / ``no-baseline``), never raised; unusable usage (no flights,
    bad parameters, no baselines directory, a report that cannot be written) raises a :class:`PalletroneError`."""
    base_dir = Path(baselines)
    overrides = list(overrides)
    params = load_params(profile, overrides)
    flights = find_flights(paths, base_dir)
    # the report is never a directory (it would be refused only after every flight ran), a flight or a baseline
    inputs = [*flights, *(base_dir.glob("*.json") if base_dir.is_dir() else []), topics, profile]
    if junit:
        check_output(junit, inputs=inputs)
    if update:
        base_dir.mkdir(parents=True, exist_ok=True)
    elif not base_dir.is_dir():
        raise RegressUsageError(f"{base_dir}: no such baselines directory (create the baselines with --update)")
    settings = settings_text(profile, overrides, topics)
    outcomes = []
    for f in flights:
        o = check_flight(f, base_dir, params, settings, topics=topics, update=update)
        outcomes.append(o)
        if on_outcome is not None:
            on_outcome(o)
    if junit:
        write_junit(Path(junit), outcomes, inputs=inputs)
    if update:
        status = clikit.EXIT_INPUT if any(o.status == "error" for o in outcomes) else clikit.EXIT_OK
    else:
        status = max(o.exit_code for o in outcomes)
    return RegressResult(outcomes, status, update)
