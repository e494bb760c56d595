"""One event timeline of a flight: contacts (pushes), cargo events and disturbances, found once and shared.

``palletrone-ident`` (its ``events`` key), ``palletrone-ident compare`` (``disturbances``, the cargo events it
splits the static levels at) and the review (``events/…``) all read :func:`flight_events`, computed once per
flight from its :class:`~replay.flight.FlightAnalysis`, so they never contradict each other.

The rules (times in s from the first IMU sample):

* **contacts** — the spans where the DOBs see a person at the handle (:func:`ident.mass.quiet_mask`: a horizontal
  force above 1.5 N, a yaw torque above 0.5 N·m, or the roll/pitch torque changing, with 0.3 s guards), merged over
  gaps shorter than :data:`CONTACT_MERGE_S` and kept when at least :data:`CONTACT_MIN_S` long;
* **cargo events** — the boundaries of the mass segments (:func:`ident.mass.identify_mass`): a step of the
  per-sample mass (Eq. 1-2 with the human vertical force from the pitch torque, Eq. 8) of at least 0.3 kg that
  *stays*: a step that reverts within :data:`ident.mass.REVERT_S` is a disturbance (below), and a segment too short
  to estimate a mass with its standard error (:data:`ident.mass.MIN_SEGMENT_S`) is merged into its neighbour. A step
  up is a ``load``, a step down an ``unload``;
* **disturbances** — an external wrench that is not a person at the handle: (a) a force without the moment about
  the CoM that ᴮp_h would give it (Eq. 2: a gust at the CoM, a tether, a weight being set down), on the DOB's
  ``[E_f, E_t]`` (0.1 s moving average, each mass segment's static level — the median of its contact-free samples
  outside the reverted steps of (b) — removed, the handle vector taken from the
  segment's identified CoM, the cargo's inertia removed with the segment's identified mass), where
  the force is ≥ 3 N, |m| ≥ 0.5 N·m and the torque seen along m is below half of it for ≥ 0.5 s
  (:data:`DIST_FORCE_N`, :data:`DIST_MOMENT_NM`);
  (b) a vertical force that only the static routes see and that reverts within ``REVERT_S`` (a downdraft at the CoM:
  the identification's rejected mass step), or that built up and ran into a cargo event.

What the timeline cannot tell is in its ``warnings`` (the identification report's, so ``palletrone-ident`` prints
them): a force along the handle's line (its moment about the CoM below 0.5 N·m: a push at the handle and a force at
the CoM have the same wrench there, so it is taken for the person's; "disturbances not judged at …"), a segment with
no contact-free samples for the static level, a disturbance at a force's release, from the filters' start-up or to
the log's end ("disturbance at … unconfirmed: …"), and a cargo event inside a disturbance ("mass segment boundary at
… not confirmed as cargo: a force at the CoM … spans it").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

from replay.flight import FlightAnalysis
from replay.rotations import cross_rows

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SETTLE_S = 0.5  # s, the filters' start-up: no disturbance is flagged before it
DIST_MOMENT_NM, DIST_FORCE_N, DIST_SEEN, DIST_MIN_S, DIST_MERGE_S = 0.5, 3.0, 0.5, 0.5, 0.2
"""The disturbance rule: a force of at least 3 N (above the DOB's own 1-2 N error from the actuators' lags while
the controller works, e.g. against a twist of an off-centre load) whose handle moment, at least 0.5 N·m, is less
than half seen as torque, for at least 0.5 s (gaps below 0.2 s closed). 0.5 s, not 0.3 s (issue 16): on 200 random
flights 11 of the 25 false alarms were 0.3-0.5 s at a push's release (the DOBs' and the actuators' lags), against 1
of the 23 true spans flagged on the same flights; the scored truth's minimum follows (:data:`ident.score.TRUE_MIN_S`),
so a force at the CoM shorter than 0.5 s is one the rule does not claim to see."""
CONFIRM_MIN_S = 0.3
"""s: the lag-matched moment check must flag at least this much of a span (:func:`moment_disturbances`; the rule's
minimum before it was 0.5 s)."""
CONTACT_MERGE_S, CONTACT_MIN_S = 0.2, 0.2
REVERT_GUARD_S = 0.3
"""s: around a reverted mass step (a downdraft), the samples left out of the static levels besides the step's own."""
MOMENT_REASON = "force without the moment about the CoM a push at the handle p_h would give (Eq. 2)"
REVERT_REASON = "vertical force without the handle's pitch torque that reverted within {:g} s (not cargo)"
INTO_CARGO_REASON = ("vertical force without the handle's pitch torque that built up (not at once, as cargo placed "
                     "steps) and ran into a cargo event (not cargo)")


