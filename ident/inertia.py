"""Inertia from torque against angular acceleration (Eq. 1, rotational part), with an identifiability report.

``J dW/dt + W x J W = T`` with ``T`` the torque about the CoM: the actuators' (forward allocation of the measured
``actuators``, else of ``wrench_cmd``), moved from the body origin to the CoM (``T_o - p_c x F_p``, Eq. 2). A person's
torque at the handle is not known from a flight (a twist of the handle is a couple no force reveals; an estimate of
it from the torque DOB would carry the nominal J̄ and return it), so only *contact-free* samples are fitted: those
where neither the force nor the torque balance, judged on zero-phase (post-flight, no Q-filter lag) low-passed
residuals, shows anything but the actuators (:func:`contact_free`). The first mask judges by the force alone (it needs
no J, so a nominal J̄ far off — the lab's 0.002 kg·m² against ~0.46 — cannot hide every sample); then the mask and the
fit are iterated. Truth streams are never read (they score the result, :mod:`ident.score`).

The fit (:class:`_Normal`) is of the whole symmetric tensor (the products of inertia an off-centre cargo brings)
and the CoM height (which the static torques cannot give, only its x and y) when resolved, by least squares over the
three axes' equations with block-bootstrap standard errors; the angular acceleration is a Savitzky–Golay derivative
of the gyro (:func:`ident.mass.angular_acceleration`); the gyroscopic term uses the previous estimate. ``J_diag``
is the tensor's diagonal, ``J_products`` its (J_xy, J_xz, J_yz).

An axis is *identifiable* only when its angular acceleration stands clearly above the derivative's noise
(``excitation_snr >= 20``, :data:`SNR_MIN`), the regressors are not nearly collinear (condition number of the
normalised normal equations ``<= 1e3``) and at least :data:`MIN_FIT_S` of samples were fitted (a short segment is
not enough, whatever its SNR); otherwise its value is reported as ``None``, never as a number.

Measured (truth removed, nominal profile, ident-excitation's excitation; error against the simulated plant's own
tensor, :mod:`replay.plant`): the sample flight -0.1 / -0.6 / +0.9 % and with its cargo -0.1 / 0.0 / +0.3 % (its
products of inertia within 0.0002 kg·m², its CoM height -6.92 cm against -6.93); plants 30 % heavier or 25 % lighter
with J 25-35 % off the nominal, at 1000 / 500 / 200 Hz, within 1.9 %; the lab profile's flight (200 Hz, J̄ = 0.002)
within 0.9 % (``tests/ident/test_recovery.py``). Without the static torque per axis the lab's cargo segment came out
+16 % on J_xx, J_yy (its CoM's x 3 mm off against ~100 N of thrust).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from replay.flight import FlightAnalysis
from replay.params import Params
from replay.rotations import cross_rows

from .mass import ALPHA_WINDOW_S, FlightSignals, MassResult, Segment, about_com, acting_wrench, angular_acceleration

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
SNR_MIN = 20.0
"""An axis whose angular acceleration's RMS is below this many times the derivative's noise is not identifiable.
At 5 (the first choice) 53 of 280 axes reported identifiable on 100 random flights (seeds 0-99, 30 s; issue 16)
were more than 10 % off the plant's inertia (up to 28 %: little excitation, so small unmodelled torques — a push's
recovery, a gust's — and the noise in the regressor weigh on the fit); at 20, none of the 65 kept (measured against
the simulated plant's tensor). The sample flights' identified axes have SNR 33-169."""
COND_MAX = 1e3
MIN_FIT_S = 1.0
"""s: an axis fitted on less than this of samples (a short segment, or few contact-free samples) is not
identifiable, whatever its SNR."""


@dataclass
class InertiaResult:
    J_diag: list[float | None]  # kg m^2 per axis, None where not identifiable
    J_std: list[float | None]
    identifiable: list[bool]
    excitation_snr: list[float]
    condition_number: float
    torque_source: str
    segment: tuple[float, float]  # s, the mass segment used
    com_z_m: float | None = None  # m body FRD, the CoM height fitted with J_xx, J_yy (None: not identifiable)
    fit_s: float = 0.0  # s of samples fitted (identifiable needs >= MIN_FIT_S)
    J_products: list[float] | None = None  # kg m^2 (J_xy, J_xz, J_yz), None unless every axis is identifiable

    def to_json(self) -> dict[str, Any]:
        return {"J_diag": self.J_diag, "J_std": self.J_std, "identifiable": self.identifiable,
                "excitation_snr": self.excitation_snr, "condition_number": self.condition_number,
                "torque_source": self.torque_source, "segment_s": list(self.segment), "com_z_m": self.com_z_m,
                "fit_s": self.fit_s, "J_products": self.J_products}


CONTACT_FORCE_N = 1.5
"""N: a force residual ``m f - F_p`` (low-passed, its segment median removed) above this on any axis is contact."""
CONTACT_TORQUE_NM = 0.3
"""N·m: a torque residual ``J a + W x J W - T`` (low-passed, its segment median removed) above this is contact."""
CONTACT_TORQUE_REL = 0.3
"""The torque residual may also reach this fraction of the inertial torque ``Ĵ a`` before it counts as contact."""
CONTACT_LOWPASS_HZ = 5.0
"""Hz: the zero-phase low-pass of both residuals (order 2, forward and backward)."""
CONTACT_GUARD_S = 0.05
"""s: samples this close to a contact are not contact-free either."""
START_FROM_FORCE = True
MASK_ITERATIONS = 5
"""The contact mask and the fit are iterated this often at most (stopping when the mask has settled): from a
nominal J̄ 10x too small or 1.5x too large, ident-excitation's J converges within 5 (measured)."""
MASK_SETTLED = 1e-3
"""The iteration stops when fewer than this fraction of the segment's samples changed side."""


