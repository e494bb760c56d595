"""Post-flight estimates of the human wrench: what a tool that knows the whole flight and its identified mass can do
that the vehicle could not (issue 15).

All three post-flight estimators (``dob-id``, ``zero-phase`` here, ``kf-rts`` in :mod:`ident.estimators.smoother`)
work on one **post-flight residual** (:func:`residual_of`, once per flight): the part of the dynamics that each mass
segment's identified mass, CoM and inertia leave unexplained, ``H_f = m f - F_p`` and ``E_t = J a + W x J W - T``
(Eq. 1-2, about the identified CoM), body FRD, N and N·m on the IMU stamps. ``F_p``, ``T`` are the measured
``actuators``' wrench when logged, else the command through each channel's lag and dead time identified from the
flight (:mod:`ident.actuators`: the raw command left the actuators' lag in the residual, 0.46-1.42 N RMSE on fx
against 0.07-0.22 N with it). Each segment's static offsets (an accelerometer bias times the mass, ~0.2 N on the
sample flights; a CoM a few mm off) are removed: their medians over the segment's contact-free samples
(:class:`ident.inertia._ContactMask`, judged on 100 Hz block means).

``dob-id`` — the paper's DOB on that residual: the same Q_t (first order, 15 rad/s on the paper's profile),
discretized the same way, over ``H_f`` — what the on-board DOB would have estimated with the right mass and the
wrench that really acted (by the linearity of Eq. 7, ``Q_t(m f - F_p)``). Still causal and at the DOB's bandwidth:
cargo's inertia is no longer read as a push, the actuators' lag no longer as a force; f_z from the force channel (the
cargo is in m), except in a segment whose mass is uncertain (below), where Eq. (8)'s pitch-torque route stays. The
torques are the replay's (Eq. 8's e_t,z): the acting wrench made tz worse there (exp3-cargo 0.31 against 0.21 N·m:
the command's lead over the actuators happens to offset part of the rotational Q's lag).

What limits ``dob-id``: its Q_t's own lag. The same Q_t applied to the *exact* human force (the simulator's truth)
is already 0.379 / 0.230 / 0.214 N RMSE from it on exp3-cargo, against the on-board DOB's 0.979 / 0.587 / 0.559: no
estimator at the DOB's bandwidth can be more than 61 / 61 / 62 % better there; ``dob-id`` is 0.367 / 0.218 / 0.205
(62 / 63 / 63 %; the static offsets removed, the truth's are not). On a 250 Hz exp3 flight of a 7.0 kg vehicle, whose
DOB error is less the cargo's, the bound is 53 / 52 / 61 % and ``dob-id`` gets 53 / 52 / 61. On flights without cargo
the on-board DOB's error from the command's lead partly offsets its Q lag on fy (exp1-4dof at 500 / 250 Hz: 0.92 /
0.90 N against ``dob-id``'s 1.01, the same Q on the truth's 1.01), so there ``dob-id`` is better on fx, fz and the
force vector, up to 12 % worse on fy (README, the post-flight table).

``zero-phase`` — the residual low-passed forward and backward (Butterworth, order 2: no lag) at a cut-off chosen
from the flight's own noise (:func:`noise_cutoff_hz`). Its first and last :data:`EDGE_S` are the filter's start-up,
flagged in ``extra['edge']``.

Honest limits, shared by the three (``extra`` and ``notes['warnings']`` of each output, counted by ``compare``):

* **an uncertain mass falls back to the nominal one** (:func:`mass_uncertainty`): a segment whose identified mass is
  missing, implausible (:data:`ident.gate.PLAUSIBLE`), without a standard error or with one above
  :data:`MAX_MASS_STD_REL` of the nominal mass, or shorter than :data:`ident.mass.MIN_SEGMENT_S` is computed with
  ``nominal.mass`` (and ``dob-id`` takes its f_z from Eq. 8), with a warning naming the segment and the reason. A
  segment without a quiet stretch is judged by its standard error, not refused: its mass then comes from the
  vertical least squares (:mod:`ident.mass`), which on ident-excitation's cargo segment (no contact-free sample by
  the DOBs' mask) is 10.568 ± 0.041 kg against the true 10.565 — the nominal 7.635 there would read the cargo's
  28.7 N weight and its inertia as a push. A segment whose residual has fewer than :data:`MIN_QUIET_S` contact-free
  seconds keeps its static offsets (~0.2 N, an accelerometer bias times the mass), with a warning: exp3-cargo, pushed
  from 0.8 to 11 s, has 0.11 s (the medians of its pushed samples would remove the push);
* **cargo events are flagged**: ``extra['cargo_event']`` (N,) is 1 within :data:`CARGO_EVENT_S` of every mass
  segment boundary, where the mass is changing and neither segment's mass is right;
* **edges**: the smoothers flag their start-up at both ends (``extra['edge']``); ``compare`` reports the flagged
  fraction and an RMSE without the flagged samples beside the one over all of them.

All read no truth; none runs on the vehicle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis

from .base import EstimatorOutput, FlightInputs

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
    contact-free samples its residual has, and the static offsets removed (6,) N, N·m body FRD (``None``: fewer than
    :data:`MIN_QUIET_S` contact-free seconds, not removed)."""

    t_start_s: float
    t_end_s: float
    identified_kg: float
    std_kg: float
    mass_kg: float
    reason: str | None
    contact_free_s: float
    offsets: list[float] | None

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


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b of ``a``, ``b`` (N, 3) row by row, in their (one) frame and the product of their units (np.cross without
    its temporaries): (N, 3)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _residual(flight: FlightAnalysis) -> PostFlightResidual:
    from ident.actuators import flight_actuator_dynamics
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
    if source != "actuators":  # only the command: what acted is the command through the identified lags
        dyn = flight_actuator_dynamics(flight)
        if dyn.identified:
            applied = dyn.apply(applied, s.dt)
            lagged = [ch for ch, c in dyn.channels.items() if c.identifiable]
            source = f"{source} through the identified lag and dead time of {', '.join(lagged)} (ident.actuators)"
    n = len(s.t_s)
    force = np.empty_like(s.f_imu)
    torque = np.empty_like(alpha)
    t_com = np.empty((n, 3))
    bounds = segment_bounds(s.t_s, mass.segments)
    used: list[SegmentMass] = []
    warnings: list[str] = []
    for i, (seg, (a, b)) in enumerate(zip(mass.segments, bounds, strict=True)):
        rows = slice(a, b)
        J = inertia_matrix(segment_inertia(flight.log, flight.params, s, seg), flight.params)
        com = np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), 0.0])
        t_com[rows] = applied[rows, 3:] - _cross(np.broadcast_to(com, (b - a, 3)), applied[rows, :3])  # Eq. (2)
        w = s.gyro[rows]
        torque[rows] = alpha[rows] @ J.T + _cross(w, w @ J.T) - t_com[rows]  # Eq. (1): J a + W x J W = T + E_t
        m = seg.mass_kg if np.isfinite(seg.mass_kg) else m_bar
        force[rows] = m * s.f_imu[rows] - applied[rows, :3]  # Eq. (1)-(2): m f = F_p + H
        reason = mass_uncertainty(seg, m_bar)
        span = f"segment {i} ({s.t_s[a]:.1f}-{s.t_s[b - 1]:.1f} s)"
        if reason is not None:  # the nominal mass instead
            m = m_bar
            force[rows] = m * s.f_imu[rows] - applied[rows, :3]
            warnings.append(f"post-flight estimates, {span}: identified mass uncertain ({reason}): the nominal "
                            f"{m_bar:.3f} kg used")
        quiet = _contact_free(s, rows, m, applied[:, :3], t_com, alpha, J)
        quiet_s = float(quiet.sum() * s.dt)
        off: list[float] | None = None
        if quiet_s < MIN_QUIET_S:  # the DOBs' contact-free samples (the mass's force balance was fitted on them)
            dob_quiet = quiet_mask(s, flight.params.nominal.handle_arm, 1.5, 0.5)[rows]
            if dob_quiet.sum() * s.dt >= MIN_QUIET_S:
                quiet, quiet_s = dob_quiet, float(dob_quiet.sum() * s.dt)
        if quiet_s >= MIN_QUIET_S:
            pick = np.flatnonzero(quiet) + a
            pick = pick[:: max(1, len(pick) // MEDIAN_SAMPLES)]  # a long segment: every k-th, spread over it
            o = np.concatenate([np.median(force[pick], axis=0), np.median(torque[pick], axis=0)])
            force[rows] -= o[:3]
            torque[rows] -= o[3:]
            off = [float(x) for x in o]
        else:
            warnings.append(f"post-flight estimates, {span}: {quiet_s:.2f} s without contact (needs "
                            f"{MIN_QUIET_S:g} s): its static offsets (an accelerometer bias times the mass) stay")
        used.append(SegmentMass(seg.t_start_s, seg.t_end_s, float(seg.mass_kg), float(seg.mass_std_kg), float(m),
                                reason, quiet_s, off))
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


def _filtfilt(sos: FloatArray, x: FloatArray) -> FloatArray:
    """``sosfiltfilt`` with the second-order sections ``sos`` (S, 6) of ``x`` (N, k) along its rows (any unit and
    frame), a channel at a time on contiguous copies: (N, k), same unit and frame."""
    from scipy.signal import sosfiltfilt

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
    wrench = np.column_stack([_filtfilt(butter(2, fc_f, fs=fs, output="sos"), res.force),
                              _filtfilt(butter(2, fc_t, fs=fs, output="sos"), res.torque)])
    human = wrench[:, [0, 1, 2, 5]]
    edge = np.zeros(len(inp.t_ns))
    k = min(len(edge), round(EDGE_S * fs))
    edge[:k] = edge[len(edge) - k:] = 1.0
    for x in (wrench, human, edge):
        x.flags.writeable = False
    return EstimatorOutput(name, inp.t_ns, wrench, human, time.perf_counter() - t0,
                           extra={"edge": edge, **res.flags()},
                           notes={"cutoff_force_hz": fc_f, "cutoff_torque_hz": fc_t, "edge_s": EDGE_S,
                                  **res.notes()})
