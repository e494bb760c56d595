"""Post-flight estimates of the human wrench: what a tool that knows the whole flight and its identified mass can do
that the vehicle could not (issue 15).

All three post-flight estimators (``dob-id``, ``zero-phase`` here, ``kf-rts`` in :mod:`ident.estimators.smoother`)
work on one **post-flight residual** (:func:`residual_of`, once per flight): the part of the dynamics that each mass
segment's identified mass, CoM and inertia leave unexplained, ``H_f = m f - F_p`` and ``E_t = J a + W x J W - T``
(Eq. 1-2, about the identified CoM), body FRD, N and N·m on the IMU stamps. ``F_p``, ``T`` are the measured
``actuators``' wrench when logged (filled between its samples by the identified lags when logged slower than the
IMU, :func:`ident.actuators.measured_between_samples`: the sample flights' 200 Hz actuators, interpolated linearly,
left their aliased jitter in the residual, 0.070 / 0.028 / 0.031 N in exp3-cargo's zero-phase, leading the truth by
1-3 ms; filled, 0.013 / 0.008 / 0.010 N and 0 / -1 / -2 ms, as with a 1 kHz log), else the command through each
channel's lag and dead time identified from the flight (:mod:`ident.actuators`: the raw command left the actuators'
lag in the residual, 0.46-1.42 N RMSE on fx against 0.07-0.22 N with it; a channel whose lag the flight cannot tell
takes the lag of those driven by the same actuators, :func:`ident.actuators.with_shared_lags`, with a warning — on
exp3-cargo without actuators tz's raw command led the truth by 53 ms). Each segment's static offsets (an
accelerometer bias times the mass, ~0.2 N on the sample flights; a CoM a few mm off) are removed: their medians over
the segment's contact-free samples, by the residual's own mask (:class:`ident.inertia._ContactMask`, judged on 100
Hz block means against the segment's median) where it agrees with the DOBs' absolute one
(:func:`ident.mass.quiet_mask`), else by the DOBs', and only when plausible as a bias (:func:`static_offsets`: a
10-minute flight pushed 85 % of the time had its 7 N push removed as an offset by the median-relative mask alone).

``dob-id`` — the paper's DOB on that residual: the same Q_t (first order, 15 rad/s on the paper's profile),
discretized the same way, over ``H_f`` — what the on-board DOB would have estimated with the right mass and the
wrench that really acted (by the linearity of Eq. 7, ``Q_t(m f - F_p)``). Still causal and at the DOB's bandwidth:
cargo's inertia is no longer read as a push, the actuators' lag no longer as a force; f_z from the force channel (the
cargo is in m), except in a segment whose mass is uncertain (below), where Eq. (8)'s pitch-torque route stays. The
torques are the replay's (Eq. 8's e_t,z): the acting wrench made tz worse there (exp3-cargo 0.31 against 0.21 N·m:
the command's lead over the actuators happens to offset part of the rotational Q's lag).

What limits ``dob-id``: its Q_t's own lag. The same Q_t applied to the *exact* human force (the simulator's truth)
is already 0.379 / 0.230 / 0.214 N RMSE from it on exp3-cargo, against the on-board DOB's 0.979 / 0.587 / 0.559: no
estimator at the DOB's bandwidth can be more than 61 / 61 / 62 % better there; ``dob-id`` is 0.376 / 0.226 / 0.211
(62 / 61 / 62 %; the static offsets removed, the truth's are not). On a 250 Hz exp3 flight of a 7.0 kg vehicle, whose
DOB error is less the cargo's, the bound is 53 / 52 / 61 % and ``dob-id`` gets 53 / 52 / 61. On flights without cargo
the on-board DOB's error from the command's lead partly offsets its Q lag on fy (exp1-4dof at 500 / 250 Hz: 0.92 /
0.90 N against ``dob-id``'s 1.01, the same Q on the truth's 1.01; the 1 kHz exp1-4dof sample 1.004 against 1.006), so
there ``dob-id`` is better on fx, fz and the force vector, up to 12 % worse on fy (README, the post-flight table).

``zero-phase`` — the residual low-passed forward and backward (Butterworth, order 2: no lag) at a cut-off chosen
from the flight's own noise (:func:`noise_cutoff_hz`). Its first and last :data:`EDGE_S` are the filter's start-up,
flagged in ``extra['edge']``. Its human wrench (and ``kf-rts``'s) leaves out the event timeline's disturbances — a
force without the handle's moment, a gust or a tether (:func:`disturbance_split`): isolated, they go to the external
wrench (the human force 0 there, ``extra['disturbance']`` 1; wind-gust's f_x 4.45 -> 0.043 N, exp2-pulley's 4.55 ->
0.009 N); across a push, they stay with the person, flagged 0.5.

The what-if of the mass mismatch (:func:`mass_what_if`, ``compare``'s ``mass_what_if``): the on-board DOB against
itself with each segment's identified mass, CoM and inertia (:func:`mass_corrected_onboard`, exact by the DOBs'
linearity), per channel and segment: :data:`WHAT_IF_DEFINITION`.

Honest limits, shared by the three (``extra`` and ``notes['warnings']`` of each output, counted by ``compare``):

* **an uncertain mass falls back to the nominal one** (:func:`mass_uncertainty`): a segment whose identified mass is
  missing, implausible (:data:`ident.gate.PLAUSIBLE`), without a standard error or with one above
  :data:`MAX_MASS_STD_REL` of the nominal mass, or shorter than :data:`ident.mass.MIN_SEGMENT_S` is computed with
  ``nominal.mass`` (and ``dob-id`` takes its f_z from Eq. 8), with a warning naming the segment and the reason. A
  segment without a quiet stretch is judged by its standard error, not refused: its mass then comes from the
  vertical least squares (:mod:`ident.mass`), which on ident-excitation's cargo segment (no contact-free sample by
  the DOBs' mask) is 10.568 ± 0.041 kg against the true 10.565 — the nominal 7.635 there would read the cargo's
  28.7 N weight and its inertia as a push. A segment with fewer than :data:`MIN_QUIET_S` contact-free seconds by
  either mask, or whose offsets are above an accelerometer bias (:data:`MAX_OFFSET_ACCEL` × the mass), keeps its
  static offsets (~0.2 N), with a warning: exp3-cargo, pushed from 0.8 to 11 s, has 0.11 s by the residual's mask
  (at the push's level: 7.0 N on f_x) and 0.88 s by the DOBs' (0.21 N), which are used;
* **cargo events are flagged**: ``extra['cargo_event']`` (N,) is 1 within :data:`CARGO_EVENT_S` of every mass
  segment boundary, where the mass is changing and neither segment's mass is right;
* **edges**: the smoothers flag their start-up at both ends (``extra['edge']``); ``compare`` reports the flagged
  fraction and an RMSE without the flagged samples beside the one over all of them;
* **disturbances** (the smoothers): ``extra['disturbance']`` 1 where a disturbance was given to the external wrench,
  0.5 where one across a push was left with the person (``notes['disturbances']``, one per span);
* **actuators' lags**: a channel whose lag is neither identified nor shared keeps its command, with a warning (its
  estimate leads by up to the actuators' lag).

All read no truth; none runs on the vehicle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis
from replay.rotations import cross_rows

from .base import EstimatorOutput, FlightInputs, rms_diff

if TYPE_CHECKING:
    from ident.mass import FlightSignals, Segment

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
CUTOFF_HZ = (0.5, 10.0)
"""Hz: the range the zero-phase cut-off is chosen in."""
SNR_AT_CUTOFF = 10.0
"""The cut-off is the highest frequency where the residual's spectrum stands this far above its noise floor."""
CUTOFF_FIT_S = 60.0
"""s: at most this much of the flight (1 s windows spread evenly over it) enters the cut-off's spectrum; a shorter
flight is taken whole (a 10-minute flight's Welch spectrum cost 0.4 s)."""
EDGE_S = 0.5
"""s at each end of the flight flagged as the zero-phase filter's start-up."""
MIN_QUIET_S = 0.5
"""s of contact-free samples a mass segment needs for its static offsets to be removed and its mass trusted."""
MAX_MASS_STD_REL = 0.05
"""A segment's identified mass with a standard error above this fraction of the nominal mass (0.38 kg on the
paper's 7.635 kg) is uncertain: the post-flight estimates use the nominal mass there. (The sample flights' errors are
0.011-0.10 kg; a 0.38 kg mass error reads as at most 0.4 N at the 1 m/s² a cart sees.)"""
CARGO_EVENT_S = 0.5
"""s either side of a mass segment boundary flagged in ``extra['cargo_event']``: the mass is changing there."""
MEDIAN_SAMPLES = 60_000
"""At most about this many contact-free samples, every k-th spread over the segment, enter the offsets' medians (a
minute at 1 kHz: the median's noise is then below 1e-3 N; a 10-minute flight's medians of every sample cost 0.1 s)."""
MAX_OFFSET_ACCEL = 0.5
"""m/s²: the static offsets' plausibility bound on f_x and f_y, times the segment's mass (5.3 N on exp3-cargo's
10.57 kg). A horizontal static offset is an accelerometer bias times the mass (the profiles' biases are 0.01-0.03
m/s², the randomized flights' up to 3x that, ~50 mg is the zero-g offset of an uncalibrated consumer MEMS part); one
above the bound is a push taken for the level, and the offsets are left in (with a warning). f_z is not bounded
(:func:`static_offsets`)."""
OFFSET_AGREE_N = 0.5
"""N: the offsets (f_x, f_y) of the residual's contact-free samples and of the DOBs' must agree within this for the
residual's (the finer mask) to be used; on the sample flights they agree to 0.005 N. The residual's mask is judged
against the segment's median, the DOBs' against zero (:func:`static_offsets`)."""
MASK_RATE_HZ = 100.0
"""Hz: the block-mean rate the offsets' contact-free mask is judged at (the mask low-passes at 5 Hz; 10x fewer samples
than the IMU's at 1 kHz)."""


