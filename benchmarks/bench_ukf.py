"""Benchmark: the compiled UKF loop (``ident.estimators.ukf._ukf_loop``) beside the loop it replaced.

What is measured (one process; ``--repeat`` runs each, before and after alternating so that drifting machine load hits
both alike; medians shown)
------------------------------------------------------------------------------------------------------------------
* The inputs: ``ukf.setup(FlightInputs(load(--log), load_profile(--profile)), augmented)`` for ``ukf`` (18 states)
  and ``ukf-dm`` (19, with Δm), on the real flight (``sample_logs/exp3-cargo.mcap``: 12 s at 1 kHz), then tiled to
  ``--samples`` IMU samples (default 600,000: a 10-minute 1 kHz flight; 0 = the flight as it is). Not timed.
* **before**: the loop as it was at commit 9b2a88c, kept verbatim below (``old_ukf_loop`` with the model functions it
  called then, not inlined), compiled with numba here. **after**: ``ukf.run_numba`` (the current loop).
* µs per IMU sample of each (wall clock; process CPU time beside it, since the machine may be shared), the speed-up
  (target >= 2x), and the states' agreement: max over samples and states of |X_after - X_before| / scale, scale =
  the state's largest |X_before| (at least 1e-3, as ``tests/ident/test_estimators.py``), target <= 1e-9 on the real
  flight. On the tiled flight the jumps at the joins (position, attitude, velocity back to the start) make the filter
  as sensitive as that to rounding alone: there the table also gives the old loop against itself with P0 scaled by
  (1 + 4e-16), the floor any reordering of the sums meets.
* The compile (or cache-load) time of both loops before the timing.

Usage::

    .venv/bin/python benchmarks/bench_ukf.py
    .venv/bin/python benchmarks/bench_ukf.py --samples 0 --repeat 5        # the real flight only (quicker)
    .venv/bin/python benchmarks/bench_ukf.py --markdown benchmarks/out/ukf.md
    .venv/bin/python benchmarks/bench_ukf.py --readme        # rewrite the README's bench-ukf block
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, machine_line, output_options, parser, write_table  # noqa: E402
from ident.estimators import ukf  # noqa: E402
from ident.estimators.base import FlightInputs  # noqa: E402
from palletrone_logs import load  # noqa: E402
from replay.params import load_profile  # noqa: E402

FloatArray = NDArray[np.float64]
TARGET_SPEEDUP = 2.0
TARGET_DEV = 1e-9
BEFORE = "9b2a88c"  # the commit whose loop is kept verbatim below
PACKAGES = ("palletrone_logs", "replay", "ident")  # what the benchmark exercises (the code fingerprint covers these)
README_BLOCK = "bench-ukf"


# ---- before: ident/estimators/ukf.py at commit 9b2a88c, verbatim but for the old_ prefix ---------------------------
@njit(cache=True, fastmath=True, inline="always")
def old_trig(x: FloatArray, out: FloatArray) -> None:  # pragma: no cover - jit
    """cos φ, sin φ, cos θ, sin θ, cos ψ, sin ψ of the state's Euler angles into ``out`` (6,)."""
    out[0], out[1], out[2], out[3] = np.cos(x[6]), np.sin(x[6]), np.cos(x[7]), np.sin(x[7])
    out[4], out[5] = np.cos(x[8]), np.sin(x[8])


@njit(cache=True, fastmath=True, inline="always")
def old_rot(c: FloatArray) -> tuple[float, float, float, float, float, float, float, float, float, float, float,
                                    float, float, float]:  # pragma: no cover - jit
    """G_R_B = Rz(ψ) Ry(θ) Rx(φ) from :func:`old_trig`'s ``c``, row by row, then cos φ, sin φ, cos θ, sin θ."""
    cf, sf, ct, st, cp, sp = c[0], c[1], c[2], c[3], c[4], c[5]
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf, cf, sf, ct, st, 0.0)


