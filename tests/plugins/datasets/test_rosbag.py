"""The ``rosbag`` dataset: bags written with rosbags' writers (ROS 1, ROS 2 sqlite3 and mcap)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from pfslam.errors import DataError  # noqa: E402
from pfslam.plugins.datasets.rosbag import pfslam_detect_dataset  # noqa: E402
from pfslam.plugins.datasets.rosbag.dataset import decimal_degrees  # noqa: E402
from tests.plugins.datasets.rosbag_helpers import (  # noqa: E402
    PERIOD, T0, BagWriter, robot_bag)

KINDS = [("robot.bag", "ros1"), ("robot_db3", "sqlite3"), ("robot_mcap", "mcap")]


def load(plugins, path, **params):
    ds = plugins.registry.build("dataset", {"name": "rosbag", "params": {"path": str(path), **params}})
    return ds.load(), ds


@pytest.fixture(params=KINDS, ids=[k for _, k in KINDS])
def bag(request, tmp_path):
    name, storage = request.param
    return robot_bag(tmp_path / name, storage)


def test_detects_every_kind_and_nothing_else(bag, tmp_path):
    spec = pfslam_detect_dataset(path=bag)
    assert spec == {"name": "rosbag", "params": {"path": str(bag)}, "config": "rosbag"}
    if bag.is_dir():  # a storage file inside a ROS 2 bag names the bag
        inner = next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
        assert pfslam_detect_dataset(path=inner)["params"]["path"] == str(bag)
    (tmp_path / "x.bag").write_text("not a bag")
    (tmp_path / "d").mkdir()
    assert pfslam_detect_dataset(path=tmp_path / "x.bag") is None
    assert pfslam_detect_dataset(path=tmp_path / "d") is None


def test_streams_frames_and_ranges(plugins, bag):
    seq, ds = load(plugins, bag, reference_topic="/ground_truth")
    assert ds.topics_used == {"scan": "/scan", "odometry": "/odom", "imu": "/imu",
                              "reference": "/ground_truth"}
    lid = seq.lidar
    assert lid.ranges.shape == (20, 181) and lid.ranges.dtype == np.float32
    np.testing.assert_array_equal(lid.t, T0 + np.arange(20) * PERIOD + 1000)
    # NaN, inf, below range_min, above range_max: no return (0.0); the rest as stored
    assert np.all(lid.ranges[:, :4] == 0.0)
    assert np.all((lid.ranges[:, 4:] >= 1.0) & (lid.ranges[:, 4:] <= 10.0))
    model = seq.calibration.lidar
    assert model.no_return == 0.0 and model.min_range == pytest.approx(0.1) and model.max_range == 30.0
    # angles: exactly the driver's -90 deg + i * 1 deg, not their float32 roundings
    np.testing.assert_array_equal(model.angles, np.deg2rad(-90.0 + np.arange(181)))
    # the laser's static TF: 0.2 m ahead, 0.3 m up, rolled pi (upside down)
    e = seq.calibration.vehicle_from_lidar
    np.testing.assert_allclose(e.T, [0.2, 0.0, 0.3])
    np.testing.assert_allclose(e.R, np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    # odometry at header stamps; the gyro as increments w * dt in the IMU's frame
    np.testing.assert_allclose(seq.odometry.poses[-1], [0.05 * 41, 0.0, 0.005 * 41], atol=1e-12)
    np.testing.assert_allclose(seq.fog.delta[:, 2], 0.1 * 0.02)
    np.testing.assert_allclose(seq.calibration.vehicle_from_fog.T, [0.0, 0.0, 0.1])
    assert seq.reference_kind == "reference" and len(seq.reference) == 20
    np.testing.assert_allclose(seq.reference.poses[5], [0.5, 0.0, 0.05], atol=1e-12)


def test_decimal_degrees_keeps_float32_meaning():
    for deg in (-90.0, 0.25, 0.5, -135.0, 0.36, -119.999):
        assert decimal_degrees(float(np.float32(math.radians(deg)))) == deg
    x = float(np.float32(0.0061359233))  # not a short number of degrees: its own value
    assert np.float32(math.radians(decimal_degrees(x))) == np.float32(x)


def test_several_scan_topics_named_and_printed(plugins, tmp_path, capsys):
    path = robot_bag(tmp_path / "two", "sqlite3", second_scan=True)
    seq, ds = load(plugins, path)
    err = capsys.readouterr().err
    assert ds.topics_used["scan"] == "/rear/scan"  # first by name
    assert "scan: using /rear/scan of 2 sensor_msgs/LaserScan topics (also: /scan; set scan_topic" in err
    assert len(err.strip().splitlines()) == 2  # the choice, and rear_laser's missing TF
    seq, ds = load(plugins, path, scan_topic="/scan", imu_topic="", odom_topic="/odom")
    assert ds.topics_used["scan"] == "/scan" and seq.fog is None
    np.testing.assert_allclose(seq.calibration.vehicle_from_lidar.T, [0.2, 0.0, 0.3])


def test_no_mounting_is_identity_with_one_warning(plugins, tmp_path, capsys):
    path = robot_bag(tmp_path / "nomount.bag", mount=False, imu=False)
    seq, _ = load(plugins, path)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no static TF from 'base_link' to the laser frame 'laser'" in err[0]
    np.testing.assert_array_equal(seq.calibration.vehicle_from_lidar.matrix(), np.eye(4))


def test_mounting_from_unchanging_tf_edges(plugins, tmp_path):
    """A ROS 1 driver's fixed mounting on /tf (not /tf_static) counts; moving edges do not."""
    path = tmp_path / "tf.bag"
    w = BagWriter(path)
    for k in range(5):
        t = T0 + k * PERIOD
        w.tf("/tf", t, "/base_link", "/laser", (0.1, 0.0, 0.2), (0.0, 0.0, math.sin(0.25), math.cos(0.25)))
        w.tf("/tf", t, "odom", "base_link", (0.1 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        w.scan("/scan", t, np.full(181, 2.0))
    w.close()
    seq, _ = load(plugins, path, base_frame="base_link")
    e = seq.calibration.vehicle_from_lidar
    np.testing.assert_allclose(e.T, [0.1, 0.0, 0.2])
    assert math.atan2(e.R[1, 0], e.R[0, 0]) == pytest.approx(0.5)
    assert seq.odometry is None


# --------------------------------------------------------------------------- bad bags


def test_missing_topic_lists_the_topics(plugins, bag):
    with pytest.raises(DataError) as e:
        load(plugins, bag, scan_topic="/front/scan")
    msg = str(e.value)
    assert len(msg.splitlines()) == 1
    assert "scan_topic: no topic '/front/scan'" in msg
    assert "/scan (sensor_msgs/LaserScan, 20 msgs)" in msg and "/odom (nav_msgs/Odometry, 42 msgs)" in msg


def test_no_scan_topic_at_all(plugins, tmp_path):
    path = tmp_path / "noscan"
    w = BagWriter(path)
    w.odom("/odom", T0, 0.0, 0.0, 0.0)
    w.close()
    with pytest.raises(DataError, match=r"no sensor_msgs/LaserScan topic \(set scan_topic\); "
                                        r"topics: /odom \(nav_msgs/Odometry, 1 msgs\)"):
        load(plugins, path)


def test_wrong_message_type(plugins, bag):
    with pytest.raises(DataError, match="odom_topic: topic '/imu' has type sensor_msgs/Imu, "
                                        "expected nav_msgs/Odometry"):
        load(plugins, bag, odom_topic="/imu")
    with pytest.raises(DataError, match="reference_topic: topic '/scan' has type"):
        load(plugins, bag, reference_topic="/scan")


@pytest.mark.parametrize("name", ["ooo.bag", "ooo"])
def test_out_of_order_stamps(plugins, tmp_path, name):
    path = tmp_path / name
    w = BagWriter(path)
    for k, t in enumerate([0, 1, 3, 2, 4]):  # header stamps out of order (bag times in order)
        stamp = T0 + t * PERIOD
        w.write("/scan", "sensor_msgs/msg/LaserScan", T0 + k * PERIOD, w.T["sensor_msgs/msg/LaserScan"](
            header=w.header(stamp, "laser"), angle_min=-1.0, angle_max=1.0, angle_increment=0.5,
            time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=10.0,
            ranges=np.full(5, 2.0, np.float32), intensities=np.zeros(0, np.float32)))
    w.close()
    with pytest.raises(DataError, match=r"topic '/scan': out-of-order header stamps: message 3 goes "
                                        r"back from \d+ ns to \d+ ns"):
        load(plugins, path)


def test_empty_scan_topic(plugins, tmp_path):
    path = tmp_path / "empty"
    w = BagWriter(path)
    w.conns["/scan"] = w.w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=w.ts)
    w.odom("/odom", T0, 0.0, 0.0, 0.0)
    w.close()
    with pytest.raises(DataError, match=r"topic '/scan' \(sensor_msgs/LaserScan\) has no messages"):
        load(plugins, path)


@pytest.mark.parametrize("name,storage", KINDS, ids=[k for _, k in KINDS])
def test_truncated_bag(plugins, tmp_path, name, storage):
    path = robot_bag(tmp_path / name, storage, n=200)
    f = path if path.is_file() else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError) as e:
        load(plugins, path)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(path) in msg
    assert "truncated or corrupt" in msg