def mass_uncertainty(seg: Segment, nominal_kg: float) -> str | None:
    """Why the identified mass of ``seg`` is not to be trusted by the post-flight estimates (``None``: it is):
    no mass, an implausible one (outside :data:`ident.gate.PLAUSIBLE` × ``nominal_kg``), no standard error or one
    above :data:`MAX_MASS_STD_REL` × ``nominal_kg``, or a segment shorter than :data:`ident.mass.MIN_SEGMENT_S`."""
    from ident.gate import PLAUSIBLE
    from ident.mass import MIN_SEGMENT_S

    m, sd = seg.mass_kg, seg.mass_std_kg
    if not np.isfinite(m):
        return "no mass identified"
    if not PLAUSIBLE[0] * nominal_kg <= m <= PLAUSIBLE[1] * nominal_kg:
        return f"{m:.3f} kg is implausible"
    if not np.isfinite(sd):
        return "no standard error"
    if sd > MAX_MASS_STD_REL * nominal_kg:
        return f"standard error {sd:.3f} kg > {MAX_MASS_STD_REL * nominal_kg:.3f} kg"
    duration = seg.t_end_s - seg.t_start_s
    if duration < MIN_SEGMENT_S:
        return f"a segment of {duration:.2f} s (needs {MIN_SEGMENT_S:g} s)"
    return None


@dataclass(frozen=True)
class SegmentMass:
    """How one mass segment entered the post-flight residual: its identified mass and standard error (kg, NaN when
    none), the mass used (kg: the identified one, or ``nominal.mass`` when ``reason`` says why not), the seconds of
    contact-free samples the offsets were taken on, the static offsets removed (6,) N, N·m body FRD (``None``: not
    removed, see :func:`static_offsets`) and the mask they were taken on (``residual``, ``dob`` or ``None``)."""

    t_start_s: float
    t_end_s: float
    identified_kg: float
    std_kg: float
    mass_kg: float
    reason: str | None
    contact_free_s: float
    offsets: list[float] | None
    offsets_mask: str | None = None

    @property
    def trusted(self) -> bool:
        return self.reason is None


@dataclass(frozen=True)
class PostFlightResidual:
    """The post-flight residual of a flight (see the module docstring). ``force`` (N, 3) N and ``torque`` (N, 3) N·m
    about the CoM, body FRD, on the IMU stamps, read-only; ``source``: where F_p, T came from; ``segments``: one
    :class:`SegmentMass` per mass segment, with ``bounds`` their sample ranges ``[a, b)``; ``cargo_event`` (N,) bool:
    within :data:`CARGO_EVENT_S` of a segment boundary; ``warnings``: one per segment whose mass fell back (and how
    its offsets were found)."""

    force: FloatArray
    torque: FloatArray
    source: str
    segments: list[SegmentMass]
    bounds: list[tuple[int, int]]
    cargo_event: BoolArray
    warnings: list[str] = field(default_factory=list)

    @property
    def offsets(self) -> list[list[float] | None]:
        """Per segment, the static offsets (6,) removed (the ``offsets_removed`` note of the estimators)."""
        return [None if s.offsets is None else list(s.offsets) for s in self.segments]

    def notes(self) -> dict[str, object]:
        """What every post-flight estimator says about its residual (its ``notes``)."""
        return {"mass": "identified per segment (ident.mass)",
                "mass_used_kg": [s.mass_kg for s in self.segments],
                "mass_fallback": [s.reason for s in self.segments],
                "offsets_removed": self.offsets, "contact_free_s": [s.contact_free_s for s in self.segments],
                "offsets_mask": [s.offsets_mask for s in self.segments],
                "wrench_source": self.source, "warnings": list(self.warnings)}

    def flags(self) -> dict[str, FloatArray]:
        """``extra['cargo_event']`` (N,): 1.0 within :data:`CARGO_EVENT_S` of a segment boundary, else 0.0."""
        return {"cargo_event": self.cargo_event.astype(float)}


