"""The review's blueprints, built as data: ``Review``, ``Estimators``, ``Identification``, ``Actuators``.

:func:`blueprint` puts the four layouts in one set of tabs, the chosen one active, and that is saved as the
recording's default blueprint (one blueprint store: it is passed as ``default_blueprint`` to the sink and never also
sent with ``send_blueprint``). Entity paths are those of :mod:`dashboards.record` under ``root``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from .data import CHANNELS
from .errors import UnknownBlueprintError
from .record import FLIGHT_TIME, Paths

UNITS = {"fx": "N", "fy": "N", "fz": "N", "tz": "N·m"}


CHANNEL_RGB = {"fx": (231, 76, 60), "fy": (39, 174, 96), "fz": (52, 120, 219)}


def _lighter(c: tuple[int, int, int]) -> tuple[int, int, int]:
    r, g, b = c
    return ((r + 2 * 255) // 3, (g + 2 * 255) // 3, (b + 2 * 255) // 3)


def _darker(c: tuple[int, int, int]) -> tuple[int, int, int]:
    r, g, b = c
    return (r // 2, g // 2, b // 2)


def review_layout(p: Paths, replayed_reference: bool = False) -> rrb.Container:
    """3D scene beside the human force (DOB Eq. 8 in channel colours, the best post-flight estimate darker, truth
    lighter), the trajectory against its reference (the replayed admittance reference when the log has none), and
    roll/pitch (held at zero by a fully-actuated vehicle)."""
    force: dict[Any, Any] = {p("estimators", c, "dob"): rr.SeriesLines(colors=[rgb]) for c, rgb in CHANNEL_RGB.items()}
    force |= {p("estimators", c, "best"): rr.SeriesLines(colors=[_darker(rgb)]) for c, rgb in CHANNEL_RGB.items()}
    force |= {p("estimators", c, "truth"): rr.SeriesLines(colors=[_lighter(rgb)]) for c, rgb in CHANNEL_RGB.items()}
    ref = p("estimators", "replayed_reference") if replayed_reference else p("signals", "reference", "position")
    return rrb.Horizontal(
        rrb.Spatial3DView(name="3D scene (world NED)", origin=p("world")),
        rrb.Vertical(
            rrb.TimeSeriesView(name="Human force at the handle (N, body FRD): DOB (Eq. 8), post-flight best, truth",
                               origin=p("estimators"), contents=list(force), overrides=force),
            rrb.TimeSeriesView(name="Position vs reference (m, world NED)", origin=p("signals"),
                               contents=[p("signals", "pose", "position"), ref]),
            rrb.TimeSeriesView(name="Roll and pitch (deg): held at zero", origin=p("signals", "pose", "roll_pitch")),
        ),
        column_shares=[0.5, 0.5],
        name="Review",
    )


def estimators_layout(p: Paths) -> rrb.Container:
    """One plot per channel of the human wrench: every estimator (the best post-flight one as ``best``) beside the
    truth; and the external wrench, the best post-flight estimate's beside the on-board DOB's (when logged)."""
    external = [rrb.TimeSeriesView(name=f"External {part} ({unit}, body FRD): post-flight best vs on-board DOB",
                                   origin=p(), contents=[p("estimators", "external", "best", part),
                                                         p("signals", "onboard_estimate", f"dob_{part}")])
                for part, unit in (("force", "N"), ("torque", "N·m"))]
    return rrb.Grid(
        *[rrb.TimeSeriesView(name=f"{c} ({UNITS[c]}, body FRD)", origin=p("estimators", c)) for c in CHANNELS],
        *external,
        grid_columns=2,
        name="Estimators",
    )


def identification_layout(p: Paths, parameters: bool = False) -> rrb.Container:
    """Mass over time (segments, routes, recursive estimate, per-sample bins, truth), inertia, FRF, summary;
    ``parameters``: the log's own parameters and their changes too (a PX4 ULog, ``log/…``)."""
    logged: list[rrb.Container] = []
    if parameters:
        logged = [rrb.Vertical(rrb.TextDocumentView(name="Parameters (the log's own)", origin=p("log", "parameters")),
                               rrb.TextLogView(name="Parameter changes and logger dropouts", origin=p("log")))]
    return rrb.Vertical(
        rrb.Horizontal(
            rrb.TimeSeriesView(name="Mass (kg): segments, routes, recursive estimate, truth", origin=p("ident"),
                               contents=[p("ident", "mass", "**"), p("signals", "mass_truth", "**")]),
            rrb.TextDocumentView(name="Inertia and CoM", origin=p("ident", "inertia")),
            column_shares=[0.65, 0.35],
        ),
        rrb.Horizontal(
            rrb.Spatial2DView(name="Frequency response (Eq. 10, 11)", origin=p("ident", "frf")),
            rrb.TextDocumentView(name="Summary", origin=p("summary")),
            *logged,
        ),
        name="Identification",
    )


