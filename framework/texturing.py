"""The texture pass: stereo frames + a trajectory -> texture map and coloured point cloud of the drive.

:func:`texture_pass` is a library function (``pfslam texture`` calls it; it does no CLI work). For
every used stereo frame it

1. reads the stored pair (:func:`pfslam.images.read_stereo_image`),
2. runs the ``stereo`` component (points in the rectified left camera frame),
3. maps them rectified-left -> raw-left (``camera_from_rectified``) -> vehicle
   (``rig.vehicle_from_left``) -> world with the planar pose interpolated at the image time,
   ``p_world = Rz(yaw) p_vehicle + (x, y, 0)`` (a staged component whose ``stage_finish`` takes
   ``world_from_camera``, as ``sgbm``'s does, is given the camera's world pose and writes the
   points in the world frame at once),
4. hands them to the ``texture`` component (which keeps the near-ground ones), and
5. adds every valid point (or those within ``cloud_max_range`` of the camera) to a voxel grid.

The cloud is voxel-downsampled *as it accumulates*: each point is added to the running mean
(position and colour) of its ``voxel_size`` voxel in a hash table (a numba kernel), so memory is
bounded by the number of occupied voxels, not the number of frames (and by ``max_cloud_voxels``,
beyond which the voxels double in size); the result equals ``voxel_down_sample`` of all points at
once (with voxels anchored at the world origin). A frame's points are first summed per run of
neighbouring points in one voxel and per distinct voxel in a small cache-resident table, so the
cloud's index is probed once per voxel of the frame (KAIST sample: 49 k of 347 k points; cloud
9.2 -> 8.2 ms CPU per frame). It is written as an Open3D point cloud.

Reading, matching and painting overlap in three threads (``pipeline=True``); every component is
still called from a single thread in frame order, so the result does not depend on it. A stereo
component that splits its work in stages (:class:`pfslam.components.StagedStereoMatcher`, as
``sgbm`` does) has its preparation run on the reader thread and its reprojection on the painting
thread, so the calling thread only matches (on two cores this alone gains nothing measurable:
the pass is CPU-bound), and one that declares ``concurrent_match`` (``sgbm``) has two frames
matched at once (:func:`texture_pass`). Each frame's :class:`FrameStats` gives the CPU time of
every stage (of the thread that ran it) and the frame's share of the wall time, so the stage
times stay meaningful when stages overlap.

:func:`write_texture_outputs` writes the run directory's texture files and :func:`texture_metrics`
scores a texture against a simulator's true ground texture.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numba import njit

from pfslam import results
from pfslam.components import StagedStereoMatcher
from pfslam.errors import DataError, PluginError
from pfslam.images import read_stereo_image
from pfslam.types import (
    GridGeometry,
    GroundTruth,
    OccupancyGrid,
    Sequence,
    StereoResult,
    StereoRig,
    Trajectory,
    rot_z,
)

# --------------------------------------------------------------------------- kernels


@njit(cache=True, nogil=True)
def _to_world(pts, M, t, max_range2, world, keep):
    """``world = pts @ M.T + t``; ``keep[i]`` = |pts[i]|^2 <= max_range2 (camera range). Returns #kept."""
    n = pts.shape[0]
    k = 0
    for i in range(n):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        for j in range(3):
            world[i, j] = M[j, 0] * x + M[j, 1] * y + M[j, 2] * z + t[j]
        ok = x * x + y * y + z * z <= max_range2
        keep[i] = ok
        if ok:
            k += 1
    return k


_MULT = np.uint64(0x9E3779B97F4A7C15)  # 2^64 / golden ratio: Fibonacci hashing

#: one voxel of the cloud's pool (48 bytes, so a visit touches one or two cache lines): its packed
#: key, the sums of its points' coordinates and colours, and their number
SLOT = np.dtype([("key", np.int64), ("x", np.float64), ("y", np.float64), ("z", np.float64),
                 ("r", np.uint32), ("g", np.uint32), ("b", np.uint32), ("n", np.uint32)])


#: a voxel's points summed within one :meth:`VoxelCloud.add` (64 bytes: one cache line), before
#: they are added to the cloud's slot; 64-bit sums cannot overflow within a call
LOCAL_SLOT = np.dtype([("key", np.int64), ("x", np.float64), ("y", np.float64), ("z", np.float64),
                       ("r", np.int64), ("g", np.int64), ("b", np.int64), ("n", np.int64)])

#: points a voxel's mean is settled at: it takes no more (so uint32 colour sums stay exact)
SETTLED = 1 << 24


@njit(cache=True, nogil=True)
def _local_add(local_hash, local, n_local, mask, mult, local_shift, key, x, y, z, r, g, b, n):
    """Add a run's sums to voxel ``key``'s row of ``local``; returns ``n_local`` after it, or -1
    when the voxel is new and ``local`` is full."""
    h = np.int64((np.uint64(key) * mult) >> local_shift)
    while True:
        j = local_hash[h]
        if j == -1:
            if n_local == local.shape[0]:
                return -1
            j = n_local
            n_local += 1
            local_hash[h] = j
            a = local[j]
            a["key"] = key
            a["x"], a["y"], a["z"] = x, y, z
            a["r"], a["g"], a["b"], a["n"] = r, g, b, n
            return n_local
        a = local[j]
        if a["key"] == key:
            a["x"] += x
            a["y"] += y
            a["z"] += z
            a["r"] += r
            a["g"] += g
            a["b"] += b
            a["n"] += n
            return n_local
        h = (h + 1) & mask