def residual_of(flight: FlightAnalysis) -> PostFlightResidual:
    """The flight's post-flight residual (see the module docstring); once per flight, shared and read-only."""
    return flight.cached("ident.postflight.residual", lambda: _residual(flight))


def residual(flight: FlightAnalysis) -> tuple[FloatArray, FloatArray, list[list[float] | None], str]:
    """:func:`residual_of` as ``(force, torque, offsets, source)``: the external force (N, 3) N and torque about the
    CoM (N, 3) N·m, body FRD on the IMU stamps, each segment's static offsets (6,) removed and the wrench's source."""
    r = residual_of(flight)
    return r.force, r.torque, r.offsets, r.source


def _block_signals(s: FlightSignals, rows: slice, B: int) -> tuple[FlightSignals, int]:
    """The signals of ``rows`` as block means of ``B`` samples (the last partial block dropped) and the block count:
    what the offsets' contact-free mask is judged on (:data:`MASK_RATE_HZ`)."""
    from ident.mass import FlightSignals

    n = (rows.stop - rows.start) // B

    def blocks(x: FloatArray) -> FloatArray:
        out: FloatArray = x[rows.start : rows.start + n * B].reshape(n, B, *x.shape[1:]).mean(axis=1)
        return out

    t = s.t_ns[rows.start : rows.start + n * B : B]
    return FlightSignals(t, s.t_s[rows.start : rows.start + n * B : B], blocks(s.f_imu), blocks(s.gyro),
                         np.zeros((n, 6)), np.zeros((n, 3)), np.zeros((n, 3)), s.wrench_source, s.dt * B), n


def _contact_free(s: FlightSignals, rows: slice, m: float, force: FloatArray, t_com: FloatArray, alpha: FloatArray,
                  J: FloatArray) -> BoolArray:
    """The contact-free samples (b - a,) of ``rows`` = ``[a, b)``: :class:`ident.inertia._ContactMask` with mass
    ``m`` (kg), the actuators' force (N, 3) N and torque about the CoM (N, 3) N·m, the angular acceleration (N, 3)
    rad/s², all body FRD on the IMU stamps, and J (3, 3) kg·m², judged on block means at :data:`MASK_RATE_HZ` and
    given back per sample (a sample of the last partial block takes the block before it)."""
    from ident.inertia import _ContactMask

    n = rows.stop - rows.start
    B = max(1, round(1.0 / (MASK_RATE_HZ * s.dt)))
    if B == 1 or n < 32 * B:
        return _ContactMask(s, rows, m, force, t_com, alpha).mask(J)
    bs, nb = _block_signals(s, rows, B)

    def blocks(x: FloatArray) -> FloatArray:
        out: FloatArray = x[rows.start : rows.start + nb * B].reshape(nb, B, x.shape[1]).mean(axis=1)
        return out

    mask = _ContactMask(bs, slice(0, nb), m, blocks(force), blocks(t_com), blocks(alpha)).mask(J)
    out = np.repeat(mask, B)
    if len(out) < n:
        out = np.concatenate([out, np.full(n - len(out), bool(mask[-1]) if len(mask) else False)])
    return out


@dataclass(frozen=True)
class StaticOffsets:
    """A segment's static offsets (:func:`static_offsets`): ``offsets`` (6,) N, N·m body FRD to subtract (``None``:
    none removed), ``mask`` the contact-free mask they were taken on, ``contact_free_s`` its seconds (the longest
    mask's when none was usable), ``warnings`` why another mask was used or none."""

    offsets: FloatArray | None
    mask: str | None
    contact_free_s: float
    warnings: list[str] = field(default_factory=list)


