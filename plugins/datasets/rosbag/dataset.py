"""Dataset ``rosbag``: a ROS 1 ``.bag`` file or a ROS 2 bag directory (sqlite3 or mcap).

Topics. Each stream is the topic its param names, or else the one topic of its type:

* ``scan_topic`` -- ``sensor_msgs/LaserScan`` (required);
* ``odom_topic`` -- ``nav_msgs/Odometry`` (the motion model's odometry poses);
* ``imu_topic`` -- ``sensor_msgs/Imu`` (its angular velocity becomes the gyro stream,
  ``Sequence.fog``, which ``odometry`` with ``yaw: gyro`` / ``auto`` turns with);
* ``/tf_static`` and ``/tf`` -- the sensors' mountings.

When several topics of a type are there, the first by name is taken and the choice is printed on
stderr (one line, listing the others). ``odom_topic: ""`` / ``imu_topic: ""`` turn a stream off.

Frames. The laser's extrinsic ``vehicle_from_lidar`` is the chain of transforms from
``base_frame`` (default: the odometry's ``child_frame_id``, else ``base_link``) to
``laser_frame`` (default: the scans' ``frame_id``), from ``/tf_static``, or from ``/tf`` edges
that never change (ROS 1 drivers publish fixed mountings on ``/tf``). With no such chain it is the
identity, with a one-line warning. The full 3D rotation is kept: a rolled or pitched 2D lidar
(KAIST's) is represented exactly.

Time. Every stream is stamped by its messages' header stamps (not the bag's receive time), which
must strictly increase. The odometry is interpolated at the scan stamps by the motion model.

Ranges. A beam outside ``[range_min, range_max]`` of its scan, NaN or +-inf is a no return
(``0.0`` in the lidar stream, ``LidarModel.no_return``). The beam angles are
``angle_min + i * angle_increment``; every scan must have the first scan's beam count and angles.

Reference. ``reference_topic`` (``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped`` or
``PoseWithCovarianceStamped``) becomes ``Sequence.reference``, scored like the simulator's ground
truth (``reference_kind`` says which it is).

Stereo. See :mod:`pfslam.plugins.datasets.rosbag.stereo`.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from pfslam.components import Component, Params as BaseParams
from pfslam.errors import DataError
from pfslam.plugins.datasets.rosbag import bag as B
from pfslam.types import (
    Calibration,
    Extrinsic,
    FogStream,
    LidarModel,
    LidarStream,
    OdometryStream,
    Sequence,
    Trajectory,
)

log = logging.getLogger(__name__)


def say(message: str) -> None:
    """One line on stderr (the topic choice, a missing mounting): the user must see it even when
    logging is not configured."""
    print(f"rosbag: {message}", file=sys.stderr)


class RosbagDataset(Component):
    """ROS 1 / ROS 2 bags: LaserScan, Odometry, Imu, TF, reference poses, stereo images."""

    name: ClassVar[str] = "rosbag"
    summary: ClassVar[str] = "ROS 1 .bag / ROS 2 bag directory (sqlite3, mcap): LaserScan, Odometry, Imu, TF, images"

    class Params(BaseParams):
        path: str = Field(description="a ROS 1 .bag file or a ROS 2 bag directory")
        scan_topic: str | None = Field(None, description="sensor_msgs/LaserScan topic; default: "
                                       "the one there is (the first by name if several)")
        odom_topic: str | None = Field(None, description="nav_msgs/Odometry topic; default: the "
                                       "one there is; '' for none")
        imu_topic: str | None = Field(None, description="sensor_msgs/Imu topic (gyro yaw); "
                                      "default: the one there is; '' for none")
        base_frame: str | None = Field(None, description="the vehicle frame; default: the "
                                       "odometry's child_frame_id, else base_link")
        laser_frame: str | None = Field(None, description="the laser's TF frame; default: the "
                                        "scans' header frame_id")
        reference_topic: str | None = Field(None, description="reference trajectory: "
                                            "nav_msgs/Odometry, geometry_msgs/PoseStamped or "
                                            "PoseWithCovarianceStamped (default: none)")
        reference_kind: Literal["ground-truth", "reference"] = Field(
            "reference", description="what the reference is: ground truth, or another system's "
            "estimate (both are scored the same way; the label goes into metrics.json)")
        stereo: bool = Field(True, description="read stereo image pairs (for `pfslam texture`)")
        left_image_topic: str | None = Field(None, description="left sensor_msgs/Image or "
                                             "CompressedImage topic; default: the image topic "
                                             "with 'left' in its name")
        right_image_topic: str | None = Field(None, description="right image topic; default: "
                                              "the image topic with 'right' in its name")
        stereo_sync_s: float = Field(0.005, ge=0.0, description="a left and a right image pair up "
                                     "when their stamps are at most this far apart (s)")
        cache_dir: str | None = Field(None, description="where stereo images are extracted to; "
                                      "default $PFSLAM_CACHE_DIR/rosbag or ~/.cache/pfslam/rosbag")

    def __init__(self, params: "RosbagDataset.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self.topics_used: dict[str, str] = {}  # stream -> topic, after load()

    def load(self) -> Sequence:
        with B.Bag(self.params.path) as bag:
            return read_sequence(bag, self.params, self.topics_used)


# --------------------------------------------------------------------------- topic choice


def choose(bag: B.Bag, stream: str, key: str, named: str | None, msgtypes: tuple[str, ...],
           required: bool) -> str | None:
    """The topic of ``stream``: the one ``key`` names, else the single topic of its types."""
    if named is not None:
        if named == "" and not required:
            return None
        return bag.require(named, msgtypes, key).name
    cands = bag.of_type(*msgtypes)
    if not cands:
        if required:
            want = " or ".join(B.ros_type(m) for m in msgtypes)
            raise DataError(bag.path, f"no {want} topic (set {key}); {bag.listing()}")
        return None
    if len(cands) > 1:
        others = ", ".join(t.name for t in cands[1:])
        say(f"{stream}: using {cands[0].name} of {len(cands)} {B.ros_type(cands[0].msgtype)} "
            f"topics (also: {others}; set {key} to choose)")
    return cands[0].name


# --------------------------------------------------------------------------- TF


class TfTree:
    """Fixed mountings: ``parent <- child`` transforms from /tf_static and unchanging /tf edges."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, Extrinsic]] = {}  # child -> (parent, parent_from_child)

    @staticmethod
    def _extrinsic(tf: Any) -> Extrinsic:
        tr = tf.transform.translation
        return Extrinsic(B.quat_matrix(tf.transform.rotation), np.array([tr.x, tr.y, tr.z], dtype=np.float64))

    def read(self, bag: B.Bag) -> None:
        for name in ("/tf_static", "tf_static"):
            if name in bag.topics and bag.topics[name].msgtype == B.TF:
                for _, msg in bag.messages(name):
                    for tf in msg.transforms:
                        child = B.frame(tf.child_frame_id)
                        self.parent.setdefault(child, (B.frame(tf.header.frame_id), self._extrinsic(tf)))
        for name in ("/tf", "tf"):
            if name not in bag.topics or bag.topics[name].msgtype != B.TF:
                continue
            seen: dict[str, tuple[str, Extrinsic] | None] = {}
            for _, msg in bag.messages(name):
                for tf in msg.transforms:
                    child = B.frame(tf.child_frame_id)
                    if child in self.parent or seen.get(child, 0) is None:
                        continue
                    e = (B.frame(tf.header.frame_id), self._extrinsic(tf))
                    old = seen.get(child)
                    if old is None:
                        seen[child] = e
                    elif old[0] != e[0] or not (np.allclose(old[1].R, e[1].R, atol=1e-9)
                                                and np.allclose(old[1].T, e[1].T, atol=1e-9)):
                        seen[child] = None  # a moving edge (odom -> base_link): not a mounting
            for child, e in seen.items():
                if e is not None:
                    self.parent.setdefault(child, e)

    def lookup(self, base: str, child: str) -> Extrinsic | None:
        """``base <- child`` through the tree, or None when ``child`` does not hang below ``base``."""
        if base == child:
            return Extrinsic.identity()
        R, T = np.eye(3), np.zeros(3)
        node, hops = child, 0
        while node != base:
            up = self.parent.get(node)
            if up is None or hops > 64:
                return None
            p, e = up
            R, T = e.R @ R, e.R @ T + e.T  # p <- node composed with node <- child
            node, hops = p, hops + 1
        return Extrinsic(R, T)


