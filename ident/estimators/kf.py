"""Per-axis linear Kalman filters of the external wrench: state ``[v, F_e]`` with a random-walk ``F_e``, and the
rotational twin ``[omega, tau_e]``.

Model of one axis (explicit Euler at the IMU interval ``dt``; Eq. (1)-(2) with the nominal m̄, J̄)::

    v_k   = v_{k-1} + dt/m̄ (u_{k-1} + F_{k-1})        F_k = F_{k-1} + w_k,  w ~ N(0, q)
    z_k   = H x_k + n_k,                               n ~ N(0, r)

Two measurement forms of the translational filter:

* ``residual`` (body FRD, per body axis): ``z = m̄ f_imu - F_applied`` measures ``F_e`` directly (``H = [0, 1]``),
  ``u = F_applied``; ``v`` is then the integrated modelled specific force and is not observed (it does not affect the
  ``F_e`` estimate). This form is the DOB's own residual (Fig. 3a).
* ``velocity`` (world NED, per world axis): ``z`` = the ``velocity`` stream held onto the IMU stamps (``H = [1, 0]``),
  ``u = R F_applied + m̄ g e_z`` (N, world NED); ``F_e`` (world) is rotated into the body with the pose attitude.

Rotational twin (body FRD, per body axis): ``J̄ omega_k = J̄ omega_{k-1} + dt (T_applied - omega x J̄ omega + tau_e)``
(the gyroscopic term is an input computed from the gyro), ``z = omega`` from the gyro.

Two tunings (``q``, ``r`` per axis):

* ``dob`` — the DOB's bandwidth ω_c (``dob.*.cutoff``). Residual form: ``q = r (ω_c dt)²``, the discrete form of
  ``q = r ω_c²`` (continuous PSDs): a first-order low-pass at ω_c, like ``Q_t``. Velocity form and rotational twin:
  ``q = m̄² ω_c⁴ r dt²`` (``J̄²`` for rotation): the steady-state filter's poles are a Butterworth pair at ω_c (like
  the second-order ``Q_r``). ``r`` from the profile's sensor noise (``sensors.*_noise_std``; the held velocity's ``r``
  is scaled by the hold factor IMU rate / velocity rate so that repeated samples are not over-trusted).
* ``noise`` — the flight's own noise levels: ``r`` from the measurement's sample-to-sample noise (robust MAD of first
  differences for the residual, of second differences for the velocity stream's own samples and the gyro), then
  ``q`` by maximum likelihood of the steady-state filter's innovations on the flight's first 60 s (``r`` held; a
  bounded 1-D search over log10(q/r)).

Engines: ``filterpy`` (``filterpy.kalman.KalmanFilter`` stepped per sample; the reference) and ``fast`` (the
steady-state gain from ``scipy.linalg.solve_discrete_are`` applied with ``scipy.signal.lfilter``); they agree once
the filterpy covariance has converged (tests: <= 1e-9 N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from replay.blocks.wrench import phri_wrench

from .base import EstimatorError, EstimatorOutput, FlightInputs, to_body, to_world

FloatArray = NDArray[np.float64]
FORMS = ("residual", "velocity")
TUNINGS = ("dob", "noise")
FIT_S = 60.0  # s, the stretch of flight the noise tuning fits q on


@dataclass(frozen=True)
class AxisModel:
    """One axis: ``x_k = A x_{k-1} + B u_{k-1}``, ``z_k = H x_k``; ``A`` (2, 2), ``B`` (2,), ``H`` (2,), process
    covariance ``Q`` (2, 2) and measurement variance ``r`` per step. ``H = [0, 1]`` is the residual form."""

    A: FloatArray
    B: FloatArray
    H: FloatArray
    Q: FloatArray
    r: float

    @classmethod
    def make(cls, dt: float, inertia: float, q: float, r: float, measure_rate: bool) -> AxisModel:
        """``inertia``: m̄ (kg) or J̄ (kg·m²); ``q``: F_e / tau_e random-walk variance per step; ``r`` per step;
        ``measure_rate``: z = v (or omega) when True, z = the disturbance residual when False."""
        A = np.array([[1.0, dt / inertia], [0.0, 1.0]])
        B = np.array([dt / inertia, 0.0])
        H = np.array([1.0, 0.0]) if measure_rate else np.array([0.0, 1.0])
        return cls(A, B, H, np.diag([0.0, q]), float(r))

    @property
    def residual_form(self) -> bool:
        return bool(self.H[0] == 0.0)


# -- engines ------------------------------------------------------------------------------------------------------


def run_filterpy(model: AxisModel, u: FloatArray, z: FloatArray, x0: FloatArray, P0: FloatArray) -> FloatArray:
    """filterpy's ``KalmanFilter`` over one axis: ``u`` (N,), ``z`` (N,) -> filtered states (N, 2).

    Step k: predict with ``u[k-1]`` (none at k = 0), update with ``z[k]``; ``x0`` (2,), ``P0`` (2, 2) the prior of
    the first sample."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.F = model.A.copy()
    kf.B = model.B.reshape(2, 1).copy()
    kf.H = model.H.reshape(1, 2).copy()
    kf.Q = model.Q.copy()
    kf.R = np.array([[model.r]])
    kf.x = np.asarray(x0, dtype=float).reshape(2, 1).copy()
    kf.P = np.asarray(P0, dtype=float).copy()
    out = np.empty((len(z), 2))
    for k in range(len(z)):
        if k:
            kf.predict(u=np.array([[u[k - 1]]]))
        kf.update(np.array([[z[k]]]))
        out[k] = kf.x[:, 0]
    return out


