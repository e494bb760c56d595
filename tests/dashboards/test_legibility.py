"""The review as a person looks at it (issue 19, item 6), read back from the ``.rrd`` as the other review tests do:
truth lines legible on both of Rerun's themes, measured and commanded servo angles told apart, every plot's legend
placed (or hidden where the title is the key), the 3D view's eye set on the vehicle, and nothing shown that the
screenshot's copy leaves out."""

from __future__ import annotations

import colorsys
from typing import Any

import rerun.chunk as rc

from dashboards.blueprints import EYE_POSITION, EYE_TARGET, LEGEND_CORNERS, NOT_SHOWN
from dashboards.entities import VIEWER_BACKGROUNDS, contrast

MIN_CONTRAST = 3.0  # WCAG's minimum for graphics: a line one must see


def _rgb(packed: int) -> tuple[int, int, int]:
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


def _colors(ents: dict[str, Any], path: str, component: str = "SeriesLines:colors") -> list[tuple[int, int, int]]:
    return [_rgb(int(c)) for c in ents[path].static[component]]


def test_truth_lines_stand_out_on_both_themes(reviewed) -> None:
    _out, _log, ents, _ = reviewed
    truths = [p for p in ents if p.startswith("/estimators/") and p.endswith("/truth")]
    assert len(truths) >= 3, "the simulated flight's truth is plotted"
    lines = [(p, c) for p in truths for c in _colors(ents, p)]
    lines += [(p, c) for p in ("/signals/mass_truth/mass", "/ident/mass/segments") if p in ents
              for c in _colors(ents, p)]
    lines += [(p, c) for p in ("/world/vehicle/human_force/truth",) if p in ents
              for c in _colors(ents, p, "Arrows3D:colors")]
    for path, rgb in lines:
        for theme, bg in VIEWER_BACKGROUNDS.items():
            assert contrast(rgb, bg) >= MIN_CONTRAST, f"{path} {rgb} vanishes on the {theme} background {bg}"


def test_measured_and_commanded_servo_angles_are_told_apart(reviewed) -> None:
    _out, _log, ents, _ = reviewed
    measured = _colors(ents, "/signals/actuators/servo")
    commanded = _colors(ents, "/signals/actuators/servo_cmd")
    assert len(measured) == len(commanded) == 4
    assert len(set(measured) | set(commanded)) == 8  # no two lines of the plot share a colour
    for m, c in zip(measured, commanded, strict=True):
        assert contrast(m, c) >= 1.3, f"measured {m} and commanded {c} look alike"  # and 2 px against 1 px
        hm = colorsys.rgb_to_hsv(*(x / 255 for x in m))[0]
        hc = colorsys.rgb_to_hsv(*(x / 255 for x in c))[0]
        assert min(abs(hm - hc), 1 - abs(hm - hc)) < 0.03, "one servo, one hue"


def _blueprint(out) -> dict[str, dict[str, Any]]:
    """Each blueprint entity's last static values (views, their properties, containers)."""
    reader = rc.RrdReader(out)
    found: dict[str, dict[str, Any]] = {}
    for ch in reader.stream(store=reader.blueprints()[0]):
        rb = ch.to_record_batch()
        e = found.setdefault(ch.entity_path, {})
        for n in rb.schema.names:
            vals = [v for v in rb.column(n).to_pylist() if v is not None]
            if vals:
                e[n] = vals[-1]
    return found


def _views(bp: dict[str, dict[str, Any]], class_id: str) -> dict[str, dict[str, Any]]:
    return {p: e for p, e in bp.items() if str(_one(e.get("ViewBlueprint:class_identifier"))) == class_id}


def _one(v: Any) -> Any:
    return v[0] if isinstance(v, list) and v else v


def test_every_plot_places_its_legend_and_the_eye_is_on_the_vehicle(reviewed) -> None:
    out, *_ = reviewed
    bp = _blueprint(out)
    plots = _views(bp, "TimeSeries")
    assert len(plots) >= 12
    corners = {}
    for path, view in plots.items():
        legend = bp.get(f"{path}/PlotLegend", {})
        name = str(_one(view.get("ViewBlueprint:display_name")))
        assert "PlotLegend:visible" in legend, f"{name}: the legend's place is left to the viewer"
        if _one(legend["PlotLegend:visible"]):
            assert "PlotLegend:corner" in legend, name
            corners[name] = int(_one(legend["PlotLegend:corner"]))
        else:  # hidden: the title is the key
            assert "bold" in name or "every estimator" not in name, name
    mass = next(v for k, v in corners.items() if k.startswith("Mass (kg)"))
    assert mass == int(LEGEND_CORNERS["mass"].value) == 4  # RightBottom: off the mass, which settles high
    scenes = _views(bp, "3D")
    assert len(scenes) == 1
    (path, view), = scenes.items()
    assert _one(view["ViewBlueprint:space_origin"]) == "/world/vehicle"  # the eye follows the vehicle
    eye = bp[f"{path}/EyeControls3D"]
    assert tuple(_one(eye["EyeControls3D:position"])) == EYE_POSITION
    assert tuple(_one(eye["EyeControls3D:look_target"])) == EYE_TARGET
    # the vehicle fills the view: the eye a few metres from it
    assert 3.0 < sum((a - b) ** 2 for a, b in zip(EYE_POSITION, EYE_TARGET, strict=True)) ** 0.5 < 8.0


def test_the_trajectory_labels_are_apart(reviewed) -> None:
    _out, _log, ents, _ = reviewed
    a = ents["/world/trajectory/actual/label"].static["Points3D:positions"][0]
    r = ents["/world/trajectory/reference/label"].static["Points3D:positions"][0]
    assert sum((x - y) ** 2 for x, y in zip(a, r, strict=True)) ** 0.5 > 0.3  # m: not one over the other
    assert "LineStrips3D:labels" not in ents["/world/trajectory/actual"].static


def test_no_view_shows_what_the_screenshot_leaves_out(reviewed) -> None:
    out, _log, ents, _ = reviewed
    bp = _blueprint(out)
    queries: list[str] = []
    for path, e in bp.items():
        if "ViewBlueprint:class_identifier" not in e:
            continue
        origin = str(_one(e.get("ViewBlueprint:space_origin", "/")))
        q = bp.get(f"{path}/ViewContents", {}).get("ViewContents:query", ["$origin/**"])
        queries += [str(x).replace("$origin", origin.rstrip("/")) for x in (q if isinstance(q, list) else [q])]
    assert len(queries) > 12
    for hidden in NOT_SHOWN:
        path = f"/{hidden}"
        for q in queries:
            expr = q.lstrip("+ ").strip()
            if expr.startswith("-"):
                continue
            covered = path == expr or (expr.endswith("/**") and (path + "/").startswith(expr[:-2]))
            assert not covered, f"{q!r} shows {path}, which the screenshot does not serve"
    assert any(f"/{h}" in ents for h in NOT_SHOWN)  # and the recording keeps them