def mounting(tree: TfTree, base: str, child: str, what: str, path: Path) -> Extrinsic:
    e = tree.lookup(base, child)
    if e is None:
        say(f"{path.name}: no static TF from {base!r} to the {what} frame {child!r}; "
            f"taking the {what} at the vehicle origin, level (identity extrinsic)")
        return Extrinsic.identity()
    return e


# --------------------------------------------------------------------------- streams


def decimal_degrees(value: float) -> float:
    """The angle of a LaserScan's float32 field, in degrees: the shortest decimal number of degrees
    (at most 6 decimals) that rounds to the same float32, else the float32's own value.

    LaserScan holds ``angle_min`` and ``angle_increment`` in float32, 1e-7 rad off the angles most
    drivers derive from a number of degrees (-90, 0.25, ...): over 180 beams that is 1e-7 rad, a few
    micrometres at 30 m. Any number that rounds to the stored float32 is as faithful to the
    message as the float32 itself, and the shortest one is the value the driver started from.
    """
    f = np.float32(value)
    deg = float(np.rad2deg(np.float64(f)))
    for decimals in range(7):
        cand = round(deg, decimals)
        if np.float32(np.deg2rad(cand)) == f:
            return cand
    return deg


def read_scans(bag: B.Bag, topic: str) -> tuple[np.ndarray, np.ndarray, LidarModel, str]:
    t_list: list[int] = []
    rows: list[np.ndarray] = []
    first = None
    for i, (_, data) in enumerate(bag.raw(topic)):
        msg = bag.decode(topic, i, data, B.decode_scan)
        if not isinstance(msg, B.ScanFields):  # decoded by rosbags
            msg = B.ScanFields(B.stamp_ns(msg.header), msg.header.frame_id, float(msg.angle_min),
                               float(msg.angle_increment), float(msg.range_min),
                               float(msg.range_max), np.asarray(msg.ranges, dtype=np.float32))
        r = msg.ranges
        if first is None:
            first = msg
            n = r.shape[0]
            if n == 0:
                raise DataError(bag.path, f"topic {topic!r}: message 0 has no ranges")
            geometry = (msg.angle_min, msg.angle_increment)
            lo, hi = msg.range_min, msg.range_max
        elif r.shape[0] != n or (msg.angle_min, msg.angle_increment) != geometry:
            raise DataError(bag.path, f"topic {topic!r}: message {i} has {r.shape[0]} beams from "
                            f"{msg.angle_min:.6g} rad by {msg.angle_increment:.6g}, "
                            f"message 0 has {n} from {geometry[0]:.6g} by {geometry[1]:.6g}")
        t_list.append(msg.stamp)
        rows.append(r)
    if first is None:
        raise DataError(bag.path, f"topic {topic!r} ({B.ros_type(B.LASER_SCAN)}) has no messages")
    t = np.array(t_list, dtype=np.int64)
    B.check_increasing(bag.path, topic, t)
    ranges = np.stack(rows).astype(np.float32, copy=False)
    with np.errstate(invalid="ignore"):
        bad = ~((ranges >= np.float32(lo)) & (ranges <= np.float32(hi)))  # NaN, inf: False -> bad
    ranges[bad] = 0.0
    angles = np.deg2rad(decimal_degrees(geometry[0]) + decimal_degrees(geometry[1]) * np.arange(n))
    model = LidarModel(angles=angles, max_range=hi, min_range=lo, no_return=0.0)
    return t, ranges, model, B.frame(first.frame_id)


