"""``palletrone-replay regress``: replay, identify and compare recorded flights against stored baselines.

    palletrone-replay regress PATH... [--baselines DIR] [--update] [--junit OUT.xml] [--topics F] [--profile P]
                              [--set K=V ...] [--debug]

For every flight under the paths (files, directories searched like ``palletrone-ident batch`` does, rosbag2
directories) the estimators are replayed (:func:`replay.estimate.estimate`), the flight is identified
(:func:`ident.cli.identify`) and the estimators are compared (:func:`ident.compare.compare_flight`). From the three
reports a flat set of *figures* is taken (:func:`flight_figures`): mass, CoM, inertia and the times of every mass
segment (a cargo event starts a segment), handle arm, FRF fidelity, the rendered admittance M / D per channel, every
estimator's RMSE / lag / bias / noise, the disturbances found (and, on a simulated flight, their precision / recall
against the truth of the external wrench: ``compare.disturbance_score.*``, :mod:`ident.score`), and how closely the
replay reproduces the log's own ``onboard_estimate`` (the replay-vs-flight check). The identification reads no truth;
where the log has truth, its errors against it are scored as separate figures (``accuracy.*``: mass per segment,
handle arm; :mod:`ident.score`) beside the comparison's RMSEs. Each figure is compared with the flight's baseline
``DIR/<file name>.json``, which stores, per figure, the value, its unit and a tolerance: the figure holds when
``|now - baseline| <= abs + rel * |baseline|`` (defaults per unit: :data:`TOLERANCES`; edit them in the JSON, an
``--update`` keeps edited tolerances). A figure that disappears, or that was a number and is now not identifiable
(``null``), or the reverse, has moved. A stage that cannot run on a flight (the lab bag has no accelerometer: no
replay, identification or comparison) is recorded as unavailable with its reason, and its figures are absent; a
stage that becomes unavailable, or available, has moved. Figures a newer version computes that the baseline does not
have are listed as new and do not fail the run. Wall times (``us_per_sample``) are never figures.

Exit status: 0 when every figure of every flight holds; 1 when one moved; 2 on unusable input (a path that does not
exist, a flight that cannot be loaded, a flight without a baseline, bad parameters) — the other flights are still
checked. ``--update`` writes the baselines (atomically, one file per flight) and shows what changed; ``--junit``
writes a JUnit XML report (one test case per flight; the failure text is what moved), also atomically.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from palletrone_logs import FlightLog, PalletroneError, clikit, load
from palletrone_logs.outputs import check_output
from palletrone_logs.writers import atomic_path
from replay.params import Params, apply_overrides, load_profile

PROG = "palletrone-replay regress"
FORMAT = 1
DEFAULT_BASELINES = Path("baselines")
Value = float | int | bool | str | None

# Default tolerance per unit: (rel, abs). A figure holds when |now - baseline| <= abs + rel * |baseline|.
# Runs on one machine are bit-identical (every random draw is seeded; the sample flights are fixed files), so any
# tolerance would do there. Across machines the last bits differ (OpenBLAS / MKL, SIMD paths, thread counts, numpy /
# scipy versions) and the least-squares fits (mass, inertia, admittance, condition numbers up to ~1e3) amplify them:
# rel 1e-3 is far above such noise (~1e-12) and far below any change worth knowing (a Q cut-off from 15 to 5 rad/s
# moves figures by tens of percent). The absolute floors are for figures near zero (a bias of 1e-4 N, a CoM at 0)
# where a relative bound means nothing; each is ~1/100 of the smallest difference that matters in that unit. Times
# decided on the sample grid (segment boundaries, the lag at a correlation peak) get two samples at 1 kHz. Counts,
# flags and labels must be equal.
TOLERANCES: dict[str, tuple[float, float]] = {
    "kg": (1e-3, 1e-3),
    "kg m^2": (1e-3, 1e-4),
    "m": (1e-3, 1e-4),
    "rad": (1e-3, 1e-4),
    "s": (0.0, 2e-3),
    "N": (1e-3, 1e-4),
    "N m": (1e-3, 1e-4),
    "N s/m": (1e-3, 1e-3),
    "N m s/rad": (1e-3, 1e-3),
    "dB": (1e-3, 1e-2),
    "deg": (1e-3, 5e-2),
    "Hz": (1e-3, 1e-3),
    "1": (1e-3, 1e-4),
    # replay vs on-board, max |d| / max |on-board|: the sample flights replay to <= 3.7e-12 (their baselines); 1e-10
    # is ~30x that for other machines' last bits, and far below any real change (>= 1e-3)
    "rel": (1e-3, 1e-10),
    "count": (0.0, 0.0),
    "flag": (0.0, 0.0),
    "label": (0.0, 0.0),
}


class RegressUsageError(PalletroneError, ValueError):
    """Unusable input for the regression (e.g. two flights with the same file name)."""


@dataclass
class Figure:
    """One regression figure: ``value`` (``None``: not identifiable / not available), ``unit`` (a key of
    :data:`TOLERANCES`) and its tolerance."""

    value: Value
    unit: str
    rel: float
    abs: float

    @classmethod
    def of(cls, value: Any, unit: str) -> Figure:
        rel, ab = TOLERANCES[unit]
        return cls(_clean(value), unit, rel, ab)

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "unit": self.unit, "rel": self.rel, "abs": self.abs}

    @classmethod
    def from_json(cls, name: str, obj: Any) -> Figure:
        if not isinstance(obj, dict) or "value" not in obj or "unit" not in obj:
            raise RegressUsageError(f"baseline figure {name!r}: expected an object with value, unit, rel, abs")
        unit = str(obj["unit"])
        rel_d, abs_d = TOLERANCES.get(unit, (0.0, 0.0))
        try:
            rel, ab = float(obj.get("rel", rel_d)), float(obj.get("abs", abs_d))
        except (TypeError, ValueError) as err:
            raise RegressUsageError(f"baseline figure {name!r}: rel / abs must be numbers") from err
        return cls(obj["value"], unit, rel, ab)


def _clean(value: Any) -> Value:
    """JSON-safe scalar: numpy numbers as Python ones, NaN / inf as None."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    if isinstance(value, int) or (hasattr(value, "dtype") and getattr(value.dtype, "kind", "") in "iu"):
        return int(value)
    f = float(value)
    return f if math.isfinite(f) else None