@njit(cache=True, nogil=True)
def _voxel_accumulate(pts, cols, keep, inv_voxel, start, local_hash, local, mult, local_shift):
    """Sum points ``start..`` (where ``keep``) per voxel into ``local``, the voxels of this call.

    The cloud is large (tens of MB), so finding a voxel in it is a cache miss; neighbouring pixels
    share voxels, so the points are summed first per run of consecutive points in one voxel (in
    registers), the runs per voxel in the small ``local`` (its distinct voxels in order of
    appearance; ``local_hash`` maps a key's Fibonacci hash to its row, -1 = empty, linear
    probing), and :func:`_voxel_merge` adds each voxel to the cloud once. A voxel's key packs its
    integer coordinates, offset by 2^20, in 21 bits each. Stops when ``local`` is full; returns
    ``(next_index, n_local, n_dropped)`` (points beyond the key range are dropped and counted).
    """
    mask = local_hash.shape[0] - 1
    n_local = 0
    dropped = 0
    off = 1 << 20
    lim = 1 << 21
    run_key = -1  # the current run: its voxel, first point and sums
    run_start = start
    dropped_in_run = 0
    sx = sy = sz = 0.0
    sr = sg = sb = sn = 0
    for i in range(start, pts.shape[0]):
        if not keep[i]:
            continue
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        ix = int(np.floor(x * inv_voxel)) + off
        iy = int(np.floor(y * inv_voxel)) + off
        iz = int(np.floor(z * inv_voxel)) + off
        if ix < 0 or iy < 0 or iz < 0 or ix >= lim or iy >= lim or iz >= lim:
            dropped += 1
            dropped_in_run += 1
            continue
        key = (ix << 42) | (iy << 21) | iz
        if key != run_key:
            if run_key != -1:
                m = _local_add(local_hash, local, n_local, mask, mult, local_shift,
                               run_key, sx, sy, sz, sr, sg, sb, sn)
                if m < 0:  # full: resume at the run's first point (its drops are counted again)
                    return run_start, n_local, dropped - dropped_in_run
                n_local = m
            run_key = key
            run_start = i
            dropped_in_run = 0
            sx = sy = sz = 0.0
            sr = sg = sb = sn = 0
        sx += x
        sy += y
        sz += z
        sr += np.int64(cols[i, 0])
        sg += np.int64(cols[i, 1])
        sb += np.int64(cols[i, 2])
        sn += 1
    if run_key != -1:
        m = _local_add(local_hash, local, n_local, mask, mult, local_shift,
                       run_key, sx, sy, sz, sr, sg, sb, sn)
        if m < 0:
            return run_start, n_local, dropped - dropped_in_run
        n_local = m
    return pts.shape[0], n_local, dropped


@njit(cache=True, nogil=True, inline="always")
def _find_or_add(index, pool, n_used, key, mult, shift):
    """``(row, 1 if it was appended now else 0)`` of voxel ``key`` in ``pool``: the hash ``index``
    (Fibonacci hash, linear probing, -1 = empty) holds pool rows; a new voxel takes row ``n_used``
    with zero sums (the index must have a free entry and the pool a free row)."""
    mask = index.shape[0] - 1
    h = np.int64((np.uint64(key) * mult) >> shift)
    while True:
        j = index[h]
        if j == -1:
            index[h] = n_used
            a = pool[n_used]
            a["key"] = key
            a["x"] = a["y"] = a["z"] = 0.0
            a["r"] = a["g"] = a["b"] = a["n"] = 0
            return n_used, 1
        if pool[j]["key"] == key:
            return j, 0
        h = (h + 1) & mask


@njit(cache=True, nogil=True)
def _voxel_merge(index, pool, n_used, mult, shift, local, n_local, local_hash):
    """Add the ``n_local`` voxel sums of ``local`` to the cloud (whose index and pool have room
    for them: the caller grows them first) and empty ``local_hash``; returns the new ``n_used``.

    A voxel that reaches :data:`SETTLED` points takes a share of the sums (their mean over the
    points it still takes) and no more afterwards.
    """
    for j in range(n_local):
        a = local[j]
        row, new = _find_or_add(index, pool, n_used, a["key"], mult, shift)
        n_used += new
        slot = pool[row]
        n_old = np.int64(slot["n"])
        if n_old >= SETTLED:
            continue
        n_add = np.int64(a["n"])
        if n_old + n_add <= SETTLED:
            slot["x"] += a["x"]
            slot["y"] += a["y"]
            slot["z"] += a["z"]
            slot["r"] += np.uint32(a["r"])
            slot["g"] += np.uint32(a["g"])
            slot["b"] += np.uint32(a["b"])
            slot["n"] += np.uint32(n_add)
        else:  # the mean of the points it takes: the sums scaled to SETTLED - n_old points
            take = SETTLED - n_old
            f = np.float64(take) / np.float64(n_add)
            slot["x"] += a["x"] * f
            slot["y"] += a["y"] * f
            slot["z"] += a["z"] * f
            slot["r"] += np.uint32(min(np.rint(np.float64(a["r"]) * f), 255.0 * take))
            slot["g"] += np.uint32(min(np.rint(np.float64(a["g"]) * f), 255.0 * take))
            slot["b"] += np.uint32(min(np.rint(np.float64(a["b"]) * f), 255.0 * take))
            slot["n"] += np.uint32(take)
    local_hash[:] = -1
    return n_used


@njit(cache=True, nogil=True)
def _voxel_reindex(pool, n_used, index, mult, shift):
    """Fill the empty hash ``index`` with the pool's rows ``0..n_used`` (distinct keys)."""
    mask = index.shape[0] - 1
    for j in range(n_used):
        h = np.int64((np.uint64(pool[j]["key"]) * mult) >> shift)
        while index[h] != -1:
            h = (h + 1) & mask
        index[h] = j


