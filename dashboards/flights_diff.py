"""What differs between the flights of a multi-flight review: each flight's figures (:func:`flight_figures`: masses,
inertia, rendered admittance, estimator errors, warnings, stream rates), the parameters and streams that differ
(:func:`flights_diff`), and the ``diff`` document as text (:func:`diff_text`, :func:`diff_markdown`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from palletrone_logs.quality import rate_hz
from palletrone_logs.ulog_meta import ulog_metadata

from .data import ReviewData, comparison_rows
from .flights_align import Align

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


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
