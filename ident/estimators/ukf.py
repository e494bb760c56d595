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
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from replay.blocks.wrench import phri_wrench

from .base import EstimatorError, EstimatorOutput, FlightInputs
from .kf import white_var

FloatArray = NDArray[np.float64]
ALPHA, BETA, KAPPA = 1.0, 2.0, 0.0
DM_STEP_STD = 1e-2  # kg per step: the Δm random walk (0.32 kg/√s)
DM_PRIOR_STD = 0.3  # kg: the sigma points spread it by sqrt(n), which must keep m̄ + Δm > 0


@njit(cache=True, fastmath=True, inline="always")
def _trig(x: FloatArray, out: FloatArray) -> None:  # pragma: no cover - jit
    """cos φ, sin φ, cos θ, sin θ, cos ψ, sin ψ of the state's Euler angles into ``out`` (6,)."""
    out[0], out[1], out[2], out[3] = np.cos(x[6]), np.sin(x[6]), np.cos(x[7]), np.sin(x[7])
    out[4], out[5] = np.cos(x[8]), np.sin(x[8])


@njit(cache=True, fastmath=True, inline="always")
def _rot(c: FloatArray) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float,
                                 float, float]:  # pragma: no cover - jit
    """G_R_B = Rz(ψ) Ry(θ) Rx(φ) (as ``replay.rotations.matrix_from_euler``) from :func:`_trig`'s ``c``, row by
    row, then cos φ, sin φ, cos θ, sin θ."""
    cf, sf, ct, st, cp, sp = c[0], c[1], c[2], c[3], c[4], c[5]
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf, cf, sf, ct, st, 0.0)


@njit(cache=True, fastmath=True)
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


@njit(cache=True, fastmath=True)
def _hx_into(x: FloatArray, c: FloatArray, u: FloatArray, m_bar: float, augmented: bool, with_pose: bool,
             z: FloatArray) -> None:  # pragma: no cover - jit
    r00, r01, r02, r10, r11, r12, r20, r21, r22, _, _, _, _, _ = _rot(c)
    m = m_bar + x[18] if augmented else m_bar
    z[0] = (u[0] + r00 * x[12] + r10 * x[13] + r20 * x[14]) / m  # f_imu = (F_p + Rᵀ F_e) / m
    z[1] = (u[1] + r01 * x[12] + r11 * x[13] + r21 * x[14]) / m
    z[2] = (u[2] + r02 * x[12] + r12 * x[13] + r22 * x[14]) / m
    for i in range(3):
        z[3 + i] = x[9 + i]
    if with_pose:
        for i in range(3):
            z[6 + i] = x[i]
            z[9 + i] = x[6 + i]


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
        y[9:] = (y[9:] + np.pi) % (2.0 * np.pi) - np.pi
    return y


def weights(n: int) -> tuple[FloatArray, FloatArray, float]:
    """Merwe scaled weights (Wm, Wc) and λ, as ``filterpy.kalman.MerweScaledSigmaPoints``."""
    lam = ALPHA**2 * (n + KAPPA) - n
    c = 0.5 / (n + lam)
    Wm, Wc = np.full(2 * n + 1, c), np.full(2 * n + 1, c)
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - ALPHA**2 + BETA)
    return Wm, Wc, lam


@njit(cache=True, fastmath=True)
def _chol(A: FloatArray, n: int, L: FloatArray) -> None:  # pragma: no cover - jit
    """Lower Cholesky factor of A[:n, :n] into L[:n, :n] (A = L Lᵀ)."""
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if d <= 0.0:
            raise ValueError("UKF covariance lost positive definiteness")
        ljj = np.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / ljj
        for i in range(j):
            L[i, j] = 0.0


@njit(cache=True, fastmath=True)
def _sigmas_into(x: FloatArray, P: FloatArray, scale: float, L: FloatArray, s: FloatArray) -> None:  # pragma: no cover
    """Sigma points x, x ± sqrt(n + λ) columns of chol(P) (filterpy's upper factor's rows)."""
    n = x.shape[0]
    _chol(P, n, L)
    for i in range(n):
        s[0, i] = x[i]
    for k in range(n):
        for i in range(n):
            d = scale * L[i, k]
            s[k + 1, i] = x[i] + d
            s[n + k + 1, i] = x[i] - d


