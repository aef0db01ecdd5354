"""The simulated encoders, FOG and lidar against the simulator's own ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pfslam.geometry import ScanProjector
from pfslam.plugins.datasets.sim.dataset import load_sim
from pfslam.plugins.datasets.sim.generate import GenParams, generate
from pfslam.plugins.datasets.sim.sensors import PROFILES, NoiseTerms, resolve_noise
from pfslam.types import Sequence


def _make(root: Path, **kw) -> Sequence:
    generate(root, GenParams(stereo_rate_hz=0.0, **kw), progress=False)
    return load_sim(root)


def dead_reckon(seq: Sequence) -> np.ndarray:
    """Poses at the encoder stamps from the encoders (speed) and the FOG (yaw), as the method
    prescribes: v per wheel = dticks / 4096 * pi * d / dt, averaged; yaw = summed FOG increments."""
    enc, fog, em = seq.encoder, seq.fog, seq.calibration.encoder
    t = enc.t
    dticks = np.diff(enc.ticks, axis=0).astype(np.float64)
    dt = np.diff(t).astype(np.float64) / 1e9
    v = 0.5 * (dticks[:, 0] / em.resolution * np.pi * em.d_left
               + dticks[:, 1] / em.resolution * np.pi * em.d_right) / dt
    yaw_fog = np.cumsum(fog.delta[:, 2])  # yaw at each FOG stamp, relative to before the first
    yaw = np.interp(t.astype(np.float64), fog.t.astype(np.float64), yaw_fog)
    yaw = yaw - yaw[0] + seq.reference.poses[0, 2]
    mid = 0.5 * (yaw[1:] + yaw[:-1])
    out = np.empty((len(t), 3))
    out[0] = seq.reference.poses[0]
    out[1:, 0] = out[0, 0] + np.cumsum(v * dt * np.cos(mid))
    out[1:, 1] = out[0, 1] + np.cumsum(v * dt * np.sin(mid))
    out[:, 2] = yaw
    return out


def _errors(seq: Sequence, dr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ref = seq.reference.poses
    pos = np.hypot(dr[:, 0] - ref[:, 0], dr[:, 1] - ref[:, 1])
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(ref[:, 0]), np.diff(ref[:, 1])))])
    return pos, dist


def test_noise_free_dead_reckoning_recovers_the_truth(tmp_path):
    seq = _make(tmp_path / "none", preset="tiny", noise="none")
    assert seq.reference.path_length() > 40
    assert abs(seq.reference.poses[-1, 2] - seq.reference.poses[0, 2]) > 1.5  # it turned
    dr = dead_reckon(seq)
    pos, _ = _errors(seq, dr)
    # only the encoder quantization (pi * d / 4096 = 0.48 mm per tick) and the integration remain
    assert pos.max() < 0.002
    yaw_err = np.abs(np.angle(np.exp(1j * (dr[:, 2] - seq.reference.poses[:, 2]))))
    assert yaw_err.max() < 1e-5
    # the counts are the exact wheel travel, floored
    em = seq.calibration.encoder
    travel = np.diff(seq.encoder.ticks, axis=0).sum(axis=0) * np.pi * np.array([em.d_left, em.d_right]) / 4096
    assert 0.5 * travel.sum() == pytest.approx(seq.reference.path_length(), abs=0.01)
    # a noise-free FOG reports exactly zero roll and pitch increments
    assert not np.any(seq.fog.delta[:, :2])


def test_drift_grows_with_distance_kaist_small_degraded_large(tmp_path):
    common = dict(preset="city-loop", duration_s=70.0)
    kaist = _make(tmp_path / "kaist", noise="kaist", **common)
    degr = _make(tmp_path / "degraded", noise="degraded", **common)
    ek, dist = _errors(kaist, dead_reckon(kaist))
    ed, dist_d = _errors(degr, dead_reckon(degr))
    assert np.array_equal(dist, dist_d)  # same seed: same world, same route
    km = dist[-1] / 1000.0
    assert km > 0.3
    # kaist: navigation-grade FOG, calibrated wheels -> about half a metre per km at most
    assert ek.max() < 1.0 * km
    # degraded: MEMS gyro, 1 % wheels -> metres per km
    assert ed[-1] > 3.0 * km
    assert ed[-1] > 5 * ek[-1]
    # drift grows with the distance driven
    third = len(dist) // 3
    assert ed[-third:].mean() > 2 * ed[:third].mean()
    assert ek[-third:].mean() > ek[:third].mean()


def test_noise_overrides_apply_per_term():
    n = resolve_noise("kaist", NoiseTerms(fog_bias_deg_h=7.0))
    assert n["fog_bias_deg_h"] == 7.0
    assert {k: v for k, v in n.items() if k != "fog_bias_deg_h"} == \
        {k: v for k, v in PROFILES["kaist"].items() if k != "fog_bias_deg_h"}
    assert set(PROFILES["kaist"]) == set(PROFILES["degraded"]) == set(PROFILES["none"])
    # every other term is a systematic error that these profiles do not have (0)
    assert set(PROFILES["kaist"]) < set(NoiseTerms.model_fields)


def test_fog_bias_override_shows_in_the_increments(tmp_path):
    seq = _make(tmp_path / "bias", preset="tiny", noise="none", duration_s=2.0,
                noise_terms={"fog_bias_deg_h": 360.0})  # 0.1 deg/s while driving straight
    rate = np.rad2deg(seq.fog.delta[:, 2].sum()) / 2.0
    assert rate == pytest.approx(0.1, rel=0.02)


def test_lidar_endpoints_fall_on_true_occupancy(tmp_path):
    seq = _make(tmp_path / "lidar", preset="tiny", noise="kaist")
    truth = seq.truth
    occ = truth.occupancy
    geo = truth.occupancy_geometry
    # within one cell of an occupied cell
    near = occ.copy()
    near[1:] |= occ[:-1]
    near[:-1] |= occ[1:]
    near[:, 1:] |= near[:, :-1].copy()
    near[:, :-1] |= near[:, 1:].copy()
    proj = ScanProjector(seq.calibration, min_range=0.5)
    poses = seq.reference.interpolate(seq.lidar.t)
    hits = ground = total = 0
    n_high = 0
    for k in range(0, len(seq.lidar.t), 5):
        scan = proj(int(seq.lidar.t[k]), seq.lidar.ranges[k])
        x, y, yaw = poses[k]
        c, s = np.cos(yaw), np.sin(yaw)
        pw = scan.points @ np.array([[c, s], [-s, c]]) + [x, y]
        high = scan.heights > 0.3
        ground += int(np.sum(np.abs(scan.heights) < 0.1))
        rc = geo.cell_of(pw[high])
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < geo.shape[0]) & (rc[:, 1] >= 0) & (rc[:, 1] < geo.shape[1])
        assert inside.all()
        hits += int(near[rc[:, 0], rc[:, 1]].sum())
        total += int(high.sum())
        n_high += int(np.sum(scan.heights > 5.0))
    assert total > 10000
    print(f'lidar: {total} endpoints above 0.3 m, {hits / total:.5f} near occupied cells, '
          f'{ground} ground hits, {n_high} above 5 m')
    assert hits / total > 0.995
    assert ground > 100  # the tilted scan plane reaches the ground (near the beam ends)
    assert n_high > 1000  # and climbs the facades: beams go up and forward


def test_lidar_beams_sweep_a_tilted_plane(tmp_path):
    """The extrinsic is used in 3D: end beams are near-horizontal to the sides, the middle beam
    points forward and 37 deg up (the LMS511 is rolled 142.8 deg)."""
    from pfslam.plugins.datasets.sim.calib import kaist_calibration

    cal = kaist_calibration()
    proj = ScanProjector(cal)
    d = proj.dirs_v
    assert d[0, 1] > 0.99 and d[-1, 1] < -0.99  # first beam to the left, last to the right
    mid = d[len(d) // 2]
    assert mid[0] > 0.75 and np.rad2deg(np.arcsin(mid[2])) == pytest.approx(37.2, abs=0.5)