def _torque(log: FlightLog, params: Params, s: FlightSignals, com: FloatArray) -> tuple[FloatArray, str]:
    """Torque about the CoM (N, 3) N·m body FRD of the actuators (measured when logged, else the applied command)."""
    w, src = s.cached(("inertia_torque_sources", id(log), id(params)), lambda: _torque_sources(log, params, s))
    return about_com(w, com), src  # Eq. (2): T_o - p_c x F_p


def _torque_sources(log: FlightLog, params: Params, s: FlightSignals) -> tuple[FloatArray, str]:
    """The actuators' wrench (N, 6) N, N·m about the body origin and its source; the same for every mass segment."""
    w, src = acting_wrench(log, params, s)
    return w, f"{src}, contact-free samples"


def contact_free(s: FlightSignals, rows: slice, mass_kg: float, force: FloatArray, torque: FloatArray,
                 alpha: FloatArray, J: FloatArray | None) -> NDArray[np.bool_]:
    """Which samples of ``rows`` (a mass segment) have nothing but the actuators acting on the vehicle.

    ``force``, ``torque``: (N, 3) N, N·m body FRD, the actuators' force and torque about the CoM; ``alpha``: (N, 3)
    rad/s² body FRD; ``J``: (3,) or (3, 3) kg·m², the current inertia estimate (``None``: judge by the force alone,
    which needs no J). Contact is where the force residual ``m f - F_p`` (Eq. 1) or the torque residual
    ``J a + W x J W - T`` (Eq. 1, rotational) stands out of its segment median by more than :data:`CONTACT_FORCE_N`
    / :data:`CONTACT_TORQUE_NM` (+ :data:`CONTACT_TORQUE_REL` of the inertial torque), both low-passed zero-phase (a
    post-flight tool can look ahead: no Q-filter lag marks the recovery after a release as contact), dilated by
    :data:`CONTACT_GUARD_S`."""
    return _ContactMask(s, rows, mass_kg, force, torque, alpha).mask(J)