def test_not_a_bag(plugins, tmp_path):
    (tmp_path / "x.bag").write_text("hello")
    with pytest.raises(DataError, match="not a ROS bag"):
        load(plugins, tmp_path / "x.bag")
    with pytest.raises(DataError, match="no such file"):
        load(plugins, tmp_path / "missing.bag")


# --------------------------------------------------------------------------- the motion model


def test_odometry_model_takes_gyro_yaw(plugins, bag):
    seq, _ = load(plugins, bag)
    params = {"alpha1": 0.0, "alpha2": 0.0, "alpha3": 0.0, "alpha4": 0.0}
    times = seq.lidar.t
    out = {}
    for yaw in ("odometry", "gyro", "auto"):
        m = plugins.registry.build("motion", {"name": "odometry", "params": {**params, "yaw": yaw}})
        m.bind(seq, times)
        p = np.zeros((1, 3))
        for k in range(len(times)):
            m.predict(p, k)
        out[yaw] = (p[0].copy(), m.yaw_source)
    dt = (times[-1] - times[0]) / 1e9
    # the odometry turns 0.1 rad/s, the gyro 0.1 rad/s too, in the IMU frame (identity mounting)
    assert out["gyro"][1] == "gyro" and out["auto"][1] == "gyro" and out["odometry"][1] == "odometry"
    assert out["gyro"][0][2] == pytest.approx(0.1 * dt, abs=1e-9)
    assert out["odometry"][0][2] == pytest.approx(0.1 * dt, abs=1e-9)
    np.testing.assert_allclose(out["gyro"][0][:2], out["odometry"][0][:2], atol=1e-9)
    seq.fog = None
    m = plugins.registry.build("motion", {"name": "odometry", "params": {"yaw": "gyro"}})
    with pytest.raises(DataError, match="yaw: gyro needs a gyro stream"):
        m.bind(seq, times)


