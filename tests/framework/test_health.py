"""The filter's own health record (pfslam.health): per-segment N_eff, match quality, cloud
spread, the degenerate-direction flag and where a run lost track."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pfslam import health
from pfslam.components import ROLE, Component, Params as _Params
from pfslam.health import HealthLog
from pfslam.manager import load_plugins
from pfslam.runner import run

from .helpers import BOX_CONFIG, box_plugin, dataset_plugin, interrupt_at, load_config_text


def _cloud(n: int, along: float, across: float, heading: float, rng) -> np.ndarray:
    a = rng.normal(0.0, along, n)
    c = rng.normal(0.0, across, n)
    poses = np.zeros((n, 3))
    poses[:, 0] = 5.0 + a * np.cos(heading) - c * np.sin(heading)
    poses[:, 1] = -2.0 + a * np.sin(heading) + c * np.cos(heading)
    poses[:, 2] = heading
    return poses


def test_spread_is_measured_along_and_across_the_heading():
    rng = np.random.default_rng(0)
    log = HealthLog(1)
    poses = _cloud(4000, 0.20, 0.02, 0.7, rng)
    w = np.full(4000, 1.0 / 4000)
    log.record(0, 0.5, 0.9, poses, w, np.array([5.0, -2.0, 0.7]))
    neff, q, along, across, ratio, angle = log.rows[0]
    assert np.isnan(ratio) and np.isnan(angle)  # no match information given
    assert (neff, q) == (0.5, 0.9)
    assert along == pytest.approx(0.20, rel=0.05) and across == pytest.approx(0.02, rel=0.05)


def test_segments_flag_degenerate_stretches_and_the_first_lost_one():
    rng = np.random.default_rng(1)
    n, seg = 500, 100
    log = HealthLog(n)
    w = np.full(50, 1.0 / 50)
    for k in range(n):
        degenerate = 200 <= k < 300
        poses = _cloud(50, 0.1 if degenerate else 0.01, 0.01, 0.0, rng)
        quality = 0.3 if k >= 400 else 0.9  # the scans stop fitting the map at scan 400
        log.record(k, 0.6, quality if k % 7 else None, poses, w, np.array([5.0, -2.0, 0.0]))
    dist = np.arange(n) * 0.5
    s = log.summary(n, dist, segment=seg)
    flags = [(x["degenerate"], x["bad"]) for x in s["segments"]]
    assert flags == [(False, False), (False, False), (True, False), (False, False), (False, True)]
    assert s["lost"] and s["lost_at"] == {"scan": 400, "start_m": 200.0, "match_quality": 0.3}
    assert s["segments_degenerate"] == 1 and s["segments_bad"] == 1
    assert s["match_quality_median"] == pytest.approx(0.9)
    # a checkpoint keeps the rows so far; a resumed run's summary is the same
    back = HealthLog(n)
    back.restore(log.state(n))
    assert back.summary(n, dist, segment=seg) == s
    # a run that was never scored (dead reckoning) is not called lost
    empty = HealthLog(10)
    for k in range(10):
        empty.record(k, 1.0, None, np.zeros((1, 3)), np.ones(1), np.zeros(3))
    e = empty.summary(10)
    assert not e["lost"] and e["match_quality_median"] is None
    assert e["segments"][0]["match_quality"] is None


def test_the_hook_is_an_optional_observation_member_with_a_no_op_default():
    assert "last_match_quality" in ROLE["observation"].optional
    assert Component(None, rng=np.random.default_rng(0)).last_match_quality() is None


def test_a_run_reports_its_health_in_metrics(tmp_path):
    plugins = load_plugins(autoload=False, extra=[box_plugin()])
    cfg, src = load_config_text(tmp_path, BOX_CONFIG, (), name="box.yaml")
    res = run(cfg, source=src, plugins=plugins, out_dir=tmp_path / "run")
    h = json.loads((tmp_path / "run" / "metrics.json").read_text())["health"]
    assert h == res.metrics["health"]
    assert len(h["segments"]) == 2 and h["segments"][0]["scans"] == [0, health.SEGMENT_SCANS]
    # the correlation model scores the box's scans: most endpoints on the walls it mapped
    assert 0.5 < h["match_quality_median"] <= 1.0
    assert not h["lost"]
    seg = h["segments"][1]
    assert 0.0 < seg["neff_min"] <= seg["neff_mean"] <= 1.0
    assert seg["start_m"] > 0.0


def test_the_summary_line_says_where_the_run_lost_track():
    log = HealthLog(300)
    w = np.full(20, 1.0 / 20)
    rng = np.random.default_rng(2)
    for k in range(300):
        log.record(k, 0.5, 0.1 if k >= 200 else 0.9, _cloud(20, 0.01, 0.01, 0.0, rng), w,
                   np.array([5.0, -2.0, 0.0]))
    s = log.summary(300, np.arange(300) * 0.25)
    line = health.health_line(s)
    assert line.startswith("LOST TRACK at scan 200 (50 m): match quality 0.10")
    assert "1 of 3 segments bad" in line
    ok = HealthLog(50)
    for k in range(50):
        ok.record(k, 0.5, 0.9, _cloud(20, 0.01, 0.01, 0.0, rng), w, np.array([5.0, -2.0, 0.0]))
    assert health.health_line(ok.summary(50)) == "ok (1 segment, match quality 0.90)"


# --------------------------------------------------------------------------- the match's information

CORRIDOR_BOXES = [(-20.0, -4.0, 400.0, -3.0), (-20.0, 3.0, 400.0, 4.0)]


def corridor_sequence(n_scans: int = 200, speed: float = 2.0, rate_hz: float = 10.0):
    """A vehicle driving straight east along a corridor 6 m wide whose ends the lidar (180 deg
    forward, 40 m) never sees: the scans pin the cross-track position and the heading only."""
    from pfslam.testing import raycast_boxes
    from pfslam.types import (Calibration, EncoderModel, EncoderStream, Extrinsic, FogStream,
                              LidarModel, LidarStream, Sequence, Trajectory)

    enc = EncoderModel(resolution=4096, d_left=0.62, d_right=0.62, wheel_base=1.5)
    lidar = LidarModel.from_fov(-90.0, 1.0, 181, max_range=40.0)
    calib = Calibration(vehicle_from_lidar=Extrinsic(np.eye(3), np.array([0.3, 0.0, 1.0])),
                        lidar=lidar, encoder=enc, vehicle_from_fog=Extrinsic.identity())
    sub = 10
    m = n_scans * sub + 1
    ts = np.arange(m) / (rate_hz * sub)
    poses = np.stack([speed * ts, np.zeros(m), np.zeros(m)], -1)
    mpt_l, mpt_r = enc.metres_per_tick()
    ticks = np.stack([np.floor(speed * ts / mpt_l), np.floor(speed * ts / mpt_r)], -1).astype(np.int64)
    t_ns = (1_000_000_000 + np.round(ts * 1e9)).astype(np.int64)
    fog = FogStream(t=t_ns[1:], delta=np.zeros((m - 1, 3)))
    idx = np.arange(0, m, sub)[:n_scans]
    rng = np.random.default_rng(0)
    ranges = np.zeros((n_scans, lidar.n_beams), dtype=np.float32)
    for i, j in enumerate(idx):
        o = poses[j, :2] + np.array([0.3, 0.0])
        r = raycast_boxes(o, np.stack([np.cos(lidar.angles), np.sin(lidar.angles)], -1),
                          CORRIDOR_BOXES, lidar.max_range)
        ranges[i] = np.where(r > 0, r + rng.normal(0.0, 0.02, r.shape), 0.0)
    return Sequence(name="corridor", calibration=calib, lidar=LidarStream(t=t_ns[idx], ranges=ranges),
                    encoder=EncoderStream(t=t_ns, ticks=ticks), fog=fog,
                    reference=Trajectory(t=t_ns.copy(), poses=poses.copy()))


class CorridorDataset(Component):
    name = "corridor"
    summary = "a straight corridor whose ends are out of range (tests)"

    class Params(_Params):
        scans: int = 200

    def load(self):
        return corridor_sequence(self.params.scans)


def corridor_plugin():
    return dataset_plugin("corridor_plugin", CorridorDataset)


def _info(k: int, ratio: float, heading_offset: float):
    """Match information whose weak direction is ``heading_offset`` off a heading of 0."""
    return ratio, math.cos(heading_offset), math.sin(heading_offset)


def test_segments_are_flagged_degenerate_from_the_match_information():
    rng = np.random.default_rng(3)
    n = 400
    log = HealthLog(n)
    w = np.full(40, 1.0 / 40)
    for k in range(n):
        corridor = 100 <= k < 300
        # the cloud's shape says otherwise on purpose: round in the corridor, long in the room
        cloud = _cloud(40, 0.01 if corridor else 0.2, 0.01, 0.0, rng)
        info = _info(k, 0.02, 0.03) if corridor else _info(k, 0.6, 1.2)
        log.record(k, 0.5, 0.9, cloud, w, np.array([5.0, -2.0, 0.0]), info if k % 5 else None)
    assert log.rows[101, 4] == pytest.approx(0.02) and log.rows[101, 5] == pytest.approx(math.degrees(0.03))
    assert np.isnan(log.rows[100, 4])  # not matched: no information
    dist = np.arange(n) * 0.5
    s = log.summary(n, dist)
    seg = s["segments"]
    assert [x["degenerate"] for x in seg] == [False, True, True, False]
    assert {x["degenerate_from"] for x in seg} == {"match"}
    assert seg[1]["info_ratio"] == pytest.approx(0.02)
    assert seg[1]["weak_angle_deg"] == pytest.approx(math.degrees(0.03), abs=0.05)
    assert seg[0]["weak_angle_deg"] is None  # no scan of the room has a weak direction
    assert seg[0]["spread_along_m"] > 0.1  # the cloud's shape is still reported
    assert seg[0]["residual"] == pytest.approx(0.1)
    assert s["degenerate_stretches"] == [{"scans": [100, 300], "start_m": 50.0, "end_m": 150.0}]
    assert health.health_line(s) == ("ok (4 segments, match quality 0.90); degenerate 50-150 m "
                                     "(2 of 4 segments)")
    # without distances the stretch is named by scans
    assert "degenerate scans 100-300" in health.health_line(log.summary(n))
    # a checkpoint keeps the new columns; one written before them leaves them NaN
    back = HealthLog(n)
    back.restore(log.state(n))
    assert back.summary(n, dist) == s
    old = HealthLog(n)
    old.restore(log.state(n)[:, :4])
    assert np.isnan(old.rows[:, 4:]).all() and old.summary(n, dist)["segments"][0]["degenerate_from"] == "cloud"


def test_the_threshold_is_the_cloud_tests_shape_in_information():
    # information is inverse variance: a standard deviation 3 times larger is 1/9 the information
    assert health.DEGENERATE_INFO_RATIO == pytest.approx(1.0 / health.DEGENERATE_RATIO ** 2)


def test_a_corridor_run_is_degenerate_along_the_track_and_the_box_is_not(tmp_path):
    plugins = load_plugins(autoload=False, extra=[box_plugin(), corridor_plugin()])
    text = BOX_CONFIG.replace("dataset: {name: box, params: {scans: 120, range_sigma: 0.02}}",
                              "dataset: {name: corridor, params: {scans: 200}}")
    cfg, src = load_config_text(tmp_path, text, (), name="corridor.yaml")
    h = run(cfg, source=src, plugins=plugins, write=False).metrics["health"]
    assert not h["lost"] and h["segments_degenerate"] == 2
    for seg in h["segments"]:
        assert seg["degenerate_from"] == "match" and seg["info_ratio"] < health.DEGENERATE_INFO_RATIO
        assert seg["weak_angle_deg"] < 5.0  # the weak direction is the corridor's
    (st,) = h["degenerate_stretches"]
    # metres along the filter's own path, which the whole-cell search holds back along the walls
    # (the frontier's endpoints favour the mapped part): a few metres of the 40 driven
    assert st["scans"] == [0, 200] and st["start_m"] == 0.0
    assert st["end_m"] == h["segments"][-1]["end_m"] > 0.0
    assert "; degenerate 0-" in health.health_line(h)
    cfg, src = load_config_text(tmp_path, BOX_CONFIG, (), name="box.yaml")
    h = run(cfg, source=src, plugins=plugins, write=False).metrics["health"]
    assert h["segments_degenerate"] == 0 and h["degenerate_stretches"] == []
    for seg in h["segments"]:
        assert seg["degenerate_from"] == "match" and seg["info_ratio"] > health.DEGENERATE_INFO_RATIO


def test_a_resumed_run_keeps_the_information_columns(tmp_path, monkeypatch):
    from pfslam.checkpoint import load_checkpoint
    from pfslam.errors import RunInterrupted

    plugins = load_plugins(autoload=False, extra=[box_plugin()])
    cfg, src = load_config_text(tmp_path, BOX_CONFIG, ["checkpoint.every=10"], name="box.yaml")
    full = run(cfg, source=src, plugins=plugins, write=False)
    interrupt_at(monkeypatch, 55)
    d = tmp_path / "r"
    with pytest.raises(RunInterrupted):
        run(cfg, source=src, plugins=plugins, out_dir=d)
    rows = np.asarray(load_checkpoint(d)["state"]["health"])
    assert rows.shape[1] == len(health.FIELDS)
    assert np.isfinite(rows[1:, 4]).all()  # every scan after the first was matched
    monkeypatch.undo()  # the loop steps again
    res = run(cfg, source=src, plugins=plugins, resume=d)
    assert res.metrics["health"] == full.metrics["health"]
    assert res.metrics["health"]["segments"][0]["info_ratio"] is not None
