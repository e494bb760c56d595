"""FlightAnalysis is shared by two threads in the review (the comparison beside the identification): what both ask
for at once must be computed once, and a result that needs another of the same thread must not deadlock."""

from __future__ import annotations

import threading
import time

import pytest

from replay.flight import FlightAnalysis, OnceCache
from replay.params import load_profile
from tests.replay.test_flight_clock import _step_flight


def test_two_threads_compute_a_key_once() -> None:
    cache, calls, barrier = OnceCache(), [], threading.Barrier(4)

    def slow() -> int:
        calls.append(1)
        time.sleep(0.2)  # long enough that the other threads arrive while it runs
        return 42

    out: list[int] = []

    def ask() -> None:
        barrier.wait()
        out.append(cache.get("k", slow))

    threads = [threading.Thread(target=ask) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert out == [42] * 4 and len(calls) == 1


def test_nested_results_of_one_thread_do_not_deadlock() -> None:
    cache = OnceCache()
    assert cache.get("outer", lambda: cache.get("inner", lambda: 1) + 1) == 2
    assert cache.get("inner", lambda: 99) == 1


def test_the_replay_runs_once_when_two_threads_ask_for_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import replay.flight as fl

    runs: list[int] = []
    real = fl._replay

    def counted(flight: FlightAnalysis) -> object:
        runs.append(1)
        time.sleep(0.2)  # the other thread arrives while it runs
        return real(flight)

    monkeypatch.setattr(fl, "_replay", counted)
    flight = FlightAnalysis(_step_flight(500.0, 0.0, seconds=2.0), load_profile("paper"))
    barrier = threading.Barrier(2)
    got: list[object] = []

    def ask() -> None:
        barrier.wait()
        got.append(flight.replay)

    threads = [threading.Thread(target=ask) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(runs) == 1 and len(got) == 2 and got[0] is got[1]
