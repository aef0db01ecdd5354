"""The ``kaist`` dataset component: a config's ``dataset: {name: kaist, params: {path: ...}}``.

It reads the layout with :func:`pfslam.plugins.datasets.kaist.layout.load_layout` and optionally
crops the lidar scans (and stereo pairs) to a time window.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field

from pfslam.components import Component, Params as ComponentParams
from pfslam.errors import DataError
from pfslam.plugins.datasets.kaist import checks
from pfslam.plugins.datasets.kaist.layout import load_layout
from pfslam.types import NS_PER_S, LidarStream, Sequence, StereoStream


class KaistDataset(Component):
    name: ClassVar[str] = "kaist"
    summary: ClassVar[str] = (
        "ECE276A / KAIST Complex Urban layout: sensor_data/*.csv, stereo_images/, param/"
    )

    class Params(ComponentParams):
        path: str = Field(..., description="root of the layout (the directory holding "
                          "sensor_data/ and param/)")
        stereo: bool = Field(True, description="pair the stereo_images/ for texture mapping")
        start_s: float = Field(0.0, ge=0.0, description="skip the lidar scans of the first "
                               "seconds of the log")
        duration_s: float | None = Field(None, gt=0.0, description="keep this many seconds of "
                                         "lidar scans after start_s; default: to the end")
        max_gap_s: float | None = Field(
            checks.MAX_GAP_S, gt=0.0, description="plausibility: encoder.csv and fog.csv must "
            "cover the lidar's time span without a gap longer than this (s); null: off")
        max_speed: float | None = Field(
            checks.MAX_SPEED, gt=0.0, description="plausibility: no wheel count may imply a speed "
            "above this between two encoder rows (m/s; a corrupt count jumps); null: off")
        cache: bool = Field(True, description="keep a binary cache of the parsed CSVs in "
                            "sensor_data/.pfslam-cache (skipped when read-only)")

    def __init__(self, params: "KaistDataset.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)

    def load(self) -> Sequence:
        p = self.params
        root = Path(p.path).expanduser()
        seq = load_layout(root, stereo=p.stereo, cache=p.cache, max_gap_s=p.max_gap_s,
                          max_speed=p.max_speed)
        if p.start_s > 0.0 or p.duration_s is not None:
            _crop(seq, root, p.start_s, p.duration_s)
        return seq


def _crop(seq: Sequence, root: Path, start_s: float, duration_s: float | None) -> None:
    """Keep the lidar scans (and stereo pairs) in the window; motion streams stay whole."""
    t = seq.lidar.t
    lo = int(t[0]) + int(round(start_s * NS_PER_S))
    hi = None if duration_s is None else lo + int(round(duration_s * NS_PER_S))
    keep = (t >= lo) & (t <= hi) if hi is not None else (t >= lo)
    if not keep.any():
        raise DataError(root / "sensor_data" / "lidar.csv",
                        f"the window start_s={start_s:g}, duration_s={duration_s} selects no scans "
                        f"(the log is {seq.duration_s:.1f} s long)")
    seq.lidar = LidarStream(t=t[keep], ranges=seq.lidar.ranges[keep])
    if seq.stereo is not None:
        st = seq.stereo
        k = (st.t >= lo) & (st.t <= hi) if hi is not None else (st.t >= lo)
        idx = np.flatnonzero(k)
        seq.stereo = StereoStream(t=st.t[idx], left=[st.left[i] for i in idx],
                                  right=[st.right[i] for i in idx]) if idx.size else None
