"""Momentum-based external wrench observer (Tomić, Ott & Haddadin; the form used on multirotors).

With the generalized momentum ``p`` and the known forces ``u`` acting on it, the observer is a first-order low-pass
of the external wrench with gain ``K_I`` (rad/s)::

    ŵ_k = K_I [ p_k - p_0 - Σ_{j=1..k} dt (u_j + ŵ_{j-1}) ]          (Tomić et al.: ŵ = K_I [p - p₀ - ∫(u + ŵ) dt])

Translational part, world NED: ``p = m̄ v`` from the ``velocity`` stream held onto the IMU stamps,
``u = R F_applied + m̄ g e_z`` (Eq. 1; the pose attitude gives ``R``); the force estimate is rotated into the body.
Rotational part, body FRD: ``p = J̄ ω`` from the gyro, ``u = T_applied - ω × J̄ ω`` (Eq. 1). ``K_I`` per axis = the
DOB's Q cut-offs (``dob.translational.*``, ``dob.rotational.*``) so that the bandwidths match.

Engines: ``numba`` (a compiled loop) and ``python`` (the same recursion stepped in Python, the reference of the
cross-check).
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit
from numpy.typing import NDArray

from replay.blocks.wrench import phri_wrench

from .base import EstimatorError, EstimatorOutput, FlightInputs, to_body, to_world

FloatArray = NDArray[np.float64]


def observe_python(p: FloatArray, u: FloatArray, gain: FloatArray, dt: float) -> FloatArray:
    """The observer stepped in Python: momentum ``p`` (N, k), known force/torque ``u`` (N, k), ``gain`` (k,) rad/s,
    ``dt`` s -> ``ŵ`` (N, k) in the units of ``u``."""
    n, k = p.shape
    out = np.zeros((n, k))
    integral = np.zeros(k)
    w = np.zeros(k)
    for i in range(1, n):
        integral = integral + dt * (u[i] + w)  # ∫ (u + ŵ) dt, rectangle rule with the previous estimate
        w = gain * (p[i] - p[0] - integral)  # ŵ = K_I [p - p₀ - ∫(u + ŵ) dt]
        out[i] = w
    return out


@njit(cache=True, nogil=True)
def _observe(p: FloatArray, u: FloatArray, gain: FloatArray, dt: float) -> FloatArray:  # pragma: no cover - jit
    n, k = p.shape
    out = np.zeros((n, k))
    integral = np.zeros(k)
    w = np.zeros(k)
    for i in range(1, n):
        for j in range(k):
            integral[j] += dt * (u[i, j] + w[j])
        for j in range(k):
            w[j] = gain[j] * (p[i, j] - p[0, j] - integral[j])
            out[i, j] = w[j]
    return out


def observe_numba(p: FloatArray, u: FloatArray, gain: FloatArray, dt: float) -> FloatArray:
    """:func:`observe_python` as a compiled loop (same arguments, same result to rounding)."""
    out: FloatArray = _observe(np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
                               np.ascontiguousarray(gain, dtype=np.float64), float(dt))
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the loop."""
    observe_numba(np.zeros((3, 3)), np.zeros((3, 3)), np.ones(3), 1e-3)


def momentum_estimate(inp: FlightInputs, engine: str = "numba", name: str = "momentum") -> EstimatorOutput:
    """The momentum observer over a flight: ``[E_f, E_t]`` (N, 6) body FRD and the human wrench by Eq. (8)."""
    if engine not in ("numba", "python"):
        raise EstimatorError(f"momentum: engine must be numba or python, got {engine!r}")
    run = observe_numba if engine == "numba" else observe_python
    m, J, dt = inp.mass, inp.inertia, inp.dt
    v, R = inp.velocity, inp.rotation  # may raise MissingStreamError naming 'velocity' / 'pose'
    t0 = time.perf_counter()
    # each temporary (N, 3) freed as soon as it is used (~14 MB apiece on a 10-minute 1 kHz flight)
    u_f = to_world(R, inp.applied[:, :3])
    u_f[:, 2] += m * inp.gravity  # R F_p + m̄ g e_z, world NED (Eq. 1)
    p_f = m * v
    w_f = run(p_f, u_f, inp.translational_cutoffs, dt)  # world NED
    del u_f, p_f
    w = inp.gyro
    p_t = J * w
    u_t = inp.applied[:, 3:] - np.cross(w, p_t)  # T_p - ω × J̄ω, body FRD (Eq. 1)
    w_t = run(p_t, u_t, inp.rotational_cutoffs, dt)
    del p_t, u_t
    wrench = np.empty((inp.n, 6))
    wrench[:, :3] = to_body(R, w_f)
    del w_f
    wrench[:, 3:] = w_t
    del w_t
    seconds = time.perf_counter() - t0
    human = phri_wrench(wrench[:, :3], wrench[:, 3:], inp.handle_arm)  # Eq. (8)
    return EstimatorOutput(name, inp.t_ns, wrench, human, seconds,
                           notes={"engine": engine, "gain_translational": inp.translational_cutoffs.tolist(),
                                  "gain_rotational": inp.rotational_cutoffs.tolist()})