# -- the figures of a flight ---------------------------------------------------------------------------------------


@dataclass
class FlightFigures:
    """The figures of a flight, the stages that could not run (stage -> reason) and the replay-vs-flight line."""

    figures: dict[str, Figure]
    unavailable: dict[str, str]
    onboard: str


_STAGE_ERRORS = (PalletroneError, ValueError, KeyError, IndexError, ArithmeticError)


def _log_figures(log: FlightLog, out: dict[str, Figure]) -> None:
    t0, t1 = log.t_start_ns, log.t_end_ns
    out["log.duration_s"] = Figure.of(None if t0 is None or t1 is None else (t1 - t0) * 1e-9, "s")
    for name in sorted(log):
        out[f"log.samples.{name}"] = Figure.of(len(log[name]), "count")


def _replay_figures(res: Any, out: dict[str, Figure]) -> str:
    """Figures of an :class:`replay.estimate.EstimateResult`; returns the replay-vs-flight sentence."""
    import numpy as np

    from replay.estimate import HUMAN_CHANNELS, REF_CHANNELS

    out["replay.wrench_source"] = Figure.of(res.wrench_source, "label")
    tab = res.table
    for c in HUMAN_CHANNELS:
        unit = "N m" if c.endswith("tz") else "N"
        x = tab[c].to_numpy()
        out[f"replay.{c}.rms"] = Figure.of(np.sqrt(np.mean(x**2)) if len(x) else None, unit)
        out[f"replay.{c}.peak"] = Figure.of(np.max(np.abs(x)) if len(x) else None, unit)
    for c in REF_CHANNELS:
        out[f"replay.{c}.final"] = Figure.of(tab[c].iloc[-1] if len(tab) else None, "rad" if c == "ref_yaw" else "m")
    out["replay.onboard.max_rel"] = Figure.of(res.max_rel_deviation, "rel")
    for c, d in res.deviation.items():
        if c.startswith("ref_"):
            out[f"replay.onboard.{c}.max_abs"] = Figure.of(d["max_abs"], "rad" if c == "ref_yaw" else "m")
        else:
            out[f"replay.onboard.{c}.max_rel"] = Figure.of(d["max_rel"], "rel")
    est = {c: d for c, d in res.deviation.items() if not c.startswith("ref_")}
    if not est:
        return "replay vs on-board: the log has no onboard_estimate to compare with"
    worst = max(est, key=lambda c: est[c]["max_rel"])
    text = (f"replay vs on-board: the offline DOB / Eq. (8) estimates reproduce the log's onboard_estimate to "
            f"{res.max_rel_deviation:.2g} (max |replay - on-board| / max |on-board|, worst {worst} over {len(est)} "
            f"channels)")
    pos = [d["max_abs"] for c, d in res.deviation.items() if c in ("ref_x", "ref_y", "ref_z")]
    yaw = res.deviation.get("ref_yaw")
    parts = ([f"{max(pos):.2g} m"] if pos else []) + ([f"{yaw['max_abs']:.2g} rad"] if yaw else [])
    if parts:
        text += f"; the admittance reference to {' / '.join(parts)}"
    return text


