"""The review's blueprints, built as data: ``Review``, ``Estimators``, ``Identification``, ``Actuators``.

:func:`blueprint` puts the four layouts in one set of tabs, the chosen one active, and that is saved as the
recording's default blueprint (one blueprint store: it is passed as ``default_blueprint`` to the sink and never also
sent with ``send_blueprint``). Entity paths are those of :mod:`dashboards.entities` under ``root``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from .data import CHANNELS
from .entities import ESTIMATOR_COLORS, FLIGHT_TIME, FLIGHTS_ROOT, OVERLAYS, TRUTH_COLOR, Paths, colors, tint
from .errors import UnknownBlueprintError

UNITS = {"fx": "N", "fy": "N", "fz": "N", "tz": "N·m"}


CHANNEL_RGB = {"fx": (231, 76, 60), "fy": (39, 174, 96), "fz": (52, 120, 219)}
TRUTH_WIDTH = 2.0
"""Truth lines are this wide (px) in every plot, the estimates beside them 1-2 px: the grey band they follow."""
C = rrb.components.Corner2D
LEGEND_CORNERS: dict[str, rrb.components.Corner2D] = {
    "position": C.LeftTop, "roll_pitch": C.RightBottom, "estimators": C.RightTop,
    "mass": C.RightBottom, "thrust": C.RightTop, "servo": C.RightBottom, "saturated": C.RightTop}
"""Where each plot's legend sits: a corner its data leaves free on a typical flight (the force and mass settle away
from the bottom right, positions start at zero, away from the top left, ...)."""


def _legend(key: str) -> rrb.PlotLegend:
    return rrb.PlotLegend(corner=LEGEND_CORNERS[key], visible=True)


def eye_controls() -> rrb.EyeControls3D:
    """The 3D view's default eye, in the vehicle's frame (the view's origin is ``world/vehicle``: the eye follows the
    vehicle): :data:`EYE_POSITION` looking at :data:`EYE_TARGET`, so that the vehicle fills a good part of the view
    and the path it came along stays in sight. Rerun's own default frames the whole scene's bounding box (on a 5 m
    flight the vehicle was a few pixels) and eases towards it as the data streams in, which kept a headless
    screenshot waiting for the picture to settle."""
    return rrb.EyeControls3D(kind=rrb.components.Eye3DKind.Orbital, position=EYE_POSITION, look_target=EYE_TARGET,
                             eye_up=(0.0, 0.0, -1.0))


EYE_POSITION = (-2.5, -4.5, -3.0)
"""The default eye, m in the vehicle's frame (body FRD): behind, to the left of and above the vehicle."""
EYE_TARGET = (-1.0, 0.0, 0.0)
"""What it looks at, m body FRD: a little behind the vehicle, towards where a forward push brought it from."""


def scene_view(p: Paths) -> rrb.Spatial3DView:
    """The 3D scene: everything under ``world`` seen from the vehicle's frame (``origin`` ``world/vehicle``, the
    world's entities drawn through the vehicle's transform), with :func:`eye_controls`."""
    return rrb.Spatial3DView(name="3D scene (world NED, seen from the vehicle)", origin=p("world", "vehicle"),
                             contents=[p("world", "**")], eye_controls=eye_controls())