@njit(cache=True, fastmath=True)
def old_fx_into(x: FloatArray, c: FloatArray, dt: float, u: FloatArray, m_bar: float, J: FloatArray, r_h: FloatArray,
                g: float, augmented: bool, out: FloatArray) -> None:  # pragma: no cover - jit
    """The process model (``ukf._fx_into``) as it was."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22, cf, sf, ct, st, _ = old_rot(c)
    m = m_bar + x[18] if augmented else m_bar
    for i in range(12, x.shape[0]):
        out[i] = x[i]
    for i in range(3):
        out[i] = x[i] + dt * x[3 + i]
    out[3] = x[3] + dt * (x[12] + r00 * u[0] + r01 * u[1] + r02 * u[2]) / m
    out[4] = x[4] + dt * (x[13] + r10 * u[0] + r11 * u[1] + r12 * u[2]) / m
    out[5] = x[5] + dt * (x[14] + r20 * u[0] + r21 * u[1] + r22 * u[2]) / m + dt * g
    p, q, r = x[9], x[10], x[11]
    out[6] = x[6] + dt * (p + (q * sf + r * cf) * st / ct)
    out[7] = x[7] + dt * (q * cf - r * sf)
    out[8] = x[8] + dt * (q * sf + r * cf) / ct
    t0, t1, t2 = x[15], x[16], x[17]
    if augmented:
        f0 = r00 * x[12] + r10 * x[13] + r20 * x[14]
        f1 = r01 * x[12] + r11 * x[13] + r21 * x[14]
        f2 = r02 * x[12] + r12 * x[13] + r22 * x[14]
        t0 += r_h[1] * f2 - r_h[2] * f1
        t1 += r_h[2] * f0 - r_h[0] * f2
        t2 += r_h[0] * f1 - r_h[1] * f0
    Jw0, Jw1, Jw2 = J[0] * p, J[1] * q, J[2] * r
    out[9] = p + dt * (u[3] + t0 - (q * Jw2 - r * Jw1)) / J[0]
    out[10] = q + dt * (u[4] + t1 - (r * Jw0 - p * Jw2)) / J[1]
    out[11] = r + dt * (u[5] + t2 - (p * Jw1 - q * Jw0)) / J[2]


@njit(cache=True, fastmath=True)
def old_hx_into(x: FloatArray, c: FloatArray, u: FloatArray, m_bar: float, augmented: bool, with_pose: bool,
                z: FloatArray) -> None:  # pragma: no cover - jit
    """The measurement model (``ukf._hx_into``) as it was."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22, _, _, _, _, _ = old_rot(c)
    m = m_bar + x[18] if augmented else m_bar
    z[0] = (u[0] + r00 * x[12] + r10 * x[13] + r20 * x[14]) / m
    z[1] = (u[1] + r01 * x[12] + r11 * x[13] + r21 * x[14]) / m
    z[2] = (u[2] + r02 * x[12] + r12 * x[13] + r22 * x[14]) / m
    for i in range(3):
        z[3 + i] = x[9 + i]
    if with_pose:
        for i in range(3):
            z[6 + i] = x[i]
            z[9 + i] = x[6 + i]


@njit(cache=True)
def old_wrap(a: float) -> float:  # pragma: no cover - jit
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True, fastmath=True)
def old_chol(A: FloatArray, n: int, L: FloatArray) -> None:  # pragma: no cover - jit
    """Lower Cholesky factor of A[:n, :n] into L[:n, :n] (A = L Lᵀ)."""
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if d <= 0.0:
            raise ValueError("UKF covariance lost positive definiteness")
        ljj = np.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / ljj
        for i in range(j):
            L[i, j] = 0.0


@njit(cache=True, fastmath=True)
def old_sigmas_into(x: FloatArray, P: FloatArray, scale: float, L: FloatArray,
                    s: FloatArray) -> None:  # pragma: no cover - jit
    """Sigma points x, x ± sqrt(n + λ) columns of chol(P) (filterpy's upper factor's rows)."""
    n = x.shape[0]
    old_chol(P, n, L)
    for i in range(n):
        s[0, i] = x[i]
    for k in range(n):
        for i in range(n):
            d = scale * L[i, k]
            s[k + 1, i] = x[i] + d
            s[n + k + 1, i] = x[i] - d


