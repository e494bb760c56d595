"""Input hygiene for the analyses: non-finite samples and non-increasing stamps, handled visibly.

A recorded flight can carry a glitch — one NaN or inf sample from a driver, a repeated or backwards header stamp.
Fed to a recursive filter, one NaN poisons every later output; fed to a derivative, a repeated stamp divides by zero.
The loaders keep such samples (they are in the file; the quality report names them); the analyses call this module
first and say in their warnings what they did:

* :func:`hold_nonfinite`: each non-finite value is replaced by the last finite value of its channel (the first
  finite one before any), i.e. the sample is treated as a dropped one, zero-order held;
* :func:`increasing`: samples whose stamp is not later than every earlier one are dropped (file order kept).

Nothing is changed in place: new arrays and streams are returned.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog, Stream

FloatArray = NDArray[np.float64]


def hold_nonfinite(x: FloatArray) -> tuple[FloatArray, int]:
    """``x`` (N, k) with every non-finite value replaced by the last finite one of its column (the first finite one
    for a leading run; 0 for a column with none), and the number of samples (rows) that had one."""
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x)
    if not bad.any():
        return x, 0
    rows = int(bad.any(axis=1).sum()) if x.ndim == 2 else int(bad.sum())
    x2 = x.reshape(len(x), -1)
    b2 = bad.reshape(len(x), -1)
    out = np.empty_like(x2)
    idx = np.arange(len(x2))
    for j in range(x2.shape[1]):
        good = ~b2[:, j]
        if not good.any():
            out[:, j] = 0.0
            continue
        last = np.maximum.accumulate(np.where(good, idx, -1))  # index of the last good sample at or before i
        last[last < 0] = int(np.argmax(good))  # a leading bad run takes the first good sample
        out[:, j] = x2[last, j]
    return out.reshape(x.shape), rows


def increasing(t_ns: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Mask (N,) of the samples whose stamp is later than every earlier stamp (the first is always kept)."""
    t = np.asarray(t_ns, dtype=np.int64)
    if len(t) < 2:
        return np.ones(len(t), dtype=bool)
    prev_max = np.maximum.accumulate(t)[:-1]
    keep: NDArray[np.bool_] = np.concatenate([[True], t[1:] > prev_max])
    return keep


def clean_log(log: FlightLog, streams: tuple[str, ...] | None = None, *,
              monotonic: tuple[str, ...] = ()) -> tuple[FlightLog, list[str]]:
    """A copy of ``log`` whose ``streams`` (default all) have non-finite samples held (:func:`hold_nonfinite`) and
    whose ``monotonic`` streams keep only samples with increasing stamps (:func:`increasing`); and the warnings that
    say what was done (nothing when the log is clean: the same log object is returned)."""
    warnings: list[str] = []
    replaced: list[Stream] = []
    for name in streams if streams is not None else tuple(log):
        if name not in log:
            continue
        s = log[name]
        t = np.asarray(s.t_ns)
        data = np.asarray(s.data)
        changed = False
        if name in monotonic:
            keep = increasing(t)
            if not keep.all():
                n_drop = int((~keep).sum())
                warnings.append(f"{name}: {n_drop} sample(s) whose stamp is not later than an earlier one were "
                                f"dropped")
                t, data, changed = t[keep], data[keep], True
        held, n_bad = hold_nonfinite(data)
        if n_bad:
            first = (int(t[np.flatnonzero(~np.isfinite(data).all(axis=1))[0]]) - int(t[0])) * 1e-9 if len(t) else 0.0
            warnings.append(f"{name}: {n_bad} sample(s) with NaN or inf (the first {first:.3f} s after its start) "
                            f"were replaced by the last finite value")
            data, changed = held, True
        if changed:
            replaced.append(Stream(name, t, data, s.channels, s.provenance))
    return (log.with_streams(replaced) if replaced else log), warnings
