"""Rendered admittance: the mass and damping the operator actually felt, beside the designed ``M_a``, ``D_a``.

The admittance controller (Eq. 5-6) is designed as ``x / f = 1 / (M_a s² + D_a s)``: a push ``f`` should feel like
moving a mass ``M_a`` through a damper ``D_a``. What the operator feels is the whole loop — the DOB's estimate of the
push (Eq. 7-8), the position and velocity loops tracking the admittance reference, the vehicle's own mass — i.e. the
``G_h(s)`` of Eq. (10). This module measures it from a flight and expresses it in the designer's terms.

Method, per channel (body x, y, z and yaw), in the time domain so that a few pushes are enough:

* input: the human force at the handle and the yaw torque about the CoM, the best post-flight estimate before its
  low-pass (:func:`ident.best.best_input`: ``m f_imu - F_p`` and ``J a + W x J W - T`` with the identified mass and
  inertia, ``F_p``, ``T`` the measured actuators' or the command through the identified lags, static offsets
  removed; truth is never read — the low-pass below smooths force and motion alike, one more on the force alone would
  not); output: the body-origin displacement along that body axis (the pose's increments
  rotated into the body by its yaw; the unwrapped yaw angle for yaw). Both on a uniform ``rate_hz`` grid (the input
  averaged over the step centred on each stamp, the pose held).
* one zero-phase low-pass (Butterworth, order 4, ``lowpass_hz``, forward and backward) smooths the force and the
  displacement alike; central differences of the smoothed displacement give ``v`` and ``a``. Smoothing is linear and
  time-invariant, so it commutes with differentiation: ``f = M a + D v`` holds for the smoothed signals exactly when
  it holds for the raw ones (a "state-variable filter").
* least squares of Eq. (5) read as the impedance the operator pushes against, ``f = M_r a + D_r v``, over the samples
  where the operator acts on that channel (``|f| >`` ``active_frac`` of its peak, dilated by one window). The standard
  deviations scale the LS covariance by the residual variance with the effective number of independent samples
  (seconds used x 2 x ``lowpass_hz``), not the grid's.
* beside it, the same fit of the model: the displacement ``G_h(s)`` of Eq. (10) (identified mass) gives for the
  measured force (horizontal channels), smoothed and fitted alike — what the loop, as designed, should render. A
  flight that renders something else than its own model points at what the model does not have (latency,
  saturation, a dead-zone, a different vehicle).

A channel the operator did not push on (peak force below ``min_force``) or whose regressors are degenerate (condition
number above ``max_cond``) or that a mass and a damper do not describe (``r2 < min_r2``) is reported as not
identifiable, never as a number.

:func:`identify_admittance` gives the typed :class:`RenderedAdmittance` (one :class:`AdmittanceChannel` per channel);
its :meth:`~RenderedAdmittance.to_json` is the ``rendered_admittance`` object of ``palletrone-ident --json``, which
:func:`rendered_admittance` returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from palletrone_logs import FlightLog
from palletrone_logs.frames import quat_to_yaw
from replay.analysis import horizontal_loop
from replay.estimate import hold
from replay.flight import FlightAnalysis
from replay.lsim import lsim_foh
from replay.params import AdmittanceAxis, Params

FloatArray = NDArray[np.float64]
CHANNELS = ("x", "y", "z", "yaw")


@dataclass(frozen=True)
class AdmittanceChannel:
    """One channel's rendered admittance (units: kg and N·s/m; kg·m² and N·m·s/rad for yaw). ``identifiable``:
    ``M``, ``M_std``, ``D``, ``D_std``, ``r2``, ``condition_number``, the ratios to the designed ``designed_M``,
    ``designed_D`` (Eq. 5-6), the ``seconds`` fitted and, for x and y, the Eq. (10) model's ``model_M``, ``model_D``;
    otherwise ``reason`` says why, and no figure is a number (``r2`` is kept when it is the reason). ``designed_M``,
    ``designed_D`` are ``None`` when the flight could not be fitted at all (no pose, too short)."""

    identifiable: bool
    reason: str | None = None
    designed_M: float | None = None
    designed_D: float | None = None
    M: float | None = None
    M_std: float | None = None
    D: float | None = None
    D_std: float | None = None
    r2: float | None = None
    condition_number: float | None = None
    M_ratio: float | None = None
    D_ratio: float | None = None
    seconds: float | None = None
    model_M: float | None = None
    model_D: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The channel's object in ``rendered_admittance.channels``: the figures it has (none that is ``None``)."""
        out: dict[str, Any] = {}
        if self.designed_M is not None:
            out.update(designed_M=self.designed_M, designed_D=self.designed_D)
        out["identifiable"] = self.identifiable
        for key in ("M", "M_std", "D", "D_std", "r2", "condition_number", "M_ratio", "D_ratio", "seconds",
                    "model_M", "model_D"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        if self.reason is not None:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True)
