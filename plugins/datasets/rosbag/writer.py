"""Writing a ``Sequence`` as a ROS 1 ``.bag`` or a ROS 2 bag directory (sqlite3 or mcap).

Topics written (every message stamped, header and bag time alike, with the sample's time):

* ``/scan`` ``sensor_msgs/LaserScan`` in frame ``laser``: a no return (``LidarModel.no_return``)
  is ``+inf`` (REP 117), an invalid reading NaN; ``range_min`` / ``range_max`` from the lidar model;
* ``/odom`` ``nav_msgs/Odometry`` (``odom`` -> ``base_link``): the data set's odometry stream, or the
  dead-reckoning integration of its encoders (and FOG) by ``diffdrive-fog`` with zero noise;
* ``/imu`` ``sensor_msgs/Imu`` in frame ``imu``: the FOG's increments divided by their sample
  interval (angular velocity; no orientation: ``orientation_covariance[0] = -1``);
* ``/tf_static``: ``base_link`` -> ``laser`` (the full 3D ``vehicle_from_lidar``), -> ``imu``,
  -> ``camera_left`` (the left camera's optical frame);
* ``/ground_truth`` or ``/reference`` ``geometry_msgs/PoseStamped`` (``map``): the reference;
* ``/stereo/{left,right}/image_raw`` ``sensor_msgs/Image`` (Bayer or ``bgr8``) and
  ``/stereo/{left,right}/camera_info``.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np

from pfslam.errors import DataError, PfslamError
from pfslam.plugins.datasets.rosbag import bag as B
from pfslam.types import Extrinsic, Sequence

BASE, ODOM, LASER, IMU_FRAME, CAMERA, MAP = "base_link", "odom", "laser", "imu", "camera_left", "map"


class _Msgs:
    """Message constructors of one typestore (ROS 1 Noetic or ROS 2 Humble)."""

    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if B.TF not in self.ts.types:  # rosbags' Noetic store lacks tf2_msgs: its one-line definition
            from rosbags.typesys import get_types_from_msg

            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", B.TF))
        self.T = self.ts.types

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return self.ts.serialize_ros1(msg, msgtype)
        return self.ts.serialize_cdr(msg, msgtype)

    def header(self, t: int, frame_id: str) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=int(t // 1_000_000_000), nanosec=int(t % 1_000_000_000))
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def vec(self, x: float, y: float, z: float) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def quat_yaw(self, yaw: float) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))

    def pose(self, x: float, y: float, yaw: float) -> Any:
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=self.quat_yaw(yaw))

    def transform(self, t: int, parent: str, child: str, e: Extrinsic) -> Any:
        x, y, z, w = B.matrix_quat(e.R)
        tr = self.T["geometry_msgs/msg/Transform"](
            translation=self.vec(*e.T), rotation=self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))
        return self.T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent),
                                                          child_frame_id=child, transform=tr)


class BagOut:
    """One writer for both bag versions: ``add(topic, type)`` then ``write(topic, t, msg)``."""

    def __init__(self, path: Path, kind: Literal["ros1", "sqlite3", "mcap"]):
        self.m = _Msgs(kind == "ros1")
        if kind == "ros1":
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns: dict[str, tuple[Any, str]] = {}

    def add(self, topic: str, msgtype: str, *, latched: bool = False) -> None:
        kw: dict[str, Any] = {"typestore": self.m.ts}
        if self.m.ros1 and latched:
            kw["latching"] = 1
        self.conns[topic] = (self.w.add_connection(topic, msgtype, **kw), msgtype)

    def write(self, topic: str, t: int, msg: Any) -> None:
        conn, msgtype = self.conns[topic]
        self.w.write(conn, int(t), self.m.serialize(msg, msgtype))

    def close(self) -> None:
        self.w.close()


def bag_kind(dst: Path, storage: str) -> Literal["ros1", "sqlite3", "mcap"]:
    if dst.suffix == ".bag":
        return "ros1"
    if storage not in ("sqlite3", "mcap"):
        raise PfslamError(f"--storage {storage!r}: expected sqlite3 or mcap")
    return storage  # type: ignore[return-value]


def dead_reckoning(seq: Sequence, registry: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(t, poses)`` of the encoders (and FOG) integrated by ``diffdrive-fog`` without noise, at
    the encoder's time stamps: the odometry that such a robot's driver would publish."""
    t = np.unique(np.asarray(seq.encoder.t, dtype=np.int64))
    model = registry.build("motion", {"name": "diffdrive-fog",
                                      "params": {"sigma_v": 0.0, "sigma_w": 0.0}})
    model.bind(seq, t)
    pose = np.zeros((1, 3))
    if seq.reference is not None and len(seq.reference):
        pose[0] = seq.reference.interpolate(t[:1])[0]
    out = np.empty((t.shape[0], 3))
    for k in range(t.shape[0]):
        model.predict(pose, k)
        out[k] = pose[0]
    return t, out


