"""Several flights in one review: side by side, time-aligned, and what differs between them (issue 19).

    palletrone-review A.ulg B.mcap flights/ -o compare.rrd --align push

One recording; each flight under its own entity root ``flights/<name>/`` with the whole single-flight tree of
:mod:`dashboards.entities` beneath it, so the same signal of every flight can be plotted on one axis. Names come from
the file stems (:func:`flight_names`: entity-path safe, unique). Beside the single-flight tree, each flight has::

    flights/<name>/overlay/human_force     Scalars: |F_h| N, the best post-flight estimate (else the DOB, Eq. 8)
    flights/<name>/overlay/position_error  Scalars: |p - p_ref| m, world NED (the replayed admittance reference when
                                             the log has none)
    flights/<name>/overlay/roll  …/pitch   Scalars: deg, from the pose
    flights/<name>/overlay/mass            Scalars: the identified mass per segment (a step), kg
    flights/<name>/overlay/thrust          Scalars: total thrust, N (the rotors' sum; else |wrench_cmd force|)

each one line in the flight's one colour (:func:`flight_colors`) named by the flight: the **Flights** blueprint
(:func:`dashboards.blueprints.flights_blueprint`) overlays them, one plot per quantity; the overlay is logged at
most :data:`OVERLAY_RATE_HZ` (the single-flight tree keeps every sample). ``diff`` is a TextDocument: the figures
of every flight and the parameters that differ (:func:`flights_diff`, ``--json`` prints it).

``flight_time`` zero per flight (``--align``, :func:`parse_align`, :func:`flight_zero`):

* ``start`` — the flight's first sample (of any stream; the single review's zero);
* ``takeoff`` — the first time the vehicle leaves the ground (:func:`takeoff_ns`): the pose's height is taken at
  its first sample as the ground's; the vehicle is off the ground once it is :data:`TAKEOFF_RISE_M` above it with
  the total thrust at least :data:`TAKEOFF_THRUST_FRACTION` of the nominal weight (``nominal.mass · g``); takeoff is
  the last pose sample before that still within :data:`TAKEOFF_GROUND_M` of the ground. A log whose thrust already
  carries that much of the weight at its first sample starts in the air: it has no takeoff;
* ``push`` — the first human push: the first contact of the flight's event timeline (:mod:`ident.events`);
* ``cargo`` — the first cargo event (load or unload) of that timeline;
* ``offset:NAME=SECONDS[,NAME=SECONDS…]`` — the flight's start plus SECONDS (a flight not named: its start).

A flight without the event asked for gets a warning naming it and why, and its start is used. ``log_time`` is always
the log's own clock.
"""


from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from palletrone_logs import FlightLog, OutputError
from palletrone_logs.atomic import atomic_path
from palletrone_logs.quality import rate_hz
from palletrone_logs.ulog_meta import ulog_metadata
from replay.params import Params

from .data import ReviewData
from .entities import FLIGHTS_ROOT as ROOT
from .entities import OVERLAYS as OVERLAYS  # the overlays' vocabulary lives in entities (re-exported here)
from .entities import Clock, Paths, euler_deg
from .errors import FlightNameError
from .flights_align import (
    ALIGN_MODES,
    TAKEOFF_GROUND_M,
    TAKEOFF_RISE_M,
    TAKEOFF_THRUST_FRACTION,
    Align,
    flight_colors,
    flight_names,
    flight_zero,
    parse_align,
    safe_name,
    takeoff_ns,
    total_thrust,
)
from .flights_diff import (
    FlightFigures,
    diff_lines,
    diff_markdown,
    diff_text,
    differing,
    flight_figures,
    flights_diff,
    param_leaves,
)
from .record import log_review, scalars
from .review import APPLICATION_ID, recording_stream
from .summary import summary_markdown