def static_offsets(force: FloatArray, torque: FloatArray, masks: dict[str, BoolArray], dt: float,
                   mass_kg: float) -> StaticOffsets:
    """The static offsets of one mass segment's residual: ``force`` (n, 3) N and ``torque`` (n, 3) N·m, body FRD,
    every ``dt`` s; ``masks``: its contact-free samples (n,) by two rules, ``residual`` (:func:`_contact_free`) and
    ``dob`` (:func:`ident.mass.quiet_mask`, the event timeline's contact rule); ``mass_kg`` the mass the residual
    was computed with.

    The offsets are the medians over a mask's samples (at most :data:`MEDIAN_SAMPLES`, spread over the segment) of
    at least :data:`MIN_QUIET_S` s. The two masks are not alike: the residual's judges each sample against the
    segment's *median* (it sees a vertical push and the torques, which the DOBs' does not), so on a segment pushed
    more than half of the time its "contact-free" samples are those at the push's typical level — a 10-minute
    exp3-cargo flight (pushed 85 % of the time): 5.5 s at f_x = 6.85 N of the person's push (truth), whose median
    7.06 N was removed as a bias. The DOBs' judges against *zero* (a horizontal force above 1.5 N or a yaw torque
    above 0.5 N·m is a contact whatever the rest of the segment does): 43.7 s there, at the true 0.21 N. So:

    1. both masks usable: the residual's offsets where their f_x, f_y agree with the DOBs' within
       :data:`OFFSET_AGREE_N`, else the DOBs' (with a warning); one usable: that one; none: no offsets removed;
    2. the plausibility bound: an f_x or f_y offset above :data:`MAX_OFFSET_ACCEL` × ``mass_kg`` is not an
       accelerometer bias: no offsets removed (with a warning). f_z's is not bounded: it also carries the mass's
       error times g (a random flight's 0.24 kg: 2.5 N) and, with the nominal mass, the cargo's weight.
    """
    found: dict[str, tuple[FloatArray, float]] = {}
    longest = 0.0
    for name, q in masks.items():
        secs = float(q.sum() * dt)
        longest = max(longest, secs)
        if secs >= MIN_QUIET_S:
            pick = np.flatnonzero(q)
            pick = pick[:: max(1, len(pick) // MEDIAN_SAMPLES)]  # a long segment: every k-th, spread over it
            found[name] = (np.concatenate([np.median(force[pick], axis=0), np.median(torque[pick], axis=0)]), secs)
    warnings: list[str] = []
    if not found:
        return StaticOffsets(None, None, longest, [
            f"{longest:.2f} s without contact (needs {MIN_QUIET_S:g} s): its static offsets (an accelerometer bias "
            "times the mass) stay"])
    if "residual" in found and "dob" in found:
        (o_r, s_r), (o_d, s_d) = found["residual"], found["dob"]
        if float(np.max(np.abs(o_r[:2] - o_d[:2]))) <= OFFSET_AGREE_N:
            name = "residual"
        else:
            name = "dob"
            warnings.append(
                f"the residual's {s_r:.2f} s without contact sit at another level than the DOBs' {s_d:.2f} s "
                f"(f_x, f_y {o_r[0]:+.2f}, {o_r[1]:+.2f} against {o_d[0]:+.2f}, {o_d[1]:+.2f} N: judged against "
                "the segment's median, a push was taken for its level): the offsets from the DOBs' contact-free "
                "samples")
    else:
        name = next(iter(found))
    o, secs = found[name]
    lim = MAX_OFFSET_ACCEL * mass_kg
    over = [f"{ax} {o[j]:+.2f} N" for j, ax in enumerate(("f_x", "f_y")) if abs(o[j]) > lim]
    if over:
        warnings.append(f"static offsets not removed: {', '.join(over)} on its {secs:.2f} s without contact ({name} "
                        f"mask) is above an accelerometer bias ({MAX_OFFSET_ACCEL:g} m/s² x {mass_kg:.2f} kg = "
                        f"{lim:.2f} N): a push, not a bias")
        return StaticOffsets(None, None, secs, warnings)
    return StaticOffsets(o, name, secs, warnings)


def _residual(flight: FlightAnalysis) -> PostFlightResidual:
    from ident.actuators import flight_actuator_dynamics, measured_between_samples, with_shared_lags
    from ident.inertia import inertia_matrix, segment_inertia
    from ident.mass import (
        acting_wrench,
        angular_acceleration,
        flight_mass,
        flight_signals,
        quiet_mask,
        segment_bounds,
    )

    s, mass = flight_signals(flight), flight_mass(flight)
    m_bar = float(flight.params.nominal.mass)
    alpha, _, _ = angular_acceleration(s)
    applied, source = acting_wrench(flight.log, flight.params, s)
    measured = source == "actuators"
    if measured:  # logged slower than the IMU: filled between the samples by the identified lags
        applied, how = measured_between_samples(flight, applied)
        source = source if how is None else f"{source} ({how}; ident.actuators)"
    warnings: list[str] = []
    if not measured:  # only the command: what acted is the command through the identified lags
        dyn = flight_actuator_dynamics(flight)
        if dyn.identified:  # a channel the flight cannot tell: the lag of those driven by the same actuators
            dyn, shared = with_shared_lags(dyn, applied, flight.params.vehicle.rotors)
            warnings += [f"post-flight estimates, the actuators' lag of {note}" for note in shared]
            applied = dyn.apply(applied, s.dt)
            lagged = [ch for ch, c in dyn.channels.items() if c.identifiable]
            given = [note.split(":")[0] for note in shared]
            source = (f"{source} through the identified lag and dead time of {', '.join(lagged)} (ident.actuators"
                      + (f"; {', '.join(given)} from the channels of the same actuators)" if given else ")"))
        raw = [ch for ch, c in dyn.channels.items() if not c.identifiable]
        if raw and s.wrench_source == "wrench_cmd":
            warnings.append(f"post-flight estimates: the actuators' lag of {', '.join(raw)} is not identifiable "
                            "from this flight: their command is taken as the wrench that acted, so their estimates "
                            "lead the wrench that acted by up to the actuators' lag (40-50 ms on the sample flights)")
    n = len(s.t_s)
    force = np.empty_like(s.f_imu)
    torque = np.empty_like(alpha)
    t_com = np.empty((n, 3))
    bounds = segment_bounds(s.t_s, mass.segments)
    used: list[SegmentMass] = []
    for i, (seg, (a, b)) in enumerate(zip(mass.segments, bounds, strict=True)):
        rows = slice(a, b)
        J = inertia_matrix(segment_inertia(flight.log, flight.params, s, seg), flight.params)
        com = np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), 0.0])
        t_com[rows] = applied[rows, 3:] - cross_rows(com, applied[rows, :3])  # Eq. (2)
        w = s.gyro[rows]
        torque[rows] = alpha[rows] @ J.T + cross_rows(w, w @ J.T) - t_com[rows]  # Eq. (1): J a + W x J W = T + E_t
        m = seg.mass_kg if np.isfinite(seg.mass_kg) else m_bar
        force[rows] = m * s.f_imu[rows] - applied[rows, :3]  # Eq. (1)-(2): m f = F_p + H
        reason = mass_uncertainty(seg, m_bar)
        span = f"segment {i} ({s.t_s[a]:.1f}-{s.t_s[b - 1]:.1f} s)"
        if reason is not None:  # the nominal mass instead
            m = m_bar
            force[rows] = m * s.f_imu[rows] - applied[rows, :3]
            warnings.append(f"post-flight estimates, {span}: identified mass uncertain ({reason}): the nominal "
                            f"{m_bar:.3f} kg used")
        masks = {"residual": _contact_free(s, rows, m, applied[:, :3], t_com, alpha, J),
                 "dob": quiet_mask(s, flight.params.nominal.handle_arm, 1.5, 0.5)[rows]}
        so = static_offsets(force[rows], torque[rows], masks, s.dt, m)
        if so.offsets is not None:
            force[rows] -= so.offsets[:3]
            torque[rows] -= so.offsets[3:]
        warnings += [f"post-flight estimates, {span}: {w}" for w in so.warnings]
        used.append(SegmentMass(seg.t_start_s, seg.t_end_s, float(seg.mass_kg), float(seg.mass_std_kg), float(m),
                                reason, so.contact_free_s, None if so.offsets is None else so.offsets.tolist(),
                                so.mask))
    cargo_event = np.zeros(n, dtype=bool)
    k = max(1, round(CARGO_EVENT_S / s.dt))
    for a, _ in bounds[1:]:
        cargo_event[max(0, a - k) : a + k] = True
    for x in (force, torque, cargo_event):
        x.flags.writeable = False
    return PostFlightResidual(force, torque, source, used, bounds, cargo_event, warnings)


