"""Tests of isojax._threads.each (a pair's survivors on two threads): the same dict as a loop, errors raised once every
call has ended, one thread where asked; and the default method's maps the same bits on one thread and on two."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import isojax
from isojax import _threads


@pytest.fixture
def two_threads(monkeypatch):
    monkeypatch.setenv(_threads.ENV, "2")


def test_each_is_a_loop_spread_over_two_threads(two_threads):
    seen = []

    def fn(k):
        seen.append(threading.current_thread().name)
        time.sleep(0.05)  # releases the GIL, as a running JAX computation does
        return k * k

    out = _threads.each(fn, [5, 3, 1, 4])
    assert list(out.items()) == [(5, 25), (3, 9), (1, 1), (4, 16)]
    assert threading.current_thread().name in seen
    assert any(name.startswith("isojax-each") for name in seen)


def test_each_raises_the_first_error_after_every_call_ended(two_threads):
    ended = []

    def fn(k):
        time.sleep(0.02)
        if k == 1:
            raise ValueError("one")
        ended.append(k)
        return k

    with pytest.raises(ValueError, match="one"):
        _threads.each(fn, [0, 1, 2])
    assert 0 in ended  # the call running beside the failing one finished


def test_each_runs_in_the_calling_thread_when_asked_for_one(monkeypatch):
    monkeypatch.setenv(_threads.ENV, "1")
    names = _threads.each(lambda k: threading.current_thread().name, range(4))
    assert set(names.values()) == {threading.current_thread().name}


def test_each_inside_each_does_not_wait_for_itself(two_threads):
    out = _threads.each(lambda k: _threads.each(lambda j: j + k, range(3)), range(3))
    assert out == {k: {j: j + k for j in range(3)} for k in range(3)}


def test_the_default_method_gives_the_same_maps_on_one_thread_and_on_two(demo48, monkeypatch):
    maps = {}
    for n in ("1", "2"):
        monkeypatch.setenv(_threads.ENV, n)
        r = isojax.match(*demo48)
        maps[n] = (r.dense_map, r.tracked.survivor_maps)
    assert len(maps["2"][1]) > 1, "needs a pair with several survivors"
    assert np.array_equal(maps["1"][0], maps["2"][0])
    assert maps["1"][1].keys() == maps["2"][1].keys()
    assert all(np.array_equal(maps["1"][1][h], maps["2"][1][h]) for h in maps["1"][1])
