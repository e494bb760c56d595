"""The actuators' effective dynamics from a flight: command to wrench, per channel (issue 15, item 2).

The controller commands a wrench (``wrench_cmd`` through the allocation: :attr:`ident.mass.FlightSignals.applied`,
the wrench of the command that drove each IMU sample); the rotors' thrusts and the servos' angles follow it through
their own lags, so the wrench that acts (``F_p``, ``T_o`` of Eq. 1-2) is the command delayed and smoothed. Per
channel (``fx fy fz tx ty tz``, body FRD, the torques about the body origin) this module fits the effective
first-order lag with dead time::

    tau w'(t) + w(t) = u(t - d)          (u: the commanded wrench channel, w: the one that acts)

from what the flight logged, never from the profile (its rotor time constants are the simulated plant's, which
identification does not read):

* ``actuators`` — where the log has the measured thrusts and servo angles: ``w`` is their wrench through the forward
  allocation (:func:`ident.mass.actuator_wrench`), fitted over the whole flight (a person's push does not enter it);
* ``imu`` — otherwise, ``w`` is what the rigid body says acted: ``m f_imu`` for the forces (Eq. 1-2, each mass
  segment's identified mass) and ``J W' + W x J W + p_c x w_F`` for the torques about the body origin (Eq. 1-2,
  each segment's identified J and CoM, ``w_F`` the forces through their own fitted lags), fitted only on blocks
  without human contact: where the response less the lagged command, low-passed zero-phase, stays at its static
  level (:func:`_contact_free`, :mod:`ident.inertia`'s test on the block grid; the static level taken where the DOBs
  saw no contact, :func:`ident.mass.quiet_mask`), away from cargo events. The mask is judged first with the raw
  command, then with the command through the force channels' lags (a lag left in the residual reads every fast
  command change as contact: 14 % of ident-excitation's blocks pass the first mask, 17 % the second), and each
  channel is refitted once without the blocks its fit leaves unexplained by more than :data:`TRIM_SIGMA` robust
  standard deviations. A torque is fitted with its share of the other axes' acceleration (products of inertia) and,
  for roll and pitch, of the horizontal force across (the CoM's height, which :mod:`ident.inertia` may not resolve
  when the actuators are not logged: a horizontal force 7 cm below the origin is a roll or pitch torque with the
  servos' lag), each per segment.

The fit (:func:`fit_lag`) runs on block means at :data:`FIT_RATE_HZ` (``B`` IMU samples a block). The model is exact
for the sample-by-sample lag (:func:`block_model`: each block's samples weighted per ``tau``; holding the command at
its block mean instead read the 100-200 Hz jitter of the command as model error, excitation SNR 2.5 in a hover with
exact actuators, and biased a band-limited command's lag by -1.3 ms of 33), the dead time a cubic interpolation
between blocks (so ``d`` is not quantised to a block). A gain and an offset per mass segment (and the nuisance
regressors above) are projected out (variable projection); ``(tau, d)`` by Levenberg–Marquardt from the best of a
coarse grid of ``tau``, on a stretch of :data:`GRID_BLOCKS` fitted blocks first, then on all (at most
:data:`MAX_FIT_S` of them, whole :data:`TILE_S` tiles spread over the flight, each run from :data:`WARMUP_S` before
it). The gyro's derivative is the difference of block means, ``(W_(K+1) - W_K) / h``: a triangle of width 2h over
``W'``, matched on the model's side by a four-point stencil of its block means (equal to second order in ``f h``).
Uncertainty: the sandwich covariance with the scores summed over :data:`CHUNK_S` chunks (the residuals are
correlated in time; the analytic counterpart of a block bootstrap). It is the statistical error only: a wrench
channel's effective lag is its actuator's only to within the other actuator's share at the operating point (a
tilted rotor's thrust moves ``fx`` too), a few ms between flights and between the whole flight and its
contact-free part.

A channel is *identifiable* only when at least :data:`MIN_FIT_S` of samples were fitted, the command moved by at
least :data:`MIN_COMMAND_STD`, the lagged command moves :data:`MIN_SNR` times more than the residual, ``tau`` and
``d`` have standard errors within :data:`MAX_STD_S` (``tau``'s also within :data:`MAX_REL_STD` of itself) and ``tau``
is inside its bounds; otherwise its figures are ``None`` with the reason, never numbers.

Measured (``tests/ident/test_actuators.py``; the plant's lags 25 ms motor / 70 ms servo, not the profile's 40 / 50):
from the measured actuators fx / fy / fz / tx / ty / tz 70.2 / 68.6 / 26.0 / 24.9 / 25.7 / 69.8 ms, dead times <= 0.9
ms; from the IMU alone fx / fy / fz 69.4 / 69.1 / 25.9 ms, tx 24.1 ± 4.7, ty 26.4 ± 3.0 (+ 2.9) ms, tz not
identifiable (1.8 s of contact-free samples). On the sample flights (40 / 50 ms) the actuators route gives 48.5-50.5
ms on fx, fy, tz and 38.8-42.1 on fz, tx, ty (wind-gust's fz 35.8 ± 2.1: five seconds of a vertical command that
barely moves); the IMU route every force channel within 12 % (exp1-4dof's fz 35.4 ± 2.3, the others within 3 %), the
torques mostly not identifiable on 12 s flights, all six on 10-minute ones (ident-excitation repeated: 50.1 / 49.9 /
38.4 / 40.0 / 39.5 / 50.4 ms). Cost on a 10-minute 1 kHz flight, inside the identification: 0.08-0.15 s (actuators),
0.2-0.3 s (IMU), measured on a shared two-core machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

CHANNELS = ("fx", "fy", "fz", "tx", "ty", "tz")
"""The wrench channels, body FRD: force N (0-2), torque about the body origin N·m (3-5)."""
FIT_RATE_HZ = 100.0
"""Hz: the rate of the block means the lags are fitted on (10 ms blocks at 1 kHz: the lags' corners, 2-7 Hz for 25-70
ms, well inside the 50 Hz Nyquist band; ``d`` is interpolated within a block)."""
TAU_BOUNDS_S = (1e-4, 0.5)
"""s: the lag's range (an estimate at the upper bound is not identifiable)."""
DEAD_TIME_BOUNDS_S = (0.0, 0.1)
"""s: the dead time's range."""
TAU_GRID_S = (0.01, 0.03, 0.09, 0.27)
"""s: the coarse grid the Levenberg–Marquardt search starts from (its best, with d = 0)."""
GRID_BLOCKS = 1500
"""The coarse grid and the first Levenberg–Marquardt steps use the first this many fitted blocks (a stretch of the
flight: a starting point for the steps on all of them)."""
WARMUP_S = 1.0
"""s of commands before a stretch's first fitted block that the lag model runs over first (e^-14 of the initial
error left at tau = 70 ms)."""
TILE_S = 2.0
"""s: the tiles of the flight the fit keeps (those with fitted blocks) or drops whole."""
WINDOWS_WORTH = 0.7
"""The tiles are fitted as stretches of their own only when they (with their warm-up) are shorter than this fraction
of the flight."""
MAX_FIT_S = 60.0
"""s: at most this much of the flight's blocks are fitted (whole :data:`TILE_S` tiles, evenly spread over the
flight): a minute pins tau to ~0.1-1 ms on the sample flights' excitation, below the model's own error (the
effective lag of a wrench channel moves by a few ms with the operating point), and bound the cost on long flights."""
MAX_ITER = 12
STEP_TOL_S = 1e-5
"""s: the search stops when a step moves tau and d by less than this (0.01 ms) …"""
STEP_REL = 0.1
"""… or by less than this fraction of their standard errors (half of them on the coarse stretch) …"""
STEP_CHI2 = 0.01
"""… or lowers the sum of squares by less than this in chi-square units (``SSE / sigma^2``; one unit is a standard
error's move along the flattest direction)."""
MIN_FIT_S = 0.5
"""s: a channel fitted on less than this of samples is not identifiable."""
MIN_COMMAND_STD = 1e-3
"""N or N·m: a command that moves less than this (std over the fitted samples) is no excitation, whatever the fit
says (1 mN is a 50 N rotor's thrust at 16-bit resolution; an ideal hover's command moves by rounding only)."""
MIN_SNR = 2.0
"""The lagged command's variation (std, segment means removed, times the gain) over the residual's std."""
MAX_STD_S = 0.005
"""s: the largest standard error of tau and d of an identifiable channel."""
MAX_REL_STD = 0.2
"""tau's standard error may also reach this fraction of tau (a slow actuator, known to 20 %)."""
CHUNK_S = 0.1
"""s: the chunks the scores are summed over for the covariance (residuals correlated within, not across)."""
START_S = 0.25
"""s: the first and last of the flight are not fitted (the lag model starts from the first command held)."""
SEGMENT_GUARD_S = 0.3
"""s: samples this close to a mass segment's boundary (a cargo event) are not fitted (IMU route)."""
TRIM_SIGMA = 5.0
"""IMU route: samples whose residual exceeds this many robust standard deviations (1.4826 MAD) are dropped, with
:data:`TRIM_GUARD_S` around them, and the channel refitted once."""
TRIM_GUARD_S = 0.05
TRIM_MIN = 0.002
"""The refit without the outliers is done only when they are at least this fraction of the fitted blocks."""