class RenderedAdmittance:
    """The rendered admittance of a flight: ``channels`` x, y, z, yaw; ``input``: the force's source (``None``: no
    fit); ``lowpass_hz``: the smoother's cut-off; ``note``: why nothing could be fitted, if so."""

    input: str | None
    lowpass_hz: float
    channels: dict[str, AdmittanceChannel] = field(default_factory=dict)
    note: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``rendered_admittance`` object of ``palletrone-ident --json``."""
        out: dict[str, Any] = {"input": self.input, "lowpass_hz": self.lowpass_hz,
                               "channels": {ch: e.to_json() for ch, e in self.channels.items()}}
        if self.note is not None:
            out["note"] = self.note
        return out


def _designed(params: Params, channel: str) -> AdmittanceAxis:
    adm = params.admittance
    return adm.yaw if channel == "yaw" else adm.vertical if channel == "z" else adm.horizontal


def _box_average(t_ns: NDArray[np.int64], x: FloatArray, grid_ns: NDArray[np.int64]) -> FloatArray:
    """Mean of ``x`` (N, k) over the grid step centred on each stamp, ``[grid[i] - step/2, grid[i] + step/2)`` (centred,
    so the average is not ahead of a pose held at the stamp); steps without a sample take the value held."""
    step = grid_ns[1] - grid_ns[0] if grid_ns.size > 1 else np.int64(1)
    edges = np.searchsorted(t_ns, np.append(grid_ns, grid_ns[-1] + step) - step // 2)
    csum = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    cnt = np.diff(edges)
    held = hold(t_ns, x, grid_ns)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (csum[edges[1:]] - csum[edges[:-1]]) / cnt[:, None]
    out: FloatArray = np.where(cnt[:, None] > 0, mean, held)
    return out


def _inputs(flight: FlightAnalysis, grid: NDArray[np.int64]) -> tuple[FloatArray, str]:
    """Human force (fx, fy, fz) and yaw torque about the CoM (M, 4) N, N·m body FRD on ``grid``, and their source:
    the best post-flight estimate before its low-pass (:func:`ident.best.best_input`)."""
    from .best import best_input

    force, torque, src = best_input(flight)
    return _box_average(flight.t_ns, np.column_stack([force, torque[:, 2]]), grid), src


def _outputs(log: FlightLog, grid: NDArray[np.int64]) -> FloatArray:
    """Displacement along body x, y, z (m) and yaw (rad, unwrapped) (M, 4) on ``grid``: world NED displacement from
    the first pose rotated into the body by the current yaw (level flight: roll and pitch held at zero)."""
    pose = log["pose"]
    t = np.asarray(pose.t_ns)
    p = hold(t, pose.columns("x", "y", "z"), grid)
    yaw = hold(t, np.unwrap(quat_to_yaw(pose.columns("qw", "qx", "qy", "qz")))[:, None], grid)[:, 0]
    # displacement increments rotated by the yaw of each step, then summed: the path along the body axes
    dp = np.diff(p, axis=0, prepend=p[:1])
    c, s = np.cos(yaw), np.sin(yaw)
    body = np.column_stack([c * dp[:, 0] + s * dp[:, 1], -s * dp[:, 0] + c * dp[:, 1], dp[:, 2]])
    return np.column_stack([np.cumsum(body, axis=0), yaw - yaw[0]])


def _ls(a: FloatArray, v: FloatArray, f: FloatArray, n_eff: float) -> tuple[float, float, float, float, float, float]:
    """LS of ``f ≈ M a + D v`` (Eq. 5): ``(M, M_std, D, D_std, r2, cond)``, stds for ``n_eff`` independent samples."""
    X = np.column_stack([a, v])
    scale = np.sqrt(np.sum(X**2, axis=0))
    scale[scale == 0] = 1.0
    Xs = X / scale
    theta_s, *_ = np.linalg.lstsq(Xs, f, rcond=None)
    theta = theta_s / scale
    res = f - X @ theta
    sv = np.linalg.svd(Xs, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    n = f.size
    s2 = float(res @ res) / max(1, n - 2)
    cov = s2 * np.linalg.pinv(X.T @ X) * n / max(n_eff, 3.0)  # correlated residuals: fewer independent samples
    tot = float(np.sum((f - f.mean()) ** 2))
    r2 = 1.0 - float(res @ res) / tot if tot > 0 else 0.0
    return float(theta[0]), float(np.sqrt(cov[0, 0])), float(theta[1]), float(np.sqrt(cov[1, 1])), r2, cond


def rendered_admittance(log: FlightLog | FlightAnalysis, params: Params | None, mass_kg: float | None = None, *,
                        rate_hz: float = 100.0, lowpass_hz: float = 2.0, active_frac: float = 0.1,
                        min_force: tuple[float, float] = (2.0, 0.5), max_cond: float = 30.0,
                        min_r2: float = 0.5) -> dict[str, Any]:
    """The ``rendered_admittance`` object of ``palletrone-ident --json``: :func:`identify_admittance`'s JSON."""
    return identify_admittance(log, params, mass_kg, rate_hz=rate_hz, lowpass_hz=lowpass_hz, active_frac=active_frac,
                               min_force=min_force, max_cond=max_cond, min_r2=min_r2).to_json()


