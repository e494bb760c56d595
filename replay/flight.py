"""One flight, analysed once, on its own clock: what every analysis of a recorded flight starts from.

A :class:`FlightAnalysis` is built once per flight (``FlightAnalysis(log, params)``) and computes, each on first use
and then kept:

* :attr:`~FlightAnalysis.log` — the log cleaned once (:func:`clean`): streams whose stamps are all equal or run
  backwards are left out, samples whose stamp is not later than an earlier one are dropped, NaN/inf samples are held
  at the last finite value; each said in :attr:`~FlightAnalysis.warnings`;
* :attr:`~FlightAnalysis.clock` — the flight's own clock (:func:`flight_clock`): the rate the ``imu`` was recorded at;
* :attr:`~FlightAnalysis.params` — the profile with ``loop.rate_hz`` set to that rate: every block of the replay is
  discretized at the rate of the samples it steps through, not at the profile's (which stays the simulator's);
* :attr:`~FlightAnalysis.applied` — the applied wrench on the IMU stamps (:func:`replay.estimate.applied_wrench`);
* :attr:`~FlightAnalysis.replay` — the DOBs (Fig. 3, Eq. 7), the Eq. (8) human wrench and the admittance reference
  (Eq. 5-6) replayed over the flight, once (:class:`replay.estimate.EstimateResult`);
* :attr:`~FlightAnalysis.velocity` — the logged ``velocity``, or, when the log has none, the velocity derived from
  the pose (:func:`derive_velocity`);
* :meth:`~FlightAnalysis.cached` — anything a later layer derives from these (the identification, the event
  timeline), once per flight.

The clock rule
--------------
The replay steps its filters once per IMU sample (one output row per sample), with coefficients discretized at the
flight's rate: the reciprocal of the **mean** IMU sample interval, gaps excluded. A gap is an interval longer than
:data:`GAP_FACTOR` × the median interval (a dropped burst, a paused logger): the filters step through it as one
sample (their states held over it) and a warning names the gaps. Timing jitter needs nothing more: a recursion
stepped per sample at the mean interval has, in time, the bandwidth it was designed for (the jitter averages out over
the filter's time constant; tested with ±20 % jitter). When the flight's rate is within :data:`SAME_RATE` of the
profile's ``loop.rate_hz`` the profile's is used unchanged (a 1 kHz log replays bit for bit as before); otherwise
a warning says which rate was used. A measured rate within :data:`SAME_RATE` of a whole number of Hz is taken as that
whole number: the mean interval of jittered stamps is off by up to the jitter of the two end stamps over the N
intervals (a 200 Hz controller's 8 s log with 10 % jitter measures 200.0027 Hz), while controllers run at whole
rates; the replay then reproduces the on-board estimate, not a filter 1e-5 off in bandwidth.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar, overload

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog, Stream
from replay.clock import GAP_FACTOR as GAP_FACTOR  # the clock rule's constants, importable from here as before
from replay.clock import SAME_RATE as SAME_RATE
from replay.clock import FlightClock, at_rate, flight_clock
from replay.errors import MissingStreamError
from replay.params import Params

if TYPE_CHECKING:
    from replay.onboard import EstimateResult

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
T = TypeVar("T")

USED_STREAMS = ("imu", "wrench_cmd", "actuators", "pose", "velocity", "human_wrench_truth", "mass_truth")
"""The streams the analyses read: cleaned once (:func:`clean`)."""
VELOCITY_WINDOW_S = 0.15
"""s, the width of the local parabola fitted to the pose to derive a velocity (at least 5 pose samples): its
derivative passes ~4 Hz (−3 dB), above the estimators' 15 rad/s (2.4 Hz), and averages 30 samples of a 200 Hz
camera (measured on ``exp3-cargo`` without its velocity stream, momentum observer fx / fy RMSE against the truth:
0.06 s 1.95 / 1.76 N, 0.15 s 1.16 / 0.82 N, 0.25 s 1.10 / 0.70 N; with the logged velocity 1.23 / 0.88 N)."""


# -- cleaning once -----------------------------------------------------------------------------------------------------


def time_base_problem(s: Stream, min_seconds: float = 0.0) -> str | None:
    """What is wrong with the stamps of ``s`` for an analysis (a phrase after the stream's name), or ``None``:
    no samples, one sample, every stamp equal, stamps running backwards (more steps down than up), or less than
    ``min_seconds`` of increasing stamps."""
    t = np.asarray(s.t_ns, dtype=np.int64)
    n = len(t)
    if n == 0:
        return "has no samples"
    if n == 1:
        return "has one sample"
    if not bool(np.any(t != t[0])):
        return f"has {n} samples, all with the same stamp"
    down, up = int(np.sum(t[1:] < t[:-1])), int(np.sum(t[1:] > t[:-1]))  # comparisons: no int64 overflow
    if down > up:
        return f"stamps run backwards ({down} of {n - 1} steps go back in time: a log in reversed order?)"
    keep = np.concatenate([[True], t[1:] > np.maximum.accumulate(t)[:-1]])
    kept = t[keep]
    span = (float(kept[-1]) - float(kept[0])) * 1e-9
    if span < min_seconds:
        dropped = n - len(kept)
        after = f" after dropping {dropped} stamp(s) not later than an earlier one" if dropped else ""
        return f"spans only {span:.3g} s{after}"
    return None


def drop_degenerate(log: FlightLog, names: tuple[str, ...]) -> tuple[FlightLog, list[str]]:
    """``log`` without those of the streams ``names`` whose stamps are all the same or run backwards (a derivative
    or a rate of them would divide by zero), and a warning for each stream left out (the log itself when none is)."""
    bad: dict[str, str] = {}
    for name in names:
        if name in log and len(log[name]) > 1:
            problem = time_base_problem(log[name], 0.0)
            if problem is not None:
                bad[name] = problem
    if not bad:
        return log, []
    kept = FlightLog([s for n, s in log.items() if n not in bad], log.metadata)
    return kept, [f"{n} {p}: not used" for n, p in bad.items()]


def clean(log: FlightLog) -> tuple[FlightLog, list[str]]:
    """The one cleaning of a flight's :data:`USED_STREAMS` (a new log; the loaded one is not changed): degenerate
    streams other than ``imu`` left out (``imu``'s own time base is the gate's to refuse), stamps not later than an
    earlier one dropped, NaN/inf held; the warnings say what was done."""
    from replay.sanitize import clean_log

    log, dropped = drop_degenerate(log, tuple(s for s in USED_STREAMS if s != "imu"))
    log, cleaned = clean_log(log, USED_STREAMS, monotonic=USED_STREAMS)
    return log, [*dropped, *cleaned]


# -- velocity from the pose --------------------------------------------------------------------------------------------


def derive_velocity(t_ns: IntArray, position: FloatArray, window_s: float = VELOCITY_WINDOW_S) -> FloatArray:
    """The velocity (M, 3) m/s, world NED, at each pose stamp ``t_ns`` (M,) int64 ns (increasing) of ``position``
    (M, 3) m, world NED: the derivative at ``t_i`` of the least-squares parabola through the pose samples within
    ±``window_s``/2 of it (at least 2.5 median intervals: 5 samples), on the samples' own stamps. A local
    second-order Savitzky-Golay derivative: zero phase (no lag), exact for a constant acceleration, and unbiased
    under timing jitter (the fit is centred on each sample's own stamp, not on the window's)."""
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(position, dtype=np.float64)
    m = len(t)
    if m < 3:
        return np.zeros((m, 3))
    ts = (t - t[0]).astype(np.float64) * 1e-9
    half = max(window_s / 2.0, 2.5 * float(np.median(np.diff(ts))))
    reach = int(np.max(np.searchsorted(ts, ts + half, side="right") - np.arange(m)))  # samples a window spans
    S = np.zeros((m, 5))  # Σ τ^k, k = 0..4, τ = t_j - t_i over the window of i
    B = np.zeros((m, 3, 3))  # Σ τ^k x_j, k = 0..2
    for j in range(-reach, reach + 1):
        lo, hi = max(0, -j), min(m, m - j)  # i in [lo, hi): i + j in range
        i = np.arange(lo, hi)
        tau = ts[i + j] - ts[i]
        inside = np.abs(tau) <= half * (1 + 1e-9)
        i, tau = i[inside], tau[inside]
        powers = tau[:, None] ** np.arange(5)
        S[i] += powers
        B[i] += powers[:, :3, None] * x[i + j][:, None, :]
    G = S[:, [[0, 1, 2], [1, 2, 3], [2, 3, 4]]]  # normal equations of x ≈ a + b τ + c τ² about t_i
    ok = np.abs(np.linalg.det(G)) > 1e-12 * np.prod(np.diagonal(G, axis1=1, axis2=2), axis=1)  # 3+ distinct stamps
    coef = np.zeros((m, 3, 3))
    coef[ok] = np.linalg.solve(G[ok], B[ok])
    return np.asarray(coef[:, 1, :], dtype=np.float64)  # b = dx/dt at t_i


@dataclass(frozen=True)
class Velocity:
    """``t_ns`` (M,) int64 ns and ``v`` (M, 3) m/s world NED on the velocity's own stamps; ``rate_hz`` their median
    rate; ``source``: ``"velocity"`` (logged) or ``"derived from pose …"``."""

    t_ns: IntArray
    v: FloatArray
    rate_hz: float
    source: str


class OnceCache:
    """Results computed once per key, thread-safe: two threads asking for one key at once compute it once (a lock per
    key, re-entrant: a result may need another of the same thread; acyclic needs cannot deadlock)."""

    def __init__(self) -> None:
        self.values: dict[Any, Any] = {}
        self._locks: dict[Any, threading.RLock] = {}
        self._guard = threading.Lock()

    def get(self, key: Any, compute: Callable[[], T]) -> T:
        if key not in self.values:
            with self.lock(key):
                if key not in self.values:
                    self.values[key] = compute()
        out: T = self.values[key]
        return out

    def forget(self, which: Callable[[Any], bool]) -> None:
        """Drop the results whose key ``which(key)`` is true (recomputed if asked again)."""
        for key in [k for k in list(self.values) if which(k)]:
            self.values.pop(key, None)

    def lock(self, key: Any) -> threading.RLock:
        with self._guard:
            lk = self._locks.get(key)
            if lk is None:
                lk = self._locks[key] = threading.RLock()
            return lk


class once(Generic[T]):  # noqa: N801 - used as a decorator, like functools.cached_property
    """A property computed once per :class:`FlightAnalysis`, by one thread: ``functools.cached_property`` kept in the
    analysis's :class:`OnceCache` under its name (two threads asking at once compute it once; Python 3.12 dropped
    cached_property's lock)."""

    def __init__(self, fn: Callable[[Any], T]) -> None:
        self.fn, self.name = fn, fn.__name__
        self.__doc__ = fn.__doc__

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> once[T]: ...

    @overload
    def __get__(self, obj: FlightAnalysis, owner: type | None = None) -> T: ...

    def __get__(self, obj: FlightAnalysis | None, owner: type | None = None) -> T | once[T]:
        if obj is None:
            return self
        return obj._cache.get(self.name, lambda: self.fn(obj))


# -- the analysis of one flight ----------------------------------------------------------------------------------------


class FlightAnalysis:
    """One flight analysed once (see the module docstring). ``log``: the loaded flight (not changed); ``params``: the
    profile (its ``loop.rate_hz`` is the simulator's; the analysis runs at the flight's own, :attr:`params`).

    Thread-safe: what two threads ask for at once is computed once (a lock per property and per :meth:`cached` key;
    the review runs the estimator comparison beside the identification on one analysis)."""

    def __init__(self, log: FlightLog, params: Params) -> None:
        self.raw = log
        self.profile = params
        self.source = (log.metadata.source_file if log.metadata is not None else "") or "log"
        self._cache = OnceCache()  # the @once properties (by name) and the cached() results

    @classmethod
    def of(cls, log_or_flight: FlightLog | FlightAnalysis, params: Params | None = None) -> FlightAnalysis:
        """``log_or_flight`` itself when it is an analysis, else a new one of the log (``params`` required)."""
        if isinstance(log_or_flight, FlightAnalysis):
            return log_or_flight
        if params is None:
            raise TypeError("FlightAnalysis.of(log) needs the parameters")
        return cls(log_or_flight, params)

    # -- cleaning and clock -----------------------------------------------------------------------------------------
    @once
    def _cleaned(self) -> tuple[FlightLog, list[str]]:
        return clean(self.raw)

    @property
    def log(self) -> FlightLog:
        """The cleaned log (the loaded one when nothing needed cleaning)."""
        return self._cleaned[0]

    @once
    def imu(self) -> Stream:
        log = self.log
        if "imu" not in log or not log["imu"].has("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"):
            have = list(log["imu"].channels) if "imu" in log else "no imu stream"
            raise MissingStreamError(f"{self.source}: needs 'imu' with accel_* and gyro_* (has {have})")
        return log["imu"]

    @property
    def t_ns(self) -> IntArray:
        """(N,) int64 ns: the IMU stamps, the rows of every per-sample result."""
        return np.asarray(self.imu.t_ns)

    @once
    def f_imu(self) -> FloatArray:
        """(N, 3) m/s², body FRD: the IMU's specific force (read-only; a view of the stream when it can be)."""
        return _channels(self.imu, ("accel_x", "accel_y", "accel_z"))

    @once
    def gyro(self) -> FloatArray:
        """(N, 3) rad/s, body FRD (read-only; a view of the stream when it can be)."""
        return _channels(self.imu, ("gyro_x", "gyro_y", "gyro_z"))

    @once
    def clock(self) -> FlightClock:
        """The IMU's clock (the profile's rate for a log without an IMU: what needs one says so itself)."""
        log = self.log
        t = np.asarray(log["imu"].t_ns) if "imu" in log else np.zeros(0, dtype=np.int64)
        return flight_clock(t, self.profile.loop.rate_hz)

    @once
    def params(self) -> Params:
        """The profile at the flight's own rate (``loop.rate_hz`` = :attr:`clock`'s ``rate_hz``)."""
        return at_rate(self.profile, self.clock.rate_hz)

    @property
    def warnings(self) -> list[str]:
        """What the cleaning did and what the clock says (another rate than the profile's, gaps)."""
        return [*self._cleaned[1], *self.clock.warnings]

    # -- the applied wrench and the replay --------------------------------------------------------------------------
    @once
    def applied(self) -> tuple[FloatArray, str]:
        """(N, 6) N, N·m body FRD: the wrench that produced each IMU sample, and its stream."""
        from replay.onboard import applied_wrench

        w, src = applied_wrench(self.log, self.params, self.t_ns)
        w.flags.writeable = False
        return w, src

    @once
    def replay(self) -> EstimateResult:
        """The DOBs, the Eq. (8) wrench and the admittance reference over the flight, with their deviation from the
        log's own ``onboard_estimate`` / ``reference`` (:func:`replay.estimate.estimate`'s result)."""
        return _replay(self)

    # -- velocity -----------------------------------------------------------------------------------------------------
    @once
    def velocity(self) -> Velocity:
        """The logged ``velocity``, else the one derived from ``pose`` (:func:`derive_velocity`); raises
        :class:`~replay.errors.MissingStreamError` naming both when the log has neither."""
        log = self.log
        if "velocity" in log and log["velocity"].has("vx", "vy", "vz") and len(log["velocity"]) >= 2:
            v = log["velocity"]
            vt = np.asarray(v.t_ns)
            return Velocity(vt, v.columns("vx", "vy", "vz"), 1e9 / float(np.median(np.diff(vt))), "velocity")
        if "pose" in log and log["pose"].has("x", "y", "z") and len(log["pose"]) >= 3:
            p = log["pose"]
            pt = np.asarray(p.t_ns)
            rate = 1e9 / float(np.median(np.diff(pt)))
            return Velocity(pt, derive_velocity(pt, p.columns("x", "y", "z")), rate,
                            f"derived from pose (local line over {VELOCITY_WINDOW_S * 1e3:.0f} ms)")
        raise MissingStreamError(f"{self.source}: needs stream 'velocity' (vx, vy, vz) or a 'pose' (x, y, z) to "
                                 f"derive it from, for this estimator's model; the log has {list(log)}")

    # -- what later layers derive --------------------------------------------------------------------------------------
    def cached(self, key: Any, compute: Callable[[], T]) -> T:
        """``compute()`` once per ``key`` for this flight (the result is shared: callers must not change it)."""
        return self._cache.get(key, compute)

    def forget(self, *keys: Any) -> None:
        """Drop cached results (e.g. the replay's table once nothing needs it): ``keys`` of :meth:`cached`, or the
        names of the properties above (``"replay"``, ``"applied"`` …)."""
        for k in keys:
            self._cache.values.pop(k, None)

    def forget_where(self, which: Callable[[Any], bool]) -> None:
        """Drop the cached results whose key ``which(key)`` is true (e.g. every key of one kind)."""
        self._cache.forget(which)

    def replace_cached(self, key: Any, value: Any) -> None:
        """Put ``value`` in place of the result cached under ``key`` (e.g. a leaner one once a caller has taken what
        it needs of the rest); nothing when nothing is cached there."""
        if key in self._cache.values:
            self._cache.values[key] = value

    def peek(self, key: Any) -> Any:
        """The result cached under ``key`` (a :meth:`cached` key or a property's name), or ``None``: not computed."""
        return self._cache.values.get(key)


def _channels(s: Stream, names: tuple[str, ...]) -> FloatArray:
    """Channels ``names`` of ``s`` (N, k), read-only: a view of its data when adjacent (no copy), else a copy."""
    idx = [s.channels.index(c) for c in names]
    if idx == list(range(idx[0], idx[0] + len(idx))):
        out: FloatArray = np.asarray(s.data)[:, idx[0] : idx[0] + len(idx)].view()
    else:
        out = s.columns(*names)
    out.flags.writeable = False
    return out


def _replay(flight: FlightAnalysis) -> EstimateResult:
    """The replay of :attr:`FlightAnalysis.replay` (one function, so that a test can count how often it runs)."""
    from replay.onboard import replay_flight

    return replay_flight(flight)
