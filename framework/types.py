"""Data containers shared by every role.

Conventions (all of pfslam follows them):

* Time stamps are ``int64`` nanoseconds.
* A planar pose is ``(x, y, yaw)`` in metres / radians, world frame; arrays of poses are ``(N, 3)``
  ``float64``.
* A grid cell ``(row, col)`` covers ``x in [x0 + col*res, x0 + (col+1)*res)`` and
  ``y in [y0 + row*res, y0 + (row+1)*res)``: row 0 is the *lowest* y. Images written to disk are
  flipped so that north (+y) is up.
* Rigid transforms ``Extrinsic(R, T)`` map points of the child frame into the parent frame:
  ``p_parent = R @ p_child + T`` (KAIST's "Vehicle2Lidar" is ``vehicle_from_lidar``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pfslam.se2 import wrap_angle

NS_PER_S = 1_000_000_000


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation from roll/pitch/yaw in radians, XYZ extrinsic (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


# --------------------------------------------------------------------------- calibration


@dataclass(frozen=True)
class Extrinsic:
    """Rigid transform parent <- child: ``p_parent = R @ p_child + T``."""

    R: np.ndarray  # (3, 3)
    T: np.ndarray  # (3,)

    @staticmethod
    def identity() -> "Extrinsic":
        return Extrinsic(np.eye(3), np.zeros(3))

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.T
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform ``(K, 3)`` points from the child into the parent frame."""
        return points @ self.R.T + self.T

    def inverse(self) -> "Extrinsic":
        return Extrinsic(self.R.T, -self.R.T @ self.T)


@dataclass(frozen=True)
class EncoderModel:
    resolution: float  # ticks per wheel revolution
    d_left: float  # wheel diameters, m
    d_right: float
    wheel_base: float  # m

    def metres_per_tick(self) -> tuple[float, float]:
        return (np.pi * self.d_left / self.resolution, np.pi * self.d_right / self.resolution)


@dataclass(frozen=True)
class LidarModel:
    angles: np.ndarray  # (B,) beam angles in the lidar frame, rad
    max_range: float  # m; ranges above are invalid
    min_range: float = 0.0
    no_return: float = 0.0  # the value that means "no return" (infinite)

    @property
    def n_beams(self) -> int:
        return int(self.angles.shape[0])

    @staticmethod
    def from_fov(start_deg: float, step_deg: float, n_beams: int, max_range: float,
                 min_range: float = 0.0) -> "LidarModel":
        angles = np.deg2rad(start_deg + step_deg * np.arange(n_beams))
        return LidarModel(angles=angles, max_range=max_range, min_range=min_range)


@dataclass(frozen=True)
class CameraModel:
    """One camera of an OpenCV/ROS calibration (``camera_info``-style)."""

    width: int
    height: int
    K: np.ndarray  # (3, 3) intrinsics of the raw image
    D: np.ndarray  # distortion coefficients (plumb_bob: 5)
    R: np.ndarray  # (3, 3) rectification rotation
    P: np.ndarray  # (3, 4) projection of the rectified image
    distortion_model: str = "plumb_bob"


@dataclass(frozen=True)
class StereoRig:
    left: CameraModel
    right: CameraModel
    baseline: float  # m
    vehicle_from_left: Extrinsic  # the left (raw) camera in the vehicle frame
    bayer: str | None = "BG"  # Bayer pattern of the stored images, None for colour images
    rectified: bool = False  # True if the stored images are already rectified


@dataclass(frozen=True)
class Calibration:
    vehicle_from_lidar: Extrinsic
    lidar: LidarModel
    encoder: EncoderModel | None = None
    vehicle_from_fog: Extrinsic | None = None
    stereo: StereoRig | None = None


# --------------------------------------------------------------------------- sensor streams


@dataclass
class EncoderStream:
    t: np.ndarray  # (N,) int64 ns
    ticks: np.ndarray  # (N, 2) int64 cumulative counts (left, right)


@dataclass
class FogStream:
    t: np.ndarray  # (N,) int64 ns
    delta: np.ndarray  # (N, 3) float64 increments (d_roll, d_pitch, d_yaw), rad per sample


@dataclass
class OdometryStream:
    t: np.ndarray  # (N,) int64 ns
    poses: np.ndarray  # (N, 3) odometry poses in the odometry frame


@dataclass
class LidarStream:
    t: np.ndarray  # (M,) int64 ns
    ranges: np.ndarray  # (M, B) float32 m; ``LidarModel.no_return`` marks no return
    # optional: index of the last odometry sample before each scan, for logs whose clocks cannot be
    # trusted (association by line order); -1 where none.
    odometry_index: np.ndarray | None = None


