"""A flight against its baseline: the stored figures (``DIR/<file name>.json``: value, unit, tolerance per figure),
read and written (:func:`read_baseline`, :func:`baseline_json`, atomically), compared figure by figure
(:func:`compare_figures`), and the whole check of one flight (:func:`check_flight` -> :class:`FlightOutcome`)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from palletrone_logs import PalletroneError, clikit, load
from palletrone_logs.atomic import atomic_path
from replay.params import Params

from ..batch.settings import content_hash as file_hash
from .figures import FORMAT, PROG, Figure, FlightFigures, RegressUsageError, Value, flight_figures


@dataclass
class Change:
    """One figure against its baseline. ``status``: ``held``, ``moved``, ``disappeared`` (in the baseline, not
    computed now), ``new`` (computed now, not in the baseline: does not fail)."""

    name: str
    status: str
    base: Figure | None
    now: Figure | None

    @property
    def fails(self) -> bool:
        return self.status in ("moved", "disappeared")


def _holds(base: Figure, now: Value) -> bool:
    b = base.value
    if b is None or now is None:
        return b is None and now is None
    if isinstance(b, bool | str) or isinstance(now, bool | str):
        return type(b) is type(now) and b == now
    if base.rel == 0 and base.abs == 0:
        return b == now
    return abs(float(now) - float(b)) <= base.abs + base.rel * abs(float(b)) + 1e-12 * abs(float(b))


def compare_figures(baseline: dict[str, Figure], now: dict[str, Figure]) -> list[Change]:
    """Every figure of ``baseline`` and ``now``, in the baseline's order (new ones last)."""
    out = []
    for name, b in baseline.items():
        n = now.get(name)
        if n is None:
            out.append(Change(name, "disappeared", b, None))
        else:
            out.append(Change(name, "held" if _holds(b, n.value) else "moved", b, n))
    out += [Change(name, "new", None, f) for name, f in now.items() if name not in baseline]
    return out



@dataclass
class FlightOutcome:
    """The regression of one flight. ``status``: ``hold``, ``moved``, ``no-baseline``, ``error`` (unusable: could
    not be loaded), ``created`` / ``updated`` (with ``--update``)."""

    path: Path
    status: str
    seconds: float = 0.0
    content_hash: str | None = None
    changes: list[Change] = field(default_factory=list)
    unavailable: dict[str, str] = field(default_factory=dict)
    onboard: str = ""
    error: str = ""
    notes: list[str] = field(default_factory=list)
    baseline_path: Path | None = None
    figures: FlightFigures | None = None

    @property
    def failed(self) -> list[Change]:
        return [c for c in self.changes if c.fails]

    @property
    def exit_code(self) -> int:
        if self.status in ("error", "no-baseline"):
            return clikit.EXIT_INPUT
        return clikit.EXIT_FAIL if self.status == "moved" else clikit.EXIT_OK

    def text(self) -> str:
        """The table of this flight: what moved and by how much, then the rest compactly."""
        from .text import format_outcome

        return format_outcome(self)


def baseline_path(baselines: Path, flight: Path) -> Path:
    return baselines / f"{flight.name}.json"


def read_baseline(path: Path) -> dict[str, Any]:
    """The baseline JSON (``figures`` parsed into :class:`Figure`)."""
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise RegressUsageError(f"{path}: cannot read the baseline ({err.strerror or err})") from err
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RegressUsageError(f"{path}: not a valid baseline JSON ({err})") from err
    if not isinstance(obj, dict) or obj.get("format") != FORMAT or not isinstance(obj.get("figures"), dict):
        raise RegressUsageError(f"{path}: not a baseline of {PROG} (format {FORMAT}, with 'figures')")
    try:
        obj["figures"] = {str(k): Figure.from_json(str(k), v) for k, v in obj["figures"].items()}
    except RegressUsageError as err:
        raise RegressUsageError(f"{path}: {err}") from err
    return obj


def baseline_json(flight: Path, content_hash: str, settings: str, ff: FlightFigures,
                  previous: dict[str, Figure] | None = None) -> dict[str, Any]:
    """The baseline object of a flight; tolerances edited in ``previous`` are kept (same unit)."""
    figs = {}
    for name, f in ff.figures.items():
        old = (previous or {}).get(name)
        if old is not None and old.unit == f.unit:
            f = Figure(f.value, f.unit, old.rel, old.abs)
        figs[name] = f.to_json()
    return {"format": FORMAT, "tool": PROG, "file": flight.name, "content_hash": content_hash, "settings": settings,
            "unavailable": ff.unavailable, "onboard": ff.onboard, "figures": figs}


def dumps_baseline(obj: dict[str, Any]) -> str:
    """The baseline as JSON text, one line per figure (readable diffs, easy tolerance edits)."""
    head = {k: v for k, v in obj.items() if k != "figures"}
    text = json.dumps(head, indent=1, ensure_ascii=False)[:-2]
    figs = ",\n".join(f"  {json.dumps(k, ensure_ascii=False)}: {json.dumps(v, ensure_ascii=False)}"
                       for k, v in obj["figures"].items())
    return f"{text},\n \"figures\": {{\n{figs}\n }}\n}}\n"


def _write_json(path: Path, obj: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(dumps_baseline(obj), encoding="utf-8")


def check_flight(path: Path, baselines: Path, params: Params, settings: str, *, topics: str | None = None,
                 update: bool = False) -> FlightOutcome:
    """Regress one flight against ``baselines/<name>.json`` (or, with ``update``, rewrite that baseline). Never
    raises for a bad flight or baseline: the outcome says so (``error`` / ``no-baseline``)."""
    t0 = time.perf_counter()
    bpath = baseline_path(baselines, path)
    out = FlightOutcome(path, "error", baseline_path=bpath)
    try:
        out.content_hash = file_hash(path)
        log = load(path, topics)
    except (PalletroneError, OSError) as err:
        text = str(err)
        out.error = text if str(path) in text else f"{path}: {text}"
        out.seconds = time.perf_counter() - t0
        return out
    base: dict[str, Any] | None = None
    try:
        if bpath.exists():
            base = read_baseline(bpath)
    except RegressUsageError as err:
        if not update:
            out.error = str(err)
            out.seconds = time.perf_counter() - t0
            return out
    if base is None and not update:
        out.status = "no-baseline"
        out.error = f"{path}: no baseline {bpath} (create it with {PROG} --update)"
        out.seconds = time.perf_counter() - t0
        return out
    ff = flight_figures(log, params, path)
    out.figures, out.unavailable, out.onboard = ff, ff.unavailable, ff.onboard
    if base is not None:
        out.changes = compare_figures(base["figures"], ff.figures)
        if base.get("content_hash") != out.content_hash:
            h = Figure.of(base.get("content_hash"), "label")
            out.changes.insert(0, Change("log.content_hash", "moved", h, Figure.of(out.content_hash, "label")))
            out.notes.append("the flight's bytes differ from the ones the baseline was made from")
        if base.get("settings") != settings:
            out.notes.append(f"settings differ from the baseline's ({base.get('settings')}): now {settings}")
    else:
        out.changes = [Change(n, "new", None, f) for n, f in ff.figures.items()]
    if update:
        _write_json(bpath, baseline_json(path, out.content_hash, settings, ff, base["figures"] if base else None))
        out.status = "updated" if base is not None else "created"
    else:
        out.status = "moved" if out.failed else "hold"
    out.seconds = time.perf_counter() - t0
    return out