def read_odometry(bag: B.Bag, topic: str) -> tuple[OdometryStream, str]:
    t, rows, child = [], [], ""
    for i, (_, data) in enumerate(bag.raw(topic)):
        msg = bag.decode(topic, i, data, B.decode_odometry)
        if not isinstance(msg, tuple):  # decoded by rosbags
            p = msg.pose.pose
            msg = (B.stamp_ns(msg.header), msg.child_frame_id,
                   (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                    p.orientation.z, p.orientation.w))
        t.append(msg[0])
        rows.append(msg[2])
        child = child or B.frame(msg[1])
    if not t:
        raise DataError(bag.path, f"topic {topic!r} ({B.ros_type(B.ODOMETRY)}) has no messages")
    ta = np.array(t, dtype=np.int64)
    B.check_increasing(bag.path, topic, ta)
    a = np.array(rows, dtype=np.float64).reshape(-1, 7)
    qx, qy, qz, qw = a[:, 3], a[:, 4], a[:, 5], a[:, 6]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return OdometryStream(t=ta, poses=np.stack([a[:, 0], a[:, 1], yaw], axis=1)), child


def read_imu(bag: B.Bag, topic: str) -> tuple[FogStream, str]:
    """The gyro as increments: ``w_i * (t_i - t_{i-1})`` (the first sample: one period)."""
    t, w, fid = [], [], ""
    for _, msg in bag.messages(topic):
        a = msg.angular_velocity
        t.append(B.stamp_ns(msg.header))
        w.append((a.x, a.y, a.z))
        fid = fid or B.frame(msg.header.frame_id)
    if len(t) < 2:
        raise DataError(bag.path, f"topic {topic!r} ({B.ros_type(B.IMU)}) has {len(t)} messages; "
                        "a gyro stream needs two or more")
    ta = np.array(t, dtype=np.int64)
    B.check_increasing(bag.path, topic, ta)
    wa = np.array(w, dtype=np.float64)
    if not np.all(np.isfinite(wa)):
        bad = int(np.argmax(~np.all(np.isfinite(wa), axis=1)))
        raise DataError(bag.path, f"topic {topic!r}: message {bad} has a non-finite angular velocity")
    dt = np.empty(ta.shape[0], dtype=np.float64)
    dt[1:] = np.diff(ta) / 1e9
    dt[0] = dt[1]
    return FogStream(t=ta, delta=wa * dt[:, None]), fid


