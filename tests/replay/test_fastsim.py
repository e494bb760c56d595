"""The numba closed loop (replay.fastsim) against the Python reference (replay.sim.run_python), signal by signal.

Each run is short (<= 0.5 s simulated) and is cut from a scenario of :mod:`replay.scenarios` where something happens:
the profiles are evaluated on ``t0 + t`` (the window's wall-clock time) so a 0.5 s run sees a push, a gust or the
pulley, and cargo events are moved into the window. The compiled loop is loaded once per session (``cache=True``:
after the first compile it comes from ``replay/__pycache__``).
"""

from __future__ import annotations

import time
from typing import Any

import numba  # noqa: F401  (a hard dependency, pyproject.toml: without it this module errors, it never skips)
import numpy as np
import pytest

from replay import fastsim
from replay.params import Params, apply_overrides
from replay.plant import NOISE_LAYOUT, Cargo, Plant
from replay.scenarios import CARGO_MASS, get_scenario
from replay.sim import SimResult, prepare, resolve_engine, simulate

TOL = 1e-9  # relative to each signal's largest magnitude (and at least 1e-9 absolute)


@pytest.fixture(scope="module", autouse=True)
def compiled() -> float:
    """Compile, or load from the numba cache, before the timed comparisons; returns the seconds it took."""
    t0 = time.perf_counter()
    fastsim.warm_up()
    return time.perf_counter() - t0


def _window(name: str, params: Params, t0: float, duration: float) -> dict[str, Any]:
    """Keyword arguments of ``simulate`` for ``duration`` s of scenario ``name`` starting at its time ``t0``."""
    sc = get_scenario(name)
    n = round(duration * params.loop.rate_hz)
    t: np.ndarray = np.asarray(t0 + np.arange(n) * params.loop.dt, dtype=np.float64)
    return {
        "human": sc.human(t),
        "cargo": sc.cargo,
        "external": None if sc.external is None else sc.external(t),
        "pulley": sc.pulley,
    }


def _both(params: Params, duration: float, **kw: Any) -> tuple[SimResult, SimResult]:
    return simulate(params, duration, engine="python", **kw), simulate(params, duration, engine="numba", **kw)


def _assert_same(py: SimResult, nb: SimResult) -> None:
    assert list(nb.signals) == list(py.signals)
    np.testing.assert_array_equal(nb.t, py.t)
    for name, ref in py.signals.items():
        got = nb.signals[name]
        assert got.shape == ref.shape, name
        scale = max(1.0, float(np.max(np.abs(ref)))) if ref.size else 1.0
        np.testing.assert_allclose(got, ref, rtol=TOL, atol=TOL * scale, err_msg=name)
    assert nb.plant.mass == py.plant.mass
    np.testing.assert_array_equal(nb.plant.com, py.plant.com)
    np.testing.assert_array_equal(nb.plant.inertia, py.plant.inertia)


