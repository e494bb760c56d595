"""Regenerate the README's post-flight table (issue 15's "Done when"): the post-flight estimates (``dob-id``,
``zero-phase``, ``kf-rts``) against the on-board DOB on the sample flights and on flights re-simulated with other
masses, rates and cargo events, each with and without its ``actuators`` stream, and on random flights
(:mod:`replay.randomflight`) whose only forces are the person's and the cargo's.

Per flight: the human-force RMSE against ``human_wrench_truth`` (fx / fy / fz, N; ``ident.compare``, after its
0.5 s settling, flagged samples included) of the DOB and of each post-flight estimate, the change of the force
vector's RMSE (``sqrt(fx² + fy² + fz²)``) against the DOB's, and the smoothers' largest lag on a moving force channel
and on tz, in samples. "cargo": the true mass (``mass_truth``) differs from the nominal by >= 0.3 kg somewhere in the
flight.

    .venv/bin/python scripts/postflight_table.py [-o table.md | --readme README.md] [--random N]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, add_readme_option, publish_table  # noqa: E402
from ident.compare import compare_flight, jsonable  # noqa: E402
from palletrone_logs import FlightLog, load  # noqa: E402
from palletrone_logs.samples import sample_path  # noqa: E402
from replay.params import Params, apply_overrides, load_profile  # noqa: E402
from replay.scenarios import get_scenario  # noqa: E402
from replay.simlog import run_scenario, to_flight_log  # noqa: E402

PACKAGES = ("palletrone_logs", "replay", "ident")
README_BLOCK = "postflight-table"
POST = ("dob-id", "zero-phase", "kf-rts")
FORCES = ("fx", "fy", "fz")
SAMPLES = ("exp3-cargo.mcap", "ident-excitation.mcap", "exp1-4dof.mcap", "wind-gust.mcap", "exp2-pulley.mcap")
RESIM: tuple[tuple[str, tuple[str, ...], int], ...] = (
    # (scenario, --set, seed): `palletrone-replay simulate SCENARIO --set ... --seed N`, every stream at the loop rate
    ("exp3-cargo", ("loop.rate_hz=500", "vehicle.mass=8.2"), 0),
    ("exp3-cargo", ("loop.rate_hz=250", "vehicle.mass=7.0"), 1),
    ("ident-excitation", ("loop.rate_hz=500", "vehicle.mass=8.0"), 0),
    ("ident-excitation", ("loop.rate_hz=200",), 2),
    ("exp1-4dof", ("loop.rate_hz=500",), 0),
    ("exp1-4dof", ("loop.rate_hz=250",), 1),
    ("wind-gust", ("loop.rate_hz=500",), 0),
)
NOT_HUMAN = ("gust", "pull")  # random flights with these have forces that no human-force RMSE can score fairly


@dataclass
class Row:
    flight: str
    rate_hz: float
    mass: str
    cargo: bool
    actuators: bool
    rep: dict[str, Any]


def _without_actuators(log: FlightLog) -> FlightLog:
    return FlightLog({n: s for n, s in log.items() if n != "actuators"}, log.metadata)


def _resim(scenario: str, sets: tuple[str, ...], seed: int, paper: Params) -> FlightLog:
    sc = get_scenario(scenario)
    params = apply_overrides(paper, [*sc.overrides, *sets])
    return to_flight_log(run_scenario(sc, params, seed=seed), params, name=f"{scenario} {' '.join(sets)}")


def _row(name: str, log: FlightLog, paper: Params, actuators: bool) -> Row:
    rep = jsonable(compare_flight(log if actuators else _without_actuators(log), paper, ("dob", *POST)).report)
    m = np.asarray(log["mass_truth"]["mass"])
    masses = sorted({round(float(x), 2) for x in m})
    cargo = bool(np.max(np.abs(m - paper.nominal.mass)) >= 0.3)
    rate = rep["samples"] / max(rep["duration_s"], 1e-9)
    return Row(name, rate, " → ".join(f"{x:g}" for x in masses) if len(masses) <= 3 else f"{masses[0]:g}…"
               f"{masses[-1]:g}", cargo, actuators, rep)


def rows(random: int) -> list[Row]:
    paper = load_profile("paper")
    out = []
    for f in SAMPLES:
        log = load(sample_path(f))
        out += [_row(f"`{f}`", log, paper, a) for a in (True, False)]
    for scenario, sets, seed in RESIM:
        log = _resim(scenario, sets, seed, paper)
        label = f"{scenario} `{' '.join('--set ' + s for s in sets)}{f' --seed {seed}' if seed else ''}`"
        out += [_row(label, log, paper, a) for a in (True, False)]
    if random:
        from replay.randomflight import draw, simulate_spec

        for seed in range(random):
            spec = draw(seed)
            if any(e.kind in NOT_HUMAN for e in spec.events):
                continue
            out.append(_row(f"random `--seed {seed}`", simulate_spec(spec), paper, True))
    return out


def _rm(e: dict[str, Any]) -> np.ndarray:
    return np.array([e["rmse_N"][c] if e["rmse_N"][c] is not None else np.nan for c in FORCES])


def _lag(rep: dict[str, Any], rate: float, channels: tuple[str, ...]) -> str:
    """The smoothers' largest |lag| on the moving ``channels``, in samples (``-``: none moves)."""
    lags = [abs(v) for est in ("zero-phase", "kf-rts") for c, v in rep["estimators"][est]["lag_s"].items()
            if v is not None and c in channels]
    return "-" if not lags else f"{max(lags) * rate:.0f}"


