"""Diagnostics of an observation model against a reference trajectory.

:func:`matcher_bias` answers "does my scan matcher pull the pose, and which way?" without the
filter's feedback: the configured mapper is fed with the *reference* poses, and before each
scan is added the configured observation model refines one particle placed exactly at the
scan's reference pose. Its correction, expressed in the vehicle frame (forward, left, yaw), is
the matcher's error at that scan: their mean is a pull of the method (of the map it builds or
of its residual), their spread its noise (plus the reference's own noise where the reference is
an estimate and not ground truth, as on the CARMEN logs).

In the filter the map is built from the pulled poses and moves with them, so a steady pull need
not become a drift: on the exact box world (0.1 m cells, a forward pull of 0.02 m per scan
here), a standing vehicle's estimate settles 0.04 m ahead and stays there. A pull that changes
with the scene, or that the filter's damping cannot hold, is what this helps to find.

Everything comes from the run config: the same data set, scan filter, mapper and observation
model as ``pfslam run`` would build. Only the motion model and the resampler are not used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from pfslam import config as cfgmod
from pfslam.errors import PfslamError
from pfslam.se2 import relative_poses
from pfslam.manager import Plugins
from pfslam.filter import build_components, scan_projector
from pfslam.types import Trajectory

AXES = ("forward_m", "left_m", "yaw_deg")


@dataclass
class MatcherBias:
    """Per-scan corrections of the observation model at the reference poses."""

    scan_index: np.ndarray  # (M,) scans that were matched (the first scan only builds the map)
    corrections: np.ndarray  # (M, 3): forward (m), left (m), yaw (deg), in the vehicle frame
    distance_m: float  # reference path length over the matched scans

    def summary(self, window: int = 100) -> dict[str, Any]:
        """Mean, median, spread, percentiles and sum per axis; the forward sum per metre driven;
        and the window of ``window`` scans with the largest mean forward correction in magnitude."""
        c = self.corrections
        out: dict[str, Any] = {"scans": int(c.shape[0]), "distance_m": float(self.distance_m)}
        if c.shape[0] == 0:
            return out
        a = np.abs(c)
        for j, name in enumerate(AXES):
            out[name] = {
                "mean": float(c[:, j].mean()), "median": float(np.median(c[:, j])),
                "std": float(c[:, j].std()), "abs_p50": float(np.percentile(a[:, j], 50)),
                "abs_p90": float(np.percentile(a[:, j], 90)), "total": float(c[:, j].sum()),
            }
        if self.distance_m > 0.0:
            out["forward_per_m"] = float(c[:, 0].sum() / self.distance_m)
        w = max(1, min(int(window), c.shape[0]))
        sums = np.convolve(c[:, 0], np.ones(w), mode="valid") / w
        i = int(np.argmax(np.abs(sums)))
        out["worst_window"] = {"first_scan": int(self.scan_index[i]), "scans": w,
                               "forward_mean_m": float(sums[i])}
        return out


def matcher_bias(cfg: cfgmod.RunConfig, plugins: Plugins, source: str | None = None,
                 progress: Callable[[int, int], None] | None = None) -> MatcherBias:
    """Run the observation model of ``cfg`` at the reference poses of its data set (see the
    module docstring). ``cfg.max_scans`` limits the scans; ``progress(k, n)`` is called per scan."""
    comps = build_components(cfg, plugins, source or "<config>",
                             roles=("dataset", "observation", "mapper"))
    seq = comps["dataset"].load()
    if seq.reference is None or len(seq.reference) == 0:
        raise PfslamError(f"{seq.name}: the data set has no reference trajectory; the matcher's "
                          "bias is measured against one")
    observation, mapper = comps["observation"], comps["mapper"]
    if not observation.weights_particles:
        raise PfslamError(f"observation model {cfg.observation.name!r} does not weigh or move "
                          "particles; there is nothing to measure")
    n = len(seq.lidar.t) if cfg.max_scans is None else min(len(seq.lidar.t), cfg.max_scans)
    times = np.ascontiguousarray(seq.lidar.t[:n])
    ref = seq.reference.interpolate(times)
    project = scan_projector(cfg, seq.calibration)
    refined = np.zeros((n, 3))
    matched = np.zeros(n, dtype=bool)
    log_weight = np.zeros(1)
    for k in range(n):
        scan = project(int(times[k]), seq.lidar.ranges[k])
        obs = scan.for_observation()
        view = mapper.view()
        if not view.empty and obs.points.shape[0] > 0:
            refined[k] = ref[k]
            log_weight[0] = 0.0
            observation.update(refined[k: k + 1], log_weight, obs, view)
            matched[k] = True
        mapper.update(ref[k], scan)
        if progress is not None:
            progress(k + 1, n)
    scan_index = np.flatnonzero(matched).astype(np.int64)
    corrections = relative_poses(ref[scan_index], refined[scan_index])
    corrections[:, 2] = np.degrees(corrections[:, 2])
    distance = 0.0
    if scan_index.size:
        span = slice(scan_index[0] - 1, scan_index[-1] + 1)
        distance = Trajectory(t=times[span], poses=ref[span]).path_length()
    return MatcherBias(scan_index=scan_index, corrections=corrections, distance_m=distance)