def q_filter(x: FloatArray, flight: FlightAnalysis) -> FloatArray:
    """A force ``x`` (N, 3) N body FRD through the translational DOB's Q_t (horizontal for x, y; vertical for z),
    discretized at the flight's rate as the replay's, from rest at the first sample: the estimate the DOB makes of a
    residual ``x`` (Eq. 7). Same unit and frame."""
    from ident.events import q_filtered

    return q_filtered(np.ascontiguousarray(x), flight)


def dob_id_estimate(inp: FlightInputs, name: str = "dob-id") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) and the human ``[f_x, f_y, f_z, t_z]`` (N, 4), body FRD, N and N·m, on the IMU stamps:
    the DOB's Q_t over the post-flight residual (see the module docstring); torques the replay's."""
    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    t0 = time.perf_counter()
    flight = inp.flight
    res = residual_of(flight)
    force = q_filter(res.force, flight)  # Eq. (7): Q_t (m f - F_p), the identified m and the acting F_p
    e_t = flight.replay.columns("dob_tx", "dob_ty", "dob_tz")
    wrench = np.column_stack([force, e_t])
    human = np.column_stack([force, flight.replay.columns("human_tz")])
    # f_z: from the force channel where the segment's mass is trusted (the cargo is in m); else Eq. (8)'s pitch-torque
    # route, which the cargo's weight does not reach
    fz8 = flight.replay.columns("human_fz")[:, 0]
    masses = np.empty(len(inp.t_ns))
    for seg, (a, b) in zip(res.segments, res.bounds, strict=True):
        masses[a:b] = seg.mass_kg
        if not seg.trusted:
            human[a:b, 2] = fz8[a:b]
    fallback = sum(not s.trusted for s in res.segments)
    notes = res.notes()
    notes["fz"] = (f"force channel in {len(res.segments) - fallback} segment(s)"
                   + (f", Eq. (8) in {fallback} with an uncertain mass" if fallback else ""))
    notes["torques"] = "the replay's (Eq. 8 e_t,z)"
    return EstimatorOutput(name, inp.t_ns, wrench, human, time.perf_counter() - t0,
                           extra={"mass_kg": masses, **res.flags()}, notes=notes)


def noise_cutoff_hz(x: FloatArray, fs: float, fit_s: float = CUTOFF_FIT_S) -> float:
    """The zero-phase cut-off (Hz) for a residual ``x`` (N, k) (any unit; body FRD) sampled at ``fs`` Hz: the
    highest frequency at which its Welch spectrum (summed over the channels, 1 s Hann windows) stands
    :data:`SNR_AT_CUTOFF` times above its noise floor (the median spectrum above 2 x :data:`CUTOFF_HZ`'s top, or the
    upper half of the band when the Nyquist frequency is lower), clamped to :data:`CUTOFF_HZ`. A person's pushes live
    below a few Hz; sensor noise is white above: the rule keeps what stands out of the noise. A flight longer than
    ``fit_s`` contributes ``fit_s`` of its 1 s windows, spread evenly over it (no overlap between them)."""
    from scipy.signal import welch

    lo, hi = CUTOFF_HZ
    x = np.asarray(x, dtype=float)
    nper = int(min(len(x), max(16, round(fs))))
    windows = len(x) // nper
    keep = max(1, int(fit_s * fs) // nper)
    if windows > keep:  # a long flight: whole windows spread over it, Welch without overlap across the joins
        starts = np.linspace(0, (windows - 1) * nper, keep).round().astype(int)
        sub = np.concatenate([x[a : a + nper] for a in starts])
        f, p = welch(sub - np.median(sub, axis=0), fs, nperseg=nper, noverlap=0, axis=0)
    else:
        f, p = welch(x - np.median(x, axis=0), fs, nperseg=nper, axis=0)
    p = p.sum(axis=1) if p.ndim == 2 else p
    top = 2 * hi if fs / 2 > 2 * hi else fs / 4
    floor = float(np.median(p[f >= top])) if np.any(f >= top) else float(np.min(p))
    above = np.flatnonzero((p > SNR_AT_CUTOFF * floor) & (f <= hi))
    fc = float(f[above[-1]]) if len(above) else lo
    return float(np.clip(fc, lo, min(hi, 0.45 * fs)))


def _filtfilt(sos: FloatArray, x: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """``sosfiltfilt`` with the second-order sections ``sos`` (S, 6) of ``x`` (N, k) along its rows (any unit and
    frame), a channel at a time on contiguous copies: (N, k), same unit and frame, written into ``out`` (N, k) when
    given (e.g. columns of a wider array: no (N, k) copy)."""
    from scipy.signal import sosfiltfilt

    if out is None:
        out = np.empty_like(x)
    for j in range(x.shape[1]):
        out[:, j] = sosfiltfilt(sos, np.ascontiguousarray(x[:, j]))
    return out


def zero_phase_estimate(inp: FlightInputs, name: str = "zero-phase") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) and the human ``[f_x, f_y, f_z, t_z]`` (N, 4), body FRD, N and N·m, on the IMU stamps:
    the post-flight residual (:func:`residual_of`) filtered zero-phase (see the module docstring). Once per flight
    and name (the comparison, the identification's human wrench statistics, FRF and admittance, and the review share
    it: :mod:`ident.best`); the result is shared, read-only."""
    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    return inp.flight.cached(("ident.zero_phase", name), lambda: _zero_phase(inp, name))


def _zero_phase(inp: FlightInputs, name: str) -> EstimatorOutput:
    from scipy.signal import butter

    t0 = time.perf_counter()
    flight = inp.flight
    res = residual_of(flight)
    fs = 1.0 / flight.clock.dt_s
    fc_f = noise_cutoff_hz(res.force, fs)
    fc_t = noise_cutoff_hz(res.torque, fs)
    wrench = np.empty((len(res.force), 6))
    _filtfilt(butter(2, fc_f, fs=fs, output="sos"), res.force, wrench[:, :3])
    _filtfilt(butter(2, fc_t, fs=fs, output="sos"), res.torque, wrench[:, 3:])
    human, split = human_without_disturbances(wrench, flight)  # a gust or a tether is not the person's push
    edge = np.zeros(len(inp.t_ns))
    k = min(len(edge), round(EDGE_S * fs))
    edge[:k] = edge[len(edge) - k:] = 1.0
    extra = {"edge": edge, **res.flags(), **split.flags()}
    for x in (wrench, human, *extra.values()):
        x.flags.writeable = False
    return EstimatorOutput(name, inp.t_ns, wrench, human, time.perf_counter() - t0, extra=extra,
                           notes={"cutoff_force_hz": fc_f, "cutoff_torque_hz": fc_t, "edge_s": EDGE_S,
                                  "disturbances": split.spans, **res.notes()})


