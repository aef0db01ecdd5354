"""The lidar's mounting yaw, estimated from the first metres of a run (``scan.mount_yaw_warmup``).

A lidar fitted ``d`` off its calibrated yaw sees the world turned by ``-d``. The first scan
builds the map turned that way about the start, and the filter then follows a map that is
consistent with itself but not with the world: the whole path comes out turned by ``-d`` about
its first pose, metres off after a few hundred metres. Nothing later can see it, since scans and
map agree; the one trace it leaves is in the motion: a differential-drive vehicle travels along
its heading (it cannot move sideways without skidding), but in the turned map the scans place
it travelling at ``-d`` to the heading they fix. Over a straight street the matcher pulls every
particle sideways by ``d`` per metre driven.

So the run first drives the filter, with components of its own, over the warm-up distance and
reads that angle off the path it estimated: the distance travelled across the heading (each step
resolved at its mid heading, so turns cancel) over the distance along it. The map of the warm-up
is kept fixed over segments of it (:func:`_crab_pass`), and the warm-up repeats on the corrected
scans until the angle settles (:func:`estimate_lidar_yaw`). The run then starts again at scan 0
with the lidar's extrinsic turned by the angle found, and builds its map the right way round
from the first scan. Unequal wheels, a wheel-base error and a gyro bias change how far and how
much the vehicle turns, not the angle between its heading and its travel.

The warm-up costs its passes over its share of the scans. A log too short for it (less than half
of the distance tracked) keeps the calibrated yaw and says so in ``metrics.json``
(``lidar_mount``), as it reports the angle it applied.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pfslam import config as cfgmod
from pfslam.filter import Components, Filter, build_components
from pfslam.errors import ConfigError
from pfslam.manager import Plugins
from pfslam.se2 import wrap_angle
from pfslam.types import Extrinsic, Sequence


@dataclass
class MountEstimate:
    """What the warm-up found and what the run used."""

    yaw_deg: float  # the correction applied to the lidar's yaw (0 when none was)
    applied: bool
    warmup_m: float  # metres the warm-up's path drove along its heading
    warmup_scans: int
    reason: str = ""  # why no correction was applied
    passes: list[float] = dataclasses.field(default_factory=list)  # the estimate after each pass

    def report(self) -> dict:
        return dataclasses.asdict(self)


def crab_sums(poses: np.ndarray) -> tuple[float, float]:
    """Along the ``(K, 3)`` path ``poses``: the distance travelled across the heading (> 0: to
    its left) and along it (m), each step resolved at its mid heading; a step driven backwards
    counts with both signs flipped, so that reversing is travel too. Their ratio is the tangent
    of the crab angle, the direction of travel minus the heading."""
    if poses.shape[0] < 2:
        return 0.0, 0.0
    d = np.diff(poses[:, :2], axis=0)
    mid = poses[:-1, 2] + 0.5 * wrap_angle(np.diff(poses[:, 2]))
    c, s = np.cos(mid), np.sin(mid)
    along = c * d[:, 0] + s * d[:, 1]
    across = -s * d[:, 0] + c * d[:, 1]
    return float(np.sum(np.sign(along) * across)), float(np.sum(np.abs(along)))


def with_lidar_yaw(seq: Sequence, yaw: float) -> Sequence:
    """``seq`` with its lidar extrinsic turned by ``yaw`` (rad) about the vehicle's z axis."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ext = seq.calibration.vehicle_from_lidar
    turned = Extrinsic(R=rz @ ext.R, T=np.array(ext.T, dtype=np.float64).copy())
    calib = dataclasses.replace(seq.calibration, vehicle_from_lidar=turned)
    return dataclasses.replace(seq, calibration=calib)


class _Keyframe:
    """A mapper that takes scans only while ``open``: the warm-up's map of one segment's start."""

    def __init__(self, mapper):
        self._mapper = mapper
        self.open = True

    def update(self, pose, scan) -> None:
        if self.open:
            self._mapper.update(pose, scan)

    def __getattr__(self, name):
        return getattr(self._mapper, name)


#: each warm-up segment maps its first BUILD_M metres, then tracks TRACK_M metres against that map
BUILD_M = 2.0
TRACK_M = 20.0


#: the warm-up repeats, each pass on the scans turned by the estimate so far, until a pass moves
#: it by less than CONVERGED_DEG or PASSES have run
PASSES = 4
CONVERGED_DEG = 0.03