def actuators_layout(p: Paths) -> rrb.Container:
    """Rotor thrusts and servo angles (measured and commanded) with their limits, and saturation."""
    return rrb.Vertical(
        rrb.TimeSeriesView(name="Thrust (N)", origin=p("signals", "actuators"),
                           contents=[p("signals", "actuators", "thrust"),
                                     p("signals", "actuators", "limits", "thrust")]),
        rrb.TimeSeriesView(name="Servo angles (rad): measured, commanded", origin=p("signals", "actuators"),
                           contents=[p("signals", "actuators", "servo"), p("signals", "actuators", "servo_cmd"),
                                     p("signals", "actuators", "limits", "servo")]),
        rrb.TimeSeriesView(name="Actuators at a limit (count)", origin=p("signals", "actuators", "saturated")),
        name="Actuators",
    )


BLUEPRINTS: dict[str, Callable[[Paths], rrb.Container]] = {
    "Review": review_layout,
    "Estimators": estimators_layout,
    "Identification": identification_layout,
    "Actuators": actuators_layout,
}


def blueprint_name(name: str) -> str:
    """The canonical spelling of blueprint ``name`` (case-insensitive)."""
    for k in BLUEPRINTS:
        if k.lower() == name.strip().lower():
            return k
    raise UnknownBlueprintError(f"unknown blueprint {name!r}; choose one of {', '.join(BLUEPRINTS)}")


def blueprint(active: str = "Review", root: str = "", *, replayed_reference: bool = False,
              parameters: bool = False) -> rrb.Blueprint:
    """All four layouts as tabs, ``active`` shown first; side panels collapsed, the time panel on ``flight_time``.
    ``replayed_reference``: the Review plots the replayed admittance reference (for a log without ``reference``);
    ``parameters``: the Identification tab shows the log's own parameters (:func:`dashboards.record.log_parameters`)."""
    name = blueprint_name(active)
    p = Paths(root)
    layouts = [review_layout(p, replayed_reference)] + [
        identification_layout(p, parameters) if k == "Identification" else build(p)
        for k, build in BLUEPRINTS.items() if k != "Review"]
    return rrb.Blueprint(
        rrb.Tabs(*layouts, active_tab=list(BLUEPRINTS).index(name)),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FLIGHT_TIME),
    )


FLIGHTS_TABS = ("Flights", "Diff")
"""The multi-flight review's own tabs (:func:`flights_blueprint`), before one tab per flight."""


def flights_layout(names: list[str], flight_colors: list[tuple[int, int, int]]) -> rrb.Container:
    """The Flights tab: one plot per overlay quantity (:data:`dashboards.flights.OVERLAYS`), one line per flight in
    its colour, named by the flight (the legend lists the flights)."""
    from .flights import OVERLAYS, ROOT

    views = []
    for key, title in OVERLAYS:
        paths = [f"/{ROOT}/{n}/overlay/{key}" for n in names]
        overrides: dict[Any, Any] = {p: rr.SeriesLines(colors=[c], names=[n])
                                     for p, c, n in zip(paths, flight_colors, names, strict=True)}
        views.append(rrb.TimeSeriesView(name=title, origin=f"/{ROOT}", contents=paths, overrides=overrides))
    return rrb.Grid(*views, grid_columns=3, name="Flights")


def flights_blueprint(names: list[str], flight_colors: list[tuple[int, int, int]], *, active: str = "Flights",
                      replayed_reference: dict[str, bool] | None = None,
                      parameters: dict[str, bool] | None = None) -> rrb.Blueprint:
    """The multi-flight review's blueprint: the Flights tab (:func:`flights_layout`), the Diff document, then one tab
    per flight holding its four single-flight layouts under ``/flights/<name>``. ``active``: ``Flights``,
    ``Diff`` or a single-flight layout (:data:`BLUEPRINTS`, shown for the first flight)."""
    from .flights import ROOT

    tabs: list[rrb.Container] = [flights_layout(names, flight_colors),
                                 rrb.Vertical(rrb.TextDocumentView(name="What differs between the flights",
                                                                   origin="/diff"), name="Diff")]
    want = active.strip().lower()
    inner = 0
    top = next((i for i, k in enumerate(FLIGHTS_TABS) if k.lower() == want), None)
    if top is None:
        inner = list(BLUEPRINTS).index(blueprint_name(active))
        top = len(FLIGHTS_TABS)
    for n in names:
        p = Paths(f"/{ROOT}/{n}")
        layouts = [review_layout(p, (replayed_reference or {}).get(n, False)), estimators_layout(p),
                   identification_layout(p, (parameters or {}).get(n, False)), actuators_layout(p)]
        tabs.append(rrb.Tabs(*layouts, active_tab=inner, name=n))
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=top),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FLIGHT_TIME),
    )
