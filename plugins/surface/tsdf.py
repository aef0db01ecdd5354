"""Surface role ``tsdf``: the stereo depth of every frame fused into a truncated signed distance
field (Open3D's tensor ``VoxelBlockGrid`` on the CPU), and a coloured triangle mesh from it.

Per frame, :meth:`TsdfSurface.add_frame` gets the frame's world points and colours and the pose
and intrinsics of the camera they were measured from. It projects the points into a pinhole
camera at that pose, ``downsample`` times coarser than the images (nearest point per pixel, a
numba kernel), and integrates that depth and colour image into the voxel blocks near the points
(:func:`touched_blocks`, Open3D's ``compute_unique_block_coordinates`` in a numba kernel, so the
blocks in free space in front of the surfaces are never allocated). Any stereo component's points
serve: the surface needs no image. The grid is made by the first frame and grown by
:meth:`TsdfSurface._reserve` before Open3D would rehash it (which costs 30 times as much).

A frame whose camera is within ``min_travel`` of the last fused frame's and turned less than
``min_turn`` is not fused: at 10 Hz a car moves about 0.5 m between frames, and the next view
repeats what the grid already holds at the cost of a whole integration (a stopped car would fuse
the same view over and over).

Memory on long drives is bounded by ``max_blocks``: when the grid holds more blocks, the blocks
farther than ``keep_radius`` from the camera are meshed (marching cubes of those blocks and their
neighbours, copied into a grid of their own; the triangles in the far blocks are kept) and erased
from the grid. A region that the
vehicle visits again after its blocks were erased starts a new surface there. The meshes of the
erased blocks wait on disk (``.npy`` files in a temporary directory, removed with the component
or by :meth:`TsdfSurface.result`), so that the memory does not grow with the distance driven.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import ClassVar

import numpy as np
from numba import njit
from pydantic import Field

from pfslam.components import Component, Params as BaseParams, SurfaceMesh
from pfslam.o3d import open3d


@njit(cache=True, nogil=True)
def project_points(pts, cols, R, t, fx, fy, cx, cy, depth, color):
    """Nearest point per pixel: world ``pts`` -> camera ``q = R p + t`` -> pixel; writes the
    depth (0 = none) and RGB colour images in place; returns the number of pixels written."""
    h, w = depth.shape
    n = 0
    for i in range(pts.shape[0]):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        qx = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
        qy = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
        qz = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
        if qz <= 0.0:
            continue
        u = int(fx * qx / qz + cx)
        v = int(fy * qy / qz + cy)
        if u < 0 or v < 0 or u >= w or v >= h:
            continue
        d = depth[v, u]
        if d == 0.0 or qz < d:
            if d == 0.0:
                n += 1
            depth[v, u] = qz
            color[v, u, 0] = cols[i, 0]
            color[v, u, 1] = cols[i, 1]
            color[v, u, 2] = cols[i, 2]
    return n


@njit(cache=True, nogil=True)
def touched_blocks(pts, step, trunc, block, table, out):
    """The blocks within ``trunc`` (per axis) of every ``step``-th point of ``pts``, each once, in
    order of first appearance: the blocks Open3D's ``compute_unique_block_coordinates`` gives for
    those points (the same float32 arithmetic: ``floor((x -+ trunc) / block)`` per axis, with
    ``trunc``, ``block`` and the points in float32), without its concurrent hash set. ``table``
    (int32, a power of two at least twice ``out``'s rows, all -1 = empty) is an open-addressing
    set of row numbers into ``out`` (int32 (M, 3)); returns the number of blocks written, or -1
    when ``out`` is full (the caller retries with larger arrays)."""
    mask = table.shape[0] - 1
    n = 0
    for i in range(0, pts.shape[0], step):
        x, y, z = np.float32(pts[i, 0]), np.float32(pts[i, 1]), np.float32(pts[i, 2])
        x0, x1 = int(np.floor((x - trunc) / block)), int(np.floor((x + trunc) / block))
        y0, y1 = int(np.floor((y - trunc) / block)), int(np.floor((y + trunc) / block))
        z0, z1 = int(np.floor((z - trunc) / block)), int(np.floor((z + trunc) / block))
        for bx in range(x0, x1 + 1):
            for by in range(y0, y1 + 1):
                for bz in range(z0, z1 + 1):
                    h = ((bx * 73856093) ^ (by * 19349669) ^ (bz * 83492791)) & mask
                    while True:
                        j = table[h]
                        if j == -1:
                            if n == out.shape[0]:
                                return -1
                            table[h] = n
                            out[n, 0], out[n, 1], out[n, 2] = bx, by, bz
                            n += 1
                            break
                        if out[j, 0] == bx and out[j, 1] == by and out[j, 2] == bz:
                            break
                        h = (h + 1) & mask
    return n


def fill_holes(depth: np.ndarray, color: np.ndarray, window: int, min_valid: float,
               max_spread: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """``depth`` (0 = empty) and ``color`` with each empty pixel that has at least ``min_valid``
    of its ``window x window`` neighbourhood filled set to the neighbours' mean inverse depth
    (exact on a plane, whose inverse depth is affine in the image) and mean colour. Depth edges
    are kept: a pixel whose neighbours' inverse depths spread (standard deviation) over more than
    ``max_spread`` of their mean stays empty."""
    import cv2

    valid = (depth > 0).astype(np.float32)
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0).astype(np.float32)
    win = (int(window), int(window))
    n = cv2.blur(valid, win)
    s1 = cv2.blur(inv, win)
    s2 = cv2.blur(inv * inv, win)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        var = s2 / n - mean * mean
    fill = (valid == 0) & (n >= min_valid) & (mean > 0) & (var <= (max_spread * mean) ** 2)
    if not np.any(fill):
        return depth, color
    out_d = depth.copy()
    out_d[fill] = 1.0 / mean[fill]
    out_c = color.copy()
    for ch in range(3):
        cs = cv2.blur(color[:, :, ch].astype(np.float32) * valid, win)
        out_c[:, :, ch][fill] = np.clip(cs[fill] / n[fill] + 0.5, 0, 255).astype(np.uint8)
    return out_d, out_c


class TsdfSurface(Component):
    """TSDF fusion of the stereo depth (Open3D VoxelBlockGrid, CPU) -> coloured triangle mesh."""

    name: ClassVar[str] = "tsdf"
    summary: ClassVar[str] = "stereo depth fused into a TSDF (Open3D VoxelBlockGrid) -> coloured mesh"

    class Params(BaseParams):
        voxel_size: float = Field(0.125, gt=0.0, description="TSDF voxel edge (m): an eighth of a "
                                  "metre resolves a 0.15 m lane marking and a kerb; each halving of "
                                  "it multiplies the blocks to fuse and mesh by about four")
        trunc_voxels: float = Field(8.0, gt=0.0, description="truncation distance in voxels")
        block_resolution: int = Field(8, ge=4, le=32, description="voxels along a block's edge")
        downsample: int = Field(2, ge=1, le=8, description="the depth image integrated is this many "
                                "times coarser than the camera's")
        max_depth: float = Field(40.0, gt=0.0, description="depths beyond this are not integrated (m)")
        min_weight: float = Field(0.0, ge=0.0, description="the mesh keeps the voxels whose "
                                  "integration weight (frames that saw them) exceeds this")
        fill_window: int = Field(5, ge=0, le=15, description="an empty pixel of the integrated depth "
                                 "image takes the mean depth and colour of this window around it "
                                 "(0 = no filling): marching cubes needs every corner of a cube observed")
        fill_min_valid: float = Field(0.3, gt=0.0, le=1.0, description="share of the window's pixels "
                                      "that must hold a depth to fill a pixel")
        max_blocks: int = Field(60_000, ge=64, description="blocks held in the grid (~6 KB each); "
                                "beyond, the blocks far from the camera are meshed and erased")
        keep_radius: float = Field(40.0, gt=0.0, description="blocks within this distance of the "
                                   "camera stay in the grid when it is trimmed (m)")
        min_travel: float = Field(1.0, ge=0.0, description="a frame is fused when its camera is this far "
                                  "(m) from the last fused one's, or turned by min_turn; nearer views "
                                  "repeat what the grid holds (0 = fuse every frame)")
        min_turn: float = Field(5.0, ge=0.0, description="a frame whose camera turned by this much (deg) "
                                "since the last fused one is fused however little it moved")

    def __init__(self, params: "TsdfSurface.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self.begin()

    def begin(self) -> None:
        """Start an empty surface."""
        o3d = open3d()
        self._o3d = o3d
        p = self.params
        core = o3d.core
        self._device = core.Device("CPU:0")
        self.grid = None  # made by the first frame fused, and grown on demand (_reserve)
        self.grows = 0
        self._touch_out = np.empty((1 << 15, 3), np.int32)  # _touched's buffers
        self._touch_table = np.empty(1 << 16, np.int32)
        self._done: list[tuple[Path, int, int]] = []  # meshes of erased blocks: (file stem, V, T)
        self._spill: tempfile.TemporaryDirectory | None = None  # where they wait (made on the first trim)
        self.frames = 0
        self.skipped = 0  # frames within min_travel / min_turn of the last fused one
        self._last: np.ndarray | None = None  # world_from_camera of the last fused frame
        self.trims = 0
        self.peak_blocks = 0
        self._depth = np.zeros((0, 0), np.float32)
        self._color = np.zeros((0, 0, 3), np.uint8)

    def add_frame(self, points_world: np.ndarray, colors: np.ndarray, world_from_camera: np.ndarray,
                  intrinsics: tuple[float, float, float, float], size: tuple[int, int]) -> None:
        """Fuse one frame: ``(P, 3)`` world points with uint8 RGB colours, seen by a pinhole camera
        (``intrinsics = (fx, fy, cx, cy)`` px, ``size = (width, height)``) at the 4x4
        ``world_from_camera`` (x right, y down, z forward)."""
        pts = np.ascontiguousarray(points_world, dtype=np.float64)
        if pts.shape[0] == 0:
            return
        o3d, core, p = self._o3d, self._o3d.core, self.params
        T = np.asarray(world_from_camera, dtype=np.float64)
        if self._last is not None and (p.min_travel > 0.0 or p.min_turn > 0.0):
            moved = float(np.linalg.norm(T[:3, 3] - self._last[:3, 3]))
            cos_turn = float(np.clip((np.trace(self._last[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))
            if moved < p.min_travel and np.degrees(np.arccos(cos_turn)) < p.min_turn:
                self.skipped += 1
                return
        self._last = T.copy()
        s = p.downsample
        w, h = int(size[0]) // s, int(size[1]) // s
        if self._depth.shape != (h, w):
            self._depth = np.zeros((h, w), np.float32)
            self._color = np.zeros((h, w, 3), np.uint8)
        depth, color = self._depth, self._color
        depth[:] = 0.0
        R_cw = np.ascontiguousarray(T[:3, :3].T)
        t_cw = np.ascontiguousarray(-R_cw @ T[:3, 3])
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        K = np.array([[fx / s, 0.0, (cx + 0.5) / s - 0.5], [0.0, fy / s, (cy + 0.5) / s - 0.5],
                      [0.0, 0.0, 1.0]])
        # pixel centres: a point at u (full resolution) lands in coarse pixel floor((u + 0.5) / s)
        project_points(pts, np.ascontiguousarray(colors, dtype=np.uint8), R_cw, t_cw, K[0, 0], K[1, 1],
                       K[0, 2] + 0.5, K[1, 2] + 0.5, depth, color)
        if p.fill_window > 1:
            depth, color = fill_holes(depth, color, p.fill_window, p.fill_min_valid)
        extrinsic = np.eye(4)
        extrinsic[:3, :3], extrinsic[:3, 3] = R_cw, t_cw
        k_t = core.Tensor(K, core.float64)
        e_t = core.Tensor(extrinsic, core.float64)
        # Open3D integrates uint16 depth (here mm) with uint8 colour
        d_img = o3d.t.geometry.Image(core.Tensor(np.minimum(depth * 1000.0 + 0.5, 65535.0).astype(np.uint16)))
        c_img = o3d.t.geometry.Image(core.Tensor(color))
        # the blocks within half the truncation of a point (of 50,000 spread over the frame's):
        # the band the surface is extracted from, without the outer blocks that only hold
        # truncated values
        blocks = self._touched(pts, max(1, pts.shape[0] // 50_000))
        self._reserve((0 if self.grid is None else int(self.grid.hashmap().size())) + blocks.shape[0])
        self.grid.integrate(core.Tensor(blocks), d_img, c_img, k_t, k_t, e_t, depth_scale=1000.0,
                            depth_max=float(p.max_depth), trunc_voxel_multiplier=float(p.trunc_voxels))
        self.frames += 1
        n_blocks = int(self.grid.hashmap().size())
        self.peak_blocks = max(self.peak_blocks, n_blocks)
        if n_blocks > p.max_blocks:
            self._trim(T[:3, 3])

    def _touched(self, pts: np.ndarray, step: int) -> np.ndarray:
        """``(B, 3)`` int32 coordinates of the blocks within half the truncation distance of every
        ``step``-th point (:func:`touched_blocks`, in buffers kept from frame to frame)."""
        p = self.params
        f32 = np.float32
        trunc = f32(f32(p.voxel_size) * f32(0.5 * p.trunc_voxels))
        block = f32(f32(p.voxel_size) * f32(p.block_resolution))
        while True:
            self._touch_table.fill(-1)
            n = touched_blocks(pts, step, trunc, block, self._touch_table, self._touch_out)
            if n >= 0:
                return self._touch_out[:n]
            rows = 2 * self._touch_out.shape[0]
            self._touch_out = np.empty((rows, 3), np.int32)
            self._touch_table = np.empty(2 * rows, np.int32)

    def _reserve(self, n: int) -> None:
        """Room for ``n`` blocks in the grid before it is integrated into.

        Open3D grows a full hash map by rehashing it, which costs ~0.1 ms per block held (0.4 s
        at 4,096 blocks, more than a frame's fusion); here a larger grid takes the blocks' keys
        and, through numpy views of both grids' buffers, their values, ~3 us per block. The
        first grid holds 4,096 blocks (or ``n``): making a grid costs ~2.5 us per block, so a
        pass does not pay for one before its first frame, nor for a new empty one after
        :meth:`result`."""
        p = self.params
        if self.grid is None:
            self.grid = self._new_grid(max(n, min(p.max_blocks + p.max_blocks // 8, 4096)))
            return
        hm = self.grid.hashmap()
        cap = int(hm.capacity())
        if n <= cap:
            return
        # twice the capacity up to max_blocks and an eighth; beyond (the blocks within
        # keep_radius are more than max_blocks), a quarter more than needed
        grid = self._new_grid(max(min(2 * cap, p.max_blocks + p.max_blocks // 8), n + n // 4))
        _copy_blocks(self.grid, *_active_blocks(self.grid), grid, self._o3d.core)
        self.grid = grid
        self.grows += 1

    def _new_grid(self, capacity: int):
        """An empty grid (Open3D zeroes its buffers) of ``capacity`` blocks."""
        o3d, core, p = self._o3d, self._o3d.core, self.params
        return o3d.t.geometry.VoxelBlockGrid(
            ("tsdf", "weight", "color"), (core.float32, core.uint16, core.uint16), (1, 1, 3),
            p.voxel_size, p.block_resolution, int(capacity), self._device)

    def _extract(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The mesh of the whole grid, once it takes no more frames: the blocks no surface passes
        through (:func:`surface_blocks`) are erased from it first, which leaves the triangles as
        they are and spares marching cubes a fifth of the blocks (those only seen in free space
        or behind the truncation band)."""
        if self.grid is None or int(self.grid.hashmap().size()) == 0:
            return _empty_mesh()
        idx, keys = _active_blocks(self.grid)
        on = surface_blocks(keys, idx, self.grid.attribute("tsdf").numpy(),
                            self.grid.attribute("weight").numpy(), float(self.params.min_weight))
        if not np.all(on):
            self.grid.hashmap().erase(self._o3d.core.Tensor(np.ascontiguousarray(keys[~on]), self._o3d.core.int32))
        return self._mesh(self.grid)

    def _mesh(self, grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices (V, 3) f64, triangles (T, 3) i64, colours (V, 3) u8)`` of ``grid``'s blocks."""
        if int(grid.hashmap().size()) == 0:
            return _empty_mesh()
        mesh = grid.extract_triangle_mesh(weight_threshold=float(self.params.min_weight))
        if "positions" not in mesh.vertex or mesh.vertex.positions.shape[0] == 0:
            return _empty_mesh()
        v = mesh.vertex.positions.numpy().astype(np.float64)
        tri = mesh.triangle.indices.numpy().astype(np.int64)
        col = mesh.vertex.colors.numpy() if "colors" in mesh.vertex else np.zeros_like(v)
        col = np.clip(np.rint(np.asarray(col, np.float64) * (255.0 if col.max() <= 1.0 else 1.0)), 0, 255)
        return v, tri, col.astype(np.uint8)

    def _trim(self, camera: np.ndarray) -> None:
        """Mesh and erase the blocks farther than ``keep_radius`` from ``camera``.

        Only the far blocks and the blocks next to them are meshed, in a grid of their own: a
        triangle of a far block comes from a cube of voxels in that block and its neighbours, so
        the far blocks' triangles are those of the whole grid, at the cost of the blocks erased
        rather than of all the blocks held."""
        o3d, core, p = self._o3d, self._o3d.core, self.params
        idx, keys = _active_blocks(self.grid)
        block = p.voxel_size * p.block_resolution
        centres = (keys.astype(np.float64) + 0.5) * block
        far = np.linalg.norm(centres[:, :2] - camera[None, :2], axis=1) > p.keep_radius
        if not np.any(far):
            return
        (next_to_far,) = _neighbour_any(keys, far)
        near_far = far | next_to_far
        sel_keys, sel_idx = keys[near_far], idx[near_far]
        on = surface_blocks(sel_keys, sel_idx, self.grid.attribute("tsdf").numpy(),
                            self.grid.attribute("weight").numpy(), float(p.min_weight))
        part = self._new_grid(max(int(on.sum()), 1))
        _copy_blocks(self.grid, sel_idx[on], sel_keys[on], part, core)
        v, tri, col = self._mesh(part)
        del part
        if tri.shape[0]:
            cb = np.floor(v[tri].mean(axis=1) / block).astype(np.int64)  # each triangle's block
            sel = np.isin(_pack(cb), _pack(keys[far]))
            self._keep(*_compact(v, tri[sel], col))
            del v, tri, col
        # The hash map reuses an erased block's buffer slot for the next block it allocates
        # without clearing it: a new block would start with the old block's distances and
        # weights (surfaces of a street far away, re-meshed here). The slots are reset first.
        slots = idx[far]
        for name in ("tsdf", "weight", "color"):  # numpy views: Open3D's indexed assignment is slow
            self.grid.attribute(name).numpy()[slots] = 0
        self.grid.hashmap().erase(core.Tensor(keys[far], core.int32))
        self.trims += 1

    def _keep(self, v: np.ndarray, tri: np.ndarray, col: np.ndarray) -> None:
        """Put the mesh of erased blocks on disk until :meth:`result`."""
        if self._spill is None:
            self._spill = tempfile.TemporaryDirectory(prefix="pfslam-tsdf-")
        stem = Path(self._spill.name) / f"part{len(self._done):05d}"
        for name, a in (("v", v), ("t", tri), ("c", col)):
            np.save(f"{stem}.{name}.npy", a)
        self._done.append((stem, int(v.shape[0]), int(tri.shape[0])))

    def result(self) -> SurfaceMesh | None:
        """The mesh of everything fused: the erased blocks' meshes and the grid's (float32
        vertices, int32 triangles), written once into the output arrays. The component hands its
        parts and its grid over with it and starts an empty surface (:meth:`begin`), so that a
        7.5 km drive's mesh is not held twice."""
        stats = {"frames": self.frames, "frames_skipped": self.skipped, "blocks_peak": self.peak_blocks,
                 "grid_trims": self.trims,
                 "grid_bytes_peak": self.peak_blocks * self.params.block_resolution ** 3 * 12}
        gv, gt, gc = _compact_all(*self._extract())
        self.grid = None  # the grid's memory goes before the output arrays are allocated
        done, spill = self._done, self._spill
        n_v = sum(p[1] for p in done) + gv.shape[0]
        n_t = sum(p[2] for p in done) + gt.shape[0]
        v = np.empty((n_v, 3), np.float32)
        tri = np.empty((n_t, 3), np.int32)
        col = np.empty((n_v, 3), np.uint8)
        base = nt = 0
        for stem, pn_v, pn_t in done:
            v[base:base + pn_v] = np.load(f"{stem}.v.npy", mmap_mode="r")
            col[base:base + pn_v] = np.load(f"{stem}.c.npy", mmap_mode="r")
            np.add(np.load(f"{stem}.t.npy", mmap_mode="r"), np.int32(base), out=tri[nt:nt + pn_t],
                   dtype=np.int32)
            base, nt = base + pn_v, nt + pn_t
        v[base:] = gv
        col[base:] = gc
        np.add(gt, np.int32(base), out=tri[nt:], dtype=np.int32)
        del gv, gt, gc
        if spill is not None:
            spill.cleanup()
        self.begin()
        return SurfaceMesh(vertices=v, triangles=tri, colors=col, stats=stats)


def _pack(blocks: np.ndarray) -> np.ndarray:
    """One int64 per row of ``(N, 3)`` integer block coordinates (each within +-2^20)."""
    b = blocks.astype(np.int64) + (1 << 20)
    return (b[:, 0] << 42) | (b[:, 1] << 21) | b[:, 2]


#: the 26 neighbours of a block
_NEIGHBOURS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                        if (a, b, c) != (0, 0, 0)], dtype=np.int64)