def table(rs: list[Row]) -> str:
    head = ("| flight | rate Hz | true mass kg | actuators | DOB fx / fy / fz (N) | dob-id (force vector) | "
            "zero-phase | kf-rts | smoothers' lag, forces / tz (samples) |")
    lines = [head, "|---|---:|---|---|---:|---:|---:|---:|---:|"]
    tally: dict[tuple[str, bool], list[bool]] = {}
    for r in rs:
        E = r.rep["estimators"]
        dob = _rm(E["dob"])
        dv = float(np.sqrt(np.nansum(dob**2)))
        cells = []
        for est in POST:
            x = _rm(E[est])
            xv = float(np.sqrt(np.nansum(x**2)))
            change = 100.0 * (xv / dv - 1.0) if dv > 0 else float("nan")
            cells.append(" / ".join(f"{v:.3f}" for v in x) + f" ({change:+.0f} %)")
            ok = change <= -60.0 if r.cargo else bool(np.all(x <= dob + 0.01) or xv <= dv)
            tally.setdefault((est, r.cargo), []).append(ok)
        lines.append(f"| {r.flight} | {r.rate_hz:.0f} | {r.mass}{' (cargo)' if r.cargo else ''} | "
                     f"{'logged' if r.actuators else 'removed'} | {' / '.join(f'{v:.3f}' for v in dob)} | "
                     + " | ".join(cells) + f" | {_lag(r.rep, r.rate_hz, FORCES)} / {_lag(r.rep, r.rate_hz, ('tz',))} |")
    lines.append("")
    for est in POST:
        c, n = tally.get((est, True), []), tally.get((est, False), [])
        lines.append(f"- `{est}`: the force vector's RMSE >= 60 % below the DOB's on {sum(c)} of {len(c)} flights with "
                     f"cargo; no worse (each force channel within 0.01 N of the DOB's, or the vector's RMSE lower) on "
                     f"{sum(n)} of {len(n)} without")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", type=Path, help="write the table here (default: stdout)")
    add_readme_option(ap)
    ap.add_argument("--random", type=int, default=20, help="random flights (seeds 0 .. N-1) to draw (default 20); "
                    "those with a gust or a tether are left out")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    prov = Provenance.start(__file__, argv, PACKAGES)
    text = table(rows(args.random))
    prov.finish()
    publish_table(args, README_BLOCK, prov, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
