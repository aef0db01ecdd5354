"""The texture pass: stereo frames + a trajectory -> texture map and coloured point cloud of a drive.

:func:`texture` (what ``pfslam texture`` calls) runs :func:`texture_pass` and writes its files into
a run directory. :func:`texture_pass` is the frame loop: per frame, :class:`FrameWork` reads the
stored pair, runs the ``stereo`` component, maps its points to the world at the pose interpolated
at the image time, and hands them to the ``texture`` component and to the voxel cloud
(:mod:`pfslam.plugins.texture.cloud`). With ``pipeline=True`` the stages of consecutive frames
overlap on threads (:mod:`pfslam.plugins.texture.executor`); each component is still called from
one thread in frame order, so the result does not depend on it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pfslam import results
from pfslam.components import check_stereo_result, stereo_capability
from pfslam.errors import DataError
from pfslam.evaluation import sky_fraction, surface_metrics, texture_metrics
from pfslam.images import read_stereo_image
from pfslam.types import FrameStats, TextureOutputs, TextureRun
from pfslam.types import GridGeometry, OccupancyGrid, Sequence, StereoResult, Trajectory


class FrameWork:
    """A pass's work on one frame, stage by stage (the sequential loop and the executor call it).

    ``finish`` reuses its buffers: it runs for one frame at a time, in frame order.
    """

    observer: Any = None  # texture_pass's observer: shown each frame's world points

    def __init__(self, sequence: Sequence, stereo: Any, painter: Any, voxel_size: float,
                 max_cloud_voxels: int | None, cloud_max_range: float | None, surface: Any = None):
        from pfslam.plugins.texture.cloud import WorldPoints, drive_cloud, world_from_rectified

        self.st, self.rig = sequence.stereo, sequence.calibration.stereo
        self.stereo, self.painter = stereo, painter
        self.cloud = drive_cloud(voxel_size, max_cloud_voxels)
        self.name = getattr(stereo, "name", type(stereo).__name__)
        self.to_world = WorldPoints(cloud_max_range)
        self.world_from_rectified = world_from_rectified
        # reprojecting straight to the world saves a transform of every point (not with
        # cloud_max_range, which needs the points' range from the camera)
        self.finish_in_world = cloud_max_range is None and stereo_capability(stereo, "finishes_in_world")
        self.surface = surface
        self.surface_s = 0.0  # thread CPU seconds in the surface component
        self.camera_path: list[np.ndarray] = []  # (R, centre) of every frame's rectified left camera

    def load(self, k: int) -> tuple[np.ndarray, np.ndarray, float]:
        c0 = time.thread_time()
        left = read_stereo_image(self.st.left[k], self.rig, "left")
        right = read_stereo_image(self.st.right[k], self.rig, "right")
        return left, right, time.thread_time() - c0

    def named(self, k: int, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)``; a DataError that names no file is given frame ``k``'s left image."""
        try:
            return fn(*args)
        except DataError as e:
            if e.path is None:
                raise DataError(self.st.left[k], str(e).split(": ", 1)[-1]) from None
            raise

    def match(self, k: int, left: np.ndarray, right: np.ndarray) -> tuple[StereoResult, float, float]:
        """The component's ``compute``: ``(result, wall s, matcher wall s)``."""
        f1 = time.perf_counter()
        res = check_stereo_result(self.named(k, self.stereo.compute, left, right, self.rig), self.name)
        dt = time.perf_counter() - f1
        timings = self.stereo.last_timings or {}
        return res, dt, float(timings.get("match", dt))

    def finish(self, k: int, pose: np.ndarray, res: StereoResult, read_s: float, stereo_s: float,
               sgbm_s: float) -> FrameStats:
        """World transform, painting and cloud of frame ``k`` at vehicle ``pose``."""
        c2 = time.thread_time()
        world, keep, n_cloud = self.to_world(res, pose, self.rig)
        cols = np.ascontiguousarray(res.colors, dtype=np.uint8)
        c3 = time.thread_time()
        before = self.painter.points_painted
        self.painter.add_frame(world, cols, pose)
        after = self.painter.points_painted
        c4 = time.thread_time()
        self.cloud.add(world, cols, keep)
        c5 = c_end = time.thread_time()
        if self.observer is not None:
            self.observer.texture_frame(int(k), int(self.st.t[k]), pose, world, cols)
        M, t = self.world_from_rectified(pose, self.rig, res.camera_from_rectified)
        self.camera_path.append(np.concatenate([M.ravel(), t]))
        if self.surface is not None:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = M, t
            h, w = res.disparity.shape if res.disparity is not None else (self.rig.left.height,
                                                                          self.rig.left.width)
            self.surface.add_frame(world, cols, T, camera_intrinsics(self.rig), (int(w), int(h)))
            c_end = time.thread_time()
            self.surface_s += c_end - c5
        return FrameStats(
            index=int(k), t=int(self.st.t[k]), valid_fraction=float(res.valid_fraction),
            points=int(world.shape[0]),
            ground_points=int(after - before) if isinstance(before, int) and isinstance(after, int) else -1,
            cloud_points=int(n_cloud), read_s=read_s, stereo_s=stereo_s, sgbm_s=sgbm_s,
            transform_s=c3 - c2, paint_s=c4 - c3, cloud_s=c5 - c4, work_s=read_s + stereo_s + (c_end - c2))


