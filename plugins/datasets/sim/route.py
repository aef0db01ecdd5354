"""The simulated vehicle's route and its exact motion.

A route is a list of street intersections; it is driven in the right lane, corners are circular
arcs (a tighter radius for right turns), so the path is a sequence of line and arc segments whose
pose and curvature are known in closed form at any arc length ``s``. The speed profile is limited
by a per-street speed, the lateral acceleration in turns and by stops (traffic lights, the end),
and respects acceleration / deceleration limits; ``v^2`` is piecewise linear in ``s``, i.e. the
motion is piecewise constant-acceleration and ``s(t)``, ``v(t)`` are exact at any time.

Wheel travel is exact too: the vehicle frame origin is the rear-axle centre, so the left / right
wheels travel ``s -+ (b / 2) * (heading(s) - heading(0))``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pfslam.plugins.datasets.sim.world import LANE_OFFSET, ROAD_HALF, World

LINE, ARC = 0, 1


@dataclass
class Path2D:
    kind: np.ndarray  # (S,) LINE / ARC
    s0: np.ndarray  # (S,) arc length at the segment start
    length: np.ndarray  # (S,)
    x0: np.ndarray
    y0: np.ndarray
    h0: np.ndarray  # heading at the segment start (continuous, unwrapped)
    k: np.ndarray  # curvature (0 for lines), signed (left > 0)
    s_wp: np.ndarray  # (P,) arc length of each waypoint (corner points projected on the path)

    @property
    def total(self) -> float:
        return float(self.s0[-1] + self.length[-1])

    def eval(self, s: np.ndarray):
        """``(x, y, heading, curvature)`` at arc lengths ``s`` (clamped to the path)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.total)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        ds = s - self.s0[i]
        k = self.k[i]
        h0 = self.h0[i]
        arc = self.kind[i] == ARC
        h = h0 + k * ds
        kk = np.where(arc, k, 1.0)
        x = np.where(arc, self.x0[i] + (np.sin(h) - np.sin(h0)) / kk, self.x0[i] + ds * np.cos(h0))
        y = np.where(arc, self.y0[i] - (np.cos(h) - np.cos(h0)) / kk, self.y0[i] + ds * np.sin(h0))
        return x, y, h, np.where(arc, k, 0.0)


def lane_waypoints(nodes: np.ndarray, offset: float = LANE_OFFSET) -> np.ndarray:
    """Offset a rectilinear polyline of street centre points to the right lane."""
    q = np.asarray(nodes, dtype=np.float64)
    u = np.diff(q, axis=0)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    n = np.stack([u[:, 1], -u[:, 0]], axis=1)  # right normals
    p = q.copy()
    p[0] += offset * n[0]
    p[-1] += offset * n[-1]
    for i in range(1, len(q) - 1):
        a, b = n[i - 1], n[i]
        p[i] += offset * (a + b) / (1.0 + float(a @ b))
    return p


def build_path(waypoints: np.ndarray, r_left: float, r_right: float) -> Path2D:
    """Lines between waypoints with circular fillets of radius ``r_left`` / ``r_right`` at turns."""
    p = np.asarray(waypoints, dtype=np.float64)
    u = np.diff(p, axis=0)
    seg_len = np.linalg.norm(u, axis=1)
    if np.any(seg_len <= 0):
        raise ValueError("route has repeated waypoints")
    u /= seg_len[:, None]
    kinds, s0s, lens, x0s, y0s, h0s, ks = [], [], [], [], [], [], []
    s = 0.0
    h = float(np.arctan2(u[0, 1], u[0, 0]))
    pos = p[0].copy()
    s_wp = [0.0]

    def add(kind, length, k):
        nonlocal s, h, pos
        kinds.append(kind)
        s0s.append(s)
        lens.append(length)
        x0s.append(pos[0])
        y0s.append(pos[1])
        h0s.append(h)
        ks.append(k)
        if kind == LINE:
            pos = pos + length * np.array([np.cos(h), np.sin(h)])
        else:
            h1 = h + k * length
            pos = pos + np.array([(np.sin(h1) - np.sin(h)) / k, -(np.cos(h1) - np.cos(h)) / k])
            h = h1
        s += length

    for i in range(1, len(p) - 1):
        cross = u[i - 1, 0] * u[i, 1] - u[i - 1, 1] * u[i, 0]
        dot = float(u[i - 1] @ u[i])
        phi = float(np.arctan2(cross, dot))
        if abs(phi) < 1e-9:
            line = float(np.linalg.norm(p[i] - pos))
            if line > 0:
                add(LINE, line, 0.0)
            s_wp.append(s)
            continue
        if abs(phi) > np.pi * 0.99:
            raise ValueError("route makes a U-turn")
        r = r_left if phi > 0 else r_right
        tl = r * np.tan(abs(phi) / 2)
        line = float(np.linalg.norm(p[i] - pos)) - tl
        if line < -1e-9:
            raise ValueError("route segment too short for its corner radius")
        if line > 0:
            add(LINE, line, 0.0)
        s_wp.append(s + tl)
        add(ARC, r * abs(phi), float(np.sign(phi) / r))
    line = float(np.linalg.norm(p[-1] - pos))
    if line > 0:
        add(LINE, line, 0.0)
    s_wp.append(s)
    a = lambda v, dt=np.float64: np.asarray(v, dtype=dt)  # noqa: E731
    return Path2D(a(kinds, np.int8), a(s0s), a(lens), a(x0s), a(y0s), a(h0s), a(ks), a(s_wp))


