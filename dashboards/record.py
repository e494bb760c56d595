"""Logging a review to a Rerun recording: whole columns with ``send_columns``, never row by row. The timelines, the
entity tree and the palettes are :mod:`dashboards.entities`; the 3D scene is :mod:`dashboards.scene`;
:func:`log_review` logs the whole review (signals, identification, events, scene, estimators, summary)."""

from __future__ import annotations

import io
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from palletrone_logs.memory import release_free_memory
from palletrone_logs.model import Stream

from .data import CHANNELS, EstimatorSeries, ReviewData, in_background
from .entities import (
    ESTIMATOR_COLORS,
    FLIGHT_TIME,
    GROUP_NAMES,
    LOG_TIME,
    MASS_COLORS,
    PALETTE,
    ROUTE_COLORS,
    SCENE_RATE_HZ,
    Clock,
    Paths,
    colors,
    euler_deg,
    normalise_root,
    saturation,
    servo_colors,
)
from .scene import log_scene

__all__ = [  # the vocabulary re-exported for older importers (it lives in dashboards.entities)
    "ESTIMATOR_COLORS", "FLIGHT_TIME", "GROUP_NAMES", "LOG_TIME", "PALETTE", "SCENE_RATE_HZ", "Clock", "Paths",
    "colors", "euler_deg", "frf_png", "group_view", "inertia_markdown", "log_estimators", "log_events",
    "log_identification", "log_parameters", "log_review", "log_stream", "normalise_root", "saturation", "scalars",
    "sent",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


SEND_ROWS = 1 << 16
"""Samples per ``send_columns`` call: a long series is sent in pieces of ~65 s at 1 kHz (one Rerun chunk each)."""
FLUSH_BYTES = 16 << 20
"""Data sent to a recording between two flushes, at most: the recording's sinks are flushed (the data written and
released) whenever this much has been sent since the last flush. Without it the whole flight waits in Rerun's queue
in front of the file writer: ~0.4 GB more at the peak of a 10-minute 1 kHz review."""
FLUSH_TIMEOUT_S = 60.0  # as the review's final flush with a viewer: one that went away must not hang us
_unflushed: weakref.WeakKeyDictionary[rr.RecordingStream, int] = weakref.WeakKeyDictionary()


def sent(rec: rr.RecordingStream, nbytes: int) -> None:
    """Count ``nbytes`` sent to ``rec``; flush it once :data:`FLUSH_BYTES` have been sent since the last flush."""
    total = _unflushed.get(rec, 0) + nbytes
    if total >= FLUSH_BYTES:
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        release_free_memory()  # what the written data occupied, back to the system (the C heap keeps it otherwise)
        total = 0
    _unflushed[rec] = total


def scalars(rec: rr.RecordingStream, clock: Clock, path: str, t_ns: IntArray, values: FloatArray,
            names: Sequence[str], cols: Sequence[tuple[int, int, int]] | None = None) -> int:
    """Send ``values`` (N, k) (or (N,)) stamped ``t_ns`` (N,) ns as a Scalars column (in pieces of
    :data:`SEND_ROWS` samples, memory bounded by :func:`sent`); names and colours static. Returns the number of
    samples sent."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    if len(t_ns) == 0:
        return 0
    rec.log(path, rr.SeriesLines(names=list(names), colors=list(cols or colors(v.shape[1]))), static=True)
    t = np.asarray(t_ns)
    for a in range(0, len(t), SEND_ROWS):
        piece = v[a:a + SEND_ROWS]
        rec.send_columns(path, indexes=clock.piece(t, a, a + SEND_ROWS), columns=rr.Scalars.columns(scalars=piece))
        sent(rec, piece.shape[0] * (piece.shape[1] + 2) * 8)  # the values and both timelines
    return len(t)


def group_view(s: Stream, group: Sequence[str]) -> FloatArray:
    """Channels ``group`` of ``s`` as (N, k): a read-only view of the stream's data where they are adjacent columns in
    that order (a whole channel group: no copy of the flight), else a copy (:meth:`Stream.columns`)."""
    idx = [s.channels.index(c) for c in group]
    if idx == list(range(idx[0], idx[0] + len(idx))):
        return s.data[:, idx[0]:idx[0] + len(idx)]
    return s.columns(*group)


def log_stream(rec: rr.RecordingStream, clock: Clock, paths: Paths, s: Stream, params: Any) -> list[str]:
    """Every channel group of stream ``s`` under ``signals/<stream>/<group>``; returns the entity paths written."""
    from palletrone_logs.schema import STREAMS

    spec = STREAMS[s.name]
    out: list[str] = []
    t = np.asarray(s.t_ns)
    for group, gname in zip(spec.groups, GROUP_NAMES[s.name], strict=True):
        if group[0] not in s.channels:
            continue
        path = paths("signals", s.name, gname)
        names = [f"ref {c}" if s.name == "reference" else c for c in group]
        scalars(rec, clock, path, t, group_view(s, group), names, _group_colors(s.name, gname, len(group)))
        out.append(path)
    if s.name == "pose" and s.has("qw"):
        e = euler_deg(s.columns("qw", "qx", "qy", "qz"))
        scalars(rec, clock, paths("signals", "pose", "roll_pitch"), t, e[:, :2], ["roll", "pitch"])
        scalars(rec, clock, paths("signals", "pose", "yaw"), t, e[:, 2], ["yaw"])
        out += [paths("signals", "pose", "roll_pitch"), paths("signals", "pose", "yaw")]
    if s.name == "actuators" and s.has("thrust_1", "servo_1") and len(s):
        rot = params.vehicle.rotors
        # views of the stream where the channels are adjacent (no (N, 4) copies beside the comparison: issue 12)
        thrust = group_view(s, [f"thrust_{i}" for i in range(1, 5)])
        servo = group_view(s, [f"servo_{i}" for i in range(1, 5)])
        sat = saturation(thrust, servo, rot)
        scalars(rec, clock, paths("signals", "actuators", "saturated"), t, sat.sum(axis=1).astype(float),
                ["actuators at a limit"], [(231, 76, 60)])
        ends = np.array([t[0], t[-1]], dtype=np.int64)
        scalars(rec, clock, paths("signals", "actuators", "limits", "thrust"), ends,
                np.array([[rot.thrust_min, rot.thrust_max]] * 2), ["thrust min", "thrust max"], [(127, 140, 141)] * 2)
        scalars(rec, clock, paths("signals", "actuators", "limits", "servo"), ends,
                np.array([[-rot.servo_limit, rot.servo_limit]] * 2), ["servo -limit", "servo +limit"],
                [(127, 140, 141)] * 2)
        out += [paths("signals", "actuators", "saturated")]
    return out


def _group_colors(stream: str, group: str, n: int) -> list[tuple[int, int, int]] | None:
    """The colours of one channel group where they are not :func:`colors`: the measured servo angles a lighter tint
    of their commanded one's hue (:func:`dashboards.entities.servo_colors`), the truth mass in the truth grey."""
    measured, commanded = servo_colors(n)
    if stream == "actuators" and group == "servo":
        return measured
    if stream == "actuators" and group == "servo_cmd":
        return commanded
    if stream == "mass_truth":
        return [MASS_COLORS["truth"]] * n
    return None


def log_estimators(rec: rr.RecordingStream, clock: Clock, paths: Paths, data: ReviewData) -> dict[str, int]:
    """``estimators/<channel>/<name>`` for every estimator and the truth, ``estimators/<channel>/best`` and
    ``estimators/external/best/{force,torque}`` for the best post-flight estimate; returns samples per entity."""
    counts: dict[str, int] = {}
    ests = data.estimators
    if ests is None:
        return counts
    items: list[tuple[str, EstimatorSeries]] = list(ests.series.items())
    if ests.truth is not None:
        items.append(("truth", ests.truth))
    for k, (name, s) in enumerate(items):
        col = ESTIMATOR_COLORS.get(name, PALETTE[(k + 3) % len(PALETTE)])
        for i, ch in enumerate(CHANNELS):
            v = s.values[:, i]
            if not np.isfinite(v).any():
                continue
            path = paths("estimators", ch, name)
            counts[path] = scalars(rec, clock, path, s.t_ns, v, [f"{name} {ch}"], [col])
    best = ests.best
    if best is not None:  # beside the DOB, labelled as what it is
        col = ESTIMATOR_COLORS["best"]
        for i, ch in enumerate(CHANNELS):
            path = paths("estimators", ch, "best")
            counts[path] = scalars(rec, clock, path, best.human.t_ns, best.human.values[:, i], [f"{best.label} {ch}"],
                                   [col])
        for part, cols, names in (("force", slice(0, 3), ("E_f,x", "E_f,y", "E_f,z")),
                                  ("torque", slice(3, 6), ("E_t,x", "E_t,y", "E_t,z"))):
            path = paths("estimators", "external", "best", part)
            counts[path] = scalars(rec, clock, path, best.external.t_ns, best.external.values[:, cols],
                                   [f"{best.label} {n}" for n in names])
    if data.estimate is not None:
        tab = data.estimate.table
        path = paths("estimators", "replayed_reference")
        counts[path] = scalars(rec, clock, path, tab["t_ns"].to_numpy(dtype=np.int64),
                               tab[["ref_x", "ref_y", "ref_z"]].to_numpy(dtype=float),
                               ["replayed ref x", "replayed ref y", "replayed ref z"])
    return counts


def _steps(t0_ns: int, segs: list[dict[str, Any]], key: str = "mass_kg") -> tuple[IntArray, FloatArray]:
    """A step series (2 samples per segment: its start and end) from segments with ``t_start_s``/``t_end_s``."""
    t, v = [], []
    for s in segs:
        val = s.get(key)
        val = float("nan") if val is None else float(val)
        t += [t0_ns + round(float(s["t_start_s"]) * 1e9), t0_ns + round(float(s["t_end_s"]) * 1e9)]
        v += [val, val]
    return np.asarray(t, dtype=np.int64), np.asarray(v, dtype=float)


def log_identification(rec: rr.RecordingStream, clock: Clock, paths: Paths, data: ReviewData,
                       frf_plot: Future[bytes | None] | None = None) -> dict[str, int]:
    """``ident/…``: mass segments and routes (steps), the recursive estimate, 50 ms bins, inertia, FRF plot
    (``frf_plot``: the PNG being drawn already, else drawn here)."""
    counts: dict[str, int] = {}
    idn = data.ident
    if idn is None:
        return counts
    rep = idn.report
    t0 = int(idn.rls_t_ns[0]) if len(idn.rls_t_ns) else clock.t0_ns  # report times are s from the first IMU sample
    t, v = _steps(t0, rep.get("mass_segments", []))
    counts[paths("ident", "mass", "segments")] = scalars(rec, clock, paths("ident", "mass", "segments"), t, v,
                                                         ["identified mass"], [MASS_COLORS["segments"]])
    for k, (route, segs) in enumerate(rep.get("mass_methods", {}).items()):
        t, v = _steps(t0, segs)
        counts[paths("ident", "mass", route)] = scalars(rec, clock, paths("ident", "mass", route), t, v,
                                                        [route], [ROUTE_COLORS[k % len(ROUTE_COLORS)]])
    counts[paths("ident", "mass", "recursive")] = scalars(rec, clock, paths("ident", "mass", "recursive"),
                                                          idn.rls_t_ns, idn.rls_kg, ["recursive (RLS)"],
                                                          [MASS_COLORS["recursive"]])
    counts[paths("ident", "mass", "per_sample")] = scalars(rec, clock, paths("ident", "mass", "per_sample"),
                                                           idn.bins_t_ns, idn.bins_kg, ["per-sample (50 ms bins)"],
                                                           [MASS_COLORS["per_sample"]])
    rec.log(paths("ident", "inertia"), rr.TextDocument(inertia_markdown(rep), media_type="text/markdown"),
            static=True)
    png = frf_plot.result() if frf_plot is not None else frf_png(rep.get("frf"))
    if png is not None:
        rec.log(paths("ident", "frf"), rr.EncodedImage(contents=png, media_type="image/png"), static=True)
    return counts


def log_parameters(rec: rr.RecordingStream, clock: Clock, paths: Paths, data: ReviewData) -> dict[str, int]:
    """The log's own parameters, where its format stores them (PX4 ULog, :func:`palletrone_logs.ulog.ulog_metadata`):
    ``log/parameters`` (TextDocument, static: the vehicle, and every parameter with its value at the start and each
    value it was changed to during the flight, with its flight time), ``log/parameter_changes`` (TextLog: one line
    per change, at its time) and ``log/dropouts`` (TextLog, WARN: the logger's dropouts, at their time). Nothing for
    other logs."""
    from palletrone_logs.ulog_meta import ulog_metadata

    um = ulog_metadata(data.log.metadata)
    counts: dict[str, int] = {}
    if um is None:
        return counts
    def fmt(v: Any) -> str:  # PX4's float parameters are float32: 0.15, not 0.15000000596046448
        return f"{v:.7g}" if isinstance(v, float) else str(v)

    t0 = data.log.t_start_ns or 0
    changed: dict[str, list[str]] = {}
    for t, name, value in um.parameter_changes:
        changed.setdefault(name, []).append(f"{fmt(value)} at {(t - t0) * 1e-9:.1f} s")
    rows = [f"| `{k}` | {fmt(v)} | {', '.join(changed.get(k, []))} |" for k, v in sorted(um.parameters.items())]
    head = [f"**{um.vehicle}**" + (f", started {um.start_utc}" if um.start_utc else ""), "",
            f"{len(um.parameters)} parameters, {len(um.parameter_changes)} changes during the flight, "
            f"{len(um.dropouts)} logger dropout(s)", "", "| parameter | at the start | changed to (flight time) |",
            "|---|---|---|"]
    rec.log(paths("log", "parameters"), rr.TextDocument("\n".join(head + rows), media_type="text/markdown"),
            static=True)
    for part, items, level in (("parameter_changes", [(t, f"{n} = {fmt(v)}") for t, n, v in um.parameter_changes],
                                "INFO"),
                               ("dropouts", [(t, f"logger dropout: {d * 1e3:.0f} ms lost") for t, d in um.dropouts],
                                "WARN")):
        if not items:
            continue
        items.sort(key=lambda x: x[0])
        path = paths("log", part)
        rec.send_columns(path, indexes=clock.indexes(np.array([t for t, _ in items], dtype=np.int64)),
                         columns=rr.TextLog.columns(text=[x for _, x in items], level=[level] * len(items)))
        counts[path] = len(items)
    return counts


def log_events(rec: rr.RecordingStream, clock: Clock, paths: Paths, data: ReviewData) -> dict[str, int]:
    """``events/log`` (TextLog: one line per cargo event and disturbance, at its start) and ``events/<kind>``
    (Scalars 0/1 steps: ``contacts``, ``disturbances``, ``cargo_events``): the flight's one event timeline, the
    same as ``palletrone-ident``'s and ``compare``'s."""
    counts: dict[str, int] = {}
    ev = data.events
    if not ev:
        return counts
    t0 = data.t0_ns

    def ns(t_s: float) -> int:
        return t0 + round(float(t_s) * 1e9)

    lines: list[tuple[int, str, str]] = []
    for e in ev.get("cargo_events", []):
        lines.append((ns(e["t_s"]), f"cargo {e['kind']}: {e['mass_before_kg']:.3f} → {e['mass_after_kg']:.3f} kg",
                      "INFO"))
    for d in ev.get("disturbances", []):
        lines.append((ns(d["t_start_s"]), f"disturbance {d['t_start_s']:.2f}-{d['t_end_s']:.2f} s, "
                      f"{d['peak_force_N']:.1f} N: {d['reason']}", "WARN"))
    if lines:
        lines.sort()
        path = paths("events", "log")
        rec.send_columns(path, indexes=clock.indexes(np.array([t for t, _, _ in lines], dtype=np.int64)),
                         columns=rr.TextLog.columns(text=[x for _, x, _ in lines], level=[lv for _, _, lv in lines]))
        counts[path] = len(lines)
    for kind, key_start, key_end in (("contacts", "t_start_s", "t_end_s"), ("disturbances", "t_start_s", "t_end_s")):
        spans = ev.get(kind, [])
        if not spans:
            continue
        t, v = [], []
        for sp in spans:  # 0 before, 1 over the span, 0 after
            t += [ns(sp[key_start]), ns(sp[key_start]), ns(sp[key_end]), ns(sp[key_end])]
            v += [0.0, 1.0, 1.0, 0.0]
        path = paths("events", kind)
        counts[path] = scalars(rec, clock, path, np.asarray(t, dtype=np.int64), np.asarray(v), [kind])
    return counts


def inertia_markdown(rep: dict[str, Any]) -> str:
    lines = ["## Inertia diag(J), kg·m²", "", "| segment | J_xx | J_yy | J_zz | torque from |", "|---|---|---|---|---|"]
    for i, inr in enumerate(rep.get("inertia_by_segment", [])):
        cells = []
        for j, sd, ok in zip(inr["J_diag"], inr["J_std"], inr["identifiable"], strict=True):
            cells.append("not identifiable" if not ok or j is None or not np.isfinite(j)
                         else f"{j:.3f} ± {sd:.3f}" if sd is not None and np.isfinite(sd) else f"{j:.3f}")
        lines.append(f"| {i} | {' | '.join(cells)} | {inr.get('torque_source', '')} |")
    arm = rep.get("handle_arm_m")
    arm_text = "-" if arm is None else f"{arm:.3f} m"
    lines += ["", f"Handle arm x_h − x_c: {arm_text} ({rep.get('handle_arm_source', '')})"]
    for i, com in enumerate(rep.get("com_offset_by_segment", [])):
        if com:
            lines.append(f"CoM offset (x, y), segment {i}: ({com[0]:.4f}, {com[1]:.4f}) m")
    return "\n".join(lines)


def frf_png(frf: dict[str, Any] | None) -> bytes | None:
    """A Bode plot (PNG bytes) of the FRF report: empirical H1 with its coherence beside the model A_h (Eq. 10, the
    identified mass) and the nominal Ā_h (Eq. 11); ``None`` without an FRF."""
    if not frf or not frf.get("freq_hz"):
        return None
    from matplotlib.figure import Figure  # no pyplot: no global figure state (drawn in a thread of its own)

    f = np.asarray(frf["freq_hz"], dtype=float)
    keep = f > 0
    fig = Figure(figsize=(8, 7))
    ax_m, ax_p, ax_c = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 1])
    for key, label, style in (("H1", "empirical H1", "o-"), ("model", "model A_h, Eq. (10)", "-"),
                              ("nominal", "nominal Ā_h, Eq. (11)", "--")):
        curve = frf.get(key)
        if not curve:
            continue
        mag = np.asarray([np.nan if x is None else x for x in curve["mag_db"]], dtype=float)
        ph = np.asarray([np.nan if x is None else x for x in curve["phase_deg"]], dtype=float)
        ax_m.semilogx(f[keep], mag[keep], style, label=label, ms=3)
        ax_p.semilogx(f[keep], ph[keep], style, ms=3)
    coh = np.asarray([np.nan if x is None else x for x in frf.get("coherence", [])], dtype=float)
    if len(coh) == len(f):
        ax_c.semilogx(f[keep], coh[keep], "k.-", ms=3)
        ax_c.axhline(0.8, color="grey", lw=0.8)
    ax_m.set_ylabel("|A| dB")
    ax_p.set_ylabel("phase deg")
    ax_c.set_ylabel("coherence")
    ax_c.set_xlabel("frequency Hz")
    ax_m.set_title(f"human force → {frf.get('output', 'acceleration')} along body {frf.get('axis', 'x')} "
                   f"(input: {frf.get('input', '')})")
    ax_m.legend(loc="best", fontsize=8)
    for ax in (ax_m, ax_p, ax_c):
        ax.grid(True, which="both", alpha=0.3)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.94, bottom=0.08, hspace=0.12)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def log_review(rec: rr.RecordingStream, data: ReviewData, *, root: str = "",
               summary: str | Callable[[], str] = "", progress: Any = None,
               flight_zero_ns: int | None = None) -> dict[str, int]:
    """Log a whole review into ``rec``: signals, identification, events, the 3D scene, estimators and ``summary``
    (text, or a function giving it, called last). Everything that needs no comparison goes first, so it is logged
    while the comparison still running in the background (:func:`dashboards.data.prepare`) finishes.
    ``flight_zero_ns``: the log-clock instant that is ``flight_time`` zero (default: the log's first sample; the
    multi-flight review's ``--align``, :mod:`dashboards.flights`); ``log_time`` is the log's own clock either way.
    Returns the number of samples sent per time-series entity (the scene's entities included)."""
    log: FlightLog = data.log
    t0 = log.t_start_ns or 0
    clock = Clock(t0 if flight_zero_ns is None else flight_zero_ns)
    paths = Paths(root)
    counts: dict[str, int] = {}

    def tick(label: str) -> None:
        if progress is not None:
            progress.set_postfix_str(label)

    frf_plot: Future[bytes | None] | None = None
    if data.ident is not None:  # the FRF plot drawn beside the raw streams' logging (matplotlib: ~1.5 s)
        frf = data.ident.report.get("frf")
        frf_plot = in_background(lambda: frf_png(frf), name="palletrone-review-frf-plot")
    for name, s in log.items():
        tick(f"logging {name}")
        if len(s) == 0:
            continue
        for p in log_stream(rec, clock, paths, s, data.params):
            counts[p] = len(s)
    rec.flush(timeout_sec=FLUSH_TIMEOUT_S)  # the raw streams written and their memory returned before the
    release_free_memory()  # estimators are waited for (the comparison may still be at its largest)
    if progress is not None:
        progress.update(1)
    tick("logging identification")  # before the estimators: it needs no comparison, which may still be running
    counts.update(log_identification(rec, clock, paths, data, frf_plot))
    counts.update(log_events(rec, clock, paths, data))
    counts.update(log_parameters(rec, clock, paths, data))
    tick("logging 3D scene")  # before the estimators too: it needs no comparison either
    counts.update(log_scene(rec, clock, paths, data))
    if progress is not None:
        progress.update(1)
    tick("logging estimators")
    counts.update(log_estimators(rec, clock, paths, data))
    text = summary() if callable(summary) else summary
    if text:
        rec.log(paths("summary"), rr.TextDocument(text, media_type="text/markdown"), static=True)
    if progress is not None:
        progress.update(1)
    return counts
