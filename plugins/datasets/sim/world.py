"""The simulator's world: a grid of city blocks with streets, buildings and street clutter.

Everything solid is an axis-aligned box (buildings, parked vehicles, poles, kiosks, tree trunks
standing on the ground plane ``z = 0``; tree canopies from 2.4 m up), so the true occupancy is the
union of the box footprints and can be rasterized exactly. The world is turned into one triangle mesh for Open3D's ``RaycastingScene``; every
triangle carries a *kind* (ground / wall facing x / wall facing y / roof) and an *object id* whose
style (colours, window layout, facade pattern) the shading kernels in ``paint`` use.

Street layout (right-hand traffic, metres): a road of half width ``ROAD_HALF`` (two lanes each way,
the outer lane used for parking), sidewalks of width ``SIDEWALK`` on both sides, buildings beyond.
The ego vehicle drives in the inner right lane, ``LANE_OFFSET`` to the right of the centre line.
World coordinates are chosen so that the route starts at ``(0, 0)`` heading east.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pfslam.types import GridGeometry

ROAD_HALF = 6.5
SIDEWALK = 3.5
STREET_HALF = ROAD_HALF + SIDEWALK
LANE_WIDTH = 3.25
LANE_OFFSET = 1.7

# triangle kinds
GROUND, WALL_X, WALL_Y, ROOF = 0, 1, 2, 3
# object classes
BUILDING, VEHICLE, POLE, TREE = 0, 1, 2, 3
# facade patterns
STUCCO, BRICK, CURTAIN, PANELS = 0, 1, 2, 3
# block ground materials
GRASS, PLAZA, PARKING, GRAVEL = 0, 1, 2, 3

# obj_par columns
P_FLOOR_H, P_BAY_W, P_WIN_WF, P_WIN_HF, P_GF_H, P_PATTERN, P_SEED, P_HEIGHT = range(8)
N_PAR = 8

_WALL_PALETTE = np.array([
    [0.80, 0.74, 0.62], [0.72, 0.72, 0.70], [0.86, 0.85, 0.82], [0.58, 0.30, 0.22],
    [0.45, 0.26, 0.20], [0.76, 0.66, 0.50], [0.55, 0.60, 0.66], [0.88, 0.82, 0.68],
    [0.62, 0.56, 0.50], [0.40, 0.42, 0.45],
])
_CAR_PALETTE = np.array([
    [0.92, 0.92, 0.92], [0.70, 0.71, 0.73], [0.08, 0.08, 0.09], [0.38, 0.39, 0.41],
    [0.62, 0.08, 0.07], [0.10, 0.20, 0.50], [0.05, 0.10, 0.25], [0.75, 0.70, 0.58],
])


@dataclass(frozen=True)
class WorldSpec:
    """Shape of the street grid: ``n_x`` north-south streets, ``n_y`` east-west streets."""

    n_x: int
    n_y: int
    pitch_x: tuple[float, float] = (80.0, 100.0)  # centre-line spacing of north-south streets
    pitch_y: tuple[float, float] = (65.0, 85.0)
    outer: float = 45.0  # depth of the blocks beyond the outermost streets


@dataclass
class World:
    xs: np.ndarray  # (n_x,) x of the north-south street centre lines
    ys: np.ndarray  # (n_y,) y of the east-west street centre lines
    bounds: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax of the built area
    boxes: np.ndarray  # (K, 6) xmin, ymin, xmax, ymax, zmin, zmax
    box_obj: np.ndarray  # (K,) int32 object id
    obj_class: np.ndarray  # (O,) int8 BUILDING / VEHICLE / POLE / TREE
    obj_rgb: np.ndarray  # (O, 3) float64 main colour
    obj_rgb2: np.ndarray  # (O, 3) float64 secondary colour (glass)
    obj_par: np.ndarray  # (O, N_PAR) float64 style parameters
    block_mat: np.ndarray  # (n_x + 1, n_y + 1) int64 ground material of each block
    seed: int

    # ------------------------------------------------------------------ geometry

    def node(self, i: int, j: int) -> np.ndarray:
        """The centre of intersection (i, j)."""
        return np.array([self.xs[i], self.ys[j]])

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices (V,3) f32, triangles (T,3) u32, tri_kind (T,) i8, tri_obj (T,) i32)``.

        Triangle 0 and 1 are the ground plane (extending 1 km beyond the built area); then ten
        triangles per box (four walls, the top), and two more (the bottom) for the boxes that do
        not stand on the ground.
        """
        x0, x1, y0, y1 = self.bounds
        m = 1000.0
        gv = np.array([[x0 - m, y0 - m, 0], [x1 + m, y0 - m, 0], [x1 + m, y1 + m, 0],
                       [x0 - m, y1 + m, 0]], dtype=np.float64)
        gt = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
        b = self.boxes
        k = b.shape[0]
        xa, ya, xb, yb, za, zb = (b[:, i] for i in range(6))
        corners = np.stack([
            np.stack([xa, ya, za], 1), np.stack([xb, ya, za], 1), np.stack([xb, yb, za], 1),
            np.stack([xa, yb, za], 1), np.stack([xa, ya, zb], 1), np.stack([xb, ya, zb], 1),
            np.stack([xb, yb, zb], 1), np.stack([xa, yb, zb], 1)], axis=1)  # (K, 8, 3)
        local = np.array([
            [0, 1, 5], [0, 5, 4],  # y = ymin face
            [1, 2, 6], [1, 6, 5],  # x = xmax face
            [2, 3, 7], [2, 7, 6],  # y = ymax face
            [3, 0, 4], [3, 4, 7],  # x = xmin face
            [4, 5, 6], [4, 6, 7],  # top
        ], dtype=np.int64)
        kinds = np.array([WALL_Y, WALL_Y, WALL_X, WALL_X, WALL_Y, WALL_Y, WALL_X, WALL_X, ROOF, ROOF],
                         dtype=np.int8)
        base = 4 + 8 * np.arange(k)
        tris = (local[None, :, :] + base[:, None, None]).reshape(-1, 3)
        up = np.flatnonzero(za > 0.0)
        bottom = (np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int64)[None] + base[up, None, None]).reshape(-1, 3)
        verts = np.concatenate([gv, corners.reshape(-1, 3)], axis=0)
        tri = np.concatenate([gt, tris, bottom], axis=0)
        tri_kind = np.concatenate([np.array([GROUND, GROUND], np.int8), np.tile(kinds, k),
                                   np.full(2 * len(up), ROOF, np.int8)])
        tri_obj = np.concatenate([np.array([-1, -1], np.int32), np.repeat(self.box_obj, 10),
                                  np.repeat(self.box_obj[up], 2)])
        return verts.astype(np.float32), tri.astype(np.uint32), tri_kind, tri_obj.astype(np.int32)

    # ------------------------------------------------------------------ truth rasters

    def grid_geometry(self, resolution: float, margin: float = 5.0) -> GridGeometry:
        x0, x1, y0, y1 = self.bounds
        gx0 = np.floor((x0 - margin) / resolution) * resolution
        gy0 = np.floor((y0 - margin) / resolution) * resolution
        cols = int(np.ceil((x1 + margin - gx0) / resolution))
        rows = int(np.ceil((y1 + margin - gy0) / resolution))
        return GridGeometry(float(gx0), float(gy0), float(resolution), (rows, cols))

    def occupancy(self, geometry: GridGeometry, z_min: float = 0.0) -> np.ndarray:
        """Bool grid: cells that overlap the footprint of a box reaching above ``z_min``."""
        occ = np.zeros(geometry.shape, dtype=bool)
        keep = self.boxes[:, 5] > z_min
        _rasterize(occ, self.boxes[keep], geometry, centers=False)
        return occ

    def footprint_centers(self, geometry: GridGeometry) -> np.ndarray:
        """Bool grid: cells whose centre lies inside the footprint of a box standing on the ground
        (the ground is hidden there; under a tree canopy it is not)."""
        m = np.zeros(geometry.shape, dtype=bool)
        _rasterize(m, self.boxes[self.boxes[:, 4] <= 0.0], geometry, centers=True)
        return m

    def summary(self) -> dict:
        cls = self.obj_class
        return {
            "bounds": [float(v) for v in self.bounds],
            "streets_x": [float(v) for v in self.xs],
            "streets_y": [float(v) for v in self.ys],
            "buildings": int(np.sum(cls == BUILDING)),
            "vehicles": int(np.sum(cls == VEHICLE)),
            "poles": int(np.sum(cls == POLE)),
            "trees": int(np.sum(cls == TREE)),
            "boxes": int(self.boxes.shape[0]),
        }


