"""The paper's DOB as an estimator of the comparison: ``replay.estimate.estimate`` (the replay's own blocks, Fig. 3
and Eq. 8), nothing re-implemented here."""

from __future__ import annotations

import time

import numpy as np

from replay.estimate import estimate

from .base import EstimatorOutput, FlightInputs


def dob_estimate(inp: FlightInputs, name: str = "dob") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) body FRD from the two DOBs and the Eq. (8) human wrench, on the IMU stamps."""
    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    t0 = time.perf_counter()
    res = estimate(inp.log, inp.params, compare=False)
    seconds = time.perf_counter() - t0
    tab = res.table
    wrench = tab[["dob_fx", "dob_fy", "dob_fz", "dob_tx", "dob_ty", "dob_tz"]].to_numpy()
    human = tab[["human_fx", "human_fy", "human_fz", "human_tz"]].to_numpy()
    return EstimatorOutput(name, np.asarray(tab["t_ns"].to_numpy()), wrench, human, seconds,
                           notes={"wrench_source": res.wrench_source, "warnings": res.warnings})
