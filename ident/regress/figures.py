"""The regression's figures of a flight: the replay, the identification and the comparison run on it
(:func:`flight_figures`), flattened into named :class:`Figure` s, each with its unit and tolerance
(:data:`TOLERANCES`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from palletrone_logs import FlightLog, PalletroneError
from replay.params import Params

PROG = "palletrone-ident regress"
FORMAT = 1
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