@njit(cache=True, nogil=True)
def _voxel_coarsen(pool, n_used, new_index, new_pool, mult, shift):
    """Merge each 2x2x2 block of voxels into one voxel of twice the size; returns the count."""
    off = 1 << 20
    m21 = (1 << 21) - 1
    n_new = 0
    for s in range(n_used):
        b = pool[s]
        key = b["key"]
        ix = ((key >> 42) & m21) - off
        iy = ((key >> 21) & m21) - off
        iz = (key & m21) - off
        nkey = (((ix >> 1) + off) << 42) | (((iy >> 1) + off) << 21) | ((iz >> 1) + off)  # floor(i/2)
        row, new = _find_or_add(new_index, new_pool, n_new, nkey, mult, shift)
        n_new += new
        a = new_pool[row]
        a["x"] += b["x"]
        a["y"] += b["y"]
        a["z"] += b["z"]
        a["r"] += b["r"]
        a["g"] += b["g"]
        a["b"] += b["b"]
        a["n"] += b["n"]
    return n_new


@njit(cache=True, nogil=True)
def _voxel_means(pool, pts, cols):
    """The mean position and (rounded) mean colour of the voxels ``pool[:len(pts)]``."""
    for k in range(pts.shape[0]):
        slot = pool[k]
        n = np.float64(slot["n"])
        pts[k, 0] = slot["x"] / n
        pts[k, 1] = slot["y"] / n
        pts[k, 2] = slot["z"] / n
        cols[k, 0] = np.uint8(min(np.rint(slot["r"] / n), 255.0))
        cols[k, 1] = np.uint8(min(np.rint(slot["g"] / n), 255.0))
        cols[k, 2] = np.uint8(min(np.rint(slot["b"] / n), 255.0))


#: distinct voxels summed before they are added to the cloud (a KAIST frame has ~50 k)
LOCAL_VOXELS = 1 << 15


def _pow2(n: int) -> int:
    return max(1 << 10, 1 << int(np.ceil(np.log2(max(n, 1)))))