@njit(cache=True, fastmath=True, nogil=True)
def _ukf_loop(x0: FloatArray, P0: FloatArray, Q: FloatArray, R_imu: FloatArray, R_full: FloatArray, u: FloatArray,
              z_imu: FloatArray, z_pose: FloatArray, pose_new: NDArray[np.bool_], dt: float, m_bar: float,
              J: FloatArray, r_h: FloatArray, g: float, augmented: bool, Wm: FloatArray, Wc: FloatArray,
              lam: float) -> FloatArray:  # pragma: no cover - jit
    N = u.shape[0]
    n = x0.shape[0]
    ns = 2 * n + 1
    scale = np.sqrt(n + lam)
    out = np.empty((N, n))
    x = x0.copy()
    P = P0.copy()
    out[0] = x
    s = np.empty((ns, n))
    sf = np.empty((ns, n))
    L = np.zeros((n, n))
    D = np.empty((n, ns))  # deviations, one row per state (contiguous over the sigma points)
    WD = np.empty((n, ns))
    sh = np.empty((ns, 12))
    Dz = np.empty((12, ns))
    S = np.empty((12, 12))
    LS = np.zeros((12, 12))
    Pxz = np.empty((n, 12))
    K = np.empty((n, 12))
    z = np.empty(12)
    zp = np.empty(12)
    tmp = np.empty(12)
    trg0 = np.empty(6)
    trg = np.empty(6)
    for k in range(1, N):
        # -- predict: sigma points through fx, unscented transform (Q added), sigma points redrawn (filterpy 2.0)
        _sigmas_into(x, P, scale, L, s)
        _trig(x, trg0)  # sigma points of the factor's columns >= 9 keep the mean's angles exactly (L[i, j] = 0, i < j)
        for i in range(ns):
            if s[i, 6] == x[6] and s[i, 7] == x[7] and s[i, 8] == x[8]:
                _fx_into(s[i], trg0, dt, u[k], m_bar, J, r_h, g, augmented, sf[i])
            else:
                _trig(s[i], trg)
                _fx_into(s[i], trg, dt, u[k], m_bar, J, r_h, g, augmented, sf[i])
        for a in range(n):
            acc = 0.0
            for i in range(ns):
                acc += Wm[i] * sf[i, a]
            x[a] = acc
        for a in range(n):
            for i in range(ns):
                D[a, i] = sf[i, a] - x[a]
                WD[a, i] = Wc[i] * D[a, i]
        for a in range(n):
            for b in range(a, n):
                acc = 0.0
                for i in range(ns):
                    acc += WD[a, i] * D[b, i]
                P[a, b] = acc + Q[a, b]
                P[b, a] = P[a, b]
        _sigmas_into(x, P, scale, L, s)
        # -- update with the IMU, and the pose when a new one arrived (one joint update)
        with_pose = pose_new[k]
        nz = 12 if with_pose else 6
        for j in range(6):
            z[j] = z_imu[k, j]
        if with_pose:
            for j in range(6):
                z[6 + j] = z_pose[k, j]
        _trig(x, trg0)
        for i in range(ns):
            if s[i, 6] == x[6] and s[i, 7] == x[7] and s[i, 8] == x[8]:
                _hx_into(s[i], trg0, u[k], m_bar, augmented, with_pose, sh[i])
            else:
                _trig(s[i], trg)
                _hx_into(s[i], trg, u[k], m_bar, augmented, with_pose, sh[i])
        for j in range(nz):
            acc = 0.0
            for i in range(ns):
                acc += Wm[i] * sh[i, j]
            zp[j] = acc
        for j in range(nz):
            for i in range(ns):
                d = sh[i, j] - zp[j]
                Dz[j, i] = _wrap(d) if j >= 9 else d
        for a in range(n):
            for i in range(ns):
                WD[a, i] = Wc[i] * (s[i, a] - x[a])
        for a in range(nz):
            for b in range(a, nz):
                acc = 0.0
                for i in range(ns):
                    acc += Wc[i] * Dz[a, i] * Dz[b, i]
                S[a, b] = acc + (R_full[a, b] if with_pose else R_imu[a, b])
                S[b, a] = S[a, b]
        for a in range(n):
            for b in range(nz):
                acc = 0.0
                for i in range(ns):
                    acc += WD[a, i] * Dz[b, i]
                Pxz[a, b] = acc
        # K = Pxz S⁻¹ through the Cholesky factor of S (row by row: S Kᵀ_row = Pxz_row)
        _chol(S, nz, LS)
        for a in range(n):
            for j in range(nz):  # forward: L y = b
                v = Pxz[a, j]
                for c in range(j):
                    v -= LS[j, c] * tmp[c]
                tmp[j] = v / LS[j, j]
            for j in range(nz - 1, -1, -1):  # back: Lᵀ k = y
                v = tmp[j]
                for c in range(j + 1, nz):
                    v -= LS[c, j] * K[a, c]
                K[a, j] = v / LS[j, j]
        for j in range(nz):
            d = z[j] - zp[j]
            tmp[j] = _wrap(d) if j >= 9 else d
        for a in range(n):
            acc = 0.0
            for j in range(nz):
                acc += K[a, j] * tmp[j]
            x[a] += acc
        for a in range(n):  # P -= K S Kᵀ = K Pxzᵀ
            for b in range(a, n):
                acc = 0.0
                for j in range(nz):
                    acc += K[a, j] * Pxz[b, j]
                P[a, b] -= acc
                if b != a:
                    P[b, a] = P[a, b]
        out[k] = x
    return out