def _empty_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.uint8)


def _active_blocks(grid) -> tuple[np.ndarray, np.ndarray]:
    """``(buffer slots (B,) int64, block coordinates (B, 3) int32)`` of the grid's blocks."""
    hm = grid.hashmap()
    buf = hm.active_buf_indices().numpy().astype(np.int64)
    return buf, hm.key_tensor().numpy()[buf]


def _neighbour_any(keys: np.ndarray, *flags: np.ndarray) -> tuple[np.ndarray, ...]:
    """For each flag array and each of the blocks ``keys`` (B, 3): whether one of the block's 26
    neighbours among ``keys`` has the flag set (the keys sorted once for all the flags)."""
    packed = _pack(keys)
    order = np.argsort(packed)
    sorted_keys = packed[order]
    sorted_flags = [f[order] for f in flags]
    outs = tuple(np.zeros(keys.shape[0], np.bool_) for _ in flags)
    if not any(np.any(f) for f in flags):
        return outs
    k64 = keys.astype(np.int64)
    for off in _NEIGHBOURS:
        q = _pack(k64 + off)
        j = np.minimum(np.searchsorted(sorted_keys, q), sorted_keys.shape[0] - 1)
        hit = sorted_keys[j] == q
        for out, f in zip(outs, sorted_flags):
            out |= hit & f[j]
    return outs