class _ContactMask:
    """:func:`contact_free` for one segment, its J-independent parts filtered once (the mask is iterated with J):
    the force test, the low-passed angular acceleration and actuator torque (the filter is linear: the inertial
    torque's low-pass is ``lowpass(a) J^T``)."""

    def __init__(self, s: FlightSignals, rows: slice, mass_kg: float, force: FloatArray, torque: FloatArray,
                 alpha: FloatArray) -> None:
        from scipy.signal import butter

        self.w = s.gyro[rows]
        self.n = len(self.w)
        self.guard = round(CONTACT_GUARD_S / s.dt)
        if self.n < 16:
            return
        self.sos = butter(2, min(CONTACT_LOWPASS_HZ, 0.4 / s.dt), fs=1.0 / s.dt, output="sos")
        h = self._lowpass(mass_kg * s.f_imu[rows] - force[rows])  # Eq. (1)-(2): m f = F_p + H
        self.force_busy: NDArray[np.bool_] = _outside(h, np.median(h, axis=0), CONTACT_FORCE_N)
        del h
        self.alpha_lp = self._lowpass(alpha[rows])
        self.torque_lp = self._lowpass(torque[rows])

    def _lowpass(self, x: FloatArray) -> FloatArray:
        """``sosfiltfilt`` of ``x`` (n, k) along its rows, a column at a time (the same to the bit: the filter runs
        column by column either way), so that its padded copies are of one column (the review's peak, issue 12)."""
        from scipy.signal import sosfiltfilt

        out = np.empty(x.shape)
        for j in range(x.shape[1]):
            out[:, j] = sosfiltfilt(self.sos, np.ascontiguousarray(x[:, j]))
        return out

    def mask(self, J: FloatArray | None) -> NDArray[np.bool_]:
        if self.n < 16:
            return np.zeros(self.n, dtype=bool)
        busy: NDArray[np.bool_] = np.array(self.force_busy)
        if J is not None:
            Jm = np.diag(J) if J.ndim == 1 else J
            inertial = self.alpha_lp @ Jm.T
            # J a + W x J W = T + H_t (Eq. 1): the human's torque, low-passed
            r = self._lowpass(cross_rows(self.w, self.w @ Jm.T))
            r += inertial
            r -= self.torque_lp
            # a wrong J leaves (J - Ĵ) a in the residual: tolerated up to CONTACT_TORQUE_REL of the inertial torque,
            # so the samples that carry the excitation are not thrown out for the estimate's own error (which
            # would bias it to Ĵ)
            busy |= _outside(r, np.median(r, axis=0), CONTACT_TORQUE_NM, CONTACT_TORQUE_REL, inertial)
        out: NDArray[np.bool_] = ~_dilate(busy, self.guard)
        return out


def _outside(x: FloatArray, level: FloatArray, lim: float, rel: float = 0.0,
             of: FloatArray | None = None) -> NDArray[np.bool_]:
    """(n,) whether any column of ``x`` (n, k) is farther than ``lim + rel |of|`` from its ``level`` (k,): a column
    at a time (``(|x - level| > lim + rel |of|).any(axis=1)``, without (n, k) temporaries)."""
    out = np.zeros(len(x), dtype=bool)
    for j in range(x.shape[1]):
        bound = lim if of is None else lim + rel * np.abs(of[:, j])
        out |= np.abs(x[:, j] - level[j]) > bound
    return out


def _dilate(mask: NDArray[np.bool_], n: int) -> NDArray[np.bool_]:
    if n <= 0 or not mask.any():
        return mask
    c = np.concatenate([[0], np.cumsum(mask, dtype=np.int64)])
    i = np.arange(len(mask))
    out: NDArray[np.bool_] = (c[np.minimum(i + n + 1, len(mask))] - c[np.maximum(i - n, 0)]) > 0
    return out


def identify_inertia(log: FlightLog, params: Params, s: FlightSignals, mass: MassResult,
                     segment: int = 0, window_s: float = ALPHA_WINDOW_S) -> InertiaResult:
    """The inertia of mass segment ``segment`` (see the module docstring)."""
    return segment_inertia(log, params, s, mass.segments[segment], window_s)


