"""Trajectory accuracy: association, rigid alignment, ATE and RPE -- numbers that match evo.

Pure functions on :class:`pfslam.types.Trajectory` (planar poses, int64 ns time stamps). The
definitions follow evo (``evo_ape`` / ``evo_rpe`` on TUM files) so that figures in
``metrics.json`` can be checked with the standard tool:

* :func:`associate` -- evo's nearest-time matching (``--t_max_diff``, default 10 ms): the poses
  of the trajectory with fewer poses (the estimate on a tie) are each matched to the nearest
  pose of the other within ``max_dt_ns``.
* :func:`ate` -- ``evo_ape tum ref.tum est.tum -r trans_part [--align]``: the Euclidean distance
  between matched positions, optionally after the least-squares rigid alignment of the estimate
  onto the reference (Umeyama without scale). evo aligns in SE(3); with z = 0 and yaw-only
  rotations that is this SE(2) alignment, except for two degenerate cases: evo refuses collinear
  trajectories (rank-1 covariance) that SE(2) aligns fine, and for a *mirrored* estimate SE(3)
  may flip the trajectory over (a rotation about a horizontal axis) where SE(2) cannot.
* :func:`rpe` -- ``evo_rpe tum ref.tum est.tum -r trans_part|angle_deg --delta D
  --delta_unit f|m`` with consecutive pairs chosen on the *estimate* (evo's default): for
  ``frames`` the indices ``0, D, 2D, ...``; for ``m`` a pair closes as soon as the estimate's
  path length since the pair's start reaches ``D`` (evo's ``filter_pairs_by_path``). ``s``
  (seconds, no evo equivalent) closes a pair as soon as ``D`` seconds have passed. The error of
  a pair is ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``; translation ``|t(E)|`` in metres, rotation
  ``|angle(E)|`` in degrees.

Statistics are evo's: rmse, mean, median, std (population), min, max, plus ``n``.

:func:`texture_metrics` scores a texture map against a simulator's true ground texture.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pfslam.errors import DataError
from pfslam.se2 import relative_poses, wrap_angle
from pfslam.types import NS_PER_S, GridGeometry, GroundTruth, OccupancyGrid, Trajectory

DEFAULT_MAX_DT_NS = 10_000_000  # evo's --t_max_diff default, 0.01 s
RPE_UNITS = ("m", "s", "frames")
_UNIT_ALIASES = {"m": "m", "meters": "m", "metres": "m", "s": "s", "seconds": "s",
                 "f": "frames", "frames": "frames"}


# --------------------------------------------------------------------------- statistics


def statistics(errors: np.ndarray) -> dict[str, Any]:
    """evo's statistics of an error vector (``None`` values when it is empty)."""
    e = np.asarray(errors, dtype=np.float64)
    n = int(e.shape[0])
    if n == 0:
        return {"rmse": None, "mean": None, "median": None, "std": None, "min": None,
                "max": None, "n": 0}
    return {
        "rmse": float(np.sqrt(np.mean(e * e))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "n": n,
    }


# --------------------------------------------------------------------------- association


def associate(est: Trajectory, ref: Trajectory,
              max_dt_ns: int = DEFAULT_MAX_DT_NS) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i_est, i_ref)`` of time-matched poses, as evo's nearest-time association.

    Each pose of the shorter trajectory (the estimate when both are as long) is matched to the
    closest-in-time pose of the other, if that is at most ``max_dt_ns`` away (a tie goes to the
    earlier pose). A pose of the longer one may be matched twice, as in evo.
    """
    est_short = len(est) <= len(ref)
    short, long_ = (est.t, ref.t) if est_short else (ref.t, est.t)
    short = np.asarray(short, dtype=np.int64)
    long_ = np.asarray(long_, dtype=np.int64)
    if short.shape[0] == 0 or long_.shape[0] == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    max_dt = int(max_dt_ns)
    inside = (short >= long_[0] - max_dt) & (short <= long_[-1] + max_dt)
    up = np.minimum(np.searchsorted(long_, short, side="right"), long_.shape[0] - 1)
    diff_ub = long_[up] - short  # may be negative when clamped past the end
    has_lb = up > 0
    diff_lb = np.where(has_lb, short - long_[np.maximum(up - 1, 0)], np.iinfo(np.int64).max)
    take_ub = (diff_ub <= max_dt) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_dt) & (diff_lb <= diff_ub)
    ok = inside & (take_ub | take_lb)
    i_short = np.flatnonzero(ok).astype(np.int64)
    i_long = np.where(take_ub, up, up - 1)[ok].astype(np.int64)
    return (i_short, i_long) if est_short else (i_long, i_short)


# --------------------------------------------------------------------------- alignment


def align_se2(est_xy: np.ndarray, ref_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid ``(R (2,2), t (2,))`` minimizing ``sum |ref - (R est + t)|^2``.

    Umeyama (1991) without scale. Raises ``DataError`` when the estimate has fewer than two
    distinct positions (no rotation can be determined).
    """
    x = np.asarray(est_xy, dtype=np.float64)
    y = np.asarray(ref_xy, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"align_se2: need two (K, 2) arrays, got {x.shape} and {y.shape}")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    cov = (y - my).T @ (x - mx) / x.shape[0]
    u, d, vt = np.linalg.svd(cov)
    if x.shape[0] < 2 or d[0] <= np.finfo(np.float64).eps * max(1.0, float(np.abs(cov).max())):
        raise DataError(None, "cannot align the trajectories: fewer than two distinct matched positions")
    s = np.eye(2)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[1, 1] = -1.0
    r = u @ s @ vt
    t = my - r @ mx
    return r, t