def camera_intrinsics(rig: Any) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` of the left camera's rectified projection ``P`` (its ``K`` when no
    ``P`` is set): the camera the stereo points are measured in."""
    P = np.asarray(rig.left.P, dtype=np.float64) if rig.left.P is not None else np.zeros((3, 4))
    K = P.reshape(3, 4)[:, :3] if np.any(P) else np.asarray(rig.left.K, dtype=np.float64)
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])


def texture_pass(sequence: Sequence, trajectory: Trajectory, geometry: GridGeometry, stereo: Any,
                 painter: Any, *, every: int = 1, voxel_size: float = 0.2,
                 cloud_max_range: float | None = None, max_frames: int | None = None,
                 max_cloud_voxels: int | None = 4_000_000, progress: Callable[[int, int], None] | None = None,
                 pipeline: bool = True, match_threads: int | None = None,
                 opencv_threads: int | None = None, observer: Any = None, surface: Any = None,
                 cloud_outliers: bool = True) -> TextureOutputs:
    """Texture map + coloured cloud of ``sequence``'s stereo frames along ``trajectory``.

    Frames outside the trajectory's time span are skipped (counted in ``metrics``), never painted
    at an extrapolated pose. ``progress(i, n)`` is called after frame ``i`` (0-based) of ``n``.
    The cloud keeps at most about ``max_cloud_voxels`` voxels (~100 bytes each): beyond, its voxel
    size doubles (reported as ``metrics["voxel_size"]`` and ``"cloud_coarsened"``). ``pipeline``,
    ``match_threads`` and ``opencv_threads``: see :func:`pfslam.plugins.texture.executor.run_pipelined`.
    ``observer`` (e.g. the viewer plugin's recorder) gets ``texture_start(sequence, n)`` and then
    ``texture_frame(k, t, pose, world_points, colors)`` for each frame, in frame order.
    ``surface`` (a ``surface`` component) is given every frame's points and builds the mesh;
    ``cloud_outliers`` removes the cloud's statistical outliers at the end (its normals are
    estimated in any case: :func:`pfslam.plugins.surface.clean.clean_cloud`).
    """
    st, rig = sequence.stereo, sequence.calibration.stereo
    if st is None or len(st.t) == 0:
        raise DataError(sequence.source, "the data set has no stereo frames to texture")
    if rig is None:
        raise DataError(sequence.source, "the data set has no stereo calibration")
    for name, v in (("every", every), ("match_threads", match_threads), ("opencv_threads", opencv_threads)):
        if v is not None and v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    if len(trajectory) == 0:
        raise DataError(None, "the trajectory is empty")

    t_start, cpu_start = time.perf_counter(), time.process_time()
    idx = np.arange(0, len(st.t), every)
    inside = (st.t[idx] >= trajectory.t[0]) & (st.t[idx] <= trajectory.t[-1])
    idx = idx[inside][:max_frames]
    n = int(idx.shape[0])
    poses = trajectory.interpolate(st.t[idx]) if n else np.zeros((0, 3))
    painter.begin(geometry)
    if surface is not None:
        surface.begin()
    work = FrameWork(sequence, stereo, painter, voxel_size, max_cloud_voxels, cloud_max_range, surface)
    if observer is not None:
        observer.texture_start(sequence, n)
        work.observer = observer
    cloud = work.cloud
    frames: list[FrameStats] = []
    last_done = time.perf_counter()

    def done(i: int, fs: FrameStats) -> None:
        nonlocal last_done
        now = time.perf_counter()
        fs.wall_s, last_done = now - last_done, now
        frames.append(fs)
        if progress is not None:
            progress(i, n)

    if pipeline and n > 1:
        from pfslam.plugins.texture.executor import run_pipelined

        report = run_pipelined(work, idx, poses, done, match_threads=match_threads,
                               opencv_threads=opencv_threads)
    else:
        for i, (k, pose) in enumerate(zip(idx, poses)):
            left, right, read_s = work.load(k)
            res, stereo_s, sgbm_s = work.match(k, left, right)
            done(i, work.finish(k, pose, res, read_s, stereo_s, sgbm_s))
        report = {"match_threads": 1, "opencv_threads": None}  # one frame at a time, OpenCV untouched

    texture, count, tex_geo = painter.result()
    cpts, ccols = cloud.arrays()
    from pfslam.plugins.surface.clean import clean_cloud

    c0 = time.perf_counter()
    n_raw = int(cpts.shape[0])
    cpts, ccols, cnormals = clean_cloud(cpts, ccols, voxel_size=cloud.voxel_size, outliers=cloud_outliers)
    clean_s = time.perf_counter() - c0
    m0 = time.perf_counter()
    mesh = surface.result() if surface is not None else None
    mesh_s = time.perf_counter() - m0
    timings = {name: float(sum(getattr(f, name) for f in frames)) for name in
               ("read_s", "stereo_s", "sgbm_s", "transform_s", "paint_s", "cloud_s", "work_s", "wall_s")}
    timings["surface_s"] = work.surface_s
    timings["cloud_clean_s"], timings["mesh_extract_s"] = clean_s, mesh_s
    timings["total_s"] = total = time.perf_counter() - t_start
    timings["cpu_s"] = time.process_time() - cpu_start  # every thread's, OpenCV's included
    metrics: dict[str, Any] = {
        "frames": n, "frames_skipped_outside_trajectory": int(np.count_nonzero(~inside)),
        "every": int(every), "points_total": int(sum(f.points for f in frames)),
        "points": int(cpts.shape[0]), "cloud_outliers_removed": n_raw - int(cpts.shape[0]),
        "voxel_size": cloud.voxel_size,
        "voxel_size_requested": float(voxel_size), "cloud_coarsened": int(cloud.coarsened),
        "cloud_max_range": cloud_max_range, "cloud_dropped": int(cloud.dropped),
        "painted_cells": int(np.count_nonzero(count)),
        "valid_fraction_mean": float(np.mean([f.valid_fraction for f in frames])) if frames else None,
        "sgbm_s": timings["sgbm_s"],  # the frames' matcher times summed: they overlap when matched at once
        **report, "total_s": total, "pipeline": bool(pipeline and n > 1),
        "texture_geometry": tex_geo.to_dict(),
    }
    if sequence.truth is not None and sequence.truth.texture is not None:
        metrics.update(texture_metrics(texture, count, tex_geo, sequence.truth))
    metrics["sky_points_fraction"] = sky_fraction(ccols)
    if mesh is not None:
        metrics["mesh_vertices"], metrics["mesh_triangles"] = int(mesh.vertices.shape[0]), int(mesh.triangles.shape[0])
        metrics.update({f"surface_{k}": v for k, v in (mesh.stats or {}).items()})
    cams = np.array(work.camera_path).reshape(-1, 12)
    _score_surface(metrics, sequence, mesh, cpts, cams, rig)
    out = TextureOutputs(texture=texture, count=np.asarray(count, dtype=np.int32), geometry=tex_geo,
                         cloud_points=cpts, cloud_colors=ccols, voxel_size=cloud.voxel_size,
                         frames=frames, timings=timings, metrics=metrics, cloud_normals=cnormals,
                         mesh=mesh, camera_path=cams)
    return out


def _score_surface(metrics: dict[str, Any], sequence: Sequence, mesh: Any, cloud: np.ndarray,
                   cams: np.ndarray, rig: Any) -> None:
    """Add the mesh's scores against the simulator's true world (when the sequence is a
    simulator output) to ``metrics``."""
    if mesh is None or cams.shape[0] == 0:
        return
    from pfslam.plugins.surface.truth import true_surface

    truth = true_surface(sequence.source)
    if truth is None:
        return
    w, h = int(rig.left.width), int(rig.left.height)
    metrics.update(surface_metrics(mesh, truth, cams, camera_intrinsics(rig), (w, h), cloud=cloud,
                                   texture_truth=sequence.truth))


def texture(sequence: Sequence, trajectory: Trajectory, grid: OccupancyGrid, stereo: Any, painter: Any,
            *, run_dir: str | Path | None = None, slam_metrics: dict[str, Any] | None = None,
            **options: Any) -> TextureRun:
    """Texture ``sequence`` along ``trajectory`` on the occupancy ``grid``'s cells.

    ``options`` are :func:`texture_pass`'s keywords. With ``run_dir`` the texture files are written
    there (:func:`pfslam.results.write_texture_outputs`) and the metrics go into its
    ``metrics.json`` under ``texture`` (a new file starts from ``slam_metrics``). An ``observer``
    option gets ``texture_end(outputs, run_dir)`` once the files are written (``run_dir`` None: none).
    """
    outputs = texture_pass(sequence, trajectory, grid.geometry, stereo, painter, **options)
    observer = options.get("observer")
    if run_dir is None:
        if observer is not None:
            observer.texture_end(outputs, None)
        return TextureRun(outputs, dict(outputs.metrics), None)
    run_dir = Path(run_dir)
    metrics = results.write_texture_outputs(run_dir, outputs, grid, trajectory, truth=sequence.truth,
                                            reference=sequence.reference)
    path = run_dir / "metrics.json"
    run_metrics = json.loads(path.read_text()) if path.exists() else dict(slam_metrics or {})
    run_metrics["texture"] = metrics
    results.write_json(path, run_metrics)
    if observer is not None:
        observer.texture_end(outputs, run_dir)
    return TextureRun(outputs, metrics, run_dir)
