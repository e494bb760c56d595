"""The batch table: one row per flight and mass segment, from an identification report (:func:`report_rows`), in
the table's column order and types (:func:`to_frame`), and merged with the table of an earlier run
(:func:`merge_rows`).

Rows are dicts; the table is a :class:`pandas.DataFrame` with :data:`COLUMNS` first (then the flattened report items
this module does not know by name, sorted), SI units in the column names (``_kg``, ``_m``, ``_kgm2``, ``_s``, ``_hz``),
sorted by file and segment. A flight that could not be identified is one row with ``error`` set and the quantities
empty (NaN / ``<NA>``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from palletrone_logs import OutputError

# the columns of the table, in order (columns of a future report item, e.g. ``rendered_admittance``, come after)
COLUMNS = [
    "file", "content_hash", "format", "start_time", "duration_s", "n_segments", "segment",
    "t_start_s", "t_end_s", "mass_kg", "mass_std_kg",
    "mass_force_balance_kg", "mass_force_balance_std_kg", "mass_dob_bias_kg", "mass_dob_bias_std_kg",
    "mass_vertical_ls_kg", "mass_vertical_ls_std_kg",
    "com_x_m", "com_y_m",
    "J_xx_kgm2", "J_yy_kgm2", "J_zz_kgm2", "J_xx_std_kgm2", "J_yy_std_kgm2", "J_zz_std_kgm2",
    "J_xx_identifiable", "J_yy_identifiable", "J_zz_identifiable",
    "excitation_snr_x", "excitation_snr_y", "excitation_snr_z", "inertia_condition_number", "torque_source",
    "handle_arm_m", "handle_arm_source", "wrench_source",
    "frf_axis", "frf_input", "frf_band_lo_hz", "frf_band_hi_hz", "frf_points",
    "frf_mag_dev_db_rms", "frf_mag_dev_db_max", "frf_phase_dev_deg_rms", "frf_phase_dev_deg_max",
    "frf_model_mag_dev_db_rms", "frf_model_phase_dev_deg_rms",
    "warnings", "n_warnings", "error", "settings", "settings_hash",
]
INT_COLUMNS = ("n_segments", "segment", "frf_points", "n_warnings")
BOOL_COLUMNS = ("J_xx_identifiable", "J_yy_identifiable", "J_zz_identifiable")
KEY_COLUMNS = ("file", "content_hash", "error", "settings_hash", "segment")  # what resuming reads of a table
STR_COLUMNS = ("file", "content_hash", "format", "start_time", "torque_source", "handle_arm_source", "wrench_source",
               "frf_axis", "frf_input", "warnings", "error", "settings", "settings_hash")

SEGMENT_PREFIXES = ("t_start_s", "t_end_s", "mass_", "com_", "J_", "excitation_snr_", "inertia_condition_number")
"""Columns that differ between the segments of one flight (the rest are the flight's)."""


def _num(x: Any) -> float:
    """A report number as a float (None, i.e. not identified, is NaN)."""
    return float("nan") if x is None else float(x)


def _flatten_extra(prefix: str, obj: Any, out: dict[str, Any]) -> None:
    """Scalars of a report item (nested dicts joined with ``_``, short lists indexed) into ``out``."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten_extra(f"{prefix}_{k}", v, out)
    elif isinstance(obj, list | tuple):
        if len(obj) <= 6:
            for i, v in enumerate(obj):
                _flatten_extra(f"{prefix}_{i}", v, out)
    elif isinstance(obj, bool | str):
        out[prefix] = obj
    elif obj is None or isinstance(obj, int | float):
        out[prefix] = _num(obj)
    elif hasattr(obj, "__float__"):  # numpy scalars
        out[prefix] = float(obj)


def report_rows(rep: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows (one per mass segment) of an :func:`ident.cli.identify` report, without the file columns."""
    segs = rep["mass_segments"]
    fid = rep["frf"]["fidelity"]
    band = fid.get("band_hz") or [None, None]
    flight: dict[str, Any] = {
        "n_segments": len(segs),
        "handle_arm_m": _num(rep.get("handle_arm_m")), "handle_arm_source": rep.get("handle_arm_source"),
        "wrench_source": rep.get("wrench_source"),
        "frf_axis": rep["frf"].get("axis"), "frf_input": rep["frf"].get("input"),
        "frf_band_lo_hz": _num(band[0]), "frf_band_hi_hz": _num(band[1]), "frf_points": int(fid.get("points", 0)),
        **{f"frf_{k}": _num(fid.get(k)) for k in ("mag_dev_db_rms", "mag_dev_db_max", "phase_dev_deg_rms",
                                                     "phase_dev_deg_max", "model_mag_dev_db_rms",
                                                     "model_phase_dev_deg_rms")},
        "warnings": "\n".join(rep.get("warnings", [])), "n_warnings": len(rep.get("warnings", [])),
        "error": None,
    }
    known = {"mass_segments", "mass_methods", "com_offset_m", "com_offset_by_segment", "inertia",
             "inertia_by_segment", "handle_arm_m", "handle_arm_source", "wrench_source", "frf", "warnings"}
    for key, item in rep.items():  # report items this table does not know by name (e.g. rendered_admittance)
        if key not in known:
            _flatten_extra(key, item, flight)
    rows = []
    for i, seg in enumerate(segs):
        row: dict[str, Any] = {"segment": i, "t_start_s": _num(seg["t_start_s"]), "t_end_s": _num(seg["t_end_s"]),
                               "mass_kg": _num(seg["mass_kg"]), "mass_std_kg": _num(seg["mass_std_kg"])}
        for route, per_seg in rep["mass_methods"].items():
            row[f"mass_{route}_kg"] = _num(per_seg[i]["mass_kg"])
            row[f"mass_{route}_std_kg"] = _num(per_seg[i]["mass_std_kg"])
        com = rep["com_offset_by_segment"][i]
        row["com_x_m"], row["com_y_m"] = _num(com[0]), _num(com[1])
        inr = rep["inertia_by_segment"][i]
        for j, ax in enumerate("xyz"):
            row[f"J_{ax}{ax}_kgm2"] = _num(inr["J_diag"][j])
            row[f"J_{ax}{ax}_std_kgm2"] = _num(inr["J_std"][j])
            row[f"J_{ax}{ax}_identifiable"] = bool(inr["identifiable"][j])
            row[f"excitation_snr_{ax}"] = _num(inr["excitation_snr"][j])
        row["inertia_condition_number"] = _num(inr["condition_number"])
        row["torque_source"] = inr["torque_source"]
        rows.append({**row, **flight})
    return rows



def to_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Rows in the table's column order and types, sorted by file and segment."""
    df = pd.DataFrame(rows)
    for c in COLUMNS:
        if c not in df:
            df[c] = None
    df = df[COLUMNS + sorted(c for c in df.columns if c not in COLUMNS and c != "traceback")]
    for c in COLUMNS:
        if c in INT_COLUMNS:
            df[c] = pd.to_numeric(df[c]).astype("Int64")
        elif c in BOOL_COLUMNS:
            df[c] = df[c].astype("boolean")
        elif c in STR_COLUMNS:
            df[c] = df[c].astype("string")
        else:
            df[c] = pd.to_numeric(df[c]).astype(float)
    return df.sort_values(["file", "segment"], na_position="first", kind="stable").reset_index(drop=True)


def read_previous(out: Path) -> pd.DataFrame | None:
    """The table of an earlier run at ``out`` (None when there is none); an unusable file is an error."""
    if not out.exists():
        return None
    try:
        df = pd.read_parquet(out)
    except Exception as err:
        raise OutputError(out, f"exists but is not a readable table ({type(err).__name__}); remove it or use "
                               "--force to replace it") from err
    missing = set(KEY_COLUMNS) - set(df.columns)
    if missing:
        raise OutputError(out, f"exists but is not a batch table (no {', '.join(sorted(missing))}); remove it or "
                               "use --force to replace it")
    return df



def records(df: pd.DataFrame) -> list[dict[str, Any]]:
    """The rows of a table as dicts, missing values as ``None``."""
    return [{str(k): (None if v is pd.NA else v) for k, v in r.items()} for r in df.to_dict("records")]




def merge_rows(previous: pd.DataFrame | None, new_rows: list[dict[str, Any]], files: set[str],
               skipped: dict[str, str]) -> list[dict[str, Any]]:
    """The rows of the new table: this run's; for each skipped flight (``skipped``: path -> content hash), the
    earlier rows of its content under its current path; and the earlier rows of flights this run did not look at,
    unless they were recomputed or found under another path and their file is gone (moved)."""
    if previous is None:
        return list(new_rows)
    prev = records(previous)
    by_hash: dict[str, list[dict[str, Any]]] = {}
    for r in prev:
        if r["error"] is None and r["content_hash"] is not None:
            group = by_hash.setdefault(r["content_hash"], [])
            if not group or group[0]["file"] == r["file"]:  # one file's rows per content
                group.append(r)
    carried = [{**r, "file": path} for path, h in skipped.items() for r in by_hash.get(h, [])]
    seen = ({r.get("content_hash") for r in new_rows} | set(skipped.values())) - {None}
    kept = [r for r in prev if r["file"] not in files
            and (r["content_hash"] not in seen or Path(str(r["file"])).exists())]
    return kept + carried + list(new_rows)