@dataclass
class StereoStream:
    t: np.ndarray  # (F,) int64 ns
    left: list[Path]
    right: list[Path]


# --------------------------------------------------------------------------- trajectories & maps


@dataclass
class Trajectory:
    t: np.ndarray  # (N,) int64 ns, strictly increasing
    poses: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def interpolate(self, t: np.ndarray) -> np.ndarray:
        """Poses at times ``t`` (linear in x, y; shortest-arc in yaw); clamped at the ends."""
        t = np.asarray(t, dtype=np.int64)
        tt = (self.t - self.t[0]).astype(np.float64)
        q = (t - self.t[0]).astype(np.float64)
        x = np.interp(q, tt, self.poses[:, 0])
        y = np.interp(q, tt, self.poses[:, 1])
        yaw_u = np.unwrap(self.poses[:, 2])
        yaw = wrap_angle(np.interp(q, tt, yaw_u))
        return np.stack([x, y, yaw], axis=-1)

    def path_length(self) -> float:
        return float(np.sum(np.hypot(np.diff(self.poses[:, 0]), np.diff(self.poses[:, 1]))))


@dataclass(frozen=True)
class GridGeometry:
    """Geometry of a 2D grid: cell (row, col) has lower-left corner (x0 + col*res, y0 + row*res)."""

    x0: float
    y0: float
    resolution: float
    shape: tuple[int, int]  # (rows, cols)

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """``(K, 2)`` world points -> ``(K, 2)`` integer (row, col); may lie outside the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.x0) / self.resolution).astype(np.int64)
        row = np.floor((xy[..., 1] - self.y0) / self.resolution).astype(np.int64)
        return np.stack([row, col], axis=-1)

    def center_of(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        x = self.x0 + (rc[..., 1] + 0.5) * self.resolution
        y = self.y0 + (rc[..., 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=-1)

    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax)."""
        return (self.x0, self.x0 + self.shape[1] * self.resolution,
                self.y0, self.y0 + self.shape[0] * self.resolution)

    def to_dict(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "resolution": self.resolution,
                "shape": list(self.shape)}


@dataclass
class OccupancyGrid:
    geometry: GridGeometry
    log_odds: np.ndarray  # (rows, cols) float32

    def probability(self) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))

    def occupied(self, threshold: float = 0.0) -> np.ndarray:
        return self.log_odds > threshold


@dataclass
class GroundTruth:
    """What a simulator knows: the true occupancy (bool) and ground texture (3, H, W uint8, RGB)."""

    occupancy: np.ndarray | None = None
    occupancy_geometry: GridGeometry | None = None
    texture: np.ndarray | None = None
    texture_geometry: GridGeometry | None = None
    drivable: np.ndarray | None = None  # bool mask on the texture grid, where ground is visible


@dataclass
class Sequence:
    """Everything a dataset plugin yields: calibration, time-ordered sensor streams, truth."""

    name: str
    calibration: Calibration
    lidar: LidarStream
    encoder: EncoderStream | None = None
    fog: FogStream | None = None
    odometry: OdometryStream | None = None
    stereo: StereoStream | None = None
    reference: Trajectory | None = None  # ground truth or a reference trajectory
    reference_kind: str = "ground-truth"  # or "reference" (e.g. corrected poses of a SLAM system)
    truth: GroundTruth | None = None
    source: Path | None = None
    skipped: dict[str, int] = field(default_factory=dict)  # counted, reported skips

    @property
    def duration_s(self) -> float:
        t = self.lidar.t
        return float(t[-1] - t[0]) / NS_PER_S if len(t) > 1 else 0.0


# --------------------------------------------------------------------------- filter state


@dataclass
class ParticleSet:
    poses: np.ndarray  # (N, 3)
    log_weights: np.ndarray  # (N,)

    @staticmethod
    def at(pose: np.ndarray, n: int) -> "ParticleSet":
        poses = np.tile(np.asarray(pose, dtype=np.float64).reshape(1, 3), (n, 1))
        return ParticleSet(poses, np.full(n, -np.log(n)))

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def normalize(self) -> None:
        """Shift log weights so they log-sum-exp to 0 (in place)."""
        m = np.max(self.log_weights)
        self.log_weights -= m + np.log(np.sum(np.exp(self.log_weights - m)))

    def weights(self) -> np.ndarray:
        m = np.max(self.log_weights)
        w = np.exp(self.log_weights - m)
        return w / w.sum()

    def neff(self) -> float:
        w = self.weights()
        return float(1.0 / np.sum(w * w))

    def best(self) -> int:
        return int(np.argmax(self.log_weights))

    def take(self, indices: np.ndarray) -> None:
        """Resample in place: copies (never views) of the chosen particles, equal weights."""
        indices = np.asarray(indices, dtype=np.int64)
        self.poses = self.poses[indices].copy()
        self.log_weights = np.full(len(indices), -np.log(len(indices)))


