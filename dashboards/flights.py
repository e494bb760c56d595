"""Several flights in one review: side by side, time-aligned, and what differs between them (issue 19).

    palletrone-review A.ulg B.mcap flights/ -o compare.rrd --align push

One recording; each flight under its own entity root ``flights/<name>/`` with the whole single-flight tree of
:mod:`dashboards.record` beneath it, so the same signal of every flight can be plotted on one axis. Names come from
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
import re
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from palletrone_logs import FlightLog, OutputError
from palletrone_logs.quality import rate_hz
from palletrone_logs.ulog import ulog_metadata
from palletrone_logs.writers import atomic_path
from replay.params import Params

from .data import ReviewData, comparison_rows
from .errors import AlignError, FlightNameError
from .record import Clock, Paths, euler_deg, log_review, scalars
from .review import APPLICATION_ID, recording_stream
from .summary import summary_markdown

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ROOT = "flights"
ALIGN_MODES = ("start", "takeoff", "push", "cargo", "offset")
OVERLAY_RATE_HZ = 100.0
"""Hz: the overlay entities are thinned to at most this (every k-th sample): plots of ten flights side by side, not
every sample of each."""
TAKEOFF_THRUST_FRACTION = 0.8
TAKEOFF_RISE_M = 0.05
TAKEOFF_GROUND_M = 0.01
FLIGHT_COLORS: tuple[tuple[int, int, int], ...] = (
    (255, 99, 71), (30, 144, 255), (50, 205, 50), (255, 215, 0), (218, 112, 214), (0, 206, 209), (255, 140, 0),
    (173, 255, 47), (255, 105, 180), (135, 206, 250))
"""One colour per flight, in the order given (bright: the viewer's background is dark); more flights reuse them."""
OVERLAYS: tuple[tuple[str, str], ...] = (
    ("human_force", "Human force |F_h| (N): best post-flight estimate"),
    ("position_error", "Position error |p - p_ref| (m)"),
    ("roll", "Roll (deg)"),
    ("pitch", "Pitch (deg)"),
    ("mass", "Identified mass per segment (kg)"),
    ("thrust", "Total thrust (N)"),
)
"""The overlay entities (``flights/<name>/overlay/<key>``) and the title of their plot in the Flights blueprint."""


# -- names and alignment ---------------------------------------------------------------------------------------------


def safe_name(text: str) -> str:
    """``text`` as one entity-path part: letters, digits, ``_`` and ``-`` (anything else ``_``)."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")
    return name or "flight"


def flight_names(paths: Sequence[str | Path]) -> list[str]:
    """One name per path, from its stem (a directory: its name), entity-path safe (:func:`safe_name`) and unique:
    a name seen already gets ``-2``, ``-3`` … in the order given."""
    out: list[str] = []
    seen: set[str] = set()
    for p in paths:
        q = Path(p)
        base = safe_name(q.name if q.is_dir() else q.stem)
        name, k = base, 2
        while name in seen:
            name, k = f"{base}-{k}", k + 1
        seen.add(name)
        out.append(name)
    return out


def flight_colors(n: int) -> list[tuple[int, int, int]]:
    return [FLIGHT_COLORS[i % len(FLIGHT_COLORS)] for i in range(n)]


@dataclass(frozen=True)
class Align:
    """``--align``: ``mode`` one of :data:`ALIGN_MODES`; ``offsets`` s per flight name (``offset`` only)."""

    mode: str = "start"
    offsets: dict[str, float] = field(default_factory=dict)

    def check_names(self, names: Sequence[str]) -> None:
        unknown = [n for n in self.offsets if n not in names]
        if unknown:
            raise FlightNameError(f"--align offset: no flight named {', '.join(map(repr, unknown))}; the flights "
                                  f"are {', '.join(names)}")


def parse_align(text: str) -> Align:
    """``start``, ``takeoff``, ``push``, ``cargo`` or ``offset:NAME=SECONDS[,NAME=SECONDS…]``."""
    t = text.strip()
    mode, sep, rest = t.partition(":")
    mode = mode.strip().lower()
    if mode in ("start", "takeoff", "push", "cargo") and not sep:
        return Align(mode)
    if mode != "offset":
        raise AlignError(f"--align {text!r}: expected start, takeoff, push, cargo or offset:NAME=SECONDS[,...]")
    offsets: dict[str, float] = {}
    for item in rest.split(","):
        name, eq, value = item.partition("=")
        name = name.strip()
        try:
            seconds = float(value)
        except ValueError:
            seconds = math.nan
        if not eq or not name or not math.isfinite(seconds):
            raise AlignError(f"--align {text!r}: {item.strip()!r} is not NAME=SECONDS (e.g. offset:flight2=12.5)")
        if name in offsets:
            raise AlignError(f"--align {text!r}: flight {name!r} is given twice")
        offsets[name] = seconds
    return Align("offset", offsets)


def total_thrust(data: ReviewData) -> tuple[IntArray, FloatArray] | None:
    """Stamps (ns) and total thrust (N): the sum of the rotors' measured thrusts, else the norm of the commanded
    force (``wrench_cmd``); ``None`` without either."""
    log = data.log
    act = log.get("actuators")
    if act is not None and len(act) and act.has("thrust_1", "thrust_2", "thrust_3", "thrust_4"):
        thrust = act.columns("thrust_1", "thrust_2", "thrust_3", "thrust_4").sum(axis=1)
        return np.asarray(act.t_ns, dtype=np.int64), np.asarray(thrust, dtype=float)
    w = log.get("wrench_cmd")
    if w is not None and len(w) and w.has("fx", "fy", "fz"):
        return np.asarray(w.t_ns, dtype=np.int64), np.asarray(np.linalg.norm(w.columns("fx", "fy", "fz"), axis=1))
    return None


def takeoff_ns(data: ReviewData) -> tuple[int | None, str]:
    """The first time the vehicle leaves the ground (the rule in the module docstring), on the log's clock, or
    ``None`` and why not."""
    log = data.log
    pose = log.get("pose")
    if pose is None or not len(pose) or not pose.has("z"):
        return None, "the log has no pose (takeoff is found from the height and the thrust)"
    thrust = total_thrust(data)
    if thrust is None:
        return None, "the log has no thrust (actuators thrust_* or wrench_cmd)"
    t_th, th = thrust
    weight = data.params.nominal.mass * data.params.vehicle.gravity
    if th[0] >= TAKEOFF_THRUST_FRACTION * weight:
        return None, (f"it starts in the air (thrust {th[0]:.1f} N at its first sample, >= "
                      f"{TAKEOFF_THRUST_FRACTION:.0%} of the nominal weight {weight:.1f} N): no takeoff in the log")
    t = np.asarray(pose.t_ns, dtype=np.int64)
    height = -(np.asarray(pose["z"], dtype=float) - float(pose["z"][0]))  # NED: up is -z; the ground at the start
    carried = np.interp((t - t_th[0]).astype(float), (t_th - t_th[0]).astype(float), th) >= (
        TAKEOFF_THRUST_FRACTION * weight)
    up = np.flatnonzero((height >= TAKEOFF_RISE_M) & carried)
    if not up.size:
        return None, (f"it never rises {TAKEOFF_RISE_M * 100:.0f} cm above its starting height with the thrust "
                      f"carrying {TAKEOFF_THRUST_FRACTION:.0%} of the nominal weight")
    on_ground = np.flatnonzero(height[: up[0]] <= TAKEOFF_GROUND_M)
    k = int(on_ground[-1]) if on_ground.size else int(up[0])
    return int(t[k]), ""


def flight_zero(data: ReviewData, align: Align, name: str) -> tuple[int, str | None]:
    """``flight_time`` zero of flight ``name`` on its log's clock (ns) and, when the event asked for is not in it,
    the warning (its start is then used)."""
    start = data.log.t_start_ns or 0
    if align.mode == "start":
        return start, None
    if align.mode == "offset":
        return start + round(align.offsets.get(name, 0.0) * 1e9), None
    if align.mode == "takeoff":
        t, why = takeoff_ns(data)
    else:
        ev = data.events
        if ev is None:
            t, why = None, "it has no event timeline (" + ("; ".join(data.missing) or "not analysed") + ")"
        else:
            key, what = ("contacts", "human push") if align.mode == "push" else ("cargo_events", "cargo event")
            items = ev.get(key) or []
            if items:
                first = min(float(e["t_start_s"] if align.mode == "push" else e["t_s"]) for e in items)
                t, why = data.t0_ns + round(first * 1e9), ""
            else:
                t, why = None, f"its event timeline has no {what}"
    if t is None:
        return start, f"flight {name}: no {align.mode} to align on: {why}; its start is used"
    return t, None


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


# -- the diff --------------------------------------------------------------------------------------------------------


def param_leaves(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Every parameter of ``obj`` (a :class:`~replay.params.Params`) as dotted key -> value (tuples as lists); the
    profile's name as ``profile``, its description left out."""
    out: dict[str, Any] = {}
    for f in fields(obj):
        if not prefix and f.name == "description":
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(obj, f.name)
        if is_dataclass(value) and not isinstance(value, type):
            out.update(param_leaves(value, key))
        else:
            out[key] = list(value) if isinstance(value, tuple) else value
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return bool(a == b)


def differing(values: dict[str, dict[str, Any]], flights: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Of ``values`` (key -> flight -> value; a flight missing from a key's mapping: it lacks the key), only the
    keys whose value is not the same for every flight of ``flights``."""
    out: dict[str, dict[str, Any]] = {}
    for key in sorted(values):
        per = values[key]
        vals = [per.get(f, _MISSING) for f in flights]
        if not all(_same(vals[0], v) for v in vals[1:]):  # a flight lacking the key differs from one having it
            out[key] = {f: per.get(f) for f in flights}
    return out


_MISSING = object()


@dataclass
class FlightFigures:
    """What the diff says about one flight (built while it is logged; its :class:`ReviewData` is let go after)."""

    name: str
    color: tuple[int, int, int]
    figures: dict[str, Any]
    parameters: dict[str, Any]  # the analysis's (profile + --set), dotted keys
    log_parameters: dict[str, Any] | None  # the log's own (PX4 ULog), None when its format stores none
    streams: dict[str, float | None]  # stream -> rate Hz


def flight_figures(name: str, color: tuple[int, int, int], data: ReviewData, zero_ns: int,
                   align: Align, align_warning: str | None) -> FlightFigures:
    log = data.log
    t0, t1 = log.t_start_ns, log.t_end_ns
    streams = {n: rate_hz(np.asarray(s.t_ns)) for n, s in log.items()}
    fig: dict[str, Any] = {
        "name": name, "color": "#{:02x}{:02x}{:02x}".format(*color), "file": log.metadata.source_file,
        "format": log.metadata.format, "duration_s": (t1 - t0) * 1e-9 if t0 is not None and t1 is not None else 0.0,
        "start_ns": t0, "align": {"mode": align.mode, "zero_s": (zero_ns - (t0 or 0)) * 1e-9,
                                  "warning": align_warning},
        "streams": {n: {"samples": len(s), "rate_hz": streams[n]} for n, s in log.items()},
    }
    rep = data.ident.report if data.ident is not None else {}
    fig["mass_segments"] = [{k: s.get(k) for k in ("t_start_s", "t_end_s", "mass_kg", "mass_std_kg")}
                            for s in rep.get("mass_segments", [])]
    fig["com_offset_by_segment"] = rep.get("com_offset_by_segment", [])
    fig["J_diag_by_segment"] = [[j if ok else None for j, ok in zip(i["J_diag"], i["identifiable"], strict=True)]
                                for i in rep.get("inertia_by_segment", [])]
    fig["handle_arm_m"] = rep.get("handle_arm_m")
    adm = (rep.get("rendered_admittance") or {}).get("channels", {})
    fig["rendered_admittance"] = {ch: {k: a.get(k) for k in ("M", "D", "designed_M", "designed_D", "identifiable")}
                                  for ch, a in adm.items()}
    fid = (rep.get("frf") or {}).get("fidelity") or {}
    fig["phri_fidelity"] = ({k: fid.get(k) for k in ("band_hz", "mag_dev_db_rms", "phase_dev_deg_rms")}
                            if fid.get("points") else None)
    ests = data.estimators
    rows = comparison_rows(ests) if ests is not None else []
    fig["estimator_rmse"] = {r["name"]: r["rmse"] for r in rows if r["against"] == "truth"}
    warns = list(data.quality_warnings)
    warns += [f"identification: {w}" for w in rep.get("warnings", [])]
    if data.estimate is not None:
        warns += [f"replay: {w}" for w in data.estimate.warnings]
    fig["warnings"] = warns
    fig["not_shown"] = list(data.missing)
    um = ulog_metadata(log.metadata)
    return FlightFigures(name, color, fig, param_leaves(data.params),
                         dict(um.parameters) if um is not None else None, streams)


def flights_diff(flights: Sequence[FlightFigures]) -> dict[str, Any]:
    """The diff document: ``flights`` (each flight's figures) and ``differences``: ``parameters`` (a list of
    ``{key, source, values: {flight: value}}``, only the keys that differ: ``source`` ``analysis`` for the profile
    and ``--set`` each flight was analysed with, ``log`` for the log's own parameters, compared among the flights
    whose format stores them — ``log_parameters_not_stored`` names the others), ``streams`` (a stream present in
    some flights only, or at rates more than 1 % apart: flight -> rate Hz, ``None`` where absent)."""
    names = [f.name for f in flights]
    analysis: dict[str, dict[str, Any]] = {}
    for f in flights:
        for k, v in f.parameters.items():
            analysis.setdefault(k, {})[f.name] = v
    stored = [f for f in flights if f.log_parameters is not None]
    own: dict[str, dict[str, Any]] = {}
    for f in stored:
        for k, v in (f.log_parameters or {}).items():
            own.setdefault(k, {})[f.name] = v
    params = [{"key": k, "source": "analysis", "values": v} for k, v in differing(analysis, names).items()]
    params += [{"key": k, "source": "log", "values": {n: v.get(n) for n in names}}
               for k, v in differing(own, [f.name for f in stored]).items()]
    streams: dict[str, dict[str, float | None]] = {}
    for s in dict.fromkeys(s for f in flights for s in f.streams):
        rates = {f.name: f.streams.get(s) for f in flights}
        fin = [r for r in rates.values() if r is not None]
        if not all(s in f.streams for f in flights) or (fin and max(fin) - min(fin) > 0.01 * max(fin)):
            streams[s] = rates
    return {"flights": [f.figures for f in flights],
            "differences": {"parameters": params, "streams": streams,
                            "log_parameters_not_stored": [f.name for f in flights if f.log_parameters is None]}}


def _v(x: Any, spec: str = ".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return format(x, spec) if math.isfinite(x) else "-"
    if isinstance(x, list):
        return "[" + ", ".join(_v(i, spec) for i in x) + "]"
    return str(x)


def _table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """A fixed-width text table (the same text in the terminal and, in a code block, in the diff document)."""
    body = [list(map(str, r)) for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(head)]
    line = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)).rstrip()]
    line.append("  ".join("-" * w for w in widths))
    line += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in body]
    return line


def diff_lines(diff: dict[str, Any]) -> list[str]:
    """The diff as text: one row per flight, then the parameters and streams that differ, then each flight's
    warnings."""
    flights = diff["flights"]
    names = [f["name"] for f in flights]
    lines = [f"{len(flights)} flights: " + ", ".join(f"{f['name']} ({f['color']})" for f in flights), ""]

    def masses(f: dict[str, Any]) -> str:
        return " / ".join(_v(s["mass_kg"], ".3f") for s in f["mass_segments"]) or "-"

    def best_rmse(f: dict[str, Any]) -> str:
        r = f["estimator_rmse"].get("best") or f["estimator_rmse"].get("dob")
        return "-" if not r else "/".join(_v(r.get(c), ".2f") for c in ("fx", "fy", "fz"))

    def fid(f: dict[str, Any]) -> str:
        x = f["phri_fidelity"]
        return "-" if not x else f"{_v(x['mag_dev_db_rms'], '.1f')} dB/{_v(x['phase_dev_deg_rms'], '.0f')} deg"

    def adm(f: dict[str, Any]) -> str:
        a = f["rendered_admittance"].get("x") or {}
        return "-" if not a.get("identifiable") else f"M {_v(a.get('M'), '.2f')} D {_v(a.get('D'), '.2f')}"

    rows = [[f["name"], f"{f['duration_s']:.2f}", f"{f['align']['zero_s']:.3f}", masses(f),
             _v(f["handle_arm_m"], ".3f"), adm(f), fid(f), best_rmse(f), str(len(f["warnings"]))] for f in flights]
    lines += _table(["flight", "length s", "zero s", "mass kg (segments)", "arm m", "admittance x", "pHRI fidelity",
                     "RMSE fx/fy/fz N", "warnings"], rows)
    for f in flights:
        js = "; ".join(f"seg {i}: {_v(j, '.3f')}" for i, j in enumerate(f["J_diag_by_segment"]))
        com = "; ".join(f"seg {i}: {_v(c, '.4f')}" for i, c in enumerate(f["com_offset_by_segment"]) if c)
        lines.append(f"  {f['name']}: diag(J) kg·m² {js or '-'}; CoM (x, y) m {com or '-'}")
    d = diff["differences"]
    lines.append("")
    if d["parameters"]:
        lines.append(f"parameters that differ ({len(d['parameters'])}):")
        lines += ["  " + r for r in _table(["parameter", "source", *names],
                                           [[p["key"], p["source"], *(_v(p["values"].get(n)) for n in names)]
                                            for p in d["parameters"]])]
    else:
        lines.append("parameters that differ: none")
    if d["log_parameters_not_stored"] and len(d["log_parameters_not_stored"]) < len(names):
        lines.append("  the log's own parameters: not stored by the format of "
                     + ", ".join(d["log_parameters_not_stored"]))
    if d["streams"]:
        lines.append("streams that differ (rate Hz, - absent):")
        lines += ["  " + r for r in _table(["stream", *names], [[s, *(_v(v.get(n), ".1f") for n in names)]
                                                                 for s, v in d["streams"].items()])]
    else:
        lines.append("streams that differ: none (every flight has the same streams at the same rates)")
    for f in flights:
        if f["align"]["warning"]:
            lines.append(f"warning: {f['align']['warning']}")
        lines += [f"warning: {f['name']}: {w}" for w in f["warnings"]]
    return lines


def diff_text(diff: dict[str, Any]) -> str:
    return "\n".join(diff_lines(diff))


def diff_markdown(diff: dict[str, Any]) -> str:
    return "## Flights compared\n\n```\n" + diff_text(diff) + "\n```\n"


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


def write_flights(flights: Sequence[tuple[str, FlightLog, FlightSource]], out: str | Path, *, align: Align = Align(),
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