def identify_admittance(log: FlightLog | FlightAnalysis, params: Params | None, mass_kg: float | None = None, *,
                        rate_hz: float = 100.0,
                        lowpass_hz: float = 2.0, active_frac: float = 0.1, min_force: tuple[float, float] = (2.0, 0.5),
                        max_cond: float = 30.0, min_r2: float = 0.5) -> RenderedAdmittance:
    """The rendered admittance of a flight, per channel (see the module docstring and :class:`AdmittanceChannel`).

    ``log``: a flight, or its :class:`~replay.flight.FlightAnalysis` (``params`` then may be ``None``). ``mass_kg``:
    the identified mass for the model's prediction (default the nominal). ``min_force``: the smallest peak push (N)
    and twist (N·m) a channel needs. ``rate_hz``: the fit's grid; ``lowpass_hz``: the smoother's cut-off.
    """
    flight = FlightAnalysis.of(log, params)
    log, params = flight.log, flight.params
    if "pose" not in log or not log["pose"].has("x", "qw"):
        return RenderedAdmittance(None, lowpass_hz, {ch: AdmittanceChannel(False, "no pose in the log")
                                                     for ch in CHANNELS},
                                  note="needs 'pose' (position and attitude) for the motion")
    pose_t = np.asarray(log["pose"].t_ns)
    step = round(1e9 / rate_hz)
    grid = np.arange(pose_t[0], pose_t[-1] + 1, step, dtype=np.int64)
    dt = step * 1e-9
    win = max(5, round(2.0 / lowpass_hz / dt))  # samples the filter's transients are trimmed by (two periods)
    if grid.size < 2 * win:
        short = AdmittanceChannel(False, f"flight shorter than {2 * win * dt:.1f} s")
        return RenderedAdmittance(None, lowpass_hz, dict.fromkeys(CHANNELS, short))
    u, source = _inputs(flight, grid)
    y = _outputs(log, grid)
    sos = signal.butter(4, lowpass_hz, fs=1.0 / dt, output="sos")

    def smooth(x: FloatArray) -> FloatArray:
        out_: FloatArray = signal.sosfiltfilt(sos, x, axis=0)
        return out_

    def derivatives(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        v_ = np.gradient(smooth(x), dt, axis=0)
        return v_, np.gradient(v_, dt, axis=0)

    f_s = smooth(u - u[0])
    v, a = derivatives(y)
    loop = horizontal_loop(params, m=params.nominal.mass if mass_kg is None else mass_kg,
                           derivative_cutoff=params.pid.derivative_cutoff)  # the discrete blocks' filtered D
    channels: dict[str, AdmittanceChannel] = {}
    for j, ch in enumerate(CHANNELS):
        des = _designed(params, ch)
        fj = f_s[:, j]
        peak = float(np.max(np.abs(fj)))
        need = min_force[1] if ch == "yaw" else min_force[0]
        active = np.abs(fj) > active_frac * peak
        active = np.convolve(active, np.ones(win), mode="same") > 0  # dilated by one window
        active[: win // 2] = False  # the smoother's edges
        active[-(win // 2) :] = False
        if peak < need or active.sum() < 2 * win:
            unit = "N·m" if ch == "yaw" else "N"
            why = (f"peak {'torque' if ch == 'yaw' else 'force'} {peak:.2f} {unit} (needs {need}): the operator did "
                   "not act on this channel" if peak < need else
                   f"the operator acted on this channel for {active.sum() * dt:.2f} s only (needs "
                   f"{2 * win * dt:.2f} s above {active_frac:g} of the {peak:.2f} {unit} peak)")
            channels[ch] = AdmittanceChannel(False, why, des.M, des.D)
            continue
        n_eff = float(active.sum()) * dt * 2.0 * lowpass_hz
        M, M_std, D, D_std, r2, cond = _ls(a[active, j], v[active, j], fj[active], n_eff)
        if not cond <= max_cond:
            channels[ch] = AdmittanceChannel(False, f"acceleration and velocity not separable (condition number "
                                             f"{cond:.0f} > {max_cond:.0f})", des.M, des.D)
            continue
        if not r2 >= min_r2:
            channels[ch] = AdmittanceChannel(
                False, f"a mass and a damper explain only {max(r2, 0.0):.0%} of the force (needs {min_r2:.0%}): the "
                "felt response is not admittance-like on this channel", des.M, des.D, r2=r2)
            continue
        model_M = model_D = None
        if ch in ("x", "y"):
            # Eq. (10): the loop as modelled driven by the measured force, smoothed and fitted alike
            x_model = lsim_foh(loop.G_h.num, loop.G_h.den, u[:, j] - u[0, j], dt)  # scipy.signal.lsim's method
            vm, am = derivatives(x_model)
            model_M, _, model_D, _, _, _ = _ls(am[active], vm[active], fj[active], n_eff)
        channels[ch] = AdmittanceChannel(True, None, des.M, des.D, M=M, M_std=M_std, D=D, D_std=D_std, r2=r2,
                                         condition_number=cond, M_ratio=M / des.M, D_ratio=D / des.D,
                                         seconds=float(active.sum() * dt), model_M=model_M, model_D=model_D)
    return RenderedAdmittance(source, lowpass_hz, channels)
