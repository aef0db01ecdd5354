"""The ``varied`` world: a street grid made irregular by a roundabout, a diagonal avenue, dead ends
and a long featureless stretch, with a loop route that drives through all of them.

The grid comes from ``world.build_world`` on a 4 x 3 street grid (so pitches, buildings, clutter and
ground materials vary per seed as in the default world); this module then edits it. Every solid
stays an axis-aligned box, so the mesh, the true occupancy and the texture truth are produced by
the unchanged ``World`` methods. Intersections are ``(i, j)`` = (north-south street, east-west
street); the route starts half way between (0, 0) and (1, 0), heading east.

* **roundabout** at (1, 0) or (2, 0) (seed): the solids within ``RB_CLEAR`` of the node are removed;
  a central island of radius ``RB_ISLAND`` (a monument, a ring of planters, trees) and lights around
  the outside are added. The route enters it, goes half way round counter-clockwise (right-hand
  traffic) and leaves on the far side.
* **diagonal avenue** from (1, 2) to (0, 1), through the north-west block: solids within the
  avenue's corridor are removed and rows of buildings whose nearest corner keeps a sidewalk's
  distance from the avenue line it on both sides (an axis-aligned staircase frontage), with street
  lights along it.
* **featureless stretch**: the north street from (3, 2) to (1, 2) runs along an open field on
  its south side and one long, plain, uniform wall on its north side; nothing else stands there.
* **dead ends**: two or three street segments off the route (seed) end in a wall across the whole
  street width.

The ground texture keeps the grid's painting (the avenue and the ring are painted as the block
ground they cross); the field blocks are grass.
"""

from __future__ import annotations

import numpy as np

from pfslam.plugins.datasets.sim.world import (
    BUILDING,
    GRASS,
    N_PAR,
    P_BAY_W,
    P_FLOOR_H,
    P_GF_H,
    P_HEIGHT,
    P_PATTERN,
    P_SEED,
    ROAD_HALF,
    SIDEWALK,
    STREET_HALF,
    STUCCO,
    World,
    WorldSpec,
    _Builder,
    build_world,
)

SPEC = WorldSpec(4, 3)
RB_RING = 16.0  # radius of the roundabout's centre line
RB_ISLAND = RB_RING - 0.5 * ROAD_HALF - 3.0  # radius of the central island
RB_CLEAR = RB_RING + ROAD_HALF + SIDEWALK + 1.0  # solids inside this radius are removed
RB_STEP = np.pi / 4  # the ring is driven as an octagon with filleted corners
DIAG_FROM, DIAG_TO = (1, 2), (0, 1)
FIELD_FROM, FIELD_TO = 3, 1  # the featureless north street runs from x = xs[3] to x = xs[1]
DIAG_W = (7.0, 12.0)  # side of the buildings along the avenue
DIAG_DEPTH = 2.0 + DIAG_W[1] * np.sqrt(2.0) + 1.0  # solids this far behind its sidewalk are replaced


