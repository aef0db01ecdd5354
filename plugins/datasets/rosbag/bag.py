"""Opening ROS bags and reading their messages into arrays (the ``rosbags`` library, no ROS install).

A ROS 1 bag is one ``.bag`` file; a ROS 2 bag is a directory holding ``metadata.yaml`` and its
storage files (sqlite3 ``.db3`` or ``.mcap``). ``rosbags.highlevel.AnyReader`` reads all three
and deserializes with the message definitions stored in the bag, so the field names are those of
the ROS version that wrote it (``K`` in ROS 1's CameraInfo, ``k`` in ROS 2's): :func:`field`
reads either.

Every failure is a ``DataError`` naming the bag and, where there is one, the topic and the
message index: a missing or unreadable bag, a truncated one, a topic of the wrong type, stamps
that do not increase.
"""

from __future__ import annotations

import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from pfslam.errors import DataError

ROS1_MAGIC = b"#ROSBAG V2.0\n"

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
TF = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
REFERENCE_TYPES = (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED)


def ros_type(msgtype: str) -> str:
    """``sensor_msgs/msg/LaserScan`` -> ``sensor_msgs/LaserScan`` (how users write types)."""
    return msgtype.replace("/msg/", "/")


def is_ros1_bag(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False


def is_ros2_bag(path: Path) -> bool:
    meta = path / "metadata.yaml"
    try:
        return meta.is_file() and "rosbag2_bagfile_information" in meta.read_text(errors="replace")[:4096]
    except OSError:
        return False


def bag_root(path: Path) -> Path | None:
    """The bag that ``path`` names: a ROS 1 ``.bag`` file, a ROS 2 bag directory, or a storage
    file inside one (``.db3`` / ``.mcap``); ``None`` if it is none of these."""
    path = Path(path)
    if path.is_file():
        if is_ros1_bag(path):
            return path
        if path.suffix in (".db3", ".mcap") and is_ros2_bag(path.parent):
            return path.parent
        return None
    if path.is_dir() and is_ros2_bag(path):
        return path
    return None


# --------------------------------------------------------------------------- reading


@dataclass
class Topic:
    name: str
    msgtype: str
    count: int


class Bag:
    """An open bag: its topics and typed message iteration with one-line errors."""

    def __init__(self, path: Path | str):
        from rosbags.highlevel import AnyReader

        self.path = Path(path).expanduser()
        if not self.path.exists():
            raise DataError(self.path, "no such file or directory")
        root = bag_root(self.path)
        if root is None:
            what = "directory" if self.path.is_dir() else "file"
            raise DataError(self.path, f"not a ROS bag: expected a ROS 1 .bag file (starting with "
                            f"'#ROSBAG V2.0') or a ROS 2 bag directory with metadata.yaml; this "
                            f"{what} is neither")
        self.path = root
        try:
            self.reader = AnyReader([root])
            self.reader.open()
        except Exception as e:  # rosbags raises its own errors, sqlite3 / yaml / struct errors too
            raise DataError(root, f"cannot open the bag (truncated or corrupt?): {_reason(e)}") from None
        self.topics: dict[str, Topic] = {}
        for name, info in self.reader.topics.items():
            self.topics[name] = Topic(name, info.msgtype or "?", int(info.msgcount or 0))

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:  # closing a reader of a corrupt file must not hide the first error
            pass

    def __enter__(self) -> "Bag":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ topics

    def listing(self) -> str:
        """``/scan (sensor_msgs/LaserScan, 120 msgs), ...`` for error messages."""
        if not self.topics:
            return "the bag has no topics"
        return "topics: " + ", ".join(f"{t.name} ({ros_type(t.msgtype)}, {t.count} msgs)"
                                      for t in sorted(self.topics.values(), key=lambda t: t.name))

    def of_type(self, *msgtypes: str) -> list[Topic]:
        return sorted((t for t in self.topics.values() if t.msgtype in msgtypes), key=lambda t: t.name)

    def require(self, name: str, msgtypes: tuple[str, ...], key: str) -> Topic:
        """The topic ``name`` (named by param ``key``), checked to have one of ``msgtypes``."""
        t = self.topics.get(name)
        if t is None:
            raise DataError(self.path, f"{key}: no topic {name!r} in the bag; {self.listing()}")
        if t.msgtype not in msgtypes:
            want = " or ".join(ros_type(m) for m in msgtypes)
            raise DataError(self.path, f"{key}: topic {name!r} has type {ros_type(t.msgtype)}, "
                            f"expected {want}")
        return t

    def _read(self, topic: str) -> Iterator[tuple[Any, int, memoryview | bytes]]:
        """``(connection, bag time ns, serialized message)`` of ``topic``; a message that cannot
        be read is one DataError naming the topic and the message's index."""
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            return
        it = self.reader.messages(connections=conns)
        i = 0
        while True:
            try:
                con, t, data = next(it)
            except StopIteration:
                return
            except Exception as e:
                raise self._unreadable(topic, i, e) from None
            yield con, t, data
            i += 1

    def _unreadable(self, topic: str, i: int, e: BaseException) -> DataError:
        return DataError(self.path, f"topic {topic!r}: cannot read message {i} (truncated or "
                         f"corrupt bag?): {_reason(e)}")

    def raw(self, topic: str) -> Iterator[tuple[int, memoryview | bytes]]:
        """``(bag time ns, serialized message)`` of ``topic`` (see the fast decoders below)."""
        for _, t, data in self._read(topic):
            yield t, data

    def decode(self, topic: str, i: int, data: bytes | memoryview, fast: Any) -> Any:
        """``fast(data, ros2)``, or rosbags' deserializer when the fast path cannot read it."""
        try:
            return fast(data, self.reader.is2)
        except (ValueError, IndexError, TypeError, UnicodeError):
            msgtype = self.topics[topic].msgtype
            try:
                return self.reader.deserialize(data, msgtype)
            except Exception as e:
                raise self._unreadable(topic, i, e) from None

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """``(bag time ns, message)`` of ``topic`` in bag-time order."""
        for i, (con, t, data) in enumerate(self._read(topic)):
            try:
                msg = self.reader.deserialize(data, con.msgtype)
            except Exception as e:
                raise self._unreadable(topic, i, e) from None
            yield t, msg


def _reason(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    first = text[0] if text else ""
    kind = "sqlite3" if isinstance(e, sqlite3.Error) else type(e).__name__
    return f"{kind}: {first}" if first else kind


# --------------------------------------------------------------------------- message fields


def field(msg: Any, name: str) -> Any:
    """A field by its ROS 2 name, or its ROS 1 spelling (``k`` / ``K``)."""
    v = getattr(msg, name, None)
    if v is None:
        v = getattr(msg, name.upper())
    return v


def stamp_ns(header: Any) -> int:
    st = header.stamp
    sec = getattr(st, "sec", None)
    if sec is None:  # ROS 1 typestores may name them secs / nsecs
        return int(st.secs) * 1_000_000_000 + int(st.nsecs)
    return int(sec) * 1_000_000_000 + int(st.nanosec)


def frame(name: str) -> str:
    """A TF frame id without ROS 1's optional leading slash."""
    return name.lstrip("/")


def yaw_of(q: Any) -> float:
    """The yaw of a quaternion (rotation about z of its ZYX Euler angles)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quat_matrix(q: Any) -> np.ndarray:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation matrix (Shepperd's method: stable for every rotation)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)


def check_increasing(path: Path, topic: str, t: np.ndarray) -> None:
    """Header stamps of ``topic`` must strictly increase; else one line naming the message."""
    if t.shape[0] < 2:
        return
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0)) + 1
        how = "repeats" if d[i - 1] == 0 else "goes back from"
        raise DataError(path, f"topic {topic!r}: out-of-order header stamps: message {i} "
                        f"{how} {int(t[i - 1])} ns to {int(t[i])} ns (stamps must increase)")


# --------------------------------------------------------------------------- fast decoders
#
# LaserScan and Odometry are the bulk of a bag (10^5 scans, twice as many odometry messages): the
# two fixed layouts are read straight from the serialized bytes (ROS 1: packed little-endian;
# ROS 2: CDR, fields aligned to their size from the end of the 4-byte encapsulation header),
# which is several times faster than building message objects. Only the fields pfslam uses are
# read; anything unexpected falls back to rosbags' deserializer.


class _Cursor:
    __slots__ = ("buf", "pos", "base", "end", "cdr")

    def __init__(self, raw: bytes | memoryview, ros2: bool):
        self.buf = memoryview(raw)
        self.cdr = ros2
        if ros2:
            if self.buf[1] != 1:  # big-endian CDR: leave it to rosbags
                raise ValueError("big-endian CDR")
            self.base = self.pos = 4
        else:
            self.base = self.pos = 0

    def align(self, n: int) -> None:
        if self.cdr:
            self.pos += (-(self.pos - self.base)) % n

    def u32(self) -> int:
        self.align(4)
        v = int.from_bytes(self.buf[self.pos:self.pos + 4], "little")
        self.pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        s = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return (s[:-1] if self.cdr else s).decode("utf-8", "replace")

    def floats(self, n: int, dtype: str) -> np.ndarray:
        size = np.dtype(dtype).itemsize
        self.align(size)
        a = np.frombuffer(self.buf, dtype=dtype, count=n, offset=self.pos)
        self.pos += n * size
        return a

    def header(self) -> tuple[int, str]:
        if not self.cdr:
            self.u32()  # seq
        sec, nsec = self.u32(), self.u32()
        if self.cdr and sec >= 2**31:
            sec -= 2**32  # int32 in ROS 2
        return sec * 1_000_000_000 + nsec, self.string()


@dataclass
class ScanFields:
    stamp: int
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray


def decode_scan(raw: bytes | memoryview, ros2: bool) -> ScanFields:
    c = _Cursor(raw, ros2)
    stamp, fid = c.header()
    f = c.floats(7, "<f4")  # angle_min angle_max angle_increment time_increment scan_time rmin rmax
    n = c.u32()
    ranges = c.floats(n, "<f4")
    return ScanFields(stamp, fid, float(f[0]), float(f[2]), float(f[5]), float(f[6]), ranges)


def decode_odometry(raw: bytes | memoryview, ros2: bool) -> tuple[int, str, np.ndarray]:
    """``(stamp, child_frame_id, [x, y, z, qx, qy, qz, qw])`` of a nav_msgs/Odometry."""
    c = _Cursor(raw, ros2)
    stamp, _ = c.header()
    child = c.string()
    return stamp, child, c.floats(7, "<f8")