def steady_state(model: AxisModel) -> tuple[FloatArray, float]:
    """Kalman gain (2,) of the converged filter and its innovation variance ``S`` (``solve_discrete_are`` on the
    prior covariance). In the residual form ``v`` is not observable; the gain is that of the observable ``F_e`` part
    (``K_v`` = 0, ``v`` not estimated)."""
    if model.residual_form:
        p = linalg.solve_discrete_are(np.array([[1.0]]), np.array([[1.0]]), model.Q[1:, 1:], np.array([[model.r]]))
        S = float(p[0, 0]) + model.r
        return np.array([0.0, float(p[0, 0]) / S]), S
    P = linalg.solve_discrete_are(model.A.T, model.H.reshape(2, 1), model.Q, np.array([[model.r]]))
    S = float(model.H @ P @ model.H) + model.r
    K: FloatArray = P @ model.H / S  # K = P⁻ Hᵀ (H P⁻ Hᵀ + r)⁻¹
    return K, S


def steady_state_gain(model: AxisModel) -> FloatArray:
    """(2,) the steady-state Kalman gain (see :func:`steady_state`)."""
    return steady_state(model)[0]


def run_steady(model: AxisModel, u: FloatArray, z: FloatArray, x0: FloatArray, *, states: bool = False) -> FloatArray:
    """The steady-state filter over one axis with ``lfilter``: ``u`` (N,), ``z`` (N,) -> ``F_e`` estimates (N,), or
    with ``states`` the filtered states (N, 2) (``v`` is NaN in the residual form).

    Filtered state ``s_k = Φ s_{k-1} + Γ u_{k-1} + K z_k`` with ``Φ = (I - K H) A``, ``Γ = (I - K H) B``; ``x0`` is
    the prior of the first sample (as in :func:`run_filterpy`)."""
    K = steady_state_gain(model)
    z = np.asarray(z, dtype=float)
    if model.residual_form:  # F_k = (1 - K) F_{k-1} + K z_k, F_{-1} = x0[1]
        kf = float(K[1])
        y, _ = signal.lfilter([kf], [1.0, -(1.0 - kf)], z, zi=[(1.0 - kf) * float(x0[1])])
        f: FloatArray = np.asarray(y)
        return np.column_stack([np.full(len(f), np.nan), f]) if states else f
    IKH = np.eye(2) - np.outer(K, model.H)
    Phi, Gam = IKH @ model.A, IKH @ model.B
    rows = (0, 1) if states else (1,)
    u_shift = np.concatenate([[0.0], np.asarray(u, dtype=float)[:-1]])
    xi0 = np.linalg.solve(model.A, np.asarray(x0, dtype=float))  # s_{-1}: its prediction is x0
    impulse = np.zeros(len(z) + 1)
    impulse[0] = 1.0
    out = np.zeros((len(z), len(rows)))
    for col, row in enumerate(rows):
        C = Phi[row : row + 1, :]  # y_k = e^T s_k = e^T (Φ ξ_k + Γ ũ_k + K z_k), ξ_k = s_{k-1}, ũ_k = u_{k-1}
        D = np.array([[Gam[row], K[row]]])
        for i, x in enumerate((u_shift, z)):
            num, den = signal.ss2tf(Phi, np.column_stack([Gam, K]), C, D, input=i)
            out[:, col] += signal.lfilter(num[0], den, x)
        num, den = signal.ss2tf(Phi, xi0.reshape(2, 1), C, np.zeros((1, 1)))
        out[:, col] += signal.lfilter(num[0], den, impulse)[1:]  # free response C Φ^k ξ_0
    return out if states else out[:, 0]


