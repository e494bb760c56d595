"""palletrone replay layer: control blocks, parameter sets, plant and analysis of the Palletrone pHRI controller.

Sits above :mod:`palletrone_logs` and below ``ident`` / ``dashboards`` (it imports neither of those).

* :mod:`replay.params`: frozen parameter dataclasses, shipped TOML profiles (``paper``, ``lab-2024-01``),
  :func:`~replay.params.load_profile`, :func:`~replay.params.apply_overrides` (``--set key=value``).
* :mod:`replay.blocks`: DOBs (Eq. 4, 7), pHRI wrench (Eq. 8), admittance (Eq. 5-6), PID cascades, allocation; each
  linear block has ``step`` (simulator) and ``run`` (vectorized, lfilter) sharing one set of coefficients.
* :mod:`replay.plant`: 6-DoF rigid body with cargo, actuator lags and sensors (Eq. 1-2).
* :mod:`replay.controller`: the controller of Fig. 4 from the blocks; :mod:`replay.sim`: the closed loop, step by step
  (:mod:`replay.fastsim` compiled; both run a :mod:`replay.simsetup` setup).
* :mod:`replay.analysis`: Eq. 10-14 and Fig. 5.

Conventions: world NED, body FRD; time series are arrays with rows = samples, SI units.
"""
