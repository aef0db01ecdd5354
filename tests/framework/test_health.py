"""The filter's own health record (pfslam.health): per-segment N_eff, match quality, cloud
spread, the degenerate-direction flag and where a run lost track."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam import health
from pfslam.components import ROLE, Component
from pfslam.health import HealthLog
from pfslam.manager import load_plugins
from pfslam.runner import run

from .helpers import BOX_CONFIG, box_plugin, load_config_text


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
