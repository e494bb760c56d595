"""``palletrone-ident``: what the vehicle really weighed and how it responded, from a recorded flight.

    palletrone-ident [LOG] [--topics F] [--profile NAME] [--set K=V ...] [--json] [--ignore-quality]
    palletrone-ident batch PATH... -o results.parquet [--review OUT.rrd] [--jobs N] [--dask-scheduler ADDRESS]
                           [--force]
    palletrone-ident compare LOG [--topics F] [--estimators dob,kf,ukf,momentum,dob-id,zero-phase,kf-rts] [--json]
                             [-o OUT.parquet]
    palletrone-ident regress PATH... [--baselines DIR] [--update] [--junit OUT.xml]

Without LOG the bundled default flight is identified. Times in the report are seconds from the first IMU sample.
A log with a degenerate time base, or one that fails a unit/frame quality check, is refused (exit 2, one line naming
the file and the check; ``--ignore-quality`` runs it anyway, the failed checks in ``warnings``), and a figure no such
vehicle can have is ``null`` with a warning, never a number (:mod:`ident.gate`).
The sub-commands live in their own modules (``ident.batch``, ``ident.compare``, ``ident.regress``); this module
dispatches to them, and ``--help`` lists them (:data:`SUBCOMMANDS`).
The identification itself is :mod:`ident.report` (:func:`~ident.report.identify_flight`, a typed
:class:`~ident.report.FlightReport`); this module only turns its ``to_json()`` into text or strict JSON
(:func:`palletrone_logs.clikit.dumps`). ``identify`` and ``identify_details`` are re-exported from there.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from palletrone_logs import clikit, load
from palletrone_logs.samples import default_flight
from replay.params import load_params

from .report import identify as identify  # re-exported: ``from ident.cli import identify`` keeps working
from .report import identify_details as identify_details
from .report import identify_flight

PROG = "palletrone-ident"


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
    hw = rep.get("human_wrench")
    if hw:
        lines.append(f"  human wrench ({hw['label']}) over {hw['contacts']} contact span(s), {hw['contact_s']:.1f} s"
                     f"{_excluded(hw)}: {_pushes(hw)}")
    dyn = rep.get("actuator_dynamics")
    if dyn:
        lines.append(f"  actuator lag + dead time per channel (from {dyn['source']}): {_lags(dyn['channels'])}")
    for w in rep["warnings"]:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def _lags(channels: dict[str, Any]) -> str:
    """``fx 50.1 ± 0.3 + 0.0 ± 0.2 ms, …``; a channel that is not identifiable says so, never a number."""
    parts = []
    for ch, c in channels.items():
        if c.get("identifiable") and c.get("tau_s") is not None and c.get("dead_time_s") is not None:
            parts.append(f"{ch} {c['tau_s'] * 1e3:.1f} ± {_f(_ms(c.get('tau_std_s')), '.1f')} + "
                         f"{c['dead_time_s'] * 1e3:.1f} ± {_f(_ms(c.get('dead_time_std_s')), '.1f')} ms")
        else:
            parts.append(f"{ch} not identifiable")
    return ", ".join(parts)


def _excluded(hw: dict[str, Any]) -> str:
    return f" ({hw['excluded_s']:.1f} s flagged or disturbed left out)" if hw.get("excluded_s") else ""


def _pushes(hw: dict[str, Any]) -> str:
    """``fx peak 12.0 N at 1.86 s, impulse 81.1 N·s, mean 7.58 N; …`` (``-`` where not computed)."""
    parts = []
    for ch in ("fx", "fy", "fz", "tz"):
        a = hw.get(ch) or {}
        u, i = ("N·m", "N·m·s") if ch == "tz" else ("N", "N·s")
        k, ki = ("Nm", "Nms") if ch == "tz" else ("N", "Ns")
        parts.append(f"{ch} peak {_f(a.get(f'peak_{k}'), '.1f')} {u} at {_f(a.get('peak_t_s'), '.2f')} s, impulse "
                     f"{_f(a.get(f'impulse_{ki}'), '.1f')} {i}, mean {_f(a.get(f'mean_push_{k}'), '.2f')} {u}")
    return "; ".join(parts)


def _ms(x: float | None) -> float | None:
    return None if x is None else 1e3 * x


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Identify mass, cargo events, CoM, handle arm and inertia.",
                                usage=f"%(prog)s [-h] [LOG] [options]\n       %(prog)s {{{','.join(SUBCOMMANDS)}}} ...",
                                epilog=clikit.subcommands_epilog(PROG, {k: v[1] for k, v in SUBCOMMANDS.items()}),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    clikit.add_log(p)
    clikit.add_topics(p)
    clikit.add_profile(p)
    p.add_argument("--json", action="store_true")
    clikit.add_ignore_quality(p)
    clikit.add_debug(p)
    return p


def handle(args: argparse.Namespace) -> int:
    path = Path(args.log) if args.log else default_flight()
    params = load_params(args.profile, args.set)
    report = identify_flight(load(path, args.topics), params, ignore_quality=args.ignore_quality)
    rep = clikit.jsonable(report.to_json())  # NaN (not computed) as None: "-" in text, null in JSON
    print(clikit.dumps(rep) if args.json else format_report(path, rep))
    return clikit.EXIT_OK


SUBCOMMANDS = {
    "batch": ("ident.batch", "identify every flight under PATHs into one table (Parquet), a trend plot, a recording"),
    "compare": ("ident.compare", "the DOB against Kalman filters, a UKF, a momentum observer and post-flight "
                                 "estimators on one flight"),
    "regress": ("ident.regress", "replay, identify and compare flights against stored baselines (exit 1 when a "
                                 "figure moved)"),
}
"""The sub-commands: name -> (module with a ``main(argv)``, the one line ``--help`` shows)."""



def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in SUBCOMMANDS:
        # A path literally named "batch", "compare" or "regress" can be given as ./batch.
        import importlib

        module = importlib.import_module(SUBCOMMANDS[args[0]][0])
        return int(module.main(args[1:]))
    return clikit.run(PROG, build_parser(), handle, args)


if __name__ == "__main__":
    sys.exit(main())