def test_gyro_yaw_follows_the_gyro_not_the_odometry(plugins, tmp_path):
    """Odometry that does not turn, a gyro that does: the particle turns with the gyro."""
    path = tmp_path / "g.bag"
    w = BagWriter(path)
    for i in range(21):
        w.odom("/odom", T0 + i * PERIOD, 0.1 * i, 0.0, 0.0)
    for i in range(101):
        w.imu("/imu", T0 + i * PERIOD // 5, 0.2, frame="base_link")
    for k in range(20):
        w.scan("/scan", T0 + k * PERIOD, np.full(181, 2.0), frame="base_link")
    w.close()
    seq, _ = load(plugins, path)
    m = plugins.registry.build("motion", {"name": "odometry", "params": {
        "alpha1": 0.0, "alpha2": 0.0, "alpha3": 0.0, "alpha4": 0.0, "yaw": "gyro"}})
    m.bind(seq, seq.lidar.t)
    p = np.zeros((1, 3))
    for k in range(20):
        m.predict(p, k)
    assert p[0, 2] == pytest.approx(0.2 * 1.9, abs=1e-9)


def test_fast_decoders_agree_with_rosbags(bag):
    from pfslam.plugins.datasets.rosbag import bag as B

    with B.Bag(bag) as b:
        scans = list(b.raw("/scan"))[:3]
        for (_, data), (_, msg) in zip(scans, b.messages("/scan")):
            f = B.decode_scan(data, b.reader.is2)
            assert f.stamp == B.stamp_ns(msg.header) and f.frame_id == msg.header.frame_id
            assert (f.angle_min, f.angle_increment) == (float(msg.angle_min), float(msg.angle_increment))
            assert (f.range_min, f.range_max) == (float(msg.range_min), float(msg.range_max))
            np.testing.assert_array_equal(f.ranges, msg.ranges)
        for (_, data), (_, msg) in zip(list(b.raw("/odom"))[:3], b.messages("/odom")):
            stamp, child, v = B.decode_odometry(data, b.reader.is2)
            p = msg.pose.pose
            assert stamp == B.stamp_ns(msg.header) and child == msg.child_frame_id
            np.testing.assert_array_equal(v, [p.position.x, p.position.y, p.position.z, p.orientation.x,
                                              p.orientation.y, p.orientation.z, p.orientation.w])
