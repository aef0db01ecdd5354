"""The ``world: varied`` layouts: deterministic per seed, different between seeds, with the
roundabout, diagonal avenue, dead ends and featureless stretch the route drives through; the default
world's cache keys are the ones it had before the parameter existed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.plugins.datasets.sim import varied
from pfslam.plugins.datasets.sim.generate import PRESETS, GenParams, make_motion
from pfslam.plugins.datasets.sim.world import ROAD_HALF, STREET_HALF

SEEDS = range(100, 106)


def _motion(seed: int, preset: str = "city-loop"):
    world, layout = varied.build_varied_world(seed)
    return world, layout, make_motion(world, PRESETS[preset], seed, None, layout)


def _box_distance(boxes: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, K) distance from each point to each box footprint."""
    dx = np.maximum(np.maximum(boxes[None, :, 0] - x[:, None], x[:, None] - boxes[None, :, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[None, :, 1] - y[:, None], y[:, None] - boxes[None, :, 3]), 0.0)
    return np.hypot(dx, dy)


def test_deterministic_per_seed_and_different_between_seeds():
    a, la = varied.build_varied_world(100)
    b, lb = varied.build_varied_world(100)
    assert la == lb
    for f in ("boxes", "box_obj", "obj_class", "obj_rgb", "obj_par", "block_mat", "xs", "ys"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    c, lc = varied.build_varied_world(101)
    assert lc != la
    assert a.boxes.shape != c.boxes.shape or not np.array_equal(a.boxes, c.boxes)
    assert not np.array_equal(a.xs, c.xs)
    # the seed also chooses where the roundabout and the dead ends are
    layouts = [varied.build_varied_world(s)[1] for s in range(100, 110)]
    assert len({tuple(lay["roundabout"]["node"]) for lay in layouts}) == 2
    assert len({json.dumps(lay["dead_ends"]) for lay in layouts}) == 10


def test_objects_are_consistent_after_editing():
    for seed in SEEDS:
        w, _ = varied.build_varied_world(seed)
        n_obj = len(w.obj_class)
        assert w.box_obj.min() >= 0 and w.box_obj.max() == n_obj - 1
        assert len(np.unique(w.box_obj)) == n_obj  # every object keeps at least one box
        assert w.obj_rgb.shape == (n_obj, 3) and w.obj_par.shape[0] == n_obj
        assert np.all(w.boxes[:, 2] > w.boxes[:, 0]) and np.all(w.boxes[:, 3] > w.boxes[:, 1])


@pytest.mark.parametrize("seed", SEEDS)
def test_route_closes_a_loop_clear_of_every_solid(seed):
    world, _, m = _motion(seed)
    s = np.linspace(0.0, m.path.total, 6000)
    x, y, _, _ = m.path.eval(s)
    assert np.hypot(x[-1] - x[0], y[-1] - y[0]) < 1e-6  # it ends where it started
    assert m.path.total > 600.0
    # the vehicle (about 1 m either side of its centre line) never touches a solid
    assert _box_distance(world.boxes, x, y).min() > 1.5
    pose = m.pose(np.array([0.0, m.duration]))
    assert np.allclose(pose[0, :2], pose[1, :2], atol=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
def test_route_drives_a_diagonal_and_round_the_roundabout(seed):
    world, layout, m = _motion(seed)
    p = m.path
    # a long straight that is not axis-aligned: the avenue
    lines = (p.kind == 0) & (p.length > 40.0)
    off_axis = np.abs(np.sin(2.0 * p.h0[lines]))  # 0 along x or y, 1 at 45 degrees
    assert off_axis.max() > np.sin(np.radians(50.0))
    # the roundabout: a stretch of route on the ring covering half a turn round the island
    c = np.asarray(layout["roundabout"]["centre"])
    s = np.linspace(0.0, p.total, 20000)
    x, y, _, _ = p.eval(s)
    r = np.hypot(x - c[0], y - c[1])
    on_ring = np.abs(r - varied.RB_RING) < 3.0
    ang = np.unwrap(np.arctan2(y - c[1], x - c[0])[on_ring])
    assert ang.max() - ang.min() > np.radians(150.0)
    assert np.all(r > layout["roundabout"]["island_radius"] + 3.0)
    # the island is solid, the ring road around it is clear
    b = world.boxes
    centres = 0.5 * (b[:, :2] + b[:, 2:4])
    rb = np.hypot(centres[:, 0] - c[0], centres[:, 1] - c[1])
    assert np.sum(rb < varied.RB_ISLAND) >= 10
    road = _box_distance(b, np.array([c[0]]), np.array([c[1]]))[0]
    ring_road = (road > varied.RB_ISLAND) & (road < varied.RB_RING + ROAD_HALF - 0.5)
    assert not np.any(ring_road)


@pytest.mark.parametrize("seed", SEEDS)
def test_featureless_stretch_and_dead_ends(seed):
    world, layout, m = _motion(seed)
    b = world.boxes
    fx0, fy0, fx1, fy1 = layout["field"]
    assert fx1 - fx0 > 120.0
    wall = np.asarray(layout["long_wall"])
    is_wall = np.all(np.isclose(b[:, :4], wall), axis=1)
    assert is_wall.sum() == 1
    assert wall[2] - wall[0] == pytest.approx(fx1 - fx0)
    # away from the intersections at its ends, nothing but the wall within 20 m of the route
    s = np.linspace(0.0, m.path.total, 8000)
    x, y, _, _ = m.path.eval(s)
    along = (x > fx0 + 20.0) & (x < fx1 - 20.0) & (np.abs(y - world.ys[2]) < 3.0)
    assert x[along].max() - x[along].min() > 95.0
    assert _box_distance(b[~is_wall], x[along], y[along]).min() > 20.0
    assert _box_distance(b[is_wall], x[along], y[along]).max() < 10.0
    # dead ends: walls across a whole street, off the route
    assert 2 <= len(layout["dead_ends"]) <= 3
    for de in layout["dead_ends"]:
        de = np.asarray(de)
        assert max(de[2] - de[0], de[3] - de[1]) == pytest.approx(2 * STREET_HALF)
        assert np.sum(np.all(np.isclose(b[:, :4], de), axis=1)) == 1
        assert _box_distance(de[None], x, y).min() > 10.0


def test_presets_on_a_varied_world():
    world, layout, tiny = _motion(100, "tiny")
    assert tiny.duration == PRESETS["tiny"].duration_s
    _, _, long = _motion(100, "kaist-length")
    assert long.duration == PRESETS["kaist-length"].duration_s
    loop = make_motion(world, PRESETS["city-loop"], 100, None, layout)
    assert long.path.total > 10 * loop.path.total


def test_default_world_keeps_its_cache_keys():
    # the keys generated drives had before the world parameter existed
    assert GenParams(preset="tiny").cache_key() == "877c612298826de6"
    assert GenParams(preset="city-loop", seed=100, noise="consumer").cache_key() == "d302026b901b184f"
    assert GenParams(preset="tiny", world="grid").cache_key() == GenParams(preset="tiny").cache_key()
    assert "world" not in GenParams(preset="tiny").key_dict()
    v = GenParams(preset="tiny", world="varied")
    assert v.key_dict()["world"] == "varied" and v.cache_key() != GenParams(preset="tiny").cache_key()


def test_unknown_world_is_rejected(plugins):
    from pfslam.errors import ConfigError
    from pfslam.plugins.datasets.sim.dataset import simulate_params

    with pytest.raises(ConfigError, match="world"):
        simulate_params("tiny", 0, "kaist", ["world=maze"])


def test_varied_tiny_runs_end_to_end(tmp_path, monkeypatch):
    from pfslam.cli import main

    monkeypatch.setenv("PFSLAM_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["run", "default", "-q", "--out", str(out), "--set", "dataset.params.preset=tiny",
              "--set", "dataset.params.world=varied", "--set", "particles=6",
              "--set", "output.map_png=false"])
    assert e.value.code in (0, None)
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(metrics["accuracy"]["ate"]["rmse"])
    assert 0.0 < metrics["map_accuracy"]["precision"] <= 1.0
    sim = next((tmp_path / "cache" / "sim").glob("tiny-seed0-*/sim.json"))
    meta = json.loads(sim.read_text())
    assert meta["params"]["world"] == "varied" and "layout" in meta["world"]
    assert meta["counts"]["lidar"] == 1000 and meta["counts"]["stereo"] == 5
