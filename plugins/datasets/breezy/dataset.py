"""Dataset ``breezy``: BreezySLAM / CoreSLAM ``.dat`` logs (wheel encoders + Hokuyo URG-04LX).

One row per scan (~10 Hz), whitespace separated integers (BreezySLAM's ``examples/exp1.dat``,
the Mines ParisTech rover)::

    token 0        time stamp, microseconds
    tokens 2, 3    cumulative left / right wheel encoder ticks
    tokens 24..    n_beams ranges in millimetres (0 = no return); one trailing token (dropped by
                   BreezySLAM's loader too)

Geometry, and how it was checked:

* **Ticks per revolution: 2000.** BreezySLAM converts ``degrees = ticks * 180 / 2000`` but then
  computes the forward step as ``r * (rad(dL) + rad(dR))`` and the turn as
  ``(r / half_axle) * (dR - dL)`` -- both without the 1/2 of the differential-drive formulas, which
  the 180 (instead of 360) compensates exactly. So its motion equals ours with 2000 ticks per wheel
  revolution (``EncoderModel(resolution=2000, d=2 r, wheel_base=2 half_axle)``). Mapping the scans
  with the encoder poses confirms it: 2000 ticks/rev gives a consistent map of a room with rows of
  desks (46 m, +107 deg of net turn); 4000 gives a smeared one (the 23 m / 54 deg of PROVENANCE.md
  were computed with 4000).
* **Left is token 2, right is token 3**, yaw = (d_right - d_left) / wheel_base (counter-clockwise
  positive); **beams go counter-clockwise**, beam 0 on the right, centred on the front (mirroring
  them smears every turn). Beam spacing: the URG-04LX's 360/1024 deg (682 beams ~ 239.8 deg).
* **Lidar 0.145 m ahead of the axle** (BreezySLAM's ``offsetMillimeters=145``; 0 or -0.145 give a
  measurably blurrier map).
* **Detection margin 70**: the first and last 70 beams are dropped, as BreezySLAM does -- in this
  log beams 0..55 are always 0 and beams beyond ~640 return only error codes or the chassis.
* Readings of 1..19 mm are URG error codes: they become NaN (invalid: neither an obstacle nor free
  space); 0 stays 0.0 = no return; readings above ``max_range`` (URG-04LX: 5.6 m) are dropped by
  the scan projector.

There is no ground truth and no reference trajectory; the filter starts at (0, 0, 0). There is no
FOG: the ``diffdrive-fog`` motion model then takes the yaw from the wheels.
"""

from __future__ import annotations

import logging
import zlib
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field

from pfslam.components import Component, Params as BaseParams
from pfslam.errors import DataError
from pfslam.plugins.datasets.carmen.parse import BadLines, open_text
from pfslam.types import (
    Calibration,
    EncoderModel,
    EncoderStream,
    Extrinsic,
    LidarModel,
    LidarStream,
    Sequence,
)

log = logging.getLogger(__name__)

FIRST_RANGE_TOKEN = 24
URG_STEP_DEG = 360.0 / 1024.0
ERROR_CODE_MM = 20  # URG readings below this are error codes


