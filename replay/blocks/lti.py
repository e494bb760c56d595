"""Discrete-time linear filters shared by the step-by-step simulator and the vectorized replay.

A :class:`LinearFilter` is a bank of ``n_out`` output channels driven by ``n_in`` inputs. Output channel ``j`` is

    y_j(z) = sum_i B[j, i](z) / A[j](z) * u_i(z)

with one denominator per output channel (all inputs of a channel share it). The coefficients are obtained from
continuous-time transfer functions with :func:`discretize` (``scipy.signal.cont2discrete``) at a stated sample time
``dt`` and a stated method:

* ``"tustin"``          bilinear transform  s = 2/dt (z-1)/(z+1)
* ``"euler"``           forward Euler       s = (z-1)/dt          (what the lab firmware does)
* ``"backward_euler"``  backward Euler      s = (z-1)/(z dt)
* ``"zoh"``             zero-order hold on every input

:meth:`LinearFilter.step` advances the direct-form-II-transposed state by one sample; :meth:`LinearFilter.run`
filters a whole record with ``scipy.signal.lfilter`` using the very same coefficients and the same state definition
(lfilter's ``zi``), so the two agree to rounding (~1e-12 over long records).

Shapes: state ``(n_out, L-1)``, one input sample ``(n_in,)``, a record ``(N, n_in)`` (rows = samples).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import BadCoefficients, cont2discrete, lfilter

from replay.errors import ParameterError

__all__ = [
    "METHODS",
    "ContinuousTf",
    "LinearFilter",
    "deadzone",
    "discretize",
    "integrator_tf",
    "lowpass_tf",
    "pid_tf",
]

FloatArray = NDArray[np.float64]
ContinuousTf = tuple[FloatArray, FloatArray]
"""A continuous transfer function ``(num, den)``: polynomial coefficients in s, highest power first."""

_SCIPY_METHOD = {"tustin": "bilinear", "euler": "euler", "backward_euler": "backward_diff", "zoh": "zoh"}
METHODS: tuple[str, ...] = tuple(_SCIPY_METHOD)


def _poly(c: ArrayLike) -> FloatArray:
    arr = np.atleast_1d(np.asarray(c, dtype=float))
    nz = np.flatnonzero(arr)
    return arr[nz[0] :] if nz.size else np.zeros(1)


def lowpass_tf(cutoff: float, order: int, damping: float = 0.5**0.5) -> ContinuousTf:
    """Unit-DC-gain low-pass Q filter.

    order 1: wc / (s + wc); order 2: wc^2 / (s^2 + 2 zeta wc s + wc^2); cutoff wc in rad/s.
    """
    wc = float(cutoff)
    if order == 1:
        return np.array([wc]), np.array([1.0, wc])
    if order == 2:
        return np.array([wc * wc]), np.array([1.0, 2.0 * damping * wc, wc * wc])
    raise ParameterError(f"low-pass order must be 1 or 2, got {order}")


def integrator_tf() -> ContinuousTf:
    """1/s."""
    return np.array([1.0]), np.array([1.0, 0.0])


def pid_tf(D: float, P: float, I: float, derivative_cutoff: float) -> ContinuousTf:
    """PID in Table I form with a first-order derivative filter.

    K(s) = P + I/s + D s / (s/wd + 1), wd = ``derivative_cutoff`` in rad/s. With ``wd = inf`` this is Table I's
    (D s^2 + P s + I)/s exactly (improper: only for polynomial analysis, not for discretization). With I = 0 the
    integrator pole is left out instead of being cancelled by a zero at s = 0.
    """
    wd = float(derivative_cutoff)
    if np.isinf(wd):
        return (_poly([D, P, I]), np.array([1.0, 0.0])) if I != 0.0 else (_poly([D, P]), np.array([1.0]))
    tau = 1.0 / wd
    if I == 0.0:
        # P + D s/(tau s + 1) = ((D + P tau) s + P) / (tau s + 1)
        return _poly([D + P * tau, P]), np.array([tau, 1.0])
    # [(D + P tau) s^2 + (P + I tau) s + I] / (tau s^2 + s)
    return _poly([D + P * tau, P + I * tau, I]), np.array([tau, 1.0, 0.0])


def discretize(nums: Sequence[ArrayLike], den: ArrayLike, dt: float, method: str) -> tuple[FloatArray, FloatArray]:
    """Discretize continuous transfer functions ``num_i(s)/den(s)`` that share one denominator.

    Returns ``(b, a)`` with ``b`` shape ``(len(nums), L)``, ``a`` shape ``(L,)``, ``a[0] == 1``; coefficients in
    powers of z^-1 (lfilter convention). Raises :class:`ParameterError` for an improper transfer function or an
    unknown method.
    """
    if method not in _SCIPY_METHOD:
        raise ParameterError(f"unknown discretization method {method!r}; valid: {', '.join(METHODS)}")
    if not dt > 0:
        raise ParameterError(f"sample time must be positive, got {dt}")
    d = _poly(den)
    ns = [_poly(n) for n in nums]
    order = d.size - 1
    for n in ns:
        if n.size - 1 > order:
            raise ParameterError(f"transfer function {n.tolist()}/{d.tolist()} is improper and cannot be discretized")
    if order == 0:  # static gains
        return np.array([[n[-1] / d[0]] for n in ns]), np.array([1.0])
    num2d = np.zeros((len(ns), order + 1))
    for i, n in enumerate(ns):
        num2d[i, order + 1 - n.size :] = n
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BadCoefficients)
        bd, ad, _ = cont2discrete((num2d, d), dt, method=_SCIPY_METHOD[method])
    bd = np.atleast_2d(np.asarray(bd, dtype=float))
    ad = np.asarray(ad, dtype=float).ravel()
    b = np.zeros((len(ns), order + 1))
    b[:, order + 1 - bd.shape[1] :] = bd
    a = np.zeros(order + 1)
    a[order + 1 - ad.size :] = ad
    scale = a[0]
    return b / scale, a / scale


def deadzone(x: ArrayLike, width: ArrayLike) -> FloatArray:
    """Continuous dead-zone: ``sign(x) * max(|x| - width, 0)`` element-wise (no jump at the threshold)."""
    xa = np.asarray(x, dtype=float)
    out: FloatArray = np.sign(xa) * np.maximum(np.abs(xa) - np.asarray(width, dtype=float), 0.0)
    return out


@dataclass(frozen=True)
class LinearFilter:
    """Bank of discrete MISO filters in direct form II transposed (the form ``scipy.signal.lfilter`` uses).

    Attributes
    ----------
    b : ndarray (n_out, n_in, L)
        Numerators in powers of z^-1; ``b[j, i]`` maps input ``i`` to output ``j``.
    a : ndarray (n_out, L)
        Denominators, ``a[:, 0] == 1``.
    dt : float
        Sample time in s.
    method : str
        Discretization method used to obtain the coefficients (see module docstring).
    name : str
        Used in error messages.
    """

    b: FloatArray
    a: FloatArray
    dt: float
    method: str
    name: str = ""
    _active: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        shapes_ok = self.b.ndim == 3 and self.a.ndim == 2 and self.b.shape[::2] == self.a.shape
        if not shapes_ok:
            raise ParameterError(f"{self.name}: inconsistent filter shapes b{self.b.shape}, a{self.a.shape}")
        active = tuple(tuple(int(i) for i in np.flatnonzero(np.any(bj != 0.0, axis=1))) for bj in self.b)
        object.__setattr__(self, "_active", active)
        for j in range(self.n_out):
            poles = np.roots(self.a[j])
            if poles.size and np.max(np.abs(poles)) > 1.0 + 1e-9:
                raise ParameterError(
                    f"{self.name or 'filter'} channel {j}: discretized filter is unstable "
                    f"(|pole| = {np.max(np.abs(poles)):.4g} > 1) with method {self.method!r} at dt = {self.dt:g} s; "
                    "use a smaller dt or method 'tustin'"
                )

    @classmethod
    def from_continuous(
        cls,
        channels: Sequence[tuple[Sequence[ArrayLike | None], ArrayLike]],
        dt: float,
        method: str,
        name: str = "",
    ) -> LinearFilter:
        """Build from continuous transfer functions.

        ``channels[j] = (nums, den)`` where ``nums[i]`` is the numerator from input ``i`` to output ``j`` (``None``
        for no path) and ``den`` the channel's common denominator. All channels must list the same number of inputs.
        """
        n_in = len(channels[0][0])
        parts: list[tuple[list[int], FloatArray, FloatArray]] = []
        for nums, den in channels:
            if len(nums) != n_in:
                raise ParameterError(f"{name}: every channel must list {n_in} inputs")
            idx = [i for i, n in enumerate(nums) if n is not None]
            bj, aj = discretize([nums[i] for i in idx], den, dt, method)  # type: ignore[misc]
            parts.append((idx, bj, aj))
        L = max(p[2].size for p in parts)
        b = np.zeros((len(channels), n_in, L))
        a = np.zeros((len(channels), L))
        for j, (idx, bj, aj) in enumerate(parts):
            a[j, : aj.size] = aj
            b[j, idx, : bj.shape[1]] = bj
        return cls(b=b, a=a, dt=float(dt), method=method, name=name)

    @classmethod
    def diagonal(cls, tfs: Sequence[ContinuousTf], dt: float, method: str, name: str = "") -> LinearFilter:
        """``k`` independent SISO channels: output ``j`` = ``tfs[j]`` applied to input ``j``."""
        k = len(tfs)
        channels = [([num if i == j else None for i in range(k)], den) for j, (num, den) in enumerate(tfs)]
        return cls.from_continuous(channels, dt, method, name)

    @property
    def n_out(self) -> int:
        return int(self.b.shape[0])

    @property
    def n_in(self) -> int:
        return int(self.b.shape[1])

    def initial_state(self) -> FloatArray:
        """Zero state, shape ``(n_out, L-1)``."""
        return np.zeros((self.n_out, self.a.shape[1] - 1))

    def step(self, state: FloatArray, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One sample. ``state`` (n_out, L-1), ``u`` (n_in,) -> (new state, y (n_out,))."""
        ua = np.asarray(u, dtype=float)
        y = self.b[:, :, 0] @ ua + (state[:, 0] if state.shape[1] else 0.0)
        new = np.einsum("jil,i->jl", self.b[:, :, 1:], ua) - self.a[:, 1:] * y[:, None]
        new[:, :-1] += state[:, 1:]
        return new, y

    def run(self, u: ArrayLike, state: FloatArray | None = None) -> FloatArray:
        """Filter a record ``u`` (N, n_in) from ``state`` (default zero); returns y (N, n_out)."""
        return self.run_with_state(u, state)[0]

    def run_with_state(self, u: ArrayLike, state: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Like :meth:`run` but also returns the final state, so a record can be filtered in pieces."""
        ua = np.asarray(u, dtype=float)
        if ua.ndim != 2 or ua.shape[1] != self.n_in:
            raise ValueError(f"{self.name or 'filter'}: expected input of shape (N, {self.n_in}), got {ua.shape}")
        z0 = self.initial_state() if state is None else np.asarray(state, dtype=float)
        y = np.zeros((ua.shape[0], self.n_out))
        zf = np.zeros_like(z0)
        for j in range(self.n_out):
            active = self._active[j] or (0,)
            for k, i in enumerate(active):
                zi = z0[j] if k == 0 else np.zeros(z0.shape[1])
                if z0.shape[1] == 0:
                    y[:, j] += self.b[j, i, 0] / self.a[j, 0] * ua[:, i]
                    continue
                yj, zfj = lfilter(self.b[j, i], self.a[j], ua[:, i], zi=zi)
                y[:, j] += yj
                zf[j] += zfj
        return y, zf
