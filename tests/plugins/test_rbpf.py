"""The Rao-Blackwellized mapper: copy-on-write isolation, reference counts, ancestry, kernels
against numpy references, checkpoints and the filter's per-particle path."""

from __future__ import annotations

import copy

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pfslam import testing
from pfslam.errors import ConfigError, PluginError
from pfslam.guards import MAX_MEMORY_ENV, ResourceError
from pfslam.plugins.mapping.rbpf import RbpfMapper
from pfslam.types import Scan
from pfslam.plugins.mapping.rbpf_kernels import (COPIES, HIGH, LIVE, N_FREE, crop, retable,
                                                 tiles_needed)
from pfslam.plugins.observation.kernels import buffer_width, candidate_ranks, correlate_serial
from pfslam.plugins.observation.tilematch import crop_read
from tests.plugins.test_mapping import ReferenceMap, random_scan

N = 4


def make(n: int = N, **kw) -> RbpfMapper:
    kw = {"resolution": 0.1, "tile_size": 8, "margin_tiles": 2, **kw}
    m = RbpfMapper(RbpfMapper.Params(**kw), rng=np.random.default_rng(0))
    m._set_particles(n)
    return m


def dense(grid, box) -> np.ndarray:
    """A grid's log-odds on the global cell box (r0, c0, h, w), zero outside the grid."""
    r0, c0, h, w = box
    res = grid.geometry.resolution
    gr0, gc0 = round(grid.geometry.y0 / res), round(grid.geometry.x0 / res)
    out = np.zeros((h, w), dtype=np.float32)
    gh, gw = grid.log_odds.shape
    a0, b0 = max(r0, gr0), max(c0, gc0)
    a1, b1 = min(r0 + h, gr0 + gh), min(c0 + w, gc0 + gw)
    if a1 > a0 and b1 > b0:
        out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = grid.log_odds[a0 - gr0:a1 - gr0, b0 - gc0:b1 - gc0]
    return out


def ref_dense(ref: ReferenceMap, box) -> np.ndarray:
    r0, c0, h, w = box
    out = np.zeros((h, w), dtype=np.float32)
    for (r, c), v in ref.cells.items():
        if r0 <= r < r0 + h and c0 <= c < c0 + w:
            out[r - r0, c - c0] = v
    return out


def check_counts(m: RbpfMapper) -> None:
    """Every tile's count equals the tables holding it; live + free = slots ever used."""
    high = int(m.meta[HIGH])
    held = np.bincount(m.tables[m.tables >= 0].ravel(), minlength=high)[:high]
    np.testing.assert_array_equal(m.refcount[:high], held)
    assert int(m.meta[LIVE]) == int(np.count_nonzero(held))
    free = m.free[:int(m.meta[N_FREE])]
    assert len(set(free.tolist())) == free.size and np.all(held[free] == 0)
    assert free.size + int(m.meta[LIVE]) == high


BOX = (-90, -90, 180, 180)  # global cells covering every random scan below (|x|, |y| < 9 m)

ops = st.lists(st.one_of(
    st.tuples(st.just("resample"), st.lists(st.integers(0, N - 1), min_size=N, max_size=N)),
    st.tuples(st.just("write"), st.integers(0, N - 1), st.integers(0, 2 ** 16)),
), min_size=1, max_size=25)


@settings(max_examples=40, deadline=None)
@given(ops)
def test_copy_on_write_isolation_after_any_resamples(sequence):
    """Each particle's map equals an independent reference map that saw the same writes and was
    copied at every resampling: a write to one particle never changes another's map."""
    m = make()
    refs = [ReferenceMap(m.params) for _ in range(N)]
    for op in sequence:
        if op[0] == "resample":
            idx = np.array(op[1], dtype=np.int64)
            m.resampled(idx)
            refs = [copy.deepcopy(refs[j]) for j in idx]
        else:
            _, i, seed = op
            rng = np.random.default_rng(seed)
            pose = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3)])
            sc = random_scan(rng, k=12, f=3, rmax=5.0)
            before = [dense(m.grid_of(j), BOX) for j in range(N)]
            m.update_one(i, pose, sc)
            refs[i].update(pose, sc)
            for j in range(N):
                if j != i:
                    np.testing.assert_array_equal(dense(m.grid_of(j), BOX), before[j])
        check_counts(m)
    for j in range(N):
        np.testing.assert_array_equal(dense(m.grid_of(j), BOX), ref_dense(refs[j], BOX))
        view = m.view_of(j)
        if not view.empty:
            g = view.geometry
            full = dense(m.grid_of(j), (round(g.y0 / 0.1), round(g.x0 / 0.1), *g.shape))
            np.testing.assert_array_equal(view.occupied, (full > 0).astype(np.uint8))
    m.release()
    check_counts(m)
    assert m.live_tiles == 0 and not m.refcount.any()


