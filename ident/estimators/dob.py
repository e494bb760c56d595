"""The paper's DOB as an estimator of the comparison: ``replay.estimate.estimate`` (the replay's own blocks, Fig. 3
and Eq. 8), nothing re-implemented here."""

from __future__ import annotations

from .base import EstimatorOutput, FlightInputs


def dob_estimate(inp: FlightInputs, name: str = "dob") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) body FRD from the two DOBs and the Eq. (8) human wrench, on the IMU stamps: the flight's
    one replay (:attr:`replay.flight.FlightAnalysis.replay`), shared with the rest of the analysis."""
    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    res = inp.flight.replay
    wrench = res.columns("dob_fx", "dob_fy", "dob_fz", "dob_tx", "dob_ty", "dob_tz")  # views, not copies
    human = res.columns("human_fx", "human_fy", "human_fz", "human_tz")
    return EstimatorOutput(name, inp.t_ns, wrench, human, res.seconds,
                           notes={"wrench_source": res.wrench_source, "warnings": res.warnings})