@dataclass(frozen=True)
class UkfSetup:
    """Everything a run needs: prior ``x0`` (n,), ``P0``, ``Q`` (n, n), ``R_imu`` (6, 6), ``R_full`` (12, 12), the
    inputs ``u`` (N, 6), measurements ``z_imu`` (N, 6), ``z_pose`` (N, 6), ``pose_new`` (N,) and the model
    constants."""

    x0: FloatArray
    P0: FloatArray
    Q: FloatArray
    R_imu: FloatArray
    R_full: FloatArray
    u: FloatArray
    z_imu: FloatArray
    z_pose: FloatArray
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
        from dataclasses import replace

        return replace(self, u=self.u[:k], z_imu=self.z_imu[:k], z_pose=self.z_pose[:k], pose_new=self.pose_new[:k])


def setup(inp: FlightInputs, augmented: bool = False) -> UkfSetup:
    """Prior, noise and inputs of the UKF on a flight (needs ``imu``, the applied wrench and ``pose``; the first
    ``velocity`` sample, when there is one, starts ``v``)."""
    sens = inp.params.sensors
    dt, m, J = inp.dt, inp.mass, inp.inertia
    R0 = inp.rotation[0]
    try:
        v0 = inp.velocity[0]
    except KeyError:
        v0 = np.zeros(3)
    F0 = R0 @ (m * inp.f_imu[0] - inp.applied[0, :3])  # world NED
    x0 = np.concatenate([inp.position[0], v0, inp.euler[0], inp.gyro[0], F0 if not augmented else np.zeros(3),
                         np.zeros(3), [0.0] if augmented else []])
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
    return UkfSetup(x0, np.diag(p0), np.diag(q), np.diag(r_imu), np.diag(r_full), np.ascontiguousarray(inp.applied),
                    np.ascontiguousarray(np.hstack([inp.f_imu, inp.gyro])),
                    np.ascontiguousarray(np.hstack([inp.position, inp.euler])), np.ascontiguousarray(inp.pose_new),
                    dt, m, np.ascontiguousarray(J), np.ascontiguousarray(inp.handle_vector), inp.gravity, augmented)


