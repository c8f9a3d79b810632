"""Stage timing statistics and the background producer."""

from __future__ import annotations

import threading

import pytest

from physcap.timing import StageStats, Timed, produce_in_background


def test_stats_median_and_p95() -> None:
    stats = StageStats("fit")
    for ms in range(1, 101):
        stats.add(ms / 1000)
    summary = stats.summary()
    assert summary["median_ms"] == pytest.approx(50.5)
    assert summary["p95_ms"] == pytest.approx(95.05)
    assert summary["count"] == 100
    assert StageStats("empty").summary()["count"] == 0


def test_timed_records_every_call() -> None:
    double = Timed("double", lambda x: 2 * x)
    assert [double(i) for i in range(5)] == [0, 2, 4, 6, 8]
    assert len(double.stats.samples) == 5


def test_background_producer_keeps_order_and_runs_in_another_thread() -> None:
    threads = set()

    def work(item: int) -> int:
        threads.add(threading.current_thread().name)
        return item * item

    assert list(produce_in_background(range(50), work, maxsize=2)) == [(i, i * i) for i in range(50)]
    assert threads == {"physcap-producer"}


def test_background_producer_raises_the_workers_error() -> None:
    def work(item: int) -> int:
        if item == 3:
            raise ValueError("bad frame 3")
        return item

    seen = []
    with pytest.raises(ValueError, match="bad frame 3"):
        for item, _ in produce_in_background(range(10), work):
            seen.append(item)
    assert seen == [0, 1, 2]


def test_closing_early_stops_the_producer() -> None:
    produced = []

    def source():
        for i in range(10_000):
            produced.append(i)
            yield i

    stream = produce_in_background(source(), lambda x: x, maxsize=2)
    assert next(stream) == (0, 0)
    stream.close()
    assert len(produced) < 10