@njit(cache=True, nogil=True)
def _block_signs(buf, tsdf, weight, min_weight, pos, neg):
    """``pos[i]`` / ``neg[i]``: whether the block in buffer slot ``buf[i]`` holds an observed
    voxel (weight above ``min_weight``) with a distance >= 0 / <= 0 (``tsdf`` and ``weight`` one
    row of voxels per slot)."""
    for i in range(buf.shape[0]):
        b = buf[i]
        p = False
        q = False
        for v in range(tsdf.shape[1]):
            if weight[b, v] > min_weight:
                t = tsdf[b, v]
                if t >= 0.0:
                    p = True
                if t <= 0.0:
                    q = True
                if p and q:
                    break
        pos[i] = p
        neg[i] = q


def surface_blocks(keys: np.ndarray, buf: np.ndarray, tsdf: np.ndarray, weight: np.ndarray,
                   min_weight: float) -> np.ndarray:
    """Which of the blocks ``keys`` (B, 3), held in buffer slots ``buf`` of a grid whose voxel
    ``tsdf`` and ``weight`` arrays (numpy views, one row per slot) are given, a mesh can pass
    through. Marching cubes makes triangles only in a cube of eight observed voxels (weight above
    ``min_weight``) that are not all on one side of the surface, and the blocks holding such a
    cube's voxels are neighbours of one another; so a block takes part only if it holds an
    observed voxel of one sign and it or a neighbour holds one of the other. A distance of
    exactly 0 counts as both signs, so the test never drops a block a triangle needs."""
    n = keys.shape[0]
    pos = np.zeros(n, np.bool_)
    neg = np.zeros(n, np.bool_)
    cap = tsdf.shape[0]
    _block_signs(np.ascontiguousarray(buf, dtype=np.int64), tsdf.reshape(cap, -1),
                 weight.reshape(cap, -1), float(min_weight), pos, neg)
    pos_near, neg_near = _neighbour_any(keys, pos, neg)
    return (pos & (neg | neg_near)) | (neg & (pos | pos_near))