# -- the what-if of the mass mismatch (issue 15, item 1) --------------------------------------------------------------

WHAT_IF_DEFINITION = (
    "the on-board DOB's human wrench (Eq. 7-8, the command wrench, nominal model) against the same estimator with "
    "each mass segment's identified mass, CoM and inertia (the mass-corrected on-board estimate; nothing else "
    "changed: the same command, Q filters, route for f_z and no offsets removed; segments whose mass is uncertain "
    "keep the nominal model). rms_*: RMS of on-board minus mass-corrected per channel, the part of the on-board "
    "estimate the mismatch causes (no truth needed). With truth: rmse_onboard_*, rmse_corrected_* and explained = "
    "1 - rmse_corrected^2 / rmse_onboard^2, the share of the on-board estimate's mean square error the mismatch "
    "explains (negative: correcting the mass makes it worse, the mismatch was offsetting another error)")


def _q_zero_state(x: FloatArray, flight: FlightAnalysis, rotational: bool, derivative: bool = False) -> FloatArray:
    """``x`` (N, 3) body FRD through the DOB's Q filters — the translational Q_t (horizontal for x, y; vertical for
    z; Eq. 7) or the rotational Q_r (roll, pitch, yaw; Fig. 3(b)), times s when ``derivative`` (``Q_r s``:
    kg·m²·rad/s -> N·m) — discretized at the flight's rate as the replay's and started from a zero state as the
    replay's DOBs are, so that the on-board estimate plus it is the DOB re-run exactly (by linearity). (N, 3), the
    unit of ``x`` (or N·m)."""
    from scipy.signal import lfilter

    from replay.blocks.lti import discretize, lowpass_tf

    p = flight.params
    r, t = p.dob.rotational, p.dob.translational
    qs = (r.roll, r.pitch, r.yaw) if rotational else (t.horizontal, t.horizontal, t.vertical)
    out = np.empty_like(x)
    for j, q in enumerate(qs):
        num, den = lowpass_tf(q.cutoff, q.order, q.damping)
        b, a = discretize([np.polymul(num, [1.0, 0.0]) if derivative else num], den, flight.clock.dt_s,
                          p.loop.discretization)
        out[:, j] = lfilter(b[0], a, x[:, j])
    return out


def mass_corrected_onboard(flight: FlightAnalysis) -> FloatArray:
    """The on-board DOB's human wrench ``[f_x, f_y, f_z, t_z]`` (N, 4), N and N·m body FRD on the IMU stamps, had it
    known each mass segment's identified mass m, CoM c and inertia J (:func:`residual_of`'s segments; a segment
    whose mass is uncertain keeps the nominal model): by the DOBs' linearity, the replay's estimate plus

    * ``Q_t((m - m̄) f)`` on E_f (Eq. 7 with m for m̄: ``Q_t(m f - F*) = Ê_f + Q_t((m - m̄) f)``),
    * ``(J - J̄) Q_r s ω + Q_r(c x F*)`` on E_t (Fig. 3(b) with J, about the CoM: ``T = T* - c x F*``, Eq. 2),

    then Eq. (8) with the handle arm from the CoM, ``x_h - c_x``. The same command wrench ``F*``, Q filters and f_z
    route as on board (the pitch torque): only the model differs. A new array (not kept: ``compare`` asks once)."""
    from ident.inertia import inertia_matrix, segment_inertia
    from ident.mass import flight_mass, flight_signals

    p = flight.params
    res, s, mass = residual_of(flight), flight_signals(flight), flight_mass(flight)
    w, _ = flight.applied  # the command wrench the on-board DOB subtracted (N, 6)
    n = len(s.t_s)
    m_bar, J_bar = float(p.nominal.mass), np.diag(np.asarray(p.nominal.inertia, dtype=float))
    d_mf = np.zeros((n, 3))  # (m - m̄) f, N
    d_j: list[tuple[int, int, FloatArray]] = []  # per segment: its rows and J - J̄ (3, 3) kg·m²
    c_f = np.zeros((n, 3))  # c x F*, N·m
    arm = np.full(n, float(p.nominal.handle_arm))
    for seg, used, (a, b) in zip(mass.segments, res.segments, res.bounds, strict=True):
        if not used.trusted:
            continue  # the nominal model: nothing to correct
        J = inertia_matrix(segment_inertia(flight.log, p, s, seg), p)
        com = np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), 0.0])
        d_mf[a:b] = (used.mass_kg - m_bar) * s.f_imu[a:b]
        if not np.array_equal(J, J_bar):
            d_j.append((a, b, J - J_bar))
        c_f[a:b] = cross_rows(com, np.ascontiguousarray(w[a:b, :3]))
        arm[a:b] -= com[0]
    rep = flight.replay
    e_f = rep.columns("dob_fx", "dob_fy", "dob_fz") + _q_zero_state(d_mf, flight, False)  # Eq. (7) with m
    # Fig. 3(b) with J, about the identified CoM (Eq. 2): channel j gains sum_k (J - J̄)_jk Q_r^j s ω_k, the
    # segment's J times the filtered rate (no impulse where J steps at a segment boundary)
    d_t = _q_zero_state(c_f, flight, True)
    del c_f
    for k in range(3 if d_j else 0):
        qw = _q_zero_state(np.repeat(s.gyro[:, k : k + 1], 3, axis=1), flight, True, derivative=True)  # Q_r^j s ω_k
        for a, b, dJ in d_j:
            d_t[a:b] += qw[a:b] * dJ[:, k]
    e_t = rep.columns("dob_tx", "dob_ty", "dob_tz") + d_t
    out = np.column_stack([e_f[:, 0], e_f[:, 1], -e_t[:, 1] / arm, e_t[:, 2]])  # Eq. (8)
    out.flags.writeable = False
    return out


WHAT_IF_CHANNELS = ("fx", "fy", "fz", "tz")


@dataclass(frozen=True)
class WhatIfPart:
    """The what-if's figures over one stretch (the flight, or one mass segment), per channel of
    :data:`WHAT_IF_CHANNELS` (``fx``, ``fy``, ``fz`` N, ``tz`` N·m; ``None`` where not computed): ``rms`` of
    on-board minus mass-corrected; with truth ``rmse_onboard``, ``rmse_corrected`` and ``explained``
    (:data:`WHAT_IF_DEFINITION`)."""

    rms: dict[str, float | None]
    rmse_onboard: dict[str, float | None] | None = None
    rmse_corrected: dict[str, float | None] | None = None
    explained: dict[str, float | None] | None = None

    def to_json(self) -> dict[str, object]:
        def split(x: dict[str, float | None] | None, key: str) -> dict[str, object]:
            if x is None:
                return {f"{key}_N": None, f"{key}_Nm": None} if key != "explained" else {key: None}
            if key == "explained":
                return {key: dict(x)}
            return {f"{key}_N": {c: x[c] for c in WHAT_IF_CHANNELS[:3]}, f"{key}_Nm": {"tz": x["tz"]}}

        return {**split(self.rms, "rms"), **split(self.rmse_onboard, "rmse_onboard"),
                **split(self.rmse_corrected, "rmse_corrected"), **split(self.explained, "explained")}


