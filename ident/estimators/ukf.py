"""6-DoF unscented Kalman filter of the external wrench (Augugliaro & D'Andrea / McKinnon & Schoellig style).

State (18, or 19 with ``Δm``)::

    x = [p (3) m world NED, v (3) m/s world NED, (φ, θ, ψ) (3) rad ZYX, ω (3) rad/s body FRD,
         F_e (3) N world NED, τ_e (3) N·m body FRD, (Δm kg)]

Process (explicit Euler at the IMU interval, the applied wrench ``u = [F_p, T_p]`` body FRD from ``wrench_cmd`` or
``actuators`` as input; Eq. 1-2 with m̄ + Δm and J̄)::

    p' = p + dt v
    v' = v + dt ((R F_p + F_e) / (m̄ + Δm) + g e_z)
    (φ, θ, ψ)' = (φ, θ, ψ) + dt E(φ, θ)⁻¹ ω                     (ZYX Euler-rate kinematics)
    ω' = ω + dt J̄⁻¹ (T_p + τ - ω × J̄ ω)
    F_e, τ_e, Δm: random walks

Measurements: the IMU at every sample, ``[f_imu = (F_p + Rᵀ F_e) / (m̄ + Δm), ω]`` (6), and the pose when a new one
arrived, ``[p, φ, θ, ψ]`` (6 more; the angle residuals wrapped to [-π, π)).

Without ``Δm``: ``τ = τ_e`` and the external wrench is ``[Rᵀ F_e, τ_e]`` (the cargo weight is in ``F_e``, as for the
DOB); the human wrench comes through Eq. (8). With ``Δm`` (``augmented``), ``F_e`` is the force at the handle and its
moment enters the rotation, ``τ = τ_e + ᴮp_h × Rᵀ F_e`` (Eq. 2), so a vertical handle force (which tilts) and a
cargo weight (which does not) are told apart: the human wrench is ``[Rᵀ F_e, (τ_e + ᴮp_h × Rᵀ F_e)_z]``.

Tuning (per step): ``F_e`` random walk ``q = (m̄ σ_a)² (ω_c dt)²`` and ``τ_e`` ``q = J̄² ω_c⁴ σ_g² dt²`` — the linear
KF's DOB-bandwidth tunings (``ident.estimators.kf``) —, small process noise on the kinematic states, ``Δm``
``(10 g)²`` per step (≈ 0.32 kg/√s); measurement noise from the profile's ``sensors``. Merwe scaled sigma points with
α = 1, β = 2, κ = 0 (positive weights).

Engines: ``filterpy`` (``UnscentedKalmanFilter`` stepped per sample, the reference) and ``numba`` (the same
algorithm as a compiled loop: sigma points from the Cholesky factor, the prediction's sigma points redrawn from the
predicted mean and covariance as filterpy 2.0 does, one joint update per sample). The model functions are shared.
The compiled loop sums the unscented transform pair by pair of sigma points and uses the model's structure
(:data:`FX_CURVED`, :data:`Z_STATE`): the terms that are zero there are skipped, the measurement rows that are states
read the predicted covariance, the gain comes through the Cholesky factor of S (``P -= Y Yᵀ``) — the same filter to
rounding (``tests/ident/test_ukf_speed_equivalence.py``; ``benchmarks/bench_ukf.py`` times it against the loop it
replaced).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.typing import NDArray

from replay.blocks.wrench import phri_wrench

from .base import EstimatorError, EstimatorOutput, FlightInputs, Rows
from .kf import white_var

FloatArray = NDArray[np.float64]
ALPHA, BETA, KAPPA = 1.0, 2.0, 0.0
DM_STEP_STD = 1e-2  # kg per step: the Δm random walk (0.32 kg/√s)
DM_PRIOR_STD = 0.3  # kg: the sigma points spread it by sqrt(n), which must keep m̄ + Δm > 0


# fast math but for NaN and inf, which stay observable: a NaN covariance (a division by zero in the model) is reported
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
# The model's structure the compiled loop builds on (tests/ident/test_ukf_speed_equivalence.py checks it against
# _fx_into and _hx_into):
ANGLES = 6  # x[6:9] = (φ, θ, ψ): the only states the models take cosines and sines of
FX_CURVED = (3, 12)  # fx rows 3-11 (v: R F_p / m, Euler rates E⁻¹ ω, ω × J̄ω) are the only ones not affine in x
Z_STATE = np.array([9, 10, 11, 0, 1, 2, 6, 7, 8])  # hx rows 3-11 are these states themselves: ω, p, (φ, θ, ψ)
Z_ANGLES = 9  # hx rows 9-11 are the angles: their residuals are wrapped to [-π, π)


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _trig(x: FloatArray, out: FloatArray) -> None:  # pragma: no cover - jit
    """cos φ, sin φ, cos θ, sin θ, cos ψ, sin ψ of the state's Euler angles into ``out`` (6,)."""
    for j in range(3):
        out[2 * j], out[2 * j + 1] = np.cos(x[ANGLES + j]), np.sin(x[ANGLES + j])


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _rot(c: FloatArray) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float,
                                 float, float]:  # pragma: no cover - jit
    """G_R_B = Rz(ψ) Ry(θ) Rx(φ) (as ``replay.rotations.matrix_from_euler``) from :func:`_trig`'s ``c``, row by
    row, then cos φ, sin φ, cos θ, sin θ."""
    cf, sf, ct, st, cp, sp = c[0], c[1], c[2], c[3], c[4], c[5]
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf, cf, sf, ct, st, 0.0)