def _ident_figures(rep: dict[str, Any], out: dict[str, Figure]) -> None:
    segs = rep["mass_segments"]
    out["ident.segments"] = Figure.of(len(segs), "count")
    for i, seg in enumerate(segs):
        p = f"ident.seg{i}"
        out[f"{p}.t_start_s"] = Figure.of(seg["t_start_s"], "s")  # from segment 1 on: a cargo event
        out[f"{p}.t_end_s"] = Figure.of(seg["t_end_s"], "s")
        out[f"{p}.mass_kg"] = Figure.of(seg["mass_kg"], "kg")
        out[f"{p}.mass_std_kg"] = Figure.of(seg["mass_std_kg"], "kg")
        for route, per_seg in rep["mass_methods"].items():
            out[f"{p}.mass.{route}_kg"] = Figure.of(per_seg[i]["mass_kg"], "kg")
        com = rep["com_offset_by_segment"][i]
        out[f"{p}.com_x_m"], out[f"{p}.com_y_m"] = Figure.of(com[0], "m"), Figure.of(com[1], "m")
        inr = rep["inertia_by_segment"][i]
        for j, ax in enumerate("xyz"):  # None where not identifiable
            out[f"{p}.J_{ax}{ax}"] = Figure.of(inr["J_diag"][j], "kg m^2")
        products = inr.get("J_products") or [None, None, None]
        for j, ax in enumerate(("xy", "xz", "yz")):
            out[f"{p}.J_{ax}"] = Figure.of(products[j], "kg m^2")
    out["ident.handle_arm_m"] = Figure.of(rep.get("handle_arm_m"), "m")
    out["ident.handle_arm_source"] = Figure.of(rep.get("handle_arm_source"), "label")
    out["ident.wrench_source"] = Figure.of(rep.get("wrench_source"), "label")
    fid = rep["frf"]["fidelity"]
    out["ident.frf.points"] = Figure.of(int(fid.get("points") or 0), "count")
    band = fid.get("band_hz") or [None, None]
    out["ident.frf.band_lo_hz"], out["ident.frf.band_hi_hz"] = Figure.of(band[0], "Hz"), Figure.of(band[1], "Hz")
    for k in ("mag_dev_db_rms", "mag_dev_db_max", "model_mag_dev_db_rms"):
        out[f"ident.frf.{k}"] = Figure.of(fid.get(k), "dB")
    for k in ("phase_dev_deg_rms", "phase_dev_deg_max", "model_phase_dev_deg_rms"):
        out[f"ident.frf.{k}"] = Figure.of(fid.get(k), "deg")
    for ch, e in rep.get("rendered_admittance", {}).get("channels", {}).items():
        ok = bool(e.get("identifiable"))
        yaw = ch == "yaw"
        out[f"ident.admittance.{ch}.M"] = Figure.of(e.get("M") if ok else None, "kg m^2" if yaw else "kg")
        out[f"ident.admittance.{ch}.D"] = Figure.of(e.get("D") if ok else None, "N m s/rad" if yaw else "N s/m")
        out[f"ident.admittance.{ch}.r2"] = Figure.of(e.get("r2") if ok else None, "1")
    out["ident.warnings"] = Figure.of(len(rep.get("warnings", [])), "count")


