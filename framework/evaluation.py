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
from pfslam.types import NS_PER_S, GridGeometry, GroundTruth, Trajectory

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


_EST_RGB = (220, 40, 40)
_REF_RGB = (30, 90, 220)


def plot_trajectories(path_png: str | Path, est: Trajectory, ref: Trajectory | None = None,
                      title: str = "", size: int = 800) -> np.ndarray:
    """Draw the estimate (red) and the reference (blue) with north up; write a PNG atomically.

    numpy + OpenCV only. Returns the ``(H, W, 3)`` RGB image that was written.
    """
    import cv2

    from pfslam.results import save_png

    trajs = [(est, _EST_RGB, "estimate")]
    if ref is not None and len(ref) > 0:
        trajs.insert(0, (ref, _REF_RGB, "reference"))
    xy = np.concatenate([tr.poses[:, :2] for tr, _, _ in trajs if len(tr) > 0], axis=0)
    if xy.shape[0] == 0:
        raise DataError(path_png, "nothing to plot: the trajectories are empty")
    margin, header = 40, 40
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6))
    scale = (size - 2 * margin) / span
    w = int(np.ceil((hi[0] - lo[0]) * scale)) + 2 * margin
    h = int(np.ceil((hi[1] - lo[1]) * scale)) + 2 * margin + header
    img = np.full((h, w, 3), 255, dtype=np.uint8)

    def to_px(p: np.ndarray) -> np.ndarray:
        u = margin + (p[:, 0] - lo[0]) * scale
        v = h - margin - (p[:, 1] - lo[1]) * scale  # north up
        return np.round(np.stack([u, v], axis=1)).astype(np.int32)

    # a scale bar of a round length
    bar_m = 10.0 ** np.floor(np.log10(max(span / 4.0, 1e-6)))
    bar_px = int(round(bar_m * scale))
    cv2.line(img, (margin, h - margin // 2), (margin + bar_px, h - margin // 2), (0, 0, 0), 2)
    cv2.putText(img, f"{bar_m:g} m", (margin + bar_px + 6, h - margin // 2 + 5),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)

    y_text = 18
    if title:
        cv2.putText(img, title, (10, y_text), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    x_leg = 10
    for tr, rgb, label in trajs:
        if len(tr) == 0:
            continue
        pts = to_px(tr.poses[:, :2])
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, rgb, 2, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[0]), 5, rgb, -1, cv2.LINE_AA)  # start
        cv2.drawMarker(img, tuple(int(v) for v in pts[-1]), rgb, cv2.MARKER_SQUARE, 9, 2)  # end
        cv2.line(img, (x_leg, y_text + 14), (x_leg + 20, y_text + 14), rgb, 3)
        cv2.putText(img, label, (x_leg + 26, y_text + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
        x_leg += 130
    save_png(path_png, img)
    return img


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
