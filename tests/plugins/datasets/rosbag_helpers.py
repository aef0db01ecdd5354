"""Bags written with rosbags' own writers for the rosbag plugin's tests (and tools/bench_rosbag.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

N_BEAMS = 181
ANGLE_MIN = -math.pi / 2
ANGLE_INC = math.pi / 180


class BagWriter:
    """A ROS 1 (``.bag``) or ROS 2 (sqlite3 / mcap directory) writer with message builders."""

    def __init__(self, path: Path, storage: str = "sqlite3"):
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        self.ros1 = Path(path).suffix == ".bag"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self.w = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                            else StoragePlugin.SQLITE3)
        self.w.open()
        self.conns = {}

    def close(self):
        self.w.close()

    def write(self, topic: str, msgtype: str, t: int, msg) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        raw = self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)
        self.w.write(self.conns[topic], t, raw)

    def header(self, t: int, frame_id: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def quat(self, x=0.0, y=0.0, z=0.0, w=1.0):
        return self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def vec(self, x=0.0, y=0.0, z=0.0):
        return self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def pose(self, x, y, yaw):
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=self.quat(z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    def scan(self, topic, t, ranges, frame="laser", range_min=0.1, range_max=30.0):
        msg = self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(t, frame), angle_min=ANGLE_MIN, angle_max=ANGLE_MIN + ANGLE_INC * (len(ranges) - 1),
            angle_increment=ANGLE_INC, time_increment=0.0, scan_time=0.1, range_min=range_min,
            range_max=range_max, ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32))
        self.write(topic, "sensor_msgs/msg/LaserScan", t, msg)

    def odom(self, topic, t, x, y, yaw, child="base_link"):
        cov = np.zeros(36)
        msg = self.T["nav_msgs/msg/Odometry"](
            header=self.header(t, "odom"), child_frame_id=child,
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(x, y, yaw), covariance=cov),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.T["geometry_msgs/msg/Twist"](linear=self.vec(), angular=self.vec()), covariance=cov))
        self.write(topic, "nav_msgs/msg/Odometry", t, msg)

    def imu(self, topic, t, wz, frame="imu"):
        z9 = np.zeros(9)
        msg = self.T["sensor_msgs/msg/Imu"](
            header=self.header(t, frame), orientation=self.quat(), orientation_covariance=z9,
            angular_velocity=self.vec(z=wz), angular_velocity_covariance=z9,
            linear_acceleration=self.vec(), linear_acceleration_covariance=z9)
        self.write(topic, "sensor_msgs/msg/Imu", t, msg)

    def tf(self, topic, t, parent, child, xyz, quat_xyzw):
        tr = self.T["geometry_msgs/msg/Transform"](translation=self.vec(*xyz), rotation=self.quat(*quat_xyzw))
        ts = self.T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child,
                                                          transform=tr)
        self.write(topic, "tf2_msgs/msg/TFMessage", t, self.T["tf2_msgs/msg/TFMessage"](transforms=[ts]))

    def pose_stamped(self, topic, t, x, y, yaw):
        msg = self.T["geometry_msgs/msg/PoseStamped"](header=self.header(t, "map"), pose=self.pose(x, y, yaw))
        self.write(topic, "geometry_msgs/msg/PoseStamped", t, msg)


T0 = 1_700_000_000 * 10**9
PERIOD = 100_000_000  # 10 Hz


def robot_bag(path: Path, storage: str = "sqlite3", n: int = 20, *, mount=True, second_scan=False,
              imu=True) -> Path:
    """A robot driving along x at 1 m/s turning at 0.1 rad/s: scans, odometry (20 Hz), a gyro
    (50 Hz), the laser mounted 0.2 m ahead and 0.3 m up, upside down (rolled pi), a reference."""
    w = BagWriter(path, storage)
    if mount:  # rolled pi about x: quaternion (1, 0, 0, 0)
        w.tf("/tf_static", T0, "base_link", "laser", (0.2, 0.0, 0.3), (1.0, 0.0, 0.0, 0.0))
    if imu:
        w.tf("/tf_static", T0, "base_link", "imu", (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))
    rng = np.random.default_rng(0)
    for i in range(2 * n + 2):
        t = T0 + i * PERIOD // 2
        w.odom("/odom", t, 0.05 * i, 0.0, 0.005 * i)
        w.tf("/tf", t, "odom", "base_link", (0.05 * i, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    if imu:
        for i in range(5 * n + 5):
            w.imu("/imu", T0 + i * PERIOD // 5, 0.1)
    for k in range(n):
        t = T0 + k * PERIOD + 1000
        r = rng.uniform(1.0, 10.0, N_BEAMS).astype(np.float32)
        r[0], r[1], r[2], r[3] = np.nan, np.inf, 0.05, 40.0  # invalid, no return, < min, > max
        w.scan("/scan", t, r)
        if second_scan:
            w.scan("/rear/scan", t, r[::-1].copy(), frame="rear_laser")
        w.pose_stamped("/ground_truth", t, 0.1 * k, 0.0, 0.01 * k)
    w.close()
    return path
