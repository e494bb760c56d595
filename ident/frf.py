"""Empirical frequency response from the human force to the vehicle's motion, beside the model, and a pHRI fidelity
figure (the quantitative criterion the paper names as missing, Sec. V).

Input: the human force at the handle along a body axis: the best post-flight estimate before its low-pass
(:func:`ident.best.best_input`: ``m f_imu - F_p`` with the identified mass, ``F_p`` the measured actuators' wrench or
the command through the identified lags, static offsets removed; truth is never read — the Welch averaging and the
coherence reject its noise, a low-pass of the input alone would bias H1 near its cut-off). Outputs: the acceleration
along that axis (the IMU's specific force: in level flight its horizontal part *is* the acceleration) and the position
(the pose, rotated into the body by its yaw). The estimate is H1 = P_uy / P_uu (Welch, Hann windows of
``segment_s``, 50 % overlap) with the magnitude-squared coherence.

Beside it: the model A_h(s) = G_h(s) s² of Eq. (10) with the identified mass, and the nominal Ā_h(s) of Eq. (11).
Fidelity = how far the felt response is from the nominal one where the measurement is trustworthy (coherence >=
``coherence_min``, inside ``band_hz``): RMS and worst magnitude deviation in dB and phase deviation in degrees.

:func:`identify_frf` gives the typed :class:`FrfResult`; its :meth:`FrfResult.to_json` is the ``frf`` object of
``palletrone-ident --json``. :func:`frequency_response` is the same result as a plain dict (curves as arrays).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from palletrone_logs import FlightLog
from palletrone_logs.frames import quat_to_yaw
from replay.analysis import horizontal_loop
from replay.estimate import hold
from replay.flight import FlightAnalysis
from replay.params import Params

FloatArray = NDArray[np.float64]


def human_force(flight: FlightAnalysis, t_ns: NDArray[np.int64], axis: int) -> tuple[FloatArray, str]:
    """The human force (N,) N along body ``axis`` on stamps ``t_ns``, and its source: the best post-flight estimate
    before its low-pass (:func:`ident.best.best_input`; truth is never read)."""
    from .best import best_input

    force, _, src = best_input(flight)
    return hold(flight.t_ns, force[:, axis : axis + 1], t_ns)[:, 0], src


def _h1(u: FloatArray, y: FloatArray, fs: float, nper: int,
        puu: FloatArray | None = None) -> tuple[FloatArray, NDArray[np.complex128], FloatArray]:
    """H1 = P_uy / P_uu and the coherence |P_uy|² / (P_uu P_yy) (what ``scipy.signal.coherence`` computes, from the
    same Welch spectra instead of computing them again); ``puu``: the input's spectrum when already known."""
    f, pyy = signal.welch(y, fs, nperseg=nper)
    if puu is None:
        _, puu = signal.welch(u, fs, nperseg=nper)
    _, puy = signal.csd(u, y, fs, nperseg=nper)
    with np.errstate(divide="ignore", invalid="ignore"):  # no input power at all: NaN, i.e. not coherent
        coh = np.abs(puy) ** 2 / puu / pyy
        h = puy / puu
    return f, h, coh


@dataclass(frozen=True)
class FrfCurves:
    """One output's response on the frequencies of :attr:`FrfResult.freq_hz` (each (F,), complex, output unit per N):
    the empirical ``H1`` with its ``coherence`` (F,) (1), the ``model`` of Eq. (10) and the ``nominal`` of Eq. (11)."""

    H1: NDArray[np.complex128]
    coherence: FloatArray
    model: NDArray[np.complex128]
    nominal: NDArray[np.complex128]


