"""The observation models' match information (``last_match_information``): the translation
information's weak/strong eigenvalue ratio and weak direction of a scan matched against a map.
A straight corridor leaves the position along it open; a room with pillars pins both directions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.components import ROLE, Component
from pfslam.health import DEGENERATE_INFO_RATIO
from pfslam.plugins.observation.correlation import CorrelationObservation
from pfslam.plugins.observation.field import LikelihoodFieldObservation
from pfslam.plugins.observation.information_kernels import hit_information
from pfslam.testing import BOX_WORLD, raycast_boxes
from pfslam.types import GridGeometry, MapView, Scan

MODELS = [(CorrelationObservation, {}), (LikelihoodFieldObservation, {}),
          (LikelihoodFieldObservation, {"residual": "surface"})]


def _grid(res: float = 0.1) -> GridGeometry:
    return GridGeometry(-40.0, -40.0, res, (int(80 / res), int(80 / res)))


def _corridor(phi: float, half: float = 2.0, thick: float = 0.5, res: float = 0.1):
    """A straight corridor through the origin along ``phi`` (walls ``half`` to ``half + thick``
    metres from its centre line, 80 m long): its bitmap and a scan function."""
    g = _grid(res)
    u, n = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    rows, cols = np.mgrid[0:g.shape[0], 0:g.shape[1]]
    xy = g.center_of(np.stack([rows, cols], -1))
    # every cell that the wall band overlaps (as a mapper marks the cells its endpoints hit)
    across, along = np.abs(xy @ n), np.abs(xy @ u)
    reach = 0.5 * res * (abs(n[0]) + abs(n[1]))
    occ = ((across + reach > half) & (across - reach < half + thick) & (along < 38.0)).astype(np.uint8)

    def ranges(origin: np.ndarray, dirs: np.ndarray, max_range: float) -> np.ndarray:
        # distance to the nearer wall line (the inner faces at +-half across)
        o_n, d_n = origin @ n, dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d_n > 0, (half - o_n) / d_n, (-half - o_n) / d_n)
        t[~np.isfinite(t) | (t <= 0) | (t > max_range)] = 0.0
        return t

    return MapView(geometry=g, occupied=occ), ranges


def _boxes(res: float = 0.1):
    """The room with pillars of :data:`pfslam.testing.BOX_WORLD` (clutter in every direction)."""
    g = _grid(res)
    occ = np.zeros(g.shape, dtype=np.uint8)
    for (x0, y0, x1, y1) in BOX_WORLD["boxes"]:
        r0, c0 = g.cell_of(np.array([x0, y0]))
        r1, c1 = g.cell_of(np.array([x1, y1]))
        occ[r0:r1 + 1, c0:c1 + 1] = 1
    return MapView(geometry=g, occupied=occ), (
        lambda o, d, m: raycast_boxes(o, d, BOX_WORLD["boxes"], m))


def _scan(ranges, pose, rng, n_beams: int = 271, max_range: float = 30.0) -> Scan:
    """A 270-degree scan from ``pose`` with 2 cm range noise, in the vehicle frame."""
    a = np.linspace(-0.75 * math.pi, 0.75 * math.pi, n_beams)
    r = ranges(np.asarray(pose[:2], dtype=np.float64),
               np.stack([np.cos(a + pose[2]), np.sin(a + pose[2])], -1), max_range)
    ok = r > 0
    r = r[ok] + rng.normal(0.0, 0.02, ok.sum())
    pts = np.stack([r * np.cos(a[ok]), r * np.sin(a[ok])], -1)
    return Scan(t=0, points=np.ascontiguousarray(pts), origin=np.zeros(2), free=np.empty((0, 2)))


def _match(cls, params, view, scan, pose, rng, n: int = 30):
    model = cls(cls.Params(**params), rng=np.random.default_rng(0))
    poses = np.asarray(pose) + rng.normal(0.0, [0.05, 0.05, 0.003], (n, 3))
    model.update(poses, np.zeros(n), scan, view)
    return model.last_match_quality(), model.last_match_information()


# the likelihood-field model's point residual reads an oblique wall's raster staircase in its
# distance field as information along the wall (ratio ~0.25 at 0.45 and -2.0 rad): it is tested
# on corridors along the grid's axes (docs/evaluation.md, the health section)
CORRIDORS = ([(c, p, phi) for c, p in (MODELS[0], MODELS[2]) for phi in (0.0, 0.45, -2.0)]
             + [(LikelihoodFieldObservation, {}, phi) for phi in (0.0, 0.5 * math.pi)])


@pytest.mark.parametrize(("cls", "params", "phi"), CORRIDORS)
def test_a_straight_corridor_leaves_the_position_along_it_open(cls, params, phi):
    rng = np.random.default_rng(4)
    view, ranges = _corridor(phi)
    pose = np.array([0.3 * math.cos(phi), 0.3 * math.sin(phi), phi + 0.02])
    quality, info = _match(cls, params, view, _scan(ranges, pose, rng), pose, rng)
    assert quality > 0.8
    ratio, vx, vy = info
    assert 0.0 <= ratio < 0.25 * DEGENERATE_INFO_RATIO
    # the weak direction is the corridor's (within 3 degrees; a direction has either sign)
    assert abs(vx * math.cos(phi) + vy * math.sin(phi)) > math.cos(math.radians(3.0))
    assert math.hypot(vx, vy) == pytest.approx(1.0)


@pytest.mark.parametrize(("cls", "params"), MODELS)
@pytest.mark.parametrize("pose", [(0.0, -8.0, 0.0), (5.0, 3.0, 2.0), (-18.0, -10.0, -1.0)])
def test_a_room_with_pillars_pins_both_directions(cls, params, pose):
    rng = np.random.default_rng(5)
    view, ranges = _boxes()
    pose = np.asarray(pose, dtype=np.float64)
    quality, info = _match(cls, params, view, _scan(ranges, pose, rng), pose, rng)
    assert quality > 0.8
    assert info[0] > DEGENERATE_INFO_RATIO


def test_endpoints_on_one_line_pin_only_the_direction_across_it():
    occ = np.ones((200, 200), dtype=np.uint8)  # every endpoint is a hit
    x = np.linspace(-5.0, 5.0, 41)
    wall = np.stack([x, np.full_like(x, 3.0)], -1)
    up = np.tile([0.0, 1.0], (41, 1))
    pose = np.array([0.2, -0.1, 0.0])
    SUP = np.full(41, 5)  # every endpoint has neighbours
    ratio, vx, vy, hits = hit_information(pose, wall, up, SUP, 3, occ, -10.0, -10.0, 0.1)
    assert hits == 41 and ratio == pytest.approx(0.0, abs=1e-12) and (vx, vy) == pytest.approx((1.0, 0.0))
    # rotated with the pose: the weak direction turns with it
    ratio, vx, vy, _ = hit_information(np.array([0.0, 0.0, 0.5]), wall, up, SUP, 3, occ, -10.0, -10.0, 0.1)
    assert ratio == pytest.approx(0.0, abs=1e-12)
    assert (vx, vy) == pytest.approx((math.cos(0.5), math.sin(0.5)))
    # a second wall square to the first pins the other direction: 41 against 11 endpoints
    y = np.linspace(-1.0, 1.0, 11)
    side = np.stack([np.full_like(y, 6.0), y], -1)
    pts = np.concatenate([wall, side])
    nrm = np.concatenate([up, np.tile([1.0, 0.0], (11, 1))])
    ratio, vx, vy, _ = hit_information(pose, pts, nrm, np.full(52, 5), 3, occ, -10.0, -10.0, 0.1)
    assert ratio == pytest.approx(11 / 41, rel=0.05) and abs(vx) > 0.99
    # endpoints without a normal (clutter) pin both directions
    ratio, *_ = hit_information(pose, wall, np.zeros_like(wall), SUP, 3, occ, -10.0, -10.0, 0.1)
    assert ratio > 0.4  # not 1: the yaw, which the lever arms along the line pin, takes up some x
    # unless they are sparse: too few neighbours to show a surface, they count nothing
    ratio, _, _, hits = hit_information(pose, wall, np.zeros_like(wall), np.full(41, 2), 3, occ,
                                        -10.0, -10.0, 0.1)
    assert hits == 41 and ratio == -1.0
    # endpoints off the map's occupied cells do not count
    ratio, _, _, hits = hit_information(pose, wall, up, SUP, 3, np.zeros_like(occ), -10.0, -10.0, 0.1)
    assert hits == 0 and ratio == -1.0


def test_the_per_particle_path_reports_what_the_single_map_path_does():
    rng = np.random.default_rng(6)
    view, ranges = _corridor(0.3)
    pose = np.array([0.0, 0.0, 0.3])
    scan = _scan(ranges, pose, rng)
    poses = pose + rng.normal(0.0, [0.05, 0.05, 0.003], (20, 3))
    one = CorrelationObservation(CorrelationObservation.Params(), rng=np.random.default_rng(0))
    each = CorrelationObservation(CorrelationObservation.Params(), rng=np.random.default_rng(0))
    one.update(poses.copy(), np.zeros(20), scan, view)
    each.update_per_particle(poses.copy(), np.zeros(20), scan, lambda i, box=None: view)
    assert each.last_match_quality() == one.last_match_quality()
    assert each.last_match_information() == one.last_match_information()
    assert one.last_match_information()[0] < DEGENERATE_INFO_RATIO


def test_no_information_before_a_match_and_a_no_op_default():
    assert "last_match_information" in ROLE["observation"].optional
    assert Component(None, rng=np.random.default_rng(0)).last_match_information() is None
    for cls in (CorrelationObservation, LikelihoodFieldObservation):
        m = cls(cls.Params(), rng=np.random.default_rng(0))
        assert m.last_match_information() is None
        empty = MapView(geometry=_grid(), occupied=np.zeros((1, 1), np.uint8), empty=True)
        m.update(np.zeros((3, 3)), np.zeros(3), Scan(t=0, points=np.ones((4, 2)),
                                                     origin=np.zeros(2), free=np.empty((0, 2))),
                 empty)
        assert m.last_match_information() is None
