"""Empirical frequency response from the human force to the vehicle's motion, beside the model, and a pHRI fidelity
figure (the quantitative criterion the paper names as missing, Sec. V).

Input: the human force at the handle along a body axis (``human_wrench_truth`` when logged, else the Eq. 8 estimate
replayed from the log). Outputs: the acceleration along that axis (the IMU's specific force: in level flight its
horizontal part *is* the acceleration) and the position (the pose, rotated into the body by its yaw). The estimate is
H1 = P_uy / P_uu (Welch, Hann windows of ``segment_s``, 50 % overlap) with the magnitude-squared coherence.

Beside it: the model A_h(s) = G_h(s) s² of Eq. (10) with the identified mass, and the nominal Ā_h(s) of Eq. (11).
Fidelity = how far the felt response is from the nominal one where the measurement is trustworthy (coherence >=
``coherence_min``, inside ``band_hz``): RMS and worst magnitude deviation in dB and phase deviation in degrees.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from palletrone_logs import FlightLog
from palletrone_logs.frames import quat_to_yaw
from replay.analysis import horizontal_loop
from replay.estimate import estimate, hold
from replay.params import Params

FloatArray = NDArray[np.float64]


def human_force(log: FlightLog, params: Params, t_ns: NDArray[np.int64], axis: int) -> tuple[FloatArray, str]:
    """The human force (N,) N along body ``axis`` on stamps ``t_ns``, and its source."""
    name = "xyz"[axis]
    if "human_wrench_truth" in log and log["human_wrench_truth"].has("fx"):
        h = log["human_wrench_truth"]
        return hold(np.asarray(h.t_ns), h[f"f{name}"][:, None], t_ns)[:, 0], "human_wrench_truth"
    tab = estimate(log, params, compare=False).table
    return hold(tab["t_ns"].to_numpy(), tab[[f"human_f{name}"]].to_numpy(), t_ns)[:, 0], "estimate (Eq. 8)"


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


def frequency_response(log: FlightLog, params: Params, mass_kg: float, *, axis: int = 0, segment_s: float = 8.0,
                       coherence_min: float = 0.8, band_hz: tuple[float, float] = (0.05, 5.0)) -> dict[str, Any]:
    """FRF human force → acceleration and → position along body ``axis`` (0 = x, 1 = y), model, nominal, fidelity."""
    imu = log["imu"]
    t = np.asarray(imu.t_ns)
    fs = 1e9 / float(np.median(np.diff(t)))
    u, source = human_force(log, params, t, axis)
    u = u - np.mean(u)
    acc = imu[f"accel_{'xyz'[axis]}"] - np.mean(imu[f"accel_{'xyz'[axis]}"])
    nper = min(len(t), max(16, round(segment_s * fs)))
    _, puu = signal.welch(u, fs, nperseg=nper)
    f, h_acc, coh_acc = _h1(u, acc, fs, nper, puu)
    out: dict[str, Any] = {"axis": "xyz"[axis], "input": source, "freq_hz": f, "segment_s": nper / fs}
    w = 2 * np.pi * f
    loop = horizontal_loop(params, m=mass_kg)
    with np.errstate(divide="ignore", invalid="ignore"):  # the position loop's double integrator at f = 0
        model, nominal = loop.A_h.freqresp(w), loop.A_bar_h.freqresp(w)
        g_model, g_nominal = loop.G_h.freqresp(w), loop.G_bar_h.freqresp(w)
    out["accel"] = {"H1": h_acc, "coherence": coh_acc, "model": model, "nominal": nominal}
    if "pose" in log and log["pose"].has("qw"):
        pose = log["pose"]
        p = hold(np.asarray(pose.t_ns), pose.columns("x", "y"), t)
        yaw = hold(np.asarray(pose.t_ns), quat_to_yaw(pose.columns("qw", "qx", "qy", "qz"))[:, None], t)[:, 0]
        c, s = np.cos(yaw), np.sin(yaw)
        d = p - p[0]
        body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])[:, axis]
        _, h_pos, coh_pos = _h1(u, signal.detrend(body), fs, nper, puu)
        out["position"] = {"H1": h_pos, "coherence": coh_pos, "model": g_model, "nominal": g_nominal}
    good = (coh_acc >= coherence_min) & (f >= band_hz[0]) & (f <= band_hz[1])
    out["fidelity"] = _fidelity(h_acc, nominal, model, good, f)
    return out


def _fidelity(h: NDArray[np.complex128], nominal: NDArray[np.complex128], model: NDArray[np.complex128],
              good: NDArray[np.bool_], f: FloatArray) -> dict[str, Any]:
    if not good.any():
        return {"band_hz": None, "points": 0, "note": "no frequency with enough coherence: not enough excitation"}
    r_nom = h[good] / nominal[good]
    r_mod = h[good] / model[good]
    mag = 20 * np.log10(np.abs(r_nom))
    ph = np.degrees(np.angle(r_nom))
    return {
        "band_hz": [float(f[good].min()), float(f[good].max())],
        "points": int(good.sum()),
        "mag_dev_db_rms": float(np.sqrt(np.mean(mag**2))),
        "mag_dev_db_max": float(np.max(np.abs(mag))),
        "phase_dev_deg_rms": float(np.sqrt(np.mean(ph**2))),
        "phase_dev_deg_max": float(np.max(np.abs(ph))),
        "model_mag_dev_db_rms": float(np.sqrt(np.mean((20 * np.log10(np.abs(r_mod))) ** 2))),
        "model_phase_dev_deg_rms": float(np.sqrt(np.mean(np.degrees(np.angle(r_mod)) ** 2))),
    }


def frf_json(out: dict[str, Any], f_max_hz: float = 10.0) -> dict[str, Any]:
    """The ``frf`` object of ``palletrone-ident --json``: fidelity, and the curves up to ``f_max_hz``."""
    f = out["freq_hz"]
    keep = f <= f_max_hz

    def curve(z: NDArray[np.complex128]) -> dict[str, list[float]]:
        with np.errstate(divide="ignore", invalid="ignore"):
            return {"mag_db": (20 * np.log10(np.abs(z[keep]))).tolist(),
                    "phase_deg": np.degrees(np.angle(z[keep])).tolist()}

    a = out["accel"]
    return {"axis": out["axis"], "input": out["input"], "output": "acceleration", "segment_s": out["segment_s"],
            "freq_hz": f[keep].tolist(), "H1": curve(a["H1"]), "coherence": a["coherence"][keep].tolist(),
            "model": curve(a["model"]), "nominal": curve(a["nominal"]), "fidelity": out["fidelity"]}
