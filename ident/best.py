"""The best post-flight estimate of the human wrench (and of the external one), and the push statistics taken from it
(issue 15, item 4).

**The rule** (reads no truth; one estimator for every flight): the best post-flight estimate is :data:`BEST_ESTIMATOR`,
``zero-phase`` — the post-flight residual (each mass segment's identified mass, CoM and inertia, the measured or
identified-lag actuator wrench, static offsets removed: :func:`ident.estimators.postflight.residual_of`) low-passed
forward and backward at the cut-off the flight's own noise sets. Why this one, from the comparison's RMSE against the
simulators' truth (README, the comparison tables): of the two smoothers it is the better on the human force of 11 of
the 16 flights measured (the sample flights and flights re-simulated at 200-500 Hz with other masses, each with and
without its ``actuators`` stream; ``kf-rts`` is better on the ident-excitation ones, by at most 0.04 N), on the yaw
torque of 13 (``kf-rts``'s torque tuning picks a wide band), and it costs a third of ``kf-rts`` with its tuning;
both have no lag. ``dob-id`` is causal: it keeps the DOB's lag (50-65 ms) and is not a candidate. The external wrench
``[E_f, E_t]`` is the same estimator's: what the identified dynamics leave unexplained (the cargo is in the mass, not
in it; a gust or a tether at the CoM is). The human wrench is its Eq. (8) rows without the event timeline's isolated
disturbances (a force without the handle's moment that rose from and fell back to no force: a gust, a tether; the
human force is 0 there and the external wrench keeps it, ``extra['disturbance']`` 1); one across a push stays with
the person, flagged 0.5 (:func:`ident.estimators.postflight.disturbance_split`).

:func:`best_estimate` is computed once per flight and shared by ``palletrone-ident`` (:func:`human_wrench_stats`,
the FRF's and the rendered admittance's input), ``compare`` and the review (``estimators/<channel>/best``,
``estimators/external/best/…``).

**The push statistics** (:class:`HumanWrench`, the ``human_wrench`` key of ``palletrone-ident --json`` and the
``human_wrench_*`` columns of ``batch``): per channel of the human wrench (``fx``, ``fy``, ``fz`` N, ``tz`` N·m; body
FRD, +x forward, +z down), over the **contact spans** of the event timeline (:func:`ident.events.flight_events`: where
the DOBs see a person at the handle, with their 0.3 s guards) without the timeline's disturbances (a force that is not
a push at the handle) and without the samples the estimate flags (its edges, within 0.5 s of a cargo event):

* ``peak_N`` / ``peak_Nm``: the estimate at its largest magnitude (signed: its direction), at ``peak_t_s``;
* ``impulse_Ns`` / ``impulse_Nms``: its integral over those samples (signed: pushes forward and back cancel);
* ``mean_push_N`` / ``mean_push_Nm``: the impulse per second of contact counted (the mean push while in contact).

``None`` without a contact span. ``contact_s``: the seconds counted, ``excluded_s``: the contact seconds left out
(flagged, or a disturbance).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis

from .estimators import HUMAN_CHANNELS, EstimatorOutput, FlightInputs, run_estimator

FloatArray = NDArray[np.float64]
BEST_ESTIMATOR = "zero-phase"
"""The post-flight estimate the reports and the review show as the best (see the module docstring for the rule)."""


def best_label(estimator: str = BEST_ESTIMATOR) -> str:
    """How the review and the reports name the best estimate: ``post-flight best (zero-phase)``."""
    return f"post-flight best ({estimator})"


def best_estimate(flight: FlightAnalysis) -> EstimatorOutput:
    """:data:`BEST_ESTIMATOR`'s output on the flight (``wrench`` (N, 6) ``[E_f, E_t]``, ``human`` (N, 4), body FRD, N
    and N·m, on the IMU stamps; ``extra['edge']``, ``extra['cargo_event']``), once per flight; shared, read-only."""
    return flight.cached(("ident.best", BEST_ESTIMATOR), lambda: run_estimator(BEST_ESTIMATOR, FlightInputs(flight)))


def best_input(flight: FlightAnalysis) -> tuple[FloatArray, FloatArray, str]:
    """The best estimate before its low-pass, for the analyses that reject noise themselves (the FRF's Welch
    averaging and coherence, the rendered admittance's low-pass applied to force and motion alike): the human force
    (N, 3) N and the torque about the CoM (N, 3) N·m, body FRD on the IMU stamps — the post-flight residual
    (:func:`ident.estimators.postflight.residual_of`) — and its source. Why not the low-passed estimate: a low-pass of
    the input alone raises H1 by 1 / |B(f)|² near its cut-off (exp1-4dof's fidelity 5.85 -> 6.41 dB, a 500 Hz exp3
    flight's 9.05 -> 18.6 dB) and leaves the admittance's force and motion filtered differently; dividing the known
    zero-phase B out again gives back the residual's H1 exactly. Read-only, shared."""
    from .estimators.postflight import residual_of

    res = residual_of(flight)
    return res.force, res.torque, (f"{best_label()} before its low-pass: the post-flight residual m f - F_p "
                                   f"(identified mass per segment, F_p from {res.source}, static offsets removed)")


def flagged(out: EstimatorOutput) -> NDArray[np.bool_]:
    """(N,) True where ``out`` flags its own estimate (``extra['edge']``, ``extra['cargo_event']``)."""
    mask = np.zeros(len(out.t_ns), dtype=bool)
    for key in ("edge", "cargo_event"):
        x = out.extra.get(key)
        if x is not None and len(x) == len(mask):
            mask |= np.asarray(x) > 0
    return mask


@dataclass(frozen=True)
class AxisPush:
    """One channel's push statistics (see the module docstring): N, N·s for forces; N·m, N·m·s for ``tz``; body
    FRD. ``None`` where not computed (no contact)."""

    peak: float | None = None
    peak_t_s: float | None = None
    impulse: float | None = None
    mean_push: float | None = None

    def to_json(self, torque: bool) -> dict[str, Any]:
        unit, imp = ("Nm", "Nms") if torque else ("N", "Ns")
        return {f"peak_{unit}": self.peak, "peak_t_s": self.peak_t_s, f"impulse_{imp}": self.impulse,
                f"mean_push_{unit}": self.mean_push}


@dataclass(frozen=True)
class HumanWrench:
    """The push statistics of a flight from its best estimate (see the module docstring): ``axes`` per channel of
    :data:`ident.estimators.HUMAN_CHANNELS`; ``contacts`` the spans counted, ``contact_s`` their seconds without
    the flagged samples, ``excluded_s`` the flagged ones."""

    estimator: str
    contacts: int
    contact_s: float
    excluded_s: float
    axes: dict[str, AxisPush] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The ``human_wrench`` key of ``palletrone-ident --json`` (README)."""
        out: dict[str, Any] = {"estimator": self.estimator, "label": best_label(self.estimator),
                               "contacts": self.contacts, "contact_s": self.contact_s, "excluded_s": self.excluded_s}
        for ch in HUMAN_CHANNELS:
            out[ch] = self.axes.get(ch, AxisPush()).to_json(ch == "tz")
        return out


def human_wrench_stats(flight: FlightAnalysis) -> HumanWrench:
    """The push statistics of ``flight`` from :func:`best_estimate` over the event timeline's contact spans (see the
    module docstring); once per flight."""
    return flight.cached("ident.best.human_wrench", lambda: _stats(flight))


def _stats(flight: FlightAnalysis) -> HumanWrench:
    from .events import flight_events

    out = best_estimate(flight)
    t_s = (out.t_ns - out.t_ns[0]) * 1e-9
    dt = flight.clock.dt_s
    timeline = flight_events(flight)
    spans = timeline.contacts

    def within(items: list[Any]) -> NDArray[np.bool_]:
        mask = np.zeros(len(t_s), dtype=bool)
        for sp in items:
            a = int(np.searchsorted(t_s, sp.t_start_s, side="left"))
            b = int(np.searchsorted(t_s, sp.t_end_s, side="right"))
            mask[a:b] = True
        return mask

    contact = within(spans)
    bad = flagged(out) | within(timeline.disturbances)  # a disturbance is not the person's push
    use = contact & ~bad
    stats = HumanWrench(out.name, len(spans), float(use.sum() * dt), float((contact & bad).sum() * dt))
    if not use.any():
        return stats
    idx = np.flatnonzero(use)
    for j, ch in enumerate(HUMAN_CHANNELS):
        x = out.human[idx, j]
        k = int(np.argmax(np.abs(x)))
        impulse = float(x.sum() * dt)  # the samples' rectangle rule (one IMU interval each)
        stats.axes[ch] = AxisPush(float(x[k]), float(t_s[idx[k]]), impulse, impulse / (len(idx) * dt))
    return stats