WEAK_FORCE_N = 2.0
"""N: a force without its moment between this and :data:`DIST_FORCE_N`, or one along the handle's line above it, is
one the rule cannot judge (its warning, :func:`moment_disturbances`' ``ambiguous``)."""
LEVEL_MIN_S = 0.5
"""s: a mass segment with fewer contact-free samples than this has no static level to judge disturbances against
(its warning; the post-flight estimates' ``MIN_QUIET_S`` too)."""
CARGO_NEAR_S = 0.3
"""s: a cargo event this near a disturbance (a force at the CoM) is not confirmed (its warning)."""
BLIND_WARNING = ("disturbances not judged at {a:.2f}-{b:.2f} s: a force along the handle's line (no moment about the "
                 "CoM to tell a push at the handle from a force at the CoM, Eq. 2), or one without its moment but "
                 "below the 3 N threshold; taken for the person's, it may be a gust or a pull")
UNLEVELLED_WARNING = ("disturbances in segment {i} ({a:.1f}-{b:.1f} s) judged against the segment's median: it has no "
                      "contact-free samples for a static level, so a force at the CoM filling it is not seen and what "
                      "is flagged in it is unconfirmed")


def dilate(mask: BoolArray, n: int) -> BoolArray:
    """True within ``n`` samples of any True of ``mask`` (N,)."""
    if n <= 0 or not mask.any():
        return mask.copy()
    return np.asarray(uniform_filter1d(mask.astype(float), 2 * n + 1, mode="nearest") > 1e-9)


def runs(mask: BoolArray) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of ``mask`` (N,)."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


@dataclass(frozen=True)
class Span:
    """A stretch of the flight, s from the first IMU sample."""

    t_start_s: float
    t_end_s: float

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def to_json(self) -> dict[str, Any]:
        return {"t_start_s": self.t_start_s, "t_end_s": self.t_end_s, "duration_s": self.duration_s}


@dataclass(frozen=True)
class CargoEvent:
    """A mass step that stayed: ``t_s`` (s from the first IMU sample), the segment masses either side (kg)."""

    t_s: float
    mass_before_kg: float
    mass_after_kg: float

    @property
    def kind(self) -> str:
        return "load" if self.mass_after_kg > self.mass_before_kg else "unload"

    def to_json(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "kind": self.kind, "mass_before_kg": self.mass_before_kg,
                "mass_after_kg": self.mass_after_kg, "delta_kg": self.mass_after_kg - self.mass_before_kg}


@dataclass(frozen=True)
class Disturbance:
    """An external wrench that is not a person at the handle (see the module docstring); forces N body FRD."""

    t_start_s: float
    t_end_s: float
    duration_s: float
    peak_force_N: float
    force_at_peak_N: tuple[float, float, float]
    handle_moment_Nm: float | None
    torque_seen_fraction: float | None
    source: str
    reason: str

    def to_json(self) -> dict[str, Any]:
        return {"t_start_s": self.t_start_s, "t_end_s": self.t_end_s, "duration_s": self.duration_s,
                "peak_force_N": self.peak_force_N, "force_at_peak_N": list(self.force_at_peak_N),
                "handle_moment_Nm": self.handle_moment_Nm, "torque_seen_fraction": self.torque_seen_fraction,
                "source": self.source, "reason": self.reason}


@dataclass
class EventTimeline:
    """Contacts, cargo events and disturbances of one flight, each sorted by time."""

    contacts: list[Span] = field(default_factory=list)
    cargo_events: list[CargoEvent] = field(default_factory=list)
    disturbances: list[Disturbance] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # what the timeline cannot tell (the report's warnings)

    @property
    def cargo_times_s(self) -> list[float]:
        return [e.t_s for e in self.cargo_events]

    def to_json(self) -> dict[str, Any]:
        """The ``events`` object of ``palletrone-ident --json``."""
        return {"contacts": [c.to_json() for c in self.contacts],
                "cargo_events": [e.to_json() for e in self.cargo_events],
                "disturbances": [d.to_json() for d in self.disturbances]}