def test_reference_counts_return_to_zero_as_particles_die():
    m = make(6)
    rng = np.random.default_rng(1)
    for k in range(8):
        poses = rng.uniform(-2, 2, (6, 3))
        m.update_particles(poses, random_scan(rng, k=20, f=2, rmax=6.0), 0)
        m.resampled(rng.integers(0, 6, 6))
        check_counts(m)
    assert m.memory()["distinct_tiles"] <= m.memory()["table_tiles"]
    m.resampled(np.zeros(6, dtype=np.int64))  # every particle takes particle 0's map
    check_counts(m)
    assert m.live_tiles == int(np.count_nonzero(m.tables[0] >= 0))
    assert m.memory()["sharing"] == pytest.approx(6.0)
    m.release()
    assert m.live_tiles == 0 and not m.refcount.any()
    assert int(m.meta[N_FREE]) == int(m.meta[HIGH])


def test_a_shared_tile_is_copied_only_when_a_cell_of_it_changes():
    """Rays through cells already at their clamps leave the tiles they cross shared; the first
    cell that changes copies its tile, and only that tile."""
    m = make(3)
    # a ring of endpoints 0.6 m apart and no-return rays between them: no ray crosses an
    # endpoint's cell, so repeating the scan reaches a fixed point
    a = np.radians(np.arange(0.0, 360.0, 12.0))
    sc = Scan(t=0, points=3.0 * np.stack([np.cos(a), np.sin(a)], 1), origin=np.zeros(2),
              free=4.0 * np.stack([np.cos(a[::6] + 0.1), np.sin(a[::6] + 0.1)], 1))
    pose = np.array([0.3, -0.2, 0.4])
    for _ in range(12):  # every cell the scan touches reaches clip_min or clip_max
        m.update_one(0, pose, sc)
    m.resampled(np.array([0, 0, 0]))
    copies, live = int(m.meta[COPIES]), m.live_tiles
    m.update_one(1, pose, sc)
    assert int(m.meta[COPIES]) == copies and m.live_tiles == live
    np.testing.assert_array_equal(m.tables[1], m.tables[0])
    # one new endpoint inside the scanned area: its tile (and those its ray changes) is copied
    inner = Scan(t=0, points=np.array([[0.25, 0.05]]), origin=sc.origin, free=np.zeros((0, 2)))
    before = m.grid_of(0).log_odds.copy()
    m.update_one(1, pose, inner)
    changed = m.tables[1] != m.tables[0]
    assert 1 <= np.count_nonzero(changed) == int(m.meta[COPIES]) - copies
    np.testing.assert_array_equal(m.grid_of(0).log_odds, before)
    np.testing.assert_array_equal(m.grid_of(2).log_odds, before)
    assert not np.array_equal(m.grid_of(1).log_odds, before)
    check_counts(m)


def test_ancestry_reconstructs_the_best_particles_path():
    """The path read back from the parent table equals N full trajectories carried along."""
    n, rng = 5, np.random.default_rng(2)
    m = make(n)
    full = [[] for _ in range(n)]
    sc = random_scan(rng, k=5, f=0, rmax=2.0)
    for k in range(30):
        if k and rng.random() < 0.5:
            idx = rng.integers(0, n, n)
            m.resampled(idx)
            full = [list(full[j]) for j in idx]
        if k % 7 == 3:  # two resamplings between two scans compose
            idx = rng.integers(0, n, n)
            m.resampled(idx)
            full = [list(full[j]) for j in idx]
        poses = rng.uniform(-1, 1, (n, 3))
        for i in range(n):
            full[i].append(poses[i].copy())
        best = int(rng.integers(0, n))
        m.update_particles(poses, sc, best)
        np.testing.assert_array_equal(m.particle_path(), np.array(full[best]))