def transform(traj: Trajectory, r: np.ndarray, t: np.ndarray) -> Trajectory:
    """``traj`` moved by the rigid 2D transform ``p -> R p + t`` (yaw += the rotation's angle)."""
    poses = traj.poses.copy()
    poses[:, :2] = traj.poses[:, :2] @ np.asarray(r).T + np.asarray(t)
    poses[:, 2] = wrap_angle(poses[:, 2] + np.arctan2(r[1, 0], r[0, 0]))
    return Trajectory(t=traj.t.copy(), poses=poses)


def _matched(est: Trajectory, ref: Trajectory, max_dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Matched indices ``(i_est, i_ref)``; an error when nothing matches."""
    ie, ir = associate(est, ref, max_dt_ns)
    if ie.shape[0] == 0:
        raise DataError(None, f"no estimate pose is within {max_dt_ns / 1e6:g} ms of a reference "
                              "pose: the trajectories do not overlap in time")
    return ie, ir


# --------------------------------------------------------------------------- ATE


def ate(est: Trajectory, ref: Trajectory, align: bool = False,
        max_dt_ns: int = DEFAULT_MAX_DT_NS) -> dict[str, Any]:
    """Absolute trajectory error (translation, m) over the time-matched poses.

    ``align``: first move the estimate by the least-squares rigid transform onto the reference
    (``evo_ape --align``). Returns rmse/mean/median/std/min/max/n, and the alignment's
    ``align_yaw_deg`` / ``align_t`` when aligned.
    """
    ie, ir = _matched(est, ref, max_dt_ns)
    pe, pr = est.poses[ie], ref.poses[ir]
    xy = pe[:, :2]
    out_extra: dict[str, Any] = {"aligned": bool(align)}
    if align:
        r, t = align_se2(xy, pr[:, :2])
        xy = xy @ r.T + t
        out_extra["align_yaw_deg"] = float(np.degrees(np.arctan2(r[1, 0], r[0, 0])))
        out_extra["align_t"] = [float(t[0]), float(t[1])]
    err = np.sqrt(np.sum((xy - pr[:, :2]) ** 2, axis=1))
    return {**statistics(err), **out_extra}


# --------------------------------------------------------------------------- RPE


def _normalize_unit(unit: str) -> str:
    try:
        return _UNIT_ALIASES[unit]
    except KeyError:
        raise ValueError(f"rpe: unknown delta unit {unit!r}; use one of {', '.join(RPE_UNITS)}") from None


def rpe_pairs(poses: np.ndarray, t: np.ndarray, delta: float, unit: str) -> np.ndarray:
    """``(K, 2)`` index pairs of consecutive segments of ``delta`` (evo's consecutive pairs)."""
    unit = _normalize_unit(unit)
    n = poses.shape[0]
    if unit == "frames":
        step = int(delta)
        if step != delta or step < 1:
            raise ValueError(f"rpe: delta in frames must be a positive integer, got {delta!r}")
        ids = np.arange(0, n, step)
    else:
        if not delta > 0:
            raise ValueError(f"rpe: delta must be positive, got {delta!r}")
        ids_l = [0]
        if unit == "m":
            d = np.diff(poses[:, :2], axis=0)
            steps = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
            # evo accumulates step by step and resets at each closed pair: the same float sums
            acc = 0.0
            for i, s in enumerate(steps.tolist(), start=1):
                acc += s
                if acc >= delta:
                    ids_l.append(i)
                    acc = 0.0
        else:  # seconds, exactly on the int64 ns stamps
            t = np.asarray(t, dtype=np.int64)
            delta_ns = int(round(delta * NS_PER_S))
            while True:
                j = int(np.searchsorted(t, t[ids_l[-1]] + delta_ns, side="left"))
                if j >= n:
                    break
                ids_l.append(max(j, ids_l[-1] + 1))
        ids = np.asarray(ids_l, dtype=np.int64)
    return np.stack([ids[:-1], ids[1:]], axis=1) if ids.shape[0] > 1 else np.zeros((0, 2), np.int64)


def _relative(poses: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``(K, 3)`` relative poses ``P_i^-1 P_j``."""
    return relative_poses(poses[pairs[:, 0]], poses[pairs[:, 1]])


def rpe(est: Trajectory, ref: Trajectory, delta: float = 1.0, unit: str = "frames",
        max_dt_ns: int = DEFAULT_MAX_DT_NS) -> dict[str, Any]:
    """Relative pose error over segments of ``delta`` ``unit`` (``m``, ``s`` or ``frames``).

    Pairs are chosen on the time-matched estimate. Returns ``{"delta", "unit", "n",
    "trans": stats (m), "rot_deg": stats (deg)}``; with no complete segment (a run shorter than
    ``delta``) ``n`` is 0 and the statistics are ``None``. RPE is invariant to a rigid motion of
    the whole estimate, so there is no alignment option.
    """
    unit = _normalize_unit(unit)
    ie, ir = _matched(est, ref, max_dt_ns)
    pe, pr = est.poses[ie], ref.poses[ir]
    pairs = rpe_pairs(pe, est.t[ie], delta, unit)
    if pairs.shape[0] == 0:
        trans = rot = np.zeros(0)
    else:
        q_rel = _relative(pr, pairs)
        p_rel = _relative(pe, pairs)
        # E = Q_rel^-1 P_rel: |t(E)| = |t(P_rel) - t(Q_rel)| (rotations preserve length)
        trans = np.hypot(p_rel[:, 0] - q_rel[:, 0], p_rel[:, 1] - q_rel[:, 1])
        rot = np.degrees(np.abs(wrap_angle(p_rel[:, 2] - q_rel[:, 2])))
    return {"delta": float(delta) if unit != "frames" else int(delta), "unit": unit,
            "n": int(pairs.shape[0]), "trans": statistics(trans), "rot_deg": statistics(rot)}


# --------------------------------------------------------------------------- a run's metrics


def trajectory_accuracy(traj: Trajectory, ref: Trajectory) -> dict[str, Any]:
    """ATE (unaligned: the filter starts at the reference's first pose; and SE(2)-aligned) + RPE,
    computed from what the run directory holds: the estimate as ``trajectory.tum`` stores it and
    the reference at the scan times it covers as ``reference.tum`` stores it, so that
    ``evo_ape tum reference.tum trajectory.tum`` (and ``pfslam eval``) give the same numbers."""
    from pfslam import results

    ref_at = results.reference_at_scans(traj, ref)
    if ref_at is None:
        return {"errors": {"ate": "the reference covers none of the scan times"}}
    est_w, ref_w = results.as_written(traj), results.as_written(ref_at)
    out: dict[str, Any] = {}
    metrics = {
        "ate": lambda: ate(est_w, ref_w, align=False),
        "ate_aligned": lambda: ate(est_w, ref_w, align=True),
        "rpe_10m": lambda: rpe(est_w, ref_w, delta=10.0, unit="m"),
    }
    for name, fn in metrics.items():
        try:
            out[name] = fn()
        except Exception as e:  # one metric that cannot be computed must not lose the others
            out.setdefault("errors", {})[name] = f"{type(e).__name__}: {e}"
    return out


#: cells per band of rows that map_accuracy counts at a time (4 MB per boolean mask)
MAP_BAND_CELLS = 1 << 22


def map_accuracy(grid: OccupancyGrid, truth: np.ndarray, truth_geo: GridGeometry, threshold: float = 0.0) -> dict[str, Any]:
    """Precision / recall of the occupied cells against the true occupancy, at the run's resolution.

    The truth is sampled at the centres of the estimated grid's cells. Precision: estimated
    occupied cells that are truly occupied (exactly, and within one cell). Recall: truly occupied
    cells that the run observed (any log-odds change within one cell) and marked occupied (exactly /
    within one cell).
    """
    geo = grid.geometry
    rows, cols = geo.shape
    # both grids are axis-aligned: a cell centre's truth row depends on its row only, its truth
    # column on its column only (no full-grid index arrays: 0.1 m grids have ~10^7 cells)
    tr = truth_geo.cell_of(geo.center_of(np.stack([np.arange(rows), np.zeros(rows, np.int64)], -1)))[:, 0]
    tc = truth_geo.cell_of(geo.center_of(np.stack([np.zeros(cols, np.int64), np.arange(cols)], -1)))[:, 1]
    r_in = (tr >= 0) & (tr < truth_geo.shape[0])
    c_in = np.flatnonzero((tc >= 0) & (tc < truth_geo.shape[1]))
    truth = np.asarray(truth, dtype=bool)

    def dilate(m: np.ndarray) -> np.ndarray:
        out = m.copy()
        out[1:, :] |= m[:-1, :]
        out[:-1, :] |= m[1:, :]
        out2 = out.copy()
        out2[:, 1:] |= out[:, :-1]
        out2[:, :-1] |= out[:, 1:]
        return out2

    # counted a band of rows at a time (with one row of halo each side for the dilations), so
    # that the boolean masks stay small beside a large map
    n_est = n_t = hit = hit_1 = seen_hit = seen_hit_1 = 0
    band = max(1, MAP_BAND_CELLS // max(cols, 1))
    for r0 in range(0, rows, band):
        r1 = min(rows, r0 + band)
        h0, h1 = max(0, r0 - 1), min(rows, r1 + 1)
        t_occ = np.zeros((h1 - h0, cols), dtype=bool)
        rr = np.flatnonzero(r_in[h0:h1])
        t_occ[np.ix_(rr, c_in)] = truth[np.ix_(tr[h0:h1][rr], tc[c_in])]
        lo = grid.log_odds[h0:h1]
        est, seen = lo > threshold, lo != 0
        t_d, e_d, seen_d = dilate(t_occ), dilate(est), dilate(seen)
        core = slice(r0 - h0, r1 - h0)  # the band's own rows
        est, t_occ, t_d, e_d, seen_d = est[core], t_occ[core], t_d[core], e_d[core], seen_d[core]
        t_seen = t_occ & seen_d
        n_est += int(est.sum())
        n_t += int(t_seen.sum())
        hit += int((est & t_occ).sum())
        hit_1 += int((est & t_d).sum())
        seen_hit += int((t_seen & est).sum())
        seen_hit_1 += int((t_seen & e_d).sum())
    return {
        "occupied_cells": n_est,
        "precision": float(hit / n_est) if n_est else None,
        "precision_1cell": float(hit_1 / n_est) if n_est else None,
        "recall": float(seen_hit / n_t) if n_t else None,
        "recall_1cell": float(seen_hit_1 / n_t) if n_t else None,
    }


# --------------------------------------------------------------------------- one call


@dataclass
class EvalResult:
    """ATE (aligned or not, as requested) and RPE of one estimate against a reference.

    ``ate``, ``rpe_trans`` (m) and ``rpe_rot_deg`` (deg) are statistics dicts (rmse, mean,
    median, std, min, max, n).
    """

    ate: dict[str, Any]
    rpe_trans: dict[str, Any]
    rpe_rot_deg: dict[str, Any]
    rpe_delta: float
    rpe_unit: str
    aligned: bool
    n_est: int
    n_ref: int
    n_matched: int
    max_dt_ns: int
    ref_path_length: float  # m, over the matched reference poses

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def evaluate(est: Trajectory, ref: Trajectory, align: bool = False, delta: float = 10.0,
             delta_unit: str = "m", max_dt_ns: int = DEFAULT_MAX_DT_NS) -> EvalResult:
    """ATE (``align``: after SE(2) alignment) and RPE over ``delta`` ``delta_unit``."""
    ie, ir = _matched(est, ref, max_dt_ns)
    a = ate(est, ref, align=align, max_dt_ns=max_dt_ns)
    r = rpe(est, ref, delta=delta, unit=delta_unit, max_dt_ns=max_dt_ns)
    matched_ref = Trajectory(t=ref.t[ir], poses=ref.poses[ir])
    return EvalResult(ate=a, rpe_trans=r["trans"], rpe_rot_deg=r["rot_deg"], rpe_delta=r["delta"],
                      rpe_unit=r["unit"], aligned=bool(align), n_est=len(est), n_ref=len(ref),
                      n_matched=int(ie.shape[0]), max_dt_ns=int(max_dt_ns),
                      ref_path_length=matched_ref.path_length())


# --------------------------------------------------------------------------- plot


def plot_trajectories(path_png: str | Path, est: Trajectory, ref: Trajectory | None = None,
                      title: str = "") -> np.ndarray:
    """The estimate and the reference in metres, north up, with the decorations of every pfslam
    figure (:mod:`pfslam.figures`); written as a PNG atomically. Returns the RGB image."""
    from pfslam import figures

    if len(est) == 0 and (ref is None or len(ref) == 0):
        raise DataError(path_png, "nothing to plot: the trajectories are empty")
    return figures.save(path_png, figures.trajectory_figure(est, ref, title=title))


# --------------------------------------------------------------------------- texture


def resample_nearest(values: np.ndarray, src: GridGeometry, dst: GridGeometry,
                      fill: Any = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``values`` (..., H_src, W_src) at the cell centres of ``dst``: ``(out, inside)``."""
    rows, cols = dst.shape
    cx = dst.x0 + (np.arange(cols) + 0.5) * dst.resolution
    cy = dst.y0 + (np.arange(rows) + 0.5) * dst.resolution
    sc = np.floor((cx - src.x0) / src.resolution).astype(np.int64)
    sr = np.floor((cy - src.y0) / src.resolution).astype(np.int64)
    okc = (sc >= 0) & (sc < src.shape[1])
    okr = (sr >= 0) & (sr < src.shape[0])
    inside = okr[:, None] & okc[None, :]
    scc, srr = np.clip(sc, 0, src.shape[1] - 1), np.clip(sr, 0, src.shape[0] - 1)
    out = values[..., srr[:, None], scc[None, :]]
    out = np.where(inside, out, np.asarray(fill, dtype=values.dtype))
    return out, inside


def texture_metrics(texture: np.ndarray, count: np.ndarray, geometry: GridGeometry,
                    truth: GroundTruth) -> dict[str, Any]:
    """Colour error and coverage of a texture map against the true ground texture.

    The truth (and its drivable mask) is sampled at this texture's cell centres. ``color_mae`` is
    the mean absolute RGB error (0..255, over the three channels) over painted cells that the
    truth covers; ``painted_fraction`` is the share of the truth's drivable (visible ground) cells
    that got painted (all truth cells when it has no mask).
    """
    if truth is None or truth.texture is None or truth.texture_geometry is None:
        return {}
    tt, inside = resample_nearest(np.asarray(truth.texture), truth.texture_geometry, geometry)
    if truth.drivable is not None:
        drv, _ = resample_nearest(np.asarray(truth.drivable, dtype=bool), truth.texture_geometry,
                                   geometry, fill=False)
        drv &= inside
    else:
        drv = inside
    painted = np.asarray(count) > 0
    cmp = painted & inside
    n_cmp = int(np.count_nonzero(cmp))
    if n_cmp:
        diff = np.abs(texture[:, cmp].astype(np.int16) - tt[:, cmp].astype(np.int16))
        mae = float(diff.mean())
        mae_ch = [float(v) for v in diff.mean(axis=1)]
    else:
        mae, mae_ch = None, None
    n_drv = int(np.count_nonzero(drv))
    return {
        "color_mae": mae,
        "color_mae_rgb": mae_ch,
        "compared_cells": n_cmp,
        "painted_fraction": float(np.count_nonzero(painted & drv)) / n_drv if n_drv else None,
        "drivable_cells": n_drv,
    }


# --------------------------------------------------------------------------- 3D surface

#: the simulator's sky colours (RGB 0..255): a gradient from the horizon to the zenith
SKY_HORIZON = np.array([199.0, 214.0, 235.0])
SKY_ZENITH = np.array([107.0, 153.0, 217.0])


def sky_fraction(colors: np.ndarray, tolerance: float = 20.0) -> float | None:
    """Share of ``(M, 3)`` uint8 RGB colours within ``tolerance`` (0..255) of the simulator's sky
    gradient (the segment from :data:`SKY_HORIZON` to :data:`SKY_ZENITH`): stereo points matched
    in the sky, which belong to no surface. ``None`` for no colours."""
    c = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    if c.shape[0] == 0:
        return None
    seg = SKY_ZENITH - SKY_HORIZON
    s = np.clip((c - SKY_HORIZON) @ seg / float(seg @ seg), 0.0, 1.0)
    d = np.linalg.norm(c - (SKY_HORIZON + s[:, None] * seg), axis=1)
    return float(np.count_nonzero(d <= tolerance)) / c.shape[0]


def _raycasting_scene(vertices: np.ndarray, triangles: np.ndarray):
    from pfslam.o3d import open3d

    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)))
    return scene, o3d


def _distances(scene, o3d, points: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    out = np.empty(points.shape[0], np.float32)
    for a in range(0, points.shape[0], chunk):
        q = o3d.core.Tensor(np.ascontiguousarray(points[a:a + chunk], dtype=np.float32))
        out[a:a + chunk] = scene.compute_distance(q).numpy()
    return out


def true_surface_samples(truth: Any, centres: np.ndarray, radius: float, spacing: float) -> np.ndarray:
    """Points on the true facades and ground within ``radius`` (xy) of a camera centre: the ground
    (the plane z = 0, outside the footprints of the boxes standing on it) on a ``spacing`` grid,
    the scored walls at one point per ``spacing^2`` (stratified, fixed seed)."""
    lo, hi = centres[:, :2].min(axis=0) - radius, centres[:, :2].max(axis=0) + radius
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing) + spacing / 2,
                         np.arange(lo[1], hi[1], spacing) + spacing / 2)
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    fp = truth.footprints
    covered = np.zeros(ground.shape[0], bool)
    for xa, ya, xb, yb in fp[(fp[:, 2] >= lo[0]) & (fp[:, 0] <= hi[0]) & (fp[:, 3] >= lo[1]) & (fp[:, 1] <= hi[1])]:
        covered |= (ground[:, 0] > xa) & (ground[:, 0] < xb) & (ground[:, 1] > ya) & (ground[:, 1] < yb)
    ground = ground[~covered]
    v = np.asarray(truth.vertices, np.float64)
    tri = np.asarray(truth.triangles, np.int64)[truth.scored & ~truth.ground]
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    cen = (a + b + c) / 3.0
    near = (cen[:, 0] >= lo[0] - 50) & (cen[:, 0] <= hi[0] + 50) & (cen[:, 1] >= lo[1] - 50) & (cen[:, 1] <= hi[1] + 50)
    a, b, c = a[near], b[near], c[near]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = np.maximum(np.rint(area / spacing ** 2).astype(np.int64), 0)
    rng = np.random.default_rng(0)
    idx = np.repeat(np.arange(a.shape[0]), n)
    r1, r2 = rng.random(idx.shape[0]), rng.random(idx.shape[0])
    flip = r1 + r2 > 1.0
    r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
    walls = a[idx] + r1[:, None] * (b[idx] - a[idx]) + r2[:, None] * (c[idx] - a[idx])
    pts = np.concatenate([ground, walls])
    d2 = np.full(pts.shape[0], np.inf)
    for cc in centres[:, :2]:
        d2 = np.minimum(d2, np.sum((pts[:, :2] - cc) ** 2, axis=1))
    return pts[d2 <= radius * radius]


