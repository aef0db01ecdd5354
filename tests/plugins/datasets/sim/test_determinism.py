"""The simulator is a pure function of (preset, seed, params, version): identical bytes."""

from __future__ import annotations

import hashlib
from pathlib import Path

from pfslam.plugins.datasets.sim.generate import GenParams, generate


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_drive(tmp_path):
    params = dict(preset="tiny", duration_s=2.0, stereo_rate_hz=1.0)
    a = _digest(_gen(tmp_path / "a", seed=5, **params))
    b = _digest(_gen(tmp_path / "b", seed=5, **params))
    assert len(a) > 20 and any(k.startswith("stereo_images/") for k in a)
    assert a == b
    c = _digest(_gen(tmp_path / "c", seed=6, **params))
    assert set(c) - {k for k in c if k.startswith("stereo_images/")} == \
        set(a) - {k for k in a if k.startswith("stereo_images/")}
    for f in ("sensor_data/encoder.csv", "sensor_data/fog.csv", "sensor_data/lidar.csv",
              "ground_truth/occupancy.npy", "ground_truth/texture.npy", "sim.json"):
        assert a[f] != c[f], f
    for f in ("param/left_camera.yaml", "param/Vehicle2Lidar.txt"):  # the calibration is the real one
        assert a[f] == c[f], f


def test_noise_profile_changes_only_the_measurements(tmp_path):
    params = dict(preset="tiny", duration_s=2.0, stereo_rate_hz=0.0)
    a = _digest(_gen(tmp_path / "kaist", noise="kaist", **params))
    d = _digest(_gen(tmp_path / "degraded", noise="degraded", **params))
    for f in ("ground_truth/trajectory.csv", "ground_truth/occupancy.npy", "ground_truth/texture.npy"):
        assert a[f] == d[f], f  # same world, same route
    for f in ("sensor_data/encoder.csv", "sensor_data/fog.csv", "sensor_data/lidar.csv"):
        assert a[f] != d[f], f


def _gen(root: Path, **kw) -> Path:
    generate(root, GenParams(**kw), progress=False)
    return root