class BreezyDataset(Component):
    """BreezySLAM/CoreSLAM .dat logs: wheel encoder ticks + a Hokuyo URG-04LX, one row per scan."""

    name: ClassVar[str] = "breezy"
    summary: ClassVar[str] = "BreezySLAM .dat logs (wheel encoders + Hokuyo URG-04LX, Mines rover)"

    class Params(BaseParams):
        path: str = Field(description="the .dat file (e.g. exp1.dat)")
        wheel_radius: float = Field(0.077, gt=0.0, description="wheel radius (m)")
        half_axle: float = Field(0.165, gt=0.0, description="half the distance between the wheels (m)")
        ticks_per_rev: float = Field(2000.0, gt=0.0, description="encoder ticks per wheel revolution")
        lidar_offset: float = Field(0.145, description="lidar position ahead of the axle centre (m)")
        n_beams: int = Field(682, ge=1, description="ranges per row")
        angle_step_deg: float = Field(URG_STEP_DEG, gt=0.0, description="beam spacing (deg); beams "
                                      "turn counter-clockwise, centred on the front")
        detection_margin: int = Field(70, ge=0, description="beams dropped at each end of the scan")
        max_range: float = Field(5.6, gt=0.0, description="readings above are invalid (m)")
        max_bad_lines: int = Field(10, ge=0, description="lone malformed rows skipped (counted) "
                                   "before the file is rejected")

    def load(self) -> Sequence:
        p = self.params
        path = Path(p.path).expanduser()
        n_tok = FIRST_RANGE_TOKEN + p.n_beams + 1
        if 2 * p.detection_margin >= p.n_beams:
            raise DataError(path, f"detection_margin {p.detection_margin} leaves no beams of {p.n_beams}")
        rows: list[np.ndarray] = []
        lines: list[int] = []
        bad = BadLines(path, p.max_bad_lines)
        skipped: dict[str, int] = {}
        lineno = 0
        with open_text(path) as f:
            try:
                for lineno, text in enumerate(f, start=1):
                    tok = text.split()
                    if not tok:
                        continue
                    if tok[0].startswith("#"):
                        skipped["comment"] = skipped.get("comment", 0) + 1
                        continue
                    if len(tok) not in (n_tok, n_tok - 1):
                        bad.add(lineno, f"{len(tok)} tokens, expected {n_tok} (time, telemetry, "
                                f"{p.n_beams} ranges)")
                        continue
                    try:
                        t = int(tok[0])
                        left, right = int(tok[2]), int(tok[3])
                        r = np.array(tok[FIRST_RANGE_TOKEN:FIRST_RANGE_TOKEN + p.n_beams], dtype=np.int64)
                    except ValueError:
                        bad.add(lineno, "non-integer time stamp, encoder count or range")
                        continue
                    except OverflowError:
                        bad.add(lineno, "a time stamp, encoder count or range beyond the int64 range")
                        continue
                    rows.append(np.concatenate([[t, left, right], r]))
                    lines.append(lineno)
            except (OSError, EOFError, UnicodeDecodeError, zlib.error) as e:
                raise DataError(path, f"cannot read (corrupt or truncated?): {e}", lineno + 1) from None
        n_bad = bad.check()
        if n_bad:
            skipped["malformed line"] = n_bad
        if len(rows) < 2:
            raise DataError(path, f"{len(rows)} scan rows, need at least 2")
        a = np.stack(rows)
        t_us = a[:, 0]
        d = np.diff(t_us)
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0)) + 1
            raise DataError(path, f"time stamp {t_us[i]} us does not increase (previous row "
                            f"{lines[i - 1]} has {t_us[i - 1]})", lines[i])
        t = t_us * 1000

        m = p.detection_margin
        mm = a[:, 3 + m:3 + p.n_beams - m].astype(np.float32)
        ranges = mm / 1000.0
        ranges[(mm > 0) & (mm < ERROR_CODE_MM)] = np.nan
        ranges[mm < 0] = np.nan
        idx = np.arange(m, p.n_beams - m)
        angles = np.deg2rad((idx - (p.n_beams - 1) / 2.0) * p.angle_step_deg)

        calibration = Calibration(
            vehicle_from_lidar=Extrinsic(np.eye(3), np.array([p.lidar_offset, 0.0, 0.0])),
            lidar=LidarModel(angles=angles, max_range=p.max_range, min_range=0.0, no_return=0.0),
            encoder=EncoderModel(resolution=p.ticks_per_rev, d_left=2.0 * p.wheel_radius,
                                 d_right=2.0 * p.wheel_radius, wheel_base=2.0 * p.half_axle),
        )
        seq = Sequence(
            name=path.name.split(".")[0],
            calibration=calibration,
            lidar=LidarStream(t=t.copy(), ranges=np.ascontiguousarray(ranges)),
            encoder=EncoderStream(t=t.copy(), ticks=a[:, 1:3].astype(np.int64).copy()),
            source=path,
            skipped=skipped,
        )
        log.info("%s: %d rows, %d of %d beams used, %.1f s", path, len(t), len(idx), p.n_beams,
                 seq.duration_s)
        return seq


def sniff_breezy(path: Path, n_tokens: int = FIRST_RANGE_TOKEN + 682 + 1) -> bool:
    """True if the first row of ``path`` has the BreezySLAM layout (707 integer-led tokens)."""
    try:
        f = open_text(path)
    except DataError:
        return False
    try:
        with f:
            for text in f:
                tok = text.split()
                if not tok:
                    continue
                return len(tok) == n_tokens and tok[0].isdigit() and tok[2].lstrip("-").isdigit()
    except (OSError, EOFError, UnicodeDecodeError):
        return False
    return False