@njit(cache=True, fastmath=True, nogil=True)
def old_ukf_loop(x0: FloatArray, P0: FloatArray, Q: FloatArray, R_imu: FloatArray, R_full: FloatArray, u: FloatArray,
                 z_imu: FloatArray, z_pose: FloatArray, pose_new: NDArray[np.bool_], dt: float, m_bar: float,
                 J: FloatArray, r_h: FloatArray, g: float, augmented: bool, Wm: FloatArray, Wc: FloatArray,
                 lam: float) -> FloatArray:  # pragma: no cover - jit
    """The compiled UKF as it was: states (N, n)."""
    N = u.shape[0]
    n = x0.shape[0]
    ns = 2 * n + 1
    scale = np.sqrt(n + lam)
    out = np.empty((N, n))
    x = x0.copy()
    P = P0.copy()
    out[0] = x
    s = np.empty((ns, n))
    sf = np.empty((ns, n))
    L = np.zeros((n, n))
    D = np.empty((n, ns))
    WD = np.empty((n, ns))
    sh = np.empty((ns, 12))
    Dz = np.empty((12, ns))
    S = np.empty((12, 12))
    LS = np.zeros((12, 12))
    Pxz = np.empty((n, 12))
    K = np.empty((n, 12))
    z = np.empty(12)
    zp = np.empty(12)
    tmp = np.empty(12)
    trg0 = np.empty(6)
    trg = np.empty(6)
    for k in range(1, N):
        old_sigmas_into(x, P, scale, L, s)
        old_trig(x, trg0)
        for i in range(ns):
            if s[i, 6] == x[6] and s[i, 7] == x[7] and s[i, 8] == x[8]:
                old_fx_into(s[i], trg0, dt, u[k], m_bar, J, r_h, g, augmented, sf[i])
            else:
                old_trig(s[i], trg)
                old_fx_into(s[i], trg, dt, u[k], m_bar, J, r_h, g, augmented, sf[i])
        for a in range(n):
            acc = 0.0
            for i in range(ns):
                acc += Wm[i] * sf[i, a]
            x[a] = acc
        for a in range(n):
            for i in range(ns):
                D[a, i] = sf[i, a] - x[a]
                WD[a, i] = Wc[i] * D[a, i]
        for a in range(n):
            for b in range(a, n):
                acc = 0.0
                for i in range(ns):
                    acc += WD[a, i] * D[b, i]
                P[a, b] = acc + Q[a, b]
                P[b, a] = P[a, b]
        old_sigmas_into(x, P, scale, L, s)
        with_pose = pose_new[k]
        nz = 12 if with_pose else 6
        for j in range(6):
            z[j] = z_imu[k, j]
        if with_pose:
            for j in range(6):
                z[6 + j] = z_pose[k, j]
        old_trig(x, trg0)
        for i in range(ns):
            if s[i, 6] == x[6] and s[i, 7] == x[7] and s[i, 8] == x[8]:
                old_hx_into(s[i], trg0, u[k], m_bar, augmented, with_pose, sh[i])
            else:
                old_trig(s[i], trg)
                old_hx_into(s[i], trg, u[k], m_bar, augmented, with_pose, sh[i])
        for j in range(nz):
            acc = 0.0
            for i in range(ns):
                acc += Wm[i] * sh[i, j]
            zp[j] = acc
        for j in range(nz):
            for i in range(ns):
                d = sh[i, j] - zp[j]
                Dz[j, i] = old_wrap(d) if j >= 9 else d
        for a in range(n):
            for i in range(ns):
                WD[a, i] = Wc[i] * (s[i, a] - x[a])
        for a in range(nz):
            for b in range(a, nz):
                acc = 0.0
                for i in range(ns):
                    acc += Wc[i] * Dz[a, i] * Dz[b, i]
                S[a, b] = acc + (R_full[a, b] if with_pose else R_imu[a, b])
                S[b, a] = S[a, b]
        for a in range(n):
            for b in range(nz):
                acc = 0.0
                for i in range(ns):
                    acc += WD[a, i] * Dz[b, i]
                Pxz[a, b] = acc
        old_chol(S, nz, LS)
        for a in range(n):
            for j in range(nz):
                v = Pxz[a, j]
                for c in range(j):
                    v -= LS[j, c] * tmp[c]
                tmp[j] = v / LS[j, j]
            for j in range(nz - 1, -1, -1):
                v = tmp[j]
                for c in range(j + 1, nz):
                    v -= LS[c, j] * K[a, c]
                K[a, j] = v / LS[j, j]
        for j in range(nz):
            d = z[j] - zp[j]
            tmp[j] = old_wrap(d) if j >= 9 else d
        for a in range(n):
            acc = 0.0
            for j in range(nz):
                acc += K[a, j] * tmp[j]
            x[a] += acc
        for a in range(n):
            for b in range(a, n):
                acc = 0.0
                for j in range(nz):
                    acc += K[a, j] * Pxz[b, j]
                P[a, b] -= acc
                if b != a:
                    P[b, a] = P[a, b]
        out[k] = x
    return out