@dataclass(frozen=True)
class ChannelLag:
    """One channel's fitted ``tau w' + w = u(t - d)``. ``tau_s``, ``dead_time_s`` and their standard errors (s) are
    ``None`` unless ``identifiable`` (``reason`` says why not); ``gain`` (1: the commanded wrench acts in full) and
    the diagnostics are kept either way (NaN when not computed): ``excitation_snr`` (the lagged command's variation
    over the residual's), ``fit_s`` (s of samples fitted), ``r2`` (the response's variance explained)."""

    identifiable: bool
    tau_s: float | None
    dead_time_s: float | None
    tau_std_s: float | None
    dead_time_std_s: float | None
    gain: float
    excitation_snr: float
    fit_s: float
    r2: float
    reason: str | None = None

    def to_json(self, source: str) -> dict[str, Any]:
        return {"tau_s": self.tau_s, "dead_time_s": self.dead_time_s, "tau_std_s": self.tau_std_s,
                "dead_time_std_s": self.dead_time_std_s, "source": source, "identifiable": self.identifiable,
                "reason": self.reason, "gain": self.gain, "excitation_snr": self.excitation_snr,
                "fit_s": self.fit_s, "r2": self.r2}


@dataclass(frozen=True)
class ActuatorDynamics:
    """The command-to-wrench dynamics of a flight, per channel of :data:`CHANNELS` (see the module docstring).
    ``source``: ``"actuators"`` (measured thrusts and servo angles) or ``"imu"`` (the rigid body's response on
    contact-free samples); ``rate_hz``: the block rate fitted at; ``notes["response"]``: what the command was fitted
    against."""

    source: str
    channels: dict[str, ChannelLag]
    rate_hz: float
    notes: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The ``actuator_dynamics`` key of ``palletrone-ident --json`` (README)."""
        return {"source": self.source, "rate_hz": self.rate_hz, "response": self.notes.get("response"),
                "channels": {ch: lag.to_json(self.source) for ch, lag in self.channels.items()}}

    @property
    def identified(self) -> bool:
        """Any channel identifiable."""
        return any(c.identifiable for c in self.channels.values())

    def apply(self, command: FloatArray, dt: float) -> FloatArray:
        """The wrench ``command`` (N, 6) N, N·m body FRD about the body origin, sampled every ``dt`` s (row k: the
        command held over the interval ending at sample k), through each identifiable channel's lag and dead time
        (:func:`lag_response`); a channel that is not identifiable is returned as commanded. A new array."""
        out = np.array(command, dtype=float)
        for k, ch in enumerate(CHANNELS):
            lag = self.channels[ch]
            if lag.identifiable and lag.tau_s is not None and lag.dead_time_s is not None:
                out[:, k] = lag_response(out[:, k], lag.tau_s, lag.dead_time_s, dt)
        return out


def lag_response(u: FloatArray, tau: float, dead_time: float, dt: float) -> FloatArray:
    """``u`` (N,) sampled every ``dt`` s (sample k held over the interval ending at it) through ``tau w' + w =
    u(t - d)``: the exact discrete lag ``w_k = a w_(k-1) + (1 - a) u_k``, ``a = exp(-dt / tau)``, from rest at
    ``u_0``, then delayed by ``dead_time`` s (:func:`_cubic` interpolation between samples; ``u_0`` before the
    first): what :func:`block_model` fits, sample by sample. Same unit and frame as ``u``."""
    from scipy.signal import lfilter

    u = np.asarray(u, dtype=float)
    if len(u) == 0:
        return u.copy()
    a = math.exp(-dt / max(tau, 1e-12))
    w = lfilter([1.0 - a], [1.0, -a], u, zi=[a * u[0]])[0]
    return _delayed(w, dead_time / dt)


def _delayed(x: FloatArray, delay: float) -> FloatArray:
    """``x`` (N,) delayed by ``delay`` samples (>= 0, fractional: :func:`_cubic` interpolation), the first value
    before the start and the last after the end."""
    n = math.floor(delay)
    w, _ = _cubic(delay - n)
    N = len(x)
    p = np.concatenate([np.full(n + 2, x[0] if N else 0.0), x, np.full(1, x[-1] if N else 0.0)])
    # tap j is x[k - n + 1 - j]: p[k + 2 - j + 1] … with n + 2 leading copies of x_0
    out: FloatArray = sum((wj * p[3 - j : 3 - j + N] for j, wj in enumerate(w)), np.zeros(N))
    return out


def _cubic(f: float) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """Catmull-Rom weights of ``x(k - n - f)`` on ``x_(k-n+1), x_(k-n), x_(k-n-1), x_(k-n-2)`` for ``f`` in [0, 1),
    and their derivatives with respect to ``f``: a delay interpolated with a continuous derivative (linear
    interpolation's kinks at whole samples would stall the search for d)."""
    f2, f3 = f * f, f * f * f
    w = (0.5 * (-f + 2 * f2 - f3), 0.5 * (2 - 5 * f2 + 3 * f3), 0.5 * (f + 4 * f2 - 3 * f3), 0.5 * (f3 - f2))
    dw = (0.5 * (-1 + 4 * f - 3 * f2), 0.5 * (-10 * f + 9 * f2), 0.5 * (1 + 8 * f - 9 * f2), 0.5 * (3 * f2 - 2 * f))
    return w, dw


# -- the fit -------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LagData:
    """One channel on the block grid: ``y`` (M,) the response's block means, ``u`` (M, B) the command's samples in
    each block (same unit, N or N·m body FRD; ``B`` samples of ``dt`` s a block, each held over the interval ending
    at it), ``idx`` the blocks fitted (sorted), ``group`` (len(idx),) each fitted block's mass segment (a gain and an
    offset each); ``nuisance`` (len(idx), p) or ``None``: more regressors the response may hold, fitted with it (the
    CoM's and the products of inertia's share of a torque); ``post``: the response is the four-point
    :func:`_stencil` of the block means (a torque from the gyro's difference of block means); ``row``: 0 for one
    stretch of the flight, else the blocks are stretches of ``row`` each, the lag run over each from rest
    (:func:`_windows`)."""

    y: FloatArray
    u: FloatArray
    idx: IntArray
    group: IntArray
    dt: float
    nuisance: FloatArray | None = None
    post: bool = False
    row: int = 0

    @property
    def B(self) -> int:
        return int(self.u.shape[1])

    @property
    def h(self) -> float:
        return self.B * self.dt


def block_model(u: FloatArray, tau: float, dt: float, *, derivative: bool = False,
                row: int = 0) -> tuple[FloatArray, FloatArray | None]:
    """The lag's block means for a command ``u`` (M, B): each block's ``B`` samples of ``dt`` s. Exact for
    ``w_k = a w_(k-1) + (1 - a) u_k`` sample by sample (what :func:`lag_response` applies), from rest at the first
    block's mean command (at the start of each stretch of ``row`` blocks when ``row``): a block starting at
    ``w0`` ends at ``a^B w0 + sum_j q_j u_j`` and averages ``c w0 + sum_j v_j u_j``, the weights per ``tau`` (one
    matrix product for the whole flight, the recursion over blocks by ``lfilter``). With ``derivative`` also the
    derivative of the means with respect to ``tau`` (per s). (M,), same unit as ``u``."""
    from scipy.signal import lfilter

    B = u.shape[1]
    a1 = math.exp(-dt / tau)
    a = a1**B
    j = np.arange(1, B + 1)
    pw = a1 ** (B - j)  # a1^(B - j): sample j's weight at the block's end
    W = np.empty((B, 4))
    W[:, 0] = (1.0 - a1) * pw  # q_j
    W[:, 1] = (1.0 - a1 * pw) / B  # v_j = (1 - a1^(B - j + 1)) / B
    c = a1 * (1.0 - a) / (B * (1.0 - a1)) if a1 < 1.0 else 1.0  # mean of a1^j, j = 1 … B
    cols = 4 if derivative else 2
    da1 = a1 * dt / tau**2
    if derivative:
        dpw = (B - j) * a1 ** np.maximum(B - j - 1, 0) * da1
        W[:, 2] = -pw * da1 + (1.0 - a1) * dpw  # d q_j / d tau
        W[:, 3] = -(pw * da1 + a1 * dpw) / B  # d v_j / d tau
    nrow = row if row else len(u)
    P = (W[:, :cols].T @ u.T).reshape(cols, -1, nrow)  # (cols, rows, row); (4, B) x (B, M) beats (M, B) x (B, 4)
    start = (u[::nrow] @ np.full(B, 1.0 / B))[:, None]  # (rows, 1): each stretch from rest at its first block's mean
    end = lfilter([1.0], [1.0, -a], P[0], axis=1, zi=a * start)[0]  # w at each block's end
    prev = np.empty_like(end)  # w at each block's start
    prev[:, :1] = start
    prev[:, 1:] = end[:, :-1]
    z: FloatArray = (c * prev + P[1]).ravel()
    if not derivative:
        return z, None
    da = B * a1 ** (B - 1) * da1
    dc = (((1.0 - (B + 1) * a) * (1.0 - a1) + (a1 - a * a1)) / (B * (1.0 - a1) ** 2)) * da1 if a1 < 1.0 else 0.0
    dend = lfilter([1.0], [1.0, -a], da * prev + P[2], axis=1)  # d end_K = a d end_(K-1) + da w0 + dq . u
    dprev = np.zeros_like(dend)
    dprev[:, 1:] = dend[:, :-1]
    dz: FloatArray = (dc * prev + c * dprev + P[3]).ravel()
    return z, dz


def _stencil(x: FloatArray, row: int = 0) -> FloatArray:
    """The four-point stencil ``(-x_(K-1) + 13 x_K + 13 x_(K+1) - x_(K+2)) / 24`` of (M,) block means (edges held;
    within each stretch of ``row`` blocks when ``row``): a triangle of width 2h centred at K + 1/2 to second order
    (what the gyro's difference of block means sees)."""
    X = x.reshape(-1, row) if row else x.reshape(1, -1)
    p = np.concatenate([X[:, :1], X, X[:, -1:], X[:, -1:]], axis=1)
    out: FloatArray = ((-p[:, :-3] + 13.0 * p[:, 1:-2] + 13.0 * p[:, 2:-1] - p[:, 3:]) / 24.0).ravel()
    return out


@dataclass
class _Eval:
    sse: float
    r: FloatArray  # (m,) the residual on the fitted blocks
    J: FloatArray  # (m, 2) d r / d (tau, d), the linear parameters projected out
    gain: FloatArray  # (G,) the gain per group
    zt: FloatArray  # (m,) the fitted model's part the gains carry (nuisance projected out)


class _Problem:
    """Variable projection for one channel: ``y = g_group z(tau, d) + c_group + N b + e``; the gains ``g``, offsets
    ``c`` and nuisance coefficients ``b`` in closed form for each ``(tau, d)``, Kaufman's Jacobian for those."""

    def __init__(self, data: LagData) -> None:
        self.d = data
        m = len(data.idx)
        self.ng = int(data.group.max()) + 1 if m else 1
        onehot = np.zeros((m, self.ng))
        onehot[np.arange(m), data.group] = 1.0
        self.onehot = onehot[:, np.flatnonzero(onehot.any(axis=0))] if m else onehot
        N = self.onehot if data.nuisance is None else np.column_stack([self.onehot, data.nuisance])
        q, rr = np.linalg.qr(N)
        keep = np.abs(np.diag(rr)) > 1e-10 * max(1.0, float(np.max(np.abs(np.diag(rr)))) if len(rr) else 1.0)
        self.Q = q[:, keep]  # an orthonormal basis of the offsets and nuisance regressors
        self._tap_cache: dict[int, IntArray] = {}
        self.yt = self._project(data.y[data.idx])
        self.syy = float(self.yt @ self.yt)

    def _taps(self, n: int) -> IntArray:
        """(m, 4) indices of the delay's four taps at a whole shift of ``n`` blocks (the ends held), cached."""
        if n not in self._tap_cache:
            lim = len(self.d.y) - 1
            self._tap_cache[n] = np.clip(self.d.idx[:, None] - (n - 1 + np.arange(4)), 0, lim)
        return self._tap_cache[n]

    def _project(self, x: FloatArray) -> FloatArray:
        """``x`` (m,) or (m, k) off the span of the offsets and nuisance regressors."""
        out: FloatArray = x - self.Q @ (self.Q.T @ x)
        return out

    def evaluate(self, tau: float, dead: float, jacobian: bool = True) -> _Eval:
        """The projected residual at ``(tau, dead)`` (s) and, with ``jacobian``, its Jacobian."""
        d = self.d
        z, dz = block_model(d.u, tau, d.dt, derivative=jacobian, row=d.row)
        if d.post:
            z = _stencil(z, d.row)
            dz = _stencil(dz, d.row) if dz is not None else None
        delta = dead / d.h
        n = math.floor(delta)
        w, dw = _cubic(delta - n)
        taps = self._taps(n)
        zt4 = z[taps]  # (m, 4): z at K - n + 1 … K - n - 2
        zf = zt4 @ np.array(w)
        Z = self._project(self.onehot * zf[:, None])  # (m, G): the model, one column per group
        m = len(zf)
        G = Z.T @ Z
        reg = 1e-12 * float(np.trace(G)) * np.eye(len(G))
        try:
            g: FloatArray = np.asarray(np.linalg.solve(G + reg, Z.T @ self.yt), dtype=float)
        except np.linalg.LinAlgError:
            g = np.zeros(Z.shape[1])
        zt = Z @ g
        r = self.yt - zt
        if not np.any(g) or not np.all(np.isfinite(g)):
            return _Eval(math.inf, self.yt, np.zeros((m, 2)), g, zt)
        J = np.zeros((m, 2))
        if jacobian and dz is not None:
            gs = self.onehot @ g if len(g) > 1 else np.full(m, g[0])  # each block's gain
            dtau = dz[taps] @ np.array(w)
            ddead = zt4 @ np.array(dw) / d.h
            D = self._project(np.column_stack([gs * dtau, gs * ddead]))
            coef = np.linalg.solve(G + reg, Z.T @ D)
            J = -(D - Z @ coef)  # Kaufman's variable projection: off the span of the fitted columns
        return _Eval(float(r @ r), r, J, g, zt)


@dataclass(frozen=True)
class _Fit:
    """A channel's fit: the judged result and the estimate it came from (kept when not identifiable: the start of a
    refit, and the IMU route's contact mask, use it; never reported)."""

    lag: ChannelLag
    theta: FloatArray | None  # (2,) s: tau, d
    data: LagData | None = None  # the blocks fitted (on stretches of their own when windowed)
    residual: FloatArray | None = None  # (len(data.idx),) at theta


def fit_lag(data: LagData, start: FloatArray | None = None) -> ChannelLag:
    """Fit one channel's ``tau`` and ``d`` (see the module docstring) and judge whether they are identifiable;
    from ``start`` ((2,) s: tau, d) when given, else from the best of :data:`TAU_GRID_S`."""
    return _fit(data, start).lag


def _fit(data: LagData, start: FloatArray | None = None, quick: bool = False) -> _Fit:
    """:func:`fit_lag`, keeping the estimate; ``quick``: on the coarse stretch only (an estimate for the IMU route's
    next contact mask)."""
    fit_s = len(data.idx) * data.h
    nan = float("nan")

    cur: _Eval | None = None

    def refuse(reason: str, gain: float = nan, snr: float = nan, r2: float = nan,
               theta: FloatArray | None = None) -> _Fit:
        return _Fit(ChannelLag(False, None, None, None, None, gain, snr, fit_s, r2, reason), theta, data,
                    None if cur is None else cur.r)

    if fit_s < MIN_FIT_S or len(data.idx) < 8:
        return refuse(f"fitted on {fit_s:.2f} s (needs >= {MIN_FIT_S:g} s)")
    if not data.row:
        data = _windows(data)
        fit_s = len(data.idx) * data.h
    moved = _moved(data)
    if not moved >= MIN_COMMAND_STD:
        return refuse(f"no excitation: the command moved by {moved:.2g} (std; needs >= {MIN_COMMAND_STD:g} N or N·m)")
    if start is not None and not np.all(np.isfinite(start)):
        start = None
    # coarse to fine: the grid and the first steps on a stretch of about GRID_BLOCKS fitted blocks, then the whole
    # (a warm start is near: the steps on all blocks only)
    coarse = _prefix(data, GRID_BLOCKS) if start is None or quick else None
    if quick and coarse is not None:
        data = coarse
        fit_s = len(data.idx) * data.h
    prob = _Problem(data)
    if prob.syy <= 0.0 or not np.isfinite(prob.syy):
        return refuse("the response does not move")
    pc = _Problem(coarse) if coarse is not None and coarse is not data else prob
    if start is not None:
        theta = np.clip(np.asarray(start, dtype=float), *_BOUNDS)
    else:
        best = min(TAU_GRID_S, key=lambda t: pc.evaluate(t, 0.0, jacobian=False).sse)
        theta = np.array([best, 0.0])
    if pc is not prob:
        theta, _ = _levenberg_marquardt(pc, theta, 0.5)
    theta, cur = _levenberg_marquardt(prob, theta)
    tau, dead = float(theta[0]), float(theta[1])
    # the gain: the groups' weighted by their fitted blocks (one number for the report)
    w = prob.onehot.sum(axis=0)
    gain = float(np.sum(cur.gain * w) / np.sum(w)) if len(cur.gain) == len(w) and np.sum(w) else nan
    r2 = 1.0 - cur.sse / prob.syy if prob.syy > 0 else nan
    resid_std = math.sqrt(cur.sse / max(1, len(cur.r) - 2 - prob.Q.shape[1] - len(cur.gain)))
    snr = float(np.std(cur.zt)) / resid_std if resid_std > 0 else math.inf
    tau_std, dead_std = _sandwich(cur, data)
    if not np.isfinite(cur.sse) or not np.any(cur.gain):
        return refuse("the command does not move")
    if snr < MIN_SNR:
        return refuse(f"excitation SNR {snr:.1f} (needs >= {MIN_SNR:g})", gain, snr, r2, theta)
    if tau >= TAU_BOUNDS_S[1]:
        return refuse(f"tau at its bound {TAU_BOUNDS_S[1]:g} s", gain, snr, r2, theta)
    if not (np.isfinite(tau_std) and np.isfinite(dead_std)) or tau_std > max(MAX_STD_S, MAX_REL_STD * tau) \
            or dead_std > MAX_STD_S:
        return refuse(f"standard errors {tau_std * 1e3:.1f} / {dead_std * 1e3:.1f} ms on tau / d (needs <= "
                      f"{MAX_STD_S * 1e3:g} ms, tau's or {MAX_REL_STD:.0%} of it)", gain, snr, r2, theta)
    return _Fit(ChannelLag(True, tau, dead, tau_std, dead_std, gain, snr, fit_s, r2), theta, data, cur.r)


_BOUNDS = (np.array([TAU_BOUNDS_S[0], DEAD_TIME_BOUNDS_S[0]]), np.array([TAU_BOUNDS_S[1], DEAD_TIME_BOUNDS_S[1]]))


def _moved(data: LagData) -> float:
    """The std of the command over the fitted blocks, each group's mean removed (N or N·m)."""
    u = data.u[data.idx] @ np.full(data.B, 1.0 / data.B)
    count = np.bincount(data.group)
    means = np.bincount(data.group, weights=u) / np.maximum(count, 1)
    return float(np.std(u - means[data.group]))


def _levenberg_marquardt(prob: _Problem, theta: FloatArray, rel: float = STEP_REL) -> tuple[FloatArray, _Eval]:
    """Minimise the projected sum of squares over ``theta`` = (tau, d) s within their bounds (a parameter at a bound
    that the gradient pushes out of is held), until a step moves each parameter by less than :data:`STEP_TOL_S` or
    ``rel`` of its standard error, or lowers the sum by less than :data:`STEP_CHI2` in chi-square units (the ridge
    along ``tau + d`` is flat: refining below the noise is no estimate)."""
    lo, hi = _BOUNDS
    cur = prob.evaluate(*theta)
    lam = 1e-3
    for _ in range(MAX_ITER):
        if not np.isfinite(cur.sse):
            break
        H = cur.J.T @ cur.J
        grad = cur.J.T @ cur.r
        free = ~(((theta <= lo) & (grad > 0)) | ((theta >= hi) & (grad < 0)))
        if not free.any():
            break
        step = np.zeros(2)
        Hf = H[np.ix_(free, free)]
        try:
            step[free] = -np.linalg.solve(Hf + lam * np.diag(np.diag(Hf) + 1e-30), grad[free])
            se = np.zeros(2)
            se[free] = np.sqrt(np.abs(np.diag(np.linalg.inv(Hf))) * cur.sse / max(1, len(cur.r) - 2))
        except np.linalg.LinAlgError:
            break
        new = np.clip(theta + step, lo, hi)
        trial = prob.evaluate(*new)
        if trial.sse <= cur.sse:
            moved = np.abs(new - theta)
            gain = (cur.sse - trial.sse) * max(1, len(cur.r) - 2) / max(cur.sse, 1e-300)  # chi-square units
            theta, cur = new, trial
            lam = max(lam / 3.0, 1e-9)
            if np.all((moved < STEP_TOL_S) | (moved < rel * se)) or gain < STEP_CHI2:
                break
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    return theta, cur


def _prefix(data: LagData, n: int) -> LagData | None:
    """The first ``n`` fitted blocks of ``data`` (those of its first stretches when it has several) as a problem of
    their own, from :data:`WARMUP_S` before the first (``None`` when ``data`` has not twice as many)."""
    if len(data.idx) < 2 * n:
        return None
    if data.row:
        rows = int(data.idx[n - 1]) // data.row + 1
        k = int(np.searchsorted(data.idx, rows * data.row))
        lo, hi, shift = 0, rows * data.row, 0
    else:
        k = n
        lo = max(0, int(data.idx[0]) - round(WARMUP_S / data.h))
        hi, shift = int(data.idx[n - 1]) + 3, lo  # the stencil and the delay's taps reach two blocks on
    nuis = None if data.nuisance is None else data.nuisance[:k]
    return LagData(data.y[lo:hi], data.u[lo:hi], data.idx[:k] - shift, data.group[:k], data.dt, nuis, data.post,
                   data.row)


def _windows(data: LagData) -> LagData:
    """``data`` on stretches of its own: every :data:`TILE_S` tile of the block grid that has fitted blocks (every
    k-th of them when they hold more than :data:`MAX_FIT_S`), each from :data:`WARMUP_S` before it (the lag run from
    rest there: an error of ``exp(-WARMUP_S / tau)``, nothing at the lags found) to three blocks after it; ``data``
    itself when that would not be shorter (a flight fitted nearly everywhere, within the cap)."""
    tile = max(1, round(TILE_S / data.h))
    warm = round(WARMUP_S / data.h)
    tid = data.idx // tile
    tiles, inv = np.unique(tid, return_inverse=True)
    per = np.bincount(inv)
    k = 1
    while per[::k].sum() * data.h > MAX_FIT_S:
        k += 1
    kept = tiles[::k]
    L = tile + warm + 3
    if k == 1 and len(kept) * L >= WINDOWS_WORTH * len(data.y):
        return data
    start = kept * tile - warm
    rows = np.clip(start[:, None] + np.arange(L), 0, len(data.y) - 1)
    r = np.searchsorted(kept, tid)
    keep = np.flatnonzero((r < len(kept)) & (kept[np.minimum(r, len(kept) - 1)] == tid))
    pos = r[keep] * L + (data.idx[keep] - start[r[keep]])
    nuis = None if data.nuisance is None else data.nuisance[keep]
    return LagData(data.y[rows].ravel(), data.u[rows.ravel()], pos.astype(np.intp), data.group[keep], data.dt,
                   nuis, data.post, L)


def _sandwich(ev: _Eval, data: LagData) -> tuple[float, float]:
    """Standard errors (s) of tau and d: ``H^-1 (sum_c s_c s_c^T) H^-1`` with the scores ``J^T r`` summed over
    :data:`CHUNK_S` chunks ``c`` (a small-sample factor ``C / (C - 1)``)."""
    H = ev.J.T @ ev.J
    chunk = (data.idx * data.h / CHUNK_S).astype(np.intp)
    _, inv = np.unique(chunk, return_inverse=True)
    nc = int(inv.max()) + 1 if len(inv) else 0
    if nc < 3:
        return math.inf, math.inf
    S = np.column_stack([np.bincount(inv, weights=ev.J[:, k] * ev.r, minlength=nc) for k in range(2)])
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return math.inf, math.inf
    cov = Hi @ (S.T @ S) @ Hi * nc / (nc - 1)
    v = np.diag(cov)
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        return math.inf, math.inf
    return float(math.sqrt(v[0])), float(math.sqrt(v[1]))


# -- the flight ----------------------------------------------------------------------------------------------------


def flight_actuator_dynamics(flight: FlightAnalysis) -> ActuatorDynamics:
    """:func:`identify_actuator_dynamics` of the flight, once per flight (the report and the post-flight estimates
    share it)."""
    return flight.cached("ident.actuator_dynamics", lambda: identify_actuator_dynamics(flight))


def _block_means(x: FloatArray, B: int, M: int) -> FloatArray:
    """(M, k) means of ``x`` (N, k) over the blocks of samples ``K B + 1 … (K + 1) B`` (column by column: the
    arrays may be column-major)."""
    out = np.empty((M, x.shape[1]))
    w = np.full(B, 1.0 / B)
    for k in range(x.shape[1]):
        out[:, k] = x[1 : 1 + M * B, k].reshape(M, B) @ w  # a matrix-vector product: ~4x numpy's mean here
    return out


def identify_actuator_dynamics(flight: FlightAnalysis) -> ActuatorDynamics:
    """The flight's command-to-wrench lag and dead time per channel (see the module docstring). Reads only what a
    vehicle logs (the identified mass, CoM and inertia for the IMU route); never truth or the plant's parameters.
    Runs with one BLAS thread: its products are thin (a few thousand rows by a few columns), where more threads only
    spin (measured: twice the CPU time for the same wall time on two cores)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _identify(flight)


def _identify(flight: FlightAnalysis) -> ActuatorDynamics:
    from ident.mass import actuator_wrench, flight_signals

    s = flight_signals(flight)
    n = len(s.t_ns)
    B = max(1, round(1.0 / (FIT_RATE_HZ * s.dt)))
    M = max(0, (n - 1) // B - 1)  # the gyro's difference needs one block beyond the last
    rate = 1.0 / (B * s.dt)
    measured = actuator_wrench(flight.log, flight.params, s)
    source = "actuators" if measured is not None else "imu"
    why = ("flight too short" if M < 8 else None) if s.wrench_source == "wrench_cmd" else \
        f"no command logged (wrench_cmd): the applied wrench is the {s.wrench_source}' own"
    if why is not None:
        chans = {ch: ChannelLag(False, None, None, None, None, float("nan"), float("nan"), 0.0, float("nan"), why)
                 for ch in CHANNELS}
        return ActuatorDynamics(source, chans, rate)
    cmd = [_blocks(s.applied[:, k], B, M) for k in range(6)]  # (M, B) each: the command's samples per block
    t_blk = (np.arange(M) * B + 0.5 * (B + 1)) * s.dt  # s from the first IMU sample: each block's centre
    edge = (t_blk >= START_S) & (t_blk <= t_blk[-1] - START_S)
    if measured is not None:
        y = _block_means(measured, B, M)
        idx = np.flatnonzero(edge)
        group = np.zeros(len(idx), dtype=np.intp)
        chans = {ch: fit_lag(LagData(y[:, k], cmd[k], idx, group, s.dt)) for k, ch in enumerate(CHANNELS)}
        return ActuatorDynamics("actuators", chans, rate,
                                {"response": "measured thrusts and servo angles through the forward allocation"})
    return _imu_route(flight, cmd, edge, B, M)


def _blocks(x: FloatArray, B: int, M: int) -> FloatArray:
    """(M, B): the samples ``K B + 1 … (K + 1) B`` of ``x`` (N,) per block (a view when ``x`` is contiguous)."""
    out: FloatArray = np.ascontiguousarray(x[1 : 1 + M * B]).reshape(M, B)
    return out


MASK_ITERATIONS = 2
"""IMU route: the contact mask and the fit are iterated this often at most (stopping when the mask has settled): the
first mask, judged with the raw command, reads fast command changes as contact; the second, with the command through
the lags, no longer does."""
MASK_SETTLED = 1e-3
"""The iteration stops when fewer than this fraction of the blocks changed side."""
CONTACT_LOWPASS_HZ = 5.0
"""Hz: the zero-phase low-pass (order 2) of the residuals the contact mask judges (:mod:`ident.inertia`'s)."""
CONTACT_FORCE_N = 1.5
"""N: a force residual ``m f - w_F`` (low-passed, its segment median removed) above this on any axis is contact."""
CONTACT_TORQUE_NM = 0.3
"""N·m: a torque residual above this (+ :data:`CONTACT_TORQUE_REL` of ``J W'``) is contact."""
CONTACT_TORQUE_REL = 0.3
CONTACT_GUARD_S = 0.05
"""s: blocks this close to a contact are not contact-free either."""
MIN_REFERENCE_S = 0.2
"""s: of DOB-quiet blocks a segment needs for its static level to be taken from them."""


def _imu_route(flight: FlightAnalysis, cmd: list[FloatArray], edge: NDArray[np.bool_], B: int,
               M: int) -> ActuatorDynamics:
    """The IMU route: the rigid body's response on contact-free blocks (see the module docstring); ``cmd``: per
    channel the command's samples per block (M, B)."""
    from ident.inertia import inertia_matrix, segment_inertia
    from ident.mass import flight_mass, flight_signals, quiet_mask, segment_bounds

    s = flight_signals(flight)
    params = flight.params
    mass = flight_mass(flight)
    h = B * s.dt
    seg_id = np.zeros(M, dtype=np.intp)
    m_blk = np.empty(M)
    J_seg, com_seg = [], []
    guard = np.zeros(M, dtype=bool)
    t_blk = (np.arange(M) * B + 0.5 * (B + 1)) * s.dt
    for i, (seg, (a, b)) in enumerate(zip(mass.segments, segment_bounds(s.t_s, mass.segments), strict=True)):
        ka, kb = min(M, a // B), min(M, b // B)
        seg_id[ka:kb] = i
        m_blk[ka:kb] = seg.mass_kg if np.isfinite(seg.mass_kg) else params.nominal.mass
        inr = segment_inertia(flight.log, params, s, seg)
        J_seg.append(inertia_matrix(inr, params))
        # the CoM: x, y from the static torques (ident.mass), its height fitted with J where resolved (ident.inertia;
        # a horizontal force at a CoM 7 cm below the origin is a roll / pitch torque of the servos' lag)
        z_c = inr.com_z_m if inr.com_z_m is not None and np.isfinite(inr.com_z_m) else 0.0
        com_seg.append(np.array([*(c if np.isfinite(c) else 0.0 for c in seg.com_offset_m), z_c]))
        if i:
            guard |= np.abs(t_blk - s.t_s[a]) < SEGMENT_GUARD_S
    usable = edge & ~guard
    # contact as the DOBs see it, with identify_mass's thresholds (1.5 N, 0.5 N·m): its cached mask is shared
    quiet = quiet_mask(s, params.nominal.handle_arm, 1.5, 0.5)
    q_blk: NDArray[np.bool_] = np.asarray(quiet[1 : 1 + M * B].reshape(M, B).all(axis=1), dtype=bool)
    y_f = m_blk[:, None] * _block_means(s.f_imu, B, M)  # m f = F_p + H (Eq. 1-2): H = 0 without contact
    w_blk = _block_means(s.gyro, B, M + 1)  # one block more: the difference's far end
    alpha = np.diff(w_blk, axis=0) / h  # (M, 3) rad/s²: a triangle of width 2h centred between blocks K and K + 1
    w_mid = 0.5 * (w_blk[:-1] + w_blk[1:])
    inertial = np.empty((M, 3))  # J W' + W x J W (Eq. 1) about the CoM
    J_alpha = np.empty((M, 3))
    for i, J in enumerate(J_seg):
        r = seg_id == i
        J_alpha[r] = alpha[r] @ J.T
        inertial[r] = J_alpha[r] + np.cross(w_mid[r], w_mid[r] @ J.T)
    com_blk = np.array(com_seg)[seg_id]  # (M, 3) m body FRD
    u = np.column_stack([c @ np.full(B, 1.0 / B) for c in cmd])  # (M, 6): the command's block means
    lagged = np.array(u)  # (M, 6): the command through the lags found so far (the raw command to start with)
    fits: dict[str, _Fit] = {}

    def torque_response() -> tuple[FloatArray, FloatArray]:
        """The torques about the body origin, ``J W' + W x J W + p_c x F_p = T_o`` (Eq. 1-2: the CoM's torque moved
        back), (M, 3) N·m, with the forces through their lags found so far, on alpha's triangle (M, 3) N."""
        arm_f = np.column_stack([_stencil(lagged[:, j]) for j in range(3)])
        return inertial + np.cross(com_blk, arm_f), arm_f

    def fit_all(fit: NDArray[np.bool_], trim: bool, channels: tuple[str, ...] = CHANNELS, quick: bool = False) -> None:
        y_t = arm_f = np.empty((M, 3))
        for k, ch in enumerate(CHANNELS):
            if ch not in channels:
                continue
            post = k >= 3
            if k == 3:  # the forces are fitted: the torques with their lags
                y_t, arm_f = torque_response()
            y = y_f[:, k] if not post else y_t[:, k - 3]
            # fitted with a torque, per segment: its share of the other axes' acceleration (the products of inertia)
            # and, for roll and pitch, of the horizontal force across (the CoM's height, which the inertia fit may not
            # resolve: a horizontal force 7 cm below the origin is a roll or pitch torque with the servos' lag; the
            # CoM's x and y come from the static torques, ident.mass)
            other = [j for j in range(3) if j != k - 3]
            across = {3: [1], 4: [0]}.get(k, [])
            extra = np.column_stack([alpha[:, other], arm_f[:, across]]) if post else None
            prev = fits.get(ch)
            fits[ch] = _fit_trimmed(y, cmd[k], fit, seg_id, s.dt, post=post, trim=trim,
                                    start=None if prev is None else prev.theta, extra=extra, quick=quick)
            c = fits[ch].lag
            if c.identifiable and c.tau_s is not None and c.dead_time_s is not None:
                z, _ = block_model(cmd[k], c.tau_s, s.dt)
                lagged[:, k] = _delayed(z, c.dead_time_s / h)
            else:  # not identifiable: the raw command, here as in the post-flight estimates
                lagged[:, k] = u[:, k]

    J_alpha_lp = _lowpass(J_alpha, h) if M >= 16 else J_alpha
    fit = usable
    trimmed = False
    for it in range(MASK_ITERATIONS):
        y_t, _ = torque_response()
        lag_t = np.column_stack([_stencil(lagged[:, 3 + j]) for j in range(3)])
        mask = _contact_free(y_f - lagged[:, :3], y_t - lag_t, J_alpha_lp, seg_id, q_blk, h)
        new_fit = usable & mask
        if it and np.count_nonzero(new_fit != fit) < MASK_SETTLED * M:
            break
        fit = new_fit
        trimmed = it == MASK_ITERATIONS - 1  # the outliers are trimmed on the last mask only
        # the first mask's fit is for the next mask: the forces on the coarse stretch (their lags move it most; a
        # torque fitted on it would be refitted from scratch anyway)
        fit_all(fit, trimmed, CHANNELS if it else CHANNELS[:3], quick=not it)
    if not trimmed or len(fits) < len(CHANNELS):
        fit_all(fit, True)
    chans = {ch: f.lag for ch, f in fits.items()}
    return ActuatorDynamics("imu", chans, 1.0 / h,
                            {"response": "m f_imu and J W' + W x J W + p_c x F_p on contact-free samples "
                                         "(identified mass, CoM and inertia per segment)"})


def _lowpass(x: FloatArray, h: float) -> FloatArray:
    """``x`` (M, k) on the block grid (``h`` s) low-passed zero-phase at :data:`CONTACT_LOWPASS_HZ` (order 2)."""
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, min(CONTACT_LOWPASS_HZ, 0.4 / h), fs=1.0 / h, output="sos")
    out: FloatArray = sosfiltfilt(sos, x, axis=0)
    return out


def _contact_free(force: FloatArray, torque: FloatArray, J_alpha: FloatArray, seg_id: IntArray,
                  quiet: NDArray[np.bool_], h: float) -> NDArray[np.bool_]:
    """Blocks (M,) where nothing but the actuators acts: the force residual ``force`` (M, 3) N and the torque
    residual ``torque`` (M, 3) N·m (body FRD, the response less the lagged command), low-passed zero-phase at
    :data:`CONTACT_LOWPASS_HZ` (:func:`_lowpass`), stay within :data:`CONTACT_FORCE_N` / :data:`CONTACT_TORQUE_NM`
    (+ :data:`CONTACT_TORQUE_REL` of the inertial torque ``J_alpha`` (M, 3) N·m, low-passed alike) of their static
    level: their median over
    the segment's blocks the DOBs saw without contact (``quiet`` (M,), at least :data:`MIN_REFERENCE_S` of them;
    else over the segment: a person pushing most of the flight moves the median); dilated by
    :data:`CONTACT_GUARD_S`. The same test as :func:`ident.inertia.contact_free`, on the block grid and with the
    command through the lags (a lag left in the residual would read every fast command change as contact)."""
    M = len(seg_id)
    if M < 16:
        return np.zeros(M, dtype=bool)
    lp = np.column_stack([_lowpass(np.column_stack([force, torque]), h), J_alpha])
    busy = np.zeros(M, dtype=bool)
    for i in np.unique(seg_id):
        r = seg_id == i
        ref = r & quiet  # the static level: where the DOBs saw no contact, else the segment's median
        dev = np.abs(lp[r, :6] - np.median(lp[ref if ref.sum() * h >= MIN_REFERENCE_S else r, :6], axis=0))
        lim_t = CONTACT_TORQUE_NM + CONTACT_TORQUE_REL * np.abs(lp[r, 6:])
        busy[r] = (dev[:, :3] > CONTACT_FORCE_N).any(axis=1) | (dev[:, 3:] > lim_t).any(axis=1)
    g = max(0, round(CONTACT_GUARD_S / h))
    if g and busy.any():
        from scipy.ndimage import maximum_filter1d

        busy = np.asarray(maximum_filter1d(busy, 2 * g + 1), dtype=bool)
    out: NDArray[np.bool_] = ~busy
    return out


def _per_group(x: FloatArray | None, group: IntArray) -> FloatArray | None:
    """Regressors ``x`` (m, p) of the fitted blocks as one set per group (m, p G): each group's own coefficients."""
    if x is None:
        return None
    groups = np.unique(group)
    out = np.zeros((len(group), x.shape[1] * len(groups)))
    for j, gi in enumerate(groups):
        r = group == gi
        out[r, j * x.shape[1] : (j + 1) * x.shape[1]] = x[r]
    return out


def _fit_trimmed(y: FloatArray, u: FloatArray, fit: NDArray[np.bool_], seg_id: IntArray, dt: float, *,
                 post: bool = False, trim: bool = True, start: FloatArray | None = None,
                 extra: FloatArray | None = None, quick: bool = False) -> _Fit:
    """:func:`fit_lag` on the blocks ``fit``, then (``trim``) once more without the outliers of its residual (IMU
    route); from ``start`` ((2,) s: tau, d) when given. ``extra`` (M, p) or ``None``: nuisance regressors on the block
    grid, with their own coefficients per mass segment."""
    idx = np.flatnonzero(fit)
    data = LagData(y, u, idx, seg_id[idx], dt, _per_group(None if extra is None else extra[idx], seg_id[idx]), post)
    first = _fit(data, start, quick)
    if first.theta is None or not trim or first.data is None or first.residual is None:
        return first
    used, r = first.data, first.residual
    mad = float(np.median(np.abs(r - np.median(r))))
    out = np.abs(r) > TRIM_SIGMA * 1.4826 * mad
    if out.sum() < TRIM_MIN * len(r):  # a few stray blocks move no estimate: not worth a refit
        return first
    bad = np.zeros(len(used.y), dtype=bool)  # on the blocks of the stretches fitted
    bad[used.idx[out]] = True
    g = max(0, round(TRIM_GUARD_S / used.h))
    if g:
        from scipy.ndimage import maximum_filter1d

        bad = np.asarray(maximum_filter1d(bad, 2 * g + 1), dtype=bool)
    keep = np.flatnonzero(~bad[used.idx])
    nuis = None if used.nuisance is None else used.nuisance[keep]
    trimmed = LagData(used.y, used.u, used.idx[keep], used.group[keep], dt, nuis, used.post, used.row)
    return _fit(trimmed, first.theta)


# -- the measured actuators between their samples --------------------------------------------------------------------

FILL_RATIO = 1.5
"""The measured actuators are filled between their samples (:func:`measured_between_samples`) when their median
interval is at least this many IMU intervals."""


def measured_samples(flight: FlightAnalysis) -> tuple[NDArray[np.int64], FloatArray] | None:
    """The logged actuators' wrench at their own stamps: ``t_ns`` (M,) and (M, 6) N, N·m body FRD about the body
    origin (the thrusts and servo angles through the forward allocation, :func:`ident.mass.actuator_wrench`'s before
    its interpolation onto the IMU stamps); ``None`` without them."""
    log = flight.log
    if "actuators" not in log or not log["actuators"].has("thrust_1", "servo_1") or len(log["actuators"]) < 2:
        return None
    from replay.blocks.allocation import Allocator

    act = log["actuators"]
    w = Allocator.from_geometry(flight.params.vehicle.rotors).forward(
        act.columns(*(f"thrust_{i}" for i in range(1, 5))), act.columns(*(f"servo_{i}" for i in range(1, 5))))
    return np.asarray(act.t_ns, dtype=np.int64), np.asarray(w, dtype=float)


def measured_between_samples(flight: FlightAnalysis, measured: FloatArray) -> tuple[FloatArray, str | None]:
    """The measured actuators' wrench on the IMU stamps, filled between its samples by the identified dynamics when
    the actuators are logged slower than the IMU (:data:`FILL_RATIO`): ``measured`` (N, 6) N, N·m body FRD, their
    linear interpolation onto the IMU stamps (:func:`ident.mass.actuator_wrench`). Returns the wrench (N, 6) and
    what was done (``None``: ``measured`` as given).

    Per identifiable channel, ``M + interp(W - M)``: ``M`` the command through the channel's identified lag and dead
    time at the IMU rate (:meth:`ActuatorDynamics.apply`), ``W`` the measured samples, the difference (the model's
    gain and offset errors, slow) interpolated linearly between them; at every measured sample it is the
    measurement. Why: the measured thrusts follow the 1 kHz command's jitter, which a 200 Hz log aliases and a
    linear interpolation cannot restore — on exp3-cargo (actuators at 200 Hz) 0.085 / 0.037 / 0.033 N RMS on fx /
    fy / fz against the 1 kHz actuators, 0.018 / 0.010 / 0.017 N filled; the post-flight estimates' human force
    error 0.070 / 0.028 / 0.031 N with a 1-4 ms lead on the truth before, 0.010 / 0.008 / 0.009 N with the
    1 kHz actuators. A channel that is not identifiable keeps the linear interpolation."""
    got = measured_samples(flight)
    dt = flight.clock.dt_s
    if got is None:
        return measured, None
    t_m, w_m = got
    if len(t_m) < 2 or float(np.median(np.diff(t_m))) * 1e-9 < FILL_RATIO * dt:
        return measured, None
    dyn = flight_actuator_dynamics(flight)
    if dyn.source != "actuators" or not dyn.identified:
        return measured, None
    from ident.mass import flight_signals

    s = flight_signals(flight)
    model = dyn.apply(s.applied, dt)
    x_i = (s.t_ns - s.t_ns[0]).astype(float)
    x_m = (t_m - s.t_ns[0]).astype(float)
    out = np.array(measured, dtype=float)
    filled = []
    for k, ch in enumerate(CHANNELS):
        if not dyn.channels[ch].identifiable:
            continue
        d = w_m[:, k] - np.interp(x_m, x_i, model[:, k])  # the model's error at the measured samples
        out[:, k] = model[:, k] + np.interp(x_i, x_m, d)
        filled.append(ch)
    if not filled:
        return measured, None
    rate = 1e9 / float(np.median(np.diff(t_m)))
    return out, (f"measured at {rate:.0f} Hz, filled between the samples by the identified lag and dead time of "
                 f"{', '.join(filled)}")


# -- a lag the flight cannot tell, from the channels driven by the same actuators ------------------------------------

SHARED_SHARE = 0.9
"""A channel is driven by one kind of actuator (the servos or the motors) when at least this share of its command's
variance goes through it (:func:`servo_share`)."""


def servo_share(command: FloatArray, rotors: Any) -> FloatArray:
    """Per wrench channel (6,), the share of the command's variance that goes through the servos: the allocation's
    linear variables ``u_i = (F_i sin θ_i, F_i cos θ_i)`` (:mod:`replay.blocks.allocation`, ``W = A u``) of the
    command ``command`` (N, 6) N, N·m body FRD; near hover ``F_i sin θ_i`` moves with the tilt θ_i (the servo's lag)
    and ``F_i cos θ_i`` with the thrust F_i (the motor's). ``rotors``: the design geometry (``vehicle.rotors``, which
    the controller is built with). NaN for a channel whose command does not move."""
    from replay.blocks.allocation import allocation_matrix

    A = allocation_matrix(rotors)
    u = np.asarray(command, dtype=float) @ np.linalg.pinv(A).T  # (N, 8): u = pinv(A) W
    out = np.full(6, np.nan)
    for c in range(6):
        servo = u[:, 0::2] @ A[c, 0::2]  # the F sin θ columns
        motor = u[:, 1::2] @ A[c, 1::2]  # the F cos θ columns
        vs, vm = float(np.var(servo)), float(np.var(motor))
        if vs + vm > 0:
            out[c] = vs / (vs + vm)
    return out


def with_shared_lags(dyn: ActuatorDynamics, command: FloatArray, rotors: Any) -> tuple[ActuatorDynamics, list[str]]:
    """``dyn`` with each channel that is not identifiable given the lag and dead time of the identifiable channels
    driven by the same actuators (:func:`servo_share` at least :data:`SHARED_SHARE`, or at most 1 - it, for both;
    their inverse-variance mean), for the post-flight residual only (the report's ``actuator_dynamics`` keep their
    ``None``), and one note per channel so given. ``command`` (N, 6) N, N·m body FRD. Why: on exp3-cargo without
    its actuators the IMU route cannot tell tz's lag (0.95 s contact-free, excitation SNR 0.8), its command then
    leads the yaw torque that acted by the servos' 50 ms and the post-flight tz led the truth by 53 ms; fx and fy,
    identified, are 99.9 % servo-driven, as is tz."""
    share = servo_share(command, rotors)
    chans = dict(dyn.channels)
    notes: list[str] = []

    def kind(k: int) -> str | None:
        if not np.isfinite(share[k]):
            return None
        return "servo" if share[k] >= SHARED_SHARE else "motor" if share[k] <= 1.0 - SHARED_SHARE else None

    for k, ch in enumerate(CHANNELS):
        lag = dyn.channels[ch]
        if lag.identifiable or kind(k) is None:
            continue
        donors = [(j, d) for j, (c, d) in enumerate(dyn.channels.items()) if c != ch and d.identifiable
                  and kind(j) == kind(k) and d.tau_s is not None and d.dead_time_s is not None]
        if not donors:
            continue
        wts = np.array([1.0 / max(d.tau_std_s or 1e-4, 1e-4) ** 2 for _, d in donors])
        tau = float(np.average([d.tau_s for _, d in donors], weights=wts))
        dead = float(np.average([d.dead_time_s for _, d in donors], weights=wts))
        names = ", ".join(CHANNELS[j] for j, _ in donors)
        why = (f"not identifiable ({lag.reason}): the lag of {names} used ({tau * 1e3:.1f} ms, dead time "
               f"{dead * 1e3:.1f} ms), the same {kind(k)}s ({100 * share[k]:.1f} % of its command through the servos)")
        chans[ch] = ChannelLag(True, tau, dead, None, None, lag.gain, lag.excitation_snr, lag.fit_s, lag.r2, why)
        notes.append(f"{ch}: {why}")
    return ActuatorDynamics(dyn.source, chans, dyn.rate_hz, dict(dyn.notes)), notes
