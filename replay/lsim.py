"""The response of a continuous LTI system to a sampled input: :func:`scipy.signal.lsim`'s method, compiled.

``scipy.signal.lsim`` (``interp=True``: the input linearly interpolated between samples, the exact solution of the
state equation over each step through one matrix exponential) runs its recursion in a Python loop: 0.7 s for 60,000
samples of the 20-state model of Eq. (10). The same recursion here runs in a compiled loop (numba) on the same
matrices, so the two agree to rounding (``tests/replay/test_lsim.py`` checks it against scipy).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, signal

FloatArray = NDArray[np.float64]


@njit(cache=True, nogil=True)
def _recursion(Ad: FloatArray, Bd0: FloatArray, Bd1: FloatArray, u: FloatArray) -> FloatArray:  # pragma: no cover
    """x[i] = x[i-1] Ad + u[i-1] Bd0 + u[i] Bd1 (row vectors, x[0] = 0); u (N,), Bd0/Bd1 (n,); returns x (N, n)."""
    n = Ad.shape[0]
    x = np.zeros((u.shape[0], n))
    for i in range(1, u.shape[0]):
        for k in range(n):
            acc = u[i - 1] * Bd0[k] + u[i] * Bd1[k]
            for j in range(n):
                acc += x[i - 1, j] * Ad[j, k]
            x[i, k] = acc
    return x


def warm_up() -> None:
    """Load the compiled recursion (from numba's cache, ~0.25 s the first time in a process): the review does it in a
    thread of its own, beside the replay, instead of in the identification's admittance fit."""
    _recursion(np.eye(1), np.zeros(1), np.zeros(1), np.zeros(2))


def lsim_foh(num: ArrayLike, den: ArrayLike, u: ArrayLike, dt: float) -> FloatArray:
    """The output (N,) of ``num(s)/den(s)`` (coefficients highest power first) driven by ``u`` (N,), sampled every
    ``dt`` s, from rest; the input linearly interpolated between samples, as ``scipy.signal.lsim(…, interp=True)``."""
    uu = np.ascontiguousarray(np.asarray(u, dtype=float).ravel())
    A, B, C, D = signal.tf2ss(num, den)
    ns = A.shape[0]
    if ns == 0:  # a static gain
        out0: FloatArray = uu * float(np.squeeze(D))
        return out0
    # the augmented exponential of scipy.signal.lsim (state and input as row vectors, hence the transposes)
    M = np.zeros((ns + 2, ns + 2))
    M[:ns, :ns] = A * dt
    M[:ns, ns] = B[:, 0] * dt
    M[ns, ns + 1] = 1.0
    expMT = linalg.expm(M.T)
    Ad = np.ascontiguousarray(expMT[:ns, :ns])
    Bd1 = np.ascontiguousarray(expMT[ns + 1, :ns])
    Bd0 = np.ascontiguousarray(expMT[ns, :ns] - Bd1)
    x = _recursion(Ad, Bd0, Bd1, uu)
    out: FloatArray = x @ C[0] + uu * float(D[0, 0])
    return out