# inlined where they are called: the compiled loop evaluates them 74 times per sample
@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _fx_into(x: FloatArray, c: FloatArray, dt: float, u: FloatArray, m_bar: float, J: FloatArray, r_h: FloatArray,
             g: float, augmented: bool, out: FloatArray) -> None:  # pragma: no cover - jit
    r00, r01, r02, r10, r11, r12, r20, r21, r22, cf, sf, ct, st, _ = _rot(c)
    m = m_bar + x[18] if augmented else m_bar
    for i in range(12, x.shape[0]):
        out[i] = x[i]  # F_e, τ_e (and Δm): random walks
    for i in range(3):
        out[i] = x[i] + dt * x[3 + i]
    out[3] = x[3] + dt * (x[12] + r00 * u[0] + r01 * u[1] + r02 * u[2]) / m  # v' = v + dt ((R F_p + F_e)/m + g e_z)
    out[4] = x[4] + dt * (x[13] + r10 * u[0] + r11 * u[1] + r12 * u[2]) / m  # Eq. (1)
    out[5] = x[5] + dt * (x[14] + r20 * u[0] + r21 * u[1] + r22 * u[2]) / m + dt * g
    p, q, r = x[9], x[10], x[11]
    out[6] = x[6] + dt * (p + (q * sf + r * cf) * st / ct)  # ZYX Euler rates
    out[7] = x[7] + dt * (q * cf - r * sf)
    out[8] = x[8] + dt * (q * sf + r * cf) / ct
    t0, t1, t2 = x[15], x[16], x[17]
    if augmented:  # the handle force's moment about the CoM, Eq. (2): τ += ᴮp_h × Rᵀ F_e
        f0 = r00 * x[12] + r10 * x[13] + r20 * x[14]
        f1 = r01 * x[12] + r11 * x[13] + r21 * x[14]
        f2 = r02 * x[12] + r12 * x[13] + r22 * x[14]
        t0 += r_h[1] * f2 - r_h[2] * f1
        t1 += r_h[2] * f0 - r_h[0] * f2
        t2 += r_h[0] * f1 - r_h[1] * f0
    Jw0, Jw1, Jw2 = J[0] * p, J[1] * q, J[2] * r
    out[9] = p + dt * (u[3] + t0 - (q * Jw2 - r * Jw1)) / J[0]  # J̄ ω' = J̄ ω + dt (T_p + τ - ω × J̄ω), Eq. (1)
    out[10] = q + dt * (u[4] + t1 - (r * Jw0 - p * Jw2)) / J[1]
    out[11] = r + dt * (u[5] + t2 - (p * Jw1 - q * Jw0)) / J[2]


@njit(cache=True)
def fx(x: FloatArray, dt: float, u: FloatArray, m_bar: float, J: FloatArray, r_h: FloatArray, g: float,
       augmented: bool) -> FloatArray:  # pragma: no cover - jit
    """Process model: state ``x`` (n,) -> state after ``dt`` s under the applied wrench ``u`` (6,) body FRD."""
    out = np.empty_like(x)
    c = np.empty(6)
    _trig(x, c)
    _fx_into(x, c, dt, u, m_bar, J, r_h, g, augmented, out)
    return out


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _hx_into(x: FloatArray, c: FloatArray, u: FloatArray, m_bar: float, augmented: bool, with_pose: bool,
             z: FloatArray) -> None:  # pragma: no cover - jit
    r00, r01, r02, r10, r11, r12, r20, r21, r22, _, _, _, _, _ = _rot(c)
    m = m_bar + x[18] if augmented else m_bar
    z[0] = (u[0] + r00 * x[12] + r10 * x[13] + r20 * x[14]) / m  # f_imu = (F_p + Rᵀ F_e) / m
    z[1] = (u[1] + r01 * x[12] + r11 * x[13] + r21 * x[14]) / m
    z[2] = (u[2] + r02 * x[12] + r12 * x[13] + r22 * x[14]) / m
    for j in range(3, 12 if with_pose else 6):
        z[j] = x[Z_STATE[j - 3]]  # ω, and with the pose p, (φ, θ, ψ)


@njit(cache=True)
def hx(x: FloatArray, u: FloatArray, m_bar: float, augmented: bool, with_pose: bool) -> FloatArray:  # pragma: no cover
    """Measurement model: ``[f_imu (3), ω (3)]`` and, ``with_pose``, ``[p (3), φ, θ, ψ]``."""
    z = np.empty(12 if with_pose else 6)
    c = np.empty(6)
    _trig(x, c)
    _hx_into(x, c, u, m_bar, augmented, with_pose, z)
    return z