def _rasterize(grid: np.ndarray, boxes: np.ndarray, geo: GridGeometry, *, centers: bool) -> None:
    res = geo.resolution
    rows, cols = geo.shape
    a_x = (boxes[:, 0] - geo.x0) / res
    b_x = (boxes[:, 2] - geo.x0) / res
    a_y = (boxes[:, 1] - geo.y0) / res
    b_y = (boxes[:, 3] - geo.y0) / res
    if centers:  # c + 0.5 strictly inside (a, b)
        c0 = np.floor(a_x - 0.5).astype(np.int64) + 1
        c1 = np.ceil(b_x - 0.5).astype(np.int64)
        r0 = np.floor(a_y - 0.5).astype(np.int64) + 1
        r1 = np.ceil(b_y - 0.5).astype(np.int64)
    else:  # cell [c, c+1) overlaps (a, b)
        c0 = np.floor(a_x).astype(np.int64)
        c1 = np.ceil(b_x).astype(np.int64)
        r0 = np.floor(a_y).astype(np.int64)
        r1 = np.ceil(b_y).astype(np.int64)
    c0 = np.clip(c0, 0, cols)
    c1 = np.clip(c1, 0, cols)
    r0 = np.clip(r0, 0, rows)
    r1 = np.clip(r1, 0, rows)
    for i in range(boxes.shape[0]):
        if c1[i] > c0[i] and r1[i] > r0[i]:
            grid[r0[i]:r1[i], c0[i]:c1[i]] = True