def flight_events(flight: FlightAnalysis) -> EventTimeline:
    """The flight's event timeline, once per flight (see the module docstring)."""
    return flight.cached("ident.events", lambda: _timeline(flight))


def _timeline(flight: FlightAnalysis) -> EventTimeline:
    from .mass import BOUNDARY_UNCONFIRMED, flight_mass, flight_signals, quiet_mask, segment_bounds

    sig = flight_signals(flight)
    mass = flight_mass(flight)
    quiet = quiet_mask(sig, flight.params.nominal.handle_arm, 1.5, 0.5)
    t_s, dt = sig.t_s, sig.dt
    busy = ~quiet
    gap = round(CONTACT_MERGE_S / dt)
    busy = ~dilate(~dilate(busy, gap // 2), gap // 2)  # close short gaps
    contacts = [Span(float(t_s[a]), float(t_s[b - 1])) for a, b in runs(busy) if (b - a) * dt >= CONTACT_MIN_S]
    segs = mass.segments
    cargo = [CargoEvent(b.t_start_s, a.mass_kg, b.mass_kg) for a, b in itertools.pairwise(segs)]
    wrench = np.column_stack([sig.e_f, sig.e_t])
    # the external force with each segment's identified mass m instead of m̄: Q(m f - F_p) = E_f + (m - m̄) Q(f)
    # (Eq. 7): cargo's inertia while the vehicle accelerates is not a force at the CoM
    # (the IMU at the CoM, as in Eq. 1-2 and the simulator)
    m_bar = flight.params.nominal.mass
    extra = np.zeros_like(sig.f_imu)
    for seg, (a, b) in zip(mass.segments, segment_bounds(t_s, mass.segments), strict=True):
        if np.isfinite(seg.mass_kg):
            extra[a:b] = (seg.mass_kg - m_bar) * sig.f_imu[a:b]
    wrench[:, :3] += q_filtered(extra, flight)  # through Q_t, as E_f is (Eq. 7)
    del extra
    # the handle vector ᴮp_h - ᴮp_c per segment: the nominal one, shifted by the segment's identified CoM offset
    base_vec = np.asarray(flight.params.nominal.handle_vector, dtype=float)
    bounds = [0, *[int(np.searchsorted(t_s, e.t_s)) for e in cargo], len(t_s)]
    vectors = []
    for seg in segs:
        com = np.array([*(seg.com_offset_m or [0.0, 0.0]), 0.0], dtype=float)
        vectors.append(base_vec - np.where(np.isfinite(com), com, 0.0))
    # the static levels from the contact-free samples outside the reverted steps (a downdraft at the CoM is not
    # contact: its samples would otherwise set the level, and the rest of the segment show minus the downdraft as a
    # disturbance — random flight 3: a 6.5 N downdraft in a 14 s segment, -4.4 N flagged before and after it)
    level = quiet.copy()
    guard_n = round(REVERT_GUARD_S / dt)
    for r in mass.reverted:
        lo, hi = np.searchsorted(t_s, [r.t_start_s, r.t_end_s])
        level[max(0, int(lo) - guard_n) : int(hi) + guard_n + 1] = False
    blind: list[Span] = []
    dist = moment_disturbances(wrench, t_s, dt, level, bounds, vectors, "dob",
                               moment_force=lag_matched(wrench[:, :3], flight), ambiguous=blind, scratch=True)
    del wrench  # overwritten (scratch)
    g = flight.params.vehicle.gravity
    for r in mass.reverted:
        step = Disturbance(r.t_start_s, r.t_end_s, r.t_end_s - r.t_start_s, abs(r.delta_kg) * g,
                           (0.0, 0.0, r.delta_kg * g), None, None, "mass segmentation",
                           INTO_CARGO_REASON if r.ran_into_cargo else REVERT_REASON.format(mass.revert_s))
        over = [d for d in dist if d.t_start_s <= step.t_end_s and step.t_start_s <= d.t_end_s]
        if not over:
            dist.append(step)
            continue
        # one disturbance seen by both rules: one entry over the union of their spans, both reasons
        dist = [d for d in dist if d not in over]
        first = max(over, key=lambda d: d.peak_force_N)
        t0, t1 = min(step.t_start_s, *(d.t_start_s for d in over)), max(step.t_end_s, *(d.t_end_s for d in over))
        dist.append(replace(first, t_start_s=t0, t_end_s=t1, duration_s=t1 - t0,
                            source=f"{first.source} + {step.source}", reason=f"{first.reason}; {step.reason}"))
    dist.sort(key=lambda d: d.t_start_s)
    warnings = [BLIND_WARNING.format(a=s.t_start_s, b=s.t_end_s) for s in blind]
    arm = float(flight.params.nominal.handle_arm)
    pitch_moved = [_pitch_moved(sig.e_t[:, 1], t_s, d, arm) if d.source == "mass segmentation" else float("nan")
                   for d in dist]
    warnings += _unconfirmed(dist, contacts, float(t_s[-1]), [e.t_s for e in cargo], pitch_moved)
    k = max(1, round(LEVEL_MIN_S / dt))
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        if b - a > k and int(level[a:b].sum()) < k:
            warnings.append(UNLEVELLED_WARNING.format(i=i, a=float(t_s[a]), b=float(t_s[b - 1])))
    for e in cargo:
        over = [d for d in dist if d.source.startswith("dob")
                and d.t_start_s - CARGO_NEAR_S <= e.t_s <= d.t_end_s + CARGO_NEAR_S]
        if over:
            warnings.append(BOUNDARY_UNCONFIRMED.format(t=e.t_s) + f": a force at the CoM (the disturbance "
                            f"{over[0].t_start_s:.2f}-{over[0].t_end_s:.2f} s) spans it; a gust or a pull with a "
                            f"vertical part could explain the step")
    return EventTimeline(contacts, cargo, dist, warnings)


PITCH_MOVED = 0.3
"""The part of a vertical step's handle torque the pitch torque's level may move by with it before rule (b)'s step is
unconfirmed (:func:`_unconfirmed`)."""
CARGO_TRANSIENT_S = 1.0
"""s: after a cargo event, a disturbance that starts within this is unconfirmed (:func:`_unconfirmed`)."""
RELEASE_S, RELEASE_MAX_S = 0.6, 1.0
"""s: a disturbance shorter than :data:`RELEASE_MAX_S` that ends within :data:`RELEASE_S` of the end of the contact
it lies in, and starts at least 1 s into it, is at a force's release (:func:`_unconfirmed`)."""
UNCONFIRMED = "disturbance at {a:.2f}-{b:.2f} s unconfirmed: {why}"


def _unconfirmed(dist: list[Disturbance], contacts: list[Span], t_last: float,
                 cargo_s: list[float] | None = None, pitch_moved: list[float] | None = None) -> list[str]:
    """A warning for each disturbance of rule (a) the timeline cannot confirm (``contacts``: the contact spans, s;
    ``t_last``: the flight's last sample, s): at the release of a force it came late into (the DOBs' different lags
    and the actuators' own leave a force without its moment for a moment there: random flights 106, 183, 0.7-0.9 s
    flagged at a push's release), from the filters' start-up (no contact-free stretch before it to level against:
    83, 145), running to the end of the log (138, 189, 191: nothing after it to tell a level from a force) or within
    :data:`CARGO_TRANSIENT_S` after a cargo event (``cargo_s``, s: the DOBs settling to the new mass, 27), or at a
    force's rise (the first 0.5 s of a contact that goes on for a second more: 185). Rule (b)'s vertical steps are
    unconfirmed when the pitch torque moved with them (``pitch_moved``: per disturbance, the fraction of the step's
    handle torque ``x_h g Δm`` the torque's level moved by over its span, NaN for rule (a)'s) by at least
    :data:`PITCH_MOVED`: a vertical push at the handle the torque did not fully show could explain the step (a held
    push at a 100 Hz IMU: 8, 106)."""
    out = []
    for i, d in enumerate(dist):
        if d.source == "mass segmentation":
            moved = pitch_moved[i] if pitch_moved is not None and i < len(pitch_moved) else float("nan")
            if np.isfinite(moved) and moved >= PITCH_MOVED:
                out.append(UNCONFIRMED.format(a=d.t_start_s, b=d.t_end_s, why=(
                    f"the pitch torque moved with the step ({moved:.0%} of a push at the handle's): a vertical push "
                    f"the torque did not fully show could explain it")))
            continue
        if not d.source.startswith("dob"):
            continue
        why = None
        if any(0.0 <= d.t_start_s - t <= CARGO_TRANSIENT_S for t in cargo_s or []):
            why = "it starts just after a cargo event, while the DOBs settle to the new mass"
        elif d.t_start_s <= SETTLE_S + 0.05:
            why = "it starts with the filters' start-up, with no contact-free stretch before it to level against"
        elif d.t_end_s >= t_last - 0.05:
            why = "it runs to the end of the log, with no contact-free stretch after it to level against"
        elif d.duration_s < RELEASE_MAX_S and any(
                c.t_start_s + 1.0 <= d.t_start_s and c.t_end_s - RELEASE_S <= d.t_end_s <= c.t_end_s
                for c in contacts):
            why = ("it ends at a force's release, where the DOBs' different lags and the actuators' own leave a force "
                   "without its moment for a moment; a push released is as likely")
        elif d.duration_s < RELEASE_MAX_S and any(
                c.t_start_s <= d.t_start_s <= c.t_start_s + 0.5 and c.t_end_s >= d.t_end_s + 1.0 for c in contacts):
            why = ("it is at a force's rise, where the DOBs' different lags and the actuators' own leave a force "
                   "without its moment for a moment; a push rising is as likely")
        if why is not None:
            out.append(UNCONFIRMED.format(a=d.t_start_s, b=d.t_end_s, why=why))
    return out


def _pitch_moved(e_ty: FloatArray, t_s: FloatArray, d: Disturbance, arm: float) -> float:
    """How far the pitch torque's level (``e_ty`` (N,) N·m on the stamps ``t_s`` (N,) s) moved over a vertical step
    ``d`` (rule (b); its force ``force_at_peak_N[2]``, N), against the 1 s either side of it, as a fraction of the
    torque ``arm`` (m, x_h - x_c) times that force, which a push at the handle gives (Eq. 8); NaN when it cannot
    tell."""
    inside = (t_s >= d.t_start_s) & (t_s <= d.t_end_s)
    before = (t_s >= d.t_start_s - 1.0) & (t_s < d.t_start_s - 0.1)
    after = (t_s > d.t_end_s + 0.1) & (t_s <= d.t_end_s + 1.0)
    force = abs(d.force_at_peak_N[2])
    if not inside.any() or not (before | after).any() or force == 0 or arm == 0:
        return float("nan")
    return abs(float(np.median(e_ty[inside])) - float(np.median(e_ty[before | after]))) / abs(arm * force)


def q_filtered(f_imu: FloatArray, flight: FlightAnalysis) -> FloatArray:
    """A force ``f_imu`` (N, 3) body FRD through the translational DOB's Q_t (horizontal for x, y; vertical for z),
    discretized at the flight's rate: what the DOB's E_f contains of it (Eq. 7)."""
    from scipy.signal import lfilter

    from replay.blocks.lti import discretize, lowpass_tf

    p = flight.params
    out = np.empty_like(f_imu)
    for j, q in enumerate((p.dob.translational.horizontal,) * 2 + (p.dob.translational.vertical,)):
        num, den = lowpass_tf(q.cutoff, q.order, q.damping)
        b, a = discretize([num], den, flight.clock.dt_s, p.loop.discretization)
        x = f_imu[:, j]
        out[:, j] = lfilter(b[0], a, x - x[0]) + x[0]  # started at rest at the first sample
    return out


@dataclass(frozen=True)
class LagMatched:
    """The force DOB's estimate ``e_f`` (N, 3) N body FRD as the torque DOB would see the same force's moment: each
    force axis j through ``Q_r^i / Q_t^j`` for each torque axis i (Fig. 3: E_f = Q_t F, E_t = Q_r (r x F) for a force
    at the handle, so ``r x (Q_r / Q_t) E_f`` has the torque estimate's own lag). Without it a push released abruptly
    leaves, for ~0.3 s, a force estimate that has decayed (first order, 15 rad/s) beside a torque estimate that has
    not (second order, 10 rad/s): a force without its moment, flagged (random flight 8, 12.49-12.79 s).

    Made a column at a time (:meth:`column`), when asked: not an (N, 3, 3) array of the whole flight (~43 MB, twice,
    for 10 minutes at 1 kHz: the review's peak memory, issue 12)."""

    e_f: FloatArray
    flight: FlightAnalysis

    def column(self, i: int, j: int) -> FloatArray:
        """(N,) N: force axis j as torque axis i sees it (``[:, i, j]`` of the whole array)."""
        from scipy.signal import lfilter

        from replay.blocks.lti import discretize, lowpass_tf

        p = self.flight.params
        r = (p.dob.rotational.roll, p.dob.rotational.pitch, p.dob.rotational.yaw)[i]
        t = ((p.dob.translational.horizontal,) * 2 + (p.dob.translational.vertical,))[j]
        nr, dr = lowpass_tf(r.cutoff, r.order, r.damping)
        nt, dt_ = lowpass_tf(t.cutoff, t.order, t.damping)
        num, den = np.polymul(nr, dt_), np.polymul(dr, nt)  # Q_r / Q_t (proper: Q_r's degree >= Q_t's)
        b, a = discretize([num], den, self.flight.clock.dt_s, p.loop.discretization)
        x = self.e_f[:, j]
        out: FloatArray = lfilter(b[0], a, x - x[0]) + x[0]  # started at rest at the first sample
        return out


def lag_matched(e_f: FloatArray, flight: FlightAnalysis) -> LagMatched:
    """:class:`LagMatched` of the force DOB's estimate ``e_f`` (N, 3) N body FRD on ``flight``."""
    return LagMatched(e_f, flight)


def moment_disturbances(wrench: FloatArray, t_s: FloatArray, dt: float, quiet: BoolArray, bounds: list[int],
                        handle_vectors: list[FloatArray], source: str,
                        moment_force: LagMatched | None = None,
                        ambiguous: list[Span] | None = None, scratch: bool = False) -> list[Disturbance]:
    """Stretches of an external wrench inconsistent with a push at the handle (rule (a) of the module docstring).

    ``wrench`` (N, 6) ``[E_f, E_t]`` N, N·m body FRD on stamps ``t_s`` (N,) s (step ``dt`` s); ``quiet`` (N,) the
    contact-free samples (each segment's static level is their median); ``bounds``: the segment boundaries (indices,
    0 … N); ``handle_vectors``: per segment ᴮp_h - ᴮp_c (3,) m, body FRD. ``moment_force``: the force as each torque
    axis sees it (:func:`lag_matched`, N body FRD): a span flagged on the force of ``wrench`` is kept
    only when the rule, its handle moment computed from this force instead (averaged and levelled as the wrench
    is), flags at least :data:`CONFIRM_MIN_S` of it too — its times stay those of the first rule (a gust's onset is not
    delayed by the torque DOB's lag), and a span only the DOBs' different lags made is dropped; ``None``: no such
    confirmation (a post-flight wrench, with no filter lag to match). ``ambiguous``: when a list, the stretches
    where the rule cannot judge are appended to it — for at least :data:`DIST_MIN_S`, a force of at least
    :data:`WEAK_FORCE_N` whose handle moment is below :data:`DIST_MOMENT_NM` (a force along the handle's line
    ᴮp_h - ᴮp_c: a push at the handle and a force at the CoM have the same wrench there), or one below
    :data:`DIST_FORCE_N` whose moment is less than half seen (a force at the CoM the DOB sees weaker than the
    threshold: random flights 69, 159, 166, tethers of 3-4 N seen as 2-2.5 N). ``scratch``: ``wrench`` is the
    caller's own copy, which may be overwritten (no second (N, 6) array: the review's peak memory, issue 12)."""
    n = len(t_s)
    k = max(1, round(0.1 / dt))
    segments = []  # (segment, a, b, its contact-free samples)
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        if b > a:
            segments.append((i, a, b, np.flatnonzero(quiet[a:b]) + a))
    mm = None  # the handle moment (pitch, yaw) of the lag-matched force (before ``wrench`` may be overwritten)
    if moment_force is not None:
        mm = np.zeros((n, 2))  # columns: pitch, yaw
        for ax in (1, 2):  # (r x F)_i = sum_j [r]x_ij F_j, F_j as torque axis i sees it ([r]x_ii = 0)
            for j in (c for c in range(3) if c != ax):
                fm = uniform_filter1d(moment_force.column(ax, j), k, mode="nearest")  # averaged and levelled as d
                for i, a, b, q in segments:
                    fm[a:b] -= np.median(fm[q] if len(q) >= k else fm[a:b])
                    if handle_vectors:
                        r = handle_vectors[min(i, len(handle_vectors) - 1)]
                        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
                        mm[a:b, ax - 1] += skew[ax, j] * fm[a:b]
                del fm
    # averaged over 0.1 s, then less each segment's static level, in place
    if scratch:
        uniform_filter1d(wrench, k, axis=0, mode="nearest", output=wrench)  # line by line: in place is exact
        d = wrench
    else:
        d = uniform_filter1d(wrench, k, axis=0, mode="nearest")
    m = np.zeros((n, 2))  # the handle moment of the force (Eq. 2): its pitch and yaw, all rule (a) looks at
    for i, a, b, q in segments:
        d[a:b] -= np.median(d[q] if len(q) >= k else d[a:b], axis=0)
        if handle_vectors:  # Eq. (2): the moment a force at the handle has about the CoM
            cross_rows(handle_vectors[min(i, len(handle_vectors) - 1)], d[a:b, :3], m[a:b], (1, 2))
    f, tq = d[:, :3], d[:, 3:]
    t_yz = tq[:, 1:]  # pitch and yaw: the person's own twist is free only in roll (and yaw, lumped)
    fn = row_norm(f)
    flag, mag, seen = _unseen(fn, t_yz, m, t_s, dt)
    if ambiguous is not None:
        blind = (fn >= WEAK_FORCE_N) & ((mag < DIST_MOMENT_NM) | ((fn < DIST_FORCE_N) & (seen < DIST_SEEN))) \
            & (t_s >= SETTLE_S)
        gap = round(DIST_MERGE_S / dt)
        blind = ~dilate(~dilate(blind, gap // 2), gap // 2)
        ambiguous += [Span(float(t_s[a]), float(t_s[b - 1])) for a, b in runs(blind) if (b - a) * dt >= DIST_MIN_S]
    confirm = None if mm is None else _unseen(fn, t_yz, mm, t_s, dt)[0]
    spans = []
    for a, b in runs(flag):
        if (b - a) * dt < DIST_MIN_S:
            continue
        if confirm is not None and not _confirmed(confirm, a, b, dt):
            continue  # only the filters' different lags made it (a push's rise or release)
        peak = int(a + np.argmax(np.linalg.norm(f[a:b], axis=1)))
        fp = f[peak]
        spans.append(Disturbance(float(t_s[a]), float(t_s[b - 1]), float((b - a) * dt), float(np.linalg.norm(fp)),
                                 (float(fp[0]), float(fp[1]), float(fp[2])), float(np.median(mag[a:b])),
                                 float(np.median(seen[a:b])), source, MOMENT_REASON))
    return spans


ROWS = 1 << 16  # rows per piece of the row-wise helpers below (a few MB of temporaries at a time)


def row_norm(x: FloatArray) -> FloatArray:
    """``np.linalg.norm(x, axis=1)`` of ``x`` (N, k), the same to the bit, a piece of :data:`ROWS` rows at a time: no
    (N, k) temporary of the whole flight (the review's peak memory, issue 12)."""
    out = np.empty(len(x))
    for a in range(0, len(x), ROWS):
        out[a : a + ROWS] = np.linalg.norm(x[a : a + ROWS], axis=1)
    return out


def _unseen(fn: FloatArray, t_yz: FloatArray, m_yz: FloatArray, t_s: FloatArray,
            dt: float) -> tuple[BoolArray, FloatArray, FloatArray]:
    """Rule (a) per sample, on the stamps ``t_s`` (N,) s of step ``dt`` s: the force of magnitude ``fn`` (N,) N whose
    handle moment ``m_yz`` (N, 2) N·m (pitch, yaw; body FRD)
    the torque ``t_yz`` (N, 2) N·m shows less than :data:`DIST_SEEN` of (short gaps closed); with the moment's
    magnitude and the fraction seen, (N,) each."""
    mag = row_norm(m_yz)
    with np.errstate(divide="ignore", invalid="ignore"):
        seen = np.einsum("ij,ij->i", t_yz, m_yz) / mag**2  # fraction of the handle moment the torque shows
    flag = ((mag >= DIST_MOMENT_NM) & (fn >= DIST_FORCE_N) & (seen < DIST_SEEN)
            & (t_s >= SETTLE_S))
    gap = round(DIST_MERGE_S / dt)
    return ~dilate(~dilate(flag, gap // 2), gap // 2), mag, seen  # close short gaps


def _confirmed(confirm: BoolArray, a: int, b: int, dt: float) -> bool:
    """Whether the samples ``a … b - 1`` hold a run of ``confirm`` (N,) bool of at least :data:`CONFIRM_MIN_S` (samples
    ``dt`` s apart)."""
    return any((d1 - c0) * dt >= CONFIRM_MIN_S for c0, d1 in runs(confirm[a:b]))