def _keep_boxes(world: World, keep: np.ndarray) -> None:
    """Drop the boxes not in ``keep`` and the objects left without a box (ids renumbered)."""
    world.boxes = world.boxes[keep]
    world.box_obj = world.box_obj[keep]
    used = np.unique(world.box_obj)
    remap = np.full(len(world.obj_class), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    world.box_obj = remap[world.box_obj].astype(np.int32)
    world.obj_class = world.obj_class[used]
    world.obj_rgb = world.obj_rgb[used]
    world.obj_rgb2 = world.obj_rgb2[used]
    world.obj_par = world.obj_par[used]


def _append(world: World, b: _Builder) -> None:
    """Add the objects and boxes built with ``b`` (object ids of ``b`` start at 0)."""
    if not b.boxes:
        return
    off = len(world.obj_class)
    world.boxes = np.concatenate([world.boxes, np.asarray(b.boxes, dtype=np.float64).reshape(-1, 6)])
    world.box_obj = np.concatenate([world.box_obj, np.asarray(b.box_obj, dtype=np.int32) + off]).astype(np.int32)
    world.obj_class = np.concatenate([world.obj_class, np.asarray(b.obj_class, dtype=np.int8)])
    world.obj_rgb = np.concatenate([world.obj_rgb, np.asarray(b.obj_rgb).reshape(-1, 3)])
    world.obj_rgb2 = np.concatenate([world.obj_rgb2, np.asarray(b.obj_rgb2).reshape(-1, 3)])
    world.obj_par = np.concatenate([world.obj_par, np.asarray(b.obj_par).reshape(-1, N_PAR)])


def _box_segment_distance(boxes: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A lower bound on the distance from each box footprint to the segment a-b: the distance of
    the box's centre less its half diagonal, so clearing by it never leaves a box in a corridor."""
    c = 0.5 * (boxes[:, 0:2] + boxes[:, 2:4])
    half = 0.5 * np.hypot(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    u = b - a
    t = np.clip(((c - a) @ u) / max(float(u @ u), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(c - (a + t[:, None] * u), axis=1)
    return d - half


def _in_rect(boxes: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return (boxes[:, 0] < x1) & (boxes[:, 2] > x0) & (boxes[:, 1] < y1) & (boxes[:, 3] > y0)


def _plain_object(b: _Builder, height: float, rgb) -> int:
    """A windowless stucco solid (walls, planters, the monument): no ground floor (its height is
    below the ground), floors and bays of a nominal size but windows of zero width."""
    par = np.zeros(N_PAR)
    par[P_PATTERN] = STUCCO
    par[P_FLOOR_H] = 3.0
    par[P_BAY_W] = 3.0
    par[P_GF_H] = -1.0
    par[P_SEED] = float(b.rng.integers(1, 2**31 - 1))
    par[P_HEIGHT] = height
    return b.new_object(BUILDING, rgb, rgb, par)


def build_varied_world(seed: int) -> tuple[World, dict]:
    """The varied world for ``seed`` and its layout (``roundabout``, ``diagonal``, ``field``,
    ``dead_ends``), deterministic for ``seed``."""
    world = build_world(SPEC, seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7A41]))
    xs, ys = world.xs, world.ys
    X0, X1, Y0, Y1 = world.bounds
    rb_i = int(rng.integers(1, 3))
    centre = np.array([xs[rb_i], ys[0]])
    diag_a, diag_b = world.node(*DIAG_FROM), world.node(*DIAG_TO)
    field = (float(xs[FIELD_TO] + STREET_HALF), float(ys[1] + STREET_HALF),
             float(xs[FIELD_FROM] - STREET_HALF), float(Y1))
    # ------------------------------------------------------------ clear
    bx = world.boxes
    near_rb = _box_segment_distance(bx, centre, centre) < RB_CLEAR
    block = (float(xs[0] + STREET_HALF), float(ys[1] + STREET_HALF), float(xs[1] - STREET_HALF),
             float(ys[2] - STREET_HALF))  # the north-west block, which the avenue crosses
    to_diag = _box_segment_distance(bx, diag_a, diag_b)
    # the avenue's frontage inside the block, and anything on its roadway where it meets the grid
    near_diag = ((to_diag < STREET_HALF + DIAG_DEPTH) & _in_rect(bx, *block)) | (to_diag < ROAD_HALF + 1.0)
    in_field = _in_rect(bx, *field)
    north_street = _in_rect(bx, field[0], ys[2] - STREET_HALF, field[2], ys[2] + STREET_HALF)
    _keep_boxes(world, ~(near_rb | near_diag | in_field | north_street))
    world.block_mat[FIELD_TO + 1:FIELD_FROM + 1, 2:] = GRASS
    b = _Builder(rng)
    # ------------------------------------------------------------ roundabout island and lights
    monument = _plain_object(b, 6.0, (0.70, 0.68, 0.64))
    s = float(rng.uniform(1.5, 2.5))
    b.box(monument, centre[0] - s, centre[1] - s, centre[0] + s, centre[1] + s, float(rng.uniform(4.0, 8.0)))
    n_pl = int(rng.integers(10, 17))
    for k in range(n_pl):
        a = 2 * np.pi * k / n_pl
        p = centre + (RB_ISLAND - 0.8) * np.array([np.cos(a), np.sin(a)])
        obj = _plain_object(b, 0.9, (0.55, 0.52, 0.48))
        b.box(obj, p[0] - 0.6, p[1] - 0.6, p[0] + 0.6, p[1] + 0.6, 0.9)
    for k in range(int(rng.integers(2, 5))):
        a = float(rng.uniform(0, 2 * np.pi))
        p = centre + float(rng.uniform(3.5, RB_ISLAND - 2.5)) * np.array([np.cos(a), np.sin(a)])
        b.tree(float(p[0]), float(p[1]))
    for k in range(12):
        a = 2 * np.pi * (k + 0.5) / 12
        p = centre + (RB_RING + ROAD_HALF + 0.7) * np.array([np.cos(a), np.sin(a)])
        b.pole(float(p[0]), float(p[1]), float(rng.uniform(7.0, 9.0)))
    # ------------------------------------------------------------ diagonal avenue frontage
    u = (diag_b - diag_a) / np.linalg.norm(diag_b - diag_a)
    n = np.array([u[1], -u[0]])
    length = float(np.linalg.norm(diag_b - diag_a))
    big, small = max(abs(u[0]), abs(u[1])), min(abs(u[0]), abs(u[1]))

    def inside(xa: float, ya: float, xb: float, yb: float) -> bool:
        return xa >= block[0] and ya >= block[1] and xb <= block[2] and yb <= block[3]

    for sign in (-1.0, 1.0):
        t, w_prev, d_prev = 0.0, 0.0, 0.0
        while t < length:
            w = float(rng.uniform(*DIAG_W))
            # an axis-aligned square of side w whose nearest corner is 0-2 m behind the sidewalk
            d = STREET_HALF + float(rng.uniform(0.0, 2.0)) + 0.5 * w * (big + small)
            # far enough along the avenue that it cannot overlap the previous square
            t += (0.5 * (w_prev + w) + small * abs(d - d_prev) + 0.5) / big
            c = diag_a + t * u + sign * d * n
            lot = (c[0] - w / 2, c[1] - w / 2, c[0] + w / 2, c[1] + w / 2)
            if inside(*lot) and rng.random() > 0.15:  # else a gap between buildings
                b.building(*lot, "south", (6.0, 20.0))
            w_prev, d_prev = w, d
        t = float(rng.uniform(5.0, 15.0))
        while t < length:
            p = diag_a + t * u + sign * (ROAD_HALF + 0.7) * n
            if inside(p[0] - 0.2, p[1] - 0.2, p[0] + 0.2, p[1] + 0.2):
                b.pole(float(p[0]), float(p[1]), float(rng.uniform(7.0, 9.0)))
            t += float(rng.uniform(25.0, 35.0))
    # ------------------------------------------------------------ the long wall
    wall_h = float(rng.uniform(2.5, 4.0))
    wall = _plain_object(b, wall_h, np.array([0.74, 0.72, 0.68]) * rng.uniform(0.9, 1.1))
    wy = ys[2] + STREET_HALF + 0.5
    b.box(wall, field[0], wy, field[2], wy + 0.6, wall_h)
    # ------------------------------------------------------------ dead ends
    # (along, street index, from, to): segments off the route; "y" = a north-south street
    candidates = [("y", 0, 1, 2), ("x", 2, 0, 1), ("y", 1, 0, 1), ("y", 1, 1, 2), ("y", 2, 0, 1),
                  ("x", 1, 0, 1), ("x", 1, 1, 2), ("x", 1, 2, 3)]
    pick = rng.choice(len(candidates), size=int(rng.integers(2, 4)), replace=False)
    dead_ends = []
    for k in sorted(int(v) for v in pick):
        along, line, a0, a1 = candidates[k]
        grid = ys if along == "y" else xs
        f = float(rng.uniform(0.35, 0.65))
        pos = grid[a0] + f * (grid[a1] - grid[a0])
        obj = _plain_object(b, 2.5, (0.62, 0.60, 0.58))
        c = (xs if along == "y" else ys)[line]
        if along == "y":  # a north-south street (x = c) closed at y = pos
            box = (c - STREET_HALF, pos - 0.3, c + STREET_HALF, pos + 0.3)
        else:
            box = (pos - 0.3, c - STREET_HALF, pos + 0.3, c + STREET_HALF)
        _keep_boxes(world, ~_in_rect(world.boxes, *box))
        b.box(obj, *box, 2.5)
        dead_ends.append([float(v) for v in box])
    _append(world, b)
    layout = {
        "world": "varied",
        "roundabout": {"node": [rb_i, 0], "centre": [float(v) for v in centre], "ring_radius": RB_RING,
                       "island_radius": RB_ISLAND},
        "diagonal": [[float(v) for v in diag_a], [float(v) for v in diag_b]],
        "field": [float(v) for v in field],
        "long_wall": [field[0], float(wy), field[2], float(wy + 0.6)],
        "dead_ends": dead_ends,
    }
    return world, layout


def _ring_points(centre: np.ndarray, a0: float, a1: float) -> list[np.ndarray]:
    """Centre-line vertices of the ring from angle a0 to a1 counter-clockwise (a1 > a0)."""
    n = int(round((a1 - a0) / RB_STEP))
    return [centre + RB_RING * np.array([np.cos(a0 + k * RB_STEP), np.sin(a0 + k * RB_STEP)])
            for k in range(n + 1)]


def varied_route(world: World, layout: dict, laps: int) -> np.ndarray:
    """Street-centre polyline of ``laps`` loops: east on the south street through the roundabout,
    north on the east street, west along the featureless stretch, south-west down the diagonal,
    south to (0, 0) and on to the start again; it ends where it started."""
    xs = world.xs
    centre = np.asarray(layout["roundabout"]["centre"])
    start = 0.5 * (world.node(0, 0) + world.node(1, 0))
    lap = [world.node(i, 0) for i in range(1, len(xs)) if xs[i] < centre[0]]
    lap += _ring_points(centre, np.pi, 2 * np.pi)
    lap += [world.node(i, 0) for i in range(len(xs)) if xs[i] > centre[0]]
    lap += [world.node(3, 1), world.node(3, 2), world.node(2, 2), world.node(*DIAG_FROM),
            world.node(*DIAG_TO), world.node(0, 0)]
    pts = [start]
    for _ in range(laps):
        pts += lap
    pts.append(start)
    return np.asarray(pts)