# --------------------------------------------------------------------------- generation


class _Builder:
    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.boxes: list[list[float]] = []
        self.box_obj: list[int] = []
        self.obj_class: list[int] = []
        self.obj_rgb: list[np.ndarray] = []
        self.obj_rgb2: list[np.ndarray] = []
        self.obj_par: list[np.ndarray] = []

    def new_object(self, cls: int, rgb, rgb2, par) -> int:
        self.obj_class.append(cls)
        self.obj_rgb.append(np.clip(np.asarray(rgb, dtype=np.float64), 0, 1))
        self.obj_rgb2.append(np.clip(np.asarray(rgb2, dtype=np.float64), 0, 1))
        self.obj_par.append(np.asarray(par, dtype=np.float64))
        return len(self.obj_class) - 1

    def box(self, obj: int, xa: float, ya: float, xb: float, yb: float, h: float,
            z0: float = 0.0) -> None:
        if xb - xa < 0.05 or yb - ya < 0.05 or h - z0 <= 0.05:
            return
        self.boxes.append([xa, ya, xb, yb, z0, h])
        self.box_obj.append(obj)

    # ------------------------------------------------------------------ objects

    def building_style(self, height: float) -> int:
        rng = self.rng
        pattern = int(rng.choice([STUCCO, BRICK, CURTAIN, PANELS], p=[0.35, 0.25, 0.15, 0.25]))
        if pattern == CURTAIN and height < 15:
            pattern = PANELS
        if pattern == BRICK:
            wall = _WALL_PALETTE[rng.choice([3, 4, 8])]
        else:
            wall = _WALL_PALETTE[rng.integers(len(_WALL_PALETTE))]
        wall = wall * rng.uniform(0.92, 1.08, 3)
        glass = np.array([0.18, 0.23, 0.28]) * rng.uniform(0.7, 1.4) + rng.uniform(-0.04, 0.04, 3)
        if pattern == CURTAIN:
            glass = np.array([0.28, 0.38, 0.46]) * rng.uniform(0.8, 1.2, 3)
        par = np.zeros(N_PAR)
        par[P_FLOOR_H] = rng.uniform(3.0, 3.8)
        par[P_BAY_W] = rng.uniform(2.4, 4.5)
        par[P_WIN_WF] = rng.uniform(0.35, 0.7)
        par[P_WIN_HF] = rng.uniform(0.35, 0.6)
        par[P_GF_H] = rng.uniform(3.6, 5.0)
        par[P_PATTERN] = pattern
        par[P_SEED] = float(rng.integers(1, 2**31 - 1))
        par[P_HEIGHT] = height
        return self.new_object(BUILDING, wall, glass, par)

    def building(self, xa: float, ya: float, xb: float, yb: float, side: str, heights) -> None:
        """A building on the lot [xa, xb] x [ya, yb]; ``side`` is the street it faces."""
        rng = self.rng
        h = float(rng.uniform(*heights))
        if rng.random() < 0.15:
            h = float(rng.uniform(4.5, 8.0))  # low shops
        obj = self.building_style(h)
        w, d = xb - xa, yb - ya
        shape = rng.random()
        if shape < 0.2 and min(w, d) > 14:  # tower on a podium
            self.box(obj, xa, ya, xb, yb, min(h, float(rng.uniform(6, 12))))
            inset = rng.uniform(2.0, 4.0)
            self.box(obj, xa + inset, ya + inset, xb - inset, yb - inset, h * float(rng.uniform(1.4, 2.3)))
        elif shape < 0.45 and min(w, d) > 10:  # L shape: a front bar and a back wing
            f = float(rng.uniform(0.45, 0.7))
            g = float(rng.uniform(0.35, 0.6))
            left = rng.random() < 0.5
            if side in ("south", "north"):
                front = (ya, ya + f * d) if side == "south" else (yb - f * d, yb)
                self.box(obj, xa, front[0], xb, front[1], h)
                wx = (xa, xa + g * w) if left else (xb - g * w, xb)
                self.box(obj, wx[0], ya, wx[1], yb, h * float(rng.uniform(0.6, 1.0)))
            else:
                front = (xa, xa + f * w) if side == "west" else (xb - f * w, xb)
                self.box(obj, front[0], ya, front[1], yb, h)
                wy = (ya, ya + g * d) if left else (yb - g * d, yb)
                self.box(obj, xa, wy[0], xb, wy[1], h * float(rng.uniform(0.6, 1.0)))
        elif shape < 0.6 and min(w, d) > 8:  # stepped: lower front part
            f = float(rng.uniform(0.3, 0.5))
            if side == "south":
                self.box(obj, xa, ya, xb, ya + f * d, h * 0.5)
                self.box(obj, xa, ya + f * d, xb, yb, h)
            elif side == "north":
                self.box(obj, xa, yb - f * d, xb, yb, h * 0.5)
                self.box(obj, xa, ya, xb, yb - f * d, h)
            elif side == "west":
                self.box(obj, xa, ya, xa + f * w, yb, h * 0.5)
                self.box(obj, xa + f * w, ya, xb, yb, h)
            else:
                self.box(obj, xb - f * w, ya, xb, yb, h * 0.5)
                self.box(obj, xa, ya, xb - f * w, yb, h)
        else:
            self.box(obj, xa, ya, xb, yb, h)

    def lots(self, a: float, b: float) -> list[tuple[float, float]]:
        """Split [a, b] into lots of 8..32 m with gaps between some of them."""
        rng = self.rng
        out = []
        x = a + float(rng.choice([0.0, 0.0, 1.0, 3.0]))
        while b - x > 6.0:
            w = float(rng.uniform(8.0, 32.0))
            w = min(w, b - x)
            if b - (x + w) < 6.0:
                w = b - x
            if rng.random() > 0.12:  # else an empty lot (a gap, a small car park)
                out.append((x, x + w))
            x += w + float(rng.choice([0.0, 0.0, 0.0, 0.8, 2.0, 4.0]))
        return out

    def block(self, bx0: float, by0: float, bx1: float, by1: float, heights) -> None:
        rng = self.rng
        if rng.random() < 0.08:  # an open block: a park or car park with one small building
            cx, cy = (bx0 + bx1) / 2, (by0 + by1) / 2
            w, d = rng.uniform(8, 16), rng.uniform(8, 14)
            self.building(cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2, "south", (4.0, 9.0))
            return
        W, H = bx1 - bx0, by1 - by0
        dy = min(25.0, H / 2 - 1.0)
        dx = min(25.0, W / 2 - 1.0)
        for side in ("south", "north"):
            for a, b in self.lots(bx0, bx1):
                sb = float(rng.choice([0.0, 0.0, rng.uniform(0.5, 3.0)]))
                depth = float(rng.uniform(0.55, 1.0)) * (dy - sb)
                if side == "south":
                    self.building(a, by0 + sb, b, by0 + sb + depth, side, heights)
                else:
                    self.building(a, by1 - sb - depth, b, by1 - sb, side, heights)
        ya, yb = by0 + dy + 2.0, by1 - dy - 2.0
        if yb - ya > 8.0:
            for side in ("west", "east"):
                for a, b in self.lots(ya, yb):
                    sb = float(rng.choice([0.0, 0.0, rng.uniform(0.5, 3.0)]))
                    depth = float(rng.uniform(0.55, 1.0)) * (dx - sb)
                    if side == "west":
                        self.building(bx0 + sb, a, bx0 + sb + depth, b, side, heights)
                    else:
                        self.building(bx1 - sb - depth, a, bx1 - sb, b, side, heights)

    def vehicle(self, along: str, c: float, a0: float) -> float:
        """A parked vehicle starting at a0 along the street; returns its length."""
        rng = self.rng
        kind = rng.random()
        if kind < 0.75:
            L, W, H = rng.uniform(4.2, 4.9), rng.uniform(1.75, 1.9), rng.uniform(1.45, 1.6)
        elif kind < 0.93:
            L, W, H = rng.uniform(5.0, 5.5), rng.uniform(1.9, 2.0), rng.uniform(1.9, 2.4)
        else:
            L, W, H = rng.uniform(7.0, 9.0), rng.uniform(2.3, 2.5), rng.uniform(2.8, 3.4)
        rgb = _CAR_PALETTE[rng.integers(len(_CAR_PALETTE))] * rng.uniform(0.95, 1.05)
        par = np.zeros(N_PAR)
        par[P_SEED] = float(rng.integers(1, 2**31 - 1))
        par[P_HEIGHT] = H
        obj = self.new_object(VEHICLE, rgb, (0.07, 0.08, 0.10), par)
        if along == "x":
            self.box(obj, a0, c - W / 2, a0 + L, c + W / 2, H)
        else:
            self.box(obj, c - W / 2, a0, c + W / 2, a0 + L, H)
        return float(L)

    def pole(self, x: float, y: float, h: float) -> None:
        par = np.zeros(N_PAR)
        par[P_SEED] = float(self.rng.integers(1, 2**31 - 1))
        par[P_HEIGHT] = h
        obj = self.new_object(POLE, (0.42, 0.43, 0.44), (0.2, 0.2, 0.2), par)
        s = 0.125
        self.box(obj, x - s, y - s, x + s, y + s, h)

    def tree(self, x: float, y: float) -> None:
        rng = self.rng
        par = np.zeros(N_PAR)
        par[P_SEED] = float(rng.integers(1, 2**31 - 1))
        z0 = float(rng.uniform(2.2, 2.8))
        par[P_GF_H] = z0  # where the canopy starts
        top = z0 + float(rng.uniform(2.5, 4.5))
        par[P_HEIGHT] = top
        leaf = np.array([0.20, 0.36, 0.14]) * rng.uniform(0.8, 1.2, 3)
        obj = self.new_object(TREE, leaf, (0.30, 0.22, 0.15), par)
        t = 0.18
        self.box(obj, x - t, y - t, x + t, y + t, z0 + 0.3)
        r = float(rng.uniform(1.2, 1.7))
        self.box(obj, x - r, y - r, x + r, y + r, top, z0)

    def street_side(self, along: str, c_line: float, a: float, b: float) -> None:
        """Parked vehicles and poles along one street segment [a, b] (both sides)."""
        rng = self.rng
        for sign in (-1.0, 1.0):
            p = float(rng.uniform(0.0, 0.6))
            x = a + float(rng.uniform(0.0, 4.0))
            while True:
                L = 0.0
                if rng.random() < p:
                    W_max = 2.5
                    c = c_line + sign * (ROAD_HALF - 0.3 - W_max / 2)
                    if x + 9.0 > b:
                        break
                    L = self.vehicle(along, c, x)
                x += max(L, 5.0) + float(rng.uniform(0.8, 3.0))
                if x > b - 5.0:
                    break
            # street lights on the sidewalk
            x = a + float(rng.uniform(2.0, 15.0))
            c = c_line + sign * (ROAD_HALF + 0.7)
            poles = []
            while x < b - 2.0:
                h = float(rng.uniform(7.0, 9.0))
                self.pole(*((x, c) if along == "x" else (c, x)), h)
                poles.append(x)
                x += float(rng.uniform(25.0, 35.0))
            # a row of street trees on some sides, clear of the lights
            if rng.random() < 0.45:
                c = c_line + sign * (ROAD_HALF + 1.9)
                x = a + float(rng.uniform(1.0, 6.0))
                while x < b - 2.0:
                    if not poles or min(abs(x - q) for q in poles) > 2.5:
                        self.tree(*((x, c) if along == "x" else (c, x)))
                    x += float(rng.uniform(7.0, 12.0))
            # now and then a kiosk or bus shelter at the back of the sidewalk
            if rng.random() < 0.3 and b - a > 20.0:
                L, W = float(rng.uniform(2.5, 4.0)), float(rng.uniform(1.3, 2.0))
                x = float(rng.uniform(a + 2.0, b - 2.0 - L))
                c = c_line + sign * (ROAD_HALF + SIDEWALK - 0.3 - W / 2)
                obj = self.building_style(2.6)
                h = float(rng.uniform(2.4, 2.9))
                if along == "x":
                    self.box(obj, x, c - W / 2, x + L, c + W / 2, h)
                else:
                    self.box(obj, c - W / 2, x, c + W / 2, x + L, h)


