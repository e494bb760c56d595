"""Mass, cargo events, centre of mass and handle arm from a recorded flight.

Everything here is about the vertical channel of Eq. (1)-(2) in level flight. With the IMU's specific force ``f``
(body FRD, m/s²), the applied wrench ``F_p`` (from ``wrench_cmd`` through the allocation, or ``actuators``) and the
human force ``H_f`` at the handle::

    m f = F_p + H_f                          (Eq. 1-2, body frame, gravity cancels in the specific force)

The force DOB (Eq. 7, Q(0) = 1) sees ``E_f = (m - m_bar) f + H_f``: in level hover without contact its z part is the
cargo weight ``(m - m_bar) g``. The rotational DOB's pitch estimate is ``e_t,y = -(x_h - x_c) f_ho,z`` (Eq. 3) plus a
static ``-m g x_c`` from a CoM offset; so the vertical human force is recovered from the torque (Eq. 8) once that
static part is removed — the paper's insight: cargo adds force without torque, a person adds both.

Three independent mass routes, per mass segment:

* ``force_balance``: least squares of ``m f = F_p`` over samples without human contact (``F_p`` here and in
  ``vertical_ls``: the measured actuators' wrench when the log has them, :func:`acting_wrench`);
* ``dob_bias``: ``m_bar + mean(e_f,z) / g`` over samples without contact (Eq. 7 with Q(0) = 1);
* ``vertical_ls``: least squares of ``m f_z = F_p,z + f_ho,z`` over *all* samples, the human vertical force taken from
  the torque-based estimate (Eq. 8) with the segment's static pitch torque removed.

Cargo events: a per-sample mass ``m_k = (F_p,z + f_ho,z) / f_z`` (the specific force drops the moment a mass is
added, before the controller reacts) is averaged in 50 ms bins, median-filtered over 1 s against the pulses of
pushes, and split by binary segmentation of mean shifts (4 × BIC penalty), keeping shifts of at least ``min_cargo_kg``;
each event is then placed on the raw samples within 0.5 s. A recursive least-squares estimate with forgetting is
reported beside it (the "recursive mass estimate").

The masses take the measured actuators' wrench when logged and the specific force less the accelerometer's z bias,
estimated from the flight's own velocity and attitude (:func:`accel_bias_z`). The warnings name each segment whose
mass is not to be trusted: too little contact-free flight for the force balance, a standard error above
:data:`MASS_SE_REL`, a boundary whose step did not happen at once (:data:`BOUNDARY_UNCONFIRMED`: a force building up
at the CoM could have made it), or a level that came back lighter (a downward force at the CoM around it gives the
same).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from replay.flight import FlightAnalysis, OnceCache
from replay.params import Params

FloatArray = NDArray[np.float64]
BIN_S = 0.05
REVERT_S = 5.0
"""s: a mass step that comes back within this is a disturbance (a vertical force at the CoM), not a cargo segment."""
MASS_SE_REL = 0.0025
"""A segment's mass with a standard error above this fraction of it (its 2 sigma beyond 0.5 %) is said uncertain."""
MIN_SEGMENT_S = 1.0
"""s: a mass segment shorter than this (or whose mass has no standard error) is merged into a neighbour."""
T = TypeVar("T")


@dataclass
class FlightSignals:
    """The signals identification works on, on the IMU's stamps. Arrays (N, k), body FRD, SI units."""

    t_ns: NDArray[np.int64]
    t_s: FloatArray  # s from the first IMU sample
    f_imu: FloatArray  # (N, 3) m/s² specific force
    gyro: FloatArray  # (N, 3) rad/s
    applied: FloatArray  # (N, 6) N, N·m: the wrench that acted (from wrench_cmd or actuators)
    e_f: FloatArray  # (N, 3) N, force DOB estimate (replayed)
    e_t: FloatArray  # (N, 3) N·m, torque DOB estimate (replayed)
    wrench_source: str
    dt: float
    # what more than one step derives from these signals (the contact mask, the gyro's derivative ...), computed once
    cache: OnceCache = field(default_factory=OnceCache, repr=False, compare=False)

    def cached(self, key: Any, compute: Callable[[], T]) -> T:
        """``compute()`` once per ``key`` for these signals (the result is shared: callers must not change it;
        thread-safe, :class:`replay.flight.OnceCache`)."""
        return self.cache.get(key, compute)


def flight_signals(log: FlightLog | FlightAnalysis, params: Params | None = None) -> FlightSignals:
    """The signals identification works on, from the flight's one replay (:attr:`replay.flight.FlightAnalysis.replay`:
    the DOBs of Fig. 3 / Eq. 7 on the flight's own clock), so that identification does not depend on what the
    vehicle happened to log. ``log``: a flight (with ``params``) or its analysis; built once per flight."""
    flight = FlightAnalysis.of(log, params)
    return flight.cached("ident.flight_signals", lambda: _signals(flight))


def _signals(flight: FlightAnalysis) -> FlightSignals:
    t = flight.t_ns
    res = flight.replay
    w, src = flight.applied
    e_f = res.columns("dob_fx", "dob_fy", "dob_fz")  # Fig. 3(a), Eq. (7): views of the replay, not copies
    e_t = res.columns("dob_tx", "dob_ty", "dob_tz")  # Fig. 3(b)
    return FlightSignals(t, (t - t[0]) * 1e-9, flight.f_imu, flight.gyro, w, e_f, e_t, src, flight.clock.dt_s)


def actuator_wrench(log: FlightLog, params: Params, s: FlightSignals) -> FloatArray | None:
    """The wrench (N, 6) N, N·m body FRD the logged actuators (thrust, servo angle) produce, on the IMU stamps,
    or ``None`` without them; once per flight (the handle arm and the inertia both use it)."""
    def compute() -> FloatArray | None:
        if "actuators" not in log or not log["actuators"].has("thrust_1", "servo_1"):
            return None
        from replay.blocks.allocation import Allocator

        act = log["actuators"]
        w = Allocator.from_geometry(params.vehicle.rotors).forward(
            act.columns(*(f"thrust_{i}" for i in range(1, 5))), act.columns(*(f"servo_{i}" for i in range(1, 5))))
        # measured states of continuous dynamics (the motors' and servos' lags): interpolated linearly between
        # their samples, not held (held at 200 Hz on a 1 kHz IMU, a thrust ramp lags by half a sample, ~0.1 N on
        # the sample flights' vertical pushes)
        src = np.asarray(act.t_ns)
        if src.shape == s.t_ns.shape and np.array_equal(src, s.t_ns):
            out: FloatArray = np.asarray(w, dtype=float)
        else:
            x = (src - src[0]).astype(float)
            xi = (s.t_ns - src[0]).astype(float)
            out = np.column_stack([np.interp(xi, x, w[:, k]) for k in range(w.shape[1])])
        out.flags.writeable = False  # shared
        return out

    return s.cached(("actuator_wrench", id(log), id(params)), compute)