class VoxelCloud:
    """A coloured point cloud kept voxel-downsampled as points arrive (running mean per voxel).

    The voxels are rows of a pool in the order they were first seen, appended and never moved
    (48 bytes each: the key, the sums of their points' coordinates and colours, their number); a
    hash index of ``int32`` rows (load factor <= 1/2) finds a voxel's row. Growing the index
    rewrites 4-byte entries only, and the pool is reserved for ``max_voxels`` at once (address
    space: its pages are touched only as voxels are added), so a long drive neither copies nor
    rehashes the voxels themselves (the slots of one big hash table, doubled as it filled, cost
    up to 0.6 s per doubling on a 1 M-voxel cloud). Voxels are anchored at the world origin;
    coordinates beyond ``+-2^20 * voxel_size`` are dropped (and counted). When more than
    ``max_voxels`` are occupied after a chunk of an :meth:`add` (``LOCAL_VOXELS`` distinct
    voxels), the voxel size doubles and the cloud is
    merged into the coarser voxels (exactly what downsampling every point at the larger size
    gives, as the grids nest), so memory stays bounded on any drive; ``coarsened`` counts it.
    """

    def __init__(self, voxel_size: float, capacity: int = 1 << 18, max_voxels: int | None = 4_000_000):
        if not voxel_size > 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        if max_voxels is not None and max_voxels < 1:
            raise ValueError(f"max_voxels must be positive, got {max_voxels}")
        self.voxel_size = float(voxel_size)
        self.initial_voxel_size = float(voxel_size)
        self.max_voxels = max_voxels
        self.coarsened = 0
        self.n_used = 0
        self.points_added = 0
        self.dropped = 0
        self.index = np.full(_pow2(capacity), -1, np.int32)
        # one add() appends at most LOCAL_VOXELS voxels before the cloud is coarsened
        rows = capacity // 2 if max_voxels is None else max_voxels + LOCAL_VOXELS
        self.pool = np.empty(max(rows, LOCAL_VOXELS), SLOT)
        # the voxels of the points being added (see _voxel_accumulate): 2 MB, cache-resident
        self._local = np.empty(LOCAL_VOXELS, LOCAL_SLOT)
        self._local_hash = np.full(2 * LOCAL_VOXELS, -1, np.int32)

    @property
    def capacity(self) -> int:
        """Entries of the hash index (at least twice the voxels)."""
        return int(self.index.shape[0])

    @staticmethod
    def _shift(cap: int) -> np.uint64:
        return np.uint64(64 - int(np.log2(cap)))

    def _reserve(self, n: int) -> None:
        """Room for ``n`` voxels: an index at most half full, a pool of ``n`` rows."""
        if n > self.capacity // 2:
            index = np.full(_pow2(2 * n), -1, np.int32)
            _voxel_reindex(self.pool, self.n_used, index, _MULT, self._shift(index.shape[0]))
            self.index = index
        if n > self.pool.shape[0]:  # only without max_voxels: the pool doubles
            pool = np.empty(max(n, 2 * self.pool.shape[0]), SLOT)
            pool[:self.n_used] = self.pool[:self.n_used]
            self.pool = pool

    def add(self, points: np.ndarray, colors: np.ndarray, keep: np.ndarray | None = None) -> None:
        """Add ``(P, 3)`` float64 points with ``(P, 3)`` uint8 RGB colours (where ``keep``)."""
        pts = np.ascontiguousarray(points, dtype=np.float64)
        cols = np.ascontiguousarray(colors, dtype=np.uint8)
        keep = np.ones(pts.shape[0], dtype=np.bool_) if keep is None else np.ascontiguousarray(keep, np.bool_)
        n = pts.shape[0]
        i = 0
        while i < n:  # sum a chunk's points per voxel (as many as `_local` holds), add them to the cloud
            i, n_local, dropped = _voxel_accumulate(
                pts, cols, keep, 1.0 / self.voxel_size, i, self._local_hash, self._local, _MULT,
                self._shift(self._local_hash.shape[0]))
            self.dropped += int(dropped)
            self._reserve(self.n_used + n_local)
            self.n_used = int(_voxel_merge(self.index, self.pool, self.n_used, _MULT,
                                           self._shift(self.capacity), self._local, n_local,
                                           self._local_hash))
            if self.max_voxels is not None and self.n_used > self.max_voxels:
                self._coarsen()  # before the next chunk: the pool has room for one chunk only
        self.points_added += int(np.count_nonzero(keep))

    def _coarsen(self) -> None:
        while self.max_voxels is not None and self.n_used > self.max_voxels:
            index = np.full(_pow2(2 * self.n_used + 1), -1, np.int32)
            pool = np.empty(self.pool.shape[0], SLOT)
            self.n_used = int(_voxel_coarsen(self.pool, self.n_used, index, pool, _MULT,
                                             self._shift(index.shape[0])))
            self.index, self.pool = index, pool
            if _pow2(2 * self.n_used) < self.capacity:  # the index shrinks with the cloud
                self.index = np.full(_pow2(2 * self.n_used), -1, np.int32)
                _voxel_reindex(self.pool, self.n_used, self.index, _MULT, self._shift(self.capacity))
            self.voxel_size *= 2.0
            self.coarsened += 1

    def __len__(self) -> int:
        return self.n_used

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(points (M, 3) float64, colors (M, 3) uint8 RGB)``: the mean of each voxel."""
        pts = np.empty((self.n_used, 3), np.float64)
        cols = np.empty((self.n_used, 3), np.uint8)
        _voxel_means(self.pool, pts, cols)
        return pts, cols

    def nbytes(self) -> int:
        """Bytes reserved: the index and the pool's rows (those past ``len(self)`` are address
        space that no voxel has touched yet)."""
        return int(self.index.nbytes + self.pool.nbytes)


# --------------------------------------------------------------------------- outputs


@dataclass
class FrameStats:
    """One frame's counts and times.

    The stage times ``read_s``, ``transform_s``, ``paint_s`` and ``cloud_s`` are CPU seconds of the
    thread that ran the stage (``time.thread_time``: in a pipeline, time spent waiting for a core
    held by another stage is not counted). ``stereo_s`` and ``sgbm_s`` are wall seconds of the
    calls, as OpenCV runs them on its own threads too. ``wall_s`` is the frame's share of the
    pass's wall time: from the previous frame's completion (or the start) to its own.
    """

    index: int  # index into sequence.stereo
    t: int  # ns
    valid_fraction: float
    points: int  # points returned by the stereo component
    ground_points: int  # points the painter used (if it reports it), else -1
    cloud_points: int  # points offered to the cloud
    read_s: float
    stereo_s: float
    sgbm_s: float  # the matcher alone (the component's ``last_timings["match"]``), else stereo_s
    transform_s: float
    paint_s: float
    cloud_s: float
    work_s: float  # the frame's stage times summed (stages of different frames overlap in a pipeline)
    wall_s: float = 0.0


@dataclass
class TextureOutputs:
    texture: np.ndarray  # (3, H, W) uint8 RGB
    count: np.ndarray  # (H, W) int32 points per cell
    geometry: GridGeometry
    cloud_points: np.ndarray  # (M, 3) float64 world
    cloud_colors: np.ndarray  # (M, 3) uint8 RGB
    voxel_size: float
    frames: list[FrameStats] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)

    def cloud(self):
        """The cloud as an ``open3d.geometry.PointCloud`` (colours in [0, 1])."""
        from pfslam.o3d import open3d

        o3d = open3d()
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(self.cloud_points)
        pc.colors = o3d.utility.Vector3dVector(self.cloud_colors.astype(np.float64) / 255.0)
        return pc


def _world_from_rectified(pose: np.ndarray, rig: StereoRig, cam_from_rect: np.ndarray | None):
    R_wv = rot_z(float(pose[2]))
    t_wv = np.array([pose[0], pose[1], 0.0])
    R_vc = np.asarray(rig.vehicle_from_left.R, dtype=np.float64)
    T_vc = np.asarray(rig.vehicle_from_left.T, dtype=np.float64)
    R_cr = np.eye(3) if cam_from_rect is None else np.asarray(cam_from_rect, dtype=np.float64)
    return R_wv @ R_vc @ R_cr, R_wv @ T_vc + t_wv


def _cores() -> int:
    """CPU cores this process may run on."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def _parameters(fn: Any) -> tuple[str, ...]:
    """The parameter names of ``fn`` (none when it has no inspectable signature)."""
    import inspect

    try:
        return tuple(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        return ()


def _check_result(res: Any, name: str) -> StereoResult:
    if not isinstance(res, StereoResult):
        raise PluginError(f"stereo {name!r}: compute() returned {type(res).__name__}, not a StereoResult")
    pts = np.asarray(res.points)
    if pts.ndim != 2 or pts.shape[1] != 3 or np.asarray(res.colors).shape != pts.shape:
        raise PluginError(f"stereo {name!r}: points/colors must be (P, 3), got {pts.shape} and "
                          f"{np.asarray(res.colors).shape}")
    return res


#: initial index entries of the pass's cloud (4 MB): a drive's cloud passes 500 k voxels of 0.2 m
#: within a few dozen frames (KAIST: 20 frames), so the index starts there rather than being
#: rebuilt twice on the way
CLOUD_CAPACITY = 1 << 20


def texture_pass(
    sequence: Sequence,
    trajectory: Trajectory,
    geometry: GridGeometry,
    stereo: Any,
    painter: Any,
    *,
    every: int = 1,
    voxel_size: float = 0.2,
    cloud_max_range: float | None = None,
    max_frames: int | None = None,
    max_cloud_voxels: int | None = 4_000_000,
    progress: Callable[[int, int], None] | None = None,
    pipeline: bool = True,
    match_threads: int | None = None,
    opencv_threads: int | None = None,
) -> TextureOutputs:
    """Texture map + coloured cloud of ``sequence``'s stereo frames along ``trajectory``.

    Frames outside the trajectory's time span are skipped (counted in ``metrics``), never painted
    at an extrapolated pose. ``progress(i, n)`` is called after frame ``i`` (0-based) of ``n``.
    The cloud keeps at most about ``max_cloud_voxels`` voxels (~100 bytes each): beyond, its voxel
    size doubles (reported as ``metrics["voxel_size"]`` and ``"cloud_coarsened"``).

    With ``pipeline`` (the default) three stages overlap: a reader thread loads frame ``k+1`` (and
    runs a staged stereo component's ``stage_prepare``) and a worker thread (``stage_finish``)
    transforms, paints and voxelizes frame ``k-1`` while the calling thread runs the stereo
    component (``stage_match``) on frame ``k`` (OpenCV and the numba kernels release the GIL). Each
    component is still called from one thread only, in frame order, so the result is the same as
    with ``pipeline=False``. The exception: a staged component that declares ``concurrent_match``
    (``sgbm``) matches ``match_threads`` frames at once (default 2) on a pool of threads. On two
    cores that is ~10 % more SGBM throughput than one frame at a time on OpenCV's two threads,
    whose stripes wait for each other; then the frames' ``sgbm_s`` overlap in time.

    ``opencv_threads`` is OpenCV's thread count during the pipelined pass (``cv2.setNumThreads``,
    which is process-wide; the previous value is restored when the pass ends). Default: 1 when
    the frames matched at once are as many as the cores -- they keep every core busy already,
    and OpenCV's own threads on top of them oversubscribe the cores (2 cores, KAIST bench: pass /
    bare SGBM 1.16-1.27 with 1 thread, 1.23-1.30 with OpenCV's 2) --, else unchanged (on more
    cores each match still spreads over OpenCV's threads).
    """
    st = sequence.stereo
    rig = sequence.calibration.stereo
    if st is None or len(st.t) == 0:
        raise DataError(sequence.source, "the data set has no stereo frames to texture")
    if rig is None:
        raise DataError(sequence.source, "the data set has no stereo calibration")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if match_threads is not None and match_threads < 1:
        raise ValueError(f"match_threads must be >= 1, got {match_threads}")
    if opencv_threads is not None and opencv_threads < 1:
        raise ValueError(f"opencv_threads must be >= 1, got {opencv_threads}")
    if len(trajectory) == 0:
        raise DataError(None, "the trajectory is empty")
    sname = getattr(stereo, "name", type(stereo).__name__)

    t_start = time.perf_counter()
    cpu_start = time.process_time()
    idx = np.arange(0, len(st.t), every)
    inside = (st.t[idx] >= trajectory.t[0]) & (st.t[idx] <= trajectory.t[-1])
    skipped_outside = int(np.count_nonzero(~inside))
    idx = idx[inside]
    if max_frames is not None:
        idx = idx[:max_frames]
    n = int(idx.shape[0])
    poses = trajectory.interpolate(st.t[idx]) if n else np.zeros((0, 3))

    painter.begin(geometry)
    cloud = VoxelCloud(voxel_size, capacity=CLOUD_CAPACITY, max_voxels=max_cloud_voxels)
    max_r2 = np.inf if cloud_max_range is None else float(cloud_max_range) ** 2
    frames: list[FrameStats] = []
    points_total = 0

    def load(k: int) -> tuple[np.ndarray, np.ndarray, float]:
        c0 = time.thread_time()
        left_raw = read_stereo_image(st.left[k], rig, "left")
        right_raw = read_stereo_image(st.right[k], rig, "right")
        return left_raw, right_raw, time.thread_time() - c0

    def named(k: int, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)``; a DataError that names no file is given frame ``k``'s left image."""
        try:
            return fn(*args)
        except DataError as e:
            if e.path is None:
                raise DataError(st.left[k], str(e).split(": ", 1)[-1]) from None
            raise

    def match(k: int, left_raw: np.ndarray, right_raw: np.ndarray) -> tuple[StereoResult, float, float]:
        f1 = time.perf_counter()
        res = _check_result(named(k, stereo.compute, left_raw, right_raw, rig), sname)
        dt = time.perf_counter() - f1
        timings = getattr(stereo, "last_timings", None) or {}
        return res, dt, float(timings.get("match", dt))

    # a StagedStereoMatcher's stages: prepare (with the read), match, finish (with the painting)
    def load_prepare(k: int) -> tuple[Any, float, float]:
        left_raw, right_raw, read_s = load(k)
        f0 = time.perf_counter()
        frame = named(k, stereo.stage_prepare, left_raw, right_raw, rig)
        return frame, read_s, time.perf_counter() - f0

    # a component that reprojects straight to the world saves the pass a transform of every point
    # (not with cloud_max_range, which needs the points' range from the camera)
    finish_in_world = (cloud_max_range is None
                       and "world_from_camera" in _parameters(getattr(stereo, "stage_finish", None)))

    def finish_staged(k: int, pose: np.ndarray, frame: Any, read_s: float, stereo_s: float,
                      sgbm_s: float) -> FrameStats:
        f0 = time.perf_counter()
        if finish_in_world:
            to_world = _world_from_rectified(pose, rig, None)
            res = _check_result(named(k, lambda f: stereo.stage_finish(f, world_from_camera=to_world),
                                      frame), sname)
        else:
            res = _check_result(named(k, stereo.stage_finish, frame), sname)
        return finish(k, pose, res, read_s, stereo_s + time.perf_counter() - f0, sgbm_s)

    world_buf = np.empty((0, 3), np.float64)  # reused by every frame: finish() runs one at a time
    keep_buf = np.empty(0, np.bool_)

    def finish(k: int, pose: np.ndarray, res: StereoResult, read_s: float, stereo_s: float,
               sgbm_s: float) -> FrameStats:
        nonlocal world_buf, keep_buf
        c2 = time.thread_time()
        pts = np.ascontiguousarray(res.points, dtype=np.float64)
        cols = np.ascontiguousarray(res.colors, dtype=np.uint8)
        if keep_buf.shape[0] < pts.shape[0]:
            keep_buf = np.empty(max(pts.shape[0], 2 * keep_buf.shape[0]), np.bool_)
        keep = keep_buf[:pts.shape[0]]
        if res.in_world:  # the component transformed them (stage_finish's world_from_camera)
            world = pts
            keep[:] = True
            n_cloud = pts.shape[0]
        else:
            M, t = _world_from_rectified(pose, rig, res.camera_from_rectified)
            if world_buf.shape[0] < pts.shape[0]:
                world_buf = np.empty((max(pts.shape[0], 2 * world_buf.shape[0]), 3), np.float64)
            world = world_buf[:pts.shape[0]]
            n_cloud = _to_world(pts, M, t, max_r2, world, keep)
        c3 = time.thread_time()
        before = getattr(painter, "points_painted", None)
        painter.add_frame(world, cols, pose)
        after = getattr(painter, "points_painted", None)
        c4 = time.thread_time()
        cloud.add(world, cols, keep)
        c5 = time.thread_time()
        return FrameStats(
            index=int(k), t=int(st.t[k]), valid_fraction=float(res.valid_fraction),
            points=int(pts.shape[0]),
            ground_points=int(after - before) if isinstance(before, int) and isinstance(after, int) else -1,
            cloud_points=int(n_cloud), read_s=read_s, stereo_s=stereo_s, sgbm_s=sgbm_s,
            transform_s=c3 - c2, paint_s=c4 - c3, cloud_s=c5 - c4,
            work_s=read_s + stereo_s + (c5 - c2))

    last_done = time.perf_counter()

    def done(i: int, fs: FrameStats) -> None:
        nonlocal points_total, last_done
        now = time.perf_counter()
        fs.wall_s, last_done = now - last_done, now
        frames.append(fs)
        points_total += fs.points
        if progress is not None:
            progress(i, n)

    n_match = 1  # frames matched at once
    cv_threads = None  # OpenCV's threads during the pipelined pass (None: not pipelined)
    if not pipeline or n <= 1:
        for i, (k, pose) in enumerate(zip(idx, poses)):
            left_raw, right_raw, read_s = load(k)
            res, stereo_s, sgbm_s = match(k, left_raw, right_raw)
            done(i, finish(k, pose, res, read_s, stereo_s, sgbm_s))
    else:
        from concurrent.futures import ThreadPoolExecutor

        staged = isinstance(stereo, StagedStereoMatcher)
        if staged and getattr(stereo, "concurrent_match", False):
            n_match = 2 if match_threads is None else int(match_threads)
        reader = ThreadPoolExecutor(1, thread_name_prefix="pfslam-read")
        worker = ThreadPoolExecutor(1, thread_name_prefix="pfslam-paint")
        matchers = ThreadPoolExecutor(n_match, thread_name_prefix="pfslam-match") if n_match > 1 else None

        def match_job(k: int, pose: np.ndarray, frame: Any, read_s: float, prep_s: float) -> tuple:
            f1 = time.perf_counter()
            frame = named(k, stereo.stage_match, frame)
            match_s = time.perf_counter() - f1
            return (finish_staged, k, pose, frame, read_s, prep_s + match_s,
                    float(getattr(frame, "match_s", match_s)))

        matching: deque = deque()  # (i, future of the finish job) of the frames being matched
        pending = None  # (i, future) of the frame being painted

        def to_worker(i: int, job: tuple) -> None:
            nonlocal pending
            if pending is not None:
                done(pending[0], pending[1].result())
            pending = (i, worker.submit(*job))

        import cv2

        cv_threads_before = cv2.getNumThreads()
        if opencv_threads is not None:
            cv_threads = int(opencv_threads)
        elif n_match > 1 and _cores() <= n_match:
            cv_threads = 1  # the concurrent matches use every core; OpenCV's stripes would wait
        else:
            cv_threads = cv_threads_before
        if cv_threads != cv_threads_before:
            cv2.setNumThreads(cv_threads)
        try:
            next_load = reader.submit(load_prepare if staged else load, int(idx[0]))
            for i, (k, pose) in enumerate(zip(idx, poses)):
                if staged:
                    frame, read_s, prep_s = next_load.result()
                else:
                    left_raw, right_raw, read_s = next_load.result()
                if i + 1 < n:
                    next_load = reader.submit(load_prepare if staged else load, int(idx[i + 1]))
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
                    res, stereo_s, sgbm_s = match(k, left_raw, right_raw)
                    del left_raw, right_raw
                    job = (finish, k, pose, res, read_s, stereo_s, sgbm_s)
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

    texture, count, tex_geo = painter.result()
    cpts, ccols = cloud.arrays()
    total = time.perf_counter() - t_start

    def tsum(name: str) -> float:
        return float(sum(getattr(f, name) for f in frames))

    timings = {name: tsum(name) for name in
               ("read_s", "stereo_s", "sgbm_s", "transform_s", "paint_s", "cloud_s", "work_s", "wall_s")}
    timings["total_s"] = total
    timings["cpu_s"] = time.process_time() - cpu_start  # every thread's, OpenCV's included
    metrics: dict[str, Any] = {
        "frames": n,
        "frames_skipped_outside_trajectory": skipped_outside,
        "every": int(every),
        "points_total": int(points_total),
        "points": int(cpts.shape[0]),
        "voxel_size": cloud.voxel_size,
        "voxel_size_requested": float(voxel_size),
        "cloud_coarsened": int(cloud.coarsened),
        "cloud_max_range": cloud_max_range,
        "cloud_dropped": int(cloud.dropped),
        "painted_cells": int(np.count_nonzero(count)),
        "valid_fraction_mean": float(np.mean([f.valid_fraction for f in frames])) if frames else None,
        # the frames' matcher times summed: they overlap when match_threads > 1
        "sgbm_s": timings["sgbm_s"],
        "match_threads": n_match,
        "opencv_threads": cv_threads,
        "total_s": total,
        "pipeline": bool(pipeline and n > 1),
        "texture_geometry": tex_geo.to_dict(),
    }
    if sequence.truth is not None and sequence.truth.texture is not None:
        metrics.update(texture_metrics(texture, count, tex_geo, sequence.truth))
    return TextureOutputs(texture=texture, count=np.asarray(count, dtype=np.int32), geometry=tex_geo,
                          cloud_points=cpts, cloud_colors=ccols, voxel_size=cloud.voxel_size,
                          frames=frames, timings=timings, metrics=metrics)


# --------------------------------------------------------------------------- metrics


def _resample_nearest(values: np.ndarray, src: GridGeometry, dst: GridGeometry,
                      fill: Any = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``values`` (..., H_src, W_src) at the cell centres of ``dst``: ``(out, inside)``."""
    rows, cols = dst.shape
    cx = dst.x0 + (np.arange(cols) + 0.5) * dst.resolution
    cy = dst.y0 + (np.arange(rows) + 0.5) * dst.resolution
    sc = np.floor((cx - src.x0) / src.resolution).astype(np.int64)
    sr = np.floor((cy - src.y0) / src.resolution).astype(np.int64)
    okc = (sc >= 0) & (sc < src.shape[1])
    okr = (sr >= 0) & (sr < src.shape[0])
    inside = okr[:, None] & okc[None, :]
    scc, srr = np.clip(sc, 0, src.shape[1] - 1), np.clip(sr, 0, src.shape[0] - 1)
    out = values[..., srr[:, None], scc[None, :]]
    out = np.where(inside, out, np.asarray(fill, dtype=values.dtype))
    return out, inside


def texture_metrics(texture: np.ndarray, count: np.ndarray, geometry: GridGeometry,
                    truth: GroundTruth) -> dict[str, Any]:
    """Colour error and coverage of a texture map against the true ground texture.

    The truth (and its drivable mask) is sampled at this texture's cell centres. ``color_mae`` is
    the mean absolute RGB error (0..255, over the three channels) over painted cells that the
    truth covers; ``painted_fraction`` is the share of the truth's drivable (visible ground) cells
    that got painted (all truth cells when it has no mask).
    """
    if truth is None or truth.texture is None or truth.texture_geometry is None:
        return {}
    tt, inside = _resample_nearest(np.asarray(truth.texture), truth.texture_geometry, geometry)
    if truth.drivable is not None:
        drv, _ = _resample_nearest(np.asarray(truth.drivable, dtype=bool), truth.texture_geometry,
                                   geometry, fill=False)
        drv &= inside
    else:
        drv = inside
    painted = np.asarray(count) > 0
    cmp = painted & inside
    n_cmp = int(np.count_nonzero(cmp))
    if n_cmp:
        diff = np.abs(texture[:, cmp].astype(np.int16) - tt[:, cmp].astype(np.int16))
        mae = float(diff.mean())
        mae_ch = [float(v) for v in diff.mean(axis=1)]
    else:
        mae, mae_ch = None, None
    n_drv = int(np.count_nonzero(drv))
    return {
        "color_mae": mae,
        "color_mae_rgb": mae_ch,
        "compared_cells": n_cmp,
        "painted_fraction": float(np.count_nonzero(painted & drv)) / n_drv if n_drv else None,
        "drivable_cells": n_drv,
    }


# --------------------------------------------------------------------------- writing


MAX_SIDE = 8192  # texture images larger than this are written at a coarser scale


def image_step(shape: tuple[int, int], max_side: int = MAX_SIDE) -> int:
    """Cells per image pixel so that neither side exceeds ``max_side``."""
    return max(1, int(np.ceil(max(shape) / max_side)))


def texture_image(outputs: TextureOutputs, occupancy: OccupancyGrid | None = None,
                  step: int | None = None) -> np.ndarray:
    """North-up RGB image of the texture; unpainted cells show the occupancy map's gray (if given).

    With ``step > 1`` (default: :func:`image_step`) each pixel is the mean of a ``step x step``
    block of cells (painted cells only, where any is painted).
    """
    step = image_step(outputs.geometry.shape) if step is None else int(step)
    rgb = outputs.texture.transpose(1, 2, 0)
    painted = outputs.count > 0
    if occupancy is not None:
        from pfslam.render import occupancy_gray

        lo, _ = _resample_nearest(occupancy.log_odds, occupancy.geometry, outputs.geometry, fill=0.0)
        back = occupancy_gray(lo)
    else:
        back = np.zeros(painted.shape, np.uint8)
    if step > 1:
        h, w = (painted.shape[0] // step) * step, (painted.shape[1] // step) * step

        def blocks(a: np.ndarray) -> np.ndarray:
            a = a[:h, :w]
            return a.reshape(h // step, step, w // step, step, *a.shape[2:]).sum(axis=(1, 3))

        n = blocks(painted.astype(np.int64))
        rgb = np.rint(blocks(rgb.astype(np.float64) * painted[:, :, None]) / np.maximum(n, 1)[:, :, None])
        back = np.rint(blocks(back.astype(np.float64)) / (step * step))
        painted = n > 0
    out = np.where(painted[:, :, None], rgb, np.asarray(back)[:, :, None])
    return np.ascontiguousarray(np.clip(out, 0, 255).astype(np.uint8)[::-1])


def cloud_topdown(points: np.ndarray, colors: np.ndarray, resolution: float,
                  max_side: int = 4096) -> tuple[np.ndarray, GridGeometry]:
    """Top-down (north-up) RGB image of a coloured cloud: each pixel shows its highest point."""
    if points.shape[0] == 0:
        return np.zeros((1, 1, 3), np.uint8), GridGeometry(0.0, 0.0, resolution, (1, 1))
    lo = points[:, :2].min(axis=0)
    hi = points[:, :2].max(axis=0)
    res = max(float(resolution), float(np.max(hi - lo)) / max_side)
    shape = (int(np.floor((hi[1] - lo[1]) / res)) + 1, int(np.floor((hi[0] - lo[0]) / res)) + 1)
    geo = GridGeometry(float(lo[0]), float(lo[1]), res, shape)
    c = np.minimum(((points[:, 0] - lo[0]) / res).astype(np.int64), shape[1] - 1)
    r = np.minimum(((points[:, 1] - lo[1]) / res).astype(np.int64), shape[0] - 1)
    cell = r * shape[1] + c
    order = np.lexsort((points[:, 2], cell))  # by cell, then by height (highest last)
    cs = cell[order]
    last = np.ones(cs.shape[0], dtype=bool)
    last[:-1] = cs[1:] != cs[:-1]  # the last (highest) point of each cell
    top = order[last]
    img = np.zeros((shape[0] * shape[1], 3), dtype=np.uint8)
    img[cell[top]] = colors[top]
    return np.ascontiguousarray(img.reshape(shape[0], shape[1], 3)[::-1]), geo


def write_cloud(path: str | Path, points: np.ndarray, colors: np.ndarray) -> None:
    """Binary PLY (or any Open3D format by extension) written atomically (temp name + rename)."""
    from pfslam.o3d import open3d

    o3d = open3d()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if len(points) == 0 and path.suffix.lower() == ".ply":  # Open3D refuses to write no points
        header = ("ply\nformat binary_little_endian 1.0\nelement vertex 0\n"
                  + "".join(f"property double {a}\n" for a in "xyz")
                  + "".join(f"property uchar {c}\n" for c in ("red", "green", "blue"))
                  + "end_header\n")
        with results.atomic_open(path, "wb") as f:
            f.write(header.encode("ascii"))
        return
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64) / 255.0)
    with results.atomic_path(path, suffix=path.suffix) as tmp:  # Open3D picks the format by suffix
        if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=False, compressed=False):
            raise OSError(f"{path}: Open3D could not write the point cloud")


def write_texture_outputs(run_dir: str | Path, outputs: TextureOutputs, occupancy: OccupancyGrid | None,
                          trajectory: Trajectory | None, *, truth: GroundTruth | None = None) -> dict[str, Any]:
    """Write texture.png / texture_trajectory.png / texture.npy / texture_count.npy / cloud.ply /
    cloud_topdown.png / texture.json into ``run_dir``; return the texture metrics.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    step = image_step(outputs.geometry.shape)
    img = texture_image(outputs, occupancy, step)
    results.save_png(run_dir / "texture.png", img)
    if trajectory is not None and len(trajectory) >= 2:
        from pfslam.render import draw_path

        with_traj = img.copy()
        draw_path(with_traj, trajectory, outputs.geometry, (220, 0, 0), step,
                  1 if max(img.shape[:2]) < 1500 else 2)
        results.save_png(run_dir / "texture_trajectory.png", with_traj)
    results.save_npy(run_dir / "texture.npy", outputs.texture)
    results.save_npy(run_dir / "texture_count.npy", outputs.count)
    write_cloud(run_dir / "cloud.ply", outputs.cloud_points, outputs.cloud_colors)
    top, _ = cloud_topdown(outputs.cloud_points, outputs.cloud_colors, outputs.voxel_size)
    results.save_png(run_dir / "cloud_topdown.png", top)
    metrics = dict(outputs.metrics)
    if truth is not None and truth.texture is not None:
        metrics.update(texture_metrics(outputs.texture, outputs.count, outputs.geometry, truth))
    metrics["timings"] = dict(outputs.timings)
    metrics["files"] = ["texture.png", "texture.npy", "texture_count.npy", "cloud.ply", "cloud_topdown.png"] + (
        ["texture_trajectory.png"] if trajectory is not None and len(trajectory) >= 2 else [])
    results.write_json(run_dir / "texture.json", {
        "metrics": metrics, "frames": [asdict(f) for f in outputs.frames]})
    return metrics
