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
from replay.rotations import cross_rows

from .base import EstimatorError, EstimatorOutput, FlightInputs, to_body, to_world

FloatArray = NDArray[np.float64]


def observe_python(p: FloatArray, u: FloatArray, gain: FloatArray, dt: float,
                   scale: FloatArray | None = None) -> FloatArray:
    """The observer stepped in Python: momentum ``scale * p`` (N, k) (``scale`` (k,), default ones: e.g. the mass
    and a velocity, not their (N, k) product), known force/torque ``u`` (N, k), ``gain`` (k,) rad/s, ``dt`` s ->
    ``ŵ`` (N, k) in the units of ``u``."""
    n, k = p.shape
    if scale is not None:
        p = scale * p
    out = np.zeros((n, k))
    integral = np.zeros(k)
    w = np.zeros(k)
    for i in range(1, n):
        integral = integral + dt * (u[i] + w)  # ∫ (u + ŵ) dt, rectangle rule with the previous estimate
        w = gain * (p[i] - p[0] - integral)  # ŵ = K_I [p - p₀ - ∫(u + ŵ) dt]
        out[i] = w
    return out


@njit(cache=True, nogil=True)
def _observe(x: FloatArray, scale: FloatArray, u: FloatArray, gain: FloatArray,
             dt: float) -> FloatArray:  # pragma: no cover - jit
    n, k = x.shape
    out = np.zeros((n, k))
    integral = np.zeros(k)
    w = np.zeros(k)
    for i in range(1, n):
        for j in range(k):
            integral[j] += dt * (u[i, j] + w[j])
        for j in range(k):
            w[j] = gain[j] * (scale[j] * x[i, j] - scale[j] * x[0, j] - integral[j])  # p = scale x, as numpy's
            out[i, j] = w[j]
    return out


def observe_numba(p: FloatArray, u: FloatArray, gain: FloatArray, dt: float,
                  scale: FloatArray | None = None) -> FloatArray:
    """:func:`observe_python` as a compiled loop (same arguments, same result to rounding)."""
    s = np.ones(p.shape[1]) if scale is None else np.ascontiguousarray(scale, dtype=np.float64)
    out: FloatArray = _observe(np.ascontiguousarray(p, dtype=np.float64), s,
                               np.ascontiguousarray(u, dtype=np.float64),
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
    w_f = run(v, u_f, inp.translational_cutoffs, dt, np.full(3, m))  # world NED, p = m̄ v (no (N, 3) product)
    del u_f
    wrench = np.empty((inp.n, 6))
    to_body(R, w_f, out=wrench[:, :3])
    del w_f
    w = inp.gyro
    u_t = cross_rows(w, J * w)
    np.subtract(inp.applied[:, 3:], u_t, out=u_t)  # T_p - ω × J̄ω, body FRD (Eq. 1)
    wrench[:, 3:] = run(w, u_t, inp.rotational_cutoffs, dt, J)  # p = J̄ ω
    del u_t
    seconds = time.perf_counter() - t0
    human = phri_wrench(wrench[:, :3], wrench[:, 3:], inp.handle_arm)  # Eq. (8)
    return EstimatorOutput(name, inp.t_ns, wrench, human, seconds,
                           notes={"engine": engine, "gain_translational": inp.translational_cutoffs.tolist(),
                                  "gain_rotational": inp.rotational_cutoffs.tolist()})
