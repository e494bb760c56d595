"""The regression as a JUnit XML report (``--junit OUT.xml``), for CI: one test case per flight."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from pathlib import Path

from palletrone_logs.atomic import atomic_path

from .baseline import FlightOutcome
from .figures import PROG


def write_junit(target: Path, outcomes: Sequence[FlightOutcome], inputs: Iterable[str | Path | None] = ()) -> None:
    """One ``testcase`` per flight: a ``failure`` (what moved) or an ``error`` (unusable), written atomically (never
    over a directory or one of ``inputs``)."""
    fails = sum(o.status == "moved" for o in outcomes)
    errors = sum(o.status in ("error", "no-baseline") for o in outcomes)
    total = sum(o.seconds for o in outcomes)
    suite = ET.Element("testsuite", name=PROG, tests=str(len(outcomes)), failures=str(fails), errors=str(errors),
                       skipped="0", time=f"{total:.3f}")
    for o in outcomes:
        case = ET.SubElement(suite, "testcase", classname="palletrone.regress", name=o.path.name,
                             file=str(o.path), time=f"{o.seconds:.3f}")
        if o.status == "moved":
            el = ET.SubElement(case, "failure", message=f"{len(o.failed)} figure(s) moved: "
                                                        + ", ".join(c.name for c in o.failed[:10]))
            el.text = o.text()
        elif o.status in ("error", "no-baseline"):
            el = ET.SubElement(case, "error", message=o.error)
            el.text = o.error
        else:
            ET.SubElement(case, "system-out").text = o.text()
    root = ET.Element("testsuites", name=PROG, tests=str(len(outcomes)), failures=str(fails), errors=str(errors),
                      time=f"{total:.3f}")
    root.append(suite)
    with atomic_path(target, inputs=inputs) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)

