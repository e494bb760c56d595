"""``palletrone-ident regress``: replay, identify and compare recorded flights against stored baselines.

    palletrone-ident regress PATH... [--baselines DIR] [--update] [--junit OUT.xml] [--topics F] [--profile P]
                             [--set K=V ...] [--debug]

For every flight under the paths (files, directories searched like ``palletrone-ident batch`` does, rosbag2 directories)
the estimators are replayed (:func:`replay.estimate.estimate`), the flight is identified
(:func:`ident.report.identify_flight`) and the estimators are compared (:func:`ident.compare.compare_flight`). From the
three reports a flat set of *figures* is taken (:func:`flight_figures`): mass, CoM, inertia and the times of every mass
segment (a cargo event starts a segment), handle arm, FRF fidelity, the rendered admittance M / D per channel, every
estimator's RMSE / lag / bias / noise, the disturbances found (and, on a simulated flight, their precision / recall
against the truth of the external wrench: ``compare.disturbance_score.*``, :mod:`ident.score`), and how closely the
replay reproduces the log's own ``onboard_estimate`` (the replay-vs-flight check). The identification reads no truth;
where the log has truth, its errors against it are scored as separate figures (``accuracy.*``: mass per segment, handle
arm; :mod:`ident.score`) beside the comparison's RMSEs. Each figure is compared with the flight's baseline ``DIR/<file
name>.json``, which stores, per figure, the value, its unit and a tolerance: the figure holds when ``|now - baseline| <=
abs + rel * |baseline|`` (defaults per unit: :data:`TOLERANCES`; edit them in the JSON, an ``--update`` keeps edited
tolerances). A figure that disappears, or that was a number and is now not identifiable (``null``), or the reverse, has
moved. A stage that cannot run on a flight (the lab bag has no accelerometer: no replay, identification or comparison)
is recorded as unavailable with its reason, and its figures are absent; a stage that becomes unavailable, or available,
has moved. Figures a newer version computes that the baseline does not have are listed as new and do not fail the run.
Wall times (``us_per_sample``) are never figures.

Exit status: 0 when every figure of every flight holds; 1 when one moved; 2 on unusable input (a path that does not
exist, a flight that cannot be loaded, a flight without a baseline, bad parameters) — the other flights are still
checked. ``--update`` writes the baselines (atomically, one file per flight) and shows what changed; ``--junit``
writes a JUnit XML report (one test case per flight; the failure text is what moved), also atomically.

It lives in ``ident`` because it needs the identification (it used to be reached as ``palletrone-replay regress``
through an entry point, an arrow up the layers; ``palletrone-replay regress`` now only says where it moved). From
Python: :func:`run_regress` (plain arguments, returns a :class:`RegressResult`); :func:`check_flight` for one flight
(what the ``--flights`` pytest plugin runs). The package, one concern per module: :mod:`~ident.regress.figures` (the
figures of a flight and their tolerances), :mod:`~ident.regress.baseline` (the baseline store and the comparison),
:mod:`~ident.regress.text` (the table of what moved), :mod:`~ident.regress.junit`, :mod:`~ident.regress.workflow`
(:func:`run_regress`) and :mod:`~ident.regress.cli`.
"""

from .baseline import (
    Change,
    FlightOutcome,
    baseline_json,
    baseline_path,
    check_flight,
    compare_figures,
    dumps_baseline,
    read_baseline,
)
from .cli import build_parser, main
from .figures import FORMAT, PROG, TOLERANCES, Figure, FlightFigures, RegressUsageError, Value, flight_figures
from .junit import write_junit
from .text import format_outcome
from .workflow import DEFAULT_BASELINES, RegressResult, find_flights, run_regress, settings_text

__all__ = [
    "DEFAULT_BASELINES",
    "FORMAT",
    "PROG",
    "TOLERANCES",
    "Change",
    "Figure",
    "FlightFigures",
    "FlightOutcome",
    "RegressResult",
    "RegressUsageError",
    "Value",
    "baseline_json",
    "baseline_path",
    "build_parser",
    "check_flight",
    "compare_figures",
    "dumps_baseline",
    "find_flights",
    "flight_figures",
    "format_outcome",
    "main",
    "read_baseline",
    "run_regress",
    "settings_text",
    "write_junit",
]