# ---- end of before ----------------------------------------------------------------------------------------------


def run_before(su: ukf.UkfSetup) -> FloatArray:
    """The old loop on ``su``: states (N, n)."""
    Wm, Wc, lam = ukf.weights(su.n)
    out: FloatArray = old_ukf_loop(su.x0, su.P0, su.Q, su.R_imu, su.R_full, su.u, su.z_imu, su.z_pose, su.pose_new,
                                   su.dt, su.m_bar, su.J, su.r_h, su.g, su.augmented, Wm, Wc, lam)
    return out


def tiled(su: ukf.UkfSetup, samples: int) -> ukf.UkfSetup:
    """``su`` with its inputs and measurements repeated to ``samples`` samples (0: ``su`` itself)."""
    if samples <= 0:
        return su
    reps = -(-samples // len(su.u))

    def tile(a: NDArray[Any]) -> NDArray[Any]:
        return np.ascontiguousarray(np.concatenate([a] * reps)[:samples])

    return dataclasses.replace(su, u=tile(su.u), f_imu=tile(su.f_imu), gyro=tile(su.gyro), position=tile(su.position),
                               euler=tile(su.euler), pose_new=tile(su.pose_new))


def deviation(X: FloatArray, X_ref: FloatArray) -> float:
    """max |X - X_ref| / scale, scale = each state's largest |X_ref| (at least 1e-3); X, X_ref (N, n)."""
    scale = np.maximum(np.abs(X_ref).max(axis=0), 1e-3)
    return float(np.max(np.abs(X - X_ref) / scale))


def measure(name: str, su: ukf.UkfSetup, samples: int, repeat: int) -> dict[str, Any]:
    """Compile, check on the real flight, then time before/after alternately on the tiled one."""
    t0 = time.perf_counter()
    run_before(su.window(10))
    ukf.run_numba(su.window(10))
    compile_s = time.perf_counter() - t0
    dev_real = deviation(ukf.run_numba(su), run_before(su))
    floor_real = deviation(run_before(dataclasses.replace(su, P0=su.P0 * (1 + 4e-16))), run_before(su))
    long = tiled(su, samples)
    n = len(long.u)
    runs: dict[str, list[tuple[float, float]]] = {"before": [], "after": []}
    X: dict[str, FloatArray] = {}
    for _ in range(repeat):
        for what, fn in (("before", run_before), ("after", ukf.run_numba)):
            X.pop(what, None)
            w0, c0 = time.perf_counter(), time.process_time()
            X[what] = fn(long)
            runs[what].append((time.perf_counter() - w0, time.process_time() - c0))
    res: dict[str, Any] = {"name": name, "states": su.n, "samples": n, "compile_s": compile_s,
                           "dev_real": dev_real, "floor_real": floor_real}
    for what, rr in runs.items():
        res[f"{what}_us"] = 1e6 * statistics.median(r[0] for r in rr) / n
        res[f"{what}_all"] = [1e6 * r[0] / n for r in rr]
        res[f"{what}_cpu_us"] = 1e6 * statistics.median(r[1] for r in rr) / n
    res["speedup"] = res["before_us"] / res["after_us"]
    if samples > 0:
        res["dev_long"] = deviation(X["after"], X["before"])
        del X
        res["floor_long"] = deviation(run_before(dataclasses.replace(long, P0=long.P0 * (1 + 4e-16))),
                                      run_before(long))
    return res


def _mark(ok: bool) -> str:
    return "ok" if ok else "**MISSED**"


def markdown(args: argparse.Namespace, results: list[dict[str, Any]], prov: Provenance) -> str:
    log = args.log.resolve()
    log_name = log.relative_to(ROOT) if log.is_relative_to(ROOT) else log
    tiling = (f"tiled to {args.samples:,} IMU samples" if args.samples > 0 else "as it is")
    lines = [
        f"#### UKF loop benchmark: `{log_name}` {tiling}, profile `{args.profile}`, medians of {args.repeat}",
        "",
        prov.line(),
        "",
        f"{machine_line()}. Before: the loop of commit {BEFORE} (kept in this file); after: `ukf.run_numba`; "
        "run alternately in this process.",
        "",
        "| estimator | states | samples | before µs/sample | after µs/sample | speed-up | CPU µs/sample before / "
        "after | max dev. real flight (own rounding floor) | max dev. tiled (own rounding floor) | compile/load s |",
        "|---|---:|---:|---:|---:|---:|---:|---|---|---:|",
    ]
    for r in results:
        long = (f"{r['dev_long']:.1e} ({r['floor_long']:.1e})" if "dev_long" in r else "—")
        lines.append(
            f"| {r['name']} | {r['states']} | {r['samples']:,} | {r['before_us']:.2f} "
            f"({', '.join(f'{x:.2f}' for x in r['before_all'])}) | {r['after_us']:.2f} "
            f"({', '.join(f'{x:.2f}' for x in r['after_all'])}) | {r['speedup']:.2f}x "
            f"{_mark(r['speedup'] >= TARGET_SPEEDUP)} | {r['before_cpu_us']:.2f} / {r['after_cpu_us']:.2f} "
            f"| {r['dev_real']:.1e} ({r['floor_real']:.1e}) {_mark(r['dev_real'] <= TARGET_DEV)} | {long} "
            f"| {r['compile_s']:.1f} |")
    lines += ["", f"Targets: speed-up >= {TARGET_SPEEDUP:g}x, max deviation <= {TARGET_DEV:g} on the real flight "
              "(relative to each state's largest magnitude). Deviations in parentheses: the old loop against itself "
              "with P0 scaled by (1 + 4e-16).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--log", type=Path, default=ROOT / "sample_logs" / "exp3-cargo.mcap", help="the flight")
    ap.add_argument("--profile", default="paper", help="parameter profile (paper)")
    ap.add_argument("--samples", type=int, default=600_000,
                    help="tile the flight to this many IMU samples for the timing (600000; 0: as it is)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, median shown (3)")
    ap.add_argument("--variants", default="ukf,ukf-dm", help="ukf (18 states) and/or ukf-dm (19, with Δm)")
    output_options(ap)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    prov = Provenance.start(__file__, argv, PACKAGES)
    inp = FlightInputs(load(args.log), load_profile(args.profile))
    results = []
    for name in args.variants.split(","):
        if name not in ("ukf", "ukf-dm"):
            ap.error(f"--variants: unknown {name!r} (ukf, ukf-dm)")
        print(f"{name} ...", file=sys.stderr)
        results.append(measure(name, ukf.setup(inp, augmented=name == "ukf-dm"), args.samples, args.repeat))
    prov.finish()
    text = markdown(args, results, prov)
    write_table(text, args, README_BLOCK)
    ok = all(r["speedup"] >= TARGET_SPEEDUP and r["dev_real"] <= TARGET_DEV for r in results)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
