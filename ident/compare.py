"""``palletrone-ident compare``: the paper's DOB against the estimators a reviewer would name, on the same flight.

    palletrone-ident compare [LOG] [--topics F] [--profile P] [--set K=V ...] [--estimators dob,kf,ukf,momentum]
                             [--json] [-o OUT.parquet] [--ignore-quality] [--debug]

Without LOG the bundled default flight is compared. Estimators: see :mod:`ident.estimators` (``dob``, ``kf``,
``kf-res-noise``, ``kf-vel-dob``, ``kf-vel-noise``, ``ukf``, ``ukf-dm``, ``momentum``). An estimator whose input stream
is missing gets an ``error`` naming the stream; the others still run. An ``imu`` with a degenerate time base (one
sample, every stamp equal, reversed, under 1 s) and a log failing a unit/frame quality check are refused with our
error, as ``palletrone-ident`` does (:mod:`ident.gate`; ``--ignore-quality`` runs the latter anyway).

Per estimator and channel (``fx``, ``fy``, ``fz`` N, ``tz`` N·m; body FRD; the human wrench of Eq. 8) the report
gives, over the flight after ``settle_s`` (0.5 s, the filters' start-up):

* ``rmse_N`` / ``rmse_Nm`` against ``human_wrench_truth`` (held onto the IMU stamps by linear interpolation), when
  the log has it (``"truth": true``);
* ``lag_s``: the delay of the estimate behind the truth at the cross-correlation peak (±0.5 s) of their rates
  (50 ms moving averages differentiated), for channels the truth moves (std >= 0.5 N / 0.1 N·m);
* ``bias_N`` / ``bias_Nm``: the mean estimate with cargo on board and no contact (``None`` when the flight has no
  such stretch); ``bias_no_contact_N`` / ``_Nm``: the same over every contact-free stretch;
* ``noise_N`` / ``noise_Nm``: the std of the estimate above 5 Hz (4th-order Butterworth, zero-phase) in the
  contact-free stretches;
* ``false_force_loading_N`` / ``_Nm``: the largest |estimate - truth| (|estimate| without truth) within 2 s after
  a cargo loading event;
* ``us_per_sample``: the estimator's own wall time per IMU sample (numba loops compiled before timing).

No contact: the truth's force < 0.3 N and torque < 0.1 N·m, 0.5 s away from any contact; without truth,
``ident.mass.quiet_mask`` on the DOB. Cargo: ``mass_truth`` (> m̄ + 0.1 kg; loading = a step up of >= 0.3 kg); without
it, the mass segments of ``ident.mass.identify_mass``. ``agreement``: every estimator's RMS difference from the
DOB (the reference) per channel — the comparison that remains when the log has no truth.

``disturbances``: stretches where the external wrench is not one a person at the handle makes — a force without the
moment about the CoM that ᴮp_h would give it (Eq. 2), e.g. a gust at the CoM, a tether, a cargo weight being set
down. On the reference estimator's ``[E_f, E_t]`` (0.1 s moving average, the static level of every cargo segment
removed): the handle moment ``m = (ᴮp_h - ᴮp_c) × E_f`` and the torque seen ``E_t`` in pitch and yaw (the person's own
twist is free in roll); flagged where |m| >= 0.5 N·m and the torque seen along ``m`` is below half of it, for at least
0.3 s.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import signal
from scipy.ndimage import uniform_filter1d

from palletrone_logs import FlightLog, clikit, load
from palletrone_logs.errors import PalletroneError
from palletrone_logs.samples import default_flight
from replay.params import Params, apply_overrides, load_profile

from .estimators import (
    DEFAULT_ESTIMATORS,
    ESTIMATORS,
    HUMAN_CHANNELS,
    EstimatorError,
    EstimatorOutput,
    FlightInputs,
    run_estimator,
    warm_up,
)

PROG = "palletrone-ident compare"
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FORCES = ("fx", "fy", "fz")
SETTLE_S = 0.5
CONTACT_FORCE_N, CONTACT_TORQUE_NM, CONTACT_GUARD_S = 0.3, 0.1, 0.5
LAG_MAX_S, LAG_SMOOTH_S = 0.5, 0.05
NOISE_HZ = 5.0
LOADING_WINDOW_S = 2.0
DIST_MOMENT_NM, DIST_SEEN, DIST_MIN_S, DIST_MERGE_S = 0.5, 0.5, 0.3, 0.2


@dataclass
class CompareResult:
    """``report``: the ``--json`` dict (see the module docstring). ``series``: one row per IMU sample, ``t_ns`` and
    ``<name>_fx``, ``<name>_fy``, ``<name>_fz`` (N), ``<name>_tz`` (N·m) per requested estimator (NaN for one that
    could not run), ``truth_*`` when the log has the truth; body FRD. ``outputs``: the estimators' own outputs."""

    report: dict[str, Any]
    series: pd.DataFrame
    outputs: dict[str, EstimatorOutput] = field(default_factory=dict)


