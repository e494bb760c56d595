"""The lags of a flight's six wrench channels: the model ``tau w'(t) + w(t) = u(t - d)`` applied to a command
(:func:`lag_response`), one channel's fitted lag (:class:`ChannelLag`) and a flight's six (:class:`ActuatorDynamics`,
what :func:`ident.actuators.flight_actuator_dynamics` gives). The fit is :mod:`ident.lagfit`; how a flight is fitted,
and what that measured, :mod:`ident.actuators`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

CHANNELS = ("fx", "fy", "fz", "tx", "ty", "tz")
"""The wrench channels, body FRD: force N (0-2), torque about the body origin N·m (3-5)."""


@dataclass(frozen=True)
class ChannelLag:
    """One channel's fitted ``tau w' + w = u(t - d)``. ``tau_s``, ``dead_time_s`` and their standard errors (s) are
    ``None`` unless ``identifiable`` (``reason`` says why not); ``gain`` (1: the commanded wrench acts in full) and
    the diagnostics are kept either way (NaN when not computed): ``excitation_snr`` (the lagged command's variation
    over the residual's), ``fit_s`` (s of samples fitted), ``r2`` (the response's variance explained)."""

    identifiable: bool
    tau_s: float | None
    dead_time_s: float | None
    tau_std_s: float | None
    dead_time_std_s: float | None
    gain: float
    excitation_snr: float
    fit_s: float
    r2: float
    reason: str | None = None

    def to_json(self, source: str) -> dict[str, Any]:
        return {"tau_s": self.tau_s, "dead_time_s": self.dead_time_s, "tau_std_s": self.tau_std_s,
                "dead_time_std_s": self.dead_time_std_s, "source": source, "identifiable": self.identifiable,
                "reason": self.reason, "gain": self.gain, "excitation_snr": self.excitation_snr,
                "fit_s": self.fit_s, "r2": self.r2}


@dataclass(frozen=True)
class ActuatorDynamics:
    """The command-to-wrench dynamics of a flight, per channel of :data:`CHANNELS` (see the module docstring).
    ``source``: ``"actuators"`` (measured thrusts and servo angles) or ``"imu"`` (the rigid body's response on
    contact-free samples); ``rate_hz``: the block rate fitted at; ``notes["response"]``: what the command was fitted
    against."""

    source: str
    channels: dict[str, ChannelLag]
    rate_hz: float
    notes: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The ``actuator_dynamics`` key of ``palletrone-ident --json`` (README)."""
        return {"source": self.source, "rate_hz": self.rate_hz, "response": self.notes.get("response"),
                "channels": {ch: lag.to_json(self.source) for ch, lag in self.channels.items()}}

    @property
    def identified(self) -> bool:
        """Any channel identifiable."""
        return any(c.identifiable for c in self.channels.values())

    def apply(self, command: FloatArray, dt: float) -> FloatArray:
        """The wrench ``command`` (N, 6) N, N·m body FRD about the body origin, sampled every ``dt`` s (row k: the
        command held over the interval ending at sample k), through each identifiable channel's lag and dead time
        (:func:`lag_response`); a channel that is not identifiable is returned as commanded. A new array."""
        out = np.array(command, dtype=float)
        for k, ch in enumerate(CHANNELS):
            lag = self.channels[ch]
            if lag.identifiable and lag.tau_s is not None and lag.dead_time_s is not None:
                out[:, k] = lag_response(out[:, k], lag.tau_s, lag.dead_time_s, dt)
        return out


def lag_response(u: FloatArray, tau: float, dead_time: float, dt: float) -> FloatArray:
    """``u`` (N,) sampled every ``dt`` s (sample k held over the interval ending at it) through ``tau w' + w =
    u(t - d)``: the exact discrete lag ``w_k = a w_(k-1) + (1 - a) u_k``, ``a = exp(-dt / tau)``, from rest at
    ``u_0``, then delayed by ``dead_time`` s (:func:`_cubic` interpolation between samples; ``u_0`` before the
    first): what :func:`block_model` fits, sample by sample. Same unit and frame as ``u``."""
    from scipy.signal import lfilter

    u = np.asarray(u, dtype=float)
    if len(u) == 0:
        return u.copy()
    a = math.exp(-dt / max(tau, 1e-12))
    w = lfilter([1.0 - a], [1.0, -a], u, zi=[a * u[0]])[0]
    return delayed(w, dead_time / dt)


def delayed(x: FloatArray, delay: float) -> FloatArray:
    """``x`` (N,) delayed by ``delay`` samples (>= 0, fractional: :func:`_cubic` interpolation), the first value
    before the start and the last after the end."""
    n = math.floor(delay)
    w, _ = _cubic(delay - n)
    N = len(x)
    p = np.concatenate([np.full(n + 2, x[0] if N else 0.0), x, np.full(1, x[-1] if N else 0.0)])
    # tap j is x[k - n + 1 - j]: p[k + 2 - j + 1] … with n + 2 leading copies of x_0
    out: FloatArray = sum((wj * p[3 - j : 3 - j + N] for j, wj in enumerate(w)), np.zeros(N))
    return out


def _cubic(f: float) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """Catmull-Rom weights of ``x(k - n - f)`` on ``x_(k-n+1), x_(k-n), x_(k-n-1), x_(k-n-2)`` for ``f`` in [0, 1),
    and their derivatives with respect to ``f``: a delay interpolated with a continuous derivative (linear
    interpolation's kinks at whole samples would stall the search for d)."""
    f2, f3 = f * f, f * f * f
    w = (0.5 * (-f + 2 * f2 - f3), 0.5 * (2 - 5 * f2 + 3 * f3), 0.5 * (f + 4 * f2 - 3 * f3), 0.5 * (f3 - f2))
    dw = (0.5 * (-1 + 4 * f - 3 * f2), 0.5 * (-10 * f + 9 * f2), 0.5 * (1 + 8 * f - 9 * f2), 0.5 * (3 * f2 - 2 * f))
    return w, dw
