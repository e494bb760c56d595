"""The IMU route of :mod:`ident.actuators` (a flight without measured actuators): each wrench channel's lag fitted
against what the rigid body says acted (Eq. 1-2 with the identified mass, CoM and inertia), on the contact-free blocks
only (:func:`_contact_free`, iterated with the lags found), each channel refitted once without its outliers
(:func:`_fit_trimmed`). The method is described in :mod:`ident.actuators`."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis

from .lagfit import LagData, LagFit, block_means, block_model, fit_lag_full, stencil
from .lags import CHANNELS, ActuatorDynamics, delayed

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

SEGMENT_GUARD_S = 0.3
"""s: samples this close to a mass segment's boundary (a cargo event) are not fitted (IMU route)."""
TRIM_SIGMA = 5.0
"""IMU route: samples whose residual exceeds this many robust standard deviations (1.4826 MAD) are dropped, with
:data:`TRIM_GUARD_S` around them, and the channel refitted once."""
TRIM_GUARD_S = 0.05
TRIM_MIN = 0.002
"""The refit without the outliers is done only when they are at least this fraction of the fitted blocks."""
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


def imu_route(flight: FlightAnalysis, cmd: list[FloatArray], edge: NDArray[np.bool_], B: int,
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
    y_f = m_blk[:, None] * block_means(s.f_imu, B, M)  # m f = F_p + H (Eq. 1-2): H = 0 without contact
    w_blk = block_means(s.gyro, B, M + 1)  # one block more: the difference's far end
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
    fits: dict[str, LagFit] = {}

    def torque_response() -> tuple[FloatArray, FloatArray]:
        """The torques about the body origin, ``J W' + W x J W + p_c x F_p = T_o`` (Eq. 1-2: the CoM's torque moved
        back), (M, 3) N·m, with the forces through their lags found so far, on alpha's triangle (M, 3) N."""
        arm_f = np.column_stack([stencil(lagged[:, j]) for j in range(3)])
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
                lagged[:, k] = delayed(z, c.dead_time_s / h)
            else:  # not identifiable: the raw command, here as in the post-flight estimates
                lagged[:, k] = u[:, k]

    J_alpha_lp = _lowpass(J_alpha, h) if M >= 16 else J_alpha
    fit = usable
    trimmed = False
    for it in range(MASK_ITERATIONS):
        y_t, _ = torque_response()
        lag_t = np.column_stack([stencil(lagged[:, 3 + j]) for j in range(3)])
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
                 extra: FloatArray | None = None, quick: bool = False) -> LagFit:
    """:func:`fit_lag` on the blocks ``fit``, then (``trim``) once more without the outliers of its residual (IMU
    route); from ``start`` ((2,) s: tau, d) when given. ``extra`` (M, p) or ``None``: nuisance regressors on the block
    grid, with their own coefficients per mass segment."""
    idx = np.flatnonzero(fit)
    data = LagData(y, u, idx, seg_id[idx], dt, _per_group(None if extra is None else extra[idx], seg_id[idx]), post)
    first = fit_lag_full(data, start, quick)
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
    return fit_lag_full(trimmed, first.theta)
