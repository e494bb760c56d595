"""Performance and stability analysis of the horizontal pHRI loop: Eq. (10)-(14) and Fig. 5.

Continuous-time transfer-function algebra on numpy polynomials (coefficients highest power first, as in
``scipy.signal``). The loop (one horizontal axis, roll = pitch = 0) is Fig. 4 with plant ``P_t = 1/m`` (force to
acceleration), nominal ``P_bar_t = 1/m_bar``, DOB ``Q = Q_t^h``, position PID ``K_tp``, velocity PID ``K_tv``
and admittance ``K_adm``; the force command is ``F* = m_bar K_tv (K_tp (x_r - x) - s x)`` and ``x_r = K_adm E_f_hat``.

Derived from that loop (and checked against it in the tests):

* Eq. (10): ``D_h = Q (m_bar K_tv K_tp K_adm - 1)``, ``L = m_bar K_tv (K_tp + s)``,
  ``G_h = (1 + D_h) / ((m + D_h (m - m_bar)) s^2 + L)``; ``A_h = G_h s^2``.
* Eq. (11): ``G_bar_h = K_tv K_tp K_adm / (s^2 + K_tv s + K_tv K_tp)`` (the printed ``K_tp K_tp`` is a typo: with
  ``Q = 1`` and ``m = m_bar`` Eq. (10) gives ``K_tv K_tp``).
* Eq. (12): ``P_t = P_bar_t (1 + Delta_t)``, ``Delta_t = m_bar/m - 1 in [m_bar/m_max - 1, 0]``.
* Eq. (13): with the loop cut at the plant, ``u = R_h x``, ``R_h = (D_h m_bar s^2 - L) / (1 + D_h)``, and
  ``S_h = P_bar R_h (1 - P_bar R_h)^-1 = (D_h m_bar s^2 - L) / (m_bar s^2 + L)``. (Eq. (13) as printed mixes
  ``m_bar - 1/D_h`` and drops ``m_bar`` before ``K_tv``, which is dimensionally inconsistent; this is the expression
  that the loop of Fig. 4 and Eq. (10) give, and ``1 - Delta S_h = 0`` reproduces the characteristic equation.)
* Eq. (14): small gain ``||S_h||_inf < 1/||Delta_t||_inf``.

The exact check builds the closed-loop characteristic polynomial as the determinant of the loop's polynomial matrix
(unknowns x, E_f_hat, a*) and inspects its roots. Admittance without a spring leaves one root at s = 0 (the reference
stays where the operator leaves it); that root is reported and not counted as unstable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.lti import lowpass_tf, pid_tf
from replay.params import Params

__all__ = [
    "Tf",
    "analyze",
    "closed_loop_polynomial",
    "closed_loop_stable",
    "horizontal_loop",
    "plot_figure5",
]

FloatArray = NDArray[np.float64]
FIG5_CUTOFFS: tuple[float, ...] = (1.0, 10.0, 100.0)


def _trim(p: ArrayLike) -> FloatArray:
    a = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(a)
    return a[nz[0] :] if nz.size else np.zeros(1)


@dataclass(frozen=True)
class Tf:
    """Rational transfer function ``num(s)/den(s)`` (no automatic cancellation)."""

    num: FloatArray
    den: FloatArray

    @classmethod
    def of(cls, num: ArrayLike, den: ArrayLike = (1.0,)) -> Tf:
        return cls(_trim(num), _trim(den))

    @classmethod
    def s(cls) -> Tf:
        return cls.of([1.0, 0.0])

    def _coerce(self, other: Tf | float) -> Tf:
        return other if isinstance(other, Tf) else Tf.of([float(other)])

    def __add__(self, other: Tf | float) -> Tf:
        o = self._coerce(other)
        return Tf.of(np.polyadd(np.polymul(self.num, o.den), np.polymul(o.num, self.den)), np.polymul(self.den, o.den))

    __radd__ = __add__

    def __neg__(self) -> Tf:
        return Tf(-self.num, self.den)

    def __sub__(self, other: Tf | float) -> Tf:
        return self + (-self._coerce(other))

    def __rsub__(self, other: Tf | float) -> Tf:
        return self._coerce(other) - self

    def __mul__(self, other: Tf | float) -> Tf:
        o = self._coerce(other)
        return Tf.of(np.polymul(self.num, o.num), np.polymul(self.den, o.den))

    __rmul__ = __mul__

    def __truediv__(self, other: Tf | float) -> Tf:
        o = self._coerce(other)
        return Tf.of(np.polymul(self.num, o.den), np.polymul(self.den, o.num))

    def __call__(self, s: ArrayLike) -> NDArray[np.complex128]:
        sa = np.asarray(s, dtype=complex)
        out: NDArray[np.complex128] = np.asarray(np.polyval(self.num, sa) / np.polyval(self.den, sa), dtype=complex)
        return out

    def freqresp(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """Frequency response at ``omega`` rad/s."""
        return self(1j * np.asarray(omega, dtype=float))


def _tf(pair: tuple[FloatArray, FloatArray]) -> Tf:
    return Tf.of(*pair)


@dataclass(frozen=True)
class HorizontalLoop:
    """Transfer functions of the horizontal loop for true mass ``m`` (see the module docstring)."""

    m: float
    m_bar: float
    Q: Tf
    K_tp: Tf
    K_tv: Tf
    K_adm: Tf
    D_h: Tf
    L: Tf
    G_h: Tf
    A_h: Tf
    G_bar_h: Tf
    A_bar_h: Tf
    R_h: Tf
    S_h: Tf


def horizontal_loop(
    params: Params, m: float | None = None, q_cutoff: float | None = None, derivative_cutoff: float = np.inf
) -> HorizontalLoop:
    """Eq. (10), (11), (13) for true mass ``m`` (default m_bar) and Q cut-off (default the profile's Q_t^h).

    ``derivative_cutoff=inf`` uses Table I's PID forms exactly; pass ``params.pid.derivative_cutoff`` to analyse the
    filtered derivative the discrete blocks implement.
    """
    m_bar = params.nominal.mass
    mm = m_bar if m is None else float(m)
    qh = params.dob.translational.horizontal
    Q = _tf(lowpass_tf(qh.cutoff if q_cutoff is None else q_cutoff, qh.order, qh.damping))
    tp, tv, ah = params.pid.position.horizontal, params.pid.velocity.horizontal, params.admittance.horizontal
    K_tp = _tf(pid_tf(tp.D, tp.P, tp.I, derivative_cutoff))
    K_tv = _tf(pid_tf(tv.D, tv.P, tv.I, derivative_cutoff))
    K_adm = Tf.of([1.0], [ah.M, ah.D, 0.0])  # Eq. (5)
    s = Tf.s()
    s2 = s * s
    D_h = Q * (m_bar * K_tv * K_tp * K_adm - 1.0)  # Eq. (10)
    L = m_bar * K_tv * (K_tp + s)  # Eq. (10)
    G_h = (1.0 + D_h) / ((mm + D_h * (mm - m_bar)) * s2 + L)  # Eq. (10)
    G_bar_h = K_tv * K_tp * K_adm / (s2 + K_tv * s + K_tv * K_tp)  # Eq. (11)
    R_h = (D_h * m_bar * s2 - L) / (1.0 + D_h)  # Eq. (13), derived (see module docstring)
    S_h = (D_h * m_bar * s2 - L) / (m_bar * s2 + L)  # Eq. (13): P_bar R_h (1 - P_bar R_h)^-1
    return HorizontalLoop(mm, m_bar, Q, K_tp, K_tv, K_adm, D_h, L, G_h, G_h * s2, G_bar_h, G_bar_h * s2, R_h, S_h)


def closed_loop_polynomial(loop: HorizontalLoop) -> FloatArray:
    """Characteristic polynomial of the closed horizontal loop (plant 1/(m s^2)), highest power first.

    Determinant of the polynomial matrix of the loop equations in (x, E_f_hat, a*):
    plant ``m s^2 x + E - m_bar a* = f_h``; DOB ``-nq m_bar s^2 x + (dq - nq) E + nq m_bar a* = 0``;
    controller ``ntv (ntp + s dtp) da x - ntv ntp na E + dtv dtp da a* = 0``.
    """
    m, mb = loop.m, loop.m_bar
    nq, dq = loop.Q.num, loop.Q.den
    ntp, dtp = loop.K_tp.num, loop.K_tp.den
    ntv, dtv = loop.K_tv.num, loop.K_tv.den
    na, da = loop.K_adm.num, loop.K_adm.den
    mul, add, sub = np.polymul, np.polyadd, np.polysub
    s2 = np.array([1.0, 0.0, 0.0])
    a = [
        [m * s2, np.array([1.0]), np.array([-mb])],
        [-mb * mul(nq, s2), sub(dq, nq), mb * nq],
        [mul(mul(ntv, add(ntp, mul([1.0, 0.0], dtp))), da), -mul(mul(ntv, ntp), na), mul(mul(dtv, dtp), da)],
    ]

    def minor(r0: int, r1: int, c0: int, c1: int) -> FloatArray:
        return sub(mul(a[r0][c0], a[r1][c1]), mul(a[r0][c1], a[r1][c0]))

    det = add(
        sub(mul(a[0][0], minor(1, 2, 1, 2)), mul(a[0][1], minor(1, 2, 0, 2))),
        mul(a[0][2], minor(1, 2, 0, 1)),
    )
    return _trim(det)


def closed_loop_stable(loop: HorizontalLoop, tol: float = 1e-9) -> tuple[bool, NDArray[np.complex128], int]:
    """Exact pole check: ``(stable, poles, n_origin)``.

    Roots at the origin (trailing zero coefficients, the spring-less admittance mode) are split off and counted;
    the loop is stable when there is at most one of them and every other root has a negative real part.
    """
    poly = closed_loop_polynomial(loop)
    scale = np.max(np.abs(poly))
    n0 = 0
    while poly.size > 1 and abs(poly[-1]) <= tol * scale:
        poly = poly[:-1]
        n0 += 1
    poles = np.asarray(np.roots(poly), dtype=complex)
    return bool(n0 <= 1 and np.all(poles.real < 0)), poles, n0


def _max_payload(params: Params, cap_ratio: float, derivative_cutoff: float) -> tuple[float, bool]:
    """Largest payload (kg) with a stable closed loop, searching m upward from m_bar to ``cap_ratio * m_bar``."""
    m_bar = params.nominal.mass

    def stable(m: float) -> bool:
        return closed_loop_stable(horizontal_loop(params, m, derivative_cutoff=derivative_cutoff))[0]

    if not stable(m_bar):
        return 0.0, False
    grid = m_bar * np.geomspace(1.0, cap_ratio, 200)
    last = grid[0]
    for m in grid[1:]:
        if not stable(float(m)):
            lo, hi = float(last), float(m)
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return lo - m_bar, False
        last = m
    return float(grid[-1]) - m_bar, True


def _bode(tf: Tf, omega: FloatArray) -> dict[str, FloatArray]:
    h = tf.freqresp(omega)
    return {"mag_db": 20.0 * np.log10(np.abs(h)), "phase_deg": np.rad2deg(np.unwrap(np.angle(h)))}


def analyze(
    params: Params,
    *,
    omega: ArrayLike | None = None,
    n_masses: int = 5,
    q_cutoffs: Sequence[float] = FIG5_CUTOFFS,
    cap_ratio: float = 100.0,
    derivative_cutoff: float = np.inf,
) -> dict[str, Any]:
    """Eq. (10)-(14) and Fig. 5 for ``params`` (horizontal loop).

    Returns a plain dict:

    * ``"small_gain"``: ``{"S_inf", "inv_delta_inf", "stable", "omega_peak"}`` for the profile's Q (Eq. 13-14), with
      ``inv_delta_inf = 1/(1 - m_bar/m_max)`` (Eq. 12);
    * ``"small_gain_by_cutoff"``: the same per Fig. 5 cut-off;
    * ``"poles_stable_up_to_kg"``: largest payload (kg above m_bar) whose exact closed loop is stable, searched up to
      ``cap_ratio * m_bar`` (``"poles_capped"`` True when the cap was reached without losing stability);
    * ``"poles_stable_m_max"``: exact check at every mass of the Fig. 5 range;
    * ``"thrust_limited_payload_kg"``: ``4 * thrust_max / g - m_bar``;
    * ``"bode"``: ``{"omega", "masses", "cases": [{"q_cutoff", "nominal": {mag_db, phase_deg},
      "by_mass": [{mag_db, phase_deg}, ...]}], "S_h": {mag_db, phase_deg}, "inv_delta_db"}``.
    """
    w = np.logspace(-3, 4, 20001) if omega is None else np.asarray(omega, dtype=float)
    m_bar = params.nominal.mass
    m_max = params.nominal.max_mass_ratio * m_bar
    masses = np.linspace(m_bar, m_max, n_masses)
    delta_inf = abs(m_bar / m_max - 1.0)  # Eq. (12)
    inv_delta = np.inf if delta_inf == 0 else 1.0 / delta_inf

    def small_gain(q: float | None) -> dict[str, Any]:
        mag = np.abs(horizontal_loop(params, q_cutoff=q, derivative_cutoff=derivative_cutoff).S_h.freqresp(w))
        i = int(np.argmax(mag))
        return {
            "S_inf": float(mag[i]),
            "inv_delta_inf": float(inv_delta),
            "stable": bool(mag[i] < inv_delta),  # Eq. (14)
            "omega_peak": float(w[i]),
        }

    cases = []
    for qc in q_cutoffs:
        loops = [horizontal_loop(params, m, qc, derivative_cutoff) for m in masses]
        cases.append(
            {
                "q_cutoff": float(qc),
                "nominal": _bode(loops[0].A_bar_h, w),
                "by_mass": [_bode(lp.A_h, w) for lp in loops],
            }
        )
    nominal_loop = horizontal_loop(params, derivative_cutoff=derivative_cutoff)
    payload, capped = _max_payload(params, cap_ratio, derivative_cutoff)
    rotors = params.vehicle.rotors
    return {
        "small_gain": small_gain(None),
        "small_gain_by_cutoff": {float(q): small_gain(q) for q in q_cutoffs},
        "poles_stable_up_to_kg": payload,
        "poles_capped": capped,
        "poles_stable_m_max": all(
            closed_loop_stable(horizontal_loop(params, m, derivative_cutoff=derivative_cutoff))[0] for m in masses
        ),
        "thrust_limited_payload_kg": len(rotors.spin) * rotors.thrust_max / params.vehicle.gravity - m_bar,
        "bode": {
            "omega": w,
            "masses": masses,
            "cases": cases,
            "S_h": _bode(nominal_loop.S_h, w),
            "inv_delta_db": float(20 * np.log10(inv_delta)) if np.isfinite(inv_delta) else np.inf,
        },
    }


def plot_figure5(result: dict[str, Any], directory: str | Path) -> list[Path]:
    """Write Fig. 5-style PNGs (A_h Bode per Q cut-off, |S_h| vs 1/||Delta||) into ``directory``; returns paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from palletrone_logs.atomic import atomic_path
    from palletrone_logs.errors import OutputError

    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a file of that name, a read-only parent
        raise OutputError(out, f"cannot make the plot directory: {err.strerror or err}") from err
    bode = result["bode"]
    w = bode["omega"]
    cases = bode["cases"]
    fig, axes = plt.subplots(2, len(cases) + 1, figsize=(4 * (len(cases) + 1), 6), squeeze=False)
    for c, case in enumerate(cases):
        for mass, resp in zip(bode["masses"], case["by_mass"], strict=True):
            axes[0, c].semilogx(w, resp["mag_db"], label=f"m = {mass:.2f} kg")
            axes[1, c].semilogx(w, resp["phase_deg"])
        axes[0, c].semilogx(w, case["nominal"]["mag_db"], "k-.", label="nominal")
        axes[1, c].semilogx(w, case["nominal"]["phase_deg"], "k-.")
        axes[0, c].set_title(f"A_h(s), Q cut-off {case['q_cutoff']:g} rad/s")
        axes[1, c].set_xlabel("rad/s")
    axes[0, 0].set_ylabel("magnitude (dB)")
    axes[1, 0].set_ylabel("phase (deg)")
    axes[0, 0].legend(fontsize=7)
    last = axes[0, -1]
    last.semilogx(w, bode["S_h"]["mag_db"], label="|S_h|")
    last.axhline(bode["inv_delta_db"], color="r", ls="--", label="1/||Delta_t||")
    last.set_title("small gain, Eq. (14)")
    last.legend(fontsize=7)
    axes[1, -1].axis("off")
    fig.tight_layout()
    path = out / "figure5.png"
    try:
        with atomic_path(path) as tmp:  # written whole or not at all; a directory of that name is refused
            fig.savefig(tmp, format="png", dpi=100)
    finally:
        plt.close(fig)
    return [path]