def test_state_round_trip_continues_identically():
    rng = np.random.default_rng(3)
    m = make(3)
    for _ in range(5):
        m.update_particles(rng.uniform(-2, 2, (3, 3)), random_scan(rng, k=15, f=2, rmax=5.0), 1)
        m.resampled(rng.integers(0, 3, 3))
    m2 = make(1)
    m2.load_state_dict(m.state_dict())
    check_counts(m2)
    for mm in (m, m2):
        r = np.random.default_rng(9)
        mm.update_particles(r.uniform(-2, 2, (3, 3)), random_scan(r, k=15, f=2, rmax=5.0), 2)
    for j in range(3):
        np.testing.assert_array_equal(m.grid_of(j).log_odds, m2.grid_of(j).log_odds)
        np.testing.assert_array_equal(m.view_of(j).occupied, m2.view_of(j).occupied)
    np.testing.assert_array_equal(m.particle_path(), m2.particle_path())
    def used(mem):  # the pool's capacity (and so the bytes) depends on how it grew
        return {k: v for k, v in mem.items() if k not in ("pool_slots", "mbytes")}

    assert used(m.memory()) == used(m2.memory())
    bad = m.state_dict()
    bad["tile_size"] = np.array(16)
    with pytest.raises(ConfigError, match="tile_size"):
        make(1).load_state_dict(bad)
    del bad["tables"]
    with pytest.raises(ConfigError, match="tables"):
        make(1).load_state_dict(bad)


def test_bad_pose_is_a_clear_error():
    m = make(2)
    with pytest.raises(PluginError, match="non-finite"):
        m.update_particles(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]),
                           random_scan(np.random.default_rng(0), k=3, f=0), 0)


def test_tables_and_pool_past_the_memory_limit_are_refused_before_they_grow(monkeypatch):
    """Tables of N particles over a drive's extent, and a pool of distinct tiles, are checked
    against the memory limit (pfslam.guards) before they are allocated: a clear error naming the
    keys and the scan, and no table or pool grown."""
    rng = np.random.default_rng(3)
    m = make(3)
    sc = random_scan(rng, k=20, f=0, rmax=2.0)
    m.update_particles(np.zeros((3, 3)), sc, 0)
    before = m.grid_of(2).log_odds.copy(), m.tables.shape, m.tiles.shape
    # a jump of 1 km: 3 tables of about 1,250 x 1,250 tiles of 0.8 m, ~19 MB
    monkeypatch.setenv(MAX_MEMORY_ENV, "1MiB")
    far = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1000.0, 1000.0, 0.0]])
    with pytest.raises(ResourceError) as e:
        m.update_particles(far, sc, 0)
    msg = str(e.value)
    for part in ("mapper.params.resolution=0.1", "particles=3", "tile tables", "particle 2",
                 "x=1000 m", "memory limit of 1.0 MiB"):
        assert part in msg, (part, msg)
    assert m.tables.shape == before[1] and m.tiles.shape == before[2]
    np.testing.assert_array_equal(m.grid_of(2).log_odds, before[0])  # the particle that needed them
    # the pool: 1,000 distinct 8 x 8 tiles (~330 KB) against a 100 KiB limit; the tables fit
    monkeypatch.setenv(MAX_MEMORY_ENV, "100KiB")
    m = make(1, margin_tiles=40)
    with pytest.raises(ResourceError, match=r"tile pool of [\d,]+ tiles of 8 x 8 cells"):
        for k in range(100):
            m.update_particles(np.array([[0.8 * k, 0.0, 0.0]]),
                               random_scan(rng, k=40, f=0, rmax=3.0), 0)
    assert m.tiles.nbytes <= 100 * 1024
    # within the limit, the same drive runs
    monkeypatch.setenv(MAX_MEMORY_ENV, "64MiB")
    m = make(1, margin_tiles=40)
    for k in range(100):
        m.update_particles(np.array([[0.8 * k, 0.0, 0.0]]), random_scan(rng, k=40, f=0, rmax=3.0),
                           0)
    check_counts(m)


# --------------------------------------------------------------------------- kernels == numpy