def _accuracy_figures(score: dict[str, Any], out: dict[str, Figure]) -> None:
    """The identification's errors against the log's truth (:func:`ident.score.score_identification`), kept apart
    from the figures (``accuracy.*``): the identification never reads truth, these score it."""
    for i, seg in enumerate(score["segments"]):
        if seg["mass_truth_kg"] is not None:
            out[f"accuracy.seg{i}.mass_error_kg"] = Figure.of(seg["mass_error_kg"], "kg")
    if score["handle_arm_truth_m"] is not None:
        out["accuracy.handle_arm_error_m"] = Figure.of(score["handle_arm_error_m"], "m")


_EST_FIGURES = (("rmse", "rmse_N", "rmse_Nm"), ("bias", "bias_N", "bias_Nm"),
                ("bias_no_contact", "bias_no_contact_N", "bias_no_contact_Nm"), ("noise", "noise_N", "noise_Nm"),
                ("false_force_loading", "false_force_loading_N", "false_force_loading_Nm"))


def _compare_figures(rep: dict[str, Any], out: dict[str, Figure]) -> bool:
    """Figures of an :func:`ident.compare.compare_flight` report (``us_per_sample`` / ``seconds`` / ``compile_s``
    left out: wall times). False when no estimator could run."""
    ran = False
    for name, e in rep["estimators"].items():
        p = f"compare.{name}"
        out[f"{p}.available"] = Figure.of(not e.get("error"), "flag")
        if e.get("error"):
            continue
        ran = True
        for short, kf, kt in _EST_FIGURES:
            forces, torques = e.get(kf) or {}, e.get(kt) or {}
            for c in ("fx", "fy", "fz"):
                out[f"{p}.{short}.{c}"] = Figure.of(forces.get(c), "N")
            out[f"{p}.{short}.tz"] = Figure.of(torques.get("tz"), "N m")
        for c, v in (e.get("lag_s") or {}).items():
            out[f"{p}.lag.{c}"] = Figure.of(v, "s")
    if not ran:
        return False
    agree = rep.get("agreement", {})
    for name, a in agree.get("estimators", {}).items():
        for c, v in a["rms_diff_N"].items():
            out[f"compare.{name}.vs_{agree['reference']}.{c}"] = Figure.of(v, "N")
        out[f"compare.{name}.vs_{agree['reference']}.tz"] = Figure.of(a["rms_diff_Nm"]["tz"], "N m")
    out["compare.truth"] = Figure.of(bool(rep.get("truth")), "flag")
    out["compare.contact_source"] = Figure.of(rep.get("contact_source"), "label")
    out["compare.no_contact_s"] = Figure.of(rep.get("no_contact_s"), "s")
    cargo = rep.get("cargo", {})
    out["compare.cargo.source"] = Figure.of(cargo.get("source"), "label")
    out["compare.cargo.on_board_s"] = Figure.of(cargo.get("on_board_s"), "s")
    events = cargo.get("loading_events_s") or []
    out["compare.cargo.events"] = Figure.of(len(events), "count")
    for i, t in enumerate(events):
        out[f"compare.cargo.event{i}_s"] = Figure.of(t, "s")
    dist = rep.get("disturbances", [])
    out["compare.disturbances"] = Figure.of(len(dist), "count")
    for i, d in enumerate(dist):
        out[f"compare.disturbance{i}.t_start_s"] = Figure.of(d["t_start_s"], "s")
        out[f"compare.disturbance{i}.t_end_s"] = Figure.of(d["t_end_s"], "s")
        out[f"compare.disturbance{i}.peak_force_N"] = Figure.of(d["peak_force_N"], "N")
    score = rep.get("disturbance_score")
    if score is not None:  # against the external wrench's truth (ident.score.score_disturbances)
        for k in ("precision", "recall"):
            out[f"compare.disturbance_score.{k}"] = Figure.of(score[k], "1")
        for k in ("true_spans", "false_alarms", "misses"):
            out[f"compare.disturbance_score.{k}"] = Figure.of(score[k], "count")
    return True


