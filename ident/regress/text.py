"""The regression as text: one flight's outcome as a table of what moved and by how much (:func:`format_outcome`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .figures import Figure, Value

if TYPE_CHECKING:
    from .baseline import Change, FlightOutcome


def _v(x: Value, unit: str = "") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, str):
        return x if len(x) <= 24 else x[:12] + "…" + x[-6:]
    if isinstance(x, int) or unit == "count":
        return str(x)
    return f"{x:.6g}"


def _delta(c: Change) -> str:
    if c.status == "disappeared":
        return "disappeared"
    b, n = c.base.value if c.base else None, c.now.value if c.now else None
    if b is None and n is not None:
        return "now identifiable"
    if n is None and b is not None:
        return "not identifiable / n/a"
    if isinstance(b, int | float) and isinstance(n, int | float) and not isinstance(b, bool) \
            and not isinstance(n, bool):
        d = float(n) - float(b)
        rel = f" ({100 * d / abs(float(b)):+.3g} %)" if c.base and abs(float(b)) > c.base.abs else ""
        return f"{d:+.4g}{rel}"
    return "changed"


def _tol(f: Figure | None) -> str:
    if f is None:
        return ""
    if f.unit in ("count", "flag", "label") or (f.rel == 0 and f.abs == 0):
        return "exact"
    if f.value is None or isinstance(f.value, bool | str):
        return f"±{f.abs:g} + {f.rel:g}·|x|"
    return f"±{f.abs + f.rel * abs(float(f.value)):.3g}"


def format_outcome(o: FlightOutcome) -> str:
    name = o.path.name
    sha = f" (sha256 {o.content_hash[:12]})" if o.content_hash else ""
    if o.status == "error":
        return f"{name}: UNUSABLE: {o.error}"
    n_fig = len([c for c in o.changes if c.status != "new"])
    head = {
        "hold": f"{name}{sha}: all {n_fig} figures hold",
        "moved": f"{name}{sha}: MOVED {len(o.failed)} of {n_fig} figures",
        "no-baseline": f"{name}{sha}: NO BASELINE ({o.baseline_path}; create it with --update)",
        "created": f"{name}{sha}: created {o.baseline_path} ({len(o.changes)} figures)",
        "updated": f"{name}{sha}: updated {o.baseline_path} ({len(o.failed)} of {n_fig} figures changed)",
    }[o.status]
    lines = [f"{head} [{o.seconds:.1f} s]"]
    shown = [c for c in o.changes if c.fails or (c.status == "new" and o.status not in ("created", "no-baseline"))]
    if shown:
        w = max(32, *(len(c.name) for c in shown))
        lines.append(f"  {'figure':<{w}} {'unit':<9} {'baseline':>13} {'now':>13}  {'change':<22} tolerance")
        for c in shown:
            f = c.base or c.now
            assert f is not None
            now = "-" if c.now is None else _v(c.now.value, f.unit)
            base = "-" if c.base is None else _v(c.base.value, f.unit)
            change = "new (not in the baseline)" if c.status == "new" else _delta(c)
            lines.append(f"  {c.name:<{w}} {f.unit:<9} {base:>13} {now:>13}  {change:<22} {_tol(c.base)}")
    held = [c for c in o.changes if c.status == "held"]
    if held and o.status in ("moved", "updated"):
        groups: dict[str, int] = {}
        for c in held:
            groups[c.name.split(".", 1)[0]] = groups.get(c.name.split(".", 1)[0], 0) + 1
        lines.append(f"  held: {len(held)} figures (" + ", ".join(f"{k} {v}" for k, v in groups.items()) + ")")
    if o.onboard:
        lines.append(f"  {o.onboard}")
    for stage, why in o.unavailable.items():
        lines.append(f"  {stage}: unavailable on this flight ({why})")
    for n in o.notes:
        lines.append(f"  note: {n}")
    return "\n".join(lines)

