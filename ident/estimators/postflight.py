"""Post-flight estimates of the human wrench: what a tool that knows the whole flight and its identified mass can do
that the vehicle could not (issue 15, first slice).

``dob-id`` — the paper's DOB with the nominal mass replaced, segment by segment, by the identified mass
(:func:`ident.mass.flight_mass`): by the linearity of Eq. (7), ``Q_t(m f - F_p) = E_f + (m - m̄) Q_t(f)``, so the
replay's ``E_f`` plus the Q-filtered correction; still causal and at the DOB's bandwidth, but cargo's inertia is no
longer read as a push, and in a segment with cargo the vertical human force is taken from the force channel (cargo is
in m now), not from the pitch torque (Eq. 8 needed the handle-arm assumption for it). The torques are the replay's.

``zero-phase`` — the residual of the dynamics with the identified mass and inertia, ``H_f = m f - F_p`` and
``E_t = J a + W x J W - T`` (Eq. 1-2, about the identified CoM; F_p, T from the measured ``actuators`` when logged),
with each mass segment's static offsets on its contact-free samples removed (an accelerometer bias times the mass,
~0.2 N on the sample flights; :func:`ident.inertia.contact_free`), low-passed forward and backward (Butterworth,
order 2: no lag) at a cut-off chosen from the flight's own noise (:func:`noise_cutoff_hz`). Its first and last
:data:`EDGE_S` are the filter's start-up, flagged in ``extra['edge']``.

Both read no truth; neither runs on the vehicle.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis

from .base import EstimatorOutput, FlightInputs

FloatArray = NDArray[np.float64]
CUTOFF_HZ = (0.5, 10.0)
"""Hz: the range the zero-phase cut-off is chosen in."""
SNR_AT_CUTOFF = 10.0
"""The cut-off is the highest frequency where the residual's spectrum stands this far above its noise floor."""
CARGO_KG = 0.3
"""kg: a mass segment this far from the nominal mass carries cargo (``dob-id`` then takes f_z from the force)."""
EDGE_S = 0.5
"""s at each end of the flight flagged as the zero-phase filter's start-up."""
MIN_QUIET_S = 0.5
"""s of contact-free samples a mass segment needs for its static offsets to be removed."""


def dob_id_estimate(inp: FlightInputs, name: str = "dob-id") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) and the human ``[f_x, f_y, f_z, t_z]`` (N, 4), body FRD, N and N·m, on the IMU stamps:
    the replay's DOB with each mass segment's identified mass (see the module docstring)."""
    from ident.events import q_filtered
    from ident.mass import flight_mass, flight_signals, segment_bounds

    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    t0 = time.perf_counter()
    flight = inp.flight
    s, mass = flight_signals(flight), flight_mass(flight)
    m_bar = flight.params.nominal.mass
    bounds = segment_bounds(s.t_s, mass.segments)
    extra = np.zeros_like(s.f_imu)
    masses = np.full(len(s.t_s), np.nan)
    for seg, (a, b) in zip(mass.segments, bounds, strict=True):
        m = seg.mass_kg if np.isfinite(seg.mass_kg) else m_bar  # an unidentified segment keeps the nominal
        extra[a:b] = (m - m_bar) * s.f_imu[a:b]
        masses[a:b] = m
    wrench = np.column_stack([s.e_f + q_filtered(extra, flight), s.e_t])  # Eq. (7): Q_t(m f - F_p)
    human = np.column_stack([wrench[:, :3], flight.replay.columns("human_tz")])
    # f_z from the force channel where the segment carries cargo (its identified mass more than CARGO_KG off the
    # nominal: Eq. 8's pitch-torque route is what the vehicle needed for it); else Eq. 8's, which an accelerometer
    # bias times m (~0.2 N, in the force channel) does not reach
    fz8 = flight.replay.columns("human_fz")[:, 0]
    cargo_segments = 0
    for seg, (a, b) in zip(mass.segments, bounds, strict=True):
        if not (np.isfinite(seg.mass_kg) and abs(seg.mass_kg - m_bar) > CARGO_KG):
            human[a:b, 2] = fz8[a:b]
        else:
            cargo_segments += 1
    return EstimatorOutput(name, inp.t_ns, wrench, human, time.perf_counter() - t0, extra={"mass_kg": masses},
                           notes={"mass": "identified per segment (ident.mass)",
                                  "fz": f"force channel in {cargo_segments} cargo segment(s), else Eq. (8)"})


def noise_cutoff_hz(x: FloatArray, fs: float) -> float:
    """The zero-phase cut-off (Hz) for a residual ``x`` (N, k) sampled at ``fs`` Hz: the highest frequency at which
    its Welch spectrum (summed over the channels, 1 s Hann windows) stands :data:`SNR_AT_CUTOFF` times above its
    noise floor (the median spectrum above 2 x :data:`CUTOFF_HZ`'s top, or the upper half of the band when the
    Nyquist frequency is lower), clamped to :data:`CUTOFF_HZ`. A person's pushes live below a few Hz; sensor noise is
    white above: the rule keeps what stands out of the noise."""
    from scipy.signal import welch

    lo, hi = CUTOFF_HZ
    nper = int(min(len(x), max(16, round(fs))))
    f, p = welch(x - np.median(x, axis=0), fs, nperseg=nper, axis=0)
    p = p.sum(axis=1) if p.ndim == 2 else p
    top = 2 * hi if fs / 2 > 2 * hi else fs / 4
    floor = float(np.median(p[f >= top])) if np.any(f >= top) else float(np.min(p))
    above = np.flatnonzero((p > SNR_AT_CUTOFF * floor) & (f <= hi))
    fc = float(f[above[-1]]) if len(above) else lo
    return float(np.clip(fc, lo, min(hi, 0.45 * fs)))


def residual(flight: FlightAnalysis) -> tuple[FloatArray, FloatArray, list[list[float] | None], str]:
    """The external force (N, 3) N and torque about the CoM (N, 3) N·m, body FRD on the IMU stamps, that the
    dynamics with each mass segment's identified mass and inertia leave unexplained (Eq. 1-2: ``m f - F_p`` and
    ``J a + W x J W - T``; F_p, T from the measured ``actuators`` when logged), with each segment's static offsets on
    its contact-free samples removed (an accelerometer bias times the mass, ~0.2 N on the sample flights; a CoM a
    few mm off) when it has at least :data:`MIN_QUIET_S` of them; the offsets (6,) per segment (``None``: not
    removed) and the wrench's source. Once per flight; shared, read-only."""
    return flight.cached("ident.postflight.residual", lambda: _residual(flight))


