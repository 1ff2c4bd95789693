"""The walk's threads (hevoc.dp.threads): the cores left free by the other runnable tasks, and the
user's choice kept."""

import numba
import pytest

import hevoc
from hevoc._threads import available_cpus
from hevoc.dp import threads


@pytest.mark.parametrize("running, others", [(1, 0), (2, 1), (3, 2), (40, 39)])
def test_free_cpus_counts_the_other_runnable_tasks_out(monkeypatch, running, others):
    monkeypatch.setattr(threads, "_running", lambda: running)
    assert threads.free_cpus(samples=2, pause_s=0.0) == max(1, available_cpus() - others)


def test_free_cpus_takes_the_busiest_look_and_all_cpus_without_a_run_queue(monkeypatch):
    looks = iter([1, 3, 1])
    monkeypatch.setattr(threads, "_running", lambda: next(looks))
    assert threads.free_cpus(samples=3, pause_s=0.0) == max(1, available_cpus() - 2)
    monkeypatch.setattr(threads, "_running", lambda: None)
    assert threads.free_cpus() == available_cpus()


def test_the_walk_keeps_numbas_threads_where_the_user_chose_them(monkeypatch):
    monkeypatch.setattr(threads, "_running", lambda: 1000)  # a machine with every core busy
    monkeypatch.setattr(threads, "_last", [-1.0, 1, -1.0])
    saved = numba.get_num_threads()
    try:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        n = numba.get_num_threads()
        with hevoc.settings.override(threads=n):
            assert threads.walk_threads() == n
        monkeypatch.delenv("HEVOC_THREADS", raising=False)
        assert threads.walk_threads() == 1
    finally:
        numba.set_num_threads(saved)


def test_the_walk_takes_a_second_thread_only_after_the_cores_stayed_free(monkeypatch):
    """A busy count holds (HOLD_S) while later counts see free cores; a lower count takes over at once."""
    if numba.config.NUMBA_NUM_THREADS < 2 or available_cpus() < 2:
        pytest.skip("needs two CPUs and numba threads")
    clock = [100.0]
    running = [available_cpus() + 5]  # every core busy
    monkeypatch.setattr(threads, "monotonic", lambda: clock[0])
    monkeypatch.setattr(threads, "_running", lambda: running[0])
    monkeypatch.setattr(threads, "_last", [-1.0, 1, -1.0])
    monkeypatch.delenv("HEVOC_THREADS", raising=False)
    saved = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        assert threads.walk_threads() == 1
        running[0] = 1  # only this process from now on
        clock[0] += 1.0
        assert threads.walk_threads() == 1  # the busy count still holds
        clock[0] += threads.HOLD_S
        assert threads.walk_threads() == 2
        running[0] = available_cpus() + 5
        clock[0] += 1.0
        assert threads.walk_threads() == 1  # busy again: at once
    finally:
        numba.set_num_threads(saved)