@dataclass(frozen=True)
class Fidelity:
    """How far the felt response is from the nominal Eq. (11) where coherent (see the module docstring): ``points``
    frequencies inside ``band_hz`` (Hz); deviations in dB and degrees, RMS and worst, and the RMS deviations from the
    model Eq. (10). ``points == 0``: nothing coherent, ``note`` says why and the figures are ``None``."""

    points: int
    band_hz: tuple[float, float] | None = None
    mag_dev_db_rms: float | None = None
    mag_dev_db_max: float | None = None
    phase_dev_deg_rms: float | None = None
    phase_dev_deg_max: float | None = None
    model_mag_dev_db_rms: float | None = None
    model_phase_dev_deg_rms: float | None = None
    note: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``frf.fidelity`` object of ``palletrone-ident --json``."""
        if not self.points:
            return {"band_hz": None, "points": 0, "note": self.note}
        return {"band_hz": None if self.band_hz is None else list(self.band_hz), "points": self.points,
                "mag_dev_db_rms": self.mag_dev_db_rms, "mag_dev_db_max": self.mag_dev_db_max,
                "phase_dev_deg_rms": self.phase_dev_deg_rms, "phase_dev_deg_max": self.phase_dev_deg_max,
                "model_mag_dev_db_rms": self.model_mag_dev_db_rms,
                "model_phase_dev_deg_rms": self.model_phase_dev_deg_rms}


@dataclass(frozen=True)
class FrfResult:
    """FRF human force → motion along body ``axis`` (``"x"`` / ``"y"``): ``freq_hz`` (F,) Hz, Welch segments of
    ``segment_s``; ``accel`` (to the IMU's specific force, m/s² per N) and, when the log has a pose, ``position``
    (to the body displacement, m per N); the :class:`Fidelity` figure. ``input``: the force's source."""

    axis: str
    input: str
    freq_hz: FloatArray
    segment_s: float
    accel: FrfCurves
    fidelity: Fidelity
    position: FrfCurves | None = None

    def to_json(self, f_max_hz: float = 10.0) -> dict[str, Any]:
        """The ``frf`` object of ``palletrone-ident --json``: fidelity, and the acceleration's curves up to
        ``f_max_hz`` (magnitude in dB, phase in degrees)."""
        keep = self.freq_hz <= f_max_hz

        def curve(z: NDArray[np.complex128]) -> dict[str, list[float]]:
            with np.errstate(divide="ignore", invalid="ignore"):
                return {"mag_db": (20 * np.log10(np.abs(z[keep]))).tolist(),
                        "phase_deg": np.degrees(np.angle(z[keep])).tolist()}

        a = self.accel
        return {"axis": self.axis, "input": self.input, "output": "acceleration", "segment_s": self.segment_s,
                "freq_hz": self.freq_hz[keep].tolist(), "H1": curve(a.H1), "coherence": a.coherence[keep].tolist(),
                "model": curve(a.model), "nominal": curve(a.nominal), "fidelity": self.fidelity.to_json()}


def identify_frf(log: FlightLog | FlightAnalysis, params: Params | None, mass_kg: float, *, axis: int = 0,
                 segment_s: float = 8.0, coherence_min: float = 0.8,
                 band_hz: tuple[float, float] = (0.05, 5.0)) -> FrfResult:
    """FRF human force → acceleration and → position along body ``axis`` (0 = x, 1 = y), model, nominal, fidelity.

    ``log``: a flight, or its :class:`~replay.flight.FlightAnalysis` (``params`` then may be ``None``);
    ``mass_kg``: the identified mass (kg) the Eq. (10) model uses."""
    flight = FlightAnalysis.of(log, params)
    log, params = flight.log, flight.params
    imu = flight.imu
    t = flight.t_ns
    fs = flight.clock.rate_hz
    u, source = human_force(flight, t, axis)
    u = u - np.mean(u)
    acc = imu[f"accel_{'xyz'[axis]}"] - np.mean(imu[f"accel_{'xyz'[axis]}"])
    nper = min(len(t), max(16, round(segment_s * fs)))
    _, puu = signal.welch(u, fs, nperseg=nper)
    f, h_acc, coh_acc = _h1(u, acc, fs, nper, puu)
    w = 2 * np.pi * f
    loop = horizontal_loop(params, m=mass_kg)
    with np.errstate(divide="ignore", invalid="ignore"):  # the position loop's double integrator at f = 0
        model, nominal = loop.A_h.freqresp(w), loop.A_bar_h.freqresp(w)  # Eq. (10), Eq. (11)
        g_model, g_nominal = loop.G_h.freqresp(w), loop.G_bar_h.freqresp(w)
    position = None
    if "pose" in log and log["pose"].has("qw"):
        pose = log["pose"]
        p = hold(np.asarray(pose.t_ns), pose.columns("x", "y"), t)
        yaw = hold(np.asarray(pose.t_ns), quat_to_yaw(pose.columns("qw", "qx", "qy", "qz"))[:, None], t)[:, 0]
        c, s = np.cos(yaw), np.sin(yaw)
        d = p - p[0]
        body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])[:, axis]
        _, h_pos, coh_pos = _h1(u, signal.detrend(body), fs, nper, puu)
        position = FrfCurves(h_pos, coh_pos, g_model, g_nominal)
    good = (coh_acc >= coherence_min) & (f >= band_hz[0]) & (f <= band_hz[1])
    return FrfResult("xyz"[axis], source, f, nper / fs, FrfCurves(h_acc, coh_acc, model, nominal),
                     _fidelity(h_acc, nominal, model, good, f), position)