def test_tiles_needed_and_crop_equal_numpy():
    rng = np.random.default_rng(4)
    table = rng.integers(-1, 20, (7, 9)).astype(np.int32)
    refcount = rng.integers(1, 4, 20).astype(np.int32)
    sub = table[1:6, 2:8]
    expect = int(np.count_nonzero((sub < 0) | (refcount[np.maximum(sub, 0)] > 1)))
    assert tiles_needed(table, refcount, 1, 5, 2, 7) == expect
    occ = rng.integers(0, 2, (20, 8, 8)).astype(np.uint8)
    whole = np.zeros((7 * 8, 9 * 8), dtype=np.uint8)
    for a in range(7):
        for b in range(9):
            if table[a, b] >= 0:
                whole[a * 8:(a + 1) * 8, b * 8:(b + 1) * 8] = occ[table[a, b]]
    padded = np.zeros((whole.shape[0] + 40, whole.shape[1] + 40), dtype=np.uint8)
    padded[20:-20, 20:-20] = whole
    for r0, c0, h, w in [(0, 0, 56, 72), (-5, -3, 20, 30), (50, 60, 25, 25), (3, 5, 1, 1)]:
        out = np.full((h, w), 7, dtype=np.uint8)
        crop(occ, table, 3, r0, c0, out)
        np.testing.assert_array_equal(out, padded[r0 + 20:r0 + 20 + h, c0 + 20:c0 + 20 + w])


def test_crop_read_fills_what_the_search_reads():
    """The lazy crop of the tile matcher: every cell a window of the search reads (numpy, from
    the base cells of each endpoint under each yaw) equals the whole crop, and the search on a
    crop buffer full of stale bytes scores exactly as on the whole crop."""
    rng = np.random.default_rng(6)
    yaw_offsets = np.radians(np.linspace(-4.0, 4.0, 5))
    search = 2
    n, width = 2 * search + 1, buffer_width(search)
    rank = candidate_ranks(len(yaw_offsets), search)
    for trial in range(12):
        table = rng.integers(-1, 30, (9, 11)).astype(np.int32)
        occ = (rng.random((30, 8, 8)) < 0.3).astype(np.uint8)
        r0, c0 = int(rng.integers(-6, 20)), int(rng.integers(-6, 20))
        h, w = int(rng.integers(20, 60)), int(rng.integers(20, 70))
        res = 0.1
        x0, y0 = c0 * res, r0 * res
        pose = np.array([x0 + rng.uniform(0, w * res), y0 + rng.uniform(0, h * res),
                         rng.uniform(-np.pi, np.pi)])
        pts = np.ascontiguousarray(rng.normal(0.0, 1.5, (40, 2)))
        whole = np.empty((h, w), dtype=np.uint8)
        crop(occ, table, 3, r0, c0, whole)
        stale = rng.integers(0, 2, (h, w)).astype(np.uint8)
        lazy = stale.copy()
        copied = crop_read(occ, table, 3, r0, c0, lazy, pose, pts, x0, y0, res, yaw_offsets,
                           search, width, np.zeros(200, dtype=np.uint8))
        assert 0 < copied <= ((r0 + h - 1) // 8 - r0 // 8 + 1) * ((c0 + w - 1) // 8 - c0 // 8 + 1)
        read = np.zeros((h, w), dtype=bool)
        for off in yaw_offsets:
            c, s = np.cos(pose[2] + off), np.sin(pose[2] + off)
            rows = np.floor((s * pts[:, 0] + c * pts[:, 1] + pose[1] - y0) / res).astype(int)
            cols = np.floor((c * pts[:, 0] - s * pts[:, 1] + pose[0] - x0) / res).astype(int)
            for rr, cc in zip(rows - search, cols - search):
                read[max(rr, 0):max(rr + n, 0), max(cc, 0):max(cc + width, 0)] = True
        np.testing.assert_array_equal(lazy[read], whole[read])
        out = []
        for view in (whole, lazy):
            acc = np.zeros((1, n, width), dtype=np.int32)
            base = np.zeros((1, pts.shape[0]), dtype=np.int64)
            best = np.zeros((1, 5), dtype=np.int32)
            correlate_serial(pose[None].copy(), pts, view, x0, y0, res, yaw_offsets, search,
                             rank, acc, base, best)
            out.append(best.copy())
        np.testing.assert_array_equal(out[0], out[1])


def test_retable_equals_numpy_recount():
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(1, 6))
        tables = rng.integers(-1, 30, (n, 3, 4)).astype(np.int32)
        refcount = np.bincount(tables[tables >= 0], minlength=30).astype(np.int32)
        idx = rng.integers(0, n, n)
        counts = np.bincount(idx, minlength=n).astype(np.int64)
        free = np.zeros(30, dtype=np.int32)
        meta = np.array([30, 0, np.count_nonzero(refcount), 0], dtype=np.int64)
        was = refcount > 0
        # every live tile has a field of its own (field f = tile f)
        field_of = np.where(was, np.arange(30), -1).astype(np.int32)
        frc = was.astype(np.int32)
        ffree = np.zeros(30, dtype=np.int32)
        fmeta = np.array([30, 0, np.count_nonzero(was), 0], dtype=np.int64)
        retable(tables, counts, refcount, free, meta, field_of, frc, ffree, fmeta)
        new = tables[idx]
        expect = np.bincount(new[new >= 0], minlength=30)
        np.testing.assert_array_equal(refcount, expect)
        dead = np.flatnonzero(was & (expect == 0))
        assert sorted(free[:meta[N_FREE]].tolist()) == dead.tolist()
        assert meta[LIVE] == np.count_nonzero(expect)
        # a freed tile lets go of its field, which returns to the field free list
        assert np.all(field_of[dead] == -1) and np.all(frc[dead] == 0)
        assert sorted(ffree[:fmeta[1]].tolist()) == dead.tolist()
        assert fmeta[2] == np.count_nonzero(expect)


