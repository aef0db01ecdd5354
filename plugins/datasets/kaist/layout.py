"""A whole KAIST layout: calibration, the sensor CSVs and the stereo pairs, read or written."""

from __future__ import annotations

from pathlib import Path

from pfslam.errors import DataError
from pfslam.plugins.datasets.kaist import checks
from pfslam.plugins.datasets.kaist.calib import STEREO_FILES, read_calibration, write_calibration
from pfslam.plugins.datasets.kaist.reader import read_encoder, read_fog, read_lidar
from pfslam.plugins.datasets.kaist.stereo import list_stereo
from pfslam.plugins.datasets.kaist.writer import write_encoder, write_fog, write_lidar
from pfslam.types import Sequence


def load_layout(root: Path, *, stereo: bool = True, cache: bool = True,
                max_gap_s: float | None = checks.MAX_GAP_S,
                max_speed: float | None = checks.MAX_SPEED) -> Sequence:
    """Calibration + encoder, FOG, lidar (+ stereo pairs) of a KAIST layout; no ground truth.

    ``max_gap_s`` and ``max_speed`` are the plausibility checks of :mod:`.checks` (None: off)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "not a directory (expected a KAIST layout with sensor_data/ and param/)")
    for sub in ("sensor_data", "param"):
        if not (root / sub).is_dir():
            raise DataError(root / sub, "missing directory (a KAIST layout has sensor_data/ and param/)")
    calib = read_calibration(root / "param")
    sd = root / "sensor_data"
    skipped: dict[str, int] = {}
    encoder = read_encoder(sd / "encoder.csv", skipped=skipped, cache=cache)
    fog = read_fog(sd / "fog.csv", skipped=skipped, cache=cache)
    lidar = read_lidar(sd / "lidar.csv", n_beams=calib.lidar.n_beams, skipped=skipped, cache=cache)
    lo, hi = int(lidar.t[0]), int(lidar.t[-1])
    for name, s in (("encoder.csv", encoder), ("fog.csv", fog)):
        if int(s.t[-1]) < lo or int(s.t[0]) > hi:
            raise DataError(sd / name, f"time stamps [{int(s.t[0])}, {int(s.t[-1])}] do not overlap "
                            f"lidar.csv's [{lo}, {hi}]")
        checks.check_coverage(sd / name, s.t, lidar, max_gap_s)
    checks.check_speed(sd / "encoder.csv", encoder, calib.encoder, max_speed)
    pairs = list_stereo(root, skipped=skipped) if stereo else None
    if pairs is not None and calib.stereo is None:
        raise DataError(root / "param", f"stereo_images/ has image pairs but the stereo calibration "
                        f"({', '.join(STEREO_FILES)}) is missing")
    return Sequence(name=root.resolve().name, calibration=calib, lidar=lidar, encoder=encoder,
                    fog=fog, stereo=pairs, source=root, skipped=skipped)


def write_layout(root: Path, sequence: Sequence) -> None:
    """Write ``param/`` and ``sensor_data/*.csv`` of ``sequence`` (stereo images: write_stereo_pair)."""
    root = Path(root)
    write_calibration(root / "param", sequence.calibration)
    sd = root / "sensor_data"
    if sequence.encoder is not None:
        write_encoder(sd / "encoder.csv", sequence.encoder)
    if sequence.fog is not None:
        write_fog(sd / "fog.csv", sequence.fog)
    write_lidar(sd / "lidar.csv", sequence.lidar)