def read_reference(bag: B.Bag, topic: str) -> Trajectory:
    t, poses = [], []
    for _, msg in bag.messages(topic):
        p = msg.pose.pose if bag.topics[topic].msgtype != B.POSE_STAMPED else msg.pose
        t.append(B.stamp_ns(msg.header))
        poses.append((p.position.x, p.position.y, B.yaw_of(p.orientation)))
    if not t:
        raise DataError(bag.path, f"reference_topic: topic {topic!r} has no messages")
    ta = np.array(t, dtype=np.int64)
    B.check_increasing(bag.path, topic, ta)
    return Trajectory(t=ta, poses=np.array(poses, dtype=np.float64))


# --------------------------------------------------------------------------- the sequence


def read_sequence(bag: B.Bag, p: RosbagDataset.Params, used: dict[str, str]) -> Sequence:
    scan_topic = choose(bag, "scan", "scan_topic", p.scan_topic, (B.LASER_SCAN,), True)
    odom_topic = choose(bag, "odometry", "odom_topic", p.odom_topic, (B.ODOMETRY,), False)
    imu_topic = choose(bag, "imu", "imu_topic", p.imu_topic, (B.IMU,), False)
    ref_topic = None
    if p.reference_topic:
        ref_topic = bag.require(p.reference_topic, B.REFERENCE_TYPES, "reference_topic").name
    used.update({k: v for k, v in (("scan", scan_topic), ("odometry", odom_topic),
                                   ("imu", imu_topic), ("reference", ref_topic)) if v})

    t_scan, ranges, lidar, scan_frame = read_scans(bag, scan_topic)
    odometry, odom_child = read_odometry(bag, odom_topic) if odom_topic else (None, "")
    fog, imu_frame = read_imu(bag, imu_topic) if imu_topic else (None, "")
    reference = read_reference(bag, ref_topic) if ref_topic else None

    tree = TfTree()
    tree.read(bag)
    base = p.base_frame or odom_child or "base_link"
    laser = p.laser_frame or scan_frame or base
    vehicle_from_lidar = mounting(tree, base, laser, "laser", bag.path)
    vehicle_from_fog = None
    if fog is not None:
        vehicle_from_fog = tree.lookup(base, imu_frame or base)
        if vehicle_from_fog is None:
            say(f"{bag.path.name}: no static TF from {base!r} to the IMU frame {imu_frame!r}; "
                "taking the IMU axes as the vehicle's")
            vehicle_from_fog = Extrinsic.identity()

    stereo_stream, rig = None, None
    if p.stereo:
        from pfslam.plugins.datasets.rosbag.stereo import read_stereo

        got = read_stereo(bag, p, tree, base, used)
        if got is not None:
            stereo_stream, rig = got

    calibration = Calibration(vehicle_from_lidar=vehicle_from_lidar, lidar=lidar,
                              vehicle_from_fog=vehicle_from_fog, stereo=rig)
    n_no_return = int(np.count_nonzero(ranges == 0.0))
    log.info("%s: %d scans x %d beams from %s (%d no-return beams), odometry %s, imu %s, "
             "reference %s", bag.path, t_scan.shape[0], lidar.n_beams, scan_topic, n_no_return,
             odom_topic or "none", imu_topic or "none", ref_topic or "none")
    return Sequence(
        name=bag.path.name.split(".")[0] or bag.path.name,
        calibration=calibration,
        lidar=LidarStream(t=t_scan, ranges=ranges),
        odometry=odometry,
        fog=fog,
        stereo=stereo_stream,
        reference=reference,
        reference_kind=p.reference_kind,
        source=bag.path,
    )
