"""Control blocks of the Palletrone controller (paper Figs. 3-4).

Every linear block is a frozen object built from :class:`replay.params.Params` holding discrete coefficients
(:class:`replay.blocks.lti.LinearFilter`); it offers ``initial_state()``, ``step(state, u) -> (state, y)`` for the
simulator and ``run(u (N, k)) -> y (N, k)`` (``scipy.signal.lfilter``) for whole-flight replay.

Modules: :mod:`~replay.blocks.lti` (filters, discretization), :mod:`~replay.blocks.dob` (Eq. 4, 7, Fig. 3),
:mod:`~replay.blocks.wrench` (Eq. 8), :mod:`~replay.blocks.admittance` (Eq. 5-6), :mod:`~replay.blocks.pid`
(position/velocity and attitude/rate cascades), :mod:`~replay.blocks.allocation` (wrench <-> rotor thrusts and tilts).
"""
