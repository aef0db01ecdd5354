"""Contract checks for plugin authors: call them from your own tests.

    from pfslam.testing import check_component
    def test_my_resampler():
        check_component("resampler", MyResampler)

Each check builds the component from its default params (or ``params``), drives it on small
synthetic inputs and raises ``AssertionError`` with a message that says what broke. The built-in
components pass all of them (tests/framework/test_testing.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pfslam.types import (
    Calibration,
    EncoderModel,
    EncoderStream,
    Extrinsic,
    FogStream,
    GridGeometry,
    LidarModel,
    LidarStream,
    MapView,
    Scan,
    Sequence,
    StereoResult,
    Trajectory,
)

# --------------------------------------------------------------------------- synthetic data

BOX_WORLD = {
    # axis-aligned boxes (xmin, ymin, xmax, ymax): the room's four walls and some pillars
    "boxes": [(-25.0, -20.0, 25.0, -19.0), (-25.0, 19.0, 25.0, 20.0), (-25.0, -20.0, -24.0, 20.0),
              (24.0, -20.0, 25.0, 20.0), (-12.0, -4.0, -9.0, -1.0), (9.0, 5.0, 11.0, 9.0),
              (-2.0, 10.0, 1.0, 12.0), (10.0, -12.0, 13.0, -10.0), (-17.0, 8.0, -15.0, 10.0)],
}


def raycast_boxes(origin: np.ndarray, dirs: np.ndarray, boxes, max_range: float) -> np.ndarray:
    """Distance along unit ``dirs`` (B, 2) from ``origin`` (2,) to the nearest box; 0 = no hit."""
    best = np.full(dirs.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        for (x0, y0, x1, y1) in boxes:
            tx0 = (x0 - origin[0]) * inv[:, 0]
            tx1 = (x1 - origin[0]) * inv[:, 0]
            ty0 = (y0 - origin[1]) * inv[:, 1]
            ty1 = (y1 - origin[1]) * inv[:, 1]
            tmin = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
            tmax = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
            hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin > 0)
            best = np.where(hit & (tmin < best), tmin, best)
    best[~np.isfinite(best) | (best > max_range)] = 0.0
    return best


def box_sequence(n_scans: int = 200, *, seed: int = 0, rate_hz: float = 10.0, radius: float = 8.0,
                 speed: float = 2.0, range_sigma: float = 0.0, n_beams: int = 181) -> Sequence:
    """A small, exact data set: a vehicle circles in a room with pillars; encoders, FOG, 2D lidar.

    Ground truth is exact; with ``range_sigma=0`` the ranges are too. The lidar is level and
    mounted 0.3 m ahead of the vehicle origin at 1 m height. Useful to test components and the
    runner without the simulator.
    """
    rng = np.random.default_rng(seed)
    enc = EncoderModel(resolution=4096, d_left=0.62, d_right=0.62, wheel_base=1.5)
    lidar = LidarModel.from_fov(-90.0, 180.0 / (n_beams - 1), n_beams, max_range=40.0)
    calib = Calibration(vehicle_from_lidar=Extrinsic(np.eye(3), np.array([0.3, 0.0, 1.0])),
                        lidar=lidar, encoder=enc, vehicle_from_fog=Extrinsic.identity())
    dt = 1.0 / rate_hz
    omega = speed / radius
    # motion samples at 10x the lidar rate
    sub = 10
    m = n_scans * sub + 1
    ts = np.arange(m) * (dt / sub)
    yaw = omega * ts
    poses = np.stack([radius * np.sin(yaw), radius - radius * np.cos(yaw) - 8.0, yaw], -1)
    # wheels: arc length of each wheel
    s = speed * ts
    s_l = s - omega * ts * enc.wheel_base / 2
    s_r = s + omega * ts * enc.wheel_base / 2
    mpt_l, mpt_r = enc.metres_per_tick()
    ticks = np.stack([np.floor(s_l / mpt_l), np.floor(s_r / mpt_r)], -1).astype(np.int64)
    t_ns = (1_000_000_000 + np.round(ts * 1e9)).astype(np.int64)
    fog = FogStream(t=t_ns[1:], delta=np.stack([np.zeros(m - 1), np.zeros(m - 1), np.diff(yaw)], -1))
    scan_idx = np.arange(0, m, sub)[:n_scans]
    ranges = np.zeros((n_scans, n_beams), dtype=np.float32)
    for i, j in enumerate(scan_idx):
        x, y, th = poses[j]
        o = np.array([x + 0.3 * np.cos(th), y + 0.3 * np.sin(th)])
        a = lidar.angles + th
        r = raycast_boxes(o, np.stack([np.cos(a), np.sin(a)], -1), BOX_WORLD["boxes"], lidar.max_range)
        if range_sigma > 0:
            r = np.where(r > 0, r + rng.normal(0, range_sigma, r.shape), 0.0)
        ranges[i] = r
    ref = Trajectory(t=t_ns.copy(), poses=poses.copy())
    return Sequence(name="box", calibration=calib,
                    lidar=LidarStream(t=t_ns[scan_idx], ranges=ranges),
                    encoder=EncoderStream(t=t_ns, ticks=ticks), fog=fog, reference=ref)


def box_scan(pose: np.ndarray, calib: Calibration | None = None) -> Scan:
    """One exact scan of the box world from ``pose`` in the vehicle frame (for observation checks)."""
    seq = box_sequence(1) if calib is None else None
    calib = calib or seq.calibration
    lidar = calib.lidar
    x, y, th = pose
    o = np.array([x + 0.3 * np.cos(th), y + 0.3 * np.sin(th)])
    a = lidar.angles + th
    r = raycast_boxes(o, np.stack([np.cos(a), np.sin(a)], -1), BOX_WORLD["boxes"], lidar.max_range)
    v = r > 0
    pts = np.stack([0.3 + r[v] * np.cos(lidar.angles[v]), r[v] * np.sin(lidar.angles[v])], -1)
    return Scan(t=0, points=np.ascontiguousarray(pts), origin=np.array([0.3, 0.0]),
                free=np.empty((0, 2)))


def box_map_view(resolution: float = 0.1) -> MapView:
    """The true occupancy bitmap of the box world."""
    geo = GridGeometry(-30.0, -25.0, resolution, (int(50 / resolution), int(60 / resolution)))
    occ = np.zeros(geo.shape, dtype=np.uint8)
    for (x0, y0, x1, y1) in BOX_WORLD["boxes"]:
        r0, c0 = geo.cell_of(np.array([x0, y0]))
        r1, c1 = geo.cell_of(np.array([x1, y1]))
        occ[r0:r1 + 1, c0:c1 + 1] = 1
    return MapView(geometry=geo, occupied=occ)


# --------------------------------------------------------------------------- checks


def build(role: str, cls: type, params: dict[str, Any] | None = None, seed: int = 0):
    p = cls.Params.model_validate(params or {})
    assert p.model_config.get("extra") == "forbid", f"{cls.__name__}.Params must forbid extra keys"
    try:
        cls.Params.model_validate({**(params or {}), "__not_a_param__": 1})
    except Exception:
        pass
    else:  # pragma: no cover
        raise AssertionError(f"{cls.__name__}.Params accepted an unknown key")
    assert isinstance(getattr(cls, "name", None), str) and cls.name, f"{cls.__name__} needs a name"
    return cls(p, rng=np.random.default_rng(seed))


def check_resampler(cls: type, params: dict[str, Any] | None = None) -> None:
    rng = np.random.default_rng(1)
    for n in (1, 2, 17, 200):
        w = rng.random(n) ** 4
        w /= w.sum()
        a = build("resampler", cls, params, seed=3)
        b = build("resampler", cls, params, seed=3)
        ia, ib = np.asarray(a.indices(w)), np.asarray(b.indices(w))
        assert ia.shape == (n,), f"{cls.name}: indices shape {ia.shape}, expected ({n},)"
        assert ia.dtype.kind in "iu", f"{cls.name}: indices must be integers, got {ia.dtype}"
        assert ia.min() >= 0 and ia.max() < n, f"{cls.name}: index out of range [0, {n})"
        assert np.array_equal(ia, ib), f"{cls.name}: not deterministic for a seed"
        assert isinstance(a.should_resample(w), (bool, np.bool_))
    # a degenerate weight vector must always pick the one particle with all the weight
    w = np.zeros(10)
    w[7] = 1.0
    r = build("resampler", cls, params)
    if r.should_resample(w):
        assert np.all(np.asarray(r.indices(w)) == 7), f"{cls.name}: must pick the only weighted particle"


def check_motion(cls: type, params: dict[str, Any] | None = None, sequence: Sequence | None = None) -> None:
    seq = sequence or box_sequence(30)
    times = seq.lidar.t
    for n in (1, 64):
        m = build("motion", cls, params, seed=5)
        m.bind(seq, times)
        poses = np.zeros((n, 3))
        before = poses.copy()
        for k in range(1, len(times)):
            m.predict(poses, k)
        assert poses.shape == (n, 3), f"{cls.name}: predict changed the shape to {poses.shape}"
        assert np.all(np.isfinite(poses)), f"{cls.name}: non-finite poses"
        assert not np.array_equal(poses, before), f"{cls.name}: predict did not move the particles"
    a, b = build("motion", cls, params, seed=9), build("motion", cls, params, seed=9)
    a.bind(seq, times)
    b.bind(seq, times)
    pa, pb = np.zeros((8, 3)), np.zeros((8, 3))
    for k in range(1, len(times)):
        a.predict(pa, k)
        b.predict(pb, k)
    assert np.array_equal(pa, pb), f"{cls.name}: not deterministic for a seed"


def check_observation(cls: type, params: dict[str, Any] | None = None) -> None:
    view = box_map_view(0.1)
    true = np.array([0.0, -8.0, 0.3])
    scan = box_scan(true)
    obs = build("observation", cls, params)
    poses = np.array([true, true + [2.0, -1.5, 0.0], true + [0.0, 0.0, 0.6]])
    lw = np.full(3, -np.log(3))
    poses_in = poses.copy()
    obs.update(poses, lw, scan, view)
    assert poses.shape == (3, 3) and lw.shape == (3,), f"{cls.name}: changed array shapes"
    assert np.all(np.isfinite(lw)) and np.all(np.isfinite(poses)), f"{cls.name}: non-finite output"
    if not np.array_equal(lw, np.full(3, -np.log(3))):  # a weighting model (not the `none` one)
        assert lw[0] > lw[1] and lw[0] > lw[2], f"{cls.name}: the true pose must weigh most: {lw}"
        assert np.linalg.norm(poses[0, :2] - poses_in[0, :2]) <= 0.2, f"{cls.name}: moved the true pose"
    empty = MapView(geometry=view.geometry, occupied=np.zeros_like(view.occupied), empty=True)
    lw2 = np.zeros(3)
    p2 = poses_in.copy()
    obs.update(p2, lw2, scan, empty)
    assert np.all(np.isfinite(lw2)), f"{cls.name}: non-finite weights on an empty map"


def check_mapper(cls: type, params: dict[str, Any] | None = None) -> None:
    m = build("mapper", cls, params)
    assert m.view().empty, f"{cls.name}: a new map's view must be empty"
    pose = np.array([0.0, -8.0, 0.3])
    scan = box_scan(pose)
    m.update(pose, scan)
    v = m.view()
    assert v.occupied.dtype == np.uint8 and v.occupied.ndim == 2, f"{cls.name}: view must be a uint8 bitmap"
    assert not v.empty and v.occupied.any(), f"{cls.name}: nothing occupied after a scan"
    g = m.grid()
    world = np.array([[0.0, -8.0]])  # the vehicle's own cell was passed through or untouched: not occupied
    rc = g.geometry.cell_of(world)[0]
    assert g.log_odds[rc[0], rc[1]] <= 0, f"{cls.name}: the sensor cell became occupied"
    # endpoints land in occupied cells
    c, s = np.cos(pose[2]), np.sin(pose[2])
    ends = scan.points @ np.array([[c, s], [-s, c]]) + pose[:2]
    erc = g.geometry.cell_of(ends)
    ok = (erc[:, 0] >= 0) & (erc[:, 0] < g.geometry.shape[0]) & (erc[:, 1] >= 0) & (erc[:, 1] < g.geometry.shape[1])
    assert ok.all(), f"{cls.name}: grid() does not cover the scan endpoints"
    # every endpoint lies on or next to an occupied cell, and most on one: the rays of
    # neighbouring beams that graze a wall may clear an endpoint's own cell (the contract does not
    # prescribe an update order within a scan), the more often the finer the cells
    occ = g.log_odds > 0
    near = np.zeros(len(erc), dtype=bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr = np.clip(erc[:, 0] + dr, 0, occ.shape[0] - 1)
            cc = np.clip(erc[:, 1] + dc, 0, occ.shape[1] - 1)
            near |= occ[rr, cc]
    assert near.all(), f"{cls.name}: {np.count_nonzero(~near)} endpoints have no occupied cell within one cell"
    frac = np.mean(occ[erc[:, 0], erc[:, 1]])
    assert frac > 0.5, f"{cls.name}: only {frac:.0%} of endpoints are occupied"
    state = m.state_dict()
    m2 = build("mapper", cls, params)
    m2.load_state_dict(state)
    assert np.array_equal(m2.grid().log_odds, g.log_odds), f"{cls.name}: state_dict round trip differs"
    if getattr(cls, "per_particle", False):
        check_per_particle_mapper(cls, params)


def check_per_particle_mapper(cls: type, params: dict[str, Any] | None = None) -> None:
    """The members of a mapper with ``per_particle = True``: each particle's map is its own
    (a write to one after resampling leaves its copies alone), views crop a particle's map,
    and ``particle_path`` follows the resampled ancestry."""
    m = build("mapper", cls, params)
    poses = np.array([[0.0, -8.0, 0.3], [0.5, -8.0, 0.3], [0.0, -7.5, 0.2]])
    m.update_particles(poses, box_scan(poses[0]), 0)
    m.resampled(np.array([1, 1, 2]))  # particles 0 and 1 now hold particle 1's map
    v0, v1 = m.view_of(0).occupied.copy(), m.view_of(1).occupied.copy()
    assert np.array_equal(v0, v1), f"{cls.name}: two copies of one particle differ after resampling"
    moved = np.array([[0.0, -8.0, 0.3], [4.0, -2.0, 1.5], [0.0, -7.5, 0.2]])
    m.update_particles(moved, box_scan(moved[1]), 1)
    assert not np.array_equal(m.view_of(1).occupied, v1), f"{cls.name}: a write changed nothing"
    assert not np.array_equal(m.view_of(0).occupied, m.view_of(1).occupied), \
        f"{cls.name}: a write to particle 1 also changed particle 0"
    box = (-5.0, -12.0, 5.0, -4.0)
    crop = m.view_of(2, box)
    g = crop.geometry
    assert g.x0 <= box[0] and g.y0 <= box[1] and g.x0 + g.shape[1] * g.resolution >= box[2] \
        and g.y0 + g.shape[0] * g.resolution >= box[3], f"{cls.name}: view_of(i, box) misses the box"
    path = np.asarray(m.particle_path())
    assert path.shape == (2, 3), f"{cls.name}: particle_path() shape {path.shape}, expected (2, 3)"
    assert np.allclose(path, [poses[1], moved[1]]), f"{cls.name}: particle_path() ignores the ancestry"


def check_dataset(obj: Any) -> Sequence:
    """Load a built dataset component and check the Sequence invariants."""
    seq = obj.load()
    assert isinstance(seq, Sequence), "load() must return a pfslam.types.Sequence"
    lid = seq.lidar
    assert lid.t.dtype == np.int64 and lid.t.ndim == 1, "lidar.t must be int64 ns"
    assert np.all(np.diff(lid.t) > 0), "lidar time stamps must increase strictly"
    assert lid.ranges.shape == (len(lid.t), seq.calibration.lidar.n_beams), "ranges shape != (scans, beams)"
    for name in ("encoder", "fog", "odometry"):
        st = getattr(seq, name)
        if st is not None:
            assert st.t.dtype == np.int64 and np.all(np.diff(st.t) > 0), f"{name}.t must increase strictly"
    R = seq.calibration.vehicle_from_lidar.R
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-4), "vehicle_from_lidar.R is not a rotation"
    return seq


def check_stereo(obj: Any, rig) -> StereoResult:
    """Run a built stereo component on a synthetic textured plane pair and check the result."""
    h, w = rig.left.height, rig.left.width
    rng = np.random.default_rng(0)
    tex = (rng.random((h, w + 64)) * 255).astype(np.uint8)
    d = 20
    # a fronto-parallel plane at disparity d: x_right = x_left - d
    left = np.ascontiguousarray(tex[:, :w])
    right = np.ascontiguousarray(tex[:, d:d + w])
    res = obj.compute(np.dstack([left] * 3), np.dstack([right] * 3), rig)
    assert isinstance(res, StereoResult), "compute() must return a StereoResult"
    assert res.points.ndim == 2 and res.points.shape[1] == 3
    assert res.colors.shape == res.points.shape and res.colors.dtype == np.uint8
    assert np.all(np.isfinite(res.points)), "points must be finite (mask invalid disparities)"
    if res.disparity is not None:
        med = float(np.nanmedian(res.disparity))
        assert abs(med - d) < 1.0, f"median disparity {med:.2f} px, expected {d} px"
    return res


def check_texture(cls: type, params: dict[str, Any] | None = None) -> None:
    p = build("texture", cls, params)
    geo = GridGeometry(0.0, 0.0, 0.5, (20, 20))
    p.begin(geo)
    pts = np.array([[1.2, 1.2, 0.0], [7.3, 2.1, 0.05], [3.0, 3.0, 5.0]])
    cols = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], dtype=np.uint8)
    p.add_frame(pts, cols, np.zeros(3))
    tex, count, g = p.result()
    # the painter may keep cells of its own size (``g``): check the cells of the points through it
    h, w = g.shape
    assert tex.shape == (3, h, w) and tex.dtype == np.uint8, "texture must be (3, H, W) uint8"
    assert count.shape == (h, w)
    on_ground, above = g.cell_of(pts[:, :2])[[0, 2]]
    assert tuple(tex[:, on_ground[0], on_ground[1]]) == (255, 0, 0), "a ground point must paint its cell"
    assert count[above[0], above[1]] == 0, "a point far above the ground must not paint"


CHECKS = {
    "resampler": check_resampler,
    "motion": check_motion,
    "observation": check_observation,
    "mapper": check_mapper,
    "texture": check_texture,
}


def check_component(role: str, cls: type, params: dict[str, Any] | None = None) -> None:
    """Run the contract checks of ``role`` on ``cls`` (datasets/stereo: see check_dataset/check_stereo)."""
    if role not in CHECKS:
        raise ValueError(f"no class-level check for role {role!r}; use check_dataset / check_stereo")
    CHECKS[role](cls, params)