__all__ = [  # the names and clocks (flights_align) and the diff (flights_diff) are importable from here as before
    "ALIGN_MODES", "OVERLAYS", "OVERLAY_RATE_HZ", "ROOT", "TAKEOFF_GROUND_M", "TAKEOFF_RISE_M",
    "TAKEOFF_THRUST_FRACTION", "Align", "FlightFigures", "FlightSource", "FlightsResult", "diff_lines",
    "diff_markdown", "diff_text", "differing", "flight_colors", "flight_figures", "flight_names", "flight_zero",
    "flights_diff", "log_overlay", "overlay_series", "param_leaves", "params_for", "parse_align", "safe_name",
    "takeoff_ns", "total_thrust", "write_flights",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

OVERLAY_RATE_HZ = 100.0
"""Hz: the overlay entities are thinned to at most this (every k-th sample): plots of ten flights side by side, not
every sample of each."""


# -- the overlay -------------------------------------------------------------------------------------------------


def _thin(t: IntArray, v: FloatArray, rate: float | None) -> tuple[IntArray, FloatArray]:
    k = max(1, int(np.floor((rate or 0.0) / OVERLAY_RATE_HZ)))
    return t[::k], v[::k]


def overlay_series(data: ReviewData) -> dict[str, tuple[IntArray, FloatArray]]:
    """The overlay quantities (:data:`OVERLAYS`) of one flight: key -> (stamps ns, values (N,)), thinned to
    :data:`OVERLAY_RATE_HZ`; a quantity the flight lacks is left out."""
    out: dict[str, tuple[IntArray, FloatArray]] = {}
    log = data.log

    def put(key: str, t: IntArray, v: FloatArray) -> None:
        t = np.asarray(t, dtype=np.int64)
        if len(t):
            out[key] = _thin(t, np.asarray(v, dtype=float), rate_hz(t))

    ests = data.estimators
    if ests is not None:
        human = ests.best.human if ests.best is not None else ests.series.get("dob")
        if human is not None:
            put("human_force", human.t_ns, np.linalg.norm(human.values[:, :3], axis=1))
    pose = log.get("pose")
    if pose is not None and len(pose) and pose.has("x", "y", "z"):
        t = np.asarray(pose.t_ns, dtype=np.int64)
        ref = _reference(data)
        if ref is not None:
            rt, rp = ref
            base = int(rt[0])
            p_ref = np.column_stack([np.interp((t - base).astype(float), (rt - base).astype(float), rp[:, i])
                                     for i in range(3)])
            err = np.linalg.norm(pose.columns("x", "y", "z") - p_ref, axis=1)
            err[(t < rt[0]) | (t > rt[-1])] = np.nan
            put("position_error", t, err)
        if pose.has("qw", "qx", "qy", "qz"):
            e = euler_deg(pose.columns("qw", "qx", "qy", "qz"))
            put("roll", t, e[:, 0])
            put("pitch", t, e[:, 1])
    if data.ident is not None:
        segs = data.ident.report.get("mass_segments", [])
        t0 = int(data.ident.rls_t_ns[0]) if len(data.ident.rls_t_ns) else data.t0_ns
        ts: list[int] = []
        vs: list[float] = []
        for s in segs:
            m = s.get("mass_kg")
            val = math.nan if m is None else float(m)
            ts += [t0 + round(float(s["t_start_s"]) * 1e9), t0 + round(float(s["t_end_s"]) * 1e9)]
            vs += [val, val]
        if ts:
            out["mass"] = (np.asarray(ts, dtype=np.int64), np.asarray(vs, dtype=float))
    thrust = total_thrust(data)
    if thrust is not None:
        put("thrust", *thrust)
    return out


def _reference(data: ReviewData) -> tuple[IntArray, FloatArray] | None:
    ref = data.log.get("reference")
    if ref is not None and len(ref) and ref.has("x", "y", "z"):
        return np.asarray(ref.t_ns, dtype=np.int64), ref.columns("x", "y", "z")
    if data.estimate is not None and len(data.estimate.table):
        tab = data.estimate.table
        return tab["t_ns"].to_numpy(dtype=np.int64), tab[["ref_x", "ref_y", "ref_z"]].to_numpy(dtype=float)
    return None


def log_overlay(rec: rr.RecordingStream, clock: Clock, name: str, color: tuple[int, int, int],
                data: ReviewData) -> dict[str, int]:
    """``flights/<name>/overlay/<key>``: each quantity one line, in the flight's colour, named by the flight."""
    paths = Paths(f"/{ROOT}/{name}")
    counts: dict[str, int] = {}
    for key, (t, v) in overlay_series(data).items():
        path = paths("overlay", key)
        counts[path] = scalars(rec, clock, path, t, v, [name], [color])
        if key == "mass":  # a step: the end of a segment and the start of the next are 1 ms apart, not averaged
            rec.log(path, rr.SeriesLines(aggregation_policy="off", interpolation_mode="stepafter"), static=True)
    return counts


# -- writing the recording -------------------------------------------------------------------------------------------

FlightSource = ReviewData | Callable[[FlightLog], ReviewData]


@dataclass
class FlightsResult:
    """``diff``: the diff document (JSON-able); ``summary``: its text; ``counts``: samples per time-series entity;
    ``warnings``: the alignment's; ``out``: the ``.rrd`` written."""

    diff: dict[str, Any]
    summary: str
    counts: dict[str, int]
    warnings: list[str]
    out: Path | None = None


def write_flights(flights: Sequence[tuple[str, FlightLog, FlightSource]], out: str | Path, *, align: Align = Align(),  # noqa: B008 (frozen)
                  active: str = "Flights", connect: str | None = None, recording_id: str | None = None,
                  inputs: Iterable[str | Path | None] = (), warn: Callable[[str], None] | None = None,
                  progress: Any = None) -> FlightsResult:
    """Write the multi-flight review of ``flights`` ((name, its loaded log, its review data or a function computing
    it from the log) each, names from :func:`flight_names`) to ``out`` (atomically, as
    :func:`dashboards.review.write_review`): each flight's single review under ``flights/<name>/`` aligned by
    ``align``, the overlay, the ``diff`` document and the Flights blueprint (``active``: ``Flights``, ``Diff`` or a
    single-flight layout, shown for the first flight). A flight's review data is computed (when given as a function)
    only when its turn comes, and let go once it is logged. ``warn``: called with each alignment warning (default:
    printed on stderr).

    The blueprint is the recording's default, given to the sink before any data (as the single review's): sent
    after the data instead, the web viewer showed an empty recording for a multi-flight review here (rerun 0.41);
    what the per-flight tabs show depends on each log's streams and metadata, hence the logs loaded first."""
    from .blueprints import flights_blueprint

    names = [n for n, _, _ in flights]
    if len(set(names)) != len(names):
        raise FlightNameError(f"flight names must be unique: {', '.join(names)}")
    align.check_names(names)
    say = warn or (lambda text: print(f"palletrone-review: warning: {text}", file=sys.stderr))
    target = Path(out)
    cols = flight_colors(len(flights))
    figures: list[FlightFigures] = []
    warnings: list[str] = []
    counts: dict[str, int] = {}
    replayed = {n: "reference" not in log for n, log, _ in flights}
    has_params = {n: ulog_metadata(log.metadata) is not None for n, log, _ in flights}
    bp = flights_blueprint(names, cols, active=active, replayed_reference=replayed, parameters=has_params)
    with atomic_path(target, inputs=inputs) as tmp:
        rec = recording_stream(recording_id, APPLICATION_ID)
        sinks: list[Any] = [rr.FileSink(str(tmp))]
        if connect:
            sinks.append(rr.GrpcSink(connect))
        try:
            rec.set_sinks(*sinks, default_blueprint=bp)  # the one blueprint store: never also send_blueprint
            try:
                rec.send_recording_name("flights: " + ", ".join(names))
                for (name, log, source), color in zip(flights, cols, strict=True):
                    data = source(log) if callable(source) else source
                    del log
                    zero, problem = flight_zero(data, align, name)
                    if problem:
                        say(problem)
                        warnings.append(problem)
                    root = f"/{ROOT}/{name}"
                    counts.update(log_review(rec, data, root=root, summary=partial(summary_markdown, data),
                                             progress=progress, flight_zero_ns=zero))
                    clock = Clock(zero)
                    counts.update(log_overlay(rec, clock, name, color, data))
                    figures.append(flight_figures(name, color, data, zero, align, problem))
                    del data
                diff = flights_diff(figures)
                rec.log("/diff", rr.TextDocument(diff_markdown(diff), media_type="text/markdown"), static=True)
            finally:
                rec.flush(timeout_sec=60.0 if connect else 1e38)
                rec.disconnect()
        except RuntimeError as err:  # Rerun's file sink failed (a full disk): no partial .rrd
            if not any(k in str(err) for k in ("File-writer", "Failed to write", "os error")):
                raise
            raise OutputError(target, f"cannot write the recording: Rerun's file writer stopped ({err})") from err
    return FlightsResult(diff, diff_text(diff), counts, warnings, target)


def params_for(names: Sequence[str], base: Params, overrides: Sequence[str],
               profiles: Sequence[str] = ()) -> dict[str, Params]:
    """Each flight's parameters: ``profiles`` (``NAME=PROFILE``: that flight's profile instead of ``base``'s), then
    the ``--set`` overrides, ``KEY=VALUE`` for every flight, ``NAME:KEY=VALUE`` for flight NAME only."""
    from replay.params import apply_overrides, load_profile

    chosen: dict[str, str] = {}
    for item in profiles:
        name, eq, prof = item.partition("=")
        if not eq or not name.strip() or not prof.strip():
            raise FlightNameError(f"--flight-profile {item!r} is not NAME=PROFILE")
        chosen[name.strip()] = prof.strip()
    per: dict[str, list[str]] = {n: [] for n in names}
    for item in overrides:
        key = item.partition("=")[0]
        if ":" in key:
            name, _, rest = item.partition(":")
            if name.strip() not in per:
                raise FlightNameError(f"--set {item!r}: no flight named {name.strip()!r}; the flights are "
                                      f"{', '.join(names)}")
            per[name.strip()].append(rest)
        else:
            for n in names:
                per[n].append(item)
    unknown = [n for n in chosen if n not in per]
    if unknown:
        raise FlightNameError(f"--flight-profile: no flight named {', '.join(map(repr, unknown))}; the flights are "
                              f"{', '.join(names)}")
    return {n: apply_overrides(load_profile(chosen[n]) if n in chosen else base, per[n]) for n in names}