def acting_wrench(log: FlightLog, params: Params, s: FlightSignals) -> tuple[FloatArray, str]:
    """The actuators' wrench (N, 6) N, N·m body FRD on the IMU stamps — measured (:func:`actuator_wrench`) when the
    log has the actuators, else the applied command — and which of the two it is."""
    measured = actuator_wrench(log, params, s)
    return (s.applied, s.wrench_source) if measured is None else (measured, "actuators")


def about_com(wrench: FloatArray, com: FloatArray) -> FloatArray:
    """The torque (N, 3) N·m body FRD of ``wrench`` (N, 6), about the body origin, moved to the CoM ``com`` (3,) m
    body FRD: ``T_o - p_c x F_p`` (Eq. 2)."""
    out: FloatArray = wrench[:, 3:] - np.cross(com, wrench[:, :3])
    return out


def segment_bounds(t_s: FloatArray, segments: list[Segment]) -> list[tuple[int, int]]:
    """The sample index range ``[a, b)`` of each mass segment on the stamps ``t_s`` (s), contiguous from the first
    sample to the last (a segment starts where the previous one ends)."""
    edges = [0, *[int(np.searchsorted(t_s, seg.t_start_s)) for seg in segments[1:]], len(t_s)]
    return list(itertools.pairwise(edges))


def human_force(flight: FlightAnalysis) -> tuple[FloatArray, str]:
    """The human force (N, 3) N body FRD on the IMU stamps, from the flight's own signals: what the dynamics do not
    explain with each mass segment's identified mass, ``H = m f_imu - F_p`` (Eq. 1-2; ``F_p`` from the measured
    ``actuators`` when logged, else the applied command, whose motor lag then shows in H), and its source; once per
    flight. Post-flight and without a Q filter: no DOB lag, and cargo's inertia is not read as a push (the causal
    Eq. 7 estimate with m̄ would). Truth is never read."""
    def compute() -> tuple[FloatArray, str]:
        s = flight_signals(flight)
        mass = flight_mass(flight)
        wrench, src = acting_wrench(flight.log, flight.params, s)
        out = np.empty_like(s.f_imu)
        for seg, (a, b) in zip(mass.segments, segment_bounds(s.t_s, mass.segments), strict=True):
            m = seg.mass_kg if np.isfinite(seg.mass_kg) else flight.params.nominal.mass
            out[a:b] = m * s.f_imu[a:b] - wrench[a:b, :3]  # Eq. (1)-(2): m f = F_p + H
        out.flags.writeable = False  # shared
        return out, f"m f_imu - F_p (identified mass per segment, F_p from {src})"

    return flight.cached("ident.human_force", compute)


def flight_mass(flight: FlightAnalysis) -> MassResult:
    """:func:`identify_mass` of the flight with the default thresholds, once per flight (identification, the
    comparison's cargo segments and the review share it)."""
    return flight.cached("ident.mass", lambda: identify_mass(flight, None, flight_signals(flight)))