def _copy_blocks(src, src_buf: np.ndarray, keys: np.ndarray, dst, core) -> None:
    """Blocks ``keys`` (in ``src``'s buffer slots ``src_buf``) activated in grid ``dst`` with
    their voxels, through numpy views of both grids' buffers."""
    if keys.shape[0] == 0:
        return
    dst_buf, _ = dst.hashmap().activate(core.Tensor(np.ascontiguousarray(keys, dtype=np.int32)))
    dst_buf = dst_buf.numpy().astype(np.int64)
    for name in ("tsdf", "weight", "color"):
        dst.attribute(name).numpy()[dst_buf] = src.attribute(name).numpy()[src_buf]


def _compact_all(v: np.ndarray, tri: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid's own mesh as float32 / int32 (every vertex is used by a triangle)."""
    return v.astype(np.float32), tri.astype(np.int32), col


def _compact(v: np.ndarray, tri: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vertices ``tri`` uses, renumbered; float32 vertices and int32 triangles, half the
    bytes of the grid's extraction: the meshes of erased blocks grow with the distance driven."""
    used, inv = np.unique(tri.ravel(), return_inverse=True)
    return v[used].astype(np.float32), inv.reshape(-1, 3).astype(np.int32), col[used]


class NoSurface(Component):
    """No surface: the texture pass writes no mesh."""

    name: ClassVar[str] = "none"
    summary: ClassVar[str] = "no surface mesh"

    class Params(BaseParams):
        pass

    def begin(self) -> None:
        return None

    def add_frame(self, points_world, colors, world_from_camera, intrinsics, size) -> None:
        return None

    def result(self) -> SurfaceMesh | None:
        return None