def write_bag(seq: Sequence, dst: Path, *, storage: str = "sqlite3", registry: Any = None,
              max_scans: int | None = None, images: bool = True,
              progress: Callable[[str], None] | None = None) -> dict[str, int]:
    """Write ``seq`` to ``dst`` (``.bag``: ROS 1; else a ROS 2 directory); the message counts.

    The bag is written to a temporary sibling and renamed when complete, so ``dst`` is either
    absent or a whole bag.
    """
    from pfslam.images import read_stereo_image

    dst = Path(dst)
    if dst.exists():
        raise PfslamError(f"{dst}: exists already (the converter does not overwrite)")
    kind = bag_kind(dst, storage)
    work = dst.with_name(f".{dst.name}.partial")  # a private folder beside dst
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    tmp = work / dst.name  # the storage files keep dst's name inside the bag
    counts: dict[str, int] = {}
    out = BagOut(tmp, kind)
    m = out.m
    try:
        lid, cal = seq.lidar, seq.calibration
        n = lid.t.shape[0] if max_scans is None else min(max_scans, lid.t.shape[0])
        angles = np.asarray(cal.lidar.angles, dtype=np.float64)
        step = np.diff(angles)
        inc = float(np.mean(step)) if step.size else 0.0
        if step.size and np.max(np.abs(step - inc)) > 1e-6 * max(abs(inc), 1e-12):
            raise DataError(seq.source, "the lidar's beams are not evenly spaced: a LaserScan "
                            "cannot hold them")
        t_end = int(lid.t[n - 1]) if n else 0
        t0 = int(lid.t[0]) if n else 0

        statics = [(BASE, LASER, cal.vehicle_from_lidar)]
        if seq.fog is not None:
            statics.append((BASE, IMU_FRAME, cal.vehicle_from_fog or Extrinsic.identity()))
        rig = cal.stereo
        if images and rig is not None and seq.stereo is not None and len(seq.stereo.t):
            statics.append((BASE, CAMERA, rig.vehicle_from_left))
        else:
            rig = None
        out.add("/tf_static", B.TF, latched=True)
        tfs = [m.transform(t0, p, c, e) for p, c, e in statics]
        out.write("/tf_static", t0, m.T[B.TF](transforms=tfs))
        counts["/tf_static"] = 1

        out.add("/scan", B.LASER_SCAN)
        dt = float(np.median(np.diff(lid.t[:n]))) / 1e9 if n > 1 else 0.0
        LS = m.T[B.LASER_SCAN]
        no_ret = float(cal.lidar.no_return)
        for k in range(n):
            r = np.asarray(lid.ranges[k], dtype=np.float32).copy()
            r[r == no_ret] = np.inf
            msg = LS(header=m.header(int(lid.t[k]), LASER), angle_min=float(angles[0]),
                     angle_max=float(angles[-1]), angle_increment=inc, time_increment=0.0,
                     scan_time=dt, range_min=float(cal.lidar.min_range),
                     range_max=float(cal.lidar.max_range), ranges=r,
                     intensities=np.zeros(0, dtype=np.float32))
            out.write("/scan", int(lid.t[k]), msg)
        counts["/scan"] = n

        if seq.odometry is not None:
            t_odo, poses = np.asarray(seq.odometry.t, dtype=np.int64), np.asarray(seq.odometry.poses)
        elif seq.encoder is not None:
            if registry is None:
                raise PfslamError("converting encoder data needs the plugin registry (diffdrive-fog)")
            t_odo, poses = dead_reckoning(seq, registry)
        else:
            t_odo, poses = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        keep = t_odo <= t_end if max_scans is not None else np.ones(t_odo.shape[0], bool)
        if t_odo.shape[0]:
            out.add("/odom", B.ODOMETRY)
            OD = m.T[B.ODOMETRY]
            cov = np.zeros(36)
            twist = m.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=m.T["geometry_msgs/msg/Twist"](linear=m.vec(0, 0, 0), angular=m.vec(0, 0, 0)), covariance=cov)
            for i in np.flatnonzero(keep):
                pose = m.T["geometry_msgs/msg/PoseWithCovariance"](pose=m.pose(*poses[i]), covariance=cov)
                out.write("/odom", int(t_odo[i]), OD(header=m.header(int(t_odo[i]), ODOM),
                                                     child_frame_id=BASE, pose=pose, twist=twist))
            counts["/odom"] = int(np.count_nonzero(keep))

        if seq.fog is not None and np.asarray(seq.fog.t).shape[0] > 1:
            tf_ = np.asarray(seq.fog.t, dtype=np.int64)
            delta = np.asarray(seq.fog.delta, dtype=np.float64)
            d = np.diff(tf_).astype(np.float64) / 1e9
            dts = np.concatenate([[d[0]], d])
            if np.any(dts <= 0):
                raise DataError(seq.source, "FOG time stamps must increase to write angular velocities")
            w = delta / dts[:, None]
            out.add("/imu", B.IMU)
            IM = m.T[B.IMU]
            ocov = np.zeros(9)
            ocov[0] = -1.0
            q0 = m.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
            sel = np.flatnonzero(tf_ <= t_end) if max_scans is not None else np.arange(tf_.shape[0])
            for i in sel:
                out.write("/imu", int(tf_[i]), IM(
                    header=m.header(int(tf_[i]), IMU_FRAME), orientation=q0, orientation_covariance=ocov,
                    angular_velocity=m.vec(*w[i]), angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=m.vec(0, 0, 0), linear_acceleration_covariance=np.zeros(9)))
            counts["/imu"] = int(sel.shape[0])

        if seq.reference is not None and len(seq.reference):
            topic = "/ground_truth" if seq.reference_kind == "ground-truth" else "/reference"
            out.add(topic, B.POSE_STAMPED)
            PS = m.T[B.POSE_STAMPED]
            ref = seq.reference
            sel = np.flatnonzero(ref.t <= t_end) if max_scans is not None else np.arange(len(ref))
            for i in sel:
                out.write(topic, int(ref.t[i]), PS(header=m.header(int(ref.t[i]), MAP), pose=m.pose(*ref.poses[i])))
            counts[topic] = int(sel.shape[0])

        if rig is not None:
            st = seq.stereo
            for side, cam in (("left", rig.left), ("right", rig.right)):
                out.add(f"/stereo/{side}/image_raw", B.IMAGE)
                out.add(f"/stereo/{side}/camera_info", B.CAMERA_INFO)
            sel = [i for i in range(len(st.t)) if max_scans is None or int(st.t[i]) <= t_end]
            for i in sel:
                t = int(st.t[i])
                for side, cam, path in (("left", rig.left, st.left[i]), ("right", rig.right, st.right[i])):
                    img = read_stereo_image(path, rig, side)
                    out.write(f"/stereo/{side}/image_raw", t, _image_msg(m, t, img, rig.bayer))
                    out.write(f"/stereo/{side}/camera_info", t, _info_msg(m, t, cam))
            counts["/stereo/left/image_raw"] = counts["/stereo/right/image_raw"] = len(sel)
        out.close()
    except BaseException:
        try:
            out.w.close()
        except Exception:
            pass
        shutil.rmtree(work, ignore_errors=True)
        raise
    tmp.rename(dst)
    work.rmdir()
    return counts