# -- helpers -----------------------------------------------------------------------------------------------------------


def _dilate(mask: BoolArray, n: int) -> BoolArray:
    if n <= 0 or not mask.any():
        return mask.copy()
    return np.asarray(uniform_filter1d(mask.astype(float), 2 * n + 1, mode="nearest") > 1e-9)


def _runs(mask: BoolArray) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _per_channel(values: FloatArray, channels: Sequence[str]) -> dict[str, float | None]:
    return {c: _f(v) for c, v in zip(channels, values, strict=True)}


def _split(values: FloatArray) -> tuple[dict[str, float | None], dict[str, float | None]]:
    """(4,) fx fy fz tz -> ({fx, fy, fz}, {tz})."""
    return _per_channel(values[:3], FORCES), _per_channel(values[3:], ("tz",))


def _masked_mean(x: FloatArray, mask: BoolArray, min_n: int) -> FloatArray:
    if mask.sum() < min_n:
        return np.full(x.shape[1], np.nan)
    out: FloatArray = x[mask].mean(axis=0)
    return out


def _lag(est: FloatArray, truth: FloatArray, dt: float) -> float:
    """s, the shift of ``est`` behind ``truth`` (N,) at the cross-correlation peak within ±LAG_MAX_S."""
    k = max(1, round(LAG_SMOOTH_S / dt))  # rates of the 50 ms-smoothed signals: the peak is not a slow pulse's
    a = np.gradient(uniform_filter1d(est, k, mode="nearest"))
    b = np.gradient(uniform_filter1d(truth, k, mode="nearest"))
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or len(a) < 10:
        return float("nan")
    c = signal.correlate(a, b, mode="full", method="fft")
    lags = signal.correlation_lags(len(a), len(b), mode="full")
    keep = np.abs(lags) <= round(LAG_MAX_S / dt)
    return float(lags[keep][int(np.argmax(c[keep]))] * dt)


def _highpass_std(x: FloatArray, mask: BoolArray, fs: float, min_n: int) -> FloatArray:
    if mask.sum() < min_n or fs <= 4 * NOISE_HZ or len(x) < 64:
        return np.full(x.shape[1], np.nan)
    sos = signal.butter(4, NOISE_HZ, "highpass", fs=fs, output="sos")
    hp = signal.sosfiltfilt(sos, np.nan_to_num(x), axis=0)
    out: FloatArray = hp[mask].std(axis=0)
    return out


# -- contact, cargo ----------------------------------------------------------------------------------------------------


def _truth(log: FlightLog, t: NDArray[np.int64]) -> FloatArray | None:
    if "human_wrench_truth" not in log:
        return None
    s = log["human_wrench_truth"]
    if not s.has(*HUMAN_CHANNELS) or len(s) < 2:
        return None
    st = np.asarray(s.t_ns)
    return np.column_stack([np.interp(t, st, s[c]) for c in HUMAN_CHANNELS])