def build_world(spec: WorldSpec, seed: int) -> World:
    """Generate a world for ``spec``; deterministic for ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5157]))
    px = rng.uniform(*spec.pitch_x, size=spec.n_x - 1)
    py = rng.uniform(*spec.pitch_y, size=spec.n_y - 1)
    xs = np.concatenate([[0.0], np.cumsum(px)])
    ys = np.concatenate([[0.0], np.cumsum(py)])
    # the route starts half way between intersections (0,0) and (1,0), eastbound, in the right lane
    xs = xs - 0.5 * (xs[0] + xs[1])
    ys = ys + LANE_OFFSET
    X0 = xs[0] - STREET_HALF - spec.outer
    X1 = xs[-1] + STREET_HALF + spec.outer
    Y0 = ys[0] - STREET_HALF - spec.outer
    Y1 = ys[-1] + STREET_HALF + spec.outer
    ex = np.concatenate([[X0 + 0.0], xs, [X1]])
    ey = np.concatenate([[Y0 + 0.0], ys, [Y1]])
    b = _Builder(rng)
    nbx, nby = len(xs) + 1, len(ys) + 1
    block_mat = rng.choice([GRASS, PLAZA, PARKING, GRAVEL], size=(nbx, nby), p=[0.35, 0.3, 0.2, 0.15])
    districts = [(6.0, 18.0), (9.0, 30.0), (14.0, 55.0)]
    for i in range(nbx):
        for j in range(nby):
            bx0 = ex[i] + (STREET_HALF if i > 0 else 0.0)
            bx1 = ex[i + 1] - (STREET_HALF if i < nbx - 1 else 0.0)
            by0 = ey[j] + (STREET_HALF if j > 0 else 0.0)
            by1 = ey[j + 1] - (STREET_HALF if j < nby - 1 else 0.0)
            heights = districts[int(rng.choice(3, p=[0.35, 0.4, 0.25]))]
            b.block(bx0, by0, bx1, by1, heights)
    # parked vehicles and poles on every street segment, away from intersections
    clear = STREET_HALF + 6.0
    for i, x in enumerate(xs):
        stops = np.concatenate([[Y0], ys, [Y1]])
        for k in range(len(stops) - 1):
            a = stops[k] + (clear if k > 0 else 2.0)
            e = stops[k + 1] - (clear if k < len(stops) - 2 else 2.0)
            if e - a > 10.0:
                b.street_side("y", x, a, e)
    for j, y in enumerate(ys):
        stops = np.concatenate([[X0], xs, [X1]])
        for k in range(len(stops) - 1):
            a = stops[k] + (clear if k > 0 else 2.0)
            e = stops[k + 1] - (clear if k < len(stops) - 2 else 2.0)
            if e - a > 10.0:
                b.street_side("x", y, a, e)
    # traffic-light poles at some intersection corners
    for x in xs:
        for y in ys:
            for sx in (-1, 1):
                for sy in (-1, 1):
                    if rng.random() < 0.4:
                        b.pole(x + sx * (ROAD_HALF + 0.9), y + sy * (ROAD_HALF + 0.9),
                               float(rng.uniform(4.5, 6.0)))
    return World(
        xs=xs, ys=ys, bounds=(float(X0), float(X1), float(Y0), float(Y1)),
        boxes=np.asarray(b.boxes, dtype=np.float64).reshape(-1, 6),
        box_obj=np.asarray(b.box_obj, dtype=np.int32),
        obj_class=np.asarray(b.obj_class, dtype=np.int8),
        obj_rgb=np.asarray(b.obj_rgb, dtype=np.float64).reshape(-1, 3),
        obj_rgb2=np.asarray(b.obj_rgb2, dtype=np.float64).reshape(-1, 3),
        obj_par=np.asarray(b.obj_par, dtype=np.float64).reshape(-1, N_PAR),
        block_mat=block_mat.astype(np.int64),
        seed=int(seed),
    )
