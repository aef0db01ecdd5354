"""Dataset ``carmen``: CARMEN laser logs (FLASER / RLASER / ROBOTLASER1 + ODOM), plain or gzipped.

The format of the classic 2D SLAM data sets (Intel, ACES, Freiburg 079, MIT CSAIL, ...). One
message per line, whitespace separated, timestamps in seconds::

    FLASER n r_1..r_n x y theta odom_x odom_y odom_theta [ipc_timestamp ipc_host logger_timestamp]
    RLASER (the same, rear laser)
    ROBOTLASER1 laser_type start_angle fov angular_resolution maximum_range accuracy remission_mode
                n r_1..r_n n_rem rem_1..rem_n_rem laser_x laser_y laser_theta robot_x robot_y
                robot_theta tv rv forward_safety_dist side_safety_dist turn_axis [ts host logger_ts]
    ODOM x y theta tv rv accel [ipc_timestamp ipc_host logger_timestamp]
    PARAM name value [ts host logger_ts]                    (kept: ``CarmenLog.params``)
    NEFF ..., # comments, any other message                 (counted in ``Sequence.skipped``)

What this loader does, and why (every rule was checked on the Radish/Freiburg "corrected" logs):

* **Beam angles.** FLASER/RLASER carry none: like CARMEN's ``carmen_laser_guess_angle_increment``
  the step is 1 deg for 180/181 beams, 0.5 deg for 360/361, 0.25 deg for 400/401 (else
  ``fov_deg / (n - 1)``), starting at ``start_deg`` (default ``-fov_deg / 2`` = -90 deg, the robot's
  right) and turning counter-clockwise. ROBOTLASER1 lines carry their own angles (radians). The rear
  laser (RLASER) is mounted facing backwards: ``vehicle_from_lidar`` has yaw pi.
* **Max-range readings** (SICK: 50, 81.83, 81.91, 32.77 ... m, depending on the log) become
  ``0.0`` = no return. By default the threshold is 0.99 x the largest reading of the log; set
  ``max_range`` to choose it (readings >= ``max_range`` are no returns).
* **Corrected logs.** In GMapping-corrected logs (the ``*-corrected.log`` files) the FLASER pose is
  the corrected pose, every laser line is followed by an ``ODOM`` line that repeats it (the "echo",
  timestamp 0 or not), and ``NEFF`` lines hold the filter's effective sample size. Echo lines --
  an ODOM directly after a laser line whose pose equals that laser line's pose -- are dropped
  (counted). The laser poses become ``Sequence.reference`` (``reference_kind="reference"``: a SLAM
  estimate, not ground truth); a raw log (no echo and no NEFF) has no reference, since its laser
  poses are odometry.
* **Odometry is re-anchored in corrected logs.** Between two scans the logged ODOM poses are not
  raw odometry: they are the previous scan's *corrected* pose composed with the odometry increment
  since that scan (checked: the step from the echo to the next ODOM is as smooth as the steps within
  a segment, the step from the ODOM before the scan is not). Used as logged they carry GMapping's
  corrections: dead reckoning on them stays within ~0.07 m of the reference over a whole log.
  ``odometry: raw`` (the default) undoes this: each segment's increments relative to its anchor
  (the echo) are chained onto the odometry pose at that scan, which gives back one continuous
  wheel-odometry track with its real drift. ``odometry: logged`` keeps the lines as written. In a
  raw log there are no echoes and both give the same track.
* **Association by line order.** ``LidarStream.odometry_index[k]`` is the index (into
  ``Sequence.odometry``) of the last odometry line before scan k in the file, -1 if none. In every
  log checked that line has exactly the scan's timestamp: it *is* the scan's odometry reading, so no
  interpolation is needed, and clocks are never needed to pair the two.
* **Time stamps** (``timestamps``). ``log``: the ipc timestamps, which must be finite, >= 0, strictly
  increasing over the scans and over the odometry lines (else a ``DataError`` names
  the line). ``synthetic``: scan k at ``(k + 1) * scan_period``; the odometry lines between scans
  k-1 and k are spread evenly over ``(t[k-1], t[k]]`` (the one just before scan k gets ``t[k]``).
  ``auto`` (default): ``log`` if the log clock passes those checks, else ``synthetic``. (Intel's
  clock steps back by up to 0.9 s, 6 significant digits make csail/belgioioso stamps identical,
  orebro/freiburg-campus write 0, infinite-corridor wraps to 4.29e9: all of these get synthetic
  stamps; ACES and Freiburg 079 keep theirs.)
* **Malformed lines** (wrong token count for the declared beam count, a non-numeric or non-finite
  number, a laser line whose beam count or angles differ from the earlier lines of its kind, a first
  token that is not a message name) raise ``DataError(path, message, line)``, except a *lone* bad
  line: one whose neighbouring lines are both good (e.g. a log truncated in its last line, or one
  garbled line). Up to ``max_bad_lines`` lone bad lines are skipped and counted ("malformed line");
  an ODOM line directly after a skipped line is dropped too (it may be the echo of a lost scan). Two
  adjacent bad lines, or more than ``max_bad_lines``, raise ``DataError`` naming the first.

The modules: ``parse`` reads a file into a ``CarmenLog`` (messages in file order, echoes marked,
the bad-line rule); ``dataset`` is the ``carmen`` component that turns it into a ``Sequence``
(odometry de-anchoring, time stamps, beam angles, reference); this package registers it and
recognizes CARMEN files.
"""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

_SNIFF = {"FLASER", "RLASER", "ROBOTLASER1", "ODOM", "PARAM"}
_SUFFIXES = (".log", ".log.gz", ".clf", ".clf.gz", ".gfs", ".gfs.gz")


def sniff_carmen(path: Path, max_lines: int = 200) -> bool:
    """True if the first non-comment lines of ``path`` are CARMEN messages."""
    from pfslam.errors import DataError
    from pfslam.plugins.datasets.carmen.parse import open_text

    try:
        f = open_text(path)
    except DataError:
        return False
    try:
        with f:
            for i, text in enumerate(f):
                if i >= max_lines:
                    break
                tok = text.split(None, 1)
                if not tok or tok[0].startswith("#"):
                    continue
                return tok[0] in _SNIFF
    except (OSError, EOFError, UnicodeDecodeError, zlib.error):
        return False
    return False


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("dataset", "pfslam.plugins.datasets.carmen.dataset:CarmenDataset", name="carmen")


@hookimpl
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    path = Path(path)
    if not path.is_file() or not path.name.lower().endswith(_SUFFIXES):
        return None
    if not sniff_carmen(path):
        return None
    # the shipped config's sensor settings (2D lidar: no height band; indoor cells)
    return {"name": "carmen", "params": {"path": str(path)}, "config": "carmen"}


__getattr__ = lazy_attributes(__name__, {"CarmenDataset": "pfslam.plugins.datasets.carmen.dataset"})
