"""Particles shared out between the calling thread and numba's other threads, chunk by chunk.

The field matcher's kernels score each particle independently, a few tens of microseconds each.
Run as a ``prange`` loop, numba divides the particles into one fixed share per thread and the
loop ends when the last thread is done with its share. On a machine whose cores are also busy
with other processes, a woken thread often waits milliseconds for a core: the caller then waits
for it twice per scan (search and refinement), and two threads ran slower than one (Intel, 100
particles: 14.6 against 7.8 ms per scan; docs/benchmarks.md).

Here a kernel claims chunks of particles from a shared counter (an atomic fetch-and-add) until
none are left, on the calling thread and at the same time on ``numba.get_num_threads() - 1``
helper threads (the kernels are compiled ``nogil``). The caller never waits for a helper that
has not started: it claims what is left itself, and waits only for chunks a helper already
claimed. Each particle is computed by the same code whichever thread claims it, so the results
do not depend on the thread count or on who ran what.

A kernel for :func:`share` takes ``(claim, chunk, *args)``: ``claim`` an int64 array of two
counters (``claim[0]``: the next unclaimed particle, ``claim[1]``: particles done), and it loops

    while True:
        p0 = fetch_add(claim, 0, chunk)
        if p0 >= n: break
        ... particles p0 .. min(n, p0 + chunk) ...
        fetch_add(claim, 1, min(n, p0 + chunk) - p0)
"""

from __future__ import annotations

import os
import threading
from typing import Any, Callable

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["fetch_add", "share"]


@intrinsic
def fetch_add(typingctx, counters, index, value):
    """``counters[index] += value`` atomically (sequentially consistent); returns the old value.
    ``counters``: a C-contiguous int64 array."""
    if not (isinstance(counters, types.Array) and counters.dtype == types.int64
            and isinstance(index, types.Integer) and isinstance(value, types.Integer)):
        return None
    sig = types.int64(counters, index, value)

    def codegen(context, builder, signature, args):
        aryty, idxty, valty = signature.args
        ary = context.make_array(aryty)(context, builder, args[0])
        idx = context.cast(builder, args[1], idxty, types.intp)
        val = context.cast(builder, args[2], valty, types.int64)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [idx])
        return builder.atomic_rmw("add", ptr, val, "seq_cst")

    return sig, codegen


class _Team:
    """Helper threads that wait for a job and run its kernel; one team per process."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        self.cond = threading.Condition()
        self.job: tuple | None = None
        self.seq = 0  # jobs posted so far
        self.threads: list[threading.Thread] = []

    def grow(self, helpers: int) -> None:
        while len(self.threads) < helpers:
            t = threading.Thread(target=self._loop, args=(len(self.threads),),
                                 name=f"pfslam-share-{len(self.threads)}", daemon=True)
            self.threads.append(t)
            t.start()

    def _loop(self, rank: int) -> None:
        seen = 0
        while True:
            with self.cond:
                while self.seq == seen:
                    self.cond.wait()
                seen = self.seq
                job = self.job
            kernel, claim, chunk, args, helpers, errors = job
            if rank < helpers:
                try:
                    kernel(claim, chunk, *args)
                except BaseException as exc:  # handed to the caller, which re-raises it
                    errors.append(exc)
            with self.cond:
                self.cond.notify_all()


_team: _Team | None = None
_team_lock = threading.Lock()


def _get_team() -> _Team:
    global _team
    with _team_lock:
        if _team is None or _team.pid != os.getpid():  # a forked child has no helper threads
            _team = _Team()
        return _team


def share(kernel: Callable[..., Any], n: int, chunk: int, *args: Any) -> None:
    """Run ``kernel(claim, chunk, *args)`` over ``n`` particles on the calling thread and
    ``numba.get_num_threads() - 1`` helpers (see the module docstring); returns when every
    particle is done. An exception raised by the kernel on any thread is raised here."""
    claim = np.zeros(2, dtype=np.int64)
    helpers = min(numba.get_num_threads() - 1, (n - 1) // max(chunk, 1))
    if helpers <= 0:
        kernel(claim, chunk, *args)
        return
    team = _get_team()
    errors: list[BaseException] = []
    with team.cond:
        team.grow(helpers)
        team.job = (kernel, claim, chunk, args, helpers, errors)
        team.seq += 1
        team.cond.notify_all()
    try:
        kernel(claim, chunk, *args)
    except BaseException:
        claim[0] = 1 << 62  # the helpers claim nothing more
        raise
    # only chunks a helper claimed before the counter ran out are left; a helper that wakes
    # later finds nothing to claim
    with team.cond:
        while claim[1] < n and not errors:
            team.cond.wait()
        if team.job is not None and team.job[1] is claim:
            team.job = (kernel, claim, chunk, (), 0, errors)  # drop the arrays
    if errors:
        raise errors[0]