def _strip(text: str, path: Path) -> str:
    """``text`` without the flight's directory (baselines must not depend on where the flight was read from)."""
    for p in sorted({str(path), str(path.resolve()), path.as_posix()}, key=len, reverse=True):
        text = text.replace(p, path.name)
    return text


def _reason(err: BaseException, path: Path) -> str:
    return _strip(str(err) if isinstance(err, PalletroneError) else f"{type(err).__name__}: {err}", path)


def flight_figures(log: FlightLog, params: Params, path: Path | None = None) -> FlightFigures:
    """Replay, identify and compare ``log``; every figure. A stage that cannot run on the flight (a missing
    stream, too little data) is put in ``unavailable`` with its reason and contributes only its ``available`` flag."""
    from ident.compare import compare_flight
    from ident.report import identify_flight
    from ident.score import score_identification
    from palletrone_logs.clikit import jsonable
    from replay.estimate import estimate
    from replay.flight import FlightAnalysis

    flight = FlightAnalysis(log, params)  # analysed once: the replay, identification and comparison share it
    where = path if path is not None else Path(log.metadata.source_file or "flight")
    out: dict[str, Figure] = {}
    unavailable: dict[str, str] = {}
    _log_figures(log, out)
    onboard = ("replay vs on-board: the log carries onboard_estimate, but the replay could not run"
               if "onboard_estimate" in log else "replay vs on-board: the log has no onboard_estimate (and no replay)")
    try:
        res = estimate(flight)
    except _STAGE_ERRORS as err:
        unavailable["replay"] = _reason(err, where)
    else:
        onboard = _replay_figures(res, out)
    out["replay.available"] = Figure.of("replay" not in unavailable, "flag")
    try:
        rep = jsonable(identify_flight(flight).to_json())
    except _STAGE_ERRORS as err:
        unavailable["ident"] = _reason(err, where)
    else:
        _ident_figures(rep, out)
        _accuracy_figures(score_identification(log, rep), out)
    out["ident.available"] = Figure.of("ident" not in unavailable, "flag")
    try:
        cmp_rep = jsonable(compare_flight(flight, None).summary.to_json())
    except _STAGE_ERRORS as err:
        unavailable["compare"] = _reason(err, where)
    else:
        if not _compare_figures(cmp_rep, out):
            errs = {e.get("error") for e in cmp_rep["estimators"].values()}
            unavailable["compare"] = "; ".join(_strip(str(e), where) for e in sorted(errs, key=str))
    out["compare.available"] = Figure.of("compare" not in unavailable, "flag")
    return FlightFigures(out, unavailable, onboard)


# -- comparison with the baseline ------------------------------------------------------------------------------------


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


# -- one flight ----------------------------------------------------------------------------------------------------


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
    from ident.batch import content_hash

    t0 = time.perf_counter()
    bpath = baseline_path(baselines, path)
    out = FlightOutcome(path, "error", baseline_path=bpath)
    try:
        out.content_hash = content_hash(path)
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


# -- text ----------------------------------------------------------------------------------------------------------


