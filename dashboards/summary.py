"""The terminal summary of a review: the flight and its streams, the identified mass per segment, the estimator
comparison table, the quality report's warnings, and what could not be shown (naming the streams it needs).

A figure the identification withheld as implausible (``None``, see :mod:`ident.gate`) is printed as ``-`` (an inertia
as "implausible"), never as a number; a log refused by the quality gate has no identification or estimators here,
the failed checks among the warnings and under "not shown"."""

from __future__ import annotations

from typing import Any

import numpy as np

from palletrone_logs.quality import rate_hz
from palletrone_logs.schema import STREAMS
from palletrone_logs.ulog_meta import ulog_metadata

from .data import CHANNELS, ReviewData, comparison_rows


def _f(x: Any, spec: str = ".3f") -> str:
    if x is None:
        return "-"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return format(v, spec) if np.isfinite(v) else "-"


def estimator_table(data: ReviewData) -> list[str]:
    """The comparison table (one line per estimator), or why there is none."""
    ests = data.estimators
    if ests is None:
        return []
    rows = comparison_rows(ests)
    against = rows[0]["against"] if rows else "truth"
    title = ("RMSE against human_wrench_truth" if against == "truth"
             else "no truth in the log: RMS difference from the DOB")
    lines = [f"estimators ({ests.source}): {title}",
             f"  {'estimator':<12}" + "".join(f"{c + (' N·m' if c == 'tz' else ' N'):>10}" for c in CHANNELS)
             + f"{'lag s':>9}{'µs/sample':>11}"]
    for r in rows:
        lines.append(f"  {r['name']:<12}" + "".join(f"{_f(r['rmse'][c]):>10}" for c in CHANNELS)
                     + f"{_f(r['lag_s']):>9}{_f(r['us_per_sample'], '.2f'):>11}")
    if ests.best is not None:
        lines.append(f"  best = {ests.best.label}: the human wrench as the whole flight and its identified mass tell "
                     f"it (ident.best)")
    lines += [f"  note: {n}" for n in ests.notes]
    return lines


def mass_lines(data: ReviewData) -> list[str]:
    idn = data.ident
    if idn is None:
        return []
    rep = idn.report
    lines = [f"identified mass ({len(rep.get('mass_segments', []))} segment(s), applied wrench from "
             f"{rep.get('wrench_source', '-')}):"]
    truth = data.log.get("mass_truth")
    t0 = int(idn.rls_t_ns[0]) if len(idn.rls_t_ns) else 0
    for i, seg in enumerate(rep.get("mass_segments", [])):
        routes = ", ".join(f"{k} {_f(v[i].get('mass_kg'))}" for k, v in rep.get("mass_methods", {}).items())
        line = (f"  {seg['t_start_s']:8.2f}-{seg['t_end_s']:8.2f} s  {_f(seg['mass_kg'])} ± "
                f"{_f(seg['mass_std_kg'])} kg  ({routes})")
        if truth is not None and len(truth):
            t = (np.asarray(truth.t_ns) - t0) * 1e-9
            inside = (t >= seg["t_start_s"]) & (t <= seg["t_end_s"])
            if inside.any():
                line += f"; truth {float(np.median(truth['mass'][inside])):.3f} kg"
        lines.append(line)
    for i, com in enumerate(rep.get("com_offset_by_segment", [])):
        if com:
            lines.append(f"  CoM offset (x, y), segment {i}: ({_f(com[0], '.4f')}, {_f(com[1], '.4f')}) m")
    for i, inr in enumerate(rep.get("inertia_by_segment", [])):
        js = ", ".join(("implausible" if bad else "not identifiable") if (j is None or not ok) else _f(j)
                       for j, ok, bad in zip(inr["J_diag"], inr["identifiable"],
                                             inr.get("implausible", [False] * len(inr["J_diag"])), strict=True))
        lines.append(f"  inertia diag(J), segment {i}: [{js}] kg·m²")
    fid = rep.get("frf", {}).get("fidelity", {})
    if fid.get("points"):
        lines.append(f"  pHRI fidelity ({fid['band_hz'][0]:.2f}-{fid['band_hz'][1]:.2f} Hz): "
                     f"{_f(fid.get('mag_dev_db_rms'), '.2f')} dB / {_f(fid.get('phase_dev_deg_rms'), '.1f')} deg RMS "
                     f"from the nominal Eq. (11)")
    return lines