def estimate_lidar_yaw(cfg: cfgmod.RunConfig, plugins: Plugins, source: str, seq: Sequence,
                       progress: Callable[[int, int], None] | None = None,
                       ) -> tuple[Sequence, MountEstimate]:
    """Estimate the lidar's mounting yaw over the first ``cfg.scan.mount_yaw_warmup`` metres of
    ``seq``; return ``seq`` with the lidar's extrinsic turned by it, and the estimate.
    ``progress(done, total)`` is told the metres tracked so far of at most ``PASSES`` passes.

    One pass (:func:`_crab_pass`) sees only part of the angle: the tracked path follows the
    odometry in part (the matcher's prior holds each particle near its predicted pose, and the
    fixed map thins out ahead of where it was built), so it travels less sideways than the
    scans would put it. So the passes repeat, each on the scans turned by the estimate so far:
    what is left of the angle shrinks with every pass."""
    distance = cfg.scan.mount_yaw_warmup
    yaw = 0.0
    passes: list[float] = []
    along = 0.0
    scans = 0
    total = int(PASSES * distance)
    report = (lambda done: progress(min(int(done), total), total)) if progress else None
    for i in range(PASSES):
        offset = i * distance
        across, along, scans = _crab_pass(
            cfg, plugins, source, with_lidar_yaw(seq, yaw),
            None if report is None else (lambda metres, o=offset: report(o + metres)))
        if along < 0.5 * distance:
            if report is not None:
                report(total)
            return seq, MountEstimate(0.0, False, along, scans,
                                      reason=f"the warm-up tracked {along:.1f} m along the "
                                             f"heading, less than half of "
                                             f"scan.mount_yaw_warmup ({distance:g} m)")
        # the scans place the vehicle travelling at `crab` to its heading: the lidar is turned
        # by -crab more than the extrinsic says
        step = -math.atan2(across, along)
        yaw += step
        passes.append(math.degrees(yaw))
        if abs(math.degrees(step)) < CONVERGED_DEG:
            break
    if report is not None:
        report(total)
    return with_lidar_yaw(seq, yaw), MountEstimate(math.degrees(yaw), True, along, scans,
                                                   passes=passes)


def _crab_pass(cfg: cfgmod.RunConfig, plugins: Plugins, source: str, seq: Sequence,
               progress: Callable[[float], None] | None = None) -> tuple[float, float, int]:
    """One warm-up pass over ``seq``: the distances tracked across and along the heading
    (:func:`crab_sums`) and the scans used.

    The pass drives the filter with components of its own. A map that kept growing would bend
    towards the filter's belief as it grew (each new part placed where the filter thought the
    vehicle was), and take part of the angle with it; so the warm-up is cut into segments, each
    mapping only its first ``BUILD_M`` metres and then tracking ``TRACK_M`` metres against that
    fixed map. Against a fixed map turned by ``-d`` the path is the true one turned by ``-d``, and
    its crab angle is ``-d`` whatever the heading was at the segment's start (that heading only
    turns the segment's map with it)."""
    distance = cfg.scan.mount_yaw_warmup
    comps = Components(**build_components(cfg, plugins, source))
    if comps.mapper.per_particle:
        raise ConfigError(
            f"{source}: scan.mount_yaw_warmup needs a mapper with one map; mapper "
            f"{comps.mapper.name!r} keeps one per particle")
    rng = np.random.default_rng(cfg.seed)

    def segment_mapper() -> _Keyframe:
        return _Keyframe(plugins.registry.build("mapper", cfg.mapper, rng, key="mapper.params",
                                                source=source))

    comps.mapper = segment_mapper()
    filt = Filter(cfg, comps, seq)
    across_sum = along_sum = 0.0
    seg_driven = 0.0
    k_track = -1  # the first scan of the segment's tracking phase
    while filt.k < filt.n and along_sum < distance:
        filt.step()
        k = filt.k
        if k >= 2:
            step = filt.traj[k - 1, :2] - filt.traj[k - 2, :2]
            seg_driven += math.hypot(step[0], step[1])
        if comps.mapper.open and seg_driven >= BUILD_M:
            comps.mapper.open = False
            k_track = k - 1
        if not comps.mapper.open and (seg_driven >= BUILD_M + TRACK_M or k == filt.n):
            across, along = crab_sums(filt.traj[k_track:k])
            across_sum += across
            along_sum += along
            comps.mapper = segment_mapper()  # the next segment maps anew from where it starts
            seg_driven = 0.0
            if progress is not None:
                progress(along_sum)
    return across_sum, along_sum, filt.k