def _v(x: Value, unit: str = "") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, str):
        return x if len(x) <= 24 else x[:12] + "…" + x[-6:]
    if isinstance(x, int) or unit == "count":
        return str(x)
    return f"{x:.6g}"


def _delta(c: Change) -> str:
    if c.status == "disappeared":
        return "disappeared"
    b, n = c.base.value if c.base else None, c.now.value if c.now else None
    if b is None and n is not None:
        return "now identifiable"
    if n is None and b is not None:
        return "not identifiable / n/a"
    if isinstance(b, int | float) and isinstance(n, int | float) and not isinstance(b, bool) \
            and not isinstance(n, bool):
        d = float(n) - float(b)
        rel = f" ({100 * d / abs(float(b)):+.3g} %)" if c.base and abs(float(b)) > c.base.abs else ""
        return f"{d:+.4g}{rel}"
    return "changed"


def _tol(f: Figure | None) -> str:
    if f is None:
        return ""
    if f.unit in ("count", "flag", "label") or (f.rel == 0 and f.abs == 0):
        return "exact"
    if f.value is None or isinstance(f.value, bool | str):
        return f"±{f.abs:g} + {f.rel:g}·|x|"
    return f"±{f.abs + f.rel * abs(float(f.value)):.3g}"


def format_outcome(o: FlightOutcome) -> str:
    name = o.path.name
    sha = f" (sha256 {o.content_hash[:12]})" if o.content_hash else ""
    if o.status == "error":
        return f"{name}: UNUSABLE: {o.error}"
    n_fig = len([c for c in o.changes if c.status != "new"])
    head = {
        "hold": f"{name}{sha}: all {n_fig} figures hold",
        "moved": f"{name}{sha}: MOVED {len(o.failed)} of {n_fig} figures",
        "no-baseline": f"{name}{sha}: NO BASELINE ({o.baseline_path}; create it with --update)",
        "created": f"{name}{sha}: created {o.baseline_path} ({len(o.changes)} figures)",
        "updated": f"{name}{sha}: updated {o.baseline_path} ({len(o.failed)} of {n_fig} figures changed)",
    }[o.status]
    lines = [f"{head} [{o.seconds:.1f} s]"]
    shown = [c for c in o.changes if c.fails or (c.status == "new" and o.status not in ("created", "no-baseline"))]
    if shown:
        w = max(32, *(len(c.name) for c in shown))
        lines.append(f"  {'figure':<{w}} {'unit':<9} {'baseline':>13} {'now':>13}  {'change':<22} tolerance")
        for c in shown:
            f = c.base or c.now
            assert f is not None
            now = "-" if c.now is None else _v(c.now.value, f.unit)
            base = "-" if c.base is None else _v(c.base.value, f.unit)
            change = "new (not in the baseline)" if c.status == "new" else _delta(c)
            lines.append(f"  {c.name:<{w}} {f.unit:<9} {base:>13} {now:>13}  {change:<22} {_tol(c.base)}")
    held = [c for c in o.changes if c.status == "held"]
    if held and o.status in ("moved", "updated"):
        groups: dict[str, int] = {}
        for c in held:
            groups[c.name.split(".", 1)[0]] = groups.get(c.name.split(".", 1)[0], 0) + 1
        lines.append(f"  held: {len(held)} figures (" + ", ".join(f"{k} {v}" for k, v in groups.items()) + ")")
    if o.onboard:
        lines.append(f"  {o.onboard}")
    for stage, why in o.unavailable.items():
        lines.append(f"  {stage}: unavailable on this flight ({why})")
    for n in o.notes:
        lines.append(f"  note: {n}")
    return "\n".join(lines)


# -- JUnit -----------------------------------------------------------------------------------------------------------