def event_lines(data: ReviewData) -> list[str]:
    """The event timeline (ident.events): cargo events and disturbances, as palletrone-ident and compare list them."""
    ev = data.events
    if not ev:
        return []
    lines = [f"events: {len(ev.get('contacts', []))} contact(s), {len(ev.get('cargo_events', []))} cargo event(s), "
             f"{len(ev.get('disturbances', []))} disturbance(s)"]
    for e in ev.get("cargo_events", []):
        lines.append(f"  cargo {e['kind']} at {e['t_s']:.2f} s: {_f(e['mass_before_kg'])} → "
                     f"{_f(e['mass_after_kg'])} kg")
    for d in ev.get("disturbances", []):
        lines.append(f"  disturbance {d['t_start_s']:.2f}-{d['t_end_s']:.2f} s: {_f(d['peak_force_N'], '.1f')} N "
                     f"({d['reason']})")
    return lines


def ulog_lines(data: ReviewData, shown: int = 12) -> list[str]:
    """A PX4 log's vehicle, software and parameters (their changes during the flight first), and, when the log has
    no wrench in newtons (a stock PX4 log: its setpoints are normalised), which analyses need one."""
    log = data.log
    um = ulog_metadata(log.metadata)
    lines: list[str] = []
    if um is not None:
        lines.append(f"vehicle: {um.vehicle}" + (f", started {um.start_utc}" if um.start_utc else ""))
        t0 = log.t_start_ns or 0
        lines.append(f"parameters: {len(um.parameters)}, {len(um.parameter_changes)} changed during the flight")
        now = dict(um.parameters)
        for t, name, value in um.parameter_changes[:shown]:
            lines.append(f"  {(t - t0) * 1e-9:8.2f} s  {name} = {value} (was {now.get(name, '-')})")
            now[name] = value
        if len(um.parameter_changes) > shown:
            lines.append(f"  … {len(um.parameter_changes) - shown} more (palletrone-logs info --json)")
    act = log.get("actuators")
    has_wrench = "wrench_cmd" in log or (act is not None and act.has("thrust_1", "servo_1"))
    if not has_wrench and len(log):
        stock = " (a stock PX4 log: its setpoints are normalised, not newtons)" if um is not None else ""
        lines.append(f"no wrench in newtons{stock}: the DOB replay, the estimator comparison and the identification "
                     f"(mass, inertia, FRF) need wrench_cmd or the rotor thrusts and servo angles (actuators "
                     f"thrust_* and servo_*); shown: what the log has")
    return lines


def summary_lines(data: ReviewData) -> list[str]:
    log = data.log
    md = log.metadata
    t0, t1 = log.t_start_ns, log.t_end_ns
    length = (t1 - t0) * 1e-9 if t0 is not None and t1 is not None else 0.0
    lines = [f"{md.source_file or '(in memory)'}  ({md.format or '-'}, profile {md.profile or '-'})",
             f"flight: {length:.2f} s, {len(log)} stream(s), {log.message_count} samples"]
    if len(log):
        lines.append(f"  {'stream':<20}{'count':>9}{'rate Hz':>10}  channels")
        for name, s in log.items():
            r = rate_hz(np.asarray(s.t_ns))
            lines.append(f"  {name:<20}{len(s):>9}{_f(r, '.1f'):>10}  {' '.join(s.channels)}")
    absent = [n for n in STREAMS if n not in log]
    if absent:
        lines.append(f"  not in the log: {', '.join(absent)}")
    lines += ulog_lines(data)
    lines += mass_lines(data)
    lines += event_lines(data)
    lines += estimator_table(data)
    warns = list(data.quality_warnings)
    if data.ident is not None:
        warns += [f"identification: {w}" for w in data.ident.report.get("warnings", [])]
    if data.estimate is not None:
        warns += [f"replay: {w}" for w in data.estimate.warnings]
    lines += [f"warning: {w}" for w in warns]
    lines += [f"not shown: {m}" for m in data.missing]
    return lines


def summary_text(data: ReviewData) -> str:
    return "\n".join(summary_lines(data))


def summary_markdown(data: ReviewData) -> str:
    """The same summary for the recording's ``summary`` document (a fixed-width block)."""
    return "## Flight review\n\n```\n" + summary_text(data) + "\n```\n"