def _residual(flight: FlightAnalysis) -> tuple[FloatArray, FloatArray, list[list[float] | None], str]:
    from ident.inertia import _ContactMask, inertia_matrix, segment_inertia
    from ident.mass import (
        about_com,
        acting_wrench,
        angular_acceleration,
        flight_mass,
        flight_signals,
        human_force,
        segment_bounds,
    )

    s, mass = flight_signals(flight), flight_mass(flight)
    force = np.array(human_force(flight)[0])  # Eq. (1)-(2): m f - F_p per segment; a copy, the offsets come off
    alpha, _, _ = angular_acceleration(s)
    applied, source = acting_wrench(flight.log, flight.params, s)
    torque = np.empty_like(alpha)
    offsets: list[list[float] | None] = []
    for seg, (a, b) in zip(mass.segments, segment_bounds(s.t_s, mass.segments), strict=True):
        J = inertia_matrix(segment_inertia(flight.log, flight.params, s, seg), flight.params)
        com = np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), 0.0])
        t_com = about_com(applied, com)  # Eq. (2)
        w = s.gyro[a:b]
        torque[a:b] = alpha[a:b] @ J.T + np.cross(w, w @ J.T) - t_com[a:b]  # Eq. (1): J a + W x J W = T + E_t
        m = seg.mass_kg if np.isfinite(seg.mass_kg) else flight.params.nominal.mass
        quiet = _ContactMask(s, slice(a, b), m, applied[:, :3], t_com, alpha).mask(J)
        if quiet.sum() * s.dt >= MIN_QUIET_S:
            off = np.concatenate([np.median(force[a:b][quiet], axis=0), np.median(torque[a:b][quiet], axis=0)])
            force[a:b] -= off[:3]
            torque[a:b] -= off[3:]
            offsets.append([float(x) for x in off])
        else:
            offsets.append(None)
    force.flags.writeable = False
    torque.flags.writeable = False
    return force, torque, offsets, source


def zero_phase_estimate(inp: FlightInputs, name: str = "zero-phase") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) and the human ``[f_x, f_y, f_z, t_z]`` (N, 4), body FRD, N and N·m, on the IMU stamps:
    the residual of the dynamics with the identified mass and inertia (:func:`residual`), filtered zero-phase (see
    the module docstring)."""
    from scipy.signal import butter, sosfiltfilt

    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    t0 = time.perf_counter()
    flight = inp.flight
    force, torque, offsets, source = residual(flight)
    s_dt = flight.clock.dt_s
    fs = 1.0 / s_dt
    fc_f = noise_cutoff_hz(force, fs)
    fc_t = noise_cutoff_hz(torque, fs)
    wrench = np.column_stack([sosfiltfilt(butter(2, fc_f, fs=fs, output="sos"), force, axis=0),
                              sosfiltfilt(butter(2, fc_t, fs=fs, output="sos"), torque, axis=0)])
    human = wrench[:, [0, 1, 2, 5]]
    edge = np.zeros(len(inp.t_ns))
    k = min(len(edge), round(EDGE_S / s_dt))
    edge[:k] = edge[len(edge) - k:] = 1.0
    return EstimatorOutput(name, inp.t_ns, wrench, human, time.perf_counter() - t0, extra={"edge": edge},
                           notes={"cutoff_force_hz": fc_f, "cutoff_torque_hz": fc_t, "edge_s": EDGE_S,
                                  "offsets_removed": offsets,
                                  "mass": "identified per segment (ident.mass)",
                                  "wrench_source": source})
