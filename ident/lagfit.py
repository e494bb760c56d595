"""The fit of a first-order lag with dead time, ``tau w'(t) + w(t) = u(t - d)``, between a command ``u`` and the
response ``w`` it drives (:func:`fit_lag` on :class:`LagData`; :class:`ChannelLag`, the result; :func:`lag_response`,
the model applied to a command). The method — block means, variable projection of the gains and nuisance regressors,
Levenberg–Marquardt from a coarse grid, the sandwich covariance over chunks — and what it measured on the sample
flights are in :mod:`ident.actuators`, which fits each wrench channel of a flight with it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .lags import ChannelLag, _cubic

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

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


# -- the fit -------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LagData:
    """One channel on the block grid: ``y`` (M,) the response's block means, ``u`` (M, B) the command's samples in
    each block (same unit, N or N·m body FRD; ``B`` samples of ``dt`` s a block, each held over the interval ending
    at it), ``idx`` the blocks fitted (sorted), ``group`` (len(idx),) each fitted block's mass segment (a gain and an
    offset each); ``nuisance`` (len(idx), p) or ``None``: more regressors the response may hold, fitted with it (the
    CoM's and the products of inertia's share of a torque); ``post``: the response is the four-point
    :func:`stencil` of the block means (a torque from the gyro's difference of block means); ``row``: 0 for one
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


def stencil(x: FloatArray, row: int = 0) -> FloatArray:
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
            z = stencil(z, d.row)
            dz = stencil(dz, d.row) if dz is not None else None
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
class LagFit:
    """A channel's fit: the judged result and the estimate it came from (kept when not identifiable: the start of a
    refit, and the IMU route's contact mask, use it; never reported)."""

    lag: ChannelLag
    theta: FloatArray | None  # (2,) s: tau, d
    data: LagData | None = None  # the blocks fitted (on stretches of their own when windowed)
    residual: FloatArray | None = None  # (len(data.idx),) at theta


def fit_lag(data: LagData, start: FloatArray | None = None) -> ChannelLag:
    """Fit one channel's ``tau`` and ``d`` (see the module docstring) and judge whether they are identifiable;
    from ``start`` ((2,) s: tau, d) when given, else from the best of :data:`TAU_GRID_S`."""
    return fit_lag_full(data, start).lag


def fit_lag_full(data: LagData, start: FloatArray | None = None, quick: bool = False) -> LagFit:
    """:func:`fit_lag`, keeping the estimate; ``quick``: on the coarse stretch only (an estimate for the IMU route's
    next contact mask)."""
    fit_s = len(data.idx) * data.h
    nan = float("nan")

    cur: _Eval | None = None

    def refuse(reason: str, gain: float = nan, snr: float = nan, r2: float = nan,
               theta: FloatArray | None = None) -> LagFit:
        return LagFit(ChannelLag(False, None, None, None, None, gain, snr, fit_s, r2, reason), theta, data,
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
    return LagFit(ChannelLag(True, tau, dead, tau_std, dead_std, gain, snr, fit_s, r2), theta, data, cur.r)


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


def block_means(x: FloatArray, B: int, M: int) -> FloatArray:
    """(M, k) means of ``x`` (N, k) over the blocks of samples ``K B + 1 … (K + 1) B`` (column by column: the
    arrays may be column-major)."""
    out = np.empty((M, x.shape[1]))
    w = np.full(B, 1.0 / B)
    for k in range(x.shape[1]):
        out[:, k] = x[1 : 1 + M * B, k].reshape(M, B) @ w  # a matrix-vector product: ~4x numpy's mean here
    return out