def _cargo(log: FlightLog, params: Params, inp: FlightInputs, t_s: FloatArray,
           warnings: list[str]) -> tuple[BoolArray, list[float], str]:
    """(cargo on board (N,), loading event times s, source)."""
    m_bar = params.nominal.mass
    if "mass_truth" in log and log["mass_truth"].has("mass") and len(log["mass_truth"]):
        s = log["mass_truth"]
        st, m = np.asarray(s.t_ns), s["mass"]
        idx = np.clip(np.searchsorted(st, inp.t_ns, side="right") - 1, 0, len(st) - 1)
        steps = np.flatnonzero(np.diff(m) >= 0.3)
        loads = [float((st[i + 1] - inp.t_ns[0]) * 1e-9) for i in steps]
        return m[idx] > m_bar + 0.1, loads, "mass_truth"
    try:
        from .mass import identify_mass

        res = identify_mass(log, params)
    except (PalletroneError, ValueError, np.linalg.LinAlgError) as err:
        warnings.append(f"cargo unknown (mass identification failed: {err})")
        return np.zeros(len(t_s), dtype=bool), [], "none"
    cargo = np.zeros(len(t_s), dtype=bool)
    events: list[float] = []
    prev = None
    for seg in res.segments:
        inside = (t_s >= seg.t_start_s) & (t_s <= seg.t_end_s)
        cargo |= inside & (seg.mass_kg > m_bar + 0.3)
        if prev is not None and seg.mass_kg - prev >= 0.3:
            events.append(float(seg.t_start_s))
        prev = seg.mass_kg
    return cargo, events, "identified"


def _no_contact(truth: FloatArray | None, dob: EstimatorOutput | None, inp: FlightInputs) -> tuple[BoolArray, str]:
    guard = round(CONTACT_GUARD_S / inp.dt)
    if truth is not None:
        busy = (np.linalg.norm(truth[:, :3], axis=1) > CONTACT_FORCE_N) | (np.abs(truth[:, 3]) > CONTACT_TORQUE_NM)
        return ~_dilate(busy, guard), "truth"
    if dob is None:
        return np.zeros(inp.n, dtype=bool), "none"
    from .mass import FlightSignals, quiet_mask

    t_s = (inp.t_ns - inp.t_ns[0]) * 1e-9
    sig = FlightSignals(inp.t_ns, t_s, inp.f_imu, inp.gyro, dob.wrench, dob.wrench[:, :3], dob.wrench[:, 3:],
                        inp.wrench_source, inp.dt)
    return quiet_mask(sig, inp.handle_arm, 1.5, 0.5), "dob"


# -- disturbance attribution -------------------------------------------------------------------------------------------