@njit(cache=True)
def _wrap(a: float) -> float:  # pragma: no cover - jit
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def residual_z(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a - b`` with the attitude components (9-11 of a 12-vector) wrapped to [-π, π)."""
    y: FloatArray = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if len(y) == 12:
        y[Z_ANGLES:] = (y[Z_ANGLES:] + np.pi) % (2.0 * np.pi) - np.pi
    return y


def weights(n: int) -> tuple[FloatArray, FloatArray, float]:
    """Merwe scaled weights (Wm, Wc) and λ, as ``filterpy.kalman.MerweScaledSigmaPoints``."""
    lam = ALPHA**2 * (n + KAPPA) - n
    c = 0.5 / (n + lam)
    Wm, Wc = np.full(2 * n + 1, c), np.full(2 * n + 1, c)
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - ALPHA**2 + BETA)
    return Wm, Wc, lam


@njit(cache=True, fastmath=_FASTMATH, boundscheck=False, error_model="numpy")
def _chol(A: FloatArray, n: int, L: FloatArray) -> None:  # pragma: no cover - jit
    """Lower Cholesky factor of A[:n, :n] into L[:n, :n] (A = L Lᵀ, zeros above the diagonal), column by column."""
    for j in range(n):
        Lj = L[j]
        d = A[j, j]
        for k in range(j):
            d -= Lj[k] * Lj[k]
        if not d > 0.0:  # NaN too (a division by zero in the model)
            raise EstimatorError("UKF covariance lost positive definiteness (or became NaN)")
        ljj = np.sqrt(d)
        Lj[j] = ljj
        inv = 1.0 / ljj
        i = j + 1
        while i + 1 < n:  # L[i, j] = (A[i, j] - L[i, :j] · L[j, :j]) / L[j, j], two rows sharing the loads of row j
            L0, L1 = L[i], L[i + 1]
            v0, v1 = A[i, j], A[i + 1, j]
            for k in range(j):
                v0 -= L0[k] * Lj[k]
                v1 -= L1[k] * Lj[k]
            L0[j], L1[j] = v0 * inv, v1 * inv
            i += 2
        if i < n:
            Li = L[i]
            v = A[i, j]
            for k in range(j):
                v -= Li[k] * Lj[k]
            Li[j] = v * inv
        for i in range(j + 1, n):
            Lj[i] = 0.0


@njit(cache=True, fastmath=_FASTMATH, boundscheck=False, error_model="numpy", inline="always")
def _sigma_pair(x: FloatArray, L: FloatArray, r: int, scale: float, c0: FloatArray, sp: FloatArray, sm: FloatArray,
                cp: FloatArray, cm: FloatArray) -> None:  # pragma: no cover - jit
    """Sigma points x ± scale L[:, r] into ``sp``, ``sm`` and their angles' cos/sin (as :func:`_trig`) into ``cp``,
    ``cm``, from the mean's ``c0`` by the angle-sum formulas (the mean's own when column r leaves them alone)."""
    for i in range(x.shape[0]):
        d = scale * L[i, r]
        sp[i] = x[i] + d
        sm[i] = x[i] - d
    for j in range(3):
        d = scale * L[ANGLES + j, r]
        ca, sa = c0[2 * j], c0[2 * j + 1]
        if d == 0.0:
            cp[2 * j], cp[2 * j + 1], cm[2 * j], cm[2 * j + 1] = ca, sa, ca, sa
        else:  # cos(a ± d) = cos a cos d ∓ sin a sin d, sin(a ± d) = sin a cos d ± cos a sin d
            if abs(d) < 0.03125:  # the usual spread: Taylor series, the next terms below 1e-17 relative
                d2 = d * d
                sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
                cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)))
            else:
                cd, sd = np.cos(d), np.sin(d)
            cp[2 * j], cp[2 * j + 1] = ca * cd - sa * sd, sa * cd + ca * sd
            cm[2 * j], cm[2 * j + 1] = ca * cd + sa * sd, sa * cd - ca * sd


@njit(cache=True, fastmath=_FASTMATH, boundscheck=False, error_model="numpy", nogil=True)
def _ukf_loop(x: FloatArray, P: FloatArray, Q: FloatArray, R_imu: FloatArray, R_full: FloatArray, u: FloatArray,
              z_imu: FloatArray, z_pose: FloatArray, pose_new: NDArray[np.bool_], dt: float, m_bar: float,
              J: FloatArray, r_h: FloatArray, g: float, augmented: bool, wm0: float, wc0: float,
              lam: float, keep: NDArray[np.int64], first: int) -> FloatArray:  # pragma: no cover - jit
    """filterpy's ``predict`` then ``update`` at every sample ``first`` … N-1 of a window (arguments as
    :class:`UkfSetup`, for the window's samples; ``wm0``, ``wc0``, λ: :func:`weights`); the states ``keep``
    (N, len(keep)) (the estimator needs 9 or 10 of the 18 or 19: half the memory on a long flight). ``x`` (n,) and
    ``P`` (n, n) are the state and covariance before sample ``first``, updated in place to those after the last
    sample, so that windows run one after the other are the filter over their concatenation (:func:`run_numba`).
    ``first`` = 1 for the flight's first window, whose sample 0 is the prior itself (row 0 = ``x``); else 0.

    Merwe sigma points: x and the pairs x ± c L[:, r], r < n (c = √(n + λ), L = chol P: filterpy's rows of the upper
    factor), weighted Wm0 / Wc0 and w = 1 / (2c²) each. The unscented transform's sums Σ_i W_i (f_i - f̄)(f_i - f̄)ᵀ
    are taken pair by pair: with f± = f(x ± c L[:, r]) and f0 = f(x),

        f̄ = Wm0 f0 + w Σ_r (f+ + f-),   Σ = Σ_r a_r a_rᵀ + Σ_r b_r b_rᵀ + Wc0 e eᵀ,
        a_r = (f+ - f-) / 2c,   b_r = ((f+ + f-) / 2 - f̄) / c,   e = f0 - f̄

    (the same sums regrouped), and the cross covariance Σ_i Wc_i (χ_i - x)(ζ_i - ζ̄)ᵀ = L Hᵀ, H[:, r] = (ζ+ - ζ-) / 2c.
    b and e vanish on the rows where fx is affine (outside FX_CURVED), so only the curved rows' are summed. The hx
    rows that are states (Z_STATE) have a_r = L[s, r] and b_r = 0: their measurement moments are the predicted
    covariance's entries, and only f_imu's are summed over the sigma points — unless a sigma point's angle is half a
    turn off the mean, when every row is (the wrapped residuals then differ from ± c L).
    """
    N = u.shape[0]
    n = x.shape[0]
    NR = (n + 3) & ~3  # sigma-pair axis padded with zeros to a multiple of 4: the inner products vectorize whole
    scale = np.sqrt(n + lam)
    w = 0.5 / (n + lam)
    c0, c1 = FX_CURVED
    nk = keep.shape[0]
    out = np.empty((N, nk))
    if first == 1 and N > 0:
        for j in range(nk):
            out[0, j] = x[keep[j]]
    L = np.zeros((n, n))
    sp, sm, f0, fp, fm, xbar = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    t0, tp, tm = np.empty(6), np.empty(6), np.empty(6)
    A = np.zeros((n, NR))  # A[a, r] = a_r[a]
    B = np.zeros((c1 - c0, NR))  # B[a - c0, r] = b_r[a], the curved rows
    e = np.empty(c1 - c0)
    z, zbar, z0, ez = np.empty(12), np.empty(12), np.empty(12), np.empty(12)
    ZP, ZM = np.empty((n, 12)), np.empty((n, 12))  # hx of the pairs
    H = np.zeros((12, NR))
    Bz = np.zeros((12, NR))
    Y = np.empty((12, n))  # Pxz's columns, then Y = Pxz LS⁻ᵀ
    YT = np.empty((n, 12))
    S = np.empty((12, 12))
    LS = np.zeros((12, 12))
    nu = np.empty(12)
    for k in range(first, N):
        uk = u[k]
        # -- predict: the pairs through fx; x̄, and P̄ = Σ a aᵀ + Σ b bᵀ + Wc0 e eᵀ + Q
        _chol(P, n, L)
        _trig(x, t0)
        _fx_into(x, t0, dt, uk, m_bar, J, r_h, g, augmented, f0)
        for a in range(n):
            xbar[a] = wm0 * f0[a]
        for r in range(n):
            _sigma_pair(x, L, r, scale, t0, sp, sm, tp, tm)
            _fx_into(sp, tp, dt, uk, m_bar, J, r_h, g, augmented, fp)
            _fx_into(sm, tm, dt, uk, m_bar, J, r_h, g, augmented, fm)
            for a in range(n):
                A[a, r] = (fp[a] - fm[a]) / (2.0 * scale)
                xbar[a] += w * (fp[a] + fm[a])
            for a in range(c0, c1):
                B[a - c0, r] = 0.5 * (fp[a] + fm[a])
        for a in range(n):
            x[a] = xbar[a]
        for a in range(c0, c1):
            for r in range(n):
                B[a - c0, r] = (B[a - c0, r] - x[a]) / scale
            e[a - c0] = f0[a] - x[a]
        for a in range(n):
            Aa = A[a]
            for b in range(a, n):
                Ab = A[b]
                acc = 0.0
                for r in range(NR):
                    acc += Aa[r] * Ab[r]
                P[a, b] = acc + Q[a, b]
        for a in range(c0, c1):
            Ba = B[a - c0]
            for b in range(a, c1):
                Bb = B[b - c0]
                acc = 0.0
                for r in range(NR):
                    acc += Ba[r] * Bb[r]
                P[a, b] += acc + wc0 * e[a - c0] * e[b - c0]
        for a in range(n):
            for b in range(a + 1, n):
                P[b, a] = P[a, b]
        # -- update with the IMU, and the pose when a new one arrived (one joint update), from sigma points redrawn
        # from x̄, P̄ (filterpy 2.0)
        with_pose = pose_new[k]
        nz = 12 if with_pose else 6
        Rz = R_full if with_pose else R_imu
        for j in range(6):
            z[j] = z_imu[k, j]
        if with_pose:
            for j in range(6):
                z[6 + j] = z_pose[k, j]
        _chol(P, n, L)
        ng = 3  # rows summed over the sigma points: f_imu (the others are states), or all when an angle would wrap
        if with_pose:
            for r in range(ANGLES + 3):
                for a in range(ANGLES, ANGLES + 3):
                    if abs(scale * L[a, r]) >= np.pi:
                        ng = nz
        all_rows = ng > 6
        _trig(x, t0)
        _hx_into(x, t0, uk, m_bar, augmented, all_rows, z0)
        for j in range(ng):
            zbar[j] = wm0 * z0[j]
        for r in range(n):
            _sigma_pair(x, L, r, scale, t0, sp, sm, tp, tm)
            _hx_into(sp, tp, uk, m_bar, augmented, all_rows, ZP[r])
            _hx_into(sm, tm, uk, m_bar, augmented, all_rows, ZM[r])
            for j in range(ng):
                zbar[j] += w * (ZP[r, j] + ZM[r, j])
        for j in range(ng, nz):
            zbar[j] = x[Z_STATE[j - 3]]
        for j in range(ng):  # residuals ζ± - ζ̄ (angles wrapped) -> H, Bz and e_z
            for r in range(n):
                dp, dm = ZP[r, j] - zbar[j], ZM[r, j] - zbar[j]
                if j >= Z_ANGLES and not -np.pi <= dp < np.pi:
                    dp = _wrap(dp)
                if j >= Z_ANGLES and not -np.pi <= dm < np.pi:
                    dm = _wrap(dm)
                H[j, r] = (dp - dm) / (2.0 * scale)
                Bz[j, r] = (dp + dm) / (2.0 * scale)
            d = z0[j] - zbar[j]
            ez[j] = _wrap(d) if j >= Z_ANGLES and not -np.pi <= d < np.pi else d
        for j in range(ng):  # Pxz[:, j] = L H[j]ᵀ
            Hj = H[j]
            for a in range(n):
                La = L[a]
                acc = 0.0
                for r in range(a + 1):
                    acc += La[r] * Hj[r]
                Y[j, a] = acc
        for j in range(ng, nz):
            for a in range(n):
                Y[j, a] = P[a, Z_STATE[j - 3]]
        for i in range(nz):  # S = Pzz + R
            for j in range(i, nz):
                if j < ng:
                    acc = 0.0
                    for r in range(NR):
                        acc += H[i, r] * H[j, r] + Bz[i, r] * Bz[j, r]
                    s = acc + wc0 * ez[i] * ez[j]
                elif i < ng:
                    s = Y[i, Z_STATE[j - 3]]
                else:
                    s = P[Z_STATE[i - 3], Z_STATE[j - 3]]
                S[i, j] = s + Rz[i, j]
                S[j, i] = S[i, j]
        # K = Pxz S⁻¹ = Y LS⁻¹ with S = LS LSᵀ, Y = Pxz LS⁻ᵀ: x += Y (LS⁻¹ ν), P -= K S Kᵀ = Y Yᵀ
        _chol(S, nz, LS)
        for j in range(nz):  # forward substitution, column j of Y at a time
            Yj = Y[j]
            for c in range(j):
                l = LS[j, c]
                Yc = Y[c]
                for a in range(n):
                    Yj[a] -= l * Yc[a]
            for a in range(n):
                Yj[a] /= LS[j, j]
        for j in range(nz):  # ν' = LS⁻¹ (z - ζ̄), angles wrapped
            d = z[j] - zbar[j]
            if j >= Z_ANGLES and not -np.pi <= d < np.pi:
                d = _wrap(d)
            for c in range(j):
                d -= LS[j, c] * nu[c]
            nu[j] = d / LS[j, j]
        for j in range(nz):
            for a in range(n):
                x[a] += nu[j] * Y[j, a]
                YT[a, j] = Y[j, a]
        for a in range(n):
            Ya = YT[a]
            for b in range(a, n):
                Yb = YT[b]
                acc = 0.0
                for j in range(nz):
                    acc += Ya[j] * Yb[j]
                P[a, b] -= acc
                P[b, a] = P[a, b]
        for j in range(nk):
            out[k, j] = x[keep[j]]
    return out


@dataclass(frozen=True)
class UkfSetup:
    """Everything a run needs: prior ``x0`` (n,), ``P0``, ``Q`` (n, n), ``R_imu`` (6, 6), ``R_full`` (12, 12), the
    inputs ``u`` (N, 6) N, N·m body FRD, the measurements — ``f_imu`` (N, 3) m/s² and ``gyro`` (N, 3) rad/s body
    FRD (:attr:`z_imu`), ``position`` (N, 3) m world NED and ``euler`` (N, 3) rad ZYX (:attr:`z_pose`) —,
    ``pose_new`` (N,) and the model constants. The arrays are the flight's own (no copies of the whole flight), the
    position and the attitude made a window at a time (:class:`~ident.estimators.base.Rows`, from :func:`setup`):
    :func:`run_numba` packs them a window at a time."""

    x0: FloatArray
    P0: FloatArray
    Q: FloatArray
    R_imu: FloatArray
    R_full: FloatArray
    u: FloatArray
    f_imu: FloatArray
    gyro: FloatArray
    position: FloatArray | Rows
    euler: FloatArray | Rows
    pose_new: NDArray[np.bool_]
    dt: float
    m_bar: float
    J: FloatArray
    r_h: FloatArray
    g: float
    augmented: bool

    @property
    def n(self) -> int:
        return len(self.x0)

    def window(self, k: int) -> UkfSetup:
        """The first ``k`` samples."""

        return self.rows(0, k)

    def rows(self, a: int, b: int) -> UkfSetup:
        """Samples ``a`` … ``b``-1 (views; the prior stays the flight's)."""
        from dataclasses import replace

        return replace(self, u=self.u[a:b], f_imu=self.f_imu[a:b], gyro=self.gyro[a:b], position=self.position[a:b],
                       euler=self.euler[a:b], pose_new=self.pose_new[a:b])

    @property
    def z_imu(self) -> FloatArray:
        """(N, 6): the IMU measurement ``[f_imu, ω]`` at every sample."""
        return np.ascontiguousarray(np.hstack([self.f_imu, self.gyro]))

    @property
    def z_pose(self) -> FloatArray:
        """(N, 6): the pose measurement ``[p, φ, θ, ψ]`` at every sample (used where :attr:`pose_new`)."""
        return np.ascontiguousarray(np.hstack([self.position, self.euler]))


def setup(inp: FlightInputs, augmented: bool = False) -> UkfSetup:
    """Prior, noise and inputs of the UKF on a flight (needs ``imu``, the applied wrench and ``pose``; the first
    ``velocity`` sample, when there is one, starts ``v``)."""
    sens = inp.params.sensors
    dt, m, J = inp.dt, inp.mass, inp.inertia
    R0 = inp.first_rotation()
    try:
        v0 = inp.first_velocity
    except KeyError:
        v0 = np.zeros(3)
    F0 = R0 @ (m * inp.f_imu[0] - inp.applied[0, :3])  # world NED
    x0 = np.concatenate([inp.position_rows(0, 1)[0], v0, inp.euler_rows(0, 1)[0], inp.gyro[0],
                         F0 if not augmented else np.zeros(3), np.zeros(3), [0.0] if augmented else []])
    if augmented:  # the static vertical part over the first 0.2 s is taken as cargo: m = F_p,z / f_z (Eq. 1)
        k = max(1, min(inp.n, round(0.2 / dt)))
        with np.errstate(divide="ignore", invalid="ignore"):
            m_k = inp.applied[:k, 2] / inp.f_imu[:k, 2]
        m_k = m_k[np.isfinite(m_k)]
        x0[18] = max(0.0, float(np.median(m_k)) - m) if len(m_k) else 0.0
    wc_t, wc_r = inp.translational_cutoffs, inp.rotational_cutoffs
    sg = sens.gyro_noise_std
    # accelerometer noise as the model sees it: the residual's sample-to-sample noise (actuator lags between the
    # commanded and the acting wrench included), never below the sensor's own
    resid = m * inp.f_imu - inp.applied[:, :3]
    sa = np.maximum(sens.accel_noise_std, np.sqrt([white_var(resid[:, i]) for i in range(3)]) / m)
    q = np.concatenate([np.full(3, 1e-6 * dt) ** 2, np.full(3, 1e-4) ** 2, np.full(3, 1e-5) ** 2, np.full(3, 1e-5) ** 2,
                        (m * sa) ** 2 * (wc_t * dt) ** 2,  # F_e: the residual KF's q = r (ω_c dt)²
                        J**2 * wc_r**4 * sg**2 * dt**2,  # τ_e: the rotational KF's Butterworth tuning
                        [DM_STEP_STD**2] if augmented else []])
    p0 = np.concatenate([np.full(3, sens.position_noise_std**2), np.full(3, 0.01),
                         np.full(3, sens.attitude_noise_std**2), np.full(3, sg**2),
                         np.full(3, 100.0 if augmented else 1.0),  # F_e: (10 N)² with Δm, else (1 N)²
                         np.full(3, 1e-2 if augmented else 1.0),  # τ_e: tight with Δm (the unobservable line)
                         [DM_PRIOR_STD**2] if augmented else []])
    if augmented:  # no pitch twist at the handle (Sec. II-B: tau_ho,y ~ 0): pitch torque changes come from H_f,z
        q[16] *= 1e-6
    r_imu = np.concatenate([sa**2, np.full(3, sg**2)])
    r_full = np.concatenate([r_imu, np.full(3, sens.position_noise_std**2), np.full(3, sens.attitude_noise_std**2)])
    # the pose a window at a time (Rows): not held for the whole flight while the UKF runs (issue 12's peak)
    return UkfSetup(x0, np.diag(p0), np.diag(q), np.diag(r_imu), np.diag(r_full), inp.applied, inp.f_imu, inp.gyro,
                    Rows(inp.n, 3, inp.position_rows), Rows(inp.n, 3, inp.euler_rows), inp.pose_new, dt, m,
                    np.ascontiguousarray(J), np.ascontiguousarray(inp.handle_vector), inp.gravity, augmented)


WINDOW = 1 << 15
"""Samples per call of the compiled loop (:func:`run_numba`): its packed inputs are this long (~5 MB), not the
flight (~80 MB for 10 minutes at 1 kHz); the state and covariance carry over, so the result is the same to the bit."""


def windows(su: UkfSetup, keep: Sequence[int] | None = None,
            window: int | None = None) -> Iterator[tuple[int, FloatArray]]:
    """The compiled UKF a window at a time: ``(a, X)`` with X the states (or only ``keep``, in that order) of samples
    ``a`` … ``a + len(X)`` - 1, the state and covariance carried from window to window (the filter over the whole
    flight, to the bit, whatever ``window``: :data:`WINDOW` samples by default)."""
    window = window or WINDOW
    Wm, Wc, lam = weights(su.n)
    cols = np.asarray(range(su.n) if keep is None else keep, dtype=np.int64)
    n = len(su.u)
    x, P = np.array(su.x0, dtype=float), np.array(su.P0, dtype=float)  # carried from window to window
    for a in range(0, max(n, 1), window):
        w = su.rows(a, a + window)
        yield a, _ukf_loop(x, P, su.Q, su.R_imu, su.R_full, np.ascontiguousarray(w.u, dtype=float), w.z_imu,
                           w.z_pose, np.ascontiguousarray(w.pose_new), su.dt, su.m_bar, su.J, su.r_h, su.g,
                           su.augmented, Wm[0], Wc[0], lam, cols, 1 if a == 0 else 0)


def run_numba(su: UkfSetup, keep: Sequence[int] | None = None, window: int | None = None) -> FloatArray:
    """The compiled UKF: states (N, n), or only the states ``keep`` (N, len(keep)) in that order; ``window``
    samples per call of the loop (:data:`WINDOW`, :func:`windows`)."""
    out: FloatArray = np.empty((len(su.u), su.n if keep is None else len(keep)))
    for a, X in windows(su, keep, window):
        out[a : a + len(X)] = X
    return out


OUTPUT_STATES = (6, 7, 8, 12, 13, 14, 15, 16, 17)
"""The states the estimator's output is made of (:func:`from_states`): the attitude, F_e and τ_e (and Δm, 18)."""


def run_filterpy(su: UkfSetup) -> FloatArray:
    """filterpy's ``UnscentedKalmanFilter`` with the same model, noise and sigma points: states (N, n)."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    pts = MerweScaledSigmaPoints(su.n, alpha=ALPHA, beta=BETA, kappa=KAPPA)
    J, r_h = su.J, su.r_h

    def f(x: FloatArray, dt: float, u: FloatArray) -> FloatArray:
        return fx(x, dt, u, su.m_bar, J, r_h, su.g, su.augmented)

    def h(x: FloatArray, u: FloatArray, with_pose: bool) -> FloatArray:
        return hx(x, u, su.m_bar, su.augmented, with_pose)

    ukf = UnscentedKalmanFilter(dim_x=su.n, dim_z=6, dt=su.dt, hx=h, fx=f, points=pts, residual_z=residual_z)
    ukf.x = su.x0.copy()
    ukf.P = su.P0.copy()
    ukf.Q = su.Q.copy()
    out = np.empty((len(su.u), su.n))
    out[0] = ukf.x
    z_imu, z_pose = su.z_imu, su.z_pose  # made once (the whole flight's rows)
    for k in range(1, len(su.u)):
        ukf.predict(u=su.u[k])
        if su.pose_new[k]:
            ukf.update(np.concatenate([z_imu[k], z_pose[k]]), R=su.R_full, u=su.u[k], with_pose=True)
        else:
            ukf.update(z_imu[k], R=su.R_imu, u=su.u[k], with_pose=False)
        out[k] = ukf.x
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the loop and the model functions."""
    n = 18
    z3 = np.zeros((3, 3))
    su = UkfSetup(np.zeros(n), np.eye(n), np.eye(n) * 1e-6, np.eye(6), np.eye(12), np.zeros((3, 6)), z3, z3, z3, z3,
                  np.array([False, True, False]), 1e-3, 1.0, np.ones(3), np.zeros(3), 9.8, False)
    run_numba(su)
    x = np.zeros(19)
    fx(x, 1e-3, np.zeros(6), 1.0, np.ones(3), np.zeros(3), 9.8, True)
    hx(x, np.zeros(6), 1.0, True, True)
    run_numba(UkfSetup(**{**su.__dict__, "x0": np.zeros(19), "P0": np.eye(19), "Q": np.eye(19) * 1e-6,
                          "augmented": True}))


def ukf_estimate(inp: FlightInputs, augmented: bool = False, engine: str = "numba",
                 name: str | None = None, human_only: bool = False) -> EstimatorOutput:
    """The UKF over a flight: the external wrench (N, 6) body FRD and the human wrench (Eq. 8 without ``Δm``; the
    handle force and the yaw torque about the CoM with it). ``human_only``: the external wrench is not kept (an
    empty (0, 6) array, as :func:`ident.compare.compare_flight` keeps it with ``keep_outputs=False``; compiled engine:
    never held for the whole flight, ~27 MB less for 10 minutes at 1 kHz)."""
    if engine not in ("numba", "filterpy"):
        raise EstimatorError(f"UKF: engine must be numba or filterpy, got {engine!r}")
    inp.pose_new  # noqa: B018 - raises MissingStreamError naming 'pose' before the clock starts
    t0 = time.perf_counter()
    su = setup(inp, augmented)
    keep = OUTPUT_STATES + ((18,) if augmented else ())
    if engine == "filterpy":
        X = run_filterpy(su)[:, list(keep)]
        n_states = su.n
        del su
        seconds = time.perf_counter() - t0
        out = from_states(inp, X, augmented, seconds, name or ("ukf-dm" if augmented else "ukf"), engine, n_states)
        return replace(out, wrench=np.empty((0, 6))) if human_only else out
    # the compiled loop's states turned into the output a window at a time: no (N, 9) state history of the whole
    # flight beside the output (~43 MB for 10 minutes at 1 kHz; the review's peak memory, issue 12)
    N = len(su.u)
    wrench, human = np.empty((0 if human_only else N, 6)), np.empty((N, 4))
    dm = np.empty(N) if augmented else None
    for a, X in windows(su, keep):
        _outputs_into(inp, X, augmented, np.empty((len(X), 6)) if human_only else wrench[a : a + len(X)],
                      human[a : a + len(X)], None if dm is None else dm[a : a + len(X)])
    n_states = su.n
    del su
    seconds = time.perf_counter() - t0
    return EstimatorOutput(name or ("ukf-dm" if augmented else "ukf"), inp.t_ns, wrench, human, seconds,
                           {} if dm is None else {"delta_m_kg": dm},
                           notes={"engine": engine, "augmented": augmented, "states": n_states})


def _outputs_into(inp: FlightInputs, X: FloatArray, augmented: bool, wrench: FloatArray, human: FloatArray,
                  dm: FloatArray | None) -> None:
    """The estimator's output of the states :data:`OUTPUT_STATES` ``X`` (n, 9; with Δm (n, 10)) of n samples, into
    ``wrench`` (n, 6) N, N·m body FRD, ``human`` (n, 4) and ``dm`` (n,) kg (as :func:`from_states`)."""
    from replay.rotations import matrix_from_euler

    F_b = wrench[:, 0:3]
    for a in range(0, len(X), 8192):  # in pieces: no (n, 3, 3) rotation of the whole window
        R = matrix_from_euler(X[a : a + 8192, 0:3])
        F_b[a : a + 8192] = np.einsum("nji,nj->ni", R, X[a : a + 8192, 3:6])  # Rᵀ F_e, body FRD
    tau = wrench[:, 3:6]
    tau[:] = X[:, 6:9]
    if augmented:
        tau += np.cross(inp.handle_vector, F_b)  # Eq. (2): τ_e + (ᴮp_h - ᴮp_c) × H_f
        human[:, 0:3] = F_b
        human[:, 3] = tau[:, 2]
        if dm is not None:
            dm[:] = X[:, 9]
    else:
        human[:] = phri_wrench(F_b, tau, inp.handle_arm)  # Eq. (8)


def from_states(inp: FlightInputs, X: FloatArray, augmented: bool, seconds: float, name: str,
                engine: str, n_states: int) -> EstimatorOutput:
    """Turn the UKF states :data:`OUTPUT_STATES` (N, 9; with Δm (N, 10)) into the estimator output."""
    from replay.rotations import matrix_from_euler

    F_b = np.empty((len(X), 3))
    for a in range(0, len(X), 8192):  # in pieces: no (N, 3, 3) rotation of the whole flight (~43 MB for 10 min)
        R = matrix_from_euler(X[a : a + 8192, 0:3])
        F_b[a : a + 8192] = np.einsum("nji,nj->ni", R, X[a : a + 8192, 3:6])  # Rᵀ F_e, body FRD
    tau = X[:, 6:9]
    extra: dict[str, FloatArray] = {}
    if augmented:
        tau = tau + np.cross(inp.handle_vector, F_b)  # Eq. (2): τ_e + (ᴮp_h - ᴮp_c) × H_f
        human = np.column_stack([F_b, tau[:, 2]])
        extra["delta_m_kg"] = X[:, 9].copy()
    else:
        human = phri_wrench(F_b, tau, inp.handle_arm)  # Eq. (8)
    return EstimatorOutput(name, inp.t_ns, np.hstack([F_b, tau]), human, seconds, extra,
                           notes={"engine": engine, "augmented": augmented, "states": n_states})