def seen_by_cameras(points: np.ndarray, cams: np.ndarray, intrinsics: tuple[float, float, float, float],
                    size: tuple[int, int], scene, o3d, radius: float) -> np.ndarray:
    """Which ``points`` some camera ``cams`` (F, 12: rotation row-major + centre) sees: within
    ``radius``, inside its image and not hidden behind a true surface (``scene``)."""
    fx, fy, cx, cy = intrinsics
    w, h = size
    seen = np.zeros(points.shape[0], bool)
    for cam in cams:
        R, c = cam[:9].reshape(3, 3), cam[9:]
        rel = points - c
        dist = np.linalg.norm(rel, axis=1)
        q = rel @ R  # camera coordinates (R^T p for each row)
        ok = ~seen & (dist <= radius) & (q[:, 2] > 0.1)
        u = fx * q[:, 0] / np.where(ok, q[:, 2], 1.0) + cx
        v = fy * q[:, 1] / np.where(ok, q[:, 2], 1.0) + cy
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        i = np.flatnonzero(ok)
        if i.size == 0:
            continue
        rays = np.empty((i.size, 6), np.float32)
        rays[:, :3] = c
        rays[:, 3:] = rel[i] / dist[i, None]
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        seen[i[t >= dist[i] - 0.05]] = True
    return seen


