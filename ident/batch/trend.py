"""The trend plot of a batch table: mass per segment (± std), CoM offset, diag(J) (± std) and the pHRI fidelity
figure across the flights, by start time (``results.parquet`` -> ``results.trend.png`` beside it)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pandas as pd


def trend_path(out: Path) -> Path:
    """``results.parquet`` -> ``results.trend.png`` beside it."""
    return out.with_name(out.stem + ".trend.png")


def flight_order(df: pd.DataFrame) -> list[str]:
    """The files of ``df``, each once, by start time (flights without one first), then by name."""
    first = df.drop_duplicates("file").copy()
    first["_t"] = first["start_time"].fillna("")
    return list(first.sort_values(["_t", "file"], kind="stable")["file"])


def plot_trend(df: pd.DataFrame, png: Path) -> None:
    """Mass per segment (± std), CoM offset, diag(J) (± std, identifiable axes only) and the pHRI fidelity figure
    across the flights of ``df`` (by start time, then file), failed flights shaded, as a PNG at ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np
    from matplotlib.figure import Figure

    files = flight_order(df)
    pos = {f: i for i, f in enumerate(files)}
    failed = df["error"].notna().to_numpy(dtype=bool)
    ok = df[~failed]
    bad_files = sorted(set(df.loc[failed, "file"]), key=pos.__getitem__)
    n = max(1, len(files))
    seg = ok["segment"].to_numpy(dtype=float, na_value=0.0)
    n_seg = int(seg.max()) + 1 if len(seg) else 0
    # flights along x; a flight's segments side by side around it
    x = ok["file"].map(pos).to_numpy(dtype=float) + (0.0 if n_seg <= 1 else (seg - (n_seg - 1) / 2) * 0.3 / (n_seg - 1))

    def col(name: str) -> Any:
        return ok[name].to_numpy(dtype=float, na_value=np.nan)

    fig = Figure(figsize=(min(40.0, max(10.0, 4.0 + 0.35 * n)), 9.0))
    # fixed margins (a layout engine would draw the figure twice): room below for the rotated file names
    fig.subplots_adjust(left=0.07, right=0.91, top=0.92, bottom=0.2, wspace=0.35, hspace=0.15)
    ax_m, ax_c, ax_j, ax_f = fig.subplots(2, 2, sharex=True).ravel()
    for s in range(n_seg):
        m = seg == s
        ax_m.errorbar(x[m], col("mass_kg")[m], yerr=np.nan_to_num(col("mass_std_kg")[m]), fmt="o", capsize=3,
                      label=f"segment {s}")
    ax_m.set(ylabel="mass (kg)", title="mass per segment (± 1 std)")
    ax_c.plot(x, col("com_x_m") * 100, "o", label="x")
    ax_c.plot(x, col("com_y_m") * 100, "^", label="y")
    ax_c.set(ylabel="CoM offset (cm)", title="centre-of-mass offset per segment")
    for j, a in enumerate("xyz"):
        ax_j.errorbar(x + (j - 1) * 0.08, col(f"J_{a}{a}_kgm2"), yerr=np.nan_to_num(col(f"J_{a}{a}_std_kgm2")),
                      fmt="s", capsize=3, label=f"J_{a}{a}")
    ax_j.set(ylabel="inertia (kg·m²)", title="diag(J) (± 1 std), identifiable axes only")
    first = ok.drop_duplicates("file")
    xf = first["file"].map(pos).to_numpy(dtype=float)
    ax_f.plot(xf, first["frf_mag_dev_db_rms"].to_numpy(dtype=float), "o", label="magnitude (dB RMS)")
    ax_p = ax_f.twinx()
    ax_p.plot(xf, first["frf_phase_dev_deg_rms"].to_numpy(dtype=float), "^", color="tab:orange",
              label="phase (deg RMS)")
    ax_f.set(ylabel="magnitude deviation (dB RMS)", title="pHRI fidelity: felt vs nominal Eq. (11)")
    if not np.isfinite(first["frf_mag_dev_db_rms"].to_numpy(dtype=float)).any():
        ax_f.text(0.5, 0.5, "no flight with a coherent band\n(not enough excitation)", ha="center", va="center",
                  transform=ax_f.transAxes, color="0.4")
    ax_p.set_ylabel("phase deviation (deg RMS)")
    step = max(1, math.ceil(n / 40))
    for ax in (ax_m, ax_c, ax_j, ax_f):
        for f in bad_files:
            ax.axvspan(pos[f] - 0.4, pos[f] + 0.4, color="tab:red", alpha=0.15, lw=0)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="upper left")
        ax.grid(True, alpha=0.3)
        ax.set_xlim(-0.6, n - 0.4)
    ax_p.legend(fontsize="small", loc="upper right")
    for ax in (ax_j, ax_f):
        ax.set_xticks(range(0, len(files), step))
        ax.set_xticklabels([Path(f).name for f in files[::step]], rotation=60, ha="right", fontsize="small")
    fig.suptitle(f"{len(files)} flight(s), {len(bad_files)} failed (shaded red)")
    fig.savefig(png, format="png", dpi=90)

