"""The identification of one flight as one typed result: what ``palletrone-ident`` reports.

:func:`identify_flight` runs every part of the identification on a flight's one analysis
(:class:`replay.flight.FlightAnalysis`) and returns a :class:`FlightReport`: the mass segments
(:class:`ident.mass.MassResult`), the inertia of each segment (:class:`ident.inertia.InertiaResult`), the frequency
response (:class:`ident.frf.FrfResult`), the rendered admittance (:class:`ident.admittance.RenderedAdmittance`), the
event timeline (:class:`ident.events.EventTimeline`), the actuators' command-to-wrench lag and dead time per channel
(:class:`ident.actuators.ActuatorDynamics`), the human wrench statistics from the best post-flight estimate
(:class:`ident.best.HumanWrench`: peak push, impulse, mean push per axis), where the handle arm and the applied wrench
came from, and the warnings. The figures are kept as computed; :meth:`FlightReport.to_json` is the
``palletrone-ident --json`` object (keys in the README) and withholds there, with
:func:`ident.gate.withhold_implausible`, every figure no such vehicle can have (``None``: JSON ``null``, ``-`` in
text), so a withheld figure is never printed as a number; the warnings saying why are in :attr:`FlightReport.warnings`
already. Values are made JSON-safe (NaN, inf, numpy types) only at the command line's edge, by
:func:`palletrone_logs.clikit.jsonable`.

:func:`identify` (the JSON object) and :func:`identify_details` (it, and the signals and mass result the review
plots) are the entry points the other commands and the review call.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from palletrone_logs import FlightLog
from replay.flight import FlightAnalysis
from replay.params import Params

from .actuators import ActuatorDynamics, flight_actuator_dynamics
from .admittance import RenderedAdmittance, identify_admittance
from .best import HumanWrench, best_estimate, human_wrench_stats
from .events import EventTimeline, flight_events
from .frf import FrfResult, identify_frf
from .gate import check_inputs, withhold_implausible
from .inertia import MIN_FIT_S, SNR_MIN, InertiaResult, flight_inertia
from .mass import FlightSignals, MassResult, flight_mass, flight_signals


@dataclass
class FlightReport:
    """What the identification found on one flight (see the module docstring). ``inertia``: one result per mass
    segment, in order; ``frf`` and ``rendered_admittance`` use the first segment's mass. ``actuator_dynamics``: the
    command-to-wrench lag and dead time per channel (a channel without the excitation to tell is "not identifiable",
    never a number). ``warnings``: every warning of the report, those of the withheld figures included. ``params``:
    the profile the plausibility bounds are relative to (its nominal mass, inertia and handle arm)."""

    mass: MassResult
    inertia: list[InertiaResult]
    frf: FrfResult
    rendered_admittance: RenderedAdmittance
    events: EventTimeline
    handle_arm_source: str
    wrench_source: str
    warnings: list[str]
    params: Params = field(repr=False, compare=False)
    actuator_dynamics: ActuatorDynamics | None = None
    human_wrench: HumanWrench | None = None

    def _figures(self) -> dict[str, Any]:
        """The report's object with every figure as computed (a fresh object: nothing in it is shared with the
        results it was made from, so withholding in it changes none of them)."""
        out = self.mass.to_json()
        out["inertia"] = self.inertia[0].to_json()  # the first mass segment; every segment's below
        out["inertia_by_segment"] = [i.to_json() for i in self.inertia]
        out["handle_arm_source"] = self.handle_arm_source
        out["wrench_source"] = self.wrench_source
        out["frf"] = self.frf.to_json()
        out["rendered_admittance"] = self.rendered_admittance.to_json()
        out["events"] = self.events.to_json()  # the one timeline compare and the review show too
        if self.actuator_dynamics is not None:
            out["actuator_dynamics"] = self.actuator_dynamics.to_json()
        if self.human_wrench is not None:
            out["human_wrench"] = self.human_wrench.to_json()
        return copy.deepcopy(out)

    def to_json(self) -> dict[str, Any]:
        """The ``palletrone-ident --json`` object (README: ``mass_segments``, ``mass_methods``, ``com_offset_m``,
        ``inertia``, ``handle_arm_m``, ``frf``, ``rendered_admittance``, ``events``, ``actuator_dynamics``,
        ``human_wrench``, ``warnings``, …), implausible
        figures withheld (``None``). May hold NaN (a figure not computed): :func:`palletrone_logs.clikit.jsonable`
        makes it ``null`` for printing."""
        out = self._figures()
        withhold_implausible(out, self.params)  # its warnings are in self.warnings already (identify_flight)
        out["warnings"] = list(self.warnings)
        return out


def identify_flight(flight: FlightLog | FlightAnalysis, params: Params | None = None, *,
                    ignore_quality: bool = False, quality_checked: bool = False) -> FlightReport:
    """Identify a flight: mass segments, CoM, handle arm, inertia per segment, FRF, rendered admittance, events, the
    actuators' lag and dead time per wrench channel, the human wrench statistics (``ident.best``).

    ``flight``: the flight's :class:`~replay.flight.FlightAnalysis` (``params`` then may be ``None``), or a loaded
    flight with its ``params``. A degenerate time base, or a log failing a unit/frame quality check (unless
    ``ignore_quality``: then the failed checks are warnings), is refused with our error (:mod:`ident.gate`);
    ``quality_checked``: the caller has run the quality gate already (:func:`ident.gate.check_inputs`)."""
    fa = FlightAnalysis.of(flight, params)
    quality_warnings = check_inputs(fa.raw, fa.profile, "identification", ignore_quality=ignore_quality,
                                    quality_checked=quality_checked)
    # the flight's one cleaning (NaN/inf held, repeated or backward stamps dropped) and its clock, each said in the
    # warnings (a zero time step would otherwise divide a derivative by zero)
    warnings = [*quality_warnings, *fa.warnings]
    sig = flight_signals(fa)
    mass = flight_mass(fa)
    inertia = [flight_inertia(fa, i) for i in range(len(mass.segments))]
    warnings += mass.warnings
    for i, r in enumerate(inertia):
        for axis, ok in zip("xyz", r.identifiable, strict=True):
            if not ok:
                short = f", fitted on {r.fit_s:.2f} s (needs >= {MIN_FIT_S:g} s)" if r.fit_s < MIN_FIT_S else ""
                warnings.append(f"inertia J_{axis}{axis} (segment {i}) not identifiable: excitation SNR "
                                f"{r.excitation_snr['xyz'.index(axis)]:.1f} (needs >= {SNR_MIN:g}), condition number "
                                f"{r.condition_number:.0f}{short}")
    frf = identify_frf(fa, None, mass.segments[0].mass_kg)
    if not frf.fidelity.points:
        warnings.append(f"frequency response: {frf.fidelity.note}")
    adm = identify_admittance(fa, None, mass.segments[0].mass_kg)
    for ch, e in adm.channels.items():
        if not e.identifiable and "did not act" not in (e.reason or ""):
            warnings.append(f"rendered admittance ({ch}) not identifiable: {e.reason}")
    # no warning for a channel not identifiable: the figure says so with its reason (a flight without measured
    # actuators and few contact-free samples leaves most channels so, which is no fault of the flight)
    human = human_wrench_stats(fa)  # the push statistics from the best post-flight estimate (ident.best)
    said = best_estimate(fa).notes.get("warnings")  # the post-flight residual's limits (an uncertain mass ...)
    warnings += [str(w) for w in said] if isinstance(said, list) else []
    events = flight_events(fa)
    warnings += events.warnings  # what the event timeline cannot tell (a force along the handle's line ...)
    report = FlightReport(mass, inertia, frf, adm, events, mass.handle_arm_source, sig.wrench_source,
                          warnings, fa.params, flight_actuator_dynamics(fa), human)
    # a figure no such vehicle can have is None in to_json, never a number; here, the warnings saying why
    report.warnings += withhold_implausible(report._figures(), fa.params)
    return report


def identify(log: FlightLog | FlightAnalysis, params: Params | None = None, *,
             ignore_quality: bool = False) -> dict[str, Any]:
    """The ``--json`` report of a flight (see the README for the keys): :func:`identify_flight`'s
    :meth:`~FlightReport.to_json`; implausible figures are ``None``."""
    return identify_flight(log, params, ignore_quality=ignore_quality).to_json()


def identify_details(log: FlightLog | FlightAnalysis, params: Params | None, *, ignore_quality: bool = False,
                     quality_checked: bool = False) -> tuple[dict[str, Any], FlightSignals, MassResult]:
    """:func:`identify`'s report, and the ``FlightSignals`` and ``MassResult`` (recursive estimate, per-sample bins)
    it was computed from, for callers that show more than the report (the review)."""
    flight = FlightAnalysis.of(log, params)  # ``log`` may be the flight's analysis already (the review, regress)
    rep = identify_flight(flight, ignore_quality=ignore_quality, quality_checked=quality_checked)
    return rep.to_json(), flight_signals(flight), rep.mass