def write_junit(target: Path, outcomes: Sequence[FlightOutcome], inputs: Iterable[str | Path | None] = ()) -> None:
    """One ``testcase`` per flight: a ``failure`` (what moved) or an ``error`` (unusable), written atomically (never
    over a directory or one of ``inputs``)."""
    fails = sum(o.status == "moved" for o in outcomes)
    errors = sum(o.status in ("error", "no-baseline") for o in outcomes)
    total = sum(o.seconds for o in outcomes)
    suite = ET.Element("testsuite", name=PROG, tests=str(len(outcomes)), failures=str(fails), errors=str(errors),
                       skipped="0", time=f"{total:.3f}")
    for o in outcomes:
        case = ET.SubElement(suite, "testcase", classname="palletrone.regress", name=o.path.name,
                             file=str(o.path), time=f"{o.seconds:.3f}")
        if o.status == "moved":
            el = ET.SubElement(case, "failure", message=f"{len(o.failed)} figure(s) moved: "
                                                        + ", ".join(c.name for c in o.failed[:10]))
            el.text = o.text()
        elif o.status in ("error", "no-baseline"):
            el = ET.SubElement(case, "error", message=o.error)
            el.text = o.error
        else:
            ET.SubElement(case, "system-out").text = o.text()
    root = ET.Element("testsuites", name=PROG, tests=str(len(outcomes)), failures=str(fails), errors=str(errors),
                      time=f"{total:.3f}")
    root.append(suite)
    with atomic_path(target, inputs=inputs) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)


# -- command line ----------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Replay, identify and compare flights against baselines.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="flight logs, or directories of them")
    p.add_argument("--baselines", default=str(DEFAULT_BASELINES), metavar="DIR",
                   help="where the baselines are, one <file name>.json per flight (default: ./baselines)")
    p.add_argument("--update", action="store_true", help="rewrite the baselines from this run and show the diff")
    p.add_argument("--junit", metavar="OUT.xml", help="also write a JUnit XML report (one test case per flight)")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map")
    p.add_argument("--profile", default="paper", help="parameter profile name or TOML file (default: paper)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    clikit.add_debug(p)
    return p


def find_flights(paths: Sequence[str | Path], baselines: Path) -> list[Path]:
    """The flights under ``paths`` (as ``palletrone-ident batch`` finds them), the baselines directory excluded;
    two with the same file name are refused (their baselines would collide)."""
    from ident.batch import find_logs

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
    return f"profile={profile}; set={','.join(overrides) or '-'}; topics={Path(topics).name if topics else '-'}"


def run(args: argparse.Namespace) -> int:
    baselines = Path(args.baselines)
    params = apply_overrides(load_profile(args.profile), args.set or [])
    flights = find_flights(args.paths, baselines)
    # the report is never a directory (it would be refused only after every flight ran), a flight or a baseline
    inputs = [*flights, *(baselines.glob("*.json") if baselines.is_dir() else []), args.topics, args.profile]
    if args.junit:
        check_output(args.junit, inputs=inputs)
    if args.update:
        baselines.mkdir(parents=True, exist_ok=True)
    elif not baselines.is_dir():
        raise RegressUsageError(f"{baselines}: no such baselines directory (create the baselines with --update)")
    settings = settings_text(args.profile, args.set or [], args.topics)
    outcomes = []
    for f in flights:
        o = check_flight(f, baselines, params, settings, topics=args.topics, update=args.update)
        outcomes.append(o)
        print(o.text(), flush=True)
        if o.status in ("error", "no-baseline"):
            print(f"{PROG}: error: {o.error}", file=sys.stderr)
    if args.junit:
        write_junit(Path(args.junit), outcomes, inputs=inputs)
    counts = {s: sum(o.status == s for o in outcomes) for s in
              ("hold", "moved", "no-baseline", "error", "created", "updated")}
    total = sum(o.seconds for o in outcomes)
    summary = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
    print(f"{len(outcomes)} flight(s): {summary} [{total:.1f} s]" + (f"; wrote {args.junit}" if args.junit else ""))
    if args.update:
        return clikit.EXIT_INPUT if counts["error"] else clikit.EXIT_OK
    return max(o.exit_code for o in outcomes)


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