def surface_metrics(mesh: Any, truth: Any, cams: np.ndarray, intrinsics: tuple[float, float, float, float],
                    size: tuple[int, int], *, cloud: np.ndarray | None = None,
                    texture_truth: GroundTruth | None = None, radius: float = 20.0,
                    tolerance: float = 0.2, spacing: float = 0.4) -> dict[str, Any]:
    """Scores of a surface ``mesh`` (:class:`pfslam.components.SurfaceMesh`) against the true world
    ``truth`` (:class:`pfslam.plugins.surface.truth.TrueSurface`).

    * ``mesh_accuracy_median`` / ``_p90``: distance (m) from the mesh vertices to the true surfaces;
    * ``mesh_completeness``: share of the true facade and ground points (``spacing`` apart) that a
      camera of ``cams`` saw within ``radius`` m and that lie within ``tolerance`` m of the mesh;
    * ``mesh_color_mae``: mean absolute RGB error (0..255) of the vertices on the ground (within
      5 cm of z = 0) against the true ground texture;
    * ``cloud_accuracy_median`` and ``cloud_floating_fraction`` (share of the cloud points more
      than 0.5 m from every true surface), when ``cloud`` is given.
    """
    from pfslam.plugins.surface.tiles import distances_within

    out: dict[str, Any] = {}
    tscene, o3d = _raycasting_scene(truth.vertices, truth.triangles)
    v = np.asarray(mesh.vertices)  # float32 on a big mesh: no float64 copy of it
    if cloud is not None and len(cloud):
        dc = _distances(tscene, o3d, np.asarray(cloud))
        out["cloud_accuracy_median"] = float(np.median(dc))
        out["cloud_floating_fraction"] = float(np.mean(dc > 0.5))
    if v.shape[0] == 0 or len(mesh.triangles) == 0:
        out.update(mesh_accuracy_median=None, mesh_accuracy_p90=None, mesh_completeness=0.0)
        return out
    d = _distances(tscene, o3d, v)
    out["mesh_accuracy_median"] = float(np.median(d))
    out["mesh_accuracy_p90"] = float(np.percentile(d, 90))
    samples = true_surface_samples(truth, cams[:, 9:], radius, spacing)
    seen = seen_by_cameras(samples, cams, intrinsics, size, tscene, o3d, radius)
    del tscene
    # tile by tile: a scene over the whole mesh costs ~100 bytes per triangle; exact within tolerance
    ds = distances_within(samples[seen], v, mesh.triangles, tolerance)
    out["mesh_completeness"] = float(np.mean(ds <= tolerance)) if ds.size else None
    out["completeness_samples"] = int(ds.size)
    g = np.flatnonzero(np.abs(v[:, 2].astype(np.float64)) <= 0.05)
    if texture_truth is not None and texture_truth.texture is not None and g.size:
        geo = texture_truth.texture_geometry
        vg = v[g].astype(np.float64)
        col = np.floor((vg[:, 0] - geo.x0) / geo.resolution).astype(np.int64)
        row = np.floor((vg[:, 1] - geo.y0) / geo.resolution).astype(np.int64)
        ok = (row >= 0) & (row < geo.shape[0]) & (col >= 0) & (col < geo.shape[1])
        if texture_truth.drivable is not None:
            ok[ok] &= np.asarray(texture_truth.drivable)[row[ok], col[ok]]
        if np.any(ok):
            tt = np.asarray(texture_truth.texture)[:, row[ok], col[ok]].T.astype(np.int16)
            out["mesh_color_mae"] = float(np.abs(mesh.colors[g[ok]].astype(np.int16) - tt).mean())
            out["mesh_color_vertices"] = int(np.count_nonzero(ok))
    return out
