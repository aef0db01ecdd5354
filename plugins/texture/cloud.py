"""The texture pass's coloured point cloud, voxel-downsampled as it accumulates (numba kernels).

Each point is added to the running mean (position and colour) of its ``voxel_size`` voxel in a
hash table, so memory is bounded by the number of occupied voxels, not the number of frames (and
by ``max_voxels``, beyond which the voxels double in size); the result equals
``voxel_down_sample`` of all points at once (with voxels anchored at the world origin). A frame's
points are first summed per run of neighbouring points in one voxel and per distinct voxel in a
small cache-resident table, so the cloud's index is probed once per voxel of the frame (KAIST
sample: 49 k of 347 k points; cloud 9.2 -> 8.2 ms CPU per frame).

:class:`WorldPoints` is the pass's camera -> world transform of a frame's points (the
:func:`to_world` kernel), with the range test of ``cloud_max_range``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pfslam.types import StereoResult, StereoRig, rot_z

# --------------------------------------------------------------------------- kernels


@njit(cache=True, nogil=True)
def to_world(pts, M, t, max_range2, world, keep):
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



#: initial index entries of the pass's cloud (4 MB): a drive's cloud passes 500 k voxels of 0.2 m
#: within a few dozen frames (KAIST: 20 frames), so the index starts there rather than being
#: rebuilt twice on the way
CLOUD_CAPACITY = 1 << 20


def drive_cloud(voxel_size: float, max_voxels: int | None = 4_000_000) -> VoxelCloud:
    """The cloud of a texture pass over a drive (its index sized by :data:`CLOUD_CAPACITY`)."""
    return VoxelCloud(voxel_size, capacity=CLOUD_CAPACITY, max_voxels=max_voxels)


def world_from_rectified(pose: np.ndarray, rig: StereoRig,
                         cam_from_rect: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``(M, t)``: ``p_world = M p + t`` for points ``p`` in the rectified left camera frame
    (``cam_from_rect=None``: in the raw left camera frame) seen from the vehicle ``pose``:
    rectified-left -> raw-left -> vehicle (``rig.vehicle_from_left``) -> world
    (``p_world = Rz(yaw) p_vehicle + (x, y, 0)``)."""
    R_wv = rot_z(float(pose[2]))
    R_vc = np.asarray(rig.vehicle_from_left.R, dtype=np.float64)
    T_vc = np.asarray(rig.vehicle_from_left.T, dtype=np.float64)
    R_cr = np.eye(3) if cam_from_rect is None else np.asarray(cam_from_rect, dtype=np.float64)
    return R_wv @ R_vc @ R_cr, R_wv @ T_vc + np.array([pose[0], pose[1], 0.0])


class WorldPoints:
    """A frame's stereo points in the world frame, and which of them the cloud takes (those
    within ``max_range`` of the camera), in buffers reused by the next frame (one at a time)."""

    def __init__(self, max_range: float | None = None):
        self.max_r2 = np.inf if max_range is None else float(max_range) ** 2
        self._world = np.empty((0, 3), np.float64)
        self._keep = np.empty(0, np.bool_)

    def __call__(self, res: StereoResult, pose: np.ndarray, rig: StereoRig) -> tuple[np.ndarray, np.ndarray, int]:
        """``(world (P, 3) float64, keep (P,) bool, number kept)`` of ``res`` seen from ``pose``."""
        pts = np.ascontiguousarray(res.points, dtype=np.float64)
        if self._keep.shape[0] < pts.shape[0]:
            self._keep = np.empty(max(pts.shape[0], 2 * self._keep.shape[0]), np.bool_)
        keep = self._keep[:pts.shape[0]]
        if res.in_world:  # the component transformed them (stage_finish's world_from_camera)
            keep[:] = True
            return pts, keep, pts.shape[0]
        M, t = world_from_rectified(pose, rig, res.camera_from_rectified)
        if self._world.shape[0] < pts.shape[0]:
            self._world = np.empty((max(pts.shape[0], 2 * self._world.shape[0]), 3), np.float64)
        world = self._world[:pts.shape[0]]
        return world, keep, to_world(pts, M, t, self.max_r2, world, keep)