@dataclass(frozen=True)
class Driving:
    """Driver limits (SI units)."""

    a_lat: float = 1.8  # max lateral acceleration in turns
    a_acc: float = 1.1  # max acceleration
    a_dec: float = 1.4  # max (comfortable) deceleration
    ds: float = 0.25  # arc-length grid of the profile
    r_left: float = 11.0
    r_right: float = 7.0


@dataclass
class Motion:
    """The exact motion along a path: ``pose(t)``, wheel travel, speed; ``t`` in seconds from start."""

    path: Path2D
    s_nodes: np.ndarray  # (K,) profile grid
    v_nodes: np.ndarray  # (K,) speed at the grid nodes
    t_arr: np.ndarray  # (K,) arrival time at each node
    t_dep: np.ndarray  # (K,) departure time (arrival + dwell)
    duration: float  # seconds of data to produce
    stops: list[tuple[float, float]] = field(default_factory=list)

    def s_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and speed at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)
        k = np.clip(np.searchsorted(self.t_arr, t, side="right") - 1, 0, len(self.t_arr) - 1)
        last = len(self.s_nodes) - 1
        kn = np.minimum(k + 1, last)
        ds = self.s_nodes[kn] - self.s_nodes[k]
        v0 = self.v_nodes[k]
        v1 = self.v_nodes[kn]
        with np.errstate(divide="ignore", invalid="ignore"):
            acc = np.where(ds > 0, (v1 * v1 - v0 * v0) / (2.0 * np.where(ds > 0, ds, 1.0)), 0.0)
        cell_t = np.where(ds > 0, 2.0 * ds / np.maximum(v0 + v1, 1e-12), 0.0)
        tau = np.clip(t - self.t_dep[k], 0.0, cell_t)
        s = self.s_nodes[k] + v0 * tau + 0.5 * acc * tau * tau
        v = np.where(t - self.t_dep[k] > 0, v0 + acc * tau, 0.0)
        at_end = (k == last)
        s = np.where(at_end, self.s_nodes[last], np.minimum(s, self.s_nodes[kn]))
        v = np.where(at_end, 0.0, v)
        return s, v

    def pose(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) x, y, yaw (yaw continuous, not wrapped)."""
        s, _ = self.s_at(t)
        x, y, h, _ = self.path.eval(s)
        return np.stack([x, y, h], axis=1)

    def heading(self, t: np.ndarray) -> np.ndarray:
        s, _ = self.s_at(t)
        return self.path.eval(s)[2]

    def wheel_travel(self, t: np.ndarray, wheel_base: float) -> tuple[np.ndarray, np.ndarray]:
        """Distance travelled by the left and right wheels since the start (m)."""
        s, _ = self.s_at(t)
        h = self.path.eval(s)[2]
        dh = h - self.path.h0[0]
        return s - 0.5 * wheel_base * dh, s + 0.5 * wheel_base * dh


def plan_motion(path: Path2D, vmax_seg: np.ndarray, stops: list[tuple[float, float]],
                drive: Driving, *, v_start: float, stop_at_end: bool, end_dwell: float,
                duration: float | None) -> Motion:
    """Speed profile along ``path``: ``vmax_seg[i]`` applies between waypoints i and i+1;
    ``stops`` are (arc length, dwell seconds)."""
    total = path.total
    n = int(np.ceil(total / drive.ds))
    s_nodes = np.linspace(0.0, total, n + 1)
    _, _, _, kap = path.eval(s_nodes)
    seg = np.clip(np.searchsorted(path.s_wp, s_nodes, side="right") - 1, 0, len(vmax_seg) - 1)
    vlim = np.asarray(vmax_seg, dtype=np.float64)[seg]
    with np.errstate(divide="ignore"):
        vlim = np.minimum(vlim, np.sqrt(drive.a_lat / np.maximum(np.abs(kap), 1e-12)))
    dwell = np.zeros(n + 1)
    for s_stop, d in stops:
        k = int(np.clip(round(s_stop / drive.ds), 1, n - 1))
        vlim[k] = 0.0
        dwell[k] += d
    if stop_at_end:
        vlim[-1] = 0.0
        dwell[-1] += end_dwell
    v = vlim.copy()
    v[0] = min(v_start, vlim[0])
    dsn = np.diff(s_nodes)
    for k in range(1, n + 1):
        v[k] = min(v[k], np.sqrt(v[k - 1] ** 2 + 2 * drive.a_acc * dsn[k - 1]))
    for k in range(n - 1, -1, -1):
        v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * drive.a_dec * dsn[k]))
    if v[0] < v_start - 1e-9 and v_start > 0:
        raise ValueError("initial speed too high for the first corner")
    cell = 2.0 * dsn / np.maximum(v[:-1] + v[1:], 1e-12)
    t_arr = np.empty(n + 1)
    t_dep = np.empty(n + 1)
    t_arr[0] = 0.0
    t_dep[0] = dwell[0]
    for k in range(1, n + 1):
        t_arr[k] = t_dep[k - 1] + cell[k - 1]
        t_dep[k] = t_arr[k] + dwell[k]
    if duration is None:
        duration = float(t_dep[-1])
    return Motion(path, s_nodes, v, t_arr, t_dep, float(duration), list(stops))


# --------------------------------------------------------------------------- routes on a world


def grid_route(world: World, nodes: list[tuple[int, int]], *, start_mid: bool = True,
               end_mid: bool = False) -> np.ndarray:
    """Street-centre polyline through intersections ``nodes``; optionally starting / ending half
    way along the first / last street segment."""
    pts = [world.node(i, j) for i, j in nodes]
    if start_mid:
        pts[0] = 0.5 * (pts[0] + pts[1])
    if end_mid:
        pts[-1] = 0.5 * (pts[-2] + pts[-1])
    return np.asarray(pts)


def random_walk(n_x: int, n_y: int, length: float, world: World, rng: np.random.Generator,
                start: tuple[int, int] = (0, 0)) -> list[tuple[int, int]]:
    """Intersections visited by a random drive (straight 50 %, left / right 25 %, no U-turns)
    until at least ``length`` metres of street."""
    nodes = [start, (start[0] + 1, start[1])]
    total = 0.5 * float(world.xs[start[0] + 1] - world.xs[start[0]])
    while total < length:
        (i0, j0), (i1, j1) = nodes[-2], nodes[-1]
        d = (int(np.sign(i1 - i0)), int(np.sign(j1 - j0)))
        options = [(d, 0.5), ((-d[1], d[0]), 0.25), ((d[1], -d[0]), 0.25)]  # straight, left, right
        valid = [(o, w) for o, w in options
                 if 0 <= i1 + o[0] < n_x and 0 <= j1 + o[1] < n_y]
        w = np.array([v[1] for v in valid])
        o = valid[int(rng.choice(len(valid), p=w / w.sum()))][0]
        nxt = (i1 + o[0], j1 + o[1])
        total += float(np.hypot(world.xs[nxt[0]] - world.xs[i1], world.ys[nxt[1]] - world.ys[j1]))
        nodes.append(nxt)
    return nodes


def stop_before(path: Path2D, waypoint: int) -> float:
    """Arc length where the rear axle is when the front bumper is at the stop line of a waypoint."""
    return float(path.s_wp[waypoint] - (ROAD_HALF + 4.4 + 3.7))