@dataclass
class Scan:
    """One lidar scan, already in the vehicle frame (particle independent, computed once)."""

    t: int
    points: np.ndarray  # (K, 2) float64 valid endpoints (x, y) in the vehicle frame
    origin: np.ndarray  # (2,) lidar position in the vehicle frame
    free: np.ndarray  # (F, 2) points at the free-space distance of no-return beams (may be empty)
    heights: np.ndarray | None = None  # (K,) z of the endpoints in the vehicle frame
    observe: np.ndarray | None = None  # (K,) bool: endpoints the observation model scores (None: all)

    def for_observation(self) -> "Scan":
        """The scan restricted to the endpoints the observation model should score."""
        if self.observe is None:
            return self
        return Scan(t=self.t, points=np.ascontiguousarray(self.points[self.observe]), origin=self.origin,
                    free=self.free, heights=None if self.heights is None else self.heights[self.observe])


@dataclass
class MapView:
    """What an observation model sees of the map: a dense occupancy bitmap and its geometry.

    ``occupied`` is ``uint8`` (1 = occupied); ``known``, when the mapper provides it, is ``uint8``
    of the same shape (1 = observed at least once, hit or passed through; 0 = never seen). Both
    are valid until the next map update.
    """

    geometry: GridGeometry
    occupied: np.ndarray  # (rows, cols) uint8
    empty: bool = False  # True before anything was mapped
    known: np.ndarray | None = None  # (rows, cols) uint8, or None: the mapper does not say


@dataclass
class StereoResult:
    points: np.ndarray  # (P, 3) float64, left (rectified) camera frame, or world (in_world)
    colors: np.ndarray  # (P, 3) uint8 RGB
    disparity: np.ndarray | None = None  # (H, W) float32 px, NaN where invalid
    valid_fraction: float = 0.0
    camera_from_rectified: np.ndarray | None = None  # (3,3): raw-left <- rectified-left rotation
    in_world: bool = False  # points already in the world frame (stage_finish's world_from_camera)


# --------------------------------------------------------------------------- run lifecycle


@dataclass
class RunInfo:
    config: Any  # the resolved pfslam.config.RunConfig
    run_dir: Path | None
    sequence: Sequence
    n_scans: int
    start_scan: int = 0
    # the run's pfslam.filter.Filter, for observers that show the particles or the map (read it,
    # never change it: the run's result must not depend on its observers)
    filter: Any = None


@dataclass
class StepInfo:
    k: int
    n_scans: int
    t: int
    pose: np.ndarray
    neff: float
    resampled: bool


@dataclass
class RunResult:
    """What a run produced: its trajectory, map and metrics, and what it ran on."""

    run_dir: Path | None
    trajectory: Trajectory
    grid: OccupancyGrid
    metrics: dict[str, Any]
    sequence: Sequence
    config: Any  # the resolved pfslam.config.RunConfig
    # the filter's own trajectory when a loop closure corrected ``trajectory`` (else None)
    filter_trajectory: Trajectory | None = None
    # the estimate scan by scan when ``trajectory`` is read back from a per-particle mapper's
    # ancestry (the best particle's whole path); else None
    online_trajectory: Trajectory | None = None


# --------------------------------------------------------------------------- texture pass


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
    """What a texture pass made (:func:`pfslam.texturing.texture_pass`)."""

    texture: np.ndarray  # (3, H, W) uint8 RGB
    count: np.ndarray  # (H, W) int32 points per cell
    geometry: GridGeometry
    cloud_points: np.ndarray  # (M, 3) float64 world
    cloud_colors: np.ndarray  # (M, 3) uint8 RGB
    voxel_size: float
    frames: list[FrameStats] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    cloud_normals: np.ndarray | None = None  # (M, 3) float64 unit normals of the cloud
    mesh: Any = None  # pfslam.components.SurfaceMesh of the surface component, if it made one
    camera_path: np.ndarray | None = None  # (F, 12): each frame's camera rotation (row-major) + centre

    def cloud(self):
        """The cloud as an ``open3d.geometry.PointCloud`` (colours in [0, 1])."""
        from pfslam.o3d import open3d

        o3d = open3d()
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(self.cloud_points)
        pc.colors = o3d.utility.Vector3dVector(self.cloud_colors.astype(np.float64) / 255.0)
        return pc


@dataclass
class TextureRun:
    """What :func:`pfslam.texturing.texture` made: the pass's outputs, its metrics (as written into
    ``metrics.json`` under ``texture``) and the run directory (None: nothing written)."""

    outputs: TextureOutputs
    metrics: dict[str, Any]
    run_dir: Path | None