def review_layout(p: Paths, replayed_reference: bool = False) -> rrb.Container:
    """3D scene beside the human force (the best post-flight estimate in channel colours, the DOB Eq. 8 a lighter tint
    of them, the truth grey and wide), the trajectory against its reference (the replayed admittance reference when
    the log has none), and roll/pitch (held at zero by a fully-actuated vehicle)."""
    force: dict[Any, Any] = {}
    for c, rgb in CHANNEL_RGB.items():
        force[p("estimators", c, "truth")] = rr.SeriesLines(colors=[TRUTH_COLOR], widths=[TRUTH_WIDTH],
                                                            names=[f"truth {c}"])
        force[p("estimators", c, "dob")] = rr.SeriesLines(colors=[tint(rgb)], widths=[1.0], names=[f"DOB {c}"])
        force[p("estimators", c, "best")] = rr.SeriesLines(colors=[rgb], widths=[3.0], names=[f"best {c}"])
    ref = p("estimators", "replayed_reference") if replayed_reference else p("signals", "reference", "position")
    return rrb.Horizontal(
        scene_view(p),
        rrb.Vertical(
            rrb.TimeSeriesView(name="Human force (N, body FRD): best bold, DOB light, truth grey; x red, y green, "
                                    "z blue",
                               origin=p("estimators"), contents=list(force), overrides=force,
                               plot_legend=rrb.PlotLegend(visible=False)),
            rrb.TimeSeriesView(name="Position vs reference (m, world NED)", origin=p("signals"),
                               contents=[p("signals", "pose", "position"), ref], plot_legend=_legend("position")),
            rrb.TimeSeriesView(name="Roll and pitch (deg): held at zero", origin=p("signals", "pose", "roll_pitch"),
                               plot_legend=_legend("roll_pitch")),
            row_shares=[0.45, 0.3, 0.25],
        ),
        column_shares=[0.5, 0.5],
        name="Review",
    )


def estimators_layout(p: Paths) -> rrb.Container:
    """One plot per channel of the human wrench: every estimator (the best post-flight one as ``best``) beside the
    truth; and the external wrench, the best post-flight estimate's beside the on-board DOB's (when logged)."""
    external = [rrb.TimeSeriesView(name=f"External {part} ({unit}, body FRD): post-flight best bold, on-board DOB "
                                        "light; x red, y green, z blue",
                                   origin=p(), contents=[p("estimators", "external", "best", part),
                                                         p("signals", "onboard_estimate", f"dob_{part}")],
                                   overrides={p("estimators", "external", "best", part): rr.SeriesLines(
                                       names=[f"best {sym},{a}" for a in "xyz"], widths=[2.0] * 3),
                                              p("signals", "onboard_estimate", f"dob_{part}"): rr.SeriesLines(
                                       colors=[tint(c) for c in colors(3)], widths=[1.0] * 3)},
                                   plot_legend=rrb.PlotLegend(visible=False))  # the title is the key
                for part, unit, sym in (("force", "N", "E_f"), ("torque", "N·m", "E_t"))]
    # one legend for the four channel plots (the same estimators in the same colours): on the first
    return rrb.Grid(
        *[rrb.TimeSeriesView(name=f"{c} ({UNITS[c]}, body FRD)" + ("" if i else ": every estimator, truth grey"),
                             origin=p("estimators", c), overrides=_estimator_overrides(p, c),
                             plot_legend=_legend("estimators") if i == 0 else rrb.PlotLegend(visible=False))
          for i, c in enumerate(CHANNELS)],
        *external,
        grid_columns=2,
        name="Estimators",
    )


