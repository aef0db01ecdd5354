"""``odometry``: the rotation-translation-rotation odometry motion model.

Probabilistic Robotics (Thrun, Burgard, Fox), Table 5.6 ``sample_motion_model_odometry``. The
odometry increment between two filter steps, ``(x, y, yaw)`` -> ``(x', y', yaw')`` in the
odometry frame, is decomposed as::

    rot1  = atan2(y' - y, x' - x) - yaw
    trans = hypot(x' - x, y' - y)
    rot2  = yaw' - yaw - rot1

and each particle applies a noisy copy, with variances
``alpha1*rot1^2 + alpha2*trans^2`` (rotations) and ``alpha3*trans^2 + alpha4*(rot1^2 + rot2^2)``
(translation). Two cases the textbook formula gets wrong:

* near-zero translation (turning on the spot, or jitter of a standing robot): ``atan2`` of the
  jitter is an arbitrary angle whose square would inflate the rotation noise; below
  ``min_translation`` the step is a pure rotation (``rot1 = 0``);
* driving backwards: ``rot1`` would be about +-pi (turn round, drive, turn back) with a large
  noise; instead the translation is negative and ``rot1`` the small angle of the reversed
  direction.

The odometry pose at filter step ``k`` is interpolated in time from the odometry stream, or,
when the lidar stream carries ``odometry_index`` (logs whose clocks cannot be trusted; the
association is by line order), it is ``odometry.poses[odometry_index[k]]``.

Gyro yaw (``yaw: gyro``). A robot's gyro usually measures yaw far better than its wheels do (a
skidding or slipping wheel turns the odometry's heading, the gyro does not). With ``yaw: gyro``
each step's yaw change comes from the data set's gyro stream (``Sequence.fog``: yaw increments
per sample, rotated into the vehicle frame by ``vehicle_from_fog``, e.g. a ROS bag's
``sensor_msgs/Imu`` angular velocity times its sample interval); the odometry still gives the
direction of travel ``rot1`` and the distance ``trans``, and ``rot2`` becomes the gyro's yaw
change minus ``rot1``. ``yaw: auto`` uses the gyro when the data set has one.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from pfslam.components import Component, Params
from pfslam.errors import DataError
from pfslam.se2 import relative_poses, wrap_angle
from pfslam.plugins.motion.diffdrive import fog_yaw_increments, source_of, usable_samples
from pfslam.types import Sequence, Trajectory


def odometry_increments(poses: np.ndarray, min_translation: float = 0.0,
                        reverse: bool = True) -> np.ndarray:
    """``(M, 3)`` ``(rot1, trans, rot2)`` between consecutive ``(M, 3)`` odometry poses; row 0 is 0."""
    poses = np.asarray(poses, dtype=np.float64)
    out = np.zeros((poses.shape[0], 3))
    if poses.shape[0] < 2:
        return out
    d = np.diff(poses, axis=0)
    dyaw = wrap_angle(d[:, 2])
    trans = np.hypot(d[:, 0], d[:, 1])
    rot1 = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - poses[:-1, 2])
    if reverse:
        back = np.abs(rot1) > 0.5 * np.pi
        rot1 = np.where(back, wrap_angle(rot1 + np.pi), rot1)
        trans = np.where(back, -trans, trans)
    tiny = np.abs(trans) <= min_translation
    rot1 = np.where(tiny, 0.0, rot1)
    rot2 = wrap_angle(dyaw - rot1)
    out[1:, 0], out[1:, 1], out[1:, 2] = rot1, trans, rot2
    return out


class OdometryMotion(Component):
    """Rotation-translation-rotation odometry model (Probabilistic Robotics, Table 5.6)."""

    name: ClassVar[str] = "odometry"
    summary: ClassVar[str] = "odometry poses, rotation-translation-rotation noise (Thrun Table 5.6)"

    class Params(Params):
        alpha1: float = Field(
            0.04, ge=0.0,
            description="rotation noise from rotation: variance alpha1*rot^2 (rad^2/rad^2)")
        alpha2: float = Field(
            0.01, ge=0.0,
            description="rotation noise from translation: variance alpha2*trans^2 (rad^2/m^2)")
        alpha3: float = Field(
            0.01, ge=0.0,
            description="translation noise from translation: variance alpha3*trans^2 (m^2/m^2)")
        alpha4: float = Field(
            0.04, ge=0.0,
            description="translation noise from rotation: variance alpha4*(rot1^2+rot2^2) (m^2/rad^2)")
        min_translation: float = Field(
            0.001, ge=0.0,
            description="steps translating at most this far (m) are pure rotations (rot1 = 0)")
        reverse: bool = Field(
            True,
            description="a step whose translation points backwards is driven in reverse "
                        "(negative translation) instead of turn-drive-turn")
        drift_adapt_distance: float = Field(
            0.0, ge=0.0,
            description="learn each particle's odometry yaw drift (rad per metre driven) from the "
                        "scan matcher's yaw corrections: a correction of c rad moves the drift by "
                        "-c/drift_adapt_distance, so a drift error decays over about this many "
                        "metres (0: off; every particle starts at 0)")
        scale_adapt_distance: float = Field(
            0.0, ge=0.0,
            description="learn each particle's odometry distance scale from the matcher's "
                        "corrections along its heading: a correction of c metres moves the scale "
                        "by c/scale_adapt_distance (0: off; every particle starts at 1)")

        yaw: Literal["odometry", "gyro", "auto"] = Field(
            "odometry",
            description="where each step's yaw change comes from: the odometry poses, the data "
                        "set's gyro stream (FOG / IMU yaw increments; the odometry still gives the "
                        "direction and length of travel), or auto: the gyro when there is one")

    def __init__(self, params: "OdometryMotion.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self.controls = np.zeros((0, 3))  # (M, 3) rot1, trans, rot2 of each step; row 0 is zero
        self.association = ""  # "time" or "index" after bind
        self.yaw_source = ""  # "odometry" or "gyro" after bind
        self._work = np.zeros((3, 0))
        self.drift = np.zeros(0)  # (N,) per-particle yaw drift, rad per metre (with *_adapt_*)
        self.scale = np.zeros(0)  # (N,) per-particle distance scale
        self._driven = 0.0  # odometry metres driven since the last correction

    @property
    def _calibrates(self) -> bool:
        return bool(self.params.drift_adapt_distance or self.params.scale_adapt_distance)

    def resampled(self, indices: np.ndarray) -> None:
        """Follow the particles through resampling: particle ``i`` is now old ``indices[i]``."""
        if self.drift.shape[0]:
            self.drift = self.drift[indices].copy()
            self.scale = self.scale[indices].copy()

    def corrected(self, before: np.ndarray, after: np.ndarray) -> None:
        """The observation model moved the ``(N, 3)`` poses ``before`` to ``after``: with
        ``drift_adapt_distance`` / ``scale_adapt_distance`` each particle's calibration takes a
        share of its own correction (an integral term beside the matcher's proportional one). A
        drift error of ``e`` rad/m leaves the predicted yaw ``e * D`` off after ``D`` metres, the
        matcher turns it back by about that, and the drift moves by ``e * D / drift_adapt_distance``."""
        p = self.params
        driven, self._driven = self._driven, 0.0
        if self.drift.shape[0] != before.shape[0] or driven == 0.0:
            return
        move = relative_poses(before, after)  # along, across the heading; yaw
        if p.drift_adapt_distance > 0.0:
            self.drift -= move[:, 2] / p.drift_adapt_distance
        if p.scale_adapt_distance > 0.0:
            self.scale += np.sign(driven) * move[:, 0] / p.scale_adapt_distance

    def state_dict(self) -> dict[str, Any]:
        return {"drift": self.drift.copy(), "scale": self.scale.copy(), "driven": self._driven}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.drift = np.array(state.get("drift", np.zeros(0)), dtype=np.float64)
        self.scale = np.array(state.get("scale", np.zeros(0)), dtype=np.float64)
        self._driven = float(state.get("driven", 0.0))

    def bind(self, sequence: Sequence, times: np.ndarray) -> None:
        times = np.asarray(times, dtype=np.int64)
        odo = sequence.odometry
        if odo is None:
            raise DataError(source_of(sequence, "odometry"),
                            f"motion {self.name!r} needs an odometry stream (t_ns, x, y, yaw); this "
                            "data set has none -- for encoder/FOG data use motion 'diffdrive-fog'")
        poses = np.asarray(odo.poses, dtype=np.float64)
        t_odo = np.asarray(odo.t, dtype=np.int64)
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] != t_odo.shape[0]:
            raise DataError(source_of(sequence, "odometry"),
                            f"poses must be (N, 3) for N={t_odo.shape[0]} time stamps, got {poses.shape}")
        if poses.shape[0] == 0:
            raise DataError(source_of(sequence, "odometry"), "the stream has no samples")
        if not np.all(np.isfinite(poses)):
            bad = int(np.argmax(~np.all(np.isfinite(poses), axis=1)))
            raise DataError(source_of(sequence, "odometry"), f"non-finite pose at sample {bad}")
        index = sequence.lidar.odometry_index
        if index is not None:
            at = self._by_index(sequence, np.asarray(index), times.shape[0], poses)
            self.association = "index"
        else:
            keep = usable_samples(t_odo, sequence, "odometry")
            at = Trajectory(t=t_odo[keep], poses=poses[keep]).interpolate(times)
            self.association = "time"
        self.controls = odometry_increments(at, self.params.min_translation, self.params.reverse)
        self.yaw_source = "odometry"
        if self.params.yaw == "gyro" or (self.params.yaw == "auto" and sequence.fog is not None):
            if sequence.fog is None:
                raise DataError(source_of(sequence, "fog"),
                                f"motion {self.name!r} with yaw: gyro needs a gyro stream (yaw "
                                "increments); this data set has none -- use yaw: odometry or auto")
            dyaw = fog_yaw_increments(sequence, times)
            self.controls[1:, 2] = wrap_angle(dyaw[1:] - self.controls[1:, 0])
            self.yaw_source = "gyro"

    @staticmethod
    def _by_index(sequence: Sequence, index: np.ndarray, m: int, poses: np.ndarray) -> np.ndarray:
        """Odometry poses at the first ``m`` scans by line-order association."""
        if index.shape[0] < m:
            raise DataError(source_of(sequence, "lidar"),
                            f"odometry_index has {index.shape[0]} entries for {m} scans")
        idx = index[:m].astype(np.int64)
        if np.any(idx >= poses.shape[0]) or np.any(idx < -1):
            bad = int(np.argmax((idx >= poses.shape[0]) | (idx < -1)))
            raise DataError(source_of(sequence, "lidar"),
                            f"odometry_index[{bad}] = {int(idx[bad])} is outside the "
                            f"{poses.shape[0]} odometry samples")
        # -1: no odometry yet before this scan -> hold the previous (initially the first) pose.
        valid = idx >= 0
        last = np.maximum.accumulate(np.where(valid, np.arange(m), -1))
        filled = np.where(last >= 0, idx[np.maximum(last, 0)], 0)
        return poses[filled]

    def predict(self, poses: np.ndarray, k: int) -> None:
        if k <= 0:
            return
        if k >= self.controls.shape[0]:
            raise IndexError(f"motion {self.name!r}: step {k} beyond the "
                             f"{self.controls.shape[0]} bound times")
        rot1, trans, rot2 = self.controls[k]
        p = self.params
        sd_r1 = np.sqrt(p.alpha1 * rot1 ** 2 + p.alpha2 * trans ** 2)
        sd_t = np.sqrt(p.alpha3 * trans ** 2 + p.alpha4 * (rot1 ** 2 + rot2 ** 2))
        sd_r2 = np.sqrt(p.alpha1 * rot2 ** 2 + p.alpha2 * trans ** 2)
        n = poses.shape[0]
        if self._work.shape[1] != n:
            self._work = np.empty((3, n))
        r1, tr, r2 = self._work
        for out, mean, sd in ((r1, rot1, sd_r1), (tr, trans, sd_t), (r2, rot2, sd_r2)):
            if sd > 0.0:
                self.rng.standard_normal(out=out)
                out *= sd
                out += mean
            else:
                out.fill(mean)
        if self._calibrates:
            if self.drift.shape[0] != n:
                self.drift = np.zeros(n)
                self.scale = np.ones(n)
            self._driven += trans
            half = 0.5 * abs(trans) * self.drift  # the drift over the step, half before the drive
            r1 -= half
            r2 -= half
            tr += trans * (self.scale - 1.0)
        heading = poses[:, 2] + r1
        poses[:, 0] += tr * np.cos(heading)
        poses[:, 1] += tr * np.sin(heading)
        poses[:, 2] = wrap_angle(heading + r2)