def segment_inertia(log: FlightLog, params: Params, s: FlightSignals, seg: Segment,
                    window_s: float = ALPHA_WINDOW_S) -> InertiaResult:
    """The inertia of one mass segment ``seg``, once per segment of these signals (the handle arm's torque balance,
    :func:`ident.mass.handle_arm`, and the report share it)."""
    key = ("segment_inertia", id(log), id(params), seg.t_start_s, seg.t_end_s, seg.mass_kg,
           tuple(seg.com_offset_m), window_s)
    return s.cached(key, lambda: _segment_inertia(log, params, s, seg, window_s))


def inertia_matrix(res: InertiaResult, params: Params) -> FloatArray:
    """(3, 3) kg·m²: the identified tensor where identified, the nominal J̄ on the axes that are not (products 0)."""
    diag = [j if j is not None else float(n) for j, n in zip(res.J_diag, params.nominal.inertia, strict=True)]
    return _matrix(np.array([*diag, *(res.J_products or (0.0, 0.0, 0.0))]))


def _segment_inertia(log: FlightLog, params: Params, s: FlightSignals, seg: Segment,
                     window_s: float) -> InertiaResult:
    a = int(np.searchsorted(s.t_s, seg.t_start_s))
    b = int(np.searchsorted(s.t_s, seg.t_end_s, side="right"))
    com = np.array([*seg.com_offset_m, 0.0]) if all(np.isfinite(seg.com_offset_m)) else np.zeros(3)
    torque, src = _torque(log, params, s, com)
    force = _force_sources(log, params, s)  # actuators' force, body FRD: what a CoM height turns into roll/pitch
    alpha, noise, win = angular_acceleration(s, window_s)
    J0 = np.diag(np.asarray(params.nominal.inertia, dtype=float))  # (3, 3) kg m^2, the estimate so far
    theta = np.full(7, np.nan)
    std = np.full(7, np.nan)
    cond = float("inf")
    com_z: float | None = None
    idx = np.arange(0)
    A = np.zeros((0, 3))
    mass_kg = seg.mass_kg if np.isfinite(seg.mass_kg) else params.nominal.mass
    seg_rows = np.arange(a, b)
    previous: NDArray[np.bool_] | None = None
    start = START_FROM_FORCE
    contact = _ContactMask(s, slice(a, b), mass_kg, force, torque, alpha)
    previous_fit = False
    for _ in range(MASK_ITERATIONS):  # the contact mask needs J, the fit needs the mask: iterated
        mask = contact.mask(None if start else J0)
        start = False
        if previous is not None and np.count_nonzero(mask != previous) <= MASK_SETTLED * len(mask):
            break  # the mask has settled
        previous = mask
        idx = seg_rows[mask]
        idx = idx[(idx > win) & (idx < len(s.t_s) - win)]
        # a run of consecutive samples is taken as views, not copies (~56 MB on a 10-minute 1 kHz segment)
        rows: slice | IntArray = (slice(int(idx[0]), int(idx[-1]) + 1)
                                  if len(idx) and int(idx[-1]) - int(idx[0]) + 1 == len(idx) else idx)
        A = alpha[rows]
        if len(idx) < 16:
            theta, std, cond = np.full(7, np.nan), np.full(7, np.nan), float("inf")
            break
        # bootstrap blocks of 0.5 s, shorter when the contact-free samples are few (at least 8 blocks)
        block = max(1, min(round(0.5 / s.dt), len(idx) // 8))
        normal = _Normal(A, force[rows], block)  # the regressors' products: the same for both passes
        # the gyroscopic term W x J W with the current estimate (refined by the next iteration, and once more when the
        # mask settles at the first)
        for _ in range(1 if previous_fit else 2):
            theta, std, cond = normal.fit(torque[rows], s.gyro[rows], J0)
            com_z = float(theta[6]) if np.isfinite(theta[6]) else None
            J_new = _matrix(theta)
            if np.isfinite(J_new).all() and (np.diag(J_new) > 0).all():
                J0 = J_new
        previous_fit = True
    J_est, J_std = theta[:3], std[:3]
    snr = (np.sqrt(np.mean(A**2, axis=0)) / noise).tolist() if len(idx) else [0.0, 0.0, 0.0]
    G = A.T @ A if len(idx) else np.eye(3)
    cond = float(np.linalg.cond(G / np.maximum(np.diag(G), 1e-30)[:, None])) if len(idx) else float("inf")
    enough = len(idx) * s.dt >= MIN_FIT_S
    if not (enough and cond <= COND_MAX):
        com_z = None  # a CoM height from too few samples is not a figure (the event timeline would use it)
    ident = [bool(enough and snr[i] >= SNR_MIN and cond <= COND_MAX and np.isfinite(J_est[i]) and J_est[i] > 0)
             for i in range(3)]
    products = ([float(x) for x in theta[3:6]] if all(ident) and np.isfinite(theta[3:6]).all() else None)
    return InertiaResult(
        [float(J_est[i]) if ident[i] else None for i in range(3)],
        [float(J_std[i]) if ident[i] else None for i in range(3)],
        ident, [float(x) for x in snr], cond, src, (seg.t_start_s, seg.t_end_s), com_z, float(len(idx) * s.dt),
        products,
    )


def _matrix(theta: FloatArray) -> FloatArray:
    """The symmetric inertia matrix (3, 3) kg·m² of ``theta`` = (J_xx, J_yy, J_zz, J_xy, J_xz, J_yz, ...)."""
    xx, yy, zz, xy, xz, yz = theta[:6]
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


# the three axes' regressor rows of Eq. (1) as maps from the base signals P = (a_x, a_y, a_z, F_x, F_y, 1) to the
# unknowns (J_xx, J_yy, J_zz, J_xy, J_xz, J_yz, c_z, b_x, b_y, b_z): X_axis = P @ _ROWS[axis]; b is a static torque
# per axis (what an error of the CoM's x, y, a few mm against the ~100 N of thrust, leaves in T)
_ROWS = np.zeros((3, 6, 10))
_ROWS[0, 0, 0] = _ROWS[0, 1, 3] = _ROWS[0, 2, 4] = 1.0  # roll:  Jxx ax + Jxy ay + Jxz az - c_z F_y + b_x
_ROWS[0, 4, 6] = -1.0
# pitch: Jyy ay + Jxy ax + Jyz az + c_z F_x + b_y
_ROWS[1, 1, 1] = _ROWS[1, 0, 3] = _ROWS[1, 2, 5] = _ROWS[1, 3, 6] = 1.0
_ROWS[2, 2, 2] = _ROWS[2, 0, 4] = _ROWS[2, 1, 5] = 1.0  # yaw:   Jzz az + Jxz ax + Jyz ay + b_z
_ROWS[0, 5, 7] = _ROWS[1, 5, 8] = _ROWS[2, 5, 9] = 1.0
_NO_CZ = [0, 1, 2, 3, 4, 5, 7, 8, 9]


class _Normal:
    """The inertia tensor and the CoM height from contact-free samples, by least squares over the three axes'
    equations with block-bootstrap standard errors.

    Eq. (1), rotational, with the torque about the CoM of Eq. (2) whose CoM x, y are known (static torques) and height
    c_z is not: ``J a + W x J W = T + c_z (F_y, -F_x, 0)``. ``A``: (N, 3) rad/s², ``F``: (N, 3) N the actuators'
    force, body FRD. An off-centre cargo gives the tensor products of inertia (J_xz ~0.05 kg·m² on ident-excitation)
    that a diagonal fit reads into its diagonal (-8 % on J_zz, measured); a cargo on the top surface raises the CoM by
    several cm, biasing J_xx, J_yy by ~10 % when ignored. The normal equations are built from the products of the
    six base signals (whole and per block), never from stacked copies of the regressors; a static torque per axis is
    fitted beside (an error of the CoM's x, y of a few mm against the thrust would otherwise bias J)."""

    def __init__(self, A: FloatArray, F: FloatArray, block: int, draws: int = 200) -> None:
        self.P = np.column_stack([A, F[:, :2], np.ones(len(A))])  # (N, 6)
        n = len(self.P)
        self.block, self.nb = block, n // block
        Pb = self.P[: self.nb * block].reshape(self.nb, block, 6)
        self.S = self.P.T @ self.P
        self.Sb = np.matmul(Pb.transpose(0, 2, 1), Pb)  # (nb, 6, 6), block by block
        self.G = np.einsum("aic,ij,ajd->cd", _ROWS, self.S, _ROWS)
        self.Gb = np.einsum("aic,bij,ajd->bcd", _ROWS, self.Sb, _ROWS)  # (nb, 10, 10)
        picks = np.random.default_rng(0).integers(0, self.nb, (draws, self.nb))  # deterministic report
        # how often each block is drawn in each draw (draws, nb): a draw's sums are then one matrix product, without
        # a (draws, nb, 10, 10) gather (~190 MB on a 10-minute segment)
        self.counts = np.zeros((draws, self.nb))
        np.add.at(self.counts, (np.repeat(np.arange(draws), self.nb), picks.ravel()), 1.0)

    def fit(self, T: FloatArray, W: FloatArray, J: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """``theta`` (7,) = (J_xx, J_yy, J_zz, J_xy, J_xz, J_yz kg·m², c_z m; c_z NaN when not resolved to better
        than 5 cm: then fitted without it), its standard errors (7,) and the condition number of the normalised
        normal equations. ``T``: (N, 3) N·m about the assumed CoM, ``W``: (N, 3) rad/s, body FRD; ``J``: (3, 3)
        kg·m², the estimate the gyroscopic term uses."""
        y = T - np.cross(W, W @ J.T)
        R = self.P.T @ y  # (6, 3)
        Rb = np.matmul(self.P[: self.nb * self.block].reshape(self.nb, self.block, 6).transpose(0, 2, 1),
                       y[: self.nb * self.block].reshape(self.nb, self.block, 3))  # (nb, 6, 3)
        r = np.einsum("aic,ia->c", _ROWS, R)
        rb = np.einsum("aic,bia->bc", _ROWS, Rb)

        def solve(cols: list[int]) -> tuple[FloatArray, FloatArray, float]:
            g = self.G[np.ix_(cols, cols)]
            scale = np.sqrt(np.maximum(np.diag(g), 1e-30))
            c = float(np.linalg.cond(g / np.outer(scale, scale)))
            theta = np.full(10, np.nan)
            std = np.full(10, np.nan)
            if not np.isfinite(c) or c > 1e12:
                return theta, std, c
            theta[cols] = np.linalg.solve(g, r[cols])
            k = len(cols)
            gs = (self.counts @ self.Gb[:, cols][:, :, cols].reshape(self.nb, k * k)).reshape(-1, k, k)
            rs = self.counts @ rb[:, cols]
            with np.errstate(all="ignore"):
                est = np.linalg.solve(gs + 1e-12 * np.eye(len(cols)), rs[..., None])[..., 0]
            std[cols] = np.std(est, axis=0)
            return theta, std, c

        theta, std, c = solve(list(range(10)))
        if not (np.isfinite(theta[6]) and std[6] < 0.05):  # c_z not resolved: the tensor (and offsets) alone
            theta, std, c = solve(_NO_CZ)
        return theta[:7], std[:7], c


def flight_inertia(flight: FlightAnalysis, segment: int) -> InertiaResult:
    """:func:`identify_inertia` of mass segment ``segment`` of the flight's own mass segments, once per flight
    (the report and the event timeline, which corrects the IMU to the CoM height it fits, share it)."""
    from .mass import flight_mass, flight_signals

    return flight.cached(("ident.inertia", segment), lambda: identify_inertia(
        flight.log, flight.params, flight_signals(flight), flight_mass(flight), segment))


def _force_sources(log: FlightLog, params: Params, s: FlightSignals) -> FloatArray:
    """The actuators' force (N, 3) N body FRD on the IMU stamps (of the same wrench as :func:`_torque`)."""
    w, _ = s.cached(("inertia_torque_sources", id(log), id(params)), lambda: _torque_sources(log, params, s))
    out: FloatArray = w[:, :3]
    return out