def _estimator_overrides(p: Paths, c: str) -> dict[Any, Any]:
    """Channel ``c``'s estimators named short (the plot's title names the channel), the truth wide."""
    out: dict[Any, Any] = {p("estimators", c, n): rr.SeriesLines(names=[n]) for n in ESTIMATOR_COLORS if n != "truth"}
    out[p("estimators", c, "truth")] = rr.SeriesLines(names=["truth"], widths=[TRUTH_WIDTH])
    return out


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
                               contents=[p("ident", "mass", "**"), p("signals", "mass_truth", "**")],
                               overrides={p("ident", "mass", "segments"): rr.SeriesLines(widths=[4.0]),
                                          p("signals", "mass_truth", "mass"): rr.SeriesLines(
                                              names=["truth"], widths=[TRUTH_WIDTH])},
                               plot_legend=_legend("mass")),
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
                                     p("signals", "actuators", "limits", "thrust")], plot_legend=_legend("thrust")),
        rrb.TimeSeriesView(name="Servo angles (rad): measured (bold), commanded (lighter), limits grey",
                           origin=p("signals", "actuators"),
                           contents=[p("signals", "actuators", "servo"), p("signals", "actuators", "servo_cmd"),
                                     p("signals", "actuators", "limits", "servo")],
                           overrides={p("signals", "actuators", "servo"): rr.SeriesLines(
                                          widths=[2.0] * 4, names=[f"servo {i}" for i in range(1, 5)]),
                                      p("signals", "actuators", "servo_cmd"): rr.SeriesLines(
                                          widths=[1.0] * 4, names=[f"cmd {i}" for i in range(1, 5)]),
                                      p("signals", "actuators", "limits", "servo"): rr.SeriesLines(
                                          names=["-limit", "+limit"])},
                           plot_legend=_legend("servo")),
        rrb.TimeSeriesView(name="Actuators at a limit (count)", origin=p("signals", "actuators", "saturated"),
                           plot_legend=_legend("saturated")),
        row_shares=[0.35, 0.47, 0.18],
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


NOT_SHOWN: tuple[str, ...] = tuple(f"signals/{e}" for e in (
    "imu/accel", "imu/gyro", "wrench_cmd/force", "wrench_cmd/torque", "wrench_cmd_raw/force", "wrench_cmd_raw/torque",
    "velocity/velocity", "human_wrench_truth/force", "human_wrench_truth/torque", "external_wrench_truth/force",
    "external_wrench_truth/torque", "pose/quaternion", "pose/yaw", "reference/yaw", "battery/voltage"))
"""Entities (below a flight's root) that no view of any tab shows: in the recording for the user's own views and
queries, left out of what a screenshot serves (:func:`dashboards.viewer.served_copy`; the 1 kHz IMU and commanded
wrench are a fifth of a review's data). ``tests/dashboards/test_legibility.py`` checks that no layout shows one."""


FLIGHTS_TABS = ("Flights", "Diff")
"""The multi-flight review's own tabs (:func:`flights_blueprint`), before one tab per flight."""


def flights_layout(names: list[str], flight_colors: list[tuple[int, int, int]]) -> rrb.Container:
    """The Flights tab: one plot per overlay quantity (:data:`dashboards.entities.OVERLAYS`), one line per flight in
    its colour, named by the flight (the legend lists the flights)."""
    views = []
    for key, title in OVERLAYS:
        paths = [f"/{FLIGHTS_ROOT}/{n}/overlay/{key}" for n in names]
        overrides: dict[Any, Any] = {p: rr.SeriesLines(colors=[c], names=[n])
                                     for p, c, n in zip(paths, flight_colors, names, strict=True)}
        views.append(rrb.TimeSeriesView(name=title, origin=f"/{FLIGHTS_ROOT}", contents=paths, overrides=overrides))
    return rrb.Grid(*views, grid_columns=3, name="Flights")


def flights_blueprint(names: list[str], flight_colors: list[tuple[int, int, int]], *, active: str = "Flights",
                      replayed_reference: dict[str, bool] | None = None,
                      parameters: dict[str, bool] | None = None) -> rrb.Blueprint:
    """The multi-flight review's blueprint: the Flights tab (:func:`flights_layout`), the Diff document, then one tab
    per flight holding its four single-flight layouts under ``/flights/<name>``. ``active``: ``Flights``,
    ``Diff`` or a single-flight layout (:data:`BLUEPRINTS`, shown for the first flight)."""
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
        p = Paths(f"/{FLIGHTS_ROOT}/{n}")
        layouts = [review_layout(p, (replayed_reference or {}).get(n, False)), estimators_layout(p),
                   identification_layout(p, (parameters or {}).get(n, False)), actuators_layout(p)]
        tabs.append(rrb.Tabs(*layouts, active_tab=inner, name=n))
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=top),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FLIGHT_TIME),
    )
