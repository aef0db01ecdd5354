"""The texture pass's threaded executor: reading, matching and painting of consecutive frames overlap.

:func:`run_pipelined` runs the per-frame stages of a :class:`pfslam.texturing.FrameWork` on three
threads: a reader thread loads frame ``k+1``, the calling thread runs the stereo component on
frame ``k``, and a worker thread transforms, paints and voxelizes frame ``k-1`` (OpenCV and the
numba kernels release the GIL). Each component is still called from one thread only, in frame
order, so the result is the same as the pass's sequential loop.

A stereo component that splits its work in stages (:class:`pfslam.components.StagedStereoMatcher`,
as ``sgbm`` does) has its ``stage_prepare`` run on the reader thread and its ``stage_finish`` on the
worker thread, so the calling thread only matches (on two cores this alone gains nothing
measurable: the pass is CPU-bound). One that declares ``concurrent_match`` (``sgbm``) matches
``match_threads`` frames at once (default 2) on a pool of threads: on two cores that is ~10 % more
SGBM throughput than one frame at a time on OpenCV's two threads, whose stripes wait for each
other; the frames' matcher times (``sgbm_s``) then overlap in time. One that declares
``finishes_in_world`` is given the camera's world pose in ``stage_finish`` and writes its points
in the world frame at once.

OpenCV's thread count during the pass (``cv2.setNumThreads``, process-wide; the previous value is
restored when the pass ends) is ``opencv_threads``, by default 1 when the frames matched at once
are as many as the cores -- they keep every core busy already, and OpenCV's own threads on top of
them oversubscribe the cores (2 cores, KAIST bench: pass / bare SGBM 1.16-1.27 with 1 thread,
1.23-1.30 with OpenCV's 2) --, else unchanged (on more cores each match still spreads over
OpenCV's threads).
"""

from __future__ import annotations

import os
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, Callable

import cv2
import numpy as np

from pfslam.components import StagedStereoMatcher, check_stereo_result, stereo_capability
from pfslam.plugins.texture.cloud import world_from_rectified

if TYPE_CHECKING:
    from pfslam.types import FrameStats
    from pfslam.texturing import FrameWork


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def run_pipelined(work: FrameWork, idx: np.ndarray, poses: np.ndarray,
                  done: Callable[[int, FrameStats], None], *, match_threads: int | None = None,
                  opencv_threads: int | None = None) -> dict[str, Any]:
    """Frames ``idx`` (indices into the stereo stream) at vehicle ``poses`` through ``work``'s
    stages; ``done(i, stats)`` is called for the ``i``-th frame, in order, on the calling thread.

    Returns the report the pass adds to its metrics: ``match_threads`` (frames matched at once)
    and ``opencv_threads`` (OpenCV's threads during the pass).
    """
    stereo, n = work.stereo, int(idx.shape[0])
    staged = isinstance(stereo, StagedStereoMatcher)
    n_match = 1
    if staged and stereo_capability(stereo, "concurrent_match"):
        n_match = 2 if match_threads is None else int(match_threads)

    def load_prepare(k: int) -> tuple[Any, float, float]:
        left_raw, right_raw, read_s = work.load(k)
        f0 = time.perf_counter()
        frame = work.named(k, stereo.stage_prepare, left_raw, right_raw, work.rig)
        return frame, read_s, time.perf_counter() - f0

    def finish_staged(k: int, pose: np.ndarray, frame: Any, read_s: float, stereo_s: float,
                      sgbm_s: float) -> FrameStats:
        f0 = time.perf_counter()
        if work.finish_in_world:
            to_world = world_from_rectified(pose, work.rig, None)
            res = check_stereo_result(work.named(k, lambda f: stereo.stage_finish(f, world_from_camera=to_world),
                                                frame), work.name)
        else:
            res = check_stereo_result(work.named(k, stereo.stage_finish, frame), work.name)
        return work.finish(k, pose, res, read_s, stereo_s + time.perf_counter() - f0, sgbm_s)

    def match_job(k: int, pose: np.ndarray, frame: Any, read_s: float, prep_s: float) -> tuple:
        f1 = time.perf_counter()
        frame = work.named(k, stereo.stage_match, frame)
        match_s = time.perf_counter() - f1
        return (finish_staged, k, pose, frame, read_s, prep_s + match_s,
                float(getattr(frame, "match_s", match_s)))

    reader = ThreadPoolExecutor(1, thread_name_prefix="pfslam-read")
    worker = ThreadPoolExecutor(1, thread_name_prefix="pfslam-paint")
    matchers = ThreadPoolExecutor(n_match, thread_name_prefix="pfslam-match") if n_match > 1 else None
    matching: deque = deque()  # (i, future of the finish job) of the frames being matched
    pending = None  # (i, future) of the frame being painted

    def to_worker(i: int, job: tuple) -> None:
        nonlocal pending
        if pending is not None:
            done(pending[0], pending[1].result())
        pending = (i, worker.submit(*job))

    cv_threads_before = cv2.getNumThreads()
    if opencv_threads is not None:
        cv_threads = int(opencv_threads)
    elif n_match > 1 and cores() <= n_match:
        cv_threads = 1  # the concurrent matches use every core; OpenCV's stripes would wait
    else:
        cv_threads = cv_threads_before
    if cv_threads != cv_threads_before:
        cv2.setNumThreads(cv_threads)
    load = load_prepare if staged else work.load
    try:
        next_load = reader.submit(load, int(idx[0]))
        for i, (k, pose) in enumerate(zip(idx, poses)):
            if staged:
                frame, read_s, prep_s = next_load.result()
            else:
                left_raw, right_raw, read_s = next_load.result()
            if i + 1 < n:
                next_load = reader.submit(load, int(idx[i + 1]))
            if matchers is not None:  # up to n_match frames are matched at once
                matching.append((i, matchers.submit(match_job, k, pose, frame, read_s, prep_s)))
                del frame
                if len(matching) >= n_match:
                    j, fut = matching.popleft()
                    to_worker(j, fut.result())
                continue
            if staged:
                job = match_job(k, pose, frame, read_s, prep_s)
                del frame
            else:
                res, stereo_s, sgbm_s = work.match(k, left_raw, right_raw)
                del left_raw, right_raw
                job = (work.finish, k, pose, res, read_s, stereo_s, sgbm_s)
                del res
            to_worker(i, job)
            del job
        while matching:
            j, fut = matching.popleft()
            to_worker(j, fut.result())
        if pending is not None:
            done(pending[0], pending[1].result())
    finally:
        reader.shutdown(wait=True, cancel_futures=True)
        if matchers is not None:
            matchers.shutdown(wait=True, cancel_futures=True)
        worker.shutdown(wait=True, cancel_futures=True)
        if cv_threads != cv_threads_before:
            cv2.setNumThreads(cv_threads_before)
    return {"match_threads": n_match, "opencv_threads": cv_threads}