CASES: dict[str, tuple[str, float, dict[str, Any]]] = {
    # name: (scenario, window start s, extra simulate kwargs)
    "exp1-x-push-noisy": ("exp1-4dof", 1.2, {"seed": 3}),
    "exp1-yaw-twist-ideal": ("exp1-4dof", 13.4, {"ideal_sensors": True}),
    "exp2-pulley-noisy": ("exp2-pulley", 0.0, {"seed": 1}),
    "exp3-cargo-walk": ("exp3-cargo", 3.5, {"seed": 5}),
    "ident-cargo-event": ("ident-excitation", 1.3, {"cargo_events": ((0.2, Cargo(CARGO_MASS, (0.1, 0.05, -0.25))),)}),
    "wind-gust": ("wind-gust", 1.4, {"seed": 2}),
    "gust-no-admittance": ("wind-gust", 1.4, {"admittance": False, "ideal_sensors": True}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_numba_equals_python(case: str, paper: Params) -> None:
    scenario, t0, extra = CASES[case]
    py, nb = _both(paper, 0.5, **_window(scenario, paper, t0, 0.5), **extra)
    _assert_same(py, nb)
    s = py.signals
    if "pulley" in case:
        assert s["tension"].max() > 5.0  # the tether pulls
    if "gust" in case:
        assert np.abs(s["external"]).max() > 1.0
    if "cargo-event" in case:
        assert set(np.unique(s["mass"])) == {paper.vehicle.mass, paper.vehicle.mass + CARGO_MASS}
    if "noisy" in case or "walk" in case or case == "wind-gust":
        assert not np.array_equal(s["f_imu"], simulate(paper, 0.5, engine="numba", ideal_sensors=True).signals["f_imu"])


def test_lab_profile_with_two_events_and_unload(lab: Params) -> None:
    """200 Hz forward-Euler filters; cargo loaded and removed in the window; callable human input."""

    def human(t: float) -> np.ndarray:
        return np.array([8.0 * np.sin(4 * t), 0.0, 5.0, 0.0, 0.0, 1.0 * np.cos(3 * t)])

    events = ((0.1, Cargo(2.0, (0.05, 0.0, -0.2))), (0.3, None), (0.3, Cargo(1.0)), (9.0, Cargo(5.0)))
    py, nb = _both(lab, 0.5, human=human, cargo_events=events, seed=9)
    _assert_same(py, nb)
    assert nb.plant.mass == pytest.approx(lab.vehicle.mass + 1.0)  # the event at 9 s is after the run


def test_saturation_and_pid_limits(paper: Params) -> None:
    """Clamped PIDs and a push hard enough to saturate rotors: the clipping branches agree too."""
    p = apply_overrides(paper, ["pid.position.horizontal.limit=0.2", "pid.rate.roll_pitch.limit=3.0"])
    n = 400
    h = np.zeros((n, 6))
    h[:, 2] = np.linspace(0.0, 160.0, n)  # pushing down on the handle
    h[:, 0] = 40.0
    py, nb = _both(p, n * p.loop.dt, human=h, seed=4)
    _assert_same(py, nb)
    assert py.signals["saturated"].any()


def test_noise_is_drawn_up_front_in_a_fixed_layout(paper: Params) -> None:
    setup = prepare(paper, 0.05, seed=11)
    plant = setup.plant
    # single-precision standard normals scaled in double (Plant.draw_noise): the IMU's every sample, then the pose's
    # once per pose frame (every 5th sample at 1 kHz / 200 Hz), held
    rng = np.random.default_rng(11)
    assert plant.pose_every == 5 and 3 * len(NOISE_LAYOUT) == 15
    imu = rng.standard_normal((50, 9), dtype=np.float32) * plant.noise_std[:9]
    frames = rng.standard_normal((10, 6), dtype=np.float32) * plant.noise_std[9:]
    assert imu.dtype == np.float64
    assert setup.noise.imu.dtype == setup.noise.pose.dtype == np.float32 and len(setup.noise) == 50
    noise = setup.noise.physical()
    np.testing.assert_array_equal(noise[:, :9], imu)
    np.testing.assert_array_equal(noise[:, 9:], np.repeat(frames, 5, axis=0))
    assert np.all(noise[1:5, 9:] == noise[0, 9:]) and np.all(noise[5, 9:] != noise[4, 9:])
    for k in (0, 4, 5, 49):
        np.testing.assert_array_equal(setup.noise.row(k), noise[k])
    np.testing.assert_array_equal(plant.draw_noise(np.random.default_rng(11), 50), noise)
    sen = paper.sensors
    stds = [sen.accel_noise_std, sen.gyro_noise_std, sen.attitude_noise_std, sen.position_noise_std]
    assert plant.noise_std.tolist() == [x for x in [*stds, sen.velocity_noise_std] for _ in range(3)]
    # the measured signals are truth + bias + that noise, in both engines
    for engine in ("python", "numba"):
        res = simulate(paper, 0.05, seed=11, engine=engine)
        d = res.signals["gyro"] - res.signals["omega"] - np.asarray(paper.sensors.gyro_bias)
        np.testing.assert_allclose(d, noise[:, 3:6], atol=1e-15)
        np.testing.assert_allclose(res.signals["meas_euler"] - res.signals["euler"], noise[:, 6:9], atol=1e-15)
    # Plant.measure: a given row, or one row drawn from rng (same stream), or none
    st = plant.hover_state()
    m1 = plant.measure(st, np.zeros(6), noise=plant.draw_noise(np.random.default_rng(11), 1)[0])
    np.testing.assert_allclose(m1.f_imu - plant.measure(st, np.zeros(6)).f_imu, noise[0, :3], atol=1e-14)
    m2 = plant.measure(st, np.zeros(6), np.random.default_rng(11))
    np.testing.assert_array_equal(m1.f_imu, m2.f_imu)
    np.testing.assert_array_equal(m1.velocity, m2.velocity)
    ideal = Plant.from_params(paper, ideal_sensors=True)
    assert not ideal.draw_noise(np.random.default_rng(0), 3).any()


def test_engine_choice_and_inputs(paper: Params) -> None:
    assert resolve_engine("auto") == "numba" and resolve_engine("python") == "python"
    with pytest.raises(ValueError, match="engine"):
        simulate(paper, 0.01, engine="fortran")
    with pytest.raises(ValueError, match="human"):
        simulate(paper, 0.1, human=np.zeros((10, 6)), engine="numba")  # fewer rows than samples
    for engine in ("python", "numba"):
        assert simulate(paper, 0.0, engine=engine).signals == {}
    a = simulate(paper, 0.05, human=lambda t: [0.0, 3.0 * t, 0.0, 0.0, 0.0, 0.0], engine="numba")
    t = np.arange(50) * paper.loop.dt
    b = simulate(paper, 0.05, human=np.column_stack([0 * t, 3.0 * t, 0 * t, 0 * t, 0 * t, 0 * t]), engine="numba")
    for name in a.signals:
        np.testing.assert_array_equal(a.signals[name], b.signals[name], err_msg=name)


def test_compiled_loop_loads_quickly_and_runs_fast(compiled: float, paper: Params) -> None:
    assert compiled < 60.0  # first compile ~12 s here; from the cache ~0.3 s
    setup = prepare(paper, 2.0)
    fastsim.run_setup(setup)
    t0 = time.perf_counter()
    fastsim.run_setup(setup)
    assert time.perf_counter() - t0 < 1.0  # 2000 samples; ~2 ms (the reference takes ~2.5 s)


def test_kernel_refuses_a_wrong_log_buffer() -> None:
    # the compiled loop has no bounds checks: a buffer of the wrong shape must be refused, not written past
    from replay import fastsim
    from replay.params import load_profile
    from replay.sim import prepare

    setup = prepare(load_profile("paper"), 0.01)
    args, _ = fastsim.kernel_inputs(setup)
    log, frames = fastsim.log_buffers(setup.n, setup.plant.pose_every)
    with pytest.raises(ValueError, match="out must be"):
        fastsim._closed_loop(*args, np.empty((fastsim.N_COLUMNS, setup.n)), frames)
    with pytest.raises(ValueError, match="frames must be"):
        fastsim._closed_loop(*args, log, np.empty((frames.shape[0] - 1, 6)))


def test_filter_step_layouts_equal_the_reference() -> None:
    """The compiled filter step in both of :func:`fastsim._filter_arrays`' layouts — unrolled (at most two nonzero
    numerators per output, order 1 or 2: every filter of the profiles) and general (more inputs, higher order) —
    against ``LinearFilter.step`` over a random record."""
    from numba import njit

    from replay.blocks.lti import LinearFilter

    @njit(cache=False)
    def run(bc: Any, a: Any, z: Any, idx: Any, cnt: Any, u: Any, y: Any) -> None:
        for k in range(u.shape[0]):
            fastsim._lf_step(bc, a, z, idx, cnt, u[k], y[k])

    rng = np.random.default_rng(7)
    # (b, a): a 2nd-order MISO bank with one and two inputs per output, a 1st-order SISO bank, a 3rd-order one
    # with three inputs on an output (general layout), each stable
    b2 = np.zeros((3, 4, 3))
    b2[0, 1], b2[1, [0, 3]], b2[2, 2] = [0.1, 0.2, 0.05], [[0.3, -0.1, 0.0], [0.02, 0.0, 0.01]], [1.0, -1.0, 0.0]
    a2 = np.tile([1.0, -1.6, 0.64], (3, 1))
    b1 = np.zeros((2, 2, 2))
    b1[0, 0], b1[1, 1] = [0.5, 0.5], [0.03, 0.0]
    a1 = np.tile([1.0, -0.97], (2, 1))
    b3 = rng.normal(size=(2, 3, 4))
    a3 = np.tile([1.0, -1.5, 0.7, -0.1], (2, 1))
    for b, a, layout in ((b2, a2, 2), (b1, a1, 2), (b3, a3, 3)):
        f = LinearFilter(b=b, a=a, dt=1e-3, method="test")
        u = rng.normal(size=(200, f.n_in))
        z0 = rng.normal(size=(f.n_out, a.shape[1] - 1))
        bc, aa, z, idx, cnt = fastsim._filter_arrays(f, z0)
        assert bc.ndim == layout
        y = np.empty((u.shape[0], f.n_out))
        run(bc, aa, z, idx, cnt, u, y)
        state, expected = z0.copy(), np.empty_like(y)
        for k in range(u.shape[0]):
            state, expected[k] = f.step(state, u[k])
        np.testing.assert_allclose(y, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(z, state, rtol=1e-12, atol=1e-12)


def test_a_released_result_frees_its_log_at_once(paper: Params) -> None:
    """The derived signals read the mapping that holds them without a reference cycle, so dropping a result frees
    its log buffer right away, not at the next garbage collection (a loop of long runs would otherwise keep several
    logs alive and touch fresh memory for each)."""
    import gc
    import weakref

    result = fastsim.run_setup(prepare(paper, 0.05, human=lambda t: [0.0, 5.0, 0.0, 0.0, 0.0, 0.0]))
    assert result.signals["u_tdob"].shape == (50, 6)  # derived signals that read derived ones (gyro) work
    log = weakref.ref(result.signals["f_imu"].base)
    gc.disable()
    try:
        del result
        assert log() is None
    finally:
        gc.enable()


def _vm_flags(address: int) -> list[str]:
    """The VmFlags of the mapping that starts at ``address``, from /proc/self/smaps (Linux)."""
    from pathlib import Path

    flags, inside = [], False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split(" ", 1)[0]
        if "-" in head and not head.endswith(":"):  # a mapping's first line: start-end perms ...
            inside = int(head.split("-")[0], 16) == address
        elif inside and line.startswith("VmFlags:"):
            flags = line.split()[1:]
    return flags


def test_large_log_buffers_use_small_pages(monkeypatch: pytest.MonkeyPatch, paper: Params) -> None:
    """A large log buffer is anonymous memory advised against huge pages (see ``empty_small_pages``): writable,
    C-contiguous, page-aligned float64 that the compiled loop writes into, unmapped when released; small ones are
    plain arrays."""
    import mmap
    import sys
    import weakref

    assert fastsim.empty_small_pages((10, 3)).base is None  # small: np.empty
    monkeypatch.setattr(fastsim, "SMALL_PAGES_FROM", 1 << 16)
    log, frames = fastsim.log_buffers(2000, 5)
    assert log.shape == (2000, fastsim.N_COLUMNS) and frames.shape == (400, 6)
    assert log.flags.c_contiguous and log.flags.writeable and log.dtype == np.float64
    log[:] = 1.5
    assert float(log.sum()) == 1.5 * log.size
    if sys.platform.startswith("linux"):
        assert isinstance(log.base.base.obj, mmap.mmap) and log.ctypes.data % mmap.PAGESIZE == 0
        assert "nh" in _vm_flags(log.ctypes.data)  # MADV_NOHUGEPAGE on its mapping
    result = fastsim.run_setup(prepare(paper, 2.0))  # the loop writes into such a buffer
    owner = result.signals["f_imu"].base
    assert owner is not None and not owner.flags.owndata
    gone = weakref.ref(owner)
    del result, owner
    assert gone() is None