def disturbances(out: EstimatorOutput, inp: FlightInputs, quiet: BoolArray, events_s: list[float],
                 t_s: FloatArray) -> list[dict[str, Any]]:
    """Stretches of an external wrench inconsistent with a push at the handle (see the module docstring)."""
    n = len(t_s)
    k = max(1, round(0.1 / inp.dt))
    w = uniform_filter1d(out.wrench, k, axis=0, mode="nearest")
    edges = [0, *[int(np.searchsorted(t_s, e)) for e in events_s], n]
    base = np.zeros_like(w)
    for a, b in itertools.pairwise(edges):
        if b <= a:
            continue
        q = np.flatnonzero(quiet[a:b]) + a
        base[a:b] = np.median(w[q] if len(q) >= k else w[a:b], axis=0)
    d = w - base
    f, tq = d[:, :3], d[:, 3:]
    m = np.cross(inp.handle_vector, f)  # Eq. (2): the moment a force at the handle has about the CoM
    m_yz, t_yz = m[:, 1:], tq[:, 1:]  # pitch and yaw: the person's own twist is free only in roll (and yaw, lumped)
    mag = np.linalg.norm(m_yz, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        seen = np.einsum("ij,ij->i", t_yz, m_yz) / mag**2  # fraction of the handle moment the torque shows
    flag = (mag >= DIST_MOMENT_NM) & (seen < DIST_SEEN) & (t_s >= SETTLE_S)
    gap = round(DIST_MERGE_S / inp.dt)
    flag = ~_dilate(~_dilate(flag, gap // 2), gap // 2)  # close short gaps
    spans = []
    for a, b in _runs(flag):
        if (b - a) * inp.dt < DIST_MIN_S:
            continue
        peak = int(a + np.argmax(np.linalg.norm(f[a:b], axis=1)))
        spans.append({
            "t_start_s": float(t_s[a]), "t_end_s": float(t_s[b - 1]), "duration_s": float((b - a) * inp.dt),
            "peak_force_N": float(np.linalg.norm(f[peak])), "force_at_peak_N": [float(x) for x in f[peak]],
            "handle_moment_Nm": float(np.median(mag[a:b])),
            "torque_seen_fraction": float(np.median(seen[a:b])),
            "source": out.name,
            "reason": "force without the moment about the CoM a push at the handle p_h would give (Eq. 2)",
        })
    return spans


# -- the comparison ----------------------------------------------------------------------------------------------------


def compare_flight(log: FlightLog, params: Params, estimators: Sequence[str] = DEFAULT_ESTIMATORS, *,
                   settle_s: float = SETTLE_S, ignore_quality: bool = False,
                   quality_checked: bool = False) -> CompareResult:
    """Run ``estimators`` on ``log`` and compare them (see the module docstring for every figure).

    A degenerate ``imu`` time base, or a log failing a unit/frame quality check (unless ``ignore_quality``: then the
    failed checks are warnings of the report), is refused with our error (:func:`ident.gate.check_inputs`;
    ``quality_checked``: the caller has gated the log already)."""
    from .gate import check_inputs, drop_degenerate

    names = list(dict.fromkeys(estimators))
    unknown = [e for e in names if e not in ESTIMATORS]
    if unknown or not names:
        raise EstimatorError(f"unknown estimator(s) {', '.join(map(repr, unknown)) or '(none given)'}; choose from "
                             f"{', '.join(ESTIMATORS)}")
    warnings: list[str] = check_inputs(log, params, "the estimator comparison", ignore_quality=ignore_quality,
                                       quality_checked=quality_checked)
    # a stream whose stamps are all equal or reversed is left out (the estimators needing it say so), with a warning
    log, dropped = drop_degenerate(log, ("pose", "velocity", "wrench_cmd", "actuators", "human_wrench_truth",
                                         "mass_truth"))
    warnings += dropped
    inp = FlightInputs(log, params)
    t0 = time.perf_counter()
    warm_up()
    compile_s = time.perf_counter() - t0
    outputs: dict[str, EstimatorOutput] = {}
    errors: dict[str, str] = {}
    for name in names:
        try:
            outputs[name] = run_estimator(name, inp)
        except (PalletroneError, ValueError, np.linalg.LinAlgError) as err:
            errors[name] = str(err) if isinstance(err, PalletroneError) else f"{name} failed: {err}"
    report: dict[str, Any] = {"file": inp.source, "truth": False, "estimators": {}, "disturbances": [],
                              "compile_s": compile_s, "settle_s": settle_s}
    if not outputs:  # nothing ran (e.g. no usable imu): the errors are the report
        report["estimators"] = {n: _failed(errors[n]) for n in names}
        report["warnings"] = warnings
        return CompareResult(report, pd.DataFrame({"t_ns": np.zeros(0, dtype=np.int64)}), outputs)

    t = inp.t_ns
    t_s = (t - t[0]) * 1e-9
    dt, fs = inp.dt, 1.0 / inp.dt
    truth = _truth(log, t)
    dob = outputs.get("dob")
    if dob is None and truth is None:
        try:
            dob = run_estimator("dob", inp)
        except (PalletroneError, ValueError) as err:
            warnings.append(f"no DOB for the contact-free stretches: {err}")
    quiet, contact_source = _no_contact(truth, dob, inp)
    cargo, events, cargo_source = _cargo(log, params, inp, t_s, warnings)
    valid = t_s >= settle_s
    nc = quiet & valid
    min_n = max(2, round(0.2 / dt))

    per: dict[str, Any] = {}
    for name in names:
        if name in errors:
            per[name] = _failed(errors[name])
            continue
        o = outputs[name]
        h = o.human
        entry: dict[str, Any] = {"error": None}
        if truth is not None:
            resid = h - truth
            entry["rmse_N"], entry["rmse_Nm"] = _split(np.sqrt(np.mean(resid[valid] ** 2, axis=0)))
            lags = []
            for j in range(4):
                moving = np.std(truth[valid, j]) >= (0.5 if j < 3 else 0.1)
                lags.append(_lag(h[valid, j], truth[valid, j], dt) if moving else float("nan"))
            entry["lag_s"] = _per_channel(np.array(lags), HUMAN_CHANNELS)
        else:
            entry["rmse_N"], entry["rmse_Nm"] = _split(np.full(4, np.nan))
            entry["lag_s"] = _per_channel(np.full(4, np.nan), HUMAN_CHANNELS)
        entry["bias_N"], entry["bias_Nm"] = _split(_masked_mean(h, nc & cargo, min_n))
        entry["bias_no_contact_N"], entry["bias_no_contact_Nm"] = _split(_masked_mean(h, nc, min_n))
        entry["noise_N"], entry["noise_Nm"] = _split(_highpass_std(h, nc, fs, min_n))
        if events:
            ref = h - truth if truth is not None else h
            peaks = np.zeros(4)
            for e in events:
                win = (t_s >= e) & (t_s <= e + LOADING_WINDOW_S)
                if win.any():
                    peaks = np.maximum(peaks, np.abs(ref[win]).max(axis=0))
            entry["false_force_loading_N"], entry["false_force_loading_Nm"] = _split(peaks)
        else:
            entry["false_force_loading_N"], entry["false_force_loading_Nm"] = None, None
        entry["us_per_sample"] = o.us_per_sample
        entry["seconds"] = o.seconds
        entry["notes"] = o.notes
        per[name] = entry
    report["estimators"] = per
    report["truth"] = truth is not None

    ref_name = "dob" if "dob" in outputs else next(iter(outputs))
    agree: dict[str, Any] = {}
    for name, o in outputs.items():
        if name == ref_name:
            continue
        diff = o.human[valid] - outputs[ref_name].human[valid]
        rf, rt = _split(np.sqrt(np.mean(diff**2, axis=0)))
        agree[name] = {"rms_diff_N": rf, "rms_diff_Nm": rt}
    report["agreement"] = {"reference": ref_name, "estimators": agree}
    dist_src = dob if dob is not None else outputs[ref_name]
    report["disturbances"] = disturbances(dist_src, inp, quiet, events, t_s)
    report.update({
        "samples": len(t), "duration_s": float(t_s[-1]), "wrench_source": inp.wrench_source,
        "contact_source": contact_source, "no_contact_s": float(nc.sum() * dt),
        "cargo": {"source": cargo_source, "on_board_s": float(cargo.sum() * dt), "loading_events_s": events},
        "warnings": warnings,
    })

    del inp  # its signals on the IMU stamps (~0.15 GB on a 10-minute 1 kHz flight) are not needed any more
    cols: dict[str, Any] = {"t_ns": t}
    for name in names:
        h = outputs[name].human if name in outputs else np.full((len(t), 4), np.nan)
        for j, c in enumerate(HUMAN_CHANNELS):
            cols[f"{name}_{c}"] = h[:, j]
    if truth is not None:
        for j, c in enumerate(HUMAN_CHANNELS):
            cols[f"truth_{c}"] = truth[:, j]
    # the table's columns are the estimates themselves (views): not a second copy of every estimate
    return CompareResult(report, pd.DataFrame(cols, copy=False), outputs)


def _failed(message: str) -> dict[str, Any]:
    none_f = dict.fromkeys(FORCES)
    return {"error": message, "rmse_N": none_f, "rmse_Nm": {"tz": None}, "lag_s": dict.fromkeys(HUMAN_CHANNELS),
            "bias_N": none_f, "bias_Nm": {"tz": None}, "noise_N": none_f, "noise_Nm": {"tz": None},
            "us_per_sample": None}


# -- command line ------------------------------------------------------------------------------------------------------


def jsonable(obj: Any) -> Any:
    """The report with NaN / inf as ``None`` and numpy scalars as Python numbers (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def format_report(rep: dict[str, Any]) -> str:
    """The text report: one line per estimator, then the disturbances."""
    lines = [f"{rep['file']}: {rep.get('samples', 0)} samples, {_fmt(rep.get('duration_s'), '.1f')} s, truth "
             f"{'yes' if rep['truth'] else 'no'}, applied wrench from {rep.get('wrench_source', '-')}"]
    head = "  {:<13} {:>22} {:>8} {:>22} {:>22} {:>8}".format(
        "estimator", "RMSE fx/fy/fz N", "tz N·m", "lag fx/fy/fz/tz ms", "bias cargo fx/fy/fz N", "µs/samp")
    lines.append(head)
    agree = rep.get("agreement", {}).get("estimators", {})
    for name, e in rep["estimators"].items():
        if e.get("error"):
            lines.append(f"  {name:<13} error: {e['error']}")
            continue
        rm = "/".join(_fmt(e["rmse_N"][c]) for c in FORCES)
        lag = "/".join(_fmt(None if e["lag_s"][c] is None else 1e3 * e["lag_s"][c], ".0f") for c in HUMAN_CHANNELS)
        bias = "/".join(_fmt(e["bias_N"][c]) for c in FORCES)
        line = f"  {name:<13} {rm:>22} {_fmt(e['rmse_Nm']['tz']):>8} {lag:>22} {bias:>22} " \
               f"{_fmt(e['us_per_sample'], '.2f'):>8}"
        if not rep["truth"] and name in agree:
            line += "  vs " + rep["agreement"]["reference"] + " " + "/".join(
                _fmt(agree[name]["rms_diff_N"][c]) for c in FORCES) + " N"
        lines.append(line)
    for d in rep["disturbances"]:
        lines.append(f"  disturbance {d['t_start_s']:.2f}-{d['t_end_s']:.2f} s: {d['peak_force_N']:.1f} N, torque "
                     f"seen {100 * d['torque_seen_fraction']:.0f} % of the handle moment ({d['reason']})")
    ev = rep.get("cargo", {}).get("loading_events_s") or []
    if ev:
        lines.append("  cargo loading at " + ", ".join(f"{e:.2f} s" for e in ev) + f" ({rep['cargo']['source']})")
    for w in rep.get("warnings", []):
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Compare the DOB with Kalman, UKF and momentum estimators.")
    p.add_argument("log", nargs="?", help="flight log (default: the bundled sample flight)")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map")
    p.add_argument("--profile", default="paper", help="parameter profile (the controller's nominal values)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS),
                   help=f"comma-separated, from {', '.join(ESTIMATORS)} (default {','.join(DEFAULT_ESTIMATORS)})")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    p.add_argument("-o", "--output", metavar="OUT.parquet", help="every estimator's time series")

    clikit.add_ignore_quality(p)
    clikit.add_debug(p)
    return p


def handle(args: argparse.Namespace) -> int:
    from palletrone_logs.errors import OutputError
    from palletrone_logs.outputs import check_output
    from palletrone_logs.tabular import write_parquet
    from palletrone_logs.writers import atomic_path

    names = [s.strip() for s in args.estimators.split(",") if s.strip()]
    target = Path(args.output) if args.output else None
    if target is not None and target.suffix.lower() != ".parquet":
        raise OutputError(target, "compare writes .parquet")
    path = Path(args.log) if args.log else default_flight()
    inputs = [path, args.topics, args.profile]
    if target is not None:  # before the work: never a directory, never the input itself
        check_output(target, inputs=inputs)
    params = apply_overrides(load_profile(args.profile), args.set or [])
    res = compare_flight(load(path, args.topics), params, names, ignore_quality=args.ignore_quality)
    rep = jsonable(res.report)
    if target is not None:
        with atomic_path(target, inputs=inputs) as tmp:
            write_parquet(res.series, tmp)
        print(f"wrote {target}: {len(res.series)} rows, {len(res.series.columns)} columns",
              file=sys.stderr if args.json else sys.stdout)
    print(json.dumps(rep, indent=2) if args.json else format_report(rep))
    return clikit.EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