@dataclass(frozen=True)
class MassWhatIf:
    """How much of the on-board estimate's error the mass mismatch explains (issue 15, item 1; the ``mass_what_if``
    key of ``palletrone-ident compare --json``): ``flight`` over the compared samples, ``segments`` per mass segment
    (``t_start_s``, ``t_end_s`` s, ``mass_kg`` the mass used, ``corrected``: whether its model was corrected, and
    its :class:`WhatIfPart`); ``onboard``: the estimator taken as the on-board estimate."""

    onboard: str
    nominal_mass_kg: float
    flight: WhatIfPart
    segments: list[tuple[float, float, float, bool, WhatIfPart]]
    definition: str = WHAT_IF_DEFINITION

    def to_json(self) -> dict[str, object]:
        return {"definition": self.definition, "onboard": self.onboard, "nominal_mass_kg": self.nominal_mass_kg,
                **self.flight.to_json(),
                "segments": [{"t_start_s": a, "t_end_s": b, "mass_kg": m, "corrected": c, **part.to_json()}
                             for a, b, m, c, part in self.segments]}


def _what_if_part(onboard: FloatArray, corrected: FloatArray, truth: FloatArray | None,
                  rows: BoolArray) -> WhatIfPart:
    """:class:`WhatIfPart` of ``onboard``, ``corrected`` and ``truth`` (N, 4) (N, N·m body FRD) over ``rows``."""
    def per(x: FloatArray) -> dict[str, float | None]:
        return {c: float(v) if np.isfinite(v) else None for c, v in zip(WHAT_IF_CHANNELS, x, strict=True)}

    diff = rms_diff(onboard, corrected, rows)
    if truth is None:
        return WhatIfPart(per(diff))
    e_ob, e_m = rms_diff(onboard, truth, rows), rms_diff(corrected, truth, rows)
    with np.errstate(divide="ignore", invalid="ignore"):
        explained = np.where(e_ob > 0, 1.0 - e_m**2 / e_ob**2, np.nan)
    return WhatIfPart(per(diff), per(e_ob), per(e_m), per(explained))


def mass_what_if(flight: FlightAnalysis, onboard: FloatArray, truth: FloatArray | None, rows: BoolArray,
                 name: str = "dob") -> MassWhatIf:
    """The what-if figure of the mass mismatch (:data:`WHAT_IF_DEFINITION`): ``onboard`` (N, 4) the on-board
    human wrench estimate ``[f_x, f_y, f_z, t_z]`` (N, N·m body FRD on the IMU stamps; the ``dob`` estimator's),
    ``truth`` (N, 4) the same channels' truth (a simulated flight; scoring only) or ``None``, ``rows`` (N,) bool the
    samples compared (after the filters' start-up); per segment, its rows among them."""
    corrected = mass_corrected_onboard(flight)
    res = residual_of(flight)
    segments = []
    for used, (a, b) in zip(res.segments, res.bounds, strict=True):
        seg_rows = np.zeros(len(rows), dtype=bool)
        seg_rows[a:b] = rows[a:b]
        segments.append((used.t_start_s, used.t_end_s, used.mass_kg, used.trusted,
                         _what_if_part(onboard, corrected, truth, seg_rows)))
    return MassWhatIf(name, float(flight.params.nominal.mass), _what_if_part(onboard, corrected, truth, rows),
                      segments)


# -- disturbances: force without the handle's moment is not the person's push (issue 15, item 4) ---------------------

DIST_GROW_N = 0.5
"""N: a disturbance span of the event timeline is grown outwards while the estimate's force stays above this (its
ramps, below the detector's 3 N, and the DOB's lag the timeline's spans carry)."""
DIST_GROW_S = 1.5
"""s: how far each way the span may grow; one whose force has not come back below :data:`DIST_GROW_N` by then (a
push going on before or after it) stays with the person and is flagged ambiguous."""


@dataclass(frozen=True)
class DisturbanceSplit:
    """Where the post-flight estimates give the event timeline's disturbances to the external wrench instead of the
    person (:func:`disturbance_split`): ``moved`` (N,) bool, the samples whose force is not the person's (the human
    force there is 0; the external wrench keeps it), ``ambiguous`` (N,) bool, disturbance spans left with the person
    (a push goes on across them), ``spans`` one note per disturbance."""

    moved: BoolArray
    ambiguous: BoolArray
    spans: list[dict[str, object]]

    def flags(self) -> dict[str, FloatArray]:
        """``extra['disturbance']`` (N,): 1.0 where moved, 0.5 where ambiguous, else 0.0."""
        return {"disturbance": np.where(self.moved, 1.0, np.where(self.ambiguous, 0.5, 0.0))}


def _post_flight_moments(flight: FlightAnalysis, wrench: FloatArray) -> BoolArray:
    """(N,) True within the stretches where the post-flight ``wrench`` (N, 6) ``[E_f, E_t]`` N, N·m body FRD itself
    shows a force without its handle moment (:func:`ident.events.moment_disturbances`, the timeline's rule (a), on
    it: no Q lag, each segment's identified mass, CoM and handle vector)."""
    from ident.events import moment_disturbances
    from ident.mass import flight_mass, flight_signals, quiet_mask, segment_bounds

    s, mass = flight_signals(flight), flight_mass(flight)
    quiet = quiet_mask(s, flight.params.nominal.handle_arm, 1.5, 0.5)
    bounds = [a for a, _ in segment_bounds(s.t_s, mass.segments)] + [len(s.t_s)]
    base = np.asarray(flight.params.nominal.handle_vector, dtype=float)
    vectors = [base - np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), 0.0])
               for seg in mass.segments]
    out = np.zeros(len(s.t_s), dtype=bool)
    for d in moment_disturbances(np.ascontiguousarray(wrench), s.t_s, s.dt, quiet, bounds, vectors, "post-flight"):
        out[int(np.searchsorted(s.t_s, d.t_start_s)) : int(np.searchsorted(s.t_s, d.t_end_s, side="right"))] = True
    return out