def _image_msg(m: _Msgs, t: int, img: np.ndarray, bayer: str | None) -> Any:
    from pfslam.plugins.datasets.rosbag.stereo import CV_TO_ROS_BAYER

    img = np.ascontiguousarray(img)
    h, w = img.shape[:2]
    ch = 1 if img.ndim == 2 else img.shape[2]
    enc = CV_TO_ROS_BAYER[bayer] if (bayer and ch == 1) else ("bgr8" if ch == 3 else "mono8")
    return m.T[B.IMAGE](header=m.header(t, CAMERA), height=h, width=w, encoding=enc,
                        is_bigendian=0, step=w * ch, data=img.reshape(-1))


def _info_msg(m: _Msgs, t: int, cam: Any) -> Any:
    CI = m.T[B.CAMERA_INFO]
    roi = m.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    vals = {"d": np.asarray(cam.D, dtype=np.float64).reshape(-1),
            "k": np.asarray(cam.K, dtype=np.float64).reshape(9),
            "r": np.asarray(cam.R, dtype=np.float64).reshape(9),
            "p": np.asarray(cam.P, dtype=np.float64).reshape(12)}
    if m.ros1:
        vals = {k.upper(): v for k, v in vals.items()}
    return CI(header=m.header(t, CAMERA), height=int(cam.height), width=int(cam.width),
              distortion_model=cam.distortion_model, binning_x=0, binning_y=0, roi=roi, **vals)