def run_numba(su: UkfSetup) -> FloatArray:
    """The compiled UKF: states (N, n)."""
    Wm, Wc, lam = weights(su.n)
    out: FloatArray = _ukf_loop(su.x0, su.P0, su.Q, su.R_imu, su.R_full, su.u, su.z_imu, su.z_pose, su.pose_new,
                                su.dt, su.m_bar, su.J, su.r_h, su.g, su.augmented, Wm, Wc, lam)
    return out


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
    for k in range(1, len(su.u)):
        ukf.predict(u=su.u[k])
        if su.pose_new[k]:
            ukf.update(np.concatenate([su.z_imu[k], su.z_pose[k]]), R=su.R_full, u=su.u[k], with_pose=True)
        else:
            ukf.update(su.z_imu[k], R=su.R_imu, u=su.u[k], with_pose=False)
        out[k] = ukf.x
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the loop and the model functions."""
    n = 18
    su = UkfSetup(np.zeros(n), np.eye(n), np.eye(n) * 1e-6, np.eye(6), np.eye(12), np.zeros((3, 6)), np.zeros((3, 6)),
                  np.zeros((3, 6)), np.array([False, True, False]), 1e-3, 1.0, np.ones(3), np.zeros(3), 9.8, False)
    run_numba(su)
    x = np.zeros(19)
    fx(x, 1e-3, np.zeros(6), 1.0, np.ones(3), np.zeros(3), 9.8, True)
    hx(x, np.zeros(6), 1.0, True, True)
    run_numba(UkfSetup(**{**su.__dict__, "x0": np.zeros(19), "P0": np.eye(19), "Q": np.eye(19) * 1e-6,
                          "augmented": True}))


def ukf_estimate(inp: FlightInputs, augmented: bool = False, engine: str = "numba",
                 name: str | None = None) -> EstimatorOutput:
    """The UKF over a flight: the external wrench (N, 6) body FRD and the human wrench (Eq. 8 without ``Δm``; the
    handle force and the yaw torque about the CoM with it)."""
    if engine not in ("numba", "filterpy"):
        raise EstimatorError(f"UKF: engine must be numba or filterpy, got {engine!r}")
    inp.rotation  # noqa: B018 - raises MissingStreamError naming 'pose' before the clock starts
    t0 = time.perf_counter()
    su = setup(inp, augmented)
    X = run_numba(su) if engine == "numba" else run_filterpy(su)
    del su  # its input copies (~60 MB on a 10-minute 1 kHz flight) before the states become wrenches
    seconds = time.perf_counter() - t0
    return from_states(inp, X, augmented, seconds, name or ("ukf-dm" if augmented else "ukf"), engine)


def from_states(inp: FlightInputs, X: FloatArray, augmented: bool, seconds: float, name: str,
                engine: str) -> EstimatorOutput:
    """Turn UKF states (N, n) into the estimator output."""
    from replay.rotations import matrix_from_euler

    F_b = np.empty((len(X), 3))
    for a in range(0, len(X), 8192):  # in pieces: no (N, 3, 3) rotation of the whole flight (~43 MB for 10 min)
        R = matrix_from_euler(X[a : a + 8192, 6:9])
        F_b[a : a + 8192] = np.einsum("nji,nj->ni", R, X[a : a + 8192, 12:15])  # Rᵀ F_e, body FRD
    tau = X[:, 15:18]
    extra: dict[str, FloatArray] = {}
    if augmented:
        tau = tau + np.cross(inp.handle_vector, F_b)  # Eq. (2): τ_e + (ᴮp_h - ᴮp_c) × H_f
        human = np.column_stack([F_b, tau[:, 2]])
        extra["delta_m_kg"] = X[:, 18].copy()
    else:
        human = phri_wrench(F_b, tau, inp.handle_arm)  # Eq. (8)
    return EstimatorOutput(name, inp.t_ns, np.hstack([F_b, tau]), human, seconds, extra,
                           notes={"engine": engine, "augmented": augmented, "states": X.shape[1]})
