"""``palletrone-ident``: what the vehicle really weighed and how it responded, from a recorded flight.

    palletrone-ident [LOG] [--topics F] [--profile NAME] [--set K=V ...] [--json] [--ignore-quality]
    palletrone-ident batch PATH... -o results.parquet [--jobs N] [--dask-scheduler ADDRESS] [--force]
    palletrone-ident compare LOG [--topics F] [--estimators dob,kf,ukf,momentum] [--json] [-o OUT.parquet]

Without LOG the bundled default flight is identified. Times in the report are seconds from the first IMU sample.
A log with a degenerate time base, or one that fails a unit/frame quality check, is refused (exit 2, one line naming
the file and the check; ``--ignore-quality`` runs it anyway, the failed checks in ``warnings``), and a figure no such
vehicle can have is ``null`` with a warning, never a number (:mod:`ident.gate`).
The sub-commands live in their own modules (``ident.batch``, ``ident.compare``); this module dispatches to them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from palletrone_logs import clikit, load
from palletrone_logs.samples import default_flight
from replay.params import apply_overrides, load_profile

PROG = "palletrone-ident"


def identify(log: Any, params: Any, *, ignore_quality: bool = False) -> dict[str, Any]:
    """The ``--json`` report of a loaded flight (see the README for the keys).

    A degenerate time base, or a log failing a unit/frame quality check (unless ``ignore_quality``: then the failed
    checks are warnings), is refused with our error (:mod:`ident.gate`); implausible figures are ``None``."""
    return identify_details(log, params, ignore_quality=ignore_quality)[0]


def identify_details(log: Any, params: Any, *, ignore_quality: bool = False,
                     quality_checked: bool = False) -> tuple[dict[str, Any], Any, Any]:
    """:func:`identify`'s report, and the ``FlightSignals`` and ``MassResult`` (recursive estimate, per-sample bins)
    it was computed from, for callers that show more than the report (the review). ``quality_checked``: the caller
    has run the quality gate already (see :func:`ident.gate.check_inputs`)."""
    from replay.sanitize import clean_log

    from .gate import check_inputs, withhold_implausible
    from .inertia import identify_inertia
    from .mass import flight_signals, identify_mass

    quality_warnings = check_inputs(log, params, "identification", ignore_quality=ignore_quality,
                                    quality_checked=quality_checked)
    # NaN/inf samples held, repeated or backward stamps dropped, each said in the warnings (a zero time step would
    # otherwise divide a derivative by zero)
    used = ("imu", "wrench_cmd", "actuators", "pose", "velocity", "human_wrench_truth", "mass_truth")
    log, input_warnings = clean_log(log, used, monotonic=used)
    input_warnings = [*quality_warnings, *input_warnings]
    sig = flight_signals(log, params)
    mass = identify_mass(log, params, sig)
    inertia = [identify_inertia(log, params, sig, mass, i) for i in range(len(mass.segments))]
    out = mass.to_json()
    out["inertia"] = inertia[0].to_json()  # the first mass segment; every segment's below
    out["inertia_by_segment"] = [i.to_json() for i in inertia]
    out["handle_arm_source"] = mass.handle_arm_source
    out["wrench_source"] = sig.wrench_source
    warnings = [*input_warnings, *mass.warnings]
    for i, r in enumerate(inertia):
        for axis, ok in zip("xyz", r.identifiable, strict=True):
            if not ok:
                warnings.append(f"inertia J_{axis}{axis} (segment {i}) not identifiable: excitation SNR "
                                f"{r.excitation_snr['xyz'.index(axis)]:.1f} (needs >= 5), condition number "
                                f"{r.condition_number:.0f}")
    from .frf import frequency_response, frf_json

    frf = frequency_response(log, params, mass.segments[0].mass_kg)
    out["frf"] = frf_json(frf)
    if not frf["fidelity"]["points"]:
        warnings.append("frequency response: " + frf["fidelity"]["note"])
    from .admittance import rendered_admittance

    adm = rendered_admittance(log, params, mass.segments[0].mass_kg)
    out["rendered_admittance"] = adm
    for ch, e in adm["channels"].items():
        if not e["identifiable"] and "did not act" not in e["reason"]:
            warnings.append(f"rendered admittance ({ch}) not identifiable: {e['reason']}")
    warnings += withhold_implausible(out, params)  # a figure no such vehicle can have is None, never a number
    out["warnings"] = warnings
    return out, sig, mass


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj


def _f(x: float | None, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def format_report(path: Path, rep: dict[str, Any]) -> str:
    lines = [f"{path}: {len(rep['mass_segments'])} mass segment(s), applied wrench from {rep['wrench_source']}"]
    for i, seg in enumerate(rep["mass_segments"]):
        routes = ", ".join(f"{k} {_f(v[i]['mass_kg'])}" for k, v in rep["mass_methods"].items())
        lines.append(f"  {seg['t_start_s']:7.2f}-{seg['t_end_s']:7.2f} s  mass {_f(seg['mass_kg'])} ± "
                     f"{_f(seg['mass_std_kg'])} kg  ({routes})")
    for i, com in enumerate(rep["com_offset_by_segment"]):
        if com:
            lines.append(f"  CoM offset (x, y), segment {i}: ({_f(com[0], '.4f')}, {_f(com[1], '.4f')}) m")
    arm = rep["handle_arm_m"]
    lines.append(f"  handle arm x_h - x_c: {'-' if arm is None else f'{arm:.3f} m'} ({rep['handle_arm_source']})")
    for i, inr in enumerate(rep["inertia_by_segment"]):
        js = ", ".join(("implausible" if bad else "not identifiable") if j is None else _f(j)
                       for j, bad in zip(inr["J_diag"], inr.get("implausible", [False] * 3), strict=True))
        cz = inr.get("com_z_m")
        height = "" if cz is None else f"; CoM height {cz:+.3f} m fitted with J"
        lines.append(f"  inertia diag(J), segment {i}: [{js}] kg·m² (torque from {inr['torque_source']}{height})")
    fid = rep["frf"]["fidelity"]
    if fid.get("points"):
        lines.append(f"  pHRI fidelity (x, {fid['band_hz'][0]:.2f}-{fid['band_hz'][1]:.2f} Hz, coherence >= 0.8): "
                     f"{_f(fid['mag_dev_db_rms'], '.2f')} dB / {_f(fid['phase_dev_deg_rms'], '.1f')} deg RMS from the "
                     f"nominal Eq. (11); {_f(fid['model_mag_dev_db_rms'], '.2f')} dB from the model Eq. (10)")
    adm = rep.get("rendered_admittance", {})
    for ch, e in adm.get("channels", {}).items():
        if e.get("identifiable"):
            unit = ("kg·m²", "N·m·s/rad") if ch == "yaw" else ("kg", "N·s/m")
            model = (f"; Eq. (10) predicts {_f(e['model_M'], '.1f')} / {_f(e['model_D'], '.1f')}"
                     if "model_M" in e else "")
            lines.append(f"  rendered admittance {ch}: M {_f(e['M'], '.2f')} ± {_f(e['M_std'], '.2f')} {unit[0]}, "
                         f"D {_f(e['D'], '.2f')} ± {_f(e['D_std'], '.2f')} {unit[1]} (designed {e['designed_M']:g} / "
                         f"{e['designed_D']:g}{model}; fit r² {_f(e['r2'], '.2f')})")
    for w in rep["warnings"]:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Identify mass, cargo events, CoM, handle arm and inertia.")
    p.add_argument("log", nargs="?", help="flight log (default: the bundled sample flight)")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map")
    p.add_argument("--profile", default="paper", help="parameter profile (the controller's nominal values)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--json", action="store_true")
    clikit.add_ignore_quality(p)
    clikit.add_debug(p)
    return p


def handle(args: argparse.Namespace) -> int:
    path = Path(args.log) if args.log else default_flight()
    params = apply_overrides(load_profile(args.profile), args.set or [])
    rep = _jsonable(identify(load(path, args.topics), params, ignore_quality=args.ignore_quality))
    print(json.dumps(rep, indent=2) if args.json else format_report(path, rep))
    return clikit.EXIT_OK


SUBCOMMANDS = {"batch": "ident.batch", "compare": "ident.compare"}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in SUBCOMMANDS:
        # A path literally named "batch" or "compare" can be given as ./batch.
        import importlib

        module = importlib.import_module(SUBCOMMANDS[args[0]])
        return int(module.main(args[1:]))
    return clikit.run(PROG, build_parser(), handle, args)


if __name__ == "__main__":
    sys.exit(main())