def innovation_nll(model: AxisModel, u: FloatArray, z: FloatArray, x0: FloatArray) -> float:
    """Mean negative log-likelihood of the steady-state filter's innovations ``z_k - H x_{k|k-1}`` over (N,)."""
    _, S = steady_state(model)
    s = run_steady(model, u, z, x0, states=True)
    if model.residual_form:
        e = z[1:] - s[:-1, 1]
    else:
        prior = s[:-1] @ model.A.T + np.outer(u[:-1], model.B)
        e = z[1:] - prior @ model.H
    return float(np.mean(e**2) / S + np.log(S))


def fit_q(model: AxisModel, u: FloatArray, z: FloatArray, x0: FloatArray, max_samples: int) -> float:
    """The random-walk variance ``q`` (per step) that maximises the innovation likelihood on the first
    ``max_samples`` samples, ``r`` held: a bounded search over log10(q/r) in [-14, 2]."""
    from scipy.optimize import minimize_scalar

    n = min(len(z), max_samples)
    uu, zz = u[:n], z[:n]

    def cost(lg: float) -> float:
        m = AxisModel(model.A, model.B, model.H, np.diag([0.0, model.r * 10.0**lg]), model.r)
        return innovation_nll(m, uu, zz, x0)

    res = minimize_scalar(cost, bounds=(-14.0, 2.0), method="bounded", options={"xatol": 0.05})
    return float(model.r * 10.0 ** float(res.x))


# -- noise levels of a flight --------------------------------------------------------------------------------------


def _mad_var(d: FloatArray) -> float:
    d = d[np.isfinite(d)]
    if len(d) < 3:
        return float("nan")
    return float((1.4826 * np.median(np.abs(d - np.median(d)))) ** 2)


def white_var(x: FloatArray, order: int = 1) -> float:
    """Variance of the white noise on ``x`` (N,) from its ``order``-th differences (robust; var(Δx) = 2σ²,
    var(Δ²x) = 6σ²)."""
    return _mad_var(np.diff(x, n=order)) / (2.0 if order == 1 else 6.0)


# -- the estimator ---------------------------------------------------------------------------------------------------


def _translational(inp: FlightInputs, form: str, tuning: str) -> tuple[list[AxisModel], FloatArray, FloatArray]:
    """Per-axis models, inputs ``u`` (N, 3) N and measurements ``z`` (N, 3) of the translational filter (body FRD
    for the residual form, world NED for the velocity form)."""
    dt, m = inp.dt, inp.mass
    F_p = inp.applied[:, :3]
    resid = m * inp.f_imu - F_p  # the DOB's residual m̄ f_imu - F_applied, N body FRD (Fig. 3a)
    if form == "residual":
        u, z = F_p, resid
    else:
        u = to_world(inp.rotation, F_p)
        u[:, 2] += m * inp.gravity  # R F_p + m̄ g e_z, world NED (Eq. 1)
        z = inp.velocity
        hold_factor = max(1.0, 1.0 / (dt * inp.velocity_rate_hz))
    models = []
    for i in range(3):
        wc = float(inp.translational_cutoffs[i])
        if tuning == "dob":
            if form == "residual":
                r = (m * inp.params.sensors.accel_noise_std) ** 2
                q = r * (wc * dt) ** 2  # q = r ω_c² (continuous PSDs), per step
            else:
                r = inp.params.sensors.velocity_noise_std**2 * hold_factor
                q = m**2 * wc**4 * r * dt**2  # Butterworth pair at ω_c
            models.append(AxisModel.make(dt, m, q, r, form == "velocity"))
        else:
            r = white_var(resid[:, i]) if form == "residual" else white_var(inp.velocity_samples[:, i], 2) * hold_factor
            models.append(_fitted(AxisModel.make(dt, m, 0.0, max(r, 1e-18), form == "velocity"), u[:, i], z[:, i],
                                  float(resid[0, i]), inp))
    return models, u, z


