"""The ``kaist`` dataset plugin: the ECE276A / KAIST Complex Urban layout on disk.

::

    ROOT/sensor_data/encoder.csv     t_ns, left ticks, right ticks            (no header)
    ROOT/sensor_data/fog.csv         t_ns, d_roll, d_pitch, d_yaw  (rad increments, ~1 kHz)
    ROOT/sensor_data/lidar.csv       t_ns, 286 ranges (m; 0.0 = no return)
    ROOT/stereo_images/stereo_left/<t_ns>.png, stereo_right/<t_ns>.png   (8-bit Bayer BG)
    ROOT/param/EncoderParameter.txt, Vehicle2FOG.txt, Vehicle2Lidar.txt, Vehicle2Stereo.txt,
               lidar_param.txt, stereo_param.txt, left_camera.yaml, right_camera.yaml

Reading rules (every violation is a ``DataError`` naming the file and the 1-based line):

* Fields are comma separated; spaces around a field and CRLF line ends are accepted; blank lines
  are ignored (they still count in line numbers).
* Time stamps are integer nanoseconds, parsed exactly (never through a float). A fractional time
  stamp, or integer stamps whose median spacing is below 1 microsecond, are rejected as
  "seconds/milliseconds, not nanoseconds".
* Time stamps must not decrease. A row whose stamp equals the previous row's is dropped (the
  earlier row is kept) and counted in ``skipped["<file>:duplicate_timestamps"]``.
* Values must be numeric and finite; lidar ranges must be >= 0 (ranges above the max range are
  kept: the ScanProjector drops them).

The writers produce the same formats (``write_calibration`` reproduces the real param files; the
lidar is written with 3 decimals, the FOG losslessly) atomically, so a simulator's output is read
exactly like a real drive.

The modules:

* ``calib``: the ``param/`` files (``read_calibration``, ``write_calibration``, camera YAMLs);
* ``parse``: the numba CSV parser (exact float64, error codes turned into line-numbered errors);
* ``cache``: the ``sensor_data/.pfslam-cache/<file>.npz`` cache of parsed CSVs;
* ``reader`` / ``writer``: ``encoder.csv``, ``fog.csv``, ``lidar.csv``;
* ``stereo``: the ``stereo_images/`` pairs;
* ``layout``: a whole layout (``load_layout``, ``write_layout``);
* ``dataset``: the ``kaist`` component; this package registers it and the detection hook.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes
from pfslam.errors import DataError


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("dataset", "pfslam.plugins.datasets.kaist.dataset:KaistDataset", name="kaist")


#: what a KAIST layout needs (stereo_images/ is optional)
SENSOR_FILES = ("encoder.csv", "fog.csv", "lidar.csv")


@hookimpl
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    p = Path(path)
    has_sensors, has_param = (p / "sensor_data").is_dir(), (p / "param").is_dir()
    if has_sensors and has_param:
        return {"name": "kaist", "params": {"path": str(p)}}
    if has_param or has_sensors:
        # half a KAIST layout: say what is missing rather than "not recognized"
        missing = (["param/"] if not has_param else
                   [f"sensor_data/{n}" for n in SENSOR_FILES])
        raise DataError(p, f"a KAIST layout without {', '.join(missing)} (it needs "
                        f"sensor_data/{{{','.join(SENSOR_FILES)}}} and param/)")
    return None


__getattr__ = lazy_attributes(__name__, {"KaistDataset": "pfslam.plugins.datasets.kaist.dataset"})