def _bins(x: FloatArray, per_bin: int) -> FloatArray:
    n = (len(x) // per_bin) * per_bin
    return np.asarray(np.nanmean(x[:n].reshape(-1, per_bin, *x.shape[1:]), axis=1), dtype=float)


def change_points(y: FloatArray, min_size: int, penalty: float | None = None) -> list[int]:
    """Indices where the mean of ``y`` (M,) shifts: binary segmentation, a split kept when it lowers the squared
    error by more than ``penalty`` (default four times the BIC penalty ``2 sigma² ln M``, a conservative choice
    against spurious splits; sigma from the median absolute difference)."""
    y = np.asarray(y, dtype=float)
    m = len(y)
    if m < 2 * min_size:
        return []
    sigma = float(np.median(np.abs(np.diff(y))) / (0.6745 * np.sqrt(2))) or float(np.std(y)) or 1e-12
    pen = 2.0 * sigma**2 * np.log(m) * 4 if penalty is None else penalty

    def best_split(a: int, b: int) -> tuple[float, int]:
        seg = y[a:b]
        n = len(seg)
        if n < 2 * min_size:
            return 0.0, -1
        c = np.cumsum(seg)
        c2 = np.cumsum(seg**2)
        k = np.arange(min_size, n - min_size + 1)
        left = c2[k - 1] - c[k - 1] ** 2 / k
        right = (c2[-1] - c2[k - 1]) - (c[-1] - c[k - 1]) ** 2 / (n - k)
        total = c2[-1] - c[-1] ** 2 / n
        gain = total - (left + right)
        i = int(np.argmax(gain))
        return float(gain[i]), a + int(k[i])

    cps: list[int] = []
    stack = [(0, m)]
    while stack:
        a, b = stack.pop()
        gain, k = best_split(a, b)
        if k > 0 and gain > pen:
            cps.append(k)
            stack += [(a, k), (k, b)]
    return sorted(cps)


def rls_mass(phi: FloatArray, y: FloatArray, lam: float, m0: float) -> FloatArray:
    """Recursive least squares with forgetting ``lam`` for ``y = m phi`` (scalars per sample) → m_k (N,).

    Per finite sample: g = p phi / (lam + phi² p), theta += g (y - phi theta), p = (p - g phi p) / lam. For a scalar
    this is 1/p_k = lam / p_(k-1) + phi², theta_k = n_k p_k with n_k = lam n_(k-1) + phi y (n_0 = m0 / p_0): the
    exponentially weighted least squares with the prior m0 of weight 1/p_0. Both sums are first-order recursions,
    run with ``lfilter``; samples that are not finite leave the estimate where it was.
    """
    from scipy.signal import lfilter

    phi = np.asarray(phi, dtype=float)
    y = np.asarray(y, dtype=float)
    out = np.full(len(y), float(m0))
    ok = np.flatnonzero(np.isfinite(phi) & np.isfinite(y))
    if len(ok) == 0:
        return out
    p0 = 1e2
    ph, yk = phi[ok], y[ok]
    a = [1.0, -lam]
    den = lfilter([1.0], a, ph * ph, zi=[lam / p0])[0]  # 1/p_k = lam / p_(k-1) + phi_k²  (RLS covariance)
    num = lfilter([1.0], a, ph * yk, zi=[lam * m0 / p0])[0]  # n_k = lam n_(k-1) + phi_k y_k
    theta = num / den  # RLS estimate theta_k = p_k n_k
    # hold the last update over samples that are not finite (m0 before the first one)
    last = np.searchsorted(ok, np.arange(len(y)), side="right") - 1  # the last finite sample at or before k
    out[last >= 0] = theta[last[last >= 0]]
    return out


@dataclass
class Segment:
    t_start_s: float
    t_end_s: float
    mass_kg: float
    mass_std_kg: float
    methods: dict[str, dict[str, float]] = field(default_factory=dict)
    com_offset_m: list[float] = field(default_factory=list)
    contact_free_fraction: float = 0.0


@dataclass(frozen=True)
class RevertedStep:
    """A step of the per-sample mass that came back within :data:`REVERT_S`: ``t_start_s``-``t_end_s`` (s from the
    first IMU sample) and its size ``delta_kg`` (kg; × g the vertical force, N body FRD, + down)."""

    t_start_s: float
    t_end_s: float
    delta_kg: float
    ran_into_cargo: bool = False  # it built up and ran into a cargo event instead of coming back (_gradual_steps)


@dataclass
class MassResult:
    segments: list[Segment]
    handle_arm_m: float | None
    handle_arm_source: str
    rls: FloatArray  # (N,) kg, recursive estimate on the IMU stamps
    per_sample_bins: FloatArray  # (M,) kg, 50 ms means of the per-sample mass
    bin_t_s: FloatArray
    warnings: list[str]
    handle_arm_dob_m: float | None = None  # the same figure as handle_arm_m (kept: the key users read before)
    reverted: list[RevertedStep] = field(default_factory=list)  # mass steps that came back: disturbances
    revert_s: float = REVERT_S

    def to_json(self) -> dict[str, Any]:
        """``mass_segments``; ``mass_methods``: route -> per segment; ``com_offset_m``: [x, y] of the last segment
        (the state the flight ended in), every segment's in ``com_offset_by_segment``; ``handle_arm_m``."""
        routes = list(self.segments[0].methods) if self.segments else []
        return {
            "mass_segments": [{"t_start_s": s.t_start_s, "t_end_s": s.t_end_s, "mass_kg": s.mass_kg,
                               "mass_std_kg": s.mass_std_kg} for s in self.segments],
            "mass_methods": {r: [{"t_start_s": s.t_start_s, "t_end_s": s.t_end_s, **s.methods[r]}
                                 for s in self.segments] for r in routes},
            "com_offset_m": self.segments[-1].com_offset_m if self.segments else None,
            "com_offset_by_segment": [s.com_offset_m for s in self.segments],
            "handle_arm_m": self.handle_arm_m,
            "handle_arm_dob_m": self.handle_arm_dob_m,
        }


def _ls(phi: FloatArray, y: FloatArray) -> tuple[float, float]:
    """m and its standard error for ``y = m phi`` (``phi``, ``y`` (K,) 1-D, finite entries; the force balance's
    m/s² and N, any frame), errors from the means of blocks of ~100 entries (0.1 s of a 1 kHz vertical channel) —
    at least three blocks: fewer than 300 entries (under 1 s of a 100 Hz IMU's force balance) are cut into three, so
    that a short segment of a low-rate log still has a standard error and is kept as a segment (a NaN one was merged
    into its neighbour, and the cargo event between them lost: random flights 7 and 8)."""
    ok = np.isfinite(phi) & np.isfinite(y)
    phi, y = phi[ok], y[ok]
    if len(phi) < 10 or float(phi @ phi) == 0.0:
        return float("nan"), float("nan")
    m = float(phi @ y / (phi @ phi))
    r = y - m * phi
    block = max(1, min(len(r) // max(1, len(r) // 100), len(r) // 3))
    nb = len(r) // block
    if nb < 3:
        return m, float("nan")
    rb = r[: nb * block].reshape(nb, block).mean(axis=1)
    pb = phi[: nb * block].reshape(nb, block).mean(axis=1)
    se = float(np.std(rb, ddof=1) / np.sqrt(nb) / max(np.mean(np.abs(pb)), 1e-9))
    return m, se


def _dilate(mask: NDArray[np.bool_], n: int) -> NDArray[np.bool_]:
    """True within ``n`` samples of any True of ``mask``."""
    if n <= 0 or not mask.any():
        return mask.copy()
    from scipy.ndimage import maximum_filter1d

    return np.asarray(maximum_filter1d(mask, 2 * n + 1, mode="constant", cval=False), dtype=bool)


def _rate(x: FloatArray, dt: float, smooth_s: float = 0.1) -> FloatArray:
    k = max(1, round(smooth_s / dt))
    xs = np.convolve(x, np.ones(k) / k, "same")
    return np.asarray(np.gradient(xs, dt), dtype=float)


def quiet_mask(s: FlightSignals, arm: float, force_n: float, torque_nm: float,
               guard_s: float = 0.3) -> NDArray[np.bool_]:
    """Samples without human contact as the DOBs see it: no horizontal force and no yaw torque (cargo adds neither),
    and the roll and pitch torques not changing (their static levels move with the CoM when cargo is placed
    off-centre, so their *levels* are judged per segment), with ``guard_s`` around every contact for the Q-filter
    transients."""
    return s.cached(("quiet_mask", arm, force_n, torque_nm, guard_s),
                    lambda: _quiet_mask(s, arm, force_n, torque_nm, guard_s))


def _quiet_mask(s: FlightSignals, arm: float, force_n: float, torque_nm: float, guard_s: float) -> NDArray[np.bool_]:
    # no contact has no horizontal force and no yaw torque at all (cargo adds neither)
    busy = (np.hypot(s.e_f[:, 0], s.e_f[:, 1]) > force_n) | (np.abs(s.e_t[:, 2]) > torque_nm)
    for x in (s.e_t[:, 0], s.e_t[:, 1]):  # roll and pitch torques: their static levels move with the CoM
        busy |= np.abs(_rate(x, s.dt, 0.25)) > 8 * torque_nm  # N·m/s
    quiet = ~_dilate(busy, round(guard_s / s.dt))
    quiet.flags.writeable = False  # shared through the cache
    return quiet


STEADY_RUN_S = 0.2
"""s: a stretch of contact-free samples at least this long counts as a stay at its level (:func:`_steady`)."""


def _steady(s: FlightSignals, idx: NDArray[np.int64], arm: float, force_n: float,
            torque_nm: float) -> tuple[NDArray[np.int64], FloatArray]:
    """Of samples ``idx``, those whose DOB estimates sit at the segment's static levels: no steady push.
    Returns them and the static levels (e_f,x, e_f,y, e_t,x, e_t,y, e_t,z).

    The static level is the one the vehicle *returns to*: ``idx`` falls into stretches (runs of consecutive
    samples) between contacts; stretches whose medians agree within the contact limits are one level, and the level
    with the most stretches of at least :data:`STEADY_RUN_S` is the static one; between levels with as many, the one
    with the smaller roll and pitch torque (a CoM nearer the body origin, as the vehicle is built: a vertical push
    of 8 N at the 0.55 m handle is 4.4 N·m, a 3 cm CoM offset of a 10 kg vehicle 2.9 N·m). A steady
    vertical push at the handle is no contact to the contact mask once it is held (no horizontal force, no yaw torque,
    the pitch torque no longer changing), and a segment's median can be its hold: random flights 21, 33, 34 and 89,
    a 8-11 N vertical push held 2-3 s in a 4-8 s segment, took the push for mass (0.8-1.2 kg, 7-12 %). The hold is
    one stretch between the push's rise and its release; the static level is on both sides of it."""
    cols = np.column_stack([s.e_f[idx, 0], s.e_f[idx, 1], s.e_t[idx, 0], s.e_t[idx, 1], s.e_t[idx, 2]])
    if len(idx) == 0:
        return idx, np.full(5, np.nan)
    lim = np.array([force_n, force_n, torque_nm, force_n * arm, torque_nm])
    cuts = np.flatnonzero(np.diff(idx) > 1) + 1
    stretches = np.split(np.arange(len(idx)), cuts)
    levels = np.array([np.median(cols[r], axis=0) for r in stretches])
    long_run = np.array([len(r) * s.dt >= STEADY_RUN_S for r in stretches])
    best, best_score = None, (-1, -np.inf)
    for i in range(len(stretches)):
        same = np.all(np.abs(levels - levels[i]) < lim, axis=1)
        score = (int(long_run[same].sum()), -float(np.hypot(levels[i, 2], levels[i, 3])))
        if score > best_score:
            best, best_score = same, score
    assert best is not None
    static = np.median(cols[np.concatenate([r for r, k in zip(stretches, best, strict=True) if k])], axis=0)
    ok = np.all(np.abs(cols - static) < lim, axis=1)
    return idx[ok], static


def _running_median(y: FloatArray, width: int) -> FloatArray:
    from scipy.ndimage import median_filter

    ok = np.isfinite(y)
    filled = np.where(ok, y, np.interp(np.arange(len(y)), np.flatnonzero(ok), y[ok])) if ok.any() else y
    return np.asarray(median_filter(filled, size=max(1, width), mode="nearest"), dtype=float)


def _significant(y: FloatArray, cps: list[int], min_step: float) -> list[int]:
    """Change points whose level change (segment means on either side) is at least ``min_step``; the weakest
    change below it is merged away first, until all that remain are real steps."""
    cps = list(cps)
    bounds = [0, *cps, len(y)]
    means = [float(np.mean(y[a:b])) for a, b in itertools.pairwise(bounds)]
    steps = [abs(means[i + 1] - means[i]) for i in range(len(cps))]
    while cps:
        i = int(np.argmin(steps))
        if steps[i] >= min_step:
            break
        # merge the segments either side of change point i: one new mean, the two steps beside it change
        cps.pop(i)
        bounds.pop(i + 1)
        means[i : i + 2] = [float(np.mean(y[bounds[i] : bounds[i + 1]]))]
        steps.pop(i)
        if i > 0:
            steps[i - 1] = abs(means[i] - means[i - 1])
        if i < len(steps):
            steps[i] = abs(means[i + 1] - means[i])
    return cps


BIAS_WINDOW_S = 1.0
"""s: the windows whose mean specific force enters the accelerometer's z bias (:func:`accel_bias_z`)."""
BIAS_MAX = 0.5
"""m/s²: an accelerometer z bias estimate beyond this is no bias (a poor velocity): none is removed."""


BIAS_NOT_ESTIMATED = ("accelerometer z bias not estimated from this flight (it needs the pose and a velocity covering "
                      "at least 3 windows of {window:.2f} s): the masses include it uncorrected (a bias b reads as a "
                      "mass error of -b/g: 0.1 m/s² is 1 %)")
"""The warning when :func:`accel_bias_z` cannot estimate the bias (e.g. a flight without a pose, or with gaps)."""


def accel_bias_z(flight: FlightAnalysis, s: FlightSignals, g: float) -> tuple[float, float]:
    """The accelerometer's bias along body z (m/s², FRD), from the flight's own velocity and attitude: over each
    :data:`BIAS_WINDOW_S` window of the flight that the velocity covers, the mean specific force ``f_z`` less what the
    motion gives, ``R_zz (a_z - g)`` (NED: the specific force is ``R^T (a - g e_z)``, whose z part is
    ``R_zz (a_z - g)`` while the body stays level, as the fully actuated vehicle does under pushes; ``a_z`` the
    window's mean vertical acceleration, its velocity change over its duration; ``R_zz`` its mean cos(roll) cos(pitch)
    from the pose); the median over the windows, and its standard error (1.25 × 1.48 × the residuals' median
    absolute deviation / sqrt(n)). Contact does not matter: the motion it causes is in ``a_z``. A flight shorter than
    4 windows is cut into 4 (at least 0.25 s each). ``(0, 0)`` without a velocity (or pose) covering at least 3
    windows, or beyond :data:`BIAS_MAX` — with a NaN standard error then: not estimated (the identification says so in
    its warnings, :data:`BIAS_NOT_ESTIMATED`). The force balance
    ``m f = F_p`` reads a bias ``b`` as a mass error of ``-b / f_z``: the random flights' biases (0.015-0.09 m/s²,
    × 0.5-3 of the profile's 0.03) were 0.15-0.9 % of their masses."""
    from replay.errors import ReplayError
    from replay.rotations import matrix_from_quat

    try:
        vel = flight.velocity
    except (ReplayError, KeyError, ValueError):
        return 0.0, float("nan")
    log = flight.log
    if "pose" not in log or not log["pose"].has("qw", "qx", "qy", "qz") or len(vel.t_ns) < 2:
        return 0.0, float("nan")
    pose = log["pose"]
    pt = np.asarray(pose.t_ns)
    rzz = matrix_from_quat(pose.columns("qw", "qx", "qy", "qz"))[:, 2, 2]
    vt = np.asarray(vel.t_ns)
    period = 1e9 / max(vel.rate_hz, 1e-9)
    resid = []
    window = max(0.25, min(BIAS_WINDOW_S, float(s.t_s[-1]) / 4))
    edges = np.searchsorted(s.t_s, np.arange(0.0, s.t_s[-1], window))
    for a, b in itertools.pairwise([*edges.tolist(), len(s.t_s)]):
        if b - a < 10:
            continue
        ta, tb = int(s.t_ns[a]), int(s.t_ns[b - 1])
        lo, hi = np.searchsorted(vt, [ta - 2 * period, tb + 2 * period])
        inside = vt[lo:hi]
        if len(inside) < 3 or inside[0] > ta or inside[-1] < tb or np.max(np.diff(inside)) > 3 * period:
            continue  # the velocity does not cover the window (tracking lost)
        p0, p1 = np.searchsorted(pt, [ta, tb])
        if p1 <= p0:
            continue
        az = (np.interp(tb, vt, vel.v[:, 2]) - np.interp(ta, vt, vel.v[:, 2])) / ((tb - ta) * 1e-9)
        resid.append(float(np.mean(s.f_imu[a:b, 2])) - float(np.mean(rzz[p0:p1])) * (az - g))
    if len(resid) < 3:
        return 0.0, float("nan")
    bias = float(np.median(resid))
    se = 1.2533 * 1.4826 * float(np.median(np.abs(np.asarray(resid) - bias))) / float(np.sqrt(len(resid)))
    return (bias, se) if abs(bias) <= BIAS_MAX else (0.0, float("nan"))


def identify_mass(log: FlightLog | FlightAnalysis, params: Params | None, sig: FlightSignals | None = None,
                  contact_force_n: float = 1.5, contact_torque_nm: float = 0.5,
                  min_cargo_kg: float = 0.3) -> MassResult:
    """Mass segments (three routes each), CoM offset per segment, handle arm; see the module docstring."""
    flight = FlightAnalysis.of(log, params) if sig is None or isinstance(log, FlightAnalysis) else None
    if flight is not None:
        log, params = flight.log, flight.params
    assert isinstance(log, FlightLog) and params is not None
    s = sig or flight_signals(flight or log, params)
    g = params.vehicle.gravity
    m_bar = params.nominal.mass
    arm0 = params.nominal.handle_arm
    warnings: list[str] = []
    n = len(s.t_s)
    fz = s.f_imu[:, 2]
    Fz = s.applied[:, 2]
    # the routes' F_p: the measured actuators' wrench when logged (the command differs from what the rotors gave
    # by 0.6-0.9 % of the thrust in steady hover on random flights 22 and 23: their masses were that light)
    acting = acting_wrench(log, params, s)[0]
    quiet = quiet_mask(s, arm0, contact_force_n, contact_torque_nm)
    # the routes' specific force less the accelerometer's z bias, estimated from the flight's own velocity
    bias_z, bias_se = accel_bias_z(flight or FlightAnalysis.of(log, params), s, g)
    bias_warning = [] if np.isfinite(bias_se) else [
        BIAS_NOT_ESTIMATED.format(window=max(0.25, min(BIAS_WINDOW_S, float(s.t_s[-1]) / 4)))]
    bias_se = bias_se if np.isfinite(bias_se) else 0.0
    f_c = s.f_imu - np.array([0.0, 0.0, bias_z])
    # cargo events: the per-sample vertical mass m_k = (F_p,z + f_ho,z) / f_z, the human vertical force taken from
    # the pitch torque (Eq. 8) so that pushes largely cancel; 50 ms bins, a 1 s running median against the pulses
    # that remain; mean shifts of at least min_cargo_kg
    with np.errstate(divide="ignore", invalid="ignore"):
        m_k = (Fz - (s.e_t[:, 1] - np.median(s.e_t[:, 1])) / arm0) / fz
    per_bin = max(1, round(BIN_S / s.dt))
    mb = _bins(m_k, per_bin)
    tb = _bins(s.t_s, per_bin)
    smooth = _running_median(mb, round(1.0 / BIN_S))
    edges = [0, n]
    for c in _significant(smooth, change_points(smooth, min_size=round(1.0 / BIN_S)), min_cargo_kg):
        lo, hi = max(0, (c - 10) * per_bin), min(n - 1, (c + 10) * per_bin)  # +-0.5 s around the bin boundary
        edges.append(_split_in(m_k, lo, hi))
    edges = sorted(set(edges))
    # a step that comes back within REVERT_S is not cargo but a vertical force the handle's torque does not explain
    # (a downdraft at the CoM): its segment is merged into its neighbours and kept as a disturbance
    edges, reverted = _reverting_steps(edges, smooth, per_bin, s.t_s, min_cargo_kg, m_k)
    # a step that built up (not at once, as cargo placed does) into a short segment that ends at a cargo event:
    # a vertical force at the CoM that ran into the cargo event, kept as a disturbance too
    edges, gradual = _gradual_steps(edges, smooth, per_bin, s.t_s, min_cargo_kg, m_k)
    reverted = sorted([*reverted, *gradual], key=lambda r: r.t_start_s)
    guard = round(0.3 / s.dt)
    excluded = np.zeros(n, dtype=bool)  # the reverted steps' samples (and a guard) are no segment's mass
    for r in reverted:
        lo, hi = np.searchsorted(s.t_s, [r.t_start_s, r.t_end_s])
        excluded[max(0, lo - guard) : min(n, hi + guard + 1)] = True
    fho_z_all = np.zeros(n)

    def segment(a: int, b: int) -> tuple[Segment, FloatArray, str | None]:
        """The segment [a, b): its mass by the three routes, CoM; the Eq. (8) vertical human force; a warning."""
        inner = np.arange(a + (guard if a else 0), b - (guard if b < n else 0))
        if len(inner) < 10:
            inner = np.arange(a, b)
        if excluded[inner].any() and (~excluded[inner]).sum() >= 10:
            inner = inner[~excluded[inner]]
        q, static = _steady(s, inner[quiet[inner]], arm0, contact_force_n, contact_torque_nm)
        if not np.all(np.isfinite(static)):  # no contact-free stretch: the segment's medians (pushes are pulses)
            static = np.median(np.column_stack([s.e_f[inner, :2], s.e_t[inner]]), axis=0)
        ety_static = float(static[3])
        fho_z = -(s.e_t[a:b, 1] - ety_static) / arm0  # Eq. (8) with the static CoM torque removed
        m_fb, se_fb = _ls(f_c[q].ravel(), acting[q, :3].ravel())  # m f = F_p, no contact
        bias = s.e_f[q, 2]
        m_dob = m_bar + float(np.mean(bias)) / g if len(q) else float("nan")  # Eq. (7), Q(0) = 1
        se_dob = float(np.std(bias) / np.sqrt(max(1.0, len(q) * s.dt / 0.1)) / g) if len(q) > 1 else float("nan")
        m_ls, se_ls = _ls(f_c[inner, 2], acting[inner, 2] + fho_z[inner - a])  # m f_z = F_p,z + f_ho,z, all
        # the bias's own uncertainty: m f_z = F reads an error e of f_z's bias as m e / g of mass
        se_fb, se_ls = (float(np.hypot(se, m * bias_se / g)) for se, m in ((se_fb, m_fb), (se_ls, m_ls)))
        quiet_s = len(q) * s.dt
        warning = None
        if quiet_s >= 0.5 and np.isfinite(m_fb):
            m_seg, se_seg = m_fb, se_fb
        else:
            m_seg, se_seg = m_ls, se_ls
            warning = (f"segment {s.t_s[a]:.1f}-{s.t_s[b - 1]:.1f} s: only {quiet_s:.2f} s without contact; its "
                       f"mass comes from the vertical least squares (Eq. 8 torque-based human force)")
        # CoM offset from the static torque in level hover (p_c x F_p with F_p = -m g e_z):
        # e_t,x = m g y_c, e_t,y = -m g x_c
        etx_static = float(static[2])
        com = [-ety_static / (m_seg * g), etx_static / (m_seg * g)]
        seg = Segment(float(s.t_s[a]), float(s.t_s[b - 1]), m_seg, se_seg,
                      {"force_balance": {"mass_kg": m_fb, "mass_std_kg": se_fb},
                       "dob_bias": {"mass_kg": m_dob, "mass_std_kg": se_dob},
                       "vertical_ls": {"mass_kg": m_ls, "mass_std_kg": se_ls}},
                      com, float(len(q) / max(1, len(inner))))
        return seg, fho_z, warning

    while True:  # a segment too short to estimate a mass with its std is not a segment: merged into a neighbour
        parts = [segment(a, b) for a, b in itertools.pairwise(edges)]
        short = [k for k, (seg, _, _) in enumerate(parts) if len(parts) > 1 and (
            seg.t_end_s - seg.t_start_s < MIN_SEGMENT_S or not np.isfinite(seg.mass_std_kg))]
        if not short:
            break
        k = short[0]
        here = parts[k][0].mass_kg
        left = abs(parts[k - 1][0].mass_kg - here) if k > 0 else np.inf
        right = abs(parts[k + 1][0].mass_kg - here) if k + 1 < len(parts) else np.inf
        edges.pop(k if left <= right else k + 1)  # the boundary to the closer neighbour (NaN: the right one)
    segments = [seg for seg, _, _ in parts]
    warnings += [w for _, _, w in parts if w]
    for (a, b), (_, fho_z, _) in zip(itertools.pairwise(edges), parts, strict=True):
        fho_z_all[a:b] = fho_z
    with np.errstate(divide="ignore", invalid="ignore"):
        rls = rls_mass(fz, Fz + fho_z_all, lam=1.0 - s.dt / 1.0, m0=m_bar)
    arm, arm_src, arm_dob = handle_arm(log, s, segments, params)
    warnings += _boundary_warnings(segments, edges, m_k, s.t_s)
    warnings += [f"mass of segment {i} ({seg.t_start_s:.1f}-{seg.t_end_s:.1f} s) uncertain: standard error "
                 f"{seg.mass_std_kg:.3f} kg ({seg.mass_std_kg / seg.mass_kg:.2%} of {seg.mass_kg:.3f} kg)"
                 for i, seg in enumerate(segments)
                 if np.isfinite(seg.mass_std_kg) and seg.mass_std_kg > MASS_SE_REL * abs(seg.mass_kg)]
    warnings += _lift_warnings(segments, reverted)
    warnings += bias_warning
    return MassResult(segments, arm, arm_src, rls, mb, tb, warnings, arm_dob, reverted)


SHARP_S = 0.05
"""s: the window either side of a mass step in which a cargo event's step is complete (:func:`_sharp`)."""
CARGO_STAY_S = 2.0
"""s: the shortest stay on board a reverting step with sharp edges is taken as cargo for (:func:`_reverting_steps`)."""
SHARP_FRACTION = 0.7
"""The part of a step the per-sample mass must make within :data:`SHARP_S` either side of it to be sharp."""


def _sharp(m_k: FloatArray, e: int, t_s: FloatArray, delta: float) -> bool:
    """Whether the per-sample mass ``m_k`` (N,) kg, on the stamps ``t_s`` (N,) s, steps by ``delta`` kg at sample
    ``e`` at once: the medians of
    the :data:`SHARP_S` either side of it (10 ms from it) differ by at least :data:`SHARP_FRACTION` of ``delta``.
    Cargo is placed at one instant and the specific force drops the moment it is (Eq. 1: ``m f = F_p``, ``F_p``
    not yet changed), so its step is complete within a sample; a force at the CoM (a downdraft) builds up over its
    rise, and the per-sample mass follows it (``m_k = m + D / f_z``)."""
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0
    w, g = max(3, round(SHARP_S / dt)), max(1, round(0.01 / dt))
    before, after = m_k[max(0, e - g - w) : max(0, e - g)], m_k[e + g : e + g + w]
    before, after = before[np.isfinite(before)], after[np.isfinite(after)]
    if len(before) < 3 or len(after) < 3 or not np.isfinite(delta) or delta == 0:
        return False
    return bool((float(np.median(after)) - float(np.median(before))) / delta >= SHARP_FRACTION)


def _reverting_steps(edges: list[int], smooth: FloatArray, per_bin: int, t_s: FloatArray,
                     min_step: float, m_k: FloatArray | None = None) -> tuple[list[int], list[RevertedStep]]:
    """``edges`` (sample indices, 0 … N) without the segments — or runs of consecutive segments, all off the same
    way — shorter than :data:`REVERT_S` whose neighbours agree (a step of at least ``min_step`` kg that came back;
    a run: random flight 125, a 9.8 N downdraft whose level moved once), and those steps. Levels: the median of
    ``smooth`` (the 1 s running median of the 50 ms per-sample-mass bins, ``per_bin`` samples each) over each
    segment.

    With the per-sample mass ``m_k`` (N,) kg: a step that came back after at least :data:`CARGO_STAY_S` but whose
    two edges are both sharp (:func:`_sharp`) is cargo on board for less than :data:`REVERT_S` (loaded, then
    unloaded: random flights 4, 21, 27, 33, 39 with 4-5 s stays), kept as two cargo events. (A shorter sharp step is
    an abrupt vertical push the handle's torque does not fully explain: ident-excitation on a plant 30 % heavier,
    a 0.5 s step.)"""
    edges = list(edges)
    found: list[RevertedStep] = []

    def level(a: int, b: int) -> float:
        part = smooth[a // per_bin : max(a // per_bin + 1, b // per_bin)]
        return float(np.median(part)) if len(part) else float("nan")

    changed = True
    while changed and len(edges) > 3:
        changed = False
        lv = [level(a, b) for a, b in itertools.pairwise(edges)]
        # a run of segments k … k2 (one, or more when the step has a change point inside it: a downdraft's level
        # moving) that came back: every one of them off the level its neighbours agree on, the same way
        run = next(((k, k2) for k in range(1, len(lv) - 1) for k2 in _runs_from(k, edges, lv, t_s)
                    if _reverts(k, k2, edges, lv, t_s, min_step, m_k)), None)
        if run is not None:
            k, k2 = run
            a, b = edges[k], edges[k2 + 1]
            found.append(RevertedStep(float(t_s[a]), float(t_s[b - 1]),
                                      level(a, b) - 0.5 * (lv[k - 1] + lv[k2 + 1])))
            del edges[k : k2 + 2]
            changed = True
    return edges, sorted(found, key=lambda r: r.t_start_s)


def _level(smooth: FloatArray, per_bin: int, a: int, b: int) -> float:
    """The level (kg) of samples ``a … b - 1``: the median of ``smooth`` (the 1 s running median of the per-sample
    mass's bins of ``per_bin`` samples) over them."""
    part = smooth[a // per_bin : max(a // per_bin + 1, b // per_bin)]
    return float(np.median(part)) if len(part) else float("nan")


def _gradual_steps(edges: list[int], smooth: FloatArray, per_bin: int, t_s: FloatArray, min_step: float,
                   m_k: FloatArray) -> tuple[list[int], list[RevertedStep]]:
    """``edges`` (sample indices, 0 … N) without the boundaries where the per-sample mass ``m_k`` (N,) kg did not
    step at once (:func:`_sharp`) into a segment shorter than :data:`REVERT_S` whose other edge is a step that did
    (cargo placed, at one instant): a vertical force at the CoM (a downdraft) building up, then running into a cargo
    event before it came back — random flights 44 (a 3.2 N downdraft 14.4-19.3 s, cargo loaded at 19.5 s) and 110
    (3.3 N 17.5-21.4 s, cargo loaded at 21.1 s) each gave a phantom cargo segment. The short segment becomes a
    :class:`RevertedStep` (a disturbance; its samples are no segment's mass). With such segments on both sides (44:
    an unload 3.8 s before the downdraft), the force is taken on the side where it pulls down, as a downdraft, a
    tether or a weight does (a lift at the CoM is what :func:`_lift_warnings` warns of). Levels as in
    :func:`_reverting_steps`; ``min_step`` kg, ``t_s`` (N,) s the stamps."""
    edges = list(edges)
    found: list[RevertedStep] = []
    changed = True
    while changed and len(edges) > 3:
        changed = False
        lv = [_level(smooth, per_bin, a, b) for a, b in itertools.pairwise(edges)]
        sharp = [True, *(_sharp(m_k, edges[k], t_s, lv[k] - lv[k - 1]) for k in range(1, len(edges) - 1)), True]
        for k in range(1, len(edges) - 1):
            if sharp[k] or abs(lv[k] - lv[k - 1]) < min_step:
                continue
            after = (k + 1 < len(edges) - 1 and sharp[k + 1] and t_s[edges[k + 1] - 1] - t_s[edges[k]] < REVERT_S)
            before = (k - 1 > 0 and sharp[k - 1] and t_s[edges[k] - 1] - t_s[edges[k - 1]] < REVERT_S)
            if not (after or before):
                continue
            if after and before:  # either side could be the force: the one it makes pull down (_lift_warnings)
                after = lv[k] > lv[k - 1]
            a, b = (edges[k], edges[k + 1]) if after else (edges[k - 1], edges[k])
            delta = lv[k] - lv[k - 1] if after else lv[k - 1] - lv[k]
            found.append(RevertedStep(float(t_s[a]), float(t_s[b - 1]), delta, ran_into_cargo=True))
            del edges[k]
            changed = True
            break
    return edges, found


def sharp_fraction(m_k: FloatArray, e: int, t_s: FloatArray, delta: float) -> float:
    """The part of a step of ``delta`` kg at sample ``e`` that the per-sample mass ``m_k`` (N,) kg (stamps ``t_s``
    (N,) s) makes within :data:`SHARP_S` either side of it (NaN when it cannot tell); :func:`_sharp` compares it
    with :data:`SHARP_FRACTION`."""
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0
    w, g = max(3, round(SHARP_S / dt)), max(1, round(0.01 / dt))
    before, after = m_k[max(0, e - g - w) : max(0, e - g)], m_k[e + g : e + g + w]
    before, after = before[np.isfinite(before)], after[np.isfinite(after)]
    if len(before) < 3 or len(after) < 3 or not np.isfinite(delta) or delta == 0:
        return float("nan")
    return (float(np.median(after)) - float(np.median(before))) / delta


BOUNDARY_UNCONFIRMED = "mass segment boundary at {t:.2f} s not confirmed as cargo"
"""The start of the warning for a mass segment boundary that may be no cargo event (:func:`_boundary_warnings`,
:func:`ident.events.flight_events`); the benchmark reads the time in it."""


def _boundary_warnings(segments: list[Segment], edges: list[int], m_k: FloatArray, t_s: FloatArray) -> list[str]:
    """A warning for each mass segment boundary (``edges``: sample indices 0 … N, one more than ``segments``) where
    the per-sample mass ``m_k`` (N,) kg did not step at once (:func:`_sharp`): cargo placed steps the specific force
    the moment it is, a force at the CoM builds up over its rise — the boundary may be no cargo, and the masses
    either side may hold that force."""
    out = []
    for k in range(1, len(segments)):
        a, b = segments[k - 1], segments[k]
        delta = b.mass_kg - a.mass_kg
        frac = sharp_fraction(m_k, edges[k], t_s, delta)
        if np.isfinite(frac) and frac >= SHARP_FRACTION:
            continue
        made = "cannot tell" if not np.isfinite(frac) else f"{max(frac, 0.0):.0%} of it"
        out.append(BOUNDARY_UNCONFIRMED.format(t=b.t_start_s)
                   + f": the mass stepped by {delta:+.2f} kg but not at once ({made} within "
                   f"{SHARP_S * 1e3:.0f} ms either side; cargo placed steps at once); a vertical gust or pull at the "
                   f"CoM could explain it: the masses of segment {k - 1} ({a.t_start_s:.1f}-{a.t_end_s:.1f} s) and "
                   f"segment {k} ({b.t_start_s:.1f}-{b.t_end_s:.1f} s) are uncertain")
    return out


def _lift_warnings(segments: list[Segment], reverted: list[RevertedStep]) -> list[str]:
    """A warning for each mass segment with a step that came back *lighter* (``reverted``): a force at the CoM that
    lifts is rare (a downdraft, a tether, a weight set down all pull down), and the same per-sample mass comes from a
    downward force on either side of the step instead — random flight 89, downdrafts 0.1-4.2 and 6.3-10.5 s taken for
    the level and the quiet hover between them for a lift. The segment's mass is then its level's, possibly too
    heavy by the step."""
    out = []
    for r in reverted:
        if r.delta_kg >= 0:
            continue
        for i, seg in enumerate(segments):
            if seg.t_start_s <= r.t_start_s <= seg.t_end_s:
                out.append(f"mass of segment {i} ({seg.t_start_s:.1f}-{seg.t_end_s:.1f} s) uncertain: its level was "
                           f"{-r.delta_kg:.2f} kg lighter from {r.t_start_s:.2f} to {r.t_end_s:.2f} s, without the "
                           f"handle's torque; a downward force at the CoM (a downdraft, a tether) around "
                           f"that span gives the same, and the mass would then be {seg.mass_kg + r.delta_kg:.3f} kg")
                break
    return out


def _runs_from(k: int, edges: list[int], lv: list[float], t_s: FloatArray) -> list[int]:
    """The last segments ``k2`` of the runs ``k … k2`` shorter than :data:`REVERT_S` with a segment after them
    (``edges``: sample indices; ``lv``: the segments' levels, kg; ``t_s`` (N,) s the stamps)."""
    out = []
    for k2 in range(k, len(lv) - 1):
        if t_s[edges[k2 + 1] - 1] - t_s[edges[k]] >= REVERT_S:
            break  # longer runs from k are longer still
        out.append(k2)
    return out


def _reverts(k: int, k2: int, edges: list[int], lv: list[float], t_s: FloatArray, min_step: float,
             m_k: FloatArray | None) -> bool:
    """Whether the run of segments ``k … k2`` (levels ``lv``, kg; ``edges`` sample indices on the stamps ``t_s``
    (N,) s; ``m_k`` (N,) kg the per-sample mass) is a step that came back (:func:`_reverting_steps`):
    the levels either side agree, every level of the run is off them by ``min_step`` or more, the same way, and it
    is not cargo on board for a short stay (sharp edges, at least :data:`CARGO_STAY_S`)."""
    a, b = edges[k], edges[k2 + 1]
    outer = 0.5 * (lv[k - 1] + lv[k2 + 1])
    off = [lv[j] - outer for j in range(k, k2 + 1)]
    if abs(lv[k - 1] - lv[k2 + 1]) >= min_step or min(abs(x) for x in off) < min_step:
        return False
    if not (all(x > 0 for x in off) or all(x < 0 for x in off)):
        return False
    brief_cargo = (m_k is not None and t_s[b - 1] - t_s[a] >= CARGO_STAY_S
                   and _sharp(m_k, a, t_s, lv[k] - lv[k - 1]) and _sharp(m_k, b, t_s, lv[k2 + 1] - lv[k2]))
    return not brief_cargo


def _split_in(y: FloatArray, lo: int, hi: int) -> int:
    """The index in [lo, hi] that best splits ``y`` into two constant levels (for a change already detected)."""
    lo = max(lo - 1, 0)
    seg = y[lo:hi + 1]
    seg = np.where(np.isfinite(seg), seg, np.nanmedian(seg) if np.isfinite(seg).any() else 0.0)
    if len(seg) < 3:
        return hi
    c, c2 = np.cumsum(seg), np.cumsum(seg**2)
    k = np.arange(1, len(seg))
    cost = (c2[k - 1] - c[k - 1] ** 2 / k) + ((c2[-1] - c2[k - 1]) - (c[-1] - c[k - 1]) ** 2 / (len(seg) - k))
    return lo + int(k[int(np.argmin(cost))])


ALPHA_WINDOW_S = 0.051
"""s: the Savitzky–Golay window of the gyro's derivative (the angular acceleration)."""


def angular_acceleration(s: FlightSignals, window_s: float = ALPHA_WINDOW_S) -> tuple[FloatArray, FloatArray, int]:
    """Angular acceleration (N, 3) rad/s² body FRD, a Savitzky–Golay derivative of the gyro (cubic, ``window_s``),
    its noise floor per axis (3,) rad/s² (the high-pass residual of the gyro through the same derivative) and the
    window in samples; once per flight (the handle arm and the inertia share it)."""
    from scipy.signal import savgol_filter

    win = max(5, round(window_s / s.dt) | 1)

    def compute() -> tuple[FloatArray, FloatArray, int]:
        alpha = savgol_filter(s.gyro, win, 3, deriv=1, delta=s.dt, axis=0)  # dW/dt, rad/s^2
        resid = s.gyro - savgol_filter(s.gyro, win, 3, axis=0)
        noise = np.std(savgol_filter(resid, win, 3, deriv=1, delta=s.dt, axis=0), axis=0) + 1e-12
        alpha.flags.writeable = False  # shared
        return alpha, noise, win

    return s.cached(("angular_acceleration", win), compute)


ARM_PUSH_N = 3.0
"""N: the human's vertical force (low-passed, median removed) above which a sample is a vertical push."""
ARM_LOWPASS_HZ = 2.0


def handle_arm(log: FlightLog, s: FlightSignals, segments: list[Segment],
               params: Params) -> tuple[float | None, str, float | None]:
    """``x_h - x_c``: ``(arm, source, arm)`` (the third kept for the ``handle_arm_dob_m`` key).

    Eq. (2): a push at the handle pitches the vehicle by ``(z_h - z_c) H_x - (x_h - x_c) H_z`` (body FRD, about the
    CoM). From the flight's own signals, per mass segment: the human force is what the translational dynamics do not
    explain with the segment's identified mass, ``H = m f_imu - F_p`` (Eq. 1-2), and the human's pitch torque what
    the rotational dynamics do not, ``(J a + W x J W)_y - T_y`` (Eq. 1, about the segment's CoM; J the segment's
    identified tensor where identifiable, :func:`ident.inertia.segment_inertia`, else J̄), ``F_p`` and ``T`` from the
    measured ``actuators`` when logged (else the applied command; both sides then carry the same motor lag).
    Post-flight, so no Q filter: both are low-passed zero-phase at :data:`ARM_LOWPASS_HZ` with their medians removed,
    and the torque is fitted on ``H_z`` and ``H_x`` over the vertical pushes (> :data:`ARM_PUSH_N`; at least 0.5 s of
    them). Measured against the truth's own fit (:func:`ident.score.truth_handle_arm`): 0.553 / 0.550 m (exp1-4dof),
    0.523 / 0.550 (exp3-cargo, whose J is not identifiable: J̄ used), 0.546 / 0.536 (ident-excitation); plants with
    the arm 30 % longer or shorter than the nominal, at 1000 / 500 / 200 Hz, within 3.2 %. The e_t,y route it
    replaces gave 0.559, 0.524, 0.578 on the sample flights (its torque is the command's, the force the actuators').
    Without a vertical push the arm is not identifiable (``None``), never the profile's echoed; truth is never read
    (:mod:`ident.score` fits the truth's arm to score this one)."""
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, min(ARM_LOWPASS_HZ, 0.4 / s.dt), fs=1.0 / s.dt, output="sos")
    wrench, src = acting_wrench(log, params, s)  # measured: no actuator lag in H
    from .inertia import inertia_matrix, segment_inertia

    alpha, _, _ = angular_acceleration(s)
    X_all, y_all = [], []
    for seg in segments:
        a = int(np.searchsorted(s.t_s, seg.t_start_s))
        b = int(np.searchsorted(s.t_s, seg.t_end_s, side="right"))
        if b - a < 50 or not np.isfinite(seg.mass_kg):
            continue
        h = sosfiltfilt(sos, seg.mass_kg * s.f_imu[a:b] - wrench[a:b, :3], axis=0)  # Eq. (1)-(2): m f = F_p + H
        com = np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), 0.0])
        torque = about_com(wrench[a:b], com)  # Eq. (2)
        w = s.gyro[a:b]
        J = inertia_matrix(segment_inertia(log, params, s, seg), params)  # identified where it is, else J̄
        r = sosfiltfilt(sos, (alpha[a:b] @ J.T + np.cross(w, w @ J.T) - torque)[:, 1])  # Eq. (1): the human's t_y
        X_all.append(h[:, [2, 0]] - np.median(h[:, [2, 0]], axis=0))
        y_all.append(r - np.median(r))
    arm_dob: float | None = None
    if X_all:
        X, y = np.concatenate(X_all), np.concatenate(y_all)
        push = np.abs(X[:, 0]) > ARM_PUSH_N
        if push.sum() * s.dt >= 0.5:
            G = X[push].T @ X[push]
            scale = np.sqrt(np.maximum(np.diag(G), 1e-30))
            if np.linalg.cond(G / np.outer(scale, scale)) <= 1e3:
                arm_dob = -float(np.linalg.solve(G, X[push].T @ y[push])[0])
            else:  # no forward force to tell apart
                arm_dob = -float(X[push, 0] @ y[push] / (X[push, 0] @ X[push, 0]))
    if arm_dob is None:
        return None, "not identifiable: no vertical pushes", None
    return arm_dob, f"pitch torque residual against the human's vertical and forward force (F_p, T from {src})", \
        arm_dob