def frequency_response(log: FlightLog | FlightAnalysis, params: Params | None, mass_kg: float, *, axis: int = 0,
                       segment_s: float = 8.0, coherence_min: float = 0.8,
                       band_hz: tuple[float, float] = (0.05, 5.0)) -> dict[str, Any]:
    """:func:`identify_frf` as a plain dict: ``axis``, ``input``, ``freq_hz``, ``segment_s``, ``accel`` and (with a
    pose) ``position`` ``{H1, coherence, model, nominal}`` as arrays, ``fidelity`` as its JSON object."""
    res = identify_frf(log, params, mass_kg, axis=axis, segment_s=segment_s, coherence_min=coherence_min,
                       band_hz=band_hz)

    def curves(c: FrfCurves) -> dict[str, Any]:
        return {"H1": c.H1, "coherence": c.coherence, "model": c.model, "nominal": c.nominal}

    out: dict[str, Any] = {"axis": res.axis, "input": res.input, "freq_hz": res.freq_hz, "segment_s": res.segment_s,
                           "accel": curves(res.accel)}
    if res.position is not None:
        out["position"] = curves(res.position)
    out["fidelity"] = res.fidelity.to_json()
    return out


def _fidelity(h: NDArray[np.complex128], nominal: NDArray[np.complex128], model: NDArray[np.complex128],
              good: NDArray[np.bool_], f: FloatArray) -> Fidelity:
    """The fidelity of ``h`` (F,) against ``nominal`` and ``model`` (F,), complex, on the frequencies ``f`` (F,) Hz
    where ``good`` (F,)."""
    if not good.any():
        return Fidelity(0, note="no frequency with enough coherence: not enough excitation")
    r_nom = h[good] / nominal[good]
    r_mod = h[good] / model[good]
    mag = 20 * np.log10(np.abs(r_nom))
    ph = np.degrees(np.angle(r_nom))
    return Fidelity(
        points=int(good.sum()),
        band_hz=(float(f[good].min()), float(f[good].max())),
        mag_dev_db_rms=float(np.sqrt(np.mean(mag**2))),
        mag_dev_db_max=float(np.max(np.abs(mag))),
        phase_dev_deg_rms=float(np.sqrt(np.mean(ph**2))),
        phase_dev_deg_max=float(np.max(np.abs(ph))),
        model_mag_dev_db_rms=float(np.sqrt(np.mean((20 * np.log10(np.abs(r_mod))) ** 2))),
        model_phase_dev_deg_rms=float(np.sqrt(np.mean(np.degrees(np.angle(r_mod)) ** 2))),
    )