def disturbance_split(flight: FlightAnalysis, wrench: FloatArray) -> DisturbanceSplit:
    """The event timeline's disturbances (:func:`ident.events.flight_events`: a force without the moment about the
    CoM a push at the handle would give, Eq. 2 — a gust, a tether — or a vertical force that reverted) on the
    post-flight estimate's ``wrench`` (N, 6) ``[E_f, E_t]`` N, N·m body FRD on the IMU stamps: each span grown
    outwards to where the estimate's force magnitude is back below :data:`DIST_GROW_N` (at most :data:`DIST_GROW_S`
    each way; the flight's ends count as such). A span isolated that way — the force rose from and fell back to no
    force — whose force the post-flight wrench also shows without its handle moment (:func:`_post_flight_moments`)
    is not the person's: ``moved``. The others stay with the person, ``ambiguous``: one with a push going on across
    it (from the wrench alone a push at the lateral handle with a twist that cancels its yaw moment is a force at
    the CoM: exp3-cargo's 4.3-4.7 s, a 7.4 N push, 1 % of its handle moment seen as torque), and one the post-flight
    torque does not confirm (a random flight's vertical push at 18-21 s that the timeline's reverted-mass-step rule
    took for a downdraft, the mass segmentation's cargo boundary 1.5 s early — random flight seed 8: moved, its f_z
    RMSE was 3.02 N; left, 0.094 N)."""
    from ident.events import flight_events

    force = wrench[:, :3]
    n = len(force)
    t_s = (flight.t_ns - flight.t_ns[0]) * 1e-9
    k = max(1, round(DIST_GROW_S / flight.clock.dt_s))
    low = np.linalg.norm(force, axis=1) < DIST_GROW_N
    moved = np.zeros(n, dtype=bool)
    ambiguous = np.zeros(n, dtype=bool)
    spans: list[dict[str, object]] = []
    timeline = flight_events(flight).disturbances
    seen = _post_flight_moments(flight, wrench) if timeline else np.zeros(n, dtype=bool)
    for d in timeline:
        a = int(np.searchsorted(t_s, d.t_start_s, side="left"))
        b = int(np.searchsorted(t_s, d.t_end_s, side="right"))
        lo, hi = max(0, a - k), min(n, b + k)
        before, after = np.flatnonzero(low[lo:a]), np.flatnonzero(low[b:hi])
        start = lo + int(before[-1]) + 1 if len(before) else (0 if lo == 0 else None)
        end = b + int(after[0]) if len(after) else (n if hi == n else None)
        note: dict[str, object] = {"t_start_s": d.t_start_s, "t_end_s": d.t_end_s, "reason": d.reason}
        if start is None or end is None:
            ambiguous[a:b] = True
            note.update(moved=False, why=f"a force above {DIST_GROW_N:g} N goes on within {DIST_GROW_S:g} s "
                                         "before or after it: a push across it, left with the person (flagged)")
        elif not seen[start:end].any():
            ambiguous[a:b] = True
            note.update(moved=False, why="the post-flight wrench shows its handle moment (Eq. 2): left with the "
                                         "person (flagged)")
        else:
            moved[start:end] = True
            note.update(moved=True, t_start_moved_s=float(t_s[start]), t_end_moved_s=float(t_s[end - 1]))
        spans.append(note)
    return DisturbanceSplit(moved, ambiguous, spans)


def human_without_disturbances(wrench: FloatArray, flight: FlightAnalysis) -> tuple[FloatArray, DisturbanceSplit]:
    """The human wrench ``[f_x, f_y, f_z, t_z]`` (N, 4) N, N·m body FRD of a post-flight estimate's external wrench
    ``wrench`` (N, 6) ``[E_f, E_t]`` (Eq. 8's rows 1, 2, 4 with f_z from the force channel), its force 0 where
    :func:`disturbance_split` moves a disturbance to the external wrench; a new array, and the split."""
    split = disturbance_split(flight, wrench)
    human = np.array(wrench[:, [0, 1, 2, 5]])
    human[split.moved, :3] = 0.0
    return human, split


RESIDUAL_CACHES = ("actuator_wrench", "angular_acceleration", "inertia_torque_sources")
"""What the identification's signals (:class:`ident.mass.FlightSignals`) keep for the post-flight residual and the
inertia: (N, 6) and (N, 3) arrays (~45 MB for 10 minutes at 1 kHz)."""


def release_residual(flight: FlightAnalysis) -> None:
    """Forget the post-flight residual (:func:`residual_of`) and what the identification's signals derived for it
    (:data:`RESIDUAL_CACHES`; ~75 MB for 10 minutes at 1 kHz), each recomputed — the same — if asked again. For a
    caller that has what it needs from them (the review, once the identification and the best estimate are done:
    issue 12's peak); the mass segments, the event timeline and the best estimate stay."""
    flight.forget("ident.postflight.residual")
    signals = flight.peek("ident.flight_signals")
    if signals is not None:
        signals.cache.forget(lambda key: isinstance(key, tuple) and bool(key) and key[0] in RESIDUAL_CACHES)


def release_estimates(flight: FlightAnalysis) -> None:
    """Forget every full-rate estimate and input the comparison and the identification hold in ``flight``'s cache:
    the zero-phase (best) estimates, the estimators' inputs, the identification's signals, the applied wrench and
    the post-flight residual (~200 MB for 10 minutes at 1 kHz), each recomputed — the same — if asked again. The
    replay, the mass segments and the event timeline stay. For a caller that has taken what it shows (the review,
    once its comparison is done)."""
    release_residual(flight)
    flight.forget("ident.flight_signals", "ident.estimators.inputs", "applied")
    flight.forget_where(lambda key: isinstance(key, tuple) and bool(key) and key[0] in ("ident.zero_phase",
                                                                                         "ident.best"))


def keep_human_only(flight: FlightAnalysis, name: str = "zero-phase") -> None:
    """The cached output of the post-flight estimate ``name`` (:func:`zero_phase_estimate`, the best estimate) made
    lean: its external wrench dropped (an empty (0, 6) array; ~27 MB for 10 minutes at 1 kHz), its human wrench and
    flags kept — what the comparison's figures need. For a caller that has taken what it shows of the external wrench
    (the review: its best thinned, before the comparison runs). Asked again, it is this lean output."""
    from dataclasses import replace

    lean: dict[int, EstimatorOutput] = {}  # one lean output for the keys that share one
    for key in (("ident.zero_phase", name), ("ident.best", name)):
        out = flight.peek(key)
        if isinstance(out, EstimatorOutput) and len(out.wrench):
            flight.replace_cached(key, lean.setdefault(id(out), replace(out, wrench=np.empty((0, 6)))))