# --------------------------------------------------------------------------- the filter


def _filter(particles=8, mapper=None, observation=None, threads=None, k=60):
    from pfslam import config as cfgmod
    from pfslam.filter import Components, Filter, build_components
    from pfslam.manager import load_plugins

    plugins = load_plugins(autoload=False)
    over = [f"particles={particles}", "mapper.name=rbpf", "mapper.params.resolution=0.1",
            "observation.params.search_yaw_deg=2.0", "observation.params.yaw_steps=5",
            "observation.params.refine_min_gain=1", "motion.params.sigma_v=0.02",
            "motion.params.sigma_w=0.002"]
    if observation:
        over = [o for o in over if not o.startswith("observation")] + observation
    cfg, src = cfgmod.load_config(None, over)
    cfg = cfgmod.resolve(cfg, plugins.registry, src)
    comps = build_components(cfg, plugins, src)
    comps["dataset"] = _BoxData()
    c = Components(**comps)
    f = Filter(cfg, c, c.dataset.load())
    if threads:
        numba.set_num_threads(threads)
    for _ in range(k):
        f.step()
    return f


class _BoxData:
    name = "box"

    def load(self):
        return testing.box_sequence(60, range_sigma=0.01)


def test_filter_per_particle_path_checkpoint_and_threads():
    f = _filter()
    traj, online = f.trajectory(), f.online_trajectory()
    assert traj.poses.shape == online.poses.shape == (60, 3)
    ref = f.seq.reference.interpolate(traj.t)
    assert np.median(np.linalg.norm(traj.poses[:, :2] - ref[:, :2], axis=1)) < 0.2
    assert f.resamples > 0 and f.c.mapper.memory()["sharing"] > 1.0
    # resuming from the state at scan 30 gives the same run
    g = _filter(k=30)
    st = g.state()
    h = _filter(k=0)
    h.restore(copy.deepcopy(st))
    for _ in range(30):
        h.step()
    np.testing.assert_array_equal(h.trajectory().poses, traj.poses)
    np.testing.assert_array_equal(h.c.mapper.grid().log_odds, f.c.mapper.grid().log_odds)
    # and the thread count does not change a bit (300 particles: the parallel kernels)
    before = numba.get_num_threads()
    try:
        a = _filter(particles=300, threads=1, k=15).trajectory().poses
        b = _filter(particles=300, threads=numba.config.NUMBA_NUM_THREADS, k=15).trajectory().poses
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(a, b)


def test_filter_refuses_an_observation_model_without_per_particle_scoring():
    with pytest.raises(PluginError, match="update_per_particle"):
        _filter(observation=["observation.name=likelihood-field"], k=0)


def test_contract_kit_checks_the_per_particle_members():
    testing.check_component("mapper", RbpfMapper)


def test_filter_with_subcell_refinement_resumes_identically():
    """The tiles' likelihood fields are not checkpointed: a resumed run rebuilds them from the
    occupancy and continues bit for bit."""
    sub = ["observation.params.search_yaw_deg=2.0", "observation.params.yaw_steps=5",
           "observation.params.refine_min_gain=1", "observation.params.subcell=true",
           "observation.params.subcell_sigma=0.15"]
    f = _filter(observation=sub, k=40)
    assert f.c.mapper.memory()["fields_built"] > 0
    g = _filter(observation=sub, k=20)
    h = _filter(observation=sub, k=0)
    h.restore(copy.deepcopy(g.state()))
    for _ in range(20):
        h.step()
    np.testing.assert_array_equal(h.trajectory().poses, f.trajectory().poses)
    np.testing.assert_array_equal(h.particles.log_weights, f.particles.log_weights)
