"""Reference figures several test files judge against, each with where it comes from."""

REPLAY_MATCH = 1e-10
"""The replay reproduces a simulated flight's on-board estimate to <= 3.7e-12 relative (tests/baselines:
``replay.onboard.max_rel``, the worst wind-gust-2s); 1e-10 leaves ~30x for other BLAS / SIMD paths, while any real
change (a discretization, a Q cut-off, the clock) moves it by 1e-3 or more. Issue 3 asked for 1e-6."""
