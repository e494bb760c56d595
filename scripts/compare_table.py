"""Regenerate the README's DOB-vs-alternatives table: ``ident.compare.compare_flight`` on every bundled sample
flight, one markdown table (to stdout, or ``-o FILE``).

Per flight and estimator: RMSE against ``human_wrench_truth`` (fx, fy, fz N; tz N·m), the lag of fx behind the truth,
the vertical bias with cargo and no contact, the noise above 5 Hz in the contact-free stretches, the largest false
vertical force within 2 s of a cargo loading, the compute time per sample; for a log without truth (the lab bag),
the RMS difference from the DOB instead. A last column lists the flagged disturbances (force without the matching
handle moment). ``-`` = not applicable (no truth, no cargo, no loading, or the estimator could not run: its reason
is listed under the table).

    .venv/bin/python scripts/compare_table.py [-o table.md | --readme README.md] [--estimators dob,kf,...]
        [--flights a.mcap,b.bag]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, add_readme_option, publish_table  # noqa: E402
from ident.compare import compare_flight, jsonable  # noqa: E402
from ident.estimators import ESTIMATORS  # noqa: E402
from palletrone_logs import load  # noqa: E402
from palletrone_logs.samples import sample_path  # noqa: E402
from replay.params import load_profile  # noqa: E402

FLIGHTS = ("exp1-4dof.mcap", "exp2-pulley.mcap", "exp3-cargo.mcap", "ident-excitation.mcap", "wind-gust.mcap",
           "lab-2023-10-17.bag")
PACKAGES = ("palletrone_logs", "replay", "ident")
README_BLOCK = "compare-table"
DEFAULT = ("dob", "kf", "kf-res-noise", "kf-vel-dob", "kf-vel-noise", "ukf", "ukf-dm", "momentum", "dob-id",
           "zero-phase", "kf-rts")


def _n(x: float | None, spec: str = ".2f", scale: float = 1.0) -> str:
    return "-" if x is None else format(scale * x, spec)


def table(flights: list[str], estimators: list[str]) -> str:
    params = load_profile("paper")
    rows = ["| flight | estimator | RMSE fx / fy / fz (N) | RMSE tz (N·m) | lag fx (ms) | bias fz, cargo (N) | "
            "noise fx (N) | false fz at loading (N) | µs/sample | disturbances flagged |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    errors: list[str] = []
    for f in flights:
        rep: dict[str, Any] = jsonable(compare_flight(load(sample_path(f)), params, estimators).report)
        dist = "; ".join(f"{d['t_start_s']:.1f}–{d['t_end_s']:.1f} s" for d in rep["disturbances"]) or "none"
        agree = rep.get("agreement", {}).get("estimators", {})
        failed = {e["error"] for e in rep["estimators"].values() if e["error"]}
        if len(failed) == 1 and all(e["error"] for e in rep["estimators"].values()):  # one reason for all: one row
            errors.append(f"`{f}` / every estimator: {failed.pop().replace(str(ROOT) + '/', '')}")
            rows.append(f"| `{f}` | all | could not run | | | | | | | - |")
            continue
        for i, (name, e) in enumerate(rep["estimators"].items()):
            label = f"`{f}`" if i == 0 else ""
            dcol = dist if i == 0 else ""
            if e["error"]:
                errors.append(f"`{f}` / {name}: {e['error'].replace(str(ROOT) + '/', '')}")
                rows.append(f"| {label} | {name} | could not run | | | | | | | {dcol} |")
                continue
            if rep["truth"]:
                rm = " / ".join(_n(e["rmse_N"][c]) for c in ("fx", "fy", "fz"))
                rt = _n(e["rmse_Nm"]["tz"])
            elif name in agree:
                rm = "Δdob " + " / ".join(_n(agree[name]["rms_diff_N"][c]) for c in ("fx", "fy", "fz"))
                rt = "Δdob " + _n(agree[name]["rms_diff_Nm"]["tz"])
            else:
                rm, rt = "(reference)", ""
            ff = e.get("false_force_loading_N") or {}
            rows.append(f"| {label} | {name} | {rm} | {rt} | {_n(e['lag_s']['fx'], '.0f', 1e3)} | "
                        f"{_n(e['bias_N']['fz'])} | {_n(e['noise_N']['fx'], '.3f')} | {_n(ff.get('fz'))} | "
                        f"{_n(e['us_per_sample'], '.2f')} | {dcol} |")
    out = "\n".join(rows)
    if errors:
        out += "\n\nCould not run:\n\n" + "\n".join(f"- {e}" for e in errors)
    return out + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", type=Path, help="write the table here (default: stdout)")
    add_readme_option(ap)
    ap.add_argument("--estimators", default=",".join(DEFAULT), help=f"from {', '.join(ESTIMATORS)}")
    ap.add_argument("--flights", default=",".join(FLIGHTS), help="sample flights (names in sample_logs/)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    prov = Provenance.start(__file__, argv, PACKAGES)
    text = table([s for s in args.flights.split(",") if s], [s for s in args.estimators.split(",") if s])
    prov.finish()
    publish_table(args, README_BLOCK, prov, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