def _fitted(model: AxisModel, u: FloatArray, z: FloatArray, d0: float, inp: FlightInputs) -> AxisModel:
    x0, _ = initial_state(model, float(z[0]), d0)
    q = fit_q(model, u, z, x0, round(FIT_S / inp.dt))
    return AxisModel(model.A, model.B, model.H, np.diag([0.0, q]), model.r)


def _rotational(inp: FlightInputs, tuning: str) -> tuple[list[AxisModel], FloatArray, FloatArray]:
    """Per-axis models, inputs ``u`` (N, 3) N·m and gyro measurements (N, 3) rad/s of the rotational twin."""
    dt, J = inp.dt, inp.inertia
    w = inp.gyro
    u = inp.applied[:, 3:] - np.cross(w, J * w)  # T_applied - omega x J̄ omega, N·m body FRD (Eq. 1)
    models = []
    for j in range(3):
        wc = float(inp.rotational_cutoffs[j])
        if tuning == "dob":
            r = inp.params.sensors.gyro_noise_std**2
            q = J[j] ** 2 * wc**4 * r * dt**2  # Butterworth pair at ω_c, like Q_r
            models.append(AxisModel.make(dt, float(J[j]), q, r, True))
        else:
            base = AxisModel.make(dt, float(J[j]), 0.0, max(white_var(w[:, j], 2), 1e-18), True)
            models.append(_fitted(base, u[:, j], w[:, j], 0.0, inp))
    return models, u, w


def initial_state(model: AxisModel, z0: float, d0: float) -> tuple[FloatArray, FloatArray]:
    """Prior of the first sample: ``[z0, d0]`` (rate form) or ``[0, z0]`` (residual form) and its covariance."""
    if model.residual_form:
        return np.array([0.0, z0]), np.diag([1.0, model.r])
    return np.array([z0, d0]), np.diag([model.r, 100.0])


def kf_estimate(inp: FlightInputs, form: str = "residual", tuning: str = "dob", engine: str = "fast",
                name: str | None = None) -> EstimatorOutput:
    """The linear KF pair (translational ``form`` + rotational twin) over a flight.

    Returns the external wrench ``[E_f, E_t]`` (N, 6) body FRD and the human wrench through Eq. (8) (the vertical
    force from the pitch torque, like the DOB)."""
    import time

    if form not in FORMS or tuning not in TUNINGS or engine not in ("fast", "filterpy"):
        raise EstimatorError(f"KF: form must be one of {FORMS}, tuning one of {TUNINGS}, engine fast|filterpy; got "
                             f"{form!r}, {tuning!r}, {engine!r}")
    t0 = time.perf_counter()  # the tuning is part of the estimator's cost
    tm, tu, tz = _translational(inp, form, tuning)
    rm, ru, rz = _rotational(inp, tuning)
    resid0 = inp.mass * inp.f_imu[0] - inp.applied[0, :3]
    d0_t = resid0 if form == "residual" else to_world(inp.rotation[:1], resid0[None, :])[0]
    d0_r = np.zeros(3)
    W = np.empty((inp.n, 6))  # [E_f, E_t]: the filters write into it (no stacked copy of the whole flight)
    F, T = W[:, :3], W[:, 3:]
    for est, models, u, z, d0 in ((F, tm, tu, tz, d0_t), (T, rm, ru, rz, d0_r)):
        for i, mdl in enumerate(models):
            x0, P0 = initial_state(mdl, float(z[0, i]), float(d0[i]))
            if engine == "fast":
                est[:, i] = run_steady(mdl, u[:, i], z[:, i], x0)
            else:
                est[:, i] = run_filterpy(mdl, u[:, i], z[:, i], x0, P0)[:, 1]
    if form != "residual":
        F[:] = to_body(inp.rotation, F)  # the velocity form's force is world NED
    seconds = time.perf_counter() - t0
    human = phri_wrench(F, T, inp.handle_arm)  # Eq. (8)
    notes: dict[str, object] = {"form": form, "tuning": tuning, "engine": engine,
             "q_translational": [float(m.Q[1, 1]) for m in tm], "r_translational": [m.r for m in tm],
             "q_rotational": [float(m.Q[1, 1]) for m in rm], "r_rotational": [m.r for m in rm]}
    return EstimatorOutput(name or f"kf-{form[:3]}-{tuning}", inp.t_ns, W, human, seconds,
                           notes=notes)
