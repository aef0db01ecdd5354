"""Work sharing between the calling thread and helpers: every particle done exactly once, on
any thread count; helpers that wake late claim nothing; errors reach the caller."""

from __future__ import annotations

import threading

import numba
import numpy as np
import pytest
from numba import njit

from pfslam.plugins.observation.workshare import fetch_add, share


@njit(nogil=True)
def _count_claims(claim, chunk, hits, spin):
    """hits[p] += 1 for every particle this thread claims; ``spin`` busy steps per particle."""
    n = hits.shape[0]
    while True:
        p0 = fetch_add(claim, 0, chunk)
        if p0 >= n:
            break
        p1 = min(n, p0 + chunk)
        for p in range(p0, p1):
            x = 0.0
            for k in range(spin):
                x += (k * 7 + p) % 3
            hits[p] += 1 + (x < 0.0)
        fetch_add(claim, 1, p1 - p0)


@njit
def _fetch_add(counters, index, value):
    return fetch_add(counters, index, value)


@njit(nogil=True)
def _add_many(counters, times):
    for _ in range(times):
        fetch_add(counters, 1, 1)


def _with_threads(n):
    before = numba.get_num_threads()
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    return before


def test_fetch_add_is_atomic_and_returns_the_old_value():
    counters = np.zeros(3, dtype=np.int64)
    assert _fetch_add(counters, 1, 5) == 0 and _fetch_add(counters, 1, 2) == 5
    counters[:] = 0
    threads = [threading.Thread(target=_add_many, args=(counters, 200_000)) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counters.tolist() == [0, 800_000, 0]


@pytest.mark.parametrize("threads", [1, 2, 4])
@pytest.mark.parametrize("n,chunk", [(1, 2), (7, 2), (100, 2), (101, 3), (64, 64)])
def test_share_does_every_particle_once(threads, n, chunk):
    before = _with_threads(threads)
    try:
        for spin in (0, 2000):
            for _ in range(20):  # back-to-back jobs: late helpers meet finished ones
                hits = np.zeros(n, dtype=np.int64)
                share(_count_claims, n, chunk, hits, spin)
                assert (hits == 1).all()
    finally:
        numba.set_num_threads(before)


def test_an_error_on_the_calling_thread_reaches_the_caller():
    before = _with_threads(2)
    try:
        with pytest.raises(Exception):
            share(_count_claims, 10, 2, None, 0)  # no array: numba refuses to compile it
        hits = np.zeros(50, dtype=np.int64)
        share(_count_claims, 50, 2, hits, 100)  # the team still works afterwards
        assert (hits == 1).all()
    finally:
        numba.set_num_threads(before)
